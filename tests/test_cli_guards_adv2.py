"""CLI guards from the adversarial campaign adv2: `beats synth` had no bound on its
duration or sample rate (16 GiB asked for; --sr 0 a traceback), `render --start/--end`
NaN or inf failed in numpy, and a .csv beat list in one row, with semicolons or with
decimal commas was misread. Each refused with exit 2 and one line, nothing written."""
from __future__ import annotations

import numpy as np
import pytest

from stylemotion import beats as beats_mod
from stylemotion.cli import main


@pytest.fixture
def no_synth(monkeypatch):
    """The synthesiser replaced by a tripwire: a guard must refuse before any sample is
    allocated (the old code went on to ask for 16 GiB)."""
    def tripwire(*args, **kwargs):
        raise AssertionError("synth_clicks ran")
    monkeypatch.setattr(beats_mod, "synth_clicks", tripwire)


@pytest.mark.parametrize("options, message", [
    (["--duration", "100000"], "--duration must be a number of seconds in (0, 3600]"),
    (["--duration", "inf"], "--duration must be a number of seconds in (0, 3600]"),
    (["--duration", "nan"], "--duration must be a number of seconds in (0, 3600]"),
    (["--duration", "10", "--sr", "2000000000"], "--sr must be a sample rate from 8000 to 192000"),
    (["--duration", "10", "--sr", "0"], "--sr must be a sample rate from 8000 to 192000"),
    (["--duration", "10", "--sr=-1"], "--sr must be a sample rate from 8000 to 192000"),
    (["--duration", "3600", "--sr", "192000"], "more audio than an hour at 48000 Hz"),
])
def test_beats_synth_is_bounded(options, message, no_synth, tmp_path, capsys):
    out = tmp_path / "s.wav"
    assert main(["beats", "synth", str(out), "--tempo-map", "0:100", *options]) == 2
    err = capsys.readouterr().err
    assert err.startswith("stylemotion: error: beats synth: ") and message in err, err
    assert err.count("\n") == 1
    assert not list(tmp_path.iterdir())


def test_beats_synth_inside_the_bounds_still_writes(tmp_path, capsys):
    out = tmp_path / "s.wav"
    assert main(["beats", "synth", str(out), "--tempo-map", "0:120", "--duration", "3",
                 "--sr", "8000"]) == 0
    import soundfile as sf
    info = sf.info(str(out))
    assert info.samplerate == 8000 and info.frames == 3 * 8000


@pytest.fixture(scope="module")
def motion_csv(tmp_path_factory):
    from stylemotion.export import write_csv
    from stylemotion.motion import RobotMotion
    from stylemotion.robot import load_robot
    robot = load_robot("talos")
    n = 121                                      # 1.000 s at 120 Hz
    motion = RobotMotion(rate_hz=120.0, base_pos=np.tile([0, 0, 1.0], (n, 1)),
                         base_quat=np.tile([1.0, 0, 0, 0], (n, 1)),
                         joint_names=robot.joint_names, q=np.tile(robot.default_q, (n, 1)))
    return write_csv(motion, tmp_path_factory.mktemp("render") / "m.csv")


