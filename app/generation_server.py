"""The pipeline in a child process, so generation never shares the UI's interpreter.

A worker *thread* holds the GIL while it computes; every Python callback the UI thread
makes while painting (pyqtgraph's paint and boundingRect, the item models' data) then
waits for it, and on a loaded two-core machine one 20 ms repaint of the timeline
became a 100-300 ms stall. In a child process the UI keeps its interpreter to itself.

One server process per app session (``server()``), started on first use as
``python -m app.generation_server`` (a fresh interpreter: no fork of a process with Qt
threads, and unlike multiprocessing's "spawn" it never re-imports the parent's main
script), connected back over a local authenticated socket
(multiprocessing.connection), with its own stylemotion.pipeline caches. Requests are
handled one at a time in order; a job is stale when its client cancels it, or when a
newer request arrives on the same channel (the child's reader thread keeps the
cancelled jobs and each channel's "superseded up to" counter, which the pipeline's
cancel callback reads, so a stale run stops at its next check rather than finishing);
windows sharing the process never cancel each other's jobs. Results come back
as app.viewdata.ViewData without the robot model and the capture (the robot is 7 MB
pickled; the parent has its own cached copy), and without the retargeted source and
its analysis when they are the ones sent last (REUSED: a tempo edit changes neither;
the parent puts its copy back) — arrays only, ~1 MB, a few milliseconds to unpickle.
No Qt here.
"""
from __future__ import annotations

import itertools
import os
import queue
import secrets
import subprocess
import sys
import tempfile
import threading
import time
import traceback
from multiprocessing.connection import Client, Listener
from pathlib import Path

CONNECT_TIMEOUT_S = 60.0


# ---------------------------------------------------------------------- the child
def _serve(conn) -> None:
    """The child's loop: ("generate", id, project, options) -> progress..., then
    ("done", id, ViewData) | ("cancelled", id) | ("failed", id, message);
    ("zmp", id, project, motion) -> ("zmp", id, margins or None);
    ("cancel", id): jobs up to id stop; every request makes the older ones stale. A
    reader thread takes the messages so a cancel arrives while a generation runs."""
    from types import SimpleNamespace

    from app.viewdata import project_tempo, view_data, zmp_margin
    from stylemotion import pipeline
    from stylemotion.errors import Cancelled, StylemotionError

    inbox: queue.Queue = queue.Queue()
    # Stale jobs: cancelled one by one, or superseded by a newer request on the same
    # channel (a channel is one client's stream of edits; several windows, or a window
    # and its plots, share the process without cancelling each other), or all at close.
    cancelled: set = set()
    superseded_upto: dict = {}
    sent: dict = {}             # the parts of results the parent has already (reuse)
    everything = [False]
    gone = [False]              # the window closed its end: stop quietly
    send_lock = threading.Lock()

    def send(message):
        if gone[0]:
            return
        with send_lock:
            try:
                conn.send(message)
            except (OSError, EOFError, ValueError):   # a broken pipe at the app's exit
                gone[0] = True

    def read():
        while True:
            try:
                message = conn.recv()
            except (EOFError, OSError):
                inbox.put(("stop", 0, None))
                return
            if message[0] == "cancel":
                cancelled.add(message[1])
            elif message[0] == "cancel_all":
                everything[0] = True
            else:
                channel = message[2] if len(message) > 2 else None
                if message[0] != "stop" and channel is not None:
                    superseded_upto[channel] = max(superseded_upto.get(channel, 0),
                                                   message[1] - 1)
                inbox.put(message)
                if message[0] == "stop":
                    return

    threading.Thread(target=read, name="requests", daemon=True).start()
    while True:
        message = inbox.get()
        kind, job = message[0], message[1]
        if kind == "stop":
            return
        channel = message[2]

        def cancel(job=job, channel=channel):
            return (everything[0] or gone[0] or job in cancelled
                    or (channel is not None and job <= superseded_upto.get(channel, 0)))

        if kind == "zmp":
            if cancel():
                send(("cancelled", job))
                continue
            try:
                project, motion = message[3], message[4]
                robot = pipeline.default_pipeline().robot(project)[1]
                margin = zmp_margin(SimpleNamespace(motion=motion, robot=robot))
            except Exception:                 # a figure for a plot only
                margin = None
            send(("zmp", job, margin))
            continue
        project, options = message[3], message[4]

        def progress(fraction, text, job=job):
            send(("progress", job, float(fraction), str(text)))

        try:
            if cancel():
                raise Cancelled()
            started = time.perf_counter()
            generation = pipeline.generate(project, progress=progress, cancel=cancel,
                                           **options)
            if cancel():
                raise Cancelled()
            compute_s = time.perf_counter() - started
            tempo = options.get("tempo")
            data = view_data(generation, tempo if tempo is not None else project_tempo(project),
                             compute_s)
            data.view_s = time.perf_counter() - started - compute_s
            data.server_job = job
            data.generation = _without_models(generation, sent)
            data.sent_at = time.perf_counter()     # the parent's clock too (monotonic)
            send(("done", job, data))
        except Cancelled:
            send(("cancelled", job))
        except StylemotionError as error:
            send(("failed", job, str(error)))
        except Exception as error:            # a bug: say it, keep serving
            traceback.print_exc(file=sys.stderr)
            send(("failed", job, f"internal error ({type(error).__name__}: {error}); "
                                 "the project is unchanged"))


