"""Qt item models over the open Project and the last generation's report.

They hold no data of their own: rows are read from the project (or report) on every
call, and every edit is an undo command (app/commands.py) pushed on the document."""
from __future__ import annotations

import re

from PySide6.QtCore import QAbstractTableModel, QModelIndex, Qt

from app import commands
from app.document import Document

_EDIT = Qt.ItemIsSelectable | Qt.ItemIsEnabled
_SPAN = re.compile(r"(\d+(?:\.\d+)?)\s*-\s*(\d+(?:\.\d+)?)\s*s\b")


class _ProjectModel(QAbstractTableModel):
    headers: tuple[str, ...] = ()
    watches: tuple[str, ...] = ("all",)

    def __init__(self, document: Document, parent=None):
        super().__init__(parent)
        self.document = document
        document.changed.connect(self._changed)

    @property
    def project(self):
        return self.document.project

    def set_document(self, document: Document) -> None:
        self.beginResetModel()
        self.document.changed.disconnect(self._changed)
        self.document = document
        document.changed.connect(self._changed)
        self.endResetModel()

    def _changed(self, what: str) -> None:
        if what == "all" or what in self.watches:
            self.beginResetModel()
            self.endResetModel()

    def columnCount(self, parent=QModelIndex()):
        return 0 if parent.isValid() else len(self.headers)

    def headerData(self, section, orientation, role=Qt.DisplayRole):
        if role != Qt.DisplayRole:
            return None
        if orientation == Qt.Horizontal:
            return self.headers[section]
        return str(section + 1)


class KeyposeModel(_ProjectModel):
    """One row per keypose: time (editable: moves it), source, locked (check box)."""
    headers = ("Time (s)", "Source", "Locked")
    watches = ("keyposes",)
    TIME, SOURCE, LOCKED = range(3)

    def rowCount(self, parent=QModelIndex()):
        return 0 if parent.isValid() else len(self.project.keyposes)

    def data(self, index, role=Qt.DisplayRole):
        if not index.isValid():
            return None
        k = self.project.keyposes[index.row()]
        col = index.column()
        if role in (Qt.DisplayRole, Qt.EditRole):
            if col == self.TIME:
                return round(k.time_s, 3) if role == Qt.EditRole else f"{k.time_s:.3f}"
            if col == self.SOURCE:
                return k.source
            if col == self.LOCKED and role == Qt.DisplayRole:
                return "locked" if k.locked else ""
        if role == Qt.CheckStateRole and col == self.LOCKED:
            return Qt.Checked if k.locked else Qt.Unchecked
        if role == Qt.ToolTipRole:
            return ("locked: unlock it to move it" if k.locked else
                    "detected by the keypose finder" if k.source == "detected" else
                    "placed by hand")
        return None

    def flags(self, index):
        if not index.isValid():
            return Qt.NoItemFlags
        if index.column() == self.TIME:
            return _EDIT | Qt.ItemIsEditable
        if index.column() == self.LOCKED:
            return _EDIT | Qt.ItemIsUserCheckable
        return _EDIT

    def setData(self, index, value, role=Qt.EditRole):
        if not index.isValid():
            return False
        if index.column() == self.TIME and role == Qt.EditRole:
            try:
                time_s = float(value)
            except (TypeError, ValueError):
                self.document.error.emit(f"a keypose time is a number of seconds, not {value!r}")
                return False
            return self.document.try_push(commands.MoveKeypose(index.row(), time_s))
        if index.column() == self.LOCKED and role == Qt.CheckStateRole:
            locked = value in (Qt.Checked, Qt.Checked.value, 2, True)
            return self.document.try_push(commands.SetLocked(index.row(), locked))
        return False

    # the editing verbs (raise StylemotionError when the core refuses)
    def add(self, time_s: float, source: str = "manual", locked: bool = False) -> int:
        command = commands.AddKeypose(time_s, source, locked)
        self.document.push(command)
        return command.index

    def remove(self, row: int) -> None:
        self.document.push(commands.RemoveKeypose(row))

    def move(self, row: int, time_s: float) -> int:
        command = commands.MoveKeypose(row, time_s)
        self.document.push(command)
        return command.new_index

    def set_locked(self, row: int, locked: bool = True) -> None:
        self.document.push(commands.SetLocked(row, locked))

    def nearest(self, time_s: float, within_s: float | None = None) -> int | None:
        """The keypose closest to ``time_s`` (source seconds), optionally within a bound."""
        keyposes = self.project.keyposes
        if not keyposes:
            return None
        row = min(range(len(keyposes)), key=lambda i: abs(keyposes[i].time_s - time_s))
        if within_s is not None and abs(keyposes[row].time_s - time_s) > within_s:
            return None
        return row


