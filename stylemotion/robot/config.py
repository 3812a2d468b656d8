"""Robot descriptions: robots/<name>/robot.toml, merged with per-project overrides."""
from __future__ import annotations

import copy
import importlib.metadata
import math
import tomllib
from pathlib import Path

from stylemotion.errors import StylemotionError
# the one rule for "a path, not a robot's name" (projects keep such paths relative)
from stylemotion.project import is_robot_path

# robots/ sits at the project's top level, beside the package.
ROBOTS_DIR = Path(__file__).resolve().parents[2] / "robots"


def package_dir() -> Path:
    """The ``share`` folder holding example-robot-data (the root of package:// URIs)."""
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError as error:
        raise StylemotionError(
            "the example-robot-data package is not installed: install the project's "
            "dependencies (pip install -e .)") from error
    share = Path(str(dist.locate_file("cmeel.prefix/share")))
    if not (share / "example-robot-data" / "robots").is_dir():
        raise StylemotionError(
            f"example-robot-data is installed but its robots folder is missing under {share}")
    return share


def robot_data_dir() -> Path:
    """.../share/example-robot-data/robots: the folder URDF paths in robot.toml start from."""
    return package_dir() / "example-robot-data" / "robots"


def available_robots() -> list[str]:
    if not ROBOTS_DIR.is_dir():
        return []
    return sorted(p.parent.name for p in ROBOTS_DIR.glob("*/robot.toml"))


def deep_merge(base: dict, extra: dict | None) -> dict:
    """``base`` with ``extra`` laid over it, tables merged key by key (lists replaced)."""
    out = copy.deepcopy(base)
    for key, value in (extra or {}).items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = deep_merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def resolve_robot_toml(name_or_path) -> Path:
    """robot.toml of a built-in robot's name, a robot.toml path or a folder holding one."""
    text = str(name_or_path)
    # A bare built-in name wins over a folder of that name in the working directory
    # (batch itself writes OUT/<project>/talos/); "./talos" still means the folder.
    builtin = ROBOTS_DIR / text.lower() / "robot.toml"
    if text and not is_robot_path(text) and text not in (".", "..") and builtin.is_file():
        return builtin
    candidate = Path(text)
    if is_robot_path(text) or candidate.is_dir() or candidate.is_file():
        path = candidate / "robot.toml" if candidate.is_dir() else candidate
        if not path.is_file():
            raise StylemotionError("no robot description (robot.toml) here", path=path)
        return path
    known = ", ".join(available_robots()) or "(none installed)"
    raise StylemotionError(f"unknown robot '{text}': the known robots are {known}")


def load_config(name_or_path, overrides: dict | None = None) -> tuple[dict, Path]:
    """The parsed robot.toml with ``overrides`` (same layout as the toml) merged in."""
    path = resolve_robot_toml(name_or_path)
    try:
        with open(path, "rb") as handle:
            config = tomllib.load(handle)
    except tomllib.TOMLDecodeError as error:
        raise StylemotionError(f"robot.toml is not valid TOML: {error}", path=path) from error
    except (OSError, UnicodeDecodeError) as error:
        raise StylemotionError(f"cannot read the robot description ({error})",
                               path=path) from None
    check_config(config, path)      # the file as written: its errors name it
    if overrides:
        config = deep_merge(config, overrides)
        check_config(config, path, where="with the project's overrides")
    return config, path


