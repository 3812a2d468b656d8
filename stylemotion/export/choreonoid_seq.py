"""Choreonoid body motion (``.seq``): Choreonoid's "standard body motion file", YAML.

formatVersion 2 as documented by Choreonoid ("Standard body motion file format") and
read by its BodyMotion loader: a ``CompositeSeq`` of BodyMotion with three components

* ``MultiValueSeq`` / ``JointDisplacement``: joint angles (rad), one row per frame,
  ``numParts`` = number of joints, columns in the robot's joint order (the URDF
  depth-first order, listed in the top-level ``jointNames`` key, which Choreonoid
  ignores; give Choreonoid a body model whose joint ids follow that order).
* ``MultiSE3Seq`` / ``LinkPosition``: the root link (numParts 1), SE3Format
  ``XYZQWQXQYQZ``: position (m) then quaternion w, x, y, z, world frame.
* ``Vector3Seq`` / ``ZMP``: ZMP (m) in the world frame (``isRootRelative: false``).

Frames are written in flow style, the rest in block style, as Choreonoid itself does.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from stylemotion.errors import StylemotionError
from stylemotion.export.atomic import atomic_write
from stylemotion.export.common import (number, output_path, prepared, robot_columns,
                                       robot_model, row, zmp_world)
from stylemotion.motion import RobotMotion

EXTENSION = ".seq"


def write_seq(motion: RobotMotion, robot, path_stem, rate_hz: float | None = None) -> list[Path]:
    robot = robot_model(robot)
    motion = prepared(motion, rate_hz)
    q = robot_columns(motion, robot)
    zmp = zmp_world(motion, robot)
    path = output_path(path_stem, EXTENSION)
    n, rate = motion.n_frames, number(motion.rate_hz)
    lines = [
        "# Choreonoid body motion (standard body motion file, format 2), written by Stylemotion",
        f"# robot: {robot.name}; SI units (m, rad); world z-up, floor z = 0",
        "type: CompositeSeq",
        "content: BodyMotion",
        "formatVersion: 2",
        f"frameRate: {rate}",
        f"numFrames: {n}",
        "jointNames: [ " + ", ".join(json.dumps(n) for n in robot.joint_names) + " ]",
        "components:",
        "  -",
        "    type: MultiSE3Seq",
        "    content: LinkPosition",
        "    numParts: 1",
        f"    frameRate: {rate}",
        f"    numFrames: {n}",
        "    SE3Format: XYZQWQXQYQZ",
        "    frames:",
    ]
    pose = np.column_stack([motion.base_pos, motion.base_quat])
    lines += ["      - [ " + row(p) + " ]" for p in pose]
    lines += [
        "  -",
        "    type: MultiValueSeq",
        "    content: JointDisplacement",
        f"    numParts: {q.shape[1]}",
        f"    frameRate: {rate}",
        f"    numFrames: {n}",
        "    frames:",
    ]
    lines += ["      - " + row(values) for values in q]
    lines += [
        "  -",
        "    type: Vector3Seq",
        "    content: ZMP",
        "    isRootRelative: false",
        f"    frameRate: {rate}",
        f"    numFrames: {n}",
        "    frames:",
    ]
    lines += ["      - " + row(z) for z in zmp]
    with atomic_write(path, "w", encoding="utf-8", newline="\n") as handle:
        handle.write("\n".join(lines) + "\n")
    return [path]


def read_seq(path) -> dict:
    """Parse a .seq body motion (the components this writer makes) into arrays:
    rate_hz, joint_names (or None), q (F, N), base_pos (F, 3), base_quat (F, 4) w,x,y,z,
    zmp (F, 3) world (or None)."""
    import yaml
    path = Path(path)
    loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
    try:
        with open(path, encoding="utf-8") as handle:
            doc = yaml.load(handle, Loader=loader)
    except (OSError, yaml.YAMLError) as error:
        raise StylemotionError(f"cannot read the body motion: {error}", path=path) from error
    if not isinstance(doc, dict) or doc.get("type") != "CompositeSeq" \
            or doc.get("content") != "BodyMotion" or doc.get("formatVersion") != 2:
        raise StylemotionError("not a Choreonoid body motion of format 2", path=path)
    out = {"rate_hz": float(doc["frameRate"]), "joint_names": doc.get("jointNames"),
           "q": None, "base_pos": None, "base_quat": None, "zmp": None}
    for component in doc["components"]:
        kind, content = component["type"], component["content"]
        frames = component["frames"]
        if kind == "MultiSE3Seq" and content == "LinkPosition":
            if component.get("SE3Format") != "XYZQWQXQYQZ":
                raise StylemotionError("only SE3Format XYZQWQXQYQZ is read", path=path)
            poses = np.array([f[0] for f in frames], dtype=float)
            out["base_pos"], out["base_quat"] = poses[:, :3], poses[:, 3:7]
        elif kind == "MultiValueSeq" and content == "JointDisplacement":
            q = np.array(frames, dtype=float)
            if q.shape[1] != component["numParts"]:
                raise StylemotionError("a joint frame has the wrong number of parts", path=path)
            out["q"] = q
        elif kind == "Vector3Seq" and content == "ZMP":
            out["zmp"] = np.array(frames, dtype=float)
            if component.get("isRootRelative"):
                raise StylemotionError("root-relative ZMP is not read", path=path)
    return out
