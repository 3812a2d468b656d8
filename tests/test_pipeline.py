"""The one path: project -> robot motion, cached per stage; the `generate` CLI on it."""
from __future__ import annotations

import json

import numpy as np
import pytest

from stylemotion import pipeline
from stylemotion.capture.bvh_write import save_bvh
from stylemotion.cli import main
from stylemotion.export import read_csv
from stylemotion.project import new_project, save_project
from stylemotion.robot.limits import AngleLimit, SpeedLimit
from stylemotion.samples import folk_dance

REPORT_KEYS = ("tempo", "robot", "keyposes_source_s", "keyposes_output_s", "max_angle_ratio",
               "max_velocity_ratio", "zmp_min_margin_m", "min_leg_distance_m",
               "modifications", "compute_s")


@pytest.fixture(scope="module")
def short_project(tmp_path_factory):
    folder = tmp_path_factory.mktemp("short")
    capture = save_bvh(folk_dance(bpm=120, cycles=1, seed=4).capture, folder / "short.bvh")
    project = new_project(capture, robot="talos", name="short")
    save_project(project, folder / "short.smproj")
    return folder / "short.smproj"


@pytest.fixture(scope="module")
def pipe():
    return pipeline.Pipeline()


def test_a_tempo_change_recomputes_only_the_scaling(short_project, pipe):
    project = pipeline.project_from_input(short_project)
    first = pipe.generate(project, tempo=1.0)
    second = pipe.generate(project, tempo=1.3)
    # Same capture, robot, retargeting and analysis objects: served from the caches.
    assert second.capture is first.capture and second.source_motion is first.source_motion
    assert second.sequence is first.sequence
    assert second.timings_s["retarget"] < 0.05 * max(first.timings_s["retarget"], 1e-3) + 0.01
    assert abs(second.motion.duration_s - first.motion.duration_s / 1.3) < 2 / 120


def test_cancel_stops_the_run(short_project):
    project = pipeline.project_from_input(short_project)
    with pytest.raises(pipeline.Cancelled):
        pipeline.Pipeline().generate(project, cancel=lambda: True)


def test_generate_cli_writes_csv_and_report_inside_the_bounds(short_project, tmp_path):
    out, report_path = tmp_path / "dance.csv", tmp_path / "dance.json"
    status = main(["generate", str(short_project), "--robot", "talos", "--tempo", "1.2",
                   "-o", str(out), "--report", str(report_path)])
    report = json.loads(report_path.read_text())
    assert all(key in report for key in REPORT_KEYS)
    assert report["tempo"] == 1.2 and report["robot"] == "talos"
    if status == 1:        # refused: then a fault really remains, and nothing was written
        assert report["faults_remaining"] > 0 and not out.exists()
        pytest.fail(f"generate refused to export: {report['faults_remaining']} faults remain")
    assert status == 0
    motion = read_csv(out)
    from stylemotion.robot import load_robot
    robot = load_robot("talos")
    assert AngleLimit().ratio(motion, robot).max() <= 0.8 + 1e-6
    assert SpeedLimit().ratio(motion, robot).max() <= 0.65 + 1e-6
    expected = np.array(report["keyposes_source_s"]) / 1.2
    assert np.max(np.abs(np.array(report["keyposes_output_s"]) - expected)) <= 1 / 120 + 1e-9


@pytest.mark.parametrize("argv, message", [
    (["generate", "missing.bvh", "-o", "x.csv"], "does not exist"),
    (["generate", "{short}", "--robot", "hrp4c", "-o", "x.csv"], "unknown robot"),
    (["generate", "{short}", "--tempo", "-1", "-o", "x.csv"], "positive"),
    (["generate", "{short}", "--format", "fbx", "-o", "x.csv"], "fbx"),
    # a folder given as the output or the report (was written as "<folder>.csv")
    (["generate", "{short}", "-o", "."], "-o . is a folder"),
    (["generate", "{short}", "-o", "x.csv", "--report", "."], "--report . is a folder"),
])
def test_generate_cli_bad_input_exits_2(argv, message, short_project, tmp_path, capsys,
                                        monkeypatch):
    monkeypatch.chdir(tmp_path)
    argv = [a.replace("{short}", str(short_project)) for a in argv]
    assert main(argv) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "x.csv").exists()


def test_imitate_style_needs_a_style_file(short_project):
    from stylemotion.errors import StylemotionError
    from stylemotion.project import load_project
    with pytest.raises(StylemotionError, match="no style file"):
        pipeline.imitate_style(load_project(short_project))


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["beats"].update(tempo_bpm=120.0, offset_s=500.0),
     "beats.offset_s: the first beat (500 s) is after the end of the capture"),
    (lambda d: d["keyposes"].append({"time_s": 999.0, "source": "manual", "locked": False}),
     "at 999 s is after the end of the capture"),
])
def test_a_project_that_does_not_fit_its_capture_names_the_field(edit, message, short_project,
                                                                  tmp_path, capsys):
    document = json.loads(short_project.read_text())
    edit(document)
    path = tmp_path / "odd.smproj"
    path.write_text(json.dumps(document))
    capture = json.loads(short_project.read_text())["capture"]["path"]
    (tmp_path / capture).write_bytes((short_project.parent / capture).read_bytes())
    assert main(["generate", str(path), "-o", str(tmp_path / "x.csv")]) == 2
    err = capsys.readouterr().err
    assert message in err and "odd.smproj" in err
    assert not (tmp_path / "x.csv").exists()


def test_the_capture_readers_notes_reach_the_report_and_the_user(short_project, tmp_path,
                                                                capsys):
    # a BVH with more motion lines than its header counts: the reader ignores them and
    # says so; the generate report and the CLI pass it on (the app's status bar too)
    document = json.loads(short_project.read_text())
    capture = short_project.parent / document["capture"]["path"]
    lines = capture.read_text().rstrip("\n").split("\n")
    (tmp_path / "extra.bvh").write_text("\n".join(lines + lines[-3:]) + "\n")
    document["capture"]["path"] = "extra.bvh"
    path = tmp_path / "extra.smproj"
    path.write_text(json.dumps(document))
    report = pipeline.generate(pipeline.project_from_input(path)).report
    assert any("3 motion lines after" in n for n in report["capture_notes"])
    assert main(["generate", str(path), "-o", str(tmp_path / "x.csv"),
                 "--allow-faults"]) == 0
    assert "note: " in capsys.readouterr().err
