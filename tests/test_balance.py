"""Balance building blocks: support polygons, desired ZMP, Algorithm 3.1, the ZMP filter."""
import numpy as np
import pytest

from stylemotion import balance


def test_polygon_margin_inside_outside_and_degenerate():
    square = balance.convex_hull_2d(np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]]))
    assert len(square) == 4
    assert np.isclose(balance.polygon_margin([0.5, 0.5], square), 0.5)
    assert np.isclose(balance.polygon_margin([0.9, 0.5], square), 0.1)
    assert np.isclose(balance.polygon_margin([1.5, 0.5], square), -0.5)
    assert np.isclose(balance.polygon_margin([2.0, 2.0], square), -np.sqrt(2))
    segment = np.array([[0.0, 0.0], [1.0, 0.0]])
    assert np.isclose(balance.polygon_margin([0.5, 0.2], segment), -0.2)


def _lipm_zmp(waist, z, dt):
    acc = np.zeros_like(waist)
    acc[1:-1] = (waist[2:] - 2 * waist[1:-1] + waist[:-2]) / dt ** 2
    return waist - z / 9.81 * acc


def test_cart_table_filter_reaches_the_desired_zmp_of_a_cart_table_model():
    dt, z = 1 / 120, 0.9
    t = np.arange(0, 4, dt)
    desired = np.stack([0.1 * np.sign(np.sin(2 * np.pi * t / 2)) * (t > 0.5) * (t < 3.5),
                        np.zeros_like(t)], 1)
    waist0 = np.zeros_like(desired)
    waist, zmp, history = balance.compensate_waist(
        waist0, lambda w: _lipm_zmp(w, z, dt), desired, z, dt, iterations=3)
    assert history[0] > 0.05
    interior = slice(2, -2)
    assert np.sqrt(np.mean((zmp[interior] - desired[interior]) ** 2)) < 1e-3
    # The segment's boundary waist does not move (segments graft onto each other there).
    assert np.allclose(waist[0], 0) and np.allclose(waist[-1], 0)


def test_desired_zmp_sits_under_stance_foot_and_travels_during_stand():
    t = np.arange(0, 3, 1 / 120)
    left = np.tile([0.0, 0.1], (len(t), 1))
    right = np.tile([0.0, -0.1], (len(t), 1))
    swing = np.zeros(len(t), int)
    swing[(t > 0.5) & (t < 1.0)] = 1          # left swings: right supports
    swing[(t > 1.5) & (t < 2.0)] = 2          # right swings: left supports
    zmp = balance.desired_zmp(t, left, right, swing)
    assert np.allclose(zmp[(t > 0.6) & (t < 0.9)], [0.0, -0.1])
    assert np.allclose(zmp[(t > 1.6) & (t < 1.9)], [0.0, 0.1])
    between = zmp[(t > 1.0) & (t < 1.5), 1]
    assert np.all(np.diff(between) >= -1e-12) and between[0] < -0.09 and between[-1] > 0.09
    assert np.allclose(zmp[0], [0, 0], atol=1e-4) and np.allclose(zmp[-1], [0, 0], atol=1e-4)


def test_a_long_stand_rests_the_zmp_and_the_waist_between_the_feet():
    """A 3 s STAND between two STEPs of the left foot (the right supports both): the ZMP
    went to the right foot and stayed there for all 3 s, the waist with it, the left
    foot of a wide stance beyond the leg. Now: to the midpoint in ZMP_TRANSFER_S, a
    rest there, back to the right foot in the STAND's last ZMP_TRANSFER_S."""
    t = np.arange(0, 5, 1 / 120)
    left = np.tile([0.0, 0.3], (len(t), 1))
    right = np.tile([0.0, -0.3], (len(t), 1))
    swing = np.zeros(len(t), int)
    swing[(t > 0.5) & (t < 1.0)] = 1          # left swings, right supports
    swing[(t > 4.0) & (t < 4.5)] = 1          # again, after a 3 s STAND
    assert balance.resting_stands(t, swing) == [(int(np.flatnonzero(t >= 1.0)[0]),
                                                 int(np.flatnonzero(t > 4.0)[0]))]
    zmp = balance.desired_zmp(t, left, right, swing)
    rest = (t > 1.0 + balance.ZMP_TRANSFER_S + 0.01) & (t < 4.0 - balance.ZMP_TRANSFER_S - 0.01)
    assert np.allclose(zmp[rest], [0.0, 0.0])
    assert zmp[np.searchsorted(t, 1.02), 1] < -0.29 and zmp[np.searchsorted(t, 3.98), 1] < -0.29
    assert np.abs(np.diff(zmp[:, 1])).max() < 0.01          # eased, no jump
    waist = balance.initial_waist(t, left, right, [(0.5, 0.75, "left"), (4.0, 4.25, "left")],
                                  rests=[(1.0, 4.0)])
    plain = balance.initial_waist(t, left, right, [(0.5, 0.75, "left"), (4.0, 4.25, "left")])
    mid = np.searchsorted(t, [1.5, 2.5, 3.5])
    assert np.abs(waist[mid, 1]).max() < 0.01                # over the feet's midpoint
    assert plain[mid, 1].max() < -0.15                # Algorithm 3.1 alone: 0.8 to the right
    # a STAND shorter than LONG_STAND_S travels from foot to foot as before
    short = np.zeros(len(t), int)
    short[(t > 0.5) & (t < 1.0)] = 1
    short[(t > 2.0) & (t < 2.5)] = 1
    assert balance.resting_stands(t, short) == []


