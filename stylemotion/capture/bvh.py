"""BVH reader: hierarchy + motion -> world joint positions on the common skeleton.

Hand-written because BVH is a small text format that no maintained library parses
with the tolerance users need (any Euler order, position channels on any joint,
End Sites, huge files); rotations and interpolation come from scipy. The parser is
iterative (no recursion), so a hierarchy of any depth is read.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from stylemotion.capture import normalise
from stylemotion.capture.mapping import END, explain_bvh, resolve_bvh
from stylemotion.capture.model import Capture
from stylemotion.capture.guard import reader_errors
from stylemotion.errors import StylemotionError
from stylemotion.skeleton import COMMON_JOINTS, JOINT_INDEX

# When a hand or toe End Site has zero length, the point is put this fraction of the
# previous bone beyond the joint, along that bone turned by the joint's rotation:
# the knuckles are ~0.4 forearm lengths past the wrist, the toe tips ~0.35 of the
# ankle-to-ball length past the ball of the foot (adult proportions).
TIP_FRACTION = {"hand": 0.4, "toe": 0.35}
MAX_CHANNELS = 1_000_000          # per file; anything more is not a skeleton
# Shortest Frame Time taken as real: the fastest optical systems record ~2 kHz; below
# 0.1 ms the value is a mistake (1e-9 would read 195 frames as 0.2 us, one output frame).
MIN_FRAME_TIME_S = 1e-4
# Byte-order marks Windows tools write before the text; Notepad's "Unicode" is UTF-16.
_BOMS = ((b"\xef\xbb\xbf", "utf-8"), (b"\xff\xfe", "utf-16-le"),
         (b"\xfe\xff", "utf-16-be"))
_CHANNEL_NAMES = {f"{a}{k}": (a.lower(), k) for a in "XYZ" for k in ("position", "rotation")}


@dataclass
class Hierarchy:
    """The parsed HIERARCHY block; joints in file order (a parent precedes its children)."""
    names: list[str] = field(default_factory=list)
    parents: list[int] = field(default_factory=list)
    offsets: list[tuple[float, float, float]] = field(default_factory=list)
    channels: list[list[tuple[str, str]]] = field(default_factory=list)   # (axis, kind)
    first_channel: list[int] = field(default_factory=list)
    end_sites: dict[int, tuple[float, float, float]] = field(default_factory=dict)
    n_channels: int = 0


@dataclass
class Motion:
    rate_hz: float
    values: np.ndarray          # (F, n_channels)
    extra_lines: int = 0


def load(path, *, units: str | None = None, up_axis: str | None = None, mapping=None,
         rate_hz: float | None = None, **options) -> Capture:
    """Read a BVH file into the common configuration (see stylemotion.capture).

    units: override the detected length unit (m, cm, mm, inch). up_axis: override the
    detected up axis (y or z, or -y/-z/x). mapping: a TOML joint-map file that
    overrides the automatically chosen joint-name preset.
    """
    path = Path(path)
    if options:
        raise StylemotionError(f"unknown option(s) for BVH import: {', '.join(sorted(options))}",
                               path=path)
    with reader_errors("BVH", path):
        text = _read_text(path)
        hierarchy, motion_line = parse_hierarchy(text, path=path)
        motion = parse_motion(text, hierarchy, motion_line, path=path)
        return _to_capture(path, hierarchy, motion, units=units, up_axis=up_axis,
                           mapping=mapping, rate_hz=rate_hz or normalise.RATE_HZ)


# ---------------------------------------------------------------- text -> structure

def _read_text(path: Path) -> str:
    try:
        raw = path.read_bytes()
    except OSError as error:
        raise StylemotionError(f"cannot read the file: {error.strerror or error}", path=path) from None
    for bom, encoding in _BOMS:
        if raw.startswith(bom):
            try:
                return raw[len(bom):].decode(encoding)
            except UnicodeDecodeError:
                if encoding != "utf-8":
                    raise StylemotionError(f"the text is not valid {encoding.upper()} (it starts "
                                           "with that byte-order mark)", path=path) from None
                raw = raw[len(bom):]     # a UTF-8 mark before latin-1 text: drop the mark
            break
    if b"\x00" in raw[:65536]:
        raise StylemotionError("this is binary data, not a BVH text file", path=path)
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        return raw.decode("latin-1")   # joint names from old exporters; numbers are ASCII


def _number(token: str, path, line: int, what: str) -> float:
    try:
        value = float(token)
    except ValueError:
        raise StylemotionError(f"expected a number for {what}, found '{token[:40]}'",
                               path=path, where=f"line {line}") from None
    if not np.isfinite(value):
        raise StylemotionError(f"{what} is not a finite number ('{token[:40]}')",
                               path=path, where=f"line {line}")
    return value


def parse_hierarchy(text: str, *, path=None) -> tuple[Hierarchy, int]:
    """Parse HIERARCHY; returns it and the 0-based index of the MOTION line."""
    lines = text.splitlines()
    h = Hierarchy()
    stack: list[int] = []          # joint index, or -1 for an End Site block
    expect_open = False            # a ROOT/JOINT/End Site must be followed by "{"
    seen_header = False
    motion_line = None

    def fail(message: str, line: int):
        raise StylemotionError(message, path=path, where=f"line {line}")

    for index, raw_line in enumerate(lines):
        line_no = index + 1
        tokens = raw_line.replace("{", " { ").replace("}", " } ").split()
        if not tokens:
            continue
        if not seen_header:
            if tokens[0].upper() != "HIERARCHY":
                fail("not a BVH file: it must start with HIERARCHY", line_no)
            seen_header = True
            tokens = tokens[1:]
        k = 0
        while k < len(tokens):
            tok = tokens[k]
            up = tok.upper()
            if expect_open and tok != "{":
                fail(f"expected '{{' after the joint name, found '{tok[:40]}'", line_no)
            if tok == "{":
                if not expect_open:
                    fail("unexpected '{'", line_no)
                expect_open = False
                k += 1
            elif tok == "}":
                if not stack:
                    fail("unexpected '}' (more closing than opening braces)", line_no)
                stack.pop()
                k += 1
            elif up in ("ROOT", "JOINT"):
                if up == "ROOT" and stack:
                    fail("ROOT inside another joint", line_no)
                if up == "JOINT" and (not stack or stack[-1] < 0):
                    fail("JOINT outside a ROOT or inside an End Site", line_no)
                name_tokens = []
                k += 1
                while k < len(tokens) and tokens[k] != "{":
                    name_tokens.append(tokens[k])
                    k += 1
                if not name_tokens:
                    fail(f"{tok} without a name", line_no)
                h.names.append(" ".join(name_tokens))
                h.parents.append(stack[-1] if stack else -1)
                h.offsets.append((0.0, 0.0, 0.0))
                h.channels.append([])
                h.first_channel.append(h.n_channels)
                stack.append(len(h.names) - 1)
                expect_open = True
            elif up == "END":
                if k + 1 >= len(tokens) or tokens[k + 1].upper() != "SITE":
                    fail("expected 'End Site'", line_no)
                if not stack or stack[-1] < 0:
                    fail("End Site outside a joint", line_no)
                parent = stack[-1]
                h.end_sites.setdefault(parent, (0.0, 0.0, 0.0))
                stack.append(-1 - parent)     # negative: End Site of joint ``parent``
                expect_open = True
                k += 2
            elif up == "OFFSET":
                if not stack:
                    fail("OFFSET outside a joint", line_no)
                vals = tokens[k + 1:k + 4]
                if len(vals) < 3:
                    fail("OFFSET needs three numbers", line_no)
                offset = tuple(_number(v, path, line_no, "OFFSET") for v in vals)
                top = stack[-1]
                if top >= 0:
                    h.offsets[top] = offset
                else:
                    h.end_sites[-1 - top] = offset
                k += 4
            elif up == "CHANNELS":
                if not stack or stack[-1] < 0:
                    fail("CHANNELS outside a joint", line_no)
                if k + 1 >= len(tokens):
                    fail("CHANNELS needs a count", line_no)
                try:
                    count = int(tokens[k + 1])
                except ValueError:
                    fail(f"CHANNELS count '{tokens[k + 1][:20]}' is not a whole number", line_no)
                if not 0 <= count <= 64:
                    fail(f"CHANNELS count {count} is not plausible (0 to 6 is usual)", line_no)
                names = tokens[k + 2:k + 2 + count]
                if len(names) < count:
                    fail(f"CHANNELS declares {count} channels but names {len(names)}", line_no)
                chans = []
                for name in names:
                    key = name[:1].upper() + name[1:].lower()
                    if key not in _CHANNEL_NAMES:
                        fail(f"unknown channel '{name[:40]}' (expected Xposition ... Zrotation)", line_no)
                    chans.append(_CHANNEL_NAMES[key])
                joint = stack[-1]
                if h.channels[joint]:
                    fail(f"joint {h.names[joint]} has CHANNELS twice", line_no)
                h.channels[joint] = chans
                h.first_channel[joint] = h.n_channels
                h.n_channels += count
                if h.n_channels > MAX_CHANNELS:
                    fail("too many channels for a skeleton", line_no)
                k += 2 + count
            elif up == "MOTION":
                if stack or expect_open:
                    fail("MOTION before the hierarchy is closed (missing '}')", line_no)
                motion_line = index
                break
            else:
                fail(f"unexpected '{tok[:40]}' in the hierarchy", line_no)
        if motion_line is not None:
            break

    if not seen_header:
        raise StylemotionError("the file is empty, not a BVH file", path=path)
    if motion_line is None:
        if stack or expect_open:
            raise StylemotionError(
                "the HIERARCHY block is cut off (unclosed braces, no MOTION block): the file "
                "is truncated", path=path, where=f"line {len(lines)}")
        raise StylemotionError("the file has no MOTION block", path=path, where=f"line {len(lines)}")
    if not h.names:
        raise StylemotionError("the hierarchy has no joints", path=path)
    return h, motion_line


def parse_motion(text: str, h: Hierarchy, motion_line: int, *, path=None) -> Motion:
    lines = text.splitlines()
    # MOTION may share its line with "Frames:" in sloppy files; take what follows.
    after = lines[motion_line].split(None, 1)
    header_lines = ([after[1]] if len(after) > 1 else [])
    i = motion_line + 1
    frames = frame_time = None
    pending = header_lines + []
    while (frames is None or frame_time is None):
        if pending:
            line, line_no = pending.pop(0), motion_line + 1
        elif i < len(lines):
            line, line_no = lines[i], i + 1
            i += 1
        else:
            raise StylemotionError(
                "the MOTION block is truncated: it needs 'Frames:' and 'Frame Time:' lines",
                path=path, where=f"line {len(lines)}")
        if not line.strip():
            continue
        low = line.strip().lower()
        if low.startswith("frames"):
            value = low.split(":", 1)[1] if ":" in low else low[6:]
            try:
                frames = int(float(value.strip()))
            except ValueError:
                raise StylemotionError(f"cannot read the frame count in '{line.strip()[:60]}'",
                                       path=path, where=f"line {line_no}") from None
        elif low.startswith("frame time"):
            value = low.split(":", 1)[1] if ":" in low else low[10:]
            frame_time = _number(value.strip(), path, line_no, "Frame Time")
        else:
            raise StylemotionError(
                f"expected 'Frames:' and 'Frame Time:' after MOTION, found '{line.strip()[:60]}'",
                path=path, where=f"line {line_no}")
    if frames < 1:
        raise StylemotionError(f"the file declares {frames} frames; a capture needs at least one",
                               path=path)
    if not frame_time > 0 or frame_time > 10:
        raise StylemotionError(f"Frame Time {frame_time:g} s is not a usable frame interval",
                               path=path)
    if frame_time < MIN_FRAME_TIME_S:
        raise StylemotionError(
            f"Frame Time {frame_time:g} s means {1 / frame_time:.3g} frames per second; no "
            f"capture system is faster than {1 / MIN_FRAME_TIME_S:.0f} Hz, so the value is "
            "wrong: set 'Frame Time:' to the seconds between frames (0.0083333 for 120 Hz)",
            path=path)

    first_data = i
    data_lines = lines[first_data:]
    rows, numbers = [], []
    for offset, line in enumerate(data_lines):
        parts = line.split()
        if parts:
            rows.append(first_data + offset + 1)
            numbers.append(parts)
    n_ch = h.n_channels
    counts = np.fromiter((len(p) for p in numbers), dtype=np.int64, count=len(numbers))
    bad = np.flatnonzero(counts != n_ch)
    usable = len(numbers)
    if bad.size:
        b = int(bad[0])
        if b < frames:
            is_last = b == len(numbers) - 1
            if is_last and counts[b] < n_ch and len(numbers) <= frames:
                raise StylemotionError(
                    f"the MOTION block is truncated: frame {b + 1} stops after {counts[b]} of "
                    f"{n_ch} values and the header declares {frames} frames", path=path,
                    where=f"line {rows[b]}")
            raise StylemotionError(
                f"frame {b + 1} has {counts[b]} values but the hierarchy declares {n_ch} "
                "channels: the hierarchy and the motion data do not match", path=path,
                where=f"line {rows[b]}")
        usable = b
    if usable < frames:
        end = rows[-1] if rows else first_data
        raise StylemotionError(
            f"the MOTION block is truncated: the header declares {frames} frames but the file "
            f"has {usable}. If the capture is cut short, re-export it; if its last frame is "
            f"really the end, set the header to 'Frames: {usable}'", path=path,
            where=f"line {end}")
    extra = len(numbers) - frames
    numbers = numbers[:frames]
    if n_ch == 0:
        values = np.zeros((frames, 0))
    else:
        try:
            values = np.array(numbers, dtype=float)
        except ValueError:
            for r, parts in enumerate(numbers):
                for tok in parts:
                    try:
                        float(tok)
                    except ValueError:
                        raise StylemotionError(
                            f"frame {r + 1}: '{tok[:40]}' is not a number", path=path,
                            where=f"line {rows[r]}") from None
            raise
    finite = np.isfinite(values)
    if not finite.all():
        r, c = (int(v) for v in np.argwhere(~finite)[0])
        raise StylemotionError(
            f"frame {r + 1} has a non-finite value ({values[r, c]}) in channel {c + 1} "
            f"({_channel_label(h, c)}); repair or re-export the file", path=path,
            where=f"line {rows[r]}")
    return Motion(rate_hz=normalise.snap_rate(1.0 / frame_time), values=values, extra_lines=extra)


def _channel_label(h: Hierarchy, c: int) -> str:
    for j, first in enumerate(h.first_channel):
        if first <= c < first + len(h.channels[j]):
            axis, kind = h.channels[j][c - first]
            return f"{h.names[j]} {axis.upper()}{kind}"
    return "?"


# ---------------------------------------------------------------- kinematics

def forward_kinematics(h: Hierarchy, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World rotations (F, J, 3, 3) and positions (F, J, 3) of every joint, in file units.

    Position channels replace the OFFSET components they name (what exporters write);
    rotation channels compose in the order listed (BVH's intrinsic convention).
    """
    n_frames = values.shape[0]
    n_joints = len(h.names)
    offsets = np.asarray(h.offsets, dtype=float)
    local_t = np.broadcast_to(offsets, (n_frames, n_joints, 3)).copy()
    local_r = np.broadcast_to(np.eye(3), (n_frames, n_joints, 3, 3)).copy()

    groups: dict[str, tuple[list[int], list[list[int]]]] = {}
    for j, chans in enumerate(h.channels):
        first = h.first_channel[j]
        seq, cols = "", []
        for c, (axis, kind) in enumerate(chans):
            if kind == "position":
                local_t[:, j, "xyz".index(axis)] = values[:, first + c]
            else:
                seq += axis.upper()
                cols.append(first + c)
        if seq:
            entry = groups.setdefault(seq, ([], []))
            entry[0].append(j)
            entry[1].append(cols)

    with np.errstate(all="ignore"):
        for seq, (joints, cols) in groups.items():
            angles = values[:, np.asarray(cols)]                # (F, Jg, k)
            flat = angles.reshape(-1, len(seq))
            local_r[:, joints] = _euler_matrices(seq, flat).reshape(n_frames, len(joints), 3, 3)

        world_r = np.empty_like(local_r)
        world_t = np.empty_like(local_t)
        for j, p in enumerate(h.parents):
            if p < 0:
                world_r[:, j] = local_r[:, j]
                world_t[:, j] = local_t[:, j]
            else:
                world_r[:, j] = world_r[:, p] @ local_r[:, j]
                world_t[:, j] = world_t[:, p] + np.einsum("fab,fb->fa", world_r[:, p], local_t[:, j])
    return world_r, world_t


