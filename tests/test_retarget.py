"""Whole-body retargeting: bounds held, feet pinned and above the floor, tracking, CLI."""
from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import BANDAI_DANCE, need_shared
from stylemotion.capture.model import Capture
from stylemotion.cli import main
from stylemotion.export import read_csv, write_csv
from stylemotion.retarget import quality, retarget_with_details
from stylemotion.retarget.boxqp import solve_box_qp
from stylemotion.robot import load_robot
from stylemotion.robot.limits import AngleLimit, SpeedLimit

ROBOTS = ("talos", "g1")


@pytest.fixture(scope="module")
def robots():
    return {name: load_robot(name) for name in ROBOTS}


@pytest.fixture(scope="module")
def folk():
    from stylemotion import samples
    return samples.folk_dance(100.0, 2, 3)


@pytest.fixture(scope="module")
def folk_runs(folk, robots, tmp_path_factory):
    """Each robot's retargeting of the folk dance, written to and read back from CSV."""
    out = {}
    for name, robot in robots.items():
        motion, details = retarget_with_details(folk.capture, robot)
        path = write_csv(motion, tmp_path_factory.mktemp(name) / "folk.csv")
        out[name] = (motion, details, read_csv(path))
    return out


def _check_bounds(robot, csv_motion, details):
    assert csv_motion.joint_names == robot.joint_names
    assert AngleLimit().ratio(csv_motion, robot).max() <= 0.8 + 1e-6
    assert SpeedLimit().ratio(csv_motion, robot).max() <= 0.65 + 1e-6
    slip = quality.contact_slip(csv_motion, robot, details.contacts)
    assert max(slip.values()) <= 0.05, slip
    assert quality.lowest_sole_point(csv_motion, robot) >= -0.005


def test_box_qp_matches_a_reference_solver():
    from scipy.optimize import lsq_linear
    rng = np.random.default_rng(7)
    for _ in range(20):
        A = rng.normal(size=(30, 12))
        b = rng.normal(size=30) * 3
        lo, hi = -rng.uniform(0.05, 0.5, 12), rng.uniform(0.05, 0.5, 12)
        x, active, _ = solve_box_qp(A.T @ A, A.T @ b, lo, hi)
        ref = lsq_linear(A, b, bounds=(lo, hi), method="bvls").x
        assert np.all(x >= lo - 1e-12) and np.all(x <= hi + 1e-12)
        np.testing.assert_allclose(x, ref, atol=1e-7)
        assert np.any(active != 0)  # the bounds mattered


def test_hybrid_box_qp_matches_a_reference_solver_past_its_pivoting_budget():
    # pivots=1: nearly every problem goes on to the primal active-set stage.
    from scipy.optimize import lsq_linear
    from stylemotion.retarget.boxqp import solve_box_qp_hybrid
    rng = np.random.default_rng(11)
    for _ in range(20):
        A = rng.normal(size=(40, 16))
        b = rng.normal(size=40) * 3
        lo, hi = -rng.uniform(0.05, 0.5, 16), rng.uniform(0.05, 0.5, 16)
        start = rng.integers(-1, 2, 16).astype(np.int8)
        x, active, _ = solve_box_qp_hybrid(A.T @ A, A.T @ b, lo, hi, start, pivots=1)
        ref = lsq_linear(A, b, bounds=(lo, hi), method="bvls").x
        assert np.all(x >= lo) and np.all(x <= hi)
        np.testing.assert_allclose(x, ref, atol=1e-7)
        assert np.any(active != 0)


def test_compiled_box_qp_gives_the_numpy_versions_answers_bit_for_bit():
    # The retargeting IK is chaotic in rounding: the compiled solver must not change a
    # bit. Problems of the IK's sizes, from guesses far off and close, through both the
    # pivoting and the active-set stages.
    from stylemotion.retarget import boxqp, compiled
    kernel = compiled.kernel()
    assert kernel is not None, "the compiled box QP is not available (numba, numpy's OpenBLAS)"
    rng = np.random.default_rng(3)
    stages = set()
    for trial in range(300):
        n = int(rng.integers(1, 40))
        A = rng.normal(size=(n + 3, n))
        H = A.T @ A + 1e-4 * np.eye(n)
        g = rng.normal(size=n) * rng.choice([0.1, 3.0, 30.0])
        lo, hi = -rng.uniform(0.0, 0.5, n), rng.uniform(0.0, 0.5, n)
        start = rng.integers(-1, 2, n).astype(np.int8)
        pivots = int(rng.integers(1, 9))
        ref = boxqp._solve_box_qp_hybrid_numpy(H, g, lo, hi, start, pivots)
        state = start.copy()
        x, solves, status = kernel(H, g, lo, hi, state, pivots, 200, 1e-12)
        assert status == 0
        assert np.array_equal(x, ref[0]) and np.array_equal(state, ref[1]) and solves == ref[2]
        stages.add(solves > pivots)
    assert stages == {False, True}   # both stages were exercised


