"""Sound while the preview plays (app/sound.py): clicks on the output beats, the music
read through the time warp, the audio device as the play clock.

Figures asserted: each click starts within one sample of its beat, the downbeat's
tone 1.6 kHz against 1 kHz; block-wise rendering equals one render bit for bit; a 440 Hz
tone under a 1.25 tempo map warp plays at 550 Hz within 1 %, a mark in the music lands
at the warped time within a sample; under one tempo throughout the stretched music keeps
440 Hz within 1 % and its mark lands within 15 ms; on miniaudio's null device the heard position
advances with real time, a buffer behind, within 50 ms; in the app, playing with clicks moves the cursor
with the sound's clock (within 10 ms) and the track follows the timeline's beats; with
no device it plays silent and says so."""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from app.sound import (BUFFER_MS, MUSIC_GAIN, SoundPlayer, SoundTrack, key_locked,
                       linear_ratio)

SR = 44100


def _onsets(x, threshold=1e-2):
    """Sample indices where |x| first rises above threshold after a quiet stretch."""
    loud = np.abs(x) > threshold
    starts = np.flatnonzero(loud & ~np.concatenate([[False], loud[:-1]]))
    keep = [i for i in starts if not loud[max(0, i - 200):i].any()]
    return np.array(keep)


def _frequency(x, sr=SR):
    spectrum = np.abs(np.fft.rfft(x * np.hanning(len(x)), 8 * len(x)))
    return np.argmax(spectrum) * sr / (8 * len(x))


def test_clicks_fall_on_the_beats_and_the_downbeat_is_higher():
    beats = np.array([0.5, 1.0, 1.5, 2.0, 2.37])
    track = SoundTrack(sr=SR, beats_s=beats, downbeats_s=np.array([0.5, 2.0]),
                       play_music=False, play_clicks=True)
    whole = track.render(0.0, 3 * SR)
    onsets = _onsets(whole)
    assert len(onsets) == len(beats)
    assert np.abs(onsets - beats * SR).max() <= 1.0
    n = int(0.02 * SR)
    down = [_frequency(whole[int(b * SR):int(b * SR) + n]) for b in (0.5, 2.0)]
    plain = [_frequency(whole[int(b * SR):int(b * SR) + n]) for b in (1.0, 1.5, 2.37)]
    assert all(abs(f - 1600) < 30 for f in down), down
    assert all(abs(f - 1000) < 30 for f in plain), plain
    # the device asks for blocks: rendered block by block (a click across a block
    # boundary included), the same samples
    blocks = np.concatenate([track.render(k * 441 / SR, 441) for k in range(300)])
    np.testing.assert_array_equal(blocks, whole[:len(blocks)])


def test_the_music_follows_the_time_warp():
    t = np.arange(5 * SR) / SR
    music = (0.5 * np.sin(2 * np.pi * 440.0 * t)).astype(np.float32)
    same = SoundTrack(sr=SR, music=music).render(1.0, SR)
    np.testing.assert_allclose(same, MUSIC_GAIN * music[SR:2 * SR], atol=1e-6)
    faster = SoundTrack(sr=SR, music=music, to_src=lambda tt: 1.25 * tt).render(0.5, SR)
    assert _frequency(faster) == pytest.approx(550.0, rel=0.01)
    # a mark at 2.0 s of the music, under a warp slow then fast (as a tempo map makes)
    mark = np.zeros(5 * SR, np.float32)
    mark[2 * SR] = 1.0
    knots_out, knots_src = np.array([0.0, 1.6, 4.0]), np.array([0.0, 1.2, 4.8])
    track = SoundTrack(sr=SR, music=mark,
                       to_src=lambda tt: np.interp(tt, knots_out, knots_src))
    out = track.render(0.0, 4 * SR)
    expected = np.interp(2.0, knots_src, knots_out) * SR
    assert abs(np.argmax(out) - expected) <= 1.0
    # past the music's end: silence
    assert not SoundTrack(sr=SR, music=music).render(5.0, SR).any()


