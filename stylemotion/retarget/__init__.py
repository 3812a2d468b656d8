"""Whole-body retargeting: a Capture onto a robot, inside its safety band and speed bound.

``retarget(capture, robot)`` scales the performer to the robot, pins the feet the
capture shows on the floor, and solves a warm-started IK per frame in which the joint
band and the joint speed bound are box constraints of the solve (see ``ik``). The
RobotMotion it returns carries the faults: where a bound was active and what tracking
was given up for it.
"""
from __future__ import annotations

import time

import numpy as np

from stylemotion import defaults
from stylemotion.capture.normalise import performer_scale
from stylemotion.motion import Fault, RobotMotion
from stylemotion.retarget import contacts, ik, quality, targets as target_mod
from stylemotion.retarget.contacts import ContactSettings
from stylemotion.retarget.ik import SolverSettings

__all__ = ["retarget", "retarget_with_details", "ContactSettings", "SolverSettings", "Retargeting", "TOLERANCES"]

# Tracking error above which a task counts as given up (metres / radians).
TOLERANCES = {"foot": 0.02, "pelvis": 0.05, "chest": 0.35, "hand": 0.08, "elbow": 0.10,
              "forearm": 0.10, "head": 0.5}
WHAT = {"foot": "foot placement", "pelvis": "pelvis height", "chest": "torso lean",
        "hand": "reach", "elbow": "elbow placement",
        "forearm": "forearm direction", "head": "head orientation"}
MERGE_GAP_S = 0.25
SLIDE_MPS = defaults.SOLE_SLIDE_MPS   # a sole flat on the floor moving faster slides


class Retargeting:
    """What lies behind a retargeted motion: targets, IK flags, tracking errors."""

    def __init__(self, targets, result, errors, elapsed_s):
        self.targets = targets
        self.result = result
        self.errors = errors
        self.elapsed_s = elapsed_s

    @property
    def contacts(self) -> dict[str, np.ndarray]:
        return {t.name.split("_")[0]: t.contact for t in self.targets.by_kind("foot")}


def _merged_runs(mask: np.ndarray, gap: int) -> list[tuple[int, int]]:
    out: list[list[int]] = []
    for s, e in contacts.runs(mask):
        if out and s - out[-1][1] - 1 <= gap:
            out[-1][1] = e
        else:
            out.append([s, e])
    return [(s, e) for s, e in out]


def _worst_task(errors, start, end):
    """The task furthest beyond its tolerance in frames start..end: (name, kind, error)."""
    best = (None, None, 0.0, 0.0)
    for name, entry in errors.items():
        if "position" not in entry:
            continue
        err = float(entry["position"][start:end + 1].max())
        excess = err / TOLERANCES[entry["kind"]]
        if excess > best[3]:
            best = (name, entry["kind"], err, excess)
    return best[:3]


def _describe(kind, name, err, errors, start, end):
    if kind is None or err < 0.5 * TOLERANCES[kind]:
        return "tracking kept within tolerance"
    what = WHAT[kind]
    if kind == "pelvis":
        dz = errors[name]["position_vector"][start:end + 1, 2]
        what = "crouch depth" if dz.min() < -0.5 * TOLERANCES[kind] else "pelvis height"
    elif kind == "foot":
        what = "kick/step height" if "foot" else what
    return f"{what} given up: {name} off by up to {100 * err:.0f} cm"


