"""Arm branch selection: which of the arm's inverse-kinematics solutions to follow.

A 7-joint arm reaching a hand target has several separate solutions (humeral rotation
one way or the other, with the elbow and wrist to match). A warm-started IK keeps the
one it started in; when the dance moves the hand to where that solution runs into the
joint band, the IK stays stuck at the band with the hand tens of centimetres off while
another solution would reach it. Here each arm is solved alone (chest held at its
target orientation, joints inside the band) from several seeds for every key frame,
all frames and seeds at once in numpy, and a Viterbi pass picks per frame the solution
that tracks hand and elbow best while moving within the joint speed bound. The result
is the posture the whole-body IK is pulled towards, so it follows the right branch.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin

SIDES = ("left", "right")


def _axis_of(joint) -> np.ndarray:
    name = joint.shortname()
    if name.endswith(("RX", "RY", "RZ")):
        return np.eye(3)["XYZ".index(name[-1])]
    if "RevoluteUnaligned" in name:
        return np.asarray(joint.axis, dtype=float)
    raise ValueError(f"arm joint of type {name} is not a revolute joint")


class ArmChain:
    """The kinematic chain chest -> shoulder -> elbow -> hand of one arm."""

    def __init__(self, robot, side: str, hand_frame: str, elbow_frame: str, shoulder_frame: str,
                 chest_frame: str):
        m = robot.model
        hand = m.frames[m.getFrameId(hand_frame)]
        chest = m.frames[m.getFrameId(chest_frame)]
        chain = []
        j = hand.parentJoint
        while j != chest.parentJoint:
            if j <= 0:
                raise ValueError(f"{hand_frame} is not below {chest_frame}")
            chain.append(j)
            j = m.parents[j]
        chain.reverse()
        self.joints = chain
        self.cols = np.array([m.idx_vs[j] - 6 for j in chain])  # columns in joint_names
        self.placements = [(m.jointPlacements[j].rotation.copy(),
                            m.jointPlacements[j].translation.copy()) for j in chain]
        self.axes = [_axis_of(m.joints[j]) for j in chain]
        self.chest_placement = (chest.placement.rotation.copy(), chest.placement.translation.copy())

        def attach(frame_name):
            fr = m.frames[m.getFrameId(frame_name)]
            return chain.index(fr.parentJoint), fr.placement.rotation.copy(), \
                fr.placement.translation.copy()
        self.hand = attach(hand_frame)
        self.elbow = attach(elbow_frame)
        self.shoulder = attach(shoulder_frame)

    def fk(self, chest_rot: np.ndarray, x: np.ndarray):
        """Shoulder-relative hand and elbow positions (B,3) in world axes, and the joint
        axes and origins (B,n,3) for the Jacobian; chest_rot (B,3,3), x (B,n)."""
        Rc, _ = self.chest_placement
        R = chest_rot @ Rc.T                      # the chest's parent joint frame
        p = np.zeros((len(x), 3))
        axes, origins, frames = [], [], []
        for i, ((Rp, tp), axis) in enumerate(zip(self.placements, self.axes)):
            p = p + R @ tp
            R = R @ Rp
            w = R @ axis
            axes.append(w)
            origins.append(p)
            R = R @ _rotation(axis, x[:, i])
            frames.append((R, p))

        def point(att):
            i, _, t = att
            Ri, pi = frames[i]
            return pi + Ri @ t
        sh = point(self.shoulder)
        return point(self.hand) - sh, point(self.elbow) - sh, np.stack(axes, 1), \
            np.stack(origins, 1), sh, self.shoulder[0]


def _rotation(axis, angle):
    """(B,3,3) rotations by ``angle`` (B,) about the unit ``axis`` (3,)."""
    c, s = np.cos(angle), np.sin(angle)
    k = int(np.flatnonzero(np.abs(axis) > 1 - 1e-12)[0]) if np.abs(axis).max() > 1 - 1e-12 else -1
    if k >= 0:
        s = s * np.sign(axis[k])
        i, j = [(1, 2), (2, 0), (0, 1)][k]
        out = np.zeros((len(angle), 3, 3))
        out[:, k, k] = 1.0
        out[:, i, i] = c
        out[:, j, j] = c
        out[:, i, j] = -s
        out[:, j, i] = s
        return out
    K = _skew(axis)
    return np.eye(3) + s[:, None, None] * K + (1 - c)[:, None, None] * (K @ K)


def _skew(a):
    return np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])


def _jac(point_rel, sh, axes, origins, sh_index):
    """d(point - shoulder)/dx (B,3,n): the shoulder moves with the joints above it."""
    p = point_rel + sh
    J = np.cross(axes, p[:, None, :] - origins)
    Js = np.cross(axes, sh[:, None, :] - origins)
    Js[:, sh_index:] = 0.0
    return np.swapaxes(J - Js, 1, 2)


def hand_speed_capacity(chain: ArmChain, chest_rot, x, direction, joint_speed) -> np.ndarray:
    """(B,) the fastest the arm at postures ``x`` (B,n) can move its hand along the unit
    ``direction`` (B,3) with each joint within ``joint_speed`` (n,) rad/s: the sum over
    joints of |J_i . u| v_i (every joint at its bound, each the helpful way)."""
    hand, _, axes, origins, sh, si = chain.fk(chest_rot, x)
    J = _jac(hand, sh, axes, origins, si)
    return np.sum(np.abs(np.einsum("bin,bi->bn", J, direction)) * joint_speed, axis=1)


def solve_batch(chain: ArmChain, chest_rot, hand_t, elbow_t, x0, lo, hi, x_post,
                w_hand, w_elbow, w_post, iterations=15):
    """Damped Gauss-Newton on the arm alone for a batch, joints kept in [lo, hi] (joints
    at a bound the step pushes against are held there). Returns x (B,n), cost (B,)."""
    x = np.clip(x0, lo, hi)
    n = x.shape[1]
    eye = np.eye(n)
    for _ in range(iterations):
        hand, elbow, axes, origins, sh, si = chain.fk(chest_rot, x)
        Jh = _jac(hand, sh, axes, origins, si)
        Je = _jac(elbow, sh, axes, origins, si)
        rh, re = hand_t - hand, elbow_t - elbow
        Jt_h, Jt_e = np.swapaxes(Jh, 1, 2), np.swapaxes(Je, 1, 2)
        H = w_hand * (Jt_h @ Jh) + w_elbow * (Jt_e @ Je) + (w_post + 1e-4) * eye
        g = w_hand * (Jt_h @ rh[..., None])[..., 0] + w_elbow * (Jt_e @ re[..., None])[..., 0] \
            + w_post * (x_post - x)
        dx = np.linalg.solve(H, g[..., None])[..., 0]
        held = ((x <= lo + 1e-9) & (dx < 0)) | ((x >= hi - 1e-9) & (dx > 0))
        if held.any():
            H = H.copy()
            H[held[:, :, None] & np.ones((1, 1, n), bool)] = 0.0
            H[held[:, None, :] & np.ones((1, n, 1), bool)] = 0.0
            H[:, np.arange(n), np.arange(n)] += np.where(held, 1.0, 0.0)
            g = np.where(held, 0.0, g)
            dx = np.linalg.solve(H, g[..., None])[..., 0]
        dx = np.clip(dx, -0.3, 0.3)
        x = np.clip(x + dx, lo, hi)
    hand, elbow, *_ = chain.fk(chest_rot, x)
    cost = w_hand * np.sum((hand_t - hand) ** 2, 1) + w_elbow * np.sum((elbow_t - elbow) ** 2, 1) \
        + w_post * np.sum((x - x_post) ** 2, 1)
    return x, cost


def viterbi(cands: np.ndarray, cost: np.ndarray, step_bound: np.ndarray, move_weight: float
            ) -> np.ndarray:
    """The candidate path (K,) through cands (K,S,n) with costs (K,S) minimising the
    summed cost plus a penalty on moves beyond ``step_bound`` (n,) per key step (and a
    small one on every move)."""
    K, S, _ = cands.shape
    acc = cost[0].copy()
    back = np.zeros((K, S), dtype=int)
    for k in range(1, K):
        d = np.abs(cands[k][:, None, :] - cands[k - 1][None, :, :]) / step_bound  # (S,S,n)
        over = np.maximum(d - 1.0, 0.0)
        trans = 100.0 * np.sum(over ** 2, axis=2) + move_weight * np.sum(d ** 2, axis=2)
        tot = acc[None, :] + trans
        back[k] = np.argmin(tot, axis=1)
        acc = tot[np.arange(S), back[k]] + cost[k]
    path = np.empty(K, dtype=int)
    path[-1] = int(np.argmin(acc))
    for k in range(K - 1, 0, -1):
        path[k - 1] = back[k, path[k]]
    return path


def reference(robot, tasks, chest_rot: np.ndarray, rate_hz: float, stride: int = 8,
              n_seeds: int = 5, weights=(5.0, 10.0, 0.02), chunk: int = 16,
              track_iterations: int = 6) -> np.ndarray | None:
    """(F, n_joints) joint posture: robot.default_q, with each arm's columns replaced by
    the branch-selected arm solution (linearly interpolated between key frames).
    ``tasks``: the Targets' hand and elbow tasks; None when the robot has none."""
    F = len(chest_rot)
    out = np.tile(robot.default_q, (F, 1))
    keys = np.unique(np.concatenate([np.arange(0, F, stride), [F - 1]]))
    K = len(keys)
    found = False
    rng = np.random.default_rng(0)
    for side in SIDES:
        hand = next((t for t in tasks if t.kind == "hand" and t.name.startswith(side)), None)
        elbow = next((t for t in tasks if t.kind == "elbow" and t.name.startswith(side)), None)
        if hand is None:
            continue
        found = True
        chain = ArmChain(robot, side, hand.frame, elbow.frame if elbow else hand.frame,
                         hand.relative_to, robot.role_frame("chest"))
        cols = chain.cols
        lo, hi = robot.safe_lower[cols], robot.safe_upper[cols]
        post = robot.default_q[cols]
        seeds = [post] + [lo + (hi - lo) * rng.uniform(0.1, 0.9, len(cols))
                          for _ in range(n_seeds - 1)]
        S = len(seeds)
        x0 = np.repeat(np.array(seeds)[None], K, axis=0).reshape(K * S, -1)
        Rc = np.repeat(chest_rot[keys], S, axis=0)
        ht = np.repeat(hand.pos[keys], S, axis=0)
        et = np.repeat(elbow.pos[keys], S, axis=0) if elbow is not None else ht
        w_h, w_e, w_p = weights
        if elbow is None:
            w_e = 0.0
        x, cost = solve_batch(chain, Rc, ht, et, x0, lo, hi, post, w_h, w_e, w_p)
        fresh, fresh_cost = x.reshape(K, S, -1), cost.reshape(K, S)
        # Continuous tracks: each fresh solution of a chunk's first key followed key by
        # key (warm started), all chunks side by side. They carry a branch on through
        # frames where no fresh seed finds it.
        starts = np.arange(0, K, chunk)
        tracks = np.empty_like(fresh)
        tracks_cost = np.empty_like(fresh_cost)
        tracks[starts], tracks_cost[starts] = fresh[starts], fresh_cost[starts]
        for i in range(1, chunk):
            at = starts + i
            at = at[at < K]
            if not len(at):         # fewer keys than a chunk (a capture under ~1 s)
                break
            prev = tracks[at - 1].reshape(len(at) * S, -1)
            sel = np.repeat(keys[at], S)
            xt, ct = solve_batch(chain, chest_rot[sel], hand.pos[sel],
                                 (elbow.pos if elbow is not None else hand.pos)[sel], prev,
                                 lo, hi, post, w_h, w_e, w_p, iterations=track_iterations)
            tracks[at], tracks_cost[at] = xt.reshape(len(at), S, -1), ct.reshape(len(at), S)
        cands = np.concatenate([fresh, tracks], axis=1)
        cost = np.concatenate([fresh_cost, tracks_cost], axis=1)
        step_bound = robot.safe_velocity[cols] * max(1, stride) / rate_hz
        path = viterbi(cands, cost, step_bound, 1e-3)
        chosen = cands[np.arange(K), path]
        for c, col in enumerate(cols):
            out[:, col] = np.interp(np.arange(F), keys, chosen[:, c])
    return out if found else None

