"""Robot descriptions: robots/<name>/robot.toml, merged with per-project overrides."""
from __future__ import annotations

import copy
import importlib.metadata
import os
import tomllib
from pathlib import Path

from stylemotion.errors import StylemotionError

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


def _looks_like_path(text: str) -> bool:
    """A folder separator or a .toml suffix makes a robot argument a path."""
    return any(sep in text for sep in ("/", "\\", os.sep)) or text.lower().endswith(".toml")


def resolve_robot_toml(name_or_path) -> Path:
    """robot.toml of a built-in robot's name, a robot.toml path or a folder holding one."""
    text = str(name_or_path)
    # A bare built-in name wins over a folder of that name in the working directory
    # (batch itself writes OUT/<project>/talos/); "./talos" still means the folder.
    builtin = ROBOTS_DIR / text.lower() / "robot.toml"
    if text and not _looks_like_path(text) and text not in (".", "..") and builtin.is_file():
        return builtin
    candidate = Path(text)
    if _looks_like_path(text) or candidate.is_dir() or candidate.is_file():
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
    config = deep_merge(config, overrides)
    for section in ("robot", "frames", "sole", "safety"):
        if section not in config:
            raise StylemotionError(f"robot.toml has no [{section}] section", path=path)
    for key in ("name", "urdf", "root_link"):
        if key not in config["robot"]:
            raise StylemotionError(f"robot.toml [robot] has no '{key}'", path=path)
    return config, path
