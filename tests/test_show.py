"""The live show from the command line (stylemotion show) and its tempo sources."""
from __future__ import annotations

import io
import json
import subprocess
import sys

import numpy as np
import pytest

from stylemotion.export.csv_motion import read_csv
from stylemotion.temporal.tempo_sources import (LineTempo, MidiClockTempo,
                                                parse_tempo_line)

from conftest import online_sample_project


def test_tempo_lines_give_ratios_and_explain_what_they_cannot_read():
    assert parse_tempo_line("1.05\n", 100.0) == 1.05
    assert parse_tempo_line("bpm 126", 100.0) == pytest.approx(1.26, abs=1e-12)
    assert parse_tempo_line("  126 BPM  # the band sped up", 105.0) == pytest.approx(1.2)
    assert parse_tempo_line("84bpm", 105.0) == pytest.approx(0.8)
    assert parse_tempo_line("# count-in", 100.0) is None
    assert parse_tempo_line("   \n", 100.0) is None
    for line, words in (("fast", "not a tempo"), ("nan", "finite"), ("50", "outside"),
                        ("1.0 1.2", "one tempo ratio"), ("bpm", "bpm 126"),
                        ("bpm -3", "positive"), ("bpm 2000", "outside")):
        with pytest.raises(ValueError, match=words):
            parse_tempo_line(line, 100.0)
    with pytest.raises(ValueError, match="no beat grid"):
        parse_tempo_line("bpm 120", None)
    errors = io.StringIO()
    source = LineTempo(io.StringIO("1.1\nfaster\nbpm 90\n"), capture_bpm=100.0, errors=errors)
    source.start().ended.wait(5)
    assert [source.get_nowait(), source.get_nowait()] == [1.1, 0.9]
    assert source.queue.empty() and source.rejected == 1
    assert "tempo line 2 ignored: 'faster'" in errors.getvalue()


class _Tick:
    def __init__(self, kind):
        self.type = kind


def _clock(source, bpm, beats, t0, jitter=0.0, rng=None):
    dt = 60.0 / (bpm * 24)
    t = t0
    for _ in range(int(beats * 24)):
        t += dt
        source.on_message(_Tick("clock"), t + (rng.uniform(-jitter, jitter) if jitter else 0))
    return t


def test_a_midi_clock_gives_the_tempo_once_a_beat():
    source = MidiClockTempo(capture_bpm=100.0)
    t = _clock(source, 120.0, 4.0, 0.0)
    ratios = [source.get_nowait() for _ in range(source.queue.qsize())]
    # the first beat of ticks has only 23 intervals: updates from the second beat on
    assert len(ratios) == 3 and np.allclose(ratios, 1.2, atol=1e-9)
    t = _clock(source, 150.0, 3.0, t)
    ratios = [source.get_nowait() for _ in range(source.queue.qsize())]
    # the beat that straddles the change reads between the two tempi, then 150 BPM
    assert len(ratios) == 3 and 1.2 < ratios[0] < 1.5 and np.allclose(ratios[1:], 1.5)
    # stopped and started again 10 s later: no interval spans the pause
    source.on_message(_Tick("stop"))
    source.on_message(_Tick("clock"), t + 1.0)       # ignored while stopped
    source.on_message(_Tick("start"))
    _clock(source, 150.0, 2.0, t + 10.0)
    ratios = [source.get_nowait() for _ in range(source.queue.qsize())]
    assert len(ratios) == 1 and ratios[0] == pytest.approx(1.5, abs=1e-9)
    # a clock's jitter (1 ms per tick at 120 BPM) averages out over a beat
    source = MidiClockTempo(capture_bpm=120.0)
    _clock(source, 120.0, 6.0, 0.0, jitter=0.001, rng=np.random.default_rng(0))
    ratios = [source.get_nowait() for _ in range(source.queue.qsize())]
    assert len(ratios) == 5 and np.abs(np.array(ratios) - 1.0).max() < 0.01


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    return online_sample_project(tmp_path_factory.mktemp("show"), "talos").capture


