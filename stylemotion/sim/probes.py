"""Probe motions for checking the simulator and the physics check itself.

Each is kinematically consistent (the left sole stays where it is; the base pose is
derived from it), so only the dynamics decide whether the robot stays up:

* ``stand``: the default posture, held.
* ``sway``: the base sways sideways while both soles stay put (leg inverse
  kinematics with pinocchio).
* ``lean``: both ankles pitch together, so the whole body tips forward about the
  ankles; past a few degrees the centre of mass leaves the support polygon.

The ankle pitch joint is found from the joint axes at the default posture (the last
joint about world y on each sole's chain), so the probes work for any biped that a
robot.toml describes.
"""
from __future__ import annotations

import numpy as np

from stylemotion.defaults import RATE_HZ
from stylemotion.errors import StylemotionError
from stylemotion.motion import RobotMotion


def _ankle_pitch(robot, side: str) -> tuple[int, float]:
    """(column in robot.joint_names, sign) of the last joint about world y on the
    ``side`` sole's chain, at the default posture."""
    import pinocchio as pin

    model, data = robot.model, robot.data
    qfull = robot.configuration(np.zeros(3), [1.0, 0.0, 0.0, 0.0], robot.default_q)
    pin.computeJointJacobians(model, data, qfull)
    joint = model.frames[model.getFrameId(robot.config["frames"][f"{side}_foot"])].parentJoint
    while joint > 1:                     # up to (not including) the free-flyer
        jac = pin.getJointJacobian(model, data, joint, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
        axis = jac[3:, model.joints[joint].idx_v]
        if abs(axis[1]) > 0.95:
            return robot.joint_names.index(model.names[joint]), float(np.sign(axis[1]))
        joint = model.parents[joint]
    raise StylemotionError(f"cannot find an ankle pitch joint on the {side} leg of {robot.name}")


def _feet_ik(robot, qfull: np.ndarray, soles: dict, iterations: int = 30) -> np.ndarray:
    """Joint angles (base kept as in ``qfull``) putting each sole frame at its target
    placement in ``soles`` (side -> pin.SE3). Damped Gauss-Newton on the joints."""
    import pinocchio as pin

    model, data = robot.model, robot.data
    frames = {side: model.getFrameId(robot.config["frames"][f"{side}_foot"]) for side in soles}
    qfull = qfull.copy()
    for _ in range(iterations):
        pin.computeJointJacobians(model, data, qfull)
        pin.updateFramePlacements(model, data)
        errors, rows = [], []
        for side, target in soles.items():
            error = pin.log6(data.oMf[frames[side]].actInv(target)).vector
            errors.append(error)
            rows.append(pin.getFrameJacobian(model, data, frames[side],
                                             pin.ReferenceFrame.LOCAL)[:, 6:])
        error = np.concatenate(errors)
        if np.max(np.abs(error)) < 1e-9:
            break
        jac = np.vstack(rows)
        step = jac.T @ np.linalg.solve(jac @ jac.T + 1e-10 * np.eye(len(error)), error)
        qfull = pin.integrate(model, qfull, np.concatenate([np.zeros(6), step]))
    return qfull[7:]


def planted(robot, q: np.ndarray, rate_hz: float = RATE_HZ, side: str = "left") -> RobotMotion:
    """A RobotMotion of joint angles ``q`` (F, N) whose base keeps the ``side`` sole
    where the first frame puts it, with the first frame standing on the floor."""
    import pinocchio as pin

    q = np.atleast_2d(np.asarray(q, float))
    frame = robot.model.getFrameId(robot.config["frames"][f"{side}_foot"])
    identity = pin.SE3.Identity()

    def sole_in_base(qk):
        robot.kinematics(robot.configuration(np.zeros(3), [1.0, 0.0, 0.0, 0.0], qk))
        return robot.data.oMf[frame].copy()

    # First frame: base upright at the standing height, sole where that puts it.
    start = sole_in_base(q[0])
    base0 = pin.SE3(np.eye(3), np.array([0.0, 0.0, robot.standing_base_height]))
    sole_world = base0 * start
    pos = np.empty((len(q), 3))
    quat = np.empty((len(q), 4))
    for k, qk in enumerate(q):
        base = sole_world * sole_in_base(qk).inverse() if k else base0 * identity
        pos[k] = base.translation
        xyzw = pin.Quaternion(base.rotation).coeffs()
        quat[k] = [xyzw[3], xyzw[0], xyzw[1], xyzw[2]]
    motion = RobotMotion(rate_hz=rate_hz, base_pos=pos, base_quat=quat,
                         joint_names=robot.joint_names, q=q)
    # Lift or lower the whole motion so the first frame's lowest sole corner is at 0.
    corners = np.vstack([robot.sole_corners(robot.configuration(pos[0], quat[0], q[0]), s)
                         for s in ("left", "right")])
    motion.base_pos[:, 2] -= corners[:, 2].min()
    return motion


def stand(robot, duration_s: float = 3.0, rate_hz: float = RATE_HZ) -> RobotMotion:
    n = int(round(duration_s * rate_hz)) + 1
    motion = planted(robot, np.tile(robot.default_q, (n, 1)), rate_hz)
    motion.metadata["probe"] = "stand"
    return motion


def sway(robot, duration_s: float = 4.0, amplitude_m: float = 0.03, period_s: float = 2.0,
         rate_hz: float = RATE_HZ) -> RobotMotion:
    """The base sways sideways by ``amplitude_m`` with both soles fixed on the floor
    (leg IK), eased in and out so it starts and ends at rest."""
    n = int(round(duration_s * rate_hz)) + 1
    t = np.arange(n) / rate_hz
    offset = amplitude_m * np.sin(np.pi * t / duration_s) ** 2 * np.sin(2 * np.pi * t / period_s)
    start = robot.default_configuration()
    robot.kinematics(start)
    soles = {side: robot.data.oMf[robot.model.getFrameId(robot.config["frames"][f"{side}_foot"])]
             .copy() for side in ("left", "right")}
    q = np.empty((n, len(robot.joint_names)))
    qk = start.copy()
    for k in range(n):
        qk[:3] = start[:3] + [0.0, offset[k], 0.0]
        qk[7:] = _feet_ik(robot, qk, soles)
        q[k] = qk[7:]
    motion = planted(robot, q, rate_hz)
    motion.metadata["probe"] = "sway"
    return motion


def lean(robot, duration_s: float = 3.0, angle_rad: float = 0.5, ramp_s: float = 1.5,
         rate_hz: float = RATE_HZ) -> RobotMotion:
    """Tip forward about the ankles by ``angle_rad`` over ``ramp_s``, then hold."""
    n = int(round(duration_s * rate_hz)) + 1
    t = np.arange(n) / rate_hz
    s = np.clip(t / ramp_s, 0.0, 1.0)
    angle = angle_rad * (3 * s ** 2 - 2 * s ** 3)
    q = np.tile(robot.default_q, (n, 1))
    for side in ("left", "right"):
        column, sign = _ankle_pitch(robot, side)
        # Positive rotation about world +y tips the body towards +x (forward), but
        # the ankle turns the foot relative to the shin: the shin turns the other way.
        q[:, column] -= sign * angle
    motion = planted(robot, q, rate_hz)
    motion.metadata["probe"] = "lean"
    return motion
