"""Beats: tempo / list / motion / audio sources, tempo maps, the synthesised test audio.

Figures asserted (issue 4 item 3, issue 6 item 3):
- tempo, tempo-map, list and dict round trips are exact;
- from_motion on synthetic stop-on-the-beat speed signals (noise, half-beat
  sub-structure, timing jitter): tempo within 2 %, every beat within 2 frames at 120 Hz;
  on the sample folk dance: the truth tempo within 2 %;
- from_audio on the project's clicks and drums, WAV/FLAC/OGG/MP3, constant tempi 90,
  120, 150, a tempo step and a ramp: tempo within 2 %, >= 95 % of beats (after the
  first two) within 30 ms, tempo changes located within one beat.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
import soundfile as sf

from stylemotion import beats as B
from stylemotion.errors import StylemotionError

RATE = 120.0


# ------------------------------------------------------------------ tempo, tempo map

def test_from_tempo_is_exact_grid():
    b = B.from_tempo(120.0, 0.25, 30.0)
    k = np.arange(len(b))
    assert len(b) == 60                      # 0.25 .. 29.75
    assert np.array_equal(b.times_s, 0.25 + k * 0.5)
    assert b.tempo_bpm == pytest.approx(120.0, rel=1e-12)
    assert b.tempo_map() == [(0.25, pytest.approx(120.0, rel=1e-12))]
    assert b.source == "tempo" and b.first_downbeat == 0


@pytest.mark.parametrize("segments,offset", [
    ([(0.0, 100.0), (18.0, 120.0), (30.0, 90.0)], 0.0),       # changes on beats
    ([(0.5, 87.0), (12.3, 131.0), (25.05, 104.0)], 0.5),       # changes between beats
])
def test_tempo_map_round_trip(segments, offset):
    b = B.from_tempo_map(segments, 45.0, offset)
    tm = b.tempo_map()
    assert len(tm) == len(segments)
    np.testing.assert_allclose([t for t, _ in tm], [t for t, _ in segments], atol=1e-9)
    np.testing.assert_allclose([v for _, v in tm], [v for _, v in segments], rtol=1e-9)
    # A beat interval straddling a change is part one tempo, part the other.
    for (t0, b0), (t1, b1) in zip(segments, segments[1:]):
        i = int(np.searchsorted(b.times_s, t1)) - 1
        d = b.times_s[i + 1] - b.times_s[i]
        expected = (t1 - b.times_s[i]) + (1 - (t1 - b.times_s[i]) * b0 / 60) * 60 / b1
        assert d == pytest.approx(expected, abs=1e-9)


def test_tempo_map_exact_on_a_beat_and_tempo_at():
    b = B.from_tempo_map([(0.0, 100.0), (18.0, 120.0)], 30.0, 0.0)
    assert 18.0 in b.times_s
    assert b.tempo_map() == [(0.0, pytest.approx(100.0)), (18.0, pytest.approx(120.0))]
    np.testing.assert_allclose(b.tempo_at([1.0, 17.99, 18.0, 29.0]), [100, 100, 120, 120])


def test_tempo_map_on_jittered_beats():
    rng = np.random.default_rng(3)
    const = B.from_tempo(110.0, 0.4, 60.0).times_s + rng.normal(0, 0.003, 110)
    tm = B.from_list(const).tempo_map()
    assert len(tm) == 1 and tm[0][1] == pytest.approx(110.0, rel=0.002)
    step = B.from_tempo_map([(0.0, 96.0), (21.7, 115.0)], 45.0).times_s
    step = step + rng.normal(0, 0.003, len(step))
    tm = B.from_list(step).tempo_map()
    assert len(tm) == 2
    assert abs(tm[1][0] - 21.7) < 60 / 115.0
    assert tm[0][1] == pytest.approx(96.0, rel=0.01) and tm[1][1] == pytest.approx(115.0, rel=0.01)


def test_dict_round_trip_exact():
    b = B.from_tempo_map([(0.0, 97.3), (11.1, 123.4)], 25.0, 0.0, beats_per_bar=3)
    b.first_downbeat = 2
    b2 = B.Beats.from_dict(json.loads(json.dumps(b.to_dict())))
    assert np.array_equal(b2.times_s, b.times_s)
    assert (b2.source, b2.beats_per_bar, b2.first_downbeat) == ("tempo", 3, 2)
    assert b2.tempo_map() == b.tempo_map()
    assert b2.metadata == json.loads(json.dumps(b.metadata))


def test_nearest_vectorised_and_downbeats():
    b = B.Beats(np.array([0.1, 0.6, 1.0, 1.7, 2.2, 2.5]), "list", beats_per_bar=3,
                first_downbeat=1)
    t = np.random.default_rng(0).uniform(-1, 4, 200)
    idx, times = b.nearest(t)
    brute = np.argmin(np.abs(b.times_s[None, :] - t[:, None]), axis=1)
    assert np.array_equal(idx, brute) and np.array_equal(times, b.times_s[brute])
    assert b.nearest(1.3) == (2, 1.0)
    assert [b.is_downbeat(i) for i in range(6)] == [False, True, False, False, True, False]
    assert b.is_downbeat(-2) is True
    assert np.array_equal(b.downbeats_s(), [0.6, 2.2])


# ------------------------------------------------------------------ lists

def test_from_list_formats(tmp_path):
    times = [0.5, 1.0, 1.52, 2.01, 2.5]
    (tmp_path / "a.txt").write_text("# beats\n0.5\n1.0, 1.52  # two\n\n2.01 2.5\n")
    (tmp_path / "b.csv").write_text("label,time_s\nx,0.5\ny,1.0\nz,1.52\nw,2.01\nv,2.5\n")
    (tmp_path / "c.json").write_text(json.dumps(times))
    (tmp_path / "d.json").write_text(json.dumps({"beats_s": times}))
    (tmp_path / "e.txt").write_text("".join(f"{t}\t{t}\tbeat\n" for t in times))
    saved = B.from_list(times, beats_per_bar=3, first_downbeat=1)
    (tmp_path / "f.json").write_text(json.dumps(saved.to_dict()))
    for name in ("a.txt", "b.csv", "c.json", "d.json", "e.txt", "f.json"):
        b = B.from_list(tmp_path / name)
        assert np.array_equal(b.times_s, times), name
    f = B.from_list(tmp_path / "f.json")
    assert (f.beats_per_bar, f.first_downbeat) == (3, 1)
    assert B.from_list(str(tmp_path / "a.txt")).source == "list"


@pytest.mark.parametrize("content,words", [
    ("", "empty"),
    ("# nothing\n", "empty"),
    ("1.0\n0.5\n", "increase"),
    ("0.5\n0.5\n", "increase"),
    ("0.5\nabc\n", "line 2"),
    ("0.5\n", "at least two"),
    ("10\n20\n30\n40\n", "are the times in seconds"),        # milliseconds
    ("0.01\n0.02\n0.03\n", "outside the 10-400 BPM"),
])
def test_from_list_errors(tmp_path, content, words):
    path = tmp_path / "beats.txt"
    path.write_text(content)
    with pytest.raises(StylemotionError, match=words) as info:
        B.from_list(path)
    assert info.value.path == str(path)


def test_errors_for_tempo_and_files(tmp_path):
    for bad in (0, -90, float("nan"), "fast"):
        with pytest.raises(StylemotionError, match="tempo"):
            B.from_tempo(bad, 0.0, 10.0)
    with pytest.raises(StylemotionError, match="empty"):
        B.from_tempo_map([], 10.0)
    with pytest.raises(StylemotionError, match="increase"):
        B.from_tempo_map([(5, 100), (2, 120)], 10.0)
    with pytest.raises(StylemotionError, match="not found"):
        B.from_list(tmp_path / "missing.txt")
    with pytest.raises(StylemotionError, match="not found"):
        B.from_audio(tmp_path / "missing.wav")
    junk = tmp_path / "junk.wav"
    junk.write_bytes(b"not audio at all" * 100)
    # a format read directly that does not decode: no decoder would help
    with pytest.raises(StylemotionError, match="cannot read audio.*damaged or is not audio"):
        B.from_audio(junk)
    other = tmp_path / "junk.m4a"
    other.write_bytes(b"not audio at all" * 100)
    with pytest.raises(StylemotionError, match="cannot read audio.*ffmpeg"):
        B.from_audio(other)
    broken = tmp_path / "nan.wav"
    sf.write(broken, np.full(22050 * 5, np.nan, np.float32), 22050, subtype="FLOAT")
    with pytest.raises(StylemotionError, match="not numbers"):
        B.from_audio(broken)
    step = tmp_path / "dc.wav"          # a DC step gave 2 beats and 110 BPM (DC is inaudible)
    sf.write(step, np.full(22050 * 10, 0.5, np.float32), 22050)
    with pytest.raises(StylemotionError, match="silent"):
        B.from_audio(step)
    silent = tmp_path / "silent.wav"
    sf.write(silent, np.zeros(22050 * 5, np.float32), 22050)
    with pytest.raises(StylemotionError, match="silent"):
        B.from_audio(silent)
    short = tmp_path / "short.wav"
    sf.write(short, np.ones(22050, np.float32) * 0.1, 22050)
    with pytest.raises(StylemotionError, match="at least 3 s"):
        B.from_audio(short)
    with pytest.raises(StylemotionError, match="increase"):
        B.Beats(np.array([0.0, 1.0, 1.0]), "list")
    with pytest.raises(StylemotionError, match="suffix|use .wav"):
        B.synth_clicks(tmp_path / "x.xyz", [(0, 100)], 5.0)


# ------------------------------------------------------------------ motion

def _stop_signal(bpm, seed, shape, dur=30.0, off=0.37, noise=0.05):
    """Whole-body-speed-like signal stopping on every beat; half-beat sub-structure."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(dur * RATE)) / RATE
    truth = off + np.arange(-3, 400) * 60.0 / bpm
    if shape == "cos":      # smooth, with a shallow dip at each half beat
        ph = ((t - off) * bpm / 60.0) % 1.0
        s = np.sin(np.pi * ph) ** 2 * (1 - 0.5 * np.exp(-((ph - 0.5) / 0.1) ** 2))
    else:                   # holds, uneven effort, two bumps per beat, timing jitter
        jt = truth + rng.normal(0, 0.008, len(truth))
        amps = rng.uniform(0.6, 1.4, len(truth))
        s = np.zeros_like(t)
        for k in range(len(jt) - 1):
            a, d = jt[k], jt[k + 1] - jt[k]
            h = 0.1 * d
            m = (t > a + h) & (t < a + d - h)
            u = (t[m] - a - h) / (d - 2 * h)
            s[m] += amps[k] * np.sin(np.pi * u) ** 2 * (1 - 0.6 * np.exp(-((u - 0.5) / 0.12) ** 2))
    s = s + noise * rng.normal(size=len(t)) + 0.05
    truth = truth[(truth >= 0) & (truth <= t[-1])]
    return s, truth


