"""Ring toss with three synthetic players (issue 7) on TALOS and G1, soft (LM) and hard
(SLSQP) modes: the ring lands at the goal, the bounds hold, the style stays the player's."""
from __future__ import annotations

import numpy as np
import pytest

from stylemotion import samples

PLAYERS = ("A", "B", "C")


@pytest.fixture(scope="module")
def player_styles():
    from stylemotion.spatial.style import extract_style
    from stylemotion.spatial.taskmodel import track_from_capture
    out = {}
    for p in PLAYERS:
        tracks = [track_from_capture(c, f"{p}_{i:02d}")
                  for i, c in enumerate(samples.ring_toss(p, 12, seed=0))]
        out[p] = extract_style("ringtoss", tracks, p)
    return out


def test_segmentation_matches_the_generator():
    from stylemotion.spatial.taskmodel import RINGTOSS, track_from_capture
    for capture in samples.ring_toss("C", 3, seed=5):
        seg = RINGTOSS.segment(track_from_capture(capture))
        truth = capture.metadata["ring_toss"]["states"]
        found = {name: frame / capture.rate_hz for name, frame in seg.states}
        for state in ("AIM", "FINISH"):
            assert abs(found[state] - truth[state]) < 0.03, state
        assert abs(found["READY"] - truth["READY"]) < 0.1
        release = [m for t, a, m, b in seg.tasks if t == "RELEASE"][0] / capture.rate_hz
        assert abs(release - capture.metadata["ring_toss"]["release_s"]) < 0.02


def test_players_differ_as_in_the_thesis(player_styles):
    names = player_styles["A"].tasks["RELEASE"].parameters
    z = names.index("end.hand_z")
    pitch = names.index("end.torso_pitch")
    a, b, c = (player_styles[p].tasks["RELEASE"].mean for p in PLAYERS)
    assert a[z] > b[z]                  # A releases higher than B
    assert c[pitch] > a[pitch]          # C bends deeper than A


@pytest.fixture(scope="module", params=[("talos", False), ("g1", False), ("talos", True),
                                        ("g1", True)], ids=lambda p: f"{p[0]}-{'hard' if p[1] else 'soft'}")
def imitations(request, player_styles, tmp_path_factory):
    from stylemotion.export import read_csv, write_csv
    from stylemotion.robot import load_robot
    from stylemotion.spatial.optimise import imitate
    name, hard = request.param
    robot = load_robot(name)
    folder = tmp_path_factory.mktemp(f"ring_{name}")
    out = {}
    for p in PLAYERS:
        result = imitate(player_styles[p], robot, goal_m=samples.RING_GOAL_M, hard=hard)
        motion = read_csv(write_csv(result.motion, folder / f"{p}.csv"))
        out[p] = (motion, result)
    return robot, hard, out


def test_ring_lands_at_the_goal_within_the_bounds(imitations):
    from stylemotion.robot.limits import AngleLimit, SpeedLimit
    robot, hard, out = imitations
    for p, (motion, result) in out.items():
        ring = result.report["ring"]
        print(f"\n{robot.name} {'hard' if hard else 'soft'} {p}: {ring['distance_to_goal_m']*100:.2f} cm, "
              f"{result.seconds:.1f} s, constraints {result.report['constraints']}")
        assert ring["distance_to_goal_m"] < 0.05, p
        assert abs(ring["goal_xy"][0] - 2.5) < 1e-12
        assert AngleLimit().max_ratio(motion, robot) <= 0.8 + 1e-6, p
        assert SpeedLimit().max_ratio(motion, robot) <= 0.65 + 1e-6, p
        configs = list(robot.motion_configurations(motion))
        gap = min(robot.capsule_distance(q, arm, "torso") for q in configs[::3]
                  for arm in ("right_upper_arm", "right_forearm", "right_hand"))
        assert gap > 0.0, p


def test_robot_style_stays_closest_to_its_player(imitations, player_styles):
    robot, hard, out = imitations
    for p, (_motion, result) in out.items():
        d = {q: player_styles[q].mahalanobis(result.evaluation.skills) for q in PLAYERS}
        assert min(d, key=d.get) == p, (p, d)


