"""From reader output to the common configuration: z-up metres, floor z = 0, facing +x, 120 Hz.

Both readers (BVH, C3D) produce world joint positions in metres with the source's
up axis already turned to +z; ``finish`` does the rest the same way for both, so a
capture means the same thing whatever file it came from.
"""
from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation

from stylemotion.capture.model import Capture
from stylemotion.defaults import RATE_HZ
from stylemotion.errors import StylemotionError
from stylemotion.skeleton import COMMON_JOINTS, JOINT_INDEX

# Length unit names accepted for ``units=`` and their size in metres.
UNITS: dict[str, float] = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254}
_UNIT_ALIASES = {"in": "inch", "inches": "inch", "meter": "m", "meters": "m", "metre": "m",
                 "metres": "m", "centimeter": "cm", "centimeters": "cm", "millimeter": "mm",
                 "millimeters": "mm", "\"": "inch"}
UNIT_WORDS = frozenset(UNITS) | frozenset(_UNIT_ALIASES)   # every spelling unit_name takes
UP_AXES = ("x", "y", "z", "-x", "-y", "-z")

# Seconds at the start of a capture used for the floor and the facing direction.
START_WINDOW_S = 1.0
FACING_WINDOW_S = 0.25
# Plausible human body length (metres) the unit detection aims for.
_TYPICAL_LENGTH_M = 1.5
# Anything farther than this from the origin is a broken file, not a performance.
MAX_COORDINATE_M = 1.0e4
# Standing heights (metres) of people who dance: outside, the axis or unit is wrong.
PLAUSIBLE_HEIGHT_M = (0.8, 2.6)
# The shortest adult legs, hip to ankle, in the captures here (the C3D gait trials 0.74 m,
# the Bandai performers 0.80 m, the sample 0.87 m): a shorter performer's feet lift and
# move proportionally less (performer_scale). Adults keep the thresholds as they are:
# scaling them to 0.80 m legs moved the C3D trials' ZMP chaotically (Qualisys on G1
# 3.8 -> 33.8 cm out, BTS 4.1 -> 3.0 cm).
ADULT_LEG_M = 0.70

FOOT_JOINTS = ("left_ankle", "left_toe", "right_ankle", "right_toe")


def unit_name(units: str, *, path=None) -> str:
    key = str(units).strip().lower()
    key = _UNIT_ALIASES.get(key, key)
    if key not in UNITS:
        raise StylemotionError(
            f"unknown length unit '{units}': use one of {', '.join(UNITS)}", path=path)
    return key


def up_axis_name(axis: str, *, path=None) -> str:
    key = str(axis).strip().lower().replace("+", "")
    if key not in UP_AXES:
        raise StylemotionError(
            f"unknown up axis '{axis}': use y or z (or -y, -z, x, -x)", path=path)
    return key


def detect_units(length: float, candidates=("m", "cm", "mm", "inch")) -> str:
    """The unit in which ``length`` (a body length in file units) is closest to a human's."""
    if not np.isfinite(length) or length <= 0:
        return "m"
    return min(candidates,
               key=lambda u: abs(np.log(length * UNITS[u] / _TYPICAL_LENGTH_M)))


def axis_from_vector(vector) -> tuple[str, float]:
    """Dominant signed axis of ``vector`` and how dominant it is (|component| / norm)."""
    v = np.asarray(vector, dtype=float)
    norm = float(np.linalg.norm(v))
    if not np.isfinite(norm) or norm == 0.0:
        return "y", 0.0
    i = int(np.argmax(np.abs(v)))
    sign = "-" if v[i] < 0 else ""
    return sign + "xyz"[i], float(abs(v[i]) / norm)


def up_rotation(up_axis: str) -> np.ndarray:
    """Proper rotation (3x3) turning the source's up axis into +z (keeps handedness)."""
    up = up_axis_name(up_axis)
    # Cyclic permutations are rotations; the facing step fixes the heading afterwards.
    table = {
        "z": np.eye(3),
        "y": np.array([[0, 0, 1], [1, 0, 0], [0, 1, 0]], float),   # (x,y,z) -> (z,x,y)
        "x": np.array([[0, 1, 0], [0, 0, 1], [1, 0, 0]], float),   # (x,y,z) -> (y,z,x)
    }
    flip = np.diag([1.0, -1.0, -1.0])  # 180 deg about x: turns -z into +z
    if up.startswith("-"):
        return flip @ table[up[1:]]
    return table[up]