def test_compiled_rooted_ik_step_gives_the_numpy_calls_answers_bit_for_bit():
    from stylemotion.retarget import compiled
    kernel = compiled.kernel()
    assert kernel is not None
    assert compiled.rooted_step_agrees(kernel, np.random.default_rng(5), 150)


def test_retargeting_with_the_compiled_box_qp_is_the_numpy_versions_bit_for_bit(folk, robots):
    from stylemotion.retarget import boxqp, compiled, ik, targets
    robot = robots["talos"]
    kernel = compiled.kernel()
    assert kernel is not None
    runs = []
    saved = boxqp._COMPILED[0]
    try:
        for solver in (kernel, None):
            boxqp._COMPILED[0] = solver
            runs.append(ik.solve(robot, targets.build(folk.capture, robot)))
    finally:
        boxqp._COMPILED[0] = saved
    assert np.array_equal(runs[0].qfull, runs[1].qfull) and runs[0].solves == runs[1].solves


@pytest.mark.parametrize("name", ROBOTS)
def test_folk_dance_inside_bounds_with_pinned_feet(name, folk_runs, robots):
    motion, details, csv_motion = folk_runs[name]
    robot = robots[name]
    _check_bounds(robot, csv_motion, details)
    assert csv_motion.n_frames == motion.n_frames
    np.testing.assert_allclose(np.linalg.norm(csv_motion.base_quat, axis=1), 1.0, atol=1e-7)
    # Contacts follow the sample's truth: one per stand interval on each foot.
    assert all(len(v) >= 3 for v in motion.metadata["contacts"].values())


@pytest.mark.parametrize("name", ROBOTS)
def test_folk_dance_feet_within_1cm_of_their_scaled_targets(name, folk_runs, robots):
    motion, details, _ = folk_runs[name]
    for foot in ("left_ankle", "right_ankle"):
        assert details.errors[foot]["position"].max() <= 0.01, foot


# A check of the file alone counts a sole flat within a few millimetres of the floor as
# standing, and one that moves there as sliding. The sample's feet come down at a
# shallow angle, as a performer's do, and the robots' soles followed them at 0.3-0.6 m/s
# that near the floor; a swing now travels only while its sole is not flat near the
# floor (targets.SWING_CLEARANCE_M).
@pytest.mark.parametrize("name", ROBOTS)
def test_folk_dance_soles_flat_on_the_floor_do_not_slide(name, folk_runs, robots):
    from stylemotion.faults import sole_slide
    motion, details, csv_motion = folk_runs[name]
    robot = robots[name]
    frames = [robot.role_frame(f"{s}_foot") for s in ("left", "right")]
    pos, rot = quality.frame_tracks(csv_motion, robot, frames)
    for near in (0.002, 0.005, 0.01):
        for i in range(2):
            slide = sole_slide(robot, rot[i], pos[i], csv_motion.rate_hz, on_floor_m=near)
            assert slide.max() <= 0.05, (frames[i], near, slide.max(), slide.argmax())
    assert max(quality.sole_slide(csv_motion, robot).values()) <= 0.05


def _hand_errors(details, hand):
    target = next(t for t in details.targets.tasks if t.name == hand)
    reachable = np.linalg.norm(target.pos, axis=1) <= 0.95 * target.reach
    return reachable, details.errors[hand]["position"][reachable]


