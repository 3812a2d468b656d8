"""`stylemotion retarget CAPTURE --robot talos|g1 -o OUT.csv [--report REPORT.json] [--rate HZ]`"""
from __future__ import annotations

import json
import sys


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "retarget", help="retarget a capture onto a robot and write the CSV motion",
        description="Whole-body retargeting of a capture (.bvh, .c3d) onto a robot, inside "
                    "its joint band and speed bound; writes the CSV motion contract.")
    parser.add_argument("capture", help="capture file (.bvh or .c3d)")
    parser.add_argument("--robot", default="talos",
                        help="robot name (talos, g1) or path to a robot.toml (default talos)")
    parser.add_argument("-o", "--output", required=True, help="output CSV file")
    parser.add_argument("--report", help="write a JSON report (ratios, slip, tracking, faults)")
    parser.add_argument("--rate", type=float, default=None,
                        help="export rate in Hz (default: the internal 120 Hz)")
    parser.add_argument("--quiet", action="store_true", help="no progress or summary")
    parser.set_defaults(func=run)


def run(args) -> int:
    from stylemotion.capture import load
    from stylemotion.errors import StylemotionError
    from stylemotion.export import write_csv
    from stylemotion.export.csv_motion import check_rate
    from stylemotion.export.atomic import atomic_write
    from stylemotion.retarget import retarget_with_details
    from stylemotion.retarget.report import build_report
    from stylemotion.robot import load_robot

    from stylemotion.export.atomic import check_outputs, check_writable

    check_rate(args.rate, "--rate")
    outputs = {"-o": args.output, "--report": args.report}
    check_outputs(outputs, inputs=[args.capture])
    check_writable(outputs)
    robot = load_robot(args.robot)
    capture = load(args.capture)
    notes = list((capture.metadata or {}).get("notes", []))
    for note in notes:          # the reader's doubts are heard before a long run
        print(f"stylemotion: note: {args.capture}: {note}", file=sys.stderr)

    def progress(done, total):
        if not args.quiet and sys.stderr.isatty():
            print(f"\rretargeting {done}/{total} frames", end="", file=sys.stderr)

    motion, details = retarget_with_details(capture, robot, progress=progress)
    if not args.quiet and sys.stderr.isatty():
        print(file=sys.stderr)
    write_csv(motion, args.output, rate_hz=args.rate)
    report = build_report(motion, robot, details)
    if notes:
        report["capture_notes"] = notes
    if args.report:
        with atomic_write(args.report, "w", encoding="utf-8") as handle:
            json.dump(report, handle, indent=2)
            handle.write("\n")
    if not args.quiet:
        slip = max(report["stance_slip_m_per_s"].values())
        slide = max(report["sole_slide_m_per_s"].values())
        print(f"{robot.name}: {motion.n_frames} frames -> {args.output}; max angle ratio "
              f"{report['max_angle_ratio']:.3f}, max speed ratio {report['max_speed_ratio']:.3f}, "
              f"stance slip {slip:.3f} m/s, sole slide {slide:.3f} m/s, "
              f"{len(motion.faults)} faults")
    return 0
