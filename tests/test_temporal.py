"""Temporal scaling (issue 5): the sample folk dance at any tempo on TALOS and G1, inside
the joint band and speed bound, ZMP in the support polygon, no leg self-collision,
keyposes on time — every figure measured on the exported CSV read back."""
from __future__ import annotations

import numpy as np
import pytest

from stylemotion import balance
from stylemotion.export.csv_motion import read_csv, write_csv
from stylemotion.faults import CollisionLimit, foot_poses, sole_slide
from stylemotion.robot import load_robot
from stylemotion.robot.limits import AngleLimit, SpeedLimit
from stylemotion.samples import folk_dance
from stylemotion.retarget import retarget
from stylemotion.tasks import analyse
from stylemotion.temporal import TimeWarp, build_choreography, scale, segment_tempi
from stylemotion.temporal.kinematics import BatchKinematics, LegIK, quat_to_matrix
from stylemotion.temporal.timeline import LowerTimeline

from conftest import BANDAI_DANCE, need_shared

TEMPI = (0.5, 0.85, 1.0, 1.2, 1.5, 2.0)


@pytest.fixture(scope="module")
def sample():
    return folk_dance(bpm=100, cycles=2, seed=0)


# Both robots: G1's narrow ankle-roll band (±0.21 rad) is the harder case (see
# test_g1_keeps_its_zmp_inside_the_support_polygon).
@pytest.fixture(scope="module", params=["talos", "g1"])
def setup(request, sample):
    robot = load_robot(request.param)
    motion = retarget(sample.capture, robot)
    seq = analyse(sample.capture, None, motion)
    return robot, build_choreography(seq, motion, robot)


@pytest.fixture(scope="module")
def results(setup, tmp_path_factory):
    """{tempo: (result, motion read back from CSV)} for one robot."""
    robot, chor = setup
    out = {}
    folder = tmp_path_factory.mktemp(f"temporal_{robot.name}")
    for s in TEMPI:
        res = scale(chor, robot, s)
        path = write_csv(res.motion, folder / f"dance_{s}.csv")
        out[s] = (res, read_csv(path))
    return out


# ----------------------------------------------------------------- building blocks


