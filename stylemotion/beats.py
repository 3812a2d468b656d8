"""Beats: the musical time grid that keyposes snap to and tempo changes follow.

A :class:`Beats` is an increasing array of beat times (seconds) plus the bar structure.
It comes from one of four sources:

- ``from_tempo`` / ``from_tempo_map``: a tempo (or a piecewise-constant tempo map) and an
  offset given by the user;
- ``from_list``: a beat list (text, CSV or JSON file, or an array);
- ``from_motion``: the dominant period of a capture's whole-body speed, phased so that
  beats sit on the speed minima (dancers stop at keyposes on the beat);
- ``from_audio``: beat tracking on a music file with librosa, following a changing tempo.

``synth_clicks`` writes the project's own test audio (clicks or a drum pattern with a
known, possibly changing tempo) and returns the true beat times.

A tempo map is a list of ``(time_s, bpm)`` pairs: from ``time_s`` on the tempo is
``bpm`` until the next pair. Beats follow the integrated tempo (as in a MIDI/DAW tempo
map), so a change may fall between two beats; the beat interval that straddles it is
part one tempo, part the other.
"""
from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from stylemotion.errors import StylemotionError

SOURCES = ("tempo", "list", "motion", "audio")

# Audio container suffixes libsndfile (through soundfile) reads and writes itself;
# anything else goes through audioread, which needs ffmpeg (or GStreamer) installed.
SOUNDFILE_SUFFIXES = {".wav": ("WAV", "PCM_16"), ".flac": ("FLAC", "PCM_16"),
                      ".ogg": ("OGG", "VORBIS"), ".mp3": ("MP3", "MPEG_LAYER_III"),
                      ".aiff": ("AIFF", "PCM_16"), ".aif": ("AIFF", "PCM_16")}

_AUDIO_SR = 22050
DIRECT_AUDIO_SUFFIXES = {".wav", ".flac", ".ogg", ".oga", ".mp3", ".aiff", ".aif"}
# Fewer beats than this over a whole file is no regular beat (a DC step gave 2 beats
# and a tempo of 110 BPM)
MIN_AUDIO_BEATS = 4
# Pulse clarity: the onset envelope's strongest autocorrelation at a beat lag (0.25-2 s),
# 1 for a metronome. Measured: clicks and drum kits 0.94-0.95, a waltz 0.90, syncopated
# drums 0.59, a tune with a bass 0.29; white and pink noise 0.07-0.10, and drums under
# that noise, where the tracker's beats were wrong (recall 0.1-0.2), 0.05-0.06. Below
# this the beats found are likely noise: said as a warning (not refused: quiet,
# rubato music can be that low and still be tracked).
FAINT_PULSE = 0.12


# --------------------------------------------------------------------------- Beats


@dataclass
class Beats:
    """Beat times in seconds (strictly increasing, at least two) and the bar structure.

    ``first_downbeat`` is the index in ``times_s`` of the first bar's beat 1; beats
    before it are a pick-up (anacrusis). ``metadata`` is JSON-ready (how the beats
    were found: the estimator's figures, the file they came from).
    """
    times_s: np.ndarray
    source: str
    beats_per_bar: int = 4
    first_downbeat: int = 0
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        times = np.asarray(self.times_s, dtype=float).reshape(-1)
        _check_times(times, where="beats")
        self.times_s = times
        if self.source not in SOURCES:
            raise StylemotionError(
                f"unknown beat source {self.source!r}; use one of {', '.join(SOURCES)}",
                where="beats")
        if int(self.beats_per_bar) < 1:
            raise StylemotionError(
                f"beats per bar must be at least 1 (got {self.beats_per_bar})", where="beats")
        self.beats_per_bar = int(self.beats_per_bar)
        self.first_downbeat = int(self.first_downbeat)
        if not 0 <= self.first_downbeat < len(times):
            raise StylemotionError(
                f"first downbeat index {self.first_downbeat} is outside the "
                f"{len(times)} beats", where="beats")

    def __len__(self) -> int:
        return len(self.times_s)

    @property
    def intervals_s(self) -> np.ndarray:
        return np.diff(self.times_s)

    @property
    def tempo_bpm(self) -> float:
        """The median tempo (robust to a few missed or extra beats)."""
        return float(60.0 / np.median(self.intervals_s))

    def tempo_map(self, tolerance: float | None = None) -> list[tuple[float, float]]:
        """Piecewise-constant tempo: ``(time_s, bpm)`` where the tempo changes.

        The beats are split into runs of constant tempo by optimal segmentation (each
        run a straight line beat-time vs beat-index, one penalty per change, the noise
        level estimated from the beats' own jitter; ``tolerance`` is a floor on that
        noise in seconds, 1 ms by default: the
        timing precision of a detected or typed beat). A change between two runs is placed where
        their lines meet, so a change that falls between beats is located inside the
        beat interval that straddles it. The first entry is at the first beat.
        """
        return [(t, b) for t, b, _, _ in self._segments(tolerance)]

    def tempo_at(self, t) -> np.ndarray | float:
        """Tempo (BPM) of the tempo map at time(s) ``t``."""
        tm = self.tempo_map()
        starts = np.array([s for s, _ in tm])
        bpms = np.array([b for _, b in tm])
        idx = np.clip(np.searchsorted(starts, np.asarray(t, float), side="right") - 1,
                      0, len(tm) - 1)
        out = bpms[idx]
        return float(out) if np.ndim(out) == 0 else out

    def _segments(self, tolerance: float | None = None):
        """(change_time, bpm, first_beat_index, last_beat_index) per constant-tempo run."""
        t = self.times_s
        runs = _segment_beats(t, noise_floor_s=1e-3 if tolerance is None else tolerance)
        lines = []
        for i, j in runs:
            k = np.arange(i, j + 1, dtype=float)
            period, intercept = _line_fit(k, t[i:j + 1])
            lines.append((period, intercept))
        out = []
        for n, ((i, j), (period, intercept)) in enumerate(zip(runs, lines)):
            if n == 0:
                start = float(t[0])
            else:
                p0, c0 = lines[n - 1]
                lo, hi = float(t[runs[n - 1][1]]), float(t[i])
                if abs(period - p0) > 1e-12:
                    k_cross = (c0 - intercept) / (period - p0)
                    start = float(np.clip(intercept + period * k_cross, lo, hi))
                else:  # same tempo, phase jump (a missed or extra beat): change at the beat
                    start = hi
                # Exact beat when the change sits on one (within float rounding).
                if abs(start - hi) < 1e-9:
                    start = hi
            out.append((start, float(60.0 / period), i, j))
        return out

    def nearest(self, t):
        """Index and time of the beat nearest to each time in ``t`` (scalar or array)."""
        ta = np.asarray(t, dtype=float)
        times = self.times_s
        right = np.clip(np.searchsorted(times, ta), 1, len(times) - 1)
        left = right - 1
        pick = np.where(np.abs(times[right] - ta) < np.abs(ta - times[left]), right, left)
        if ta.ndim == 0:
            return int(pick), float(times[pick])
        return pick.astype(int), times[pick]

    def is_downbeat(self, index) -> bool:
        """True when beat ``index`` is beat 1 of a bar (pick-up beats count backwards)."""
        return (int(index) - self.first_downbeat) % self.beats_per_bar == 0

    def downbeats_s(self) -> np.ndarray:
        return self.times_s[self.first_downbeat::self.beats_per_bar]

    def to_dict(self) -> dict:
        """JSON-ready; ``tempo_bpm`` and ``tempo_map`` are derived, for readers."""
        return {
            "source": self.source,
            "tempo_bpm": self.tempo_bpm,
            "tempo_map": [[t, b] for t, b in self.tempo_map()],
            "beats_per_bar": self.beats_per_bar,
            "first_downbeat": self.first_downbeat,
            "times_s": [float(x) for x in self.times_s],
            "metadata": _jsonable(self.metadata),
        }

    @classmethod
    def from_dict(cls, data: dict) -> "Beats":
        if not isinstance(data, dict) or "times_s" not in data:
            raise StylemotionError("a beats object needs a 'times_s' list", where="beats")
        return cls(times_s=np.asarray(data["times_s"], dtype=float),
                   source=data.get("source", "list"),
                   beats_per_bar=int(data.get("beats_per_bar", 4)),
                   first_downbeat=int(data.get("first_downbeat", 0)),
                   metadata=dict(data.get("metadata", {})))


# Musical tempi: a slow march is 40-60 BPM, the fastest dance music 200-300. Beyond,
# a beat is shorter than a dance can mark (5000 BPM put a beat every 1.5 frames and the
# keypose splines came out empty: a traceback).
MIN_BPM, MAX_BPM = 10.0, 400.0
# from_audio tracks the music with this much silence before it (see there)
LEAD_PAD_S = 0.1


