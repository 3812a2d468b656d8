"""Undoable edits. Each command's ``apply`` calls the Project's own methods (the same
ones the CLI uses); undo puts back the exact state from before, redo calls the method
again. ``Document.push`` applies a command once to check the core accepts it."""
from __future__ import annotations

import copy
import time

from PySide6.QtGui import QUndoCommand

from stylemotion.project import Beats, StyleSettings, TempoSegment

from app.document import restore

# Merge ids: consecutive edits of one value (spin-box ticks) are one undo step.
MERGE_TEMPO = 1
MERGE_STYLES = 2
MERGE_BEATS = 3
MERGE_WINDOW_S = 1.5   # edits further apart than this are separate undo steps


class ProjectCommand(QUndoCommand):
    what = "all"
    merge_id = -1

    def __init__(self, text: str):
        super().__init__(text)
        self._document = None
        self._before = None
        self._first = False
        self._last_edit = time.monotonic()

    def apply(self, project) -> None:          # pragma: no cover - abstract
        raise NotImplementedError

    def prepare(self, document, before: dict) -> None:
        self._document, self._before, self._first = document, before, True

    def redo(self) -> None:
        if self._first:
            self._first = False          # already applied (and checked) by Document.push
        else:
            self.apply(self._document.project)
        self._document.notify(self.what)

    def undo(self) -> None:
        restore(self._document.project, self._before)
        self._document.notify(self.what)

    def id(self) -> int:
        return self.merge_id

    def mergeWith(self, other) -> bool:
        if other.id() != self.id() or self.id() < 0 or type(other) is not type(self):
            return False
        if other._last_edit - self._last_edit > MERGE_WINDOW_S:
            return False
        self.absorb(other)
        self._last_edit = other._last_edit
        return True

    def absorb(self, other) -> None:
        """Take ``other``'s final value (our ``_before`` stays the older one)."""


# ------------------------------------------------------------------ keyposes
class AddKeypose(ProjectCommand):
    what = "keyposes"

    def __init__(self, time_s: float, source: str = "manual", locked: bool = False):
        super().__init__(f"add keypose at {time_s:.2f} s")
        self.time_s, self.source, self.locked = float(time_s), source, bool(locked)
        self.index = None

    def apply(self, project):
        self.index = project.add_keypose(self.time_s, self.source, self.locked)


class RemoveKeypose(ProjectCommand):
    what = "keyposes"

    def __init__(self, index: int):
        super().__init__(f"delete keypose {index + 1}")
        self.index = int(index)

    def apply(self, project):
        project.remove_keypose(self.index)


class MoveKeypose(ProjectCommand):
    what = "keyposes"

    def __init__(self, index: int, time_s: float):
        super().__init__(f"move keypose {index + 1} to {time_s:.2f} s")
        self.index, self.time_s = int(index), float(time_s)
        self.new_index = None

    def apply(self, project):
        self.new_index = project.move_keypose(self.index, self.time_s)


class SetLocked(ProjectCommand):
    what = "keyposes"

    def __init__(self, index: int, locked: bool):
        super().__init__(f"{'lock' if locked else 'unlock'} keypose {index + 1}")
        self.index, self.locked = int(index), bool(locked)

    def apply(self, project):
        project.set_locked(self.index, self.locked)


class ReplaceDetected(ProjectCommand):
    what = "keyposes"

    def __init__(self, times_s):
        super().__init__("re-detect keyposes")
        self.times_s = [float(t) for t in times_s]

    def apply(self, project):
        project.replace_detected(self.times_s)


# ------------------------------------------------------------------ tempo
class SetTempo(ProjectCommand):
    what = "tempo"
    merge_id = MERGE_TEMPO

    def __init__(self, tempo: float):
        super().__init__(f"tempo {tempo:g}")
        self.tempo = float(tempo)

    def apply(self, project):
        project.tempo = self.tempo

    def absorb(self, other):
        self.tempo = other.tempo
        self.setText(other.text())


class SetTempoMap(ProjectCommand):
    """Replace the tempo map (list of (first_keypose, tempo)); the table model builds
    the new list, the project's validation checks it."""
    what = "tempo"

    def __init__(self, segments, text: str = "edit tempo map"):
        super().__init__(text)
        self.segments = [(int(k), float(s)) for k, s in segments]

    def apply(self, project):
        project.tempo_map = [TempoSegment(k, s) for k, s in self.segments]


class SetBeats(ProjectCommand):
    what = "beats"
    merge_id = MERGE_BEATS

    def __init__(self, beats: Beats, text: str = "beat grid"):
        super().__init__(text)
        self.beats = copy.deepcopy(beats)

    def apply(self, project):
        project.beats = copy.deepcopy(self.beats)

    def absorb(self, other):
        self.beats = copy.deepcopy(other.beats)


# ------------------------------------------------------------------ other settings
class SetRobot(ProjectCommand):
    what = "robot"

    def __init__(self, robot: str):
        super().__init__(f"robot {robot}")
        self.robot = robot

    def apply(self, project):
        project.robot = self.robot


class SetJointMap(ProjectCommand):
    """The project's own joint map (capture.mapping: common joint -> source joint), over
    the preset the reader chose; an empty map goes back to the preset."""
    what = "capture"

    def __init__(self, mapping: dict, text: str = "joint map"):
        super().__init__(text)
        self.mapping = dict(mapping)

    def apply(self, project):
        project.capture_options.mapping = dict(self.mapping)


class SetMethod(ProjectCommand):
    what = "method"

    def __init__(self, method: str):
        super().__init__(f"method {method}")
        self.method = method

    def apply(self, project):
        project.method = self.method


class SetStyles(ProjectCommand):
    what = "styles"
    merge_id = MERGE_STYLES

    def __init__(self, styles: StyleSettings, text: str = "style settings"):
        super().__init__(text)
        self.styles = copy.deepcopy(styles)

    def apply(self, project):
        project.styles = copy.deepcopy(self.styles)

    def absorb(self, other):
        self.styles = copy.deepcopy(other.styles)
