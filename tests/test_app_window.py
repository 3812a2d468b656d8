"""The authoring window on the real sample project (pytest-qt, offscreen Qt, EGL MuJoCo).

One window for the module (generation of the sample takes seconds); it works on a copy
of projects/folk_dance.smproj in a temporary folder with the baseline (proportional)
method so every regeneration is quick; the screenshot test runs the sample as shipped."""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("PySide6")
pytest.importorskip("pytestqt")

from PySide6.QtCore import QEvent, QPoint, QPointF, QSettings, Qt  # noqa: E402
from PySide6.QtGui import QImage, QMouseEvent  # noqa: E402
from PySide6.QtTest import QTest  # noqa: E402
from PySide6.QtWidgets import QApplication  # noqa: E402

from stylemotion.project import load_project, save_project  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "projects" / "folk_dance.smproj"
SIZE = (1400, 900)


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("app")
    project = load_project(SAMPLE)
    project.method = "proportional"
    save_project(project, folder / "piece.smproj")
    return folder


@pytest.fixture(scope="module")
def window(qapp, workdir):
    from app.window import MainWindow
    settings = QSettings(str(workdir / "settings.ini"), QSettings.IniFormat)
    w = MainWindow(workdir / "piece.smproj", settings=settings, interactive=False)
    w.resize(*SIZE)
    w.show()
    assert w.wait_generated(300), w.errors
    yield w
    w.document.undo_stack.setClean()
    w.close()


def _regenerated(window, before: int) -> None:
    assert window.wait_generated(120), window.errors
    assert window.generations > before


def _array(image: QImage) -> np.ndarray:
    image = image.convertToFormat(QImage.Format_RGB888)
    w, h = image.width(), image.height()
    data = np.frombuffer(image.constBits(), np.uint8, count=image.bytesPerLine() * h)
    return data.reshape(h, image.bytesPerLine())[:, :3 * w].reshape(h, w, 3).copy()


def _region(window, widget) -> tuple[slice, slice]:
    top_left = widget.mapTo(window, QPoint(0, 0))
    return (slice(top_left.y(), top_left.y() + widget.height()),
            slice(top_left.x(), top_left.x() + widget.width()))


def _drag(viewport, start: QPoint, end: QPoint, steps: int = 8) -> None:
    """Press, move with the button held (QTest.mouseMove carries no buttons), release."""
    QTest.mousePress(viewport, Qt.LeftButton, Qt.NoModifier, start)
    for k in range(1, steps + 1):
        p = start + (end - start) * (k / steps)
        event = QMouseEvent(QEvent.MouseMove, QPointF(p), QPointF(viewport.mapToGlobal(p)),
                            Qt.NoButton, Qt.LeftButton, Qt.NoModifier)
        QApplication.sendEvent(viewport, event)
        QTest.qWait(5)
    QTest.mouseRelease(viewport, Qt.LeftButton, Qt.NoModifier, end)


def test_generation_fills_every_view(window):
    view = window.view
    report = view.generation.report
    assert len(window.timeline.markers) == len(window.project.keyposes) == 17
    assert window.fault_model.rowCount() == (len(report["faults"])
                                             + len(report["modifications"]))
    assert window.fault_model.rowCount() > 0
    assert view.duration_s == pytest.approx(report["duration_s"], abs=1e-6)
    assert set(view.speed) == {"legs", "waist", "arms"}
    assert view.speed_bound == pytest.approx(0.65) and view.angle_bound == pytest.approx(0.8)
    assert {b[0] for b in view.robot_bars} == {"legs", "waist", "arms"}
    assert window.preview.last_image is not None and window.preview.last_image.std() > 5
    # the task bars are painted (one item per owner): the STAND colour fills part of
    # the timeline
    from app.timeline import BAR_COLOURS
    shot = _array(window.timeline.grab().toImage())
    stand = (np.abs(shot - np.array(BAR_COLOURS["STAND"])).max(axis=2) < 12).mean()
    assert stand > 0.01