def test_drag_shortens_the_flight():
    from stylemotion.spatial.ballistic import landing
    p, v = np.array([0.3, 0.0, 1.4]), np.array([3.0, 0.0, 1.5])
    free = landing(p, v)
    dragged = landing(p, v, drag=0.05)
    assert dragged[0] < free[0] - 0.02
    assert abs(landing(p, v, drag=1e-9)[0] - free[0]) < 1e-3   # the ODE agrees with the closed form


@pytest.fixture(scope="module")
def style_file(tmp_path_factory):
    from stylemotion.spatial.style import extract_style
    from stylemotion.spatial.taskmodel import track_from_capture
    style = extract_style("ringtoss", [track_from_capture(c)
                                       for c in samples.ring_toss("A", 6, seed=0)], "A")
    return style.save(tmp_path_factory.mktemp("style") / "A.json")


@pytest.mark.parametrize("option, value, message", [
    ("--drag", "nan", "the air drag must be between 0 and 10"),   # NaN: the flight never ended
    ("--drag", "inf", "the air drag must be between 0 and 10"),
    ("--drag", "1e6", "the air drag must be between 0 and 10"),   # ran for minutes
    ("--drag", "-1", "the air drag must be between 0 and 10"),
    ("--lambda-ring", "nan", "must be finite"),
    ("--lambda-ring", "inf", "must be finite"),
    ("--lambda-limits", "nan", "must be finite"),
    ("--goal", "nan", "goal distance must be a positive number"),
    ("--goal", "0", "goal distance must be a positive number"),
    ("--goal", "-2", "goal distance must be a positive number"),
])
def test_imitate_refuses_a_meaningless_option(option, value, message, style_file, tmp_path,
                                              capsys):
    from stylemotion.cli import main
    out = tmp_path / "x.csv"
    assert main(["style", "imitate", str(style_file), option, value, "-o", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def test_drag_is_bounded_in_the_api():
    from stylemotion.errors import StylemotionError
    from stylemotion.spatial.ballistic import MAX_DRAG_PER_M, check_drag
    assert check_drag(0) == 0.0 and check_drag(MAX_DRAG_PER_M) == MAX_DRAG_PER_M
    for bad in (float("nan"), float("inf"), -0.1, MAX_DRAG_PER_M * 1.01, "x"):
        with pytest.raises(StylemotionError):
            check_drag(bad)


def test_a_motion_beyond_the_limits_is_not_written_unless_allowed(style_file, tmp_path,
                                                                  capsys):
    """The export safety rule of `generate`: a goal far out of reach makes the soft
    optimum exceed the band and the speed bound; it is refused (the old file kept, the
    report saying why) unless --allow-faults, and then the report says so."""
    from stylemotion.cli import main
    import json
    out, report = tmp_path / "far.csv", tmp_path / "far.json"
    out.write_text("keep\n")
    argv = ["style", "imitate", str(style_file), "--goal", "100", "-o", str(out),
            "--report", str(report)]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "refusing to write" in err and "angle band: ratio" in err and "over" in err
    assert "--allow-faults" in err
    assert out.read_text() == "keep\n"
    data = json.loads(report.read_text())
    assert data["faults_remaining"] > 0 and data["exported_despite_faults"] is False
    assert {f["kind"] for f in data["faults"]} >= {"angle"}
    assert main(argv + ["--allow-faults"]) == 0
    assert "written because of --allow-faults" in capsys.readouterr().err
    assert out.read_text().startswith("time,")
    data = json.loads(report.read_text())
    assert data["exported_despite_faults"] is True
    assert data["constraints"]["max_angle_ratio"] > data["constraints"]["angle_bound"]


def test_a_motion_within_the_limits_is_written(style_file, tmp_path):
    from stylemotion.cli import main
    import json
    out, report = tmp_path / "ok.csv", tmp_path / "ok.json"
    assert main(["style", "imitate", str(style_file), "-o", str(out),
                 "--report", str(report)]) == 0
    data = json.loads(report.read_text())
    assert out.exists() and data["faults"] == [] and data["exported_despite_faults"] is False
