"""`stylemotion sample folk-dance ... -o OUT.bvh`: write the project's synthetic samples.

The bundled sample is regenerated with::

    stylemotion sample folk-dance --bpm 100 --cycles 4 --seed 0 \\
        -o resources/samples/folk_dance.bvh --project projects/folk_dance.smproj

(the truth JSON goes next to the BVH as ``folk_dance.truth.json`` unless --truth
names another file). ``stylemotion sample ring-toss --player A -n 20 -o DIR`` writes
synthetic ring-toss demonstrations, one BVH per throw.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

from stylemotion.errors import StylemotionError


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "sample", help="write the project's own synthetic sample captures",
        description="Write a synthetic capture (the project's own data, with its exact "
                    "ground truth) as BVH on the common skeleton.")
    kinds = p.add_subparsers(dest="kind", metavar="KIND")
    kinds.required = True

    d = kinds.add_parser("folk-dance", help="a folk-dance-like performance with truth",
                         description="Alternating steps, a squat on beat 1 of every bar, "
                                     "arm keyposes on every second beat.")
    d.add_argument("--bpm", type=float, default=100.0, help="tempo, 60-140 (default 100)")
    d.add_argument("--cycles", type=int, default=4,
                   help="8-beat cycles of the dance (default 4)")
    d.add_argument("--seed", type=int, default=0, help="random seed for the details")
    d.add_argument("-o", "--output", required=True, help="the BVH file to write")
    d.add_argument("--truth", help="ground-truth JSON (default: OUTPUT with .truth.json)")
    d.add_argument("--project", help="also write a minimal project (.smproj) on the sample")
    d.add_argument("--robot", default="talos", help="robot named in --project (default talos)")
    d.set_defaults(func=run_folk_dance)

    r = kinds.add_parser("ring-toss", help="synthetic ring-toss demonstrations of a player",
                         description="Right-handed ring tosses (READY, AIM, FINISH) of one "
                                     "of three synthetic players with distinct styles.")
    r.add_argument("--player", required=True, choices=("A", "B", "C"))
    r.add_argument("-n", type=int, default=20, help="number of throws (default 20)")
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("-o", "--output", required=True,
                   help="folder for ring_toss_<player>_<NN>.bvh files")
    r.set_defaults(func=run_ring_toss)


def _check_output(path: Path, suffix: str) -> None:
    if path.suffix.lower() != suffix:
        raise StylemotionError(f"the output must be a {suffix} file", path=path)


def _check_seed(seed: int) -> None:
    if seed < 0:
        raise StylemotionError(f"--seed must be a whole number of at least 0, not {seed}")


def run_folk_dance(args) -> int:
    from stylemotion.capture.bvh_write import save_bvh
    from stylemotion.export.atomic import atomic_write
    from stylemotion.samples import folk_dance

    if not 60.0 <= args.bpm <= 140.0:
        raise StylemotionError(f"--bpm must be between 60 and 140, not {args.bpm:g}")
    if not 1 <= args.cycles <= 64:
        raise StylemotionError(f"--cycles must be between 1 and 64, not {args.cycles}")
    _check_seed(args.seed)
    out = Path(args.output)
    _check_output(out, ".bvh")
    truth_path = Path(args.truth) if args.truth else out.with_name(out.stem + ".truth.json")
    # every output checked before the first is written (a bad --project left the BVH
    # and the truth behind)
    if args.project:
        _check_output(Path(args.project), ".smproj")
    from stylemotion.export.atomic import check_outputs
    check_outputs({"-o": out, "--truth": truth_path, "--project": args.project})
    sample = folk_dance(args.bpm, args.cycles, args.seed)
    save_bvh(sample.capture, out)
    truth = sample.truth.to_dict()
    truth.update({"name": sample.name, "synthetic": True,
                  "generator": sample.capture.metadata["generator"],
                  "capture": os.path.relpath(out, truth_path.parent).replace(os.sep, "/")})
    with atomic_write(truth_path, "w", encoding="utf-8", newline="\n") as handle:
        json.dump(truth, handle, indent=1)
        handle.write("\n")
    print(f"wrote {out} ({sample.capture.n_frames} frames, {sample.capture.duration_s:.1f} s, "
          f"{len(sample.truth.keypose_times_s)} keyposes) and {truth_path}")
    if args.project:
        project = Path(args.project)
        _check_output(project, ".smproj")
        document = project_document(sample, out, project, robot=args.robot)
        with atomic_write(project, "w", encoding="utf-8", newline="\n") as handle:
            json.dump(document, handle, indent=2)
            handle.write("\n")
        print(f"wrote {project}")
    return 0


def project_document(sample, capture_path: Path, project_path: Path, robot: str = "talos") -> dict:
    """A minimal (format 1) project on the sample: capture path relative to the project
    file, the beat grid and the truth keyposes as detected, unlocked keyposes."""
    rel = os.path.relpath(Path(capture_path).resolve(), Path(project_path).resolve().parent)
    return {
        "format_version": 1,
        "name": "Folk dance (synthetic sample)",
        "capture": rel.replace(os.sep, "/"),
        "robot": robot,
        "beats": {"tempo_bpm": sample.truth.bpm, "offset_s": round(sample.truth.beat_offset_s, 6)},
        "keyposes": [{"time_s": round(float(t), 6), "source": "detected", "locked": False}
                     for t in sample.truth.keypose_times_s],
        "tempo": 1.0,
    }


def run_ring_toss(args) -> int:
    from stylemotion.capture.bvh_write import save_bvh
    from stylemotion.samples import ring_toss

    if not 1 <= args.n <= 500:
        raise StylemotionError(f"-n must be between 1 and 500, not {args.n}")
    _check_seed(args.seed)
    folder = Path(args.output)
    if folder.exists() and not folder.is_dir():
        raise StylemotionError("the output for ring-toss must be a folder", path=folder)
    throws = ring_toss(args.player, args.n, args.seed)
    for k, capture in enumerate(throws, start=1):
        save_bvh(capture, folder / f"ring_toss_{args.player}_{k:02d}.bvh")
    print(f"wrote {len(throws)} ring-toss throws of player {args.player} to {folder}")
    return 0
