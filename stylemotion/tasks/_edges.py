"""Edge times of smooth movements, shared by STEP and SQUAT detection.

A movement that starts and stops smoothly (zero speed and acceleration at its ends,
as a swing foot or a squatting waist does) has edges that no threshold can see: the
first millimetre takes a large part of its duration. So the edges are found from the
well-measured middle of the movement instead: the times where the progress (0 -> 1:
path length travelled, or depth reached) crosses 25 % and 75 % fix the minimum-jerk
profile 10u^3 - 15u^4 + 6u^5 that passes there, and its start and end are the edges.
The same profile rebuilds the movement, so the edges are those of the model.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import brentq

from stylemotion.easing import minimum_jerk

LOW, HIGH = 0.25, 0.75

_U_LOW = brentq(lambda u: float(minimum_jerk(u)) - LOW, 0.0, 1.0)
_U_HIGH = brentq(lambda u: float(minimum_jerk(u)) - HIGH, 0.0, 1.0)


def crossing(t: np.ndarray, x: np.ndarray, level: float) -> float:
    """First time (linear interpolation) where a rising x reaches level."""
    i = int(np.argmax(x >= level))
    if i == 0:
        return float(t[0])
    x0, x1 = x[i - 1], x[i]
    a = (level - x0) / (x1 - x0) if x1 != x0 else 0.0
    return float(t[i - 1] + a * (t[i] - t[i - 1]))


def minjerk_span(t: np.ndarray, progress: np.ndarray) -> tuple[float, float]:
    """(start, end) of the minimum-jerk movement through the 25 % and 75 % crossings of
    a rising progress signal normalised to end at 1."""
    p = np.maximum.accumulate(np.asarray(progress, float))
    t_lo = crossing(t, p, LOW)
    t_hi = crossing(t, p, HIGH)
    duration = (t_hi - t_lo) / (_U_HIGH - _U_LOW)
    start = t_lo - _U_LOW * duration
    return start, start + duration


_U15 = brentq(lambda u: float(minimum_jerk(u)) - 0.15, 0.0, 1.0)
_U85 = 1.0 - _U15


def minjerk_edges(t: np.ndarray, progress: np.ndarray) -> tuple[float, float]:
    """(start, end) of a movement, each half fitted on its own: the start from the 15 %
    and 50 % crossings, the end from the 50 % and 85 % crossings, as halves of
    minimum-jerk profiles (a swing that lifts fast and lands slowly keeps both edges)."""
    p = np.maximum.accumulate(np.asarray(progress, float))
    t15, t50, t85 = crossing(t, p, 0.15), crossing(t, p, 0.5), crossing(t, p, 0.85)
    start = t15 - _U15 * (t50 - t15) / (0.5 - _U15)
    end = t50 + 0.5 * (t85 - t50) / (_U85 - 0.5)
    return start, end