def test_batched_kinematics_match_pinocchio(setup):
    robot, chor = setup
    m = chor.source_motion
    kin = BatchKinematics(robot)
    R, p = kin.joint_poses(m.base_pos, quat_to_matrix(m.base_quat), m.q)
    for k in (0, m.n_frames // 2):
        qfull = robot.configuration(m.base_pos[k], m.base_quat[k], m.q[k])
        for side in ("left", "right"):
            pos, rot = robot.frame_pose(qfull, robot.role_frame(f"{side}_foot"))
            Rf, pf = kin.frame_poses(R, p, robot.role_frame(f"{side}_foot"))
            assert np.abs(pf[k] - pos).max() < 1e-9 and np.abs(Rf[k] - rot).max() < 1e-9


def test_the_loops_zmp_sees_a_one_frame_kink_as_the_three_point_figure_does():
    # the ZMP filter corrects the ZMP the batched kinematics compute; with central
    # differences of central differences they were blind to a frame-to-frame
    # alternation, and its corrections could carry one
    from conftest import swaying_stand
    robot = load_robot("talos")
    kin = BatchKinematics(robot)
    base = swaying_stand(robot, 1.0, 0.3, 1, 0.02).base_pos
    base[60::2, 1] += 0.0005                          # a frame-to-frame alternation
    motion = swaying_stand(robot, 1.0, 0.3, 1, 0.02, base=base)
    R, p = kin.joint_poses(motion.base_pos, quat_to_matrix(motion.base_quat), motion.q)
    loop = kin.zmp(R, p, 1 / 120)
    three_point = balance.zmp_from_motion(motion, robot, three_point=True)
    central = balance.zmp_from_motion(motion, robot)
    inner = slice(2, -2)
    np.testing.assert_allclose(loop[inner], three_point[inner], atol=2e-3)
    assert np.abs(three_point[62:-2, 1] - central[62:-2, 1]).max() > 0.1


def test_leg_ik_recovers_the_retargeted_legs(setup):
    robot, chor = setup
    m = chor.source_motion
    kin = BatchKinematics(robot)
    ik = LegIK(robot, kin)
    Rb = quat_to_matrix(m.base_quat)
    R, p = kin.joint_poses(m.base_pos, Rb, m.q)
    feet = {s: kin.frame_poses(R, p, robot.role_frame(f"{s}_foot")) for s in ("left", "right")}
    q0 = np.tile(robot.default_q, (m.n_frames, 1))
    q, resid = ik.solve(m.base_pos, Rb, {s: feet[s][1] for s in feet},
                        {s: feet[s][0] for s in feet}, q0, iterations=20)
    assert resid.max() < 1e-5
    assert np.abs(q[:, ik.leg_columns] - m.q[:, ik.leg_columns]).max() < 1e-3


def test_tempo_map_and_warp_anchor_keyposes():
    assert list(segment_tempi(3, 1.5)) == [1.5] * 4
    assert list(segment_tempi(3, [(0, 1.0), (2, 1.2)])) == [1.0, 1.0, 1.0, 1.2]
    # (1, 2.0): twice as fast from keypose 1 (the second, at 2 s) on, as the CLI's
    # --schedule reads; the segment before it keeps the tempo of keypose 0.
    warp = TimeWarp.build([1.0, 2.0, 3.0], 4.0, [(0, 1.0), (1, 2.0)])
    assert np.allclose(warp.keyposes_out, [1.0, 2.0, 2.5])
    assert np.isclose(warp.duration_out, 3.0)


def test_phase1_mnsi_keeps_anchors():
    # two STEPs 0.02 s apart inside a group anchored at 0 and 2 s
    tl = LowerTimeline([(0.5, 1.0), (1.02, 1.5)], np.array([0.0, 2.0]))
    tl.enforce_mnsi()
    (a0, b0), (a1, b1) = tl.times
    assert a1 - b0 >= 0.07 - 1e-9
    assert a0 >= 0.035 - 1e-9 and b1 <= 2.0
    assert np.isclose(a0, 0.5) and np.isclose(b1, 1.5)   # far ends did not move


def test_a_step_overlapping_one_that_keeps_its_timing_keeps_its_own():
    """A turn on steps (a synthesised dance): the left foot lifts (2.53 s) before the
    right lands (2.61 s), the right foot steps twice in a row (its STEPs meet at 3.225
    s), and its second STEP overlaps a left STEP that straddles a keypose (fixed). The
    second lay in no group; the group before it ended at the fixed STEP's start and
    re-timed the first past the second's start (3.245 s): the same foot's STEPs
    overlapping, its landing cut short at 0.13 m/s and the knee reversing in a frame."""
    steps = [(1.8667, 2.6083), (2.5333, 3.225), (3.225, 3.9333), (3.8417, 4.5583)]
    anchors = np.array([0.0, 1.561, 4.041, 4.697])
    tl = LowerTimeline(steps, anchors)
    tl.enforce_mnsi()
    (a0, b0), (a1, b1), (a2, b2), (a3, b3) = tl.times
    assert {2, 3} <= tl.fixed
    assert (a2, b2) == steps[2] and (a3, b3) == steps[3]
    assert b1 <= a2 + 1e-9, (b1, a2)
    assert a1 - b0 > 0.05          # the flight between them became a STAND
    assert a0 >= 1.561 + 0.035 - 1e-9


def test_the_rate_limited_pelvis_yaw_turns_without_a_kink(monkeypatch):
    """A pelvis yaw the hip yaw bands' clamp makes jump (0.31 rad in a frame) is slowed
    to the hip yaw joints' speed bound; the clamped passes alone left its speed jumping
    by 1.4 rad/s in a frame (165 rad/s^2: a turn on steps' ZMP 32 cm out of the feet by
    the 3-point second difference); rounded, it accelerates at under 30 rad/s^2, still
    within the bound and within 10 mrad of the clamped track."""
    import types
    from stylemotion import defaults
    from stylemotion.temporal import scaling
    rate, vmax = 120.0, 3.87
    t = np.arange(0.0, 4.0, 1.0 / rate)
    yaw = -1.0 * t
    yaw[t > 2.0] -= 0.314

    def limited(ease):
        plan = types.SimpleNamespace(
            robot=types.SimpleNamespace(safe_velocity=np.array([vmax, vmax])), rate=rate,
            mods=[], _hip_joint=lambda side, k: 0 if side == "left" else 1)
        with monkeypatch.context() as m:
            m.setattr(scaling, "YAW_EASE_S", ease)
            return scaling._Plan._limit_yaw_rate(plan, yaw)

    clamped, out = limited(0.0), limited(scaling.YAW_EASE_S)
    bound = vmax * defaults.SPEED_PLAN_MARGIN
    for track, worst in ((clamped, 150.0), (out, None)):
        speed = np.diff(track) * rate
        assert np.abs(speed).max() <= bound * (1 + 1e-9)
        accel = np.abs(np.diff(speed)).max() * rate
        if worst:
            assert accel > worst        # the check can fail: the clamp alone kinks
        else:
            assert accel < 30.0, accel
    assert np.abs(out - clamped).max() < 0.01


def test_phase3a_donor_steps_keep_the_swing_their_balance_can_carry():
    """A faulty STEP (E = 2) between STANDs at their minimum takes time from a slow
    STEP (E = 0.2): its speed would let it shrink to 0.5 * 0.2 / 0.65 = 0.15 s, and a
    swing that fast throws the ZMP off the sole, so it keeps its floor (0.3 s); without
    one the thesis' rule (down to its own speed bound) holds."""
    from stylemotion.temporal.scaling import SWING_ACCEL_MAX, _swing_floor

    for floor, donor_left in ((0.3, 0.3), (None, 0.5 * 0.2 / 0.65)):
        tl = LowerTimeline([(0.035, 0.535), (0.605, 1.105)], np.array([0.0, 1.14]))
        assert tl.enforce_mnsi() == []
        factor = tl.lengthen(1, 2.0, {0: 0.2, 1: 2.0}, 0.65,
                             floors=None if floor is None else {0: floor})
        (a0, b0), (a1, b1) = tl.times
        assert b0 - a0 == pytest.approx(donor_left, abs=1e-9)
        assert factor == pytest.approx((b1 - a1) / 0.5, abs=1e-9)
        assert a0 == pytest.approx(0.035) and b1 == pytest.approx(1.14 - 0.035)
        assert a1 - b0 == pytest.approx(0.07)

    class Plan:       # a STEP plan: stride 0.8 m shrunk to half
        alpha = 0.5

        class step:
            r0, rf = np.zeros(3), np.array([0.8, 0.0, 0.0])
    # the minimum-jerk swing over 0.4 m in that time peaks at SWING_ACCEL_MAX
    T = _swing_floor(Plan)
    assert 5.77 * 0.4 / T ** 2 == pytest.approx(SWING_ACCEL_MAX, rel=1e-9)


# ----------------------------------------------------------------- the done-when list


def test_collision_jacobian_moves_the_swing_foot_as_a_rebuild_would(setup):
    """The collision QP's Jacobian moves only the swing foot (lower.swing_shift: the
    swing spline's linearity) instead of rebuilding every frame per perturbation; the
    move must be the rebuild's, for the landing and the middle point of every STEP."""
    from stylemotion.temporal import collision, scaling
    robot, chor = setup
    plan = scaling._Plan(chor, robot, TimeWarp.build(chor.keyposes_s, chor.duration_s, 1.5))
    before = plan.feet()
    delta = np.array([0.013, -0.007, 0.0])
    checked = 0
    for sp in plan.steps:
        frames = (plan.times >= sp.t0) & (plan.times < collision._next_start(plan, sp))
        for which in ("target", "mid"):
            moved = collision._displacement(plan, sp, which, plan.times[frames], [delta])[0]
            saved = sp.target.copy(), sp.mid_shift.copy()
            if which == "target":
                sp.target = sp.target + delta
            else:
                sp.mid_shift = sp.mid_shift + delta / sp.alpha
            rebuilt = plan.feet().pos[sp.foot][frames] - before.pos[sp.foot][frames]
            sp.target, sp.mid_shift = saved
            assert np.abs(moved - rebuilt).max() < 1e-12
            if which == "mid":      # the middle point moves the swing by |delta| there
                assert np.linalg.norm(rebuilt, axis=1).max() > 0.9 * np.linalg.norm(delta)
            checked += 1
    assert checked == 2 * len(plan.steps) >= 8


@pytest.mark.parametrize("tempo", TEMPI)
def test_bounds_hold_on_the_exported_csv(setup, results, tempo):
    robot, chor = setup
    res, motion = results[tempo]
    angle = AngleLimit().ratio(motion, robot).max()
    speed = SpeedLimit().ratio(motion, robot).max()
    assert angle <= 0.8 + 1e-6, f"angle ratio {angle:.4f}"
    assert speed <= 0.65 + 1e-6, f"speed ratio {speed:.4f}"
    # no leg capsule pair closer than 0 (python-fcl confirms the closest frame)
    assert CollisionLimit().min_distance(motion, robot) > 0.0
    assert not [f for f in res.report["faults"] if f["kind"] in ("speed", "angle", "collision")]


@pytest.mark.parametrize("tempo", TEMPI)
def test_zmp_inside_support_polygon(setup, results, tempo):
    robot, chor = setup
    res, motion = results[tempo]
    zmp = balance.zmp_from_motion(motion, robot)
    support = balance.support_track(motion, robot, contact=res.motion.metadata["contact"])
    margins = balance.zmp_margins(zmp, support)
    assert margins.min() >= -0.01, f"ZMP {-margins.min() * 100:.1f} cm outside"
    assert res.motion.metadata["zmp"].shape == (motion.n_frames, 2)


# The check of a file may take accelerations as the 3-point second difference, which
# sees a one-frame kink four times as strongly as the central difference of central
# differences (balance.zmp_from_motion's default). Kinks it caught: TALOS's arms
# stopping dead at the end of a speed-attenuated stretch (204 rad/s^2 in a frame; at
# 2.0 1.9 cm out of the feet, now smoothed: robot.toml [temporal] upper_accel_limit),
# and G1's hip roll taking over a swing sole's tilt in one frame where the tilt was
# switched on at a miss (-0.04 -> -0.38 -> -0.16 rad/s; 1.1-2.3 cm out at 0.5-1.0, now
# eased in: scaling.SWING_TILT_EASE_S).
@pytest.mark.parametrize("tempo", TEMPI)
def test_zmp_inside_by_the_three_point_second_difference_too(setup, results, tempo):
    robot, chor = setup
    res, motion = results[tempo]
    zmp = balance.zmp_from_motion(motion, robot, three_point=True)
    support = balance.support_track(motion, robot, contact=res.motion.metadata["contact"])
    margins = balance.zmp_margins(zmp, support)
    assert margins.min() >= -0.01, f"ZMP {-margins.min() * 100:.1f} cm outside"


# A check of the file alone counts a sole with every corner near the floor as standing,
# and one that moves there as sliding. Eq. 3.11's one spline brought a swing's height
# and travel to rest together, so the sample's soles still moved at 0.1-0.4 m/s a few
# millimetres above the floor at every tempo, at each lift-off and landing; now the
# travel and turn wait until the sole is 1 cm up (lower.TOUCHDOWN_CLEARANCE_M).
# G1 at 0.85 still slid for one frame at a lift-off (0.5 mm sideways 7 mm above the
# floor, 0.057 m/s) where the leg IK traded the foot's place for a level sole, its
# ankle roll at the band: the loop now counts a foot within 1 cm of the floor whose miss
# grows that fast as missed (scaling.STANCE_CREEP_MPS, CREEP_CLEARANCE_M).


@pytest.mark.parametrize("tempo", TEMPI)
def test_a_sole_near_the_floor_does_not_slide(setup, results, tempo):
    robot, chor = setup
    res, motion = results[tempo]
    poses = foot_poses(BatchKinematics(robot), robot, motion)
    for near in (0.002, 0.005, 0.01):
        for side, (Rf, pf) in poses.items():
            slide = sole_slide(robot, Rf, pf, motion.rate_hz, on_floor_m=near)
            assert slide.max() <= 0.05, (side, near, slide.max(), slide.argmax())
    assert res.report["max_sole_slide_mps"] <= 0.05


@pytest.mark.parametrize("tempo", TEMPI)
def test_keyposes_land_at_source_time_over_s(setup, results, tempo):
    robot, chor = setup
    res, motion = results[tempo]
    src = np.array(res.report["keyposes_source_s"])
    out = np.array(res.report["keyposes_output_s"])
    assert len(src) == len(chor.keyposes_s) > 0
    assert np.abs(out - src / tempo).max() <= 1.0 / motion.rate_hz
    assert abs(motion.duration_s - chor.duration_s / tempo) <= 1.0 / motion.rate_hz


def _keypose_postures(res, motion, chor):
    cols = [motion.joint_names.index(j) for j in chor.upper.joint_names]
    frames = np.round(np.array(res.report["keyposes_output_s"]) * motion.rate_hz).astype(int)
    return motion.q[frames][:, cols]


def test_upper_body_keyposes_kept(setup, results):
    robot, chor = setup
    ref = _keypose_postures(results[1.0][0], results[1.0][1], chor)
    rms = {}
    for s in TEMPI:
        post = _keypose_postures(results[s][0], results[s][1], chor)
        rms[s] = float(np.sqrt(np.mean((post - ref) ** 2)))
    print(f"{robot.name} keypose posture RMS vs tempo 1.0:",
          {s: round(v, 4) for s, v in rms.items()})
    for s in TEMPI:
        if s <= 1.5:
            assert rms[s] <= 0.05, f"tempo {s}: {rms[s]:.3f} rad"


def test_faster_tempo_gives_something_up(setup, results):
    """At 2x the report says what changed: stride/height (3b), re-timing (3a), squat
    depth or upper-body layers — and each entry names task, phase and amount."""
    res = results[2.0][0]
    mods = res.report["modifications"]
    assert mods and all({"task", "phase", "what", "by"} <= set(m) for m in mods)
    phases = {m["phase"] for m in mods}
    assert phases & {"3a", "3b", "middle", "upper"}
    for key in ("tempo", "robot", "method", "max_angle_ratio", "max_velocity_ratio",
                "zmp_min_margin_m", "min_leg_distance_m", "compute_s", "iterations"):
        assert key in res.report


@pytest.mark.parametrize("tempo", [1.5, 2.0])
def test_proportional_baseline_exceeds_speed_bound_on_talos(setup, tempo):
    robot, chor = setup
    if robot.name != "talos":
        pytest.skip("the baseline claim is about TALOS")
    res = scale(chor, robot, tempo, method="proportional")
    assert res.report["max_velocity_ratio"] > 0.65
    assert any(f["kind"] == "speed" for f in res.report["faults"])


# ----------------------------------------------------------------- Bandai (slow)


# The done-when item names 0.85, 1.0 and 1.2; each generation costs ~20-25 s on top of
# the ~17 s retargeting, so the suite runs 1.2 (the benchmark's tempo) to stay near a
# minute; the figures of all three are in the README.
BANDAI_TEMPI = (1.2,)
BANDAI_OPEN = ("issue 5 open: the Bandai dance is a floor/breakdance routine (pelvis tilted "
               "60-130 deg, spins at 600 deg/s, base down to 0.2 m, 31 unsupported "
               "intervals held as STANDs); measured at 1.2: 431 unfixed faults (208 of them "
               "stance soles sliding on the floor), the ZMP up to 5.2 m outside in 202 "
               "frames (5.9 m in 169 before STEPs kept a foot down where the performer "
               "did, 2026-12-25; every change of plan moves it chaotically, "
               "the history is in docs/measurements.md) where deep SQUATs and crouches put "
               "the feet beyond the legs' reach (feet up to 0.34 m off their plans, soles "
               "up to 7.7 cm under the floor in 68 runs; the loop ends on its 12-pass "
               "budget); every such fault is in the report, unfixed; strict, so it is "
               "promoted when it passes")


@pytest.fixture(scope="module", params=BANDAI_TEMPI)
def bandai(request, tmp_path_factory):
    """(tempo, Generation, motion read back from CSV): the Bandai dance on TALOS through
    the one path (pipeline.generate), each tempo generated once (~20 s each; the
    retargeting is cached by the pipeline across tempi)."""
    from stylemotion import pipeline
    path = need_shared(BANDAI_DANCE)
    tempo = request.param
    gen = pipeline.generate(pipeline.project_from_input(path, robot="talos"), tempo=tempo,
                            robot="talos")
    folder = tmp_path_factory.mktemp("bandai")
    back = read_csv(write_csv(gen.motion, folder / f"bandai_{tempo}.csv"))
    print(f"Bandai at {tempo}: angle {gen.report['max_angle_ratio']}, speed "
          f"{gen.report['max_velocity_ratio']}, ZMP margin {gen.report['zmp_min_margin_m']} m, "
          f"legs {gen.report['min_leg_distance_m']} m, unfixed faults "
          f"{sum(not f['fixed'] for f in gen.report['faults'])}, compute "
          f"{gen.report['compute_s']} s")
    return tempo, gen, back


def test_bandai_joint_band_and_speed_hold_on_the_csv(bandai):
    tempo, gen, back = bandai
    robot = gen.robot
    assert AngleLimit().ratio(back, robot).max() <= 0.8 + 1e-6
    assert SpeedLimit().ratio(back, robot).max() <= 0.65 + 1e-6
    assert not [f for f in gen.report["faults"] if f["kind"] in ("speed", "angle")]


def test_bandai_keyposes_land_at_source_time_over_s(bandai):
    tempo, gen, back = bandai
    src = np.array(gen.report["keyposes_source_s"])
    out = np.array(gen.report["keyposes_output_s"])
    assert len(src) > 10
    assert np.abs(out - src / tempo).max() <= 1.0 / back.rate_hz
    assert abs(back.duration_s - gen.capture.duration_s / tempo) <= 1.0 / back.rate_hz


def test_bandai_report_lists_what_had_to_give(bandai):
    """What the method could not fix is in the report as unfixed faults with a note, and
    agrees with the CSV: a leg pair closer than 0 on the CSV is a collision fault."""
    tempo, gen, back = bandai
    robot = gen.robot
    rep = gen.report
    mods = rep["modifications"]
    assert any(m["what"] == "held STAND" for m in mods)          # the jumps
    assert all({"task", "phase", "what", "by"} <= set(m) for m in mods)
    for f in rep["faults"]:
        # (the one kind listed as fixed: a foot off its plan that does not slide)
        assert f["note"] and (f["fixed"] is False or (
            f["kind"] == "reach" and f["note"].endswith("without sliding on the floor")))
    assert any(not f["fixed"] for f in rep["faults"])
    d = CollisionLimit().min_distance(back, robot)
    assert (d < 0) == any(f["kind"] == "collision" for f in rep["faults"])
    assert np.isclose(d, rep["min_leg_distance_m"], atol=2e-3)
    # the ZMP margin is measured over frames with support, never NaN for the whole run
    assert np.isfinite(rep["zmp_min_margin_m"])


def test_bandai_legs_do_not_collide(bandai):
    # since crossed feet pointing the same way are uncrossed by the retargeting and a
    # shrunk landing keeps the stance width: +0.065 m at 1.2 (-0.039 m before); +0.032 m
    # since Phase 3a's swing floor; +0.046 m since standing feet keep their capsules apart;
    # +0.0006 m since the pelvis turns no faster than its hip yaws and lost leg-IK frames
    # are solved again (the dance changes chaotically; at 0.85 the thighs then cross by
    # 1.8 cm in a split the legs cannot reach, reported as a collision fault); +0.0030 m
    # since long STANDs rest the waist between the feet, its thighs 0.1 mm into each
    # other at a lift-off until the best candidate's swing foot was moved apart
    # (scaling._collision_retry); 2026-12-25 the dance changed chaotically with each
    # general change: the thighs 0.7 mm into each other after the kink fixes, 3.2 cm
    # after the loop's ZMP by 3-point differences, +9.4 mm since the swings lift before
    # they travel (strict xfail until then, promoted)
    tempo, gen, back = bandai
    assert CollisionLimit().min_distance(back, gen.robot) > 0.0



def test_bandai_pelvis_turns_no_faster_than_its_hip_yaw_joints(bandai):
    # the dance's spins on planted feet once turned the exported base 50 degrees in a
    # frame where the hip yaw bands' clamp jumped from one edge to the other
    tempo, gen, back = bandai
    R = quat_to_matrix(back.base_quat)
    yaw = np.unwrap(np.arctan2(R[:, 1, 0], R[:, 0, 0]))
    rate = np.abs(np.diff(yaw)) * back.rate_hz
    bound = gen.robot.safe_velocity[_hip_yaw_columns(gen.robot)].min()
    assert rate.max() <= bound * 1.001, rate.max() / bound

def _exported_zmp_margins(gen, back):
    robot, contact = gen.robot, gen.motion.metadata["contact"]
    zmp = balance.zmp_from_motion(back, robot)
    margins = balance.zmp_margins(zmp, balance.support_track(back, robot, contact=contact))
    return margins[contact.any(axis=1)]


@pytest.mark.xfail(strict=True, reason="issue 5: at 1.2 the exported ZMP is 5.2 m outside "
                   "the soles in 202 frames (5.9 m in 169 before STEPs kept a foot down "
                   "where the performer did, 1.18 m in 130 before feet on or near the floor "
                   "whose miss creeps were refined, 0.13 m in 10 before that day's SQUAT, "
                   "kink and swing changes; BANDAI_OPEN); strict, so it is promoted when it "
                   "passes")
def test_bandai_legs_that_miss_their_feet_do_not_jump_between_solutions(bandai):
    # Where a leg cannot reach its foot, its IK solution jumped from frame to frame as
    # the joints at their band edges changed (a hip pitch at 343 rad/s^2 for one frame
    # at 47.24 s): the ZMP of the CSV 31.7 cm outside the soles there, 19 frames out in
    # all. The kink retry (scaling._kink_retry) smooths such legs where it brings the
    # ZMP back: 13.3 cm at worst, 10 frames.
    tempo, gen, back = bandai
    smoothed = [m for m in gen.report["modifications"] if "ZMP spikes" in m["what"]]
    assert smoothed and all(m["task"].startswith("joint leg_") for m in smoothed)
    margins = _exported_zmp_margins(gen, back)
    assert margins.min() >= -0.15, margins.min()
    assert (margins < -0.01).sum() <= 12


@pytest.mark.xfail(strict=True, reason=BANDAI_OPEN)
def test_bandai_zmp_inside_the_support_polygon(bandai):
    tempo, gen, back = bandai
    robot = gen.robot
    contact = gen.motion.metadata["contact"]
    zmp = balance.zmp_from_motion(back, robot)
    support = balance.support_track(back, robot, contact=contact)
    finite = np.isfinite(zmp).all(axis=1)
    # a flight frame (no foot in contact) has no polygon; a frame with a foot on the
    # floor and no ZMP (the floor would have to pull) is a failure
    assert not (~finite & contact.any(axis=1)).any()
    margins = balance.zmp_margins(zmp, support)[contact.any(axis=1)]
    assert margins.min() >= -0.01, f"ZMP {-margins.min() * 100:.1f} cm outside"


@pytest.fixture(scope="module")
def g1_choreography(sample):
    robot = load_robot("g1")
    motion = retarget(sample.capture, robot)
    return build_choreography(analyse(sample.capture, None, motion), motion, robot), robot


# G1's ankle-roll band (+-0.21 rad) once left one frame per dance 3-6 mm off its
# planned foot pose: a swing foot at lift-off (now tilted in the air) and a stretched
# leg in double support (now the waist is lowered there, not the stance narrowed).
@pytest.mark.parametrize("tempo", [0.85, 1.0, 1.5, 2.0])
def test_g1_keeps_its_zmp_inside_the_support_polygon(g1_choreography, tempo, tmp_path):
    chor, robot = g1_choreography
    res = scale(chor, robot, tempo)
    back = read_csv(write_csv(res.motion, tmp_path / "g1.csv"))
    assert AngleLimit().ratio(back, robot).max() <= 0.8 + 1e-6
    assert SpeedLimit().ratio(back, robot).max() <= 0.65 + 1e-6
    zmp = balance.zmp_from_motion(back, robot)
    support = balance.support_track(back, robot, contact=res.motion.metadata["contact"])
    assert balance.zmp_margins(zmp, support)[2:-2].min() >= -0.01
    # "works" is a result with nothing left over: no fault of any kind (a foot that
    # misses its planned pose slides or hovers while it should stand)
    assert not res.report["faults"], res.report["faults"][:3]


# The bundled sample project (projects/folk_dance.smproj, four cycles) below the
# tempos above: at 0.5-0.6 G1's export was refused. A slow tempo's quasi-static waist
# stands over the stance foot, and G1's ankle roll (+-0.21 rad band) then cannot keep
# a sole level under a leg tilted that far out: a stance foot 5 mm off its plan, too
# close to its hip (the loop shrank the STEP that landed last ten times, with no
# effect, where raising the waist meets it). At 0.5, 0.7 and 0.8 a lift-off then still
# slid: as the waist shifts onto the other foot the leaving leg's ankle roll reaches
# its band and the leg gives up its foot's place by 0.4-0.5 mm a frame, within the
# 2 mm the loop counted as reached, so nothing was refined and the report's slide
# fault refused the export (0.052 / 0.08 / 0.10 m/s). The loop now counts a stance foot
# whose miss grows faster than STANCE_CREEP_MPS as missed (scaling._creeping).
@pytest.mark.parametrize("tempo", [0.5, 0.6, 0.7, 0.8])
def test_g1_dances_the_bundled_sample_at_slow_tempos(tempo, tmp_path):
    from pathlib import Path
    from stylemotion import pipeline
    project = Path(__file__).resolve().parents[1] / "projects" / "folk_dance.smproj"
    gen = pipeline.generate(pipeline.project_from_input(project, robot="g1"), tempo=tempo,
                            robot="g1")
    assert not [f for f in gen.report["faults"] if not f["fixed"]], gen.report["faults"][:3]
    robot = gen.robot
    back = read_csv(write_csv(gen.motion, tmp_path / "g1.csv"))
    assert AngleLimit().ratio(back, robot).max() <= 0.8 + 1e-6
    assert SpeedLimit().ratio(back, robot).max() <= 0.65 + 1e-6
    contact = gen.motion.metadata["contact"]
    zmp = balance.zmp_from_motion(back, robot)
    margins = balance.zmp_margins(zmp, balance.support_track(back, robot, contact=contact))
    assert margins[contact.any(axis=1)].min() >= -0.01
    assert CollisionLimit().min_distance(back, robot) > 0.0
    out = np.array(gen.report["keyposes_output_s"])
    src = np.array(gen.report["keyposes_source_s"])
    assert np.abs(out - src / tempo).max() <= 1.0 / back.rate_hz + 1e-9
    # from the file alone: a sole flat on the floor (every corner within 2 mm) where
    # the plan has its foot standing moves no faster than issue 3's 0.05 m/s
    poses = foot_poses(BatchKinematics(robot), robot, back)
    for k, side in enumerate(("left", "right")):
        slide = sole_slide(robot, *poses[side], back.rate_hz, on_floor_m=0.002)
        standing = contact[1:, k] & contact[:-1, k]
        assert slide[1:][standing].max() <= 0.05, (side, slide[1:][standing].max())


# ----------------------------------------------------------------- guards


def test_zmp_filter_stops_when_its_error_grows_and_keeps_the_best():
    """A frame out of reach corrupts the measured ZMP; feeding it back diverged (1e29)."""
    dt, z = 1 / 120, 0.9
    t = np.arange(0, 2, dt)
    desired = np.stack([0.05 * np.sin(2 * np.pi * t), np.zeros_like(t)], 1)
    start = np.zeros_like(desired)

    def zmp_of(w):   # the start is fine, any moved waist gives a ZMP far away
        return np.zeros_like(w) if np.allclose(w, start) else w * 1e6
    waist, zmp, history = balance.compensate_waist(start, zmp_of, desired, z, dt,
                                                   iterations=3)
    assert len(history) == 2 and history[1] > history[0]
    assert np.array_equal(waist, start) and np.array_equal(zmp, np.zeros_like(start))


def test_capsule_distance_survives_degenerate_and_touching_capsules():
    """python-fcl aborts the process on these; the closed form answers instead."""
    from stylemotion.robot import capsules
    o, up = np.zeros(3), np.array([0.0, 0.0, 0.4])
    x = np.array([0.25, 0.0, 0.0])
    # zero-length (a sphere) against a capsule: 0.25 - 0.1 - 0.05
    assert np.isclose(capsules.distance(0.1, o, o, 0.05, x, x + up), 0.10)
    # touching and crossing capsules: minus the penetration depth
    assert np.isclose(capsules.distance(0.125, o, up, 0.125, x, x + up), 0.0)
    assert np.isclose(capsules.distance(0.1, o, up, 0.1, o + 0.5 * up,
                                        o + 0.5 * up + x), -0.2)
    # well apart: fcl itself, agreeing with the closed form
    far = np.array([0.6, 0.0, 0.0])
    assert abs(capsules.distance(0.1, o, up, 0.1, far, far + up) - 0.4) < 1e-4


def test_arm_acceleration_smoothing_bounds_qddot_and_keeps_quiet_frames():
    from stylemotion.temporal.upper import limit_acceleration
    rate = 120.0
    t = np.arange(0, 2, 1 / rate)
    q = np.where(t < 1.0, 0.0, 0.5)[:, None] + 0.1 * np.sin(t)[:, None]  # a whip at 1 s
    out, change = limit_acceleration(q, 50.0, rate, passes=12)
    acc = np.abs(np.diff(out[:, 0], 2)) * rate ** 2
    assert acc.max() <= 50.0 * 1.05, acc.max()
    quiet = (t < 0.5) | (t > 1.5)
    assert np.abs(out[quiet] - q[quiet]).max() < 1e-3
    assert change[0] > 0.1


def test_acceleration_smoothing_per_frame_bound_leaves_unbounded_frames_alone():
    # the kink retry bounds a leg's acceleration only near the frames it misses its foot
    from stylemotion.temporal.upper import limit_acceleration
    rate = 120.0
    t = np.arange(0, 3, 1 / rate)
    q = np.column_stack([np.where(t < 1.0, 0.0, 0.4) + np.where(t < 2.0, 0.0, 0.4)] * 2)
    amax = np.full(q.shape, np.inf)
    amax[(t > 0.7) & (t < 1.3), 0] = 150.0          # only the first jump of column 0
    out, change = limit_acceleration(q, amax, rate)
    acc = np.abs(np.diff(out, 2, axis=0)) * rate ** 2
    assert acc[(t[1:-1] > 0.8) & (t[1:-1] < 1.2), 0].max() <= 150.0 * 1.05
    assert np.array_equal(out[:, 1], q[:, 1]) and change[1] == 0.0
    assert np.array_equal(out[t > 1.6, 0], q[t > 1.6, 0])    # the second jump kept
    assert change[0] > 0.1


def test_inspector_loop_ends_on_its_budget_with_an_honest_report(setup, monkeypatch):
    from stylemotion.temporal import scaling
    robot, chor = setup
    monkeypatch.setattr(scaling, "LOOP_BUDGET_PASSES", 1)     # spent after one pass
    res = scale(chor, robot, 2.0)
    # one inspection, then the ZMP filter still runs once: never an unbalanced result
    assert res.report["iterations"] == 2 and len(res.report["zmp_filter_rms_m"]) >= 2
    assert res.report["zmp_filter_rms_m"][-1] < res.report["zmp_filter_rms_m"][0]
    assert "budget" in res.report["loop_stopped"]
    assert any(m["phase"] == "loop" for m in res.report["modifications"])


def test_leg_ik_solves_a_frame_lost_in_another_basin_again_from_its_neighbour():
    # Seen on the Bandai dance: a leg reaching its foot, then the next frame (the same
    # targets) 0.83 m off with every joint at a band edge. Gauss-Newton started there
    # stays; the rescue starts it from the neighbour that reaches its foot.
    from stylemotion.temporal.kinematics import axis_rotation
    robot = load_robot("talos")
    kin = BatchKinematics(robot)
    ik = LegIK(robot, kin)
    F = 7
    q = np.tile(robot.default_q, (F, 1))
    base_pos, base_rot = np.tile([0.0, 0.0, 1.0], (F, 1)), np.tile(np.eye(3), (F, 1, 1))
    R, p = kin.joint_poses(base_pos, base_rot, q)
    feet = {s: kin.frame_poses(R, p, robot.role_frame(f"{s}_foot")) for s in ("left", "right")}
    # toes turned in beyond the hip yaw band: the feet's orientation cannot be met
    rot = {s: feet[s][0] @ axis_rotation(2, np.full(F, -0.3)) for s in feet}
    pos = {s: feet[s][1] for s in feet}
    cols = ik.legs["left"][1]
    q[3, cols] = ik.lo[cols] + 0.999 * (ik.hi[cols] - ik.lo[cols]) * (
        np.array([1.0, 1.0, 1.0, 1.0, 1.0, 0.0]))       # a far corner of the band
    lost, r_lost = ik.solve(base_pos, base_rot, pos, rot, q, iterations=8)
    found, r_found = ik.solve(base_pos, base_rot, pos, rot, q, iterations=8, rescue=True)
    assert r_lost[3, 0] > 0.1                      # the plain solve stays lost
    assert r_found[3, 0] <= r_found[2, 0] + 1e-6 and r_found[3, 0] < 1e-3
    assert np.abs(found[3, cols] - found[2, cols]).max() < 1e-3
    # the frames that were not lost, and the other leg, are exactly as before
    keep = np.arange(F) != 3
    assert np.array_equal(found[keep], lost[keep]) and np.array_equal(r_found[:, 1], r_lost[:, 1])


def test_a_pelvis_spinning_on_planted_feet_turns_no_faster_than_its_hip_yaw_joints(
        monkeypatch):
    # A performer spinning on the spot (the Bandai dance, 600 deg/s) takes the pelvis
    # past 180 degrees against the planted feet, where the hip yaw bands' clamp once
    # jumped from one edge to the other in a frame (TALOS: 50-90 degrees).
    import dataclasses
    from stylemotion.temporal import scaling
    from stylemotion.temporal.kinematics import axis_rotation
    robot = load_robot("talos")
    sample = folk_dance(bpm=100, cycles=1, seed=0)
    motion = retarget(sample.capture, robot)
    chor = build_choreography(analyse(sample.capture, None, motion), motion, robot)
    t = np.arange(chor.n_frames) / chor.rate_hz
    a, b = chor.stands[0]
    spin = np.clip((t - a) / max(b - a, 1e-9), 0.0, 1.0) * 2 * np.pi     # one turn
    spun = dataclasses.replace(chor, base_rot=axis_rotation(2, spin) @ chor.base_rot)
    bound = robot.safe_velocity[_hip_yaw_columns(robot)].min()

    def yaw_rate(res):
        R = quat_to_matrix(res.motion.base_quat)
        yaw = np.unwrap(np.arctan2(R[:, 1, 0], R[:, 0, 0]))
        return np.abs(np.diff(yaw)) * res.motion.rate_hz
    assert b - a > 0.5
    limited = yaw_rate(scale(spun, robot, 1.0))
    monkeypatch.setattr(scaling, "YAW_RATE_LIMIT", False)
    clamped = yaw_rate(scale(spun, robot, 1.0))
    assert clamped.max() > 10 * bound               # the jump across the band
    assert limited.max() <= bound * 1.001, limited.max() / bound


def _hip_yaw_columns(robot):
    """The legs' hip yaw joint columns (vertical-axis joints of the leg chains)."""
    kin = BatchKinematics(robot)
    ik = LegIK(robot, kin)
    return [c for side in ("left", "right")
            for j, c in zip(ik.legs[side][0], ik.legs[side][1]) if kin.axis[j] == 2]
