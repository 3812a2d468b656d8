"""The side panels: keyposes, tempo, style, faults. Each edits the document only
through the item models / undo commands."""
from __future__ import annotations

import copy

from PySide6.QtCore import Qt, Signal
from PySide6.QtWidgets import (QAbstractItemView, QCheckBox, QComboBox, QDoubleSpinBox,
                               QFormLayout, QHBoxLayout, QHeaderView, QLabel, QListWidget,
                               QPushButton,
                               QSlider, QTableView, QTableWidget, QTableWidgetItem,
                               QVBoxLayout, QWidget)

from app import commands
from app.models import FaultModel, KeyposeModel, TempoMapModel
from stylemotion.beats import MAX_BPM
from stylemotion.project import Beats

# The ring-toss skill parameters (THESIS-NOTES §F) used when stylemotion.spatial is not
# there yet to name them.
DEFAULT_SKILL_PARAMETERS = ("hand_position", "wrist_pitch", "wrist_yaw", "elbow_direction",
                            "torso_roll", "torso_pitch", "torso_yaw", "stance_yaw",
                            "duration", "mid_timing")
from stylemotion.project import STYLE_BLEND_KEY as BLEND_KEY  # noqa: E402


def skill_parameters() -> tuple[str, ...]:
    try:
        from stylemotion import spatial
        names = getattr(spatial, "SKILL_PARAMETERS", None)
        if names:
            return tuple(names)
    except ImportError:
        pass
    return DEFAULT_SKILL_PARAMETERS


def _table(model) -> QTableView:
    view = QTableView()
    view.setModel(model)
    view.setSelectionBehavior(QAbstractItemView.SelectRows)
    view.setSelectionMode(QAbstractItemView.SingleSelection)
    view.horizontalHeader().setSectionResizeMode(QHeaderView.Stretch)
    view.verticalHeader().setDefaultSectionSize(20)
    return view


class KeyposePanel(QWidget):
    add_requested = Signal()
    delete_requested = Signal()
    lock_requested = Signal()

    def __init__(self, model: KeyposeModel, parent=None):
        super().__init__(parent)
        self.model = model
        self.view = _table(model)
        add = QPushButton("Add at cursor (K)")
        delete = QPushButton("Delete (Del)")
        lock = QPushButton("Lock / unlock (L)")
        add.clicked.connect(self.add_requested)
        delete.clicked.connect(self.delete_requested)
        lock.clicked.connect(self.lock_requested)
        row = QHBoxLayout()
        for b in (add, delete, lock):
            row.addWidget(b)
        layout = QVBoxLayout(self)
        layout.addWidget(self.view, 1)
        layout.addLayout(row)

    def selected_row(self) -> int | None:
        rows = self.view.selectionModel().selectedRows()
        return rows[0].row() if rows else None

    def select(self, row: int) -> None:
        if 0 <= row < self.model.rowCount():
            self.view.selectRow(row)


