"""What several writers share: the robot argument, resampling with the ZMP, number text."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from stylemotion.errors import StylemotionError
from stylemotion.export.csv_motion import resample
from stylemotion.motion import RobotMotion


def robot_model(robot):
    """A RobotModel from a name/path or an already loaded model."""
    if isinstance(robot, (str, Path)):
        from stylemotion.robot import load_robot
        return load_robot(str(robot))
    if robot is None:
        raise StylemotionError("this format needs the robot model (which robot is it for?)")
    return robot


def output_path(path_stem, extension: str) -> Path:
    """``stem`` + extension, without Path.with_suffix (stems like 'dance_1.00' have dots)."""
    return Path(str(path_stem) + extension)


def check_robot_matches(motion: RobotMotion, robot) -> None:
    missing = [n for n in motion.joint_names if n not in robot.joint_names]
    if missing:
        raise StylemotionError(
            f"the motion drives joints robot '{robot.name}' does not have: "
            f"{', '.join(missing[:5])}{' ...' if len(missing) > 5 else ''} "
            "(was it made for another robot?)")


def robot_columns(motion: RobotMotion, robot) -> np.ndarray:
    """(F, N) joint angles in the robot's joint order (``robot.joint_names``); joints
    the motion does not drive hold the robot's default posture."""
    check_robot_matches(motion, robot)
    out = np.tile(np.asarray(robot.default_q, dtype=float), (motion.n_frames, 1))
    for col, name in enumerate(motion.joint_names):
        out[:, robot.joint_names.index(name)] = motion.q[:, col]
    return out


def prepared(motion: RobotMotion, rate_hz: float | None) -> RobotMotion:
    """The motion at the export rate, with a ZMP in metadata resampled alongside."""
    out = resample(motion, rate_hz) if rate_hz is not None else motion
    zmp = motion.metadata.get("zmp")
    if out is not motion and zmp is not None:
        zmp = np.asarray(zmp, dtype=float)
        if zmp.ndim == 2 and len(zmp) == motion.n_frames:
            out.metadata = dict(out.metadata)
            out.metadata["zmp"] = np.stack(
                [np.interp(out.times, motion.times, zmp[:, k]) for k in range(zmp.shape[1])], 1)
        else:
            out.metadata = {k: v for k, v in out.metadata.items() if k != "zmp"}
    return out


def zmp_world(motion: RobotMotion, robot) -> np.ndarray:
    """(F, 3) ZMP in the world (z = 0 on the floor): ``metadata['zmp']`` when the
    pipeline planned one, else the ZMP the motion's multibody dynamics demand."""
    zmp = motion.metadata.get("zmp")
    if zmp is not None:
        zmp = np.asarray(zmp, dtype=float)
        if zmp.ndim != 2 or zmp.shape[0] != motion.n_frames or zmp.shape[1] not in (2, 3):
            raise StylemotionError(
                f"the motion's planned ZMP has shape {zmp.shape}; it must be one (x, y) or "
                f"(x, y, z) row per frame ({motion.n_frames} frames)")
    else:
        from stylemotion.balance import zmp_from_motion
        zmp = zmp_from_motion(motion, robot)
    if zmp.shape[1] == 2:
        zmp = np.column_stack([zmp, np.zeros(len(zmp))])
    return zmp


def number(x: float) -> str:
    """9 significant digits (1e-9 rad / 1e-9 m at unit scale) as YAML 1.1 floats: a
    bare '1e-05' is a string to PyYAML, so exponents always get a decimal point."""
    text = f"{x:.9g}"
    if "e" in text and "." not in text:
        mantissa, exponent = text.split("e")
        text = f"{mantissa}.0e{exponent}"
    return text


def row(values) -> str:
    return "[ " + ", ".join(number(float(v)) for v in values) + " ]"
