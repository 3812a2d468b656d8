"""`stylemotion generate --audio` (issue 6): the music's tempo becomes a keypose tempo
map; on the sample project (100 BPM) with the project's own clicks at a known tempo,
the report's tempo is within 2 % of the truth, the exported CSV's keyposes land on the
frames the true tempo puts them on, and the joint band and speed bound hold on the CSV
read back. Also: the rule of stylemotion.temporal.music, and generate and live agree."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from stylemotion.beats import synth_clicks
from stylemotion.cli import main
from stylemotion.export.csv_motion import read_csv
from stylemotion.robot.limits import AngleLimit, SpeedLimit
from stylemotion.temporal.music import MusicTempo

PROJECT = Path(__file__).resolve().parents[1] / "projects" / "folk_dance.smproj"
CAPTURE_BPM = json.loads(PROJECT.read_text())["beats"]["tempo_bpm"]      # 100
# the music's true tempo (time_s, bpm); the change falls between two keyposes' times
CONSTANT = [(0.0, 1.2 * CAPTURE_BPM)]
CHANGING = [(0.0, 1.1 * CAPTURE_BPM), (7.9, 1.25 * CAPTURE_BPM)]


@pytest.fixture(scope="module")
def chor():
    from stylemotion import pipeline
    from stylemotion.temporal.online import choreography_of

    project = pipeline.project_from_input(PROJECT, robot="talos")
    return choreography_of(project)


def truth_plan(chor, truth_beats):
    """What the music's true beats call for (stylemotion.temporal.music.MusicTempo.align
    on them): the dance's start in the music, each keypose's music time, the tempi."""
    choreography, _ = chor
    music = MusicTempo("truth", CAPTURE_BPM, [(0.0, 60.0 / np.median(np.diff(truth_beats)))],
                       music_beats_s=tuple(truth_beats), grid_s=tuple(choreography.beats_s))
    plan = music.align(choreography.keyposes_s, choreography.duration_s)
    assert plan is not None
    return plan


def on_grid(chor):
    """The keyposes on the capture's beat grid (all the sample's)."""
    choreography, _ = chor
    grid = np.asarray(choreography.beats_s, float)
    src = np.sort(np.asarray(choreography.keyposes_s, float))
    return np.abs(src[:, None] - grid[None]).min(axis=1) <= 1.0 / choreography.rate_hz


def run_generate(folder, bpm_map, name, offset_s=None):
    audio = folder / f"{name}.wav"
    truth = synth_clicks(audio, bpm_map, 24.0, offset_s=offset_s)
    out, rep = folder / f"{name}.csv", folder / f"{name}.json"
    code = main(["generate", str(PROJECT), "--robot", "talos", "--audio", str(audio),
                 "-o", str(out), "--report", str(rep)])
    assert code == 0
    return audio, json.loads(rep.read_text()), read_csv(out), truth


@pytest.fixture(scope="module")
def constant(chor, tmp_path_factory):
    return run_generate(tmp_path_factory.mktemp("audio_const"), CONSTANT, "const")


@pytest.fixture(scope="module")
def changing(chor, tmp_path_factory):
    return run_generate(tmp_path_factory.mktemp("audio_change"), CHANGING, "change")


def check_timing_and_bounds(chor, report, back, truth):
    """Every keypose on the music beat its grid beat calls for, within 30 ms (and
    within a frame of where the true beats put it); the robot still until the dance's
    start; each keypose's posture on the CSV frame the true beats give it, as the
    dance generated at the true beats' tempi has it; band and speed bound on the CSV."""
    from stylemotion import pipeline

    choreography, robot = chor
    rate = back.rate_hz
    plan = truth_plan(chor, truth)
    times = np.array(plan.keypose_music_s)
    out = np.array(report["keyposes_output_s"])
    assert len(out) == len(times)
    miss = np.abs(out[on_grid(chor)][:, None] - truth[None]).min(axis=1)
    assert miss.max() <= 0.03, miss.round(4)
    assert np.abs(out - times).max() <= 1.0 / rate + 0.01, np.abs(out - times).max()
    lead = report["music_lead_in_frames"]
    assert abs(lead - plan.start_s * rate) <= 1.5
    assert np.abs(back.q[:lead] - back.q[0]).max() == 0.0
    project = pipeline.project_from_input(PROJECT, robot="talos")
    ref = pipeline.generate(project, tempo=plan.tempo_map())
    ref_frames = np.round(np.array(ref.report["keyposes_output_s"]) * rate).astype(int)
    frames = np.round(times * rate).astype(int)
    assert np.abs(ref_frames + int(round(plan.start_s * rate)) - frames).max() <= 1

    def error(offset):
        return np.sqrt(np.mean((back.q[frames + offset] - ref.motion.q[ref_frames]) ** 2,
                               axis=1))

    assert error(0).max() <= 0.01, error(0).round(4)
    offsets = list(range(-3, 4))
    mean = [float(error(o).mean()) for o in offsets]
    print(f"keypose posture RMS on the true frames: max {error(0).max():.5f} rad; mean by "
          f"frame offset {dict(zip(offsets, np.round(mean, 5)))}; beat miss max "
          f"{1000 * miss.max():.1f} ms")
    assert abs(offsets[int(np.argmin(mean))]) <= 1, dict(zip(offsets, np.round(mean, 5)))
    assert AngleLimit().ratio(back, robot).max() <= 0.8 + 1e-6
    assert SpeedLimit().ratio(back, robot).max() <= 0.65 + 1e-6