def test_one_tempo_throughout_stretches_the_music_at_its_pitch():
    from stylemotion.temporal.timeline import TimeWarp
    keyposes = [1.0, 2.5, 4.0]
    assert linear_ratio(TimeWarp.build(keyposes, 6.0, 1.25)) == pytest.approx(1.25)
    assert linear_ratio(TimeWarp.build(keyposes, 6.0, [(0, 1.0), (2, 1.2)])) is None
    assert linear_ratio(None) is None
    t = np.arange(6 * SR) / SR
    music = (0.4 * np.sin(2 * np.pi * 440.0 * t)).astype(np.float32)
    music[2 * SR:2 * SR + 200] += 0.5                  # a mark at 2.0 s
    stretched = key_locked(music, 1.25)
    assert len(stretched) == pytest.approx(len(music) / 1.25, rel=0.01)
    assert _frequency(stretched[SR // 2:SR // 2 + SR // 2]) == pytest.approx(440.0, rel=0.01)
    jump = np.argmax(np.abs(np.diff(stretched[int(1.4 * SR):int(1.8 * SR)]))) + int(1.4 * SR)
    assert abs(jump / SR - 2.0 / 1.25) <= 0.015


def test_the_null_device_plays_in_real_time(monkeypatch):
    monkeypatch.setenv("STYLEMOTION_SOUND_BACKEND", "null")
    player = SoundPlayer()
    player.set_track(play_music=False, play_clicks=True, beats_s=np.arange(0, 20, 0.5))
    try:
        assert player.start(3.0), player.error
        began = time.perf_counter()
        time.sleep(0.6)
        heard, elapsed = player.position_s(), time.perf_counter() - began
        assert player._blocks > 0
        # heard: real time since the start, less the buffer the first sample waits in
        assert abs(heard - (3.0 + elapsed - BUFFER_MS / 1000.0)) <= 0.05, (heard, elapsed)
        player.seek(10.0)
        assert 10.0 <= player.position_s() <= 10.0 + BUFFER_MS / 1000.0
        player.stop()
        held = player.position_s()
        time.sleep(0.1)
        assert player.position_s() == held
    finally:
        player.close()


def test_no_device_gives_a_reason_and_no_error(monkeypatch):
    monkeypatch.setenv("STYLEMOTION_SOUND_BACKEND", "none")
    player = SoundPlayer()
    assert not player.start(0.0)
    assert "sound" in player.error and not player.playing


# ------------------------------------------------------------------ in the app

pytest.importorskip("PySide6")
pytest.importorskip("pytestqt")


@pytest.fixture(scope="module")
def window(qapp, tmp_path_factory):
    from PySide6.QtCore import QSettings

    from app.window import MainWindow
    from stylemotion.project import load_project, save_project
    folder = tmp_path_factory.mktemp("sound")
    project = load_project(Path(__file__).resolve().parents[1] / "projects" / "folk_dance.smproj")
    project.method = "proportional"
    save_project(project, folder / "piece.smproj")
    settings = QSettings(str(folder / "settings.ini"), QSettings.IniFormat)
    w = MainWindow(folder / "piece.smproj", settings=settings, interactive=False)
    w.show()
    assert w.wait_generated(300), w.errors
    yield w
    w.document.undo_stack.setClean()
    w.close()


def _play(window, qtbot, seconds):
    window.set_cursor(1.0)
    window.toggle_play()
    began = time.perf_counter()
    qtbot.wait(int(seconds * 1000))
    return began


def test_the_app_plays_clicks_on_its_beats_with_the_sound_as_clock(window, qtbot,
                                                                    monkeypatch):
    monkeypatch.setenv("STYLEMOTION_SOUND_BACKEND", "null")
    window.sound.close()
    window.sound = SoundPlayer()
    window.clicks_action.setChecked(True)
    window._sound_toggled()
    _play(window, qtbot, 0.8)
    try:
        assert window.sound.playing and window.sound._blocks > 0
        assert window.cursor_s > 1.5                   # it played
        window._tick()                                 # a tick takes the sound's clock
        assert abs(window.cursor_s - window.sound.position_s()) <= 0.01
        track = window.sound.track
        np.testing.assert_array_equal(track.beats_s, window.timeline.beats_out)
        assert len(track.beats_s) > 10 and track.play_clicks and not track.play_music
    finally:
        window.toggle_play()
    assert not window.sound.playing
    assert window.settings.value("sound/clicks", type=bool)


def test_the_app_plays_silent_without_a_device_and_says_why(window, qtbot, monkeypatch):
    monkeypatch.setenv("STYLEMOTION_SOUND_BACKEND", "none")
    window.sound.close()
    window.sound = SoundPlayer()
    window._sound_note = None
    window.clicks_action.setChecked(True)
    began = _play(window, qtbot, 0.5)
    try:
        window._tick()
        elapsed = time.perf_counter() - began
        assert "playing without sound" in window.status_label.text()
        assert window.cursor_s == pytest.approx(1.0 + elapsed, abs=0.05)
    finally:
        window.toggle_play()


def test_the_app_plays_the_projects_music_along_the_warp(window, qtbot, monkeypatch,
                                                         tmp_path):
    from app import commands
    from stylemotion import beats as B
    monkeypatch.setenv("STYLEMOTION_SOUND_BACKEND", "null")
    window.sound.close()
    window.sound = SoundPlayer()
    old = window.project.beats
    duration = window.view.generation.motion.duration_s
    path = tmp_path / "music.wav"
    times = B.synth_clicks(path, [(old.offset_s, old.tempo_bpm)], duration + 1.0)
    before = window.generations
    assert window.document.try_push(commands.SetBeats(
        commands.Beats(tempo_bpm=None, offset_s=old.offset_s,
                       times_s=[float(t) for t in times], audio=path), "beats from music"))
    assert window.wait_generated(300) and window.generations > before, window.errors
    window.clicks_action.setChecked(False)
    window.music_action.setChecked(True)
    window._sound_toggled()
    _play(window, qtbot, 0.3)
    try:
        assert window.music_runner.wait(60)
        music = window.sound.track.music
        assert music is not None and len(music) == pytest.approx((duration + 1.0) * 44100, rel=0.01)
        window._tick()
        track = window.sound.track
        assert track.play_music and not track.play_clicks and track.to_src is not None
        # the click of the music's 6th beat plays where the warp puts that beat
        t = float(window.warp.to_out(times[5]))
        block = track.render(t - 0.005, 441)
        src = window.warp.to_src(t - 0.005 + np.arange(441) / 44100) * 44100
        expected = MUSIC_GAIN * np.interp(src, np.arange(len(music)), music)
        assert np.abs(block).max() > 0.1
        np.testing.assert_allclose(block, expected, atol=1e-5)
    finally:
        window.toggle_play()
    # one tempo throughout (1.25): the music stretched at its pitch, played as is
    before = window.generations
    assert window.document.try_push(commands.SetTempo(1.25))
    assert window.wait_generated(300) and window.generations > before, window.errors
    window._update_sound_track()
    assert window.stretch_runner.wait(120)
    track = window.sound.track
    assert track.to_src is None
    assert len(track.music) == pytest.approx(len(music) / 1.25, rel=0.01)
    window.document.undo_stack.undo()
    window.document.undo_stack.undo()
