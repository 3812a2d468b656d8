"""Physics check: standing and slow sways stay up with the measured ZMP on the planned
one; a lean far outside the support polygon is reported as a fall."""
from __future__ import annotations

import json

import numpy as np
import pytest

from stylemotion.export import write_csv
from stylemotion.robot import load_robot
from stylemotion.sim import probes, rollout, zmp_from_motion


@pytest.fixture(scope="module", params=["talos", "g1"])
def robot(request):
    return load_robot(request.param)


@pytest.fixture(scope="module")
def sway(robot):
    return probes.sway(robot, duration_s=4.0, amplitude_m=0.03, period_s=2.0)


@pytest.fixture(scope="module")
def sway_report(robot, sway):
    return rollout(sway, robot)


def test_standing_3_s_stays_up_with_zmp_on_the_plan(robot):
    report = rollout(probes.stand(robot, duration_s=3.0), robot)
    assert not report.fell and report.fell_at_s is None
    assert report.min_base_height_m > 0.98 * report.nominal_base_height_m
    assert report.max_foot_slip_m < 0.005
    assert report.zmp_rms_error_m < 0.03
    assert report.max_tracking_error_rad < 0.02
    # Holding the default posture needs a fraction of every motor's effort limit.
    assert 0.0 < report.max_torque_ratio < 1.0
    assert not report.faults(120.0)


def test_slow_sway_stays_up_and_measured_zmp_tracks_the_plan(robot, sway, sway_report):
    report = sway_report
    assert not report.fell
    assert report.zmp_rms_error_m < 0.03
    assert report.max_foot_slip_m < 0.01
    # The ZMP does move: the comparison is not of two constants.
    planned = report.zmp_planned[:, 1]
    assert np.nanmax(planned) - np.nanmin(planned) > 0.05
    measured = report.zmp_measured[:, 1]
    assert np.nanmax(measured) - np.nanmin(measured) > 0.05
    assert np.isfinite(measured).mean() > 0.95


def test_feedforward_rollout_stays_up(robot, sway):
    report = rollout(sway, robot, feedforward=True)
    assert report.feedforward and not report.fell
    assert report.max_tracking_error_rad < 0.05


def test_leaning_far_outside_the_support_polygon_falls(robot):
    motion = probes.lean(robot, duration_s=3.0, angle_rad=0.5, ramp_s=1.5)
    # The plan itself says the ZMP leaves the feet (toe edge well under 0.3 m ahead).
    toe = max(robot.sole_corners(robot.configuration(motion.base_pos[0], motion.base_quat[0],
                                                     motion.q[0]), s)[:, 0].max()
              for s in ("left", "right"))
    assert np.nanmax(zmp_from_motion(motion, robot)[:, 0]) > toe + 0.1
    report = rollout(motion, robot)
    assert report.fell
    assert 0.3 < report.fell_at_s < 3.0
    assert report.fall_reason
    assert report.min_base_height_m < 0.6 * report.nominal_base_height_m
    kinds = {fault.kind for fault in report.faults(motion.rate_hz)}
    assert "fall" in kinds


def test_planned_zmp_of_standing_is_the_com(robot):
    # (The planned ZMP against an inverse-dynamics oracle: tests/test_balance.py.)
    stand = probes.stand(robot, duration_s=0.1)
    zmp = zmp_from_motion(stand, robot)
    com = robot.com(robot.configuration(stand.base_pos[0], stand.base_quat[0], stand.q[0]))
    np.testing.assert_allclose(zmp, np.tile(com[:2], (stand.n_frames, 1)), atol=1e-9)


def test_simulate_cli_exit_status_and_report(tmp_path, robot, sway):
    from stylemotion.cli import main

    lean = probes.lean(robot, duration_s=2.0)
    up = write_csv(probes.stand(robot, duration_s=1.0), tmp_path / "stand.csv")
    down = write_csv(lean, tmp_path / "lean.csv")
    assert main(["simulate", str(up), "--robot", robot.name,
                 "--report", str(tmp_path / "up.json")]) == 0
    assert main(["simulate", str(down), "--robot", robot.name,
                 "--report", str(tmp_path / "down.json")]) == 1
    up_report = json.loads((tmp_path / "up.json").read_text())
    down_report = json.loads((tmp_path / "down.json").read_text())
    for key in ("fell", "fell_at_s", "min_base_height_m", "max_foot_slip_m",
                "zmp_rms_error_m", "max_tracking_error_rad"):
        assert key in up_report and key in down_report
    assert up_report["fell"] is False and up_report["fell_at_s"] is None
    assert down_report["fell"] is True and down_report["fell_at_s"] > 0


def test_report_keeps_the_simulated_trajectory(robot, sway_report):
    # The executed MuJoCo qpos per motion frame: what a diagnosis replays kinematically.
    qpos = sway_report.qpos
    assert qpos.shape == (len(sway_report.times), 7 + len(robot.joint_names))
    assert np.isfinite(qpos).all()
    assert np.allclose(qpos[1:, 2], sway_report.base_height[1:])
    # The base moved with the sway (not a copy of the first frame).
    assert np.ptp(qpos[:, 1]) > 0.02
