"""Test configuration: headless Qt and MuJoCo, and the shared real captures."""
from __future__ import annotations

import os
from pathlib import Path

import pytest

# Set before anything imports Qt or MuJoCo: the suite always runs headless.
os.environ["QT_QPA_PLATFORM"] = "offscreen"
from stylemotion.sim.gl import ensure_gl_backend  # noqa: E402  (does not import mujoco)

ensure_gl_backend()

ROOT = Path(__file__).resolve().parents[1]
SHARED_CAPTURES = ROOT.parent / "shared" / "captures"
BANDAI = SHARED_CAPTURES / "bandai"
C3D_DIR = SHARED_CAPTURES / "c3d"
BANDAI_DANCE = BANDAI / "dataset-1_dance-short_normal_001.bvh"


def need_shared(path: Path) -> Path:
    """Skip the calling test, with the reason, when a shared capture is missing."""
    if not path.exists():
        pytest.skip(f"real capture {path} not present (the ../shared/captures folder "
                    "sits beside the project in CI and on developer machines)")
    return path


@pytest.fixture
def bandai_dance() -> Path:
    return need_shared(BANDAI_DANCE)


def online_sample_project(folder: Path, robot_name: str):
    """The on-line tests' sample: two cycles of the folk dance as a BVH project."""
    from stylemotion.capture.bvh_write import save_bvh
    from stylemotion.project import new_project
    from stylemotion.samples import folk_dance

    sample = folk_dance(bpm=100, cycles=2, seed=0)
    return new_project(save_bvh(sample.capture, folder / "folk.bvh"), robot=robot_name)


def swaying_stand(robot, seconds: float, arm_rad: float, axis: int, sway_m: float,
                  base=None):
    """A RobotMotion at 120 Hz: the robot in its default posture, its left arm swinging
    arm_rad at 1 Hz, its base swaying sway_m along axis (0: x, 1: y) over ``seconds``
    (``base`` (F, 3) replaces the base track: a test's kinked copy of it)."""
    import numpy as np
    from stylemotion.motion import RobotMotion
    t = np.arange(0, seconds, 1 / 120)
    q = np.tile(robot.default_q, (len(t), 1))
    q[:, robot.joint_names.index("arm_left_1_joint")] += arm_rad * np.sin(2 * np.pi * t)
    if base is None:
        base = np.tile([0.0, 0.0, robot.standing_base_height], (len(t), 1))
        base[:, axis] += sway_m * np.sin(np.pi * t)
    quat = np.tile([1.0, 0, 0, 0], (len(t), 1))
    return RobotMotion(120.0, np.asarray(base, float), quat, robot.joint_names, q)


def graft_speed_ratios(motion, segments) -> dict:
    """{graft frame: the largest frame-to-frame change of joint speed within a few
    frames of the graft / the largest anywhere else} (issue 6 asks <= 1.2)."""
    import numpy as np
    v = np.diff(motion.q, axis=0) * motion.rate_hz
    dv = np.abs(np.diff(v, axis=0)).max(axis=1)    # dv[i]: speed change into frame i + 1
    grafts = [s.first_frame for s in segments[1:]]
    near = np.zeros(len(dv), bool)
    for f in grafts:
        near[max(f - 3, 0):f + 2] = True
    elsewhere = dv[~near].max()
    return {f: float(dv[max(f - 3, 0):f + 2].max() / elsewhere) for f in grafts}


def online_quasi_run(choreography, robot, schedule, folder: Path):
    """The schedule generated segment by segment (quasi-online), written as CSV and read
    back: (generator, motion, motion read back)."""
    from stylemotion.export.csv_motion import read_csv, write_csv
    from stylemotion.temporal.online import OnlineGenerator, schedule_tempo

    gen = OnlineGenerator(choreography=choreography, robot=robot)
    motion = gen.run(lambda j: schedule_tempo(schedule, j))
    return gen, motion, read_csv(write_csv(motion, folder / "live.csv"))
