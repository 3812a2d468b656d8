"""The one path from a project to a robot motion (DESIGN.md, "One path through the code").

    Capture ──analyse──▶ TaskSequence ──retarget at the source tempo──▶ Choreography
    Choreography + tempo (or tempo map) ──temporal scaling──▶ RobotMotion + report

``generate(project, ...)`` is that path. The app, the CLI and batch export all call it.
Each expensive stage is cached on its inputs (capture file and its modification time,
read options, robot and safety bounds, beats and keyposes), so moving one keypose or
changing the tempo recomputes only what depends on it.
"""
from __future__ import annotations

import json
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from stylemotion.errors import Cancelled, StylemotionError  # noqa: F401  (re-exported)
from stylemotion.motion import RobotMotion

Progress = Callable[[float, str], None]


@dataclass
class Generation:
    """What one run of the pipeline produced, with what it was built from."""
    motion: RobotMotion
    report: dict
    capture: object = None
    sequence: object = None
    source_motion: RobotMotion | None = None
    robot: object = None
    timings_s: dict = field(default_factory=dict)


def project_from_input(path, robot: str | None = None):
    """A Project from a ``.smproj`` file, or a new one around a capture file."""
    from stylemotion.project import SUFFIX, load_project, new_project

    path = Path(path)
    if path.suffix.lower() == SUFFIX:
        project = load_project(path)
    else:
        if not path.exists():
            raise StylemotionError("the input file does not exist", path=path)
        project = new_project(path)
    if robot:
        project.robot = robot
    return project


def robot_overrides(project) -> dict:
    """The project's safety-bound overrides in robot.toml layout."""
    safety = {}
    if project.safety.angle_band is not None:
        safety["angle_band"] = project.safety.angle_band
    if project.safety.speed_fraction is not None:
        safety["speed_fraction"] = project.safety.speed_fraction
    if project.safety.joints:
        safety["joints"] = project.safety.joints
    return {"safety": safety} if safety else {}


def beats_argument(project, capture_duration_s: float):
    """The project's beat grid as the task analysis takes it (None: from the motion)."""
    from stylemotion import beats as beats_mod

    b = project.beats
    # what the project says against the capture it names: said with the field
    if b.offset_s >= capture_duration_s and b.tempo_bpm is not None:
        raise StylemotionError(
            f"beats.offset_s: the first beat ({b.offset_s:g} s) is after the end of the "
            f"capture ({capture_duration_s:.3g} s); set it to where the first beat falls",
            path=project.path)
    late = [i for i, k in enumerate(project.keyposes) if k.time_s > capture_duration_s + 1e-6]
    if late:
        raise StylemotionError(
            f"keyposes[{late[0]}] at {project.keyposes[late[0]].time_s:g} s is after the end of "
            f"the capture ({capture_duration_s:.3g} s)"
            + (f", and {len(late) - 1} more" if len(late) > 1 else "")
            + "; remove it or move it inside the capture", path=project.path)
    if b.times_s is not None:
        return beats_mod.from_list(b.times_s)
    if b.tempo_bpm is not None:
        return beats_mod.from_tempo(b.tempo_bpm, b.offset_s, capture_duration_s)
    if b.audio is not None:
        return beats_mod.from_audio(b.audio, bpm_hint=b.bpm_hint)
    return None


class _LRU:
    """A small least-recently-used cache: a few captures and robots stay warm."""

    def __init__(self, size: int):
        self.size = size
        self.items: OrderedDict = OrderedDict()
        self.lock = threading.Lock()

    def get(self, key, make):
        with self.lock:
            if key in self.items:
                self.items.move_to_end(key)
                return self.items[key]
        value = make()
        with self.lock:
            self.items[key] = value
            while len(self.items) > self.size:
                self.items.popitem(last=False)
        return value