def _check_times(times: np.ndarray, *, path=None, where="beats") -> None:
    if times.size == 0:
        raise StylemotionError("the beat list is empty; give at least two beat times "
                               "in seconds", path=path, where=where)
    if not np.all(np.isfinite(times)):
        bad = int(np.flatnonzero(~np.isfinite(times))[0])
        raise StylemotionError(f"beat {bad + 1} is not a finite number", path=path, where=where)
    if times.size < 2:
        raise StylemotionError("only one beat time; give at least two so the tempo is "
                               "defined", path=path, where=where)
    steps = np.diff(times)
    if np.any(steps <= 0):
        bad = int(np.flatnonzero(steps <= 0)[0])
        raise StylemotionError(
            f"beat times must increase: beat {bad + 2} ({times[bad + 1]:g} s) does not come "
            f"after beat {bad + 1} ({times[bad]:g} s); sort the list and remove duplicates",
            path=path, where=where)
    bpm = 60.0 / float(np.median(steps))
    if not MIN_BPM <= bpm <= MAX_BPM:
        raise StylemotionError(
            f"the beats are {float(np.median(steps)):.3g} s apart ({bpm:.4g} BPM), outside the "
            f"{MIN_BPM:g}-{MAX_BPM:g} BPM of music a dance can follow: are the times in "
            "seconds?", path=path, where=where)


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    return value


def _line_fit(k: np.ndarray, t: np.ndarray) -> tuple[float, float]:
    """Least-squares ``t = intercept + period * k``."""
    km = k.mean()
    tm = t.mean()
    dk = k - km
    period = float(np.dot(dk, t - tm) / np.dot(dk, dk))
    return period, float(tm - period * km)


def _segment_beats(t: np.ndarray, noise_floor_s: float = 1e-4) -> list[tuple[int, int]]:
    """Optimal partition of beats into constant-tempo runs ``[(first, last), ...]``.

    Each run (≥ 2 beats) is fitted by a line time-vs-index; cost = squared residuals /
    noise² + a BIC-like penalty per run. Dynamic programming over the run ends
    (vectorised over the starts with cumulative sums), O(n²) numbers, fine for songs.
    """
    n = len(t)
    if n <= 3:
        return [(0, n - 1)]
    # Noise: second differences of a constant-tempo run are pure jitter (variance 6σ²).
    d2 = np.diff(t, 2)
    mad = np.median(np.abs(d2 - np.median(d2)))
    sigma = max(1.4826 * mad / math.sqrt(6.0), noise_floor_s)
    penalty = 6.0 * math.log(n)  # in units of sigma²: a change costs ~3 parameters
    tc = t - t[0]
    k = np.arange(n, dtype=float)
    # Cumulative sums with a leading zero: S[j] = sum over beats < j.
    S1 = np.concatenate([[0.0], np.cumsum(np.ones(n))])
    Sk = np.concatenate([[0.0], np.cumsum(k)])
    Skk = np.concatenate([[0.0], np.cumsum(k * k)])
    St = np.concatenate([[0.0], np.cumsum(tc)])
    Stt = np.concatenate([[0.0], np.cumsum(tc * tc)])
    Skt = np.concatenate([[0.0], np.cumsum(k * tc)])
    best = np.full(n + 1, np.inf)   # best[j]: cost of beats [0, j)
    best[0] = 0.0
    prev = np.zeros(n + 1, dtype=int)
    for j in range(2, n + 1):       # a run covers beats [i, j), i <= j - 2
        i = np.arange(0, j - 1)
        m = S1[j] - S1[i]
        sk = Sk[j] - Sk[i]
        skk = Skk[j] - Skk[i]
        st = St[j] - St[i]
        stt = Stt[j] - Stt[i]
        skt = Skt[j] - Skt[i]
        vkk = skk - sk * sk / m
        vkt = skt - sk * st / m
        vtt = stt - st * st / m
        sse = np.maximum(vtt - np.where(vkk > 0, vkt * vkt / np.where(vkk > 0, vkk, 1), 0), 0)
        total = best[i] + sse / sigma ** 2 + penalty
        # A run must start where the previous ended (or at 0); a single beat left alone
        # cannot be a run, so best[1] stays inf and is never chosen.
        a = int(np.argmin(total))
        best[j] = total[a]
        prev[j] = i[a]
    runs = []
    j = n
    while j > 0:
        i = prev[j]
        runs.append((int(i), int(j - 1)))
        j = i
    return runs[::-1]


# --------------------------------------------------------------------------- tempo, list


def _check_bpm(bpm: float, where: str) -> float:
    try:
        value = float(bpm)
    except (TypeError, ValueError):
        raise StylemotionError(f"tempo {bpm!r} is not a number of beats per minute",
                               where=where) from None
    if not math.isfinite(value) or value <= 0:
        raise StylemotionError(f"tempo must be a positive number of beats per minute "
                               f"(got {bpm})", where=where)
    if not MIN_BPM <= value <= MAX_BPM:
        raise StylemotionError(f"tempo {value:g} BPM is outside the {MIN_BPM:g}-{MAX_BPM:g} "
                               "BPM of music a dance can follow", where=where)
    return value


def from_tempo(bpm: float, offset_s: float, duration_s: float, beats_per_bar: int = 4) -> Beats:
    """A constant tempo: beats at ``offset_s + k * 60 / bpm`` up to ``duration_s``."""
    return from_tempo_map([(float(offset_s), bpm)], duration_s, offset_s,
                          beats_per_bar=beats_per_bar)


def from_tempo_map(segments: Sequence[tuple[float, float]], duration_s: float,
                   offset_s: float = 0.0, beats_per_bar: int = 4) -> Beats:
    """Beats of a piecewise-constant tempo map ``[(time_s, bpm), ...]``.

    The first beat is at ``offset_s`` (and a downbeat); the tempo before the first
    segment's time is the first segment's. Beats are where the integrated tempo
    reaches a whole beat, up to and including ``duration_s``.
    """
    where = "tempo map"
    if not segments:
        raise StylemotionError("the tempo map is empty; give at least one time:bpm pair",
                               where=where)
    seg = []
    for item in segments:
        try:
            ts, b = item
            ts = float(ts)
        except (TypeError, ValueError):
            raise StylemotionError(f"tempo map entry {item!r} is not a (time_s, bpm) pair",
                                   where=where) from None
        seg.append((ts, _check_bpm(b, where)))
    times = [s for s, _ in seg]
    if any(b <= a for a, b in zip(times, times[1:])):
        raise StylemotionError("tempo map times must increase", where=where)
    offset_s = float(offset_s)
    duration_s = float(duration_s)
    # the first beat within the piece, or at most as long before it as the piece lasts
    # (an offset of -1e9 s asked for 12 GB of beats; NaN failed in numpy)
    if not math.isfinite(offset_s) or (math.isfinite(duration_s)
                                       and offset_s < -max(duration_s, 60.0)):
        raise StylemotionError(f"the first beat's time {offset_s:g} s is not a time within "
                               f"the piece (0 .. {duration_s:g} s)", where=where)
    if not math.isfinite(duration_s) or duration_s <= offset_s:
        raise StylemotionError(f"duration {duration_s:g} s must be after the first beat "
                               f"({offset_s:g} s)", where=where)
    # Segments that matter from the offset on; each as (start time, bpm).
    active = [(offset_s, seg[0][1])]
    for ts, b in seg:
        if ts <= offset_s:
            active[0] = (offset_s, b)
        else:
            active.append((ts, b))
    out = []
    phase0 = 0.0   # beats elapsed at the segment's start
    for n, (ts, b) in enumerate(active):
        end = active[n + 1][0] if n + 1 < len(active) else duration_s
        end = min(end, duration_s)
        if end < ts:
            break
        period = 60.0 / b
        k0 = math.ceil(phase0 - 1e-9)
        k_end = phase0 + (end - ts) / period
        last = math.floor(k_end + 1e-9)
        ks = np.arange(k0, last + 1)
        bt = ts + (ks - phase0) * period
        if n + 1 < len(active):    # the next segment owns a beat exactly at its start
            bt = bt[bt < end - 1e-9]
        out.append(bt)
        phase0 = k_end
    beats = np.concatenate(out) if out else np.zeros(0)
    beats = beats[beats <= duration_s + 1e-9]
    return Beats(beats, "tempo", beats_per_bar=beats_per_bar, first_downbeat=0,
                 metadata={"tempo_map_given": [[a, b] for a, b in seg], "offset_s": offset_s})


def parse_tempo_map(text: str) -> list[tuple[float, float]]:
    """``"0:100,20:120"`` (time_s:bpm pairs) → ``[(0.0, 100.0), (20.0, 120.0)]``."""
    pairs = []
    for part in text.replace(";", ",").split(","):
        part = part.strip()
        if not part:
            continue
        if ":" not in part:
            raise StylemotionError(f"tempo map entry {part!r} is not time:bpm "
                                   "(e.g. \"0:100,20:120\")", where="tempo map")
        a, b = part.split(":", 1)
        try:
            pairs.append((float(a), float(b)))
        except ValueError:
            raise StylemotionError(f"tempo map entry {part!r} is not two numbers time:bpm",
                                   where="tempo map") from None
        _check_bpm(pairs[-1][1], "tempo map")
    if not pairs:
        raise StylemotionError("the tempo map is empty; give time:bpm pairs like "
                               "\"0:100,20:120\"", where="tempo map")
    return pairs


