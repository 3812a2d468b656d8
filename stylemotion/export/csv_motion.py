"""The CSV motion contract (fixed; later formats add to it, this one does not change).

Header: time,base_x,base_y,base_z,base_qw,base_qx,base_qy,base_qz, then one column per
actuated URDF joint named exactly as in the URDF. SI units, radians, z-up world,
uniform time step (default 120 Hz). The time column may start later than 0 s (a cut
from a longer take): read_csv keeps its first time as metadata["time_offset_s"].
"""
from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

from stylemotion.errors import StylemotionError
from stylemotion.export.atomic import atomic_write
from stylemotion.motion import RobotMotion

BASE_COLUMNS = ("time", "base_x", "base_y", "base_z", "base_qw", "base_qx", "base_qy", "base_qz")
# a base quaternion further than this from unit norm is refused, not normalised: it is a
# column mix-up or another convention, not rounding (float32 writers stay within 1e-6)
QUAT_NORM_TOLERANCE = 1e-3


# Export rates a robot stack takes: from a 1 Hz key-frame list to a 2 kHz servo loop
# (1e7 Hz asked for 24 GB and was killed).
MIN_RATE_HZ, MAX_RATE_HZ = 1.0, 2000.0


def check_rate(rate_hz, what: str = "the export rate") -> float | None:
    """``rate_hz`` as a float, or None; StylemotionError outside MIN_RATE_HZ..MAX_RATE_HZ."""
    if rate_hz is None:
        return None
    try:
        rate = float(rate_hz)
    except (TypeError, ValueError):
        rate = float("nan")
    if not MIN_RATE_HZ <= rate <= MAX_RATE_HZ:
        raise StylemotionError(f"{what} must be between {MIN_RATE_HZ:g} and {MAX_RATE_HZ:g} Hz, "
                               f"not {rate_hz}")
    return rate


def resample(motion: RobotMotion, rate_hz: float) -> RobotMotion:
    """The motion on another uniform time base (a cubic spline through the frames in
    joints, position and the quaternion's components, then normalised)."""
    if abs(rate_hz - motion.rate_hz) < 1e-9:
        return motion
    check_rate(rate_hz)
    t_src = motion.times
    n_out = int(np.floor(motion.duration_s * rate_hz + 1e-9)) + 1
    if n_out < 2 <= motion.n_frames:
        # a one-row file every reader (ours too) refuses
        raise StylemotionError(
            f"at {rate_hz:g} Hz the {motion.duration_s:.3g} s motion has one frame; a motion "
            f"needs at least two: export at {1.0 / motion.duration_s:.3g} Hz or more")
    t = np.arange(n_out) / rate_hz

    def interp(values):
        if len(t_src) < 4:
            return np.stack([np.interp(t, t_src, values[:, k])
                             for k in range(values.shape[1])], 1)
        # A cubic spline through the frames (scipy's, not-a-knot): its acceleration is
        # continuous. Linear interpolation made the velocity piecewise constant, so a
        # 500 or 1000 Hz file's accelerations were impulses at every source frame and
        # the ZMP of the exported motion left the soles (TALOS's sample at 1000 Hz:
        # 30 cm out in 12 % of the frames).
        return CubicSpline(t_src, values, axis=0)(np.clip(t, t_src[0], t_src[-1]))

    quat = motion.base_quat.copy()
    # Keep consecutive quaternions in one hemisphere before interpolating.
    flips = np.cumprod(np.where(np.sum(quat[1:] * quat[:-1], axis=1) < 0, -1.0, 1.0))
    quat[1:] *= flips[:, None]
    quat = interp(quat)
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    return RobotMotion(rate_hz=rate_hz, base_pos=interp(motion.base_pos), base_quat=quat,
                       joint_names=motion.joint_names, q=interp(motion.q),
                       faults=list(motion.faults), metadata=dict(motion.metadata))


def write_csv(motion: RobotMotion, path, rate_hz: float | None = None) -> Path:
    """Write the CSV contract atomically; ``rate_hz`` resamples (default: the motion's)."""
    if rate_hz is not None:
        motion = resample(motion, rate_hz)
    path = Path(path)
    # a motion read from a file that started later than 0 s is written with its times
    offset = float(motion.metadata.get("time_offset_s", 0.0) or 0.0)
    table = np.column_stack([motion.times + offset, motion.base_pos, motion.base_quat,
                             motion.q])
    header = ",".join(BASE_COLUMNS + motion.joint_names)
    with atomic_write(path, "w", newline="\n") as handle:
        handle.write(header + "\n")
        # 9 significant digits keep radians to 1e-8 and metres to 1e-8 m; time to the
        # nanosecond at any length (9 significant digits rounded it to 1e-5 s past
        # 1000 s and the file no longer read back as a uniform time base)
        np.savetxt(handle, table, delimiter=",",
                   fmt=["%.9f"] + ["%.9g"] * (table.shape[1] - 1))
    return path