# Parts of a Generation that the pipeline's caches return unchanged from one run to the
# next (a tempo edit changes neither the retargeted source nor its analysis): sent once,
# then as the SAME marker that the parent replaces with the copy it received last
# (GenerationServer._read; one connection, in order). About half of each result.
REUSED = ("source_motion", "sequence")
# A string, not an object of a class here: the child runs this file as __main__, whose
# classes the parent could not unpickle.
SAME = "<the same as in the last result>"


def _without_models(generation, sent: dict | None = None):
    """The Generation minus what the parent has or does not need (robot, capture), and
    minus the parts ``sent`` records as already sent (updated here)."""
    import dataclasses
    parts = {"robot": None, "capture": None}
    if sent is not None:
        for name in REUSED:
            value = getattr(generation, name)
            if sent.get(name) is value:
                parts[name] = SAME
            else:
                sent[name] = value
    return dataclasses.replace(generation, **parts)


def _restore(data, received: dict) -> None:
    """(Parent) the SAME markers of a result replaced by the parts received before."""
    generation = getattr(data, "generation", None)
    if generation is None:
        return
    for name in REUSED:
        value = getattr(generation, name, None)
        if isinstance(value, str) and value == SAME:
            setattr(generation, name, received.get(name))
        else:
            received[name] = value


def child_main(argv=None) -> int:
    """``python -m app.generation_server ADDRESS`` with the auth key on stdin."""
    argv = sys.argv[1:] if argv is None else argv
    line = sys.stdin.readline().strip()
    if not line:
        return 0          # the app quit before it handed the key over
    key = bytes.fromhex(line)
    if len(argv) > 1 and argv[1] == "background":
        os.nice(10)       # plot figures wait for the generation, never the other way
    from stylemotion.sim.gl import ensure_gl_backend
    ensure_gl_backend()
    try:
        conn = Client(argv[0], family="AF_UNIX", authkey=key)
    except (FileNotFoundError, ConnectionError, EOFError):
        # the app quit while this process was starting (its socket is gone): nothing
        # to serve, and nobody to tell
        return 0
    try:
        _serve(conn)
    finally:
        conn.close()
    return 0


# ---------------------------------------------------------------------- the parent
class ServerGone(RuntimeError):
    pass