def _euler_matrices(seq: str, angles_deg: np.ndarray) -> np.ndarray:
    valid = len(seq) <= 3 and all(a != b for a, b in zip(seq, seq[1:]))
    if valid:
        return Rotation.from_euler(seq, angles_deg, degrees=True).as_matrix()
    out = np.broadcast_to(np.eye(3), (angles_deg.shape[0], 3, 3)).copy()
    for k, axis in enumerate(seq):     # e.g. "ZZ" or 4+ channels: compose one by one
        out = out @ Rotation.from_euler(axis, angles_deg[:, k:k + 1], degrees=True).as_matrix()
    return out


def _rest_positions(h: Hierarchy) -> np.ndarray:
    pos = np.zeros((len(h.names), 3))
    offsets = np.asarray(h.offsets, dtype=float)
    for j, p in enumerate(h.parents):
        pos[j] = offsets[j] + (pos[p] if p >= 0 else 0.0)
    return pos


# The head-to-ankle chain of an adult is about 1.5 m (0.86-0.95 of the height). People
# shorter than that are common in captures (children), taller ones rare: a chain of
# 0.9 m read in cm (a 1 m child) must win over the same numbers read in inches (2.3 m,
# a 2.6 m giant), as the symmetric log distance did not. One sigma is 1.05 m below,
# 1.74 m above.
UNIT_CHAIN_M, UNIT_SIGMA_BELOW, UNIT_SIGMA_ABOVE = 1.5, 0.35, 0.15


