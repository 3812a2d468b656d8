"""BVH writer: a Capture on the common skeleton as a BVH file (z-up, metres).

The hierarchy is the common skeleton (``stylemotion.skeleton.PARENT``), joints named
as in COMMON_JOINTS, root ``pelvis`` with 6 channels, every other joint 3 rotation
channels. The rest pose (OFFSETs) is the first frame with each bone at its median
length, so frame 1 has all rotations zero. Rotations are solved from the positions:

- a joint with one child turns its bone onto the child's direction by the smallest
  rotation from its previous frame's orientation (parallel transport in time), so the
  twist about the bone never jumps;
- a joint with several children (pelvis, chest) takes the rotation that best maps its
  rest bones onto the current ones (Kabsch / SVD);
- an end joint (head, hands, toes) keeps its parent's orientation.

With constant bone lengths and rigid pelvis/chest (true of every capture the readers
produce from a BVH, and of the synthetic samples) forward kinematics of the file gives
the joint positions back exactly, up to the printed decimals (~1e-5 m).

Euler angles: per joint the order whose middle angle stays farthest from +-90 degrees
over the motion (the root keeps the heading first); each frame picks the equivalent
angle triple closest to the previous frame, so the curves are continuous.
"""
from __future__ import annotations

import io
import warnings
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation

from stylemotion.capture.model import Capture
from stylemotion.errors import StylemotionError
from stylemotion.export.atomic import atomic_write
from stylemotion.skeleton import COMMON_JOINTS, PARENT

# Euler orders tried per joint (the one farthest from gimbal lock is written); the
# root keeps the heading (Z) first so turning on the spot never locks.
ROOT_ORDERS = ("ZYX", "ZXY")
JOINT_ORDERS = ("XZY", "YZX", "ZXY", "ZYX", "XYZ", "YXZ")
HEAD_TOP_M = 0.10          # head End Site: the head top, this far beyond the head joint
HAND_TIP_FRACTION = 0.5    # hand End Site: fingertips, this fraction of wrist->hand beyond
TOE_TIP_FRACTION = 0.35    # toe End Site: toe tip, this fraction of ankle->toe ahead ...
TOE_TIP_MAX_DROP_M = 0.06  # ... and down to the floor (at most this far) in frame 1


def _children() -> dict[str, list[str]]:
    out: dict[str, list[str]] = {j: [] for j in COMMON_JOINTS}
    for joint in COMMON_JOINTS:
        parent = PARENT[joint]
        if parent is not None:
            out[parent].append(joint)
    return out


def _depth_first() -> list[str]:
    children = _children()
    order, stack = [], ["pelvis"]
    while stack:
        joint = stack.pop()
        order.append(joint)
        stack.extend(reversed(children[joint]))
    return order


