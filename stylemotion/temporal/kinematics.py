"""Batched kinematics for the temporal-scaling loop: every frame of a motion at once.

Why not pinocchio per frame: the fault-inspector loop rebuilds and re-inspects a whole
dance (7,600 frames for a minute) several times, and the ZMP filter rebuilds it again
per pass. A Python loop over frames calling pinocchio costs ~50 us per frame and call,
which is the whole time budget (generate must run 50x faster than the motion). The
model is a tree of one-axis revolute joints (RobotModel checks it), so forward
kinematics over all frames is a few numpy matrix products per joint. Everything here is
cross-checked against pinocchio in tests/test_temporal.py:

* ``joint_poses``: world rotations/positions of every joint, frame placements.
* ``LegIK``: 6 joints per leg from the waist and foot poses, batched Gauss-Newton with
  the safety band as box constraints (frames whose step leaves the box are solved with
  the retargeting's box QP, stylemotion.retarget.boxqp).
* ``zmp``: the multi-body ZMP from link CoM accelerations and link spin momentum.
* ``leg_distances``: the seven leg capsule pairs as segment distances minus radii
  (exact for capsules; python-fcl confirms the closest frame, see collision.py).
"""
from __future__ import annotations

import numpy as np

from stylemotion.defaults import GRAVITY
from stylemotion.errors import StylemotionError
from stylemotion.retarget.boxqp import solve_box_qp_batch
from stylemotion.robot.capsules import LEG_COLLISION_PAIRS

_AXES = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2}
# The leg IK's box QP starts from the bounds the frame's previous QP ended on (fewer
# linear solves). The minimiser is the same; only where it is degenerate (a joint
# exactly at its bound with a zero multiplier) may the last bits differ from a cold
# start (6.7e-16 rad on the Bandai dance, the report unchanged). False: cold starts.
QP_WARM_START = True
# A frame's Gauss-Newton solve can leave its basin and end in a far corner of the band
# (seen on the Bandai dance: a reached foot, then the next frame, same targets, 0.83 m
# off with the hip yaw at the other band edge, and the next passes warm-started there).
# LegIK.solve(rescue=True) solves such a frame again from the nearest frame either side
# that reaches its foot: a leg missing by more than RESCUE_MISS_M whose joints are more
# than RESCUE_LOST_RAD from that frame's (a leg stretched towards a foot out of reach
# stays near its neighbours) and whose foot is inside RESCUE_REACH of the leg's longest
# reach; kept where it misses by RESCUE_GAIN_M less; RESCUE_SWEEPS times, the rescued
# frames lending their legs in turn.
RESCUE_MISS_M = 0.01
RESCUE_LOST_RAD = 1.0
RESCUE_REACH = 0.98
RESCUE_GAIN_M = 0.001
RESCUE_SWEEPS = 3


# The loop's ZMP takes the links' accelerations as 3-point second differences (as
# balance.zmp_from_motion(three_point=True)). Central differences of central
# differences, used before, are blind to a frame-to-frame alternation, so the ZMP
# filter's corrections could carry one: a fast step-touch exported 2.8 cm out of the
# soles by the 3-point figure of its CSV while the loop read it inside, and G1's
# bundled sample project 1.5-4 cm out at five tempos between 1.3 and 1.9. False:
# the central differences (the behaviour before, kept for comparison).
THREE_POINT = True


def _accel(x: np.ndarray, dt: float) -> np.ndarray:
    """(..., F) second derivative along the last axis (see THREE_POINT); the end
    frames take their neighbours'."""
    if not THREE_POINT or x.shape[-1] < 3:
        return np.gradient(np.gradient(x, dt, axis=-1), dt, axis=-1)
    a = np.empty_like(x)
    a[..., 1:-1] = (x[..., 2:] - 2 * x[..., 1:-1] + x[..., :-2]) / (dt * dt)
    a[..., 0], a[..., -1] = a[..., 1], a[..., -2]
    return a


def axis_rotation(axis: int, angle: np.ndarray) -> np.ndarray:
    """(F, 3, 3) rotations about a coordinate axis."""
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros(angle.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    out[..., axis, axis] = 1.0
    out[..., i, i] = c
    out[..., j, j] = c
    out[..., i, j] = -s
    out[..., j, i] = s
    return out


def rot_z(yaw) -> np.ndarray:
    return axis_rotation(2, np.asarray(yaw, float))


def quat_to_matrix(quat_wxyz: np.ndarray) -> np.ndarray:
    q = np.asarray(quat_wxyz, float)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - z * w)
    out[..., 0, 2] = 2 * (x * z + y * w)
    out[..., 1, 0] = 2 * (x * y + z * w)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - x * w)
    out[..., 2, 0] = 2 * (x * z - y * w)
    out[..., 2, 1] = 2 * (y * z + x * w)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def matrix_to_quat(rot: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation
    xyzw = Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_quat()
    out = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], axis=1).reshape(rot.shape[:-2] + (4,))
    # one hemisphere, frame to frame
    flips = np.cumprod(np.where(np.sum(out[1:] * out[:-1], axis=1) < 0, -1.0, 1.0))
    out[1:] *= flips[:, None]
    return out


