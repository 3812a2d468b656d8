"""`stylemotion generate INPUT --robot talos|g1 --tempo S -o OUT.csv [--report R.json]`

INPUT is a capture (BVH, C3D) or a project (.smproj). The motion goes through
``stylemotion.pipeline.generate``, the same path the app and batch export use.

``--audio FILE`` (instead of ``--tempo``) takes the tempo from music: the beats are
tracked (stylemotion.beats.from_audio) and each keypose lands on the music beat of its
grid beat, each segment at the tempo (a ratio to the capture's own, its beat grid's
median BPM) that takes it from its keypose's beat to the next; the robot holds its
first pose until the dance's start in the music (stylemotion.temporal.music, the same
rule as ``live --audio``). The result is a keypose tempo map (one tempo when the
music's is steady); the report adds ``audio``, ``capture_bpm``, ``music_tempo_map``
([time_s, bpm] pairs), ``music_start_s`` and ``music_lead_in_frames``.
Safety first: a motion with a fault the inspector could not fix is not exported
unless ``--allow-faults`` is given, and then the report says so.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

from stylemotion.errors import StylemotionError


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "generate", help="the dance at a tempo on a robot, inside its limits",
        description=__doc__.split("\n\n")[0])
    p.add_argument("input", type=Path, help="capture (.bvh, .c3d) or project (.smproj)")
    p.add_argument("--robot", help="talos or g1 (default: the project's, else talos)")
    p.add_argument("--tempo", type=float, help="tempo ratio to the capture (1.2 = 20 %% faster)")
    p.add_argument("--audio", type=Path,
                   help="take the tempo (map) from this music file instead of --tempo")
    p.add_argument("--bpm-hint", type=float, default=None,
                   help="with --audio: the music's rough tempo in BPM (settles a tracker "
                        "that hears a groove at half, double or 2/3 of its beat)")
    p.add_argument("--method", choices=("styles", "proportional"),
                   help="styles: the thesis' method (default); proportional: the baseline")
    p.add_argument("-o", "--output", type=Path, required=True,
                   help="output file; its suffix is replaced per format")
    p.add_argument("--format", default=None,
                   help="comma-separated formats (csv, seq, openhrp, gmr, npz, bvh); "
                        "default: from the output suffix, else csv")
    p.add_argument("--rate", type=float, help="export rate in Hz (default 120)")
    p.add_argument("--report", type=Path, help="write the JSON report here")
    p.add_argument("--allow-faults", action="store_true",
                   help="export even if faults remain (written into the report)")
    p.set_defaults(func=run)


def output_stem(output: Path) -> Path:
    """The stem the formats' extensions are put on: ``output`` without a format's
    extension, else as given (-o dance_tempo1.2 wrote dance_tempo1.csv)."""
    from stylemotion.export import FORMATS

    known = {ext for info in FORMATS.values() for ext in info.extensions}
    return output.with_suffix("") if output.suffix.lower() in known else output


def formats_for(output: Path, text: str | None) -> list[str]:
    from stylemotion.export import FORMATS, parse_formats

    if text:
        return parse_formats(text)
    suffix = output.suffix.lower()
    for name, info in FORMATS.items():
        if suffix in info.extensions:
            return [name]
    return ["csv"]


def run(args) -> int:
    from stylemotion import pipeline
    from stylemotion.export import export
    from stylemotion.export.csv_motion import check_rate
    from stylemotion.export.report import check_faults, write_report

    if args.bpm_hint is not None and args.audio is None:
        raise StylemotionError("--bpm-hint is for --audio (the music's rough tempo)")
    if args.audio is not None and args.tempo is not None:
        raise StylemotionError("give --tempo or --audio, not both: --audio takes the tempo "
                               "from the music")
    if args.tempo is not None and not args.tempo > 0:
        raise StylemotionError(f"--tempo must be a positive ratio, not {args.tempo}")
    for option, path, example in (("-o", args.output, "dance.csv"),
                                  ("--report", args.report, "report.json")):
        if path is not None and Path(path).is_dir():
            raise StylemotionError(f"{option} {path} is a folder: give a file name in it, "
                                   f"e.g. {Path(path) / example}")
    formats = formats_for(args.output, args.format)
    check_rate(args.rate, "--rate")
    from stylemotion.export import output_paths
    from stylemotion.export.atomic import check_outputs, check_writable
    outputs = {"-o": output_paths(output_stem(args.output), formats), "--report": args.report}
    check_outputs(outputs, inputs=[args.input, args.audio])
    check_writable(outputs)
    project = pipeline.project_from_input(args.input, robot=args.robot)
    # a project's own files too: -o dance.bvh beside a project on dance.bvh replaced it
    check_outputs(outputs, inputs=[args.input, args.audio, *project.files()])
    started = time.perf_counter()
    tempo, music = args.tempo, None
    if args.audio is not None:
        from stylemotion.temporal.music import music_tempo
        from stylemotion.temporal.online import choreography_of

        # the pipeline's cached stages: generate below reuses this choreography
        chor, _ = choreography_of(project)
        music = music_tempo(args.audio, chor.beats_s, chor.keyposes_s, chor.duration_s,
                            bpm_hint=args.bpm_hint)
        if music.warning:
            print(f"stylemotion: warning: {music.path}: {music.warning}", file=sys.stderr)
        tempo = music.keypose_tempo_map(chor.keyposes_s, chor.duration_s)
    result = pipeline.generate(project, tempo=tempo, method=args.method)
    report = dict(result.report)
    motion = result.motion
    if music is not None:
        from stylemotion.temporal.music import with_music_lead_in

        report.update(music.report())
        # the robot stands in its first pose until the music reaches the dance's start
        motion, report = with_music_lead_in(motion, report, music.start_s)
    report["compute_s"] = round(time.perf_counter() - started, 4)
    for note in report.get("capture_notes", []):
        print(f"stylemotion: note: {args.input}: {note}", file=sys.stderr)
    over = report.get("upper_torque_over_limit") or []
    if over:
        worst = over[0]
        print(f"stylemotion: warning: the plan asks {worst['joint']} for "
              f"{worst['ratio']:.2f}x its URDF effort limit ({len(over)} joint(s) above the "
              "legs over theirs, in the report's upper_torque_over_limit): the servos will "
              "lag there; run simulate before a robot dances it", file=sys.stderr)
    refusal = check_faults(report, args.allow_faults)
    if args.report:
        write_report(report, args.report)
    if refusal:
        print(f"stylemotion: {refusal}", file=sys.stderr)
        print(f"stylemotion: hint: `stylemotion tempos {args.input} --robot "
              f"{result.robot.name}` lists the tempos this dance exports at", file=sys.stderr)
        return 1
    stem = output_stem(args.output)
    written = export(motion, result.robot, stem, formats, rate_hz=args.rate)
    print(f"{', '.join(str(p) for p in written)}: tempo {_tempo_text(report.get('tempo'))}, "
          f"max angle ratio {report.get('max_angle_ratio', float('nan')):.3f}, "
          f"max speed ratio {report.get('max_velocity_ratio', float('nan')):.3f}")
    return 0


def _tempo_text(tempo) -> str:
    if isinstance(tempo, (list, tuple)):
        return "map " + ", ".join(f"{int(k)}:{float(s):.4g}" for k, s in tempo)
    return str(tempo)
