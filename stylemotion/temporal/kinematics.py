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
from stylemotion.retarget.boxqp import solve_box_qp
from stylemotion.robot.capsules import LEG_COLLISION_PAIRS

_AXES = {"JointModelRX": 0, "JointModelRY": 1, "JointModelRZ": 2}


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
        their ancestors). Joint 1 is the free flyer = the base."""
        F = len(q)
        R = np.zeros((F, self.njoints, 3, 3))
        p = np.zeros((F, self.njoints, 3))
        R[:, 1] = base_rot
        p[:, 1] = base_pos
        needed = range(2, self.njoints)
        if joints is not None:
            keep = set()
            for j in joints:
                keep.update(self.chain(j))
            needed = sorted(keep)
        for j in needed:
            par = self.parents[j]
            Rp = R[:, par]
            p[:, j] = p[:, par] + Rp @ self.pl_pos[j]
            R[:, j] = Rp @ (self.pl_rot[j] @ axis_rotation(self.axis[j], q[:, self.col[j]]))
        return R, p

    def frame_poses(self, R, p, name: str):
        j, fr, fp = self.frame(name)
        return R[:, j] @ fr, p[:, j] + R[:, j] @ fp

    # ------------------------------------------------------------------ ZMP
    def zmp(self, R, p, dt: float) -> np.ndarray:
        """(F, 2) ZMP on z = 0 of the multi-body motion given by the joint poses:
        link CoM accelerations plus the rate of each link's spin momentum (finite
        differences as balance.zmp_from_motion)."""
        # massless links carry nothing; the spin uses the body-frame angular velocity
        # (R^T Rdot), so R I R^T w = R (I w_body): one batched 3x3 product, not three
        links = np.arange(1, self.njoints)
        links = links[self.mass[links] > 0]
        m = self.mass[links]
        Rl = R[:, links]
        c = p[:, links] + np.einsum("fjab,jb->fja", Rl, self.lever[links])
        v = np.gradient(c, dt, axis=0)
        a = np.gradient(v, dt, axis=0)
        Rdot = np.gradient(Rl, dt, axis=0)
        W = np.einsum("fjba,fjbc->fjac", Rl, Rdot)
        wb = 0.5 * np.stack([W[..., 2, 1] - W[..., 1, 2], W[..., 0, 2] - W[..., 2, 0],
                             W[..., 1, 0] - W[..., 0, 1]], axis=-1)
        spin = np.einsum("fjab,jbc,fjc->fa", Rl, self.inertia[links], wb, optimize=True)
        dspin = np.gradient(spin, dt, axis=0)
        fz = (m * (a[..., 2] + GRAVITY)).sum(axis=1)
        fz = np.maximum(fz, 1e-6 * self.total_mass * GRAVITY)
        x = ((m * (a[..., 2] + GRAVITY) * c[..., 0]).sum(1) - (m * a[..., 0] * c[..., 2]).sum(1)
             - dspin[:, 1]) / fz
        y = ((m * (a[..., 2] + GRAVITY) * c[..., 1]).sum(1) - (m * a[..., 1] * c[..., 2]).sum(1)
             + dspin[:, 0]) / fz
        return np.column_stack([x, y])

    def com(self, R, p) -> np.ndarray:
        links = np.arange(1, self.njoints)
        c = p[:, links] + np.einsum("fjab,jb->fja", R[:, links], self.lever[links])
        return (self.mass[links, None] * c).sum(axis=1) / self.mass[links].sum()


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
        self.lo = robot.safe_lower.copy()
        self.hi = robot.safe_upper.copy()
        # a hair inside the band so CSV rounding can never cross it
        mid, half = 0.5 * (self.lo + self.hi), 0.5 * (self.hi - self.lo)
        self.lo, self.hi = mid - half * (1 - 1e-6), mid + half * (1 - 1e-6)

    @property
    def leg_columns(self) -> list[int]:
        return self.legs["left"][1] + self.legs["right"][1]

    def _fk(self, side, base_rot, base_pos, qleg):
        chain, cols, fr, fp = self.legs[side]
        kin = self.kin
        R, p = base_rot, base_pos
        axes_w, pos_w = [], []
        for k, j in enumerate(chain):
            p = p + R @ kin.pl_pos[j]
            Rj = R @ kin.pl_rot[j]
            axes_w.append(Rj[..., :, kin.axis[j]])
            pos_w.append(p)
            R = Rj @ axis_rotation(kin.axis[j], qleg[:, k])
        return R @ fr, p + R @ fp, axes_w, pos_w

    def solve(self, base_pos, base_rot, foot_pos, foot_rot, q0, iterations: int = 8,
              tol: float = 1e-7):
        """q (F, N) with both legs' columns solved (others copied from q0); returns
        (q, residual (F, 2) per leg position error in metres). ``self.too_far`` (F, 2)
        is then +1 where a missed foot is beyond the leg's reach, -1 where it is too
        close (the leg cannot fold enough), 0 where it is reached."""
        q = np.array(q0, float, copy=True)
        resid = np.zeros((len(q), 2))
        self.too_far = np.zeros((len(q), 2))
        for s, side in enumerate(("left", "right")):
            chain, cols, fr, fp = self.legs[side]
            lo, hi = self.lo[cols], self.hi[cols]
            qleg = np.clip(q[:, cols], lo, hi)
            Pt, Rt = foot_pos[side], foot_rot[side]
            # Only the frames not yet converged are iterated (an active set): warm
            # started, most frames are done after one or two steps.
            act = np.arange(len(q))
            stuck = np.zeros(len(q), int)
            for it in range(iterations):
                qa = qleg[act]
                Rf, pf, axes_w, pos_w = self._fk(side, base_rot[act], base_pos[act], qa)
                ep = Pt[act] - pf
                M = Rt[act] @ np.swapaxes(Rf, -1, -2)
                er = 0.5 * np.stack([M[:, 2, 1] - M[:, 1, 2], M[:, 0, 2] - M[:, 2, 0],
                                     M[:, 1, 0] - M[:, 0, 1]], axis=-1)
                e = np.concatenate([ep, er], axis=1)
                err = np.abs(e).max(axis=1)
                keep = err >= tol
                if not keep.any():
                    break
                act, qa, pf, e, err = act[keep], qa[keep], pf[keep], e[keep], err[keep]
                axes_w = [a[keep] for a in axes_w]
                pos_w = [p_[keep] for p_ in pos_w]
                J = np.empty((len(act), 6, len(chain)))
                for k in range(len(chain)):
                    J[:, :3, k] = np.cross(axes_w[k], pf - pos_w[k])
                    J[:, 3:, k] = axes_w[k]
                JT = np.swapaxes(J, 1, 2)
                H = JT @ J + 1e-6 * np.eye(len(chain))
                g = (JT @ e[:, :, None])[:, :, 0]
                dq = np.linalg.solve(H, g[:, :, None])[:, :, 0]
                new = qa + dq
                out = np.flatnonzero(((new < lo) | (new > hi)).any(axis=1))
                for f in out:   # a bound binds: the box QP, warm from the clipped guess
                    x, _, _ = solve_box_qp(H[f], g[f], lo - qa[f], hi - qa[f])
                    new[f] = qa[f] + x
                new = np.clip(new, lo, hi)
                # a frame held by a bound that no longer moves is as good as it gets
                moved = np.abs(new - qa).max(axis=1)
                stuck[act] = np.where(moved < 1e-9, stuck[act] + 1, 0)
                qleg[act] = new
                act = act[stuck[act] < 2]
                if not len(act):
                    break
            Rf, pf, _, pos_w = self._fk(side, base_rot, base_pos, qleg)
            resid[:, s] = np.linalg.norm(Pt - pf, axis=1)
            hip = pos_w[0]
            gap = np.linalg.norm(Pt - hip, axis=1) - np.linalg.norm(pf - hip, axis=1)
            self.too_far[:, s] = np.where(resid[:, s] > 1e-4, np.sign(gap), 0.0)
            q[:, cols] = qleg
        return q, resid


# ----------------------------------------------------------------- capsules


def segment_distances(p1, q1, p2, q2) -> np.ndarray:
    """Vectorised closest distance between segments p1-q1 and p2-q2 (F, 3 each)."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = np.einsum("fi,fi->f", d1, d1)
    e = np.einsum("fi,fi->f", d2, d2)
    f = np.einsum("fi,fi->f", d2, r)
    c = np.einsum("fi,fi->f", d1, r)
    b = np.einsum("fi,fi->f", d1, d2)
    denom = a * e - b * b
    eps = 1e-12
    s = np.where(denom > eps, np.clip((b * f - c * e) / np.maximum(denom, eps), 0, 1), 0.0)
    t = (b * s + f) / np.maximum(e, eps)
    s = np.where(t < 0, np.clip(-c / np.maximum(a, eps), 0, 1), np.where(
        t > 1, np.clip((b - c) / np.maximum(a, eps), 0, 1), s))
    t = np.clip(t, 0, 1)
    return np.linalg.norm((p1 + d1 * s[:, None]) - (p2 + d2 * t[:, None]), axis=1)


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
        seg = self.segments(R, p)
        out = np.empty((len(p), len(self.pairs)))
        for k, (a, b) in enumerate(self.pairs):
            d = segment_distances(seg[a][0], seg[a][1], seg[b][0], seg[b][1])
            out[:, k] = d - self.caps[a].radius - self.caps[b].radius
        return out
