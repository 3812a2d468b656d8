"""TaskSequence: a capture recognised as tasks with skill parameters, at the source
timing (THESIS-NOTES §A–B). Every tempo and style change operates on this object.

``analyse(capture, beats=None, robot_motion=None)`` builds it: STEP/STAND and the
unsupported intervals (lower body), SQUATs (middle body), beats and keyposes, and —
when a robot motion retargeted at the source tempo is given — the hierarchical
B-splines of the robot's upper-body joints.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from stylemotion.capture.normalise import performer_scale
from stylemotion.errors import StylemotionError
from stylemotion.tasks import bsplines as _bs
from stylemotion.tasks import keyposes as _kp
from stylemotion.tasks.squats import MiddleBody, SquatParams, detect_squats
from stylemotion.tasks.steps import LowerBody, StepParams, detect_steps


@dataclass
class AnalysisParams:
    steps: StepParams = field(default_factory=StepParams)
    squats: SquatParams = field(default_factory=SquatParams)
    keyposes: _kp.KeyposeParams = field(default_factory=_kp.KeyposeParams)
    spline: dict = field(default_factory=dict)   # keyword arguments of fit_hierarchical


@dataclass
class TaskSequence:
    """All tasks of one capture, times in seconds of the source capture."""
    rate_hz: float
    duration_s: float
    beats: object                      # stylemotion.beats.Beats
    lower: LowerBody
    middle: MiddleBody
    keyposes: list = field(default_factory=list)
    upper: _bs.HierarchicalSpline | None = None
    speed: np.ndarray | None = None    # (F,) whole-body speed used for keyposes/beats
    metadata: dict = field(default_factory=dict)

    @property
    def steps(self):
        return self.lower.steps

    @property
    def stands(self):
        return self.lower.stands

    @property
    def unsupported(self):
        return self.lower.unsupported

    @property
    def squats(self):
        return self.middle.squats

    @property
    def beats_s(self) -> np.ndarray:
        return _kp.beat_times(self.beats)

    @property
    def tempo_bpm(self) -> float:
        return _kp.tempo_bpm(self.beats)

    @property
    def keypose_times_s(self) -> np.ndarray:
        return np.array([k.time_s for k in self.keyposes], float)

    def to_dict(self) -> dict:
        """The JSON form (what ``stylemotion analyse --json`` prints)."""
        out = {
            "rate_hz": float(self.rate_hz),
            "duration_s": round(float(self.duration_s), 6),
            "tempo_bpm": round(self.tempo_bpm, 4),
            "beats_source": getattr(self.beats, "source", "list"),
            # set when the motion had no tempo of its own (keyposes.assumed_beats)
            "beats_note": getattr(self.beats, "metadata", {}).get("assumed"),
            "beats_s": [round(float(t), 6) for t in self.beats_s],
            "steps": [s.to_dict() for s in self.steps],
            "stands": [s.to_dict() for s in self.stands],
            "squats": [s.to_dict() for s in self.squats],
            "standing_pelvis_height_m": round(self.middle.standing_height_m, 6),
            "keyposes": [_kp.keypose_to_dict(k) for k in self.keyposes],
            "unsupported": [u.to_dict() for u in self.unsupported],
        }
        if self.upper is not None:
            out["upper_body"] = {
                "joints": list(self.upper.joint_names),
                "layers": [{"spacing_s": round(l.spacing_s, 6),
                            "n_coefficients": int(l.coeffs.shape[0])}
                           for l in self.upper.layers],
            }
        out["metadata"] = self.metadata
        return out


def analyse(capture, beats=None, robot_motion=None, params: AnalysisParams | None = None,
            keyposes=None) -> TaskSequence:
    """Recognise the tasks of a capture.

    beats: a stylemotion.beats.Beats, a list of beat times, (bpm, offset_s), a beat-list
    path, or None (estimated from the motion). robot_motion: the capture retargeted at
    the source tempo (for the upper-body B-splines), or None. keyposes: an existing
    keypose list (the project's) used as it is; None or empty: detected."""
    if params is None:
        # thresholds in metres for this performer's size (a child's steps are smaller)
        size = performer_scale(capture)
        params = AnalysisParams(steps=StepParams().scaled(size), squats=SquatParams().scaled(size))
    p = params
    meta = capture.metadata or {}
    source = meta.get("source_path") or meta.get("source")
    if capture.n_frames < 2:
        raise StylemotionError(f"the capture has {capture.n_frames} frame(s); a motion needs "
                               "at least two", path=source)
    lower = detect_steps(capture, p.steps)
    exclude = np.zeros(capture.n_frames, bool)
    for u in lower.unsupported:
        a, b = int(round(u.start_s * capture.rate_hz)), int(round(u.end_s * capture.rate_hz))
        exclude[a:b + 1] = True
    support = lower.contact.down["left"] & lower.contact.down["right"] & ~exclude
    middle = detect_squats(capture, p.squats, exclude=exclude, support=support)
    speed = _kp.body_speed(capture, p.keyposes.smooth_sigma_s)
    try:
        b = _kp.resolve_beats(beats, capture, speed)
    except StylemotionError as error:
        if error.path is not None or beats is not None or source is None:
            raise
        # about the capture itself (too short for a tempo): said of its file
        raise StylemotionError(error.message, path=source, where=error.where) from None
    inside = (np.asarray(b.times_s) >= -1e-9) & (np.asarray(b.times_s) <= capture.duration_s + 1e-9)
    if len(b.times_s) and inside.sum() < 2:
        # a beat list for another take (or in other units) found no keypose and said nothing
        raise StylemotionError(
            f"the beat grid ({len(b.times_s)} beats, {b.times_s[0]:g} .. {b.times_s[-1]:g} s) has "
            f"{int(inside.sum())} beat(s) inside the capture (0 .. {capture.duration_s:.3g} s): "
            "is it this capture's, in seconds from its start?")
    # The project's keyposes are the choreographer's: used as they are. Detection runs
    # only when there are none (re-detection is an explicit edit: replace_detected).
    if keyposes:
        kps = sorted(keyposes, key=lambda k: k.time_s)
    else:
        kps = _kp.detect_keyposes(capture, b, p.keyposes, speed=speed)
    upper = None
    if robot_motion is not None:
        upper = _bs.fit_robot_motion(robot_motion, _kp.beat_times(b),
                                     [k.time_s for k in kps], **p.spline)
    meta = {"source": capture.metadata.get("source_path") or capture.metadata.get("source")
            or capture.metadata.get("path")}
    return TaskSequence(rate_hz=capture.rate_hz, duration_s=capture.duration_s, beats=b,
                        lower=lower, middle=middle, keyposes=kps, upper=upper, speed=speed,
                        metadata={k: v for k, v in meta.items() if v is not None})


def summary(seq: TaskSequence) -> dict:
    """Plot-ready timeline for the app: task bars per body-part track and markers.

    {"bars": [(track, label, start_s, end_s)], "keyposes": [(time_s, source, locked)],
     "beats_s": [...], "tracks": [...]} — tracks in display order."""
    bars = []
    for st in seq.stands:
        bars.append(("legs", "STAND", st.start_s, st.end_s))
    for s in seq.steps:
        kind = "stylistic " if s.stylistic else ""
        bars.append((f"{s.foot} foot", f"{kind}STEP {s.stride_m:.2f} m", s.start_s, s.end_s))
        bars.append(("legs", f"STEP {s.foot[0].upper()}", s.start_s, s.end_s))
    for q in seq.squats:
        bars.append(("waist", f"SQUAT {100 * q.depth_m:.0f} cm", q.start_s, q.end_s))
    for u in seq.unsupported:
        bars.append(("unsupported", u.reason, u.start_s, u.end_s))
    kt = [0.0] + [k.time_s for k in seq.keyposes] + [seq.duration_s]
    for n, (a, b) in enumerate(zip(kt[:-1], kt[1:])):
        if b > a:
            bars.append(("arms", f"phrase {n + 1}", a, b))
    bars.sort(key=lambda x: (x[2], x[0]))
    return {
        "tracks": ["arms", "waist", "legs", "left foot", "right foot", "unsupported"],
        "bars": bars,
        "keyposes": [(k.time_s, k.source, bool(k.locked)) for k in seq.keyposes],
        "beats_s": [float(t) for t in seq.beats_s],
    }
