"""Task models (THESIS-NOTES §F, thesis §4.2.1) as small declarative definitions.

A TaskModel is a chain of states, each found by a detector function, and tasks between
consecutive states, each with a mid-timing detector. Skill parameters of a task are the
posture features (stylemotion.spatial.features) at its start, mid and end frames plus
its duration and mid timing (the fraction of the duration at which the mid frame lies).

A demonstration is a Track: the body points of every frame and the arm length. Tracks
come from captures (:func:`track_from_capture`) and from robot motions
(:func:`track_from_robot`), so a robot is measured exactly like a person. A
demonstration the model does not fit raises NoFit with the reason; :func:`segment_all`
collects those as ``{demo, reason}`` instead of dropping them silently.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from scipy.signal import savgol_filter

from stylemotion.errors import StylemotionError
from stylemotion.spatial.features import (ANGLE_FEATURES, POINTS, POSTURE_FEATURES, UNITS,
                                          arm_length, posture_features)

KEYS = ("start", "mid", "end")
TIMING = ("duration", "mid_timing")
SMOOTH_S = 0.1          # Savitzky-Golay window of the hand speed (noise of real captures)
REST_FRACTION = 0.12    # the hand is at rest below this fraction of its peak speed


class NoFit(Exception):
    """The demonstration does not fit the task model (the message is the reason)."""


@dataclass
class Track:
    """Body points (F, 8, 3) in the order of features.POINTS, world z-up, facing +x."""
    name: str
    rate_hz: float
    points: np.ndarray
    arm_length: float
    _features: np.ndarray | None = field(default=None, repr=False)
    _speed: np.ndarray | None = field(default=None, repr=False)

    @property
    def n_frames(self) -> int:
        return int(self.points.shape[0])

    @property
    def hand(self) -> np.ndarray:
        return self.points[:, POINTS.index("right_hand")]

    @property
    def shoulder(self) -> np.ndarray:
        return self.points[:, POINTS.index("right_shoulder")]

    @property
    def speed(self) -> np.ndarray:
        """Smoothed hand speed (m/s)."""
        if self._speed is None:
            window = max(5, int(round(SMOOTH_S * self.rate_hz)) | 1)
            if self.n_frames > window:
                vel = savgol_filter(self.hand, window, 3, deriv=1, axis=0) * self.rate_hz
            else:
                vel = np.gradient(self.hand, 1.0 / self.rate_hz, axis=0)
            self._speed = np.linalg.norm(vel, axis=1)
        return self._speed

    @property
    def features(self) -> np.ndarray:
        """(F, 11) posture features of every frame."""
        if self._features is None:
            self._features = posture_features(self.points, self.arm_length)
        return self._features


def track_from_capture(capture, name: str | None = None) -> Track:
    missing = [p for p in POINTS if p not in capture.joint_names]
    if missing:
        raise StylemotionError(f"the capture has no {', '.join(missing)} joint, which the "
                               "spatial style needs", path=capture.metadata.get("source_path"))
    pts = np.stack([capture.joint(p) for p in POINTS], axis=1)
    label = name or str(capture.metadata.get("name") or capture.metadata.get("source_path")
                        or "capture")
    return Track(label, float(capture.rate_hz), pts, arm_length(pts))


def robot_point_frames(robot) -> list[str]:
    """The robot frames playing the roles of features.POINTS."""
    return [robot.role_frame(p) for p in POINTS]


def robot_arm_length(robot) -> float:
    qfull = robot.default_configuration()
    robot.kinematics(qfull)
    pts = np.array([robot.frame_pose(None, f)[0] for f in robot_point_frames(robot)])
    return arm_length(pts)


def track_from_robot(motion, robot, name: str = "robot") -> Track:
    frames = robot_point_frames(robot)
    got = robot.motion_frames(motion, frames)
    pts = np.stack([got[f][0] for f in frames], axis=1)
    return Track(name, float(motion.rate_hz), pts, robot_arm_length(robot))


# --------------------------------------------------------------------------- model
Detector = Callable[[Track, dict], int]
MidDetector = Callable[[Track, int, int], int]


@dataclass(frozen=True)
class State:
    name: str
    detect: Detector     # (track, {state index: frame found so far}) -> frame, or NoFit
    rule: str = ""


@dataclass(frozen=True)
class Task:
    name: str
    mid: MidDetector     # (track, start frame, end frame) -> mid frame
    rule: str = ""


@dataclass(frozen=True)
class TaskModel:
    """States s0 -> s1 -> ... and tasks[k] from states[k] to states[k+1]; detectors run
    in ``order`` (state indices: a state may depend on the ones found before it)."""
    name: str
    states: tuple[State, ...]
    tasks: tuple[Task, ...]
    order: tuple[int, ...]
    description: str = ""
    checks: tuple[Callable[[Track, list[int]], None], ...] = ()

    def __post_init__(self):
        if len(self.tasks) != len(self.states) - 1:
            raise ValueError("a task model needs one task between each pair of states")
        if sorted(self.order) != list(range(len(self.states))):
            raise ValueError("order must name every state once")

    def parameter_names(self) -> list[str]:
        """Skill parameter names of one task (the same for every task)."""
        return [f"{k}.{f}" for k in KEYS for f in POSTURE_FEATURES] + list(TIMING)

    def parameter_units(self) -> list[str]:
        return [UNITS[f] for k in KEYS for f in POSTURE_FEATURES] + ["s", "fraction"]

    def angle_mask(self) -> np.ndarray:
        return np.array([n.split(".")[-1] in ANGLE_FEATURES for n in self.parameter_names()])

    def segment(self, track: Track) -> "Segmentation":
        found: dict[int, int] = {}
        for i in self.order:
            frame = int(self.states[i].detect(track, found))
            if not 0 <= frame < track.n_frames:
                raise NoFit(f"state {self.states[i].name} not found")
            found[i] = frame
        frames = [found[i] for i in range(len(self.states))]
        for a, b, st in zip(frames[:-1], frames[1:], self.states[1:]):
            if b - a < 2:
                raise NoFit(f"state {st.name} does not follow the one before it "
                            f"(frames {a} and {b})")
        for check in self.checks:
            check(track, frames)
        tasks = []
        for k, task in enumerate(self.tasks):
            a, b = frames[k], frames[k + 1]
            m = int(task.mid(track, a, b))
            m = min(max(m, a + 1), b - 1)
            tasks.append((task.name, a, m, b))
        return Segmentation(track.name, [(s.name, f) for s, f in zip(self.states, frames)],
                            tasks)

    def skills(self, track: Track, segmentation: "Segmentation | None" = None) -> dict[str, np.ndarray]:
        """{task name: skill parameter vector} of one demonstration."""
        seg = segmentation or self.segment(track)
        feats = track.features
        out = {}
        for name, a, m, b in seg.tasks:
            duration = (b - a) / track.rate_hz
            out[name] = np.concatenate([feats[a], feats[m], feats[b],
                                        [duration, (m - a) / max(b - a, 1)]])
        return out


@dataclass
class Segmentation:
    demo: str
    states: list[tuple[str, int]]
    tasks: list[tuple[str, int, int, int]]   # (task, start, mid, end) frames

    def to_dict(self, rate_hz: float) -> dict:
        return {"demo": self.demo,
                "states": [{"state": s, "frame": f, "time_s": f / rate_hz} for s, f in self.states],
                "tasks": [{"task": t, "start_s": a / rate_hz, "mid_s": m / rate_hz,
                           "end_s": b / rate_hz} for t, a, m, b in self.tasks]}


def segment_all(model: TaskModel, tracks: list[Track]):
    """(list of (track, skills, segmentation), list of {demo, reason}) — never drops a
    demonstration silently."""
    fitted, rejected = [], []
    for track in tracks:
        try:
            seg = model.segment(track)
            fitted.append((track, model.skills(track, seg), seg))
        except NoFit as reason:
            rejected.append({"demo": track.name, "reason": str(reason)})
    return fitted, rejected


# --------------------------------------------------------------------------- detectors
def _walk_to_rest(speed: np.ndarray, start: int, step: int, threshold: float) -> int:
    """From ``start`` walk by ``step`` until the speed falls below ``threshold`` (or the
    recording ends): the first rest frame."""
    i = start
    while 0 < i < len(speed) - 1 and speed[i] > threshold:
        i += step
    return i


def _walk_to_minimum(speed: np.ndarray, start: int, step: int) -> int:
    """From ``start`` walk by ``step`` while the speed keeps falling: the local minimum."""
    i = start
    while 0 < i < len(speed) - 1 and speed[i + step] < speed[i]:
        i += step
    return i


def _peak_speed(track: Track) -> int:
    return int(np.argmax(track.speed))


# ring toss: READY (start) -> AIM (hand stops after the take-back, just before the peak
# speed) -> FINISH (hand stops after the release, closest to the goal)
def _rt_aim(track, found):
    peak = _peak_speed(track)
    if peak < 3:
        raise NoFit("the hand is fastest at the very start: no take-back before the throw")
    aim = _walk_to_minimum(track.speed, peak, -1)
    if aim <= 1:
        raise NoFit("no stop of the hand (AIM) before its peak speed")
    return aim


def _rt_ready(track, found):
    aim = found[1]
    sp = track.speed
    back = int(np.argmax(sp[:aim + 1]))         # the take-back's own peak speed
    if sp[back] < REST_FRACTION * sp.max():
        raise NoFit("no take-back movement before AIM")
    return _walk_to_rest(sp, back, -1, REST_FRACTION * sp[back])


def _rt_finish(track, found):
    return _walk_to_minimum(track.speed, _peak_speed(track), +1)


def _rt_takeback_mid(track, a, b):
    x = track.hand[a:b + 1, 0]
    inner = np.flatnonzero((x[1:-1] > x[:-2]) & (x[1:-1] >= x[2:])) + 1
    if inner.size:
        return a + int(inner[-1])          # the local maximum closest to AIM
    return (a + b) // 2


def _rt_release_mid(track, a, b):
    return a + int(np.argmax(track.speed[a:b + 1]))


def _rt_check(track, frames):
    ready, aim, finish = frames
    hand_x = track.hand[:, 0] - track.shoulder[:, 0]
    if hand_x[finish] - hand_x[aim] < 0.1 * track.arm_length:
        raise NoFit("the hand does not move towards the goal (+x) in RELEASE")


RINGTOSS = TaskModel(
    name="ringtoss",
    states=(State("READY", _rt_ready, "last rest frame before the take-back"),
            State("AIM", _rt_aim, "the hand stops just before its peak speed"),
            State("FINISH", _rt_finish, "the hand stops after its peak speed")),
    tasks=(Task("TAKEBACK", _rt_takeback_mid,
                "local maximum of hand x closest to AIM, else the midpoint"),
           Task("RELEASE", _rt_release_mid, "peak hand speed")),
    order=(1, 0, 2),
    checks=(_rt_check,),
    description="ring toss of THESIS-NOTES §F, right-handed, goal on +x")


# raise the right hand: REST -> TOP (highest hand point) -> REST
def _rh_top(track, found):
    return int(np.argmax(track.hand[:, 2]))


def _rh_rest_before(track, found):
    top = found[1]
    if top < 3:
        raise NoFit("the hand is highest at the very start: no raise")
    sp = track.speed
    peak = int(np.argmax(sp[:top + 1]))
    return _walk_to_rest(sp, peak, -1, REST_FRACTION * sp[peak])


def _rh_rest_after(track, found):
    top = found[1]
    sp = track.speed
    if top > track.n_frames - 4:
        raise NoFit("the hand is highest at the very end: no lowering")
    peak = top + int(np.argmax(sp[top:]))
    return _walk_to_rest(sp, peak, +1, REST_FRACTION * sp[peak])


def _rh_mid(track, a, b):
    return a + int(np.argmax(track.speed[a:b + 1]))


def _rh_check(track, frames):
    rest, top, rest2 = frames
    z = track.hand[:, 2]
    for frame, what in ((rest, "raised"), (rest2, "lowered")):
        if z[top] - z[frame] < 0.25 * track.arm_length:
            raise NoFit(f"the hand is {what} by only {z[top] - z[frame]:.2f} m "
                        f"(less than a quarter of the arm length)")


RAISE_HAND = TaskModel(
    name="raise-hand",
    states=(State("REST", _rh_rest_before, "last rest frame before the raise"),
            State("TOP", _rh_top, "highest hand point"),
            State("REST", _rh_rest_after, "first rest frame after the lowering")),
    tasks=(Task("RAISE", _rh_mid, "peak hand speed"), Task("LOWER", _rh_mid, "peak hand speed")),
    order=(1, 0, 2),
    checks=(_rh_check,),
    description="raise the right hand and lower it again")

TASK_MODELS: dict[str, TaskModel] = {RINGTOSS.name: RINGTOSS, RAISE_HAND.name: RAISE_HAND}


def task_model(name: str) -> TaskModel:
    try:
        return TASK_MODELS[name]
    except KeyError:
        raise StylemotionError(f"unknown task model '{name}': use "
                               + " or ".join(TASK_MODELS)) from None
