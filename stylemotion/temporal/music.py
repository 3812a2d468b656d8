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

Both follow one rule (``MusicTempo.align``): each keypose lands on the music beat its
place in the capture's beat grid calls for (grid beat n on music beat j0 + n, n times
two in half time; between grid beats in proportion), and each segment plays the tempo
that takes it from its keypose's beat to the next one's, so the dance follows the
music's beats, not only its tempo: a tempo change or a drift never leaves the
keyposes after it off the beat. The dance starts ``start_s`` into the music, j0 the
first music beat that lets it start at or after the file's start (a lead-in of silence
or a count-in is waited out); the motions the commands write hold the robot's first
pose until then, so the file's time is the music's. The lead-in (before keypose 0)
shares the first segment's tempo. Past the music's last beat its last beat period
holds. One tempo where it keeps every keypose within ONE_TEMPO_TOL_S of its beat.
Without beats on both sides (a MusicTempo made from a tempo map alone), the segment
that starts at keypose k plays at the music's tempo at the time keypose k is danced.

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
    # the music's beats as tracked and the capture's beat grid (seconds): with both,
    # align() puts each keypose on the music beat of its grid beat
    music_beats_s: tuple = ()
    grid_s: tuple = ()
    plan: "BeatPlan | None" = None              # align()'s
    bpm_hint: float | None = None               # the rough tempo the tracker was given

    def _ratio(self, bpm: float) -> float:
        return float(bpm) / self.music_beats_per_dance_beat / self.capture_bpm

    def align(self, keyposes_s, duration_s: float) -> "BeatPlan | None":
        """Each keypose on the music beat its place in the capture's grid calls for
        (grid beat n -> music beat j0 + n x music_beats_per_dance_beat, between beats
        in proportion, past either end at the end's beat period), and each segment's
        tempo the one that takes it from its keypose's beat to the next one's: the
        dance follows the music's beats, not only its tempo, so a tempo change (or a
        drift) never leaves the keyposes after it off the beat. j0, the music beat of
        grid beat 0, is the first that lets the dance start (start_s) at or after the
        file's start. One tempo throughout where that keeps every keypose within
        ONE_TEMPO_TOL_S of its beat. Sets ``plan`` and ``start_s``; None (and the
        keypose-time rule of keypose_tempo_map) without beats on both sides."""
        music = np.asarray(self.music_beats_s, float)
        grid = np.asarray(self.grid_s, float)
        if len(music) < 2 or len(grid) < 2:
            return None
        kp = np.sort(np.asarray(keyposes_s, float))
        kp = kp[(kp > 0.0) & (kp < float(duration_s))]      # as TimeWarp.build keeps them
        anchors = np.concatenate([kp, [float(duration_s)]])
        index = _fractional_index(grid, anchors)
        per = float(self.music_beats_per_dance_beat)
        for j0 in range(len(music)):
            times = _time_at_index(music, j0 + per * index)
            if np.any(np.diff(times) <= 0):
                return None
            if len(kp) == 0:
                start = float(_time_at_index(music, j0 + per * _fractional_index(grid, 0.0)))
                tempi = [float(duration_s) / (times[-1] - start)]
            else:
                tempi = list(np.diff(anchors) / np.diff(times))
                start = float(times[0] - kp[0] / tempi[0])
            if start >= -1e-9:
                break
        else:
            return None
        start = max(start, 0.0)
        end = float(times[-1])
        if len(kp) >= 2:
            one = (kp[-1] - kp[0]) / (times[len(kp) - 1] - times[0])
            landed = times[0] - kp[0] / one + kp / one
            if np.abs(landed - times[:len(kp)]).max() <= ONE_TEMPO_TOL_S and \
                    times[0] - kp[0] / one >= 0.0:
                tempi, start = [float(one)], float(times[0] - kp[0] / one)
                end = start + float(duration_s) / one
        self.plan = BeatPlan(start_s=start, keypose_music_s=tuple(times[:len(kp)]),
                             tempi=tuple(float(r) for r in tempi), end_s=end)
        self.start_s = start
        return self.plan

    @property
    def feed(self) -> list[tuple[float, float]]:
        """Timed tempo updates (time_s, ratio to the capture's tempo) in the dance's time
        (music time less start_s), the first at 0. With a beat plan (align), each
        segment's tempo is announced halfway through the segment before it."""
        if self.plan is not None:
            return self.plan.feed()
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
        if self.align(keyposes_s, duration_s) is not None:
            return self.plan.tempo_map()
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
                **({"music_bpm_hint": self.bpm_hint} if self.bpm_hint is not None else {}),
                **({"music_warning": self.warning} if self.warning else {})}