def _motion_figures(b, truth):
    _, near = b.nearest(truth)
    return abs(b.tempo_bpm / (60.0 / np.median(np.diff(truth))) - 1), \
        np.abs(near - truth).max() * RATE


@pytest.mark.parametrize("bpm", [75, 90, 105, 120, 140])
@pytest.mark.parametrize("shape", ["cos", "bumps"])
@pytest.mark.parametrize("seed", [0, 1])
def test_from_motion_stops_on_every_beat(bpm, shape, seed):
    s, truth = _stop_signal(bpm, seed, shape)
    b = B.from_motion(s, RATE)
    rel, err_frames = _motion_figures(b, truth)
    assert rel < 0.02
    assert err_frames <= 2.0
    assert len(b) == len(truth)
    assert b.source == "motion" and b.metadata["stops_every_beats"] == 1
    assert b.metadata["clean_stop_pattern"]


@pytest.mark.parametrize("bpm", [60, 67])
def test_from_motion_slow_dance_needs_the_range(bpm):
    # A stop every beat at 60 BPM looks exactly like a stop every other beat at
    # 120 BPM; the default prior (100 BPM) reads the latter, a range settles it.
    s, truth = _stop_signal(bpm, 0, "bumps")
    default = B.from_motion(s, RATE)
    assert default.tempo_bpm == pytest.approx(2 * bpm, rel=0.02)
    assert default.metadata["stops_every_beats"] == 2
    b = B.from_motion(s, RATE, bpm_range=(40, 100))
    rel, err_frames = _motion_figures(b, truth)
    assert rel < 0.02 and err_frames <= 2.0


