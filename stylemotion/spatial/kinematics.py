"""Forward kinematics of a short joint chain, batched over many configurations at once.

The spatial optimisation evaluates the right arm + torso chain on hundreds of samples
per residual (and on every finite-difference perturbation of them), with the base and
every other joint fixed. Pinocchio, called once per configuration from Python, spends
most of that time in the call overhead; here the same kinematics — the joint placements,
axes and frame placements read from the pinocchio model, the rest of the body folded in
as constants at the fixed posture — run as a few numpy operations on (K, 3, 3) arrays.
tests/test_spatial_kinematics.py checks it against pinocchio to 1e-9 m.
"""
from __future__ import annotations

import numpy as np
import pinocchio as pin

_AXES = {"X": np.array([1.0, 0.0, 0.0]), "Y": np.array([0.0, 1.0, 0.0]),
         "Z": np.array([0.0, 0.0, 1.0])}


def _joint_axis(joint) -> tuple[str, np.ndarray]:
    """("R" | "P", unit axis in the joint frame) of a one-axis pinocchio joint."""
    short = joint.shortname()
    for kind, prefix in (("R", "JointModelR"), ("P", "JointModelP")):
        if short in (prefix + "X", prefix + "Y", prefix + "Z"):
            return kind, _AXES[short[-1]]
    if short == "JointModelRevoluteUnaligned":
        return "R", np.asarray(joint.extract().axis, float)
    if short == "JointModelPrismaticUnaligned":
        return "P", np.asarray(joint.extract().axis, float)
    raise ValueError(f"batched kinematics: unsupported joint type {short}")


