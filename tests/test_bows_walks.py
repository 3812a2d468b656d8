"""Captures beyond the dances: the Bandai bows (feet together) and walks (long strides,
double support that reads as both feet up). Real captures; skipped without them."""
from __future__ import annotations

import numpy as np
import pytest

from conftest import BANDAI, need_shared
from stylemotion import balance, defaults, pipeline
from stylemotion.capture import load
from stylemotion.easing import minimum_jerk
from stylemotion.export import read_csv, write_csv
from stylemotion.faults import CollisionLimit
from stylemotion.retarget import retarget_with_details
from stylemotion.retarget.targets import min_stance_width
from stylemotion.robot import load_robot
from stylemotion.robot.limits import AngleLimit, SpeedLimit
from stylemotion.tasks import detect_steps
from stylemotion.temporal import lower
from stylemotion.temporal.kinematics import quat_to_matrix

WALKS = ("normal", "old", "tired")
BOWS = ("happy", "proud")   # before the stance width both robots' feet collided


def _capture(kind, style):
    return load(need_shared(BANDAI / f"dataset-1_{kind}_{style}_001.bvh"))


@pytest.mark.parametrize("style", WALKS)
def test_a_walks_double_support_is_not_a_flight(style):
    cap = _capture("walk", style)
    lower_body = detect_steps(cap)
    steps = lower_body.steps
    assert len(steps) >= 8
    # a walk alternates its feet, with both down between two steps
    assert all(a.foot != b.foot for a, b in zip(steps, steps[1:]))
    assert len(lower_body.stands) >= len(steps) - 1
    # only the capture's first and last frames (a foot in the air) are left out
    interior = [u for u in lower_body.unsupported
                if u.start_s > 0.05 and u.end_s < cap.duration_s - 0.05]
    assert not interior, [(u.start_s, u.end_s, u.reason) for u in interior]


@pytest.mark.parametrize("style", ("active", "happy", "normal", "old", "proud", "sad",
                                   "tired"))
def test_a_walks_steps_do_not_cross_into_a_flight_the_performer_never_made(style):
    # Each STEP's fitted edges reached up to 0.15 s into the foot's own contact, across
    # the other foot's landing: every walk's plan had flights (1.1-2.8 s a walk) where
    # the performer had a foot down, walk_happy's twice across a two-frame gap of
    # contact-edge noise (tasks.steps._keep_support)
    steps = sorted(detect_steps(_capture("walk", style)).steps, key=lambda s: s.start_s)
    assert len(steps) >= 8
    crossed = [(a.end_s, b.start_s) for a, b in zip(steps, steps[1:])
               if a.end_s > b.start_s + 1e-9]
    assert not crossed


def test_the_dances_hops_stay_flights():
    cap = load(need_shared(BANDAI / "dataset-1_dance-short_normal_001.bvh"))
    flights = [u for u in detect_steps(cap).unsupported if "no foot" in u.reason]
    # the floor routine's hops fall at -5..-14 m/s^2: they are not double supports
    assert len(flights) >= 10


@pytest.fixture(scope="module")
def robots():
    return {name: load_robot(name) for name in ("talos", "g1")}


@pytest.mark.parametrize("name", ["talos", "g1"])
@pytest.mark.parametrize("style", BOWS)
def test_feet_together_are_retargeted_apart(name, style, robots):
    robot = robots[name]
    motion, details = retarget_with_details(_capture("bow", style), robot)
    width = min_stance_width(robot)
    assert 0.05 < width < 0.25
    feet = [t for t in details.targets.tasks if t.kind == "foot"]
    both = feet[0].contact & feet[1].contact
    assert both.mean() > 0.8
    # sideways in the feet's mean heading
    yaw = 0.5 * np.unwrap(np.arctan2(feet[0].rot[:, 1, 0], feet[0].rot[:, 0, 0])) \
        + 0.5 * np.unwrap(np.arctan2(feet[1].rot[:, 1, 0], feet[1].rot[:, 0, 0]))
    axis = np.column_stack([-np.sin(yaw), np.cos(yaw)])
    left = 0 if feet[0].name.startswith("left") else 1
    sep = np.einsum("fi,fi->f", feet[left].pos[:, :2] - feet[1 - left].pos[:, :2], axis)
    assert sep[both].min() >= width - 0.01, (sep[both].min(), width)
    assert AngleLimit().ratio(motion, robot).max() <= 0.8 + 1e-6
    assert SpeedLimit().ratio(motion, robot).max() <= 0.65 + 1e-6


def test_heels_together_toes_out_keep_the_foot_capsules_apart():
    # Feet at the robot's stance width but turned out 20 degrees each, heels nearly
    # together: parallel legs would clear at this width, the foot capsules do not.
    from stylemotion.retarget import targets as T
    robot = load_robot("talos")
    capsules = T.foot_capsules_in_sole(robot)
    width = T.min_stance_width(robot)
    n = 50
    yaw = np.radians(20.0)
    values = {"left": np.tile([0.0, 0.5 * width, 0.0, yaw], (n, 1)),
              "right": np.tile([0.0, -0.5 * width, 0.0, -yaw], (n, 1))}
    contacts = {s: np.ones(n, bool) for s in ("left", "right")}
    pin_at = {s: {0: 0} for s in ("left", "right")}

    def gap(offsets):
        pos = {s: values[s][0, :2] + offsets[s][0] for s in values}
        return T._feet_gap(capsules, pos, {"left": yaw, "right": -yaw})

    without = T._stance_width_offsets(values, contacts, width, 120.0, pin_at)
    assert gap(without) < 0.0           # the sideways width alone leaves them touching
    moved = T._stance_width_offsets(values, contacts, width, 120.0, pin_at, capsules)
    assert gap(moved) == pytest.approx(T.STANCE_WIDTH_CLEARANCE_M, abs=1e-4)
    # both start together: each foot moves half, sideways, for the whole contact
    np.testing.assert_allclose(moved["left"], -moved["right"], atol=1e-12)
    assert np.all(moved["left"][:, 1] > 0) and np.ptp(moved["left"], axis=0).max() == 0


