"""Motion CSV files as other tools write them, and the commands that read them (render,
simulate): rates at the bounds, times rounded to the millisecond, a time column that
starts later than 0 s, a base in millimetres, .webm videos, outputs checked before
rendering, the planned ZMP of the plan the simulation plays."""
from __future__ import annotations

import numpy as np
import pytest

from stylemotion.errors import StylemotionError
from stylemotion.export import read_csv, write_csv
from stylemotion.export.csv_motion import BASE_COLUMNS
from stylemotion.motion import RobotMotion


def _motion(n: int, rate_hz: float, names=("a", "b")) -> RobotMotion:
    """A small motion: the base 1.05 m high swaying 2 cm, joints moving slowly."""
    t = np.arange(n) / rate_hz
    base = np.column_stack([0.02 * np.sin(t), np.zeros(n), np.full(n, 1.05)])
    q = np.column_stack([0.1 * np.sin(t + k) for k in range(len(names))])
    return RobotMotion(rate_hz=rate_hz, base_pos=base, base_quat=np.tile([1.0, 0, 0, 0], (n, 1)),
                       joint_names=names, q=q)


def _write_table(path, times, motion: RobotMotion, time_format="%.9f"):
    """A motion CSV with the given time column, written as another tool would."""
    table = np.column_stack([times, motion.base_pos, motion.base_quat, motion.q])
    header = ",".join(BASE_COLUMNS + motion.joint_names)
    np.savetxt(path, table, delimiter=",", header=header, comments="",
               fmt=[time_format] + ["%.9g"] * (table.shape[1] - 1))
    return path


# ------------------------------------------------------------------ bug12: rate bounds


def test_motions_at_1_hz_and_2000_hz_read_back_at_their_rate(tmp_path):
    # the fitted rate (0.9999999999999998 Hz through 3 frames at 1 Hz) was compared with
    # the bounds unrounded: 288 of 796 valid files were refused as "1 frames per second,
    # outside 1-2000 Hz"
    refused = []
    for rate, lengths in ((1.0, range(2, 60)), (2000.0, range(2, 200))):
        for n in lengths:
            path = write_csv(_motion(n, rate), tmp_path / "m.csv")
            try:
                back = read_csv(path)
            except StylemotionError as error:
                refused.append((rate, n, str(error)))
                continue
            assert back.rate_hz == rate and back.n_frames == n
    assert refused == []
    # outside the bounds is still refused
    for rate in (0.5, 2040.0):
        path = _write_table(tmp_path / "out.csv", np.arange(20) / rate, _motion(20, 100.0))
        with pytest.raises(StylemotionError, match="frames per second, outside 1-2000 Hz"):
            read_csv(path)


# ------------------------------------------------------- bug10: millisecond rounding


@pytest.mark.parametrize("rate", [240, 400, 480, 600])
def test_times_rounded_to_the_millisecond_read_at_high_rates(tmp_path, rate):
    # ms rounding is 0.12 (240 Hz) .. 0.3 (600 Hz) of a frame, over the 0.1-frame
    # jitter: 240/400/480 Hz files written with 3 decimals were refused as "not evenly
    # spaced (a dropped or repeated frame?)"
    for n in (3, 8, 31, 97, 2 * rate):
        motion = _motion(n, rate)
        times = np.round(np.arange(n) / rate, 3)
        back = read_csv(_write_table(tmp_path / "ms.csv", times, motion, "%.3f"))
        assert back.n_frames == n
        if n >= 97:        # the grid of a few frames fits other rates as well
            assert back.rate_hz == rate
        assert np.abs(back.q - motion.q).max() < 1e-8