def _window(n_frames: int, rate_hz: float, seconds: float) -> int:
    return int(max(1, min(n_frames, round(seconds * rate_hz) + 1)))


def facing_yaw(positions: np.ndarray, rate_hz: float) -> float:
    """Heading (radians about +z) of the performer's forward direction at the start.

    Forward = left x up, with left taken from the hips and the shoulders (the two
    left-right axes the common skeleton has), averaged over the first frames.
    """
    n = _window(positions.shape[0], rate_hz, FACING_WINDOW_S)
    p = positions[:n]
    left = (p[:, JOINT_INDEX["left_hip"]] - p[:, JOINT_INDEX["right_hip"]]).mean(axis=0)
    left_s = (p[:, JOINT_INDEX["left_shoulder"]] - p[:, JOINT_INDEX["right_shoulder"]]).mean(axis=0)
    left = left / (np.linalg.norm(left[:2]) + 1e-12) + left_s / (np.linalg.norm(left_s[:2]) + 1e-12)
    forward = np.cross(left, [0.0, 0.0, 1.0])
    if np.linalg.norm(forward[:2]) < 1e-9:
        return 0.0
    return float(np.arctan2(forward[1], forward[0]))


# A capture is read mirrored back when its toes point backwards of "left x up" in at
# least this share of the frames where they point clearly one way (a person's toes
# point forward of their hips' left-right axis and spine in any pose a dancer holds,
# upside down or lying too: the axes are the body's own).
MIRRORED_SHARE = 0.8


def mirrored_note(share: float) -> str:
    return (f"the file is mirrored (left-handed coordinates: in {share:.0%} of the frames the "
            "toes point backwards of its left-right axis, so its left joints are on the "
            "performer's right); it was reflected back so left is the performer's left")


def is_mirrored(positions: np.ndarray) -> tuple[bool, float]:
    """(whether joint positions (F, J, 3) are a mirrored file's, the evidence's share)."""
    share, counted = handedness_evidence(positions)
    return share >= MIRRORED_SHARE and counted >= 10, share


def handedness_evidence(positions: np.ndarray) -> tuple[float, int]:
    """(share of frames whose toes point backwards of left x up, frames counted) of
    positions (F, J, 3); left from the hips, up along the spine. A mirrored file
    (left-handed coordinates, as some exporters write: its left joints on the
    performer's right) gives a share near 1, a person about 0 (the captures here at
    most 0.011)."""
    joint = lambda name: positions[:, JOINT_INDEX[name]]
    left = joint("left_hip") - joint("right_hip")
    forward = np.cross(left, joint("neck") - joint("pelvis"))
    toes = sum(joint(f"{s}_toe") - joint(f"{s}_ankle") for s in ("left", "right"))
    fwd_n, toes_n = np.linalg.norm(forward, axis=1), np.linalg.norm(toes, axis=1)
    along = np.einsum("fi,fi->f", toes, forward) / np.maximum(fwd_n, 1e-12)
    # frames whose toes point clearly along the body's forward axis, one way or the other
    clear = (fwd_n > 1e-6) & (toes_n > 0.02) & (np.abs(along) > 0.5 * toes_n)
    if not clear.any():
        return 0.0, 0
    return float((along[clear] < 0).mean()), int(clear.sum())


def floor_height(positions: np.ndarray, rate_hz: float, extra_points: np.ndarray | None = None) -> float:
    """Height of the floor: the lowest foot point per frame over the first second.

    A low percentile of the per-frame minima (not the single lowest sample) so one
    bad frame does not sink the performer; ``extra_points`` (F, K, 3) are more foot
    points (toe end sites, heel markers) to consider.
    """
    n = _window(positions.shape[0], rate_hz, START_WINDOW_S)
    idx = [JOINT_INDEX[j] for j in FOOT_JOINTS]
    z = positions[:n, idx, 2]
    if extra_points is not None and extra_points.size:
        z = np.concatenate([z, extra_points[:n, :, 2]], axis=1)
    per_frame = z.min(axis=1)
    return float(np.percentile(per_frame, 10))


