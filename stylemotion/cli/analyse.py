"""`stylemotion analyse CAPTURE`: the capture's task sequence (STEP/STAND, SQUAT,
keyposes on beats, unsupported intervals), as a table or one JSON object."""
from __future__ import annotations

import json
import sys

from stylemotion.errors import StylemotionError


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "analyse", help="recognise the tasks of a capture (steps, squats, keyposes)",
        description="Recognise a capture as tasks: STEP/STAND per foot, SQUATs of the "
                    "waist, keyposes on the music beats, and intervals the task model "
                    "does not describe (jumps, knees or hands on the floor). Without "
                    "--bpm/--beats the tempo is estimated from the motion.")
    p.add_argument("capture", help="a .bvh or .c3d capture")
    p.add_argument("--bpm", type=float, help="music tempo in beats per minute")
    p.add_argument("--offset", type=float, default=None,
                   help="time of the first beat in seconds (with --bpm; default 0)")
    p.add_argument("--beats", help="a beat list file (one time in seconds per beat; "
                                   "text, CSV or JSON)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=run)


def run(args) -> int:
    from stylemotion import beats as beats_mod
    from stylemotion.capture import load
    from stylemotion.tasks import analyse

    if args.bpm is not None and args.beats:
        raise StylemotionError("give either --bpm (with --offset) or --beats, not both")
    if args.offset is not None and args.bpm is None:
        raise StylemotionError("--offset needs --bpm (the tempo the offset belongs to)")
    capture = load(args.capture)
    if args.bpm is not None:
        beats = beats_mod.from_tempo(args.bpm, args.offset or 0.0, capture.duration_s)
    elif args.beats:
        beats = beats_mod.from_list(args.beats)
    else:
        beats = None
    seq = analyse(capture, beats)
    data = seq.to_dict()
    data["capture"] = str(args.capture)
    if args.json:
        json.dump(data, sys.stdout)
        sys.stdout.write("\n")
        return 0
    out = sys.stdout
    out.write(f"{args.capture}: {seq.duration_s:.2f} s, tempo {seq.tempo_bpm:.1f} BPM "
              f"({data['beats_source']}), {len(seq.beats_s)} beats\n")
    if data.get("beats_note"):
        out.write(f"  note: {data['beats_note']}\n")
    out.write(f"  {len(seq.steps)} steps ({sum(s.stylistic for s in seq.steps)} stylistic), "
              f"{len(seq.stands)} stands, {len(seq.squats)} squats, "
              f"{len(seq.keyposes)} keyposes, {len(seq.unsupported)} unsupported\n")
    for s in seq.steps:
        out.write(f"  STEP  {s.foot:<5} {s.start_s:7.3f}-{s.end_s:7.3f} s  stride "
                  f"{s.stride_m:.2f} m  height {100 * s.height_m:4.1f} cm"
                  f"{'  stylistic' if s.stylistic else ''}\n")
    for q in seq.squats:
        out.write(f"  SQUAT {q.start_s:7.3f}-{q.end_s:7.3f} s  deepest {q.time_s:.3f} s  "
                  f"{100 * q.depth_m:.1f} cm\n")
    for u in seq.unsupported:
        out.write(f"  UNSUPPORTED {u.start_s:7.3f}-{u.end_s:7.3f} s  {u.reason}\n")
    out.write("  keyposes: " + ", ".join(f"{k.time_s:.3f}" for k in seq.keyposes) + "\n")
    return 0
