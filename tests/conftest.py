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
