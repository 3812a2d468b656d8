"""Export: the dialog, and the export itself — the same calls, in the same order, as
``stylemotion generate`` (pipeline.generate, export.export, export.report.write_report),
so the files are byte for byte the CLI's for the same project and settings."""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from PySide6.QtWidgets import (QCheckBox, QDialog, QDialogButtonBox, QDoubleSpinBox,
                               QFileDialog, QFormLayout, QGridLayout, QGroupBox, QHBoxLayout,
                               QLineEdit, QMessageBox, QPushButton, QVBoxLayout)

from stylemotion.errors import StylemotionError
from stylemotion.export import FORMATS


@dataclass
class ExportSettings:
    folder: Path
    name: str
    formats: list[str] = field(default_factory=lambda: ["csv"])
    rate_hz: float | None = None
    write_report: bool = True
    allow_faults: bool = False

    @property
    def stem(self) -> Path:
        return Path(self.folder) / self.name

    @property
    def report_path(self) -> Path | None:
        return Path(str(self.stem) + ".report.json") if self.write_report else None


def check_export_outputs(settings: ExportSettings, inputs=()) -> None:
    """StylemotionError unless the export can write its files: a format chosen, no
    output one of the ``inputs`` (Project.files) or another output."""
    from stylemotion.export import output_paths
    from stylemotion.export.atomic import check_outputs

    if not settings.formats:
        raise StylemotionError("choose at least one format to export")
    name = str(settings.name)
    if not name.strip(". ") or any(sep in name for sep in ("/", "\\")):
        # '..' wrote the hidden-looking '...csv'; a folder belongs in the Folder field
        raise StylemotionError(f"'{name}' is not a file name: give one such as 'dance' "
                               "(the folder goes in the Folder field)")
    try:
        check_outputs({"the export": output_paths(settings.stem, settings.formats),
                       "the report": settings.report_path}, inputs=inputs)
    except StylemotionError as error:
        raise StylemotionError(str(error).replace("an input of this command",
                                                  "one of the project's own files")
                               .replace("give another file name",
                                        "choose another name or folder")) from None


def export_generation(generation, settings: ExportSettings, compute_s: float,
                      inputs=()) -> list[Path]:
    """Write the report and files as the CLI does; refuse (StylemotionError, nothing
    written) a motion with faults left unless ``allow_faults``, which is then written
    into the report,
    and any output that is one of the ``inputs`` (Project.files: a BVH export named
    after the capture in its folder replaced the capture) or another output."""
    from stylemotion.export.report import check_faults, write_report
    from stylemotion.export import export

    check_export_outputs(settings, inputs)
    report = dict(generation.report)
    report["compute_s"] = round(compute_s, 4)
    refusal = check_faults(report, settings.allow_faults)
    try:
        Path(settings.folder).mkdir(parents=True, exist_ok=True)
    except OSError as error:     # a file in the way, a read-only place
        raise StylemotionError(f"cannot make the export folder {settings.folder}: "
                               f"{error.strerror or error}; choose another folder") from None
    if refusal:
        # nothing written: a report of this refused motion replaced the one beside an
        # earlier export's files (and its record that it was exported despite faults)
        raise StylemotionError(
            refusal.replace("see the report, or pass --allow-faults",
                            "see the Faults panel, or tick 'Export despite faults' "
                            "(the report will say so)"))
    written = []
    if settings.report_path is not None:
        write_report(report, settings.report_path)
        written.append(settings.report_path)
    return written + export(generation.motion, generation.robot, settings.stem,
                            settings.formats, rate_hz=settings.rate_hz)


