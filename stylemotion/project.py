"""The saved document (``*.smproj``): everything a choreographer set for one piece.

A project file is JSON with a ``format_version``. Version 2 is current; version 1 (the
minimal sample format) is migrated forward on load; newer versions are refused. Paths
in the file (capture, audio, style files) are relative to the project file and are held
absolute in memory, so a project folder can be moved or shared as a whole.

Values left ``None`` mean "use the library default" (``stylemotion.defaults`` or the
robot's ``robot.toml``); a project stores only what the choreographer overrode.

The keypose editing methods (``add_keypose`` ...) are shared by the app and the CLI;
each changes the project in place, keeps keyposes sorted by time and keeps the tempo
map's keypose indices pointing at the same keyposes.
"""
from __future__ import annotations

import copy
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

from stylemotion.beats import MAX_BPM, MIN_BPM
from stylemotion.defaults import TEMPO_RANGE
from stylemotion.errors import StylemotionError
from stylemotion.export.atomic import atomic_write
from stylemotion.export.csv_motion import MAX_RATE_HZ, MIN_RATE_HZ

FORMAT_VERSION = 2
SUFFIX = ".smproj"
KEYPOSE_SOURCES = ("detected", "manual")
METHODS = ("styles", "proportional")
CAPTURE_UNITS = ("m", "cm", "mm", "in")
UP_AXES = ("x", "y", "z")
# Two keyposes closer than this are the same pose (a tenth of a 120 Hz frame).
SAME_TIME_S = 1.0 / 1200.0


# ----------------------------------------------------------------------------- parts
@dataclass
class Keypose:
    """A key pose on the timeline. ``locked`` keeps it where the choreographer put it:
    re-detection keeps it and moving it is refused until it is unlocked."""
    time_s: float
    source: str = "manual"
    locked: bool = False


@dataclass
class CaptureOptions:
    """How the capture is read: ``None`` lets the reader detect units / up axis.
    ``mapping`` overrides the skeleton mapping: common joint -> source joint name."""
    units: str | None = None
    up_axis: str | None = None
    mapping: dict[str, str] = field(default_factory=dict)
    subject: str | None = None      # C3D: the performer of a file with several


@dataclass
class Beats:
    """The beat grid: a constant grid (``tempo_bpm`` from ``offset_s``), an explicit
    list of beat times, and/or an audio file the beat tracker places the grid from."""
    tempo_bpm: float | None = None
    offset_s: float = 0.0
    times_s: list[float] | None = None
    audio: Path | None = None
    # the music's rough tempo, as the choreographer counts it: settles the metrical
    # level the beat tracker hears the audio at (a 176 BPM track counted in 88)
    bpm_hint: float | None = None

    @property
    def kind(self) -> str:
        if self.times_s is not None:
            return "list"
        if self.tempo_bpm is not None:
            return "grid"
        if self.audio is not None:
            return "audio"
        return "none"


@dataclass
class TempoSegment:
    """From keypose ``first_keypose`` on, play at ``tempo`` (ratio to the capture)."""
    first_keypose: int
    tempo: float


STYLE_BLEND_KEY = "style_blend"


@dataclass
class StyleSettings:
    """Style files (spatial styles, thesis ch. 4) and the optimisation weights
    (λ1 = ``lambda_ring``, λ2 = ``lambda_limits``, per-skill-parameter weights; the
    entry STYLE_BLEND_KEY is the blend between the first two files, 0 = the first)."""
    files: list[Path] = field(default_factory=list)
    lambda_ring: float | None = None
    lambda_limits: float | None = None
    weights: dict[str, float] = field(default_factory=dict)


@dataclass
class SafetyBounds:
    """Overrides of the robot's safety band. ``joints`` maps a URDF joint name to its
    own overrides: any of angle_band, speed_fraction, lower, upper (rad), velocity (rad/s)."""
    angle_band: float | None = None
    speed_fraction: float | None = None
    joints: dict[str, dict[str, float]] = field(default_factory=dict)


JOINT_BOUND_KEYS = ("angle_band", "speed_fraction", "lower", "upper", "velocity")