def test_a_bow_with_heels_together_keeps_its_feet_apart():
    # bow_normal: heels together, toes 38 degrees apart; the feet's capsules touched
    # (-0.04 mm after temporal scaling) at the stance width that keeps parallel legs apart
    robot = load_robot("talos")
    motion, details = retarget_with_details(_capture("bow", "normal"), robot)
    d, pairs = CollisionLimit().distances(motion, robot)
    feet = d[:, pairs.index(("right_foot", "left_foot"))]
    assert feet.min() >= 0.02 - 1e-3, feet.min()


@pytest.mark.parametrize("style", ["active", "happy"])
def test_a_brisk_walk_is_retargeted_walking_on_g1(style, robots):
    # G1's fast legs, turning the base through its root leg with no bound on the base,
    # turned it 5 degrees in one step, jammed the swing leg at its bands and left the
    # robot standing on one foot for the rest of the walk while the performer walked on
    # (walk_active: 202 frames of "jump given up", pelvis 3.9 m and a foot 3.0 m off its
    # target; walk_happy: 204 such frames, feet 1.9 / 2.7 m off). Now the base's speed
    # bound holds in single support too.
    from stylemotion.retarget.ik import SolverSettings
    robot = robots["g1"]
    motion, details = retarget_with_details(_capture("walk", style), robot)
    pelvis = next(t for t in details.targets.tasks if t.kind == "pelvis")
    assert details.errors[pelvis.name]["position"].max() < 0.4     # 0.31 m, walk_happy
    for foot in ("left_ankle", "right_ankle"):
        assert details.errors[foot]["position"].max() < 0.45, foot
    assert details.result.held_flight.sum() <= 10
    # the bound itself, in single support, frame to frame (the local-frame bound per
    # axis, so the norm up to sqrt(3) times it)
    s = SolverSettings()
    R = quat_to_matrix(motion.base_quat)
    turn = np.linalg.norm(_log3_batch(np.einsum("fji,fjk->fik", R[:-1], R[1:])), axis=1)
    feet = [t for t in details.targets.tasks if t.kind == "foot"]
    single = (feet[0].contact ^ feet[1].contact)[1:] & (feet[0].contact ^ feet[1].contact)[:-1]
    assert (turn[single] * motion.rate_hz).max() <= np.sqrt(3) * s.base_turn_rate * 1.01
    assert AngleLimit().ratio(motion, robot).max() <= 0.8 + 1e-6
    assert SpeedLimit().ratio(motion, robot).max() <= 0.65 + 1e-6


def _log3_batch(R):
    import pinocchio as pin
    return np.array([pin.log3(r) for r in R])


@pytest.mark.parametrize("name", ["talos", "g1"])
def test_a_catwalks_crossed_feet_are_uncrossed(name, robots):
    # walk_proud crosses the feet (one placed in front of the other, past it sideways):
    # a robot's legs cannot cross, so wherever both feet stand pointing the same way
    # the left one is at least the stance width to the left of the right one (crossed,
    # TALOS's shins went 13 cm into each other)
    from stylemotion.retarget import contacts
    from stylemotion.retarget.targets import UNCROSS_MAX_TURN_RAD
    robot = robots[name]
    _, details = retarget_with_details(load(need_shared(BANDAI / "dataset-1_walk_proud_001.bvh")),
                                       robot)
    feet = {t.name.split("_")[0]: t for t in details.targets.tasks if t.kind == "foot"}
    yaw = {s: np.arctan2(f.rot[:, 1, 0], f.rot[:, 0, 0]) for s, f in feet.items()}
    turn = np.abs(np.angle(np.exp(1j * (yaw["left"] - yaw["right"]))))
    both = feet["left"].contact & feet["right"].contact & (turn < UNCROSS_MAX_TURN_RAD)
    assert both.sum() > 100          # double supports (a walk: ~14 % of its frames)
    # sideways in the frame of the foot that was standing when the other landed
    since = {}
    for side, f in feet.items():
        start = np.zeros(len(f.contact), int)
        for a, b in contacts.runs(f.contact):
            start[a:b + 1] = a
        since[side] = start
    standing = np.where(since["left"] <= since["right"], yaw["left"], yaw["right"])
    axis = np.column_stack([-np.sin(standing), np.cos(standing)])
    sep = np.einsum("fi,fi->f", feet["left"].pos[:, :2] - feet["right"].pos[:, :2], axis)
    # (uncrossed: measured 0.112 / 0.129 m on TALOS / G1, whose widths are 0.130 / 0.144;
    # crossed it was -0.11 m; the rule works on the pins' yaws at each landing)
    assert sep[both].min() >= 0.75 * min_stance_width(robot), sep[both].min()


@pytest.mark.parametrize("name", ["talos", "g1"])
@pytest.mark.parametrize("style", BOWS)
def test_bows_generate_without_leg_collisions_or_faults(name, style, tmp_path):
    path = need_shared(BANDAI / f"dataset-1_bow_{style}_001.bvh")
    gen = pipeline.generate(pipeline.project_from_input(path, robot=name), tempo=1.0,
                            robot=name)
    back = read_csv(write_csv(gen.motion, tmp_path / "bow.csv"))
    assert CollisionLimit().min_distance(back, gen.robot) > 0.0
    assert AngleLimit().ratio(back, gen.robot).max() <= 0.8 + 1e-6
    assert SpeedLimit().ratio(back, gen.robot).max() <= 0.65 + 1e-6
    contact = gen.motion.metadata["contact"]
    zmp = balance.zmp_from_motion(back, gen.robot)
    margins = balance.zmp_margins(zmp, balance.support_track(back, gen.robot, contact=contact))
    assert margins[contact.any(axis=1)].min() >= -0.01
    assert not [f for f in gen.report["faults"] if not f["fixed"]]


_WALKS = {}


def _walk_normal(name, style="normal"):
    if (style, name) not in _WALKS:
        path = need_shared(BANDAI / f"dataset-1_walk_{style}_001.bvh")
        _WALKS[style, name] = pipeline.generate(
            pipeline.project_from_input(path, robot=name), tempo=1.0, robot=name)
    return _WALKS[style, name]


@pytest.fixture(scope="module", params=["talos", "g1"])
def walk(request):
    return _walk_normal(request.param)


