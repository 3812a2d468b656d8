"""The robot side of the spatial style: the right arm and torso chain with the base and
legs fixed in the default posture, key-frame IK onto skill parameters, reconstruction.

Key-frame IK solves  min_q sum_i w_i^2 (phi_i(q) - s_i)^2 + reg |q - q_prev|^2  over the
chain joints inside the safety band, where phi are the posture features measured on the
robot's frames exactly as on a person (stylemotion.spatial.features) and w_i = 1/sigma_i
of the style: a parameter the robot cannot meet (torso roll on TALOS, which has no roll
joint; the stance, with the base fixed) gives way where the person varies most.
Damped Gauss-Newton steps, each a box QP (stylemotion.retarget.boxqp).
"""
from __future__ import annotations

import numpy as np
from scipy.interpolate import CubicSpline

from stylemotion.motion import RobotMotion
from stylemotion.retarget.boxqp import solve_box_qp
from stylemotion.spatial.features import ANGLE_FEATURES, POSTURE_FEATURES, posture_features
from stylemotion.spatial.kinematics import ChainKinematics
from stylemotion.spatial.taskmodel import robot_arm_length, robot_point_frames

ANGLE_IDX = np.array([f in ANGLE_FEATURES for f in POSTURE_FEATURES])
BAND_MARGIN = 0.985       # key-frame IK stays this fraction inside the safety band
PAD_S = 0.3               # the motion holds its first and last posture this long
ARM_CAPSULES = ("right_upper_arm", "right_forearm", "right_hand")
BODY_CAPSULES = ("torso", "pelvis", "left_thigh", "right_thigh")


