"""Generation off the UI thread: pipeline.generate in a QThreadPool runnable, with
progress, cancel, and stale runs cancelled by newer requests.

Besides the Generation, the job gathers what the timeline draws (ratios per body part,
the ZMP margin, task bars in the output's time) through the core's own functions, so
the UI thread only plots arrays."""
from __future__ import annotations

import sys
import time
import traceback
from dataclasses import dataclass, field

import numpy as np
from PySide6.QtCore import QCoreApplication, QElapsedTimer, QObject, QRunnable, QThreadPool, Signal

from stylemotion import pipeline
from stylemotion.errors import StylemotionError

BODY_PARTS = ("legs", "waist", "arms")


def body_part(joint_name: str) -> str:
    """Display track of a URDF joint: legs, waist or arms (arms, hands and head)."""
    name = joint_name.lower()
    if any(w in name for w in ("leg", "hip", "knee", "ankle")):
        return "legs"
    if any(w in name for w in ("torso", "waist")):
        return "waist"
    return "arms"


@dataclass
class ViewData:
    """One generation and everything the views draw from it (output seconds)."""
    generation: object
    tempo: object
    warp: object                       # stylemotion.temporal.TimeWarp source <-> output
    times_s: np.ndarray
    speed: dict                        # body part -> (F,) max speed ratio (|qdot|/limit)
    angle: dict                        # body part -> (F,) max angle ratio
    speed_bound: float
    angle_bound: float
    zmp_margin_m: np.ndarray | None
    source_bars: list = field(default_factory=list)   # (track, label, start, end) output s
    robot_bars: list = field(default_factory=list)
    beats_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    downbeats_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    compute_s: float = 0.0
    project: object = None             # the project as it was generated
    view_s: float = 0.0                # time spent gathering the plot data

    @property
    def motion(self):
        return self.generation.motion

    @property
    def duration_s(self) -> float:
        return float(self.generation.motion.duration_s)


def zmp_margin(generation) -> np.ndarray | None:
    """(F,) ZMP distance to the support polygon (m, > 0 inside) for the plot; slow
    (a kinematics pass per frame), so the window asks for it after showing the motion."""
    from stylemotion.balance import ZmpLimit
    try:
        return ZmpLimit().margins(generation.motion, generation.robot)
    except Exception:          # a figure for the plot only; the report has the bound check
        return None


def view_data(generation, tempo, compute_s: float = 0.0, with_zmp: bool = False) -> ViewData:
    """Plot-ready figures of a generation (core functions only)."""
    from stylemotion.robot.limits import AngleLimit, SpeedLimit
    from stylemotion.tasks.sequence import summary
    from stylemotion.temporal import TimeWarp

    motion, robot, seq = generation.motion, generation.robot, generation.sequence
    report = generation.report
    warp = TimeWarp.build(seq.keypose_times_s, seq.duration_s, tempo)
    parts = np.array([body_part(n) for n in robot.joint_names])
    speed_r = SpeedLimit().ratio(motion, robot)
    angle_r = AngleLimit().ratio(motion, robot)
    speed = {p: speed_r[:, parts == p].max(axis=1) for p in BODY_PARTS if (parts == p).any()}
    angle = {p: angle_r[:, parts == p].max(axis=1) for p in BODY_PARTS if (parts == p).any()}
    zmp = zmp_margin(generation) if with_zmp else None
    out = lambda t: float(warp.to_out(t))  # noqa: E731
    src = summary(seq)
    source_bars = [(track, label, out(a), out(b)) for track, label, a, b in src["bars"]
                   if track in BODY_PARTS]
    robot_bars = _robot_bars(motion, warp, source_bars)
    beats = np.asarray(seq.beats_s, float)
    try:
        down = np.asarray(seq.beats.downbeats_s, float)
    except Exception:
        down = np.zeros(0)
    return ViewData(
        generation=generation, tempo=tempo, warp=warp, times_s=motion.times,
        speed=speed, angle=angle,
        speed_bound=float(report.get("velocity_bound", np.nan)),
        angle_bound=float(report.get("angle_bound", np.nan)),
        zmp_margin_m=zmp, source_bars=source_bars, robot_bars=robot_bars,
        beats_s=warp.to_out(beats[(beats >= 0) & (beats <= seq.duration_s)]),
        downbeats_s=warp.to_out(down[(down >= 0) & (down <= seq.duration_s)]),
        compute_s=compute_s)


def _runs(mask):
    padded = np.concatenate([[False], np.asarray(mask, bool), [False]])
    edges = np.flatnonzero(padded[1:] != padded[:-1])
    return list(zip(edges[::2], edges[1::2] - 1))