class TempoPanel(QWidget):
    """Tempo ratio (or the music's BPM), the beat grid, audio beats, the tempo map."""

    load_audio_requested = Signal()
    retrack_requested = Signal()
    segment_requested = Signal()

    def __init__(self, document, tempo_model: TempoMapModel, parent=None):
        super().__init__(parent)
        self.document = document
        self.model = tempo_model
        self.source_bpm = None
        self.ratio = QDoubleSpinBox()
        self.ratio.setRange(0.1, 10.0)
        self.ratio.setDecimals(3)
        self.ratio.setSingleStep(0.05)
        self.ratio.setToolTip("1 plays as captured; 1.2 is 20 % faster")
        self.bpm = QDoubleSpinBox()
        self.bpm.setRange(1.0, 1000.0)
        self.bpm.setDecimals(1)
        self.bpm.setToolTip("the show's music tempo: sets the ratio against the capture's beat")
        self.grid_bpm = QDoubleSpinBox()
        self.grid_bpm.setRange(0.0, 400.0)
        self.grid_bpm.setDecimals(2)
        self.grid_bpm.setSpecialValueText("from the motion")
        self.grid_offset = QDoubleSpinBox()
        # as wide as a project file may hold (a first beat before the capture's start,
        # or after a minute, was shown as 0 / 60 s and written back by the next edit)
        self.grid_offset.setRange(-3600.0, 3600.0)
        self.grid_offset.setDecimals(3)
        self.grid_offset.setSuffix(" s")
        self.audio_label = QLabel("no audio")
        self.audio_label.setWordWrap(True)
        load = QPushButton("Load audio…")
        load.setToolTip("place the beat grid on the beats of a music file")
        load.clicked.connect(self.load_audio_requested)
        # the tracker may hear a groove at another metrical level than the dance is
        # counted in (half or double time, 3:2 on off-beat bass): the choreographer's
        # count settles it (beats.from_audio's bpm_hint), kept in the project
        self.music_hint = QDoubleSpinBox()
        self.music_hint.setRange(0.0, MAX_BPM)
        self.music_hint.setDecimals(1)
        self.music_hint.setSpecialValueText("none (the tracker decides)")
        self.music_hint.setSuffix(" BPM")
        self.music_hint.setKeyboardTracking(False)
        self.music_hint.setToolTip("the music's rough tempo as you count it; the beats are "
                                   "found again near it")
        self.retrack = QPushButton("Find beats again")
        self.retrack.setToolTip("track the project's music again with the tempo hint")
        self.retrack.clicked.connect(self.retrack_requested)
        self.music_hint.valueChanged.connect(self._hint_edited)
        form = QFormLayout()
        form.addRow("Tempo ratio", self.ratio)
        form.addRow("Music BPM", self.bpm)
        form.addRow("Capture grid BPM", self.grid_bpm)
        form.addRow("First beat", self.grid_offset)
        audio_row = QHBoxLayout()
        audio_row.addWidget(self.audio_label, 1)
        audio_row.addWidget(load)
        form.addRow("Audio", audio_row)
        hint_row = QHBoxLayout()
        hint_row.addWidget(self.music_hint, 1)
        hint_row.addWidget(self.retrack)
        form.addRow("Music tempo hint", hint_row)
        self.view = _table(tempo_model)
        add = QPushButton("Tempo change at cursor")
        add.setToolTip("from the keypose at or before the cursor on, play at the ratio above")
        remove = QPushButton("Remove")
        clear = QPushButton("Clear map")
        add.clicked.connect(self.segment_requested)
        remove.clicked.connect(self._remove)
        clear.clicked.connect(lambda: self.document.try_push(commands.SetTempoMap([], "clear the tempo map")))
        buttons = QHBoxLayout()
        for b in (add, remove, clear):
            buttons.addWidget(b)
        layout = QVBoxLayout(self)
        layout.addLayout(form)
        layout.addWidget(QLabel("Tempo map (per keypose segment)"))
        layout.addWidget(self.view, 1)
        layout.addLayout(buttons)
        self.ratio.valueChanged.connect(self._ratio_edited)
        self.bpm.valueChanged.connect(self._bpm_edited)
        # BPM and the first beat apply when typed in full (Enter, leaving the field, the
        # arrows): "120" typed key by key asked for 1 BPM first, refused in a dialog
        for box in (self.bpm, self.grid_bpm, self.grid_offset):
            box.setKeyboardTracking(False)
        self.grid_bpm.valueChanged.connect(self._grid_edited)
        self.grid_offset.valueChanged.connect(self._grid_edited)
        document.changed.connect(self.refresh)
        self.refresh("all")

    def set_document(self, document):
        self.document.changed.disconnect(self.refresh)
        self.document = document
        document.changed.connect(self.refresh)
        self.refresh("all")

    def set_source_bpm(self, bpm: float | None) -> None:
        self.source_bpm = bpm
        self.refresh("tempo")

    def refresh(self, what: str = "all"):
        p = self.document.project
        for w in (self.ratio, self.bpm, self.grid_bpm, self.grid_offset):
            w.blockSignals(True)
        self.ratio.setValue(p.tempo)
        base = self.source_bpm or p.beats.tempo_bpm
        self.bpm.setEnabled(base is not None)
        if base:
            self.bpm.setValue(base * p.tempo)
        self.grid_bpm.setValue(p.beats.tempo_bpm or 0.0)
        self.grid_offset.setValue(p.beats.offset_s)
        self.audio_label.setText(
            p.beats.audio.name if p.beats.audio is not None else
            (f"{len(p.beats.times_s)} beats listed" if p.beats.times_s else "no audio"))
        self.music_hint.blockSignals(True)
        self.music_hint.setValue(p.beats.bpm_hint or 0.0)
        self.music_hint.blockSignals(False)
        self.retrack.setEnabled(p.beats.audio is not None)
        for w in (self.ratio, self.bpm, self.grid_bpm, self.grid_offset):
            w.blockSignals(False)

    def bpm_hint(self) -> float | None:
        """The music tempo hint typed, None for none."""
        return self.music_hint.value() or None

    def _hint_edited(self, _value):
        """With music loaded its beats are found again near the hint; without, the hint
        is kept in the project for the music loaded next."""
        if self.document.project.beats.audio is not None:
            self.retrack_requested.emit()
            return
        beats = copy.deepcopy(self.document.project.beats)
        beats.bpm_hint = self.bpm_hint()
        if not self.document.try_push(commands.SetBeats(beats, "music tempo hint")):
            self.refresh("beats")

    def _ratio_edited(self, value):
        self.document.try_push(commands.SetTempo(value))

    def _bpm_edited(self, value):
        base = self.source_bpm or self.document.project.beats.tempo_bpm
        if base and not self.document.try_push(commands.SetTempo(value / base)):
            self.refresh("tempo")         # the fields show what the project holds

    def _grid_edited(self, _value):
        beats = copy.deepcopy(self.document.project.beats)
        beats.tempo_bpm = self.grid_bpm.value() or None
        beats.offset_s = self.grid_offset.value()
        if beats.tempo_bpm is not None:
            beats.times_s = None          # a typed grid replaces a listed one
        if not self.document.try_push(commands.SetBeats(beats, "beat grid")):
            self.refresh("beats")

    def _remove(self):
        rows = self.view.selectionModel().selectedRows()
        if rows:
            self.document.try_push(commands.SetTempoMap(
                [s for i, s in enumerate(self.model.segments()) if i != rows[0].row()],
                "remove a tempo change"))