def test_show_sends_each_segment_as_it_is_made_and_follows_the_tempo_lines(capture, tmp_path):
    # a real-time show of the 11.6 s sample: the test plays the stage controller, sending
    # a faster tempo as soon as the third segment is announced
    seg_dir, out, rep = tmp_path / "segments", tmp_path / "show.csv", tmp_path / "show.json"
    cmd = [sys.executable, "-m", "stylemotion", "show", str(capture), "--robot", "talos",
           "--tempo", "1.0", "--lead", "0.3", "--segments", str(seg_dir),
           "-o", str(out), "--report", str(rep)]
    proc = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    records = []
    for line in proc.stdout:
        records.append(json.loads(line))
        if len(records) == 3:
            proc.stdin.write("oops\n1.2\n")
            proc.stdin.flush()
            proc.stdin.close()
    err = proc.stderr.read()
    assert proc.wait(timeout=120) == 0, err
    assert "tempo line 1 ignored: 'oops'" in err
    tempi = [r["tempo"] for r in records]
    first_fast = tempi.index(1.2)
    # the update reached the show during the third segment: from the next decision on
    # (one later on a busy machine), 1.2 to the end
    assert first_fast in (3, 4) and set(tempi[:first_fast]) == {1.0}
    assert set(tempi[first_fast:]) == {1.2}
    report = json.loads(rep.read_text())
    assert report["segments_sent"] == len(records) == len(report["segments"])
    assert [s["tempo"] for s in report["segments"]] == tempi
    whole = read_csv(out)
    for r in records:
        seg = read_csv(r["file"])
        assert seg.n_frames == r["n_frames"]
        np.testing.assert_allclose(seg.q, whole.q[r["first_frame"]:r["first_frame"]
                                                   + r["n_frames"]], atol=2e-8)
    assert records[-1]["end_s"] == pytest.approx(whole.duration_s, abs=1 / whole.rate_hz)
    assert report["max_angle_ratio"] <= 0.8 + 1e-6 and report["max_velocity_ratio"] <= 0.65 + 1e-6


def test_show_refuses_what_it_cannot_do(capture, tmp_path):
    from stylemotion.cli import main
    out = tmp_path / "x.csv"
    assert main(["show", str(capture), "--lead", "-1", "-o", str(out)]) == 2
    assert main(["show", str(capture), "--tempo", "40", "--no-wait", "-o", str(out)]) == 2
    (tmp_path / "file").write_text("")
    assert main(["show", str(capture), "--segments", str(tmp_path / "file")]) == 2
    assert main(["show", str(capture), "--midi", "no such port", "-o", str(out)]) == 2
    assert not out.exists()


def test_show_checks_its_outputs_before_it_plays(capture, tmp_path):
    # -o over the project's capture replaced it; -o naming a segment file replaced that
    # segment; an unwritable -o was found after the whole show had played
    import shutil

    from stylemotion.cli import main
    from stylemotion.project import new_project, save_project
    take = tmp_path / "take.bvh"
    shutil.copy(capture, take)
    project = tmp_path / "take.smproj"
    save_project(new_project(take, robot="talos"), project)
    before = take.read_bytes()
    seg = tmp_path / "segments"
    assert main(["show", str(project), "--no-wait", "-o", str(take)]) == 2
    assert main(["show", str(project), "--no-wait", "--report", str(take)]) == 2
    assert main(["show", str(capture), "--no-wait", "--segments", str(seg),
                 "-o", str(seg / "segment_0000.csv")]) == 2
    (tmp_path / "a_folder").mkdir()
    assert main(["show", str(capture), "--no-wait", "--segments", str(seg),
                 "-o", str(tmp_path / "a_folder")]) == 2
    assert take.read_bytes() == before and not seg.exists()


def test_a_show_stopped_by_a_fault_reports_what_it_sent(capture, tmp_path):
    # at 4x TALOS's legs cannot keep inside the speed bound: the show stops before the
    # first segment that leaves it; the report lists what was sent, not the refused one
    from stylemotion.cli import main
    seg, rep = tmp_path / "segments", tmp_path / "show.json"
    assert main(["show", str(capture), "--robot", "talos", "--tempo", "4", "--no-wait",
                 "--segments", str(seg), "--report", str(rep)]) == 1
    report = json.loads(rep.read_text())
    files = sorted(seg.glob("segment_*.csv"))
    assert report["segments_sent"] == len(report["segments"]) == len(files) >= 1
    assert "not sent" in report["stopped"]
    assert report["max_velocity_ratio"] <= 0.65 + 1e-6 and not report["faults"]
