"""`stylemotion style extract|imitate|classify|blend` — person-specific spatial style
(THESIS-NOTES §F)."""
from __future__ import annotations

import json
import sys
from pathlib import Path


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "style", help="person-specific spatial style: extract, imitate, classify, blend",
        description="Spatial motion style (thesis ch. 4): style parameters from many "
                    "demonstrations, a robot motion imitating them within its limits, "
                    "recognition and interpolation of styles.")
    sub = parser.add_subparsers(dest="style_command", metavar="SUBCOMMAND")
    sub.required = True

    p = sub.add_parser("extract", help="style parameters from demonstrations")
    p.add_argument("demos", nargs="+", help="demonstration captures (.bvh, .c3d)")
    p.add_argument("--task", required=True, choices=["ringtoss", "raise-hand"])
    p.add_argument("--name", default="", help="style name (default: the output file's stem)")
    p.add_argument("-o", "--output", required=True, help="style JSON file to write")
    p.set_defaults(func=run_extract)

    p = sub.add_parser("imitate", help="robot motion imitating a style within its limits")
    p.add_argument("style", help="style JSON file")
    p.add_argument("--robot", default="talos", help="robot name (talos, g1) or robot.toml")
    p.add_argument("--goal", type=float, default=2.5, help="ring-toss goal distance, m")
    p.add_argument("--lambda-ring", type=float, default=None, help="λ1 (default 1e5 per m²)")
    p.add_argument("--lambda-limits", type=float, default=None, help="λ2 (default 1e4)")
    p.add_argument("--drag", type=float, default=0.0,
                   help="quadratic air drag of the ring, 1/m (default 0: the thesis' model)")
    p.add_argument("--hard", action="store_true",
                   help="limits, contacts and the landing as hard constraints (SLSQP)")
    p.add_argument("--weight", action="append", default=[], metavar="PARAMETER=W",
                   help="weight of a skill parameter in E_style, e.g. duration=4 or "
                        "hand_z=2 (repeatable; default 1 each)")
    p.add_argument("-o", "--output", required=True, help="output CSV motion")
    p.add_argument("--report", help="JSON report of the optimisation")
    p.add_argument("--allow-faults", action="store_true",
                   help="write the motion even when it goes beyond the robot's angle band "
                        "or speed bound (the report says so)")
    p.set_defaults(func=run_imitate)

    p = sub.add_parser("classify", help="the most likely style of each demonstration")
    p.add_argument("demos", nargs="+", help="demonstration captures")
    p.add_argument("--styles", nargs="+", required=True, help="style JSON files")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=run_classify)

    p = sub.add_parser("blend", help="a style between two styles")
    p.add_argument("a", help="style JSON (weight 0)")
    p.add_argument("b", help="style JSON (weight 1)")
    p.add_argument("--weight", type=float, required=True, help="0 = a, 1 = b")
    p.add_argument("--method", default="wasserstein", choices=["wasserstein", "mixture"],
                   help="wasserstein: mean and std linear (default); mixture: moment "
                        "matching of the two-component mixture")
    p.add_argument("-o", "--output", required=True)
    p.set_defaults(func=run_blend)


def _tracks(paths):
    from stylemotion.capture import load
    from stylemotion.spatial.taskmodel import track_from_capture
    return [track_from_capture(load(p), name=str(p)) for p in paths]


def run_extract(args) -> int:
    from stylemotion.export.atomic import check_outputs
    from stylemotion.spatial.style import extract_style
    check_outputs({"-o": args.output}, inputs=args.demos)   # a demo overwritten by the style
    style = extract_style(args.task, _tracks(args.demos), args.name or Path(args.output).stem)
    style.save(args.output)
    for r in style.rejected:
        print(f"stylemotion: {r['demo']} does not fit {args.task}: {r['reason']}", file=sys.stderr)
    print(f"{args.output}: {len(style.demonstrations)} demonstrations, "
          f"{len(style.rejected)} rejected")
    return 0