# "Where reachable": the scaled hand target within 95 % of the robot's arm reach from the
# shoulder (arm-length ratio, as the issue prescribes). The sample's right hand is often
# stretched out, so only about a third of its frames count; enough frames must count for
# the figure to mean something.
@pytest.mark.parametrize("name", [
    pytest.param("talos", marks=pytest.mark.xfail(
        strict=True, reason="issue 3 open: after fast hand moves TALOS's arms jam with 3-4 "
        "joints at their band edges in the wrong humeral rotation (hand p90 35/30 cm off "
        "where reachable). Each target is reachable inside the band frame by frame, but "
        "not in time under TALOS's arm speed bound (the targets outrun the arm's fastest "
        "hand motion in 10.5/15.8 % of the reachable frames: benchmarks/bench_hands.py, "
        "so 5 cm p90 is out of reach inside the bound): a whole-trajectory arm plan (SQP, the "
        "speed bound a hard constraint, hand only) still leaves 20/6.7 cm, and pulled "
        "towards it the IK gets 19/5.7 cm while the Bandai dance gets worse; strict, so it "
        "is promoted the day it passes")),
    "g1"])
def test_folk_dance_hands_within_5cm_where_reachable(name, folk_runs, robots):
    motion, details, _ = folk_runs[name]
    for hand in ("left_hand", "right_hand"):
        reachable, err = _hand_errors(details, hand)
        assert reachable.sum() > 100
        assert np.percentile(err, 90) <= 0.05, (hand, np.percentile(err, 90))


@pytest.mark.parametrize("name", ROBOTS)
def test_frame_tracks_match_pinocchio_frame_by_frame(name, robots):
    # quality.frame_tracks (the report's tracking errors, slip and soles) is batched;
    # pinocchio's framesForwardKinematics, one frame at a time, is the reference
    import pinocchio as pin
    from stylemotion.motion import RobotMotion
    robot = robots[name]
    rng = np.random.default_rng(7)
    n = 40
    quat = rng.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    motion = RobotMotion(rate_hz=120.0, base_pos=rng.uniform(-1, 1, (n, 3)), base_quat=quat,
                         joint_names=robot.joint_names,
                         q=rng.uniform(robot.safe_lower, robot.safe_upper, (n, robot.n_joints)))
    frames = [robot.role_frame(r) for r in ("left_foot", "right_foot", "left_hand",
                                            "right_hand", "chest")]
    pos, rot = quality.frame_tracks(motion, robot, frames)
    for k, qfull in enumerate(robot.motion_configurations(motion)):
        pin.framesForwardKinematics(robot.model, robot.data, qfull)
        for i, f in enumerate(frames):
            placement = robot.data.oMf[robot.frame_id(f)]
            np.testing.assert_allclose(pos[i, k], placement.translation, atol=1e-12)
            np.testing.assert_allclose(rot[i, k], placement.rotation, atol=1e-12)


@pytest.mark.parametrize("name", ROBOTS)
def test_arm_chain_kinematics_match_pinocchio(name, robots):
    import pinocchio as pin
    from stylemotion.retarget.arms import ArmChain, _jac
    robot = robots[name]
    rng = np.random.default_rng(3)
    q = robot.default_configuration()
    q[7:] = rng.uniform(robot.safe_lower, robot.safe_upper)
    pin.framesForwardKinematics(robot.model, robot.data, q)
    oMf = robot.data.oMf
    for side in ("left", "right"):
        frames = [robot.role_frame(f"{side}_{r}") for r in ("hand", "elbow", "shoulder")]
        chain = ArmChain(robot, side, *frames, robot.role_frame("chest"))
        chest = oMf[robot.frame_id(robot.role_frame("chest"))].rotation[None]
        x = q[7 + chain.cols][None]
        hand, elbow, axes, origins, sh, si = chain.fk(chest, x)
        p = [oMf[robot.frame_id(f)].translation for f in frames]
        np.testing.assert_allclose(hand[0], p[0] - p[2], atol=1e-12)
        np.testing.assert_allclose(elbow[0], p[1] - p[2], atol=1e-12)
        J = _jac(hand, sh, axes, origins, si)[0]
        for i in range(x.shape[1]):
            step = x.copy()
            step[0, i] += 1e-6
            np.testing.assert_allclose(J[:, i], (chain.fk(chest, step)[0][0] - hand[0]) / 1e-6,
                                       atol=1e-5)