class GenerationServer:
    """The parent's handle: ``submit`` returns a job id and a queue of its messages; a
    reader thread dispatches the child's replies to the jobs' queues."""

    def __init__(self, role: str = "generate"):
        self.role = role
        self._ids = itertools.count(1)
        self._queues: dict = {}
        self._lock = threading.Lock()
        self.stopped = 0                  # stale runs the child stopped before their end
        self._received: dict = {}         # reused parts of results, as last received
        key = secrets.token_bytes(32)
        folder = tempfile.mkdtemp(prefix="stylemotion-gen-")
        address = os.path.join(folder, "socket")
        listener = Listener(address, family="AF_UNIX", authkey=key)
        root = str(Path(__file__).resolve().parents[1])
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join([root] + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
        # -P: not the working directory first on sys.path (``-m`` puts it there): the
        # child imports this checkout's app package (PYTHONPATH), never one that
        # happens to sit in the folder the app was started from
        self.process = subprocess.Popen(
            [sys.executable, "-P", "-m", "app.generation_server", address,
             "background" if role == "plots" else role],
            stdin=subprocess.PIPE, env=env)
        self.process.stdin.write((key.hex() + "\n").encode())
        self.process.stdin.close()
        # accept() blocks: wait for the child in a thread so a child that dies while
        # starting is noticed instead of hanging the caller.
        accepted = []
        acceptor = threading.Thread(target=lambda: accepted.append(listener.accept()),
                                    daemon=True)
        acceptor.start()
        deadline = time.monotonic() + CONNECT_TIMEOUT_S
        while acceptor.is_alive() and self.process.poll() is None and time.monotonic() < deadline:
            acceptor.join(0.05)
        if not accepted:
            self.process.kill()
            listener.close()
            raise ServerGone("the generation process did not start")
        listener.close()
        try:
            os.unlink(address)
            os.rmdir(folder)
        except OSError:
            pass
        self._conn = accepted[0]
        self.alive = True
        self._reader = threading.Thread(target=self._read, name="stylemotion-generation-reader",
                                        daemon=True)
        self._reader.start()

    def submit(self, project, options: dict, channel=None) -> tuple[int, queue.Queue]:
        """Queue a generation of ``project``; with a ``channel``, every older job of
        that channel becomes stale (without one, only :meth:`cancel` stops it)."""
        return self._send(lambda job: ("generate", job, channel, project, dict(options)))

    def zmp(self, project, motion, channel=None) -> tuple[int, queue.Queue]:
        """The ZMP margin of ``motion`` on ``project``'s robot (``channel`` as submit)."""
        return self._send(lambda job: ("zmp", job, channel, project, motion))

    def cancel(self, job: int) -> None:
        """``job`` stops at its next pipeline check (or is skipped if not started)."""
        try:
            with self._lock:
                self._conn.send(("cancel", job))
        except (OSError, ValueError):
            self.alive = False

    def _send(self, make):
        if not self.alive:
            raise ServerGone("the generation process has stopped")
        with self._lock:
            job = next(self._ids)
            q = self._queues.setdefault(job, queue.Queue())
            try:
                self._conn.send(make(job))
            except (OSError, ValueError) as error:
                self.alive = False
                raise ServerGone(f"the generation process has stopped ({error})") from error
        return job, q

    def forget(self, job) -> None:
        with self._lock:
            self._queues.pop(job, None)

    def _read(self):
        while True:
            try:
                message = self._conn.recv()
            except (EOFError, OSError):
                break
            except Exception:      # a reply this process cannot read: say so, end as gone
                traceback.print_exc(file=sys.stderr)
                break
            kind, job = message[0], message[1]
            if kind == "cancelled":
                self.stopped += 1
            elif kind == "done":            # every result, stale or not: keeps the order
                _restore(message[2], self._received)
            with self._lock:
                q = self._queues.get(job)
            if q is not None:
                q.put(message)
        self.alive = False
        with self._lock:
            queues = list(self._queues.items())
        for job, q in queues:
            q.put(("failed", job, "the generation process stopped unexpectedly; edit again to restart it"))

    def close(self, timeout_s: float = 5.0) -> None:
        if self.alive:
            try:
                with self._lock:
                    self._conn.send(("cancel_all", 0))
                    self._conn.send(("stop", 0))
            except (OSError, ValueError):
                pass
        try:
            self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(timeout_s)
        self.alive = False
        self._conn.close()


_servers: dict = {}
_server_lock = threading.Lock()         # guards the two dicts, briefly
_role_locks: dict = {}                  # role -> lock held while its server starts


def server(role: str = "generate") -> GenerationServer:
    """The session's server for ``role`` ("generate", or "plots": the slow plot
    figures, at a lower CPU priority), started, or restarted after it died, on use.
    A server starting (~1 s: a new interpreter and its imports) holds up only the
    callers of its own role: the first edit's generation never waits for the plots
    server the first ZMP plot started."""
    with _server_lock:
        role_lock = _role_locks.setdefault(role, threading.Lock())
    with role_lock:
        with _server_lock:
            current = _servers.get(role)
        if current is None or not current.alive:
            current = GenerationServer(role)
            with _server_lock:
                _servers[role] = current
        return current


def shutdown() -> None:
    with _server_lock:
        servers = list(_servers.values())
        _servers.clear()
    for s in servers:
        s.close()


import atexit  # noqa: E402

atexit.register(shutdown)

if __name__ == "__main__":
    sys.exit(child_main())