def vee_log(rot: np.ndarray) -> np.ndarray:
    """(F, 3) rotation vectors of (F, 3, 3) rotations (robust near pi via scipy)."""
    from scipy.spatial.transform import Rotation
    return Rotation.from_matrix(rot.reshape(-1, 3, 3)).as_rotvec().reshape(rot.shape[:-2] + (3,))


def yaw_of(rot: np.ndarray) -> np.ndarray:
    return np.arctan2(rot[..., 1, 0], rot[..., 0, 0])


# The kernels below keep frames on the LAST axis ("component layout": a rotation is
# (3, 3, F), a point (3, F)), so every arithmetic step is one numpy call on contiguous
# rows of F values. numpy's stacked 3x3 matmul over (F, 3, 3) costs ~0.3 ms per call
# for a thousand frames, the same work here a few microseconds.
_PLANES = [(1, 2), (2, 0), (0, 1)]


def _to_cl(rot: np.ndarray) -> np.ndarray:
    """(F, 3, 3) -> (3, 3, F) contiguous."""
    return np.ascontiguousarray(np.moveaxis(rot, 0, -1))


def _rotate_cols(A: np.ndarray, axis: int, c: np.ndarray, s: np.ndarray,
                 out: np.ndarray | None = None) -> np.ndarray:
    """A @ axis_rotation(axis, angle) for A (3, 3, F): only two columns change
    (written into ``out`` if given; the products land in place, the same floats)."""
    i, j = _PLANES[axis]
    if out is None:     # few frames (the leg IK): fewer numpy calls
        out = np.empty_like(A)
        out[:, axis] = A[:, axis]
        out[:, i] = A[:, i] * c + A[:, j] * s
        out[:, j] = A[:, j] * c - A[:, i] * s
        return out
    out[:, axis] = A[:, axis]
    tmp = A[:, j] * s
    np.multiply(A[:, i], c, out=out[:, i])
    out[:, i] += tmp
    np.multiply(A[:, i], s, out=tmp)
    np.multiply(A[:, j], c, out=out[:, j])
    out[:, j] -= tmp
    return out


def _place(R: np.ndarray, p: np.ndarray, rot: np.ndarray | None, pos: np.ndarray):
    """(R rot, p + R pos) in component layout; ``rot`` None for the identity."""
    return (R if rot is None else np.matmul(rot.T, R)), p + pos @ R


def _cross_cl(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.stack([u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2],
                     u[0] * v[1] - u[1] * v[0]])