def test_constant_music_tempo_gives_one_tempo(chor, constant):
    audio, report, back, truth = constant
    assert report["audio"] == str(audio)
    assert report["capture_bpm"] == pytest.approx(CAPTURE_BPM, rel=0.02)
    assert len(report["music_tempo_map"]) == 1
    assert report["music_tempo_map"][0][1] == pytest.approx(CONSTANT[0][1], rel=0.02)
    assert isinstance(report["tempo"], float)
    assert report["tempo"] == pytest.approx(1.2, rel=0.02)
    check_timing_and_bounds(chor, report, back, truth)


def test_changing_music_tempo_gives_a_keypose_tempo_map(chor, changing):
    """110 -> 125 BPM at 7.9 s: each segment plays the tempo that takes it from its
    keypose's beat to the next one's, so the segments before the change play 1.1, those
    after it 1.25 and the one across it in between, and no keypose after the change is
    off the beat (with one tempo per keypose, taken at its time, the keyposes after
    the change were 100 ms off it)."""
    from stylemotion.temporal import segment_tempi

    choreography, _ = chor
    _, report, back, truth = changing
    tmap = report["tempo"]
    n_kp = len(report["keyposes_output_s"])
    tempi = segment_tempi(n_kp, [tuple(e) for e in tmap])
    # each segment j (1..n_kp - 1) from keypose j - 1 to j, in music time
    kp_music = np.array(report["keyposes_output_s"])
    change = CHANGING[1][0]
    before = [j for j in range(1, n_kp) if kp_music[j] <= change - 1e-3]
    after = [j for j in range(1, n_kp) if kp_music[j - 1] >= change + 1e-3]
    assert len(before) >= 3 and len(after) >= 3            # a real change mid-dance
    assert tempi[before] == pytest.approx(1.1, rel=0.02)
    assert tempi[after] == pytest.approx(1.25, rel=0.02)
    across = [j for j in range(1, n_kp) if j not in before and j not in after]
    for j in across:
        assert 1.1 * 0.98 <= tempi[j] <= 1.25 * 1.02
    music = report["music_tempo_map"]
    assert [b for _, b in music] == pytest.approx([110.0, 125.0], rel=0.02)
    assert abs(music[1][0] - CHANGING[1][0]) <= 60.0 / 125.0       # within one beat
    check_timing_and_bounds(chor, report, back, truth)


