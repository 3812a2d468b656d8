"""Live tempo sources for a LiveSession (stylemotion.temporal.live): queues the session
drains at each decision, the newest tempo winning.

* ``LineTempo``: text lines as they arrive (a terminal, a pipe from another program,
  a socket): ``1.05`` is a tempo ratio to the capture; ``bpm 126`` (or ``126 bpm``) is
  the music's tempo, divided by the capture's own BPM. A line that is neither is
  reported and skipped: a show does not stop for a typo.
* ``MidiClockTempo``: MIDI beat clock (24 ``clock`` messages per quarter note, as
  drum machines, DAWs and a band's click send it): the tempo over the last beat of
  ticks, one update per beat; ``start``/``stop``/``continue`` restart the measurement.
  ``on_message(message, time_s)`` takes anything with a ``type`` attribute (mido's
  Message); ``open_midi_clock`` connects it to an input port through mido, which is not
  a dependency of the project (it needs a MIDI backend such as python-rtmidi).
"""
from __future__ import annotations

import queue
import re
import sys
import threading
import time

import numpy as np

from stylemotion.errors import StylemotionError
from stylemotion.temporal.timeline import check_tempo

TICKS_PER_BEAT = 24          # MIDI beat clock


def parse_tempo_line(text: str, capture_bpm: float | None) -> float | None:
    """The tempo ratio a line asks for; None for a blank line or a comment (#).
    Raises ValueError with a message a person can act on."""
    # "126bpm" as "126 bpm"
    words = re.sub(r"(?i)(\d)bpm\b", r"\1 bpm", text.split("#", 1)[0]).replace(",", " ").split()
    if not words:
        return None
    lowered = [w.lower() for w in words]
    if "bpm" in lowered:
        rest = [w for w in lowered if w != "bpm"]
        if len(rest) != 1:
            raise ValueError(f"'{_shown(text)}': write the music's tempo as 'bpm 126'")
        if capture_bpm is None:
            raise ValueError(f"'{_shown(text)}': the capture has no beat grid to compare a "
                             "BPM with; give a tempo ratio such as 1.05")
        bpm = _number(rest[0], text)
        if not bpm > 0:
            raise ValueError(f"'{_shown(text)}': a BPM is a positive number")
        ratio = round(bpm / capture_bpm, 6)     # a microsecond a second: ample
    elif len(words) == 1:
        ratio = _number(words[0], text)
    else:
        raise ValueError(f"'{_shown(text)}': give one tempo ratio (1.05) or a BPM "
                         "('bpm 126') per line")
    try:
        check_tempo(ratio)
    except StylemotionError as error:
        raise ValueError(f"'{_shown(text)}': {error}") from None
    return float(ratio)


def _shown(text: str, limit: int = 40) -> str:
    """A line as a message quotes it: control characters escaped, cut at ``limit``."""
    line = text.strip()
    cut = line[:limit]
    shown = "".join(c if c.isprintable() else repr(c)[1:-1] for c in cut)
    return shown + ("..." if len(line) > limit else "")


def _number(word: str, text: str) -> float:
    try:
        value = float(word)
    except ValueError:
        raise ValueError(f"'{_shown(text)}' is not a tempo: give a ratio such as 1.05 or "
                         "a BPM such as 'bpm 126'") from None
    if not np.isfinite(value):
        raise ValueError(f"'{_shown(text)}' is not a finite number")
    return value


