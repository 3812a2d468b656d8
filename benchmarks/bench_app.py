"""The authoring app's responsiveness on the sample project: latency from a tempo edit
to the updated preview frame (goal <= 200 ms) and the longest UI-thread stall while it
regenerates (goal <= 50 ms, measured with a 5 ms QTimer heartbeat).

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
        self.worst = 0.0

    def _tick(self):
        now = time.perf_counter()
        self.worst = max(self.worst, now - self.last)
        self.last = now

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
    args = parser.parse_args(argv)

    from PySide6.QtCore import QCoreApplication, QSettings
    from PySide6.QtWidgets import QApplication

    import tempfile
    from app import commands
    from app.window import MainWindow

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
    latencies, stalls, computes = [], [], []
    tempi = [1.1, 0.9, 1.2, 1.0, 0.85, 1.15][:max(args.repeats, 1)]
    for tempo in tempi:
        before = window.generations
        beat.start()
        t0 = time.perf_counter()
        window.tempo_panel.ratio.setValue(tempo)        # the edit, as typed
        while True:
            QCoreApplication.processEvents()
            if (window.generations > before and window.preview.shown_serial == window.render.serial
                    and window.preview.last_image_time == window.cursor_s):
                break
            if time.perf_counter() - t0 > 600:
                print("timed out", window.errors)
                return 1
            time.sleep(0.001)
        latency = time.perf_counter() - t0
        stall = beat.stop()
        latencies.append(latency)
        stalls.append(stall)
        computes.append(window.view.compute_s)
        scale = window.view.generation.timings_s.get("scale", float("nan"))
        print(f"tempo {tempo:5.2f}: edit -> updated preview {1000 * latency:8.1f} ms "
              f"(worker: generate {1000 * window.view.compute_s:7.1f} ms, of which temporal "
              f"scaling {1000 * scale:7.1f} ms, plot data {1000 * window.view.view_s:6.1f} ms; "
              f"frame render "
              f"{1000 * window.render.render_s:5.1f} ms); longest UI stall {1000 * stall:5.1f} ms")
    print(f"median latency {1000 * sorted(latencies)[len(latencies) // 2]:.1f} ms (goal <= 200), "
          f"worst UI stall {1000 * max(stalls):.1f} ms (goal <= 50)")
    window.document.undo_stack.setClean()
    window.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