def test_hand_speed_capacity_is_the_fastest_hand_motion_along_a_direction(robots):
    # benchmarks/bench_hands.py's figure: no joint velocity inside the speed bound moves
    # the hand faster along u, and the bang-bang one (each joint at its bound, the
    # helpful way) reaches it; Jacobian by finite differences, not arms._jac
    from stylemotion.retarget.arms import ArmChain, hand_speed_capacity
    robot = robots["talos"]
    frames = [robot.role_frame(f"left_{r}") for r in ("hand", "elbow", "shoulder")]
    chain = ArmChain(robot, "left", *frames, robot.role_frame("chest"))
    rng = np.random.default_rng(5)
    chest = np.eye(3)[None]
    v = robot.safe_velocity[chain.cols]
    for _ in range(5):
        x = rng.uniform(robot.safe_lower[chain.cols], robot.safe_upper[chain.cols])[None]
        u = rng.normal(size=3)
        u /= np.linalg.norm(u)
        cap = hand_speed_capacity(chain, chest, x, u[None], v)[0]
        h0 = chain.fk(chest, x)[0][0]
        J = np.column_stack([(chain.fk(chest, x + 1e-7 * np.eye(len(v))[i])[0][0] - h0) / 1e-7
                             for i in range(len(v))])
        best = u @ J @ (np.sign(J.T @ u) * v)
        assert np.isclose(best, cap, rtol=1e-4)
        others = rng.uniform(-v, v, (500, len(v))) @ J.T @ u
        assert others.max() <= cap + 1e-9
        assert cap > 0.5     # a TALOS arm moves its hand at metres per second


@pytest.fixture(scope="module")
def bandai_runs(robots, tmp_path_factory):
    need_shared(BANDAI_DANCE)
    from stylemotion.capture import load
    capture = load(BANDAI_DANCE)
    out = {}
    for name, robot in robots.items():
        folder = tmp_path_factory.mktemp(f"bandai_{name}")
        motion, details = retarget_with_details(capture, robot)
        path = write_csv(motion, folder / "dance.csv")
        out[name] = (motion, details, read_csv(path))
    return out


@pytest.mark.parametrize("name", ROBOTS)
def test_bandai_dance_inside_angle_and_speed_bounds_and_report_says_what_was_given_up(
        name, bandai_runs, robots):
    motion, details, csv_motion = bandai_runs[name]
    robot = robots[name]
    assert csv_motion.joint_names == robot.joint_names
    assert AngleLimit().ratio(csv_motion, robot).max() <= 0.8 + 1e-6
    assert SpeedLimit().ratio(csv_motion, robot).max() <= 0.65 + 1e-6
    # The deep crouch near 41 s and the kicks cannot be kept whole: faults say so.
    given_up = [f for f in motion.faults if f.kind in ("angle", "speed", "tracking")]
    assert given_up
    assert any(f.start_frame / motion.rate_hz <= 42 and f.end_frame / motion.rate_hz >= 40
               for f in given_up)
    assert all(f.note for f in given_up)


# A foot its leg cannot lift or hold in time under the speed bound drags along the floor
# (the dance's fast kicks and spins: metres per second on both robots); nothing repairs
# it, so the report lists every such run as an unfixed fault, as a check of the file
# alone would find it.
@pytest.mark.parametrize("name", ROBOTS)
def test_bandai_dance_soles_sliding_on_the_floor_are_listed_as_faults(name, bandai_runs, robots):
    from stylemotion.faults import sole_slide
    motion, details, csv_motion = bandai_runs[name]
    robot = robots[name]
    slides = [f for f in motion.faults if f.kind == "slide"]
    assert slides and all(not f.fixed and f.note and f.value > 0.05 for f in slides)
    frames = [robot.role_frame(f"{s}_foot") for s in ("left", "right")]
    pos, rot = quality.frame_tracks(motion, robot, frames)
    for i, side in enumerate(("left", "right")):
        listed = np.zeros(motion.n_frames, bool)
        for f in slides:
            if f.subject == f"{side}_foot":
                listed[f.start_frame:f.end_frame + 1] = True
        fast = sole_slide(robot, rot[i], pos[i], motion.rate_hz) > 0.05
        assert np.array_equal(fast, listed), side


