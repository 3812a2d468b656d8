"""C3D reader (through ezc3d): labelled markers -> joint centres on the common skeleton.

A marker-set mapping (TOML; presets in ``presets/c3d_*.toml``) says how each common
joint is made from markers:

    [pelvis]                       # markers of the pelvis frame (Harrington hips)
    left_asis = "LASI"  right_asis = "RASI"  left_psis = "LPSI"  right_psis = "RPSI"
    # (or sacrum = "SACR" instead of the two PSIS)
    [joints]
    left_knee = { mean = ["LFLE", "LFME"] }                        # mean of markers
    right_knee = { mean = ["RKNE"], offset = [0, 0.05, 0], frame = "pelvis" }
    spine = { lerp = ["@pelvis", "@chest", 0.5] }                  # "@" = a common joint
    left_hip = { method = "harrington" }
    head = { mean = ["@neck"], offset = [0, 0, 0.17], estimated = true }

Labels match case-insensitively, a "Subject:" prefix is ignored, "A|B" takes the first
present. Offsets are metres, in the z-up world ("world", the default) or the pelvis frame
(x forward, y left, z up). ``estimated = true`` marks a joint no marker measures; it is
listed in the metadata. Gaps (NaN, a negative residual, or exactly (0, 0, 0), which many
exporters write for a missing marker) up to ``max_gap_s`` are filled by cubic
interpolation; the capture is cut to the longest span where every joint is known.
POINT:UNITS is checked against the size of the marker cloud: when it makes no person
(data in metres labelled mm) but m, cm or mm does, that unit is used and noted.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

from stylemotion.capture import normalise
from stylemotion.capture.c3d_check import check
from stylemotion.capture.mapping import mapping_label, mapping_spec, norm_name, presets
from stylemotion.capture.model import Capture
from stylemotion.capture.guard import reader_errors
from stylemotion.errors import StylemotionError
from stylemotion.skeleton import COMMON_JOINTS, JOINT_INDEX

MAX_GAP_S = 0.2        # default longest gap filled by interpolation
_CONTEXT = 8           # valid frames each side of a gap the cubic is fitted to
_RECIPE_KEYS = {"mean", "lerp", "method", "offset", "frame", "estimated", "note"}
# Sizes (metres) of a person's marker cloud at its longest extent, standing, lying or
# arms raised. The range spans less than 10x, so at most one of m / cm / mm fits.
BODY_SIZE_M = (0.4, 3.0)


def load(path, mapping=None, max_gap_s: float = MAX_GAP_S, *, units: str | None = None,
         up_axis: str | None = None, rate_hz: float | None = None,
         subject: str | None = None, **options) -> Capture:
    """Read a C3D marker capture into the common configuration.

    mapping: a marker-set mapping TOML (default: the bundled preset that covers the
    file's labels). max_gap_s: longest gap (seconds) filled by cubic interpolation.
    units / up_axis: override POINT:UNITS and the detected vertical axis. subject: the
    performer whose markers are read, by the labels' prefix ("Anna" for "Anna:LASI"),
    in a file with several (default: the most complete one, said in the notes).
    """
    path = Path(path)
    if options:
        raise StylemotionError(f"unknown option(s) for C3D import: {', '.join(sorted(options))}",
                               path=path)
    try:
        max_gap_s = float(max_gap_s)
    except (TypeError, ValueError):
        raise StylemotionError(f"max_gap_s must be a number of seconds, not {max_gap_s!r}",
                               path=path) from None
    with reader_errors("C3D", path):
        return _load(path, mapping, max_gap_s, units, up_axis, rate_hz or normalise.RATE_HZ,
                     subject)


def _load(path: Path, mapping, max_gap_s, units, up_axis, rate_hz, subject=None) -> Capture:
    info = check(path)
    labels_from_params = (info.strings("POINT", "LABELS") or [])

    import ezc3d  # imported here: BVH users never pay for it
    try:
        c3d = ezc3d.c3d(str(path))
    except Exception as error:
        raise StylemotionError(f"ezc3d cannot read this C3D file: {error}", path=path) from None
    points = np.asarray(c3d["data"]["points"], dtype=float)[:3]          # (3, N, F)
    n_markers, n_frames = points.shape[1], points.shape[2]
    if n_frames < 1 or n_markers < 1:
        raise StylemotionError("the C3D file has no marker frames", path=path)
    if n_frames == 1:
        raise StylemotionError("the C3D file has only one frame; a motion needs at least two "
                               "(export the whole trial)", path=path)
    labels = list(c3d["parameters"]["POINT"]["LABELS"]["value"])
    labels = (labels + labels_from_params[len(labels):])[:n_markers]
    labels += [f"marker{k + 1}" for k in range(len(labels), n_markers)]
    xyz = np.ascontiguousarray(points.transpose(2, 1, 0))                  # (F, N, 3)
    residuals = np.asarray(c3d["data"]["meta_points"]["residuals"], dtype=float)
    valid = np.isfinite(xyz).all(axis=-1)
    # Exactly (0, 0, 0) is how many exporters write "not seen" (residual 0, not -1); a
    # real marker never sits exactly on the lab origin to the last bit.
    valid &= ~(xyz == 0.0).all(axis=-1)
    if residuals.shape[-2:] == (n_markers, n_frames):
        valid &= ~(residuals.reshape(-1, n_markers, n_frames)[0].T < 0)
    try:
        source_rate = float(c3d["parameters"]["POINT"]["RATE"]["value"][0])
    except (KeyError, IndexError, TypeError):
        source_rate = float(c3d["header"]["points"]["frame_rate"])
    if not np.isfinite(source_rate) or source_rate <= 0:
        raise StylemotionError(f"the C3D point rate {source_rate} Hz is not usable", path=path)

    # One performer's markers only: a partner's labels differ only in their prefix
    # ("Anna:L_FLE", "Ben:L_FLE"), and a marker one lacks must not be taken from the other.
    notes = []
    subjects = _subjects(labels)
    chosen = _choose_subject(subject, subjects, mapping, labels, path)
    if chosen is not None and subject is None:
        named = [s for s in subjects if s]
        notes.append(f"the file holds {len(named)} performers ({', '.join(named)}): "
                     f"{chosen}'s markers are read, the most complete set (another: "
                     "capture.subject in a project)")
    by_name = _names(labels, subjects[chosen] if chosen is not None else range(len(labels)))
    # Mapping: the user's file, or the preset that covers most of the labels.
    try:
        spec, preset_name = _choose_mapping(mapping, by_name, labels, path)
    except StylemotionError as error:
        if chosen is None:
            raise
        raise StylemotionError(error.message, path=path, where=f"subject {chosen}") from None

    # Units (POINT:UNITS unless it makes no person), metres, z-up.
    used = sorted({k for k in _required_markers(spec, by_name, path, labels)[1]})
    xyz = np.where(valid[..., None], xyz, np.nan)
    if units is None:
        try:
            unit_text = str(c3d["parameters"]["POINT"]["UNITS"]["value"][0])
        except (KeyError, IndexError, TypeError):
            unit_text = ""
        if unit_text and unit_text.strip().lower() not in normalise.UNIT_WORDS:
            raise StylemotionError(
                f"POINT:UNITS is '{unit_text[:20]}', not a length unit Stylemotion knows: give "
                f"the file's unit with --units ({', '.join(normalise.UNITS)}; capture.units "
                "in a project)", path=path)
        declared = normalise.unit_name(unit_text or "mm", path=path)
        unit, units_from, note = _plausible_unit(declared, _body_size(xyz[:, used]),
                                                 bool(unit_text), path)
        if note:
            notes.append(note)
    else:
        unit = declared = normalise.unit_name(units, path=path)
        units_from = "given"
    metres = normalise.UNITS[unit]
    xyz = xyz * metres
    normalise.check_finite(np.nan_to_num(xyz[:, used]), path=path, what="marker positions")

    if up_axis is None:
        up = _detect_up(xyz[:, used])
        up_detected = True
    else:
        up = normalise.up_axis_name(up_axis, path=path)
        up_detected = False
    xyz = xyz @ normalise.up_rotation(up).T

    filled, unfilled = _fill_gaps(xyz, used, labels, source_rate, max_gap_s)
    joints, estimated = _joint_centres(spec, xyz, by_name, path)
    if up_detected and np.nanmedian(joints[:, JOINT_INDEX["pelvis"], 2]) < np.nanmedian(
            joints[:, [JOINT_INDEX["left_ankle"], JOINT_INDEX["right_ankle"]], 2]):
        # The performer came out upside down: the lab's vertical axis points down.
        flip = normalise.up_rotation("-z")
        up = "-" + up
        xyz = xyz @ flip.T
        joints, estimated = _joint_centres(spec, xyz, by_name, path)
    mirrored, share = normalise.is_mirrored(joints)
    if mirrored:
        # A left-handed lab: the markers reflected back before the joint centres are
        # built again (the pelvis frame's up axis, left x forward, pointed down, and the
        # hip centres sat above the pelvis), not the finished joints
        xyz = xyz * np.array([1.0, -1.0, 1.0])
        joints, estimated = _joint_centres(spec, xyz, by_name, path)
        notes.append(normalise.mirrored_note(share))

    known = np.isfinite(joints).all(axis=-1)                               # (F, J)
    never = [COMMON_JOINTS[j] for j in range(len(COMMON_JOINTS)) if not known[:, j].any()]
    if never:
        details = "; ".join(f"{j} needs {', '.join(_markers_of(spec, j, by_name, labels))}"
                            for j in never)
        raise StylemotionError(
            f"these joints are never visible in the capture: {details} — those markers have "
            "no valid sample in any frame", path=path)
    all_known = known.all(axis=1)
    start, stop = _longest_run(all_known)
    if stop - start < 2:
        # The CLI and projects have no gap-limit option: say what the user can do.
        raise StylemotionError(
            "no two consecutive frames show every joint: the marker gaps are longer than the "
            f"gap-fill limit ({max_gap_s:g} s) throughout. Fill the gaps in the capture "
            "software and export again (from Python, stylemotion.capture.load(path, "
            "max_gap_s=...) sets the limit)", path=path)
    if stop - start < n_frames:
        # said, not only kept in the metadata: the dance is shorter than the file
        outside = np.ones(n_frames, bool)
        outside[start:stop] = False
        lost = [COMMON_JOINTS[j] for j in np.flatnonzero((~known[outside]).any(axis=0))]
        notes.append(f"only frames {start}-{stop - 1} ({start / source_rate:.2f}-"
                     f"{(stop - 1) / source_rate:.2f} s) of the file's {n_frames} are read: "
                     f"outside them {', '.join(lost)} cannot be placed (marker gaps longer "
                     f"than the {max_gap_s:g} s gap-fill limit); fill the gaps in the capture "
                     "software to keep the rest")
    positions = joints[start:stop]

    foot = []
    for label in spec.get("foot_points", {}).get("markers", []):
        k = by_name.get(norm_name(label))
        if k is not None and np.isfinite(xyz[start:stop, k]).all():
            foot.append(xyz[start:stop, k])
    extra = np.stack(foot, axis=1) if foot else None
    head_top = positions[:, JOINT_INDEX["head"]] + np.array([0, 0, float(spec.get("head_top_m", 0.10))])

    joint_map = {}
    for j in COMMON_JOINTS:
        terms = ", ".join(_markers_of(spec, j, by_name, labels))
        method = spec["joints"][j].get("method")
        joint_map[j] = f"{method}({terms})" if method else terms.replace(", ", " + ")
    metadata = {
        "source_path": str(path),
        "source_format": "c3d",
        "units": unit,
        "units_declared": declared,
        "units_from": units_from,
        "metres_per_unit": metres,
        "up_axis": up,
        "up_axis_detected": up_detected,
        "joint_map": joint_map,
        "preset": preset_name,
        "subject": chosen,
        "estimated": estimated,
        "gaps_filled": filled,
        "gaps_unfilled": unfilled,
        "max_gap_s": max_gap_s,
        "source_markers": n_markers,
        "file_frames": int(n_frames),
        "used_frames": [int(start), int(stop - 1)],
        "head_top": f"head joint + {float(spec.get('head_top_m', 0.10)):g} m",
        "notes": notes,
    }
    if mirrored:
        metadata["mirrored"] = True
    capture = normalise.finish(positions, source_rate, path=path, head_top=head_top,
                               extra_foot_points=extra, metadata=metadata, rate_hz=rate_hz)
    unit_origin = "given" if units_from == "given" else f"from {units_from}"
    normalise.warn_height(capture, (
        f"check the length unit ({unit}, {unit_origin}) and the up axis ({up}, "
        f"{'detected' if up_detected else 'given'}); give --units or --up-axis "
        "(capture.units / capture.up_axis in a project)"))
    return capture


# ---------------------------------------------------------------- mapping

def _subjects(labels) -> dict[str, list[int]]:
    """Marker indices per subject, in file order: the label's prefix before its last
    colon ("Anna" for "Anna:LASI"), "" for labels without one."""
    out: dict[str, list[int]] = {}
    for k, label in enumerate(labels):
        name = str(label).strip()
        out.setdefault(name.rsplit(":", 1)[0].strip() if ":" in name else "", []).append(k)
    return out


def _names(labels, indices) -> dict[str, int]:
    by_name: dict[str, int] = {}
    for k in indices:
        by_name.setdefault(norm_name(labels[k]), k)
    return by_name


def _choose_subject(subject, subjects, mapping, labels, path) -> str | None:
    """The performer to read: ``subject`` if given, else, in a file with two or more
    prefixed subjects, the one whose markers cover the mapping (or the best preset)
    most completely (the first of equals); None: every label (one performer)."""
    named = [s for s in subjects if s]
    if subject is not None:
        subject = str(subject).strip()
        if subject not in named:
            listed = (f"its subjects are {', '.join(named)}" if named
                      else "its marker labels have no subject prefix (\"Name:label\")")
            raise StylemotionError(f"no subject '{subject}' in this C3D file: {listed}",
                                   path=path)
        return subject
    if len(named) < 2:
        return None
    specs = [mapping_spec(mapping)] if mapping is not None else list(presets("c3d_"))

    def cover(name):
        by_name = _names(labels, subjects[name])
        best = 0.0
        for spec in specs:
            missing, found = _required_markers(spec, by_name, None, labels)
            total = len(missing) + len(set(found))
            best = max(best, len(set(found)) / total if total else 0.0)
        return best
    covers = [cover(name) for name in named]
    return named[int(np.argmax(covers))]


def _choose_mapping(mapping, by_name, labels, path) -> tuple[dict, str]:
    if mapping is not None:
        spec = mapping_spec(mapping)
        mapping = mapping_label(mapping, path)
        _validate_spec(spec, mapping)
        missing, _ = _required_markers(spec, by_name, mapping, labels)
        if missing:
            raise StylemotionError(
                f"the capture lacks markers the mapping needs: {', '.join(missing)}. "
                f"The capture's markers are: {', '.join(labels)}", path=path,
                where=f"mapping {Path(mapping).name}")
        return spec, f"mapping:{Path(mapping).name}"
    best, best_cover, best_missing = None, -1.0, []
    for spec in presets("c3d_"):
        missing, found = _required_markers(spec, by_name, None, labels)
        total = len(missing) + len(set(found))
        cover = len(set(found)) / total if total else 0.0
        if cover > best_cover:
            best, best_cover, best_missing = spec, cover, missing
    if best is None or best_cover <= 0:
        raise StylemotionError(
            "no marker-set preset matches this capture's labels "
            f"({', '.join(labels[:30])}{' ...' if len(labels) > 30 else ''}). Write a marker "
            "mapping file (see stylemotion/capture/presets/c3d_*.toml for the form) and pass "
            "it with --mapping", path=path)
    if best_missing:
        raise StylemotionError(
            f"the capture lacks markers the closest preset ({best['name']}: {best.get('title', '')}) "
            f"needs: {', '.join(best_missing)}. Write a marker mapping file for this marker set "
            "(copy stylemotion/capture/presets/" + best["file"] + "; mark joints that no marker "
            "supports with estimated = true) and pass it with --mapping", path=path)
    return best, best["name"]


def _validate_spec(spec: dict, where) -> None:
    joints = spec.get("joints")
    if not isinstance(joints, dict):
        raise StylemotionError("the marker mapping needs a [joints] table", path=where)
    missing = [j for j in COMMON_JOINTS if j not in joints]
    unknown = [j for j in joints if j not in COMMON_JOINTS]
    if unknown:
        raise StylemotionError(f"the mapping defines unknown joints {', '.join(unknown)} "
                               f"(common joints: {', '.join(COMMON_JOINTS)})", path=where)
    if missing:
        raise StylemotionError(
            f"the mapping does not define the common joints {', '.join(missing)}; define each "
            "from markers, or mark it estimated = true with a recipe from other joints "
            "(e.g. head = { mean = [\"@neck\"], offset = [0, 0, 0.17], estimated = true })",
            path=where)
    for joint, recipe in joints.items():
        if not isinstance(recipe, dict):
            raise StylemotionError(f"joint {joint}: expected a table such as {{ mean = [...] }}",
                                   path=where)
        bad = set(recipe) - _RECIPE_KEYS
        if bad:
            raise StylemotionError(f"joint {joint}: unknown keys {', '.join(sorted(bad))}", path=where)
        if sum(k in recipe for k in ("mean", "lerp", "method")) != 1:
            raise StylemotionError(f"joint {joint}: give exactly one of mean, lerp or method",
                                   path=where)
        if "mean" in recipe and (not isinstance(recipe["mean"], list) or not recipe["mean"]
                                 or not all(isinstance(m, str) for m in recipe["mean"])):
            raise StylemotionError(f"joint {joint}: mean must be a list of marker labels", path=where)
        if "lerp" in recipe:
            lerp = recipe["lerp"]
            if not (isinstance(lerp, list) and len(lerp) == 3 and isinstance(lerp[0], str)
                    and isinstance(lerp[1], str) and isinstance(lerp[2], (int, float))):
                raise StylemotionError(f"joint {joint}: lerp must be [\"A\", \"B\", fraction]",
                                       path=where)
        if "method" in recipe and recipe["method"] != "harrington":
            raise StylemotionError(f"joint {joint}: unknown method {recipe['method']!r} "
                                   "(known: harrington)", path=where)
        if "offset" in recipe:
            off = recipe["offset"]
            if not (isinstance(off, list) and len(off) == 3
                    and all(isinstance(v, (int, float)) for v in off)):
                raise StylemotionError(f"joint {joint}: offset must be three numbers (metres)",
                                       path=where)
        if recipe.get("frame", "world") not in ("world", "pelvis"):
            raise StylemotionError(f"joint {joint}: frame must be \"world\" or \"pelvis\"", path=where)


def _terms(recipe: dict) -> list[str]:
    if "mean" in recipe:
        return list(recipe["mean"])
    if "lerp" in recipe:
        return [recipe["lerp"][0], recipe["lerp"][1]]
    return []


def _pelvis_terms(spec: dict) -> list[str]:
    pel = spec.get("pelvis", {})
    keys = ["left_asis", "right_asis"] + (["sacrum"] if "sacrum" in pel else ["left_psis", "right_psis"])
    return [pel[k] for k in keys if k in pel]


def _needs_pelvis(spec: dict) -> bool:
    return any(r.get("method") == "harrington" or r.get("frame") == "pelvis"
               for r in spec.get("joints", {}).values() if isinstance(r, dict))


def _resolve(term: str, by_name: dict) -> int | None:
    for alt in term.split("|"):
        k = by_name.get(norm_name(alt))
        if k is not None:
            return k
    return None


def _required_markers(spec, by_name, where, labels) -> tuple[list[str], list[int]]:
    """Marker terms the mapping needs that the file lacks, and the indices it has."""
    terms = []
    for recipe in spec.get("joints", {}).values():
        if isinstance(recipe, dict):
            terms += [t for t in _terms(recipe) if isinstance(t, str) and not t.startswith("@")]
    if _needs_pelvis(spec):
        pel = _pelvis_terms(spec)
        if len(pel) < 3:
            raise StylemotionError(
                "the mapping's [pelvis] table needs left_asis, right_asis and either sacrum or "
                "left_psis and right_psis (for the pelvis frame and the hip centres)",
                path=where or "preset")
        terms += pel
    missing, found = [], []
    for term in dict.fromkeys(terms):
        k = _resolve(term, by_name)
        (found.append(k) if k is not None else missing.append(term))
    return missing, found


def _markers_of(spec, joint, by_name, labels) -> list[str]:
    recipe = spec["joints"][joint]
    if recipe.get("method") == "harrington":
        terms = _pelvis_terms(spec)
    else:
        terms = _terms(recipe)
    out = []
    for t in terms:
        if t.startswith("@"):
            out.append(t)
        else:
            k = _resolve(t, by_name)
            out.append(labels[k] if k is not None else t)
    return out


# ---------------------------------------------------------------- geometry

def _body_size(xyz: np.ndarray) -> float:
    """Median over frames of the marker cloud's longest extent, in file units (NaN: none)."""
    with np.errstate(all="ignore"), _quiet():
        extent = np.nanmax(xyz, axis=1) - np.nanmin(xyz, axis=1)          # (F, 3)
        return float(np.nanmedian(np.nanmax(extent, axis=1)))


def _plausible_unit(declared: str, size: float, labelled: bool, path) -> tuple[str, str, str]:
    """(unit, where it came from, note) for markers whose cloud is ``size`` file units.

    POINT:UNITS wins when it gives a person-sized cloud; exporters that write metres but
    leave the "mm" label would otherwise make a 10 cm (or 1 km) performer without a word.
    """
    source = "POINT:UNITS" if labelled else "default (no POINT:UNITS)"
    low, high = BODY_SIZE_M

    def fits(u):
        return low <= size * normalise.UNITS[u] <= high

    if not np.isfinite(size) or size <= 0 or fits(declared):
        return declared, source, ""       # nothing measurable: the later checks speak
    said = f"POINT:UNITS says {declared}" if labelled else f"no POINT:UNITS (taken as {declared})"
    for unit in ("m", "cm", "mm"):
        if fits(unit):
            return unit, "body size", (
                f"{said}, but the markers would then span {size * normalise.UNITS[declared]:.3g} m "
                f"(a person: {low:g} to {high:g} m); read as {unit} "
                f"({size * normalise.UNITS[unit]:.2f} m). Give --units to override")
    raise StylemotionError(
        f"the markers span {size:.3g} {declared} ({size * normalise.UNITS[declared]:.3g} m) and "
        f"{said}; in no length unit (m, cm, mm) is that the size of a person "
        f"({low:g} to {high:g} m). Check the marker data in the capture software, or give "
        "the unit with --units (capture.units in a project)", path=path)


def _detect_up(xyz: np.ndarray) -> str:
    """The axis along which the body is tallest in most frames (the lab's vertical)."""
    with np.errstate(all="ignore"), _quiet():
        extent = np.nanmax(xyz, axis=1) - np.nanmin(xyz, axis=1)          # (F, 3)
        spread = np.nanmedian(extent, axis=0)
    if not np.isfinite(spread).all():
        return "z"
    return "xyz"[int(np.argmax(spread))]


class _quiet:
    def __enter__(self):
        import warnings
        self._w = warnings.catch_warnings()
        self._w.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc):
        return self._w.__exit__(*exc)