@pytest.mark.parametrize("bpm", [80, 100, 130])
def test_from_motion_strong_half_beat_structure(bpm):
    # Autocorrelation peaks at half a beat; the half-beat dips are 20 % of the way
    # up, not stops: the beat is the full period.
    t = np.arange(int(25 * RATE)) / RATE
    ph = (t - 0.21) * bpm / 60.0
    s = 0.2 * np.sin(np.pi * ph) ** 2 + 0.8 * np.sin(2 * np.pi * ph) ** 2
    s = s + 0.05 * np.random.default_rng(1).normal(size=len(t))
    truth = 0.21 + np.arange(0, 200) * 60.0 / bpm
    truth = truth[truth <= t[-1]]
    b = B.from_motion(s, RATE)
    rel, err_frames = _motion_figures(b, truth)
    assert rel < 0.02 and err_frames <= 2.0


def test_from_motion_errors():
    with pytest.raises(StylemotionError, match="too short"):
        B.from_motion(np.random.default_rng(0).random(200), RATE)
    with pytest.raises(StylemotionError, match="constant speed"):
        B.from_motion(np.ones(3000), RATE)
    with pytest.raises(StylemotionError, match="frame rate"):
        B.from_motion(np.ones(3000), 0.0)


def _folk_dance():
    try:
        from stylemotion.samples import folk_dance, whole_body_speed
    except ImportError:
        pytest.skip("stylemotion.samples.folk_dance is not available yet")
    return folk_dance, whole_body_speed


