"""Figures of a retargeted motion: tracking errors, stance-foot slip, floor clearance,
angle and speed ratios — for the report, the tests and the fault notes."""
from __future__ import annotations

import numpy as np

from stylemotion.motion import RobotMotion
from stylemotion.robot.limits import AngleLimit, SpeedLimit


def frame_tracks(motion: RobotMotion, robot, frames) -> tuple[np.ndarray, np.ndarray]:
    """World positions (K,F,3) and rotations (K,F,3,3) of ``frames`` over the motion, by
    batched kinematics: pinocchio frame by frame took 0.29 s CPU of the 63 s dance's
    retargeting (11 frames tracked), this 0.06 s, the same placements to 1e-12 m
    (tests/test_retarget.py)."""
    from stylemotion.faults import batch_kinematics
    from stylemotion.temporal.kinematics import quat_to_matrix
    robot.check_joint_names(motion.joint_names)
    kin = batch_kinematics(robot)
    R, p = kin.joint_poses(motion.base_pos, quat_to_matrix(motion.base_quat), motion.q,
                           joints=sorted({kin.frame(f)[0] for f in frames}))
    pos = np.empty((len(frames), motion.n_frames, 3))
    rot = np.empty((len(frames), motion.n_frames, 3, 3))
    for i, f in enumerate(frames):
        rot[i], pos[i] = kin.frame_poses(R, p, f)
    return pos, rot


def _angle(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    """Rotation angle between (F,3,3) rotation sequences."""
    trace = np.einsum("fij,fij->f", Ra, Rb)
    return np.arccos(np.clip(0.5 * (trace - 1.0), -1.0, 1.0))


def tracking_errors(motion: RobotMotion, robot, targets) -> dict[str, dict]:
    """Per task: position error (F,) in metres and orientation error (F,) in radians."""
    frames = sorted({t.frame for t in targets.tasks} |
                    {t.relative_to for t in targets.tasks if t.relative_to})
    pos, rot = frame_tracks(motion, robot, frames)
    index = {f: i for i, f in enumerate(frames)}
    out = {}
    for t in targets.tasks:
        p = pos[index[t.frame]]
        if t.relative_to:
            p = p - pos[index[t.relative_to]]
        entry = {"kind": t.kind, "frame": t.frame}
        if np.any(t.weight_pos > 0):
            # Only the weighted axes count (the pelvis' height is tracked, its x/y loosely).
            diff = (t.pos - p) * (t.weight_pos > 0)
            entry["position"] = np.linalg.norm(diff, axis=1)
            entry["position_vector"] = diff
        if t.weight_rot > 0 and t.rot is not None:
            entry["orientation"] = _angle(t.rot, rot[index[t.frame]])
        out[t.name] = entry
    return out


def contact_slip(motion: RobotMotion, robot, contacts: dict[str, np.ndarray]) -> dict[str, float]:
    """Largest horizontal sole speed (m/s) between consecutive frames of one contact."""
    frames = [robot.role_frame(f"{s}_foot") for s in ("left", "right")]
    pos, _ = frame_tracks(motion, robot, frames)
    out = {}
    for i, side in enumerate(("left", "right")):
        c = np.asarray(contacts[side], dtype=bool)
        both = c[1:] & c[:-1]
        speed = np.linalg.norm(np.diff(pos[i, :, :2], axis=0), axis=1) * motion.rate_hz
        out[side] = float(speed[both].max()) if both.any() else 0.0
    return out


def sole_slide(motion: RobotMotion, robot) -> dict[str, float]:
    """Per foot, the fastest a sole moves from one frame to the next with every corner
    within 5 mm of the floor in both (faults.sole_slide): a slide to a check of the file
    alone, whatever the capture's contacts say."""
    from stylemotion.faults import sole_slides
    return {side: float(v.max()) for side, v in sole_slides(motion, robot).items()}


def lowest_sole_point(motion: RobotMotion, robot) -> float:
    """The lowest z (m) any sole corner reaches over the motion."""
    frames = [robot.role_frame(f"{s}_foot") for s in ("left", "right")]
    pos, rot = frame_tracks(motion, robot, frames)
    z = np.einsum("kfij,cj->kfci", rot, robot.sole_corners_local)[..., 2] + pos[:, :, None, 2]
    return float(z.min())


def limit_ratios(motion: RobotMotion, robot) -> dict:
    angle = AngleLimit().ratio(motion, robot)
    speed = SpeedLimit().ratio(motion, robot)
    ja, js = np.unravel_index(angle.argmax(), angle.shape), np.unravel_index(speed.argmax(),
                                                                              speed.shape)
    return {"max_angle_ratio": float(angle.max()), "max_angle_joint": robot.joint_names[ja[1]],
            "max_angle_time_s": ja[0] / motion.rate_hz,
            "max_speed_ratio": float(speed.max()), "max_speed_joint": robot.joint_names[js[1]],
            "max_speed_time_s": js[0] / motion.rate_hz}
