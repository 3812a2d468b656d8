"""OpenHRP / hrpsys-base sequence files, as ``SequencePlayer.loadPattern(basename)`` reads.

Plain text, whitespace separated, one line per frame, no header (hrpsys reads numbers
only). The first column of every file is the time in seconds from 0; hrpsys plays each
line after the time difference to the previous one.

* ``<stem>.pos``   ``time q1 ... qN``: joint angles (rad) in the robot's joint order
  (``RobotModel.joint_names``, the URDF depth-first order).
* ``<stem>.waist`` ``time x y z roll pitch yaw``: root link position (m) and attitude
  (rad, R = Rz(yaw) Ry(pitch) Rx(roll), hrpsys' rpyFromRot) in the world frame.
* ``<stem>.zmp``   ``time x y z``: reference ZMP (m) expressed in the root link (waist)
  frame, as hrpsys' zmpRef is (z is then minus the waist height above the floor).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from stylemotion.errors import StylemotionError
from stylemotion.export.atomic import atomic_write
from stylemotion.export.common import (output_path, prepared, robot_columns, robot_model,
                                       zmp_world)
from stylemotion.motion import RobotMotion

EXTENSIONS = (".pos", ".waist", ".zmp")
_FMT = "%.9g"


def quat_to_rpy(quat_wxyz: np.ndarray) -> np.ndarray:
    """(F, 3) roll, pitch, yaw with R = Rz(yaw) Ry(pitch) Rx(roll)."""
    from scipy.spatial.transform import Rotation
    q = np.asarray(quat_wxyz, dtype=float)
    yaw_pitch_roll = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_euler("ZYX")
    return yaw_pitch_roll[:, ::-1]


def rpy_to_matrix(rpy: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation
    return Rotation.from_euler("ZYX", np.asarray(rpy)[:, ::-1]).as_matrix()


def _write_table(path: Path, table: np.ndarray) -> None:
    with atomic_write(path, "w", encoding="ascii", newline="\n") as handle:
        np.savetxt(handle, table, fmt=_FMT, delimiter=" ")


def write_openhrp(motion: RobotMotion, robot, path_stem,
                  rate_hz: float | None = None) -> list[Path]:
    robot = robot_model(robot)
    motion = prepared(motion, rate_hz)
    t = motion.times
    q = robot_columns(motion, robot)
    zmp = zmp_world(motion, robot)
    from scipy.spatial.transform import Rotation
    rot = Rotation.from_quat(motion.base_quat[:, [1, 2, 3, 0]]).as_matrix()   # (F, 3, 3)
    zmp_root = np.einsum("fji,fj->fi", rot, zmp - motion.base_pos)           # R^T (p - base)
    paths = [output_path(path_stem, ext) for ext in EXTENSIONS]
    _write_table(paths[0], np.column_stack([t, q]))
    _write_table(paths[1], np.column_stack([t, motion.base_pos, quat_to_rpy(motion.base_quat)]))
    _write_table(paths[2], np.column_stack([t, zmp_root]))
    return paths


def read_openhrp(path_stem) -> dict:
    """Read the three files back: times, q (F, N), base_pos, base_rpy, zmp_root (F, 3)
    and zmp_world (F, 3) (the root-relative ZMP mapped back through the waist pose)."""
    tables = {}
    for ext in EXTENSIONS:
        path = output_path(path_stem, ext)
        try:
            tables[ext] = np.loadtxt(path, ndmin=2)
        except (OSError, ValueError) as error:
            raise StylemotionError(f"cannot read the sequence file: {error}", path=path) from error
    n = {len(t) for t in tables.values()}
    if len(n) != 1:
        raise StylemotionError("the .pos, .waist and .zmp files have different frame counts",
                               path=str(path_stem))
    times = tables[".pos"][:, 0]
    if not (np.allclose(tables[".waist"][:, 0], times) and np.allclose(tables[".zmp"][:, 0], times)):
        raise StylemotionError("the three files have different time columns", path=str(path_stem))
    waist = tables[".waist"]
    rot = rpy_to_matrix(waist[:, 4:7])
    zmp_root = tables[".zmp"][:, 1:4]
    return {"times": times, "q": tables[".pos"][:, 1:], "base_pos": waist[:, 1:4],
            "base_rpy": waist[:, 4:7], "base_rot": rot, "zmp_root": zmp_root,
            "zmp_world": waist[:, 1:4] + np.einsum("fij,fj->fi", rot, zmp_root)}