@pytest.mark.parametrize("bpm,seed", [(60, 0), (85, 1), (100, 2), (120, 0), (140, 1)])
def test_from_motion_on_the_folk_dance(bpm, seed):
    folk_dance, _ = _folk_dance()
    sample = folk_dance(bpm, 4, seed)
    cap = sample.capture
    # Whole-body speed: mean over joints of the joint speed norms.
    speed = np.linalg.norm(np.gradient(cap.positions, 1.0 / cap.rate_hz, axis=0), axis=2).mean(1)
    b = B.from_motion(speed, cap.rate_hz)
    assert b.tempo_bpm == pytest.approx(sample.truth.bpm, rel=0.02)
    # The folk dance stops on every other beat; those stops are beats here.
    assert b.metadata["stops_every_beats"] == 2 and b.metadata["clean_stop_pattern"]
    stops = np.asarray(sample.truth.keypose_times_s)
    idx, near = b.nearest(stops)
    assert np.median(np.abs(near - stops)) * cap.rate_hz <= 2.0
    assert np.all((idx - b.metadata["first_stop_beat"]) % 2 == 0)   # stops on even beats


# ------------------------------------------------------------------ synthesised audio

def test_synth_events_at_the_true_times(tmp_path):
    path = tmp_path / "clicks.flac"
    truth = B.synth_clicks(path, [(0.0, 100.0), (10.2, 125.0)], 20.0, offset_s=0.5)
    expected = B.from_tempo_map([(0.0, 100.0), (10.2, 125.0)], 20.0, 0.5).times_s
    assert np.array_equal(truth, expected[expected < 19.95])
    y, sr = sf.read(path)
    assert sr == 22050 and len(y) == 20 * 22050
    # Each click starts within a sample of its beat time (first sample above 5 % peak).
    loud = np.abs(y) > 0.05 * np.abs(y).max()
    starts = []
    for t in truth:
        i = int(t * sr) - 20
        starts.append((i + int(np.argmax(loud[i:i + 200]))) / sr)
    assert np.abs(np.asarray(starts) - truth).max() < 2.0 / sr


@pytest.fixture(scope="module")
def audio_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("beats_audio")


def _beat_figures(det, truth):
    """(fraction of truth beats after the first two matched within 30 ms, the same
    for detected beats, i.e. recall and precision)."""
    _, near = det.nearest(truth[2:])
    recall = np.mean(np.abs(near - truth[2:]) <= 0.030)
    inside = det.times_s[(det.times_s > truth[1] + 0.1) & (det.times_s < truth[-1] - 0.1)]
    dist = np.abs(inside[:, None] - truth[None, :]).min(axis=1)
    return recall, np.mean(dist <= 0.030)


CONSTANT = [("click", 90, "wav"), ("click", 120, "flac"), ("click", 150, "ogg"),
            ("drums", 90, "ogg"), ("drums", 120, "wav"), ("drums", 150, "flac"),
            ("drums", 104, "mp3")]


@pytest.mark.parametrize("kind,bpm,ext", CONSTANT)
def test_from_audio_constant_tempo(audio_dir, kind, bpm, ext):
    path = audio_dir / f"{kind}_{bpm}.{ext}"
    truth = B.synth_clicks(path, [(0.0, bpm)], 24.0, kind=kind, offset_s=0.4, seed=bpm)
    det = B.from_audio(path)
    assert det.source == "audio"
    assert det.tempo_bpm == pytest.approx(bpm, rel=0.02)
    tm = det.tempo_map()
    assert len(tm) == 1 and tm[0][1] == pytest.approx(bpm, rel=0.02)
    recall, precision = _beat_figures(det, truth)
    assert recall >= 0.95 and precision >= 0.95
    # The accent (louder click / stronger kick) marks beat 1 of the bar.
    idx, near = det.nearest(truth)
    ok = np.abs(near - truth) <= 0.03
    down_truth = (np.arange(len(truth)) % 4 == 0)[ok]
    down_det = np.array([det.is_downbeat(i) for i in idx[ok]])
    assert np.array_equal(down_det, down_truth)


def _downbeats_right(det, truth, beats_per_bar=4) -> bool:
    idx, near = det.nearest(truth)
    ok = np.abs(near - truth) <= 0.03
    down_truth = (np.arange(len(truth)) % beats_per_bar == 0)[ok]
    return np.array_equal(np.array([det.is_downbeat(i) for i in idx[ok]]), down_truth)


# (kind, bpm, first beat s, seed): each put beat 1 on beat 2 or 3 of the bar before the
# downbeat rule took the accent where the bass does not tell (a click track's accented
# click is higher, so no bassier) and measured from just before each detected beat
@pytest.mark.parametrize("kind,bpm,offset,seed", [
    ("click", 120, 0.0, 120), ("click", 100, 0.0, 107), ("click", 128, 0.27, 137),
    ("click", 66, 3.0, 103), ("drums", 140, 0.0, 147)])
