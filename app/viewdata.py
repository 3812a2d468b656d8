"""What the views draw from one generation, gathered through the core's own functions
(ratios per body part, the ZMP margin, task bars in the output's time) so the UI thread
only plots arrays. No Qt here: the generation server process builds it too."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

BODY_PARTS = ("legs", "waist", "arms")


def body_part(joint_name: str) -> str:
    """Display track of a URDF joint: legs, waist or arms (arms, hands and head)."""
    name = joint_name.lower()
    if any(w in name for w in ("leg", "hip", "knee", "ankle")):
        return "legs"
    if any(w in name for w in ("torso", "waist")):
        return "waist"
    return "arms"


@dataclass
class ViewData:
    """One generation and everything the views draw from it (output seconds)."""
    generation: object
    tempo: object
    warp: object                       # stylemotion.temporal.TimeWarp source <-> output
    times_s: np.ndarray
    speed: dict                        # body part -> (F,) max speed ratio (|qdot|/limit)
    angle: dict                        # body part -> (F,) max angle ratio
    speed_bound: float
    angle_bound: float
    zmp_margin_m: np.ndarray | None
    source_bars: list = field(default_factory=list)   # (track, label, start, end) output s
    robot_bars: list = field(default_factory=list)
    beats_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    downbeats_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    compute_s: float = 0.0
    project: object = None             # the project as it was generated
    view_s: float = 0.0                # time spent gathering the plot data
    server_job: int | None = None      # its job in the generation server process
    sent_at: float = 0.0               # time.perf_counter() when the server sent it

    @property
    def motion(self):
        return self.generation.motion

    @property
    def duration_s(self) -> float:
        return float(self.generation.motion.duration_s)


def zmp_margin(generation) -> np.ndarray | None:
    """(F,) ZMP distance to the support polygon (m, > 0 inside) for the plot; slow
    (a kinematics pass per frame), so the window asks for it after showing the motion."""
    from stylemotion.balance import ZmpLimit
    try:
        return ZmpLimit().margins(generation.motion, generation.robot)
    except Exception:          # a figure for the plot only; the report has the bound check
        return None


def view_data(generation, tempo, compute_s: float = 0.0, with_zmp: bool = False) -> ViewData:
    """Plot-ready figures of a generation (core functions only)."""
    from stylemotion.robot.limits import AngleLimit, SpeedLimit
    from stylemotion.tasks.sequence import summary
    from stylemotion.temporal import TimeWarp

    motion, robot, seq = generation.motion, generation.robot, generation.sequence
    report = generation.report
    warp = TimeWarp.build(seq.keypose_times_s, seq.duration_s, tempo)
    parts = np.array([body_part(n) for n in robot.joint_names])
    speed_r = SpeedLimit().ratio(motion, robot)
    angle_r = AngleLimit().ratio(motion, robot)
    speed = {p: speed_r[:, parts == p].max(axis=1) for p in BODY_PARTS if (parts == p).any()}
    angle = {p: angle_r[:, parts == p].max(axis=1) for p in BODY_PARTS if (parts == p).any()}
    zmp = zmp_margin(generation) if with_zmp else None
    out = lambda t: float(warp.to_out(t))  # noqa: E731
    src = summary(seq)
    source_bars = [(track, label, out(a), out(b)) for track, label, a, b in src["bars"]
                   if track in BODY_PARTS]
    robot_bars = _robot_bars(motion, warp, source_bars)
    beats = np.asarray(seq.beats_s, float)
    try:
        down = np.asarray(seq.beats.downbeats_s, float)
    except Exception:
        down = np.zeros(0)
    return ViewData(
        generation=generation, tempo=tempo, warp=warp, times_s=motion.times,
        speed=speed, angle=angle,
        speed_bound=float(report.get("velocity_bound", np.nan)),
        angle_bound=float(report.get("angle_bound", np.nan)),
        zmp_margin_m=zmp, source_bars=source_bars, robot_bars=robot_bars,
        beats_s=warp.to_out(beats[(beats >= 0) & (beats <= seq.duration_s)]),
        downbeats_s=warp.to_out(down[(down >= 0) & (down <= seq.duration_s)]),
        compute_s=compute_s)


def _runs(mask):
    padded = np.concatenate([[False], np.asarray(mask, bool), [False]])
    edges = np.flatnonzero(padded[1:] != padded[:-1])
    return list(zip(edges[::2], edges[1::2] - 1))


def _robot_bars(motion, warp, source_bars) -> list:
    """The generated motion's tracks: legs from its planned foot contacts, waist squats
    and arm phrases at their new times."""
    bars = []
    rate = motion.rate_hz
    contact = motion.metadata.get("contact")
    if contact is not None:
        contact = np.asarray(contact, bool)
        left, right = contact[:, 0], contact[:, 1]
        for mask, label in ((left & right, "STAND"), (left & ~right, "STEP R"),
                            (~left & right, "STEP L"), (~left & ~right, "AIR")):
            for a, b in _runs(mask):
                bars.append(("legs", label, a / rate, b / rate))
    bars += [(t, label, a, b) for t, label, a, b in source_bars if t in ("waist", "arms")]
    return sorted(bars, key=lambda x: (x[2], x[0]))


def project_tempo(project):
    """The tempo argument the pipeline uses for ``project``: its tempo map as
    [(first_keypose, ratio)], or its single ratio."""
    return project.tempo_spec()
