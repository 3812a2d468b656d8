"""The main window: the document, its views and the generation worker wired together.

Everything a choreographer changes is an undo command on the Document; every change
that affects the motion cancels the running generation and starts a new one in the
worker (the generation server process); the preview and the timeline show the newest
finished generation. A tempo edit shows a draft at once (stylemotion.draft.retime of
the shown motion, marked DRAFT on the preview, its fault views greyed) until the
worker's motion replaces it.

Keeping the UI thread free while that happens (benchmarks/bench_app.py): frames are
drawn, re-timed and scaled in the render thread (app/preview.py), which also draws a
finished generation's frame while the result is on its way here; results and drafts
reach the views in steps a timer turn apart (STEP_MS), each a small repaint; the
objects loaded with a project are frozen out of the garbage collector's full passes."""
from __future__ import annotations

import gc
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np
from PySide6.QtCore import QSettings, QStandardPaths, QThreadPool, Qt, QTimer
from PySide6.QtGui import QAction, QKeySequence, QUndoGroup
from PySide6.QtWidgets import (QComboBox, QDockWidget, QFileDialog, QLabel, QMainWindow,
                               QMessageBox, QProgressBar, QPushButton, QToolBar)

from app import commands
from app.docks import FaultPanel, KeyposePanel, SkeletonPanel, StylePanel, TempoPanel
from app.document import AUTOSAVE_SUFFIX, Document, autosave_path, in_the_apps_words
from app.export_dialog import ExportDialog, ExportSettings, export_job
from app.models import FaultModel, KeyposeModel, TempoMapModel
from app.preview import PreviewWidget, RenderService
from app.sound import SoundPlayer, key_locked, linear_ratio, load_music
from app.timeline import TimelineWidget
from app.worker import JobRunner, generation_job, project_tempo, zmp_job
from stylemotion.errors import StylemotionError
from stylemotion.project import SUFFIX, Project, load_project, new_project

MAX_RECENT = 8
# A burst of spin-box ticks (a held arrow key repeats every ~50 ms) collapses into one
# run of the pipeline after the burst; each tick still shows its draft at once.
REGENERATE_DELAY_MS = 100
# The worker thread shares the GIL with the UI thread: with Python's default 5 ms
# switch interval every hand-over to the UI thread can wait 5 ms, so one repaint of
# the timeline (hundreds of hand-overs) stalls for 100+ ms while the pipeline runs.
GIL_SWITCH_INTERVAL_S = 0.0005
PLAY_INTERVAL_MS = 33
# The steps of showing a result (or a draft) run this far apart: a zero-delay timer
# runs in the same event-loop pass as the one before it, so two steps, their repaint
# and no input between them would add up to one stall.
STEP_MS = 1
# The progress bar repaints at once when its value changes: at most this often.
PROGRESS_INTERVAL_S = 0.1
DELETE_NEAR_S = 0.25            # Delete without a selection takes a keypose this near the cursor
CAPTURE_FILTER = "Captures (*.bvh *.c3d *.BVH *.C3D);;All files (*)"
PROJECT_FILTER = (f"Stylemotion projects (*{SUFFIX});;Autosaves (*{SUFFIX}.autosave);;"
                  "All files (*)")
# Parts of the document the generated motion depends on (styles only once the spatial
# optimiser exists).
GENERATION_INPUTS = {"all", "keyposes", "tempo", "robot", "beats", "method", "capture"}


def _spatial_available() -> bool:
    try:
        import stylemotion.spatial  # noqa: F401
        return True
    except ImportError:
        return False


def _check_openable(project) -> list[str]:
    """StylemotionError unless the project's capture reads and its robot is known: a
    bad file is refused before it replaces the project that is open (it used to
    replace it, the error coming afterwards from the generation). A BVH whose joint
    names leave common joints unmapped opens (they are chosen in the Skeleton panel):
    returns those joints."""
    from stylemotion import pipeline
    from stylemotion.capture.bvh import joint_choices
    from stylemotion.robot.config import resolve_robot_toml
    from stylemotion.skeleton import COMMON_JOINTS

    resolve_robot_toml(project.robot)
    if project.capture is not None and not Path(project.capture).exists():
        raise StylemotionError("the project's capture file is missing: put it back where "
                               "the project expects it, or start a new project from the "
                               "capture (File > New from capture)", path=project.capture)
    try:
        pipeline.Pipeline().capture(project)
    except StylemotionError:
        if project.capture is None or Path(project.capture).suffix.lower() != ".bvh":
            raise
        _, joint_map, _ = joint_choices(project.capture, project.capture_options.mapping or None)
        missing = [j for j in COMMON_JOINTS if j not in joint_map]
        if not missing:
            raise
        return [j.replace("_", " ") for j in missing]
    return []