def export_job(project, settings: ExportSettings, reuse=None):
    """A JobRunner function: generate (or reuse an up-to-date generation) and export."""
    from stylemotion import pipeline

    snapshot = project.copy()
    inputs = project.files()

    def run(progress, cancel):
        started = time.perf_counter()
        check_export_outputs(settings, inputs)      # before the (slower) generation
        if reuse is not None and getattr(reuse, "project", None) == snapshot:
            generation = reuse.generation
            compute_s = reuse.compute_s
        else:
            generation = pipeline.generate(snapshot, progress=lambda f, m: progress(0.9 * f, m),
                                           cancel=cancel)
            compute_s = time.perf_counter() - started
        if cancel():
            # a Cancel while the generation was reused (or just after it) came too late
            # for the generation to hear: heard here, before any file is written
            raise pipeline.Cancelled("export cancelled")
        progress(0.9, "writing the files")
        return export_generation(generation, settings, compute_s, inputs)

    return run


class ExportDialog(QDialog):
    def __init__(self, settings: ExportSettings, parent=None):
        super().__init__(parent)
        self.setWindowTitle("Export robot motion")
        self.checks: dict[str, QCheckBox] = {}
        box = QGroupBox("Formats")
        grid = QGridLayout(box)
        for i, (name, info) in enumerate(FORMATS.items()):
            check = QCheckBox(f"{name} ({', '.join(info.extensions)})")
            check.setToolTip(f"{info.description}\nRead by: {info.readers}")
            check.setChecked(name in settings.formats)
            self.checks[name] = check
            grid.addWidget(check, i // 2, i % 2)
        self.rate = QDoubleSpinBox()
        self.rate.setRange(0.0, 1000.0)
        self.rate.setDecimals(1)
        self.rate.setSuffix(" Hz")
        self.rate.setSpecialValueText("as generated (120 Hz)")
        self.rate.setValue(settings.rate_hz or 0.0)
        self.folder = QLineEdit(str(settings.folder))
        browse = QPushButton("Browse…")
        browse.clicked.connect(self._browse)
        folder_row = QHBoxLayout()
        folder_row.addWidget(self.folder, 1)
        folder_row.addWidget(browse)
        self.name = QLineEdit(settings.name)
        self.report = QCheckBox("Write the report (NAME.report.json)")
        self.report.setChecked(settings.write_report)
        self.allow = QCheckBox("Export despite faults (written into the report)")
        self.allow.setChecked(settings.allow_faults)
        form = QFormLayout()
        form.addRow("Rate", self.rate)
        form.addRow("Folder", folder_row)
        form.addRow("File name", self.name)
        buttons = QDialogButtonBox(QDialogButtonBox.Ok | QDialogButtonBox.Cancel)
        buttons.button(QDialogButtonBox.Ok).setText("Export")
        buttons.accepted.connect(self.accept)
        buttons.rejected.connect(self.reject)
        layout = QVBoxLayout(self)
        layout.addWidget(box)
        layout.addLayout(form)
        layout.addWidget(self.report)
        layout.addWidget(self.allow)
        layout.addWidget(buttons)

    def accept(self):
        """Export only once the person has said yes to replacing files already there
        (they were replaced without a word, unrelated ones too)."""
        from stylemotion.export import output_paths
        settings = self.settings()
        paths = output_paths(settings.stem, settings.formats) if settings.formats else []
        if settings.report_path is not None:
            paths.append(settings.report_path)
        there = [p for p in paths if Path(p).exists()]
        if there:
            names = ", ".join(Path(p).name for p in there[:4]) + (" …" if len(there) > 4 else "")
            answer = QMessageBox.question(
                self, "Replace files?",
                f"{len(there)} file(s) of this export are already in {settings.folder}: "
                f"{names}. Replace them?", QMessageBox.Yes | QMessageBox.No, QMessageBox.No)
            if answer != QMessageBox.Yes:
                return
        super().accept()

    def _browse(self):
        folder = QFileDialog.getExistingDirectory(self, "Export folder", self.folder.text())
        if folder:
            self.folder.setText(folder)

    def settings(self) -> ExportSettings:
        return ExportSettings(
            folder=Path(self.folder.text()).expanduser(),
            name=self.name.text().strip() or "motion",
            formats=[n for n, c in self.checks.items() if c.isChecked()],
            rate_hz=self.rate.value() or None,
            write_report=self.report.isChecked(),
            allow_faults=self.allow.isChecked())
