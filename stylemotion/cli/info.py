"""`stylemotion info CAPTURE`: what a capture holds once imported into the common skeleton."""
from __future__ import annotations

import json


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "info", help="describe a capture (BVH or C3D) as Stylemotion imports it",
        description="Load a capture into the common skeleton and print its frames, rates, "
                    "duration, units, up axis, joint map, subject height and filled gaps.")
    parser.add_argument("capture", metavar="CAPTURE", help="a .bvh or .c3d file")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--units", metavar="U", help="length unit of the file (m, cm, mm, inch)")
    parser.add_argument("--up-axis", metavar="A", help="vertical axis of the file (y or z)")
    parser.add_argument("--mapping", metavar="M", help="joint / marker mapping file (TOML)")
    parser.add_argument("--subject", metavar="NAME",
                        help="C3D with several performers: whose markers to read (the "
                             "labels' prefix, e.g. Anna for Anna:LASI)")
    parser.set_defaults(func=run)


def summary(capture) -> dict:
    meta = capture.metadata
    out = {
        "source_path": meta.get("source_path"),
        "source_format": meta.get("source_format"),
        "source_frames": meta.get("source_frames"),
        "source_rate_hz": meta.get("source_rate_hz"),
        "rate_hz": capture.rate_hz,
        "frames": capture.n_frames,
        "duration_s": round(capture.duration_s, 4),
        "units": meta.get("units"),
        "up_axis": meta.get("up_axis"),
        "preset": meta.get("preset"),
        "joint_map": meta.get("joint_map", {}),
        "estimated": meta.get("estimated", {}),
        "height_m": meta.get("height_m"),
        "gaps_filled": meta.get("gaps_filled", []),
        # What the reader changed or doubted (units read from the body size, ignored
        # frame lines, an implausible height): the user must hear it, not find it later.
        "notes": list(meta.get("notes", [])),
    }
    for key in ("subject", "gaps_unfilled", "used_frames", "file_frames", "units_declared",
                "units_from",
                "ignored_extra_frame_lines", "height_warning"):
        if key in meta:
            out[key] = meta[key]
    return out


def run(args) -> int:
    from stylemotion.capture import load

    options = {}
    if args.units:
        options["units"] = args.units
    if args.up_axis:
        options["up_axis"] = args.up_axis
    if args.mapping:
        options["mapping"] = args.mapping
    if args.subject:
        options["subject"] = args.subject
    capture = load(args.capture, **options)
    info = summary(capture)
    if args.json:
        print(json.dumps(info, indent=2, default=_plain))
        return 0
    lines = [
        f"capture      {info['source_path']} ({info['source_format']})",
        f"frames       {info['frames']} at {info['rate_hz']:g} Hz "
        f"(source: {info['source_frames']} at {info['source_rate_hz']:g} Hz)",
        f"duration     {info['duration_s']:.3f} s",
        f"units        {info['units']}{_units_origin(info)}   up axis {info['up_axis']}",
        f"height       {info['height_m']:.3f} m",
        f"preset       {info['preset']}",
        "joint map    " + "\n             ".join(
            f"{common:<15} <- {source}" + ("  (estimated)" if common in info["estimated"] else "")
            for common, source in info["joint_map"].items()),
    ]
    gaps = info["gaps_filled"]
    lines.append(f"gaps filled  {len(gaps)}" + "".join(
        f"\n             {g['marker']}: frames {g['start_frame']}-{g['end_frame']} ({g['duration_s']:.3f} s)"
        for g in gaps[:20]) + ("\n             ..." if len(gaps) > 20 else ""))
    if info.get("gaps_unfilled"):
        lines.append(f"gaps left    {len(info['gaps_unfilled'])} longer than the fill limit "
                     f"(capture cut to frames {info['used_frames'][0]}-{info['used_frames'][1]})")
    warning = info.get("height_warning")
    lines += [f"note         {note}" for note in info["notes"] if note != warning]
    if warning:
        lines.append(f"warning      {warning}")
    print("\n".join(lines))
    return 0


def _units_origin(info) -> str:
    if info.get("units_from") == "body size":
        return f" (POINT:UNITS says {info['units_declared']}; read from the body size)"
    return ""


def _plain(value):
    try:
        return value.item()
    except AttributeError:
        return str(value)
