"""`stylemotion show INPUT --robot talos --segments DIR` — dance to the band, live.

The live show from the command line: tempo updates arrive while the show runs and
each keypose segment is generated ``--lead`` seconds before it plays (the live
session, stylemotion.temporal.live, paced in real time from the moment the show
starts; the first segment is planned before that).

Tempo in: standard input, one update per line, as it arrives (a terminal, or a pipe
from a beat tracker or a stage controller): ``1.05`` is a tempo ratio to the capture,
``bpm 126`` the music's tempo (divided by the capture's own, its beat grid's median
BPM); a line that is neither is reported on stderr and skipped, the show goes on. Or
``--midi PORT``: a MIDI beat clock (24 ticks per beat; needs mido and a MIDI backend).
Until the first update the show plays at ``--tempo`` (default the project's).

Segments out: each one as soon as it is made, as a CSV of the motion contract
(``--segments DIR``: ``segment_0000.csv`` ..., time from the segment's own start,
each file complete before it is announced) and one JSON line on stdout: segment,
first_keypose, last_keypose, tempo, start_s and end_s in the show, first_frame,
n_frames, compute_s, prepared_s, file — what a robot bridge reads (the same records
as ``live``'s report). At the end, ``-o`` the whole grafted motion and ``--report``
as ``live`` writes them.

Safety first: a segment outside the joint band or the speed bound is not written nor
announced; the show stops before it (exit 1, the faults in the report) unless
``--allow-faults``. ``--no-wait`` runs the show's logic with every wait skipped (a
rehearsal: the tempo lines apply as they happen to have been read).
"""
from __future__ import annotations

import json
import os
import re
import sys
import time
from pathlib import Path

from stylemotion.errors import StylemotionError

SEGMENT_NAME = re.compile(r"segment_\d{4,}\.csv")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "show", help="live show: tempo updates in (stdin or MIDI clock), segments out",
        description=__doc__.split("\n\n")[0])
    p.add_argument("input", type=Path, help="capture (.bvh, .c3d) or project (.smproj)")
    p.add_argument("--robot", help="talos or g1 (default: the project's, else talos)")
    p.add_argument("--midi", metavar="PORT",
                   help="take the tempo from this MIDI input's beat clock (mido)")
    p.add_argument("--tempo", type=float, default=None,
                   help="tempo ratio until the first update (default: the project's)")
    p.add_argument("--lead", type=float, default=0.5,
                   help="generate each segment this many seconds before it plays "
                        "(default 0.5)")
    p.add_argument("--max-change", type=float, default=0.5,
                   help="largest tempo change between segments (default 0.5 = ±50 %%); "
                        "a bigger jump is approached in steps")
    p.add_argument("--planning", choices=("window", "full"), default="window",
                   help="plan a window of keyposes around each segment (the default: "
                        "about 0.1 s a plan) or the whole dance at each tempo change")
    p.add_argument("--segments", type=Path, metavar="DIR",
                   help="write each segment here as it is made (segment_0000.csv ...)")
    p.add_argument("-o", "--output", type=Path, help="the whole show's motion (CSV) at the end")
    p.add_argument("--report", type=Path, help="write the JSON report here at the end")
    p.add_argument("--allow-faults", action="store_true",
                   help="send segments even if they leave the joint band or the speed "
                        "bound (written into the report)")
    p.add_argument("--no-wait", action="store_true",
                   help="skip every wait: the show's logic as fast as the machine goes")
    p.set_defaults(func=run)


def _capture_bpm(chor) -> float | None:
    from stylemotion.temporal.music import capture_bpm
    try:
        return capture_bpm(chor.beats_s)
    except StylemotionError:
        return None


