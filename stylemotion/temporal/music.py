"""Tempo from music for a dance: the music's tempo as a ratio to the capture's tempo.

``music_tempo(path, beats_s)`` tracks the beats of a music file
(``stylemotion.beats.from_audio``) and compares its tempo map with the capture's own
tempo, the median BPM of the choreography's beat grid ``beats_s``. The result,
``MusicTempo``, gives the tempo two ways, one per consumer:

* ``feed``: timed updates ``[(time_s, ratio), ...]`` in the dance's time (from its
  start, ``start_s`` into the music), what ``stylemotion.temporal.live.LiveSession`` reads
  (``stylemotion live --audio``);
* ``keypose_tempo_map(keyposes_s, duration_s)``: the keypose tempo map
  ``[(first_keypose, ratio), ...]`` that ``stylemotion.temporal.scale`` (through
  ``pipeline.generate``) reads (``stylemotion generate --audio``), or one float when
  the music's tempo does not change over the dance.

Music much faster or slower than the capture (beyond MAX_BEAT_RATIO) is danced in half
or double time: the ratio counts a dance beat per two music beats (or two per one),
given as ``music_beats_per_dance_beat`` in the report.

Both follow one rule: the segment that starts at keypose k plays at the music's
tempo at the time keypose k is danced (its output time, which the tempi before it
decide). The dance starts ``start_s`` into the music (``dance_start``): the first
beat of its grid, danced at the music's first tempo, lands on the first music beat it
can reach, after any lead-in of the music (a count-in, silence); the motions the
commands write hold the robot's first pose until then, so the file's time is the
music's. A tempo map gives the lead-in (before keypose 0) the tempo of keypose 0,
so keypose 0's time is solved for as a fixed point. After the music's last beat its
last tempo holds.

It lives in ``stylemotion.temporal`` rather than in ``stylemotion.beats`` because it
is about keypose-anchored time (segments, output times) of a choreography; beats.py
knows beat grids only.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stylemotion.errors import StylemotionError

# A dance beat to every music beat while the music is at most this much faster or slower
# than the capture; beyond, half time (a dance beat every two music beats) or double
# time, as dancers do: 176 BPM music for a 100 BPM capture is danced at 0.88, not 1.76.
MAX_BEAT_RATIO = 1.6


def capture_bpm(beats_s) -> float:
    """The capture's own tempo: the median BPM of its beat grid."""
    grid = np.asarray(beats_s, float)
    if len(grid) < 3:
        raise StylemotionError("the capture has no beat grid to compare the music's tempo "
                               "with; set the project's beats")
    return float(60.0 / np.median(np.diff(grid)))


@dataclass
class MusicTempo:
    path: str
    capture_bpm: float
    bpm_map: list              # [(time_s, bpm)], the music's tempo map as tracked
    # in music time (its first entry sits on the first beat; that tempo holds from 0)
    music_beats_per_dance_beat: float = 1.0     # 2: half time, 0.5: double time
    warning: str | None = None                  # the beat tracker's (a faint beat)
    start_s: float = 0.0       # music time at which the dance (its time 0) starts

    def _ratio(self, bpm: float) -> float:
        return float(bpm) / self.music_beats_per_dance_beat / self.capture_bpm

    @property
    def feed(self) -> list[tuple[float, float]]:
        """Timed tempo updates (time_s, ratio to the capture's tempo) in the dance's time
        (music time less start_s), the first at 0."""
        out = [(0.0, self.ratio_at(self.start_s))]
        for t, b in self.bpm_map[1:]:
            if float(t) > self.start_s + 1e-9:
                out.append((float(t) - self.start_s, self._ratio(b)))
        return out

    def ratio_at(self, t: float) -> float:
        """The music's tempo at music time ``t`` as a ratio to the capture's."""
        ratio = self.bpm_map[0][1]
        for start, bpm in self.bpm_map:
            if start <= t + 1e-9:
                ratio = bpm
        return self._ratio(ratio)

    def keypose_tempo_map(self, keyposes_s, duration_s: float):
        """[(first_keypose, ratio), ...] with each keypose's entry the music's tempo at
        the keypose's output time; a float when it is one tempo throughout."""
        kp = np.sort(np.asarray(keyposes_s, float))
        kp = kp[(kp > 0.0) & (kp < float(duration_s))]      # as TimeWarp.build keeps them
        if len(kp) == 0:
            return self.ratio_at(self.start_s)
        tempi = [self._lead_in_tempo(float(kp[0]))]
        # music time of keypose 0
        t = self.start_s + float(kp[0]) / tempi[0]
        for k in range(1, len(kp)):
            t += float(kp[k] - kp[k - 1]) / tempi[-1]
            tempi.append(self.ratio_at(t))
        entries = []
        for k, ratio in enumerate(tempi):
            if not entries or entries[-1][1] != ratio:
                entries.append((k, ratio))
        return entries[0][1] if len(entries) == 1 else entries

    def _lead_in_tempo(self, kp0: float) -> float:
        """The ratio r with r = ratio_at(start_s + kp0 / r): keypose 0 danced at the
        tempo the music has when it is danced (the earliest such time; if a change right
        there has none, the music's tempo at the dance's start)."""
        starts = [0.0] + [float(t) for t, _ in self.bpm_map[1:]] + [np.inf]
        for i, (_, bpm) in enumerate(self.bpm_map):
            r = self._ratio(bpm)
            if starts[i] - 1e-9 <= self.start_s + kp0 / r < starts[i + 1]:
                return r
        return self.ratio_at(self.start_s)

    def report(self) -> dict:
        return {"audio": self.path, "capture_bpm": round(self.capture_bpm, 4),
                "music_tempo_map": [[round(t, 4), round(b, 4)] for t, b in self.bpm_map],
                "music_beats_per_dance_beat": self.music_beats_per_dance_beat,
                "music_start_s": round(self.start_s, 4),
                **({"music_warning": self.warning} if self.warning else {})}


