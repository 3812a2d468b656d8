"""`stylemotion tempos INPUT [--robot talos|g1] [--tempi 0.5,0.6,...] [--json]`

Which tempos a robot can dance INPUT at: each tempo goes through
``stylemotion.pipeline.generate`` (the path `generate` takes; the capture is retargeted
once, the stages are cached), and a line says whether `generate` would export it or
what the inspector could not fix there. What a choreographer needs when `generate`
refuses a tempo: a walk at the performer's pace is past both robots' leg speeds, and a
slower one may export clean. Nothing is written. Exit status 0 when some tempo exports
clean, 1 when none does, 2 on bad input.
"""
from __future__ import annotations

import json
import sys
import time
from collections import Counter
from pathlib import Path

from stylemotion.errors import StylemotionError

DEFAULT_TEMPI = (0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.5, 2.0)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "tempos", help="which tempos the robot can dance a capture or project at",
        description=__doc__.split("\n\n")[0])
    p.add_argument("input", type=Path, help="capture (.bvh, .c3d) or project (.smproj)")
    p.add_argument("--robot", help="talos or g1 (default: the project's, else talos)")
    p.add_argument("--tempi", default=",".join(f"{t:g}" for t in DEFAULT_TEMPI),
                   help="comma-separated tempo ratios to try (default %(default)s)")
    p.add_argument("--method", choices=("styles", "proportional"),
                   help="styles: the thesis' method (default); proportional: the baseline")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def parse_tempi(text: str) -> list[float]:
    """Positive tempo ratios from '0.8,1.0,1.2', in the order given, without repeats."""
    tempi = []
    for item in str(text).split(","):
        item = item.strip()
        if not item:
            continue
        try:
            value = float(item)
        except ValueError:
            raise StylemotionError(f"--tempi: {item!r} is not a number; give ratios such "
                                   "as 0.8,1.0,1.2") from None
        if not 0 < value < float("inf"):
            raise StylemotionError(f"--tempi: {item} is not a positive tempo ratio")
        if value not in tempi:
            tempi.append(value)
    if not tempi:
        raise StylemotionError("--tempi: give at least one tempo ratio, e.g. 0.8,1.0")
    return tempi


def tempo_row(tempo: float, report: dict, compute_s: float) -> dict:
    """What `generate` would do at ``tempo``, from its report (export's own safety rule,
    check_faults)."""
    from stylemotion.export.report import check_faults

    exports = check_faults(dict(report), allow_faults=False) is None
    remaining = [f for f in report.get("faults", []) if not f.get("fixed", False)]
    return {"tempo": tempo, "exports": exports, "faults_remaining": len(remaining),
            "fault_kinds": dict(sorted(Counter(f.get("kind", "?") for f in remaining).items())),
            "max_angle_ratio": report.get("max_angle_ratio"),
            "max_velocity_ratio": report.get("max_velocity_ratio"),
            "zmp_min_margin_m": report.get("zmp_min_margin_m"),
            "min_leg_distance_m": report.get("min_leg_distance_m"),
            "compute_s": round(compute_s, 3)}


def _line(row: dict) -> str:
    what = ("exports" if row["exports"] else
            f"refused: {row['faults_remaining']} fault(s) left ("
            + ", ".join(f"{k} {n}" for k, n in row["fault_kinds"].items()) + ")")
    figures = []
    for key, label, unit in (("zmp_min_margin_m", "ZMP margin", " m"),
                             ("min_leg_distance_m", "legs", " m"),
                             ("max_angle_ratio", "angle", ""),
                             ("max_velocity_ratio", "speed", "")):
        value = row.get(key)
        if isinstance(value, (int, float)):
            figures.append(f"{label} {value:+.3f}{unit}" if unit else f"{label} {value:.3f}")
    return f"tempo {row['tempo']:<5g} {what}; {', '.join(figures)} ({row['compute_s']:.1f} s)"


def run(args) -> int:
    from stylemotion import pipeline

    tempi = parse_tempi(args.tempi)
    project = pipeline.project_from_input(args.input, robot=args.robot)
    rows, robot_name = [], None
    for tempo in tempi:
        started = time.perf_counter()
        result = pipeline.generate(project, tempo=tempo, method=args.method)
        robot_name = result.robot.name
        rows.append(tempo_row(tempo, result.report, time.perf_counter() - started))
        if not args.json:
            print(_line(rows[-1]), flush=True)
    clean = [row["tempo"] for row in rows if row["exports"]]
    if args.json:
        print(json.dumps({"input": str(args.input), "robot": robot_name, "tempi": rows,
                          "exports_at": clean}, indent=2))
    elif clean:
        print(f"{args.input} on {robot_name}: exports at tempo "
              + ", ".join(f"{t:g}" for t in clean))
    else:
        closest = min(rows, key=lambda row: row["faults_remaining"])
        print(f"{args.input} on {robot_name}: no tempo of these exports; the fewest faults "
              f"at {closest['tempo']:g} ({closest['faults_remaining']})", file=sys.stderr)
    return 0 if clean else 1
