"""The fault inspector (Fig. 3.24): each physical bound is one limit object that finds
its own faults in a RobotMotion; the inspector runs them.

Limits: stylemotion.robot.limits.AngleLimit and SpeedLimit (joint band and speed
bound), CollisionLimit below (the seven leg capsule pairs of §D), FloorLimit (no
sole below the floor), and
stylemotion.balance.ZmpLimit (ZMP inside the support polygon). The temporal scaling
(stylemotion.temporal.scaling) loops reconstruct -> IK -> ``inspect`` -> refine.
"""
from __future__ import annotations

import numpy as np

from stylemotion import defaults
from stylemotion.motion import Fault, RobotMotion
from stylemotion.robot.limits import AngleLimit, SpeedLimit


def _runs(mask):
    padded = np.concatenate([[False], np.asarray(mask, bool), [False]])
    edges = np.flatnonzero(padded[1:] != padded[:-1])
    return list(zip(edges[::2], edges[1::2]))


class CollisionLimit:
    """No leg capsule pair of §D closer than ``clearance_m`` (0: touching is the limit).

    Distances of all frames come from the batched segment distance (exact for
    capsules); the closest frame of each fault is confirmed with python-fcl through
    RobotModel.capsule_distance, which is the figure reported."""

    kind = "collision"

    def __init__(self, clearance_m: float = 0.0):
        self.clearance_m = clearance_m
        self._cache = {}

    def _tools(self, robot):
        key = id(robot)
        if key not in self._cache:
            from stylemotion.temporal.kinematics import BatchKinematics, LegCapsules
            kin = BatchKinematics(robot)
            self._cache[key] = (kin, LegCapsules(robot, kin))
        return self._cache[key]

    def distances(self, motion: RobotMotion, robot) -> tuple[np.ndarray, list]:
        """(F, P) pair distances and the pair names."""
        from stylemotion.temporal.kinematics import quat_to_matrix
        kin, caps = self._tools(robot)
        robot.check_joint_names(motion.joint_names)
        R, p = kin.joint_poses(motion.base_pos, quat_to_matrix(motion.base_quat), motion.q,
                               joints=caps.joints)
        return caps.distances(R, p), caps.pairs

    def min_distance(self, motion: RobotMotion, robot) -> float:
        """The smallest pair distance over the motion, confirmed by python-fcl."""
        d, pairs = self.distances(motion, robot)
        f, k = np.unravel_index(np.argmin(d), d.shape)
        qfull = robot.configuration(motion.base_pos[f], motion.base_quat[f], motion.q[f])
        return float(robot.capsule_distance(qfull, *pairs[k]))

    def find_faults(self, motion: RobotMotion, robot, distances=None) -> list[Fault]:
        if distances is None:
            d, pairs = self.distances(motion, robot)
        else:
            d, pairs = distances
        faults = []
        for k, (a, b) in enumerate(pairs):
            for start, end in _runs(d[:, k] < self.clearance_m):
                f = start + int(np.argmin(d[start:end, k]))
                qfull = robot.configuration(motion.base_pos[f], motion.base_quat[f], motion.q[f])
                value = float(robot.capsule_distance(qfull, a, b))
                faults.append(Fault(kind="collision", start_frame=int(start),
                                    end_frame=int(end - 1), subject=f"{a}/{b}",
                                    value=value, bound=self.clearance_m, fixed=False,
                                    note=f"{a} and {b} {abs(value) * 100:.1f} cm "
                                         f"{'apart' if value > 0 else 'inside each other'} "
                                         f"at {f / motion.rate_hz:.2f} s"))
        return faults


def lowest_sole_corner(robot, Rf, pf) -> np.ndarray:
    """(F,) the height of a foot's lowest sole corner, from its frame's poses
    Rf (F, 3, 3), pf (F, 3)."""
    return (pf[:, 2, None] + Rf[:, 2] @ robot.sole_corners_local.T).min(axis=1)


def sole_slide(robot, Rf, pf, rate_hz: float,
               on_floor_m: float = defaults.SOLE_ON_FLOOR_M) -> np.ndarray:
    """(F,) how fast a sole slides on the floor, as a check of the file alone sees it:
    its fastest corner's horizontal speed from one frame to the next where every corner
    is within ``on_floor_m`` of the floor in both (the sole stands, whatever the plan
    says); 0 elsewhere. Poses Rf (F, 3, 3), pf (F, 3) of the foot frame."""
    corners = pf[:, None] + np.einsum("fij,cj->fci", Rf, robot.sole_corners_local)
    flat = np.abs(corners[..., 2]).max(axis=1) <= on_floor_m
    speed = np.linalg.norm(np.diff(corners[..., :2], axis=0), axis=2).max(axis=1) * rate_hz
    out = np.zeros(len(pf))
    both = flat[:-1] & flat[1:]
    out[1:][both] = speed[both]
    return out