class LineTempo:
    """Tempo updates from a text stream, read in a background thread (``start``):
    each good line puts its ratio on the queue the session drains; a bad one is
    reported on ``errors`` (default stderr) with its line number and skipped."""

    def __init__(self, stream, capture_bpm: float | None = None, errors=None):
        self.stream = stream
        self.capture_bpm = capture_bpm
        self.errors = errors or sys.stderr
        self.queue: queue.Queue = queue.Queue()
        self.lines_read = 0
        self.rejected = 0
        self.ended = threading.Event()
        self._thread = None

    def get_nowait(self):
        return self.queue.get_nowait()

    def feed_line(self, text: str) -> float | None:
        self.lines_read += 1
        try:
            ratio = parse_tempo_line(text, self.capture_bpm)
        except ValueError as error:
            self.rejected += 1
            print(f"stylemotion: tempo line {self.lines_read} ignored: {error}",
                  file=self.errors, flush=True)
            return None
        if ratio is not None:
            self.queue.put(ratio)
        return ratio

    def _read(self):
        try:
            if self.stream is None:        # stdin closed: nothing will ever arrive
                print("stylemotion: no tempo input (standard input is closed): the show "
                      "plays at its starting tempo", file=self.errors, flush=True)
                return
            # bytes, decoded line by line: one undecodable byte spoils its line only
            raw = getattr(self.stream, "buffer", self.stream)
            for line in raw:
                if isinstance(line, bytes):
                    line = line.decode("utf-8", errors="replace")
                if self.lines_read == 0:
                    line = line.lstrip("\ufeff")          # a byte-order mark
                self.feed_line(line)
        except Exception as error:         # never a traceback from the reader thread
            print(f"stylemotion: tempo input stopped ({type(error).__name__}: {error}); "
                  "the show goes on at the last tempo", file=self.errors, flush=True)
        finally:
            self.ended.set()

    def start(self):
        self._thread = threading.Thread(target=self._read, name="stylemotion-tempo-lines",
                                        daemon=True)
        self._thread.start()
        return self


class MidiClockTempo:
    """The tempo of a MIDI beat clock as a ratio to ``capture_bpm``: after every beat of
    ticks (24), the BPM over the last ``window_beats`` beats of tick intervals (their
    mean: the clock's own jitter averages out) goes on the queue."""

    def __init__(self, capture_bpm: float, window_beats: int = 1):
        if not capture_bpm > 0:
            raise StylemotionError("a MIDI clock needs the capture's tempo (its beat grid) "
                                   "to turn BPM into a tempo ratio")
        self.capture_bpm = float(capture_bpm)
        self.window = max(int(window_beats), 1) * TICKS_PER_BEAT
        self.queue: queue.Queue = queue.Queue()
        self.bpm: float | None = None
        self.running = True
        self._ticks: list[float] = []

    def get_nowait(self):
        return self.queue.get_nowait()

    def on_message(self, message, time_s: float | None = None) -> None:
        kind = getattr(message, "type", None)
        if kind in ("start", "stop", "continue"):
            self._ticks.clear()          # a restarted clock: no interval across it
            self.running = kind != "stop"
            return
        if kind != "clock" or not self.running:
            return
        self._ticks.append(time.perf_counter() if time_s is None else float(time_s))
        if len(self._ticks) > self.window + 1:
            del self._ticks[0]
        if len(self._ticks) == self.window + 1 and (len(self._ticks) - 1) % TICKS_PER_BEAT == 0:
            span = self._ticks[-1] - self._ticks[0]
            if span > 0:
                bpm = 60.0 * (len(self._ticks) - 1) / (TICKS_PER_BEAT * span)
                try:
                    ratio = check_tempo(bpm / self.capture_bpm)
                except StylemotionError:
                    ratio = None          # a stalled or runaway clock is not a tempo
                if ratio is not None:
                    self.bpm = bpm
                    self.queue.put(float(ratio))
            # one update per beat: the next one after another beat of ticks
            del self._ticks[:TICKS_PER_BEAT]


def open_midi_clock(port: str, capture_bpm: float, window_beats: int = 1):
    """A MidiClockTempo listening on the MIDI input ``port`` (mido); returns (source,
    port object: close() it at the end)."""
    try:
        import mido
    except ImportError:
        raise StylemotionError("MIDI clock input needs mido and a MIDI backend: "
                               "pip install mido python-rtmidi") from None
    try:
        names = mido.get_input_names()
    except Exception as error:       # no backend installed or no MIDI system
        raise StylemotionError(f"no MIDI input is available ({error}); install a backend: "
                               "pip install python-rtmidi") from None
    if port not in names:
        have = ", ".join(names) if names else "none"
        raise StylemotionError(f"no MIDI input named '{port}' (inputs: {have})")
    source = MidiClockTempo(capture_bpm, window_beats)
    handle = mido.open_input(port, callback=lambda msg: source.on_message(msg))
    return source, handle


__all__ = ["LineTempo", "MidiClockTempo", "open_midi_clock", "parse_tempo_line"]