@pytest.mark.parametrize("name", ["talos", "g1"])
def test_a_walks_reach_faults_say_which_foot_and_where(name):
    # each run of frames where a foot misses its planned pose is its own fault, per
    # foot, with its worst miss (the report used to give only the worst frame of all);
    # walk_old: TALOS's walk_normal has none left since the swing floor
    from stylemotion.temporal.scaling import REACH_TOL_M
    walk = _walk_normal(name, "old")
    reach = [f for f in walk.report["faults"] if f["kind"] == "reach"]
    assert reach
    for side in ("left", "right"):
        runs = sorted((f["start_frame"], f["end_frame"]) for f in reach
                      if f["subject"] == f"{side} foot")
        assert all(a <= b for a, b in runs)
        assert all(b0 + 1 < a1 for (_, b0), (a1, _) in zip(runs, runs[1:]))   # apart
    assert {f["subject"] for f in reach} <= {"left foot", "right foot"}
    for f in reach:
        assert f["value"] > REACH_TOL_M and f"{100 * f['value']:.1f} cm" in f["note"]


def test_a_walk_keeps_its_legs_apart_inside_the_bounds(walk, tmp_path):
    back = read_csv(write_csv(walk.motion, tmp_path / "walk.csv"))
    assert CollisionLimit().min_distance(back, walk.robot) > 0.0
    assert AngleLimit().ratio(back, walk.robot).max() <= 0.8 + 1e-6
    assert SpeedLimit().ratio(back, walk.robot).max() <= 0.65 + 1e-6
    shrunk = [m for m in walk.report["modifications"] if m.get("phase") == "3b"]
    assert shrunk, "the walk is too fast for the robot: its strides shrink"


# Since each STEP keeps the performer's own swing where a fit would cross the other
# foot's landing (tasks.steps._keep_support), walk_normal's swings are 0.35-0.48 s for
# 1.0-1.2 m strides (0.65-0.76 s before, each edge 0.15 s into a flight the performer
# never made): at 1.0 their velocity excess reaches E = 10, past what Phase 3b's
# shrinking keeps.
def _too_fast(name, figures):
    """walk_normal at 1.0 on one robot, a strict xfail with its figures."""
    return pytest.param(name, marks=pytest.mark.xfail(strict=True, reason=(
        "issue 5: at the performer's pace (tempo 1.0) walk_normal's own swings (0.35-0.48 s "
        "for 1.0-1.2 m strides) are past the legs' speed bound: " + figures
        + "; strict, so it is promoted when it passes")))


@pytest.mark.parametrize("name", [
    _too_fast("talos", "Phase 3b removes 4 of TALOS's 11 steps (E 2.4-10.2) and it travels "
              "0.63 m (0 removed and 1.17 m while the plans had flights); at 0.8 it keeps "
              "them (test_talos_walks_the_normal_walk_at_0_8_on_every_step)"),
    _too_fast("g1", "Phase 3b removes 3 of G1's 11 steps and it travels 0.79 m")])
def test_a_walk_keeps_its_steps(name):
    # At the performer's pace the strides shrink (Phase 3b) but the steps stay: 9 of 11
    # were removed while the waist copied the retargeting's flung pelvis and a swinging
    # foot's wobble (see test_the_waist_turns_as_the_performer_did below); G1 travelled
    # only 0.80 m while shrunk landings could come nearer the standing foot than its
    # stance width.
    walk = _walk_normal(name)
    removed = [m for m in walk.report["modifications"] if "step removed" in str(m.get("what"))]
    assert len(removed) <= 2, [m["task"] for m in removed]
    travel = np.linalg.norm(walk.motion.base_pos[-1, :2] - walk.motion.base_pos[0, :2])
    assert travel > 1.0


def test_talos_walks_the_normal_walk_at_0_8_on_every_step():
    # A choreographer slows a walk the robot cannot take at the performer's pace: at
    # 0.8 TALOS keeps every step of walk_normal, a foot planned down at every frame,
    # the ZMP inside the soles where the motion puts them, no fault left
    # (measured: 1.86 m travelled, ZMP 6.2 cm inside)
    path = need_shared(BANDAI / "dataset-1_walk_normal_001.bvh")
    walk = pipeline.Pipeline().generate(pipeline.project_from_input(path, robot="talos"),
                                        tempo=0.8, robot="talos")
    assert not [m for m in walk.report["modifications"] if "step removed" in str(m["what"])]
    travel = np.linalg.norm(walk.motion.base_pos[-1, :2] - walk.motion.base_pos[0, :2])
    assert travel > 1.5
    contact = np.asarray(walk.motion.metadata["contact"], bool)
    assert contact.any(axis=1).all()
    zmp = balance.zmp_from_motion(walk.motion, walk.robot)
    margins = balance.zmp_margins(zmp, balance.support_track(walk.motion, walk.robot,
                                                             contact=contact))
    assert margins.min() >= -0.01
    assert not [f for f in walk.report["faults"] if not f["fixed"]]
    assert AngleLimit().ratio(walk.motion, walk.robot).max() <= 0.8 + 1e-6
    assert SpeedLimit().ratio(walk.motion, walk.robot).max() <= 0.65 + 1e-6


def test_a_walks_plan_keeps_a_foot_down_where_the_performer_did(walk):
    # every frame of walk_normal has a foot planned down (its ends are held STANDs): the
    # plans had 1.1-2.8 s a walk with none (tasks.steps._keep_support)
    contact = np.asarray(walk.motion.metadata["contact"], bool)
    assert contact.any(axis=1).all(), int((~contact.any(axis=1)).sum())


def _swings_as_built(monkeypatch):
    """Swings as eq. 3.11 has them, as the retry tests were built on them: the travel
    over the whole swing (lower.TOUCHDOWN_CLEARANCE_M) and the height shrunk with the
    stride however low (lower.MIN_SWING_HEIGHT_M), and the retargeted swings at the
    performer's timing (retarget.targets.SWING_CLEARANCE_M), and each STEP's edges as
    their minimum-jerk fits put them, a lift-off free to cross the other foot's landing
    (tasks.steps.KEEP_SUPPORT). Each changes the walks
    chaotically (G1's walk_old 1.2 cm -> 11 m out, walk_sad 0.7 -> 35 cm, refused
    before and after), so the mechanisms these tests check are checked on the motion
    they fixed (with a pipeline of their own: the retargeting is cached)."""
    from stylemotion.retarget import targets
    from stylemotion.tasks import steps
    from stylemotion.temporal import lower
    monkeypatch.setattr(steps, "KEEP_SUPPORT", False)
    monkeypatch.setattr(lower, "TOUCHDOWN_CLEARANCE_M", 0.0)
    monkeypatch.setattr(lower, "MIN_SWING_HEIGHT_M", 0.0)
    monkeypatch.setattr(targets, "SWING_CLEARANCE_M", 0.0)


