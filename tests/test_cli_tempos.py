"""`stylemotion tempos INPUT --robot R [--tempi ...] [--json]`: which tempos export, the
same answer `generate` gives at each."""
from __future__ import annotations

import json

import pytest

from conftest import BANDAI, need_shared
from stylemotion import pipeline
from stylemotion.cli import main
from stylemotion.samples import folk_dance


def _run(capsys, argv):
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture(scope="module")
def sample_bvh(tmp_path_factory):
    from stylemotion.capture.bvh_write import save_bvh
    path = tmp_path_factory.mktemp("tempos") / "folk.bvh"
    save_bvh(folk_dance(100, 2, 0).capture, path)
    return path


def test_the_sample_exports_at_each_tempo_with_generates_figures(sample_bvh, capsys):
    code, out, _ = _run(capsys, ["tempos", str(sample_bvh), "--robot", "g1",
                                 "--tempi", "0.8, 1.5,0.8", "--json"])
    assert code == 0
    data = json.loads(out)
    assert data["robot"] == "g1" and data["exports_at"] == [0.8, 1.5]
    assert [row["tempo"] for row in data["tempi"]] == [0.8, 1.5]      # a repeat tried once
    for row in data["tempi"]:
        report = pipeline.generate(pipeline.project_from_input(sample_bvh, robot="g1"),
                                   tempo=row["tempo"]).report
        assert row["exports"] and row["faults_remaining"] == 0 and row["fault_kinds"] == {}
        for key in ("max_angle_ratio", "max_velocity_ratio", "zmp_min_margin_m",
                    "min_leg_distance_m"):
            assert row[key] == report[key]
        assert row["max_angle_ratio"] <= 0.8 + 1e-6 and row["max_velocity_ratio"] <= 0.65 + 1e-6
    assert list(sample_bvh.parent.iterdir()) == [sample_bvh]            # nothing written


def test_a_walk_refused_at_the_performers_pace_exports_slower(tmp_path, capsys):
    # TALOS refuses walk_normal at 1.0 (its own swings are past the legs' speed); generate
    # says so and points to this command, which finds 0.8 clean
    path = need_shared(BANDAI / "dataset-1_walk_normal_001.bvh")
    code, _, err = _run(capsys, ["generate", str(path), "--robot", "talos", "--tempo", "1.0",
                                 "-o", str(tmp_path / "walk.csv")])
    assert code == 1 and "refusing to export" in err
    assert f"stylemotion tempos {path} --robot talos" in err
    assert not list(tmp_path.iterdir())
    code, out, _ = _run(capsys, ["tempos", str(path), "--robot", "talos",
                                 "--tempi", "1.0,0.8"])
    assert code == 0
    lines = out.splitlines()
    assert lines[0].startswith("tempo 1 ") and "refused:" in lines[0] and "zmp" in lines[0]
    assert lines[1].startswith("tempo 0.8 ") and " exports;" in lines[1]
    assert lines[-1].endswith("exports at tempo 0.8")
    code, out, err = _run(capsys, ["tempos", str(path), "--robot", "talos", "--tempi", "1"])
    assert code == 1 and "no tempo of these exports" in err


@pytest.mark.parametrize("argv, message", [
    (["--tempi", "0.8,abc"], "'abc' is not a number"),
    (["--tempi", "0.8,0"], "0 is not a positive tempo ratio"),
    (["--tempi", "-1"], "-1 is not a positive tempo ratio"),
    (["--tempi", "inf"], "inf is not a positive tempo ratio"),
    (["--tempi", ","], "at least one tempo ratio"),
    (["--robot", "nao"], "nao"),
])
def test_bad_input_is_a_clear_message_and_exit_status_2(sample_bvh, capsys, argv, message):
    code, out, err = _run(capsys, ["tempos", str(sample_bvh)] + argv)
    assert code == 2 and message in err and out == ""


def test_a_missing_capture_is_exit_status_2(tmp_path, capsys):
    code, _, err = _run(capsys, ["tempos", str(tmp_path / "none.bvh")])
    assert code == 2 and "none.bvh" in err
