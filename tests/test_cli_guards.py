"""The CLI's guards against options and outputs that destroyed files, blew up memory or
hung (found by an adversarial campaign, 2026-12-21): each refused with exit 2 and a
message naming the option, the input left byte for byte as it was, no output written."""
from __future__ import annotations

import hashlib

import pytest

from stylemotion.capture.bvh_write import save_bvh
from stylemotion.cli import main
from stylemotion.samples import folk_dance


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    return save_bvh(folk_dance(bpm=120, cycles=1, seed=4).capture,
                    tmp_path_factory.mktemp("guards") / "dance.bvh")


def _digest(path):
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.mark.parametrize("argv, message", [
    # an output onto the input replaced the capture with the robot's BVH / CSV
    (["generate", "{capture}", "-o", "{capture}"], "-o {capture} is an input"),
    (["live", "{capture}", "-o", "{capture}"], "-o {capture} is an input"),
    # --report onto -o lost one of the two
    (["generate", "{capture}", "-o", "{tmp}/x.csv", "--report", "{tmp}/x.csv"],
     "name the same file"),
    (["live", "{capture}", "-o", "{tmp}/x.csv", "--report", "{tmp}/x.csv"],
     "name the same file"),
    # NaN turned the tempo-change check off; a keypose given twice kept the last
    (["live", "{capture}", "--max-change", "nan", "-o", "{tmp}/x.csv"], "positive fraction"),
    (["live", "{capture}", "--schedule", "0:1,0:1.2", "-o", "{tmp}/x.csv"],
     "keypose 0 more than one tempo"),
    (["live", "{capture}", "--schedule=", "-o", "{tmp}/x.csv"], "the schedule is empty"),
    # an offset of -1e9 s asked for 12 GB of beats; NaN failed in numpy
    (["analyse", "{capture}", "--bpm", "100", "--offset=-1e9"], "not a time within"),
    (["analyse", "{capture}", "--bpm", "100", "--offset", "nan"], "not a time within"),
    # a bad --project left the BVH and the truth behind
    (["sample", "folk-dance", "--cycles", "1", "-o", "{tmp}/x.bvh", "--project",
      "{tmp}/x.bvh"], "must be a .smproj"),
    (["sample", "folk-dance", "--seed=-1", "-o", "{tmp}/x.bvh"], "--seed"),
    # a beat list for another take was taken: 0 keyposes, no word
    (["analyse", "{capture}", "--beats", "{beyond}"], "0 beat(s) inside the capture"),
    # batch ran every job before saying the tempo, robot or folder was wrong
    (["batch", "{capture}", "-o", "{tmp}/out", "--tempos", "0.01"], "outside 0.1 .. 10"),
    (["batch", "{capture}", "-o", "{tmp}/out", "--robots", "talos,nao"], "unknown robot 'nao'"),
])
def test_a_guarded_option_is_refused_before_any_file_is_touched(argv, message, capture,
                                                                  tmp_path, capsys):
    before = _digest(capture)
    beyond = capture.parent / "beyond.txt"
    beyond.write_text("\n".join(f"{100 + 0.5 * k:g}" for k in range(30)) + "\n")
    argv = [a.replace("{capture}", str(capture)).replace("{tmp}", str(tmp_path))
            .replace("{beyond}", str(beyond)) for a in argv]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message.replace("{capture}", str(capture)) in err, err
    assert _digest(capture) == before
    assert not list(tmp_path.iterdir())           # nothing written, not even a part