def test_initial_waist_leans_toward_the_support_foot_at_step_mid_times():
    t = np.arange(0, 3, 1 / 120)
    left = np.tile([0.0, 0.1], (len(t), 1))
    right = np.tile([0.0, -0.1], (len(t), 1))
    waist = balance.initial_waist(t, left, right, [(0.5, 0.75, "left"), (1.5, 1.75, "right")],
                                  weight=0.8)
    i1, i2 = np.searchsorted(t, [0.75, 1.75])
    assert np.isclose(waist[i1, 1], -0.06, atol=1e-3)     # 0.8 toward the right foot
    assert np.isclose(waist[i2, 1], 0.06, atol=1e-3)
    assert np.allclose(waist[0], [0, 0]) and np.allclose(waist[-1], [0, 0], atol=1e-9)


def _walk_waist(step_s, dt=1 / 120):
    """Algorithm 3.1's waist and the desired ZMP for steps every ``step_s`` on feet
    0.2 m apart, alternating feet, walking forward 0.3 m a step."""
    n_steps = 8
    t = np.arange(0, (n_steps + 2) * step_s, dt)
    stride = 0.3
    left = np.column_stack([np.zeros_like(t), np.full_like(t, 0.1)])
    right = np.column_stack([np.zeros_like(t), np.full_like(t, -0.1)])
    swing = np.zeros(len(t), int)
    steps = []
    for k in range(n_steps):
        t0 = (k + 0.5) * step_s
        t1 = t0 + 0.8 * step_s
        foot = "left" if k % 2 == 0 else "right"
        track = left if foot == "left" else right
        moving = (t >= t0) & (t < t1)
        track[moving, 0] += stride * (t[moving] - t0) / (t1 - t0)
        track[t >= t1, 0] += stride
        swing[moving] = 1 if foot == "left" else 2
        steps.append((t0, 0.5 * (t0 + t1), foot))
    waist = balance.initial_waist(t, left, right, steps)
    return waist, balance.desired_zmp(t, left, right, swing), dt


