"""Task models of a dance (THESIS-NOTES §B): STEP/STAND (lower body), SQUAT (middle
body), keyposes and hierarchical B-splines (upper body), gathered in a TaskSequence."""
from stylemotion.tasks.keyposes import (Keypose, KeyposeParams, body_speed, detect_keyposes,
                                        merge_detection)
from stylemotion.tasks.squats import Squat, SquatParams, detect_squats, pelvis_height
from stylemotion.tasks.steps import (Stand, Step, StepParams, Unsupported, detect_steps,
                                     step_trajectory, swing_trajectory)
from stylemotion.tasks.bsplines import HierarchicalSpline, fit_hierarchical, fit_robot_motion
from stylemotion.tasks.sequence import AnalysisParams, TaskSequence, analyse, summary

__all__ = [
    "AnalysisParams", "HierarchicalSpline", "Keypose", "KeyposeParams", "Squat",
    "SquatParams", "Stand", "Step", "StepParams", "TaskSequence", "Unsupported",
    "analyse", "body_speed", "detect_keyposes", "detect_squats",
    "detect_steps", "fit_hierarchical", "fit_robot_motion", "merge_detection",
    "pelvis_height",
    "step_trajectory", "summary", "swing_trajectory",
]