class StylePanel(QWidget):
    """λ1 (ring/goal term), λ2 (limits term), per-skill-parameter weights, style files
    and a blend between the first two styles. Stored in project.styles."""

    add_file_requested = Signal()
    imitate_requested = Signal()

    def __init__(self, document, parent=None):
        super().__init__(parent)
        self.document = document
        self.lambda1 = self._weight_spin("λ1: weight of reaching the goal (E_ring)")
        self.lambda2 = self._weight_spin("λ2: weight of the robot's limits (E_angle + E_velocity + E_collision)")
        self.params = skill_parameters()
        self.weights = QTableWidget(len(self.params), 1)
        self.weights.setHorizontalHeaderLabels(["Weight"])
        self.weights.setVerticalHeaderLabels(list(self.params))
        self.weights.horizontalHeader().setSectionResizeMode(QHeaderView.Stretch)
        self.weights.verticalHeader().setDefaultSectionSize(20)
        self.files = QListWidget()
        add = QPushButton("Add style file…")
        remove = QPushButton("Remove")
        add.clicked.connect(self.add_file_requested)
        remove.clicked.connect(self._remove_file)
        self.blend = QSlider(Qt.Horizontal)
        self.blend.setRange(0, 100)
        self.blend_label = QLabel()
        self.imitate_button = QPushButton("Imitate on the robot")
        self.imitate_button.setToolTip("Optimise the robot's motion for the style (thesis "
                                       "ch. 4) with these weights; shown in the preview")
        self.imitate_button.clicked.connect(self.imitate_requested)
        try:
            import stylemotion.spatial  # noqa: F401
            note = ""
        except ImportError:
            note = "The spatial-style optimiser is not in this build: settings are saved only."
        form = QFormLayout()
        form.addRow("λ1 (goal)", self.lambda1)
        form.addRow("λ2 (limits)", self.lambda2)
        layout = QVBoxLayout(self)
        if note:
            label = QLabel(note)
            label.setWordWrap(True)
            label.setStyleSheet("color: #b08000;")
            layout.addWidget(label)
        layout.addLayout(form)
        layout.addWidget(QLabel("Skill-parameter weights"))
        layout.addWidget(self.weights, 1)
        layout.addWidget(QLabel("Style files"))
        layout.addWidget(self.files)
        row = QHBoxLayout()
        row.addWidget(add)
        row.addWidget(remove)
        row.addWidget(self.imitate_button)
        layout.addLayout(row)
        blend_row = QHBoxLayout()
        blend_row.addWidget(QLabel("Blend 1 ↔ 2"))
        blend_row.addWidget(self.blend, 1)
        blend_row.addWidget(self.blend_label)
        layout.addLayout(blend_row)
        self.lambda1.valueChanged.connect(self._edited)
        self.lambda2.valueChanged.connect(self._edited)
        self.blend.valueChanged.connect(self._edited)
        self.weights.itemChanged.connect(lambda _item: self._edited())
        document.changed.connect(self.refresh)
        self.refresh("all")

    @staticmethod
    def _weight_spin(tip):
        spin = QDoubleSpinBox()
        spin.setRange(-1.0, 1e4)
        spin.setDecimals(3)
        spin.setSpecialValueText("default")
        spin.setToolTip(tip)
        return spin

    def set_document(self, document):
        self.document.changed.disconnect(self.refresh)
        self.document = document
        document.changed.connect(self.refresh)
        self.refresh("all")

    def refresh(self, what="all"):
        if what not in ("all", "styles"):
            return
        s = self.document.project.styles
        widgets = (self.lambda1, self.lambda2, self.blend, self.weights)
        for w in widgets:
            w.blockSignals(True)
        self.lambda1.setValue(-1.0 if s.lambda_ring is None else s.lambda_ring)
        self.lambda2.setValue(-1.0 if s.lambda_limits is None else s.lambda_limits)
        for row, name in enumerate(self.params):
            value = s.weights.get(name)
            self.weights.setItem(row, 0, QTableWidgetItem("" if value is None else f"{value:g}"))
        self.blend.setValue(int(round(100 * s.weights.get(BLEND_KEY, 0.0))))
        self.blend.setEnabled(len(s.files) >= 2)
        self.imitate_button.setEnabled(bool(s.files))
        self.blend_label.setText(f"{self.blend.value()} %")
        self.files.clear()
        for f in s.files:
            self.files.addItem(str(f))
        for w in widgets:
            w.blockSignals(False)

    def _edited(self, *_):
        styles = copy.deepcopy(self.document.project.styles)
        styles.lambda_ring = None if self.lambda1.value() < 0 else self.lambda1.value()
        styles.lambda_limits = None if self.lambda2.value() < 0 else self.lambda2.value()
        weights = {k: v for k, v in styles.weights.items() if k not in self.params}
        for row, name in enumerate(self.params):
            item = self.weights.item(row, 0)
            text = item.text().strip() if item is not None else ""
            if text:
                try:
                    weights[name] = float(text)
                except ValueError:
                    self.document.error.emit(f"the weight of {name} must be a number, not '{text}'")
                    self.refresh()
                    return
        if len(styles.files) >= 2:
            weights[BLEND_KEY] = self.blend.value() / 100.0
        styles.weights = weights
        self.blend_label.setText(f"{self.blend.value()} %")
        if styles != self.document.project.styles:
            if not self.document.try_push(commands.SetStyles(styles)):
                self.refresh()

    def add_file(self, path) -> bool:
        styles = copy.deepcopy(self.document.project.styles)
        from pathlib import Path
        styles.files.append(Path(path).resolve())
        return self.document.try_push(commands.SetStyles(styles, "add a style file"))

    def _remove_file(self):
        row = self.files.currentRow()
        if row < 0:
            return
        styles = copy.deepcopy(self.document.project.styles)
        del styles.files[row]
        if len(styles.files) < 2:
            styles.weights.pop(BLEND_KEY, None)
        self.document.try_push(commands.SetStyles(styles, "remove a style file"))


