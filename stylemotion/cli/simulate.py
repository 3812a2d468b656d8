"""`stylemotion simulate MOTION.csv --robot talos --report SIM.json`: the physics check.

Exit status 0 when the robot stayed up, 1 when it fell (2 for a user error)."""
from __future__ import annotations

import argparse
import json
import sys


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "simulate", help="play a motion in MuJoCo physics and report whether the robot falls",
        description="Play a motion CSV as servo targets on the simulated robot, starting with "
                    "the feet exactly on the floor. Reports fall (and when), foot slip, ZMP "
                    "error against the planned ZMP and joint tracking error. Exit status 0: "
                    "stayed up; 1: fell.")
    parser.add_argument("motion", metavar="MOTION.csv", help="a Stylemotion motion CSV")
    parser.add_argument("--robot", required=True, help="robot name (talos, g1) or a robot.toml")
    parser.add_argument("--report", metavar="SIM.json", help="write the report as JSON")
    parser.add_argument("--series", action="store_true",
                        help="include per-frame series (base height, ZMPs, errors) in the report")
    parser.add_argument("--feedforward", action=argparse.BooleanOptionalAction, default=True,
                        help="add the plan's inverse-dynamics torques to the position servos, "
                             "as the robot's controller does (default: on)")
    parser.add_argument("--stabilizer", action=argparse.BooleanOptionalAction, default=True,
                        help="the robot's balance layer: capture-point feedback through the "
                             "ankles (default: on)")
    parser.add_argument("--fixed-base", action="store_true",
                        help="hold the base where it stands (upper-body motions)")
    parser.add_argument("--no-torque-limits", action="store_true",
                        help="lift the URDF effort limits of the joints")
    parser.add_argument("--fall-height", type=float, default=None, metavar="FRACTION",
                        help="fallen when the base sinks below this fraction of its start "
                             "height (default 0.5)")
    parser.set_defaults(func=run)


def run(args) -> int:
    from stylemotion.sim.gl import ensure_gl_backend
    ensure_gl_backend()
    from stylemotion.errors import StylemotionError
    from stylemotion.export import read_csv
    from stylemotion.export.atomic import atomic_write
    from stylemotion.robot import load_robot
    from stylemotion.sim.rollout import FALL_HEIGHT_FRACTION, rollout

    fraction = FALL_HEIGHT_FRACTION if args.fall_height is None else args.fall_height
    if not 0.0 < fraction < 1.0:
        raise StylemotionError(f"--fall-height must be between 0 and 1, not {fraction}")
    from stylemotion.export.atomic import check_outputs
    check_outputs({"--report": args.report}, inputs=[args.motion])
    motion = read_csv(args.motion)
    robot = load_robot(args.robot)
    try:
        motion = robot.in_joint_order(motion)
        robot.check_joint_range(motion)
    except StylemotionError as error:       # said with the file it is about
        raise StylemotionError(str(error), path=args.motion) from None
    report = rollout(motion, robot, feedforward=args.feedforward, fixed_base=args.fixed_base,
                     stabilizer=args.stabilizer,
                     torque_limits=not args.no_torque_limits, fall_height_fraction=fraction)
    result = report.to_dict(series=args.series)
    result["motion"] = str(args.motion)
    # a file cut from a longer take: the report's times run from its first frame
    offset = float(motion.metadata.get("time_offset_s", 0.0))
    if offset:
        result["time_offset_s"] = offset
        print(f"stylemotion: note: {args.motion}: its time column starts at {offset:.3f} s; "
              "the times below and in the report are from its first frame (add "
              f"{offset:.3f} s for the file's)", file=sys.stderr)
    if args.report:
        with atomic_write(args.report, "w", encoding="utf-8") as handle:
            json.dump(result, handle, indent=2)
            handle.write("\n")
    if report.fell:
        at = f" (file time {report.fell_at_s + offset:.3f} s)" if offset else ""
        print(f"FELL at {report.fell_at_s:.3f} s{at}: {report.fall_reason}")
    else:
        print(f"stayed up for {report.duration_s:.3f} s")
    print(f"min base height {report.min_base_height_m:.3f} m, max foot slip "
          f"{report.max_foot_slip_m * 1000:.1f} mm, ZMP RMS error "
          f"{report.zmp_rms_error_m * 1000:.1f} mm, max tracking error "
          f"{report.max_tracking_error_rad:.4f} rad ({report.worst_tracked_joint}), planned "
          f"torque up to {report.max_torque_ratio:.2f}x the effort limit "
          f"({report.worst_torque_joint})")
    return 1 if report.fell else 0
