"""Live mode: tempo updates in, keypose segments out, ahead of time.

``LiveSession(generator, source, on_segment, lead_s=0.0)`` drives an
``OnlineGenerator`` (stylemotion.temporal.online). Before segment j starts (at its
output time ``start_s``), the session takes the latest tempo known at
``start_s - lead_s`` and generates the segment; ``on_segment(motion, info)`` receives
the segment's RobotMotion and its SegmentInfo, so a caller can stream it to a robot.

Tempo sources
-------------
* a **timed feed**: any iterable of ``(time_s, tempo)`` in performance time (a test
  feeder, a recorded tempo curve). An update applies to every segment that starts at
  ``time_s + lead_s`` or later. This is deterministic: fed the updates
  ``[(0, 0.85), (t, 1.0)]`` it produces exactly the quasi-online run with the schedule
  "0:0.85, K:1.0" where keypose K is the first whose output time is >= t + lead_s.
* a **live queue**: any object with ``get_nowait()`` (``queue.Queue``) holding
  ``(time_s, tempo)`` or bare tempo floats; each time a segment is due, every
  pending update is drained and the newest wins (the time stamps are ignored).

Feeding it from music. A music file known in advance:
``stylemotion.temporal.music.music_tempo(path, generator.chor.beats_s).feed`` is a
timed feed (beats tracked by librosa, the tempo as a ratio to the capture's beat
grid); this is what ``stylemotion live --audio`` runs, and ``generate --audio`` turns
the same music into the equivalent keypose tempo map. Live music (not done here; two
ready paths):

* MIDI clock with ``mido``: 24 clock messages per quarter note; in a
  ``mido.open_input(callback=...)`` callback keep the last 24 ``time.perf_counter()``
  stamps of ``msg.type == "clock"``, bpm = 60 / (24 * mean interval), and
  ``queue.put(bpm / capture_bpm)`` once a beat.
* a beat tracker on an audio stream: run ``stylemotion.beats.from_audio`` (librosa)
  on the last few seconds of a ring buffer every beat or two, and put
  ``tempo_bpm / capture_bpm`` on the queue.

The API a robot bridge uses
---------------------------
::

    gen = OnlineGenerator(project, "talos")
    session = LiveSession(gen, tempo_queue, on_segment=bridge.send, lead_s=2.0)
    session.start()            # a background thread; or session.run() to block
    ...                        # bridge.send(motion, info) gets each segment:
                               #   motion.q (F, N) radians in robot.joint_names order,
                               #   motion.base_pos / base_quat (w,x,y,z), 120 Hz,
                               #   info.first_frame: its first frame in the performance,
                               #   info.start_s / end_s, info.tempo
    session.join()             # or session.stop() to end after the current segment

``on_segment`` must return quickly (queue the frames for the robot's own 120 Hz
loop). A segment is generated ``lead_s`` before it plays when the session is paced
(``realtime=True``: it sleeps until ``start_s - lead_s - compute margin``); the default
(unpaced) generates as fast as it can, which is what tests and offline runs want. A
segment that re-plans the whole dance (full planning, the default: the first segment
and each tempo change) takes about 30-60 % of its duration on TALOS and 50-66 % on
G1; with window planning (``OnlineGenerator(window=True)``, every segment from a
window of about four keyposes, the first one too) 10-18 % on TALOS and 12-39 % on G1;
a segment whose plan is already made, under 1 % (benchmarks/bench_online.py,
2026-12-21). A paced session spends its wait before each segment planning it at the
tempo playing (``OnlineGenerator.prepare``; ``SegmentInfo.prepared_s``), and plans it
again whenever a newer tempo arrives while it waits (it looks every PREPARE_POLL_S): a
segment whose tempo reached the session at least one plan's time (about 0.1 s on this
machine) before its decision costs only the cut and the graft, even where it starts a
new window; only a tempo that arrives later than that, or exactly at the decision (a
quasi-online schedule keyed on keyposes), costs a fresh plan there. The first segment
is planned before the performance clock starts (``run``). So on a robot use
``lead_s`` of at least one segment's compute time (two segments is safe) and start the
session that long before the music.

``clock``: an object with ``now()`` (seconds) and ``wait(seconds, stop_event)``; the
default is the wall clock. ``FastForwardClock`` is the wall clock with every wait
skipped: a paced session then runs as fast as it can while it plans exactly what it
would plan in real time (tests and benchmarks of the live behaviour).
"""
from __future__ import annotations

import threading
import time

from stylemotion.errors import StylemotionError

# how often a paced session, waiting for a decision, looks for a newer tempo
PREPARE_POLL_S = 0.01


class WallClock:
    """Real time (time.perf_counter); a wait ends early when ``stop`` is set."""

    def now(self) -> float:
        return time.perf_counter()

    def wait(self, seconds: float, stop: threading.Event) -> None:
        stop.wait(seconds)


