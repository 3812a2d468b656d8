"""Prints what `generate` leaves at every tempo of a sweep: for each robot and tempo,
the inspector passes, the exported motion's ZMP margin (as the report measures it, and
from accelerations by the 3-point second difference, as a check of the file may take
them), leg clearance, how fast a sole within 5 mm of the floor moves (the report's
max_sole_slide_mps), and the faults left unfixed (the export is refused with any).

Not a speed benchmark: a generalisation check between the tempos the suite pins down
(the sample at 0.5, 0.85, 1.0, 1.2, 1.5, 2.0): a tempo in between was once refused
(G1 at 0.5-0.8 on the bundled sample, 2026-12-25).
Run: .venv/bin/python benchmarks/bench_tempo_sweep.py [INPUT] [--robot talos,g1]
                                                   [--tempos 0.5,0.6,...,2.0]
     INPUT: a capture or project (default the bundled projects/folk_dance.smproj)
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_TEMPOS = "0.5,0.6,0.7,0.8,0.85,0.9,1.0,1.1,1.2,1.3,1.4,1.5,1.6,1.7,1.8,1.9,2.0"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("input", nargs="?", default=str(ROOT / "projects" / "folk_dance.smproj"))
    ap.add_argument("--robot", default="talos,g1")
    ap.add_argument("--tempos", default=DEFAULT_TEMPOS)
    args = ap.parse_args()
    from stylemotion import balance, pipeline
    tempos = [float(x) for x in args.tempos.split(",")]
    for robot in args.robot.split(","):
        clean = 0
        for tempo in tempos:
            started = time.process_time()
            gen = pipeline.generate(pipeline.project_from_input(args.input, robot=robot),
                                    tempo=tempo, robot=robot)
            r = gen.report
            left = [f for f in r["faults"] if not f["fixed"]]
            clean += not left
            m = gen.motion
            support = balance.support_track(m, gen.robot, contact=m.metadata["contact"])
            three_point = balance.zmp_margins(
                balance.zmp_from_motion(m, gen.robot, three_point=True),
                support)[support.contact.any(axis=1)].min()
            kinds = {}
            for f in left:
                kinds[f["kind"]] = max(kinds.get(f["kind"], 0.0), float(f["value"]))
            print(f"{robot:6s} tempo {tempo:4.2f}  passes {r['iterations']:2d}  "
                  f"ZMP margin {r['zmp_min_margin_m']:+.4f} m "
                  f"(3-point {three_point:+.4f})  legs "
                  f"{r['min_leg_distance_m']:+.4f} m  slide {r['max_sole_slide_mps']:.3f} m/s  "
                  + ("clean" if not left else "refused: " + ", ".join(
                      f"{k} {v:.4f}" for k, v in sorted(kinds.items())))
                  + f"  ({time.process_time() - started:.1f} s CPU)", flush=True)
        print(f"{robot}: {clean} of {len(tempos)} tempos export without a fault")


if __name__ == "__main__":
    main()