def _robot_bars(motion, warp, source_bars) -> list:
    """The generated motion's tracks: legs from its planned foot contacts, waist squats
    and arm phrases at their new times."""
    bars = []
    rate = motion.rate_hz
    contact = motion.metadata.get("contact")
    if contact is not None:
        contact = np.asarray(contact, bool)
        left, right = contact[:, 0], contact[:, 1]
        for mask, label in ((left & right, "STAND"), (left & ~right, "STEP R"),
                            (~left & right, "STEP L"), (~left & ~right, "AIR")):
            for a, b in _runs(mask):
                bars.append(("legs", label, a / rate, b / rate))
    bars += [(t, label, a, b) for t, label, a, b in source_bars if t in ("waist", "arms")]
    return sorted(bars, key=lambda x: (x[2], x[0]))


class CancelToken:
    def __init__(self):
        self.cancelled = False

    def cancel(self):
        self.cancelled = True


class _Signals(QObject):
    progress = Signal(object, float, str)
    done = Signal(object, object)
    failed = Signal(object, str)
    cancelled = Signal(object)


class _Job(QRunnable):
    def __init__(self, function, token, signals):
        super().__init__()
        self.function, self.token, self.signals = function, token, signals
        self.setAutoDelete(True)

    def run(self):
        try:
            self._run()
        except RuntimeError:      # the window closed while the job ran: nobody to tell
            pass

    def _run(self):
        token, signals = self.token, self.signals
        try:
            result = self.function(lambda f, m: signals.progress.emit(token, f, str(m)),
                                   lambda: token.cancelled)
        except pipeline.Cancelled:
            signals.cancelled.emit(token)
        except StylemotionError as error:
            signals.failed.emit(token, str(error))
        except Exception as error:          # a bug, not the user's doing: keep the app up
            traceback.print_exc(file=sys.stderr)
            signals.failed.emit(token, f"internal error ({type(error).__name__}: {error}); "
                                       "the project is unchanged")
        else:
            if token.cancelled:
                signals.cancelled.emit(token)
            else:
                signals.done.emit(token, result)


class JobRunner(QObject):
    """Runs one kind of job at a time; ``request`` cancels the stale one. Only the
    newest job's outcome is signalled."""

    started = Signal()
    progress = Signal(float, str)
    finished = Signal(object)
    failed = Signal(str)
    cancelled = Signal()

    def __init__(self, parent=None, pool: QThreadPool | None = None):
        super().__init__(parent)
        self.pool = pool or QThreadPool.globalInstance()
        self.current: CancelToken | None = None
        self._signals: dict = {}

    @property
    def busy(self) -> bool:
        return self.current is not None

    def request(self, function) -> CancelToken:
        """Run ``function(progress, cancel)`` in the pool, cancelling the running one."""
        self.cancel(quiet=True)
        token = CancelToken()
        signals = _Signals()
        signals.progress.connect(self._progress)
        signals.done.connect(self._done)
        signals.failed.connect(self._failed)
        signals.cancelled.connect(self._cancelled)
        self._signals[token] = signals
        self.current = token
        self.started.emit()
        self.pool.start(_Job(function, token, signals))
        return token

    def cancel(self, quiet: bool = False) -> None:
        if self.current is not None:
            self.current.cancel()
            self.current = None
            if not quiet:
                self.cancelled.emit()

    def wait(self, timeout_s: float = 120.0) -> bool:
        """Process events until no job is current (tests, screenshots, benchmarks)."""
        timer = QElapsedTimer()
        timer.start()
        while self.current is not None and timer.elapsed() < timeout_s * 1000:
            QCoreApplication.processEvents()
            time.sleep(0.005)
        QCoreApplication.processEvents()
        return self.current is None

    # outcomes (UI thread)
    def _progress(self, token, fraction, message):
        if token is self.current:
            self.progress.emit(min(max(float(fraction), 0.0), 1.0), message)

    def _done(self, token, result):
        self._signals.pop(token, None)
        if token is self.current:
            self.current = None
            self.finished.emit(result)

    def _failed(self, token, message):
        self._signals.pop(token, None)
        if token is self.current:
            self.current = None
            self.failed.emit(message)

    def _cancelled(self, token):
        self._signals.pop(token, None)


def generation_job(project, **options):
    """The job of generating ``project`` (a copy: later edits never race the worker)."""
    snapshot = project.copy()
    tempo = options.get("tempo")

    def run(progress, cancel):
        started = time.perf_counter()
        generation = pipeline.generate(snapshot, progress=progress, cancel=cancel, **options)
        if cancel():
            raise pipeline.Cancelled()
        compute_s = time.perf_counter() - started
        used = tempo
        if used is None:
            used = ([(s.first_keypose, s.tempo) for s in snapshot.tempo_map]
                    if snapshot.tempo_map else snapshot.tempo)
        data = view_data(generation, used, compute_s)
        data.project = snapshot
        data.view_s = time.perf_counter() - started - compute_s
        return data

    return run