def test_live_and_generate_take_the_same_tempi_from_the_same_music(chor, changing, tmp_path):
    """live --audio (segment by segment) plays each segment at the tempo generate --audio
    gives it, and its segments start at generate's keypose times."""
    from stylemotion.temporal import segment_tempi

    audio, report, back, _ = changing
    out, rep = tmp_path / "live.csv", tmp_path / "live.json"
    assert main(["live", str(PROJECT), "--robot", "talos", "--audio", str(audio),
                 "-o", str(out), "--report", str(rep)]) == 0
    live = json.loads(rep.read_text())
    segs = live["segments"]
    n_kp = len(report["keyposes_output_s"])
    assert len(segs) == n_kp + 1
    assert [s["tempo"] for s in segs] == pytest.approx(
        list(segment_tempi(n_kp, [tuple(e) for e in report["tempo"]])), rel=1e-9)
    starts = np.array([s["start_s"] for s in segs[1:]])
    assert np.abs(starts - np.array(report["keyposes_output_s"])).max() <= 1.0 / back.rate_hz
    assert live["capture_bpm"] == report["capture_bpm"]
    assert live["music_tempo_map"] == report["music_tempo_map"]


def test_the_dance_starts_on_a_music_beat_after_the_musics_lead_in(chor, tmp_path):
    """Music that starts after 2 s of silence, its beats where the capture's grid (first
    beat at 0.3 s) danced at 1.2 falls half a beat off them if music and dance start
    together: the robot holds its first pose until the dance's first beat meets a music
    beat, and every keypose on the capture's grid lands within 30 ms of a music beat."""
    choreography, _ = chor
    audio = tmp_path / "late.wav"
    truth = synth_clicks(audio, [(0.0, 1.2 * CAPTURE_BPM)], 24.0, offset_s=2.0)
    out, rep = tmp_path / "late.csv", tmp_path / "late.json"
    assert main(["generate", str(PROJECT), "--robot", "talos", "--audio", str(audio),
                 "-o", str(out), "--report", str(rep)]) == 0
    report, back = json.loads(rep.read_text()), read_csv(out)
    grid = np.asarray(choreography.beats_s, float)
    # the dance's first beat (0.25 s into it at 1.2) on the music's first (2.0 s)
    assert report["music_start_s"] == pytest.approx(2.0 - grid[0] / 1.2, abs=0.03)
    lead = report["music_lead_in_frames"]
    assert np.abs(back.q[:lead] - back.q[0]).max() == 0.0
    kp = np.asarray(report["keyposes_output_s"])[on_grid(chor)]
    miss = np.abs(kp[:, None] - truth[None]).min(axis=1)
    assert miss.max() <= 0.03, miss.round(4)
    # the first dance beat itself on a music beat
    first = report["music_start_s"] + grid[0] / report["tempo"]
    assert np.abs(truth - first).min() <= 0.03


def test_dance_start_meets_the_first_reachable_music_beat():
    from stylemotion.temporal.music import dance_start
    music = np.arange(20) * 0.5                 # 120 BPM from 0
    assert dance_start(music, [0.3, 0.9, 1.5], 1.2) == pytest.approx(0.25)
    assert dance_start(music, [0.0, 0.6], 1.2) == 0.0
    assert dance_start(2.0 + music, [0.3, 0.9], 1.2) == pytest.approx(2.0 - 0.25)
    # a grid beat later than the music's first: the first music beat at or after it
    assert dance_start(music, [1.26], 1.2) == pytest.approx(1.5 - 1.05)
    assert dance_start([], [0.3], 1.0) == 0.0