class ArmChain:
    """Right arm + torso joints of a robot (the chain from the base to the right hand)."""

    def __init__(self, robot):
        self.robot = robot
        model = robot.model
        self.frames = robot_point_frames(robot)
        self.fids = [robot.frame_id(f) for f in self.frames]
        joint = model.frames[robot.frame_id(robot.role_frame("right_hand"))].parentJoint
        chain = []
        while joint > 1:                       # joint 1 is the free-flyer root
            chain.append(joint)
            joint = model.parents[joint]
        self.joint_ids = sorted(chain)
        self.index = np.array([j - 2 for j in self.joint_ids])          # into robot.joint_names
        self.names = [robot.joint_names[i] for i in self.index]
        self.base = robot.default_configuration()
        self.default = robot.default_q[self.index].copy()
        centre, half = robot.centre[self.index], robot.half_range[self.index]
        lo = robot.safe_lower[self.index]
        hi = robot.safe_upper[self.index]
        self.lo = centre + BAND_MARGIN * (lo - centre)
        self.hi = centre + BAND_MARGIN * (hi - centre)
        self.centre, self.half = centre, half
        self.velocity = robot.velocity_limit[self.index]
        self.safe_velocity = robot.safe_velocity[self.index]
        self.arm_length = robot_arm_length(robot)
        self.default = np.clip(self.default, self.lo, self.hi)
        cap = {c.name: c for c in robot.capsules}
        self.pairs = [(a, b) for a in ARM_CAPSULES for b in BODY_CAPSULES
                      if a in cap and b in cap]
        self.capsule_links = sorted({cap[n].link for p in self.pairs for n in p})
        self.capsule_fids = {l: robot.frame_id(l) for l in self.capsule_links}
        self.caps = cap
        self.hand_fid = robot.frame_id(robot.role_frame("right_hand"))
        self.nj = len(self.index)
        # batched kinematics of the frames used: body points, hand, capsule links
        self.n_points = len(self.fids)
        link_order = list(self.capsule_links)
        self.kin = ChainKinematics(model, self.joint_ids, self.base,
                                   self.fids + [self.hand_fid]
                                   + [self.capsule_fids[l] for l in link_order])
        self._cap_names = sorted({n for p in self.pairs for n in p})
        self._cap_frame = {n: self.n_points + 1 + link_order.index(cap[n].link)
                           for n in self._cap_names}
        self._cap_idx = np.array([self._cap_frame[n] for n in self._cap_names], dtype=int)
        self._cap_a = np.array([cap[n].a for n in self._cap_names], float).reshape(-1, 3)
        self._cap_b = np.array([cap[n].b for n in self._cap_names], float).reshape(-1, 3)
        self._pair_a = np.array([self._cap_names.index(a) for a, _ in self.pairs], dtype=int)
        self._pair_b = np.array([self._cap_names.index(b) for _, b in self.pairs], dtype=int)
        self._pair_radii = np.array([cap[a].radius + cap[b].radius for a, b in self.pairs])

    # ------------------------------------------------------------- kinematics
    def full(self, qc: np.ndarray) -> np.ndarray:
        qfull = self.base.copy()
        qfull[7 + self.index] = qc
        return qfull

    def points(self, qc: np.ndarray) -> np.ndarray:
        """Body points (8, 3) of a chain posture, or (..., 8, 3) of many."""
        qc = np.asarray(qc, float)
        pos = self.kin.positions(qc.reshape(-1, self.nj))[:, :self.n_points]
        return pos.reshape(qc.shape[:-1] + pos.shape[1:])

    def features(self, qc: np.ndarray) -> np.ndarray:
        """Posture features (11,) of a chain posture, or (..., 11) of many."""
        return posture_features(self.points(qc), self.arm_length)

    def hand_positions(self, Q: np.ndarray) -> np.ndarray:
        return self.kin.positions(Q)[:, self.n_points]

    def hand_jacobians(self, Q: np.ndarray) -> np.ndarray:
        """(K, 3, chain joints) linear Jacobians of the right hand (world axes)."""
        return self.kin.position_jacobians(Q, self.n_points)[1]

    def capsule_segments(self, Q: np.ndarray) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """World end points (K,3), (K,3) of every capsule in the arm-body pairs."""
        rot, pos = self.kin.placements(Q)
        out = {}
        for n in self._cap_names:
            c = self.caps[n]
            i = self._cap_frame[n]
            out[n] = (rot[:, i] @ c.a + pos[:, i], rot[:, i] @ c.b + pos[:, i])
        return out

    def clearances(self, Q: np.ndarray) -> np.ndarray:
        """(K, pairs) surface distances of the arm-body capsule pairs (segment distance
        minus both radii; > 0 apart)."""
        Q = np.atleast_2d(np.asarray(Q, float))
        rot, pos = self.kin.placements(Q)
        K = len(Q)
        # end points of every capsule, then all pairs in one vectorised distance call
        R, p = rot[:, self._cap_idx], pos[:, self._cap_idx]
        ends_a = np.einsum("kcij,cj->kci", R, self._cap_a) + p
        ends_b = np.einsum("kcij,cj->kci", R, self._cap_b) + p
        ia, ib = self._pair_a, self._pair_b
        d = segment_distances(ends_a[:, ia].reshape(-1, 3), ends_b[:, ia].reshape(-1, 3),
                              ends_a[:, ib].reshape(-1, 3), ends_b[:, ib].reshape(-1, 3))
        return d.reshape(K, len(self.pairs)) - self._pair_radii

    # ------------------------------------------------------------- IK
    def ik(self, target: np.ndarray, weight: np.ndarray, q0: np.ndarray | None = None,
           iterations: int = 40, reg: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
        """Joint angles (chain) whose features come closest to ``target`` (weighted)."""
        q = np.clip(self.default if q0 is None else np.asarray(q0, float), self.lo, self.hi)
        q_ref = q.copy()
        n = len(q)
        h = 1e-6
        eye = np.eye(n)

        def residual(f):
            d = f - target
            d[ANGLE_IDX] = (d[ANGLE_IDX] + np.pi) % (2 * np.pi) - np.pi
            return weight * d

        f = self.features(q)
        e = residual(f)
        cost = e @ e + reg * np.sum((q - q_ref) ** 2)
        mu = 1e-4
        active = None
        for _ in range(iterations):
            fj = self.features(q[None] + h * eye)
            dj = fj - f
            dj[:, ANGLE_IDX] = (dj[:, ANGLE_IDX] + np.pi) % (2 * np.pi) - np.pi
            J = (weight[None, :] * dj / h).T                   # (features, n)
            H = J.T @ J + (reg + mu) * eye
            g = -(J.T @ e) - reg * (q - q_ref)
            dq, active, _ = solve_box_qp(H, g, self.lo - q, self.hi - q, active)
            q_new = np.clip(q + dq, self.lo, self.hi)
            f_new = self.features(q_new)
            e_new = residual(f_new)
            cost_new = e_new @ e_new + reg * np.sum((q_new - q_ref) ** 2)
            if cost_new <= cost:
                done = cost - cost_new < 1e-10 * (1 + cost) or np.abs(dq).max() < 1e-7
                q, f, e, cost = q_new, f_new, e_new, cost_new
                mu = max(mu * 0.3, 1e-7)
                if done:
                    break
            else:
                mu *= 10.0
                if mu > 1e4:
                    break
        return q, f

    # ------------------------------------------------------------- trajectory
    def spline(self, key_times: np.ndarray, key_q: np.ndarray) -> CubicSpline:
        """Natural cubic spline (thesis §4.3.2) through the key postures."""
        return CubicSpline(np.asarray(key_times, float), np.asarray(key_q, float),
                           bc_type="natural", axis=0)

    def motion(self, key_times, key_q, rate_hz: float = 120.0, pad_s: float = PAD_S,
               metadata: dict | None = None) -> RobotMotion:
        """The whole robot motion: key postures joined by the spline, held ``pad_s``
        before and after; every other joint in the default posture, base fixed."""
        sp = self.spline(key_times, key_q)
        t0, t1 = float(key_times[0]), float(key_times[-1])
        n_pad = int(round(pad_s * rate_hz))
        n_in = int(np.floor((t1 - t0) * rate_hz + 1e-9)) + 1
        t_in = t0 + np.arange(n_in) / rate_hz
        qc = np.vstack([np.repeat(sp(t0)[None], n_pad, 0), sp(t_in),
                        np.repeat(sp(t1)[None], n_pad, 0)])
        # the spline ends between frames: finish on the last key posture exactly
        qc[n_pad + n_in:] = key_q[-1]
        robot = self.robot
        q = np.tile(robot.default_q, (len(qc), 1))
        q[:, self.index] = qc
        base_pos, base_quat, _ = robot.split(self.base)
        return RobotMotion(rate_hz=rate_hz, base_pos=np.tile(base_pos, (len(q), 1)),
                           base_quat=np.tile(base_quat, (len(q), 1)),
                           joint_names=robot.joint_names, q=q, metadata=dict(metadata or {}))


def segment_distances(p1, q1, p2, q2) -> np.ndarray:
    """Closest distances between segments p1-q1 and p2-q2, vectorised over rows."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a = np.sum(d1 * d1, -1)
    e = np.sum(d2 * d2, -1)
    f = np.sum(d2 * r, -1)
    c = np.sum(d1 * r, -1)
    b = np.sum(d1 * d2, -1)
    a_s, e_s = np.maximum(a, 1e-12), np.maximum(e, 1e-12)
    denom = a * e - b * b
    s = np.where(denom > 1e-12, np.clip((b * f - c * e) / np.maximum(denom, 1e-12), 0, 1), 0.0)
    t = (b * s + f) / e_s
    low, high = t < 0, t > 1
    t = np.clip(t, 0, 1)
    s = np.where(low, np.clip(-c / a_s, 0, 1), np.where(high, np.clip((b - c) / a_s, 0, 1), s))
    return np.linalg.norm(p1 + d1 * s[:, None] - (p2 + d2 * t[:, None]), axis=-1)