# ----------------------------------------------------------------------------- checks
# Optional figures of robot.toml, read with float()/bool() where they are used (IK,
# temporal scaling, physics): checked here so a wrong one is said at load, not as a
# traceback minutes later. "min0": a number >= 0, "positive": > 0, "fraction": (0, 1].
_OPTIONAL = {
    "robot": {"height_m": "positive"},
    "safety": {"angle_band": "fraction", "speed_fraction": "fraction"},
    "retarget": {"swing_weight_factor": "min0", "posture_weight": "min0", "damping": "min0",
                 "arm_reference_weight": "min0", "stance_weight_factor": "positive",
                 "min_stance_width_m": "min0", "bound_rooted_base": "bool"},
    "temporal": {"upper_accel_limit": "min0", "effort_fraction": "min0",
                 "max_pelvis_tilt_rad": "positive", "step_height_m": "min0",
                 "zmp_plan_margin_m": "min0", "zmp_inner_point": "bool",
                 "ease_for_reach": "bool", "stride_for_reach": "bool"},
}
# ([sim] is checked where the physics scene reads it, stylemotion.sim.scene._servo_settings.)
_JOINT_BOUNDS = {"angle_band": "fraction", "speed_fraction": "fraction", "lower": "any",
                 "upper": "any", "velocity": "positive"}


class _Checker:
    def __init__(self, path, where):
        self.path, self.where = path, where

    def fail(self, key: str, what: str):
        raise StylemotionError(f"{key} {what}", path=self.path, where=self.where)

    def table(self, value, key: str, required: bool = False) -> dict:
        if value is None and not required:
            return {}
        if not isinstance(value, dict):
            self.fail(key, "is missing" if value is None else
                      f"must be a table ({key}), not {value!r}")
        return value

    def tables(self, value, key: str) -> list:
        """An array of tables ([[key]])."""
        if value is None:
            return []
        if not isinstance(value, list) or not all(isinstance(v, dict) for v in value):
            self.fail(key, f"must be an array of tables ([[{key.strip('[]')}]]), not {value!r}")
        return value

    def text(self, value, key: str) -> str:
        if not isinstance(value, str) or not value.strip():
            self.fail(key, "is missing" if value is None else
                      f"must be a string (in quotes), not {value!r}")
        return value

    def number(self, value, key: str, kind: str = "any") -> float:
        if kind == "bool":
            if not isinstance(value, bool):
                self.fail(key, f"must be true or false, not {value!r}")
            return float(value)
        # TOML's true/false are ints to Python; nan and inf are valid TOML floats
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value):
            self.fail(key, "is missing" if value is None else
                      f"must be a number, not {value!r}")
        if kind == "min0" and value < 0:
            self.fail(key, f"must be 0 or more, not {value!r}")
        if kind == "positive" and value <= 0:
            self.fail(key, f"must be above 0, not {value!r}")
        if kind == "fraction" and not 0 < value <= 1:
            self.fail(key, f"must be a fraction in (0, 1], not {value!r}")
        return float(value)

    def vector(self, value, key: str, kind: str = "any") -> None:
        if not isinstance(value, list) or len(value) != 3:
            self.fail(key, f"must be three numbers [x, y, z], not {value!r}")
        for v in value:
            self.number(v, key, kind)


