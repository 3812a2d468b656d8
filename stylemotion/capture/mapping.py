"""Which source joint (BVH) or markers (C3D) become which common joint.

Presets are TOML files in ``stylemotion/capture/presets``; a user mapping file has the
same form and overrides the preset. The preset is chosen by how much of the common
skeleton it explains with the names the file actually has.
"""
from __future__ import annotations

import functools
import tomllib
from importlib import resources
from pathlib import Path

from stylemotion.errors import StylemotionError
from stylemotion.skeleton import COMMON_JOINTS

END = "/end"   # suffix naming a joint's End Site in joint maps


def norm_name(name: str) -> str:
    """Name as matched: namespace prefix ("mixamorig:", "Subject:") dropped, case folded."""
    name = str(name).strip()
    base, end = (name[: -len(END)], END) if name.lower().endswith(END) else (name, "")
    if ":" in base:
        base = base.rsplit(":", 1)[1]
    return " ".join(base.split()).casefold() + end


def read_toml(path, *, what: str = "mapping file") -> dict:
    path = Path(path)
    try:
        with open(path, "rb") as handle:
            return tomllib.load(handle)
    except FileNotFoundError:
        raise StylemotionError(f"the {what} does not exist", path=path) from None
    except tomllib.TOMLDecodeError as error:
        raise StylemotionError(f"the {what} is not valid TOML: {error}", path=path) from None
    except (OSError, UnicodeDecodeError) as error:
        raise StylemotionError(f"cannot read the {what}: {error}", path=path) from None


@functools.lru_cache(maxsize=None)
def presets(prefix: str) -> tuple[dict, ...]:
    """All bundled presets whose file name starts with ``prefix`` ("bvh_" or "c3d_")."""
    out = []
    folder = resources.files("stylemotion.capture.presets")
    for entry in sorted(folder.iterdir(), key=lambda e: e.name):
        if entry.name.startswith(prefix) and entry.name.endswith(".toml"):
            data = tomllib.loads(entry.read_text(encoding="utf-8"))
            data.setdefault("name", entry.name[len(prefix):-5])
            data["file"] = entry.name
            out.append(data)
    return tuple(out)


def mapping_spec(mapping) -> dict:
    """The mapping's content: a dict as given (a project's capture.mapping), else the
    TOML file it names."""
    return dict(mapping) if isinstance(mapping, dict) else read_toml(mapping)


def mapping_label(mapping, capture_path=None):
    """What messages name a mapping by: its file, or for a project's own map the
    capture it maps."""
    if isinstance(mapping, dict):
        return f"{capture_path} (the project's joint map)" if capture_path else \
            "the project's joint map"
    return mapping


def _candidates(value) -> list[str]:
    if isinstance(value, str):
        return [value]
    if isinstance(value, list) and all(isinstance(v, str) for v in value):
        return list(value)
    raise ValueError(f"expected a joint name or a list of names, not {value!r}")


MAPPING_HELP = (
    "write a mapping file (TOML) with a [joints] table naming, for each common joint, "
    "the source joint to use, e.g.\n  [joints]\n  pelvis = \"Hips\"\n  left_hand = "
    "\"LeftHand/end\"   # /end = that joint's End Site\nand pass it with --mapping "
    "(stylemotion.capture.load(path, mapping=...)). Common joints: " + ", ".join(COMMON_JOINTS))


def resolve_bvh(source_names: list[str], end_sites: set[str], *, mapping=None,
                path=None) -> tuple[dict[str, str], dict]:
    """Joint map common -> source name (End Sites as "Name/end") and the preset used.

    ``source_names`` are the file's joint names, ``end_sites`` the names of joints that
    carry an End Site. Raises StylemotionError naming the common joints nothing explains.
    """
    joint_map, info = explain_bvh(source_names, end_sites, mapping=mapping, path=path)
    missing = [j for j in COMMON_JOINTS if j not in joint_map]
    if missing:
        shown = ", ".join(source_names[:40]) + (" ..." if len(source_names) > 40 else "")
        guess = f" (closest preset: {info['preset']})" if info["preset"] else ""
        raise StylemotionError(
            f"no joint-name preset or mapping explains the common joints {', '.join(missing)}"
            f"{guess}. The file's joints are: {shown}. To fix it, " + MAPPING_HELP, path=path)
    return {j: joint_map[j] for j in COMMON_JOINTS}, info


