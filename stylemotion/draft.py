"""A draft of a tempo edit: a finished motion re-timed to a new tempo in about a
millisecond, to show while temporal scaling computes the real result.

The draft is a pure time re-sampling: every output frame of the new timing maps back
to source time through the new keypose-anchored warp and forward to the shown motion's
time through its own warp, and takes the pose found there. It keeps the finished
motion's shape (its steps, squats and refinements) at the new timing; it has not been
inspected, so nothing about its limits, balance or collisions is known. Callers must
say it is a draft (the app greys its fault markers and marks the preview).

    retime(motion, from_warp, to_warp) -> RobotMotion
    retimed_frames(rate_hz, to_warp) -> int     (its frame count, without re-timing)
"""
from __future__ import annotations

import numpy as np

from stylemotion.motion import RobotMotion


def retimed_frames(rate_hz: float, to_warp) -> int:
    """The number of frames ``retime`` gives at ``rate_hz`` for ``to_warp`` (its
    duration is ``(n - 1) / rate_hz``), known before the re-timing is done."""
    return int(np.floor(float(to_warp.duration_out) * float(rate_hz) + 1e-9)) + 1


def retime(motion: RobotMotion, from_warp, to_warp) -> RobotMotion:
    """``motion`` (timed by ``from_warp``, a stylemotion.temporal.TimeWarp source ->
    output) re-timed by ``to_warp``, on the same frame rate. Joint angles and the base
    position are interpolated linearly between the two nearest frames; the base
    orientation by normalised linear interpolation of the quaternions (adjacent frames
    at 120 Hz differ by a few degrees, where that equals slerp to display accuracy)."""
    rate = float(motion.rate_hz)
    n_out = retimed_frames(rate, to_warp)
    times = np.arange(n_out) / rate
    src = np.asarray(to_warp.to_src(times), float)
    old = np.asarray(from_warp.to_out(src), float)
    position = np.clip(old * rate, 0.0, max(motion.n_frames - 1, 0))
    i0 = np.minimum(np.floor(position).astype(int), max(motion.n_frames - 2, 0))
    i1 = np.minimum(i0 + 1, motion.n_frames - 1)
    f = (position - i0)[:, None]

    def lerp(a):
        return a[i0] * (1.0 - f) + a[i1] * f

    q0, q1 = motion.base_quat[i0], motion.base_quat[i1]
    # the shorter way round: q and -q are the same orientation
    q1 = np.where((np.sum(q0 * q1, axis=1) < 0)[:, None], -q1, q1)
    quat = q0 * (1.0 - f) + q1 * f
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    metadata = {"draft": True, "robot": motion.metadata.get("robot")}
    contact = motion.metadata.get("contact")
    if contact is not None:         # contacts at the nearest frame: the support polygon
        nearest = np.where(f[:, 0] < 0.5, i0, i1)
        metadata["contact"] = np.asarray(contact)[nearest]
    return RobotMotion(rate_hz=rate, base_pos=lerp(motion.base_pos), base_quat=quat,
                       joint_names=motion.joint_names, q=lerp(motion.q), metadata=metadata)