def _as_the_retries_were_built(monkeypatch):
    """The walks' motion as the retry tests were built on it: each of these leaves
    walk_normal no ZMP fault to retry and walk_proud no stance foot pushed under the
    floor. STEPs that overlap one that keeps its timing re-timed in the group before
    (timeline.OVERLAPS_KEEP_TIMING), TALOS's arms not smoothed (robot.toml [temporal]
    upper_accel_limit) and a swing foot's tilt switched on at a miss, not eased in
    (scaling.SWING_TILT_EASE_S), a stance foot whose miss creeps under 2 mm not
    counted as missed (scaling.STANCE_CREEP_MPS); and the swings as they were built
    then (_swings_as_built)."""
    from stylemotion.robot import model as robot_model
    from stylemotion.temporal import scaling, timeline
    _swings_as_built(monkeypatch)
    monkeypatch.setattr(timeline, "OVERLAPS_KEEP_TIMING", False)
    monkeypatch.setattr(scaling, "SWING_TILT_EASE_S", 0.0)
    monkeypatch.setattr(scaling, "STANCE_CREEP_MPS", 0.0)
    load_config = robot_model.load_config

    def arms_not_smoothed(*args, **kwargs):
        config, path = load_config(*args, **kwargs)
        config.get("temporal", {}).pop("upper_accel_limit", None)
        return config, path
    monkeypatch.setattr(robot_model, "load_config", arms_not_smoothed)


@pytest.mark.parametrize("name", ["talos", "g1"])
def test_zmp_faults_the_filter_left_are_retried_and_only_a_better_result_kept(name, monkeypatch):
    # Algorithm 3.1's waist at a walk's pace asks for 30 m/s^2 (TALOS walk_normal: the
    # ZMP 0.98 m out); retries with the waist made cart-table feasible around the
    # faults are kept only when the exported motion is better and no worse elsewhere.
    # Measured as the motion was when the retries were built: Phase 3a's donor STEPs
    # free to shrink to their speed bound (violent swings) and the feet's heading
    # following the last lifted foot to the end (a pelvis spin); since the swing floor
    # and the held heading TALOS's walk_normal has no ZMP fault left to retry
    # (the pelvis-roll and floor retries are off in both runs: with them the two runs'
    # bests can be different kinds of retry, each better than the loop's result and
    # neither better than the other in every figure); and the pelvis
    # yaw free to turn faster than the hip yaws (since it may not, that spin leaves no
    # ZMP fault either); and as the retries were built (_as_the_retries_were_built)
    from stylemotion.defaults import FLOOR_TOLERANCE_M, LEG_CLEARANCE_M
    from stylemotion.temporal import scaling
    from stylemotion.temporal import choreography
    monkeypatch.setattr(scaling, "SWING_ACCEL_MAX", np.inf)
    monkeypatch.setattr(choreography, "_held_yaw", lambda yaw, *_: yaw)
    monkeypatch.setattr(scaling, "ROLL_RETRIES", 0)
    monkeypatch.setattr(scaling, "FLOOR_RETRIES", 0)    # the ZMP retries on their own
    monkeypatch.setattr(scaling, "YAW_RATE_LIMIT", False)
    _as_the_retries_were_built(monkeypatch)
    path = need_shared(BANDAI / "dataset-1_walk_normal_001.bvh")

    fresh = pipeline.Pipeline()     # the choreography built under the patch, not cached

    def run():
        return fresh.generate(pipeline.project_from_input(path, robot=name), tempo=1.0,
                              robot=name)
    walk = run()
    monkeypatch.setattr(scaling, "ZMP_RETRIES", 0)
    plain = run()
    before, after = scaling._fault_figures(plain.report), scaling._fault_figures(walk.report)
    slack = scaling.RETRY_SLACK_M      # a millimetre, never into a collision
    assert all(a <= b for a, b in zip(after["zmp"], before["zmp"]))
    assert after["legs"] >= min(before["legs"], LEG_CLEARANCE_M) - slack
    assert after["legs"] >= min(before["legs"], 0.0)
    assert after["reach"] <= max(before["reach"], scaling.ZMP_RETRY_REACH_M) + slack
    assert after["floor"] >= min(before["floor"], -FLOOR_TOLERANCE_M) - slack
    assert after["bounds"] <= before["bounds"]
    retried = [m for m in walk.report["modifications"] if "cart-table feasible" in m["what"]]
    assert bool(retried) == (after != before)
    if name == "talos":
        assert retried and before["zmp"][1] > 0.9 and after["zmp"][1] < 0.08   # 0.98 -> 0.05 m



def test_a_walks_pelvis_spin_turns_no_faster_than_the_hips_and_keeps_the_zmp(monkeypatch):
    # The walk of the retry test above, with the feet's heading following the last
    # lifted foot to the end (a pelvis spin on planted feet) and no retry: the pelvis
    # turned at the performer's speed put TALOS's ZMP 0.98 m out in 9 frames; turned
    # no faster than its hip yaw joints may turn, the ZMP stays inside
    from stylemotion.temporal import choreography, scaling
    monkeypatch.setattr(scaling, "SWING_ACCEL_MAX", np.inf)
    monkeypatch.setattr(choreography, "_held_yaw", lambda yaw, *_: yaw)
    monkeypatch.setattr(scaling, "ROLL_RETRIES", 0)
    monkeypatch.setattr(scaling, "ZMP_RETRIES", 0)
    _swings_as_built(monkeypatch)
    path = need_shared(BANDAI / "dataset-1_walk_normal_001.bvh")
    walk = pipeline.Pipeline().generate(pipeline.project_from_input(path, robot="talos"),
                                        tempo=1.0, robot="talos")
    figures = scaling._fault_figures(walk.report)
    assert figures["zmp"] == (0, 0.0, 0), figures
    assert figures["legs"] > 0.0 and figures["bounds"] == 0
    assert any("hip yaw joints' speed bound" in m["what"]
               for m in walk.report["modifications"])

def _roll(base_quat):
    R = quat_to_matrix(base_quat)
    return np.arctan2(R[:, 2, 1], R[:, 2, 2])     # about the pelvis' forward axis (ZYX)


