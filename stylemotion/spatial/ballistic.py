"""Ring flight: a ballistic from the hand state at peak speed (thesis eq. 4.6, g = 9.8,
no drag), optionally with quadratic air drag (the thesis' own future work)."""
from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

G = 9.8   # the thesis' figure (defaults.GRAVITY is 9.81 for the rest of the tool)


def landing(p: np.ndarray, v: np.ndarray, drag: float = 0.0, floor_z: float = 0.0,
            g: float = G) -> np.ndarray:
    """Landing point (x, y) on the floor of a ring leaving ``p`` with velocity ``v``.

    ``drag`` k (1/m): acceleration -k |v| v added to gravity (k = rho Cd A / 2m; a
    150 g ring of 15 cm in air is about 0.05). k = 0 is the thesis' closed form."""
    p, v = np.asarray(p, float), np.asarray(v, float)
    h = p[2] - floor_z
    if drag <= 0.0:
        disc = v[2] ** 2 + 2 * g * max(h, 0.0)
        flight = (v[2] + np.sqrt(disc)) / g
        return p[:2] + v[:2] * flight

    def rhs(_t, y):
        vel = y[3:]
        return np.concatenate([vel, -drag * np.linalg.norm(vel) * vel - [0.0, 0.0, g]])

    def ground(_t, y):
        return y[2] - floor_z
    ground.terminal, ground.direction = True, -1
    sol = solve_ivp(rhs, (0.0, 10.0), np.concatenate([p, v]), events=ground,
                    rtol=1e-9, atol=1e-10)
    if not sol.t_events[0].size:
        return sol.y[:2, -1]
    return sol.y_events[0][0][:2]


def release_state(times: np.ndarray, hand: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(time, position, velocity) of the hand at its peak speed on a sampled path,
    refined between samples by a parabola through the speed peak."""
    vel = np.gradient(hand, times, axis=0)
    speed = np.linalg.norm(vel, axis=1)
    i = int(np.argmax(speed))
    frac = 0.0
    if 0 < i < len(speed) - 1:
        a, b, c = speed[i - 1], speed[i], speed[i + 1]
        den = a - 2 * b + c
        if den < 0:
            frac = float(np.clip(0.5 * (a - c) / den, -0.5, 0.5))
    j = i + (1 if frac > 0 else -1)
    j = min(max(j, 0), len(speed) - 1)
    w = abs(frac)
    return (float((1 - w) * times[i] + w * times[j]), (1 - w) * hand[i] + w * hand[j],
            (1 - w) * vel[i] + w * vel[j])