def _fill_gaps(xyz, used, labels, rate, max_gap_s) -> tuple[list, list]:
    """Fill interior gaps of at most ``max_gap_s`` in place with local cubic splines."""
    limit = int(np.floor(max_gap_s * rate + 1e-9))
    filled, unfilled = [], []
    n = xyz.shape[0]
    for k in used:
        ok = np.isfinite(xyz[:, k]).all(axis=1)
        if ok.all() or ok.sum() < 2:
            continue
        edges = np.diff(np.concatenate([[1], ok.astype(np.int8), [1]]))
        starts, stops = np.flatnonzero(edges == -1), np.flatnonzero(edges == 1)
        good = np.flatnonzero(ok)
        for a, b in zip(starts, stops):
            if a == 0 or b == n:
                continue                     # before first / after last sight: not a gap
            record = {"marker": labels[k], "start_frame": int(a), "end_frame": int(b - 1),
                      "frames": int(b - a), "start_s": round(a / rate, 4),
                      "duration_s": round((b - a) / rate, 4)}
            if b - a > limit:
                unfilled.append(record)
                continue
            left = good[good < a][-_CONTEXT:]
            right = good[good >= b][:_CONTEXT]
            t = np.concatenate([left, right])
            gap = np.arange(a, b)
            if len(t) >= 4:
                xyz[gap, k] = CubicSpline(t, xyz[t, k], axis=0)(gap)
            else:
                for d in range(3):
                    xyz[gap, k, d] = np.interp(gap, t, xyz[t, k, d])
            filled.append(record)
    return filled, unfilled