def foot_poses(kin, robot, motion: RobotMotion) -> dict:
    """{"left" | "right": (Rf (F, 3, 3), pf (F, 3))} of the foot frames over the motion
    (``kin`` a temporal.kinematics.BatchKinematics of the robot)."""
    from stylemotion.temporal.kinematics import quat_to_matrix
    robot.check_joint_names(motion.joint_names)
    frames = {side: robot.role_frame(f"{side}_foot") for side in ("left", "right")}
    R, p = kin.joint_poses(motion.base_pos, quat_to_matrix(motion.base_quat), motion.q,
                           joints=[kin.frame(f)[0] for f in frames.values()])
    return {side: kin.frame_poses(R, p, frame) for side, frame in frames.items()}


_KINEMATICS: dict = {}


def batch_kinematics(robot):
    """The robot's temporal.kinematics.BatchKinematics, built once per robot model."""
    from stylemotion.temporal.kinematics import BatchKinematics
    kin = _KINEMATICS.get(id(robot))
    if kin is None or kin.robot is not robot:
        kin = _KINEMATICS[id(robot)] = BatchKinematics(robot)
    return kin


def sole_slides(motion: RobotMotion, robot,
                on_floor_m: float = defaults.SOLE_ON_FLOOR_M) -> dict[str, np.ndarray]:
    """{"left" | "right": (F,) sole_slide} over a motion, by batched kinematics."""
    return {side: sole_slide(robot, Rf, pf, motion.rate_hz, on_floor_m)
            for side, (Rf, pf) in foot_poses(batch_kinematics(robot), robot, motion).items()}


class FloorLimit:
    """No point of a sole more than ``tolerance_m`` below the floor (z = 0): a leg that
    cannot place its foot (an ankle at its band, a foot beyond reach) must not push it
    into the ground, which a real robot answers by tipping over. 5 mm, the retargeting
    issue's figure. Sole corners from the foot frames (robot.toml's sole rectangle)."""

    kind = "floor"

    def __init__(self, tolerance_m: float = defaults.FLOOR_TOLERANCE_M):
        self.tolerance_m = tolerance_m
        self._cache = {}

    def sole_heights(self, motion: RobotMotion, robot) -> np.ndarray:
        """(F, 2) the lowest sole corner of the left and right foot, metres above z = 0."""
        from stylemotion.temporal.kinematics import BatchKinematics
        key = id(robot)
        if key not in self._cache:
            self._cache[key] = BatchKinematics(robot)
        poses = foot_poses(self._cache[key], robot, motion)
        return np.column_stack([lowest_sole_corner(robot, *poses[side])
                                for side in ("left", "right")])

    def find_faults(self, motion: RobotMotion, robot, heights=None) -> list[Fault]:
        if heights is None:
            heights = self.sole_heights(motion, robot)
        faults = []
        for k, side in enumerate(("left", "right")):
            for start, end in _runs(heights[:, k] < -self.tolerance_m):
                f = start + int(np.argmin(heights[start:end, k]))
                value = float(heights[f, k])
                faults.append(Fault(kind="floor", start_frame=int(start), end_frame=int(end - 1),
                                    subject=f"{side} foot", value=value,
                                    bound=-self.tolerance_m, fixed=False,
                                    note=f"the {side} sole {abs(value) * 100:.1f} cm below the "
                                         f"floor at {f / motion.rate_hz:.2f} s (the leg cannot "
                                         "place the foot there)"))
        return faults


def default_limits():
    from stylemotion.balance import ZmpLimit
    return [AngleLimit(), SpeedLimit(), CollisionLimit(), ZmpLimit(), FloorLimit()]


def inspect(motion: RobotMotion, robot, limits=None) -> list[Fault]:
    """Every fault of every limit, sorted by time."""
    faults = []
    for limit in limits if limits is not None else default_limits():
        faults.extend(limit.find_faults(motion, robot))
    return sorted(faults, key=lambda f: (f.start_frame, f.kind, f.subject))


__all__ = ["AngleLimit", "SpeedLimit", "CollisionLimit", "FloorLimit", "default_limits", "inspect",
           "defaults"]
