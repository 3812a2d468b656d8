"""Robots: models from robot.toml, the safety band, default posture, capsules, limits."""
from __future__ import annotations

import numpy as np
import pytest

from stylemotion.errors import StylemotionError
from stylemotion.motion import RobotMotion
from stylemotion.robot import available_robots, load_robot, robot_data_dir
from stylemotion.robot.capsules import LEG_COLLISION_PAIRS, segment_distance
from stylemotion.robot.limits import AngleLimit, SpeedLimit, find_faults


@pytest.fixture(scope="module", params=["talos", "g1"])
def robot(request):
    return load_robot(request.param)


def test_known_robots_and_data_location():
    assert {"talos", "g1"} <= set(available_robots())
    # Located through the installed package, and the URDFs are there.
    assert (robot_data_dir() / "talos_data/robots/talos_reduced.urdf").is_file()


def test_talos_has_32_actuated_joints_in_pinocchio_order():
    talos = load_robot("talos")
    assert talos.n_joints == 32
    assert talos.model.nq == 7 + 32 and talos.model.nv == 6 + 32
    assert talos.joint_names[0] == "leg_left_1_joint"
    assert "arm_left_2_joint" in talos.joint_names
    assert load_robot("g1").n_joints == 29


def test_safety_band_is_80_percent_of_range_and_65_percent_of_speed(robot):
    half = (robot.upper - robot.lower) / 2
    centre = (robot.upper + robot.lower) / 2
    np.testing.assert_allclose((robot.safe_upper - centre) / half, 0.8, atol=1e-12)
    np.testing.assert_allclose((centre - robot.safe_lower) / half, 0.8, atol=1e-12)
    np.testing.assert_allclose(robot.safe_velocity / robot.velocity_limit, 0.65, atol=1e-12)


def test_overrides_per_project_and_per_joint():
    talos = load_robot("talos", {"safety": {"angle_band": 0.5, "joints": {
        "leg_left_4_joint": {"speed_fraction": 0.3, "angle_band": 0.6}}}})
    k = talos.joint_names.index("leg_left_4_joint")
    other = talos.joint_names.index("leg_left_3_joint")
    assert talos.safe_velocity[k] == pytest.approx(0.3 * talos.velocity_limit[k])
    assert (talos.safe_upper[k] - talos.centre[k]) / talos.half_range[k] == pytest.approx(0.6)
    assert (talos.safe_upper[other] - talos.centre[other]) / talos.half_range[other] == \
        pytest.approx(0.5)
    with pytest.raises(StylemotionError, match="unknown joints"):
        load_robot("talos", {"safety": {"joints": {"no_such_joint": {"angle_band": 0.5}}}})


def test_unknown_robot_lists_the_known_ones():
    with pytest.raises(StylemotionError, match="talos") as info:
        load_robot("asimo")
    assert "unknown robot 'asimo'" in str(info.value)


def test_zero_posture_is_outside_the_band_but_the_default_is_inside(robot):
    zero_out = (0.0 < robot.safe_lower) | (0.0 > robot.safe_upper)
    assert zero_out.any()  # why each robot needs its own default posture
    assert np.all(robot.default_q >= robot.safe_lower) and np.all(robot.default_q <= robot.safe_upper)
    ratio = np.abs(robot.default_q - robot.centre) / robot.half_range
    assert ratio.max() <= 0.8


def test_default_standing_soles_flat_on_the_floor(robot):
    qfull = robot.default_configuration(x=0.3, y=-0.2, yaw=0.7)
    assert qfull[2] == pytest.approx(robot.standing_base_height)
    for side in ("left", "right"):
        corners = robot.sole_corners(qfull, side)
        np.testing.assert_allclose(corners[:, 2], 0.0, atol=1e-4)
        _, rot = robot.frame_pose(qfull, robot.role_frame(f"{side}_foot"))
        assert rot[2, 2] > np.cos(np.radians(0.5))  # level
    # Left sole on the left of the right sole, in the robot's heading.
    left = robot.frame_pose(qfull, robot.role_frame("left_foot"))[0]
    right = robot.frame_pose(qfull, robot.role_frame("right_foot"))[0]
    lateral = np.array([-np.sin(0.7), np.cos(0.7), 0.0])
    assert (left - right) @ lateral > 0.1
    com = robot.com(qfull)
    assert 0.4 * robot.config["robot"]["height_m"] < com[2] < 0.7 * robot.config["robot"]["height_m"]


def test_frame_jacobian_matches_finite_differences(robot):
    import pinocchio as pin
    rng = np.random.default_rng(1)
    qfull = robot.default_configuration()
    qfull[7:] = np.clip(qfull[7:] + rng.normal(0, 0.1, robot.n_joints), robot.safe_lower,
                        robot.safe_upper)
    frame = robot.role_frame("left_hand")
    J = robot.frame_jacobian(qfull, frame)
    dv = rng.normal(0, 1, robot.model.nv) * 1e-6
    p0, _ = robot.frame_pose(qfull, frame)
    p1, _ = robot.frame_pose(pin.integrate(robot.model, qfull, dv), frame)
    np.testing.assert_allclose(p1 - p0, J[:3] @ dv, atol=1e-9)


