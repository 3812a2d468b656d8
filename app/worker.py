"""Generation off the UI thread: jobs in a QThreadPool runnable, with progress,
cancel, and stale runs cancelled by newer requests (JobRunner).

A generation job hands the pipeline to the session's generation server process
(app/generation_server.py) and waits for its answer, so the pipeline never holds the
UI process's GIL; ``WORKER_MODE = "thread"`` runs it in the pool thread instead.
Besides the Generation, the job brings what the timeline draws (app/viewdata.py:
ratios per body part, task bars in the output's time), so the UI thread only plots
arrays."""
from __future__ import annotations

import os
import queue
import sys
import time
import traceback

from PySide6.QtCore import QCoreApplication, QElapsedTimer, QObject, QRunnable, QThreadPool, Signal

from app.viewdata import (BODY_PARTS, ViewData, body_part, project_tempo,  # noqa: F401
                          view_data, zmp_margin)
from stylemotion import pipeline
from stylemotion.errors import StylemotionError

class CancelToken:
    def __init__(self):
        self.cancelled = False

    def cancel(self):
        self.cancelled = True


class _Signals(QObject):
    progress = Signal(object, float, str)
    done = Signal(object, object)
    failed = Signal(object, str)
    cancelled = Signal(object, bool)       # token, stopped early (not run to the end)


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
            signals.cancelled.emit(token, True)
        except StylemotionError as error:
            signals.failed.emit(token, str(error))
        except Exception as error:          # a bug, not the user's doing: keep the app up
            traceback.print_exc(file=sys.stderr)
            signals.failed.emit(token, f"internal error ({type(error).__name__}: {error}); "
                                       "the project is unchanged")
        else:
            if token.cancelled:
                signals.cancelled.emit(token, False)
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
        self.stopped_jobs = 0      # stale jobs that ended on a cancel check
        self.discarded_jobs = 0    # stale jobs, stopped early or not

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

    def _cancelled(self, token, stopped_early):
        # a stale job: its result never reaches a view
        self._signals.pop(token, None)
        self.stopped_jobs += bool(stopped_early)
        self.discarded_jobs += 1


# "process": the pipeline runs in the session's generation server process (the UI's
# interpreter stays free; see app/generation_server.py); "thread": in a pool thread of
# this process (what the app did first; kept for comparison and as a fallback).
WORKER_MODE = os.environ.get("STYLEMOTION_APP_WORKER", "process")
POLL_S = 0.02


def generation_job(project, mode: str | None = None, on_result=None, **options):
    """The job of generating ``project`` (a copy: later edits never race the worker).
    ``on_result(data)`` is called in the job's thread with a result that is still
    current, before it goes to the UI thread (the window starts drawing its preview
    frame there)."""
    snapshot = project.copy()
    in_thread = _thread_job(snapshot, options, on_result)
    if (mode or WORKER_MODE) == "process":
        return _process_job(snapshot, options, fallback=in_thread, on_result=on_result)
    return in_thread


def _thread_job(snapshot, options, on_result=None):
    tempo = options.get("tempo")

    def run(progress, cancel):
        started = time.perf_counter()
        generation = pipeline.generate(snapshot, progress=progress, cancel=cancel, **options)
        if cancel():
            raise pipeline.Cancelled()
        compute_s = time.perf_counter() - started
        used = tempo if tempo is not None else project_tempo(snapshot)
        data = view_data(generation, used, compute_s)
        data.project = snapshot
        data.view_s = time.perf_counter() - started - compute_s
        if on_result is not None and not cancel():
            on_result(data)
        return data

    return run


def _process_job(snapshot, options, fallback, on_result=None):
    def run(progress, cancel):
        from app.generation_server import ServerGone, server
        try:
            srv = server()
            job, replies = srv.submit(snapshot, options)
        except (ServerGone, OSError) as error:     # no child process here: do it in-thread
            print(f"stylemotion-app: generating in a thread ({error})", file=sys.stderr)
            return fallback(progress, cancel)
        try:
            # The parent's own (cached) robot model: the preview scene, the ZMP plot and
            # export need it; loaded here while the child computes.
            robot = pipeline.default_pipeline().robot(snapshot, options.get("robot"))[1]
            while True:
                if cancel():
                    srv.cancel(job)           # the child stops at its next check
                    raise pipeline.Cancelled()
                try:
                    message = replies.get(timeout=POLL_S)
                except queue.Empty:
                    continue
                kind = message[0]
                if kind == "progress":
                    progress(message[2], message[3])
                elif kind == "done":
                    data = message[2]
                    break
                elif kind == "cancelled":
                    raise pipeline.Cancelled()
                else:
                    raise StylemotionError(message[2])
        finally:
            srv.forget(job)
        data.generation.robot = robot
        data.project = snapshot
        if on_result is not None and not cancel():
            on_result(data)
        return data

    return run


def zmp_job(data):
    """The ZMP margin of a shown generation (slow: a kinematics pass per frame): in the
    low-priority "plots" server process when the generation came from a server (so it
    never delays the next generation), else in this thread."""
    def run(progress, cancel):
        if data.server_job is None:
            return data, zmp_margin(data.generation)
        from app.generation_server import ServerGone, server
        try:
            srv = server("plots")
            job, replies = srv.zmp(data.project, data.generation.motion)
        except (ServerGone, OSError):
            return data, zmp_margin(data.generation)
        try:
            while True:
                if cancel():
                    srv.cancel(job)
                    raise pipeline.Cancelled()
                try:
                    message = replies.get(timeout=POLL_S)
                except queue.Empty:
                    continue
                if message[0] == "cancelled":
                    raise pipeline.Cancelled()
                return data, (message[2] if message[0] == "zmp" else None)
        finally:
            srv.forget(job)

    return run
