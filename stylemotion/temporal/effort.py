"""Upper-body gravity torques inside the robot's effort limits (beyond the thesis).

The thesis bounds angles and speeds (HRP-4C's margins). A dance can respect both and
still ask a motor for more torque than it has: TALOS's shoulder (arm_*_2_joint,
22.3 N m in its URDF) needs about 21 N m just to hold an arm out sideways, so every
swing of a raised arm overloads it, the servo cannot follow, the arm drops and the
robot falls in the physics check (planned shoulder torque up to 8x the limit on the
sample). The torques of the joints above the waist do not depend on how the contact
forces split between the feet (no contact above the legs), so inverse dynamics of
the planned tracks (pinocchio rnea, the base at the source's orientation) gives them.

Bounded here: the gravity torque (the posture's), at most ``fraction`` (75 %) of each
effort limit, so a quarter is left for accelerating the limb. Only the posture is
bounded, not the swing, so the change is the same at every tempo (the keypose
postures of the upper body stay tempo-invariant, issue 5) and the fast swings are
left to the speed bound and the layer attenuation. The measured full torques are
what the physics check reports (stylemotion.sim.rollout, max_torque_ratio).

Where a joint is over, it and the joints it carries (its subtree: the rest of the
arm) are blended towards the robot's default posture (arms down beside the body, its
least-torque posture) by a weight that rises only where needed and is smoothed in
time (no new whip), iterated until the bound holds; the change is reported.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin
from scipy.ndimage import gaussian_filter1d, maximum_filter1d

EFFORT_FRACTION = 0.75  # gravity torque at most 75 % of the effort: the rest accelerates
SMOOTH_S = 0.4          # s: the lowering weight changes slower than a beat (no new whip)
MAX_PASSES = 12


def upper_torques(robot, base_rot: np.ndarray, q: np.ndarray, rate_hz: float,
                  columns: list[int], static: bool = False) -> np.ndarray:
    """(F, len(columns)) inverse-dynamics torques of ``columns`` for joint tracks q (F, N).

    The base is still at the given orientation (its accelerations are small next to an
    arm's); joint speeds and accelerations by central differences, or none (``static``:
    the gravity torques of the postures)."""
    from scipy.spatial.transform import Rotation

    model = robot.model
    data = model.createData()
    n = len(q)
    idx = 6 + np.asarray(columns, int)
    out = np.empty((n, len(columns)))
    if n == 0:
        return out
    config = np.zeros((n, model.nq))
    config[:, 3:7] = Rotation.from_matrix(np.asarray(base_rot, float)).as_quat()  # x,y,z,w
    config[:, 7:] = q
    if static:
        for k in range(n):
            out[k] = pin.computeGeneralizedGravity(model, data, config[k])[idx]
        return out
    dt = 1.0 / rate_hz
    v = np.zeros((n, model.nv))
    a = np.zeros((n, model.nv))
    if n > 2:
        v[:, 6:] = np.gradient(q, dt, axis=0)
        a[:, 6:] = np.gradient(v[:, 6:], dt, axis=0)
    for k in range(n):
        out[k] = pin.rnea(model, data, config[k], v[k], a[k])[idx]
    return out


def contact_free_columns(robot) -> list[int]:
    """Columns of the joints whose subtree carries no foot (the torso, arms and head):
    their torques are the subtree's inverse dynamics alone, whatever the floor's forces
    and however they split between the feet."""
    model = robot.model
    feet = {int(model.frames[robot.frame_id(robot.role_frame(f"{side}_foot"))].parentJoint)
            for side in ("left", "right")}
    return [c for c in range(robot.n_joints)
            if not feet & {int(j) for j in model.subtrees[c + 2]}]


def planned_torques(robot, motion, columns: list[int]) -> np.ndarray:
    """(F, len(columns)) inverse-dynamics torques of ``columns`` over ``motion``, the
    base's own motion included (pinocchio rnea; velocities and accelerations by finite
    differences on the configuration manifold). Exact for contact-free columns."""
    model = robot.model
    data = model.createData()
    n = motion.n_frames
    out = np.zeros((n, len(columns)))
    if n < 3:
        return out
    idx = 6 + np.asarray(columns, int)
    config = np.array([robot.configuration(motion.base_pos[k], motion.base_quat[k],
                                           motion.q[k]) for k in range(n)])
    dt = 1.0 / motion.rate_hz
    # v between frames k and k+1, then central values at the frames
    step = np.array([pin.difference(model, config[k], config[k + 1])
                     for k in range(n - 1)]) / dt
    v = np.vstack([step[:1], 0.5 * (step[1:] + step[:-1]), step[-1:]])
    a = np.vstack([np.zeros((1, model.nv)), np.diff(step, axis=0) / dt,
                   np.zeros((1, model.nv))])
    a[0], a[-1] = a[1], a[-2]
    for k in range(n):
        out[k] = pin.rnea(model, data, config[k], v[k], a[k])[idx]
    return out


def subtree_columns(robot, column: int, among: list[int]) -> list[int]:
    """Columns of ``among`` that are ``column``'s joint or carried by it."""
    model = robot.model
    joint_id = column + 2                      # universe, root_joint, then the joints
    carried = set(int(j) - 2 for j in model.subtrees[joint_id])
    return [c for c in among if c in carried]


