"""The open document: one Project, its undo stack and its autosave.

Qt only observes and forwards (DESIGN.md, napari-like): every edit is an undo command
(app/commands.py) that calls the Project's own editing methods, so the app can do
nothing to a project that the core API cannot.
"""
from __future__ import annotations

import copy
import dataclasses
import os
import threading
from pathlib import Path

from PySide6.QtCore import QObject, QTimer, Signal
from PySide6.QtGui import QUndoStack

from stylemotion.errors import StylemotionError
from stylemotion.project import Project, save_project

AUTOSAVE_SUFFIX = ".autosave"
AUTOSAVE_DELAY_MS = 800


def autosave_path(path) -> Path:
    """PROJECT.smproj -> PROJECT.smproj.autosave (beside it)."""
    return Path(str(path) + AUTOSAVE_SUFFIX)


def snapshot(project: Project) -> dict:
    """Every document field of the project (not its file path), deep-copied."""
    return {f.name: copy.deepcopy(getattr(project, f.name))
            for f in dataclasses.fields(project) if f.name != "path"}


def restore(project: Project, state: dict) -> None:
    """Put a snapshot back into the same Project object (views keep their reference)."""
    for name, value in state.items():
        setattr(project, name, copy.deepcopy(value))


def validate(project: Project) -> None:
    """The core's own checks of a document (what loading and saving enforce), for an
    edit: the message names what the person edited as the app shows it (keypose 16,
    tempo change 1, counted from 1), not the project file's fields."""
    try:
        Project.from_dict(project.to_dict())
    except StylemotionError as error:
        raise StylemotionError(in_the_apps_words(str(error))) from None


_LISTS = {"keyposes": "keypose", "tempo_map": "tempo change", "styles.files": "style file",
          "export_presets": "export preset"}
_FIELDS = {"time_s": "time", "first_keypose": "first keypose", "rate_hz": "rate"}
_NAMES = {"beats.tempo_bpm": "the capture grid's BPM", "beats.offset_s": "the first beat",
          "beats.times_s": "the listed beats", "styles.lambda_ring": "λ1",
          "styles.lambda_limits": "λ2"}


def in_the_apps_words(message: str) -> str:
    """A project-file message (``tempo_map[0].first_keypose must be a keypose number
    from 0 to 15``) as the app counts: ``tempo change 1: its first keypose must be a
    keypose from 1 to 16``."""
    import re

    def keypose_range(m):
        return f"a keypose from 1 to {int(m.group(1)) + 1}"
    message = re.sub(r"a keypose number from 0 to (\d+)", keypose_range, message)
    for field, name in _NAMES.items():
        if message.startswith(field + " "):
            message = name + message[len(field):]
    for field, word in _LISTS.items():
        message = re.sub(re.escape(field) + r"\[(\d+)\]\.(\w+)",
                         lambda m, w=word: f"{w} {int(m.group(1)) + 1}: its "
                                           f"{_FIELDS.get(m.group(2), m.group(2))}", message)
        message = re.sub(re.escape(field) + r"\[(\d+)\]",
                         lambda m, w=word: f"{w} {int(m.group(1)) + 1}", message)
    return message


