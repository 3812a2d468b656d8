"""Posture skill parameters of THESIS-NOTES §F, measured from a few body points.

One function measures them for a person (capture joints) and for a robot (its frames
playing the same roles), so "measured the same way" holds by construction.

Points (in this order): right shoulder, elbow, wrist, hand, left shoulder, pelvis,
left hip, right hip. Features (radians unless said):
  hand_x, hand_y, hand_z   right hand relative to the right shoulder, world axes,
                           divided by the arm length (shoulder-elbow-wrist-hand)
  wrist_pitch, wrist_yaw   the hand direction (wrist->hand) in a forearm frame: z along
                           the forearm (elbow->wrist), x = chest lateral axis x z
  elbow_polar, elbow_azimuth  shoulder->elbow in spherical angles whose pole is the
                           world +y axis (it points into the body, where a right upper
                           arm never points, so the angles stay defined): polar from +y,
                           azimuth atan2(z, x) (forward 0, down -90 deg, up +90 deg)
  torso_roll, torso_pitch, torso_yaw  chest frame (shoulder line, pelvis->mid-shoulder)
                           relative to the waist, yaw-roll-pitch order (R = Rz Rx Ry)
  stance_yaw               yaw of the waist (hip line) in the world
"""
from __future__ import annotations

import numpy as np

POINTS = ("right_shoulder", "right_elbow", "right_wrist", "right_hand", "left_shoulder",
          "pelvis", "left_hip", "right_hip")
POSTURE_FEATURES = ("hand_x", "hand_y", "hand_z", "wrist_pitch", "wrist_yaw",
                    "elbow_polar", "elbow_azimuth", "torso_roll", "torso_pitch", "torso_yaw",
                    "stance_yaw")
ANGLE_FEATURES = frozenset(POSTURE_FEATURES[3:])
# What each posture feature is measured in (the variance floors follow these).
UNITS = {name: ("arm length" if name.startswith("hand_") else "rad") for name in POSTURE_FEATURES}
_SH, _EL, _WR, _HA, _LSH, _PEL, _LHIP, _RHIP = range(8)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """np.cross for (..., 3) arrays without its axis bookkeeping (hot in the optimiser)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def arm_length(points: np.ndarray) -> float:
    """Shoulder-elbow + elbow-wrist + wrist-hand (median over frames for a capture)."""
    p = np.asarray(points, dtype=float).reshape(-1, len(POINTS), 3)
    seg = (np.linalg.norm(p[:, _EL] - p[:, _SH], axis=-1) + np.linalg.norm(p[:, _WR] - p[:, _EL], axis=-1)
           + np.linalg.norm(p[:, _HA] - p[:, _WR], axis=-1))
    return float(np.median(seg))


def posture_features(points: np.ndarray, arm_len: float) -> np.ndarray:
    """(..., 11) features of points (..., 8, 3) (vectorised over leading axes)."""
    p = np.asarray(points, dtype=float)
    sh, el, wr, ha = p[..., _SH, :], p[..., _EL, :], p[..., _WR, :], p[..., _HA, :]
    out = np.empty(p.shape[:-2] + (len(POSTURE_FEATURES),))
    out[..., 0:3] = (ha - sh) / arm_len
    # chest frame: y along the shoulder line, z up the trunk, x forward
    y_c = _unit(p[..., _LSH, :] - sh)
    up = 0.5 * (p[..., _LSH, :] + sh) - p[..., _PEL, :]
    z_c = _unit(up - np.sum(up * y_c, axis=-1, keepdims=True) * y_c)
    x_c = _cross(y_c, z_c)
    # wrist: hand direction in the forearm frame
    z_f = _unit(wr - el)
    x_f = _unit(_cross(y_c, z_f))
    y_f = _cross(z_f, x_f)
    d = _unit(ha - wr)
    dz = np.sum(d * z_f, axis=-1)
    out[..., 3] = np.arctan2(np.sum(d * x_f, axis=-1), dz)
    out[..., 4] = np.arctan2(np.sum(d * y_f, axis=-1), dz)
    u = _unit(el - sh)
    out[..., 5] = np.arccos(np.clip(u[..., 1], -1.0, 1.0))
    out[..., 6] = np.arctan2(u[..., 2], u[..., 0])
    # waist yaw from the hip line; torso relative to it
    lat = p[..., _LHIP, :] - p[..., _RHIP, :]
    stance = np.arctan2(-lat[..., 0], lat[..., 1])
    c, s = np.cos(stance), np.sin(stance)
    # R_rel = Rz(stance)^T [x_c y_c z_c]
    def rot_back(v):
        return np.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1], v[..., 2]], -1)
    X, Y, Z = rot_back(x_c), rot_back(y_c), rot_back(z_c)
    # R = Rz(yaw) Rx(roll) Ry(pitch): R21 = sin roll, R20 = -cos roll sin pitch,
    # R22 = cos roll cos pitch, R01 = -sin yaw cos roll, R11 = cos yaw cos roll
    out[..., 7] = np.arcsin(np.clip(Y[..., 2], -1.0, 1.0))
    out[..., 8] = np.arctan2(-X[..., 2], Z[..., 2])
    out[..., 9] = np.arctan2(-Y[..., 0], Y[..., 1])
    out[..., 10] = stance
    return out


def wrap(delta: np.ndarray) -> np.ndarray:
    """Angles into (-pi, pi]."""
    return (np.asarray(delta) + np.pi) % (2 * np.pi) - np.pi
