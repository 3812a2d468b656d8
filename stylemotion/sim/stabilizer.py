"""A balance stabilizer for the physics check: capture-point feedback through the ankles.

A humanoid never plays a dance open-loop: its controller corrects the small errors
that contacts, servo lag and model mismatch add, or a long dance with single
supports tips over from an error of a few millimetres (a 1 m inverted pendulum
doubles an error every 0.2 s). HRP-4C in the thesis ran with its own stabilizer; the
physics check models the same layer, kept as simple as what every humanoid has.

Law (divergent component of motion, Englsberger / Takenaka): the capture point
xi = c + c_dot / omega (omega = sqrt(g / z_c)) obeys xi_dot = omega (xi - p), with p
the ZMP. Shifting the ZMP by dp = K (xi - xi_plan) makes the error decay at
omega (K - 1). The shift is made by the stance ankles: the ground moment of a centre
of pressure moved by dp under a normal force F is F (dp_y, -dp_x, 0); each stance foot
takes its share of that moment by load, as torques on its two ankle joints (their
axes in the world). Errors are measured relative to the stance feet (sim against
plan), so a foot that slipped a few millimetres does not pull the robot back to the
plan's absolute position. dp is clipped so the requested centre of pressure stays on
the soles; the servos' torque limits clamp the rest, as on the robot.
"""
from __future__ import annotations

import mujoco
import numpy as np

GRAVITY = 9.81
DCM_GAIN = 2.5          # K: the error decays at omega (K - 1) ~ 8 / s on TALOS
MAX_SHIFT_M = 0.04      # largest requested centre-of-pressure shift


class AnkleStabilizer:
    """Capture-point feedback for one rollout (plan known in advance)."""

    def __init__(self, model: mujoco.MjModel, info, plan: np.ndarray, rate_hz: float,
                 plan_soles: np.ndarray, gain: float | None = None):
        self.model = model
        self.info = info
        self.gain = float(DCM_GAIN if gain is None else gain)
        self.rate_hz = float(rate_hz)
        self.plan_soles = plan_soles               # (F, 2 soles, 2) xy
        scratch = mujoco.MjData(model)
        com = np.empty((len(plan), 3))
        sole_z = np.empty(len(plan))
        soles = [info.sole_geoms["left"], info.sole_geoms["right"]]
        for k, qpos in enumerate(plan):
            scratch.qpos[:] = qpos
            mujoco.mj_kinematics(model, scratch)
            mujoco.mj_comPos(model, scratch)
            com[k] = scratch.subtree_com[info.root_body]
            sole_z[k] = scratch.geom_xpos[soles, 2].min()
        com_vel = np.gradient(com, 1.0 / rate_hz, axis=0) if len(plan) > 1 else np.zeros_like(com)
        height = np.maximum(com[:, 2] - sole_z, 0.3)    # pendulum length, never degenerate
        self.omega = np.sqrt(GRAVITY / height)
        self.xi_plan = com[:, :2] + com_vel[:, :2] / self.omega[:, None]
        # Two ankle joints per foot: the hinge joints of the foot body and its parent.
        self.ankles = {side: _ankle_joints(model, body)
                       for side, body in info.foot_bodies.items()}
        column = {int(jid): col for col, jid in enumerate(
            model.actuator_trnid[info.feedforward_actuators, 0])}
        self.columns = {side: [column[j] for j in joints if j in column]
                        for side, joints in self.ankles.items()}
        self.half_sizes = np.array([model.geom_size[info.sole_geoms[s], :2]
                                    for s in ("left", "right")])

    def torques(self, data: mujoco.MjData, frame: float, loads: np.ndarray,
                sole_xy: np.ndarray) -> np.ndarray:
        """Ankle torques (one per actuated joint, feed-forward motor order) now.

        ``frame`` is the motion time in frames (fractional), ``loads`` the normal
        force on the left and right sole, ``sole_xy`` their simulated centres."""
        out = np.zeros(len(self.info.feedforward_actuators))
        total = float(loads.sum())
        if total <= 1.0:
            return out
        k0 = int(np.clip(np.floor(frame), 0, len(self.xi_plan) - 1))
        k1 = min(k0 + 1, len(self.xi_plan) - 1)
        a = float(np.clip(frame - k0, 0.0, 1.0))
        xi_plan = (1 - a) * self.xi_plan[k0] + a * self.xi_plan[k1]
        omega = (1 - a) * self.omega[k0] + a * self.omega[k1]
        soles_plan = (1 - a) * self.plan_soles[k0] + a * self.plan_soles[k1]
        share = loads / total
        anchor_sim = share @ sole_xy
        anchor_plan = share @ soles_plan

        mujoco.mj_subtreeVel(self.model, data)
        root = self.info.root_body
        xi = data.subtree_com[root, :2] + data.subtree_linvel[root, :2] / omega
        error = (xi - anchor_sim) - (xi_plan - anchor_plan)
        limit = min(MAX_SHIFT_M, float(self.half_sizes[share.argmax()].min()) * 0.8)
        shift = np.clip(self.gain * error, -limit, limit)
        moment = total * np.array([shift[1], -shift[0], 0.0])  # ground on robot
        for side_index, side in enumerate(("left", "right")):
            if share[side_index] < 0.05:
                continue
            # The ankle pushes the foot against the ground: its torque on the foot is
            # the opposite of the ground moment the foot must pass on to the body.
            for jid, col in zip(self.ankles[side], self.columns[side]):
                out[col] -= share[side_index] * float(data.xaxis[jid] @ moment)
        return out


def _ankle_joints(model, foot_body: int) -> list[int]:
    """The hinge joints nearest the foot (foot body, then up the tree), two of them."""
    joints = []
    body = int(foot_body)
    while body > 0 and len(joints) < 2:
        start, count = model.body_jntadr[body], model.body_jntnum[body]
        for jid in range(start, start + count):
            if model.jnt_type[jid] == mujoco.mjtJoint.mjJNT_HINGE:
                joints.append(int(jid))
        body = int(model.body_parentid[body])
    return joints[:2]
