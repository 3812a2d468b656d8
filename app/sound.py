"""Sound while the preview plays: the project's music and a click on every beat.

The music is the recording the beat grid was taken from (the project's beats.audio),
in source time; the preview plays output time. Each output sample reads the music at
``to_src(t_out)`` (the shown motion's time warp, linear interpolation), so the music
stays on the robot's keyposes through every tempo change. Under one tempo throughout
(a linear warp: the usual tempo variant) the music is time-stretched instead
(librosa's phase vocoder, in the background), so its pitch stays; under a tempo map
its pitch follows the tempo, as on a turntable (a key-locked stretch of a piecewise
warp is left out: for a preview the timing is what matters). The clicks fall on the timeline's output beats,
higher and louder on the downbeat, so a tempo variant can be heard without music.

The audio device is the clock while sound plays (``SoundPlayer.position_s``: what the
listener hears now, the device's buffer accounted for); the window's play timer
follows it, so picture and sound cannot drift apart. Output through miniaudio (a small
self-contained library over PulseAudio, ALSA, CoreAudio or WASAPI); with no device
(a headless machine) the preview plays silent and says why.
STYLEMOTION_SOUND_BACKEND=null plays into miniaudio's null device (tests), =none turns
sound off."""
from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass, field

import numpy as np

SAMPLE_RATE = 44100
BUFFER_MS = 60          # device buffer: the latency between a rendered block and the ear
CLICK_S = 0.03
MUSIC_GAIN = 0.8
CLICK_GAIN = 0.5


def _click(freq: float, sr: int) -> np.ndarray:
    t = np.arange(int(CLICK_S * sr)) / sr
    return (np.sin(2 * np.pi * freq * t) * np.exp(-t / 0.006)).astype(np.float32)


@dataclass
class SoundTrack:
    """What plays: music (mono samples at ``sr``, source time) read through ``to_src``,
    and clicks at ``beats_s`` (output time; ``downbeats_s`` the accented ones)."""
    sr: int = SAMPLE_RATE
    music: np.ndarray | None = None
    to_src: object = None                     # callable t_out -> t_src (None: identity)
    beats_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    downbeats_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    play_music: bool = True
    play_clicks: bool = False

    def __post_init__(self):
        self._beat = _click(1000.0, self.sr)
        self._down = _click(1600.0, self.sr)

    def render(self, t0: float, n: int) -> np.ndarray:
        """(n,) float32 samples of output time [t0, t0 + n / sr)."""
        out = np.zeros(n, np.float32)
        if n <= 0:
            return out
        if self.play_music and self.music is not None and len(self.music) > 1:
            t = t0 + np.arange(n) / self.sr
            src = t if self.to_src is None else np.asarray(self.to_src(t), float)
            pos = src * self.sr
            inside = (pos >= 0) & (pos <= len(self.music) - 1)
            i = np.clip(np.floor(pos).astype(np.int64), 0, len(self.music) - 2)
            frac = (pos - i).astype(np.float32)
            value = self.music[i] * (1 - frac) + self.music[i + 1] * frac
            out += np.where(inside, MUSIC_GAIN * value, 0.0).astype(np.float32)
        if self.play_clicks and len(self.beats_s):
            down = set(np.round(np.asarray(self.downbeats_s, float) * self.sr).astype(np.int64))
            start = int(round(t0 * self.sr))
            beats = np.asarray(self.beats_s, float)
            near = beats[(beats > t0 - CLICK_S) & (beats < t0 + n / self.sr)]
            for b in near:
                first = int(round(b * self.sr))
                sound = self._down if first in down else self._beat
                gain = CLICK_GAIN * (1.4 if first in down else 1.0)
                a, z = max(first - start, 0), min(first - start + len(sound), n)
                if z > a:
                    out[a:z] += gain * sound[a - (first - start):z - (first - start)]
        return np.clip(out, -1.0, 1.0)