def test_a_walks_initial_waist_is_made_cart_table_feasible():
    z = 0.9
    waist, desired, dt = _walk_waist(0.25)   # a human walk's pace
    before = np.linalg.norm(_lipm_zmp(waist, z, dt) - desired, axis=1)
    assert before[1:-1].max() > 0.3          # Algorithm 3.1 asks far too much of the waist
    fixed, moved = balance.cart_feasible_waist(waist, desired, z, dt, radius=0.03)
    after = np.linalg.norm(_lipm_zmp(fixed, z, dt) - desired, axis=1)
    assert after[1:-1].max() <= 0.03 + 1e-6
    assert moved > 0.05
    np.testing.assert_allclose(fixed[[0, -1]], waist[[0, -1]], atol=1e-12)  # ends stay
    # only the frames asked for: the rest keeps (most of) its excess
    half = np.arange(len(waist)) < len(waist) // 2
    part, _ = balance.cart_feasible_waist(waist, desired, z, dt, radius=0.03, where=half)
    err = np.linalg.norm(_lipm_zmp(part, z, dt) - desired, axis=1)
    assert err[1:len(waist) // 2].max() <= 0.03 + 1e-6
    assert err[len(waist) // 2:-1].max() > 0.2


def test_a_slow_dances_initial_waist_is_left_as_it_is():
    waist, desired, dt = _walk_waist(1.5)
    # (its cart ZMP strays up to 0.198 m: Algorithm 3.1 stops 0.8 of the way to a foot)
    fixed, moved = balance.cart_feasible_waist(waist, desired, 0.9, dt, radius=0.25)
    assert moved == 0.0 and np.array_equal(fixed, waist)


def _zmp_by_rnea(motion, robot):
    """An independent oracle: the floor wrench as the free-flyer's inverse dynamics
    (rnea root wrench), with forward-difference derivatives."""
    import pinocchio as pin
    qs = [robot.configuration(motion.base_pos[i], motion.base_quat[i], motion.q[i])
          for i in range(motion.n_frames)]
    out = np.full((motion.n_frames, 2), np.nan)
    dt = motion.dt
    for k in range(1, motion.n_frames - 1):
        v = 0.5 * (pin.difference(robot.model, qs[k - 1], qs[k])
                   + pin.difference(robot.model, qs[k], qs[k + 1])) / dt
        a = (pin.difference(robot.model, qs[k], qs[k + 1])
             - pin.difference(robot.model, qs[k - 1], qs[k])) / dt ** 2
        tau = pin.rnea(robot.model, robot.data, qs[k], v, a)
        wrench = pin.XYZQUATToSE3(qs[k][:7]).act(pin.Force(tau[:3], tau[3:6]))
        f, n = wrench.linear, wrench.angular
        out[k] = (-n[1] / f[2], n[0] / f[2])
    return out


def test_whole_body_zmp_matches_an_inverse_dynamics_oracle_and_flags_flight():
    from conftest import swaying_stand
    from stylemotion.motion import RobotMotion
    from stylemotion.robot import load_robot
    robot = load_robot("talos")
    motion = swaying_stand(robot, 2.0, 0.4, 0, 0.03)
    t, quat = motion.times, motion.base_quat
    zmp = balance.zmp_from_motion(motion, robot)
    oracle = _zmp_by_rnea(motion, robot)
    np.testing.assert_allclose(zmp[2:-2], oracle[2:-2], atol=2e-4)   # ends: one-sided
    assert np.ptp(zmp[:, 0]) > 0.05            # the sway really moves the ZMP
    # Free fall: the floor carries nothing, so there is no ZMP.
    fall = RobotMotion(120.0, np.column_stack([np.zeros((3, len(t))).T[:, :2],
                                               1.5 - 0.5 * 9.81 * t ** 2]),
                       quat, robot.joint_names, np.tile(robot.default_q, (len(t), 1)))
    assert np.all(np.isnan(balance.zmp_from_motion(fall, robot)[2:-2]))


def test_the_three_point_zmp_sees_a_one_frame_kink_four_times_as_strongly():
    # a base 1 mm off its track for one frame: the central difference of central
    # differences reads -delta / (2 dt^2) there, the 3-point second difference
    # -2 delta / dt^2; away from the kink both agree with the oracle
    from conftest import swaying_stand
    from stylemotion.robot import load_robot
    robot = load_robot("talos")
    smooth = swaying_stand(robot, 1.0, 0.0, 0, 0.02)
    k = 60
    kinked = smooth.base_pos.copy()
    kinked[k, 0] += 0.001
    motion = swaying_stand(robot, 1.0, 0.0, 0, 0.02, base=kinked)
    wide = balance.zmp_from_motion(motion, robot) - balance.zmp_from_motion(smooth, robot)
    narrow = (balance.zmp_from_motion(motion, robot, three_point=True)
              - balance.zmp_from_motion(smooth, robot, three_point=True))
    assert abs(wide[k, 0]) > 0.01                    # 1 mm in a frame moves the ZMP cm
    assert narrow[k, 0] / wide[k, 0] == pytest.approx(4.0, rel=0.05)
    oracle = _zmp_by_rnea(smooth, robot)
    np.testing.assert_allclose(balance.zmp_from_motion(smooth, robot, three_point=True)[2:-2],
                               oracle[2:-2], atol=2e-4)


def test_a_run_without_a_support_polygon_is_said_in_words_not_as_inf_cm():
    # live's report once read "ZMP inf cm outside the support polygon" (value inf,
    # which strict JSON cannot hold) for frames with no foot on the floor
    import json
    from stylemotion.balance import ZmpLimit
    margins = np.array([0.1, -np.inf, -np.inf, 0.1, -0.05, -np.inf, 0.1])
    faults = ZmpLimit().find_faults(None, None, margins=margins)
    assert [(f.start_frame, f.end_frame, f.subject) for f in faults] == [
        (1, 2, "no support"), (4, 5, "support polygon")]
    assert faults[0].value == 0.0 and "inf" not in faults[0].note
    assert faults[1].value == pytest.approx(0.05) and "no foot under it" in faults[1].note
    json.dumps([f.value for f in faults], allow_nan=False)