def _pelvis_frame(spec, xyz, by_name):
    pel = spec["pelvis"]
    la, ra = xyz[:, _resolve(pel["left_asis"], by_name)], xyz[:, _resolve(pel["right_asis"], by_name)]
    if "sacrum" in pel:
        back = xyz[:, _resolve(pel["sacrum"], by_name)]
    else:
        back = (xyz[:, _resolve(pel["left_psis"], by_name)] + xyz[:, _resolve(pel["right_psis"], by_name)]) / 2
    mid = (la + ra) / 2
    with np.errstate(all="ignore"):
        y = la - ra
        width = np.linalg.norm(y, axis=1)
        y = y / width[:, None]
        x = mid - back
        x = x - np.sum(x * y, axis=1, keepdims=True) * y
        depth_vec = np.linalg.norm(mid - back, axis=1)
        x = x / np.linalg.norm(x, axis=1, keepdims=True)
        z = np.cross(x, y)
    axes = np.stack([x, y, z], axis=-1)                                    # columns x, y, z
    with _quiet():
        pw = float(np.nanmedian(width)) if np.isfinite(width).any() else np.nan
        pd = float(np.nanmedian(depth_vec)) if np.isfinite(depth_vec).any() else np.nan
    return mid, axes, pw, pd


def _joint_centres(spec, xyz, by_name, path) -> tuple[np.ndarray, dict]:
    n = xyz.shape[0]
    out = np.full((n, len(COMMON_JOINTS), 3), np.nan)
    done: dict[str, np.ndarray] = {}
    estimated = {}
    frame = _pelvis_frame(spec, xyz, by_name) if _needs_pelvis(spec) else None

    def value(term: str):
        if term.startswith("@"):
            return done.get(term[1:])
        return xyz[:, _resolve(term, by_name)]

    pending = list(COMMON_JOINTS)
    while pending:
        progressed = False
        for joint in list(pending):
            recipe = spec["joints"][joint]
            refs = [t[1:] for t in _terms(recipe) if t.startswith("@")]
            unknown = [r for r in refs if r not in COMMON_JOINTS]
            if unknown:
                raise StylemotionError(f"joint {joint} refers to unknown joint(s) "
                                       f"{', '.join('@' + u for u in unknown)}", path=path)
            if any(r not in done for r in refs):
                continue
            if recipe.get("method") == "harrington":
                mid, axes, pw, pd = frame
                side = 1.0 if joint.startswith("left") else -1.0
                # Harrington et al. 2007, J Biomech 40:595, mm -> m, pelvis frame here
                # x forward, y left, z up (ISB: x anterior, y superior, z right).
                local = np.array([-0.24 * pd - 0.0099, side * (0.33 * pw + 0.0073),
                                  -0.30 * pw - 0.0109])
                point = mid + np.einsum("fab,b->fa", axes, local)
            elif "mean" in recipe:
                with np.errstate(all="ignore"):
                    point = np.mean([value(t) for t in recipe["mean"]], axis=0)
            else:
                a, b, t = recipe["lerp"]
                point = value(a) + float(t) * (value(b) - value(a))
            if "offset" in recipe:
                off = np.asarray(recipe["offset"], dtype=float)
                if recipe.get("frame", "world") == "pelvis":
                    point = point + np.einsum("fab,b->fa", frame[1], off)
                else:
                    point = point + off
            if recipe.get("estimated"):
                estimated[joint] = recipe.get("note") or "estimated by the mapping (no marker measures it)"
            done[joint] = point
            out[:, JOINT_INDEX[joint]] = point
            pending.remove(joint)
            progressed = True
        if not progressed:
            raise StylemotionError(
                f"the mapping's joint references form a cycle: {', '.join(pending)}", path=path)
    return out, estimated


def _longest_run(mask: np.ndarray) -> tuple[int, int]:
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    if starts.size == 0:
        return 0, 0
    k = int(np.argmax(stops - starts))
    return int(starts[k]), int(stops[k])