def test_align_puts_each_keypose_on_the_music_beat_of_its_grid_beat():
    """Music that starts at 1 s and speeds up beat by beat (0.5 -> 0.45 s a beat), a
    100 BPM capture grid from 0.3 s, keyposes on grid beats 2, 5, 9 and 14 and one half
    way between 16 and 17: each lands on music beat n (half way between 16 and 17); in
    half time on music beat 2n; the dance never starts before the file."""
    grid = 0.3 + 0.6 * np.arange(30)
    music = np.cumsum(np.r_[1.0, np.linspace(0.5, 0.45, 45)])
    kp = np.r_[grid[[2, 5, 9, 14]], 0.5 * (grid[16] + grid[17])]
    m = MusicTempo("m", 100.0, [(1.0, 120.0)], music_beats_s=tuple(music),
                   grid_s=tuple(grid))
    plan = m.align(kp, 18.0)
    np.testing.assert_allclose(plan.keypose_music_s[:4], music[[2, 5, 9, 14]])
    assert plan.keypose_music_s[4] == pytest.approx(0.5 * (music[16] + music[17]))
    assert m.start_s == plan.start_s >= 0.0
    # the segments' tempi rise with the music's (a steady one would not land them)
    assert len(plan.tempi) == 5 and all(np.diff(plan.tempi[:4]) > 0)
    half = MusicTempo("m", 100.0, [(1.0, 240.0)], music_beats_per_dance_beat=2.0,
                      music_beats_s=tuple(music), grid_s=tuple(grid))
    plan = half.align(kp[:4], 18.0)
    np.testing.assert_allclose(plan.keypose_music_s, music[[4, 10, 18, 28]])
    # a music start too late for the lead-in: the keyposes move to later beats
    late = MusicTempo("m", 100.0, [(0.0, 120.0)], music_beats_s=tuple(music - 1.0),
                      grid_s=tuple(grid))
    plan = late.align(kp[:4], 18.0)
    assert plan.start_s >= 0.0
    j0 = int(np.argmin(np.abs((music - 1.0) - plan.keypose_music_s[0]))) - 2
    assert j0 >= 1
    np.testing.assert_allclose(plan.keypose_music_s, (music - 1.0)[j0 + np.array([2, 5, 9, 14])])


def test_audio_and_tempo_together_are_refused(tmp_path, capsys):
    code = main(["generate", str(PROJECT), "--audio", str(tmp_path / "x.wav"),
                 "--tempo", "1.2", "-o", str(tmp_path / "x.csv")])
    assert code == 2
    assert "--tempo or --audio, not both" in capsys.readouterr().err
    # a missing audio file is a user error too, not a crash
    assert main(["generate", str(PROJECT), "--audio", str(tmp_path / "missing.wav"),
                 "-o", str(tmp_path / "x.csv")]) == 2


def test_keypose_tempo_map_follows_the_music_at_each_keyposes_time():
    """The rule without audio: 100 BPM capture, music 100 -> 150 BPM at 3 s, keyposes
    every second (source time)."""
    music = MusicTempo("m", 100.0, [(0.0, 100.0), (3.0, 150.0)])
    kp = [1.0, 2.0, 3.0, 4.0, 5.0]
    # keypose 2 is danced at 3.0 s (ratio 1.5 from it on), keypose 3 at 3.67 s
    assert music.keypose_tempo_map(kp, 6.0) == [(0, 1.0), (2, 1.5)]
    assert music.feed == [(0.0, 1.0), (3.0, 1.5)]
    assert MusicTempo("m", 100.0, [(0.0, 120.0)]).keypose_tempo_map(kp, 6.0) == 1.2
    # a change before keypose 0 is danced: the lead-in shares keypose 0's tempo, so
    # keypose 0 at 1.5 is danced at 0.67 s, after the change at 0.6 s: one tempo
    early = MusicTempo("m", 100.0, [(0.0, 100.0), (0.6, 150.0)])
    assert early.keypose_tempo_map(kp, 6.0) == 1.5
    # keyposes at 0 or the end are not anchors (as TimeWarp.build drops them)
    assert music.keypose_tempo_map([0.0] + kp + [6.0], 6.0) == [(0, 1.0), (2, 1.5)]


def test_fast_or_slow_music_is_danced_in_half_or_double_time():
    """176 BPM music for the 100 BPM capture: a dance beat every two music beats (0.88),
    not 1.76 (past what the robot's speed bound lets a dance keep); 45 BPM: double time
    (0.9); within 1.6x either way, a beat to a beat."""
    from stylemotion.temporal.music import beats_per_dance_beat
    assert beats_per_dance_beat(176.0, 100.0) == 2.0
    assert beats_per_dance_beat(45.0, 100.0) == 0.5
    assert beats_per_dance_beat(150.0, 100.0) == 1.0
    assert beats_per_dance_beat(70.0, 100.0) == 1.0
    assert beats_per_dance_beat(330.0, 100.0) == 4.0
    half = MusicTempo("m", 100.0, [(0.0, 176.0), (3.0, 160.0)], music_beats_per_dance_beat=2.0)
    assert half.feed == [(0.0, pytest.approx(0.88)), (3.0, pytest.approx(0.8))]
    assert half.report()["music_beats_per_dance_beat"] == 2.0


