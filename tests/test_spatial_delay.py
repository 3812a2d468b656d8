"""Delay compensation (THESIS-NOTES §F): ARX identification by the prediction error
method and the bounded inverse problem, on an actuator with a known lag and delay."""
from __future__ import annotations

import numpy as np
from scipy.signal import lfilter

from stylemotion.spatial.delay import compensate, identify

FS, TAU, DEAD = 30.0, 0.15, 4          # 30 fps like the A100, 0.15 s lag, 4 frames delay
A = np.exp(-1.0 / (FS * TAU))


def actuator(u, rng, noise=0.01, before=0.0):
    delayed = np.concatenate([np.full(DEAD, before), u])[:len(u)]
    y = lfilter([1 - A], [1, -A], delayed, zi=[A * before])[0]
    return y + noise * rng.normal(size=len(u))


def test_identification_finds_the_delay_and_the_gain():
    rng = np.random.default_rng(1)
    u = rng.normal(size=1500)
    model = identify(u, actuator(u, rng))
    assert model.delay == DEAD
    assert abs(model.dc_gain - 1.0) < 0.03


def test_compensation_cuts_the_tracking_error_fivefold():
    rng = np.random.default_rng(2)
    u = rng.normal(size=1500)
    model = identify(u, actuator(u, rng))
    t = np.arange(150) / FS                      # a ring-toss-long command
    ref = 0.6 * np.sin(2 * np.pi * 0.6 * t) ** 2 + 0.3 * np.sin(2 * np.pi * 1.3 * t)
    lb, ub = -1.5, 1.5
    q = compensate(model, ref, lb, ub)
    assert q.min() >= lb - 1e-9 and q.max() <= ub + 1e-9
    plain = np.sqrt(np.mean((actuator(ref, rng) - ref) ** 2))
    comp = np.sqrt(np.mean((actuator(q, rng) - ref) ** 2))
    print(f"\nRMS tracking error: uncompensated {plain:.4f}, compensated {comp:.4f}, "
          f"{plain / comp:.1f}x")
    assert plain / comp >= 5.0


def test_tight_bounds_are_kept():
    rng = np.random.default_rng(3)
    u = rng.normal(size=1500)
    model = identify(u, actuator(u, rng))
    ref = np.linspace(0, 1, 90)
    q = compensate(model, ref, 0.0, 0.8)
    assert q.min() >= -1e-9 and q.max() <= 0.8 + 1e-9
