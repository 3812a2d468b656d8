"""`stylemotion analyse CAPTURE [--bpm B --offset S | --beats FILE] --json`."""
from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import BANDAI_DANCE, need_shared
from stylemotion.cli import main
from stylemotion.samples import folk_dance

KEYS = {"tempo_bpm", "beats_s", "steps", "stands", "squats", "keyposes", "unsupported"}


@pytest.fixture(scope="module")
def sample_bvh(tmp_path_factory):
    from stylemotion.capture.bvh_write import save_bvh
    s = folk_dance(110, 2, 7)
    path = tmp_path_factory.mktemp("analyse") / "folk.bvh"
    save_bvh(s.capture, path)
    return s, path


def _run(capsys, argv):
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_json_with_tempo_and_offset(sample_bvh, capsys):
    s, path = sample_bvh
    code, out, _ = _run(capsys, ["analyse", str(path), "--bpm", "110", "--offset",
                                 str(s.truth.beat_offset_s), "--json"])
    assert code == 0
    data = json.loads(out)
    assert KEYS <= set(data)
    assert data["tempo_bpm"] == pytest.approx(110, abs=0.01)
    assert np.allclose(data["beats_s"][:5], s.truth.beats_s[:5], atol=1e-6)
    assert [x["foot"] for x in data["steps"]] == [x["foot"] for x in s.truth.steps]
    assert set(data["steps"][0]) >= {"foot", "start_s", "end_s", "stride_m", "height_m",
                                     "stylistic"}
    start = np.array([x["start_s"] for x in data["steps"]])
    assert np.abs(start - [x["start_s"] for x in s.truth.steps]).max() <= 2 / 120
    assert len(data["stands"]) == len(s.truth.stands)
    assert len(data["squats"]) == len(s.truth.squats)
    assert set(data["squats"][0]) >= {"time_s", "depth_m", "start_s", "end_s"}
    kt = np.array([k["time_s"] for k in data["keyposes"]])
    assert len(kt) == len(s.truth.keypose_times_s)
    assert np.abs(kt - s.truth.keypose_times_s).max() <= 2 / 120
    assert all(k["source"] == "detected" for k in data["keyposes"])
    assert data["unsupported"] == []


def test_beat_list_file_and_table(sample_bvh, tmp_path, capsys):
    s, path = sample_bvh
    beats = tmp_path / "beats.txt"
    beats.write_text("\n".join(f"{t:.6f}" for t in s.truth.beats_s))
    code, out, _ = _run(capsys, ["analyse", str(path), "--beats", str(beats), "--json"])
    assert code == 0
    data = json.loads(out)
    assert data["beats_source"] == "list"
    assert len(data["keyposes"]) == len(s.truth.keypose_times_s)
    code, out, _ = _run(capsys, ["analyse", str(path), "--beats", str(beats)])
    assert code == 0
    assert f"{len(s.truth.steps)} steps" in out and "SQUAT" in out


def test_bandai_tempo_from_motion(capsys):
    path = need_shared(BANDAI_DANCE)
    code, out, _ = _run(capsys, ["analyse", str(path), "--json"])
    assert code == 0
    data = json.loads(out)
    assert data["beats_source"] == "motion"
    assert 40 <= data["tempo_bpm"] <= 200
    assert data["unsupported"] and all(u["end_s"] >= u["start_s"] for u in data["unsupported"])
    assert any("floor" in u["reason"] for u in data["unsupported"])
    assert data["steps"] and data["keyposes"]


@pytest.mark.parametrize("argv, message", [
    (["--bpm", "100", "--beats", "x.txt"], "not both"),
    (["--offset", "0.5"], "--offset needs --bpm"),
    (["--bpm", "-3"], "tempo"),
])
def test_user_errors_exit_2(sample_bvh, capsys, argv, message):
    _, path = sample_bvh
    code, _, err = _run(capsys, ["analyse", str(path), *argv])
    assert code == 2
    assert message in err


def test_missing_capture_exit_2(tmp_path, capsys):
    code, _, err = _run(capsys, ["analyse", str(tmp_path / "nope.bvh")])
    assert code == 2 and "does not exist" in err


def test_plot_summary_for_the_app():
    from stylemotion import beats as B
    from stylemotion.tasks import analyse, summary
    s = folk_dance(100, 1, 3)
    seq = analyse(s.capture, B.from_tempo(100, s.truth.beat_offset_s, s.capture.duration_s))
    plot = summary(seq)
    tracks = {bar[0] for bar in plot["bars"]}
    assert {"legs", "waist", "arms", "left foot", "right foot"} <= tracks
    assert set(plot["tracks"]) >= tracks
    steps = [b for b in plot["bars"] if b[0] == "legs" and b[1].startswith("STEP")]
    assert len(steps) == len(s.truth.steps)
    assert all(b[2] <= b[3] for b in plot["bars"])
    assert [k[0] for k in plot["keyposes"]] == [k.time_s for k in seq.keyposes]
    json.dumps(seq.to_dict())       # the JSON form is plain data


def test_analyse_squats_match_truth():
    from stylemotion import beats as B
    from stylemotion.tasks import analyse
    s = folk_dance(70, 2, 9)
    seq = analyse(s.capture, B.from_tempo(70, s.truth.beat_offset_s, s.capture.duration_s))
    assert len(seq.squats) == len(s.truth.squats)
    for got, want in zip(seq.squats, s.truth.squats):
        assert abs(got.start_s - want["start_s"]) <= 2 / 120
        assert abs(got.end_s - want["end_s"]) <= 2 / 120
        assert abs(got.depth_m - want["depth_m"]) < 0.002