@pytest.mark.parametrize("style", ["old", "sad"])
def test_g1_levels_its_pelvis_where_a_hip_roll_band_holds_a_foot(style, monkeypatch):
    # G1's hip roll may adduct 10 degrees inside its band; the performer's pelvis drops
    # on the swing side, so the stance hip sits at its band and the foot is missed
    # (walk_old: ZMP 11.9 cm out, walk_sad 25.4 cm): a retry levels the pelvis there
    # (walk_old 5.0 cm over 2 frames, walk_sad inside the bound)
    # (on the swings as the retry was built: _swings_as_built, and the feet near the
    # floor whose miss creeps not counted as missed, scaling.STANCE_CREEP_MPS)
    from stylemotion.temporal import scaling
    _swings_as_built(monkeypatch)
    monkeypatch.setattr(scaling, "STANCE_CREEP_MPS", 0.0)
    path = need_shared(BANDAI / f"dataset-1_walk_{style}_001.bvh")
    fresh = pipeline.Pipeline()
    gen = fresh.generate(pipeline.project_from_input(path, robot="g1"), tempo=1.0,
                         robot="g1")
    monkeypatch.setattr(scaling, "ROLL_RETRIES", 0)
    plain = fresh.generate(pipeline.project_from_input(path, robot="g1"), tempo=1.0,
                           robot="g1")
    before, after = scaling._fault_figures(plain.report), scaling._fault_figures(gen.report)
    assert before["zmp"][1] > 0.1
    assert all(a <= b for a, b in zip(after["zmp"], before["zmp"]))
    assert after["zmp"][1] <= before["zmp"][1] / 2, after
    assert after["zmp"][2] <= before["zmp"][2] / 3, after
    assert after["reach"] <= max(before["reach"], scaling.ZMP_RETRY_REACH_M)
    assert after["floor"] >= min(before["floor"], -defaults.FLOOR_TOLERANCE_M) - 1e-3
    assert after["legs"] >= min(before["legs"], 0.0) and after["bounds"] <= before["bounds"]
    levelled = [m for m in gen.report["modifications"] if "pelvis roll" in m["what"]]
    assert levelled
    roll, roll_plain = _roll(gen.motion.base_quat), _roll(plain.motion.base_quat)
    for m in levelled:
        for f in m["frames"]:
            assert abs(roll[f]) < 1e-6 < abs(roll_plain[f])


@pytest.mark.parametrize("name", [
    _too_fast("talos", "with 4 of its 11 steps removed TALOS's ZMP is 19.8 cm outside the "
              "soles in 5 frames (inside while the plans had flights the performer never "
              "made; inside at 0.8: test_talos_walks_the_normal_walk_at_0_8_on_every_step)"),
    _too_fast("g1", "its shrunk, re-timed steps still leave G1's ZMP outside the soles: "
              "1.57 m out over 51 frames and 2 frames with no ZMP (the floor would have to "
              "pull), measured against the soles where the motion puts them (1.12 m over 97 "
              "and 10 while the plans had flights, 2.04 m over 13 before feet on or near the "
              "floor whose miss creeps were refined; G1's walks change chaotically with any "
              "change of plan), a sole 2.1 cm into the floor, its feet missing their plans in "
              "16 runs")])
def test_a_walks_zmp_stays_inside_the_support_polygon(name):
    # TALOS: 0.98 m out at first, 4.9 cm with the ZMP retries, inside since Phase 3a's
    # re-timing leaves other STEPs the swing their balance can carry (_swing_floor)
    walk = _walk_normal(name)
    contact = walk.motion.metadata["contact"]
    zmp = balance.zmp_from_motion(walk.motion, walk.robot)
    margins = balance.zmp_margins(zmp, balance.support_track(walk.motion, walk.robot,
                                                             contact=contact))
    assert margins[contact.any(axis=1)].min() >= -0.01


def test_a_shrunk_step_is_not_caught_up_by_a_longer_one():
    """Three steps forward on alternating feet (the performer's strides 0.5, 1.0, 1.0 m);
    the first two shrink to half: the third lands where the performer's did relative to
    the standing foot, moved toward its original place only while its stride stays
    the performer's (1.0 m, where the original place would ask 1.25 m)."""
    class Src:
        def __init__(self, foot, r0, rf):
            self.foot, self.r0, self.rf, self.yawf = foot, np.array(r0), np.array(rf), 0.0
            self.stylistic, self.height, self.mid_u = False, 0.05, 0.5
            self.mid_offset = np.zeros(3)
    start = {"left": (np.array([0.0, 0.1, 0.0]), 0.0), "right": (np.array([0.0, -0.1, 0.0]), 0.0)}
    src = [Src("left", [0.0, 0.1, 0], [0.5, 0.1, 0]), Src("right", [0.0, -0.1, 0], [1.0, -0.1, 0]),
           Src("left", [0.5, 0.1, 0], [1.5, 0.1, 0])]
    times = np.arange(0, 4.0, 1 / 120)
    plans = [lower.StepPlan(step=s, t0=0.5 + k, tf=1.0 + k) for k, s in enumerate(src)]
    plans[0].alpha = plans[1].alpha = 0.5
    lower.feet(plans, start, times)
    strides = [float(np.linalg.norm((p.rf - p.r0)[:2])) for p in plans]
    np.testing.assert_allclose(strides, [0.25, 0.5, 1.0], atol=1e-9)
    assert plans[2].rf[0] == pytest.approx(1.25, abs=1e-9)
    # unshrunk, every step lands at its original place
    plans = [lower.StepPlan(step=s, t0=0.5 + k, tf=1.0 + k) for k, s in enumerate(src)]
    lower.feet(plans, start, times)
    assert [p.rf[0] for p in plans] == pytest.approx([0.5, 1.0, 1.5])


