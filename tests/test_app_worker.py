"""The app's job runner and its generation server process, on their own: a newer
request stops the stale job at its next cancel check and only the newest result is
ever delivered; the server process generates exactly what the core does in-process."""
from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("PySide6")
pytest.importorskip("pytestqt")

from stylemotion.project import load_project  # noqa: E402

SAMPLE = Path(__file__).resolve().parents[1] / "projects" / "folk_dance.smproj"


def test_a_newer_request_stops_the_stale_job_and_only_the_newest_result_arrives(qtbot):
    from app.worker import JobRunner
    from stylemotion.errors import Cancelled

    runner = JobRunner()
    delivered, started = [], threading.Event()
    runner.finished.connect(delivered.append)
    checks = {"stale": 0}

    def stale(progress, cancel):
        started.set()
        for _ in range(2000):               # 10 s unless cancelled
            checks["stale"] += 1
            if cancel():
                raise Cancelled()
            time.sleep(0.005)
        return "stale"

    runner.request(stale)
    assert started.wait(5)
    runner.request(lambda progress, cancel: "newest")
    qtbot.waitUntil(lambda: delivered == ["newest"], timeout=5000)
    qtbot.waitUntil(lambda: runner.stopped_jobs == 1, timeout=5000)
    assert checks["stale"] < 1000           # it stopped, it did not run to its end
    qtbot.wait(50)
    assert delivered == ["newest"] and runner.discarded_jobs == 1


@pytest.fixture(scope="module")
def project():
    p = load_project(SAMPLE)
    p.method = "proportional"
    return p


def test_the_server_process_generates_what_the_core_generates(qtbot, project):
    from app.worker import generation_job
    from stylemotion import pipeline

    data = generation_job(project, mode="process")(lambda f, m: None, lambda: False)
    local = pipeline.generate(project)
    assert data.server_job is not None and data.generation.capture is None
    assert data.generation.robot.name == local.robot.name == "talos"
    assert np.array_equal(data.motion.q, local.motion.q)
    assert np.array_equal(data.motion.base_pos, local.motion.base_pos)
    assert data.generation.report["max_velocity_ratio"] == local.report["max_velocity_ratio"]
    assert data.duration_s == pytest.approx(local.motion.duration_s)


def test_the_server_stops_a_superseded_run(qtbot, project):
    from app.generation_server import server

    srv = server()
    stopped = srv.stopped
    slow = project.copy()
    slow.method = "styles"          # seconds of temporal scaling: time to supersede it
    slow.tempo = 1.3
    old, old_replies = srv.submit(slow, {}, channel="edits")
    # superseded once it is under way (its first progress report), not after a fixed
    # sleep: the sample's scaling takes 0.3 s on a fast day, and a sleep of that much
    # let it finish first
    replies = [old_replies.get(timeout=120)]
    assert replies[0][0] == "progress", replies
    newer = project.copy()
    newer.tempo = 0.8
    new, new_replies = srv.submit(newer, {}, channel="edits")
    while replies[-1][0] == "progress":
        replies.append(old_replies.get(timeout=120))
    assert replies[-1] == ("cancelled", old)
    while True:
        message = new_replies.get(timeout=120)
        if message[0] != "progress":
            break
    assert message[0] == "done" and message[1] == new
    assert message[2].generation.report["tempo"] == 0.8
    assert srv.stopped == stopped + 1
    srv.forget(old)
    srv.forget(new)


def test_without_a_server_process_the_job_generates_in_its_thread(qtbot, project, monkeypatch):
    import app.generation_server as gs
    from app.worker import generation_job, zmp_job

    def no_server(role="generate"):
        raise gs.ServerGone("no child processes here")
    monkeypatch.setattr(gs, "server", no_server)
    data = generation_job(project, mode="process")(lambda f, m: None, lambda: False)
    assert data.server_job is None and data.generation.capture is not None
    assert data.duration_s == pytest.approx(21.0, abs=0.01)
    shown, margin = zmp_job(data)(lambda f, m: None, lambda: False)
    assert shown is data and margin.shape == (data.motion.n_frames,)


def test_requests_on_other_channels_do_not_supersede_each_other(qtbot, project):
    # Two windows share the server process: a newer request of one must not stop the
    # other's (the screenshot window used to wait forever behind a closed window's).
    from app.generation_server import server

    srv = server()
    first = project.copy()
    first.tempo = 1.1
    second = project.copy()
    second.tempo = 0.9
    a, a_replies = srv.submit(first, {}, channel="window A")
    b, b_replies = srv.submit(second, {}, channel="window B")
    results = {}
    for job, replies in ((a, a_replies), (b, b_replies)):
        while True:
            message = replies.get(timeout=120)
            if message[0] != "progress":
                break
        results[job] = message
        srv.forget(job)
    assert results[a][0] == "done" and results[a][2].generation.report["tempo"] == 1.1
    assert results[b][0] == "done" and results[b][2].generation.report["tempo"] == 0.9


def test_parts_that_did_not_change_are_sent_once_and_restored(qtbot, project):
    # A tempo edit changes neither the retargeted source nor its analysis: the server
    # sends them with the first result only; the next ones get the parent's copy.
    from app.generation_server import SAME, server
    from app.worker import generation_job
    from stylemotion import pipeline

    first, second = project.copy(), project.copy()
    first.tempo, second.tempo = 1.15, 0.95
    a = generation_job(first, mode="process")(lambda f, m: None, lambda: False)
    b = generation_job(second, mode="process")(lambda f, m: None, lambda: False)
    local = pipeline.generate(second)
    assert b.generation.sequence is a.generation.sequence             # reused, not resent
    assert b.generation.source_motion is a.generation.source_motion
    assert b.generation.sequence is not SAME
    assert np.array_equal(b.generation.source_motion.q, local.source_motion.q)
    assert np.allclose(b.generation.sequence.keypose_times_s, local.sequence.keypose_times_s)
    assert np.array_equal(b.motion.q, local.motion.q)
    assert server()._received["sequence"] is b.generation.sequence


def test_a_generation_server_child_whose_app_has_quit_exits_quietly(tmp_path, monkeypatch,
                                                                     capsys):
    # the app quit while the plot server's child was starting: its Client() to the gone
    # socket printed a FileNotFoundError traceback to the terminal
    import io
    from app import generation_server
    monkeypatch.setattr("sys.stdin", io.StringIO("00ff\n"))
    assert generation_server.child_main([str(tmp_path / "gone.sock")]) == 0
    monkeypatch.setattr("sys.stdin", io.StringIO(""))      # not even the key came
    assert generation_server.child_main([str(tmp_path / "gone.sock")]) == 0
    assert "Traceback" not in capsys.readouterr().err