def linear_ratio(warp) -> float | None:
    """The tempo of a warp that is one tempo throughout (to_src(t) = ratio * t), else
    None (a tempo map, or no warp: identity)."""
    if warp is None:
        return None
    tempi = np.asarray(warp.tempi, float)
    if len(tempi) == 0 or np.ptp(tempi) > 1e-9:
        return None
    ratio = float(tempi[0])
    if not np.allclose(np.asarray(warp.src, float), ratio * np.asarray(warp.out, float),
                       atol=1e-6):
        return None
    return ratio


def key_locked(music: np.ndarray, ratio: float) -> np.ndarray:
    """The music played ``ratio`` times faster at its own pitch (phase vocoder)."""
    import librosa
    return librosa.effects.time_stretch(np.asarray(music, np.float32), rate=float(ratio))


def load_music(path, sr: int = SAMPLE_RATE) -> np.ndarray:
    """The music file as mono float32 at ``sr`` (stylemotion.beats' reader)."""
    from stylemotion.beats import load_audio
    return load_audio(path, sr=sr)[0]


class SoundPlayer:
    """A SoundTrack played on the audio device from a given output time.

    ``start(t)`` opens the device the first time (False, with ``error`` saying why,
    when there is none); ``seek(t)`` jumps; ``stop()`` falls silent; ``position_s()``
    is the output time the listener hears. The device thread renders blocks of the
    track under a lock."""

    def __init__(self, sr: int = SAMPLE_RATE):
        self.sr = sr
        self.track = SoundTrack(sr=sr)
        self.error: str | None = None
        self._lock = threading.Lock()
        self._device = None
        self._playing = False
        self._t_next = 0.0          # output time of the next sample handed to the device
        self._start_t = 0.0         # where playing started or was sought to
        self._wall = 0.0            # perf_counter when playing started or was sought
        self._blocks = 0

    @property
    def playing(self) -> bool:
        return self._playing

    def set_track(self, **changes) -> None:
        with self._lock:
            for name, value in changes.items():
                setattr(self.track, name, value)

    def _stream(self):
        n = yield b""
        while True:
            with self._lock:
                if self._playing:
                    block = self.track.render(self._t_next, n)
                    self._t_next += n / self.sr
                    self._blocks += 1
                else:
                    block = np.zeros(n, np.float32)
            n = yield block.tobytes()

    def _open(self) -> bool:
        if self._device is not None:
            return True
        if self.error is not None:           # tried once: no device on this machine
            return False
        try:
            import miniaudio
            backend = os.environ.get("STYLEMOTION_SOUND_BACKEND", "").strip().lower()
            if backend in ("none", "off"):
                raise RuntimeError("sound turned off by STYLEMOTION_SOUND_BACKEND")
            backends = [miniaudio.Backend.NULL] if backend == "null" else None
            device = miniaudio.PlaybackDevice(
                output_format=miniaudio.SampleFormat.FLOAT32, nchannels=1,
                sample_rate=self.sr, buffersize_msec=BUFFER_MS, backends=backends,
                app_name="Stylemotion")
            stream = self._stream()
            next(stream)
            device.start(stream)
        except Exception as error:     # no library, no device, a busy device
            self.error = f"no sound device ({type(error).__name__}: {error})"
            return False
        self._device = device
        return True

    def start(self, t_out: float) -> bool:
        if not self._open():
            return False
        with self._lock:
            self._t_next = self._start_t = float(t_out)
            self._wall = time.perf_counter()
            self._playing = True
        return True

    def seek(self, t_out: float) -> None:
        with self._lock:
            self._t_next = self._start_t = float(t_out)
            self._wall = time.perf_counter()

    def stop(self) -> None:
        with self._lock:
            self._playing = False

    def position_s(self) -> float:
        """The output time being heard: real time since playing started (or was sought
        to) less the device buffer the first sample waited in, never past what the
        device has been handed (a stalled device holds the picture too). Block times
        are no clock: a device asks for blocks in bursts (miniaudio's null device ran
        60 ms ahead under load)."""
        with self._lock:
            if not self._playing:
                return self._t_next
            heard = (self._start_t + (time.perf_counter() - self._wall)
                     - BUFFER_MS / 1000.0)
            return float(min(max(heard, self._start_t), self._t_next))

    def close(self) -> None:
        with self._lock:
            self._playing = False
        if self._device is not None:
            self._device.close()
            self._device = None