class ChainKinematics:
    """World placements of chosen frames as functions of the chain joints only.

    ``chain_joints``: pinocchio joint ids that vary (columns of Q, in this order);
    ``qfull``: the fixed configuration of everything else; ``frames``: frame ids."""

    def __init__(self, model, chain_joints, qfull, frames):
        data = model.createData()
        pin.framesForwardKinematics(model, data, np.asarray(qfull, float))
        self.chain_joints = [int(j) for j in chain_joints]
        col = {j: i for i, j in enumerate(self.chain_joints)}
        moving = set()
        for j in range(1, model.njoints):
            if j in col or model.parents[j] in moving:
                moving.add(j)
        self.frames = [int(f) for f in frames]
        # each frame hangs from its nearest chain joint through constant placements
        # (joints off the chain, e.g. the left arm for the left shoulder, stay fixed)
        self.frame_info = []
        for f in self.frames:
            fr = model.frames[f]
            j, M = fr.parentJoint, fr.placement
            if j not in moving:
                m = data.oMf[f]
                self.frame_info.append((None, np.array(m.rotation), np.array(m.translation)))
                continue
            while j not in col:
                M = data.liMi[j] * M
                j = model.parents[j]
            self.frame_info.append((j, np.array(M.rotation), np.array(M.translation)))
        needed = set()
        for j, *_ in self.frame_info:
            while j in moving and j not in needed:
                needed.add(j)
                j = model.parents[j]
        # steps in topological order (pinocchio numbers parents first)
        self.steps = []
        for j in sorted(needed):
            parent = model.parents[j]
            if j in col:
                kind, axis = _joint_axis(model.joints[j])
                local = model.jointPlacements[j]
            else:                                # fixed joint between chain joints
                kind, axis, local = None, None, data.liMi[j]
            step = {"joint": j, "parent": parent, "col": col.get(j), "kind": kind,
                    "axis": axis, "R": np.array(local.rotation), "p": np.array(local.translation),
                    "fixed": None, "cols": None}
            if parent not in moving:
                # the parent is fixed: the joint's zero placement is a constant
                base = data.oMi[parent]
                step["fixed"] = (np.array(base.rotation) @ step["R"],
                                 np.array(base.rotation) @ step["p"] + np.array(base.translation))
            if kind == "R" and np.count_nonzero(axis) == 1:
                i = int(np.flatnonzero(axis)[0])
                step["cols"] = ((i + 1) % 3, (i + 2) % 3, float(axis[i]), i)
            self.steps.append(step)
        self.n = len(self.chain_joints)

    def _joints(self, Q):
        """{joint: (R (K,3,3), p (K,3), world axis (K,3) or None)}."""
        Q = np.asarray(Q, float)
        K = Q.shape[0]
        out = {}
        for s in self.steps:
            if s["fixed"] is not None:
                R0c, p0c = s["fixed"]
                R0 = np.broadcast_to(R0c, (K, 3, 3))
                p0 = np.broadcast_to(p0c, (K, 3))
            else:
                Rp, pp, _ = out[s["parent"]]
                R0 = Rp @ s["R"]
                p0 = Rp @ s["p"] + pp
            if s["col"] is None:
                out[s["joint"]] = (R0, p0, None)
                continue
            q = Q[:, s["col"]]
            if s["kind"] == "P":
                axis_w = R0 @ s["axis"]                           # (K, 3)
                out[s["joint"]] = (R0, p0 + axis_w * q[:, None], axis_w)
                continue
            c, sn = np.cos(q)[:, None], np.sin(q)[:, None]
            if s["cols"] is not None:
                # rotation about a coordinate axis: mix the two other columns
                u, v, sign, i = s["cols"]
                if sign < 0:
                    sn = -sn
                R = np.empty((K, 3, 3))
                R[:, :, i] = R0[:, :, i]
                axis_w = R[:, :, i] if sign > 0 else -R[:, :, i]  # the axis is unmoved
                R[:, :, u] = c * R0[:, :, u] + sn * R0[:, :, v]
                R[:, :, v] = c * R0[:, :, v] - sn * R0[:, :, u]
            else:
                a = s["axis"]
                axis_w = R0 @ a
                ax = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
                Rl = (np.eye(3)[None] + sn[:, :, None] * ax[None]
                      + (1 - c)[:, :, None] * (ax @ ax)[None])
                R = R0 @ Rl
            out[s["joint"]] = (R, p0, axis_w)
        return out

    def placements(self, Q) -> tuple[np.ndarray, np.ndarray]:
        """World rotations (K, F, 3, 3) and positions (K, F, 3) of the frames."""
        Q = np.atleast_2d(np.asarray(Q, float))
        K = Q.shape[0]
        joints = self._joints(Q)
        rot = np.empty((K, len(self.frames), 3, 3))
        pos = np.empty((K, len(self.frames), 3))
        for i, (j, Rf, pf) in enumerate(self.frame_info):
            if j is None:
                rot[:, i], pos[:, i] = Rf, pf
            else:
                R, p, _ = joints[j]
                rot[:, i] = R @ Rf
                pos[:, i] = R @ pf + p
        return rot, pos

    def positions(self, Q) -> np.ndarray:
        """World positions (K, F, 3) of the frames."""
        Q = np.atleast_2d(np.asarray(Q, float))
        joints = self._joints(Q)
        pos = np.empty((Q.shape[0], len(self.frames), 3))
        for i, (j, _Rf, pf) in enumerate(self.frame_info):
            if j is None:
                pos[:, i] = pf
            else:
                R, p, _ = joints[j]
                pos[:, i] = R @ pf + p
        return pos

    def position_jacobians(self, Q, frame_index: int) -> tuple[np.ndarray, np.ndarray]:
        """Positions (K, 3) and linear Jacobians (K, 3, n chain joints), world axes,
        of frame ``frames[frame_index]``: axis x (point - joint origin) per revolute
        joint above the frame, the axis itself per prismatic joint."""
        Q = np.atleast_2d(np.asarray(Q, float))
        joints = self._joints(Q)
        j, _Rf, pf = self.frame_info[frame_index]
        K = Q.shape[0]
        jac = np.zeros((K, 3, self.n))
        if j is None:
            return np.broadcast_to(pf, (K, 3)).copy(), jac
        R, p, _ = joints[j]
        x = R @ pf + p
        by_joint = {s["joint"]: s for s in self.steps}
        while j in by_joint:
            s = by_joint[j]
            Rj, pj, axis_w = joints[j]
            if s["col"] is not None:
                jac[:, :, s["col"]] = (axis_w if s["kind"] == "P"
                                       else np.cross(axis_w, x - pj))
            j = s["parent"]
        return x, jac