def estimate_height(positions: np.ndarray, head_top: np.ndarray, rate_hz: float) -> float:
    """Subject height: head top above the lowest foot point, in the most upright frames.

    Per frame, head top minus the lowest foot joint (so jumps do not count); a running
    median over 0.2 s removes single bad frames, and its maximum is the height of the
    most upright moment (a bow or a crouch never raises it).
    """
    idx = [JOINT_INDEX[j] for j in FOOT_JOINTS]
    lowest = positions[:, idx, 2].min(axis=1)
    stature = head_top[:, 2] - lowest
    size = int(max(1, round(0.2 * rate_hz))) | 1
    if stature.size > size:
        padded = np.pad(stature, size // 2, mode="edge")
        stature = np.median(np.lib.stride_tricks.sliding_window_view(padded, size), axis=1)
    return float(stature.max())


def resample_positions(positions: np.ndarray, source_rate: float, rate_hz: float = RATE_HZ) -> np.ndarray:
    """Cubic-spline positions (F, ...) from ``source_rate`` onto a uniform ``rate_hz`` grid."""
    n = positions.shape[0]
    t_new = new_times(n, source_rate, rate_hz)
    if n == 1:
        return np.repeat(positions, len(t_new), axis=0)
    if np.isclose(source_rate, rate_hz, rtol=1e-9):
        return positions.copy()
    t = np.arange(n) / source_rate
    if n < 4:  # a spline needs points; two or three frames interpolate linearly
        flat = positions.reshape(n, -1)
        out = np.stack([np.interp(t_new, t, col) for col in flat.T], axis=1)
        return out.reshape((len(t_new),) + positions.shape[1:])
    return CubicSpline(t, positions, axis=0)(t_new)


def new_times(n: int, source_rate: float, rate_hz: float = RATE_HZ) -> np.ndarray:
    duration = (n - 1) / source_rate
    count = int(np.floor(duration * rate_hz + 1e-6)) + 1
    return np.arange(count) / rate_hz


def resample_orientations(quats: np.ndarray, source_rate: float, rate_hz: float = RATE_HZ) -> np.ndarray:
    """Slerp every joint's orientation (F, J, 4 as w,x,y,z) onto the ``rate_hz`` grid.

    Vectorised over joints and frames (scipy's Slerp handles one sequence at a time
    and dominated the load time); matches Slerp between neighbouring source frames.
    """
    n = quats.shape[0]
    t_new = new_times(n, source_rate, rate_hz)
    if n == 1:
        return np.repeat(quats, len(t_new), axis=0)
    if np.isclose(source_rate, rate_hz, rtol=1e-9):
        return quats.copy()
    s = np.clip(t_new * source_rate, 0.0, n - 1.0)
    i0 = np.minimum(np.floor(s).astype(np.int64), n - 2)
    u = (s - i0)[:, None, None]
    q0, q1 = quats[i0], quats[i0 + 1]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)              # the short way round
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin = np.sin(theta)
    small = sin < 1e-6
    safe = np.where(small, 1.0, sin)
    w0 = np.where(small, 1.0 - u, np.sin((1.0 - u) * theta) / safe)
    w1 = np.where(small, u, np.sin(u * theta) / safe)
    out = w0 * q0 + w1 * q1
    return out / np.linalg.norm(out, axis=-1, keepdims=True)


def check_finite(positions: np.ndarray, *, path, what: str = "joint positions") -> None:
    bad = ~np.isfinite(positions) | (np.abs(positions) > MAX_COORDINATE_M)
    if bad.any():
        frame = int(np.argwhere(bad)[0][0])
        raise StylemotionError(
            f"{what} are not finite or absurdly large (over {MAX_COORDINATE_M:g} m) — the "
            "file holds broken numbers; re-export it from the capture software",
            path=path, where=f"frame {frame + 1}")