def run_imitate(args) -> int:
    from stylemotion.export import write_csv
    from stylemotion.export.atomic import atomic_write
    from stylemotion.robot import load_robot
    from stylemotion.spatial.optimise import imitate
    from stylemotion.spatial.style import load_style
    from stylemotion.errors import StylemotionError
    weights = {}
    for item in args.weight:
        name, _, value = item.partition("=")
        try:
            weights[name.strip()] = float(value)
        except ValueError:
            raise StylemotionError(f"--weight {item}: give PARAMETER=NUMBER, e.g. "
                                   "duration=4") from None
    from stylemotion.export.atomic import check_outputs
    check_outputs({"-o": args.output, "--report": args.report}, inputs=[args.style])
    style = load_style(args.style)
    robot = load_robot(args.robot)
    result = imitate(style, robot, goal_m=args.goal, lambda_ring=args.lambda_ring,
                     lambda_limits=args.lambda_limits, hard=args.hard, drag=args.drag,
                     weights=weights)
    if result.solver.get("feasible") is False:
        v = result.solver["violation"]["kept"]
        print(f"stylemotion: warning: --hard found no motion meeting every constraint "
              f"(the landing, band, speed and clearance; worst violation {v:.3g}, "
              f"report solver.feasible false): the least violating one is kept",
              file=sys.stderr)
    # The export safety rule of `generate` (stylemotion.export.report.check_faults): a
    # motion beyond the robot's bounds is not written unless --allow-faults. The soft
    # mode only pays for the excess, so a goal out of reach (or λ2 = 0) gets one.
    refusal = _limit_refusal(result, robot, args)
    if args.report:
        with atomic_write(Path(args.report), "w") as handle:
            json.dump(result.report, handle, indent=1, default=float)
    if refusal:
        print(f"stylemotion: {refusal}", file=sys.stderr)
        return 1
    write_csv(result.motion, args.output)
    if result.report["exported_despite_faults"]:
        print(f"stylemotion: warning: {args.output} goes beyond the robot's bounds "
              f"({result.report['faults_remaining']} fault(s), see the report); written "
              "because of --allow-faults", file=sys.stderr)
    c = result.report["constraints"]
    line = (f"{args.output}: {result.motion.n_frames} frames, E_style "
            f"{result.terms['E_style']:.2f}, angle ratio {c['max_angle_ratio']:.3f}, "
            f"speed ratio {c['max_speed_ratio']:.3f}")
    if "ring" in result.report:
        line += f", ring {result.report['ring']['distance_to_goal_m'] * 100:.1f} cm from the goal"
    print(line)
    return 0


def _limit_refusal(result, robot, args) -> str | None:
    """Measure the motion to be written against the robot's angle band and speed bound
    (the checks `generate` exports under), record the faults in the report and return
    why it must not be written, or None."""
    from stylemotion.export.report import check_faults
    from stylemotion.robot.limits import AngleLimit, SpeedLimit
    motion, report = result.motion, result.report
    faults, over = [], []
    for limit, what in ((AngleLimit(), "angle band"), (SpeedLimit(), "speed bound")):
        found = limit.find_faults(motion, robot)
        faults += found
        if found:
            worst = max(found, key=lambda f: f.value - f.bound)
            over.append(f"{what}: ratio {limit.max_ratio(motion, robot):.3f} "
                        f"({worst.subject}) against {worst.bound:.2f}, "
                        f"{worst.value - worst.bound:.3f} over")
    report["faults"] = [f.to_dict(motion.rate_hz) for f in faults]
    if check_faults(report, args.allow_faults) is None:
        return None
    return (f"refusing to write {args.output}: the motion goes beyond the robot's "
            + "; ".join(over) + ". Ask for less (a nearer goal, a larger --lambda-limits) "
            "or pass --allow-faults to write it anyway (the report records that)")


def run_classify(args) -> int:
    from stylemotion.spatial.style import classify, load_style
    from stylemotion.spatial.taskmodel import NoFit, task_model
    styles = [load_style(p) for p in args.styles]
    model = task_model(styles[0].task_model)
    out = []
    for track in _tracks(args.demos):
        try:
            skills = model.skills(track)
        except NoFit as reason:
            out.append({"demo": track.name, "style": None, "reason": str(reason),
                        "log_likelihood": {}})
            continue
        best, ll = classify(skills, styles)
        out.append({"demo": track.name, "style": best, "log_likelihood": ll})
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        for row in out:
            print(f"{row['demo']}: {row['style'] or 'does not fit: ' + row['reason']}")
    return 0


def run_blend(args) -> int:
    from stylemotion.export.atomic import check_outputs
    from stylemotion.spatial.style import blend, load_style
    check_outputs({"-o": args.output}, inputs=[args.a, args.b])
    style = blend(load_style(args.a), load_style(args.b), args.weight, args.method,
                  name=Path(args.output).stem)
    style.save(args.output)
    print(f"{args.output}: {args.method} blend, weight {args.weight:g}")
    return 0
