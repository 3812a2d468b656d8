"""The Capture: a performance on the common skeleton, 120 Hz, metres, z-up, facing +x."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from stylemotion.skeleton import COMMON_JOINTS


@dataclass
class Capture:
    """World joint positions per frame on the common joint set.

    positions (F, J, 3) metres, world z-up, right-handed, floor at z = 0, the
    performer facing +x in the first frame. orientations (F, J, 4) world joint
    orientations as w, x, y, z where the source has them (None otherwise).
    metadata: source path, source_frames, source_rate_hz, units, up_axis, joint_map,
    gaps_filled, height_m, ... (see ``stylemotion info --json``).
    """
    positions: np.ndarray
    rate_hz: float = 120.0
    joint_names: tuple[str, ...] = COMMON_JOINTS
    orientations: np.ndarray | None = None
    metadata: dict = field(default_factory=dict)

    def __post_init__(self):
        self.positions = np.asarray(self.positions, dtype=float)
        self.joint_names = tuple(self.joint_names)
        if self.positions.ndim != 3 or self.positions.shape[1:] != (len(self.joint_names), 3):
            raise ValueError(f"positions must be (frames, {len(self.joint_names)}, 3)")

    @property
    def n_frames(self) -> int:
        return int(self.positions.shape[0])

    @property
    def times(self) -> np.ndarray:
        return np.arange(self.n_frames) / self.rate_hz

    @property
    def duration_s(self) -> float:
        return (self.n_frames - 1) / self.rate_hz if self.n_frames else 0.0

    def joint(self, name: str) -> np.ndarray:
        """(F, 3) world positions of one common joint."""
        return self.positions[:, self.joint_names.index(name)]
