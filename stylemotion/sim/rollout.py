"""Physics check: play a RobotMotion on the simulated robot and report whether it stays up.

The joint angles of the motion become the targets of the position servos (linearly
interpolated between motion frames at the physics rate). By default the robot's
controller is modelled as a humanoid's is: the plan's inverse-dynamics torques are fed
forward to the servos (without them the stiff servos lag under load and a dance with
single supports tips over within seconds), and a balance stabilizer corrects the
capture point through the ankles (stylemotion.sim.stabilizer); both can be switched
off. The base is free: whether the robot balances is decided by the physics, not by
the motion's base trajectory.

Start state: the first frame's pose, shifted vertically so the lowest sole point
touches the floor exactly (forward kinematics, no guessed height), at rest; the robot
first holds that pose for ``settle_s`` so the contacts take the weight before the
motion begins (reported times are motion times; a fall while settling is at 0 s).

Fell: the base sank below ``fall_height_fraction`` of its starting height, or a link
other than the feet touched the floor. Foot slip: while a sole bears weight, its
horizontal drift relative to what the motion plans for it over the same stance.
ZMP: the measured centre of pressure (floor contact forces, averaged over each
motion frame) against the planned ZMP (stylemotion.balance.zmp_from_motion).
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field

import mujoco
import numpy as np

from stylemotion.errors import Cancelled, StylemotionError
from stylemotion.motion import Fault, RobotMotion
from stylemotion.sim.scene import lowest_sole_point, qpos_from_motion, scene, scene_info
from stylemotion.balance import zmp_from_motion
from stylemotion.sim.stabilizer import AnkleStabilizer

FALL_HEIGHT_FRACTION = 0.5
SETTLE_S = 0.5
STANCE_FORCE_FRACTION = 0.05   # a sole carrying 5 % of the weight is standing
SLIP_LIMIT_M = 0.02            # faults: slip, ZMP error and tracking above these
ZMP_LIMIT_M = 0.03
TRACKING_LIMIT_RAD = 0.1
MOMENT_ARMS_M = (0.02, 0.02, 0.2)  # feed-forward: lengths making sole moments cost like forces


@dataclass
class RolloutReport:
    """What the physics check measured. Times in seconds from the motion's start."""
    robot: str
    feedforward: bool
    fixed_base: bool
    stabilizer: bool
    duration_s: float
    simulated_s: float
    fell: bool
    fell_at_s: float | None
    fall_reason: str
    nominal_base_height_m: float
    min_base_height_m: float
    max_foot_slip_m: float
    zmp_rms_error_m: float
    zmp_max_error_m: float
    max_tracking_error_rad: float
    worst_tracked_joint: str
    max_torque_ratio: float = float("nan")   # planned |torque| / URDF effort limit, worst
    worst_torque_joint: str = ""
    torque_limits: bool = True
    # Per motion frame (NaN where not measured: after a fall, no contact, ...).
    times: np.ndarray = field(repr=False, default=None)
    base_height: np.ndarray = field(repr=False, default=None)
    zmp_measured: np.ndarray = field(repr=False, default=None)
    zmp_planned: np.ndarray = field(repr=False, default=None)
    tracking_error: np.ndarray = field(repr=False, default=None)
    foot_slip: np.ndarray = field(repr=False, default=None)
    qpos: np.ndarray = field(repr=False, default=None)   # (F, nq) simulated MuJoCo qpos

    def to_dict(self, series: bool = False) -> dict:
        """JSON-ready dict (NaN -> None); ``series`` adds the per-frame arrays."""
        def clean(value):
            if isinstance(value, float) and not np.isfinite(value):
                return None
            return value

        out = {
            "robot": self.robot, "feedforward": self.feedforward, "stabilizer": self.stabilizer,
            "fixed_base": self.fixed_base,
            "duration_s": self.duration_s, "simulated_s": self.simulated_s,
            "fell": self.fell, "fell_at_s": self.fell_at_s, "fall_reason": self.fall_reason,
            "nominal_base_height_m": self.nominal_base_height_m,
            "min_base_height_m": self.min_base_height_m,
            "max_foot_slip_m": self.max_foot_slip_m,
            "zmp_rms_error_m": self.zmp_rms_error_m, "zmp_max_error_m": self.zmp_max_error_m,
            "max_tracking_error_rad": self.max_tracking_error_rad,
            "worst_tracked_joint": self.worst_tracked_joint,
            "max_torque_ratio": self.max_torque_ratio,
            "worst_torque_joint": self.worst_torque_joint,
            "torque_limits": self.torque_limits,
        }
        out = {key: clean(float(v)) if isinstance(v, (float, np.floating)) else v
               for key, v in out.items()}
        if series and self.times is not None:
            for name in ("times", "base_height", "zmp_measured", "zmp_planned",
                         "tracking_error", "foot_slip"):
                values = np.asarray(getattr(self, name), float)
                out[name] = np.where(np.isfinite(values), np.round(values, 6), None).tolist()
        return out

    def faults(self, rate_hz: float) -> list[Fault]:
        """The rollout's findings as inspector faults (fixed=False: nothing was changed)."""
        found = []
        last = max(len(self.times) - 1, 0) if self.times is not None else 0
        if self.fell:
            frame = int(round((self.fell_at_s or 0.0) * rate_hz))
            found.append(Fault("fall", frame, last, "robot", self.min_base_height_m,
                               FALL_HEIGHT_FRACTION * self.nominal_base_height_m, fixed=False,
                               note=self.fall_reason))
        if np.isfinite(self.max_torque_ratio) and self.max_torque_ratio > 1.0:
            found.append(Fault("torque", 0, last, self.worst_torque_joint, self.max_torque_ratio,
                               1.0, fixed=False,
                               note="planned joint torque over the URDF effort limit"))
        for kind, series, value, bound, subject in (
                ("slip", self.foot_slip, self.max_foot_slip_m, SLIP_LIMIT_M, "feet"),
                ("zmp", None if self.zmp_measured is None else
                 np.linalg.norm(self.zmp_measured - self.zmp_planned, axis=1),
                 self.zmp_max_error_m, ZMP_LIMIT_M, "zmp"),
                ("tracking", self.tracking_error, self.max_tracking_error_rad,
                 TRACKING_LIMIT_RAD, self.worst_tracked_joint)):
            if series is None or not np.isfinite(value) or value <= bound:
                continue
            over = np.flatnonzero(np.nan_to_num(series, nan=0.0) > bound)
            found.append(Fault(kind, int(over[0]), int(over[-1]), subject, value, bound,
                               fixed=False, note="measured in the physics check"))
        return found


