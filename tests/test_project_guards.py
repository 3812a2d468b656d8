"""Project documents a person or a script got wrong, refused at load in words (found
by an adversarial campaign, 2026-12-24): numbers no float holds, a robot file beside
the project, an export rate or a style blend out of range, a save over the project's
own capture. Figures asserted: the message names the field; nothing is written."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from stylemotion.errors import StylemotionError
from stylemotion.project import load_project, new_project, save_project

ROOT = Path(__file__).resolve().parents[1]
SAMPLE_BVH = ROOT / "resources" / "samples" / "folk_dance.bvh"


def _document(folder: Path, name: str = "p", **changes) -> Path:
    doc = new_project(SAMPLE_BVH).to_dict(base_dir=folder)
    doc.update(changes)
    path = folder / f"{name}.smproj"
    path.write_text(json.dumps(doc))
    return path


def test_a_number_too_large_for_a_float_is_a_field_error(tmp_path):
    # json reads a 401-digit integer as a Python int; float() of it overflowed
    huge = "1" + "0" * 400
    path = _document(tmp_path)
    path.write_text(path.read_text().replace('"tempo": 1.0', f'"tempo": {huge}'))
    with pytest.raises(StylemotionError, match=r"^.*tempo must be a tempo ratio"):
        load_project(path)
    doc = json.loads(_document(tmp_path).read_text())
    doc["keyposes"] = [{"time_s": 0.5, "source": "manual", "locked": False}]
    path.write_text(json.dumps(doc).replace('"time_s": 0.5', f'"time_s": {huge}'))
    with pytest.raises(StylemotionError, match=r"keyposes\[0\]"):
        load_project(path)


def test_batch_exports_the_good_project_beside_one_with_a_huge_number(tmp_path):
    ok = _document(tmp_path, "good")
    bad = _document(tmp_path, "bad")
    bad.write_text(bad.read_text().replace('"tempo": 1.0', '"tempo": 1' + "0" * 400))
    out = tmp_path / "out"
    run = subprocess.run([sys.executable, "-m", "stylemotion", "batch", str(ok), str(bad),
                          "-o", str(out), "--jobs", "1"], capture_output=True, text=True,
                         cwd=ROOT, timeout=600)
    assert "Traceback" not in run.stderr, run.stderr[-2000:]
    assert run.returncode != 0              # one project failed, and says so
    assert "tempo must be" in run.stdout + run.stderr
    assert list(out.glob("good/talos/*.csv")), (run.stdout, run.stderr)
    assert not list(out.glob("bad/**/*.csv"))


def test_a_robot_file_in_a_project_is_relative_to_the_project_file(tmp_path):
    folder = tmp_path / "show"
    folder.mkdir()
    path = _document(folder, robot="robots/my_talos.toml")
    project = load_project(path)
    assert Path(project.robot) == folder / "robots" / "my_talos.toml"
    saved = save_project(project, folder / "again.smproj")
    assert json.loads(saved.read_text())["robot"] == "robots/my_talos.toml"
    assert load_project(path).robot == project.robot        # whatever the working folder
    assert load_project(_document(folder, robot="g1")).robot == "g1"


@pytest.mark.parametrize("change,field", [
    ({"export_presets": [{"name": "hi", "formats": ["csv"], "rate_hz": 1e9}]},
     r"export_presets\[0\]\.rate_hz must be a frame rate in Hz of at most 2000"),
    ({"export_presets": [{"name": "lo", "formats": ["csv"], "rate_hz": 1e-6}]},
     r"export_presets\[0\]\.rate_hz must be a frame rate in Hz of at least 1"),
    ({"styles": {"files": [], "lambda_ring": None, "lambda_limits": None,
                 "weights": {"style_blend": 5}}},
     r"styles\.weights\.style_blend must be a blend from 0 .* of at most 1")])
def test_values_a_later_stage_would_refuse_are_refused_at_load(tmp_path, change, field):
    with pytest.raises(StylemotionError, match=field):
        load_project(_document(tmp_path, **change))


def test_a_project_is_never_saved_over_its_own_capture(tmp_path):
    capture = tmp_path / "dance.bvh"
    capture.write_bytes(SAMPLE_BVH.read_bytes())
    with pytest.raises(StylemotionError, match="over a file it reads"):
        save_project(new_project(capture), capture)
    assert capture.read_bytes() == SAMPLE_BVH.read_bytes()


def test_a_tempo_map_that_starts_after_keypose_0_plays_the_projects_tempo_until_it():
    # a map whose first row is keypose 2 (the app lets one delete row 0) played its
    # first row's tempo from the start, without a word
    from stylemotion import pipeline
    from stylemotion.project import TempoSegment
    project = load_project(ROOT / "projects" / "folk_dance.smproj")
    project.tempo, project.tempo_map = 0.9, [TempoSegment(2, 1.2)]
    assert project.tempo_spec() == [(0, 0.9), (2, 1.2)]
    report = pipeline.generate(project, robot="talos").report
    assert report["tempo"] == [[0.0, 0.9], [2.0, 1.2]]
    kp_src, kp_out = report["keyposes_source_s"], report["keyposes_output_s"]
    assert kp_out[1] == pytest.approx(kp_src[1] / 0.9, abs=1 / 120)
    project.tempo_map = [TempoSegment(0, 1.1), TempoSegment(2, 1.2)]
    assert project.tempo_spec() == [(0, 1.1), (2, 1.2)]