def test_leg_capsules_apart_in_the_default_posture(robot):
    qfull = robot.default_configuration()
    for a, b in LEG_COLLISION_PAIRS:
        assert robot.capsule_distance(qfull, a, b) > 0.0, (a, b)


def test_capsule_distance_agrees_with_geometry_and_goes_negative_when_overlapping(robot):
    qfull = robot.default_configuration()
    ca, cb = robot.capsule("left_thigh"), robot.capsule("right_thigh")
    pa, qa = robot.capsule_segment(qfull, "left_thigh")
    pb, qb = robot.capsule_segment(qfull, "right_thigh")
    expected = segment_distance(pa, qa, pb, qb) - ca.radius - cb.radius
    assert robot.capsule_distance(qfull, "left_thigh", "right_thigh") == pytest.approx(
        expected, abs=1e-4)  # fcl GJK tolerance
    # A thigh and the shin below it share the knee: they overlap.
    assert robot.capsule_distance(qfull, "left_thigh", "left_shin") <= 0.0
    # Bring the legs together (hip roll inwards beyond the band): the thighs overlap.
    q = qfull.copy()
    for side, sign in (("left", -1.0), ("right", 1.0)):
        roll = [n for n in robot.joint_names if side in n and ("leg_" in n and "_2_" in n
                                                               or "hip_roll" in n)][0]
        q[7 + robot.joint_names.index(roll)] = sign * 0.5
    assert robot.capsule_distance(q, "left_thigh", "right_thigh") <= 0.0


def _motion(robot, q):
    n = len(q)
    return RobotMotion(120.0, np.tile([0, 0, robot.standing_base_height], (n, 1)),
                       np.tile([1.0, 0, 0, 0], (n, 1)), robot.joint_names, q)


def test_limits_find_no_fault_on_the_default_and_faults_on_violations(robot):
    still = _motion(robot, np.tile(robot.default_q, (60, 1)))
    assert find_faults(still, robot) == []
    assert AngleLimit().max_ratio(still, robot) <= 0.8
    assert SpeedLimit().max_ratio(still, robot) == 0.0

    q = np.tile(robot.default_q, (60, 1))
    knee = [n for n in robot.joint_names if "knee" in n or n == "leg_left_4_joint"][0]
    k = robot.joint_names.index(knee)
    # Beyond the band (0.9 of the half-range) from frame 20 to 29, reached slowly.
    target = robot.centre[k] + 0.9 * robot.half_range[k]
    q[:, k] = np.interp(np.arange(60), [0, 20, 29, 59],
                        [robot.default_q[k], target, target, robot.default_q[k]])
    faults = AngleLimit().find_faults(_motion(robot, q), robot)
    assert [(f.subject, f.kind) for f in faults] == [(knee, "angle")]
    assert faults[0].start_frame <= 20 and faults[0].end_frame >= 29
    assert faults[0].value == pytest.approx(0.9, abs=1e-6) and faults[0].bound == pytest.approx(0.8)
    ratio = AngleLimit().ratio(_motion(robot, q), robot)
    assert ratio.shape == (60, robot.n_joints) and ratio[25, k] == pytest.approx(0.9)

    # A jump of half a velocity limit in one frame -> speed ratio 60 at 120 Hz.
    q2 = np.tile(robot.default_q, (10, 1))
    q2[5:, k] += 0.5 * robot.velocity_limit[k] / 120.0 * 120.0 / 60.0
    speed = SpeedLimit()
    faults = speed.find_faults(_motion(robot, q2), robot)
    assert [(f.subject, f.start_frame, f.end_frame) for f in faults] == [(knee, 5, 5)]
    assert speed.max_ratio(_motion(robot, q2), robot) == pytest.approx(1.0)


def test_floor_limit_finds_a_sole_pushed_into_the_floor(robot):
    from stylemotion.faults import FloorLimit
    # the default standing posture (soles on the floor), the base lowered 3 cm over
    # frames 10-19 (both soles 3 cm into the floor) and 4 mm over 30-39 (within 5 mm)
    n = 50
    base = np.tile([0.2, -0.1, robot.standing_base_height], (n, 1))
    base[10:20, 2] -= 0.03
    base[30:40, 2] -= 0.004
    motion = RobotMotion(120.0, base, np.tile([1.0, 0, 0, 0], (n, 1)), robot.joint_names,
                         np.tile(robot.default_q, (n, 1)))
    limit = FloorLimit()
    heights = limit.sole_heights(motion, robot)
    for f in (0, 15, 35):
        qfull = robot.configuration(motion.base_pos[f], motion.base_quat[f], motion.q[f])
        for k, side in enumerate(("left", "right")):
            assert heights[f, k] == pytest.approx(robot.sole_corners(qfull, side)[:, 2].min(),
                                                  abs=1e-9)
    assert heights[15].max() == pytest.approx(-0.03, abs=2e-4)
    faults = limit.find_faults(motion, robot)
    assert sorted((f.subject, f.start_frame, f.end_frame) for f in faults) == [
        ("left foot", 10, 19), ("right foot", 10, 19)]
    assert all(f.kind == "floor" and f.value == pytest.approx(-0.03, abs=2e-4)
               and f.bound == -0.005 for f in faults)