def _resample(positions: np.ndarray, rate: float, new_rate: float) -> np.ndarray:
    n = positions.shape[0]
    if n < 2 or np.isclose(rate, new_rate, rtol=1e-9):
        return positions
    t = np.arange(n) / rate
    t_new = np.arange(int(np.floor(t[-1] * new_rate + 1e-6)) + 1) / new_rate
    if n < 4:
        flat = positions.reshape(n, -1)
        return np.stack([np.interp(t_new, t, c) for c in flat.T], 1).reshape(
            (len(t_new),) + positions.shape[1:])
    return CubicSpline(t, positions, axis=0)(t_new)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def _qmul(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Hamilton products of quaternions (N, 4) as w, x, y, z."""
    pw, pv = p[:, :1], p[:, 1:]
    qw, qv = q[:, :1], q[:, 1:]
    return np.concatenate([pw * qw - np.sum(pv * qv, axis=1, keepdims=True),
                           pw * qv + qw * pv + _cross(pv, qv)], axis=1)


def _qrotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Vectors v (N, 3) rotated by unit quaternions q (N, 4)."""
    w, u = q[:, :1], q[:, 1:]
    t = 2.0 * _cross(u, v)
    return v + w * t + _cross(u, t)


def _swing(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotations (quaternions, N x 4) taking unit vectors a onto b."""
    q = np.concatenate([1.0 + np.sum(a * b, axis=1, keepdims=True), _cross(a, b)], axis=1)
    small = q[:, 0] < 1e-9                     # antiparallel: half turn about any normal
    if np.any(small):
        perp = np.cross(a[small], [1.0, 0.0, 0.0])
        weak = np.linalg.norm(perp, axis=1) < 1e-6
        perp[weak] = np.cross(a[small][weak], [0.0, 1.0, 0.0])
        q[small] = np.concatenate([np.zeros((len(perp), 1)), _unit(perp)], axis=1)
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _transported(rest: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Quaternions (F, N, 4) turning rest directions (N, 3) onto current (F, N, 3),
    each frame by the smallest rotation from the previous frame's (no twist jumps)."""
    n_frames, n = current.shape[:2]
    out = np.empty((n_frames, n, 4))
    q = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
    for f in range(n_frames):
        q = _qmul(_swing(_qrotate(q, rest), current[f]), q)
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        out[f] = q
    return out


def _qconj(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def _kabsch(rest: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Rotations (F, 3, 3) best mapping rest vectors (K, 3) onto current (F, K, 3)."""
    h = np.einsum("ka,fkb->fab", rest, current)        # sum_k rest_k current_k^T
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.einsum("fab,fbc->fac", vt.transpose(0, 2, 1),
                                        u.transpose(0, 2, 1))))
    fix = np.ones((h.shape[0], 3))
    fix[:, 2] = d
    return np.einsum("fab,fb,fbc->fac", vt.transpose(0, 2, 1), fix, u.transpose(0, 2, 1))


def _euler(rot: Rotation, order: str) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")      # gimbal lock: still an exact decomposition
        return rot.as_euler(order, degrees=True)


def _best_order(rot: Rotation, orders: tuple[str, ...]) -> tuple[str, np.ndarray]:
    """The Euler order whose middle angle stays farthest from gimbal lock (+-90 deg)
    over the whole motion, and the angles in it."""
    best = None
    for seq in orders:
        e = _euler(rot, seq)
        worst = float(np.max(np.abs(e[:, 1]))) if len(e) else 0.0
        if best is None or worst < best[0] - 1e-9:
            best = (worst, seq, e)
    return best[1], best[2]


def _continuous(e: np.ndarray) -> np.ndarray:
    """Euler angles (F, J, 3) in degrees made continuous: per frame and joint the
    equivalent triple (a, b, c) or (a + 180, 180 - b, c + 180), shifted by whole
    turns, that is nearest the previous frame."""
    alt = np.stack([e[..., 0] + 180.0, 180.0 - e[..., 1], e[..., 2] + 180.0], axis=-1)
    out = np.empty_like(e)
    prev = np.zeros(e.shape[1:])
    for f in range(e.shape[0]):
        c1 = e[f] - 360.0 * np.round((e[f] - prev) / 360.0)
        c2 = alt[f] - 360.0 * np.round((alt[f] - prev) / 360.0)
        near = (((c1 - prev) ** 2).sum(axis=1) <= ((c2 - prev) ** 2).sum(axis=1))[:, None]
        prev = np.where(near, c1, c2)
        out[f] = prev
    return out


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
                     a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], axis=1)


def bvh_channels(capture: Capture, rate_hz: float | None = None):
    """The BVH content of a capture without writing it.

    Returns (order, offsets, end_sites, motion, rate, sequences): joint names in file
    order, their OFFSETs (J, 3) in metres, End Site offsets {joint: (3,)}, the MOTION
    values (F, 6 + 3 (J - 1)) in file channel order, the frame rate, and each joint's
    Euler order (e.g. "XZY": channels Xrotation Zrotation Yrotation).
    """
    missing = [j for j in COMMON_JOINTS if j not in capture.joint_names]
    if missing:
        raise StylemotionError(f"cannot write BVH: the capture lacks {', '.join(missing)}")
    idx = [capture.joint_names.index(j) for j in COMMON_JOINTS]
    positions = np.asarray(capture.positions, dtype=float)[:, idx]
    if positions.shape[0] == 0:
        raise StylemotionError("cannot write BVH: the capture has no frames")
    if not np.isfinite(positions).all():
        raise StylemotionError("cannot write BVH: the capture has non-finite positions")
    rate = float(rate_hz or capture.rate_hz)
    if rate <= 0:
        raise StylemotionError(f"cannot write BVH at {rate} Hz: the rate must be positive")
    positions = _resample(positions, float(capture.rate_hz), rate)
    n_frames = positions.shape[0]
    jx = {j: i for i, j in enumerate(COMMON_JOINTS)}
    children = _children()
    order = _depth_first()

    # Rest pose: first-frame bone directions with median bone lengths.
    offsets = np.zeros((len(COMMON_JOINTS), 3))
    for joint, parent in PARENT.items():
        if parent is None:
            continue
        bone = positions[:, jx[joint]] - positions[:, jx[parent]]
        length = float(np.median(np.linalg.norm(bone, axis=1)))
        offsets[jx[joint]] = _unit(bone[0]) * length

    # World (F, 4) and local (F, 4) quaternions, tree level by level (parents first).
    world: dict[str, np.ndarray] = {}
    local: dict[str, np.ndarray] = {}
    level = {"pelvis": 0}
    for joint in order[1:]:
        level[joint] = level[PARENT[joint]] + 1
    flat = lambda q: q.reshape(-1, 4)                       # noqa: E731
    for depth in range(max(level.values()) + 1):
        joints = [j for j in order if level[j] == depth]
        for joint in joints:
            kids = children[joint]
            if len(kids) >= 2 or PARENT[joint] is None:
                p = positions[:, jx[joint]]
                rest = np.stack([offsets[jx[k]] for k in kids])
                cur = np.stack([positions[:, jx[k]] - p for k in kids], axis=1)
                world[joint] = Rotation.from_matrix(_kabsch(rest, cur)).as_quat(scalar_first=True)
            elif not kids:
                world[joint] = world[PARENT[joint]]
        # One child: the bone's direction in the parent's frame, reached by the
        # smallest turn from the previous frame (no twist about the bone appears).
        single = [j for j in joints if len(children[j]) == 1 and PARENT[j] is not None]
        if single:
            parent_q = np.stack([world[PARENT[j]] for j in single], axis=1)   # (F, n, 4)
            cur = np.stack([positions[:, jx[children[j][0]]] - positions[:, jx[j]]
                            for j in single], axis=1)
            cur_local = _qrotate(flat(_qconj(parent_q)), cur.reshape(-1, 3)).reshape(cur.shape)
            rest = _unit(np.stack([offsets[jx[children[j][0]]] for j in single]))
            loc = _transported(rest, _unit(cur_local))
            wq = _qmul(flat(parent_q), flat(loc)).reshape(loc.shape)
            for k, joint in enumerate(single):
                local[joint] = loc[:, k]
                world[joint] = wq[:, k]
        for joint in joints:
            if joint not in local:
                parent = PARENT[joint]
                local[joint] = world[joint] if parent is None else \
                    _qmul(_qconj(world[parent]), world[joint])

    angles, sequences = [], []
    for joint in order:
        rot = Rotation.from_quat(local[joint], scalar_first=True)
        seq, e = _best_order(rot, ROOT_ORDERS if PARENT[joint] is None else JOINT_ORDERS)
        angles.append(e)
        sequences.append(seq)
    angles = _continuous(np.stack(angles, axis=1))
    motion = np.concatenate([positions[:, jx["pelvis"]], angles.reshape(n_frames, -1)], axis=1)

    end_sites = {}
    for joint in order:
        if children[joint]:
            continue
        bone = offsets[jx[joint]]
        if joint == "head":
            end = _unit(bone) * HEAD_TOP_M
        elif joint.endswith("_hand"):
            end = bone * HAND_TIP_FRACTION
        elif joint.endswith("_toe"):
            # Toe tip on the floor in frame 1 (the reader finds the floor from it).
            end = np.array([bone[0], bone[1], 0.0]) * TOE_TIP_FRACTION
            toe_z = positions[0, jx[joint], 2]
            end[2] = -float(np.clip(toe_z, 0.0, TOE_TIP_MAX_DROP_M))
        else:
            end = bone * 0.2
        end_sites[joint] = end
    return order, offsets[[jx[j] for j in order]], end_sites, motion, rate, sequences


def save_bvh(capture: Capture, path, rate_hz: float | None = None) -> Path:
    """Write ``capture`` as BVH (metres, z-up) at ``rate_hz`` (default: its own rate).

    Written atomically: a failure never leaves a partial file at ``path``.
    """
    path = Path(path)
    order, offsets, end_sites, motion, rate, sequences = bvh_channels(capture, rate_hz)
    out = io.StringIO()
    depth = {}
    lines = ["HIERARCHY"]
    open_stack: list[str] = []
    for k, joint in enumerate(order):
        parent = PARENT[joint]
        while open_stack and open_stack[-1] != parent:
            lines.append("  " * (len(open_stack) - 1) + "}")
            open_stack.pop()
        level = len(open_stack)
        depth[joint] = level
        pad = "  " * level
        lines.append(f"{pad}{'ROOT' if parent is None else 'JOINT'} {joint}")
        lines.append(f"{pad}{{")
        off = np.zeros(3) if parent is None else offsets[k]
        lines.append(f"{pad}  OFFSET {off[0]:.6f} {off[1]:.6f} {off[2]:.6f}")
        rot = " ".join(f"{a}rotation" for a in sequences[k])
        if parent is None:
            lines.append(f"{pad}  CHANNELS 6 Xposition Yposition Zposition {rot}")
        else:
            lines.append(f"{pad}  CHANNELS 3 {rot}")
        if joint in end_sites:
            e = end_sites[joint]
            lines += [f"{pad}  End Site", f"{pad}  {{",
                      f"{pad}    OFFSET {e[0]:.6f} {e[1]:.6f} {e[2]:.6f}", f"{pad}  }}"]
        open_stack.append(joint)
    while open_stack:
        lines.append("  " * (len(open_stack) - 1) + "}")
        open_stack.pop()
    lines += ["MOTION", f"Frames: {motion.shape[0]}", f"Frame Time: {1.0 / rate:.8f}"]
    out.write("\n".join(lines) + "\n")
    fmt = ["%.6f"] * 3 + ["%.4f"] * (motion.shape[1] - 3)
    np.savetxt(out, motion, fmt=fmt, delimiter=" ")
    text = out.getvalue().replace("-0.0000 ", "0.0000 ")
    with atomic_write(path, "w", encoding="ascii", newline="\n") as handle:
        handle.write(text)
    return path