def check_config(config: dict, path=None, where: str | None = None) -> None:
    """StylemotionError naming the table and key of the first wrong entry of a parsed
    robot.toml: a missing table or key, a wrong type, an impossible figure. Names the
    config uses (frames, joints, links) are checked against the URDF by RobotModel."""
    c = _Checker(path, where)
    for section in ("robot", "frames", "sole", "safety", "retarget"):
        if section not in config:
            c.fail("robot.toml", f"has no [{section}] section")
    robot = c.table(config["robot"], "[robot]", True)
    for key in ("name", "urdf", "root_link"):
        if key not in robot:
            c.fail("robot.toml", f"[robot] has no '{key}'")
        c.text(robot[key], f"[robot] {key}")
    if "display_name" in robot:
        c.text(robot["display_name"], "[robot] display_name")
    for section, keys in _OPTIONAL.items():
        table = c.table(config.get(section), f"[{section}]")
        for key, kind in keys.items():
            if key in table:
                c.number(table[key], f"[{section}] {key}", kind)
    for role, frame in c.table(config["frames"], "[frames]", True).items():
        c.text(frame, f"[frames] {role}")
    sole = c.table(config["sole"], "[sole]", True)
    for key in ("x_min", "x_max", "y_min", "y_max"):
        c.number(sole.get(key), f"[sole] {key}")
    for axis in "xy":
        # an empty or inside-out rectangle crashed MuJoCo's sole boxes in render
        if not sole[f"{axis}_min"] < sole[f"{axis}_max"]:
            c.fail(f"[sole] {axis}_min", f"({sole[f'{axis}_min']}) must be below {axis}_max "
                   f"({sole[f'{axis}_max']}): the sole rectangle in the foot frame, metres")
    safety = c.table(config["safety"], "[safety]", True)
    for joint, bounds in c.table(safety.get("joints"), "[safety.joints]").items():
        for key, value in c.table(bounds, f"[safety.joints.{joint}]", True).items():
            if key not in _JOINT_BOUNDS:
                c.fail(f"[safety.joints.{joint}] {key}",
                       f"is not a joint bound (use {', '.join(_JOINT_BOUNDS)})")
            c.number(value, f"[safety.joints.{joint}] {key}", _JOINT_BOUNDS[key])
    for joint, value in c.table(config.get("default_posture"), "[default_posture]").items():
        c.number(value, f"[default_posture] {joint}")
    for k, entry in enumerate(c.tables(config.get("extra_frames"), "[[extra_frames]]")):
        name = c.text(entry.get("name"), f"[[extra_frames]] #{k + 1} name")
        c.text(entry.get("parent"), f"[[extra_frames]] {name} parent")
        for key in ("xyz", "rpy"):
            if key in entry:
                c.vector(entry[key], f"[[extra_frames]] {name} {key}")
    retarget = c.table(config["retarget"], "[retarget]", True)
    for key in ("leg_chain", "arm_chain"):
        chain = retarget.get(key)
        if not isinstance(chain, list) or len(chain) < 2:
            c.fail(f"[retarget] {key}", "is missing" if chain is None else
                   f"must list two frames or more, not {chain!r}")
        for frame in chain:
            c.text(frame, f"[retarget] {key}")
    targets = c.tables(retarget.get("targets"), "[[retarget.targets]]")
    if not targets:
        # a file cut off here loaded and failed deep inside the IK (IndexError)
        c.fail("robot.toml", "has no [[retarget.targets]]: the retargeting needs one per "
               "body part it follows (is the file complete?)")
    from stylemotion.retarget.targets import KINDS
    from stylemotion.skeleton import COMMON_JOINTS
    for k, entry in enumerate(targets):
        joint = c.text(entry.get("joint"), f"[[retarget.targets]] #{k + 1} joint")
        if joint not in COMMON_JOINTS:
            # else "the capture has no track for ..." blamed the capture
            c.fail(f"[[retarget.targets]] #{k + 1} joint",
                   f"'{joint}' is not a joint of the common skeleton "
                   f"({', '.join(COMMON_JOINTS)})")
        for key in ("frame", "kind"):
            c.text(entry.get(key), f"[[retarget.targets]] {joint} {key}")
        if entry["kind"] not in KINDS:
            c.fail(f"[[retarget.targets]] {joint} kind",
                   f"must be one of {', '.join(KINDS)}, not {entry['kind']!r}")
        weight = entry.get("position_weight", 0.0)
        key = f"[[retarget.targets]] {joint} position_weight"
        if isinstance(weight, list):
            c.vector(weight, key, "min0")
        elif isinstance(weight, bool) or not isinstance(weight, (int, float)):
            c.fail(key, f"must be a number or [x, y, z], not {weight!r}")
        else:
            c.number(weight, key, "min0")
        c.number(entry.get("orientation_weight", 0.0),
                 f"[[retarget.targets]] {joint} orientation_weight", "min0")
    for k, entry in enumerate(c.tables(config.get("capsules"), "[[capsules]]")):
        name = c.text(entry.get("name"), f"[[capsules]] #{k + 1} name")
        c.text(entry.get("link"), f"[[capsules]] {name} link")
        c.number(entry.get("radius"), f"[[capsules]] {name} radius", "positive")
        for key in ("a", "b"):
            c.vector(entry.get(key), f"[[capsules]] {name} {key}")