def music_tempo(path, beats_s, keyposes_s=None, duration_s: float | None = None,
                bpm_hint: float | None = None) -> MusicTempo:
    """Beats tracked in the music file ``path`` against the capture's beat grid
    ``beats_s`` (seconds); with the dance's keyposes and duration, aligned to them
    (MusicTempo.align); see the module doc. ``bpm_hint``: the music's rough tempo,
    for music whose metrical level the tracker doubts (beats.from_audio)."""
    from stylemotion import beats as beats_mod

    bpm = capture_bpm(beats_s)          # checked before the (slower) beat tracking
    music = beats_mod.from_audio(path, bpm_hint=bpm_hint)
    out = MusicTempo(path=str(path), capture_bpm=bpm,
                     bpm_map=[(float(t), float(b)) for t, b in music.tempo_map()],
                     music_beats_per_dance_beat=beats_per_dance_beat(music.tempo_bpm, bpm),
                     warning=music.metadata.get("warning"),
                     music_beats_s=tuple(float(t) for t in music.times_s),
                     grid_s=tuple(float(t) for t in np.asarray(beats_s, float)),
                     bpm_hint=bpm_hint)
    out.start_s = dance_start(music.times_s, beats_s, out.ratio_at(0.0))
    if keyposes_s is not None and duration_s is not None:
        out.align(keyposes_s, duration_s)
        length = float(music.metadata.get("duration_s") or np.inf)
        end = out.plan.end_s if out.plan is not None else np.nan
        if end > length + 60.0 / bpm:
            # the beats past the file's end are its last period carried on: said, as the
            # dance then goes on in silence
            short = (f"the music ends at {length:.1f} s and the dance at {end:.1f} s of "
                     f"it: its last {end - length:.1f} s are danced on the last beats' "
                     "period, in silence")
            out.warning = f"{out.warning}; {short}" if out.warning else short
    return out


# MusicTempo.align plays the dance at one tempo where every keypose then lands within
# this of its music beat (a steady track's beats jitter by a few milliseconds)
ONE_TEMPO_TOL_S = 0.015


@dataclass
class BeatPlan:
    """MusicTempo.align's answer: where the dance starts in the music, each keypose's
    music time, and the tempo of the segments [keypose 0 -> 1, ..., last -> end] (the
    lead-in shares the first), or one tempo."""
    start_s: float
    keypose_music_s: tuple
    tempi: tuple
    end_s: float = float("nan")     # music time of the dance's end

    def tempo_map(self):
        """The keypose tempo map (segment j + 1, from keypose j, plays tempi[j]); one
        float for one tempo."""
        if len(self.tempi) == 1:
            return self.tempi[0]
        entries = []
        for k, r in enumerate(self.tempi):
            if not entries or entries[-1][1] != r:
                entries.append((k, r))
        return entries[0][1] if len(entries) == 1 else entries

    def feed(self) -> list[tuple[float, float]]:
        """Timed updates in the dance's time: the first tempo at 0, each later one
        halfway through the segment before the one it is for (a keypose's own time
        would race the decision made there)."""
        out = [(0.0, self.tempi[0])]
        t = [k - self.start_s for k in self.keypose_music_s]
        for j in range(1, len(self.tempi)):      # tempi[j]: the segment from keypose j
            if self.tempi[j] != out[-1][1]:
                out.append((0.5 * (t[j - 1] + t[j]), self.tempi[j]))
        return out


def _fractional_index(times: np.ndarray, t) -> np.ndarray:
    """The fractional index of time(s) ``t`` in the increasing ``times`` (index i at
    times[i]), linear between them and at the end periods beyond them."""
    times = np.asarray(times, float)
    t = np.asarray(t, float)
    n = len(times)
    inside = np.interp(t, times, np.arange(n, dtype=float))
    before = (t - times[0]) / (times[1] - times[0])
    after = (n - 1) + (t - times[-1]) / (times[-1] - times[-2])
    return np.where(t < times[0], before, np.where(t > times[-1], after, inside))


def _time_at_index(times: np.ndarray, x) -> np.ndarray:
    """The inverse of _fractional_index: the time at fractional index ``x``."""
    times = np.asarray(times, float)
    x = np.asarray(x, float)
    n = len(times)
    inside = np.interp(x, np.arange(n, dtype=float), times)
    before = times[0] + x * (times[1] - times[0])
    after = times[-1] + (x - (n - 1)) * (times[-1] - times[-2])
    return np.where(x < 0, before, np.where(x > n - 1, after, inside))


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


__all__ = ["BeatPlan", "MusicTempo", "beats_per_dance_beat", "capture_bpm", "dance_start", "music_tempo",
           "with_music_lead_in"]
