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
    # a schedule without keypose 0 played the whole dance at its first tempo, unsaid
    (["live", "{capture}", "--schedule", "2:1.2", "-o", "{tmp}/x.csv"],
     "starts at keypose 2"),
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


def _cut_bvh(source, path, frames):
    """The first ``frames`` frames of a BVH file, as a capture that short would be."""
    head, motion = source.read_text().split("MOTION\n", 1)
    lines = motion.splitlines()
    path.write_text(head + "MOTION\n" + f"Frames: {frames}\n" + lines[1] + "\n"
                    + "\n".join(lines[2:2 + frames]) + "\n")
    return path


# found by an adversarial campaign on captures nobody had seen (2026-12-24)
def test_too_short_captures_are_refused_in_words(capture, tmp_path, capsys):
    one = _cut_bvh(capture, tmp_path / "one.bvh", 1)
    assert main(["analyse", str(one)]) == 2         # was numpy's gradient traceback
    assert "1 frame(s); a motion needs at least two" in capsys.readouterr().err
    twelve = _cut_bvh(capture, tmp_path / "twelve.bvh", 12)
    out = tmp_path / "x.csv"
    assert main(["generate", str(twelve), "--tempo", "1", "-o", str(out)]) == 2
    err = capsys.readouterr().err
    # not "the beats are 0.0917 s apart (654.5 BPM) ... are the times in seconds?"
    assert "too short to find its tempo or keyposes" in err and "BPM)" not in err, err
    assert str(twelve) in err                       # which file
    assert not out.exists()


def test_retarget_checks_every_output_before_it_writes_one(capture, tmp_path, capsys):
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    out = tmp_path / "r.csv"
    assert main(["retarget", str(capture), "-o", str(out), "--report",
                 str(blocker / "r.json")]) == 2
    assert f"{blocker} is a file, not a folder" in capsys.readouterr().err
    assert not out.exists()             # the CSV was written, then the report failed


def test_an_export_rate_that_leaves_one_frame_is_refused(capture, tmp_path, capsys):
    short = _cut_bvh(capture, tmp_path / "short.bvh", 60)      # 0.49 s at 120 Hz
    out = tmp_path / "r.csv"
    assert main(["retarget", str(short), "--rate", "1", "-o", str(out)]) == 2
    assert "has one frame; a motion needs at least two" in capsys.readouterr().err
    assert not out.exists()


def test_a_motion_csv_with_a_byte_order_mark_reads(tmp_path):
    import numpy as np

    from stylemotion.export import write_csv
    from stylemotion.export.csv_motion import read_csv
    from stylemotion.motion import RobotMotion
    from stylemotion.robot import load_robot
    robot = load_robot("g1")
    n = 10
    q = np.tile(robot.default_q, (n, 1))
    q[:, 0] += np.linspace(0, 0.1, n)
    motion = RobotMotion(rate_hz=120.0, base_pos=np.tile([0, 0, 0.8], (n, 1)),
                         base_quat=np.tile([1.0, 0, 0, 0], (n, 1)),
                         joint_names=robot.joint_names, q=q)
    plain = write_csv(motion, tmp_path / "m.csv")
    excel = tmp_path / "excel.csv"      # as a spreadsheet saves it: BOM, CRLF
    excel.write_bytes(b"\xef\xbb\xbf" + plain.read_bytes().replace(b"\n", b"\r\n"))
    back = read_csv(excel)
    assert np.abs(back.q - read_csv(plain).q).max() == 0.0


def test_live_refuses_a_grafted_motion_with_a_sole_under_the_floor(capture, tmp_path,
                                                                    monkeypatch):
    """live checked the band and the speed bound only: a G1 turn's grafted motion, its
    sole 16 mm under the floor, was written with "faults": [] (generate refused the
    same capture). Here the grafted motion is sunk 2 cm: refused, the fault reported."""
    import json

    from stylemotion.temporal import online
    real = online.OnlineGenerator.motion

    def sunk(self, n_segments=None):
        m = real(self, n_segments)
        m.base_pos = m.base_pos - [0.0, 0.0, 0.02]
        return m
    monkeypatch.setattr(online.OnlineGenerator, "motion", sunk)
    out, rep = tmp_path / "l.csv", tmp_path / "l.json"
    assert main(["live", str(capture), "--robot", "talos", "--window", "-o", str(out),
                 "--report", str(rep)]) == 1
    floor = [f for f in json.loads(rep.read_text())["faults"] if f["kind"] == "floor"]
    assert floor and min(f["value"] for f in floor) < -0.015
    assert not out.exists()
