"""The common skeleton configuration (THESIS-NOTES §A): one joint set for every source."""
from __future__ import annotations

COMMON_JOINTS: tuple[str, ...] = (
    "pelvis", "spine", "chest", "neck", "head",
    "left_shoulder", "left_elbow", "left_wrist", "left_hand",
    "right_shoulder", "right_elbow", "right_wrist", "right_hand",
    "left_hip", "left_knee", "left_ankle", "left_toe",
    "right_hip", "right_knee", "right_ankle", "right_toe",
)
JOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(COMMON_JOINTS)}

# Parent of each common joint (the tree used to write BVH and to draw the skeleton).
PARENT: dict[str, str | None] = {
    "pelvis": None, "spine": "pelvis", "chest": "spine", "neck": "chest", "head": "neck",
    "left_shoulder": "chest", "left_elbow": "left_shoulder", "left_wrist": "left_elbow",
    "left_hand": "left_wrist",
    "right_shoulder": "chest", "right_elbow": "right_shoulder", "right_wrist": "right_elbow",
    "right_hand": "right_wrist",
    "left_hip": "pelvis", "left_knee": "left_hip", "left_ankle": "left_knee",
    "left_toe": "left_ankle",
    "right_hip": "pelvis", "right_knee": "right_hip", "right_ankle": "right_knee",
    "right_toe": "right_ankle",
}

# Body parts of the thesis: lower (support), middle (waist), upper (expression).
LOWER_BODY = ("left_hip", "left_knee", "left_ankle", "left_toe",
              "right_hip", "right_knee", "right_ankle", "right_toe")
MIDDLE_BODY = ("pelvis",)
UPPER_BODY = tuple(j for j in COMMON_JOINTS if j not in LOWER_BODY + MIDDLE_BODY)