def test_from_audio_finds_the_downbeat_of_a_click_track(audio_dir, kind, bpm, offset, seed):
    path = audio_dir / f"downbeat_{kind}_{bpm}_{offset}.wav"
    truth = B.synth_clicks(path, [(0.0, bpm)], 16.0, kind=kind, offset_s=offset, seed=seed)
    det = B.from_audio(path)
    assert _downbeats_right(det, truth), (det.first_downbeat, det.times_s[:5])


@pytest.mark.parametrize("kind,bpm", [("click", 120), ("drums", 100)])
def test_from_audio_hears_a_beat_on_the_files_first_sample(audio_dir, kind, bpm):
    """Music that starts on a beat at 0 s: that beat was lost (29 of 30 found; the
    onset envelope has nothing before the first sample to rise from), and a dance set
    to the music started a beat late. Every beat found, the first within 30 ms of 0."""
    path = audio_dir / f"from_zero_{kind}_{bpm}.wav"
    truth = B.synth_clicks(path, [(0.0, bpm)], 12.0, kind=kind, offset_s=0.0, seed=3)
    det = B.from_audio(path)
    assert abs(det.times_s[0]) <= 0.03, det.times_s[:3]
    idx, near = det.nearest(truth)
    assert np.abs(near - truth).max() <= 0.03
    assert len(det.times_s) == len(truth)


CHANGING = [
    ("click", [(0.0, 100.0), (15.3, 120.0)], "wav"),
    ("drums", [(0.0, 100.0), (15.3, 120.0)], "flac"),
    ("drums", [(0.0, 128.0), (14.1, 106.0)], "ogg"),
    ("click", [(0.0, 92.0), (11.0, 110.0), (21.3, 96.0)], "mp3"),
]


@pytest.mark.parametrize("kind,segments,ext", CHANGING)
def test_from_audio_tempo_steps(audio_dir, kind, segments, ext):
    path = audio_dir / f"{kind}_step_{len(segments)}_{segments[0][1]:g}.{ext}"
    truth = B.synth_clicks(path, segments, 30.0, kind=kind, offset_s=0.45)
    _check_tempo_steps(B.from_audio(path), segments, truth)


def _check_tempo_steps(det, segments, truth):
    """The done-when figures: one tempo-map segment per true one, each change within one
    beat, each tempo within 2 %, >= 95 % of the beats within 30 ms both ways."""
    tm = det.tempo_map()
    assert len(tm) == len(segments), tm
    for (t_true, bpm_true), (t_det, _), prev in zip(segments[1:], tm[1:], segments):
        assert abs(t_det - t_true) < 60.0 / max(bpm_true, prev[1])      # within one beat
    for (_, bpm_true), (_, bpm_det) in zip(segments, tm):
        assert bpm_det == pytest.approx(bpm_true, rel=0.02)
    recall, precision = _beat_figures(det, truth)
    assert recall >= 0.95 and precision >= 0.95


RAMPS = [
    ("click", 90.0, 125.0, "wav"),
    ("drums", 124.0, 96.0, "flac"),
]


@pytest.mark.parametrize("kind,start_bpm,end_bpm,ext", RAMPS)
def test_from_audio_tempo_ramp(audio_dir, kind, start_bpm, end_bpm, ext):
    dur = 30.0
    ramp = [(t, start_bpm + (end_bpm - start_bpm) * t / dur) for t in np.arange(0, dur, 0.25)]
    path = audio_dir / f"{kind}_ramp.{ext}"
    truth = B.synth_clicks(path, ramp, dur, kind=kind, offset_s=0.5)
    det = B.from_audio(path)
    true_bpm = 60.0 / np.diff(truth)
    mid = 0.5 * (truth[1:] + truth[:-1])
    rel = np.abs(det.tempo_at(mid) / true_bpm - 1)
    assert np.mean(rel < 0.02) >= 0.95
    assert len(det.tempo_map()) >= 3       # the map follows the ramp in steps
    recall, precision = _beat_figures(det, truth)
    assert recall >= 0.95 and precision >= 0.95


def test_from_audio_bpm_hint_fast_drums(audio_dir):
    # Kick and snare at 180 BPM are heard at half tempo without a hint.
    path = audio_dir / "drums_180.wav"
    truth = B.synth_clicks(path, [(0.0, 180.0)], 20.0, kind="drums", offset_s=0.5)
    det = B.from_audio(path, bpm_hint=180)
    assert det.tempo_bpm == pytest.approx(180, rel=0.02)
    recall, precision = _beat_figures(det, truth)
    assert recall >= 0.95 and precision >= 0.95