class FaultPanel(QWidget):
    """Every fault and modification of the last generation; a click moves the cursor."""

    seek = Signal(float)

    def __init__(self, model: FaultModel, parent=None):
        super().__init__(parent)
        self.model = model
        self.summary = QLabel("not generated yet")
        self.summary.setWordWrap(True)
        self.view = _table(model)
        # Fixed widths: sizing ~200 rows to their contents on every generation stalls.
        header = self.view.horizontalHeader()
        header.setSectionResizeMode(QHeaderView.Interactive)
        header.setStretchLastSection(True)
        for column, width in enumerate((50, 150, 150, 60, 60, 80)):
            header.resizeSection(column, width)
        self.view.clicked.connect(self._clicked)
        layout = QVBoxLayout(self)
        layout.addWidget(self.summary)
        layout.addWidget(self.view, 1)

    def set_draft(self, on: bool) -> None:
        """A draft is shown: these faults are the previous motion's; greyed, not
        clickable (their times are of the previous timing)."""
        # Only enabled states change: a label shown or hidden would re-lay out the
        # dock and resize the table, a 20-60 ms stall with ~200 rows.
        self.view.setEnabled(not on)
        self.summary.setEnabled(not on)

    def set_report(self, report, rate_hz=120.0):
        self.model.set_report(report, rate_hz)
        if not report:
            self.summary.setText("not generated yet")
            return
        remaining = sum(1 for f in report.get("faults", []) if not f.get("fixed", False))
        self.summary.setText(
            f"tempo {report.get('tempo')} on {report.get('robot')} ({report.get('method')}): "
            f"max angle ratio {report.get('max_angle_ratio', float('nan')):.3f} "
            f"(band {report.get('angle_bound', float('nan')):.2f}), max speed ratio "
            f"{report.get('max_velocity_ratio', float('nan')):.3f} (bound "
            f"{report.get('velocity_bound', float('nan')):.2f}), ZMP margin "
            f"{100 * report.get('zmp_min_margin_m', float('nan')):.1f} cm, closest legs "
            f"{100 * report.get('min_leg_distance_m', float('nan')):.1f} cm, lowest sole "
            f"{100 * report.get('lowest_sole_point_m', float('nan')):+.1f} cm. "
            + (f"<b>{remaining} fault(s) remain</b>" if remaining else "no fault remains")
            + f"; {len(report.get('modifications', []))} change(s) made.")

    def _clicked(self, index):
        t = self.model.time_of(index.row())
        if t is not None:
            self.seek.emit(float(t))