def _unit_cost(chain_m: float) -> float:
    """How unlikely a head-to-ankle chain of ``chain_m`` is (the unit detection's score)."""
    x = np.log(max(chain_m, 1e-300) / UNIT_CHAIN_M)
    return float(-x / UNIT_SIGMA_BELOW if x < 0 else x / UNIT_SIGMA_ABOVE)


def _chain_length(h: Hierarchy, a: int, b: int) -> float:
    """Bone-length sum along the tree path from joint a to joint b (pose-independent)."""
    def ancestors(j):
        out = []
        while j >= 0:
            out.append(j)
            j = h.parents[j]
        return out
    up_a, up_b = ancestors(a), ancestors(b)
    common = set(up_a) & set(up_b)
    lengths = np.linalg.norm(np.asarray(h.offsets, dtype=float), axis=1)
    total = 0.0
    for chain in (up_a, up_b):
        for j in chain:
            if j in common:
                break
            total += lengths[j]
    return float(total)


# ---------------------------------------------------------------- to the common skeleton

def _to_capture(path: Path, h: Hierarchy, motion: Motion, *, units, up_axis, mapping,
                rate_hz) -> Capture:
    index = {}
    for j, name in enumerate(h.names):
        index.setdefault(name, j)
    end_site_names = {h.names[j] for j in h.end_sites}
    joint_map, info = resolve_bvh(h.names, end_site_names, mapping=mapping, path=path)

    world_r, world_t = forward_kinematics(h, motion.values)
    n_frames = world_t.shape[0]
    end_lengths = {j: float(np.linalg.norm(o)) for j, o in h.end_sites.items()}
    scale_ref = float(np.max(np.linalg.norm(np.asarray(h.offsets, float), axis=1), initial=0.0))

    # Source-unit positions and rotations of each common joint.
    pos = np.empty((n_frames, len(COMMON_JOINTS), 3))
    rot = np.empty((n_frames, len(COMMON_JOINTS), 3, 3))
    estimated: dict[str, str] = {}
    for k, joint in enumerate(COMMON_JOINTS):
        source = joint_map[joint]
        j = index[source.removesuffix(END)]
        rot[:, k] = world_r[:, j]
        if not source.endswith(END):
            pos[:, k] = world_t[:, j]
            continue
        offset = np.asarray(h.end_sites[j], dtype=float)
        fraction = TIP_FRACTION.get(joint.split("_", 1)[-1])
        if end_lengths[j] <= 1e-6 * max(scale_ref, 1e-12) and fraction is not None:
            # No usable End Site: continue the joint's own bone (its offset from the
            # parent, turned by the joint's rotation) by a fixed fraction of its length.
            offset = fraction * np.asarray(h.offsets[j], dtype=float)
            estimated[joint] = (f"{source} has zero length: placed {fraction:g} x the "
                                f"{h.names[h.parents[j]] if h.parents[j] >= 0 else ''}->"
                                f"{h.names[j]} bone length beyond {h.names[j]}")
        pos[:, k] = world_t[:, j] + np.einsum("fab,b->fa", world_r[:, j], offset)

    # Head top for the height: a named end joint, the head's End Site, or an allowance.
    head_j = index.get(joint_map["head"].removesuffix(END))
    head_top_src = None
    top_name = info.get("head_top_joint")
    if top_name:
        if top_name.endswith(END):
            j = index[top_name[: -len(END)]]
            head_top_src = world_t[:, j] + np.einsum("fab,b->fa", world_r[:, j], np.asarray(h.end_sites[j]))
        else:
            head_top_src = world_t[:, index[top_name]]
    elif not joint_map["head"].endswith(END) and head_j in h.end_sites \
            and end_lengths[head_j] > 0.02 * max(scale_ref, 1e-12):
        head_top_src = world_t[:, head_j] + np.einsum(
            "fab,b->fa", world_r[:, head_j], np.asarray(h.end_sites[head_j]))

    # Units: from the head-to-ankle bone chain, which does not depend on the pose.
    if units is None:
        head_idx = index[joint_map["head"].removesuffix(END)]
        ankle_idx = index[joint_map["left_ankle"].removesuffix(END)]
        length = _chain_length(h, head_idx, ankle_idx)
        candidates = ["m", "cm", "mm", "inch"]
        unit_table = dict(normalise.UNITS)
        if info.get("unit_name") and info.get("unit_m"):
            unit_table[info["unit_name"]] = float(info["unit_m"])
            candidates.append(info["unit_name"])
        unit = min(candidates, key=lambda u: _unit_cost(length * unit_table[u]))
        metres = unit_table[unit]
        units_detected = True
    else:
        unit = normalise.unit_name(units, path=path)
        metres = normalise.UNITS[unit]
        units_detected = False

    # Up axis: the rest pose if it stands upright, otherwise the first frames.
    if up_axis is None:
        up, up_source = _detect_up(h, pos, joint_map, index)
        up_detected = True
    else:
        up, up_source = normalise.up_axis_name(up_axis, path=path), "given"
        up_detected = False
    turn = normalise.up_rotation(up)

    with np.errstate(all="ignore"):
        positions = (pos * metres) @ turn.T
        world_rot = turn @ rot
        if head_top_src is not None:
            head_top = (head_top_src * metres) @ turn.T
            head_top_note = "head End Site"
        else:
            normalise.check_finite(positions, path=path)
            neck = positions[:, JOINT_INDEX["neck"]]
            head = positions[:, JOINT_INDEX["head"]]
            direction = head - neck
            direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-9)
            head_top = head + float(info.get("head_top_m", 0.10)) * direction
            head_top_note = f"head joint + {float(info.get('head_top_m', 0.10)):g} m along neck->head"
    quats = _matrices_to_quats(world_rot, path)

    toe_points = []
    for side in ("left", "right"):
        src = joint_map[f"{side}_toe"]
        j = index[src.removesuffix(END)]
        if not src.endswith(END) and j in h.end_sites and end_lengths[j] > 0:
            toe_points.append(world_t[:, j] + np.einsum("fab,b->fa", world_r[:, j], np.asarray(h.end_sites[j])))
    extra = None
    if toe_points:
        with np.errstate(all="ignore"):
            extra = (np.stack(toe_points, axis=1) * metres) @ turn.T
            normalise.check_finite(extra, path=path, what="toe End Sites")

    metadata = {
        "source_path": str(path),
        "source_format": "bvh",
        "units": unit,
        "units_detected": units_detected,
        "metres_per_unit": metres,
        "up_axis": up,
        "up_axis_detected": up_detected,
        "up_axis_from": up_source,
        "joint_map": dict(joint_map),
        "preset": info["preset"],
        "estimated": estimated,
        "head_top": head_top_note,
        "gaps_filled": [],
        "source_joints": len(h.names),
        "notes": [],
    }
    metadata["notes"] += _joint_map_doubts(joint_map)
    if motion.extra_lines:
        # Exporters that miscount, or a take appended to another: say so, never silently.
        metadata["ignored_extra_frame_lines"] = int(motion.extra_lines)
        metadata["notes"].append(
            f"{motion.extra_lines} motion lines after the {n_frames} frames the 'Frames:' "
            "header declares were ignored (raise the header's count to read them)")
    capture = normalise.finish(positions, motion.rate_hz, path=path, orientations=quats,
                               head_top=head_top, extra_foot_points=extra, metadata=metadata,
                               rate_hz=rate_hz)
    normalise.warn_height(capture, _height_hint(pos, up, up_source, up_detected, unit,
                                                units_detected))
    return capture


