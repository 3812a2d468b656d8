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
tempo playing then (``OnlineGenerator.prepare``; ``SegmentInfo.prepared_s``), so a
segment whose tempo did not change at its decision costs only the cut and the graft
even where it starts a new window; a tempo change costs a fresh plan. So on a robot use
``lead_s`` of at least one segment's compute time (two segments is safe) and start the
session that long before the music.
"""
from __future__ import annotations

import threading
import time

from stylemotion.errors import StylemotionError


class LiveSession:
    def __init__(self, generator, source, on_segment=None, lead_s: float = 0.0,
                 initial_tempo: float = 1.0, realtime: bool = False):
        self.generator = generator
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
        self._t0 = time.perf_counter()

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
        return self._tempo_at(time.perf_counter() - self._t0)

    # -- running ----------------------------------------------------------------------
    def step(self):
        """Generate the next segment; returns (motion, info) or None when done."""
        gen = self.generator
        if gen.done or self._stop.is_set():
            return None
        start_s = gen.segments[-1].end_s if gen.segments else 0.0
        decision = start_s - self.lead_s
        if self.realtime:
            wait = decision - (time.perf_counter() - self._t0)
            if wait > 0:
                # the wait is spent planning the segment at the tempo playing now: if
                # it has not changed at the decision, the plan is ready
                gen.prepare(self._tempo_now())
                wait = decision - (time.perf_counter() - self._t0)
                if wait > 0:
                    self._stop.wait(wait)
        tempo = self._tempo_at(decision)
        if gen.tempi and abs(tempo / gen.tempi[-1] - 1.0) > gen.max_change:
            # live music does not wait: approach a big jump in allowed steps
            sign = 1.0 if tempo > gen.tempi[-1] else -1.0
            tempo = gen.tempi[-1] * (1.0 + sign * gen.max_change)
        motion = gen.next_segment(tempo)
        info = gen.segments[-1]
        self.log.append((info.index, decision, tempo))
        self.on_segment(motion, info)
        return motion, info

    def run(self):
        """Every segment to the end of the dance (blocking); the grafted motion."""
        self._t0 = time.perf_counter()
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


__all__ = ["LiveSession"]
