"""`stylemotion render MOTION.csv --robot talos`: a PNG still or an MP4/GIF video of a
robot motion, rendered offscreen with MuJoCo (headless: EGL, else OSMesa)."""
from __future__ import annotations



def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "render", help="render a robot motion to a PNG still or an MP4/GIF video",
        description="Render a motion CSV on its robot in MuJoCo, offscreen. Without --video "
                    "a PNG still at --time; with --video the whole motion (or --start..--end).")
    parser.add_argument("motion", metavar="MOTION.csv", help="a Stylemotion motion CSV")
    parser.add_argument("--robot", required=True, help="robot name (talos, g1) or a robot.toml")
    parser.add_argument("--time", type=float, default=0.0, metavar="T",
                        help="time of the still in seconds (default 0)")
    parser.add_argument("--video", metavar="OUT.mp4", help="write a video (.mp4 or .gif)")
    parser.add_argument("-o", "--output", metavar="OUT.png", help="the PNG still to write")
    parser.add_argument("--size", default="640x480", help="WIDTHxHEIGHT (default 640x480)")
    parser.add_argument("--fps", type=float, default=30.0, help="video frames per second")
    parser.add_argument("--start", type=float, default=0.0, help="video start time (s)")
    parser.add_argument("--end", type=float, default=None, help="video end time (s)")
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
    from stylemotion.robot import load_robot
    from stylemotion.sim.render import parse_size, render_still, render_video

    if not args.video and not args.output:
        raise StylemotionError("say where to write: -o OUT.png for a still or --video OUT.mp4")
    size = parse_size(args.size)
    motion = read_csv(args.motion)
    if args.video:
        _check_span(args.start, args.end, motion.duration_s)
    robot = load_robot(args.robot)
    try:
        motion = robot.in_joint_order(motion)
        robot.check_joint_range(motion)
    except StylemotionError as error:       # said with the file it is about
        raise StylemotionError(str(error), path=args.motion) from None
    options = dict(size=size, camera=args.camera, fixed_base=args.fixed_base,
                   show_zmp=args.zmp, show_support=args.support)
    if args.video:
        path = render_video(motion, robot, args.video, fps=args.fps, start_s=args.start,
                            end_s=args.end, shadows=args.shadows, **options)
        print(f"wrote {path}")
    if args.output:
        if not str(args.output).lower().endswith(".png"):
            raise StylemotionError("the still is written as PNG: give -o a .png name",
                                   path=args.output)
        path = render_still(motion, robot, args.output, args.time,
                            shadows=args.shadows or not args.video, **options)
        print(f"wrote {path}")
    return 0


def _check_span(start: float, end: float | None, duration_s: float) -> None:
    """--start/--end inside the motion, start before end (NaN and inf failed in numpy's
    arange; a far end asked for millions of frames), as --time is checked."""
    from stylemotion.errors import StylemotionError

    span = f"the motion lasts {duration_s:.3f} s (0 .. {duration_s:.3f})"
    for option, value in (("--start", start), ("--end", end)):
        # a hair past the end is the last frame (times printed with 3 decimals)
        if value is not None and not -1e-9 <= value <= duration_s + 1e-6:
            raise StylemotionError(f"{option} {value:g} is a time outside the motion: {span}")
    stop = f"--end ({end:g} s)" if end is not None else f"the end ({duration_s:.3f} s)"
    if not start < (duration_s if end is None else end):
        raise StylemotionError(f"--start ({start:g} s) must come before {stop}: {span}")
