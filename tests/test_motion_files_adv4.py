"""Motion CSV files as other tools write them, and the commands that read them (render,
simulate): rates at the bounds, times rounded to the millisecond, a time column that
starts later than 0 s, a base in millimetres, .webm videos, outputs checked before
rendering, the planned ZMP of the plan the simulation plays."""
from __future__ import annotations

import numpy as np
import pytest

from stylemotion.errors import StylemotionError
from stylemotion.export import read_csv, write_csv
from stylemotion.export.csv_motion import BASE_COLUMNS
from stylemotion.motion import RobotMotion


def _motion(n: int, rate_hz: float, names=("a", "b")) -> RobotMotion:
    """A small motion: the base 1.05 m high swaying 2 cm, joints moving slowly."""
    t = np.arange(n) / rate_hz
    base = np.column_stack([0.02 * np.sin(t), np.zeros(n), np.full(n, 1.05)])
    q = np.column_stack([0.1 * np.sin(t + k) for k in range(len(names))])
    return RobotMotion(rate_hz=rate_hz, base_pos=base, base_quat=np.tile([1.0, 0, 0, 0], (n, 1)),
                       joint_names=names, q=q)


def _write_table(path, times, motion: RobotMotion, time_format="%.9f"):
    """A motion CSV with the given time column, written as another tool would."""
    table = np.column_stack([times, motion.base_pos, motion.base_quat, motion.q])
    header = ",".join(BASE_COLUMNS + motion.joint_names)
    np.savetxt(path, table, delimiter=",", header=header, comments="",
               fmt=[time_format] + ["%.9g"] * (table.shape[1] - 1))
    return path


@pytest.fixture(scope="module")
def talos():
    from stylemotion.robot import load_robot
    return load_robot("talos")


@pytest.fixture(scope="module")
def sway(talos):
    from stylemotion.sim import probes
    return probes.sway(talos, duration_s=1.5, amplitude_m=0.03, period_s=1.0)


# ------------------------------------------- bug05: planned ZMP of the shifted plan


def test_zmp_error_does_not_depend_on_the_files_base_height(talos, sway):
    # the rollout lowers the plan onto the floor but took the planned ZMP from the
    # unshifted motion: a base_z 0.3 m off changed the ZMP RMS error (28.4 -> 33.8 mm
    # on the sample), 5 m off 234 mm more, the simulation being the same
    from stylemotion.sim import rollout

    reports = {}
    for dz in (0.0, -0.4, 2.0):
        base = sway.base_pos.copy()
        base[:, 2] += dz
        moved = RobotMotion(sway.rate_hz, base, sway.base_quat, sway.joint_names, sway.q)
        reports[dz] = rollout(moved, talos)
    ref = reports[0.0]
    for dz in (-0.4, 2.0):
        assert np.nanmax(np.abs(reports[dz].zmp_planned - ref.zmp_planned)) < 1e-6
        assert abs(reports[dz].zmp_rms_error_m - ref.zmp_rms_error_m) < 1e-4