def test_a_shrunk_landing_keeps_the_stance_width_on_its_own_side():
    """A right step from behind the standing left foot to 0.2 m ahead of it, 0.12 m to
    its right: shrunk to half it would land 0.06 m beside it (TALOS keeps its feet
    0.13 m apart); it lands 0.13 m to the right instead, and a landing crossed over to
    the left foot's other side is uncrossed. Width 0 keeps the plain shrink."""
    class Src:
        def __init__(self, foot, r0, rf):
            self.foot, self.r0, self.rf, self.yawf = foot, np.array(r0), np.array(rf), 0.0
            self.stylistic, self.height, self.mid_u = False, 0.05, 0.5
            self.mid_offset = np.zeros(3)
    start = {"left": (np.array([0.0, 0.0, 0.0]), 0.0), "right": (np.array([-0.2, 0.0, 0.0]), 0.0)}
    times = np.arange(0, 2.0, 1 / 120)
    for landing_y, alpha in ((-0.12, 0.5), (0.05, 1.0)):
        step = Src("right", [-0.2, 0.0, 0], [0.2, landing_y, 0])
        for width, expected_y in ((0.13, -0.13), (0.0, alpha * landing_y)):
            plan = lower.StepPlan(step=step, t0=0.5, tf=1.0)
            plan.alpha = alpha
            feet = lower.feet([plan], start, times, stance_width=width)
            assert plan.rf[1] == pytest.approx(expected_y, abs=1e-9)
            assert plan.rf[0] == pytest.approx(-0.2 + alpha * 0.4, abs=1e-9)
            assert feet.pos["right"][-1, 1] == pytest.approx(expected_y, abs=1e-9)


def test_the_zmp_filter_runs_when_a_fault_is_left_that_nothing_refines():
    # bow_active on TALOS: the first pass leaves faults no refinement addresses (the
    # upper body's time-local speed attenuation); the loop used to stop there without
    # the ZMP filter, 46 cm outside the soles. Then the filter ran and one frame stayed
    # 1.1 cm out, where the pelvis tilt limit stopped the brisk bow within 30 ms; with
    # the limit eased in time the ZMP stays inside, no fault left.
    path = need_shared(BANDAI / "dataset-1_bow_active_001.bvh")
    gen = pipeline.generate(pipeline.project_from_input(path, robot="talos"), tempo=1.0,
                            robot="talos")
    assert gen.report["zmp_filter_rms_m"], "the ZMP filter did not run"
    assert gen.report["zmp_min_margin_m"] >= 0.0
    assert not [f for f in gen.report["faults"] if not f["fixed"]]


def test_the_pelvis_tilt_limit_eases_a_brisk_bow(monkeypatch):
    # A pelvis pitching smoothly (minimum jerk) to 45 degrees: limited to the band
    # without a kink. Briskly (3 rad/s at its fastest) the clip alone stops it within
    # ~30 ms; eased, the waist's angular acceleration stays near the performer's own
    # plus TILT_ACCEL. Slowly (0.3 rad/s) the tilt well below the knee stays the
    # performer's.
    from types import SimpleNamespace
    from scipy.spatial.transform import Rotation
    from stylemotion.temporal import scaling
    rate, amax, top = 120.0, scaling.MAX_TILT_RAD, np.radians(45)
    robot = load_robot("talos")

    def limited(peak_speed, ease=True):
        monkeypatch.setattr(scaling, "TILT_EASE", ease)
        duration = 1.875 * top / peak_speed
        t = np.arange(int((0.8 + duration) * rate)) / rate
        pitch = top * minimum_jerk((t - 0.2) / duration)
        plan = SimpleNamespace(robot=robot, rate=rate, mods=[],
                               base_rot_src=Rotation.from_euler("y", pitch[:, None]).as_matrix())
        scaling._Plan._limit_tilt(plan)
        assert plan.mods and plan.mods[0]["what"].startswith("pelvis tilt limited")
        return pitch, np.arccos(np.clip(plan.base_rot_src[:, 2, 2], -1, 1))

    def peak_accel(track):
        return float(np.abs(np.diff(track, 2)).max()) * rate ** 2

    pitch, clipped = limited(3.0, ease=False)
    _, eased = limited(3.0)
    assert clipped.max() <= amax + 1e-9 and eased.max() <= amax + 1e-9
    assert np.all(eased <= clipped + 1e-9)               # never beyond the clip
    assert peak_accel(clipped) > 3 * peak_accel(pitch)   # the kink the clip makes
    assert peak_accel(eased) <= peak_accel(pitch) + 1.5 * scaling.TILT_ACCEL
    # the eased cut reaches 3 sigma (0.3 s) ahead of the knee (0.75 amax): 0.09 rad at
    # 0.3 rad/s, so below 0.45 amax the tilt is untouched
    pitch, tilt = limited(0.3)
    below = pitch < 0.45 * amax
    np.testing.assert_allclose(tilt[below], pitch[below], atol=1e-3)


def test_the_waist_turns_as_the_performer_did():
    # walk_normal on TALOS: the retargeting IK flings the pelvis (up to 12.5 rad/s)
    # chasing swing feet its legs cannot follow; the choreography's waist is the
    # performer's pelvis (1.8 rad/s at most), whose yaw relative to the feet is taken
    # from swings turning as temporal scaling plans them.
    from scipy.spatial.transform import Rotation
    from stylemotion.temporal.choreography import _planned_yaw
    from stylemotion.temporal.online import choreography_of
    path = need_shared(BANDAI / "dataset-1_walk_normal_001.bvh")
    chor, _ = choreography_of(pipeline.project_from_input(path, robot="talos"), "talos")
    cap = load(path)

    def spin(rot, rate):
        r = Rotation.from_matrix(rot)
        return (r[:-1].inv() * r[1:]).magnitude() * rate
    ik = Rotation.from_quat(chor.source_motion.base_quat[:, [1, 2, 3, 0]]).as_matrix()
    assert spin(ik, chor.rate_hz).max() > 5.0          # the IK's flung pelvis
    pelvis = cap.orientations[:, cap.joint_names.index("pelvis")][:, [1, 2, 3, 0]]
    performer = spin(Rotation.from_quat(pelvis).as_matrix(), cap.rate_hz).max()
    assert spin(chor.base_rot, chor.rate_hz).max() <= 1.5 * performer
    # a swing's in-air wobble is replaced by the planned turn; stance frames are kept
    from types import SimpleNamespace
    yaw = np.zeros(120)
    yaw[40:80] = 0.3 * np.sin(np.linspace(0, 6 * np.pi, 40))
    yaw[80:] = 0.2
    step = SimpleNamespace(t0=39 / 120, tf=80 / 120, yaw0=0.0, yawf=0.2)
    planned = _planned_yaw(yaw, [step], 120.0)
    assert np.all(np.diff(planned[39:81]) >= -1e-12)   # turns one way, no wobble
    np.testing.assert_array_equal(planned[:40], yaw[:40])
    np.testing.assert_array_equal(planned[80:], yaw[80:])