class BatchKinematics:
    """Tree forward kinematics of a RobotModel over many frames."""

    def __init__(self, robot):
        model = robot.model
        self.robot = robot
        self.njoints = model.njoints
        self.parents = [int(p) for p in model.parents]
        self.axis = [None, None] + [_AXES[model.joints[j].shortname()]
                                    for j in range(2, model.njoints)]
        self.col = [None, None] + [int(model.joints[j].idx_q) - 7 for j in range(2, model.njoints)]
        self.pl_rot = [np.array(model.jointPlacements[j].rotation) for j in range(model.njoints)]
        # placements without rotation skip a product (None = identity)
        self.pl_rot_cl = [None if np.array_equal(r, np.eye(3)) else r for r in self.pl_rot]
        self.pl_pos = [np.array(model.jointPlacements[j].translation) for j in range(model.njoints)]
        self.mass = np.array([model.inertias[j].mass for j in range(model.njoints)])
        self.lever = np.array([np.array(model.inertias[j].lever) for j in range(model.njoints)])
        self.inertia = np.array([np.array(model.inertias[j].inertia) for j in range(model.njoints)])
        self.total_mass = float(self.mass.sum())

    def frame(self, name: str):
        """(parent joint, placement rotation, placement translation) of a frame."""
        f = self.robot.model.frames[self.robot.frame_id(name)]
        return int(f.parentJoint), np.array(f.placement.rotation), np.array(f.placement.translation)

    def chain(self, joint: int) -> list[int]:
        """Joints from the root (exclusive of the free flyer) down to ``joint``."""
        out = []
        while joint > 1:
            out.append(joint)
            joint = self.parents[joint]
        return out[::-1]

    def joint_poses(self, base_pos, base_rot, q, joints=None):
        """World (R (F, nj, 3, 3), p (F, nj, 3)) of the joints (all, or ``joints`` and
        their ancestors; the others are zero). Joint 1 is the free flyer = the base."""
        Rc, pc, needed = self.joint_poses_cl(base_pos, base_rot, q, joints)
        F = len(q)
        R = np.zeros((F, self.njoints, 3, 3))
        p = np.zeros((F, self.njoints, 3))
        for j in [1] + needed:
            R[:, j] = np.moveaxis(Rc[j], -1, 0)
            p[:, j] = pc[j].T
        return R, p

    def joint_poses_cl(self, base_pos, base_rot, q, joints=None):
        """joint_poses in component layout: (R (nj, 3, 3, F), p (nj, 3, F), the joints
        computed besides the base)."""
        F = len(q)
        needed = list(range(2, self.njoints))
        if joints is not None:
            keep = set()
            for j in joints:
                keep.update(self.chain(j))
            needed = sorted(keep)
        R = np.zeros((self.njoints, 3, 3, F))
        p = np.zeros((self.njoints, 3, F))
        R[1] = _to_cl(base_rot)
        p[1] = np.asarray(base_pos).T
        qT = np.asarray(q).T
        cos, sin = np.cos(qT), np.sin(qT)
        for j in needed:
            par, col = self.parents[j], self.col[j]
            A, p[j] = _place(R[par], p[par], self.pl_rot_cl[j], self.pl_pos[j])
            _rotate_cols(A, self.axis[j], cos[col], sin[col], out=R[j])
        return R, p, needed

    def frame_poses(self, R, p, name: str):
        j, fr, fp = self.frame(name)
        return R[:, j] @ fr, p[:, j] + R[:, j] @ fp

    # ------------------------------------------------------------------ ZMP
    def zmp(self, R, p, dt: float) -> np.ndarray:
        """(F, 2) ZMP on z = 0 of the multi-body motion given by the joint poses:
        link CoM accelerations (3-point second differences, THREE_POINT) plus the
        rate of each link's spin momentum (central differences)."""
        return self.zmp_cl(np.moveaxis(R, 0, -1), np.moveaxis(p, 0, -1), dt)

    def zmp_cl(self, R, p, dt: float) -> np.ndarray:
        """zmp from joint poses in component layout (R (nj, 3, 3, F), p (nj, 3, F))."""
        # massless links carry nothing
        links = self._massive
        m = self.mass[links][:, None]
        Rl = R[links]
        c = p[links] + np.einsum("jabf,jb->jaf", Rl, self.lever[links])
        a = _accel(c, dt)
        spin = self._spin(Rl, self.inertia[links], dt)                      # (3, F)
        dspin = np.gradient(spin, dt, axis=-1)
        mz = m * (a[:, 2] + GRAVITY)
        fz = mz.sum(axis=0)
        fz = np.maximum(fz, 1e-6 * self.total_mass * GRAVITY)
        x = ((mz * c[:, 0]).sum(0) - (m * a[:, 0] * c[:, 2]).sum(0) - dspin[1]) / fz
        y = ((mz * c[:, 1]).sum(0) - (m * a[:, 1] * c[:, 2]).sum(0) + dspin[0]) / fz
        return np.column_stack([x, y])

    def zmp_split(self, base_rot, height, q, moving, dt: float) -> dict:
        """The part of ``zmp_cl`` that only the base's horizontal position moves.

        While the ZMP filter shifts the waist horizontally (legs re-solved, upper body,
        base height and base rotation unchanged), every link outside ``moving`` (joint
        ids) is carried by a pure translation d(t) = (x, y, 0): its CoM is u + d, its
        rotation and spin do not change. The ZMP sums are then the moving links' terms
        plus aggregates of the others: sum m(u''z+g), sum m(u''z+g)u, sum m u'' uz,
        sum m uz and their spin rate, computed here once."""
        F = len(q)
        links = self._massive
        fixed = links[~np.isin(links, moving)]
        R, p, _ = self.joint_poses_cl(np.column_stack([np.zeros(F), np.zeros(F), height]),
                                      base_rot, q, joints=[j for j in fixed if j > 1])
        m = self.mass[fixed][:, None]
        Rl = R[fixed]
        u = p[fixed] + np.einsum("jabf,jb->jaf", Rl, self.lever[fixed])
        acc = _accel(u, dt)
        mz = m * (acc[:, 2] + GRAVITY)
        return {"moving": links[np.isin(links, moving)], "S0": mz.sum(axis=0),
                "S1": (mz[:, None] * u[:, :2]).sum(axis=0),
                "S2": (m[:, None] * acc[:, :2] * u[:, 2:3]).sum(axis=0),
                "S3": (m * u[:, 2]).sum(axis=0),
                "spin": self._spin(Rl, self.inertia[fixed], dt)}

    def zmp_moving(self, split: dict, R, p, waist_xy, dt: float) -> np.ndarray:
        """zmp_cl of the whole body from ``split`` (zmp_split) and the poses of the
        moving links (component layout), the waist at ``waist_xy`` (F, 2)."""
        links = split["moving"]
        m = self.mass[links][:, None]
        Rl = R[links]
        c = p[links] + np.einsum("jabf,jb->jaf", Rl, self.lever[links])
        a = _accel(c, dt)
        d = np.asarray(waist_xy, float).T
        dacc = _accel(d, dt)
        dspin = np.gradient(self._spin(Rl, self.inertia[links], dt) + split["spin"], dt, axis=-1)
        mz = m * (a[:, 2] + GRAVITY)
        fz = mz.sum(axis=0) + split["S0"]
        fz = np.maximum(fz, 1e-6 * self.total_mass * GRAVITY)
        num = ((mz[:, None] * c[:, :2]).sum(axis=0) - (m[:, None] * a[:, :2] * c[:, 2:3]).sum(axis=0)
               + split["S1"] + d * split["S0"] - split["S2"] - dacc * split["S3"])
        x = (num[0] - dspin[1]) / fz
        y = (num[1] + dspin[0]) / fz
        return np.column_stack([x, y])

    @staticmethod
    def _spin(Rl, inertia, dt: float) -> np.ndarray:
        """(3, F) sum of the links' spin momenta (rotations Rl (J, 3, 3, F), inertias
        (J, 3, 3)). The spin uses the body-frame angular velocity (R^T Rdot), so
        R I R^T w = R (I w_body): one batched 3x3 product, not three."""
        Rdot = np.gradient(Rl, dt, axis=-1)

        def w(i, k):     # W[i, k] - W[k, i] of W = R^T Rdot
            return (Rl[:, :, i] * Rdot[:, :, k] - Rl[:, :, k] * Rdot[:, :, i]).sum(axis=1)
        wb = 0.5 * np.stack([w(2, 1), w(0, 2), w(1, 0)], axis=1)          # (J, 3, F)
        Iw = np.matmul(inertia, wb)
        return (Rl * Iw[:, None]).sum(axis=(0, 2))

    @property
    def _massive(self) -> np.ndarray:
        links = np.arange(1, self.njoints)
        return links[self.mass[links] > 0]

    def com(self, R, p) -> np.ndarray:
        links = np.arange(1, self.njoints)
        c = p[:, links] + np.einsum("fjab,jb->fja", R[:, links], self.lever[links])
        return (self.mass[links, None] * c).sum(axis=1) / self.mass[links].sum()


