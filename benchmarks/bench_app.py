"""The authoring app's responsiveness on the sample project: latency from a tempo edit
to the updated preview frame (goal <= 200 ms) and the longest UI-thread stall while it
regenerates (goal <= 50 ms, measured with a 5 ms QTimer heartbeat).

Two latencies per edit: to the draft preview (the shown motion re-timed at once,
marked DRAFT on the frame) and to the final preview (the worker's temporal scaling of
the new tempo); the stall is the longest gap in the heartbeat from the edit until the
final frame is on screen.

    .venv/bin/python benchmarks/bench_app.py [--project projects/folk_dance.smproj]
        [--method styles|proportional] [--repeats 3]
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
from stylemotion.sim.gl import ensure_gl_backend  # noqa: E402  (before mujoco)

ensure_gl_backend()
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

ROOT = Path(__file__).resolve().parents[1]


class Heartbeat:
    """A 5 ms timer on the UI thread; the largest gap between ticks is the worst stall."""

    def __init__(self, interval_ms: int = 5):
        from PySide6.QtCore import QTimer
        self.interval = interval_ms / 1000.0
        self.timer = QTimer()
        self.timer.setInterval(interval_ms)
        self.timer.timeout.connect(self._tick)
        self.reset()

    def reset(self):
        self.last = time.perf_counter()
        self.last_cpu = time.thread_time()
        self.worst = 0.0
        self.worst_cpu = 0.0

    def _tick(self):
        # The UI thread's own CPU time over the worst gap tells work done on the UI
        # thread from time it waited (for the CPU other programs hold, or the GIL).
        now, cpu = time.perf_counter(), time.thread_time()
        if now - self.last > self.worst:
            self.worst, self.worst_cpu = now - self.last, cpu - self.last_cpu
        self.last, self.last_cpu = now, cpu

    def start(self):
        self.reset()
        self.timer.start()

    def stop(self) -> float:
        self.timer.stop()
        return self.worst


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--project", type=Path, default=ROOT / "projects" / "folk_dance.smproj")
    parser.add_argument("--method", choices=("styles", "proportional"), default=None,
                        help="override the project's method (default: the project's)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--worker", choices=("process", "thread"), default="process",
                        help="where the pipeline runs: the generation server process "
                             "(default) or a thread of the UI process (as before)")
    args = parser.parse_args(argv)

    from PySide6.QtCore import QCoreApplication, QSettings
    from PySide6.QtWidgets import QApplication

    import tempfile
    from app import commands, worker
    from app.window import MainWindow

    worker.WORKER_MODE = args.worker

    app = QApplication.instance() or QApplication([])
    settings = QSettings(str(Path(tempfile.mkdtemp()) / "bench.ini"), QSettings.IniFormat)
    started = time.perf_counter()
    window = MainWindow(args.project, settings=settings, interactive=False)
    window.resize(1400, 900)
    window.show()
    if args.method and args.method != window.project.method:
        window.document.push(commands.SetMethod(args.method))
    if not window.wait_generated(600):
        print("the first generation did not finish:", window.errors)
        return 1
    print(f"project {args.project.name}, method {window.project.method}: first generation "
          f"and preview {time.perf_counter() - started:.2f} s (capture, retarget, analysis, "
          f"scene build; cached afterwards)")
    window.set_cursor(5.0)
    window.wait_frame()
    beat = Heartbeat()
    drafts, latencies, stalls, draft_stalls, stall_cpus = [], [], [], [], []
    overheads, deliveries = [], []
    tempi = [1.1, 0.9, 1.2, 1.0, 0.85, 1.15][:max(args.repeats, 1)]
    for tempo in tempi:
        before = window.generations
        drafts_before = window.drafts
        beat.start()
        t0 = time.perf_counter()
        window.tempo_panel.ratio.setValue(tempo)        # the edit, as typed
        draft = None
        while True:
            QCoreApplication.processEvents()
            now = time.perf_counter()
            # the draft preview: the re-timed motion's frame at the cursor is on screen
            if (draft is None and window.drafts > drafts_before
                    and window.preview.shown_serial == window.preview.draft_serial
                    and window.preview.showing_draft
                    and window.preview.last_image_time == window.cursor_s):
                draft = now - t0
                draft_stalls.append(beat.worst)
            # the final preview: the worker's motion's frame at the cursor is on screen
            if (window.generations > before and window.preview.shown_serial == window.render.serial
                    and not window.preview.showing_draft
                    and window.preview.last_image_time == window.cursor_s):
                break
            if now - t0 > 600:
                print("timed out", window.errors)
                return 1
            time.sleep(0.001)
        shown_at = time.perf_counter()
        latency = shown_at - t0
        stall = beat.stop()
        # the app's share: the edit to the final frame minus the server's generation,
        # and the server's send to the frame on screen (transfer, the UI's turn, render)
        overheads.append(latency - window.view.compute_s)
        deliveries.append(shown_at - window.view.sent_at if window.view.sent_at else float("nan"))
        stall_cpus.append(beat.worst_cpu)
        drafts.append(draft if draft is not None else float("nan"))
        latencies.append(latency)
        stalls.append(stall)
        scale = window.view.generation.timings_s.get("scale", float("nan"))
        shown = "never shown" if draft is None else f"{1000 * draft:6.1f} ms"
        print(f"tempo {tempo:5.2f}: edit -> draft preview {shown}, -> final preview "
              f"{1000 * latency:7.1f} ms (worker: generate {1000 * window.view.compute_s:7.1f} ms, "
              f"of which temporal scaling {1000 * scale:7.1f} ms, plot data "
              f"{1000 * window.view.view_s:5.1f} ms; frame render "
              f"{1000 * window.render.render_s:5.1f} ms); longest UI stall {1000 * stall:5.1f} ms "
              f"(UI-thread CPU in it {1000 * beat.worst_cpu:5.1f} ms)")

    def median(values):
        return sorted(values)[len(values) // 2]
    print(f"median latency to the draft preview {1000 * median(drafts):.1f} ms (goal <= 200), "
          f"to the final preview {1000 * median(latencies):.1f} ms; "
          f"worst UI stall {1000 * max(stalls):.1f} ms (goal <= 50), "
          f"median {1000 * median(stalls):.1f} ms; UI-thread CPU time in the worst stalls "
          f"median {1000 * median(stall_cpus):.1f} ms, max {1000 * max(stall_cpus):.1f} ms")
    print(f"the app's share of the final latency (all but the server's generation) median "
          f"{1000 * median(overheads):.1f} ms, of which from the server's send to the frame "
          f"on screen {1000 * median(deliveries):.1f} ms")
    # A spin-box drag: ten ticks 40 ms apart. Every tick shows its draft; the worker
    # is asked at the first tick and after the last (the first run is stopped).
    time.sleep(0.2)
    requests, drafts_before, before = window.requests, window.drafts, window.generations
    stopped_before = window.runner.stopped_jobs
    beat.start()
    for k in range(10):
        window.tempo_panel.ratio.setValue(1.0 + 0.02 * (k + 1))
        t_tick = time.perf_counter()
        while time.perf_counter() - t_tick < 0.040:
            QCoreApplication.processEvents()
            time.sleep(0.001)
    t_last = time.perf_counter()
    while not (window.generations > before and window.preview.shown_serial == window.render.serial
               and not window.preview.showing_draft
               and window.preview.last_image_time == window.cursor_s):
        QCoreApplication.processEvents()
        time.sleep(0.001)
    print(f"drag of 10 ticks 40 ms apart: {window.drafts - drafts_before} drafts shown, "
          f"{window.requests - requests} generation(s) asked "
          f"({window.runner.stopped_jobs - stopped_before} stopped as stale), final preview "
          f"{1000 * (time.perf_counter() - t_last):.0f} ms after the last tick "
          f"(tempo {window.view.project.tempo:.2f}); longest UI stall {1000 * beat.stop():.1f} ms "
          f"(UI-thread CPU in it {1000 * beat.worst_cpu:.1f} ms)")
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    print(f"preview frames drawn ahead of the UI thread (while a result travelled to it): "
          f"{window.render.frames_prepared} of {window.render.frames_rendered} shown")
    print(f"worker: {args.worker}; load average {load} on {os.cpu_count()} CPUs (timings "
          "scale with the load other programs put on the machine)")
    window.document.undo_stack.setClean()
    window.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