def test_a_captures_last_lifted_foot_does_not_turn_the_waist():
    # walk_normal ends with a foot in the air: the robot keeps both feet down to the
    # end (a held STAND from 6.35 s), and that foot's wobble spun G1's pelvis at
    # 10 rad/s there (a 0.7 m ZMP spike)
    from stylemotion.tasks.steps import Unsupported
    from stylemotion.temporal.choreography import _held_yaw
    walk = _walk_normal("g1")
    R = quat_to_matrix(walk.motion.base_quat)
    yaw = np.unwrap(np.arctan2(R[:, 1, 0], R[:, 0, 0]))
    spin = np.abs(np.diff(yaw)) * walk.motion.rate_hz
    held = [m for m in walk.report["modifications"] if m["what"] == "held STAND"
            and "ends with a foot in the air" in m.get("note", "")]
    assert len(held) == 1
    start = float(held[0]["task"].split()[1].split("-")[0])
    assert spin[int(np.ceil(start * walk.motion.rate_hz)):].max() < 1.5   # the pelvis's own ~1
    # the rule: held from the start of an interval the capture ends in, and only there
    track = np.sin(np.arange(100) / 7.0)
    gaps = [Unsupported(0.2, 0.4, "a hop"), Unsupported(0.8, 0.99, "end")]
    out = _held_yaw(track, gaps, 100.0)
    np.testing.assert_array_equal(out[:81], track[:81])
    assert np.all(out[80:] == track[80])
    np.testing.assert_array_equal(_held_yaw(track, gaps[:1], 100.0), track)


@pytest.mark.parametrize("name", ["talos", "g1"])
def test_a_walks_report_measures_the_zmp_and_the_floor_where_the_csv_puts_the_feet(name):
    # G1's walk_normal: its left foot misses its plan by up to 8 cm, pushed into the
    # floor; the report measured the ZMP against the planned soles (1.3 cm out in one
    # frame) where a check of the exported motion finds 2.1 cm over 30 frames
    walk = _walk_normal(name)
    motion, robot, report = walk.motion, walk.robot, walk.report
    support = balance.support_track(motion, robot, contact=motion.metadata["contact"])
    zmp = balance.zmp_from_motion(motion, robot)
    down = support.contact.any(axis=1)
    outside = -balance.zmp_margins(zmp, support)
    zmp_faults = [f for f in report["faults"]
                  if f["kind"] == "zmp" and f["subject"] == "support polygon"]
    worst = max([f["value"] for f in zmp_faults], default=0.0)
    checked = outside[down & np.isfinite(outside)]
    # the report's margin is the polygon's, the convex hull of both soles in double
    # support (it took the nearer sole's edge when the ZMP was inside one)
    assert report["zmp_min_margin_m"] == pytest.approx(-checked.max(), abs=2e-3)
    if checked.max() > 0.01:
        assert worst == pytest.approx(checked.max(), abs=1e-3)
    else:
        assert not zmp_faults
    for f in np.flatnonzero(down & (outside > 0.01 + 1e-3)):
        if np.isfinite(zmp[f]).all():
            assert any(z["start_frame"] <= f <= z["end_frame"] for z in zmp_faults), f
        else:    # no ZMP with a foot down: the floor would have to pull
            assert any(z["kind"] == "zmp" and z["subject"] == "floor force"
                       and z["start_frame"] <= f <= z["end_frame"]
                       for z in report["faults"]), f
    # the floor: every frame with a sole corner more than 5 mm below z = 0 is in a fault
    lowest = support.corners[..., 2].min(axis=2)
    assert report["lowest_sole_point_m"] == pytest.approx(lowest.min(), abs=1e-6)
    floor = [f for f in report["faults"] if f["kind"] == "floor"]
    for k, side in enumerate(("left", "right")):
        for f in np.flatnonzero(lowest[:, k] < -0.005):
            assert any(z["subject"] == f"{side} foot" and z["start_frame"] <= f <= z["end_frame"]
                       for z in floor), (side, f)


def test_a_floor_retry_lifts_a_stance_foot_out_of_the_floor_and_keeps_the_zmp(monkeypatch):
    # TALOS's walk_proud: the loop's last, balanced pass pushes a stance foot 4.7 cm
    # under the floor (its ZMP 10.3 cm out); a floor retry raises the waist there and
    # shrinks the STEP under way, the balance recomputed: the sole within the floor
    # bound, no figure worse (the ZMP inside only while the plan's flights were left
    # out of the check: test_walk_proud_keeps_its_zmp_inside_after_the_floor_retry)
    from stylemotion.temporal import scaling
    _as_the_retries_were_built(monkeypatch)
    path = need_shared(BANDAI / "dataset-1_walk_proud_001.bvh")

    def run():
        return pipeline.Pipeline().generate(pipeline.project_from_input(path, robot="talos"),
                                            tempo=1.0, robot="talos")
    retried = run()
    monkeypatch.setattr(scaling, "FLOOR_RETRIES", 0)
    plain = run()
    before, after = scaling._fault_figures(plain.report), scaling._fault_figures(retried.report)
    slack = scaling.RETRY_SLACK_M
    assert before["floor"] < -0.03 and before["zmp"][1] > 0.05, before
    assert after["floor"] >= -defaults.FLOOR_TOLERANCE_M, after
    assert all(a <= b for a, b in zip(after["zmp"], before["zmp"]))
    assert after["legs"] >= min(before["legs"], defaults.LEG_CLEARANCE_M) - slack
    assert after["reach"] <= max(before["reach"], scaling.ZMP_RETRY_REACH_M) + slack
    assert after["bounds"] <= before["bounds"]
    assert any("pushed under the floor" in str(m["what"])
               for m in retried.report["modifications"])
    # the exported soles as an outside check sees them
    support = balance.support_track(retried.motion, retried.robot,
                                    contact=retried.motion.metadata["contact"])
    assert support.corners[..., 2].min() >= -defaults.FLOOR_TOLERANCE_M