def test_clicking_a_fault_moves_the_cursor(window):
    rows = [r for r in range(window.fault_model.rowCount())
            if (window.fault_model.time_of(r) or 0) > 1.0]
    assert rows
    row = rows[len(rows) // 2]
    index = window.fault_model.index(row, 0)
    view = window.fault_panel.view
    view.scrollTo(index)
    QTest.mouseClick(view.viewport(), Qt.LeftButton, Qt.NoModifier,
                     view.visualRect(index).center())
    assert window.cursor_s == pytest.approx(window.fault_model.time_of(row), abs=1e-9)
    assert window.timeline.cursor.value() == pytest.approx(window.cursor_s)


def test_dragging_a_marker_moves_the_keypose_and_changes_the_motion(window):
    from app import commands
    # With one tempo for the whole piece the baseline method ignores the keyposes; a
    # tempo change at a keypose makes its time matter to the motion. The keypose is a
    # manual one: the pipeline re-detects unlocked detected keyposes on every run, so a
    # moved detected keypose comes back at its old time (see the report).
    kps = window.project.keyposes
    index = window.keypose_model.add(0.5 * (kps[8].time_s + kps[9].time_s))
    assert index == 9
    window.document.push(commands.SetTempoMap([(0, 1.0), (index, 1.2)]))
    _regenerated(window, window.generations)
    old_time = window.project.keyposes[index].time_s
    old_q = window.view.motion.q.copy()
    n_before = window.generations
    timeline = window.timeline
    timeline.tracks.setXRange(0, window.view.duration_s, padding=0)
    QApplication.processEvents()
    t_out = window.to_out(old_time)
    assert timeline.markers[index].value() == pytest.approx(t_out)
    start = timeline.mapFromScene(timeline.marker_scene_pos(index, 0.3))
    end = timeline.mapFromScene(timeline.view_to_scene(t_out + 0.4, 0.3))
    assert end.x() - start.x() > 10
    expected = window.to_src(t_out + 0.4)
    _drag(timeline.viewport(), start, end)
    moved = window.project.keyposes[index]
    assert moved.time_s == pytest.approx(expected, abs=0.05)
    assert moved.time_s - old_time > 0.3
    assert moved.source == "manual"
    assert window.document.undo_stack.undoText().startswith(f"move keypose {index + 1}")
    _regenerated(window, n_before)
    assert window.view.project.keyposes[index].time_s == pytest.approx(moved.time_s)
    new_q = window.view.motion.q
    assert new_q.shape != old_q.shape or np.abs(new_q - old_q).max() > 1e-3
    # undo puts the keypose back exactly and regenerates the old motion
    window.document.undo_stack.undo()
    assert window.project.keyposes[index].time_s == old_time
    _regenerated(window, window.generations)
    assert np.array_equal(window.view.motion.q, old_q)
    window.document.undo_stack.undo()
    window.document.undo_stack.undo()
    assert window.project.tempo_map == [] and len(window.project.keyposes) == 17
    _regenerated(window, window.generations)


def test_a_locked_marker_does_not_move(window):
    window.keypose_model.set_locked(2, True)
    _regenerated(window, window.generations)
    old = window.project.copy()
    timeline = window.timeline
    start = timeline.mapFromScene(timeline.marker_scene_pos(2, 0.3))
    _drag(timeline.viewport(), start, start + QPoint(60, 0))
    assert window.project == old
    window.document.undo_stack.undo()
    assert not window.project.keyposes[2].locked


def test_tempo_change_regenerates_and_the_preview_changes(window):
    window.set_cursor(6.0)
    assert window.wait_frame()
    before_image = window.preview.last_image.copy()
    duration = window.view.duration_s
    n_before = window.generations
    window.tempo_panel.ratio.setValue(1.25)          # as typed in the Tempo panel
    assert window.project.tempo == 1.25
    _regenerated(window, n_before)
    assert window.view.duration_s == pytest.approx(duration / 1.25, abs=0.02)
    assert window.cursor_s == 6.0 and window.preview.last_image_time == 6.0
    after = window.preview.last_image.astype(int)
    assert np.abs(after - before_image).mean() > 0.5
    assert (np.abs(after - before_image).max(axis=2) > 30).mean() > 0.002
    window.document.undo_stack.undo()
    assert window.project.tempo == 1.0
    _regenerated(window, window.generations)


def test_a_tempo_edit_shows_a_draft_at_once_then_the_computed_motion(window, qtbot):
    window.set_cursor(6.0)
    assert window.wait_frame()
    before_image = window.preview.last_image.copy()
    duration = window.view.duration_s
    n_before = window.generations
    bars_end = window.timeline._task_bars["source"].bars[:, 1].max()
    window.tempo_panel.ratio.setValue(1.25)
    assert window._regen.isActive() and window._regen.interval() == 0   # asked at once ...
    window._regen.stop()          # ... held back here, so the draft is seen on its own
    # at once, before any generation: the shown motion re-timed, in every view's time
    draft = window.draft
    assert draft is not None and window.generations == n_before
    assert draft.motion.metadata["draft"] is True
    assert draft.motion.duration_s == pytest.approx(duration / 1.25, abs=1.5 / 120)
    assert window.duration_s == draft.motion.duration_s
    kp = window.project.keyposes[5].time_s
    assert window.timeline.markers[5].value() == pytest.approx(float(draft.warp.to_out(kp)))
    assert window.timeline.is_draft
    qtbot.waitUntil(lambda: not window.fault_panel.view.isEnabled(), timeout=2000)
    assert window.timeline.ratios.opacity() < 0.5
    # the previous motion's task bars move to the draft's timing
    assert window.timeline._task_bars["source"].bars[:, 1].max() == pytest.approx(
        bars_end / 1.25, abs=1e-6)
    qtbot.waitUntil(lambda: window.preview.showing_draft
                    and window.preview.last_image_time == 6.0, timeout=5000)
    assert window.preview.draft_badge.isVisibleTo(window.preview)
    assert window.generations == n_before           # the draft came before the worker
    draft_image = window.preview.last_image.astype(int)
    assert (np.abs(draft_image - before_image).max(axis=2) > 30).mean() > 0.002
    # then the computed motion replaces it; with the baseline method the draft (the
    # tempo-1 motion re-timed) is the same resampling of the source, to interpolation
    window.regenerate()
    _regenerated(window, n_before)
    assert window.draft is None and not window.preview.showing_draft
    assert not window.preview.draft_badge.isVisibleTo(window.preview)
    assert window.fault_panel.view.isEnabled() and not window.timeline.is_draft
    final = window.view.motion
    assert final.n_frames == draft.motion.n_frames
    assert np.abs(final.q - draft.motion.q).max() < 0.02
    assert np.abs(final.base_pos - draft.motion.base_pos).max() < 0.005
    assert window.preview.last_image_time == 6.0
    window.document.undo_stack.undo()
    assert window.draft is not None                 # undo is an edit too: a draft first
    _regenerated(window, window.generations)
    assert window.view.duration_s == pytest.approx(duration, abs=1e-9)


def test_a_superseded_generation_is_stopped_and_never_shown(window):
    from app import commands
    from app.generation_server import server
    n_before = window.generations
    stopped, discarded = server().stopped, window.runner.discarded_jobs
    window.document.push(commands.SetTempo(1.1))
    window.regenerate()
    first = window.runner.current
    QApplication.processEvents()
    window.document.push(commands.SetTempo(0.9))
    window.regenerate()
    assert first.cancelled
    _regenerated(window, n_before)
    assert window.generations == n_before + 1
    assert window.view.project.tempo == 0.9 == window.view.generation.report["tempo"]
    # the stale job was dropped (its result, if the server finished it before the
    # cancel came, never reached a view); test_app_worker shows the server stopping
    # a long run mid-way
    assert window.runner.discarded_jobs == discarded + 1
    assert server().stopped in (stopped, stopped + 1)
    window.document.undo_stack.undo()
    window.document.undo_stack.undo()
    _regenerated(window, window.generations)
    assert window.project.tempo == 1.0


def test_keyboard_shortcuts(window):
    window.activateWindow()
    window.set_cursor(1.25)
    n = len(window.project.keyposes)
    QTest.keyClick(window, Qt.Key_K)
    assert len(window.project.keyposes) == n + 1
    assert any(abs(window.to_out(k.time_s) - 1.25) < 1e-6 for k in window.project.keyposes)
    QTest.keyClick(window, Qt.Key_Z, Qt.ControlModifier)
    assert len(window.project.keyposes) == n
    QTest.keyClick(window, Qt.Key_Z, Qt.ControlModifier | Qt.ShiftModifier)
    assert len(window.project.keyposes) == n + 1
    QTest.keyClick(window, Qt.Key_Delete)
    assert len(window.project.keyposes) == n
    QTest.keyClick(window, Qt.Key_Right)
    assert window.cursor_s == pytest.approx(1.25 + 1 / 120)
    QTest.keyClick(window, Qt.Key_Left)
    QTest.keyClick(window, Qt.Key_Left)
    assert window.cursor_s == pytest.approx(1.25 - 1 / 120)
    QTest.keyClick(window, Qt.Key_Space)
    assert window.preview.play.isChecked()
    QTest.qWait(300)
    QTest.keyClick(window, Qt.Key_Space)
    assert not window.preview.play.isChecked()
    assert window.cursor_s > 1.25 + 0.1
    _regenerated(window, window.generations - 1)


def test_a_new_edit_cancels_the_stale_run(window):
    n_before = window.generations
    window.document.push(__import__("app.commands", fromlist=["x"]).SetTempo(1.1))
    window.regenerate()
    first = window.runner.current
    window.document.push(__import__("app.commands", fromlist=["x"]).SetTempo(0.9))
    window.regenerate()
    assert first.cancelled and window.runner.current is not first
    _regenerated(window, n_before)
    assert window.generations == n_before + 1          # only the newest run is shown
    assert window.view.project.tempo == 0.9
    window.document.undo_stack.undo()
    _regenerated(window, window.generations)
    assert window.project.tempo == 1.0


def test_the_computed_frame_is_drawn_ahead_and_matches_a_fresh_render(window):
    """The render thread draws a finished generation's frame while the result travels
    to the UI thread; what is shown is the frame of that motion at the cursor, as a
    renderer of its own draws it, scaled to the preview's size by the render thread."""
    import mujoco
    from stylemotion.sim.render import Renderer
    from stylemotion.sim.scene import qpos_from_motion, scene

    window.set_cursor(4.0)
    assert window.wait_frame()
    ahead = window.render.frames_prepared
    window.tempo_panel.ratio.setValue(1.2)
    _regenerated(window, window.generations)
    assert window.wait_frame()
    # Whether the render thread got the result before the UI thread asked for the
    # frame is a race (bench_app.py prints how often it wins); a result is never drawn
    # ahead more than once, and the frame shown is right either way (below).
    assert window.render.frames_prepared - ahead in (0, 1)
    assert window.preview.shown_serial == window.render.serial
    assert not window.preview.showing_draft and window.preview.last_image_time == 4.0
    # the same frame, drawn here from the shown motion with the preview's camera
    motion = window.view.motion
    model = scene(window.view.generation.robot)
    qpos = qpos_from_motion(model, motion)[int(round(4.0 * motion.rate_hz))]
    az, el, dist, height = window.preview.camera.as_tuple()
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.lookat[:] = (qpos[0], qpos[1], height)
    camera.azimuth, camera.elevation, camera.distance = az, el, dist
    with Renderer(model, *window.render.size, camera=camera) as own:
        expected = own.frame(qpos, support=True).astype(int)
    shown = window.preview.last_image.astype(int)
    assert shown.shape == expected.shape
    assert np.abs(shown - expected).mean() < 1.0
    # shown as it came: fitted to the widget (one side equal, 4:3 kept)
    frame, label = window.preview.image.frame, window.preview.image.target_size()
    assert frame.width() <= label[0] and frame.height() <= label[1]
    assert frame.width() == label[0] or frame.height() == label[1]
    assert frame.width() * 3 == pytest.approx(frame.height() * 4, abs=4)
    window.document.undo_stack.undo()
    _regenerated(window, window.generations)
    assert window.project.tempo == 1.0


def test_the_style_dock_imitates_the_style_and_the_preview_shows_it(window, workdir):
    """Style dock: a style file, λ1 and a skill-parameter weight, then 'Imitate on the
    robot' runs pipeline.imitate_style in the background; the preview shows the
    imitation (its own duration), the dock says how close the ring came, and the
    weight reached the optimiser. Undoing the file shows the dance again."""
    from stylemotion import samples
    from stylemotion.spatial.style import extract_style
    from stylemotion.spatial.taskmodel import track_from_capture

    style = extract_style("ringtoss", [track_from_capture(c)
                                       for c in samples.ring_toss("A", 12, 0)], "A")
    path = style.save(workdir / "player_a.json")
    before = window.generations
    panel = window.style_panel
    assert not panel.imitate_button.isEnabled()          # no style file yet
    assert panel.add_file(path)
    window.wait_generated(120)
    row = list(panel.params).index("duration")
    panel.weights.item(row, 0).setText("4")             # edits the project's weights
    window.wait_generated(120)
    assert window.project.styles.weights["duration"] == 4.0
    assert panel.imitate_button.isEnabled()
    dance_s = window.view.duration_s
    panel.imitate_button.click()
    assert window.style_runner.wait(120), window.errors
    result = window.imitation
    assert result is not None and result.report["weights"] == {"duration": 4.0}
    assert result.report["ring"]["distance_to_goal_m"] < 0.05
    assert "cm from the goal" in window.status_label.text()
    assert window.preview.duration_s == pytest.approx(result.motion.duration_s)
    assert abs(result.motion.duration_s - dance_s) > 1.0
    assert window.wait_frame()
    window.document.undo_stack.undo()                   # the weight
    window.document.undo_stack.undo()                   # the file
    _regenerated(window, before)
    assert not window.project.styles.files
    assert window.preview.duration_s == pytest.approx(window.view.duration_s)


def test_export_from_the_app_matches_the_cli_byte_for_byte(window, workdir):
    from app.export_dialog import ExportDialog
    from stylemotion.cli import main as cli_main
    from stylemotion.export import FORMAT_NAMES, output_paths

    window.document.save()
    dialog = ExportDialog(window.default_export_settings(), window)
    for check in dialog.checks.values():
        check.setChecked(True)
    dialog.rate.setValue(60.0)
    dialog.folder.setText(str(workdir / "from_app"))
    dialog.name.setText("dance")
    settings = dialog.settings()
    assert settings.formats == list(FORMAT_NAMES) and not settings.allow_faults
    # The baseline leaves ZMP faults: safety first, as the CLI, nothing is exported ...
    window.export(settings)
    assert window.export_runner.wait(300)
    assert window.exported_files is None and "refusing to export" in window.last_error
    assert not any(p.exists() for p in output_paths(workdir / "from_app" / "dance",
                                                    FORMAT_NAMES))
    # ... unless the person says so, which the report records.
    dialog.allow.setChecked(True)
    window.export(dialog.settings())
    assert window.export_runner.wait(300), window.errors
    assert window.exported_files, window.errors
    code = cli_main(["generate", str(window.project.path), "-o",
                     str(workdir / "from_cli" / "dance.csv"), "--format", ",".join(FORMAT_NAMES),
                     "--rate", "60", "--report", str(workdir / "from_cli" / "dance.report.json"),
                     "--allow-faults"])
    assert code == 0
    app_files = output_paths(workdir / "from_app" / "dance", FORMAT_NAMES)
    cli_files = output_paths(workdir / "from_cli" / "dance", FORMAT_NAMES)
    assert sorted(map(str, window.exported_files)) == sorted(
        map(str, app_files + [workdir / "from_app" / "dance.report.json"]))
    for a, b in zip(app_files, cli_files):
        assert a.read_bytes() == b.read_bytes(), a.name
    reports = [json.loads((workdir / d / "dance.report.json").read_text())
               for d in ("from_app", "from_cli")]
    for r in reports:
        r.pop("compute_s"), r.pop("timings_s")      # wall-clock figures
    assert reports[0] == reports[1]
    assert reports[0]["exported_despite_faults"] is True and reports[0]["faults_remaining"] > 0
    # A refused export afterwards writes nothing: it rewrote the report beside these
    # files, and lost its record that they were exported despite faults.
    before = {p: p.read_bytes() for p in window.exported_files}
    dialog.allow.setChecked(False)
    window.export(dialog.settings())
    assert window.export_runner.wait(300)
    assert "refusing to export" in window.last_error
    assert {p: p.read_bytes() for p in before} == before


def test_export_never_writes_over_the_projects_own_files(window, tmp_path):
    # a BVH export named after the capture, in its folder, replaced the capture; an
    # export folder that cannot be made was an 'internal error'
    import shutil

    from app.export_dialog import ExportSettings, export_job
    from stylemotion.errors import StylemotionError
    project = window.project.copy()
    capture = tmp_path / "take.bvh"
    shutil.copy(project.capture, capture)
    project.capture, project.path = capture, tmp_path / "piece.smproj"
    before = capture.read_bytes()
    job = export_job(project, ExportSettings(folder=tmp_path, name="take",
                                             formats=["csv", "bvh"], allow_faults=True))
    with pytest.raises(StylemotionError, match="take.bvh is one of the project's own files"):
        job(lambda f, m: None, lambda: False)
    assert capture.read_bytes() == before and not (tmp_path / "take.csv").exists()
    (tmp_path / "notes.txt").write_text("x")
    job = export_job(project, ExportSettings(folder=tmp_path / "notes.txt" / "export", name="m",
                                             formats=["csv"], allow_faults=True))
    with pytest.raises(StylemotionError, match="cannot make the export folder .*choose another"):
        job(lambda f, m: None, lambda: False)


def test_a_file_that_cannot_play_never_replaces_the_open_project(window, tmp_path):
    # a binary "BVH", a project whose capture is gone or whose robot is unknown: each
    # was opened in place of the good project, the error coming from the generation
    before, path_before = window.project.copy(), window.project.path
    bad = tmp_path / "broken.bvh"
    bad.write_bytes(bytes(range(256)) * 40)
    document = json.loads(SAMPLE.read_text())       # format 1: the capture is a path
    document["capture"] = str((SAMPLE.parent / document["capture"]).resolve())
    cases = [(bad, "binary data, not a BVH")]
    for name, change, words in (("moved", {"capture": "moved_away.bvh"}, "capture file is missing"),
                                ("r2d2", {"robot": "r2d2"}, "unknown robot 'r2d2'")):
        changed = dict(document, **change)
        (tmp_path / f"{name}.smproj").write_text(json.dumps(changed))
        cases.append((tmp_path / f"{name}.smproj", words))
    for path, words in cases:
        assert not window.open_project(path)
        assert words in window.errors[-1], window.errors[-1]
        assert window.project == before and window.project.path == path_before


def test_a_generation_refusal_counts_keyposes_as_the_app_shows_them(window):
    before = window.generations
    n = len(window.project.keyposes)
    window.keypose_model.add(500.0)                 # past the capture's end
    assert window.wait_generated(120) is False or window.generations == before
    message = window.errors[-1]
    assert f"keypose {n + 1} at 500 s is after the end" in message and "keyposes[" not in message
    window.document.undo_stack.undo()
    _regenerated(window, before)


def test_a_refused_beat_grid_leaves_the_fields_showing_the_project(window):
    panel = window.tempo_panel
    bpm = window.project.beats.tempo_bpm
    panel.grid_bpm.setValue(5.0)
    assert window.errors[-1].startswith("the capture grid's BPM must be a tempo in beats "
                                        "per minute of at least 10")
    assert window.project.beats.tempo_bpm == bpm
    assert panel.grid_bpm.value() == (bpm or 0.0)
    # typed key by key, "120" applies once, in full (it asked for 1 BPM first)
    assert not panel.grid_bpm.keyboardTracking() and not panel.bpm.keyboardTracking()


def test_autosave_and_recovery(window, qapp, workdir):
    from app.document import autosave_path
    from app.window import MainWindow
    window.document.save()
    window.keypose_model.add(0.4)
    assert window.document.autosave() == autosave_path(window.project.path)
    expected = window.project.copy()
    settings = QSettings(str(workdir / "settings.ini"), QSettings.IniFormat)
    asked = []
    other = MainWindow(window.project.path, settings=settings, interactive=False,
                       ask_recover=lambda p, a: asked.append(a) or True)
    try:
        assert asked == [autosave_path(window.project.path)]
        assert other.project == expected and other.document.dirty
        other.document.undo_stack.undo()           # the recovery is itself undoable
        assert other.project == load_project(window.project.path)
    finally:
        other.runner.cancel(quiet=True)
        other.document.undo_stack.setClean()
        other.close()
    window.document.undo_stack.undo()
    window.document.save()
    assert not autosave_path(window.project.path).exists()
    assert str(window.project.path.resolve()) in window.recent_files()


def test_a_never_saved_project_is_recovered_from_its_autosave(qapp, tmp_path):
    # a project started from a capture autosaves to a fallback file; opening the
    # capture again (after a crash) never offered it, and File > Open on it read it as
    # a capture ('unknown capture format .autosave')
    from app import commands
    from app.window import MainWindow
    capture = ROOT / "resources" / "samples" / "folk_dance.bvh"
    settings = QSettings(str(tmp_path / "settings.ini"), QSettings.IniFormat)
    asked = []
    w = MainWindow(None, settings=settings, interactive=False,
                   ask_recover=lambda p, a: asked.append(a) or True)
    try:
        w.autosave_fallback = tmp_path / "untitled.smproj.autosave"
        assert w.open_project(capture)
        fresh = w.project.copy()
        w.document.push(commands.SetTempo(1.4))
        assert w.document.autosave() == w.autosave_fallback
        w.document.undo_stack.setClean()
        assert w.open_project(capture)
        assert asked == [w.autosave_fallback]
        assert w.project.tempo == 1.4 and w.project.path is None and w.document.dirty
        w.document.undo_stack.undo()             # the recovery is itself undoable
        assert w.project == fresh
        w.document.undo_stack.setClean()
        assert w.open_project(w.autosave_fallback), w.errors
        assert w.project.tempo == 1.4 and w.project.path is None
    finally:
        w.runner.cancel(quiet=True)
        w.document.undo_stack.setClean()
        w.close()


def test_the_skeleton_panel_maps_what_the_presets_do_not(qapp, tmp_path):
    # a studio BVH whose left hand has a name no preset knows: the app refused it with
    # advice for the CLI (--mapping); now it opens, the panel marks the joint, a pick
    # maps it (undoable) and the dance generates
    from app.window import MainWindow
    text = (ROOT / "resources" / "samples" / "folk_dance.bvh").read_text()
    (tmp_path / "studio.bvh").write_text(text.replace("left_hand", "LHandX"))
    settings = QSettings(str(tmp_path / "settings.ini"), QSettings.IniFormat)
    w = MainWindow(None, settings=settings, interactive=False)
    try:
        assert w.open_project(tmp_path / "studio.bvh")
        panel = w.skeleton_panel
        assert panel.missing == ["left_hand"]
        assert "left hand unmapped" in w.errors[-1] and "--mapping" not in w.errors[-1]
        row = panel.common.index("pelvis")
        assert panel.table.cellWidget(row, 1).currentText() == "pelvis"
        assert panel.table.item(row, 2).text() == "preset"
        errors = len(w.errors)
        panel.pick("left_hand", "LHandX")
        assert w.project.capture_options.mapping == {"left_hand": "LHandX"}
        assert panel.missing == [] and w.document.dirty
        assert w.wait_generated(120) and len(w.errors) == errors, w.errors
        assert w.view is not None and w.view.generation.motion.n_frames > 100
        w.document.undo_stack.undo()
        assert w.project.capture_options.mapping == {} and panel.missing == ["left_hand"]
    finally:
        w.runner.cancel(quiet=True)
        w.document.undo_stack.setClean()
        w.close()


def test_the_skeleton_panel_shows_a_c3ds_marker_sets(qapp, tmp_path):
    from conftest import need_shared

    from app.window import MainWindow
    path = need_shared(ROOT.parent / "shared" / "captures" / "c3d" / "Qualisys.c3d")
    settings = QSettings(str(tmp_path / "settings.ini"), QSettings.IniFormat)
    w = MainWindow(None, settings=settings, interactive=False)
    try:
        assert w.open_project(path), w.errors
        panel = w.skeleton_panel
        assert panel.missing == [] and "qualisys_cast" in panel.summary.text()
        row = panel.common.index("pelvis")
        assert panel.table.item(row, 1).text() == "L_IAS + R_IAS + L_IPS + R_IPS"
        assert panel.table.cellWidget(row, 1) is None       # marker sets: shown, not edited
    finally:
        w.runner.cancel(quiet=True)
        w.document.undo_stack.setClean()
        w.close()


def test_a_bad_file_never_replaces_the_open_project(window, workdir):
    broken = workdir / "broken.smproj"
    broken.write_text('{"format_version": 2, "name": "x", "keyposes": [{"time_s": -1}]}')
    before = window.project.copy()
    assert not window.open_project(broken)
    assert "keyposes[0].time_s" in window.last_error
    assert window.project == before


def test_screenshot_shows_markers_and_the_robot(window, workdir):
    """`stylemotion-app --screenshot` on the sample as shipped (the thesis' method)."""
    from app.main import main
    from app.timeline import MARKER_COLOURS
    from stylemotion.sim.render import Renderer
    from stylemotion.sim.scene import scene

    out = workdir / "shot.png"
    assert main(["--screenshot", str(out), "--size", f"{SIZE[0]}x{SIZE[1]}", str(SAMPLE)]) == 0
    shot = _array(QImage(str(out)))
    assert shot.shape[:2] == (SIZE[1], SIZE[0])
    # Same size and layout as the module's window: its widgets give the regions.
    ry, rx = _region(window, window.preview.image)
    preview = shot[ry, rx].astype(int)
    ty, tx = _region(window, window.timeline)
    timeline = shot[ty, tx].astype(int)

    # The preview shows the robot: its white shell, which an empty scene lacks.
    def white(img):
        return (img.min(axis=2) > 200).mean()
    with Renderer(scene(window.view.generation.robot), 480, 360) as empty:
        empty.show_robot = False
        empty_frame = empty.frame().astype(int)
    assert white(empty_frame) < 0.001
    assert white(preview) > 0.01
    # The timeline shows one orange column per detected keypose.
    orange = (np.abs(timeline - np.array(MARKER_COLOURS["detected"])).max(axis=2) < 30)
    columns = np.flatnonzero(orange.sum(axis=0) > 40)
    groups = np.split(columns, np.flatnonzero(np.diff(columns) > 2) + 1)
    assert len(groups) == len(load_project(SAMPLE).keyposes) == 17


def test_a_resized_preview_gets_a_frame_of_its_new_size(window, qtbot):
    # Last in the file: the docks may not come back to the same sizes, and the
    # screenshot test crops by this window's layout.
    window.set_cursor(3.0)
    assert window.wait_frame()
    label = window.preview.image

    def fits():       # fitted to the widget: within it, one side equal
        w, h = label.target_size()
        f = label.frame
        return f.width() <= w and f.height() <= h and (f.width() == w or f.height() == h)
    assert fits()
    before = label.frame.size()
    window.resize(SIZE[0] - 300, SIZE[1] - 200)
    try:
        qtbot.waitUntil(lambda: label.frame.size() != before and fits(), timeout=5000)
        assert label.frame.width() < before.width() or label.frame.height() < before.height()
        assert window.preview.last_image_time == 3.0
    finally:
        window.resize(*SIZE)
        qtbot.waitUntil(fits, timeout=5000)


def test_an_old_projects_music_beats_never_land_on_the_project_opened_after_it(window,
                                                                               workdir):
    # the beats of project A's music, found after project B was opened, were pushed
    # onto B as an undoable edit (and A's style imitation shown as B's preview)
    from PySide6.QtCore import QCoreApplication
    from stylemotion.beats import synth_clicks
    other = load_project(SAMPLE)
    other.method, other.name = "proportional", "B"
    save_project(other, workdir / "other.smproj")
    song = workdir / "a_song.wav"
    synth_clicks(song, [(0.0, 140.0)], 20.0)
    home = window.project.path
    window.document.undo_stack.setClean()
    window.load_audio(song)
    assert window.open_project(workdir / "other.smproj")
    assert window.audio_runner.wait(120)
    for _ in range(50):
        QCoreApplication.processEvents()
    assert window.project.name == "B" and window.project.beats.audio is None
    assert window.document.undo_stack.count() == 0 and not window.document.dirty
    assert window.open_project(home) and window.wait_generated(300)


def test_the_music_tempo_hint_finds_the_beats_again_at_the_count_typed(window, workdir):
    # a choreographer who counts a 176 BPM track in 88 had no way to say so in the app:
    # the tracker alone hears 176, and the hint typed finds the beats again near 88
    from PySide6.QtCore import QCoreApplication
    from stylemotion.beats import synth_clicks
    song = workdir / "drums176.wav"
    synth_clicks(song, [(0.0, 176.0)], 20.0, kind="drums")
    panel, before = window.tempo_panel, window.project.beats
    stack = window.document.undo_stack
    depth = stack.index()

    def tracked():
        assert window.audio_runner.wait(120)
        for _ in range(50):
            QCoreApplication.processEvents()
        beats = window.project.beats
        return beats, 60.0 / np.median(np.diff(beats.times_s))

    try:
        window.load_audio(song)
        beats, bpm = tracked()
        assert beats.audio == song.resolve() and beats.bpm_hint is None
        assert abs(bpm - 176.0) < 1.0, bpm
        panel.music_hint.setValue(88.0)           # typed and entered: tracked again
        beats, bpm = tracked()
        assert beats.bpm_hint == 88.0 and abs(bpm - 88.0) < 0.5, bpm
        stack.undo()                              # one undoable edit: back to 176
        assert window.project.beats.bpm_hint is None and panel.music_hint.value() == 0.0
        stack.undo()
        assert window.project.beats == before and before.audio is None
        # without music the hint is kept for the music loaded next
        panel.music_hint.setValue(100.0)
        assert window.project.beats.bpm_hint == 100.0 and not window.audio_runner.busy
        stack.undo()
        assert window.project.beats == before
    finally:                  # the window is shared by the module's tests: left idle
        while stack.index() > depth:
            stack.undo()
        window.audio_runner.wait(120)
        assert window.wait_generated(300), window.errors


def test_the_first_beat_field_shows_and_keeps_a_first_beat_before_the_capture(window):
    # the field's 0-60 s range showed -0.25 s as 0, and the next grid edit wrote 0 back
    import copy
    from app import commands
    panel = window.tempo_panel
    beats = copy.deepcopy(window.project.beats)
    beats.offset_s = -0.25
    assert window.document.try_push(commands.SetBeats(beats, "first beat before the start"))
    assert panel.grid_offset.value() == -0.25
    bpm = window.project.beats.tempo_bpm
    panel.grid_bpm.setValue(bpm + 1.0)
    assert window.project.beats.offset_s == -0.25
    window.document.undo_stack.undo()
    window.document.undo_stack.undo()
    assert window.project.beats.tempo_bpm == bpm


def test_the_autosave_of_a_damaged_project_file_still_opens(window, tmp_path):
    # the project file cut in half, its autosave whole: File > Open on the autosave
    # failed on the project file's JSON, when the autosave was all that was left
    from app.document import autosave_path
    damaged = tmp_path / "piece.smproj"
    project = load_project(SAMPLE)
    project.method = "proportional"
    save_project(project, damaged)
    project.tempo = 1.25
    save_project(project, autosave_path(damaged))
    cut = damaged.read_text()[:200]
    damaged.write_text(cut)
    home = window.project.path
    window.document.undo_stack.setClean()
    assert not window.open_project(damaged)
    assert "piece.smproj.autosave may hold the work" in window.last_error
    assert window.open_project(autosave_path(damaged))
    assert window.project.tempo == 1.25 and window.project.path is None
    assert "its autosave is open as an untitled project" in window.last_error
    assert damaged.read_text() == cut           # untouched until the person saves
    window.document.undo_stack.setClean()
    assert window.open_project(home) and window.wait_generated(300)


def test_cancel_stops_an_export_before_it_writes_and_leaves_the_dance_regenerating(
        window, tmp_path, monkeypatch):
    # Cancel did not stop an export that reused the shown motion (its files were written
    # and the progress bar stayed), and it cancelled the regeneration of a tempo edit
    from PySide6.QtCore import QCoreApplication
    from app import export_dialog
    from app.export_dialog import ExportSettings
    # the Cancel is pressed while the job runs: with the shown motion reused, the job
    # can otherwise reach its last cancel check before the click is heard (a race that
    # passed only while the view's project differed from the snapshot)
    checked = export_dialog.check_export_outputs

    def slow_check(*args, **kwargs):
        time.sleep(0.3)
        return checked(*args, **kwargs)
    monkeypatch.setattr(export_dialog, "check_export_outputs", slow_check)
    out = tmp_path / "out"
    window.export(ExportSettings(folder=out, name="a", formats=["csv", "npz"],
                                 allow_faults=True))
    window.cancel()
    for _ in range(200):
        QCoreApplication.processEvents()
        time.sleep(0.005)
    assert not list(out.glob("a*")) and window.exported_files is None
    assert not window.cancel_button.isVisible() and "export cancelled" in window.status_label.text()
    before = window.generations
    tempo = window.project.tempo
    window.tempo_panel.ratio.setValue(tempo * 0.9)
    window._regen_flush()
    window.export(ExportSettings(folder=out, name="b", formats=["csv"], allow_faults=True))
    window.cancel()                                  # the export's, not the edit's
    assert window.wait_generated(300)
    assert window.generations > before and window.view.project.tempo == window.project.tempo
    window.document.undo_stack.undo()
    _regenerated(window, window.generations)


def test_the_export_dialog_asks_before_replacing_files_and_refuses_a_non_name(window,
                                                                              tmp_path,
                                                                              monkeypatch):
    # an unrelated keep.csv in the folder was replaced without a word; '..' wrote '...csv'
    from PySide6.QtWidgets import QDialog, QMessageBox
    from app.export_dialog import ExportDialog, ExportSettings, check_export_outputs
    from stylemotion.errors import StylemotionError
    (tmp_path / "keep.csv").write_text("mine")
    dialog = ExportDialog(ExportSettings(folder=tmp_path, name="keep"), window)
    asked = []
    monkeypatch.setattr(QMessageBox, "question",
                        lambda *a, **k: asked.append(a[2]) or QMessageBox.No)
    dialog.accept()
    assert asked and "keep.csv" in asked[0] and dialog.result() != QDialog.Accepted
    monkeypatch.setattr(QMessageBox, "question", lambda *a, **k: QMessageBox.Yes)
    dialog.accept()
    assert dialog.result() == QDialog.Accepted
    for name in ("..", ".", "sub/dance"):
        with pytest.raises(StylemotionError, match="is not a file name"):
            check_export_outputs(ExportSettings(folder=tmp_path, name=name))