def box_qp_warm(H, g, lo, hi, state, max_iter: int = 8, tol: float = 1e-12):
    """The batched box QP started from a guess of the binding bounds, ``state`` (B, n)
    int8: in the leg IK a frame held by a bound keeps the same bounds from one
    Gauss-Newton step to the next, so one or two linear solves settle it instead of
    four or five. The minimiser is unique (H is damped) and x is the solve of the final
    active set, so the answer is the cold start's bit for bit except where the problem
    is degenerate (a variable at its bound with a zero multiplier). Problems not settled
    after ``max_iter`` solves are solved again from a cold start.
    Returns (x (B, n), final state (B, n))."""
    x, state, solves = solve_box_qp_batch(H, g, lo, hi, max_iter=max_iter, tol=tol,
                                          state=state, finish=False)
    left = np.flatnonzero(solves > max_iter)
    if len(left):
        x[left], state[left], _ = solve_box_qp_batch(H[left], g[left], lo[left], hi[left])
    return x, state


class LegIK:
    """Both legs' joints from base and foot poses, all frames at once."""

    def __init__(self, robot, kin: BatchKinematics | None = None):
        self.robot = robot
        self.kin = kin or BatchKinematics(robot)
        self.legs = {}
        for side in ("left", "right"):
            fj, fr, fp = self.kin.frame(robot.role_frame(f"{side}_foot"))
            chain = self.kin.chain(fj)
            cols = [self.kin.col[j] for j in chain]
            self.legs[side] = (chain, cols, fr, fp)
        # both legs iterate together in solve(), frame stacked on frame
        counts = {side: len(leg[0]) for side, leg in self.legs.items()}
        if counts["left"] != counts["right"]:
            raise StylemotionError(
                f"robot {robot.name}: the legs' joint chains differ (left {counts['left']}, "
                f"right {counts['right']} joints from the base to the foot frame); temporal "
                "scaling needs mirrored legs: check the foot frames in robot.toml",
                path=getattr(robot, "source", None))
        self.lo = robot.safe_lower.copy()
        self.hi = robot.safe_upper.copy()
        # a hair inside the band so CSV rounding can never cross it
        mid, half = 0.5 * (self.lo + self.hi), 0.5 * (self.hi - self.lo)
        self.lo, self.hi = mid - half * (1 - 1e-6), mid + half * (1 - 1e-6)

    @property
    def leg_columns(self) -> list[int]:
        return self.legs["left"][1] + self.legs["right"][1]

    def _reach_geometry(self):
        """side -> (hip in the base frame (3,), ankle in the foot frame (3,), the leg's
        longest hip-to-ankle distance inside the band: every leg joint at 0, or at the
        band edge nearest 0 — the knee, where the band keeps it bent)."""
        if getattr(self, "_reach", None) is None:
            import pinocchio as pin
            robot = self.robot
            q = robot.default_q.copy()
            cols = self.leg_columns
            q[cols] = np.clip(0.0, robot.safe_lower[cols], robot.safe_upper[cols])
            model, data = robot.model, robot.model.createData()
            pin.forwardKinematics(model, data, robot.configuration(
                np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), q))
            self._reach = {}
            for side, (chain, _, fr, fp) in self.legs.items():
                hip, ankle = data.oMi[chain[0]].translation, data.oMi[chain[-1]].translation
                self._reach[side] = (self.kin.pl_pos[chain[0]].copy(), -fr.T @ fp,
                                     float(np.linalg.norm(ankle - hip)))
        return self._reach

    def reach_ceiling(self, base_xy, base_rot, foot_pos, foot_rot, fraction: float = 1.0):
        """(F,) the highest base height at which both legs reach their feet with each
        hip-to-ankle distance at most ``fraction`` of the leg's longest inside the band
        (1: only where the leg would otherwise miss; lower fractions also lowered the
        sample's G1 waist where it reached, and its ZMP margin paid); a foot too far
        sideways for any height puts the ceiling at its ankle height."""
        ceiling = np.full(len(base_xy), np.inf)
        for side, (hip_b, ankle_f, length) in self._reach_geometry().items():
            hip_off = np.einsum("fij,j->fi", base_rot, hip_b)
            ankle = foot_pos[side] + np.einsum("fij,j->fi", foot_rot[side], ankle_f)
            d_xy = np.linalg.norm(base_xy + hip_off[:, :2] - ankle[:, :2], axis=1)
            rise = np.sqrt(np.maximum((fraction * length) ** 2 - d_xy ** 2, 0.0))
            ceiling = np.minimum(ceiling, ankle[:, 2] + rise - hip_off[:, 2])
        return ceiling

    def _fk(self, side, base_rot, base_pos, qleg):
        """Foot pose, joint axes and joint origins of a leg in component layout:
        base_rot (3, 3, F), base_pos (3, F), qleg (F, 6) -> Rf (3, 3, F), pf (3, F),
        axes [(3, F)], origins [(3, F)]."""
        chain, cols, fr, fp = self.legs[side]
        kin = self.kin
        R, p = base_rot, base_pos
        qT = qleg.T
        cos, sin = np.cos(qT), np.sin(qT)
        axes_w, pos_w = [], []
        for k, j in enumerate(chain):
            Rj, p = _place(R, p, kin.pl_rot_cl[j], kin.pl_pos[j])
            axes_w.append(Rj[:, kin.axis[j]])
            pos_w.append(p)
            R = _rotate_cols(Rj, kin.axis[j], cos[k], sin[k])
        return np.matmul(fr.T, R), p + fp @ R, axes_w, pos_w

    def _fk_both(self, Rb, pb, qleg, act, F, fancy=False):
        """_fk of the stacked frames ``act`` (indices into both legs' frames, the left
        leg's 0..F-1 first, then the right leg's F..2F-1) from the base poses Rb
        (3, 3, F), pb (3, F): each leg's frames go through _fk exactly as a one-leg
        solve sends them (its whole base arrays when all its frames are active, else
        the active ones gathered; ``fancy`` always gathers): numpy's vector-matrix
        product gives last bits that depend on the memory layout, and the refinement
        loop downstream is sensitive to them. Returns (Rf, pf, axes (n, 3, M),
        origins (n, 3, M))."""
        nl = int(np.searchsorted(act, F))
        parts = []
        for side, idx in (("left", act[:nl]), ("right", act[nl:] - F)):
            if not len(idx):
                continue
            q = qleg[idx + (0 if side == "left" else F)]
            if len(idx) == F and not fancy:
                parts.append(self._fk(side, Rb, pb, q))
            else:
                parts.append(self._fk(side, Rb[..., idx], pb[:, idx], q))
        if len(parts) == 1:
            Rf, pf, axes, origins = parts[0]
            return Rf, pf, np.stack(axes), np.stack(origins)
        (Rl, pl, al, ol), (Rr, pr, ar, orr) = parts
        cat = np.concatenate
        return (cat([Rl, Rr], axis=-1), cat([pl, pr], axis=-1),
                cat([np.stack(al), np.stack(ar)], axis=-1),
                cat([np.stack(ol), np.stack(orr)], axis=-1))

    def solve(self, base_pos, base_rot, foot_pos, foot_rot, q0, iterations: int = 8,
              tol: float = 1e-7, rot_weight=None, rescue: bool = False):
        """q (F, N) with both legs' columns solved (others copied from q0); returns
        (q, residual (F, 2) per leg position error in metres). ``self.too_far`` (F, 2)
        is then +1 where a missed foot is beyond the leg's reach, -1 where it is too
        close (the leg cannot fold enough), 0 where it is reached. ``rot_weight``
        (F, 2), default 1: the weight of each foot's orientation against its position
        (radians count as metres at 1). ``rescue``: the frames are consecutive in time,
        and a frame lost in another basin is solved again from a neighbour (LegIK._rescue).

        Both legs iterate together, their frames stacked (each frame of each leg is
        its own damped Gauss-Newton problem: one pass of numpy calls serves both)."""
        q = np.array(q0, float, copy=True)
        F = len(q)
        resid = np.zeros((F, 2))
        self.too_far = np.zeros((F, 2))
        colsL, colsR = self.legs["left"][1], self.legs["right"][1]
        n = len(colsL)
        M = 2 * F
        Rb, pb = _to_cl(base_rot), np.ascontiguousarray(np.asarray(base_pos).T)
        lo = np.concatenate([np.broadcast_to(self.lo[colsL], (F, n)),
                             np.broadcast_to(self.lo[colsR], (F, n))])
        hi = np.concatenate([np.broadcast_to(self.hi[colsL], (F, n)),
                             np.broadcast_to(self.hi[colsR], (F, n))])
        qleg = np.clip(np.concatenate([q[:, colsL], q[:, colsR]]), lo, hi)
        w_all = (None if rot_weight is None else
                 np.concatenate([np.asarray(rot_weight, float)[:, 0],
                                 np.asarray(rot_weight, float)[:, 1]]))
        Pt = np.concatenate([np.asarray(foot_pos["left"]).T, np.asarray(foot_pos["right"]).T],
                            axis=-1)
        Rt = np.concatenate([_to_cl(foot_rot["left"]), _to_cl(foot_rot["right"])], axis=-1)
        damping = 1e-6 * np.eye(n)
        # Only the frames not yet converged are iterated (an active set): warm
        # started, most frames are done after one or two steps.
        act = np.arange(M)
        stuck = np.zeros(M, int)
        # foot and hip positions of the frames whose last FK was at their final q
        # (converged), so that the closing FK below runs only on the others
        pf_all, hip_all = np.empty((3, M)), np.empty((3, M))
        stale = np.ones(M, bool)
        qp_state, seen = np.zeros((M, n), np.int8), np.zeros(M, bool)
        for it in range(iterations):
            qa = qleg[act]
            full = len(act) == M
            Rf, pf, U, P = self._fk_both(Rb, pb, qleg, act, F)
            Pa = Pt if full else Pt[:, act]
            Ra = Rt if full else Rt[..., act]

            def m(a, c):    # (Rt Rf^T)[a, c]
                return (Ra[a] * Rf[c]).sum(axis=0)
            e = np.concatenate([Pa - pf, 0.5 * np.stack([m(2, 1) - m(1, 2), m(0, 2) - m(2, 0),
                                                          m(1, 0) - m(0, 1)])])
            wa = None if w_all is None else (w_all if full else w_all[act])
            if wa is not None:
                e[3:] *= wa
            err = np.abs(e).max(axis=0)
            keep = err >= tol
            if not keep.all():
                done = act[~keep]
                pf_all[:, done], hip_all[:, done] = pf[:, ~keep], P[0][:, ~keep]
                stale[done] = False
                if not keep.any():
                    break
                act, qa, pf, e = act[keep], qa[keep], pf[:, keep], e[:, keep]
                wa = None if wa is None else wa[keep]
                U, P = U[..., keep], P[..., keep]
            # J (6, n, frames): the joint axes' cross products with the lever arms to
            # the foot, all joints at once (the same products as one joint at a time)
            J = np.empty((6, n, len(act)))
            V = pf[None] - P
            J[0] = U[:, 1] * V[:, 2] - U[:, 2] * V[:, 1]
            J[1] = U[:, 2] * V[:, 0] - U[:, 0] * V[:, 2]
            J[2] = U[:, 0] * V[:, 1] - U[:, 1] * V[:, 0]
            J[3:] = np.swapaxes(U, 0, 1) if wa is None else np.swapaxes(U, 0, 1) * wa
            H = np.einsum("ikf,ilf->fkl", J, J) + damping
            g = np.einsum("ikf,if->fk", J, e)
            dq = np.linalg.solve(H, g[:, :, None])[:, :, 0]
            new = qa + dq
            la, ha = (lo, hi) if len(act) == M else (lo[act], hi[act])
            below, above = new < la, new > ha
            out = np.flatnonzero((below | above).any(axis=1))
            if len(out) and not QP_WARM_START:
                x, _, _ = solve_box_qp_batch(H[out], g[out], la[out] - qa[out],
                                             ha[out] - qa[out])
                new[out] = qa[out] + x
            elif len(out):    # a bound binds: the box QP (all such frames at once)
                fo = act[out]
                # started from the bounds this frame's last QP ended on, else from
                # those the free step crosses
                guess = np.where(seen[fo, None], qp_state[fo],
                                 below[out].astype(np.int8) * -1 + above[out])
                x, qp_state[fo] = box_qp_warm(H[out], g[out], la[out] - qa[out],
                                              ha[out] - qa[out], guess)
                seen[fo] = True
                new[out] = qa[out] + x
            new = np.clip(new, la, ha)
            # a frame held by a bound that no longer moves is as good as it gets
            moved = np.abs(new - qa).max(axis=1)
            stuck[act] = np.where(moved < 1e-9, stuck[act] + 1, 0)
            qleg[act] = new
            stale[act] = True
            act = act[stuck[act] < 2]
            if not len(act):
                break
        redo = np.flatnonzero(stale)
        if len(redo):
            _, pf_r, _, P_r = self._fk_both(Rb, pb, qleg, redo, F, fancy=True)
            pf_all[:, redo], hip_all[:, redo] = pf_r, P_r[0]
        r = np.linalg.norm(Pt - pf_all, axis=0)
        gap = np.linalg.norm(Pt - hip_all, axis=0) - np.linalg.norm(pf_all - hip_all, axis=0)
        tf = np.where(r > 1e-4, np.sign(gap), 0.0)
        resid[:, 0], resid[:, 1] = r[:F], r[F:]
        self.too_far[:, 0], self.too_far[:, 1] = tf[:F], tf[F:]
        q[:, colsL], q[:, colsR] = qleg[:F], qleg[F:]
        if rescue:
            q, resid = self._rescue(base_pos, base_rot, foot_pos, foot_rot, q, resid,
                                    rot_weight, iterations)
        return q, resid

    def _rescue(self, base_pos, base_rot, foot_pos, foot_rot, q, resid, rot_weight,
                iterations):
        """Lost frames solved again from a neighbour's leg (see RESCUE_MISS_M): the
        frames are consecutive in time. Only a rescued leg's columns, residual and
        reach sign change."""
        F = len(q)
        idx = np.arange(F)
        too_far = self.too_far
        # hopeless frames are not tried: a foot beyond the leg's longest reach from
        # the hip (the leg is stretched towards it, not lost)
        within = np.empty((F, 2), bool)
        base_pos, base_rot = np.asarray(base_pos), np.asarray(base_rot)
        for s, (side, (hip_b, ankle_f, length)) in enumerate(self._reach_geometry().items()):
            hip = base_pos + np.einsum("fij,j->fi", base_rot, hip_b)
            ankle = foot_pos[side] + np.einsum("fij,j->fi", foot_rot[side], ankle_f)
            within[:, s] = np.linalg.norm(ankle - hip, axis=1) < RESCUE_REACH * length
        for _ in range(RESCUE_SWEEPS):
            changed = False
            for s, side in enumerate(("left", "right")):
                cols = self.legs[side][1]
                bad = resid[:, s] > RESCUE_MISS_M
                good = ~bad
                bad &= within[:, s]
                if not bad.any() or not good.any():
                    continue
                before = np.maximum.accumulate(np.where(good, idx, -1))
                after = np.minimum.accumulate(np.where(good, idx, F)[::-1])[::-1]
                frames = np.flatnonzero(bad)
                for donor in (before[frames], after[frames]):
                    ok = (donor >= 0) & (donor < F)
                    fr, dn = frames[ok], donor[ok]
                    # only a leg lost in another basin: its joints this far from the
                    # donor's (a leg stretched towards a foot out of reach stays near)
                    lost = (np.abs(q[np.ix_(fr, cols)] - q[np.ix_(dn, cols)]).max(axis=1)
                            > RESCUE_LOST_RAD)
                    fr, dn = fr[lost], dn[lost]
                    if not len(fr):
                        continue
                    q0 = q[fr].copy()
                    q0[:, cols] = q[dn][:, cols]
                    rw = None if rot_weight is None else np.asarray(rot_weight, float)[fr]
                    q_r, r_r = self.solve(base_pos[fr], base_rot[fr],
                                          {k: v[fr] for k, v in foot_pos.items()},
                                          {k: v[fr] for k, v in foot_rot.items()}, q0,
                                          iterations=max(iterations, 20), rot_weight=rw,
                                          rescue=False)
                    win = r_r[:, s] < resid[fr, s] - RESCUE_GAIN_M
                    if win.any():
                        w = fr[win]
                        q[np.ix_(w, cols)] = q_r[np.ix_(np.flatnonzero(win), cols)]
                        resid[w, s] = r_r[win, s]
                        too_far[w, s] = self.too_far[win, s]
                        changed = True
            if not changed:
                break
        self.too_far = too_far
        return q, resid


