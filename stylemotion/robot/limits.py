"""Physical bounds as limit objects: each finds its own faults in a RobotMotion.

angle ratio = |q - centre| / half-range of the URDF range (the band is 0.8 by default);
speed ratio = |q_dot| / URDF velocity limit, q_dot by finite differences of consecutive
frames (the bound is 0.65 by default). The bounds come from the robot's safety band,
so per-robot and per-project overrides apply.
"""
from __future__ import annotations

import numpy as np

from stylemotion.errors import StylemotionError
from stylemotion.motion import Fault, RobotMotion

# Figures within this of a bound count as on it (CSV rounding is ~1e-8).
RATIO_TOLERANCE = 1e-6


def _columns(motion: RobotMotion, robot) -> np.ndarray:
    """The motion's joint angles in the robot's joint order."""
    missing = [n for n in robot.joint_names if n not in motion.joint_names]
    if missing:
        raise StylemotionError(f"the motion has no column for {', '.join(missing[:5])} "
                               f"of robot {robot.name}")
    index = [motion.joint_names.index(n) for n in robot.joint_names]
    return motion.q[:, index]


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, end) inclusive frame ranges where ``mask`` is True."""
    if not mask.any():
        return []
    padded = np.concatenate([[False], mask, [False]])
    edges = np.flatnonzero(np.diff(padded.astype(np.int8)))
    return [(int(s), int(e) - 1) for s, e in zip(edges[::2], edges[1::2])]


class _Limit:
    kind = ""

    def ratio(self, motion: RobotMotion, robot) -> np.ndarray:
        raise NotImplementedError

    def bounds(self, robot) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper) bound of the ratio per joint (N,) — signed for angles."""
        raise NotImplementedError

    def _signed(self, motion, robot) -> np.ndarray:
        raise NotImplementedError

    def max_ratio(self, motion: RobotMotion, robot) -> float:
        r = self.ratio(motion, robot)
        return float(r.max()) if r.size else 0.0

    def find_faults(self, motion: RobotMotion, robot) -> list[Fault]:
        """One Fault per joint and run of consecutive frames beyond the bound."""
        signed = self._signed(motion, robot)
        lower, upper = self.bounds(robot)
        over = (signed > upper + RATIO_TOLERANCE) | (signed < lower - RATIO_TOLERANCE)
        faults = []
        for j, name in enumerate(robot.joint_names):
            for start, end in _runs(over[:, j]):
                seg = signed[start:end + 1, j]
                worst = seg[np.argmax(np.abs(seg))]
                bound = upper[j] if worst > 0 else -lower[j]
                faults.append(Fault(
                    kind=self.kind, start_frame=start, end_frame=end, subject=name,
                    value=float(abs(worst)), bound=float(bound), fixed=False,
                    note=self._note(name, abs(worst), bound, start, end, motion.rate_hz)))
        return faults

    def _note(self, name, value, bound, start, end, rate):
        return ""


class AngleLimit(_Limit):
    """Joint angles inside the safety band (default: central 80 % of the URDF range)."""
    kind = "angle"

    def _signed(self, motion, robot):
        return (_columns(motion, robot) - robot.centre) / robot.half_range

    def ratio(self, motion: RobotMotion, robot) -> np.ndarray:
        """(F, N) |q - centre| / half-range."""
        return np.abs(self._signed(motion, robot))

    def bounds(self, robot):
        return ((robot.safe_lower - robot.centre) / robot.half_range,
                (robot.safe_upper - robot.centre) / robot.half_range)

    def _note(self, name, value, bound, start, end, rate):
        return (f"{name} at {value:.2f} of its half-range from {start / rate:.2f} s to "
                f"{end / rate:.2f} s (band {bound:.2f})")


class SpeedLimit(_Limit):
    """Joint speeds within the safety fraction (default 65 %) of the URDF velocity limit."""
    kind = "speed"

    def _signed(self, motion, robot):
        q = _columns(motion, robot)
        qdot = np.zeros_like(q)
        if len(q) > 1:
            # Backward differences; frame 0 takes frame 1's figure.
            qdot[1:] = np.diff(q, axis=0) * motion.rate_hz
            qdot[0] = qdot[1]
        return qdot / robot.velocity_limit

    def ratio(self, motion: RobotMotion, robot) -> np.ndarray:
        """(F, N) |q_dot| / URDF velocity limit."""
        return np.abs(self._signed(motion, robot))

    def bounds(self, robot):
        fraction = robot.safe_velocity / robot.velocity_limit
        return -fraction, fraction

    def _note(self, name, value, bound, start, end, rate):
        return (f"{name} at {value:.2f} of its velocity limit from {start / rate:.2f} s to "
                f"{end / rate:.2f} s (bound {bound:.2f})")


def default_limits() -> list[_Limit]:
    return [AngleLimit(), SpeedLimit()]


def find_faults(motion: RobotMotion, robot, limits=None) -> list[Fault]:
    """Faults of every limit (angle and speed by default)."""
    faults: list[Fault] = []
    for limit in limits or default_limits():
        faults.extend(limit.find_faults(motion, robot))
    return sorted(faults, key=lambda f: (f.start_frame, f.kind, f.subject))


# Soft band edge: the last SOFT_EDGE_FRACTION of each half-band (at most SOFT_EDGE_MAX_RAD)
# bends a joint track onto the edge instead of cutting it there.
SOFT_EDGE_FRACTION = 0.25
SOFT_EDGE_MAX_RAD = 0.15


def soft_clip(q: np.ndarray, lower: np.ndarray, upper: np.ndarray,
              fraction: float = SOFT_EDGE_FRACTION,
              max_width: float = SOFT_EDGE_MAX_RAD) -> np.ndarray:
    """Joint tracks (F, N) kept inside [lower, upper] without a corner at the edge.

    np.clip stops a joint dead at the band edge: one frame's deceleration from full
    speed, 100-150 rad/s^2 on a TALOS arm, 8x its shoulder's torque limit. Here the
    last ``w`` of the band (``fraction`` of the half-band, at most ``max_width``) is a
    tanh knee, y = e - w tanh((e - x) / w) mirrored at each edge: slope 1 inside,
    never above 1 (speeds never grow), C2 at the knee, and the deceleration a joint
    arriving at speed v gets is at most 0.77 v^2 / w. Values more than w inside the
    band are unchanged."""
    q = np.asarray(q, float)
    lower = np.broadcast_to(np.asarray(lower, float), q.shape[-1:])
    upper = np.broadcast_to(np.asarray(upper, float), q.shape[-1:])
    width = np.minimum(fraction * 0.5 * (upper - lower), max_width)
    width = np.where(width > 0, width, np.finfo(float).tiny)
    top, bottom = upper - width, lower + width
    out = q.copy()
    high = q > top
    low = q < bottom
    if high.any():
        w = np.broadcast_to(width, q.shape)[high]
        out[high] = np.broadcast_to(top, q.shape)[high] + w * np.tanh(
            (q[high] - np.broadcast_to(top, q.shape)[high]) / w)
    if low.any():
        w = np.broadcast_to(width, q.shape)[low]
        out[low] = np.broadcast_to(bottom, q.shape)[low] - w * np.tanh(
            (np.broadcast_to(bottom, q.shape)[low] - q[low]) / w)
    return out