class Document(QObject):
    """A project being edited. ``changed(what)`` after every edit, undo and redo;
    ``what`` names the part that changed ("keyposes", "tempo", "robot", "beats",
    "styles", "method", "all")."""

    changed = Signal(str)
    error = Signal(str)
    _autosave_failed = Signal(str)       # from the autosave thread, queued to ``error``

    def __init__(self, project: Project, parent=None, autosave_fallback: Path | None = None):
        super().__init__(parent)
        self.project = project
        self.undo_stack = QUndoStack(self)
        self.autosave_fallback = autosave_fallback
        self._autosave = QTimer(self)
        self._autosave.setSingleShot(True)
        self._autosave.setInterval(AUTOSAVE_DELAY_MS)
        self._autosave.timeout.connect(self.autosave_in_background)
        self._autosave_lock = threading.Lock()
        self._saves = 0
        self.undo_stack.indexChanged.connect(lambda _i: self._edited())
        self.last_autosave: Path | None = None
        self._beside_failed = False      # the project's folder refused an autosave
        self._failure_said = False
        self._autosave_failed.connect(self.error)

    # -- editing ------------------------------------------------------------------
    def push(self, command) -> None:
        """Apply ``command`` through the core; refuse it (project untouched, the core's
        message raised) when the core refuses the edit or the result would not load."""
        before = snapshot(self.project)
        try:
            command.apply(self.project)
            validate(self.project)
        except StylemotionError:
            restore(self.project, before)
            raise
        command.prepare(self, before)
        self.undo_stack.push(command)

    def try_push(self, command) -> bool:
        """``push`` that reports a refusal on ``error`` instead of raising."""
        try:
            self.push(command)
            return True
        except StylemotionError as err:
            self.error.emit(str(err))
            return False

    def notify(self, what: str) -> None:
        self.changed.emit(what)

    @property
    def dirty(self) -> bool:
        return not self.undo_stack.isClean()

    # -- files -----------------------------------------------------------------------
    def save(self, path=None) -> Path:
        previous = self.project.path
        path = save_project(self.project, path)
        self.undo_stack.setClean()
        self._autosave.stop()
        with self._autosave_lock:        # after an autosave being written, never before
            self._saves += 1
            # this file's autosave, the one of the name it was saved under before (a
            # Save As left it to offer saved work back), and one written to the fallback
            stale = [autosave_path(path)]
            if previous is not None:
                stale.append(autosave_path(previous))
            if self.last_autosave is not None and self.last_autosave == self.autosave_fallback:
                stale.append(self.last_autosave)
            for old in stale:
                if old.exists():
                    old.unlink()
            self._beside_failed = self._failure_said = False
        return Path(path)

    def autosave_target(self) -> Path | None:
        if self.project.path is not None and not self._beside_failed:
            return autosave_path(self.project.path)
        return self.autosave_fallback

    def _write_autosave(self, project, target) -> Path | None:
        """Write ``project`` to ``target``; where the project's folder refuses it (read
        only), to the fallback file instead, said once; a failure there is said once
        too (not a warning per edit)."""
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
            save_project(project, target)
            self._failure_said = False
            return target
        except (StylemotionError, OSError) as err:
            fallback = self.autosave_fallback
            if not self._beside_failed and fallback is not None and target != fallback:
                self._beside_failed = True
                try:
                    fallback.parent.mkdir(parents=True, exist_ok=True)
                    save_project(project, fallback)
                except (StylemotionError, OSError):
                    pass
                else:
                    self._autosave_failed.emit(
                        f"autosave: cannot write beside the project ({err}); autosaving to "
                        f"{fallback} instead")
                    return fallback
            if not self._failure_said:
                self._failure_said = True
                self._autosave_failed.emit(f"autosave failed: {err} (said once; the edits "
                                           "are not autosaved until it works again)")
            return None

    def autosave(self) -> Path | None:
        """Write the project to PROJECT.smproj.autosave (atomically, through the core's
        save_project on a copy, so the document's own path stays as it is)."""
        target = self.autosave_target()
        if target is None or not self.dirty:
            return None
        with self._autosave_lock:
            written = self._write_autosave(self.project.copy(), target)
        if written is not None:
            self.last_autosave = written
        return written

    def autosave_in_background(self) -> None:
        """The timer's autosave: the copy here, the JSON and the file in a thread (a
        project with a long keypose list costs tens of ms to serialise)."""
        target = self.autosave_target()
        if target is None or not self.dirty:
            return
        project = self.project.copy()
        saves = self._saves

        def write():
            with self._autosave_lock:
                if saves != self._saves:     # saved since: this copy is no news
                    return
                written = self._write_autosave(project, target)
                if written is not None:
                    self.last_autosave = written
        threading.Thread(target=write, name="stylemotion-autosave", daemon=True).start()

    def discard_autosave(self) -> None:
        target = self.autosave_target()
        if target is not None and target.exists():
            os.unlink(target)

    def _edited(self) -> None:
        self._autosave.start()