class Pipeline:
    """The stages of ``generate`` with their caches. One per process is enough."""

    def __init__(self, cache_size: int = 4):
        self._captures = _LRU(cache_size)
        self._robots = _LRU(cache_size)
        self._retargeted = _LRU(cache_size)
        self._sequences = _LRU(cache_size)
        self._choreographies = _LRU(cache_size)

    # -- stages ---------------------------------------------------------------------
    def capture(self, project):
        from stylemotion import capture as capture_mod

        if project.capture is None:
            raise StylemotionError("the project has no capture: choose a BVH or C3D file")
        path = Path(project.capture)
        if not path.exists():
            raise StylemotionError("the project's capture file is missing; relink it",
                                   path=path)
        options = {}
        if project.capture_options.units:
            options["units"] = project.capture_options.units
        if project.capture_options.up_axis:
            options["up_axis"] = project.capture_options.up_axis
        if project.capture_options.mapping:
            options["mapping"] = dict(project.capture_options.mapping)
        if project.capture_options.subject:
            if path.suffix.lower() != ".c3d":
                raise StylemotionError("capture.subject picks a performer of a C3D file; "
                                       "this capture is not one", path=path)
            options["subject"] = project.capture_options.subject
        key = (str(path.resolve()), path.stat().st_mtime_ns,
               json.dumps(options, sort_keys=True, default=str))
        return key, self._captures.get(key, lambda: capture_mod.load(path, **options))

    def robot(self, project, name: str | None = None):
        from stylemotion.robot import load_robot

        name = name or project.robot
        overrides = robot_overrides(project)
        key = (name, json.dumps(overrides, sort_keys=True))
        return key, self._robots.get(key, lambda: load_robot(name, overrides or None))

    def retargeted(self, capture_key, capture, robot_key, robot, progress=None):
        from stylemotion.retarget import retarget

        key = (capture_key, robot_key)
        return key, self._retargeted.get(key, lambda: retarget(capture, robot, progress))

    def sequence(self, project, capture_key, capture, source_key, source_motion):
        from stylemotion.tasks import analyse

        beats = beats_argument(project, capture.duration_s)
        keyposes = list(project.keyposes) or None
        key = (capture_key, source_key, _beats_key(project),
               tuple((k.time_s, k.source, k.locked) for k in project.keyposes))
        return key, self._sequences.get(
            key, lambda: analyse(capture, beats=beats, robot_motion=source_motion,
                                 keyposes=keyposes))

    def choreography(self, sequence_key, sequence, source_motion, robot):
        from stylemotion.temporal import build_choreography

        return self._choreographies.get(
            sequence_key, lambda: build_choreography(sequence, source_motion, robot))

    # -- the path ---------------------------------------------------------------------
    def generate(self, project, *, tempo=None, robot: str | None = None,
                 method: str | None = None, progress: Progress | None = None,
                 cancel: Callable[[], bool] | None = None) -> Generation:
        """The robot motion of ``project`` at its tempo (or ``tempo``: a ratio, or a
        tempo map [(first_keypose, ratio), ...]) on its robot (or ``robot``)."""
        from stylemotion.temporal import scale

        report_progress = progress or (lambda fraction, message: None)

        def check(fraction, message):
            if cancel is not None and cancel():
                raise Cancelled()
            report_progress(fraction, message)

        timings = {}
        clock = time.perf_counter()

        def lap(name):
            nonlocal clock
            now = time.perf_counter()
            timings[name] = now - clock
            clock = now

        check(0.0, "reading the capture")
        capture_key, capture = self.capture(project)
        lap("capture")
        check(0.1, "loading the robot")
        robot_key, robot_model = self.robot(project, robot)
        lap("robot")
        check(0.15, "retargeting at the source tempo")
        source_key, source_motion = self.retargeted(
            capture_key, capture, robot_key, robot_model,
            progress=_stage(check, 0.15, 0.45, "retargeting at the source tempo"))
        lap("retarget")
        check(0.45, "recognising tasks and keyposes")
        sequence_key, sequence = self.sequence(project, capture_key, capture, source_key,
                                               source_motion)
        lap("analyse")
        check(0.55, "building the choreography")
        choreography = self.choreography(sequence_key, sequence, source_motion, robot_model)
        lap("choreography")
        if tempo is None:
            tempo = project.tempo_spec()
        check(0.6, "scaling to the tempo")
        result = scale(choreography, robot_model, tempo, method=method or project.method,
                       progress=_stage(check, 0.6, 1.0, "scaling to the tempo"), cancel=cancel)
        lap("scale")
        report = dict(result.report)
        report.setdefault("robot", robot_model.name)
        report["project"] = project.name
        note = getattr(sequence.beats, "metadata", {}).get("assumed")
        if note:        # no tempo of its own: say the keyposes sit on an assumed grid
            report["beats_note"] = note
        notes = (capture.metadata or {}).get("notes")
        if notes:       # what the reader changed or doubted (units, ignored frames, height)
            report["capture_notes"] = list(notes)
        report["timings_s"] = {k: round(v, 4) for k, v in timings.items()}
        report_progress(1.0, "done")
        return Generation(motion=result.motion, report=report, capture=capture,
                          sequence=sequence, source_motion=source_motion, robot=robot_model,
                          timings_s=timings)


def _stage(check, start: float, end: float, message: str):
    """A core stage's progress(done, total) mapped onto [start, end] of the whole run;
    ``check`` raises Cancelled when the caller cancelled."""
    def progress(done, total):
        check(start + (end - start) * min(done / max(total, 1), 1.0), message)
        return True
    return progress


def _beats_key(project):
    b = project.beats
    return (b.tempo_bpm, b.offset_s, tuple(b.times_s) if b.times_s is not None else None,
            str(b.audio) if b.audio else None, b.bpm_hint)


_default = Pipeline()


def imitate_style(project, robot: str | None = None, goal_m: float = 2.5,
                  hard: bool = False):
    """The project's spatial style (thesis ch. 4) imitated on ``robot`` (default the
    project's): its first style file, or the blend of the first two at the project's
    blend weight, with its λ1, λ2 and skill-parameter weights. Returns the
    stylemotion.spatial.optimise.ImitationResult (motion and report)."""
    from stylemotion.project import STYLE_BLEND_KEY
    from stylemotion.robot import load_robot
    from stylemotion.spatial.optimise import imitate
    from stylemotion.spatial.style import blend, load_style

    settings = project.styles
    if not settings.files:
        raise StylemotionError("the project has no style file: add one (`stylemotion style "
                               "extract DEMOS... -o STYLE.json` makes one from demonstrations)")
    weights = dict(settings.weights)
    mix = float(weights.pop(STYLE_BLEND_KEY, 0.0))
    style = load_style(settings.files[0])
    if len(settings.files) >= 2 and mix > 0:
        style = blend(style, load_style(settings.files[1]), mix)
    model = load_robot(robot or project.robot, robot_overrides(project) or None)
    return imitate(style, model, goal_m, lambda_ring=settings.lambda_ring,
                   lambda_limits=settings.lambda_limits, hard=hard, weights=weights)


def generate(project, **options) -> Generation:
    """``Pipeline.generate`` on the process-wide cached pipeline."""
    return _default.generate(project, **options)


def default_pipeline() -> Pipeline:
    return _default
