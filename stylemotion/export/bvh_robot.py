"""BVH of the robot's kinematic tree, for viewing a robot motion in Blender.

One BVH joint per moving link of the robot, along pinocchio's kinematic tree (the
URDF tree with fixed joints merged): the ROOT is the root link (6 channels), every
other BVH joint is the child link of one URDF joint, named after that link. OFFSET is
the joint's position in its parent link frame (the URDF joint origin); the three
rotation channels ``Zrotation Yrotation Xrotation`` (degrees, R = Rz Ry Rx, intrinsic)
are the link's whole rotation relative to its parent, i.e. the joint origin's fixed
rotation times the joint's own rotation. A leaf link gets an End Site at its farthest
frame (sole, gripper, ...), so the bones have a visible length in Blender.

Units: metres (Blender's unit; import with scale 1). Axes: BVH's usual Y-up, so
Blender's default BVH import (forward -Z, up Y) puts the robot upright on Blender's
floor with the world's x, y, z exactly Blender's X, Y, Z: BVH (X, Y, Z) = world
(x, z, -y). Frame Time = 1 / export rate.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stylemotion.errors import StylemotionError
from stylemotion.export.atomic import atomic_write
from stylemotion.export.common import number, output_path, prepared, robot_model
from stylemotion.motion import RobotMotion

EXTENSION = ".bvh"
# World (z-up) -> BVH (y-up) rotation; its inverse is its transpose.
WORLD_TO_BVH = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])


@dataclass
class _Tree:
    joint_ids: list[int]          # pinocchio joint ids in BVH (depth-first) order
    names: list[str]              # BVH joint names (child link of each joint)
    end_sites: dict[int, np.ndarray]


def _tree(model) -> _Tree:
    import pinocchio as pin
    children: dict[int, list[int]] = {}
    for j in range(2, model.njoints):
        children.setdefault(int(model.parents[j]), []).append(j)
    body_name, far_frame = {}, {}
    for frame in model.frames:
        j = int(frame.parentJoint)
        if frame.type == pin.FrameType.BODY and j not in body_name \
                and np.allclose(frame.placement.homogeneous, np.eye(4), atol=1e-12):
            body_name[j] = frame.name
        if frame.type in (pin.FrameType.BODY, pin.FrameType.OP_FRAME, pin.FrameType.FIXED_JOINT):
            p = frame.placement.translation
            if j not in far_frame or np.linalg.norm(p) > np.linalg.norm(far_frame[j]):
                far_frame[j] = p.copy()
    for j in range(2, model.njoints):
        joint = model.joints[j]
        if joint.shortname() not in ("JointModelRX", "JointModelRY", "JointModelRZ",
                                     "JointModelRevoluteUnaligned", "JointModelRUBX",
                                     "JointModelRUBY", "JointModelRUBZ",
                                     "JointModelRevoluteUnboundedUnaligned"):
            raise StylemotionError(
                f"BVH export handles revolute joints only; joint {model.names[j]} is "
                f"{joint.shortname()}")
    order: list[int] = []

    def visit(j):
        order.append(j)
        for c in children.get(j, []):
            visit(c)
    visit(1)
    names = [body_name.get(j, model.names[j]) for j in order]
    if len(set(names)) != len(names):
        names = [model.names[j] for j in order]
    ends = {j: far_frame.get(j, np.zeros(3)) for j in order if j not in children}
    return _Tree(order, names, ends)


def write_bvh(motion: RobotMotion, robot, path_stem, rate_hz: float | None = None) -> list[Path]:
    import pinocchio as pin
    from scipy.spatial.transform import Rotation
    robot = robot_model(robot)
    motion = prepared(motion, rate_hz)
    model = robot.model
    data = model.createData()
    tree = _tree(model)
    index = {j: k for k, j in enumerate(tree.joint_ids)}
    n, nj = motion.n_frames, len(tree.joint_ids)
    rotations = np.empty((n, nj, 3, 3))
    root_pos = np.empty((n, 3))
    for f in range(n):
        qfull = robot.configuration(motion.base_pos[f], motion.base_quat[f], _robot_q(motion, robot, f))
        pin.forwardKinematics(model, data, qfull)
        for k, j in enumerate(tree.joint_ids):
            rotations[f, k] = data.liMi[j].rotation if k else WORLD_TO_BVH @ data.oMi[1].rotation
        root_pos[f] = WORLD_TO_BVH @ data.oMi[1].translation
    # Euler angles, unwrapped over time (adding 360 deg keeps a rotation, and stops
    # Blender interpolating the long way round between frames).
    euler = Rotation.from_matrix(rotations.reshape(-1, 3, 3)).as_euler("ZYX", degrees=True)
    euler = np.unwrap(euler.reshape(n, nj, 3), period=360.0, axis=0)

    lines = ["HIERARCHY"]

    def emit(k, depth):
        j = tree.joint_ids[k]
        pad = "  " * depth
        if k == 0:
            lines.append(f"ROOT {tree.names[k]}")
            offset = np.zeros(3)
            channels = "CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation"
        else:
            lines.append(f"{pad}JOINT {tree.names[k]}")
            offset = model.jointPlacements[j].translation
            channels = "CHANNELS 3 Zrotation Yrotation Xrotation"
        lines.append(f"{pad}{{")
        lines.append(f"{pad}  OFFSET {' '.join(number(v) for v in offset)}")
        lines.append(f"{pad}  {channels}")
        kids = [index[c] for c in range(2, model.njoints) if int(model.parents[c]) == j]
        for c in kids:
            emit(c, depth + 1)
        if not kids:
            end = tree.end_sites[j]
            lines.append(f"{pad}  End Site")
            lines.append(f"{pad}  {{")
            lines.append(f"{pad}    OFFSET {' '.join(number(v) for v in end)}")
            lines.append(f"{pad}  }}")
        lines.append(f"{pad}}}")
    emit(0, 0)
    # Channel values in the order the joints appear in the hierarchy (== tree order).
    lines += ["MOTION", f"Frames: {n}", f"Frame Time: {1.0 / motion.rate_hz:.15g}"]
    table = np.concatenate([root_pos, euler.reshape(n, -1)], axis=1)
    path = output_path(path_stem, EXTENSION)
    with atomic_write(path, "w", encoding="ascii", newline="\n") as handle:
        handle.write("\n".join(lines) + "\n")
        np.savetxt(handle, table, fmt="%.9g", delimiter=" ")
    return [path]


def _robot_q(motion: RobotMotion, robot, frame: int) -> np.ndarray:
    q = np.asarray(robot.default_q, dtype=float).copy()
    for col, name in enumerate(motion.joint_names):
        try:
            q[robot.joint_names.index(name)] = motion.q[frame, col]
        except ValueError:
            raise StylemotionError(f"the motion drives joint {name}, which robot "
                                   f"'{robot.name}' does not have") from None
    return q


# ----------------------------------------------------------------------------- reading
@dataclass
class BvhMotion:
    """A parsed BVH: joint names, parent index (-1 for the root), offsets (J, 3),
    channel names per joint, end-site offsets {joint index: (3,)}, frame time, and
    the channel table (F, C)."""
    names: list[str]
    parents: list[int]
    offsets: np.ndarray
    channels: list[list[str]]
    end_sites: dict
    frame_time: float
    frames: np.ndarray

    def global_transforms(self) -> np.ndarray:
        """(F, J, 4, 4) world transforms of every joint in BVH coordinates, by the BVH
        rules: each joint is its parent's transform times translation(OFFSET + position
        channels) times the rotation channels applied in their listed order."""
        from scipy.spatial.transform import Rotation
        n, nj = len(self.frames), len(self.names)
        out = np.zeros((n, nj, 4, 4))
        col = 0
        for k in range(nj):
            chans = self.channels[k]
            values = self.frames[:, col:col + len(chans)]
            col += len(chans)
            local = np.tile(np.eye(4), (n, 1, 1))
            local[:, :3, 3] = self.offsets[k]
            rot = np.tile(np.eye(3), (n, 1, 1))
            for c, name in enumerate(chans):
                axis = name[0].upper()
                if name.lower().endswith("position"):
                    local[:, "XYZ".index(axis), 3] += values[:, c]
                else:
                    rot = rot @ Rotation.from_euler(axis.lower(), values[:, c:c + 1],
                                                    degrees=True).as_matrix()
            local[:, :3, :3] = rot
            parent = self.parents[k]
            out[:, k] = local if parent < 0 else out[:, parent] @ local
        return out

    def world_transforms(self) -> np.ndarray:
        """As ``global_transforms`` but in the Stylemotion world (z-up)."""
        g = self.global_transforms()
        to_world = np.eye(4)
        to_world[:3, :3] = WORLD_TO_BVH.T
        return to_world @ g


def read_bvh(path) -> BvhMotion:
    """A small strict BVH reader (enough for files this writer makes and common BVH)."""
    path = Path(path)
    tokens = path.read_text(encoding="ascii").split()
    pos = 0

    def take():
        nonlocal pos
        pos += 1
        return tokens[pos - 1]

    if take() != "HIERARCHY":
        raise StylemotionError("not a BVH file (no HIERARCHY)", path=path)
    names, parents, offsets, channels, ends = [], [], [], [], {}
    stack: list[int] = []
    while True:
        tok = take()
        if tok in ("ROOT", "JOINT"):
            names.append(take())
            parents.append(stack[-1] if stack else -1)
            if take() != "{":
                raise StylemotionError("'{' expected", path=path)
            stack.append(len(names) - 1)
            if take() != "OFFSET":
                raise StylemotionError("OFFSET expected", path=path)
            offsets.append([float(take()) for _ in range(3)])
            if take() != "CHANNELS":
                raise StylemotionError("CHANNELS expected", path=path)
            channels.append([take() for _ in range(int(take()))])
        elif tok == "End":
            take()   # "Site"
            take()   # "{"
            take()   # "OFFSET"
            ends[stack[-1]] = np.array([float(take()) for _ in range(3)])
            take()   # "}"
        elif tok == "}":
            stack.pop()
        elif tok == "MOTION":
            break
        else:
            raise StylemotionError(f"unexpected '{tok}' in the hierarchy", path=path)
    take()                                  # Frames:
    n = int(take())
    take(), take()                          # Frame Time:
    frame_time = float(take())
    width = sum(len(c) for c in channels)
    values = np.array(tokens[pos:pos + n * width], dtype=float)
    if values.size != n * width:
        raise StylemotionError("the MOTION section is shorter than Frames says", path=path)
    return BvhMotion(names, parents, np.array(offsets), channels, ends, frame_time,
                     values.reshape(n, width))