def _height_hint(pos_src, up, up_source, up_detected, unit, units_detected) -> str:
    """What to try when the performer comes out too short or too tall."""
    motion_up = _motion_up(pos_src)[0] if up_detected else None
    if motion_up is not None and motion_up != up:
        return (f"the up axis ({up}, from the {up_source}) is probably wrong: the first "
                f"frames stand along {motion_up}; try --up-axis {motion_up} "
                "(capture.up_axis in a project)")
    up_from = f"from the {up_source}" if up_detected else "given"
    units_from = "detected from the bone lengths" if units_detected else "given"
    return (f"the up axis ({up}, {up_from}) or the length unit ({unit}, {units_from}) is "
            "probably wrong; give --up-axis or --units (capture.up_axis / capture.units in a "
            "project)")


def _matrices_to_quats(mats: np.ndarray, path) -> np.ndarray:
    flat = mats.reshape(-1, 3, 3)
    if not np.isfinite(flat).all():
        raise StylemotionError("joint rotations are not finite: the file holds broken numbers",
                               path=path)
    q = Rotation.from_matrix(flat).as_quat(scalar_first=True)
    return q.reshape(mats.shape[:-2] + (4,))


def _detect_up(h: Hierarchy, pos_src: np.ndarray, joint_map: dict, index: dict) -> tuple[str, str]:
    rest = _rest_positions(h)

    def rest_point(name):
        j = index[name.removesuffix(END)]
        p = rest[j].copy()
        if name.endswith(END):
            p = p + np.asarray(h.end_sites[j])
        return p

    head = rest_point(joint_map["head"])
    feet = (rest_point(joint_map["left_ankle"]) + rest_point(joint_map["right_ankle"])) / 2
    axis, dominance = normalise.axis_from_vector(head - feet)
    if axis.lstrip("-") in ("y", "z") and dominance >= 0.8:
        # ... unless the performer stands along another axis through the whole motion:
        # an exporter that converted axes on the root's rotation alone leaves a y-up
        # rest pose under a z-up dance (read as y-up, a 0.2 m performer lying down)
        moving, moving_dominance = _motion_up(pos_src, pos_src.shape[0])
        if moving != axis and moving.lstrip("-") in ("y", "z") and moving_dominance >= 0.8:
            return moving, "the motion (its rest pose stands along another axis)"
        return axis, "rest pose"
    axis, dominance = _motion_up(pos_src)
    if dominance >= 0.5:
        return axis, "first frames"
    return "y", "default (BVH convention)"