# Frame times written by other tools are often rounded (to the millisecond: 6 % of a
# 120 Hz frame); a time base is uniform when every frame is within this fraction of a
# frame of an evenly spaced grid (a dropped frame is a whole frame off).
TIME_JITTER_FRAMES = 0.1
# ... plus, in a time column written to the millisecond (every time a whole number of
# ms), half a millisecond of rounding, which at 240, 400 or 480 Hz is 0.12-0.24 of a
# frame; capped at this fraction of a frame so that a dropped frame (half a frame off
# the fitted grid in a long file) is still refused at rates near 1000 Hz.
TIME_ROUNDING_S = 0.5e-3
TIME_ROUNDING_MAX_FRAMES = 0.25
# a rate this close (relative) to a bound is the bound: 1 / 1.0 s fitted through 20
# frames gives 0.9999999999999998 Hz
RATE_BOUND_TOLERANCE = 1e-9


def _time_tolerance_frames(times: np.ndarray, step: float) -> float:
    """How far (in frames of ``step`` seconds) a row may lie off the fitted grid."""
    ms = times * 1000.0
    if np.all(np.abs(ms - np.round(ms)) < 1e-6 * np.maximum(1.0, np.abs(ms))):
        return TIME_JITTER_FRAMES + min(TIME_ROUNDING_S / step, TIME_ROUNDING_MAX_FRAMES)
    return TIME_JITTER_FRAMES


def _uniform_rate(times: np.ndarray, path) -> float:
    """The rate (Hz) of an increasing, evenly spaced time column (a line fitted through
    it; when the grid of the nearest whole number of Hz fits the rows as well, that
    number), else StylemotionError. The column may start at any time."""
    dt = np.diff(times)
    if np.any(dt <= 0):
        bad = int(np.flatnonzero(dt <= 0)[0])
        raise StylemotionError(f"the time column does not increase ({times[bad + 1]:g} s after "
                               f"{times[bad]:g} s)", path=path, where=f"line {bad + 3}")
    k = np.arange(len(times), dtype=float)
    step, start = np.polyfit(k, times, 1)
    tolerance = _time_tolerance_frames(times, step)
    off = np.abs(times - (start + step * k)) / step
    if off.max() > tolerance:
        bad = int(np.argmax(off))
        raise StylemotionError(
            f"the frames are not evenly spaced in time: the row at {times[bad]:g} s is "
            f"{off[bad]:.2f} of a frame off a uniform {1.0 / step:.6g} Hz time base (a dropped "
            "or repeated frame?); resample the motion to a uniform rate", path=path,
            where=f"line {bad + 2}")
    rate = 1.0 / float(step)
    whole = float(round(rate))
    if whole > 0 and abs(rate - whole) < 1e-3 * rate:
        # times rounded to the millisecond fit 239.9993 Hz; the 240 Hz grid fits them too
        grid = k / whole
        resid = times - grid
        resid -= (resid.max() + resid.min()) / 2
        if abs(rate - whole) < 1e-6 * rate or np.abs(resid).max() * whole <= tolerance:
            rate = whole
        else:
            rate = round(rate, 6)
    else:
        rate = round(rate, 6)
    lo, hi = MIN_RATE_HZ * (1 - RATE_BOUND_TOLERANCE), MAX_RATE_HZ * (1 + RATE_BOUND_TOLERANCE)
    if not lo <= rate <= hi:
        raise StylemotionError(f"the time column gives {rate:.4g} frames per second, outside "
                               f"{MIN_RATE_HZ:g}-{MAX_RATE_HZ:g} Hz: is the time in seconds?",
                               path=path)
    return float(min(max(rate, MIN_RATE_HZ), MAX_RATE_HZ))