def _faults(robot, targets, result, errors, rate):
    gap = int(round(MERGE_GAP_S * rate))
    faults: list[Fault] = []
    for mask_all, kind, label in ((result.band_active, "angle", "beyond its band"),
                                  (result.speed_active, "speed", "faster than its bound")):
        for j, joint in enumerate(robot.joint_names):
            for s, e in _merged_runs(mask_all[:, j], gap):
                name, tkind, err = _worst_task(errors, s, e)
                if kind == "angle":
                    value = 1.0
                    bound = float(max(robot.safe_upper[j] - robot.centre[j],
                                      robot.centre[j] - robot.safe_lower[j]) / robot.half_range[j])
                    value = bound
                else:
                    bound = float(robot.safe_velocity[j] / robot.velocity_limit[j])
                    value = bound
                t = f"{s / rate:.2f} s" if s == e else f"{s / rate:.2f}-{e / rate:.2f} s"
                faults.append(Fault(
                    kind=kind, start_frame=s, end_frame=e, subject=joint, value=value,
                    bound=bound, fixed=True,
                    note=f"at {t} the capture would need {joint} {label}: held at the "
                         f"bound; {_describe(tkind, name, err, errors, s, e)}"))
    for name, entry in errors.items():
        tol = TOLERANCES[entry["kind"]]
        if "position" not in entry:
            continue
        for s, e in _merged_runs(entry["position"] > tol, gap):
            err = float(entry["position"][s:e + 1].max())
            joints = sorted({robot.joint_names[j] for j in np.flatnonzero(
                (result.band_active[s:e + 1] | result.speed_active[s:e + 1]).any(axis=0))})
            why = (f"bounds active on {', '.join(joints[:4])}" + (" ..." if len(joints) > 4 else "")
                   ) if joints else "out of reach or traded against the feet"
            faults.append(Fault(
                kind="tracking", start_frame=s, end_frame=e, subject=entry["frame"], value=err,
                bound=tol, fixed=True,
                note=f"{WHAT[entry['kind']]} of {name} off by up to {100 * err:.0f} cm from "
                     f"{s / rate:.2f} to {e / rate:.2f} s ({why})"))
    floor_runs = _merged_runs(result.floor_active, gap)
    for s, e in floor_runs:
        faults.append(Fault(kind="floor", start_frame=s, end_frame=e, subject="soles", value=0.0,
                            bound=0.0, fixed=True,
                            note="a sole corner reached the floor; held at z = 0"))
    late = getattr(result, "late_landing", None)
    if late is not None:
        for s, e in _merged_runs(late, gap):
            faults.append(Fault(
                kind="contact", start_frame=s, end_frame=e, subject="feet", value=0.0,
                bound=0.0, fixed=True,
                note=f"from {s / rate:.2f} to {e / rate:.2f} s the performer's foot was down "
                     f"before the robot's could get there: the robot's stance starts when its "
                     f"foot reaches the floor (landing timing given up)"))
    held = getattr(result, "held_flight", None)
    if held is not None and result.root is not None:
        for s, e in contacts.runs(held):
            root = int(result.root[s])
            side = targets.tasks[root].name.split("_")[0] if root >= 0 else "one"
            faults.append(Fault(
                kind="contact", start_frame=s, end_frame=e, subject=f"{side}_foot", value=0.0,
                bound=0.0, fixed=True,
                note=f"from {s / rate:.2f} to {e / rate:.2f} s neither of the performer's feet "
                     f"is down (a jump or a foot the robot could not bring down in time): the "
                     f"robot keeps its {side} foot on the floor (jump given up)"))
    unsettled = getattr(result, "unsettled", None)
    if unsettled is not None:
        for s, e in _merged_runs(unsettled, gap):
            faults.append(Fault(
                kind="contact", start_frame=s, end_frame=e, subject="feet", value=0.0,
                bound=0.0, fixed=False,
                note=f"from {s / rate:.2f} to {e / rate:.2f} s the solver could not settle the "
                     f"stance feet on their pins and the soles above the floor within its "
                     f"iterations: check the slip and floor figures there"))
    return sorted(faults, key=lambda f: (f.start_frame, f.kind, f.subject))