def _motion_up(pos_src: np.ndarray, frames: int = 30) -> tuple[str, float]:
    """The source axis from the feet to the head over the first ``frames`` (the median),
    and its dominance."""
    n = min(pos_src.shape[0], frames)
    with np.errstate(all="ignore"):
        vec = np.median(pos_src[:n, JOINT_INDEX["head"]]
                        - (pos_src[:n, JOINT_INDEX["left_ankle"]] + pos_src[:n, JOINT_INDEX["right_ankle"]]) / 2,
                        axis=0)
    return normalise.axis_from_vector(vec)


def _joint_map_doubts(joint_map: dict) -> list[str]:
    """Notes on a joint map no skeleton explains (a hand-made one, in the Skeleton panel
    or a mapping file): one source joint standing for two common joints, a pelvis on an
    end site. Said, not refused: the person may mean it."""
    notes = []
    by_source: dict[str, list[str]] = {}
    for joint, source in joint_map.items():
        by_source.setdefault(source, []).append(joint)
    for source, joints in by_source.items():
        if len(joints) > 1:
            notes.append(f"{' and '.join(joints)} {'both' if len(joints) == 2 else 'all'} "
                         f"come from the source joint {source}: check the joint map")
    if str(joint_map.get("pelvis", "")).endswith(END):
        notes.append(f"the pelvis comes from an end site ({joint_map['pelvis']}), which "
                     "has no rotation of its own: check the joint map")
    return notes


def joint_choices(path, mapping=None) -> tuple[list[str], dict, dict]:
    """What a BVH file offers a joint map, read from its HIERARCHY alone (fast, and
    also where the map is incomplete): (the source joints a common joint can take,
    End Sites as "Name/end"; common joint -> source joint as the presets and
    ``mapping`` explain it, the unexplained left out; the preset info)."""
    path = Path(path)
    with reader_errors("BVH", path):
        h, _ = parse_hierarchy(_read_text(path), path=path)
    ends = {h.names[j] for j in h.end_sites}
    joint_map, info = explain_bvh(h.names, ends, mapping=mapping, path=path)
    choices = list(h.names) + [n + END for n in h.names if n in ends]
    return choices, joint_map, info