def _plan_derivatives(model, qpos: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(F, nv) velocities and accelerations of a qpos trajectory (central differences)."""
    n = len(qpos)
    steps = np.zeros((max(n - 1, 1), model.nv))
    for k in range(n - 1):
        mujoco.mj_differentiatePos(model, steps[k], dt, qpos[k], qpos[k + 1])
    qvel = np.zeros((n, model.nv))
    qacc = np.zeros((n, model.nv))
    if n >= 2:
        qvel[0], qvel[-1] = steps[0], steps[-1]
        qvel[1:-1] = 0.5 * (steps[:-1] + steps[1:])
    if n >= 3:
        qacc[1:-1] = (steps[1:] - steps[:-1]) / dt
        qacc[0], qacc[-1] = qacc[1], qacc[-2]
    return qvel, qacc


def rollout(motion: RobotMotion, robot, feedforward: bool = True, *, fixed_base: bool = False,
            stabilizer: bool = True, torque_limits: bool = True, settle_s: float = SETTLE_S,
            fall_height_fraction: float = FALL_HEIGHT_FRACTION,
            stop_on_fall: bool = True, push: tuple | None = None,
            progress=None) -> RolloutReport:
    """Simulate ``motion`` on ``robot`` (a stylemotion.robot.RobotModel) and report.

    ``feedforward`` adds the planned motion's inverse-dynamics joint torques to the
    servos (see :func:`_feedforward`); ``stabilizer`` adds the robot's balance layer
    (stylemotion.sim.stabilizer: capture-point feedback through the ankles).
    ``push`` = (start_s, duration_s, (fx, fy, fz) newtons) pushes the base's centre of
    mass during the motion: a robustness probe. ``progress(done_s, total_s)`` may
    return False to cancel (stylemotion.errors.Cancelled)."""
    if motion.n_frames < 2:
        raise StylemotionError("the physics check needs a motion of at least two frames")
    model = scene(robot, fixed_base=fixed_base)
    info = scene_info(model)
    effort = model.jnt_actfrcrange[model.actuator_trnid[info.servo_actuators, 0], 1].copy()
    if not torque_limits:
        model.jnt_actfrclimited[:] = 0
    data = mujoco.MjData(model)
    dt_sim = model.opt.timestep
    rate = motion.rate_hz

    # The plan in MuJoCo coordinates, lowered or raised so the first frame stands on
    # the floor exactly.
    plan = qpos_from_motion(model, motion)
    planned = motion
    if not info.fixed_base:
        data.qpos[:] = plan[0]
        mujoco.mj_kinematics(model, data)
        lift = lowest_sole_point(model, data)
        plan[:, 2] -= lift
        # the planned ZMP is the shifted plan's (the one played): the unshifted motion's
        # depends on how high the file holds the robot (a base_z 0.3 m too low changed
        # the ZMP error by 5 mm, 5 m too low by 234 mm, the simulation being the same)
        base_pos = motion.base_pos.copy()
        base_pos[:, 2] -= lift
        planned = RobotMotion(motion.rate_hz, base_pos, motion.base_quat, motion.joint_names,
                              motion.q, list(motion.faults), dict(motion.metadata))
    targets = plan[:, info.qpos_adr]
    plan_qvel, plan_qacc = _plan_derivatives(model, plan, motion.dt)

    # Planned sole positions, for slip relative to the plan.
    sole_ids = [info.sole_geoms["left"], info.sole_geoms["right"]]
    plan_soles = np.empty((motion.n_frames, 2, 2))
    scratch = mujoco.MjData(model)
    for k in range(motion.n_frames):
        scratch.qpos[:] = plan[k]
        mujoco.mj_kinematics(model, scratch)
        plan_soles[k] = scratch.geom_xpos[sole_ids, :2]
    zmp_plan = (np.full((motion.n_frames, 2), np.nan) if info.fixed_base
                else zmp_from_motion(planned, robot))

    servos, motors = info.servo_actuators, info.feedforward_actuators
    lo = model.actuator_ctrlrange[servos, 0]
    hi = model.actuator_ctrlrange[servos, 1]
    limited = model.actuator_ctrllimited[servos].astype(bool)
    weight = float(mujoco.mj_getTotalmass(model) * -model.opt.gravity[2])
    stance_force = STANCE_FORCE_FRACTION * weight
    is_foot = np.zeros(model.nbody, bool)
    is_foot[[info.foot_bodies["left"], info.foot_bodies["right"]]] = True
    floor = info.floor_geom
    n = motion.n_frames
    nominal = float(plan[0, 2]) if not info.fixed_base else info.nominal_base_height

    def set_ctrl(target):
        data.ctrl[servos] = np.where(limited, np.clip(target, lo, hi), target)

    def fall_check() -> str:
        _, _, _, bad_body = _floor_contacts(model, data, floor, sole_ids, is_foot)
        if bad_body >= 0:
            return f"{model.body(bad_body).name} touched the floor"
        if not info.fixed_base and data.qpos[2] < fall_height_fraction * nominal:
            return (f"the base sank to {data.qpos[2]:.3f} m, below "
                    f"{fall_height_fraction:.0%} of its {nominal:.3f} m start height")
        return ""

    # Start: first pose, at rest; hold it while the contacts take the weight. With the
    # feed-forward on, the controller holds it as it will run the motion: with the
    # static torques of that pose (otherwise soft servos sag while settling and spring
    # back when the feed-forward starts: G1's stand probe began with a 7 cm ZMP kick).
    data.qpos[:] = plan[0]
    data.qvel[:] = 0.0
    set_ctrl(targets[0])
    if feedforward:
        rest = np.zeros((1, model.nv))
        data.ctrl[info.feedforward_actuators] = _feedforward(model, info, plan[:1], rest, rest)[0]
    fell_at, reason = None, ""
    settle_steps = int(round(settle_s / dt_sim))
    for _ in range(max(settle_steps // 4, 1) if settle_steps else 0):
        mujoco.mj_step(model, data, nstep=4)
        reason = fall_check()
        if reason:
            fell_at, reason = 0.0, reason + " while settling into the first pose"
            break

    base_height = np.full(n, np.nan)
    qpos_series = np.full((n, model.nq), np.nan)
    qpos_series[0] = data.qpos
    tracking = np.full(n, np.nan)
    slip_series = np.full(n, np.nan)
    zmp_meas = np.full((n, 2), np.nan)
    worst_joint_err = np.zeros(len(info.joint_names))
    anchors = [None, None]         # (sim xy, plan xy) at touchdown, per foot
    min_height = float(data.qpos[2]) if not info.fixed_base else nominal
    # No compensation of the servo's damping (kv qdot_plan): with both soles planted
    # it fights the closed leg chain and doubled the tracking error of the sway probe.
    planned_torque = _feedforward(model, info, plan, plan_qvel, plan_qacc)
    ff_torque = planned_torque if feedforward else None
    torque_ratio = np.abs(planned_torque) / np.where(effort > 0, effort, np.inf)
    balance = (AnkleStabilizer(model, info, plan, rate, plan_soles)
               if stabilizer and not info.fixed_base else None)
    ff_now = np.zeros(len(motors))
    steps_done = 0
    last_frame = 0
    # Measurements once per motion frame; servo targets move at every physics step.
    for k in range(1, n if fell_at is None else 1):
        ff_now[:] = ff_torque[k - 1] if feedforward else 0.0
        data.ctrl[motors] = ff_now              # clamped with the servo at the joint
        end_step = int(round(k / rate / dt_sim))
        force_sum, moment_sum, force_steps = 0.0, np.zeros(2), 0
        frame_steps = end_step - steps_done
        while steps_done < end_step:
            alpha = steps_done * dt_sim * rate - (k - 1)
            set_ctrl((1 - alpha) * targets[k - 1] + alpha * targets[k])
            if push is not None:
                now = steps_done * dt_sim
                pushing = push[0] <= now < push[0] + push[1]
                data.xfrc_applied[info.root_body, :3] = push[2] if pushing else 0.0
            if not info.fixed_base:
                step_cop, step_force, step_loads, _ = _floor_contacts(
                    model, data, floor, sole_ids, is_foot)
                if step_force > 0 and np.isfinite(step_cop).all():
                    force_sum += step_force
                    moment_sum += step_force * step_cop
                    force_steps += 1
                if balance is not None:
                    data.ctrl[motors] = ff_now + balance.torques(
                        data, k - 1 + alpha, step_loads, data.geom_xpos[sole_ids, :2])
            mujoco.mj_step(model, data)
            steps_done += 1
        last_frame = k
        qpos_series[k] = data.qpos

        joint_err = np.abs(data.qpos[info.qpos_adr] - targets[k])
        np.maximum(worst_joint_err, joint_err, out=worst_joint_err)
        tracking[k] = joint_err.max() if len(joint_err) else 0.0
        cop, total, loads, bad_body = _floor_contacts(model, data, floor, sole_ids, is_foot)
        if not info.fixed_base:
            z = float(data.qpos[2])
            base_height[k] = z
            min_height = min(min_height, z)
            # Measured ZMP: the centre of pressure averaged over the frame's physics
            # steps (force-weighted), as a force plate sampled at the motion rate sees it.
            if force_steps and force_sum / max(frame_steps, 1) > stance_force:
                zmp_meas[k] = moment_sum / force_sum
            soles_xy = data.geom_xpos[sole_ids, :2]
            slip_now = 0.0
            for side in (0, 1):       # slip: per foot while it bears weight
                if loads[side] > stance_force:
                    if anchors[side] is None:
                        anchors[side] = (soles_xy[side].copy(), plan_soles[k, side].copy())
                    drift = ((soles_xy[side] - anchors[side][0])
                             - (plan_soles[k, side] - anchors[side][1]))
                    slip_now = max(slip_now, float(np.hypot(drift[0], drift[1])))
                else:
                    anchors[side] = None
            slip_series[k] = slip_now
        if fell_at is None:
            if bad_body >= 0:
                reason = f"{model.body(bad_body).name} touched the floor"
            elif not info.fixed_base and data.qpos[2] < fall_height_fraction * nominal:
                reason = (f"the base sank to {data.qpos[2]:.3f} m, below "
                          f"{fall_height_fraction:.0%} of its {nominal:.3f} m start height")
            if reason:
                fell_at = round(k / rate, 6)
                if stop_on_fall:
                    break
        if progress is not None and k % 120 == 0 and progress(k / rate, motion.duration_s) is False:
            raise Cancelled("physics check cancelled")
    max_slip = float(np.nanmax(slip_series)) if np.isfinite(slip_series).any() else 0.0

    err = np.linalg.norm(zmp_meas - zmp_plan, axis=1)
    valid = np.isfinite(err)
    worst = int(np.argmax(worst_joint_err)) if len(worst_joint_err) else 0
    worst_torque = int(np.argmax(torque_ratio.max(0))) if torque_ratio.size else 0
    return RolloutReport(
        robot=str(robot.name), feedforward=bool(feedforward), fixed_base=info.fixed_base,
        stabilizer=balance is not None,
        duration_s=motion.duration_s, simulated_s=last_frame / rate,
        fell=fell_at is not None, fell_at_s=fell_at, fall_reason=reason,
        nominal_base_height_m=nominal, min_base_height_m=min_height,
        max_foot_slip_m=max_slip,
        zmp_rms_error_m=float(np.sqrt(np.mean(err[valid] ** 2))) if valid.any() else float("nan"),
        zmp_max_error_m=float(err[valid].max()) if valid.any() else float("nan"),
        max_tracking_error_rad=float(worst_joint_err.max()) if len(worst_joint_err) else 0.0,
        worst_tracked_joint=info.joint_names[worst] if info.joint_names else "",
        max_torque_ratio=float(torque_ratio.max()) if torque_ratio.size else 0.0,
        worst_torque_joint=info.joint_names[worst_torque] if info.joint_names else "",
        torque_limits=bool(torque_limits),
        times=motion.times, base_height=base_height, zmp_measured=zmp_meas,
        zmp_planned=zmp_plan, tracking_error=tracking, foot_slip=slip_series,
        qpos=qpos_series)


def _feedforward(model, info, plan, plan_qvel, plan_qacc,
                 contact_height_m: float = 0.005) -> np.ndarray:
    """(F, nu) joint torques of the planned motion: inverse dynamics without contacts
    (mj_inverse), minus the joint-space effect of the contact wrenches that supply
    the base's share, spread over the soles that the plan puts on the floor
    (minimum-norm wrenches at the sole centres; one sole: its wrench is exact).

    Computed on the plan, not the simulated state: feeding back measured contact
    forces makes an algebraic loop, and mj_inverse with contacts derives stiff
    soft-contact forces from the acceleration, which is ill-conditioned."""
    free_model = copy.deepcopy(model)
    free_model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    data = mujoco.MjData(free_model)
    dof = info.dof_adr
    out = np.zeros((len(plan), len(dof)))
    jacp = np.zeros((3, model.nv))
    jacr = np.zeros((3, model.nv))
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    for k in range(len(plan)):
        data.qpos[:], data.qvel[:], data.qacc[:] = plan[k], plan_qvel[k], plan_qacc[k]
        mujoco.mj_inverse(free_model, data)
        needed = data.qfrc_inverse.copy()
        if not info.fixed_base:
            rows = []
            for gid in info.sole_geoms.values():
                rot = data.geom_xmat[gid].reshape(3, 3)
                corners = data.geom_xpos[gid] + (signs * model.geom_size[gid]) @ rot.T
                if corners[:, 2].min() > contact_height_m:
                    continue
                mujoco.mj_jac(free_model, data, jacp, jacr, data.geom_xpos[gid],
                              int(model.geom_bodyid[gid]))
                rows.append(np.vstack([jacp, jacr]))
            if rows:
                jac = np.vstack(rows)                  # (6 s, nv): wrenches -> qfrc
                base = jac[:, :6].T                    # their effect on the free joint
                # Weighted minimum norm: tilting sole moments cost as much as forces
                # 2 cm away (the load is shared by the lever rule, each centre of
                # pressure stays near its sole's middle); yaw moments (sole friction)
                # as forces 20 cm away, so a twist does not become opposed shear.
                inv_w = np.tile(np.r_[np.ones(3), np.array(MOMENT_ARMS_M) ** 2], len(rows))
                gram = (base * inv_w) @ base.T
                wrench = inv_w * (base.T @ np.linalg.lstsq(gram, needed[:6], rcond=None)[0])
                needed -= jac.T @ wrench
        out[k] = needed[dof]
    return out


def _floor_contacts(model, data, floor: int, sole_ids: list[int], is_foot: np.ndarray):
    """One pass over the floor contacts of the current state.

    Returns (centre of pressure (2,), total normal force, normal force per sole (2,),
    id of a non-foot body touching the floor or -1). Normal forces are the first
    efc_force entries of each contact (elliptic cones)."""
    loads = np.zeros(2)
    ncon = data.ncon
    if not ncon:
        return np.full(2, np.nan), 0.0, loads, -1
    pairs = data.contact.geom[:ncon]
    on_floor = (pairs[:, 0] == floor) | (pairs[:, 1] == floor)
    if not on_floor.any():
        return np.full(2, np.nan), 0.0, loads, -1
    other = np.where(pairs[:, 0] == floor, pairs[:, 1], pairs[:, 0])[on_floor]
    bodies = model.geom_bodyid[other]
    intruders = bodies[~is_foot[bodies]]
    address = data.contact.efc_address[:ncon][on_floor]
    normal = np.where(address >= 0, data.efc_force[np.maximum(address, 0)], 0.0)
    total = float(normal.sum())
    loads[0] = normal[other == sole_ids[0]].sum()
    loads[1] = normal[other == sole_ids[1]].sum()
    if total <= 1.0:
        cop = np.full(2, np.nan)
    else:
        cop = (normal[:, None] * data.contact.pos[:ncon][on_floor, :2]).sum(0) / total
    return cop, total, loads, int(intruders[0]) if len(intruders) else -1