def test_render_and_simulate_guards(tmp_path, capsys):
    import numpy as np

    from stylemotion.export import write_csv
    from stylemotion.motion import RobotMotion
    from stylemotion.robot import load_robot
    robot = load_robot("talos")
    n = 40
    motion = RobotMotion(rate_hz=120.0, base_pos=np.tile([0, 0, 1.0], (n, 1)),
                         base_quat=np.tile([1.0, 0, 0, 0], (n, 1)),
                         joint_names=robot.joint_names, q=np.tile(robot.default_q, (n, 1)))
    csv = write_csv(motion, tmp_path / "m.csv")
    before = _digest(csv)
    # --fps 1e9 asked for 10 GB of frame times; NaN failed in numpy; --time nan drew frame 0
    for argv, message in ((["render", str(csv), "--fps", "1e9", "--video", str(tmp_path / "v.mp4")],
                           "frames per second"),
                          (["render", str(csv), "--fps", "nan", "--video", str(tmp_path / "v.mp4")],
                           "frames per second"),
                          (["render", str(csv), "--time", "nan", "-o", str(tmp_path / "s.png")],
                           "time outside the motion"),
                          (["simulate", str(csv), "--report", str(csv)], "is an input")):
        assert main(argv + ["--robot", "talos"]) == 2
        assert message in capsys.readouterr().err
    assert _digest(csv) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.csv"]


def test_an_unwritable_folder_is_said_not_a_traceback(capture, capsys):
    assert main(["retarget", str(capture), "-o", "/proc/stylemotion-test.csv"]) == 2
    assert "cannot write /proc/stylemotion-test.csv" in capsys.readouterr().err


def test_generate_keeps_a_dotted_output_name(capture, tmp_path):
    # the suffix was replaced whatever it was: -o dance_tempo1.2 wrote dance_tempo1.csv
    assert main(["generate", str(capture), "--tempo", "1.2", "--allow-faults", "-o",
                 str(tmp_path / "dance_tempo1.2")]) == 0
    assert [p.name for p in tmp_path.iterdir()] == ["dance_tempo1.2.csv"]
    assert main(["generate", str(capture), "--allow-faults", "-o",
                 str(tmp_path / "again.seq")]) == 0
    assert (tmp_path / "again.seq").exists() and not (tmp_path / "again.seq.seq").exists()


def test_style_commands_do_not_write_over_their_inputs(tmp_path, capsys):
    # style imitate A.json -o A.json replaced the style with CSV; extract onto a demo
    from stylemotion.capture.bvh_write import save_bvh
    from stylemotion.samples import ring_toss
    demos = [save_bvh(c, tmp_path / f"throw_{k}.bvh") for k, c in enumerate(ring_toss("A", 3, 0))]
    style = tmp_path / "A.json"
    assert main(["style", "extract", *map(str, demos), "--task", "ringtoss", "-o", str(style)]) == 0
    before = {p: _digest(p) for p in [style, *demos]}
    for argv in (["style", "extract", *map(str, demos), "--task", "ringtoss", "-o", str(demos[0])],
                 ["style", "imitate", str(style), "-o", str(style)],
                 ["style", "imitate", str(style), "-o", str(tmp_path / "m.csv"), "--report",
                  str(tmp_path / "m.csv")],
                 ["style", "blend", str(style), str(style), "--weight", "0.5", "-o", str(style)]):
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert "is an input" in err or "name the same file" in err, err
    assert {p: _digest(p) for p in before} == before
    assert not (tmp_path / "m.csv").exists()


@pytest.mark.parametrize("command", [["generate", "--tempo", "1.2"],
                                     ["live", "--schedule", "0:1.0"]])
def test_a_project_input_keeps_its_own_files(command, capture, tmp_path, capsys):
    # INPUT a project: -o over the capture it points at (not named on the command line)
    # replaced the dance with the robot's motion
    import shutil

    from stylemotion.project import new_project, save_project
    take = tmp_path / "take.bvh"
    shutil.copy(capture, take)
    project = tmp_path / "take.smproj"
    save_project(new_project(take, robot="talos"), project)
    before = hashlib.sha256(take.read_bytes()).hexdigest()
    assert main([command[0], str(project), *command[1:], "-o", str(take)]) == 2
    assert "is an input of this command" in capsys.readouterr().err
    assert hashlib.sha256(take.read_bytes()).hexdigest() == before