def gravity_ratio(robot, base_rot: np.ndarray, q: np.ndarray, columns: list[int],
                  fraction: float = EFFORT_FRACTION) -> np.ndarray:
    """(F, len(columns)) gravity torque over ``fraction`` of each effort limit."""
    effort = np.asarray(robot.model.effortLimit[6:], float)[columns]
    tau = upper_torques(robot, base_rot, q, 1.0, columns, static=True)
    return np.abs(tau) / np.where(effort > 0, fraction * effort, np.inf)


def lower_towards_default(robot, q: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """q (F, N) blended towards the default posture by weight (F, N) in [0, 1]."""
    return q + weight * (robot.default_q[None, :] - q)


def lowering_weights(robot, base_rot: np.ndarray, q: np.ndarray, rate_hz: float,
                     columns: list[int], fraction: float = EFFORT_FRACTION) -> np.ndarray:
    """(F, N) blend weights towards the default posture that bring the gravity torques
    of ``columns`` within ``fraction`` of the effort limits (zero where they are)."""
    effort = np.asarray(robot.model.effortLimit[6:], float)
    cols = [c for c in columns if effort[c] > 0]
    weight = np.zeros((len(q), robot.n_joints))
    if not cols or len(q) < 5:
        return weight
    original = np.asarray(q, float)
    ratio = gravity_ratio(robot, base_rot, original, cols, fraction)
    # demand: the blend each frame needs (not smooth); weight: its smooth envelope
    # (a widened maximum, then a Gaussian), so lowering an arm adds no whip of its own.
    demand = weight.copy()
    previous = weight.copy()
    sigma = SMOOTH_S * rate_hz
    reach = int(np.ceil(sigma))
    for _ in range(MAX_PASSES):
        over = ratio > 1.0 + 1e-6
        if not over.any():
            break
        for j in np.flatnonzero(over.any(axis=0)):
            need = 1.0 - 1.0 / np.maximum(ratio[:, j], 1.0)
            for c in subtree_columns(robot, cols[j], cols):
                raised = np.minimum(weight[:, c] + 0.5 * need + 0.02, 1.0)
                demand[:, c] = np.where(over[:, j], np.maximum(demand[:, c], raised),
                                        demand[:, c])
        # only the columns with a demand are filtered (the others stay exactly 0)
        live = np.flatnonzero(demand.any(axis=0))
        weight = np.zeros_like(demand)
        weight[:, live] = np.clip(gaussian_filter1d(
            maximum_filter1d(demand[:, live], size=2 * reach + 1, axis=0, mode="nearest"),
            sigma, axis=0, mode="nearest"), 0.0, 1.0)
        # Only frames whose blend changed need their torques again.
        changed = np.flatnonzero((np.abs(weight - previous) > 1e-9).any(axis=1))
        previous = weight.copy()
        if len(changed):
            ratio[changed] = gravity_ratio(
                robot, base_rot[changed],
                lower_towards_default(robot, original[changed], weight[changed]),
                cols, fraction)
    return weight