def from_list(path_or_times, beats_per_bar: int = 4, first_downbeat: int = 0) -> Beats:
    """Beats from a list of times in seconds: an array, or a file.

    Files: ``.json`` (a list of numbers, an object with ``times_s``/``beats_s``/``beats``,
    or a saved :meth:`Beats.to_dict`); ``.csv`` (one row of times, or the column named
    time/times_s/beat…, else the first column; a header row is skipped; commas,
    semicolons, tabs or spaces separate); any other text: times one per line or
    comma/semicolon/space separated (an Audacity label track works: its first column),
    with ``#`` comments. Decimals use a point ('0,3' is refused, said so). Times must
    increase.
    """
    if isinstance(path_or_times, (str, Path)):
        path = Path(path_or_times)
        if not path.exists():
            raise StylemotionError("beat list file not found; check the path", path=path)
        try:
            text = path.read_text(encoding="utf-8-sig")
        except (OSError, UnicodeDecodeError) as error:
            raise StylemotionError(f"cannot read the beat list ({error}); it must be a "
                                   "text, CSV or JSON file", path=path) from None
        suffix = path.suffix.lower()
        if suffix == ".json":
            beats = _beats_from_json(text, path)
            if beats is not None:
                return beats
            times = _times_from_json(text, path)
        elif suffix == ".csv":
            times = _times_from_csv(text, path)
        else:
            times = _times_from_text(text, path)
        _check_times(times, path=path, where="beat list")
        return Beats(times, "list", beats_per_bar=beats_per_bar, first_downbeat=first_downbeat,
                     metadata={"path": str(path)})
    try:
        times = np.asarray(list(path_or_times) if not isinstance(path_or_times, np.ndarray)
                           else path_or_times, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise StylemotionError("a beat list must be numbers (seconds) or a file path",
                               where="beat list") from None
    _check_times(times, where="beat list")
    return Beats(times, "list", beats_per_bar=beats_per_bar, first_downbeat=first_downbeat)


def _beats_from_json(text: str, path: Path) -> Beats | None:
    data = _load_json(text, path)
    if isinstance(data, dict) and "times_s" in data and "source" in data:
        try:
            return Beats.from_dict(data)
        except StylemotionError as error:
            raise StylemotionError(error.message, path=path, where="beat list") from None
    return None


def _load_json(text: str, path: Path):
    try:
        return json.loads(text)
    except json.JSONDecodeError as error:
        raise StylemotionError(f"not valid JSON ({error.msg}, line {error.lineno})",
                               path=path, where="beat list") from None


def _times_from_json(text: str, path: Path) -> np.ndarray:
    data = _load_json(text, path)
    if isinstance(data, dict):
        for key in ("times_s", "beats_s", "beats", "times"):
            if key in data:
                data = data[key]
                break
        else:
            raise StylemotionError("JSON object has no 'times_s', 'beats_s' or 'beats' list",
                                   path=path, where="beat list")
    if isinstance(data, list) and data and isinstance(data[0], dict):
        data = [d.get("time_s", d.get("time")) for d in data]
    try:
        return np.asarray(data, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise StylemotionError("the JSON beat list must hold numbers (seconds)",
                               path=path, where="beat list") from None


def _times_from_csv(text: str, path: Path) -> np.ndarray:
    lines = [line for line in text.splitlines()
             if line.strip() and not line.lstrip().startswith("#")]
    if not lines:
        return np.zeros(0)
    # One row or one column of times, separated by commas, semicolons, tabs or spaces
    # (a spreadsheet in a decimal-comma locale writes semicolons): a .csv in one row
    # read as one beat, with semicolons as none.
    for n, line in enumerate(lines, start=1):
        _refuse_spaced_decimal_commas(line, path, "row", n)
    joined = "\n".join(lines)
    delimiter = next((d for d in (";", "\t", ",") if d in joined), None)
    if delimiter is None:
        rows = [line.split() for line in lines]
    else:
        rows = [[c.strip() for c in r]
                for r in csv.reader(io.StringIO(joined), delimiter=delimiter)]
    for n, row in enumerate(rows, start=1):
        for cell in row:
            if _decimal_comma(cell):
                raise _decimal_comma_error("row", n, cell, path)
    header = not _is_number(rows[0][0])
    data = rows[1:] if header else rows
    first = 2 if header else 1                     # the file row number of data[0]
    # a header that names fewer columns than the rows have: the commas are decimal ones
    if delimiter == "," and (not header or len(rows[0]) < 2):
        _refuse_comma_pairs(lines[1:] if header else lines, path, "row", first,
                            "the header names one column" if header else
                            "two times in a row: '0, 3'" if len(data) == 1 else
                            "whole numbers in two columns want a header row, e.g. "
                            "time_s,strength")
    if not data:
        return np.zeros(0)
    if not header and len(data) == 1:
        cells = [c for c in data[0] if c]
        for cell in cells:
            if not _is_number(cell):
                raise StylemotionError(f"row 1: {cell!r} is not a time in seconds",
                                       path=path, where="beat list")
        return np.asarray([float(c) for c in cells], dtype=float)
    col = 0
    if header:
        names = [h.strip().lower() for h in rows[0]]
        col = next((c for c, name in enumerate(names) if name.startswith("time")
                    or name.startswith("beat") or name in ("t", "s")), 0)
    values = []
    for n, row in enumerate(data, start=first):
        cell = row[col].strip() if col < len(row) else ""
        if not _is_number(cell):
            raise StylemotionError(f"row {n}: {cell!r} is not a time in seconds",
                                   path=path, where="beat list")
        values.append(float(cell))
    return np.asarray(values, dtype=float)


def _times_from_text(text: str, path: Path) -> np.ndarray:
    values = []
    lines = [(n, line.split("#", 1)[0].strip()) for n, line in enumerate(text.splitlines(), 1)]
    lines = [(n, line) for n, line in lines if line]
    if lines:
        _refuse_comma_pairs([line for _, line in lines], path, "line", lines[0][0],
                            "two times on a line: '0, 3'")
    for n, line in lines:
        if "\t" in line:   # label track: start, end, label — the start is the beat
            fields = [line.split("\t")[0].strip()]
        elif ";" in line:   # semicolons separate: a comma in a field is a decimal one
            fields = [f.strip() for f in line.split(";") if f.strip()]
        else:
            _refuse_spaced_decimal_commas(line, path, "line", n)
            fields = [f for f in line.replace(",", " ").split() if f]
        for f in fields:
            if _decimal_comma(f):
                raise _decimal_comma_error("line", n, f, path)
            if not _is_number(f):
                raise StylemotionError(f"line {n}: {f!r} is not a time in seconds",
                                       path=path, where="beat list")
            values.append(float(f))
    return np.asarray(values, dtype=float)


def _decimal_comma(text: str) -> bool:
    """'0,3', '-1,25': a number written with a decimal comma."""
    whole, comma, decimals = text.strip().lstrip("+-").partition(",")
    return bool(comma) and whole.isdigit() and decimals.isdigit()


def _decimal_comma_error(unit: str, n: int, text: str, path: Path) -> StylemotionError:
    return StylemotionError(f"{unit} {n}: {text!r} has a decimal comma; decimals must use a "
                            f"point ({text.strip().replace(',', '.')})",
                            path=path, where="beat list")


def _refuse_spaced_decimal_commas(line: str, path: Path, unit: str, n: int) -> None:
    """'0,3 0,9 1,5': spaces separate, so each comma is a decimal one."""
    fields = line.split()
    if len(fields) > 1:
        bad = next((f for f in fields if _decimal_comma(f)), None)
        if bad is not None:
            raise _decimal_comma_error(unit, n, bad, path)


def _refuse_comma_pairs(lines: list[str], path: Path, unit: str, first: int,
                        hint: str) -> None:
    """Every line two whole numbers joined by a comma ('0,3'): decimal commas, most
    likely, which read as 0 s and 3 s ("beat 2 (0 s) does not come after beat 1 (0 s)")."""
    if lines and all(_decimal_comma(line) for line in lines):
        text = lines[0].strip()
        raise StylemotionError(
            f"{unit} {first}: {text!r} looks like {text.replace(',', '.')} s written with a "
            f"decimal comma: decimals must use a point ({hint})", path=path, where="beat list")


def _is_number(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


# --------------------------------------------------------------------------- motion


def from_motion(speed: np.ndarray, rate_hz: float, bpm_range=(50, 180),
                beats_per_bar: int = 4, prior_bpm: float = 100.0) -> Beats:
    """Beats from a whole-body speed signal (e.g. mean joint speed norm), at ``rate_hz``.

    Dancers stop at keyposes on the beat, once per beat or every other beat, so the
    speed has deep minima every *stop period* S. Step 1 finds S: candidates are the
    autocorrelation peaks of the speed for periods from one fastest beat to two slowest
    beats of ``bpm_range``; S is the shortest candidate whose grid puts every point on a
    deep minimum (checked by folding the speed over two candidate periods: both phases
    must be near the bottom of the folded profile). A half-beat sub-structure (shallow
    dips between stops) is thereby not taken for the stop period, and a dance that
    stops every beat is not read at a multiple of its period.

    Step 2, the octave: the beat period is S (a stop on every beat) or S/2 (a stop on
    every other beat). Only those in ``bpm_range`` count; when both do, the tempo
    nearer ``prior_bpm`` on a log scale wins (the motion alone cannot tell a stop on
    every beat at 65 BPM from a stop on every other beat at 130 BPM: give
    ``bpm_range`` to settle it; with the default prior the switch is at a stop every
    0.85 s, i.e. ~71 stops a minute). Step 3: period and phase are refined by a robust
    line fit through the actual speed minima, so the beats (a constant-tempo grid over
    the signal) sit on the stops; with a stop every other beat, stops are on the even
    beats (``metadata["first_stop_beat"]``, taken as the first downbeat).
    ``metadata["clean_stop_pattern"]`` is False when no candidate had deep minima on
    every beat (free dance): the tempo is then the strongest periodicity, a weaker guess.
    """
    from scipy import ndimage, signal

    where = "tempo from motion"
    x = np.asarray(speed, dtype=float).reshape(-1)
    rate_hz = float(rate_hz)
    if not math.isfinite(rate_hz) or rate_hz <= 0:
        raise StylemotionError(f"frame rate must be positive (got {rate_hz})", where=where)
    try:
        lo_bpm, hi_bpm = (float(v) for v in bpm_range)
    except (TypeError, ValueError):
        raise StylemotionError(f"tempo range {bpm_range!r} must be two BPM values",
                               where=where) from None
    if not 0 < lo_bpm < hi_bpm:
        raise StylemotionError(f"tempo range {bpm_range} must be two increasing positive "
                               "BPM values", where=where)
    prior_bpm = _check_bpm(prior_bpm, where)
    good = np.isfinite(x)
    if good.sum() < 2:
        raise StylemotionError("the speed signal is empty", where=where)
    if not good.all():   # gaps (lost markers): interpolate so the period survives
        idx = np.arange(len(x))
        x = np.interp(idx, idx[good], x[good])
    n = len(x)
    lag_min = 60.0 / hi_bpm * rate_hz          # fastest beat
    beat_lag_max = 60.0 / lo_bpm * rate_hz     # slowest beat
    if n < 3 * beat_lag_max:
        raise StylemotionError(
            f"the motion is too short ({n / rate_hz:.1f} s) to find a tempo down to "
            f"{lo_bpm:g} BPM; it needs at least {3 * beat_lag_max / rate_hz:.1f} s "
            "(or give the tempo and offset, or a beat list)", where=where)
    if np.ptp(x) <= 1e-12 * max(1.0, np.abs(x).max()):
        raise StylemotionError("the motion has constant speed: no beat to find; give the "
                               "tempo and offset or a beat list", where=where)
    # Light smoothing against mocap jitter: well below the fastest beat period.
    xs = ndimage.gaussian_filter1d(x, sigma=max(1.0, lag_min / 16.0), mode="nearest")
    xc = xs - xs.mean()
    nfft = 1 << int(math.ceil(math.log2(2 * n)))
    spec = np.fft.rfft(xc, nfft)
    acf = np.fft.irfft(spec * np.conj(spec), nfft)[:n]
    acf = acf / (acf[0] * (n - np.arange(n)) / n)    # unbiased, normalised
    # Stop periods up to two slowest beats, but with at least 2.5 periods in the signal.
    hi_lag = min(n - 2, int(math.ceil(min(2 * beat_lag_max, n / 2.5))) + 1)
    lo_lag = max(1, int(math.floor(lag_min)))
    peaks, _ = signal.find_peaks(acf[: hi_lag + 2])
    peaks = peaks[(peaks >= lo_lag) & (peaks <= hi_lag)]
    if len(peaks) == 0:
        raise StylemotionError(
            f"no periodic stop pattern between {lo_bpm:g} and {hi_bpm:g} BPM in the "
            "motion; give the tempo and offset or a beat list", where=where)
    heights = acf[peaks]
    top = heights.max()
    cands = sorted(float(_parabolic_peak(acf, p)) for p, h in zip(peaks, heights)
                   if h >= 0.5 * top and h > 0)
    chosen = None
    tried = []
    for lag in cands:
        ok, phase, depth = _minima_consistent(xs, lag)
        tried.append({"stops_per_min": 60.0 * rate_hz / lag, "consistent": bool(ok),
                      "depth": float(depth)})
        if ok:
            chosen = (lag, phase)
            break
    clean = chosen is not None
    if chosen is None:   # no clean stop pattern: the strongest periodicity
        lag = float(_parabolic_peak(acf, int(peaks[np.argmax(heights)])))
        chosen = (lag, _minima_consistent(xs, lag)[1])
    lag, phase = chosen
    stop_s, stop_offset_s, minima = _refine_on_minima(xs, rate_hz, lag, phase)
    # The octave: a stop on every beat, or on every other beat.
    options = [m for m in (1, 2) if lo_bpm <= 60.0 * m / stop_s <= hi_bpm]
    if not options:   # (the stop period lies in range by construction; be safe)
        options = [1 if 60.0 / stop_s >= lo_bpm else 2]
    every = min(options, key=lambda m: abs(math.log(60.0 * m / stop_s / prior_bpm)))
    period_s = stop_s / every
    duration_s = (n - 1) / rate_hz
    k0 = math.ceil(-stop_offset_s / period_s - 1e-9)
    k1 = math.floor((duration_s - stop_offset_s) / period_s + 1e-9)
    times = stop_offset_s + np.arange(k0, k1 + 1) * period_s
    keep = (times >= -1e-9) & (times <= duration_s + 1e-9)
    on_stop = (np.arange(k0, k1 + 1) % every == 0)[keep]
    times = times[keep]
    # With a stop every other beat, the stops are on beats 1 and 3 of the bar (the
    # strong beats) more often than on 2 and 4: guess the first stop is a downbeat.
    first_stop = int(np.argmax(on_stop)) if on_stop.any() else 0
    return Beats(times, "motion", beats_per_bar=beats_per_bar,
                 first_downbeat=first_stop if every == 2 else 0,
                 metadata={"rate_hz": rate_hz, "bpm_range": [lo_bpm, hi_bpm],
                           "prior_bpm": prior_bpm, "candidates": tried,
                           "clean_stop_pattern": clean,
                           "stop_period_s": stop_s, "stops_every_beats": every,
                           "first_stop_beat": first_stop,
                           "minima_s": [float(m) for m in minima]})


def _parabolic_peak(y: np.ndarray, i: int) -> float:
    if 0 < i < len(y) - 1:
        a, b, c = y[i - 1], y[i], y[i + 1]
        den = a - 2 * b + c
        if den < 0:
            return i + 0.5 * (a - c) / den
    return float(i)


def _fold(x: np.ndarray, period: float, bins: int) -> np.ndarray:
    """Mean of ``x`` at each phase bin of ``period`` (frames, fractional)."""
    phase = (np.arange(len(x)) % period) / period
    b = np.minimum((phase * bins).astype(int), bins - 1)
    sums = np.bincount(b, weights=x, minlength=bins)
    counts = np.maximum(np.bincount(b, minlength=bins), 1)
    return sums / counts


def _minima_consistent(xs: np.ndarray, lag: float) -> tuple[bool, float, float]:
    """Do beats every ``lag`` frames all sit on deep speed minima?

    Fold over two periods: the beat phase (the profile's minimum) and the phase one
    period later must both be near the bottom (depth ≥ 0.85 of the profile's range).
    Returns (consistent, beat phase in frames, the shallower depth).
    """
    bins = max(8, min(64, int(2 * lag / 2)))
    prof2 = _fold(xs, 2 * lag, 2 * bins)
    lo, hi = prof2.min(), prof2.max()
    if hi - lo <= 0:
        return False, 0.0, 0.0
    # Beat phase from the single-period fold (the two halves averaged).
    prof1 = 0.5 * (prof2[:bins] + prof2[bins:])
    b = int(np.argmin(prof1))
    d1 = (hi - prof2[b]) / (hi - lo)
    d2 = (hi - prof2[b + bins]) / (hi - lo)
    depth = min(d1, d2)
    return depth >= 0.85, (b + 0.5) / bins * lag, depth


def _refine_on_minima(xs: np.ndarray, rate_hz: float, lag: float, phase: float):
    """Line fit (robust) through the speed minima near each beat of the coarse grid.

    The speed is smoothed in proportion to the period (a dancer's stop is a broad,
    flat minimum; its centre is what counts) and each minimum is the vertex of a
    least-squares parabola over ±1/6 period around the lowest sample."""
    from scipy import ndimage

    n = len(xs)
    xs = ndimage.gaussian_filter1d(xs, sigma=max(1.0, lag / 14.0), mode="nearest")
    half = max(2, int(round(lag / 4)))
    fit = max(2, int(round(lag / 6)))
    centers = np.arange(phase, n, lag)
    mins = []
    ks = []
    for k, c in enumerate(centers):
        c = int(round(c))
        a, b = max(0, c - half), min(n, c + half + 1)
        if b - a < 3:
            continue
        j = a + int(np.argmin(xs[a:b]))
        if j - fit < 0 or j + fit >= n:
            continue   # a stop cut by the ends of the capture
        u = np.arange(-fit, fit + 1, dtype=float)
        c2, c1, _ = np.polyfit(u, xs[j - fit: j + fit + 1], 2)
        if c2 <= 0:
            continue   # no minimum here (the dancer did not stop on this beat)
        vertex = -c1 / (2 * c2)
        if abs(vertex) > fit:
            continue
        mins.append(j + vertex)
        ks.append(k)
    if len(mins) < 3:
        return lag / rate_hz, phase / rate_hz, []
    ks = np.asarray(ks, float)
    ms = np.asarray(mins, float)
    keep = np.ones(len(ks), bool)
    for _ in range(5):   # drop beats whose minimum is far off the line (missed stops)
        period, intercept = _line_fit(ks[keep], ms[keep])
        resid = ms - (intercept + period * ks)
        scale = max(1.4826 * np.median(np.abs(resid[keep])), 0.5)
        new = np.abs(resid) <= 3 * scale
        if new.sum() < 3 or np.array_equal(new, keep):
            break
        keep = new
    period, intercept = _line_fit(ks[keep], ms[keep])
    return period / rate_hz, intercept / rate_hz, ms[keep] / rate_hz


# --------------------------------------------------------------------------- audio


def load_audio(path, sr: int = _AUDIO_SR) -> tuple[np.ndarray, int]:
    """Mono float audio resampled to ``sr``; StylemotionError when it cannot be read."""
    path = Path(path)
    if not path.exists():
        raise StylemotionError("audio file not found; check the path", path=path)
    if path.is_dir():
        raise StylemotionError("is a folder, not an audio file", path=path)
    import warnings

    import librosa

    try:
        with warnings.catch_warnings():
            # librosa warns when it falls back to audioread; the error below says why.
            warnings.simplefilter("ignore")
            y, sr_out = librosa.load(str(path), sr=sr, mono=False)
    except Exception as error:  # soundfile, audioread and decoder errors all land here
        if "not finite" in str(error):
            raise StylemotionError("the audio has samples that are not numbers (NaN or "
                                   "infinite): the file is damaged", path=path) from None
        if path.suffix.lower() in DIRECT_AUDIO_SUFFIXES:
            # a format read directly that fails to decode: no decoder would help
            hint = "the file is damaged or is not audio"
        else:
            hint = ("WAV, FLAC, OGG/Vorbis and MP3 are read directly; other formats "
                    "(M4A/AAC, WMA, OPUS in some builds) need ffmpeg installed")
        detail = f"{type(error).__name__}: {error}" if str(error) else type(error).__name__
        raise StylemotionError(f"cannot read audio ({detail}); {hint}", path=path) from None
    if y.size == 0:
        raise StylemotionError("the audio file has no samples", path=path)
    return _mono(y).astype(np.float32), int(sr_out)


def _mono(y: np.ndarray) -> np.ndarray:
    """The channels' mean, without a constant (DC) offset; the loudest channel where
    the mean cancels (channels in opposite polarity, a wiring fault any stereo player
    still sounds: their mean was read as silence)."""
    y = np.atleast_2d(np.asarray(y, float))
    y = y - y.mean(axis=1, keepdims=True)
    mono = y.mean(axis=0)
    rms = np.sqrt(np.mean(y ** 2, axis=1))
    if len(y) > 1 and np.sqrt(np.mean(mono ** 2)) < 0.1 * rms.max():
        return y[int(np.argmax(rms))]
    return mono


def from_audio(path, bpm_hint: float | None = None, beats_per_bar: int = 4,
               progress=None) -> Beats:
    """Beats and a (changing) tempo from a music file, by librosa.

    Formats: WAV, FLAC, OGG/Vorbis, AIFF and MP3 are decoded by libsndfile (through
    soundfile, libsndfile ≥ 1.1 for MP3) with no extra software; anything else (M4A/AAC,
    WMA, …) falls back to audioread and needs ffmpeg on the PATH.

    Method: onset strength (librosa.onset.onset_strength); a local tempo per frame from
    the tempogram (librosa.feature.tempo with ``aggregate=None``, a prior centred on
    ``bpm_hint`` or 120 BPM); dynamic-programming beat tracking that follows that
    time-varying tempo (librosa.beat.beat_track with a per-frame ``bpm`` array); a
    second pass with the tempo map measured from the first pass's beats, which locates
    a tempo step sharply; each beat is moved to the onset peak nearest it on a
    fine (2.9 ms) onset envelope. Then what the DP tracker gets wrong on fast or
    changing music is repaired: runs tracked at half tempo (the off-beats between
    the beats as strong as the beats) are doubled and tracked again along the doubled
    grid (_double_half_tempo; an off-beat counts as a beat only if it has onsets below
    300 Hz too, as a kick, a snare's body or a bass note has and a hi-hat has not), and
    a grid whose every second beat has no such onset (eighth-note hats taken for beats)
    is halved (_halve_double_tempo); at a large tempo change, a beat left on no onset is
    dropped and skipped beats put back (_repair_grid); a beat on no onset (a rest)
    sits evenly between the beats heard around it, and a rest one beat from either
    end does not end the grid (_trim_and_extend). The bar's first beat is the beat phase with the
    strongest low-frequency onsets (kick / accent). ``progress(fraction)`` is called
    between stages.
    """
    import librosa
    from scipy import ndimage

    def report(f):
        if progress is not None:
            progress(f)

    path = Path(path)
    y, sr = load_audio(path)
    duration_s = len(y) / sr
    if duration_s < 3.0:
        raise StylemotionError(f"the audio is only {duration_s:.1f} s long; beat tracking "
                               "needs at least 3 s", path=path)
    if float(np.max(np.abs(y))) < 1e-4:
        raise StylemotionError("the audio is silent: no beat to find", path=path)
    start_bpm = 120.0 if bpm_hint is None else _check_bpm(bpm_hint, "tempo hint")
    report(0.05)
    # A beat on the file's first sample has no onset to rise from (the envelope is a
    # difference from the frame before): tracked with LEAD_PAD_S of silence before it,
    # the times then taken back (a click track lost its first beat, 29 of 30 found).
    pad = int(round(LEAD_PAD_S * sr))
    y = np.concatenate([np.zeros(pad, dtype=y.dtype), y])
    duration_s += pad / sr
    hop = 256
    oenv = librosa.onset.onset_strength(y=y, sr=sr, hop_length=hop)
    report(0.3)
    if float(oenv.max()) <= 0:
        raise StylemotionError("no onsets in the audio: no beat to find", path=path)
    # Pass 1: local tempo (a 6 s tempogram window, shorter than librosa's 8 s, so a
    # tempo step shows quickly; a 2 s median filter removes brief octave flips).
    local = librosa.feature.tempo(onset_envelope=oenv, sr=sr, hop_length=hop,
                                  start_bpm=start_bpm, std_bpm=1.0, ac_size=6.0,
                                  max_tempo=320.0, aggregate=None)
    local = _median_smooth(np.asarray(local, float).reshape(-1), int(round(2.0 * sr / hop)))
    _, frames = librosa.beat.beat_track(onset_envelope=oenv, sr=sr, hop_length=hop,
                                        bpm=local, tightness=100, trim=False, units="frames")
    report(0.55)
    fine_hop = 64
    fine = librosa.onset.onset_strength(y=y, sr=sr, hop_length=fine_hop, n_fft=512,
                                        n_mels=64, fmax=sr / 2)
    # the same onsets below 300 Hz (kick, snare body, bass): what a beat has and a
    # hi-hat has not (LOW_BAND_HZ); the same hop, so its frames are the fine ones
    # (a 46 ms window: a longer one still holds the last kick when a fast snare comes)
    low = librosa.onset.onset_strength(y=y, sr=sr, hop_length=fine_hop, n_fft=1024,
                                       n_mels=12, fmax=LOW_BAND_HZ)
    times = _refine_to_onsets(librosa.frames_to_time(frames, sr=sr, hop_length=hop),
                              fine, sr / fine_hop)
    times = _trim_and_extend(times, fine, sr / fine_hop, duration_s)
    frame_t = librosa.frames_to_time(np.arange(len(oenv)), sr=sr, hop_length=hop)

    def track_along(grid, robust=False):
        """Pass 2: the DP tracker again with the tempo map of ``grid`` as the per-frame
        tempo (None when too few beats come out). ``robust``: the tempo a running median
        of its intervals (over HALF_TEMPO_RUN), which a stray beat does not move."""
        if robust:
            ibi = ndimage.median_filter(np.diff(grid), size=HALF_TEMPO_RUN, mode="nearest")
            bpm = np.interp(frame_t, 0.5 * (grid[1:] + grid[:-1]), 60.0 / ibi)
        else:
            bpm = np.asarray(Beats(grid, "audio").tempo_at(frame_t), float)
        _, found = librosa.beat.beat_track(onset_envelope=oenv, sr=sr, hop_length=hop,
                                           bpm=bpm, tightness=400, trim=False,
                                           units="frames")
        out = _refine_to_onsets(librosa.frames_to_time(found, sr=sr, hop_length=hop),
                                fine, sr / fine_hop)
        out = _trim_and_extend(out, fine, sr / fine_hop, duration_s)
        return out if len(out) >= 4 else None

    passes = 1
    if len(times) >= 4 and (second := track_along(times)) is not None:
        times, passes = second, 2
    times, doubled = _double_half_tempo(times, fine, sr / fine_hop, bpm_hint, low)
    if doubled:
        # tracked again along the doubled grid: where the tracker itself switched
        # between half and full tempo, the beat at the switch was neither
        third = track_along(np.unique(times), robust=True)
        if third is not None:
            times, passes = third, passes + 1
    times = _repair_grid(np.unique(times), fine, sr / fine_hop)
    times, halved = _halve_double_tempo(times, low, sr / fine_hop, bpm_hint)
    report(0.9)
    times = np.unique(np.round(times, 6))
    if len(times) < MIN_AUDIO_BEATS:
        raise StylemotionError(f"no regular beat found in the audio ({len(times)} beat(s) "
                               "in the whole file)", path=path)
    times = times[times >= pad / sr - 0.02]       # none in the padding's silence
    downbeat = _first_downbeat(y, sr, times, beats_per_bar)
    clarity = pulse_clarity(oenv, sr / hop)
    # back to the file's time (a beat on its first sample: within 20 ms of it)
    times = np.maximum(times - pad / sr, 0.0)
    duration_s -= pad / sr
    y = y[pad:]
    if len(times) > MIN_AUDIO_BEATS and times[0] < 0.03 and not _loud_at(y, sr, times):
        # the step from the padding's silence into a noise floor is an onset too: a
        # beat there is kept only if the audio is as loud as at the other beats
        times = times[1:]
        downbeat = (downbeat - 1) % beats_per_bar
    metadata = {"path": str(path), "duration_s": duration_s, "sr": sr, "passes": passes,
                "bpm_hint": bpm_hint, "half_tempo_doubled": doubled,
                "double_tempo_halved": halved,
                "pulse_clarity": round(clarity, 4)}
    if clarity < FAINT_PULSE:
        metadata["warning"] = (
            f"the beat is faint (pulse clarity {clarity:.2f}; music with a clear beat gives "
            "0.3 or more, noise under 0.1): the beats found may be noise; check the grid "
            "against the music, or give the beats as a list")
    report(1.0)
    return Beats(times, "audio", beats_per_bar=beats_per_bar, first_downbeat=downbeat,
                 metadata=metadata)


def _loud_at(y: np.ndarray, sr: int, times: np.ndarray, window_s: float = 0.03) -> bool:
    """Whether the audio's RMS over the window_s after times[0] is at least 30 % of the
    median RMS after the other beats."""
    w = max(int(window_s * sr), 1)

    def rms(t):
        a = int(t * sr)
        seg = np.asarray(y[a:a + w], float)
        return float(np.sqrt(np.mean(seg ** 2))) if len(seg) else 0.0
    others = [rms(t) for t in times[1:]]
    return rms(times[0]) >= 0.3 * float(np.median(others))


def pulse_clarity(onset_envelope: np.ndarray, frame_rate: float) -> float:
    """The onset envelope's normalised autocorrelation at its strongest lag between
    0.25 and 2 s (see FAINT_PULSE)."""
    x = np.asarray(onset_envelope, float) - float(np.mean(onset_envelope))
    lo, hi = int(0.25 * frame_rate), int(2.0 * frame_rate)
    if len(x) <= hi or not np.any(x):
        return 0.0
    spectrum = np.fft.rfft(x, 2 * len(x))
    ac = np.fft.irfft(spectrum * np.conj(spectrum))[:len(x)]
    return float(ac[lo:hi + 1].max() / ac[0])


def _median_smooth(x: np.ndarray, width: int) -> np.ndarray:
    from scipy import ndimage
    width = max(1, width | 1)
    return ndimage.median_filter(x, size=width, mode="nearest")


def _refine_to_onsets(times: np.ndarray, fine: np.ndarray, fine_rate: float) -> np.ndarray:
    """Move each beat to the strongest onset peak within ±min(60 ms, 15 % of a beat)."""
    if len(times) < 2:
        return times
    ibi = np.diff(times)
    ibi = np.concatenate([[ibi[0]], np.minimum(ibi[:-1], ibi[1:]), [ibi[-1]]]) \
        if len(ibi) > 1 else np.array([ibi[0], ibi[0]])
    out = times.copy()
    n = len(fine)
    for i, t in enumerate(times):
        w = min(0.06, 0.15 * ibi[i])
        a = max(0, int(math.floor((t - w) * fine_rate)))
        b = min(n, int(math.ceil((t + w) * fine_rate)) + 1)
        if b - a < 3:
            continue
        j = a + int(np.argmax(fine[a:b]))
        if fine[j] <= 0:
            continue
        out[i] = (j + _parabolic_peak(fine, j) - j) / fine_rate
    return out


# A fast beat (above ~170 BPM) is often tracked at half tempo: every second beat is
# then heard as an off-beat. Off-beats between the tracked beats as strong as the beats
# themselves mean the true beat is twice as fast (measured on clicks and drum kits
# 60-200 BPM: tracked at the right tempo the eighths between beats reach at most 0.3 of
# the beats' onset strength, tracked at half tempo 0.9-1.1).
HALF_TEMPO_RATIO = 0.6
HALF_TEMPO_RUN = 9        # intervals: the decision is a median over about two bars
MAX_DOUBLED_BPM = 240.0


def _double_half_tempo(times: np.ndarray, fine: np.ndarray, fine_rate: float,
                       bpm_hint: float | None, low: np.ndarray | None = None
                       ) -> tuple[np.ndarray, bool]:
    """The beat grid with a beat inserted between each pair of beats that were tracked
    at half tempo (see HALF_TEMPO_RATIO), decided per interval over a run of about two
    bars, so a dance whose music speeds up past the tracker's range keeps both parts.
    With a tempo hint, only towards it. ``low``: the low-band onset envelope
    (LOW_BAND_HZ) on the fine frames; an off-beat as strong there as the beats is a beat
    too (a snare between kicks, a bass note on every beat), one with nothing there is a
    hi-hat, never a beat, however strong its flux. Returns (times, whether any was
    inserted)."""
    if len(times) < HALF_TEMPO_RUN:
        return times, False
    ibi = np.diff(times)
    mids = 0.5 * (times[1:] + times[:-1])
    merged = np.empty(2 * len(times) - 1)
    merged[0::2], merged[1::2] = times, mids
    found = _refine_to_onsets(merged, fine, fine_rate)[1::2]
    from scipy import ndimage

    def ratio_of(env):
        beat = _onset_strength_at(times, env, fine_rate)
        mid = _onset_strength_at(found, env, fine_rate)
        local = ndimage.median_filter(0.5 * (beat[1:] + beat[:-1]), size=HALF_TEMPO_RUN,
                                      mode="nearest")
        return np.minimum(mid / np.maximum(local, 1e-12), 2.0)
    strength = ratio_of(fine)
    if low is not None and _carries_beats(low, times, fine_rate):
        in_low = ratio_of(low)
        strength = np.where(in_low < LOW_BAND_OFFBEAT, 0.0, np.maximum(strength, in_low))
    # an off-beat found away from the midpoint is no beat (syncopation, a flam)
    ratio = np.where(np.abs(found - mids) < 0.1 * ibi, strength, 0.0)
    # the mean over a run: a pattern whose every second off-beat is the strong one
    # (kick on 1, a quiet 3) is doubled throughout, not every other interval
    score = ndimage.uniform_filter1d(ratio, size=HALF_TEMPO_RUN, mode="nearest")
    # and a few beats missed inside a run tracked at the right tempo: an interval
    # twice its neighbours' with a beat-strong onset at its middle
    gap = (ibi > 1.7 * ndimage.median_filter(ibi, size=HALF_TEMPO_RUN, mode="nearest")) \
        & (ratio >= HALF_TEMPO_RATIO)
    half = ((score >= HALF_TEMPO_RATIO) | gap) & (60.0 / ibi * 2.0 <= MAX_DOUBLED_BPM)
    if bpm_hint is not None:
        bpm = 60.0 / ibi
        half &= np.abs(np.log2(2.0 * bpm / bpm_hint)) < np.abs(np.log2(bpm / bpm_hint))
    if not half.any():
        return times, False
    return np.sort(np.concatenate([times, found[half]])), True


# Beats carry low frequencies (a kick, a snare's body, a bass note), hi-hats do not: in
# the onsets below LOW_BAND_HZ the eighth-note hats between the beats of a drum kit
# reach at most 0.10 of their neighbours' strength (rock patterns 60-110 BPM, hats
# -22 to -12 dB), a kit's own beats 0.7-1.4 of theirs (kick against snare) and a
# click track's about 1. A grid whose every second beat is that weak is tracked at
# twice the tempo (the hats taken for beats): it is halved. Measured on onsets in
# log-power (librosa), where a quiet hat rises as far above silence as a kick does,
# the full band could not tell them apart.
LOW_BAND_HZ = 300.0
LOW_BAND_OFFBEAT = 0.3     # below this share of the beats' low band: no beat
MIN_HALVED_BPM = 40.0
# The low band decides only where the beats stand out in it (their onsets this many
# times the envelope's median): woodblocks or clicks leave it to noise.
LOW_BAND_SALIENCE = 3.0


def _carries_beats(low: np.ndarray, times: np.ndarray, fine_rate: float) -> bool:
    at_beats = float(np.median(_onset_strength_at(times, low, fine_rate)))
    return at_beats > LOW_BAND_SALIENCE * max(float(np.median(low)), 1e-12)


def _halve_double_tempo(times: np.ndarray, low: np.ndarray, fine_rate: float,
                        bpm_hint: float | None) -> tuple[np.ndarray, bool]:
    """The beat grid without the beats of every run where each second beat has no
    low-band onset beside its neighbours' (LOW_BAND_OFFBEAT) for at least two bars of
    the halved tempo (4 weak beats in a row, every other beat; 2 at either end of the
    grid). With a tempo hint, only
    towards it. Returns (times, whether any was removed)."""
    if len(times) < 9 or not _carries_beats(low, times, fine_rate):
        return times, False
    s = _onset_strength_at(times, low, fine_rate)
    level = float(np.median(s))
    if level <= 0:
        return times, False
    around = 0.5 * (s[:-2] + s[2:])
    weak = np.zeros(len(times), bool)
    # weak beside strong neighbours (each of them carrying a beat's low band)
    weak[1:-1] = (s[1:-1] < LOW_BAND_OFFBEAT * around) \
        & (np.minimum(s[:-2], s[2:]) >= LOW_BAND_OFFBEAT * level)
    drop = np.zeros(len(times), bool)
    for parity in (0, 1):
        idx = np.arange(parity, len(times), 2)
        w = weak[idx]
        # runs of consecutive weak beats on this parity, the other parity not weak
        k = 0
        while k < len(idx):
            if not w[k]:
                k += 1
                continue
            e = k
            while e + 1 < len(idx) and w[e + 1]:
                e += 1
            run = idx[k:e + 1]
            others = np.clip(np.concatenate([run - 1, run + 1]), 0, len(times) - 1)
            # (at either end of the grid, where the tracker is weakest, two are enough)
            at_end = run[0] <= 1 or run[-1] >= len(times) - 2
            if e - k + 1 >= (2 if at_end else 4) and not weak[others].any():
                span = np.diff(times[run[0]:run[-1] + 1])
                halved_bpm = 60.0 / (2.0 * float(np.median(span)))
                towards = bpm_hint is None or abs(np.log2(halved_bpm / bpm_hint)) \
                    < abs(np.log2(2.0 * halved_bpm / bpm_hint))
                if halved_bpm >= MIN_HALVED_BPM and towards:
                    drop[run] = True
            k = e + 1
    # an end beat half an interval from its neighbour with no low band: a hat after
    # (or before) the last (first) beat
    ibi = float(np.median(np.diff(times[~drop])))
    for end, inner in ((0, 1), (len(times) - 1, len(times) - 2)):
        if not drop[inner] and s[end] < LOW_BAND_OFFBEAT * s[inner] \
                and abs(times[end] - times[inner]) < 0.75 * ibi:
            drop[end] = True
    if not drop.any():
        return times, False
    return times[~drop], True


def _repair_grid(times: np.ndarray, fine: np.ndarray, fine_rate: float) -> np.ndarray:
    """Where the tracker crossed a large tempo change it may leave a beat on no onset
    between the two tempi, and skip beats of the new tempo: such a beat is dropped
    (no onset of beat strength, an interval unlike its neighbour's, and the two
    intervals' sum a whole number of one neighbour's interval), and an interval that is 2-4 times a
    neighbour's is subdivided where beat-strong onsets sit at the subdivisions."""
    if len(times) < 6:
        return times
    out = list(times)
    strength = _onset_strength_at(times, fine, fine_rate)
    level = float(np.median(strength))

    def whole(span, ref):
        k = int(round(span / ref))
        return k if k >= 1 and abs(span / ref - k) < 0.12 * k else 0

    i = 2
    while i < len(out) - 2:
        a, b = out[i] - out[i - 1], out[i + 1] - out[i]
        left, right = out[i - 1] - out[i - 2], out[i + 2] - out[i + 1]
        weak = _onset_strength_at(np.array([out[i]]), fine, fine_rate)[0] < 0.3 * level
        # (a rest on a regular grid is weak too, but its intervals are its neighbours')
        odd = abs(math.log(a / left)) > 0.2 or abs(math.log(b / right)) > 0.2
        if weak and odd and (whole(a + b, left) or whole(a + b, right)):
            del out[i]
            continue
        i += 1
    times = np.asarray(out)
    filled = [times[0]]
    for i in range(1, len(times)):
        span = times[i] - times[i - 1]
        refs = [times[i - 1] - times[i - 2]] if i >= 2 else []
        refs += [times[i + 1] - times[i]] if i + 1 < len(times) else []
        for ref in refs:
            k = whole(span, ref)
            if not 2 <= k <= 4:
                continue
            spots = times[i - 1] + span * np.arange(1, k) / k
            grid = np.sort(np.concatenate([[times[i - 1]], spots, [times[i]]]))
            found = _refine_to_onsets(grid, fine, fine_rate)[1:-1]
            ok = (np.abs(found - spots) < 0.1 * span / k) & (
                _onset_strength_at(found, fine, fine_rate) >= HALF_TEMPO_RATIO * level)
            if ok.all():
                filled.extend(found)
                break
        filled.append(times[i])
    filled = _walk_into_gaps(np.asarray(filled), fine, fine_rate, HALF_TEMPO_RATIO * level)
    return _space_rests(filled, fine, fine_rate, level)


def _heard(guess: float, step: float, fine: np.ndarray, fine_rate: float, strong: float,
           strictly: bool = False) -> float | None:
    """The onset of beat strength (``strong``, or above it ``strictly``) within 10 % of a
    beat (``step``) of ``guess``, or None."""
    t = _refine_to_onsets(np.array([guess - step, guess, guess + step]), fine, fine_rate)[1]
    strength = _onset_strength_at(np.array([t]), fine, fine_rate)[0]
    if abs(t - guess) > 0.1 * step or strength < strong or (strictly and strength == strong):
        return None
    return float(t)


def _walk_into_gaps(times: np.ndarray, fine: np.ndarray, fine_rate: float,
                    strong: float) -> np.ndarray:
    """Beats put back in an interval longer than 1.5 times both neighbours' (the DP
    tracker skipped them where the tempo changes): from each side, one neighbour's
    interval at a time, while an onset of beat strength (``strong``) is heard within
    10 % of an interval of where the next beat should be. A 150 -> 90 BPM step lost
    the last two beats at 150, and the change was placed 0.9 s early."""
    if len(times) < 4:
        return times
    out = [times[0]]
    for i in range(1, len(times)):
        a, b = times[i - 1], times[i]
        left = times[i - 1] - times[i - 2] if i >= 2 else None
        right = times[i + 1] - times[i] if i + 1 < len(times) else None
        span = b - a
        if left is None or right is None or span <= 1.5 * max(left, right):
            out.append(b)
            continue
        added_left, added_right = [], []

        def heard(guess, step):
            return _heard(guess, step, fine, fine_rate, strong)
        edge = a
        while True:
            t = heard(edge + left, left)
            if t is None or t > b - 0.6 * min(left, right):
                break
            added_left.append(t)
            edge = t
        edge = b
        limit = added_left[-1] if added_left else a
        while True:
            t = heard(edge - right, right)
            if t is None or t < limit + 0.6 * min(left, right):
                break
            added_right.append(t)
            edge = t
        out.extend(added_left + added_right[::-1])
        out.append(b)
    return np.asarray(out)


def _space_rests(times: np.ndarray, fine: np.ndarray, fine_rate: float,
                 level: float) -> np.ndarray:
    """Beats on no onset (a rest in the music) evenly spaced between the beats heard
    around them: the onset refinement would pull them to whatever noise peak lies
    within its window (up to 80 ms off on a drum track with a silent beat)."""
    weak = _onset_strength_at(times, fine, fine_rate) < 0.3 * level
    out = times.copy()
    i = 1
    while i < len(times) - 1:
        if not weak[i]:
            i += 1
            continue
        j = i
        while j + 1 < len(times) - 1 and weak[j + 1]:
            j += 1
        a, b = i - 1, j + 1                       # the heard beats around the run
        if not weak[a] and not weak[b]:
            out[i:j + 1] = times[a] + (times[b] - times[a]) * np.arange(1, j - i + 2) / (b - a)
        i = j + 1
    return out


def _onset_strength_at(times: np.ndarray, fine: np.ndarray, fine_rate: float) -> np.ndarray:
    idx = np.clip(np.round(np.asarray(times) * fine_rate).astype(int), 0, len(fine) - 1)
    return np.array([fine[max(0, i - 2): i + 3].max() for i in idx])


def _trim_and_extend(times: np.ndarray, fine: np.ndarray, fine_rate: float,
                     duration_s: float) -> np.ndarray:
    """Tidy the ends, where the tracker is weakest.

    Leading/trailing beats with no onset (silence before or after the music, or the
    noise floor starting) are dropped; then the grid is extended by one interval at a
    time while an onset peak of beat strength sits where the next beat should be (the
    DP tracker tends to miss the last beat)."""
    if len(times) < 3:
        return times
    strength = _onset_strength_at(times, fine, fine_rate)
    level = 0.3 * float(np.median(strength))
    keep = np.flatnonzero(strength > level)
    if len(keep) >= 2:
        times = times[keep[0]: keep[-1] + 1]
    # A first/last interval far off its neighbour is a stray detection; so is one far
    # off the median of the eight before it (the DP tracker's end can drift two
    # beats away from the grid at once, onto hats or the tail)
    def off(first, then, by=0.15):
        return abs(math.log(first / then)) > by
    while len(times) >= 4 and (off(times[1] - times[0], times[2] - times[1]) or (
            len(times) >= 12 and off(times[1] - times[0], np.median(np.diff(times[1:10])), 0.08))):
        times = times[1:]
    while len(times) >= 4 and (off(times[-1] - times[-2], times[-2] - times[-3]) or (
            len(times) >= 12 and off(times[-1] - times[-2], np.median(np.diff(times[-10:-1])), 0.08))):
        times = times[:-1]
    out = list(times)
    def heard(guess, step):
        return _heard(guess, step, fine, fine_rate, level, strictly=True)

    for direction in (1, -1):
        for _ in range(8):
            if len(out) < 3:
                break
            edge, step = (out[-1], out[-1] - out[-2]) if direction == 1 else \
                (out[0], out[0] - out[1])
            new = []
            t = heard(edge + step, abs(step)) if 0 <= edge + step <= duration_s - 0.02 else None
            if t is not None:
                new = [t]
            elif 0 <= edge + 2 * step <= duration_s - 0.02:
                # a rest one beat out: kept if the beat after it is heard
                t2 = heard(edge + 2 * step, abs(step))
                if t2 is not None:
                    new = [0.5 * (edge + t2), t2]
            if not new:
                break
            if direction == 1:
                out.extend(new)
            else:
                out[:0] = new[::-1]
    return np.asarray(out)


def _first_downbeat(y: np.ndarray, sr: int, times: np.ndarray, beats_per_bar: int) -> int:
    """Index (< beats_per_bar) of the first beat 1: the bar phase whose beats carry the
    most bass energy (a kick, a bass note on the one); where no phase's bass stands
    out from the next one's beyond the spread over the bars (a click track: its
    accented click is higher, so it has no more bass than the others; a rock beat: a
    kick on 1 and 3 alike), the loudest of those phases (the accent).

    Both are means of per-beat log energies from 30 ms before each beat to 0.1 s after; a
    phase stands out when it is ahead by more than two standard errors of the
    difference of two phase means."""
    if beats_per_bar <= 1 or len(times) < 2 * beats_per_bar:
        return 0
    from scipy import signal
    sos = signal.butter(4, 200.0, "low", fs=sr, output="sos")
    low = signal.sosfilt(sos, y)
    # from 30 ms before each beat: a detected beat may be a few milliseconds late, and
    # a click decays in less than that
    win = int(0.13 * sr)
    starts = [max(0, int((t - 0.03) * sr)) for t in times]
    tiny = 1e-12

    def phase_means(x):
        e = np.log(np.array([float(np.sum(x[s:s + win] ** 2)) for s in starts]) + tiny)
        means = np.array([e[p::beats_per_bar].mean() for p in range(beats_per_bar)])
        spread = np.mean([e[p::beats_per_bar].std() for p in range(beats_per_bar)])
        bars = len(e) // beats_per_bar
        return means, 2.0 * spread * np.sqrt(2.0 / max(bars, 1))

    bass, margin = phase_means(low)
    near = np.flatnonzero(bass >= bass.max() - margin)
    if len(near) == 1:
        return int(near[0])
    loud, _ = phase_means(y)
    return int(near[np.argmax(loud[near])])


# --------------------------------------------------------------------------- synthesis


def synth_clicks(path, tempo_map: Sequence[tuple[float, float]], duration_s: float,
                 sr: int = _AUDIO_SR, kind: str = "click", seed: int = 0,
                 offset_s: float | None = None, beats_per_bar: int = 4) -> np.ndarray:
    """Write the project's test audio with a known (changing) tempo; return the beats.

    ``kind="click"``: a short tone burst per beat, higher and louder on the downbeat.
    ``kind="drums"``: kick on beats 1 and 3, snare on 2 and 4, closed hi-hat on every
    eighth note, accent on the downbeat. Beats follow :func:`from_tempo_map` from
    ``offset_s`` (default: the first tempo-map time). The file format follows the
    suffix (.wav, .flac, .ogg, .mp3, .aiff), written with soundfile. A quiet noise
    floor (seeded) keeps it from being digitally perfect.
    """
    if kind not in ("click", "drums"):
        raise StylemotionError(f"unknown sound {kind!r}; use 'click' or 'drums'",
                               where="synth")
    path = Path(path)
    fmt = SOUNDFILE_SUFFIXES.get(path.suffix.lower())
    if fmt is None:
        raise StylemotionError(f"cannot write {path.suffix or 'files without a suffix'}; use "
                               ".wav, .flac, .ogg, .mp3 or .aiff", path=path)
    if not tempo_map:
        raise StylemotionError("the tempo map is empty", where="synth")
    start = float(tempo_map[0][0]) if offset_s is None else float(offset_s)
    beats = from_tempo_map(tempo_map, duration_s, start, beats_per_bar=beats_per_bar).times_s
    beats = beats[beats < duration_s - 0.05]
    rng = np.random.default_rng(seed)
    n = int(round(duration_s * sr))
    out = np.zeros(n + sr, dtype=np.float64)   # spare second for tails
    if kind == "click":
        for k, t in enumerate(beats):
            down = k % beats_per_bar == 0
            _add(out, t, sr, _click(sr, 1600.0 if down else 1000.0), 1.0 if down else 0.6)
    else:
        ibi = np.diff(np.concatenate([beats, [beats[-1] + (beats[-1] - beats[-2])
                                              if len(beats) > 1 else 0.5]]))
        kick, snare, hat = _kick(sr), _snare(sr, rng), _hat(sr, rng)
        for k, t in enumerate(beats):
            pos = k % beats_per_bar
            if pos % 2 == 0:
                _add(out, t, sr, kick, 1.0 if pos == 0 else 0.75)
            else:
                _add(out, t, sr, snare, 0.6)
            _add(out, t, sr, hat, 0.22 if pos == 0 else 0.18)
            _add(out, t + ibi[k] / 2, sr, hat, 0.12)    # the off-beat eighth
    out = out[:n]
    out += rng.normal(0.0, 1e-3, n)
    out *= 0.9 / max(np.max(np.abs(out)), 1e-9)
    import soundfile as sf
    fmt_name, subtype = fmt
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        sf.write(str(path), out.astype(np.float32), sr, format=fmt_name, subtype=subtype)
    except Exception as error:
        raise StylemotionError(f"cannot write audio ({error})", path=path) from None
    return beats


def _add(out: np.ndarray, t: float, sr: int, sound: np.ndarray, gain: float) -> None:
    # Fractional-sample start kept by a linear split, so beat times are exact to < 1 sample.
    pos = t * sr
    i = int(math.floor(pos))
    frac = pos - i
    m = min(len(sound), len(out) - i - 1)
    if m <= 0 or i < 0:
        return
    out[i:i + m] += gain * (1 - frac) * sound[:m]
    out[i + 1:i + 1 + m] += gain * frac * sound[:m]


def _click(sr: int, freq: float) -> np.ndarray:
    t = np.arange(int(0.03 * sr)) / sr
    return np.sin(2 * np.pi * freq * t) * np.exp(-t / 0.006)


def _kick(sr: int) -> np.ndarray:
    t = np.arange(int(0.25 * sr)) / sr
    f = 50.0 + 100.0 * np.exp(-t / 0.03)       # pitch drop 150 → 50 Hz
    ph = 2 * np.pi * np.cumsum(f) / sr
    body = np.sin(ph) * np.exp(-t / 0.09)
    click = np.exp(-t / 0.002) * 0.5           # beater attack
    return body + click


def _snare(sr: int, rng: np.random.Generator) -> np.ndarray:
    from scipy import signal
    t = np.arange(int(0.18 * sr)) / sr
    noise = rng.normal(0.0, 1.0, len(t))
    sos = signal.butter(2, [1500.0, 6000.0], "band", fs=sr, output="sos")
    noise = signal.sosfilt(sos, noise)
    tone = np.sin(2 * np.pi * 190.0 * t) * np.exp(-t / 0.04)
    return 0.9 * noise / np.max(np.abs(noise)) * np.exp(-t / 0.05) + 0.6 * tone


def _hat(sr: int, rng: np.random.Generator) -> np.ndarray:
    from scipy import signal
    t = np.arange(int(0.05 * sr)) / sr
    noise = rng.normal(0.0, 1.0, len(t))
    sos = signal.butter(2, 7000.0, "high", fs=sr, output="sos")
    noise = signal.sosfilt(sos, noise)
    return noise / np.max(np.abs(noise)) * np.exp(-t / 0.012)