@pytest.mark.parametrize("rate", [120, 240, 480, 1000])
def test_a_dropped_frame_is_still_refused_with_rounded_times(tmp_path, rate):
    n = 2 * rate
    motion = _motion(n + 1, rate)
    keep = np.delete(np.arange(n + 1), n // 2)          # the middle frame dropped
    one = RobotMotion(rate, motion.base_pos[keep], motion.base_quat[keep],
                      motion.joint_names, motion.q[keep])
    for fmt, times in (("%.3f", np.round(keep / rate, 3)), ("%.9f", keep / rate)):
        path = _write_table(tmp_path / "dropped.csv", times, one, fmt)
        with pytest.raises(StylemotionError, match="not evenly spaced.*dropped"):
            read_csv(path)


def test_times_not_rounded_keep_the_tenth_of_a_frame_jitter(tmp_path):
    # the half millisecond is allowed to a column written to the millisecond only
    rate, n = 480, 200
    times = np.arange(n) / rate
    times[100] += 0.15 / rate                           # 0.31 ms, not a whole ms
    with pytest.raises(StylemotionError, match="line 102.*not evenly spaced"):
        read_csv(_write_table(tmp_path / "jitter.csv", times, _motion(n, rate)))


# ------------------------------------------------------- bug07: base in mm or cm


def test_a_base_in_millimetres_or_centimetres_is_refused(tmp_path):
    motion = _motion(240, 120.0)
    assert read_csv(write_csv(motion, tmp_path / "m.csv")).base_pos[0, 2] == pytest.approx(1.05)
    for scale, height in ((1000.0, "1050"), (100.0, "105")):
        scaled = RobotMotion(120.0, motion.base_pos * scale, motion.base_quat,
                             motion.joint_names, motion.q)
        with pytest.raises(StylemotionError, match=f"line 2.*looks like millimetres or "
                                                   f"centimetres, not metres: base_z is {height}"):
            read_csv(write_csv(scaled, tmp_path / "mm.csv"))
    # a base whose height is plausible but which moves 1.2 m a frame (144 m/s) all along
    fast = motion.base_pos.copy()
    fast[:, 0] = np.arange(240) * 1.2
    with pytest.raises(StylemotionError, match="millimetres or centimetres.*faster than 20 m/s"):
        read_csv(write_csv(RobotMotion(120.0, fast, motion.base_quat, motion.joint_names,
                                       motion.q), tmp_path / "fast.csv"))
    # one glitch frame (a retargeted capture's 16 m/s) is not a unit
    glitch = motion.base_pos.copy()
    glitch[100:, 0] += 0.5                              # 60 m/s for one frame
    read_csv(write_csv(RobotMotion(120.0, glitch, motion.base_quat, motion.joint_names,
                                   motion.q), tmp_path / "glitch.csv"))


def test_simulate_and_render_refuse_a_base_in_millimetres_with_exit_2(tmp_path, capsys):
    # simulate played it: "FELL", a 21 km foot slip, exit 1; render wrote a picture
    from stylemotion.cli import main
    from stylemotion.robot import load_robot

    talos = load_robot("talos")
    n = 24
    motion = RobotMotion(120.0, np.tile([0.0, 0.0, 1053.0], (n, 1)),
                         np.tile([1.0, 0, 0, 0], (n, 1)), talos.joint_names,
                         np.zeros((n, talos.n_joints)))
    csv = write_csv(motion, tmp_path / "mm.csv")
    capsys.readouterr()
    assert main(["simulate", str(csv), "--robot", "talos"]) == 2
    assert "looks like millimetres or centimetres" in capsys.readouterr().err
    assert main(["render", str(csv), "--robot", "talos", "-o", str(tmp_path / "x.png")]) == 2
    assert not (tmp_path / "x.png").exists()


# ------------------------------------------------------- bug06: time origin kept


def test_a_time_column_starting_later_than_0_keeps_its_origin(tmp_path):
    motion = _motion(600, 120.0)
    times = 100.0 + np.arange(600) / 120.0
    back = read_csv(_write_table(tmp_path / "cut.csv", times, motion))
    assert back.rate_hz == 120.0 and back.duration_s == pytest.approx(599 / 120)
    assert back.metadata["time_offset_s"] == 100.0
    # written again, the file's times come back (they were written from 0)
    again = np.loadtxt(write_csv(back, tmp_path / "again.csv"), delimiter=",", skiprows=1)
    assert np.abs(again[:, 0] - times).max() < 1e-9
    assert "time_offset_s" not in read_csv(write_csv(motion, tmp_path / "zero.csv")).metadata


@pytest.fixture(scope="module")
def talos():
    from stylemotion.robot import load_robot
    return load_robot("talos")


@pytest.fixture(scope="module")
def sway(talos):
    from stylemotion.sim import probes
    return probes.sway(talos, duration_s=1.5, amplitude_m=0.03, period_s=1.0)


def test_render_takes_the_files_times(tmp_path, talos, sway, capsys):
    # --time 101 on a file listing 100 .. 101.5 s was refused as outside "0 .. 1.5",
    # and --time 1 rendered the file's 101 s without a word
    import imageio.v3 as iio

    from stylemotion.cli import main

    cut = _write_table(tmp_path / "cut.csv", 100.0 + np.arange(sway.n_frames) / sway.rate_hz,
                       sway)
    zero = write_csv(sway, tmp_path / "zero.csv")
    args = ["--robot", "talos", "--size", "96x64"]
    capsys.readouterr()
    assert main(["render", str(cut), "--time", "100.75", "-o", str(tmp_path / "a.png"),
                 *args]) == 0
    assert "starts at 100.000 s" in capsys.readouterr().err
    assert main(["render", str(zero), "--time", "0.75", "-o", str(tmp_path / "b.png"),
                 *args]) == 0
    assert main(["render", str(zero), "--time", "0", "-o", str(tmp_path / "c.png"),
                 *args]) == 0
    a, b, c = (iio.imread(tmp_path / f"{k}.png") for k in "abc")
    assert np.array_equal(a, b) and not np.array_equal(b, c)
    # the default still is the file's first frame
    assert main(["render", str(cut), "-o", str(tmp_path / "d.png"), *args]) == 0
    assert np.array_equal(iio.imread(tmp_path / "d.png"), c)
    capsys.readouterr()
    assert main(["render", str(cut), "--time", "0.75", "-o", str(tmp_path / "e.png"),
                 *args]) == 2
    assert "100.000 .. 101.500" in capsys.readouterr().err
    assert not (tmp_path / "e.png").exists()
    # a video between two of the file's times: 100.5 .. 101.0 at 10 fps is 6 frames
    import imageio.v2 as imageio
    assert main(["render", str(cut), "--video", str(tmp_path / "v.mp4"), "--start", "100.5",
                 "--end", "101", "--fps", "10", *args]) == 0
    with imageio.get_reader(tmp_path / "v.mp4") as reader:
        assert reader.count_frames() == 6
    assert main(["render", str(cut), "--video", str(tmp_path / "w.gif"), "--start", "0.5",
                 *args]) == 2


def test_simulate_says_the_files_time_offset(tmp_path, sway, capsys):
    import json

    from stylemotion.cli import main

    cut = _write_table(tmp_path / "cut.csv", 100.0 + np.arange(sway.n_frames) / sway.rate_hz,
                       sway)
    capsys.readouterr()
    assert main(["simulate", str(cut), "--robot", "talos", "--report",
                 str(tmp_path / "r.json")]) == 0
    assert "starts at 100.000 s" in capsys.readouterr().err
    report = json.loads((tmp_path / "r.json").read_text())
    assert report["time_offset_s"] == 100.0 and report["duration_s"] == pytest.approx(1.5)


# -------------------------------------------- bug14: outputs checked before rendering


def test_render_checks_the_still_before_it_writes_the_video(tmp_path, talos, sway, capsys):
    # the video was rendered and written, then -o still.jpg was refused (exit 2)
    from stylemotion.cli import main

    csv = write_csv(sway, tmp_path / "m.csv")
    video = tmp_path / "out.mp4"
    common = ["render", str(csv), "--robot", "talos", "--size", "96x64", "--video", str(video)]
    assert main([*common, "-o", str(tmp_path / "still.jpg")]) == 2
    assert "give -o a .png name" in capsys.readouterr().err
    assert main([*common, "-o", str(tmp_path / "still.png"), "--time", "9"]) == 2
    assert "--time 9 is a time outside the motion" in capsys.readouterr().err
    assert main([*common, "-o", str(video)]) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.csv"]


# ---------------------------------------------------------------- bug11: WebM


def test_a_webm_video_is_vp9_and_an_encoder_failure_is_a_clear_error(tmp_path, talos, sway,
                                                                      monkeypatch):
    # libx264 into WebM: a BrokenPipeError traceback, exit 1
    import imageio.v2 as imageio

    from stylemotion.sim import render

    path = render.render_video(sway, talos, tmp_path / "clip.webm", fps=10, end_s=0.5,
                               size=(96, 64))
    with imageio.get_reader(path) as reader:
        assert reader.count_frames() == 6
        assert reader.get_data(0).shape == (64, 96, 3)
        assert reader.get_meta_data()["codec"] == "vp9"
    monkeypatch.setitem(render._VIDEO_CODECS, ".webm", "libx264")
    with pytest.raises(StylemotionError, match="video encoder .*libx264.* failed.*nothing was"):
        render.render_video(sway, talos, tmp_path / "bad.webm", fps=10, end_s=0.3,
                            size=(96, 64))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.webm"]


def test_a_video_the_encoder_gave_up_on_silently_is_not_moved_into_place(tmp_path, talos,
                                                                          sway, monkeypatch):
    # imageio's ffmpeg writer ignores ffmpeg's exit status: where every frame fits in
    # the pipe before ffmpeg gives up (a slow start on a busy machine), a refused stream
    # left ffmpeg's 262-byte stub and no error, and the stub became the video (the test
    # above then saw no error, once, with the suite and a benchmark sharing two cores)
    import imageio.v2 as imageio

    from stylemotion.sim import render

    class SilentFailure:
        def __init__(self, path, **kwargs):
            self.path = path

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            with open(self.path, "wb") as handle:
                handle.write(bytes(262))
            return False

        def append_data(self, image):
            pass
    monkeypatch.setattr(imageio, "get_writer", SilentFailure)
    with pytest.raises(StylemotionError, match="video encoder .* failed.*nothing was"):
        render.render_video(sway, talos, tmp_path / "clip.mp4", fps=10, end_s=0.3,
                            size=(96, 64))
    assert list(tmp_path.iterdir()) == []


# ------------------------------------------- bug05: planned ZMP of the shifted plan


def test_zmp_error_does_not_depend_on_the_files_base_height(talos, sway):
    # the rollout lowers the plan onto the floor but took the planned ZMP from the
    # unshifted motion: a base_z 0.3 m off changed the ZMP RMS error (28.4 -> 33.8 mm
    # on the sample), 5 m off 234 mm more, the simulation being the same
    from stylemotion.sim import rollout

    reports = {}
    for dz in (0.0, -0.4, 2.0):
        base = sway.base_pos.copy()
        base[:, 2] += dz
        moved = RobotMotion(sway.rate_hz, base, sway.base_quat, sway.joint_names, sway.q)
        reports[dz] = rollout(moved, talos)
    ref = reports[0.0]
    for dz in (-0.4, 2.0):
        assert np.nanmax(np.abs(reports[dz].zmp_planned - ref.zmp_planned)) < 1e-6
        assert abs(reports[dz].zmp_rms_error_m - ref.zmp_rms_error_m) < 1e-4
