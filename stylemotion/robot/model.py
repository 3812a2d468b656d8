"""RobotModel: a humanoid on pinocchio (free-flyer root) built from robot.toml."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pinocchio as pin

from stylemotion import defaults
from stylemotion.errors import StylemotionError
from stylemotion.robot import capsules as capsule_mod
from stylemotion.robot.capsules import Capsule
from stylemotion.robot.config import load_config, package_dir, robot_data_dir

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED


def quat_wxyz_to_xyzw(quat):
    quat = np.asarray(quat, dtype=float)
    return np.concatenate([quat[..., 1:4], quat[..., :1]], axis=-1)


def quat_xyzw_to_wxyz(quat):
    quat = np.asarray(quat, dtype=float)
    return np.concatenate([quat[..., 3:4], quat[..., :3]], axis=-1)


def _safety_bounds(names, lower, upper, velocity, safety: dict):
    """The safety band of each joint: central ``angle_band`` of its range and
    ``speed_fraction`` of its velocity limit, with per-joint overrides."""
    band = float(safety.get("angle_band", defaults.ANGLE_BAND))
    fraction = float(safety.get("speed_fraction", defaults.SPEED_FRACTION))
    per_joint = safety.get("joints", {}) or {}
    unknown = sorted(set(per_joint) - set(names))
    if unknown:
        raise StylemotionError(f"safety overrides name unknown joints: {', '.join(unknown)}")
    safe_lower, safe_upper, safe_velocity = np.empty(len(names)), np.empty(len(names)), \
        np.empty(len(names))
    for k, name in enumerate(names):
        own = per_joint.get(name, {})
        b = float(own.get("angle_band", band))
        f = float(own.get("speed_fraction", fraction))
        if not (0.0 < b <= 1.0 and 0.0 < f <= 1.0):
            raise StylemotionError(
                f"safety bounds of {name} must be fractions in (0, 1], not band {b}, speed {f}")
        centre, half = 0.5 * (lower[k] + upper[k]), 0.5 * (upper[k] - lower[k])
        safe_lower[k] = max(lower[k], float(own.get("lower", centre - b * half)))
        safe_upper[k] = min(upper[k], float(own.get("upper", centre + b * half)))
        safe_velocity[k] = min(velocity[k], float(own.get("velocity", f * velocity[k])))
        if safe_lower[k] > safe_upper[k] or safe_velocity[k] <= 0:
            raise StylemotionError(f"the safety bounds of {name} leave no motion")
    return safe_lower, safe_upper, safe_velocity


class RobotModel:
    """A humanoid robot: pinocchio model and data, URDF limits, safety band, frames,
    sole rectangle, capsules. Configurations ``qfull`` are pinocchio vectors
    (base xyz, base quaternion x y z w, joints); use :meth:`configuration` to build one."""

    def __init__(self, config: dict, source: Path | None = None):
        self.config = config
        self.source = source
        self.name = str(config["robot"]["name"])
        self.display_name = str(config["robot"].get("display_name", self.name))
        self.urdf_path = robot_data_dir() / config["robot"]["urdf"]
        if not self.urdf_path.is_file():
            raise StylemotionError(
                f"[robot] urdf: {self.urdf_path} is not a file (a relative path starts "
                "from example-robot-data's robots folder)", path=self.source)
        try:
            self.model = pin.buildModelFromUrdf(str(self.urdf_path), pin.JointModelFreeFlyer())
        except (ValueError, RuntimeError) as error:
            reason = str(error).strip().splitlines()[0] if str(error).strip() else "unreadable"
            raise StylemotionError(f"[robot] urdf: {self.urdf_path} is not a URDF pinocchio "
                                   f"can read ({reason})", path=self.source) from None
        self._add_extra_frames(config.get("extra_frames", []))
        self.data = self.model.createData()
        model = self.model
        if model.nq != model.nv + 1 or any(model.joints[j].nq != 1
                                           for j in range(2, model.njoints)):
            raise StylemotionError("only robots with one-axis joints are supported",
                                   path=self.urdf_path)
        self.joint_names: tuple[str, ...] = tuple(model.names[2:])
        self.n_joints = len(self.joint_names)
        self.lower = np.array(model.lowerPositionLimit[7:], dtype=float)
        self.upper = np.array(model.upperPositionLimit[7:], dtype=float)
        self.velocity_limit = np.array(model.velocityLimit[6:], dtype=float)
        self.centre = 0.5 * (self.lower + self.upper)
        self.half_range = 0.5 * (self.upper - self.lower)
        self.safe_lower, self.safe_upper, self.safe_velocity = _safety_bounds(
            self.joint_names, self.lower, self.upper, self.velocity_limit,
            config.get("safety", {}))
        self.root_link = str(config["robot"]["root_link"])
        root = next((f.name for f in model.frames
                     if f.parentJoint == 1 and f.type == pin.FrameType.BODY), None)
        if self.root_link != root:
            raise StylemotionError(f"[robot] root_link '{self.root_link}' is not the root link "
                                   f"of the URDF, which is '{root}'", path=self.source)
        self.frames: dict[str, str] = dict(config["frames"])
        for role, frame in self.frames.items():
            self._check_frame(frame, f"[frames] {role}")  # fails early on a misspelt frame
        sole = config["sole"]
        self.sole = {k: float(sole[k]) for k in ("x_min", "x_max", "y_min", "y_max")}
        self.sole_corners_local = np.array([
            [self.sole["x_min"], self.sole["y_min"], 0.0], [self.sole["x_max"], self.sole["y_min"], 0.0],
            [self.sole["x_max"], self.sole["y_max"], 0.0], [self.sole["x_min"], self.sole["y_max"], 0.0]])
        self.capsules: list[Capsule] = [capsule_mod.capsule_from_config(c)
                                        for c in config.get("capsules", [])]
        for capsule in self.capsules:
            self._check_frame(capsule.link, f"[[capsules]] {capsule.name} link")
        self._capsules_by_name = {c.name: c for c in self.capsules}
        # the retargeting's frames, misspelt, failed only once a capture was retargeted
        rcfg = config.get("retarget", {})
        for key in ("leg_chain", "arm_chain"):
            for frame in rcfg.get(key, []):
                self._check_frame(frame, f"[retarget] {key}")
        for target in rcfg.get("targets", []):
            self._check_frame(target["frame"], f"[[retarget.targets]] {target['joint']} frame")
        self.default_q = self._default_posture(config.get("default_posture", {}))
        self.standing_base_height = self._standing_height()

    # ----------------------------------------------------------------- building
    def _add_extra_frames(self, entries):
        for entry in entries:
            parent = self.model.getFrameId(entry["parent"])
            if parent >= len(self.model.frames):
                raise StylemotionError(f"[[extra_frames]] {entry['name']} parent: robot "
                                       f"{self.name} has no frame '{entry['parent']}'",
                                       path=self.source)
            pf = self.model.frames[parent]
            local = pin.SE3(pin.rpy.rpyToMatrix(*[float(v) for v in entry.get("rpy", [0, 0, 0])]),
                            np.asarray(entry.get("xyz", [0, 0, 0]), dtype=float))
            self.model.addFrame(pin.Frame(str(entry["name"]), pf.parentJoint, parent,
                                          pf.placement * local, pin.FrameType.OP_FRAME))

    def _default_posture(self, posture: dict) -> np.ndarray:
        unknown = sorted(set(posture) - set(self.joint_names))
        if unknown:
            raise StylemotionError(f"default_posture names unknown joints: {', '.join(unknown)}",
                                   path=self.source)
        q = np.array([float(posture.get(n, 0.0)) for n in self.joint_names])
        # a figure outside the URDF range is a wrong unit or joint, not a pose to clip
        # to the band (60 rad for a knee was taken as its band edge)
        out = np.flatnonzero((q < self.lower - 1e-9) | (q > self.upper + 1e-9))
        out = [k for k in out if self.joint_names[k] in posture]
        if out:
            k = out[0]
            raise StylemotionError(
                f"[default_posture] {self.joint_names[k]} = {q[k]:g} rad is outside its URDF "
                f"range [{self.lower[k]:.4g}, {self.upper[k]:.4g}] rad", path=self.source)
        return np.clip(q, self.safe_lower, self.safe_upper)

    def _standing_height(self) -> float:
        qfull = self.configuration(np.zeros(3), np.array([1.0, 0, 0, 0]), self.default_q)
        self.kinematics(qfull)
        corners = np.vstack([self.sole_corners(None, side) for side in ("left", "right")])
        return float(-corners[:, 2].min())

    # ----------------------------------------------------------------- frames
    def _check_frame(self, name: str, key: str) -> None:
        if self.model.getFrameId(name) >= len(self.model.frames):
            raise StylemotionError(f"{key}: robot {self.name} has no frame '{name}'",
                                   path=self.source)

    def frame_id(self, name: str) -> int:
        fid = self.model.getFrameId(name)
        if fid >= len(self.model.frames):
            raise StylemotionError(f"robot {self.name} has no frame '{name}'", path=self.source)
        return fid

    def role_frame(self, role: str) -> str:
        """The frame playing ``role`` ("left_foot", "chest", ...) from [frames]."""
        try:
            return self.frames[role]
        except KeyError:
            raise StylemotionError(f"robot {self.name} names no '{role}' frame in [frames]",
                                   path=self.source) from None

    def configuration(self, base_pos, base_quat_wxyz, q) -> np.ndarray:
        """The pinocchio configuration (nq,) for a base pose and joint angles."""
        quat = np.asarray(base_quat_wxyz, dtype=float)
        quat = quat / np.linalg.norm(quat)
        return np.concatenate([np.asarray(base_pos, dtype=float), quat[1:4], quat[:1],
                               np.asarray(q, dtype=float)])

    def split(self, qfull) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(base_pos, base_quat_wxyz, q) of a pinocchio configuration."""
        qfull = np.asarray(qfull)
        return qfull[:3].copy(), quat_xyzw_to_wxyz(qfull[3:7]), qfull[7:].copy()

    def default_configuration(self, x: float = 0.0, y: float = 0.0, yaw: float = 0.0):
        """Standing in the default posture with both soles on the floor."""
        half = 0.5 * yaw
        return self.configuration([x, y, self.standing_base_height],
                                  [np.cos(half), 0.0, 0.0, np.sin(half)], self.default_q)

    def kinematics(self, qfull) -> None:
        """Forward kinematics and frame placements of ``qfull`` into ``self.data``."""
        pin.framesForwardKinematics(self.model, self.data, np.asarray(qfull, dtype=float))

    def frame_pose(self, qfull, frame_name: str) -> tuple[np.ndarray, np.ndarray]:
        """World (position (3,), rotation (3,3)) of a frame; ``qfull=None`` reuses the
        last :meth:`kinematics`."""
        if qfull is not None:
            self.kinematics(qfull)
        placement = self.data.oMf[self.frame_id(frame_name)]
        return placement.translation.copy(), placement.rotation.copy()

    def frame_jacobian(self, qfull, frame_name: str) -> np.ndarray:
        """(6, nv) Jacobian of a frame in LOCAL_WORLD_ALIGNED (linear rows first)."""
        qfull = np.asarray(qfull, dtype=float)
        pin.computeJointJacobians(self.model, self.data, qfull)
        pin.updateFramePlacements(self.model, self.data)
        return pin.getFrameJacobian(self.model, self.data, self.frame_id(frame_name), LWA)

    def com(self, qfull) -> np.ndarray:
        return np.array(pin.centerOfMass(self.model, self.data, np.asarray(qfull, dtype=float)))

    def mass(self) -> float:
        return float(pin.computeTotalMass(self.model))

    def sole_corners(self, qfull, side: str) -> np.ndarray:
        """(4, 3) world corners of the ``side`` ("left"/"right") sole rectangle."""
        pos, rot = self.frame_pose(qfull, self.role_frame(f"{side}_foot"))
        return self.sole_corners_local @ rot.T + pos

    # ----------------------------------------------------------------- capsules
    def capsule(self, name: str) -> Capsule:
        try:
            return self._capsules_by_name[name]
        except KeyError:
            raise StylemotionError(f"robot {self.name} has no capsule '{name}' (it has "
                                   f"{', '.join(self._capsules_by_name)})") from None

    def capsule_segment(self, qfull, name: str) -> tuple[np.ndarray, np.ndarray]:
        capsule = self.capsule(name)
        return capsule.segment_world(*self.frame_pose(qfull, capsule.link))

    def capsule_distance(self, qfull, name_a: str, name_b: str) -> float:
        """Signed distance (python-fcl): > 0 apart, <= 0 overlapping."""
        if qfull is not None:
            self.kinematics(qfull)
        ca, cb = self.capsule(name_a), self.capsule(name_b)
        pa, qa = self.capsule_segment(None, name_a)
        pb, qb = self.capsule_segment(None, name_b)
        return capsule_mod.distance(ca.radius, pa, qa, cb.radius, pb, qb)

    # ----------------------------------------------------------------- motions
    def motion_configurations(self, motion):
        """Yield the pinocchio configuration of every frame of a RobotMotion."""
        columns = [motion.joint_names.index(n) for n in self.joint_names]
        q = motion.q[:, columns]
        for k in range(motion.n_frames):
            yield self.configuration(motion.base_pos[k], motion.base_quat[k], q[k])

    def motion_frames(self, motion, frames: list[str]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """World positions (F,3) and rotations (F,3,3) of frames over a RobotMotion."""
        ids = [self.frame_id(f) for f in frames]
        pos = np.empty((len(frames), motion.n_frames, 3))
        rot = np.empty((len(frames), motion.n_frames, 3, 3))
        for k, qfull in enumerate(self.motion_configurations(motion)):
            self.kinematics(qfull)
            for i, fid in enumerate(ids):
                pos[i, k] = self.data.oMf[fid].translation
                rot[i, k] = self.data.oMf[fid].rotation
        return {f: (pos[i], rot[i]) for i, f in enumerate(frames)}

    def check_joint_names(self, names) -> None:
        if tuple(names) != self.joint_names:
            missing = [n for n in self.joint_names if n not in set(names)]
            unknown = [n for n in names if n not in set(self.joint_names)]
            what = ([f"missing {', '.join(missing[:5])}"
                     + (f" and {len(missing) - 5} more" if len(missing) > 5 else "")]
                    if missing else [])
            what += [f"not joints of {self.name}: {', '.join(unknown[:5])}"] if unknown else []
            raise StylemotionError(
                f"the motion's joints do not match robot {self.name} ("
                + ("; ".join(what) if what else "another order: RobotModel.in_joint_order "
                   "reorders by name") + ")")

    def in_joint_order(self, motion):
        """``motion`` with its joint columns in this robot's order (the CSV names every
        column, so a file from a tool that orders joints otherwise reads as it means);
        StylemotionError naming any joint missing or unknown."""
        if tuple(motion.joint_names) == self.joint_names:
            return motion
        if sorted(motion.joint_names) != sorted(self.joint_names):
            self.check_joint_names(motion.joint_names)
        order = [motion.joint_names.index(n) for n in self.joint_names]
        return dataclasses.replace(motion, joint_names=self.joint_names,
                                   q=motion.q[:, order], faults=list(motion.faults),
                                   metadata=dict(motion.metadata))

    def check_joint_range(self, motion, tolerance_rad: float = 1e-3) -> None:
        """StylemotionError naming the first joint a motion (in this robot's joint order)
        takes outside its URDF range: such a file was made for another robot or another
        convention (degrees, an offset zero); simulated, the robot fell in its first
        frame, rendered, it showed a pose the robot cannot take."""
        q = np.asarray(motion.q, float)
        over = (q < self.lower - tolerance_rad) | (q > self.upper + tolerance_rad)
        if not over.any():
            return
        frame, col = (int(v) for v in np.argwhere(over)[0])
        cols = np.flatnonzero(over.any(axis=0))
        others = f" ({len(cols) - 1} other joint(s) too)" if len(cols) > 1 else ""
        raise StylemotionError(
            f"{self.joint_names[col]} is at {q[frame, col]:.4g} rad at {frame / motion.rate_hz:.3f} s "
            f"(frame {frame}), outside its URDF range [{self.lower[col]:.4g}, "
            f"{self.upper[col]:.4g}] rad of robot {self.name}{others}: is the file for this "
            "robot, in radians?")

    def __repr__(self) -> str:
        return f"RobotModel({self.name!r}, {self.n_joints} joints, {self.urdf_path.name})"


def load_robot(name_or_path, overrides: dict | None = None) -> RobotModel:
    """A RobotModel from a robot name ("talos", "g1") or a path to a robot.toml;
    ``overrides`` (same layout as robot.toml, e.g. {"safety": {"angle_band": 0.7}})
    is merged over the file (the project's settings)."""
    config, path = load_config(name_or_path, overrides)
    return RobotModel(config, source=path)


__all__ = ["RobotModel", "load_robot", "package_dir", "robot_data_dir"]