@pytest.mark.parametrize("options, message", [
    # NaN: "arange: cannot compute length"; inf: "Maximum allowed size exceeded"
    (["--end", "nan"], "--end nan is a time outside the motion: the motion lasts 1.000 s"),
    (["--end", "inf"], "--end inf is a time outside the motion"),
    (["--start", "nan"], "--start nan is a time outside the motion"),
    (["--start=-inf"], "--start -inf is a time outside the motion"),
    (["--end", "1e9"], "--end 1e+09 is a time outside the motion"),
    (["--start=-0.5"], "--start -0.5 is a time outside the motion"),
    (["--start", "0.8", "--end", "0.5"], "--start (0.8 s) must come before --end (0.5 s)"),
    (["--start", "0.5", "--end", "0.5"], "--start (0.5 s) must come before --end (0.5 s)"),
    (["--start", "1.0"], "--start (1 s) must come before the end (1.000 s)"),
])
def test_render_start_and_end_inside_the_motion(options, message, motion_csv, tmp_path, capsys):
    video = tmp_path / "v.mp4"
    assert main(["render", str(motion_csv), "--robot", "talos", "--video", str(video),
                 "--size", "64x48", *options]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1, err
    assert not list(tmp_path.iterdir())


def test_render_a_span_inside_the_motion_still_writes(motion_csv, tmp_path):
    video = tmp_path / "v.mp4"
    assert main(["render", str(motion_csv), "--robot", "talos", "--video", str(video),
                 "--size", "32x24", "--fps", "10", "--start", "0.5", "--end", "1.0"]) == 0
    import imageio.v2 as imageio
    with imageio.get_reader(video) as reader:
        assert reader.count_frames() == 6       # 0.5, 0.6, ..., 1.0 s


@pytest.mark.parametrize("name, text, times", [
    # one row: was "only one beat time" (the same text in a .txt was fine)
    ("row.csv", "0.3,0.9,1.5,2.1,2.7\n", [0.3, 0.9, 1.5, 2.1, 2.7]),
    # semicolons: was "the beat list is empty"
    ("semi.csv", "0.3;0.9;1.5;2.1\n", [0.3, 0.9, 1.5, 2.1]),
    ("semi_col.csv", "time_s;strength\n0.3;1\n0.9;1\n1.5;0.5\n", [0.3, 0.9, 1.5]),
    ("tabs.csv", "0.3\t0.9\t1.5\n", [0.3, 0.9, 1.5]),
    ("spaces.csv", "0.3 0.9  1.5\n", [0.3, 0.9, 1.5]),
    ("spaced.csv", "0.3, 0.9, 1.5,\n", [0.3, 0.9, 1.5]),
    ("column.csv", "0.3\n0.9\n1.5\n", [0.3, 0.9, 1.5]),
    ("header.csv", "time_s,strength\n0.3,1\n0.9,1\n1.5,1\n2.1,1\n", [0.3, 0.9, 1.5, 2.1]),
    ("whole.csv", "time_s,strength\n1,1\n2,1\n3,1\n", [1.0, 2.0, 3.0]),
    ("semi.txt", "0.3;0.9;1.5\n", [0.3, 0.9, 1.5]),
])
def test_a_beat_list_in_one_row_or_one_column(name, text, times, tmp_path, capsys):
    import json
    path = tmp_path / name
    path.write_text(text)
    assert main(["beats", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["times_s"] == pytest.approx(times)


@pytest.mark.parametrize("name, text, message", [
    # read as 0, 3, 0, 9 s: "beat 2 (0 s) does not come after beat 1 (0 s)"
    ("eu.csv", "0,3\n0,9\n1,5\n2,1\n",
     "row 1: '0,3' looks like 0.3 s written with a decimal comma: decimals must use a point"),
    ("eu.txt", "0,3\n0,9\n1,5\n2,1\n",
     "line 1: '0,3' looks like 0.3 s written with a decimal comma: decimals must use a point"),
    ("eu_one.csv", "0,3\n", "row 1: '0,3' looks like 0.3 s written with a decimal comma: "
                            "decimals must use a point (two times in a row: '0, 3')"),
    ("eu_header.csv", "time\n0,3\n0,9\n1,5\n", "row 2: '0,3' looks like 0.3 s"),
    ("eu_semi.csv", "0,3;0,9;1,5\n", "row 1: '0,3' has a decimal comma; decimals must use a "
                                     "point (0.3)"),
    ("eu_semi_col.csv", "time_s;strength\n0,3;1\n0,9;1\n", "row 2: '0,3' has a decimal comma"),
    ("eu_semi.txt", "0,3;0,9;1,5\n", "line 1: '0,3' has a decimal comma"),
    ("eu_spaces.txt", "0,3 0,9 1,5\n", "line 1: '0,3' has a decimal comma"),
    ("eu_tab.txt", "0,3\t0,3\tbeat\n0,9\t0,9\tbeat\n", "line 1: '0,3' has a decimal comma"),
])
def test_a_decimal_comma_is_said(name, text, message, tmp_path, capsys):
    path = tmp_path / name
    path.write_text(text)
    assert main(["beats", str(path)]) == 2
    err = capsys.readouterr().err
    assert f"{path} (beat list): {message}" in err and err.count("\n") == 1, err


def test_analyse_reads_a_one_row_csv_as_its_txt_twin(tmp_path):
    from stylemotion.beats import from_list
    (tmp_path / "b.csv").write_text("0.3,0.9,1.5,2.1,2.7\n")
    (tmp_path / "b.txt").write_text("0.3,0.9,1.5,2.1,2.7\n")
    assert np.array_equal(from_list(tmp_path / "b.csv").times_s,
                          from_list(tmp_path / "b.txt").times_s)