def test_generate_with_fast_music_dances_half_time(chor, tmp_path):
    from stylemotion.temporal.music import music_tempo
    chor, _ = chor
    audio = tmp_path / "fast.wav"
    synth_clicks(audio, [(0.0, 1.76 * CAPTURE_BPM)], 20.0, kind="drums")
    music = music_tempo(audio, chor.beats_s)
    assert music.music_beats_per_dance_beat == 2.0
    assert music.keypose_tempo_map(chor.keyposes_s, chor.duration_s) == pytest.approx(
        0.88, rel=0.02)


def test_music_shorter_than_the_dance_is_said(chor, tmp_path):
    # a 6 s file under a 21 s dance was danced to its end in silence without a word
    from stylemotion.temporal.music import music_tempo
    chor, _ = chor
    short, full = tmp_path / "short.wav", tmp_path / "full.wav"
    synth_clicks(short, CONSTANT, 6.0)
    synth_clicks(full, CONSTANT, 24.0)
    music = music_tempo(short, chor.beats_s, chor.keyposes_s, chor.duration_s)
    assert music.warning and "the music ends at 6.0 s" in music.warning
    assert music.plan.end_s == pytest.approx(chor.duration_s / 1.2 + music.plan.start_s,
                                             abs=0.05)
    whole = music_tempo(full, chor.beats_s, chor.keyposes_s, chor.duration_s)
    assert not (whole.warning and "music ends" in whole.warning)


def test_a_bpm_hint_settles_the_musics_metrical_level(tmp_path, capsys):
    # a choreographer who counts the 176 BPM track in half time (88) says so; the
    # tracker alone hears 176 (and the dance then takes a dance beat every two beats)
    audio = tmp_path / "drums176.wav"
    synth_clicks(audio, [(0.0, 176.0)], 20.0, kind="drums")
    out, report = tmp_path / "hinted.csv", tmp_path / "hinted.json"
    assert main(["generate", str(PROJECT), "--robot", "talos", "--audio", str(audio),
                 "--bpm-hint", "88", "-o", str(out), "--report", str(report)]) == 0
    data = json.loads(report.read_text())
    assert data["music_bpm_hint"] == 88.0
    assert [round(b) for _, b in data["music_tempo_map"]] == [88]
    assert data["music_beats_per_dance_beat"] == 1.0
    # without --audio the hint has nothing to settle: said, exit 2
    assert main(["generate", str(PROJECT), "--tempo", "1.0", "--bpm-hint", "88",
                 "-o", str(tmp_path / "x.csv")]) == 2
    assert "--bpm-hint is for --audio" in capsys.readouterr().err
    assert main(["live", str(PROJECT), "--bpm-hint", "88", "-o", str(tmp_path / "y.csv")]) == 2


def test_a_projects_music_is_tracked_at_the_projects_tempo_hint(tmp_path):
    # the project file keeps the choreographer's count of its music (beats.bpm_hint,
    # set in the app's tempo panel); the pipeline's beat grid from that music uses it
    from stylemotion.project import Beats, load_project
    from stylemotion import pipeline
    audio = tmp_path / "drums176.wav"
    synth_clicks(audio, [(0.0, 176.0)], 20.0, kind="drums")
    project = load_project(PROJECT)
    project.beats = Beats(audio=audio)
    heard = pipeline.beats_argument(project, 21.0)
    project.beats.bpm_hint = 88.0
    counted = pipeline.beats_argument(project, 21.0)
    assert abs(heard.tempo_bpm - 176.0) < 1.0, heard.tempo_bpm
    assert abs(counted.tempo_bpm - 88.0) < 0.5, counted.tempo_bpm