def finish(positions: np.ndarray, source_rate: float, *, path, orientations: np.ndarray | None = None,
           head_top: np.ndarray | None = None, extra_foot_points: np.ndarray | None = None,
           metadata: dict | None = None, rate_hz: float = RATE_HZ) -> Capture:
    """Common configuration from z-up metres at the source rate.

    positions (F, J, 3) in COMMON_JOINTS order; orientations (F, J, 4) w,x,y,z or None;
    head_top (F, 3) the top of the head for the height (defaults to the head joint).
    Turns the world about +z so the performer faces +x at the start, moves the floor
    to z = 0, resamples to ``rate_hz`` and fills the shared metadata keys.
    """
    positions = np.asarray(positions, dtype=float)
    check_finite(positions, path=path)
    if head_top is None:
        head_top = positions[:, JOINT_INDEX["head"]]
    meta = dict(metadata or {})
    mirrored, share = is_mirrored(positions)
    if mirrored:
        # A left-handed file: reflect it back through a vertical plane (y -> -y; the
        # heading is set below), so "left" is the performer's left. Its joint frames are
        # left-handed too and no rotation makes them the performer's (which plane the
        # exporter mirrored is unknown): they are dropped, the positions carry the dance.
        flip = np.array([1.0, -1.0, 1.0])
        positions = positions * flip
        head_top = head_top * flip
        if extra_foot_points is not None:
            extra_foot_points = extra_foot_points * flip
        orientations = None
        meta["mirrored"] = True
        meta.setdefault("notes", []).append(mirrored_note(share))
    yaw = facing_yaw(positions, source_rate)
    turn = Rotation.from_euler("z", -yaw)
    m = turn.as_matrix()
    positions = positions @ m.T
    head_top = head_top @ m.T
    if extra_foot_points is not None:
        extra_foot_points = extra_foot_points @ m.T
    floor = floor_height(positions, source_rate, extra_foot_points)
    positions[..., 2] -= floor
    head_top = head_top - np.array([0.0, 0.0, floor])
    if orientations is not None:
        flat = Rotation.from_quat(orientations.reshape(-1, 4), scalar_first=True)
        orientations = (turn * flat).as_quat(scalar_first=True).reshape(orientations.shape)

    height = estimate_height(positions, head_top, source_rate)
    out_pos = resample_positions(positions, source_rate, rate_hz)
    out_quat = resample_orientations(orientations, source_rate, rate_hz) if orientations is not None else None
    check_finite(out_pos, path=path)

    meta.setdefault("gaps_filled", [])
    meta.update({
        "source_frames": int(positions.shape[0]),
        "source_rate_hz": float(source_rate),
        "rate_hz": float(rate_hz),
        "height_m": round(height, 4),
        "facing_turn_deg": float(np.degrees(-yaw)),
        "floor_shift_m": float(-floor),
    })
    return Capture(positions=out_pos, rate_hz=rate_hz, joint_names=COMMON_JOINTS,
                   orientations=out_quat, metadata=meta)


def warn_height(capture: Capture, hint: str) -> None:
    """Note in the metadata when the performer is not a plausible standing height.

    A warning, not an error: a child, a stilt walker or floor work are possible, but a
    0.2 m performer is nearly always one lying down because the up axis is wrong.
    """
    height = capture.metadata["height_m"]
    low, high = PLAUSIBLE_HEIGHT_M
    if low <= height <= high:
        return
    warning = (f"the performer is {height:.2f} m tall at the most upright moment (a standing "
               f"person is {low:g} to {high:g} m): {hint}")
    capture.metadata["height_warning"] = warning
    capture.metadata.setdefault("notes", []).append(warning)


def snap_rate(rate: float) -> float:
    """Frame rates written as a rounded frame time (0.0333333) back to the whole number."""
    nearest = round(rate)
    if nearest > 0 and abs(rate - nearest) < 1e-4 * rate:
        return float(nearest)
    return float(rate)


def performer_scale(capture: Capture) -> float:
    """How much smaller than an adult the performer is: 1 for anyone whose legs (hip to
    knee to ankle, the median over the capture) are ``ADULT_LEG_M`` or longer, else their
    ratio to it. The contact and step thresholds in metres and metres per second scale by
    it, so a child's steps are found as an adult's are (a copy of an adult's dance at 0.6
    of the size once lost its steps: its feet never rose 3.5 cm)."""
    lengths = []
    for side in ("left", "right"):
        hip, knee, ankle = (capture.joint(f"{side}_{part}") for part in ("hip", "knee", "ankle"))
        lengths.append(np.nanmedian(np.linalg.norm(hip - knee, axis=1))
                       + np.nanmedian(np.linalg.norm(knee - ankle, axis=1)))
    leg = float(np.mean(lengths))
    if not np.isfinite(leg) or leg <= 0:
        return 1.0
    return min(1.0, leg / ADULT_LEG_M)