__all__ = ["FaultPanel", "KeyposePanel", "StylePanel", "TempoPanel", "Beats"]


NOT_MAPPED = "(not mapped)"


class SkeletonPanel(QWidget):
    """Which source joint became which common joint, and the choice to change it: one
    row per common joint, the joint the reader's preset picked (or the project's own
    map) in a list of the file's joints (End Sites as "Name/end"). A pick is an
    undoable edit of the project's joint map (capture.mapping); "Back to the preset"
    clears it. A BVH's map is read from its hierarchy alone, so a capture the presets
    do not fully explain opens with its missing joints marked here. A C3D's joints
    come from marker sets: shown, not edited (a mapping file, ``--mapping``)."""

    def __init__(self, document, parent=None):
        super().__init__(parent)
        from stylemotion.skeleton import COMMON_JOINTS
        self.common = COMMON_JOINTS
        self.summary = QLabel("")
        self.summary.setWordWrap(True)
        self.table = QTableWidget(len(COMMON_JOINTS), 3)
        self.table.setHorizontalHeaderLabels(["Common joint", "Source joint", "From"])
        self.table.verticalHeader().setVisible(False)
        self.table.horizontalHeader().setSectionResizeMode(1, QHeaderView.Stretch)
        for row, name in enumerate(COMMON_JOINTS):
            item = QTableWidgetItem(name.replace("_", " "))
            item.setFlags(Qt.ItemIsEnabled)
            self.table.setItem(row, 0, item)
        self.reset = QPushButton("Back to the preset")
        self.reset.setToolTip("forget the project's own joint map")
        self.reset.clicked.connect(
            lambda: self.document.try_push(commands.SetJointMap({}, "joint map: the preset")))
        layout = QVBoxLayout(self)
        layout.addWidget(self.summary)
        layout.addWidget(self.table, 1)
        layout.addWidget(self.reset)
        self._cache = None
        self.missing: list[str] = []
        self.set_document(document)

    def set_document(self, document):
        self.document = document
        document.changed.connect(self.refresh)
        self.refresh("all")

    def _read(self, project):
        """(choices, joint map, info) of the project's capture, kept while the file and
        the map are the same; None for no BVH (message in the summary)."""
        from pathlib import Path

        from stylemotion.capture.bvh import joint_choices
        from stylemotion.errors import StylemotionError
        path = project.capture
        if path is None or not Path(path).exists():
            return None, "no capture"
        key = (str(path), Path(path).stat().st_mtime_ns,
               tuple(sorted(project.capture_options.mapping.items())))
        if self._cache is None or self._cache[0] != key:
            try:
                if Path(path).suffix.lower() == ".bvh":
                    found = joint_choices(path, project.capture_options.mapping or None)
                else:       # C3D: joints from marker sets, as the reader built them
                    from stylemotion import pipeline
                    _, capture = pipeline.Pipeline().capture(project)
                    found = (None, dict(capture.metadata.get("joint_map", {})),
                             {"preset": capture.metadata.get("preset")})
            except StylemotionError as error:
                return None, str(error)
            self._cache = (key, found)
        return self._cache[1], None

    def refresh(self, what: str = "all"):
        if what not in ("all", "capture"):
            return
        project = self.document.project
        found, problem = self._read(project)
        self.table.setEnabled(found is not None)
        self.reset.setEnabled(bool(project.capture_options.mapping))
        if found is None:
            self.missing = []
            self.summary.setText(problem or "")
            for row in range(len(self.common)):
                self.table.setCellWidget(row, 1, None)
                self.table.setItem(row, 2, QTableWidgetItem(""))
            return
        choices, joint_map, info = found
        own = project.capture_options.mapping
        self.missing = [j for j in self.common if j not in joint_map]
        text = f"preset: {info.get('preset') or 'none'}"
        if self.missing:
            text += (f"; {len(self.missing)} common joint(s) not mapped: "
                     f"{', '.join(j.replace('_', ' ') for j in self.missing)}: choose "
                     "their joints below")
        if choices is None:
            text += ("; a C3D capture's joints come from its marker sets (shown, not edited "
                     "here: give the CLI a mapping file, --mapping)")
        self.summary.setText(text)
        for row, joint in enumerate(self.common):
            if choices is None:
                self.table.setCellWidget(row, 1, None)
                item = QTableWidgetItem(joint_map.get(joint, NOT_MAPPED))
                item.setFlags(Qt.ItemIsEnabled)
                self.table.setItem(row, 1, item)
                self.table.setItem(row, 2, QTableWidgetItem("preset"))
                continue
            box = QComboBox()
            box.addItem(NOT_MAPPED)
            box.addItems(choices)
            box.setCurrentText(joint_map.get(joint, NOT_MAPPED))
            box.currentTextChanged.connect(lambda name, j=joint: self._picked(j, name))
            self.table.setCellWidget(row, 1, box)
            origin = ("yours" if joint in own else "missing" if joint not in joint_map
                      else "preset")
            self.table.setItem(row, 2, QTableWidgetItem(origin))

    def _picked(self, joint: str, name: str):
        mapping = dict(self.document.project.capture_options.mapping)
        if name == NOT_MAPPED:
            mapping.pop(joint, None)
        else:
            mapping[joint] = name
        if not self.document.try_push(commands.SetJointMap(
                mapping, f"joint map: {joint.replace('_', ' ')} = {name}")):
            self.refresh("capture")

    def pick(self, joint: str, name: str) -> None:
        """As choosing ``name`` in ``joint``'s row (tests, scripts)."""
        self.table.cellWidget(self.common.index(joint), 1).setCurrentText(name)