@pytest.mark.xfail(strict=True, reason="issue 5: at the performer's pace "
                   "walk_proud's own swings are past TALOS's leg speed: 9 of its 13 steps "
                   "are removed and its ZMP is 58 cm outside the soles in 9 frames. "
                   "Before, its plan had flights the performer never made (2.3 s: each "
                   "swing's minimum-jerk fit put its lift-off before the other foot's "
                   "landing), checked against the soles the motion had on the floor: 38 cm "
                   "off them (26 cm before the swings lifted before they travel; 52 cm "
                   "before the kink fixes; it read inside while those frames were left "
                   "out); strict, so it is promoted when it passes")
def test_walk_proud_keeps_its_zmp_inside_after_the_floor_retry():
    from stylemotion.temporal import scaling
    path = need_shared(BANDAI / "dataset-1_walk_proud_001.bvh")
    gen = pipeline.Pipeline().generate(pipeline.project_from_input(path, robot="talos"),
                                       tempo=1.0, robot="talos")
    assert scaling._fault_figures(gen.report)["zmp"][1] <= 0.01


def test_a_walks_planned_flights_are_checked_against_the_soles_on_the_floor(monkeypatch):
    # The plan of TALOS's walk_proud had 2.3 s with no foot planned down (the analysis'
    # fitted lift-offs before the other foot's landings) while the floor carries the
    # robot (a finite ZMP): those frames were left out, the report read +1.8 cm. They
    # are checked against the soles the exported motion has on the floor (lowest
    # corner within 5 mm), recomputed here with balance's own polygons. Since the fits
    # keep a foot down where the performer did (tasks.steps._keep_support) the walk
    # has no such frame: the check is measured on the plan the fits alone give.
    from stylemotion.tasks import steps
    monkeypatch.setattr(steps, "KEEP_SUPPORT", False)
    path = need_shared(BANDAI / "dataset-1_walk_proud_001.bvh")
    gen = pipeline.Pipeline().generate(pipeline.project_from_input(path, robot="talos"),
                                       tempo=1.0, robot="talos")
    motion, robot = gen.motion, gen.robot
    planned = np.asarray(motion.metadata["contact"], bool)
    zmp = balance.zmp_from_motion(motion, robot)
    track = balance.support_track(motion, robot, contact=planned)
    touching = track.corners[..., 2].min(axis=2) <= 0.005
    finite = np.isfinite(zmp).all(axis=1)
    flight = ~planned.any(axis=1) & finite
    assert flight.sum() > 0.5 * motion.rate_hz
    contact = np.where(flight[:, None], touching, planned)
    margins = balance.zmp_margins(zmp, balance.SupportTrack(contact=contact,
                                                            corners=track.corners))
    checked = finite & contact.any(axis=1)
    assert gen.report["zmp_min_margin_m"] == pytest.approx(margins[checked].min(), abs=2e-3)
    assert margins[checked & flight].min() < margins[checked & ~flight].min()
    assert any(not f["fixed"] and f["kind"] == "zmp" for f in gen.report["faults"])


def test_a_foot_that_misses_its_plan_is_a_fault_where_its_sole_slides():
    # A foot the legs miss by a few millimetres is a fault where the exported sole,
    # touching the floor, slides faster than 0.05 m/s (the retargeting issue's stance
    # slip) while the plan has it standing or up; one that stands off its plan without
    # sliding is listed as held (G1 refused a hip sway whose feet never leave the floor
    # for that). Checked against the soles of the exported motion, recomputed here.
    from stylemotion.temporal import scaling
    path = need_shared(BANDAI / "dataset-1_walk_sad_001.bvh")
    gen = pipeline.generate(pipeline.project_from_input(path, robot="g1"), tempo=1.0,
                            robot="g1")
    motion, robot = gen.motion, gen.robot
    reach = [f for f in gen.report["faults"] if f["kind"] == "reach"]
    assert any(f["fixed"] for f in reach) and any(not f["fixed"] for f in reach)
    track = balance.support_track(motion, robot)
    corners = track.corners                      # (F, 2, 4, 3) exported sole corners
    speed = np.linalg.norm(np.diff(corners[..., :2], axis=0), axis=-1).max(axis=-1)
    speed = np.maximum(np.r_[speed, speed[-1:]], np.r_[speed[:1], speed]) * motion.rate_hz
    touching = corners[..., 2].min(axis=-1) <= scaling.ZMP_TOUCH_M
    planned = np.asarray(motion.metadata["contact"], bool)
    w = int(round(scaling.SLIDE_LEAD_S * motion.rate_hz))
    for f in reach:
        s = 0 if f["subject"].startswith("left") else 1
        rows = slice(max(f["start_frame"] - w, 0), f["end_frame"] + 1 + w)
        # frames the plan has standing (a swing skimming the floor moves as planned)
        fast = np.where(touching[rows, s] & planned[rows, s], speed[rows, s], 0.0).max()
        if f["fixed"]:
            assert fast <= scaling.STANCE_SLIP_MPS + 1e-9, (f, fast)


def test_a_cancel_is_heard_in_the_retries_after_the_loop(monkeypatch):
    # the retries run after the loop's last check (the floor retries: seconds on a long
    # dance): a newer edit in the app cancels them, pass by pass, as it cancels the
    # loop's passes; here the first floor-retry pass hears it
    from stylemotion.errors import Cancelled
    from stylemotion.temporal import scale, scaling
    _as_the_retries_were_built(monkeypatch)
    path = need_shared(BANDAI / "dataset-1_walk_proud_001.bvh")
    project = pipeline.project_from_input(path, robot="talos")
    pipe = pipeline.Pipeline()
    ck, capture = pipe.capture(project)
    rk, robot = pipe.robot(project, "talos")
    sk, source = pipe.retargeted(ck, capture, rk, robot)
    qk, seq = pipe.sequence(project, ck, capture, sk, source)
    chor = pipe.choreography(qk, seq, source, robot)
    calls = []

    def cancel():            # set once the loop's own checks are all done
        calls.append(1)
        return len(calls) > in_loop
    in_loop = np.inf
    with monkeypatch.context() as m:
        m.setattr(scaling, "FLOOR_RETRIES", 0)
        scale(chor, robot, 1.0, cancel=cancel)
    in_loop = len(calls)
    calls.clear()
    with pytest.raises(Cancelled):
        scale(chor, robot, 1.0, cancel=cancel)
    assert len(calls) == in_loop + 1