def read_csv(path) -> RobotMotion:
    """Read a CSV motion file and check it against the contract."""
    path = Path(path)
    try:
        # utf-8-sig: a spreadsheet's export starts with a byte-order mark
        with open(path, encoding="utf-8-sig") as handle:
            header = handle.readline().strip().split(",")
    except UnicodeDecodeError:
        raise StylemotionError("not a text file: a motion CSV is text, a header row of column "
                               "names and a row of numbers per frame", path=path) from None
    except OSError as error:
        raise StylemotionError(f"cannot read the motion file: {error}", path=path) from error
    if tuple(header[:len(BASE_COLUMNS)]) != BASE_COLUMNS:
        raise StylemotionError(
            "not a Stylemotion motion CSV: the header must start with " + ",".join(BASE_COLUMNS),
            path=path, where="line 1")
    names = header[len(BASE_COLUMNS):]
    repeated = sorted({n for n in names if names.count(n) > 1})
    if repeated:
        raise StylemotionError(f"joint column(s) named twice: {', '.join(repeated[:5])}",
                               path=path, where="line 1")
    try:
        with warnings.catch_warnings():
            # a header with no rows: said below, not as numpy's warning
            warnings.simplefilter("ignore", UserWarning)
            table = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    except ValueError as error:
        # numpy's own advice (usecols, ...) means nothing to the person reading this
        detail = str(error).split(";")[0]
        raise StylemotionError(f"a row is not a list of numbers ({detail})", path=path) from None
    if len(table) < 2:
        raise StylemotionError(f"the motion has {len(table)} frame(s); it needs at least two",
                               path=path)
    if table.shape[1] != len(header):
        raise StylemotionError(f"the rows have {table.shape[1]} columns, the header "
                               f"{len(header)}", path=path)
    if not np.all(np.isfinite(table)):
        bad = int(np.argwhere(~np.isfinite(table))[0, 0])
        raise StylemotionError("non-finite value", path=path, where=f"line {bad + 2}")
    norm = np.linalg.norm(table[:, 4:8], axis=1)
    off = np.flatnonzero(np.abs(norm - 1.0) > QUAT_NORM_TOLERANCE)
    if len(off):
        raise StylemotionError(
            f"the base quaternion (base_qw..base_qz) is not a unit quaternion (norm "
            f"{norm[off[0]]:.4g}; {len(off)} row(s)): write w, x, y, z of a rotation",
            path=path, where=f"line {off[0] + 2}")
    rate = _uniform_rate(table[:, 0], path)
    _check_base_units(table[:, 1:4], rate, path)
    # a file cut from a longer take starts later than 0 s: its first time is kept (the
    # motion's own times run from 0; render's --time takes the file's)
    offset = float(table[0, 0])
    metadata = {"time_offset_s": offset} if offset != 0.0 else {}
    return RobotMotion(rate_hz=rate, base_pos=table[:, 1:4],
                       base_quat=table[:, 4:8], joint_names=tuple(header[8:]), q=table[:, 8:],
                       metadata=metadata)


# A humanoid's base (its pelvis) stands about 1 m above the floor and moves at a few
# m/s at most (a sprint is 10 m/s); a base above MAX_BASE_HEIGHT_M, or faster than
# MAX_BASE_SPEED_MS over a tenth of the motion (a glitch of a frame or two in a
# retargeted capture reached 16 m/s), is in millimetres or centimetres (1053 "m" high,
# 490 "m/s": played, the simulation blamed the motion's balance for a 21 km foot slip).
MAX_BASE_HEIGHT_M = 10.0
MAX_BASE_SPEED_MS = 20.0
BASE_SPEED_PERCENTILE = 90.0


def _check_base_units(base_pos: np.ndarray, rate_hz: float, path) -> None:
    """StylemotionError when the base position cannot be in metres."""
    height = np.abs(base_pos[:, 2])
    speed = np.linalg.norm(np.diff(base_pos, axis=0), axis=1) * rate_hz
    unit = ("the base position (base_x, base_y, base_z) looks like millimetres or "
            "centimetres, not metres")
    if height.max() > MAX_BASE_HEIGHT_M:
        row = int(np.argmax(height))
        raise StylemotionError(
            f"{unit}: base_z is {base_pos[row, 2]:.4g} (a humanoid's base stands about 1 m "
            f"high; more than {MAX_BASE_HEIGHT_M:g} m is not a robot on the floor); write "
            "the base position in metres", path=path, where=f"line {row + 2}")
    if len(speed) and np.percentile(speed, BASE_SPEED_PERCENTILE) > MAX_BASE_SPEED_MS:
        row = int(np.argmax(speed))
        raise StylemotionError(
            f"{unit}: the base moves faster than {MAX_BASE_SPEED_MS:g} m/s over "
            f"{100 - BASE_SPEED_PERCENTILE:g} % of the motion or more (up to {speed[row]:.4g} "
            "m/s); write the base position in metres, at the rate the time column gives",
            path=path, where=f"line {row + 3}")