@pytest.mark.parametrize("name", ROBOTS)
def test_bandai_dance_feet_pinned_and_above_the_floor(name, bandai_runs, robots):
    motion, details, csv_motion = bandai_runs[name]
    _check_bounds(robots[name], csv_motion, details)
    # The jumps cannot be followed off the floor: one foot stays down, and the report says so.
    held = [f for f in motion.faults if f.kind == "contact" and "jump given up" in f.note]
    assert held
    assert details.result.held_flight.sum() == sum(f.end_frame - f.start_frame + 1 for f in held)
    # Nor does the body fold through the floor when the performer rolls on it.
    from stylemotion.retarget.ik import SolverSettings
    pelvis = next(t for t in details.targets.tasks if t.kind == "pelvis")
    pos, _ = quality.frame_tracks(csv_motion, robots[name], [pelvis.frame])
    assert pos[0, :, 2].min() >= SolverSettings().pelvis_floor - 0.005


def _write_capture_bvh(capture, path):
    from stylemotion.capture.bvh_write import save_bvh
    save_bvh(capture, path)
    return path


def test_cli_on_a_bvh(tmp_path, folk, robots):
    bvh = _write_capture_bvh(folk.capture, tmp_path / "folk.bvh")
    out, report = tmp_path / "out.csv", tmp_path / "report.json"
    status = main(["retarget", str(bvh), "--robot", "g1", "-o", str(out), "--report",
                   str(report), "--rate", "60", "--quiet"])
    assert status == 0
    motion = read_csv(out)
    assert motion.rate_hz == pytest.approx(60.0)
    assert motion.joint_names == robots["g1"].joint_names
    data = json.loads(report.read_text())
    assert 0 < data["max_angle_ratio"] <= 0.8 + 1e-6
    assert 0 < data["max_speed_ratio"] <= 0.65 + 1e-6
    assert max(data["stance_slip_m_per_s"].values()) <= 0.05
    assert set(data["tracking"]) >= {"left_ankle", "right_ankle", "pelvis", "left_hand"}
    assert data["tracking"]["left_ankle"]["position_rms_m"] < 0.01
    assert isinstance(data["faults"], list)
    assert data["source"] == str(bvh)        # was null: the readers say source_path


def test_cli_wrong_input_exits_2(tmp_path, folk, capsys):
    bvh = _write_capture_bvh(folk.capture, tmp_path / "folk.bvh")
    assert main(["retarget", str(bvh), "--robot", "asimo", "-o", str(tmp_path / "x.csv")]) == 2
    assert "unknown robot 'asimo'" in capsys.readouterr().err
    assert main(["retarget", str(tmp_path / "none.bvh"), "-o", str(tmp_path / "x.csv")]) == 2
    assert not (tmp_path / "x.csv").exists()
    # an export rate no robot stack takes (1e7 Hz asked for 24 GB and was killed)
    for rate in ("1e7", "0", "nan"):
        assert main(["retarget", str(bvh), "--rate", rate, "-o", str(tmp_path / "x.csv")]) == 2
        assert "between 1 and 2000 Hz" in capsys.readouterr().err
    assert not (tmp_path / "x.csv").exists()


def test_capture_missing_joints_is_a_user_error(folk, robots):
    from stylemotion.errors import StylemotionError
    c = folk.capture
    keep = [n for n in c.joint_names if n not in ("left_toe", "right_hand")]
    partial = Capture(positions=c.positions[:, [c.joint_names.index(n) for n in keep]],
                      rate_hz=c.rate_hz, joint_names=tuple(keep))
    with pytest.raises(StylemotionError, match="left_toe") as info:
        retarget_with_details(partial, robots["talos"])
    assert "right_hand" in str(info.value)


@pytest.mark.parametrize("name", ROBOTS)
@pytest.mark.parametrize("frames", [3, 40, 90])
def test_a_capture_under_a_second_retargets(name, frames, folk, robots):
    # G1's arm reference planner took keys in chunks of 16 and failed on fewer keys
    # (a capture shorter than about 1 s: ValueError, a traceback from the CLI)
    import dataclasses
    short = dataclasses.replace(folk.capture, positions=folk.capture.positions[:frames],
                                orientations=None if folk.capture.orientations is None
                                else folk.capture.orientations[:frames])
    motion, details = retarget_with_details(short, robots[name])
    assert motion.n_frames == frames
    assert AngleLimit().ratio(motion, robots[name]).max() <= 0.8 + 1e-6
    assert SpeedLimit().ratio(motion, robots[name]).max() <= 0.65 + 1e-6
    assert details.errors["left_ankle"]["position"].max() <= 0.01