# ----------------------------------------------------------------- capsules


def segment_distances(p1, q1, p2, q2) -> np.ndarray:
    """Vectorised closest distance between segments p1-q1 and p2-q2 (F, 3 each)."""
    return segment_distances_cl(p1.T, q1.T, p2.T, q2.T)


def segment_distances_cl(p1, q1, p2, q2) -> np.ndarray:
    """segment_distances in component layout (3, F each)."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = (d1 * d1).sum(axis=0)
    e = (d2 * d2).sum(axis=0)
    f = (d2 * r).sum(axis=0)
    c = (d1 * r).sum(axis=0)
    b = (d1 * d2).sum(axis=0)
    denom = a * e - b * b
    eps = 1e-12
    s = np.where(denom > eps, np.clip((b * f - c * e) / np.maximum(denom, eps), 0, 1), 0.0)
    t = (b * s + f) / np.maximum(e, eps)
    s = np.where(t < 0, np.clip(-c / np.maximum(a, eps), 0, 1), np.where(
        t > 1, np.clip((b - c) / np.maximum(a, eps), 0, 1), s))
    t = np.clip(t, 0, 1)
    return np.linalg.norm((p1 + d1 * s) - (p2 + d2 * t), axis=0)


class LegCapsules:
    """The seven leg pairs of §D over all frames."""

    def __init__(self, robot, kin: BatchKinematics):
        self.robot = robot
        self.kin = kin
        self.pairs = [pr for pr in LEG_COLLISION_PAIRS
                      if pr[0] in robot._capsules_by_name and pr[1] in robot._capsules_by_name]
        names = sorted({n for pr in self.pairs for n in pr})
        self.caps = {n: robot.capsule(n) for n in names}
        self.frames = {n: self.kin.frame(c.link) for n, c in self.caps.items()}

    @property
    def joints(self) -> list[int]:
        return [fj for fj, _, _ in self.frames.values()]

    def segments(self, R, p):
        out = {}
        for n, c in self.caps.items():
            fj, fr, fp = self.frames[n]
            Rl, pl = R[:, fj] @ fr, p[:, fj] + R[:, fj] @ fp
            out[n] = (pl + Rl @ c.a, pl + Rl @ c.b)
        return out

    def distances(self, R, p) -> np.ndarray:
        """(F, P) signed distances (> 0 apart) of the pairs."""
        return self.distances_cl(np.moveaxis(R, 0, -1), np.moveaxis(p, 0, -1))

    def distances_cl(self, R, p) -> np.ndarray:
        """distances from joint poses in component layout (R (nj, 3, 3, F), p (nj, 3, F))."""
        seg = {}
        for n, c in self.caps.items():
            fj, fr, fp = self.frames[n]
            Rl, pl = _place(R[fj], p[fj], fr, fp)
            seg[n] = (pl + c.a @ Rl, pl + c.b @ Rl)
        out = np.empty((p.shape[-1], len(self.pairs)))
        for k, (a, b) in enumerate(self.pairs):
            d = segment_distances_cl(seg[a][0], seg[a][1], seg[b][0], seg[b][1])
            out[:, k] = d - self.caps[a].radius - self.caps[b].radius
        return out