@dataclass
class ExportPreset:
    """A named set of outputs for batch export. Empty ``tempos``/``robots`` mean the
    project's own tempo / robot; ``rate_hz`` None means the internal rate."""
    name: str
    formats: list[str] = field(default_factory=lambda: ["csv"])
    rate_hz: float | None = None
    tempos: list[float] = field(default_factory=list)
    robots: list[str] = field(default_factory=list)


# ----------------------------------------------------------------------------- project
@dataclass
class Project:
    name: str
    capture: Path | None = None
    capture_options: CaptureOptions = field(default_factory=CaptureOptions)
    robot: str = "talos"
    keyposes: list[Keypose] = field(default_factory=list)
    beats: Beats = field(default_factory=Beats)
    tempo: float = 1.0
    tempo_map: list[TempoSegment] = field(default_factory=list)
    styles: StyleSettings = field(default_factory=StyleSettings)
    safety: SafetyBounds = field(default_factory=SafetyBounds)
    export_presets: list[ExportPreset] = field(default_factory=list)
    method: str = "styles"
    # Where the project was loaded from / last saved to (not part of the document).
    path: Path | None = field(default=None, compare=False)

    # -- serialisation -----------------------------------------------------------
    def to_dict(self, base_dir=None) -> dict:
        """The JSON document. Paths are written relative to ``base_dir`` (the project
        file's folder) when given, else as held (absolute)."""
        rel = (lambda p: _relative(p, base_dir)) if base_dir is not None else _as_text
        beats: dict = {"offset_s": self.beats.offset_s}
        if self.beats.tempo_bpm is not None:
            beats["tempo_bpm"] = self.beats.tempo_bpm
        if self.beats.times_s is not None:
            beats["times_s"] = list(self.beats.times_s)
        if self.beats.audio is not None:
            beats["audio"] = rel(self.beats.audio)
        if self.beats.bpm_hint is not None:
            beats["bpm_hint"] = self.beats.bpm_hint
        return {
            "format_version": FORMAT_VERSION,
            "name": self.name,
            "capture": {
                "path": rel(self.capture) if self.capture is not None else None,
                "units": self.capture_options.units,
                "up_axis": self.capture_options.up_axis,
                "mapping": dict(self.capture_options.mapping),
                **({"subject": self.capture_options.subject}
                   if self.capture_options.subject is not None else {}),
            },
            "robot": rel(self.robot) if is_robot_path(self.robot) else self.robot,
            "method": self.method,
            "keyposes": [{"time_s": k.time_s, "source": k.source, "locked": k.locked}
                         for k in self.keyposes],
            "beats": beats,
            "tempo": self.tempo,
            "tempo_map": [{"first_keypose": s.first_keypose, "tempo": s.tempo}
                          for s in self.tempo_map],
            "styles": {
                "files": [rel(p) for p in self.styles.files],
                "lambda_ring": self.styles.lambda_ring,
                "lambda_limits": self.styles.lambda_limits,
                "weights": dict(self.styles.weights),
            },
            "safety": {
                "angle_band": self.safety.angle_band,
                "speed_fraction": self.safety.speed_fraction,
                "joints": {name: dict(values) for name, values in self.safety.joints.items()},
            },
            "export_presets": [
                {"name": p.name, "formats": list(p.formats), "rate_hz": p.rate_hz,
                 "tempos": list(p.tempos), "robots": list(p.robots)}
                for p in self.export_presets],
        }

    @classmethod
    def from_dict(cls, document: dict, base_dir=None, path=None) -> "Project":
        """Validate a document (any known format version) and build the project.
        Relative paths are resolved against ``base_dir``."""
        return _Reader(path, base_dir).project(document)

    def files(self) -> list[Path]:
        """The files the project is made from (its own file, the capture, the music, the
        style files): no command may write its outputs over one of them."""
        found = [self.path, self.capture, self.beats.audio, *self.styles.files]
        if is_robot_path(self.robot):
            found.append(self.robot)
        return [Path(f) for f in found if f is not None]

    def tempo_spec(self):
        """The tempo the dance plays at: the tempo map as [(first_keypose, ratio), ...],
        at the project's own tempo from keypose 0 until its first row (a map that starts
        later played its first row's tempo from the start, unsaid); else the one ratio."""
        if not self.tempo_map:
            return self.tempo
        spec = [(s.first_keypose, s.tempo) for s in self.tempo_map]
        if spec[0][0] > 0:
            spec.insert(0, (0, self.tempo))
        return spec

    def copy(self) -> "Project":
        """An independent copy (for undo stacks and 'what if' edits)."""
        return copy.deepcopy(self)

    # -- keypose editing -----------------------------------------------------------
    def add_keypose(self, time_s: float, source: str = "manual", locked: bool = False) -> int:
        """Insert a keypose; returns its index. Refuses a time already taken."""
        time_s = _seconds(time_s, "the keypose time")
        if source not in KEYPOSE_SOURCES:
            raise StylemotionError(f"a keypose source is one of {', '.join(KEYPOSE_SOURCES)}, "
                                   f"not '{source}'")
        existing = self._index_at(time_s)
        if existing is not None:
            raise StylemotionError(f"there is already a keypose at {time_s:.3f} s "
                                   f"(keypose {existing + 1}); move or remove that one")
        index = sum(1 for k in self.keyposes if k.time_s < time_s)
        self.keyposes.insert(index, Keypose(time_s, source, bool(locked)))
        for segment in self.tempo_map:
            if segment.first_keypose >= index and segment.first_keypose > 0:
                segment.first_keypose += 1
        return index

    def remove_keypose(self, index: int) -> Keypose:
        """Remove keypose ``index`` (an explicit delete also removes a locked one)."""
        self._check_index(index)
        removed = self.keyposes.pop(index)
        for segment in self.tempo_map:
            if segment.first_keypose > index:
                segment.first_keypose -= 1
        # a tempo change from the removed keypose on now starts at the next one; from the
        # last keypose there is no next one: it goes with it
        n = max(len(self.keyposes), 1)
        self.tempo_map = [s for s in self.tempo_map if s.first_keypose < n]
        self._dedupe_tempo_map()
        return removed

    def move_keypose(self, index: int, time_s: float) -> int:
        """Move keypose ``index`` to ``time_s``; returns its new index. A locked keypose
        is refused (unlock it first)."""
        self._check_index(index)
        keypose = self.keyposes[index]
        if keypose.locked:
            raise StylemotionError(f"keypose {index + 1} at {keypose.time_s:.3f} s is locked; "
                                   "unlock it before moving it")
        time_s = _seconds(time_s, "the keypose time")
        other = self._index_at(time_s)
        if other is not None and other != index:
            raise StylemotionError(f"there is already a keypose at {time_s:.3f} s "
                                   f"(keypose {other + 1})")
        keypose.time_s = time_s
        # A hand-moved pose is the choreographer's now.
        keypose.source = "manual"
        self.keyposes.sort(key=lambda k: k.time_s)
        return next(i for i, k in enumerate(self.keyposes) if k is keypose)

    def set_locked(self, index: int, locked: bool = True) -> None:
        self._check_index(index)
        self.keyposes[index].locked = bool(locked)

    def replace_detected(self, times_s) -> None:
        """New detector output: drop unlocked detected keyposes, keep manual and locked
        ones, add each detected time not already taken by a kept keypose."""
        self.keyposes = [k for k in self.keyposes if k.source == "manual" or k.locked]
        for t in sorted(_seconds(t, "a detected keypose time") for t in times_s):
            if self._index_at(t) is None:
                self.keyposes.append(Keypose(t, "detected", False))
                self.keyposes.sort(key=lambda k: k.time_s)
        n = len(self.keyposes)
        self.tempo_map = [s for s in self.tempo_map if s.first_keypose < n]
        self._dedupe_tempo_map()

    # -- helpers ------------------------------------------------------------------
    def _index_at(self, time_s: float) -> int | None:
        for i, k in enumerate(self.keyposes):
            if abs(k.time_s - time_s) < SAME_TIME_S:
                return i
        return None

    def _check_index(self, index: int) -> None:
        if not isinstance(index, int) or isinstance(index, bool) \
                or not 0 <= index < len(self.keyposes):
            raise StylemotionError(f"there is no keypose {index!r} (the project has "
                                   f"{len(self.keyposes)} keyposes, numbered from 0)")

    def _dedupe_tempo_map(self) -> None:
        seen: dict[int, TempoSegment] = {}
        for segment in self.tempo_map:
            seen[segment.first_keypose] = segment   # the later entry wins
        self.tempo_map = [seen[k] for k in sorted(seen)]


