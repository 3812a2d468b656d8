"""`stylemotion render MOTION.csv --robot talos`: a PNG still or an MP4/GIF video of a
robot motion, rendered offscreen with MuJoCo (headless: EGL, else OSMesa)."""
from __future__ import annotations

import sys



def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "render", help="render a robot motion to a PNG still or an MP4/GIF video",
        description="Render a motion CSV on its robot in MuJoCo, offscreen. Without --video "
                    "a PNG still at --time; with --video the whole motion (or --start..--end).")
    parser.add_argument("motion", metavar="MOTION.csv", help="a Stylemotion motion CSV")
    parser.add_argument("--robot", required=True, help="robot name (talos, g1) or a robot.toml")
    parser.add_argument("--time", type=float, default=None, metavar="T",
                        help="time of the still in seconds, as the file's time column gives "
                             "it (default: its first frame)")
    parser.add_argument("--video", metavar="OUT.mp4",
                        help="write a video (.mp4, .gif, .mkv, .webm, .avi or .mov)")
    parser.add_argument("-o", "--output", metavar="OUT.png", help="the PNG still to write")
    parser.add_argument("--size", default="640x480", help="WIDTHxHEIGHT (default 640x480)")
    parser.add_argument("--fps", type=float, default=30.0, help="video frames per second")
    parser.add_argument("--start", type=float, default=None,
                        help="video start time (s, the file's; default: its first frame)")
    parser.add_argument("--end", type=float, default=None,
                        help="video end time (s, the file's; default: its last frame)")
    parser.add_argument("--camera", default="track", choices=("track", "front"),
                        help="track: follows the robot; front: fixed, facing it")
    parser.add_argument("--fixed-base", action="store_true",
                        help="hold the base where it stands (upper-body motions)")
    parser.add_argument("--zmp", action="store_true", help="draw the planned ZMP")
    parser.add_argument("--support", action="store_true", help="draw the support polygon")
    parser.add_argument("--shadows", action="store_true",
                        help="shadows and reflections (slower in software GL)")
    parser.set_defaults(func=run)


def run(args) -> int:
    # Choose a headless GL back-end before anything imports mujoco.
    from stylemotion.sim.gl import ensure_gl_backend
    ensure_gl_backend()
    from stylemotion.errors import StylemotionError
    from stylemotion.export import read_csv
    from stylemotion.export.atomic import check_outputs, check_writable
    from stylemotion.robot import load_robot
    from stylemotion.sim.render import check_video_options, parse_size, render_still, \
        render_video

    if not args.video and not args.output:
        raise StylemotionError("say where to write: -o OUT.png for a still or --video OUT.mp4")
    # Every name and option is checked before anything is rendered: a -o refused after
    # the video was written left the video behind from a command that exited 2.
    if args.output and not str(args.output).lower().endswith(".png"):
        raise StylemotionError("the still is written as PNG: give -o a .png name",
                               path=args.output)
    size = parse_size(args.size)
    if args.video:
        check_video_options(args.video, args.fps, size)
    check_outputs({"--video": args.video, "-o": args.output}, inputs=[args.motion])
    check_writable({"--video": args.video, "-o": args.output})
    motion = read_csv(args.motion)
    # A file cut from a longer take starts later than 0 s: --time, --start and --end are
    # the file's times (the motion's own run from 0).
    offset = float(motion.metadata.get("time_offset_s", 0.0))
    if args.output:
        _check_time(args.time, motion.duration_s, offset)
    if args.video:
        _check_span(args.start, args.end, motion.duration_s, offset)
    robot = load_robot(args.robot)
    try:
        motion = robot.in_joint_order(motion)
        robot.check_joint_range(motion)
    except StylemotionError as error:       # said with the file it is about
        raise StylemotionError(str(error), path=args.motion) from None
    if offset:
        print(f"stylemotion: note: {args.motion}: its time column starts at {offset:.3f} s: "
              f"--time, --start and --end are the file's times ({offset:.3f} .. "
              f"{offset + motion.duration_s:.3f} s)", file=sys.stderr)
    options = dict(size=size, camera=args.camera, fixed_base=args.fixed_base,
                   show_zmp=args.zmp, show_support=args.support)
    if args.video:
        start = 0.0 if args.start is None else _motion_time(args.start, motion.duration_s,
                                                            offset)
        end = None if args.end is None else _motion_time(args.end, motion.duration_s, offset)
        path = render_video(motion, robot, args.video, fps=args.fps, start_s=start,
                            end_s=end, shadows=args.shadows, **options)
        print(f"wrote {path}")
    if args.output:
        time_s = 0.0 if args.time is None else _motion_time(args.time, motion.duration_s,
                                                            offset)
        path = render_still(motion, robot, args.output, time_s,
                            shadows=args.shadows or not args.video, **options)
        print(f"wrote {path}")
    return 0


def _span(duration_s: float, offset: float = 0.0) -> str:
    return f"the motion lasts {duration_s:.3f} s ({offset:.3f} .. {offset + duration_s:.3f})"


def _motion_time(value: float, duration_s: float, offset: float) -> float:
    """A checked file time as the motion's (from 0), clipped onto it (a hair past the
    end is the last frame)."""
    return min(max(value - offset, 0.0), duration_s)


def _check_time(time_s: float | None, duration_s: float, offset: float = 0.0) -> None:
    """--time inside the file's times, checked before anything is rendered."""
    from stylemotion.errors import StylemotionError

    if time_s is not None and not offset - 1e-9 <= time_s <= offset + duration_s + 1e-6:
        raise StylemotionError(f"--time {time_s:g} is a time outside the motion: "
                               f"{_span(duration_s, offset)}")


def _check_span(start: float | None, end: float | None, duration_s: float,
                offset: float = 0.0) -> None:
    """--start/--end inside the motion (the file's times), start before end (NaN and inf
    failed in numpy's arange; a far end asked for millions of frames), as --time is
    checked."""
    from stylemotion.errors import StylemotionError

    span = _span(duration_s, offset)
    for option, value in (("--start", start), ("--end", end)):
        # a hair past the end is the last frame (times printed with 3 decimals)
        if value is not None and not offset - 1e-9 <= value <= offset + duration_s + 1e-6:
            raise StylemotionError(f"{option} {value:g} is a time outside the motion: {span}")
    first = offset if start is None else start
    last = offset + duration_s if end is None else end
    stop = f"--end ({end:g} s)" if end is not None else f"the end ({last:.3f} s)"
    if not first < last:
        raise StylemotionError(f"--start ({first:g} s) must come before {stop}: {span}")
