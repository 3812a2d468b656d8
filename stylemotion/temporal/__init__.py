"""Temporal scaling (THESIS-NOTES §C-D): a dance at another tempo on a robot, inside
its joint band and speed bound, balanced (ZMP), without leg self-collision.

build_choreography(sequence, source_motion, robot) -> Choreography
scale(choreography, robot, tempo, method="styles"|"proportional") -> ScalingResult
"""
from stylemotion.temporal.choreography import (Choreography, RobotSquat, RobotStep,
                                               build_choreography)
from stylemotion.temporal.scaling import ScalingResult, scale
from stylemotion.temporal.timeline import TimeWarp, segment_tempi

__all__ = ["Choreography", "RobotSquat", "RobotStep", "ScalingResult", "TimeWarp",
           "build_choreography", "scale", "segment_tempi"]