class FastForwardClock(WallClock):
    """Real time with every wait skipped: now() is the time elapsed plus all the waits
    so far, so computing still takes the time it takes and only idling is free."""

    def __init__(self):
        self.skipped = 0.0

    def now(self) -> float:
        return time.perf_counter() + self.skipped

    def wait(self, seconds: float, stop: threading.Event) -> None:
        self.skipped += max(float(seconds), 0.0)


class LiveSession:
    def __init__(self, generator, source, on_segment=None, lead_s: float = 0.0,
                 initial_tempo: float = 1.0, realtime: bool = False, clock=None):
        self.generator = generator
        self.clock = clock or WallClock()
        self.source = source
        self.on_segment = on_segment or (lambda motion, info: None)
        self.lead_s = float(lead_s)
        self.tempo = float(initial_tempo)
        self.realtime = bool(realtime)
        self._iter = None if hasattr(source, "get_nowait") else iter(source)
        self._pending = None           # the next timed update not yet applied
        self._stop = threading.Event()
        self._thread = None
        self.error: BaseException | None = None
        self.log: list[tuple[int, float, float]] = []   # (segment, decided at, tempo)
        self._t0 = self.clock.now()

    # -- tempo ------------------------------------------------------------------------
    def _tempo_at(self, decision_s: float) -> float:
        if self._iter is None:
            import queue as queue_mod

            while True:
                try:
                    item = self.source.get_nowait()
                except queue_mod.Empty:
                    break
                self.tempo = float(item[1] if isinstance(item, (tuple, list)) else item)
            return self.tempo
        while True:
            if self._pending is None:
                try:
                    self._pending = next(self._iter)
                except StopIteration:
                    return self.tempo
            t, s = self._pending
            if float(t) > decision_s + 1e-9:
                return self.tempo
            self.tempo = float(s)
            self._pending = None

    def _tempo_now(self) -> float:
        """The tempo known now (a timed feed's updates up to now applied)."""
        return self._tempo_at(self._elapsed())

    def _elapsed(self) -> float:
        return self.clock.now() - self._t0

    def _allowed(self, tempo: float) -> float:
        """``tempo``, or where it jumps further than the generator allows, the allowed
        step towards it (live music does not wait: a big jump is approached in steps)."""
        gen = self.generator
        if gen.tempi and abs(tempo / gen.tempi[-1] - 1.0) > gen.max_change:
            sign = 1.0 if tempo > gen.tempi[-1] else -1.0
            tempo = gen.tempi[-1] * (1.0 + sign * gen.max_change)
        return tempo

    # -- running ----------------------------------------------------------------------
    def step(self):
        """Generate the next segment; returns (motion, info) or None when done."""
        gen = self.generator
        if gen.done or self._stop.is_set():
            return None
        start_s = gen.segments[-1].end_s if gen.segments else 0.0
        decision = start_s - self.lead_s
        if self.realtime:
            # the wait is spent planning the segment at the newest tempo known: if it
            # has not changed again by the decision, the plan is ready
            prepared = None
            while not self._stop.is_set():
                wait = decision - self._elapsed()
                if wait <= 0:
                    break
                tempo = self._allowed(self._tempo_now())
                if tempo != prepared:
                    gen.prepare(tempo)
                    prepared = tempo
                    continue
                self.clock.wait(min(wait, PREPARE_POLL_S), self._stop)
        tempo = self._allowed(self._tempo_at(decision))
        motion = gen.next_segment(tempo)
        info = gen.segments[-1]
        self.log.append((info.index, decision, tempo))
        self.on_segment(motion, info)
        return motion, info

    def run(self):
        """Every segment to the end of the dance (blocking); the grafted motion. Paced,
        the first segment is planned before the performance clock starts (the setup
        before the music, as loading the project is), at the tempo known for its
        decision."""
        if self.realtime and not self.generator.segments:
            self.generator.prepare(self._allowed(self._tempo_at(-self.lead_s)))
        self._t0 = self.clock.now()
        while self.step() is not None:
            pass
        if not self.generator.segments:
            raise StylemotionError("the live session produced no segment")
        return self.generator.motion()

    def start(self):
        def target():
            try:
                self.run()
            except BaseException as error:       # surfaced by join()
                self.error = error

        self._thread = threading.Thread(target=target, name="stylemotion-live", daemon=True)
        self._thread.start()
        return self

    def stop(self):
        self._stop.set()

    def join(self, timeout=None):
        if self._thread is not None:
            self._thread.join(timeout)
        if self.error is not None:
            raise self.error
        return self.generator.motion() if self.generator.segments else None


__all__ = ["FastForwardClock", "LiveSession", "WallClock"]
