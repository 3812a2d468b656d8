"""`stylemotion live INPUT --robot talos --schedule "0:0.85,9:1.0,14:1.2" -o OUT.csv`

The quasi-online run (thesis experiment 3.4.4): the dance generated keypose segment by
keypose segment (stylemotion.temporal.online), each at the tempo the schedule gives
from its first keypose on, grafted continuously. INPUT is a capture (BVH, C3D) or a
project (.smproj). ``--schedule`` pairs are "keypose index:tempo ratio".

``--audio FILE`` takes the tempo from music instead: the beats are tracked
(stylemotion.beats.from_audio), and each segment plays at the tempo that takes it
from its keypose's music beat to the next one's (stylemotion.temporal.music, the same
rule as ``generate --audio``; the robot holds its first pose until the dance's start
in the music); it runs through the live session
(stylemotion.temporal.live) fed with the audio's tempo map, so a change larger than
the generator allows is approached in allowed steps.

The report (``--report``) has ``segments``: [{first_keypose, last_keypose, tempo,
start_s, end_s, compute_s, ...}] with times in the output motion, and
``max_angle_ratio`` / ``max_velocity_ratio`` of the whole grafted motion. As
``generate``, a grafted motion outside the joint band or the speed bound, with its ZMP
outside the support polygon, its legs into each other or a sole under the floor is not
written (exit 1, the faults in the report) unless ``--allow-faults`` is given.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

from stylemotion.errors import StylemotionError


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "live", help="segment-by-segment generation for a changing tempo",
        description=__doc__.split("\n\n")[0])
    p.add_argument("input", type=Path, help="capture (.bvh, .c3d) or project (.smproj)")
    p.add_argument("--robot", help="talos or g1 (default: the project's, else talos)")
    p.add_argument("--schedule", default=None,
                   help='"keypose:tempo,..." e.g. "0:0.85,9:1.0,14:1.2" (default: the '
                        "project's tempo map, else its tempo)")
    p.add_argument("--audio", type=Path, help="take the tempo from this music file")
    p.add_argument("--bpm-hint", type=float, default=None,
                   help="with --audio: the music's rough tempo in BPM")
    p.add_argument("--max-change", type=float, default=0.5,
                   help="largest tempo change between segments (default 0.5 = ±50 %%)")
    p.add_argument("--window", action="store_true",
                   help="plan only a window around each segment (faster per segment)")
    p.add_argument("-o", "--output", type=Path, required=True, help="output CSV")
    p.add_argument("--report", type=Path, help="write the JSON report here")
    p.add_argument("--allow-faults", action="store_true",
                   help="write the CSV even if the grafted motion leaves the joint band, "
                        "the speed bound, the ZMP bound, the legs' clearance or the floor "
                        "(written into the report)")
    p.set_defaults(func=run)


def parse_schedule(text: str) -> list[tuple[int, float]]:
    entries = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        try:
            k, s = part.split(":")
            entries.append((int(k), float(s)))
        except ValueError:
            raise StylemotionError(f"schedule entry '{part}' is not keypose:tempo "
                                   "(e.g. 9:1.0)") from None
    if not entries:
        raise StylemotionError("the schedule is empty; give keypose:tempo pairs")
    for k, s in entries:
        if k < 0 or not s > 0:
            raise StylemotionError(f"schedule entry {k}:{s}: the keypose index must be >= 0 "
                                   "and the tempo a positive ratio")
    seen = [k for k, _ in entries]
    twice = sorted({k for k in seen if seen.count(k) > 1})
    if twice:
        raise StylemotionError(f"the schedule gives keypose {twice[0]} more than one tempo; "
                               "give each keypose once")
    entries = sorted(entries)
    if entries[0][0] != 0:
        # "2:1.2" alone played the whole dance at 1.2 without a word
        k, s = entries[0]
        raise StylemotionError(f"the schedule starts at keypose {k}: say the tempo from the "
                               f"start too, e.g. \"0:1.0,{k}:{s:g}\"")
    return entries


def audio_feed(path, chor, bpm_hint=None):
    """The music's tempo for the dance (stylemotion.temporal.music.MusicTempo, shared
    with ``generate --audio``): its ``feed`` of timed tempo updates, its report and
    the dance's start in the music."""
    from stylemotion.temporal.music import music_tempo

    music = music_tempo(path, chor.beats_s, chor.keyposes_s, chor.duration_s,
                        bpm_hint=bpm_hint)
    if music.warning:
        print(f"stylemotion: warning: {music.path}: {music.warning}", file=sys.stderr)
    return music