def music_tempo(path, beats_s) -> MusicTempo:
    """Beats tracked in the music file ``path`` against the capture's beat grid
    ``beats_s`` (seconds); see the module doc."""
    from stylemotion import beats as beats_mod

    bpm = capture_bpm(beats_s)          # checked before the (slower) beat tracking
    music = beats_mod.from_audio(path)
    out = MusicTempo(path=str(path), capture_bpm=bpm,
                     bpm_map=[(float(t), float(b)) for t, b in music.tempo_map()],
                     music_beats_per_dance_beat=beats_per_dance_beat(music.tempo_bpm, bpm),
                     warning=music.metadata.get("warning"))
    out.start_s = dance_start(music.times_s, beats_s, out.ratio_at(0.0))
    return out


def with_music_lead_in(motion, report: dict, start_s: float):
    """(motion, report) with the robot's first pose held for ``start_s`` (whole frames)
    so the motion's time is the music's (see MusicTempo.start_s); the report's times
    (keypose output times, faults, segments, duration) move with it."""
    frames = max(int(round(float(start_s) * motion.rate_hz)), 0)
    report = dict(report)
    report["music_lead_in_frames"] = frames
    if frames == 0:
        return motion, report
    shift = frames / motion.rate_hz
    if "keyposes_output_s" in report:
        report["keyposes_output_s"] = [round(float(t) + shift, 6)
                                       for t in report["keyposes_output_s"]]
    for key in ("faults", "segments"):
        if key in report:
            moved = []
            for entry in report[key]:
                entry = dict(entry)
                for name in ("start_frame", "end_frame"):
                    if name in entry:
                        entry[name] = int(entry[name]) + frames
                for name in ("start_s", "end_s"):
                    if name in entry:
                        entry[name] = float(entry[name]) + shift
                moved.append(entry)
            report[key] = moved
    if "duration_s" in report:
        report["duration_s"] = round(float(report["duration_s"]) + shift, 6)
    return motion.with_lead_in(frames), report


def dance_start(music_beats_s, dance_beats_s, ratio: float) -> float:
    """The music time at which a dance starts so that the first beat of its grid
    ``dance_beats_s`` (capture time), danced at tempo ``ratio``, falls on a music beat:
    the first beat of ``music_beats_s`` at or after that beat's time in the dance (so
    the dance never starts before the file does; it may start in a silent lead-in, its
    first beat on the music's first). 0 without beats on either side."""
    music = np.asarray(music_beats_s, float)
    grid = np.asarray(dance_beats_s, float)
    grid = grid[grid >= 0.0]
    if not len(music) or not len(grid) or not ratio > 0:
        return 0.0
    first = float(grid[0]) / ratio        # the dance's first beat, in the dance's time
    reachable = music[music >= first - 1e-9]
    return float(reachable[0] - first) if len(reachable) else 0.0


def beats_per_dance_beat(music_bpm: float, dance_bpm: float) -> float:
    """Music beats per dance beat: 1, or a power of two that brings the music's tempo
    within MAX_BEAT_RATIO of the dance's (see MAX_BEAT_RATIO)."""
    factor = 1.0
    while music_bpm / factor / dance_bpm > MAX_BEAT_RATIO:
        factor *= 2.0
    while music_bpm / factor / dance_bpm < 1.0 / MAX_BEAT_RATIO:
        factor /= 2.0
    return factor


__all__ = ["MusicTempo", "beats_per_dance_beat", "capture_bpm", "dance_start", "music_tempo",
           "with_music_lead_in"]