def _slide_faults(motion: RobotMotion, robot) -> list[Fault]:
    """Each run of frames where a sole flat within 5 mm of the floor moves faster than
    SLIDE_MPS (faults.sole_slide, as a check of the file sees it, whatever the
    capture's contacts say): a swing foot its leg could not lift in time under the speed
    bound drags along the floor (a walk's long, fast strides), or a stance foot slides.
    Listed unfixed: nothing in the retargeting repairs it."""
    from stylemotion.faults import sole_slides
    rate = motion.rate_hz
    faults = []
    for side, speed in sole_slides(motion, robot).items():
        for s, e in contacts.runs(speed > SLIDE_MPS):
            worst = float(speed[s:e + 1].max())
            faults.append(Fault(
                kind="slide", start_frame=s, end_frame=e, subject=f"{side}_foot", value=worst,
                bound=SLIDE_MPS, fixed=False,
                note=f"from {s / rate:.2f} to {e / rate:.2f} s the {side} sole moves at up "
                     f"to {worst:.2f} m/s flat on the floor (a foot the leg could not lift "
                     f"or hold in time)"))
    return faults


def retarget(capture, robot, progress=None, *, contact_settings: ContactSettings | None = None,
             solver_settings: SolverSettings | None = None) -> RobotMotion:
    """The capture on ``robot`` (a RobotModel): a RobotMotion at the capture's rate,
    joint columns in ``robot.joint_names`` order, with faults. ``progress(done, total)``
    is called as frames are solved; returning False cancels (stylemotion.errors.Cancelled)."""
    return retarget_with_details(capture, robot, progress, contact_settings=contact_settings,
                                 solver_settings=solver_settings)[0]


def retarget_with_details(capture, robot, progress=None, *,
                          contact_settings: ContactSettings | None = None,
                          solver_settings: SolverSettings | None = None
                          ) -> tuple[RobotMotion, Retargeting]:
    """``retarget`` and the targets, contacts and tracking errors behind it."""
    started = time.perf_counter()
    if contact_settings is None:    # thresholds for this performer's size
        contact_settings = ContactSettings().scaled(performer_scale(capture))
    targets = target_mod.build(capture, robot, contact_settings)
    result = ik.solve(robot, targets, solver_settings or SolverSettings(), progress=progress)
    base_pos = result.qfull[:, :3].copy()
    base_quat = np.column_stack([result.qfull[:, 6], result.qfull[:, 3:6]])
    base_quat /= np.linalg.norm(base_quat, axis=1, keepdims=True)
    motion = RobotMotion(rate_hz=float(capture.rate_hz), base_pos=base_pos, base_quat=base_quat,
                         joint_names=robot.joint_names, q=result.qfull[:, 7:].copy())
    errors = quality.tracking_errors(motion, robot, targets)
    motion.faults = sorted(_faults(robot, targets, result, errors, motion.rate_hz)
                           + _slide_faults(motion, robot),
                           key=lambda f: (f.start_frame, f.kind, f.subject))
    elapsed = time.perf_counter() - started
    retargeting = Retargeting(targets, result, errors, elapsed)
    motion.metadata.update({
        "robot": robot.name,
        "source": (capture.metadata or {}).get("source_path")
                  or (capture.metadata or {}).get("source"),
        "contacts": {side: [[int(s), int(e)] for s, e in contacts.runs(c)]
                     for side, c in retargeting.contacts.items()},
        "scale": {"leg": targets.leg_scale, "arm": targets.arm_scale},
        "measures": {k: v for k, v in targets.measures.items()},
        "elapsed_s": elapsed,
    })
    pelvis = next((t for t in targets.tasks if t.kind == "pelvis" and t.rot is not None), None)
    if pelvis is not None:
        # The base orientation the performer's pelvis asked for (the IK may trade it
        # away at the capture's tempo, e.g. flinging the body after a swing foot its
        # leg cannot follow): temporal scaling re-solves the legs at each tempo and
        # takes its waist orientation from here (temporal.choreography).
        placement = robot.model.frames[robot.frame_id(pelvis.frame)].placement.rotation
        motion.metadata["base_rot_target"] = pelvis.rot @ placement.T
    return motion, retargeting