class MainWindow(QMainWindow):
    def __init__(self, project_path=None, *, settings: QSettings | None = None,
                 ask_recover=None, interactive: bool = True):
        super().__init__()
        self.settings = settings or QSettings("Stylemotion", "stylemotion-app")
        self.interactive = interactive
        self.ask_recover = ask_recover or self._ask_recover
        self.last_error: str | None = None
        self.errors: list[str] = []
        self.view = None                  # app.worker.ViewData of the newest generation
        self.cursor_s = 0.0
        self.loop_range: tuple[float, float] | None = None
        self.generations = 0
        self.draft = None               # DraftView shown until the worker's result comes
        self.drafts = 0
        self.requests = 0               # generations asked of the worker
        sys.setswitchinterval(min(sys.getswitchinterval(), GIL_SWITCH_INTERVAL_S))
        self.shown_generation = 0       # the generation every view shows (tables last)
        self._rendered_robot = None
        self._play_clock = None
        self._progress_shown = 0.0
        self._frozen_document = None
        if _spatial_available():
            GENERATION_INPUTS.add("styles")

        fallback = Path(QStandardPaths.writableLocation(QStandardPaths.AppDataLocation)
                        or Path.home()) / ("untitled" + SUFFIX + ".autosave")
        self.autosave_fallback = fallback
        self.document = Document(Project(name="untitled"), self, autosave_fallback=fallback)
        self.undo_group = QUndoGroup(self)
        # Generation jobs have threads of their own: in the shared pool (two threads on
        # two cores) they waited behind a ZMP job starting its server process (~1 s).
        self.generation_pool = QThreadPool(self)
        self.generation_pool.setMaxThreadCount(2)     # a stale job ending, the new one
        self.runner = JobRunner(self, pool=self.generation_pool)
        self.export_runner = JobRunner(self)
        self.audio_runner = JobRunner(self)
        self.zmp_runner = JobRunner(self)
        self.style_runner = JobRunner(self)
        self.imitation = None       # the last style imitation (ImitationResult)
        self.render = RenderService()
        self.sound = SoundPlayer()
        self.music_runner = JobRunner(self)
        self._music_path = None         # the music file loaded (or loading) for playback
        self._music = None              # its samples, once loaded
        self._stretched = {}            # tempo -> the music stretched to it (pitch kept)
        self._stretch_asked = set()     # tempi asked of the stretch job (once each)
        self.stretch_runner = JobRunner(self)
        self._sound_note = None         # why the preview plays silent, said once
        self.capture_notes: list[str] = []   # the capture reader's notes on the shown result

        # views
        self.preview = PreviewWidget(self.render)
        self.setCentralWidget(self.preview)
        self.timeline = TimelineWidget()
        self.keypose_model = KeyposeModel(self.document, self)
        self.tempo_model = TempoMapModel(self.document, self)
        self.fault_model = FaultModel(self)
        self.keypose_panel = KeyposePanel(self.keypose_model)
        self.tempo_panel = TempoPanel(self.document, self.tempo_model)
        self.style_panel = StylePanel(self.document)
        self.fault_panel = FaultPanel(self.fault_model)
        self.skeleton_panel = SkeletonPanel(self.document)
        self.docks = {}
        self._dock("Timeline", self.timeline, Qt.BottomDockWidgetArea)
        self._dock("Keyposes", self.keypose_panel, Qt.RightDockWidgetArea)
        self._dock("Tempo", self.tempo_panel, Qt.RightDockWidgetArea)
        self._dock("Style", self.style_panel, Qt.RightDockWidgetArea)
        self._dock("Faults", self.fault_panel, Qt.RightDockWidgetArea)
        self._dock("Skeleton", self.skeleton_panel, Qt.RightDockWidgetArea)
        self.tabifyDockWidget(self.docks["Keyposes"], self.docks["Tempo"])
        self.tabifyDockWidget(self.docks["Tempo"], self.docks["Style"])
        self.tabifyDockWidget(self.docks["Style"], self.docks["Faults"])
        self.tabifyDockWidget(self.docks["Faults"], self.docks["Skeleton"])
        self.docks["Keyposes"].raise_()
        self.resizeDocks([self.docks["Timeline"]], [420], Qt.Vertical)
        self.resizeDocks([self.docks["Keyposes"]], [430], Qt.Horizontal)

        self._build_actions()
        self._build_toolbar()
        self._build_status()

        self._regen = QTimer(self)
        self._regen.setSingleShot(True)
        self._regen.setInterval(REGENERATE_DELAY_MS)
        self._regen.timeout.connect(self.regenerate)
        self._play = QTimer(self)
        self._play.setInterval(PLAY_INTERVAL_MS)
        self._play.timeout.connect(self._tick)

        self.runner.started.connect(self._gen_started)
        self.runner.progress.connect(self._gen_progress)
        self.runner.finished.connect(self._generated)
        self.runner.failed.connect(self._gen_failed)
        self.runner.cancelled.connect(lambda: self._set_busy(False, "cancelled"))
        self.export_runner.finished.connect(self._exported)
        self.export_runner.failed.connect(lambda m: (self._set_busy(False), self.show_error(m)))
        self.export_runner.progress.connect(self._gen_progress)
        # checked before any file is written (export_job): nothing was
        self.export_runner.cancelled.connect(
            lambda: self._set_busy(self.runner.busy, "export cancelled: nothing written"))
        self.style_runner.cancelled.connect(
            lambda: self._set_busy(self.runner.busy, "style imitation cancelled"))
        self.zmp_runner.finished.connect(self._zmp_ready)
        self.audio_runner.finished.connect(self._audio_beats)
        self.audio_runner.failed.connect(self.show_error)
        # a failed tracking leaves the hint field showing what the project holds
        self.audio_runner.failed.connect(lambda _m: self.tempo_panel.refresh("beats"))
        self.music_runner.finished.connect(self._music_loaded)
        self.stretch_runner.finished.connect(self._music_stretched)
        self.stretch_runner.failed.connect(
            lambda m: self.status_label.setText(f"music not time-stretched: {m}"))
        self.music_runner.failed.connect(
            lambda m: self.status_label.setText(f"playing without the music: {m}"))
        self.style_runner.finished.connect(self._imitated)
        self.style_runner.failed.connect(lambda m: (self._set_busy(False), self.show_error(m)))
        self.render.bridge.failed.connect(lambda m: self.show_error(f"preview: {m}"))

        self.timeline.cursorMoved.connect(self.set_cursor)
        self.timeline.keyposeMoved.connect(self._marker_moved)
        self.timeline.keyposeSelected.connect(self.keypose_panel.select)
        self.timeline.loopChanged.connect(self._loop_changed)
        self.preview.seek.connect(self.set_cursor)
        self.preview.play_toggled.connect(self._play_toggled)
        self.preview.loop.toggled.connect(self._loop_toggled)
        self.fault_panel.seek.connect(self.set_cursor)
        self.keypose_panel.add_requested.connect(self.add_keypose_at_cursor)
        self.keypose_panel.delete_requested.connect(self.delete_keypose)
        self.keypose_panel.lock_requested.connect(self.toggle_lock)
        self.keypose_panel.view.clicked.connect(self._keypose_row_clicked)
        self.tempo_panel.load_audio_requested.connect(self.load_audio)
        self.tempo_panel.retrack_requested.connect(self.retrack_audio)
        self.tempo_panel.segment_requested.connect(self.add_tempo_change)
        self.style_panel.add_file_requested.connect(self._add_style_file)
        self.style_panel.imitate_requested.connect(self.imitate_style)

        self._attach(self.document)
        self.resize(1400, 900)
        if project_path is not None:
            self.open_project(project_path)
        else:
            self._refresh_all()

    # ------------------------------------------------------------------ building
    def _dock(self, title, widget, area):
        dock = QDockWidget(title, self)
        dock.setObjectName(title)
        dock.setWidget(widget)
        self.addDockWidget(area, dock)
        self.docks[title] = dock
        return dock

    def _action(self, text, slot, shortcut=None, menu=None, checkable=False):
        action = QAction(text, self)
        if shortcut is not None:
            shortcuts = shortcut if isinstance(shortcut, list) else [shortcut]
            action.setShortcuts([QKeySequence(s) for s in shortcuts])
            action.setShortcutContext(Qt.WindowShortcut)
        action.setCheckable(checkable)
        action.triggered.connect(slot)
        self.addAction(action)
        if menu is not None:
            menu.addAction(action)
        return action

    def _build_actions(self):
        bar = self.menuBar()
        file = bar.addMenu("&File")
        self._action("&New from capture…", self.new_from_capture, QKeySequence.New, file)
        self._action("&Open…", lambda: self.open_dialog(), QKeySequence.Open, file)
        self.recent_menu = file.addMenu("Open &recent")
        self._action("&Save", self.save, QKeySequence.Save, file)
        self._action("Save &as…", self.save_as, QKeySequence.SaveAs, file)
        file.addSeparator()
        self._action("&Export…", self.export_dialog, "Ctrl+E", file)
        file.addSeparator()
        self._action("&Quit", self.close, QKeySequence.Quit, file)
        edit = bar.addMenu("&Edit")
        self.undo_action = self.undo_group.createUndoAction(self, "&Undo")
        self.undo_action.setShortcuts([QKeySequence("Ctrl+Z")])
        self.redo_action = self.undo_group.createRedoAction(self, "&Redo")
        self.redo_action.setShortcuts([QKeySequence("Ctrl+Shift+Z"), QKeySequence("Ctrl+Y")])
        for a in (self.undo_action, self.redo_action):
            a.setShortcutContext(Qt.WindowShortcut)
            self.addAction(a)
            edit.addAction(a)
        edit.addSeparator()
        self._action("Add &keypose at cursor", self.add_keypose_at_cursor, "K", edit)
        self._action("&Delete keypose", self.delete_keypose, [QKeySequence.Delete, "Backspace"], edit)
        self._action("&Lock / unlock keypose", self.toggle_lock, "L", edit)
        edit.addSeparator()
        self.snap_action = self._action("S&nap keyposes to beats", self._snap_toggled, "B",
                                        edit, checkable=True)
        play = bar.addMenu("&Play")
        self._action("Play / pause", self.toggle_play, "Space", play)
        self._action("Previous frame", lambda: self.step(-1), "Left", play)
        self._action("Next frame", lambda: self.step(+1), "Right", play)
        self._action("Back 1 s", lambda: self.set_cursor(self.cursor_s - 1.0), "Shift+Left", play)
        self._action("Forward 1 s", lambda: self.set_cursor(self.cursor_s + 1.0), "Shift+Right", play)
        self._action("To start", lambda: self.set_cursor(0.0), "Home", play)
        play.addSeparator()
        self.music_action = self._action("Play the &music", self._sound_toggled, None,
                                         play, checkable=True)
        self.music_action.setToolTip("the project's music file, following the tempo")
        self.clicks_action = self._action("&Click on the beats", self._sound_toggled, None,
                                          play, checkable=True)
        self.music_action.setChecked(self.settings.value("sound/music", True, type=bool))
        self.clicks_action.setChecked(self.settings.value("sound/clicks", False, type=bool))
        play.addSeparator()
        self._action("Generate now", self.regenerate, "Ctrl+R", play)
        view = bar.addMenu("&View")
        for dock in self.docks.values():
            view.addAction(dock.toggleViewAction())
        self._update_recent_menu()

    def _build_toolbar(self):
        from stylemotion.robot import available_robots

        bar = QToolBar("Robot")
        bar.setObjectName("robot-toolbar")
        self.addToolBar(bar)
        bar.addWidget(QLabel(" Robot "))
        self.robot_box = QComboBox()
        for name in available_robots():
            self.robot_box.addItem(name)
        self.robot_box.currentTextChanged.connect(self._robot_chosen)
        bar.addWidget(self.robot_box)
        bar.addWidget(QLabel("  Method "))
        self.method_box = QComboBox()
        self.method_box.addItems(["styles", "proportional"])
        self.method_box.setToolTip("styles: the thesis' method; proportional: the baseline")
        self.method_box.currentTextChanged.connect(
            lambda m: m != self.document.project.method
            and self.document.try_push(commands.SetMethod(m)))
        bar.addWidget(self.method_box)

    def _build_status(self):
        self.progress = QProgressBar()
        self.progress.setRange(0, 1000)
        self.progress.setMaximumWidth(220)
        self.progress.setVisible(False)
        self.cancel_button = QPushButton("Cancel")
        self.cancel_button.setVisible(False)
        self.cancel_button.clicked.connect(self.cancel)
        self.status_label = QLabel("")
        self.statusBar().addWidget(self.status_label, 1)
        self.statusBar().addPermanentWidget(self.progress)
        self.statusBar().addPermanentWidget(self.cancel_button)

    # ------------------------------------------------------------------ documents
    @property
    def project(self) -> Project:
        return self.document.project

    def _attach(self, document: Document):
        self.undo_group.addStack(document.undo_stack)
        self.undo_group.setActiveStack(document.undo_stack)
        document.changed.connect(self._doc_changed)
        document.error.connect(self.show_error)
        document.undo_stack.cleanChanged.connect(self._clean_changed)

    def _clean_changed(self, _clean: bool):
        self._update_title()

    def set_document(self, document: Document):
        old = self.document
        self.runner.cancel(quiet=True)
        # the old project's beats, style imitation and plots are not the new one's: a
        # result that arrived later was pushed onto (or shown as) the new project
        style_running = self.style_runner.busy
        for runner in (self.audio_runner, self.style_runner, self.zmp_runner):
            runner.cancel(quiet=True)
        self.imitation = None
        if style_running:
            self._set_busy(False)
        old.changed.disconnect(self._doc_changed)
        old.error.disconnect(self.show_error)
        old.undo_stack.cleanChanged.disconnect(self._clean_changed)
        self.undo_group.removeStack(old.undo_stack)
        self.document = document
        document.setParent(self)
        self._attach(document)
        self.keypose_model.set_document(document)
        self.tempo_model.set_document(document)
        self.tempo_panel.set_document(document)
        self.style_panel.set_document(document)
        self.skeleton_panel.set_document(document)
        old.deleteLater()
        self._clear_draft()
        self.view = None
        self.fault_panel.set_report(None)
        self.timeline.set_view(None)
        self.timeline._has_range = False
        self.timeline._limits = None
        self.cursor_s = 0.0
        self._refresh_all()
        self.regenerate()

    def open_project(self, path) -> bool:
        path = Path(path)
        autosave = path.name.lower().endswith(SUFFIX + AUTOSAVE_SUFFIX)
        try:
            if autosave:
                document = self._open_autosave(path)
            elif path.suffix.lower() != SUFFIX:
                project = new_project(path, robot=self.project.robot)
                document = Document(project, autosave_fallback=self.autosave_fallback)
                recovered = self._recover_untitled(path, document)
                if recovered is not None:
                    document = recovered
            else:
                project = load_project(path)
                document = Document(project, autosave_fallback=self.autosave_fallback)
                recovered = self._recover(path, document)
                if recovered is not None:
                    document = recovered
            unmapped = _check_openable(document.project)
        except StylemotionError as error:
            auto = autosave_path(path) if path.suffix.lower() == SUFFIX else None
            hint = (f" Its autosave {auto.name} may hold the work: open it with File > Open "
                    "(the Autosaves filter)." if auto is not None and auto.exists() else "")
            self.show_error(str(error) + hint)
            return False
        self.set_document(document)
        if unmapped:
            self.docks["Skeleton"].raise_()
            self.show_error(f"the capture's joint names leave {', '.join(unmapped)} unmapped: "
                            "choose their source joints in the Skeleton panel")
        if path.suffix.lower() == SUFFIX:
            self._add_recent(path)
        return True

    def _recover(self, path: Path, document: Document) -> Document | None:
        """An autosave newer than the project: offer it (the project file is untouched
        until the person saves)."""
        auto = autosave_path(path)
        if not auto.exists() or auto.stat().st_mtime <= path.stat().st_mtime:
            return None
        if not self.ask_recover(path, auto):
            return None
        try:
            recovered = load_project(auto)
        except StylemotionError as error:
            self.show_error(f"the autosave could not be read ({error}); opened the saved project")
            return None
        base = Document(document.project, autosave_fallback=self.autosave_fallback)
        base.project.path = Path(os.path.abspath(path))
        # The recovery itself is an undoable edit: undo gives back the saved version.
        base.push(_Recover(recovered))
        return base

    def _recover_untitled(self, capture: Path, document: Document) -> Document | None:
        """A project started from this capture and never saved, autosaved to the
        fallback file (a crash, a closed window): offer it back."""
        auto = self.autosave_fallback
        if auto is None or not auto.exists():
            return None
        try:
            recovered = load_project(auto)
        except StylemotionError:
            return None            # not ours to judge: a later autosave overwrites it
        same = (recovered.capture is not None
                and os.path.realpath(recovered.capture) == os.path.realpath(capture))
        if not same or not self.ask_recover(capture, auto):
            return None
        base = Document(document.project, autosave_fallback=self.autosave_fallback)
        base.push(_Recover(recovered))      # undo gives back the fresh project
        return base

    def _open_autosave(self, auto: Path) -> Document:
        """File > Open on an autosave: PROJECT.smproj.autosave recovers PROJECT.smproj
        (the recovery an undoable edit, the project file untouched until saved); the
        fallback of a never-saved project opens as an untitled project."""
        recovered = load_project(auto)
        original = Path(str(auto)[:-len(AUTOSAVE_SUFFIX)])
        if original.exists() and auto != self.autosave_fallback:
            try:
                saved = load_project(original)
            except StylemotionError as error:
                # a damaged project file is when its autosave is needed most: opened as
                # an untitled project (saved, it may replace the damaged one)
                self.show_error(f"the project file cannot be read ({error}); its autosave "
                                "is open as an untitled project: save it to keep it")
            else:
                base = Document(saved, autosave_fallback=self.autosave_fallback)
                base.push(_Recover(recovered))
                return base
        recovered.path = None
        return Document(recovered, autosave_fallback=self.autosave_fallback)

    def _ask_recover(self, path: Path, auto: Path) -> bool:
        if not self.interactive:
            return False
        answer = QMessageBox.question(
            self, "Recover unsaved changes?",
            f"{path.name} has unsaved changes from an earlier session "
            f"({time.ctime(auto.stat().st_mtime)}). Recover them?",
            QMessageBox.Yes | QMessageBox.No, QMessageBox.Yes)
        return answer == QMessageBox.Yes

    def new_from_capture(self):
        path, _ = QFileDialog.getOpenFileName(self, "New project from a capture", "",
                                              CAPTURE_FILTER)
        if path and self._maybe_save():
            self.open_project(path)

    def open_dialog(self):
        path, _ = QFileDialog.getOpenFileName(self, "Open a project", "", PROJECT_FILTER)
        if path and self._maybe_save():
            self.open_project(path)

    def save(self) -> bool:
        if self.project.path is None:
            return self.save_as()
        return self._save_to(self.project.path)

    def save_as(self) -> bool:
        path, _ = QFileDialog.getSaveFileName(self, "Save the project as", "", PROJECT_FILTER)
        if not path:
            return False
        if not path.lower().endswith(SUFFIX):
            path += SUFFIX
        return self._save_to(Path(path))

    def _save_to(self, path: Path) -> bool:
        try:
            self.document.save(path)
        except (StylemotionError, OSError) as error:
            self.show_error(f"could not save: {error}")
            return False
        self._add_recent(path)
        self._update_title()
        self.status_label.setText(f"saved {path}")
        return True

    def _maybe_save(self) -> bool:
        if not self.document.dirty or not self.interactive:
            return True
        answer = QMessageBox.question(
            self, "Unsaved changes", f"Save the changes to {self.project.name}?",
            QMessageBox.Save | QMessageBox.Discard | QMessageBox.Cancel, QMessageBox.Save)
        if answer == QMessageBox.Cancel:
            return False
        return self.save() if answer == QMessageBox.Save else True

    def closeEvent(self, event):
        if not self._maybe_save():
            event.ignore()
            return
        if self.document.dirty:
            self.document.autosave()     # kept for recovery: "discard" in a crash-proof way
        self._play.stop()
        for runner in (self.runner, self.zmp_runner, self.export_runner, self.audio_runner,
                       self.style_runner, self.music_runner, self.stretch_runner):
            runner.cancel(quiet=True)
        self.render.close()
        self.sound.close()
        event.accept()

    # recent files
    def recent_files(self) -> list[str]:
        value = self.settings.value("recent_files", [])
        if isinstance(value, str):
            value = [value]
        return [str(v) for v in (value or [])]

    def _add_recent(self, path):
        path = str(Path(path).resolve())
        files = [f for f in self.recent_files() if f != path]
        self.settings.setValue("recent_files", [path] + files[:MAX_RECENT - 1])
        self._update_recent_menu()

    def _update_recent_menu(self):
        self.recent_menu.clear()
        for f in self.recent_files():
            action = self.recent_menu.addAction(Path(f).name)
            action.setToolTip(f)
            action.triggered.connect(lambda _=False, f=f: self._maybe_save() and self.open_project(f))
        self.recent_menu.setEnabled(bool(self.recent_files()))

    # ------------------------------------------------------------------ document changes
    def _doc_changed(self, what: str):
        if what in ("beats", "all") and self.sound.playing:
            self._load_music()          # new music while playing: it plays once read
        # a tempo edit's draft draws the keyposes at its own timing: once, there
        drafting = what == "tempo" and self.view is not None and self.project.capture is not None
        self._refresh_all("tempo-draft" if drafting else what)
        if what in GENERATION_INPUTS:
            in_flight = self.runner.busy or self._regen.isActive()
            self.runner.cancel(quiet=True)      # the running result is stale already
            self.zmp_runner.cancel(quiet=True)
            if what == "tempo" and not self._show_draft() and drafting:
                self._draw_keyposes()
            # Leading and trailing edge: an edit while the worker is idle starts it at
            # once (next event-loop turn); edits while a run is in flight or pending
            # (a spin-box drag) wait for the burst to end, so a drag asks the worker
            # about twice, not once per tick.
            self._regen.start(REGENERATE_DELAY_MS if in_flight else 0)

    def _refresh_all(self, what: str = "all"):
        self._update_title()
        self.robot_box.blockSignals(True)
        self.robot_box.setCurrentText(self.project.robot)
        self.robot_box.blockSignals(False)
        self.method_box.blockSignals(True)
        self.method_box.setCurrentText(self.project.method)
        self.method_box.blockSignals(False)
        if what in ("all", "keyposes", "tempo"):     # ("tempo-draft": the draft draws them)
            self._draw_keyposes()

    def _update_title(self):
        where = str(self.project.path) if self.project.path else "not saved"
        self.setWindowTitle(f"{self.project.name}{' *' if self.document.dirty else ''} "
                            f"— {where} — Stylemotion")

    def _draw_keyposes(self):
        self.timeline.set_keyposes([(self.to_out(k.time_s), k.source, k.locked)
                                    for k in self.project.keyposes])

    # time mapping: the x axis and the cursor are seconds of the generated motion
    @property
    def warp(self):
        """The time warp of what the views show: the draft's while there is one."""
        if self.draft is not None:
            return self.draft.warp
        return self.view.warp if self.view is not None else None

    @property
    def duration_s(self) -> float:
        if self.draft is not None:
            return self.draft.duration_s
        return self.view.duration_s if self.view is not None else 0.0

    def to_out(self, t_src: float) -> float:
        warp = self.warp
        return float(t_src) if warp is None else float(warp.to_out(t_src))

    def to_src(self, t_out: float) -> float:
        warp = self.warp
        return float(t_out) if warp is None else float(warp.to_src(t_out))

    # ------------------------------------------------------------------ drafts
    def _show_draft(self) -> bool:
        """A tempo edit: at once, the shown motion re-timed to the new tempo
        (stylemotion.draft.retime, ~1 ms), marked as a draft, until the worker's
        result replaces it. Its faults are unknown: the fault views are greyed.
        The preview, the keyposes and the cursor change now; the task bars, then the
        plots and tables, in the next steps (each its own event-loop turn)."""
        if self.view is None or self.project.capture is None:
            return False
        # (imported by now: the first result's unpickling imported it)
        from stylemotion.temporal import TimeWarp

        seq = self.view.generation.sequence
        try:
            warp = TimeWarp.build(seq.keypose_times_s, seq.duration_s,
                                  project_tempo(self.project))
        except Exception as error:     # a draft is a courtesy: the real run still comes
            self.status_label.setText(f"no draft preview ({error})")
            return False
        self.draft = draft = DraftView(self.view.motion, self.view.warp, warp,
                                       tempo=project_tempo(self.project))
        self.drafts += 1
        # re-timed in the render thread, which needs it first (its frame); the views
        # here need only its timing
        self.draft.serial = self.render.set_motion(lambda: draft.motion)
        self.preview.set_duration(draft.duration_s)
        self.preview.set_draft(self.draft.serial)
        self.timeline.set_draft(True, draft.duration_s, parts=())
        self._draw_keyposes()
        self.set_cursor(self.cursor_s)
        shown = self.view.warp
        QTimer.singleShot(STEP_MS, lambda: self._draft_tracks(
            draft, lambda t: warp.to_out(shown.to_src(t))))
        return True

    def _draft_tracks(self, draft, retime):
        """The previous motion's task bars and beats at the draft's timing."""
        if self.draft is draft:
            self.timeline.set_draft(True, parts=("tracks",), retime=retime)
            QTimer.singleShot(STEP_MS, lambda: self._grey_for_draft(draft))

    def _grey_for_draft(self, draft):
        if self.draft is draft:
            self.timeline.set_draft(True, parts=("plots",))
            self.fault_panel.set_draft(True)
            self.status_label.setText("draft: the motion re-timed; computing the new motion…")

    def _clear_draft(self):
        if self.draft is not None:
            self.draft = None
            self.preview.set_draft(None)
            self.timeline.set_draft(False)
            self.fault_panel.set_draft(False)

    # ------------------------------------------------------------------ generation
    def regenerate(self):
        self._regen.stop()
        if self.project.capture is None:
            self.status_label.setText("no capture: File > New from capture")
            return
        self.requests += 1
        self.runner.request(generation_job(self.project, on_result=self._draw_ahead))

    def _draw_ahead(self, data):
        """(The job's thread) the render thread draws the finished motion's frame at
        the cursor while the result travels to the UI thread."""
        generation = data.generation
        self.render.prepare(generation.motion,
                            min(max(self.cursor_s, 0.0), max(data.duration_s, 0.0)),
                            generation.robot.name)

    def cancel(self):
        """The status bar's Cancel: the export or style imitation under way if there is
        one (the regeneration of the edited dance goes on: cancelling it left the view
        on a stale draft), else the regeneration."""
        if self.export_runner.busy or self.style_runner.busy:
            self.export_runner.cancel()
            self.style_runner.cancel()
        else:
            self.runner.cancel()

    def _gen_started(self):
        self._set_busy(True, "generating…")

    def _set_busy(self, busy: bool, message: str = ""):
        self.progress.setVisible(busy)
        self.cancel_button.setVisible(busy)
        if message:
            self.status_label.setText(message)

    def _gen_progress(self, fraction: float, message: str):
        # QProgressBar.setValue repaints at once (synchronously): at most every 1 %
        # and every PROGRESS_INTERVAL_S
        value = int(1000 * fraction)
        now = time.perf_counter()
        if ((abs(value - self.progress.value()) >= 10
             and now - self._progress_shown >= PROGRESS_INTERVAL_S)
                or value >= 1000 or value < self.progress.value()):
            self.progress.setValue(value)
            self._progress_shown = now
        text = f"{message} %p%"
        if text != self.progress.format():
            self.progress.setFormat(text)

    def _gen_failed(self, message: str):
        self._set_busy(False, "generation failed")
        # the pipeline names project fields (keyposes[15]); the app counts as it shows
        self.show_error(in_the_apps_words(message))

    def _generated(self, data):
        """Show a finished generation: the preview first (its frame renders in the
        render thread meanwhile), then the timeline, then the tables — in separate
        event-loop turns so no single step stalls the UI."""
        self._set_busy(False)
        self.view = data
        self.draft = None               # the views switch below, in this turn
        self.generations += 1
        generation = data.generation
        self.preview.set_duration(data.duration_s)
        if self._rendered_robot != generation.robot.name:
            self.render.set_robot(generation.robot)
            self._rendered_robot = generation.robot.name
        self.render.set_motion(generation.motion)
        self.preview.set_draft(None)
        self.set_cursor(self.cursor_s)
        serial = self.generations
        QTimer.singleShot(STEP_MS, lambda: self._show_timeline(data, serial))

    def _show_timeline(self, data, serial):
        if serial != self.generations or self.draft is not None:
            return
        self.timeline.set_draft(False, parts=("tracks",))
        self.timeline.set_view_tracks(data)
        self._draw_keyposes()
        self.timeline.set_cursor(self.cursor_s)
        QTimer.singleShot(STEP_MS, lambda: self._show_plots(data, serial))

    def _show_plots(self, data, serial):
        if serial != self.generations or self.draft is not None:
            return
        self.timeline.set_draft(False, parts=("plots",))
        self.timeline.set_view_plots(data)
        QTimer.singleShot(STEP_MS, lambda: self._show_tables(data, serial))

    def _show_tables(self, data, serial):
        if serial != self.generations or self.draft is not None:
            return
        self.shown_generation = serial
        if self._frozen_document is not self.document:
            # Everything loaded so far (Qt, the robot, its scene, the first result) lives
            # as long as the project: out of the collector's sight, a full collection
            # (~100 ms over it, at any allocation, e.g. while a result is read) never
            # stalls an edit. Once per project: garbage frozen with it is bounded.
            gc.freeze()
            self._frozen_document = self.document
        self.fault_panel.set_draft(False)
        generation = data.generation
        self.fault_panel.set_report(generation.report, generation.motion.rate_hz)
        self.tempo_panel.set_source_bpm(getattr(generation.sequence, "tempo_bpm", None))
        report = generation.report
        remaining = sum(1 for f in report.get("faults", []) if not f.get("fixed", False))
        text = (f"generated in {data.compute_s:.2f} s: {data.duration_s:.2f} s of motion, "
                f"{remaining} fault(s) remaining")
        # what the capture reader changed or doubted (units, ignored frames, a performer
        # of no plausible height), said with every result until the capture changes
        self.capture_notes = list(report.get("capture_notes", []))
        if self.capture_notes:
            text += " — capture: " + self.capture_notes[0] + (
                f" (+{len(self.capture_notes) - 1} more)" if len(self.capture_notes) > 1 else "")
        self.status_label.setText(text)
        self.status_label.setToolTip("\n".join(self.capture_notes))
        self.zmp_runner.request(zmp_job(data))

    def _zmp_ready(self, result):
        data, margin = result
        if data is self.view and margin is not None:
            data.zmp_margin_m = margin
            self.timeline.set_zmp(data.times_s, margin)

    # ------------------------------------------------------------------ cursor, playback
    def set_cursor(self, time_s: float, *, from_clock: bool = False):
        duration = self.duration_s
        self.cursor_s = float(np.clip(time_s, 0.0, max(duration, 0.0)))
        self.timeline.set_cursor(self.cursor_s)
        self.preview.show_time(self.cursor_s)
        if not from_clock and self.sound.playing:
            self.sound.seek(self.cursor_s)      # a scrub while playing: the sound follows

    def step(self, frames: int):
        rate = self.view.motion.rate_hz if self.view is not None else 120.0
        self.set_cursor(round(self.cursor_s * rate + frames) / rate)

    def toggle_play(self):
        self.preview.play.toggle()

    def _play_toggled(self, on: bool):
        if on:
            if self.view is not None and self.cursor_s >= self.duration_s - 1e-6:
                self.set_cursor(self.loop_range[0] if self.loop_range else 0.0)
            self._play_clock = time.perf_counter()
            self._play.start()
            self._start_sound()
        else:
            self._play.stop()
            self.sound.stop()

    def _tick(self):
        now = time.perf_counter()
        dt, self._play_clock = now - self._play_clock, now
        if self.view is None:
            return
        # while sound plays, the audio device is the clock (picture follows sound)
        t = self.sound.position_s() if self.sound.playing else self.cursor_s + dt
        start, end = (self.loop_range if self.loop_range else (0.0, self.duration_s))
        if t > end:
            if self.loop_range:
                t = start
                self.sound.seek(t)
            else:
                t = end
                self.preview.play.setChecked(False)
        self._update_sound_track()
        self.set_cursor(t, from_clock=True)

    # ------------------------------------------------------------------ sound
    def _sound_toggled(self, _on=None):
        self.settings.setValue("sound/music", self.music_action.isChecked())
        self.settings.setValue("sound/clicks", self.clicks_action.isChecked())
        if self._play.isActive():
            self._start_sound()

    def _wants_music(self) -> bool:
        return self.music_action.isChecked() and self.project.beats.audio is not None

    def _update_sound_track(self):
        """The sound follows what the views show: the draft's warp and beats while a
        tempo edit is computed, then the generation's."""
        warp = self.warp
        music, to_src = self._music, None if warp is None else warp.to_src
        ratio = linear_ratio(warp)
        if music is not None and ratio is not None and abs(ratio - 1.0) > 1e-6 \
                and self._wants_music():
            key = round(ratio, 9)
            if key in self._stretched:          # one tempo: the stretched music, as is
                music, to_src = self._stretched[key], None
            elif key not in self._stretch_asked and self.draft is None:
                # (not for a draft: a spin-box drag would start a stretch per tick)
                self._stretch_asked.add(key)
                path = self._music_path
                self.stretch_runner.request(
                    lambda progress, cancel, m=music: (path, key, key_locked(m, key)))
        self.sound.set_track(
            music=music, to_src=to_src,
            beats_s=self.timeline.beats_out, downbeats_s=self.timeline.downbeats_out,
            play_music=self._wants_music(), play_clicks=self.clicks_action.isChecked())

    def _start_sound(self):
        if not (self._wants_music() or self.clicks_action.isChecked()):
            self.sound.stop()
            return
        self._load_music()
        self._update_sound_track()
        if self.sound.playing:
            return
        if not self.sound.start(self.cursor_s) and self._sound_note != self.sound.error:
            self._sound_note = self.sound.error
            self.status_label.setText(f"playing without sound: {self.sound.error}")

    def _load_music(self):
        """The project's music read for playback in the background (once per file)."""
        path = self.project.beats.audio
        if path == self._music_path:
            return
        self._music_path = path
        self._music, self._stretched, self._stretch_asked = None, {}, set()
        self.sound.set_track(music=None)
        self.stretch_runner.cancel(quiet=True)
        if path is None:
            self.music_runner.cancel(quiet=True)
            return
        self.music_runner.request(lambda progress, cancel: (path, load_music(path)))

    def _music_loaded(self, result):
        path, samples = result
        if path == self._music_path:
            self._music = samples
            self._update_sound_track()

    def _music_stretched(self, result):
        path, ratio, samples = result
        if path == self._music_path:
            self._stretched[ratio] = samples
            self._update_sound_track()

    def _loop_toggled(self, on: bool):
        self.timeline.set_loop_visible(on)
        if not on:
            self.loop_range = None

    def _loop_changed(self, a: float, b: float):
        if self.preview.loop.isChecked():
            self.loop_range = (max(0.0, min(a, b)), max(a, b))

    # ------------------------------------------------------------------ keypose edits
    def add_keypose_at_cursor(self):
        try:
            self.keypose_model.add(self.to_src(self.cursor_s))
        except StylemotionError as error:
            self.show_error(str(error))

    def _target_keypose(self) -> int | None:
        row = self.keypose_panel.selected_row()
        if row is not None:
            return row
        near = self.keypose_model.nearest(self.to_src(self.cursor_s))
        if near is not None and abs(self.to_out(self.project.keyposes[near].time_s)
                                    - self.cursor_s) <= DELETE_NEAR_S:
            return near
        return None

    def delete_keypose(self):
        row = self._target_keypose()
        if row is None:
            self.show_error("select a keypose (or put the cursor on one) to delete it")
            return
        try:
            self.keypose_model.remove(row)
        except StylemotionError as error:
            self.show_error(str(error))

    def toggle_lock(self):
        row = self._target_keypose()
        if row is None:
            self.show_error("select a keypose (or put the cursor on one) to lock it")
            return
        try:
            self.keypose_model.set_locked(row, not self.project.keyposes[row].locked)
        except StylemotionError as error:
            self.show_error(str(error))

    def _marker_moved(self, index: int, out_time: float):
        try:
            new = self.keypose_model.move(index, self.to_src(out_time))
            self.keypose_panel.select(new)
        except StylemotionError as error:
            self.show_error(str(error))
            self._draw_keyposes()

    def _keypose_row_clicked(self, index):
        self.set_cursor(self.to_out(self.project.keyposes[index.row()].time_s))

    def _snap_toggled(self, on: bool):
        self.timeline.snap = bool(on)

    def _robot_chosen(self, name: str):
        if name and name != self.project.robot:
            if not self.document.try_push(commands.SetRobot(name)):
                self._refresh_all()

    # ------------------------------------------------------------------ tempo, audio, style
    def add_tempo_change(self):
        kps = self.project.keyposes
        if not kps:
            self.show_error("the tempo map changes tempo at keyposes: add a keypose first")
            return
        src = self.to_src(self.cursor_s)
        before = [i for i, k in enumerate(kps) if k.time_s <= src + 1e-6]
        first = before[-1] if before else 0
        try:
            self.tempo_model.add(first, self.tempo_panel.ratio.value())
        except StylemotionError as error:
            self.show_error(str(error))

    def load_audio(self, path=None):
        """The beats of a music file (with the tempo hint typed) become the grid."""
        if path is None:
            path, _ = QFileDialog.getOpenFileName(
                self, "Music for the beat grid", "", "Audio (*.wav *.flac *.ogg *.mp3);;All files (*)")
            if not path:
                return
        path = Path(path).resolve()
        hint = self.tempo_panel.bpm_hint()

        def run(progress, cancel):
            from stylemotion.beats import from_audio
            return path, hint, from_audio(path, bpm_hint=hint)
        self.status_label.setText(f"finding the beats of {path.name}…")
        self.audio_runner.request(run)

    def retrack_audio(self):
        """The project's music tracked again with the tempo hint now typed."""
        if self.project.beats.audio is None:
            self.show_error("the project has no music: load one first")
            return
        self.load_audio(self.project.beats.audio)

    def _audio_beats(self, result):
        path, hint, beats = result
        new = commands.Beats(tempo_bpm=None, offset_s=self.project.beats.offset_s,
                             times_s=[float(t) for t in beats.times_s], audio=path,
                             bpm_hint=hint)
        if self.document.try_push(commands.SetBeats(new, f"beats from {path.name}")):
            self.status_label.setText(
                f"{len(beats.times_s)} beats from {path.name} ({beats.tempo_bpm:.1f} BPM"
                + (f", counted near {hint:g}" if hint else "") + ")")

    def _add_style_file(self):
        path, _ = QFileDialog.getOpenFileName(self, "Style file", "", "All files (*)")
        if path:
            self.style_panel.add_file(path)

    # ------------------------------------------------------------------ style
    def imitate_style(self):
        """The project's style imitated on its robot (pipeline.imitate_style) in the
        background; the preview then shows it until the next edit regenerates the
        dance."""
        snapshot = self.project.copy()

        def run(progress, cancel):
            from stylemotion import pipeline
            progress(0.1, "imitating the style")
            return pipeline.imitate_style(snapshot)
        self._set_busy(True, "imitating the style…")
        self.style_runner.request(run)

    def _imitated(self, result):
        self._set_busy(False)
        self.imitation = result
        report = result.report
        parts = [f"{report['style']} ({report['task_model']}) on {report['robot']}, "
                 f"{report['seconds']:.1f} s"]
        if "ring" in report:
            parts.append(f"ring {100 * report['ring']['distance_to_goal_m']:.1f} cm from "
                         "the goal")
        c = report["constraints"]
        parts.append(f"angle ratio {c['max_angle_ratio']:.3f}, speed ratio "
                     f"{c['max_speed_ratio']:.3f}")
        self.render.set_motion(result.motion)
        self.preview.set_duration(result.motion.duration_s)
        self.preview.set_draft(None)
        self.cursor_s = 0.0
        self.preview.show_time(0.0)
        summary = "; ".join(parts)
        self.style_panel.imitate_button.setToolTip(summary)
        self.status_label.setText(f"the preview shows the style imitation: {summary} "
                                  "(an edit shows the dance again)")

    # ------------------------------------------------------------------ export
    def default_export_settings(self) -> ExportSettings:
        folder = (self.project.path.parent if self.project.path else Path.cwd()) / "export"
        name = self.project.path.stem if self.project.path else "motion"
        return ExportSettings(folder=folder, name=name)

    def export_dialog(self):
        dialog = ExportDialog(self.default_export_settings(), self)
        if dialog.exec():
            self.export(dialog.settings())

    def export(self, settings: ExportSettings):
        self._set_busy(True, "exporting…")
        self.exported_files = None
        self.export_runner.request(export_job(self.project, settings, reuse=self.view))

    def _exported(self, paths):
        self._set_busy(False)
        self.exported_files = paths
        self.status_label.setText(f"exported {len(paths)} file(s) to {Path(paths[0]).parent}"
                                  if paths else "nothing exported")

    # ------------------------------------------------------------------ errors
    def show_error(self, message: str):
        from stylemotion.capture.mapping import MAPPING_HELP
        # the reader's advice names the CLI's mapping file; here the panel does it
        message = message.replace(MAPPING_HELP, "choose their source joints in the Skeleton "
                                                "panel")
        self.last_error = message
        self.errors.append(message)
        self.status_label.setText(message)
        if not self.interactive:
            print(f"stylemotion-app: {message}", file=sys.stderr)
            return
        box = QMessageBox(QMessageBox.Warning, "Stylemotion", message, QMessageBox.Ok, self)
        box.setAttribute(Qt.WA_DeleteOnClose)
        box.open()

    # ------------------------------------------------------------------ headless helpers
    def wait_generated(self, timeout_s: float = 300.0) -> bool:
        """Process events until generation (and the first preview frame) is done."""
        from PySide6.QtCore import QCoreApplication
        self._regen_flush()
        ok = self.runner.wait(timeout_s) and self.wait_frame(timeout_s=60.0)
        deadline = time.perf_counter() + 10.0
        while ok and self.shown_generation != self.generations and time.perf_counter() < deadline:
            QCoreApplication.processEvents()
            time.sleep(0.002)
        return ok and self.shown_generation == self.generations

    def wait_plots(self, timeout_s: float = 60.0) -> bool:
        """Also the slow plot figures (the ZMP margin) of the shown generation."""
        return self.zmp_runner.wait(timeout_s)

    def _regen_flush(self):
        if self._regen.isActive():
            self.regenerate()

    def wait_frame(self, timeout_s: float = 30.0) -> bool:
        """Until the preview shows the frame at the cursor of the current motion."""
        from PySide6.QtCore import QCoreApplication
        deadline = time.perf_counter() + timeout_s
        while time.perf_counter() < deadline:
            QCoreApplication.processEvents()
            if (self.view is not None and self.preview.last_image_time is not None
                    and self.preview.shown_serial == self.render.serial
                    and abs(self.preview.last_image_time - self.cursor_s) < 1e-9):
                return True
            time.sleep(0.005)
        return False


class DraftView:
    """A draft shown after a tempo edit: the shown motion re-timed from its warp to
    ``warp`` (made on first use, in whichever thread asks first: the render thread),
    the tempo it is for and the render serial of its frames."""

    def __init__(self, shown_motion, shown_warp, warp, tempo):
        from stylemotion.draft import retimed_frames
        self._source = (shown_motion, shown_warp)
        self.warp, self.tempo = warp, tempo
        self.serial = -1
        self.duration_s = (retimed_frames(shown_motion.rate_hz, warp) - 1) / shown_motion.rate_hz
        self._motion = None
        self._lock = threading.Lock()

    @property
    def motion(self):
        with self._lock:
            if self._motion is None:
                from stylemotion.draft import retime
                self._motion = retime(*self._source, self.warp)
            return self._motion


class _Recover(commands.ProjectCommand):
    what = "all"

    def __init__(self, recovered: Project):
        super().__init__("recover unsaved changes")
        self.recovered = recovered

    def apply(self, project):
        from app.document import restore, snapshot
        restore(project, snapshot(self.recovered))
