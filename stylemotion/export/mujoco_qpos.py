"""MuJoCo ``qpos`` of a motion: NumPy ``.npz`` and the GMR-compatible pickle.

Both use the joint order of the MuJoCo model the preview and the physics check use
(``stylemotion.sim.scene``, compiled from the robot's URDF; MuJoCo orders joints by
its body tree, which for some robots, TALOS among them, differs from pinocchio's).

``.npz``: ``qpos`` (F, 7 + N) = base position (m), base quaternion w, x, y, z, then
the joints (rad) in MuJoCo order; ``joint_names`` (N,) those joints; ``qpos_names``
(7 + N,) every column; ``fps``; ``time`` (F,) s; ``robot``.

``.pkl`` (General Motion Retargeting, "GMR", robot motion as its scripts save it):
``fps``, ``root_pos`` (F, 3) m, ``root_rot`` (F, 4) quaternion **x, y, z, w**,
``dof_pos`` (F, N) rad in MuJoCo joint order, ``local_body_pos`` and
``link_body_list`` None (GMR writes None unless it ran its own FK), plus
``dof_names`` (an addition GMR ignores) naming the ``dof_pos`` columns.
"""
from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np

from stylemotion.errors import StylemotionError
from stylemotion.export.atomic import atomic_write
from stylemotion.export.common import output_path, prepared, robot_model, check_robot_matches
from stylemotion.motion import RobotMotion

NPZ_EXTENSION = ".npz"
GMR_EXTENSION = ".pkl"


def mujoco_qpos(motion: RobotMotion, robot) -> tuple[np.ndarray, list[str]]:
    """(F, 7 + N) qpos in the sim scene's order and the names of its columns."""
    from stylemotion.sim.scene import qpos_from_motion, qpos_order, scene
    check_robot_matches(motion, robot)
    model = scene(robot)
    names = qpos_order(model)
    if model.nq != 7 + model.njnt - 1 or not names[0].endswith("_x"):
        raise StylemotionError("the robot's MuJoCo model is not a free-floating base with "
                               "hinge joints; it cannot be written as base + joint qpos")
    return qpos_from_motion(model, motion), names


def write_npz(motion: RobotMotion, robot, path_stem, rate_hz: float | None = None) -> list[Path]:
    robot = robot_model(robot)
    motion = prepared(motion, rate_hz)
    qpos, names = mujoco_qpos(motion, robot)
    path = output_path(path_stem, NPZ_EXTENSION)
    with atomic_write(path, "wb") as handle:
        np.savez(handle, qpos=qpos, joint_names=np.array(names[7:]),
                 qpos_names=np.array(names), fps=np.float64(motion.rate_hz),
                 time=motion.times, robot=np.array(robot.name))
    return [path]


def read_npz(path) -> dict:
    with np.load(Path(path), allow_pickle=False) as archive:
        out = {key: archive[key] for key in archive.files}
    out["fps"] = float(out["fps"])
    out["joint_names"] = [str(n) for n in out["joint_names"]]
    out["qpos_names"] = [str(n) for n in out["qpos_names"]]
    out["robot"] = str(out["robot"])
    return out


def write_gmr(motion: RobotMotion, robot, path_stem, rate_hz: float | None = None) -> list[Path]:
    robot = robot_model(robot)
    motion = prepared(motion, rate_hz)
    qpos, names = mujoco_qpos(motion, robot)
    fps = motion.rate_hz
    data = {
        # GMR stores an int frame rate; keep a float only when the rate is fractional.
        "fps": int(round(fps)) if abs(fps - round(fps)) < 1e-9 else float(fps),
        "root_pos": qpos[:, 0:3].copy(),
        "root_rot": qpos[:, [4, 5, 6, 3]].copy(),      # w,x,y,z -> x,y,z,w
        "dof_pos": qpos[:, 7:].copy(),
        "local_body_pos": None,
        "link_body_list": None,
        "dof_names": list(names[7:]),
    }
    path = output_path(path_stem, GMR_EXTENSION)
    with atomic_write(path, "wb") as handle:
        pickle.dump(data, handle, protocol=4)
    return [path]


def read_gmr(path) -> dict:
    """Load a GMR pickle (trusted files only: pickle runs code from the file)."""
    with open(Path(path), "rb") as handle:
        data = pickle.load(handle)
    for key in ("fps", "root_pos", "root_rot", "dof_pos"):
        if key not in data:
            raise StylemotionError(f"not a GMR robot motion: '{key}' is missing", path=path)
    return data
