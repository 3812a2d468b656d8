"""RobotMotion: what every stage after retargeting produces and every exporter reads."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Fault:
    """One place where a bound was active or violated.

    kind: "angle" | "speed" | "collision" | "zmp" | "tracking" | "unsupported" | ...
    subject: the joint, frame or capsule pair concerned.
    value / bound: the worst measured figure and the bound it is compared with.
    fixed: True when the tool changed the motion to respect the bound (what was
    given up is in ``note``); False when the fault remains.
    """
    kind: str
    start_frame: int
    end_frame: int
    subject: str
    value: float
    bound: float
    fixed: bool = True
    note: str = ""

    def to_dict(self, rate_hz: float) -> dict:
        return {
            "kind": self.kind, "subject": self.subject,
            "start_frame": int(self.start_frame), "end_frame": int(self.end_frame),
            "start_s": self.start_frame / rate_hz, "end_s": self.end_frame / rate_hz,
            "value": float(self.value), "bound": float(self.bound),
            "fixed": bool(self.fixed), "note": self.note,
        }


@dataclass
class RobotMotion:
    """A robot motion on a uniform time base.

    base_pos (F, 3) metres in the world (z-up, floor z = 0); base_quat (F, 4) unit
    quaternions w, x, y, z of the root link; q (F, N) joint angles in radians, columns
    named by ``joint_names`` exactly as in the URDF.
    """
    rate_hz: float
    base_pos: np.ndarray
    base_quat: np.ndarray
    joint_names: tuple[str, ...]
    q: np.ndarray
    faults: list[Fault] = field(default_factory=list)
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        self.base_pos = np.asarray(self.base_pos, dtype=float)
        self.base_quat = np.asarray(self.base_quat, dtype=float)
        self.q = np.asarray(self.q, dtype=float)
        self.joint_names = tuple(self.joint_names)
        n = self.q.shape[0]
        if self.base_pos.shape != (n, 3) or self.base_quat.shape != (n, 4):
            raise ValueError("base_pos, base_quat and q must have the same number of frames")
        if self.q.shape[1] != len(self.joint_names):
            raise ValueError("q has a column count different from joint_names")

    @property
    def n_frames(self) -> int:
        return int(self.q.shape[0])

    @property
    def dt(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def times(self) -> np.ndarray:
        return np.arange(self.n_frames) / self.rate_hz

    @property
    def duration_s(self) -> float:
        return (self.n_frames - 1) / self.rate_hz if self.n_frames else 0.0

    def joint(self, name: str) -> np.ndarray:
        return self.q[:, self.joint_names.index(name)]

    def with_lead_in(self, frames: int) -> "RobotMotion":
        """The motion with its first frame held for ``frames`` frames before it: the
        robot stands still until the dance starts (a dance set to music whose first
        beat it must meet). Per-frame metadata arrays and the faults' frames move
        with it."""
        frames = int(frames)
        if frames <= 0:
            return self
        n = self.n_frames

        def hold(a):
            a = np.asarray(a)
            return np.concatenate([np.repeat(a[:1], frames, axis=0), a])
        meta = {k: (hold(v) if isinstance(v, np.ndarray) and v.ndim and len(v) == n else v)
                for k, v in self.metadata.items()}
        faults = [Fault(f.kind, f.start_frame + frames, f.end_frame + frames, f.subject,
                        f.value, f.bound, f.fixed, f.note) for f in self.faults]
        return RobotMotion(self.rate_hz, hold(self.base_pos), hold(self.base_quat),
                           self.joint_names, hold(self.q), faults, meta)