# Module-level spellings of the editing methods, for callers that prefer functions.
def add_keypose(project: Project, time_s: float, source: str = "manual",
                locked: bool = False) -> int:
    return project.add_keypose(time_s, source, locked)


def remove_keypose(project: Project, index: int) -> Keypose:
    return project.remove_keypose(index)


def move_keypose(project: Project, index: int, time_s: float) -> int:
    return project.move_keypose(index, time_s)


def set_locked(project: Project, index: int, locked: bool = True) -> None:
    project.set_locked(index, locked)


# ----------------------------------------------------------------------------- files
def new_project(capture_path, robot: str = "talos", name: str | None = None) -> Project:
    """A fresh project for a capture (absolute path held; relative once saved)."""
    capture = Path(os.path.abspath(capture_path))
    return Project(name=name or capture.stem, capture=capture, robot=robot)


def load_project(path) -> Project:
    """Read and validate a project file; older format versions are migrated."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise StylemotionError("the project file does not exist", path=path) from None
    except (OSError, UnicodeDecodeError) as error:
        raise StylemotionError(f"cannot read the project file: {error}", path=path) from error
    try:
        document = json.loads(text)
    except json.JSONDecodeError as error:
        raise StylemotionError(
            f"not a Stylemotion project: the JSON is broken at line {error.lineno}, "
            f"column {error.colno} ({error.msg})", path=path) from error
    except (RecursionError, ValueError) as error:
        # brackets nested thousands deep, a number of thousands of digits: no project
        raise StylemotionError(f"not a Stylemotion project: the JSON cannot be read "
                               f"({type(error).__name__}: {str(error)[:80]})",
                               path=path) from None
    base = Path(os.path.abspath(path)).parent
    project = Project.from_dict(document, base_dir=base, path=path)
    project.path = Path(os.path.abspath(path))
    return project


def save_project(project: Project, path=None) -> Path:
    """Write the project atomically (temporary file in the same folder, fsync, rename):
    a crash mid-save leaves the previous file as it was."""
    path = Path(path if path is not None else (project.path or ""))
    if not str(path) or path == Path(""):
        raise StylemotionError("the project has no file yet: choose where to save it")
    base = Path(os.path.abspath(path)).parent
    target = Path(os.path.abspath(path))
    own = Path(os.path.abspath(project.path)) if project.path is not None else None
    for read in project.files():
        if Path(os.path.abspath(read)) == target != own:
            raise StylemotionError("the project would be saved over a file it reads (its "
                                   "capture, music, style or robot file): save it under "
                                   "another name, e.g. with the .smproj suffix", path=path)
    # Validate what we are about to write (the same checks as loading): a bad value
    # set through the API is refused now, not discovered by the next person who opens it.
    document = project.to_dict(base_dir=base)
    Project.from_dict(document, base_dir=base, path=path)
    text = json.dumps(document, indent=2, ensure_ascii=False) + "\n"
    with atomic_write(path, "w", encoding="utf-8", newline="\n") as handle:
        handle.write(text)
    project.path = Path(os.path.abspath(path))
    return path


# ----------------------------------------------------------------------------- migration
def migrate(document: dict, path=None) -> dict:
    """Bring a document of any known version to the current one (pure: a new dict)."""
    version = document.get("format_version")
    if version is None:
        raise StylemotionError("not a Stylemotion project: 'format_version' is missing",
                               path=path)
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise StylemotionError(f"format_version must be a whole number from 1, not {version!r}",
                               path=path)
    if version > FORMAT_VERSION:
        raise StylemotionError(
            f"this project was made by a newer Stylemotion (format {version}); this version "
            f"reads up to {FORMAT_VERSION}. Update Stylemotion to open it.", path=path)
    document = copy.deepcopy(document)
    if version == 1:
        document = _migrate_1_to_2(document)
    return document


def _migrate_1_to_2(doc: dict) -> dict:
    # Version 1: capture was a bare path, no options, no styles/safety/presets.
    capture = doc.get("capture")
    doc["capture"] = {"path": capture, "units": None, "up_axis": None, "mapping": {}}
    doc.setdefault("tempo_map", [])
    doc.setdefault("method", "styles")
    doc.setdefault("styles", {"files": [], "lambda_ring": None, "lambda_limits": None,
                              "weights": {}})
    doc.setdefault("safety", {"angle_band": None, "speed_fraction": None, "joints": {}})
    doc.setdefault("export_presets", [])
    doc["format_version"] = 2
    return doc


# ----------------------------------------------------------------------------- validation
class _Reader:
    """Validates a document field by field; every error names the field."""

    def __init__(self, path, base_dir):
        self.path = path
        self.base = Path(base_dir) if base_dir is not None else None

    def fail(self, where: str, what: str):
        raise StylemotionError(f"{where} {what}", path=self.path)

    # primitive checks
    def mapping(self, value, where) -> dict:
        if not isinstance(value, dict):
            self.fail(where, "must be an object ({...})")
        return value

    def listing(self, value, where) -> list:
        if not isinstance(value, list):
            self.fail(where, "must be a list ([...])")
        return value

    def number(self, value, where, what="a number", *, minimum=None, positive=False,
               maximum=None, optional=False):
        if value is None and optional:
            return None
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(where, f"must be {what}")
        try:
            value = float(value)        # an integer of 400 digits is no float
        except OverflowError:
            value = math.inf
        if not math.isfinite(value):
            self.fail(where, f"must be {what}")
        if positive and value <= 0:
            self.fail(where, f"must be {what} greater than 0, not {value:g}")
        if minimum is not None and value < minimum:
            self.fail(where, f"must be {what} of at least {minimum:g}, not {value:g}")
        if maximum is not None and value > maximum:
            self.fail(where, f"must be {what} of at most {maximum:g}, not {value:g}")
        return value

    def tempo(self, value, where) -> float:
        lo, hi = TEMPO_RANGE
        return self.number(value, where, "a tempo ratio (1 = as captured, 2 = twice as fast)",
                           minimum=lo, maximum=hi)

    def text(self, value, where, *, optional=False, choices=None) -> str | None:
        if value is None and optional:
            return None
        if not isinstance(value, str) or not value.strip():
            self.fail(where, "must be a non-empty text")
        if choices is not None and value not in choices:
            self.fail(where, f"must be one of {', '.join(choices)}, not '{value}'")
        return value

    def boolean(self, value, where) -> bool:
        if not isinstance(value, bool):
            self.fail(where, "must be true or false")
        return value

    def file_path(self, value, where, *, optional=False) -> Path | None:
        value = self.text(value, where, optional=optional)
        if value is None:
            return None
        p = Path(value)
        if not p.is_absolute() and self.base is not None:
            p = self.base / p
        return Path(os.path.normpath(p))

    def robot(self, value) -> str:
        """A robot name, or a robot.toml (or its folder) relative to the project file."""
        text = self.text(value, "robot")
        return str(self.file_path(text, "robot")) if is_robot_path(text) else text

    # the document
    def project(self, document) -> Project:
        self.mapping(document, "the project")
        doc = migrate(document, path=self.path)
        name = self.text(doc.get("name"), "name")
        capture = self.mapping(doc.get("capture", {}) or {}, "capture")
        options = CaptureOptions(
            units=self.text(capture.get("units"), "capture.units", optional=True,
                            choices=CAPTURE_UNITS),
            up_axis=self.text(capture.get("up_axis"), "capture.up_axis", optional=True,
                              choices=UP_AXES),
            mapping={self.text(k, "capture.mapping key"): self.text(v, f"capture.mapping.{k}")
                     for k, v in self.mapping(capture.get("mapping", {}) or {},
                                              "capture.mapping").items()},
            subject=self.text(capture.get("subject"), "capture.subject", optional=True))
        keyposes = []
        for i, item in enumerate(self.listing(doc.get("keyposes", []), "keyposes")):
            where = f"keyposes[{i}]"
            self.mapping(item, where)
            keyposes.append(Keypose(
                time_s=self.number(item.get("time_s"), f"{where}.time_s",
                                   "a number of seconds", minimum=0.0),
                source=self.text(item.get("source", "manual"), f"{where}.source",
                                 choices=KEYPOSE_SOURCES),
                locked=self.boolean(item.get("locked", False), f"{where}.locked")))
        for i in range(1, len(keyposes)):
            if keyposes[i].time_s - keyposes[i - 1].time_s < SAME_TIME_S:
                self.fail(f"keyposes[{i}].time_s",
                          "must be later than the keypose before it (keyposes are in time "
                          "order, one per time)")
        project = Project(
            name=name,
            capture=self.file_path(capture.get("path"), "capture.path", optional=True),
            capture_options=options,
            robot=self.robot(doc.get("robot", "talos")),
            keyposes=keyposes,
            beats=self.beats(doc.get("beats", {}) or {}),
            tempo=self.tempo(doc.get("tempo", 1.0), "tempo"),
            tempo_map=self.tempo_map(doc.get("tempo_map", []), len(keyposes)),
            styles=self.styles(doc.get("styles", {}) or {}),
            safety=self.safety(doc.get("safety", {}) or {}),
            export_presets=self.presets(doc.get("export_presets", [])),
            method=self.text(doc.get("method", "styles"), "method", choices=METHODS),
            path=Path(self.path) if self.path is not None else None)
        return project

    def beats(self, beats) -> Beats:
        self.mapping(beats, "beats")
        times = beats.get("times_s")
        if times is not None:
            times = [self.number(t, f"beats.times_s[{i}]", "a number of seconds", minimum=0.0)
                     for i, t in enumerate(self.listing(times, "beats.times_s"))]
            for i in range(1, len(times)):
                if times[i] <= times[i - 1]:
                    self.fail(f"beats.times_s[{i}]", "must be later than the beat before it")
        return Beats(
            tempo_bpm=self.number(beats.get("tempo_bpm"), "beats.tempo_bpm",
                                  "a tempo in beats per minute", positive=True, optional=True,
                                  minimum=MIN_BPM, maximum=MAX_BPM),
            offset_s=self.number(beats.get("offset_s", 0.0), "beats.offset_s",
                                 "a number of seconds"),
            times_s=times,
            audio=self.file_path(beats.get("audio"), "beats.audio", optional=True),
            bpm_hint=self.number(beats.get("bpm_hint"), "beats.bpm_hint",
                                 "the music's rough tempo in beats per minute",
                                 positive=True, optional=True, minimum=MIN_BPM,
                                 maximum=MAX_BPM))

    def tempo_map(self, items, n_keyposes) -> list[TempoSegment]:
        segments = []
        for i, item in enumerate(self.listing(items, "tempo_map")):
            where = f"tempo_map[{i}]"
            self.mapping(item, where)
            first = item.get("first_keypose")
            if isinstance(first, bool) or not isinstance(first, int) \
                    or not 0 <= first < max(n_keyposes, 1):
                self.fail(f"{where}.first_keypose",
                          f"must be a keypose number from 0 to {max(n_keyposes - 1, 0)}")
            if segments and first <= segments[-1].first_keypose:
                self.fail(f"{where}.first_keypose",
                          "must be greater than the one before it (segments in keypose order)")
            segments.append(TempoSegment(first, self.tempo(item.get("tempo"),
                                                           f"{where}.tempo")))
        return segments

    def styles(self, styles) -> StyleSettings:
        self.mapping(styles, "styles")
        return StyleSettings(
            files=[self.file_path(f, f"styles.files[{i}]")
                   for i, f in enumerate(self.listing(styles.get("files", []), "styles.files"))],
            lambda_ring=self.number(styles.get("lambda_ring"), "styles.lambda_ring",
                                    "a weight", minimum=0.0, optional=True),
            lambda_limits=self.number(styles.get("lambda_limits"), "styles.lambda_limits",
                                      "a weight", minimum=0.0, optional=True),
            weights={self.text(k, "styles.weights key"):
                     self.number(v, f"styles.weights.{k}",
                                 # the blend is a fraction from the first style to the second
                                 "a blend from 0 (the first style) to 1 (the second)"
                                 if k == STYLE_BLEND_KEY else "a weight", minimum=0.0,
                                 maximum=1.0 if k == STYLE_BLEND_KEY else None)
                     for k, v in self.mapping(styles.get("weights", {}) or {},
                                              "styles.weights").items()})

    def safety(self, safety) -> SafetyBounds:
        self.mapping(safety, "safety")
        joints = {}
        for name, values in self.mapping(safety.get("joints", {}) or {},
                                         "safety.joints").items():
            where = f"safety.joints.{name}"
            self.mapping(values, where)
            checked = {}
            for key, value in values.items():
                if key not in JOINT_BOUND_KEYS:
                    self.fail(f"{where}.{key}",
                              f"is not a joint bound (use {', '.join(JOINT_BOUND_KEYS)})")
                if key in ("angle_band", "speed_fraction"):
                    checked[key] = self.number(value, f"{where}.{key}", "a fraction",
                                               positive=True, maximum=1.0)
                elif key == "velocity":
                    checked[key] = self.number(value, f"{where}.{key}", "a speed in rad/s",
                                               positive=True)
                else:
                    checked[key] = self.number(value, f"{where}.{key}", "an angle in radians")
            if "lower" in checked and "upper" in checked and checked["lower"] >= checked["upper"]:
                self.fail(f"{where}.lower", "must be below the upper bound")
            joints[name] = checked
        return SafetyBounds(
            angle_band=self.number(safety.get("angle_band"), "safety.angle_band",
                                   "a fraction of the joint range", positive=True,
                                   maximum=1.0, optional=True),
            speed_fraction=self.number(safety.get("speed_fraction"), "safety.speed_fraction",
                                       "a fraction of the speed limit", positive=True,
                                       maximum=1.0, optional=True),
            joints=joints)

    def presets(self, items) -> list[ExportPreset]:
        from stylemotion.export import FORMAT_NAMES
        presets = []
        for i, item in enumerate(self.listing(items, "export_presets")):
            where = f"export_presets[{i}]"
            self.mapping(item, where)
            formats = [self.text(f, f"{where}.formats[{j}]", choices=FORMAT_NAMES)
                       for j, f in enumerate(self.listing(item.get("formats", ["csv"]),
                                                          f"{where}.formats"))]
            if not formats:
                self.fail(f"{where}.formats", "must name at least one format")
            presets.append(ExportPreset(
                name=self.text(item.get("name"), f"{where}.name"),
                formats=formats,
                rate_hz=self.number(item.get("rate_hz"), f"{where}.rate_hz",
                                    "a frame rate in Hz", minimum=MIN_RATE_HZ,
                                    maximum=MAX_RATE_HZ, optional=True),
                tempos=[self.tempo(t, f"{where}.tempos[{j}]")
                        for j, t in enumerate(self.listing(item.get("tempos", []),
                                                           f"{where}.tempos"))],
                robots=[self.text(r, f"{where}.robots[{j}]")
                        for j, r in enumerate(self.listing(item.get("robots", []),
                                                           f"{where}.robots"))]))
        names = [p.name for p in presets]
        for i, n in enumerate(names):
            if n in names[:i]:
                self.fail(f"export_presets[{i}].name", f"'{n}' is used by another preset")
        return presets


def _seconds(value, what) -> float:
    try:
        seconds = float(value) if isinstance(value, (int, float)) \
            and not isinstance(value, bool) else math.nan
    except OverflowError:       # an integer of 400 digits is no float
        seconds = math.inf
    if not math.isfinite(seconds) or seconds < 0:
        shown = repr(value) if len(repr(value)) < 40 else repr(value)[:37] + "..."
        raise StylemotionError(f"{what} must be a number of seconds from 0, not {shown}")
    return seconds


def _as_text(path) -> str:
    return Path(path).as_posix()


def is_robot_path(robot: str) -> bool:
    """A project's robot is a file (robot.toml, or its folder) rather than a built-in
    name when it has a folder in it or the .toml suffix."""
    return (any(sep in robot for sep in ("/", "\\", os.sep))
            or robot.lower().endswith(".toml"))


def _relative(path, base_dir) -> str:
    path = Path(os.path.abspath(path))
    try:
        return Path(os.path.relpath(path, os.path.abspath(base_dir))).as_posix()
    except ValueError:      # another drive on Windows: keep it absolute
        return path.as_posix()