def explain_bvh(source_names: list[str], end_sites: set[str], *, mapping=None,
                path=None) -> tuple[dict[str, str], dict]:
    """resolve_bvh's joint map as far as the presets and ``mapping`` explain it (common
    joints nothing explains are left out: the app's Skeleton panel shows them as
    missing) and the preset info. A mapping naming joints the file lacks raises."""
    lookup: dict[str, str] = {}
    for name in source_names:
        lookup.setdefault(norm_name(name), name)
    for name in end_sites:
        lookup.setdefault(norm_name(name) + END, name + END)

    def match(value, where: str) -> tuple[str | None, int]:
        try:
            cands = _candidates(value)
        except ValueError as error:
            raise StylemotionError(f"{where}: {error}", path=mapping or path) from None
        for rank, cand in enumerate(cands):
            hit = lookup.get(norm_name(cand))
            if hit is not None:
                return hit, rank
        return None, -1

    # Score each preset: first how many common joints it finds (a preset that explains
    # every joint beats one that leaves the chest out, however exact the latter's
    # names), then a joint found by its first choice counts 1, by a fallback 0.5.
    best, best_map, best_score = None, {}, (-1, -1.0)
    for preset in presets("bvh_"):
        found, score = {}, 0.0
        for joint, value in preset.get("joints", {}).items():
            hit, rank = match(value, f"preset {preset['file']} joint {joint}")
            if hit is not None:
                found[joint] = hit
                score += 1.0 if rank == 0 else 0.5
        if (len(found), score) > best_score:
            best, best_map, best_score = preset, found, (len(found), score)

    info = {"preset": best["name"] if best and best_map else None,
            "head_top_m": float(best.get("head_top_m", 0.10)) if best else 0.10,
            "head_top": list(best.get("head_top", [])) if best else [],
            "unit_name": best.get("unit_name") if best else None,
            "unit_m": best.get("unit_m") if best else None}
    joint_map = dict(best_map) if best_map else {}

    if mapping is not None:
        # a mapping file, or the project's own map (capture.mapping: common -> source)
        data = mapping_spec(mapping)
        mapping = mapping_label(mapping, path)
        user = data.get("joints", data)
        if not isinstance(user, dict):
            raise StylemotionError("the mapping file needs a [joints] table", path=mapping)
        unknown_common = [j for j in user if j not in COMMON_JOINTS]
        if unknown_common:
            raise StylemotionError(
                f"the mapping names joints that are not common joints: {', '.join(unknown_common)}"
                f" (common joints: {', '.join(COMMON_JOINTS)})", path=mapping)
        not_in_file = []
        for joint, value in user.items():
            hit, _ = match(value, f"joint {joint}")
            if hit is None:
                not_in_file.append(f"{joint} = {value!r}")
            else:
                joint_map[joint] = hit
        if not_in_file:
            raise StylemotionError(
                "the mapping refers to joints the capture does not have: " + "; ".join(not_in_file)
                + f". The capture's joints are: {', '.join(source_names)}", path=mapping)
        info["preset"] = f"{info['preset']}+mapping" if info["preset"] and len(user) < len(COMMON_JOINTS) \
            else f"mapping:{Path(str(mapping)).name}"
        for key in ("head_top_m", "unit_name", "unit_m"):
            if key in data:
                info[key] = data[key]
        if "head_top" in data:
            info["head_top"] = _candidates(data["head_top"])

    head_top = None
    for cand in info["head_top"]:
        hit = lookup.get(norm_name(cand))
        if hit is not None:
            head_top = hit
            break
    info["head_top_joint"] = head_top
    return joint_map, info