def run(args) -> int:
    from stylemotion import pipeline
    from stylemotion.export.report import check_faults, write_report
    from stylemotion.faults import default_limits
    from stylemotion.robot.limits import find_faults
    from stylemotion.export.csv_motion import write_csv
    from stylemotion.temporal.live import LiveSession
    from stylemotion.temporal.online import OnlineGenerator, schedule_tempo

    from stylemotion.export.atomic import check_outputs, check_writable

    if args.bpm_hint is not None and args.audio is None:
        raise StylemotionError("--bpm-hint is for --audio (the music's rough tempo)")
    outputs = {"-o": args.output, "--report": args.report}
    check_outputs(outputs, inputs=[args.input, args.audio])
    check_writable(outputs)
    project = pipeline.project_from_input(args.input, robot=args.robot)
    check_outputs(outputs, inputs=[args.input, args.audio, *project.files()])
    started = time.perf_counter()
    gen = OnlineGenerator(project, project.robot, max_change=args.max_change,
                          window=args.window)
    extra, music = {}, None
    if args.audio is not None:
        if args.schedule is not None:
            raise StylemotionError("give --schedule or --audio, not both")
        music = audio_feed(args.audio, gen.chor, args.bpm_hint)
        feed, extra = music.feed, music.report()
        motion = LiveSession(gen, feed, initial_tempo=feed[0][1]).run()
    else:
        if args.schedule is not None:       # "" is an empty schedule, said so
            schedule = parse_schedule(args.schedule)
        elif project.tempo_map:
            schedule = project.tempo_spec()
        else:
            schedule = [(0, float(project.tempo))]
        # keypose 0 is the start of the schedule: a dance without keyposes is one
        # segment, played at keypose 0's tempo
        beyond = [k for k, _ in schedule if k >= max(gen.n_keyposes, 1)]
        if beyond:
            have = (f"has keyposes 0..{gen.n_keyposes - 1}" if gen.n_keyposes else
                    "has no keyposes (it is one segment): schedule keypose 0 only, or mark "
                    "keyposes in the app or the project")
            raise StylemotionError(f"schedule keypose {beyond[0]} does not exist: the dance "
                                   f"{have}")
        motion = gen.run(lambda j: schedule_tempo(schedule, j))
    report = gen.report()
    report.update(extra)
    report["project"] = project.name
    report["n_keyposes"] = gen.n_keyposes
    report["planning"] = "window" if args.window else "full"
    report["total_s"] = round(time.perf_counter() - started, 4)
    # safety first, as generate: a grafted motion outside the band or the speed bound,
    # with its ZMP off the feet, its legs into each other or a sole into the floor is
    # not written unless asked for (each segment was planned inside them; the grafts
    # and a window's edge are checked here, on the motion as it is written)
    report["faults"] = [f.to_dict(motion.rate_hz)
                        for f in find_faults(motion, gen.robot, default_limits())]
    if music is not None:
        from stylemotion.temporal.music import with_music_lead_in

        # the robot stands in its first pose until the music reaches the dance's start
        motion, report = with_music_lead_in(motion, report, music.start_s)
    refusal = check_faults(report, args.allow_faults)
    if args.report:
        write_report(report, args.report)
    if refusal:
        print(f"stylemotion: {refusal}", file=sys.stderr)
        return 1
    path = write_csv(motion, args.output)
    print(f"{path}: {len(gen.segments)} segments, tempi {sorted(set(gen.tempi))}, "
          f"max angle ratio {report['max_angle_ratio']:.3f}, "
          f"max speed ratio {report['max_velocity_ratio']:.3f}", file=sys.stdout)
    return 0
