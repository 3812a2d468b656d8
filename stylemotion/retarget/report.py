"""The retargeting report: what the motion does against the bounds and what it gave up."""
from __future__ import annotations

import numpy as np

from stylemotion.motion import RobotMotion
from stylemotion.retarget import quality


def build_report(motion: RobotMotion, robot, details) -> dict:
    """A JSON-ready dict: bounds used, max angle and speed ratios, stance-foot slip (over
    the capture's contacts) and sole slide (over the frames a sole is flat on the floor),
    lowest sole point, tracking errors per end effector (RMS and max), faults."""
    rate = motion.rate_hz
    tracking = {}
    for name, entry in details.errors.items():
        item = {"kind": entry["kind"], "frame": entry["frame"]}
        for key, unit in (("position", "m"), ("orientation", "rad")):
            if key in entry:
                v = entry[key]
                item[f"{key}_rms_{unit}"] = float(np.sqrt(np.mean(v ** 2)))
                item[f"{key}_max_{unit}"] = float(v.max())
                item[f"{key}_max_time_s"] = float(np.argmax(v) / rate)
        tracking[name] = item
    ratios = quality.limit_ratios(motion, robot)
    return {
        "robot": robot.name,
        "source": motion.metadata.get("source"),
        "frames": motion.n_frames, "rate_hz": rate, "duration_s": motion.duration_s,
        "bounds": {"angle_band": float(np.max((robot.safe_upper - robot.centre) / robot.half_range)),
                   "speed_fraction": float(np.max(robot.safe_velocity / robot.velocity_limit))},
        **ratios,
        "stance_slip_m_per_s": quality.contact_slip(motion, robot, details.contacts),
        "sole_slide_m_per_s": quality.sole_slide(motion, robot),
        "lowest_sole_point_m": quality.lowest_sole_point(motion, robot),
        "scale": motion.metadata.get("scale"),
        "contacts": motion.metadata.get("contacts"),
        "tracking": tracking,
        "faults": [f.to_dict(rate) for f in motion.faults],
        "elapsed_s": motion.metadata.get("elapsed_s"),
    }