def run(args) -> int:
    from stylemotion import pipeline
    from stylemotion.export.atomic import check_outputs, check_writable
    from stylemotion.export.csv_motion import write_csv
    from stylemotion.export.report import write_report
    from stylemotion.robot.limits import AngleLimit, SpeedLimit
    from stylemotion.temporal.live import FastForwardClock, LiveSession
    from stylemotion.temporal.online import OnlineGenerator
    from stylemotion.temporal.tempo_sources import LineTempo, open_midi_clock
    from stylemotion.temporal.timeline import check_tempo

    outputs = {"-o": args.output, "--report": args.report}
    check_outputs(outputs, inputs=[args.input])
    if not (0.0 <= args.lead <= 60.0):
        raise StylemotionError(f"--lead {args.lead}: give 0 to 60 seconds")
    if args.segments is not None:
        if args.segments.exists() and not args.segments.is_dir():
            raise StylemotionError("--segments is a file; give a folder for the segments",
                                   path=args.segments)
        for option, path in outputs.items():
            if (path is not None and SEGMENT_NAME.fullmatch(Path(path).name)
                    and os.path.realpath(Path(path).parent) == os.path.realpath(args.segments)):
                raise StylemotionError(f"{option} {path} is one of the show's segment files: "
                                       "give another name")
    project = pipeline.project_from_input(args.input, robot=args.robot)
    initial = check_tempo(float(args.tempo if args.tempo is not None else project.tempo))
    # the project's own files too (-o over its capture), and every output writable
    # before the show starts, not found out after it has played
    check_outputs(outputs, inputs=[args.input, *project.files()])
    check_writable(outputs)
    if args.segments is not None:
        try:
            args.segments.mkdir(parents=True, exist_ok=True)
            if not os.access(args.segments, os.W_OK):
                raise PermissionError(13, "permission denied")
        except OSError as error:
            raise StylemotionError(f"cannot make the segments folder: {error.strerror}",
                                   path=args.segments) from None
    gen = OnlineGenerator(project, project.robot, max_change=args.max_change,
                          window=args.planning == "window")
    bpm = _capture_bpm(gen.chor)
    port = None
    if args.midi:
        if bpm is None:
            raise StylemotionError("a MIDI clock gives BPM, and the capture has no beat grid "
                                   "to compare it with; set the project's beats")
        source, port = open_midi_clock(args.midi, bpm)
    else:
        source = LineTempo(sys.stdin, capture_bpm=bpm).start()
    robot = gen.robot
    stopped = []
    announced = []

    def on_segment(motion, info):
        faults = (AngleLimit().find_faults(motion, robot)
                  + SpeedLimit().find_faults(motion, robot))
        if faults and not args.allow_faults:
            stopped.append((info, faults))
            session.stop()
            return
        record = {"segment": info.index, **info.to_dict(), "first_frame": info.first_frame,
                  "n_frames": info.n_frames}
        if args.segments is not None:
            record["file"] = str(write_csv(motion, args.segments
                                           / f"segment_{info.index:04d}.csv"))
        announced.append(record)
        print(json.dumps(record), flush=True)

    started = time.perf_counter()
    session = LiveSession(gen, source, on_segment=on_segment, lead_s=args.lead,
                          initial_tempo=initial, realtime=True,
                          clock=FastForwardClock() if args.no_wait else None)
    try:
        session.run()
    finally:
        if port is not None:
            port.close()
    # the report is the show that played: a refused segment is named, not listed
    sent = len(announced)
    report = gen.report(sent)
    motion = gen.motion(sent) if sent else None
    report["project"] = project.name
    report["n_keyposes"] = gen.n_keyposes
    report["planning"] = args.planning
    report["tempo_source"] = f"midi:{args.midi}" if args.midi else "stdin"
    report["total_s"] = round(time.perf_counter() - started, 4)
    report["segments_sent"] = len(announced)
    report["faults"] = ([] if motion is None else
                        [f.to_dict(motion.rate_hz) for f in
                         AngleLimit().find_faults(motion, robot)
                         + SpeedLimit().find_faults(motion, robot)])
    if args.allow_faults and report["faults"]:
        report["override"] = "--allow-faults: segments outside the bounds were sent"
    if stopped:
        info, faults = stopped[0]
        report["stopped"] = (f"segment {info.index} (keyposes {info.first_keypose}->"
                             f"{info.last_keypose}) leaves the "
                             + " and the ".join(sorted({f.kind for f in faults}))
                             + " bound; not sent")
    if args.report:
        write_report(report, args.report)
    if stopped:
        print(f"stylemotion: the show stopped: {report['stopped']} (--allow-faults sends "
              "it anyway)", file=sys.stderr)
        return 1
    if args.output:
        write_csv(motion, args.output)
    print(f"stylemotion: show done: {len(announced)} segments, tempi "
          f"{sorted(set(gen.tempi))}", file=sys.stderr)
    return 0
