"""The minimum-jerk ease, 0 at u <= 0 to 1 at u >= 1 with zero velocity and acceleration
at both ends: how swings, blends and edges of a motion start and stop smoothly."""
from __future__ import annotations

import numpy as np


def minimum_jerk(u):
    u = np.clip(u, 0.0, 1.0)
    return u ** 3 * (10.0 - 15.0 * u + 6.0 * u * u)
