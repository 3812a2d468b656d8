"""`stylemotion batch PROJECTS_OR_GLOBS... -o OUTDIR [--tempos 0.85,1,1.2] [--robots talos,g1]
[--formats csv,seq] [--jobs N | --scheduler ADDRESS] [--rate HZ] [--allow-faults]
[--method styles|proportional]`

Every project at every tempo on every robot, through the same path as
``stylemotion generate``. Files go to OUTDIR/<project>/<robot>/<project>_<robot>_x<tempo>
plus the formats' extensions, with a .report.json beside them. Outputs newer than their
inputs are skipped; a failed project never stops the others; the exit status is 1 if
anything failed. Details: ``stylemotion.batch``.
"""
from __future__ import annotations

import sys
from pathlib import Path

from stylemotion.errors import StylemotionError


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "batch", help="export many projects at several tempos on several robots",
        description=__doc__.split("\n\n")[1].replace("\n", " "))
    p.add_argument("projects", nargs="+", metavar="PROJECTS_OR_GLOBS",
                   help="project files (.smproj), folders holding them, or glob patterns "
                        "(quote them; ** searches sub-folders)")
    p.add_argument("-o", "--output", type=Path, required=True, metavar="OUTDIR",
                   help="output folder")
    p.add_argument("--tempos", type=_tempos, metavar="S,S,...",
                   help="tempo ratios, e.g. 0.85,1,1.2 (default: each project's own tempo, "
                        "or its export presets')")
    p.add_argument("--robots", type=_names, metavar="ROBOT,...",
                   help="robots, e.g. talos,g1 (default: each project's robot, or its "
                        "export presets')")
    p.add_argument("--formats", metavar="FORMAT,...",
                   help="csv, seq, openhrp, gmr, npz, bvh (default: the project's export "
                        "presets', else csv)")
    p.add_argument("--rate", type=float, metavar="HZ",
                   help="export rate in Hz (default: the preset's, else 120)")
    p.add_argument("--method", choices=("styles", "proportional"),
                   help="styles: the thesis' method (default: each project's); "
                        "proportional: the baseline")
    p.add_argument("--allow-faults", action="store_true",
                   help="export even if faults remain (the report says so)")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--jobs", "-j", type=int, default=1, metavar="N",
                       help="worker processes on this machine (default 1)")
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="run on a Dask distributed cluster, e.g. tcp://host:8786 "
                            "(its workers must see the files at the same paths)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def _tempos(text: str) -> list[float]:
    import argparse
    values = []
    for item in (i.strip() for i in text.split(",")):
        if not item:
            continue
        try:
            value = float(item)
        except ValueError:
            raise argparse.ArgumentTypeError(f"'{item}' is not a number") from None
        if not value > 0 or value == float("inf"):
            raise argparse.ArgumentTypeError(f"a tempo is a positive ratio, not {item}")
        if value not in values:
            values.append(value)
    if not values:
        raise argparse.ArgumentTypeError("give at least one tempo")
    return values


def _names(text: str) -> list[str]:
    import argparse
    names = list(dict.fromkeys(i.strip() for i in text.split(",") if i.strip()))
    if not names:
        raise argparse.ArgumentTypeError("give at least one robot")
    return names


def run(args) -> int:
    from stylemotion.batch import run_batch, start_workers_early

    if args.jobs > 1 and args.scheduler is None:
        start_workers_early()
    from stylemotion.export import parse_formats
    from stylemotion.export.csv_motion import check_rate

    formats = parse_formats(args.formats) if args.formats else None
    if args.jobs < 1:
        raise StylemotionError(f"--jobs must be at least 1, not {args.jobs}")
    check_rate(args.rate, "--rate")
    try:
        result = run_batch(args.projects, args.output, tempos=args.tempos,
                           robots=args.robots, formats=formats, rate_hz=args.rate,
                           method=args.method, allow_faults=args.allow_faults,
                           jobs=args.jobs, scheduler=args.scheduler,
                           progress=not args.no_progress)
    except KeyboardInterrupt as interrupt:
        partial = interrupt.args[0] if interrupt.args else None
        if partial is not None:
            _print(partial)
        raise KeyboardInterrupt() from None
    _print(result)
    return result.exit_status


def _print(result) -> None:
    for line in result.lines():
        print(line)
    print(result.summary(), file=sys.stderr)
