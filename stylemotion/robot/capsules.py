"""Capsules around the robot's links and their distances (python-fcl)."""
from __future__ import annotations

from dataclasses import dataclass

import fcl
import numpy as np


# The thesis' leg self-collision pairs (§3.3.1): capsule names as in robot.toml.
LEG_COLLISION_PAIRS: tuple[tuple[str, str], ...] = (
    ("right_thigh", "left_thigh"), ("right_thigh", "left_shin"), ("right_shin", "left_thigh"),
    ("right_shin", "left_shin"), ("right_shin", "left_foot"), ("right_foot", "left_shin"),
    ("right_foot", "left_foot"),
)


@dataclass(frozen=True)
class Capsule:
    """A capsule: the points within ``radius`` of segment a-b (link frame, metres)."""
    name: str
    link: str
    radius: float
    a: np.ndarray
    b: np.ndarray

    @property
    def length(self) -> float:
        return float(np.linalg.norm(np.asarray(self.b) - np.asarray(self.a)))

    def segment_world(self, pos: np.ndarray, rot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """End points in the world, given the link's world placement."""
        return rot @ np.asarray(self.a) + pos, rot @ np.asarray(self.b) + pos


def capsule_from_config(entry: dict) -> Capsule:
    return Capsule(name=str(entry["name"]), link=str(entry["link"]),
                   radius=float(entry["radius"]),
                   a=np.asarray(entry["a"], dtype=float), b=np.asarray(entry["b"], dtype=float))


# Below these the closed form answers instead of fcl (see ``distance``).
DEGENERATE_LENGTH_M = 1e-6
FCL_MIN_GAP_M = 1e-3


def _axis_rotation(axis: np.ndarray) -> np.ndarray:
    """A rotation taking z onto ``axis`` (fcl capsules lie along their local z)."""
    z = axis / np.linalg.norm(axis)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def fcl_object(radius: float, p: np.ndarray, q: np.ndarray) -> fcl.CollisionObject:
    """An fcl capsule object for the world segment p-q."""
    axis = q - p
    length = float(np.linalg.norm(axis))
    rot = _axis_rotation(axis) if length > 1e-12 else np.eye(3)
    return fcl.CollisionObject(fcl.Capsule(radius, length),
                               fcl.Transform(rot, 0.5 * (p + q)))


def distance(radius_a: float, pa: np.ndarray, qa: np.ndarray,
             radius_b: float, pb: np.ndarray, qb: np.ndarray) -> float:
    """Signed distance between two world capsules: > 0 apart, <= 0 overlapping
    (minus the penetration depth).

    Guard: python-fcl aborts the whole process (an uncaught C++ std::logic_error in
    its GJK/EPA) on degenerate capsules (zero length) and on touching or overlapping
    ones, and Python cannot catch that. Those cases never reach fcl: the closed-form
    segment-segment distance minus the radii is exact for capsules (and gives the
    penetration depth while the axes do not cross)."""
    pa, qa, pb, qb = (np.asarray(v, dtype=float) for v in (pa, qa, pb, qb))
    closed = segment_distance(pa, qa, pb, qb) - radius_a - radius_b
    degenerate = min(np.linalg.norm(qa - pa), np.linalg.norm(qb - pb)) < DEGENERATE_LENGTH_M
    if degenerate or closed < FCL_MIN_GAP_M or not np.isfinite(closed):
        return float(closed)
    request = fcl.DistanceRequest(enable_signed_distance=True)
    result = fcl.DistanceResult()
    return float(fcl.distance(fcl_object(radius_a, pa, qa), fcl_object(radius_b, pb, qb),
                              request, result))


def segment_distance(p1, q1, p2, q2) -> float:
    """Closest distance between segments p1-q1 and p2-q2 (for a cheap cross-check)."""
    p1, q1, p2, q2 = (np.asarray(v, dtype=float) for v in (p1, q1, p2, q2))
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, f = d1 @ d1, d2 @ d2, d2 @ r
    eps = 1e-12
    if a <= eps and e <= eps:
        return float(np.linalg.norm(r))
    if a <= eps:
        s, t = 0.0, np.clip(f / e, 0.0, 1.0)
    else:
        c = d1 @ r
        if e <= eps:
            s, t = np.clip(-c / a, 0.0, 1.0), 0.0
        else:
            b = d1 @ d2
            denom = a * e - b * b
            s = np.clip((b * f - c * e) / denom, 0.0, 1.0) if denom > eps else 0.0
            t = (b * s + f) / e
            if t < 0.0:
                s, t = np.clip(-c / a, 0.0, 1.0), 0.0
            elif t > 1.0:
                s, t = np.clip((b - c) / a, 0.0, 1.0), 1.0
    return float(np.linalg.norm((p1 + d1 * s) - (p2 + d2 * t)))