class TempoMapModel(_ProjectModel):
    """The tempo map: from keypose N on, play at tempo S (a ratio to the capture).

    Rows are the project's segments; 'From keypose' is shown counting from 1, as the
    core's messages do. Without a map the whole piece plays at the project's tempo."""
    headers = ("From keypose", "At (s)", "Tempo")
    watches = ("tempo", "keyposes")
    FIRST, AT, TEMPO = range(3)

    def rowCount(self, parent=QModelIndex()):
        return 0 if parent.isValid() else len(self.project.tempo_map)

    def segments(self) -> list[tuple[int, float]]:
        return [(s.first_keypose, s.tempo) for s in self.project.tempo_map]

    def data(self, index, role=Qt.DisplayRole):
        if not index.isValid():
            return None
        seg = self.project.tempo_map[index.row()]
        col = index.column()
        if role in (Qt.DisplayRole, Qt.EditRole):
            if col == self.FIRST:
                return seg.first_keypose + 1
            if col == self.AT:
                kps = self.project.keyposes
                t = 0.0 if seg.first_keypose == 0 or not kps else kps[seg.first_keypose].time_s
                return f"{t:.3f}"
            if col == self.TEMPO:
                return seg.tempo if role == Qt.EditRole else f"{seg.tempo:g}"
        return None

    def flags(self, index):
        if not index.isValid():
            return Qt.NoItemFlags
        if index.column() in (self.FIRST, self.TEMPO):
            return _EDIT | Qt.ItemIsEditable
        return _EDIT

    def setData(self, index, value, role=Qt.EditRole):
        if not index.isValid() or role != Qt.EditRole:
            return False
        segs = self.segments()
        row = index.row()
        try:
            number = float(value)
        except (TypeError, ValueError):
            self.document.error.emit(f"{value!r} is not a number")
            return False
        if index.column() == self.TEMPO:
            segs[row] = (segs[row][0], number)
            text = f"tempo {number:g} from keypose {segs[row][0] + 1}"
        elif index.column() == self.FIRST:
            segs[row] = (int(round(number)) - 1, segs[row][1])
            segs.sort()
            text = "move a tempo change"
        else:
            return False
        return self.document.try_push(commands.SetTempoMap(segs, text))

    # verbs
    def add(self, first_keypose: int, tempo: float) -> None:
        """Set the tempo from keypose ``first_keypose`` (0-based) on."""
        segs = dict(self.segments())
        segs[int(first_keypose)] = float(tempo)
        self.document.push(commands.SetTempoMap(
            sorted(segs.items()), f"tempo {tempo:g} from keypose {first_keypose + 1}"))

    def remove(self, row: int) -> None:
        segs = self.segments()
        del segs[row]
        self.document.push(commands.SetTempoMap(segs, "remove a tempo change"))

    def set_tempo(self, row: int, tempo: float) -> None:
        segs = self.segments()
        segs[row] = (segs[row][0], float(tempo))
        self.document.push(commands.SetTempoMap(segs, f"tempo {tempo:g}"))

    def clear(self) -> None:
        self.document.push(commands.SetTempoMap([], "clear the tempo map"))


class FaultModel(QAbstractTableModel):
    """Every fault the inspector found or fixed, and every modification the method made,
    from the last generation's report. Times are in the generated motion's seconds."""
    headers = ("What", "Kind", "Subject", "From (s)", "To (s)", "Figure", "Note")

    def __init__(self, parent=None):
        super().__init__(parent)
        self.rows: list[dict] = []

    def set_report(self, report: dict | None, rate_hz: float = 120.0) -> None:
        self.beginResetModel()
        self.rows = rows_of_report(report, rate_hz) if report else []
        self.endResetModel()

    def rowCount(self, parent=QModelIndex()):
        return 0 if parent.isValid() else len(self.rows)

    def columnCount(self, parent=QModelIndex()):
        return 0 if parent.isValid() else len(self.headers)

    def headerData(self, section, orientation, role=Qt.DisplayRole):
        if role != Qt.DisplayRole:
            return None
        return self.headers[section] if orientation == Qt.Horizontal else str(section + 1)

    def data(self, index, role=Qt.DisplayRole):
        if not index.isValid():
            return None
        row = self.rows[index.row()]
        if role == Qt.DisplayRole:
            key = ("status", "kind", "subject", "start_s", "end_s", "figure", "note")[index.column()]
            value = row.get(key)
            if isinstance(value, float):
                return f"{value:.3f}"
            return "" if value is None else str(value)
        if role == Qt.ToolTipRole:
            return row.get("note") or None
        if role == Qt.ForegroundRole and row["status"] == "fault":
            from PySide6.QtGui import QColor
            return QColor(200, 30, 30)
        return None

    def time_of(self, row: int) -> float | None:
        return self.rows[row].get("start_s") if 0 <= row < len(self.rows) else None


def rows_of_report(report: dict, rate_hz: float) -> list[dict]:
    """Faults (remaining first, then fixed) and modifications as table rows."""
    rows = []
    for f in report.get("faults", []):
        fixed = bool(f.get("fixed", False))
        rows.append({
            "status": "fixed" if fixed else "fault", "kind": f.get("kind", "?"),
            "subject": f.get("subject", ""), "start_s": _float(f.get("start_s")),
            "end_s": _float(f.get("end_s")),
            "figure": f"{_float(f.get('value'), 0):.3g} / {_float(f.get('bound'), 0):.3g}",
            "note": f.get("note", "")})
    rows.sort(key=lambda r: (r["status"] != "fault", r["start_s"] or 0.0))
    for m in report.get("modifications", []):
        frames = m.get("frames")
        start = end = None
        if isinstance(frames, (list, tuple)) and frames:
            start, end = frames[0] / rate_hz, frames[-1] / rate_hz
        for key in ("t_s", "time_s", "start_s", "t0"):
            if start is None and isinstance(m.get(key), (int, float)):
                start = float(m[key])
        if start is None:
            # Some modifications name their span only in the task label ("waist 1.2-2.0 s").
            span = _SPAN.search(str(m.get("task", "")))
            if span:
                start, end = float(span.group(1)), float(span.group(2))
        by = m.get("by")
        rows.append({
            "status": "change", "kind": m.get("what", ""), "subject": m.get("task", ""),
            "start_s": start, "end_s": end if end is not None else start,
            "figure": "" if by is None else f"x {by}" if isinstance(by, (int, float)) else str(by),
            "note": m.get("phase", "") and f"phase {m.get('phase')}"})
    return rows


def _float(value, default=None):
    try:
        return float(value)
    except (TypeError, ValueError):
        return default