# A fast beat is tracked at half tempo by the DP tracker (every second beat heard as an
# off-beat): clicks at 176 BPM came out at 88, drums at 196 at 98 (recall 0.5), and a
# step from 100 to 180 BPM left the new tempo at 90 for seconds. The off-beats as strong
# as the beats are put back (beats._double_half_tempo), and a beat the tracker left on no
# onset at a large tempo change is dropped (beats._repair_grid).
FAST = [
    ("click", [(0.0, 176.0)]),
    ("drums", [(0.0, 196.0)]),
    ("click", [(0.0, 100.0), (14.2, 180.0)]),
    ("drums", [(0.0, 100.0), (14.2, 180.0)]),
    ("drums", [(0.0, 184.0), (13.0, 120.0)]),
    ("click", [(0.0, 150.0), (12.0, 185.0)]),
]


@pytest.mark.parametrize("kind,segments", FAST)
def test_from_audio_fast_tempi_without_a_hint(audio_dir, kind, segments):
    path = audio_dir / f"fast_{kind}_{segments[0][1]:g}_{len(segments)}.wav"
    truth = B.synth_clicks(path, segments, 28.0, kind=kind, offset_s=0.45)
    _check_tempo_steps(B.from_audio(path), segments, truth)


def test_from_audio_keeps_clicks_at_normal_tempi_undoubled(audio_dir):
    # the off-beat eighths of the drum kit are a quarter of a beat's onset strength
    for kind, bpm in (("drums", 90.0), ("click", 120.0), ("drums", 150.0)):
        path = audio_dir / f"undoubled_{kind}_{bpm:g}.wav"
        B.synth_clicks(path, [(0.0, bpm)], 20.0, kind=kind, offset_s=0.4)
        det = B.from_audio(path)
        assert not det.metadata["half_tempo_doubled"]
        assert det.tempo_bpm == pytest.approx(bpm, rel=0.02)


def _woodblock_track(path, beats, sr=44100, silent_every=0):
    """Audio not from the project's synthesiser: band-passed noise bursts on the beats
    (louder on beat 1 of 4), every ``silent_every``-th beat left out (a rest)."""
    from scipy import signal
    rng = np.random.default_rng(11)
    y = np.zeros(int((beats[-1] + 1.0) * sr))
    t = np.arange(int(0.04 * sr)) / sr
    sos = signal.butter(2, [2000.0, 4000.0], "band", fs=sr, output="sos")
    for k, b in enumerate(beats):
        if silent_every and k % silent_every == silent_every - 1:
            continue
        burst = signal.sosfilt(sos, rng.normal(size=len(t))) * np.exp(-t / 0.008)
        i = int(round(b * sr))
        y[i:i + len(t)] += (1.0 if k % 4 == 0 else 0.7) * burst / np.abs(burst).max()
    y += rng.normal(0.0, 3e-3, len(y))
    sf.write(str(path), (0.8 * y / np.abs(y).max()).astype(np.float32), sr)


@pytest.mark.parametrize("segments", [[(0.0, 110.0)], [(0.0, 90.0), (14.0, 150.0)]])
def test_from_audio_a_rest_keeps_its_place_in_the_grid(audio_dir, segments):
    # every eighth beat silent: the tracker keeps a beat there and the onset refinement
    # pulled it to the nearest noise peak, up to 83 ms off; it sits between its
    # neighbours now
    truth = B.from_tempo_map(segments, 30.0, 0.5).times_s
    truth = truth[truth < 29.0]
    path = audio_dir / f"rests_{len(segments)}.wav"
    _woodblock_track(path, truth, silent_every=8)
    det = B.from_audio(path)
    idx, near = det.nearest(truth[2:-2])
    assert np.abs(near - truth[2:-2]).max() <= 0.030
    assert len(det.tempo_map()) == len(segments)
    for (_, bpm_true), (_, bpm_det) in zip(segments, det.tempo_map()):
        assert bpm_det == pytest.approx(bpm_true, rel=0.02)


def test_white_noise_is_tracked_with_a_warning_and_music_without(audio_dir, capsys):
    # the tracker finds "beats" in anything with onsets; the pulse clarity (the onset
    # envelope's autocorrelation at a beat lag) tells noise (0.07-0.10) from music
    # with a beat (0.3 and more)
    rng = np.random.default_rng(5)
    noise = audio_dir / "noise.wav"
    sf.write(noise, rng.normal(0.0, 0.3, 22050 * 15).astype(np.float32), 22050)
    det = B.from_audio(noise)
    assert det.metadata["pulse_clarity"] < B.FAINT_PULSE
    assert "the beat is faint" in det.metadata["warning"]
    clicks = audio_dir / "clear.wav"
    B.synth_clicks(clicks, [(0.0, 100.0)], 15.0, kind="drums")
    clear = B.from_audio(clicks)
    assert clear.metadata["pulse_clarity"] > 0.5 and "warning" not in clear.metadata
    from stylemotion.cli import main
    assert main(["beats", str(noise)]) == 0
    assert "warning" in capsys.readouterr().err


# ------------------------------------------------------------------ CLI

@pytest.fixture
def cli(monkeypatch):
    import stylemotion.cli as cli_module
    monkeypatch.setattr(cli_module, "COMMAND_MODULES", ("beats",))
    return cli_module.main


