"""Physics check of the generated dance (issue 8): the sample dance made by temporal
scaling at 1.0 and 1.5 stays up in MuJoCo under the URDF torque limits, with the
robot's controller modelled (feed-forward + stabilizer); the arms follow their targets
because the plan keeps the upper body inside the effort limits."""
from __future__ import annotations

import numpy as np
import pytest

from stylemotion import pipeline
from stylemotion.project import load_project
from stylemotion.robot.limits import soft_clip
from stylemotion.sim import rollout
from stylemotion.temporal import effort
from scipy.spatial.transform import Rotation

from conftest import ROOT

SAMPLE = ROOT / "projects" / "folk_dance.smproj"


# Per robot: the largest joint tracking error (rad) and the measured-vs-planned ZMP RMS
# over the whole dance at 1.0 (m). Issue 8 asks for 3 cm RMS while standing (the probes
# in test_sim_rollout.py); here steps and landings count too. Before the effort bound
# TALOS's shoulders needed 8x their torque and hung 1.8 rad behind; with TALOS-sized
# servos G1's arms needed twice theirs (armature x acceleration) and it fell at 5 s.
LIMITS = {"talos": (0.25, 0.035), "g1": (0.30, 0.045)}


@pytest.fixture(scope="module", params=["talos", "g1"])
def dance(request):
    """(robot name, {tempo: Generation}, {tempo: RolloutReport}) for the sample."""
    project = load_project(SAMPLE)
    gens = {tempo: pipeline.generate(project, tempo=tempo, robot=request.param)
            for tempo in (1.0, 1.5)}
    return request.param, gens, {tempo: rollout(g.motion, g.robot) for tempo, g in gens.items()}


@pytest.fixture(scope="module")
def generations():
    project = load_project(SAMPLE)
    return {tempo: pipeline.generate(project, tempo=tempo, robot="talos") for tempo in (1.0, 1.5)}


@pytest.mark.parametrize("tempo", [1.0, 1.5])
def test_sample_dance_stays_up(dance, tempo):
    name, _, reports = dance
    report = reports[tempo]
    assert report.torque_limits and report.feedforward and report.stabilizer
    assert not report.fell, f"{name} fell at {report.fell_at_s} s: {report.fall_reason}"
    assert report.simulated_s == pytest.approx(report.duration_s)
    # The base never sinks far (a deep squat is 10-15 cm), the feet do not skid.
    assert report.min_base_height_m > 0.8 * report.nominal_base_height_m
    assert report.max_foot_slip_m < 0.02


@pytest.mark.parametrize("tempo", [1.0, 1.5])
def test_arms_follow_under_the_torque_limits(dance, tempo):
    name, _, reports = dance
    assert reports[tempo].max_tracking_error_rad < LIMITS[name][0], \
        reports[tempo].worst_tracked_joint


def test_measured_zmp_tracks_the_plan_at_tempo_1(dance):
    name, _, reports = dance
    assert reports[1.0].zmp_rms_error_m < LIMITS[name][1]


@pytest.mark.parametrize("tempo", [1.0, 1.5])
def test_upper_body_gravity_torques_within_the_effort_bound(generations, tempo):
    g = generations[tempo]
    robot = g.robot
    cols = [i for i, n in enumerate(robot.joint_names)
            if n.startswith(("arm_", "torso_", "head_"))]
    rot = Rotation.from_quat(g.motion.base_quat[:, [1, 2, 3, 0]]).as_matrix()
    index = [g.motion.joint_names.index(n) for n in robot.joint_names]
    q = g.motion.q[:, index]
    # The exported motion (its own base orientation, which the waist filter moved): the
    # gravity torques of the upper body within 75 % of the effort (+ 2 % for the base).
    ratio = effort.gravity_ratio(robot, rot, q, cols, fraction=1.0)
    assert ratio.max() <= effort.EFFORT_FRACTION + 0.02
    # The source held the shoulders over that bound for a good part of the dance.
    source = g.source_motion
    rot_src = Rotation.from_quat(source.base_quat[:, [1, 2, 3, 0]]).as_matrix()
    source_ratio = effort.gravity_ratio(robot, rot_src, source.q, cols, fraction=1.0)
    assert np.mean(source_ratio.max(axis=1) > effort.EFFORT_FRACTION) > 0.3
    lowered = [m for m in g.report["modifications"] if "effort limit" in m["what"]]
    over = [m for m in lowered if m["torque_ratio_before"] > effort.EFFORT_FRACTION]
    assert over and all(m["torque_ratio_after"] <= effort.EFFORT_FRACTION + 1e-3
                        for m in over)


def test_stabilizer_and_feedforward_are_what_keeps_a_plain_servo_robot_up(generations):
    g = generations[1.0]
    plain = rollout(g.motion, g.robot, feedforward=False, stabilizer=False)
    assert plain.fell     # position servos alone: the check can fail on this motion


def test_soft_clip_bends_onto_the_band_without_a_corner():
    t = np.linspace(0, 2, 241)
    q = (1.5 * np.sin(2 * np.pi * t / 2))[:, None]     # 4.7 rad/s peak, band +-1
    soft = soft_clip(q, -1.0, 1.0)
    hard = np.clip(q, -1.0, 1.0)
    assert soft.max() <= 1.0 and soft.min() >= -1.0
    speed = np.abs(np.diff(soft[:, 0])) / (t[1] - t[0])
    assert speed.max() <= np.abs(np.diff(q[:, 0])).max() / (t[1] - t[0]) + 1e-9
    acc_soft = np.abs(np.diff(soft[:, 0], 2)).max() / (t[1] - t[0]) ** 2
    acc_hard = np.abs(np.diff(hard[:, 0], 2)).max() / (t[1] - t[0]) ** 2
    assert acc_soft < 0.25 * acc_hard
    inside = np.abs(q[:, 0]) < 0.7                   # more than the knee inside: untouched
    assert np.allclose(soft[inside, 0], q[inside, 0])


def test_talos_sized_servos_topple_g1():
    # The finding of issue 8: the same plan, G1 with the scene's default (TALOS-sized)
    # servos: its rigid legs rock the 7.6 cm soles onto their edges and it falls.
    from stylemotion.robot import load_robot
    from stylemotion.sim.scene import _ARMATURE_PER_NM, _FULL_EFFORT_ERROR_RAD
    stiff = load_robot("g1", {"sim": {"servo_full_effort_error_rad": _FULL_EFFORT_ERROR_RAD,
                                      "armature_per_nm": _ARMATURE_PER_NM}})
    motion = pipeline.generate(load_project(SAMPLE), tempo=1.0, robot="g1").motion
    report = rollout(motion, stiff)
    assert report.fell and report.fell_at_s < 10.0


def test_a_shove_topples_the_standing_robot_and_a_nudge_does_not():
    from stylemotion.robot import load_robot
    from stylemotion.sim import probes
    robot = load_robot("talos")
    stand = probes.stand(robot, duration_s=2.5)
    mass = robot.mass()
    nudge = rollout(stand, robot, push=(1.0, 0.1, (1.5 * mass, 0.0, 0.0)))
    shove = rollout(stand, robot, push=(1.0, 0.1, (15.0 * mass, 0.0, 0.0)))
    assert not nudge.fell
    assert shove.fell and shove.fell_at_s > 1.0
