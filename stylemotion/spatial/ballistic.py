"""Ring flight: a ballistic from the hand state at peak speed (thesis eq. 4.6, g = 9.8,
no drag), optionally with quadratic air drag (the thesis' own future work)."""
from __future__ import annotations

import numpy as np
from scipy.integrate import solve_ivp

G = 9.8   # the thesis' figure (defaults.GRAVITY is 9.81 for the rest of the tool)
# Largest drag k (1/m) accepted. Terminal speed is sqrt(g / k): 14 m/s for a ring
# (k ~ 0.05), 1 m/s at k = 10 -- a sheet of paper (5 g, 0.06 m^2, Cd 1.2 gives ~9).
# Nothing tossed is draggier, and far beyond it the flight is so stiff (the speed
# relaxes in ~1/(k v) s) that the integration crawls: k = 1e6 ran for minutes.
MAX_DRAG_PER_M = 10.0


def check_drag(drag) -> float:
    """``drag`` as a float, refused (StylemotionError) unless finite and in
    [0, MAX_DRAG_PER_M]: NaN passes every comparison and never lets the flight land."""
    from stylemotion.errors import StylemotionError
    try:
        k = float(drag)
    except (TypeError, ValueError):
        raise StylemotionError(f"the air drag must be a number, not {drag!r}") from None
    if not np.isfinite(k) or not 0.0 <= k <= MAX_DRAG_PER_M:
        raise StylemotionError(
            f"the air drag must be between 0 and {MAX_DRAG_PER_M:g} per m, not {k:g} "
            f"(k = rho Cd A / 2m: a ring is about 0.05, a sheet of paper about 10)")
    return k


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


def landing_batch(p: np.ndarray, v: np.ndarray, drag: float = 0.0, floor_z: float = 0.0,
                  g: float = G) -> np.ndarray:
    """:func:`landing` of many release states (P, 3), (P, 3) -> (P, 2)."""
    p, v = np.atleast_2d(np.asarray(p, float)), np.atleast_2d(np.asarray(v, float))
    if drag > 0.0:
        return np.array([landing(a, b, drag, floor_z, g) for a, b in zip(p, v)])
    h = np.maximum(p[:, 2] - floor_z, 0.0)
    flight = (v[:, 2] + np.sqrt(v[:, 2] ** 2 + 2 * g * h)) / g
    return p[:, :2] + v[:, :2] * flight[:, None]


def release_state(times: np.ndarray, hand: np.ndarray,
                  peak: int | None = None) -> tuple[float, np.ndarray, np.ndarray]:
    """(time, position, velocity) of the hand at its peak speed on a sampled path,
    refined between samples by a parabola through the speed peak (``peak``: see
    :func:`release_states`)."""
    t, p, v = release_states(times, np.asarray(hand, float)[None], peak)
    return float(t[0]), p[0], v[0]


def release_states(times: np.ndarray, hands: np.ndarray, peak: int | None = None):
    """:func:`release_state` of many paths (P, R, 3) sampled at the same ``times``:
    times (P,), positions (P, 3), velocities (P, 3). ``peak``: take the peak at this
    sample on every path (derivatives on one smooth piece: a perturbation that makes
    another sample the fastest would otherwise jump)."""
    times = np.asarray(times, float)
    vel = np.gradient(hands, times, axis=1)
    speed = np.linalg.norm(vel, axis=2)
    P, R = speed.shape
    rows = np.arange(P)
    i = np.argmax(speed, axis=1) if peak is None else np.full(P, int(peak))
    inner = (i > 0) & (i < R - 1)
    a = speed[rows, np.maximum(i - 1, 0)]
    b = speed[rows, i]
    c = speed[rows, np.minimum(i + 1, R - 1)]
    den = a - 2 * b + c
    ok = inner & (den < 0)
    frac = np.where(ok, np.clip(0.5 * (a - c) / np.where(ok, den, -1.0), -0.5, 0.5), 0.0)
    j = np.clip(i + np.where(frac > 0, 1, -1), 0, R - 1)
    w = np.abs(frac)
    t = (1 - w) * times[i] + w * times[j]
    pos = (1 - w)[:, None] * hands[rows, i] + w[:, None] * hands[rows, j]
    v = (1 - w)[:, None] * vel[rows, i] + w[:, None] * vel[rows, j]
    return t, pos, v


def peak_sample(times: np.ndarray, hand: np.ndarray) -> int:
    """The sample of the hand's peak speed on a path (R, 3)."""
    vel = np.gradient(np.asarray(hand, float), np.asarray(times, float), axis=0)
    return int(np.argmax(np.linalg.norm(vel, axis=1)))