def test_cli_synth_then_track(cli, tmp_path, capsys):
    out = tmp_path / "test.wav"
    rc = cli(["beats", "synth", str(out), "--tempo-map", "0:100,12.5:120",
              "--duration", "25", "--offset", "0.5", "--json"])
    assert rc == 0
    written = json.loads(capsys.readouterr().out)
    assert written["beats_s"][0] == 0.5 and out.exists()
    assert cli(["beats", str(out), "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["tempo_map"][1][0] == pytest.approx(12.5, abs=0.5)
    assert data["tempo_map"][0][1] == pytest.approx(100, rel=0.02)
    assert data["tempo_map"][1][1] == pytest.approx(120, rel=0.02)
    recall, _ = _beat_figures(B.from_list(data["times_s"]), np.asarray(written["beats_s"]))
    assert recall >= 0.95
    assert cli(["beats", str(out)]) == 0
    text = capsys.readouterr().out
    assert "tempo map:" in text and "120.0" in text


def test_cli_errors_exit_2(cli, tmp_path, capsys):
    assert cli(["beats", str(tmp_path / "none.wav")]) == 2
    assert "not found" in capsys.readouterr().err
    assert cli(["beats", "synth", str(tmp_path / "x.wav"), "--tempo-map", "0:0",
                "--duration", "5"]) == 2
    assert cli(["beats", "synth", str(tmp_path / "x.wav"), "--tempo-map", "nonsense",
                "--duration", "5"]) == 2
    assert cli(["beats", "synth", str(tmp_path / "x.wav")]) == 2
    assert "tempo-map" in capsys.readouterr().err


# ------------------------------------------------ drum kits of another synthesiser

def _kit_track(path, beats, *, hat_gain=0.25, bass_gain=0.0, sr=22050, seed=3, dur=None):
    """A rock kit not from the project's synthesiser: kick on beats 1 and 3, snare (noise
    and a 190 Hz body) on 2 and 4, equal-level hi-hats on every eighth note, and with
    ``bass_gain`` a bass note on every beat and a sustained chord per bar."""
    rng = np.random.default_rng(seed)
    dur = beats[-1] + 1.0 if dur is None else dur       # (or the music stops at dur)
    y = np.zeros(int(dur * sr))
    t = np.arange(int(0.25 * sr)) / sr
    kick = np.sin(2 * np.pi * np.cumsum(50 + 100 * np.exp(-t * 30)) / sr) * np.exp(-t * 12)
    ts = t[: int(0.18 * sr)]
    th = t[: int(0.05 * sr)]

    def add(at, sound):
        i = int(round(at * sr))
        if 0 <= i < len(y):
            n = min(len(y) - i, len(sound))
            y[i:i + n] += sound[:n]
    ibi = np.diff(beats, append=2 * beats[-1] - beats[-2])
    for k, b in enumerate(beats):
        if k % 2 == 0:
            add(b, kick)
        else:
            add(b, 0.7 * (0.6 * rng.normal(size=len(ts)) * np.exp(-ts * 25)
                          + 0.4 * np.sin(2 * np.pi * 190 * ts) * np.exp(-ts * 30)))
        for half in (0.0, 0.5):
            add(b + half * ibi[k], hat_gain * np.diff(rng.normal(size=len(th)), prepend=0.0)
                * np.exp(-th * 80))
        if bass_gain:
            tb = np.arange(int(0.5 * ibi[k] * sr)) / sr
            add(b, bass_gain * np.minimum(1, tb / 0.01) * np.exp(-tb * 4)
                * np.sin(2 * np.pi * (55.0, 55.0, 82.4, 73.4)[k % 4] * tb))
            if k % 4 == 0:
                tc = np.arange(int(4 * ibi[k] * sr)) / sr
                add(b, bass_gain * np.minimum(1, tc / 0.3) * np.exp(-tc * 0.3)
                    * sum(np.sin(2 * np.pi * f * tc) for f in (220.0, 277.0, 330.0)))
    sf.write(str(path), (0.8 * y / np.abs(y).max()).astype(np.float32), sr)


def _precision(det, truth, tol=0.030):
    return float(np.mean([np.abs(truth - d).min() <= tol for d in det.times_s]))


@pytest.mark.parametrize("bpm,hat_gain", [(60, 0.08), (75, 0.25), (90, 0.25), (110, 0.25)])
def test_eighth_note_hi_hats_are_not_taken_for_beats(audio_dir, bpm, hat_gain):
    # in log-power onsets a quiet hat rises as far above silence as a kick: the grid came
    # out at the eighth notes, twice the tempo (120 / 150 / 180 / 220 BPM), every second
    # "beat" a hat; in the onsets below 300 Hz the hats are under 0.1 of the beats
    truth = B.from_tempo_map([(0.0, bpm)], 30.0, 0.5).times_s
    truth = truth[truth < 29.5]
    path = audio_dir / f"kit_{bpm}.wav"
    _kit_track(path, truth, hat_gain=hat_gain)
    det = B.from_audio(path)
    assert det.tempo_bpm == pytest.approx(bpm, rel=0.02)
    assert _precision(det, truth) >= 0.97
    idx, near = det.nearest(truth[1:-1])
    assert np.abs(near - truth[1:-1]).max() <= 0.030


def test_a_band_with_bass_and_chords_is_not_heard_at_half_tempo(audio_dir):
    # bass on every beat and chords per bar over kick and snare at 120: tracked at 60
    # (the snare and bass between the kicks under 0.6 of them in the full band's onsets)
    truth = B.from_tempo_map([(0.0, 120.0)], 30.0, 0.5).times_s
    truth = truth[truth < 29.5]
    path = audio_dir / "band_120.wav"
    _kit_track(path, truth, hat_gain=0.0, bass_gain=0.4)
    det = B.from_audio(path)
    assert [round(bpm) for _, bpm in det.tempo_map()] == [120]
    assert _precision(det, truth) >= 0.97


@pytest.mark.parametrize("segments", [[(0.0, 90.0), (15.0, 150.0)], [(0.0, 150.0), (15.0, 90.0)]])
def test_a_large_tempo_step_on_a_kit_is_tracked_on_both_sides(audio_dir, segments):
    # one side of the step was heard at half tempo (150 as 75) for the whole section
    truth = B.from_tempo_map(segments, 30.0, 0.5).times_s
    truth = truth[truth < 29.5]
    path = audio_dir / f"kit_step_{segments[0][1]:g}.wav"
    _kit_track(path, truth, hat_gain=0.0)
    det = B.from_audio(path)
    tm = det.tempo_map()
    for _, bpm in tm:           # every section at one of the music's tempi
        assert min(abs(bpm / b - 1) for _, b in segments) <= 0.02, tm
    new = [t for t, bpm in tm if abs(bpm / segments[1][1] - 1) <= 0.02]
    assert abs(new[0] - segments[1][0]) <= 60.0 / segments[1][1]
    assert _precision(det, truth) >= 0.97


def test_channels_in_opposite_polarity_and_a_dc_offset_still_give_the_beat(audio_dir):
    # R = -L cancelled in the mono mix ("the audio is silent"); a DC offset of 0.6 under
    # music peaking at 0.24 made the step out of the lead-in's padding an onset, and the
    # tempo came out at half (65 for 130)
    truth = B.from_tempo_map([(0.0, 130.0)], 20.0, 0.5).times_s
    truth = truth[truth < 19.5]
    mono = audio_dir / "kit_130.wav"
    _kit_track(mono, truth, hat_gain=0.0)
    y, sr = sf.read(str(mono))
    stereo = audio_dir / "antiphase.wav"
    sf.write(str(stereo), np.column_stack([y, -y]).astype(np.float32), sr)
    offset = audio_dir / "dc.wav"
    sf.write(str(offset), (0.3 * y + 0.6).astype(np.float32), sr)
    for path in (stereo, offset):
        det = B.from_audio(path)
        assert det.tempo_bpm == pytest.approx(130.0, rel=0.02), path.name
        idx, near = det.nearest(truth[1:-1])
        assert np.abs(near - truth[1:-1]).max() <= 0.030, path.name


def test_the_last_beats_stay_on_the_music(audio_dir):
    # the DP tracker's end drifted two beats off the grid at once (onto hats, or the
    # tail of a ramp): the last beats came 190-255 ms off and the tempo map ended in a
    # change the music does not have (160 -> 213, 130 -> 168 BPM)
    steady = B.from_tempo_map([(0.0, 160.0)], 30.0, 0.5).times_s
    dt = 1e-4
    ts = np.arange(0.0, 36.0, dt)
    phase = np.cumsum(np.clip(100 + (ts - 2) / 30 * 30, 100, 130) / 60 * dt)
    phase -= np.interp(0.5, ts, phase)
    ramp = np.array([ts[np.searchsorted(phase, k)] for k in range(int(phase[-1]) + 1)])
    for name, truth, hats, top, dur in (("end_160", steady, 0.25, 160.0, 30.0),
                                        ("end_ramp", ramp, 0.0, 130.0, 36.0)):
        path = audio_dir / f"{name}.wav"
        _kit_track(path, truth, hat_gain=hats, dur=dur)     # the music stops mid-bar
        det = B.from_audio(path)
        errors = np.array([np.abs(truth - t).min() for t in det.times_s])
        assert errors.max() <= 0.030, (name, det.times_s[np.argmax(errors)])
        assert max(bpm for _, bpm in det.tempo_map()) <= top * 1.02, name
