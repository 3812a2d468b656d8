"""Prints what temporal scaling leaves on every capture of a folder: the bounds, the
ZMP margin, the closest leg capsules, the fastest a sole flat on the floor moves (the
export's, and the retargeted motion's), the unfixed faults by kind and the STEPs
removed, per robot.

Not a speed benchmark: a generalisation check on captures the suite does not pin
down (the Bandai bows and walks, the C3D trials), so a change that helps one dance
and hurts others shows here.
Run: .venv/bin/python benchmarks/bench_captures.py [--robot talos,g1] [--tempo 1.0]
                                                 [GLOB ...]
     default GLOBs: ../shared/captures/bandai/dataset-1_*.bvh (bows, walks, the dance
     excepted: it has its own benchmark), the first raise-hand trial of each of
     dataset-2's seven styles and ../shared/captures/c3d/*.c3d
"""
from __future__ import annotations

import argparse
import glob
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "captures"
DEFAULT = [str(SHARED / "bandai" / "dataset-1_bow_*.bvh"),
           str(SHARED / "bandai" / "dataset-1_walk_*.bvh"),
           str(SHARED / "bandai" / "dataset-2_raise-up-right-hand_*_001.bvh"),
           str(SHARED / "c3d" / "*.c3d")]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("globs", nargs="*", default=DEFAULT)
    ap.add_argument("--robot", default="talos,g1")
    ap.add_argument("--tempo", type=float, default=1.0)
    args = ap.parse_args()
    import numpy as np

    from stylemotion import balance, pipeline
    from stylemotion.errors import StylemotionError
    from stylemotion.retarget import quality
    files = sorted({f for g in args.globs for f in glob.glob(g)})
    if not files:
        print(f"skipped: no capture matches {args.globs}")
        return
    for robot in args.robot.split(","):
        clean = 0
        print(f"robot {robot}, tempo {args.tempo}: {len(files)} captures")
        for f in files:
            t = time.perf_counter()
            try:
                gen = pipeline.generate(pipeline.project_from_input(Path(f), robot=robot),
                                        tempo=args.tempo, robot=robot)
            except StylemotionError as e:
                print(f"  {Path(f).name:42s} refused: {e}")
                continue
            r = gen.report
            # on the exported motion as an outside check would see it: the ZMP against
            # the soles where the motion puts them (the report's against the planned
            # feet), and the deepest sole corner below the floor
            support = balance.support_track(gen.motion, gen.robot,
                                            contact=gen.motion.metadata["contact"])
            zmp = gen.motion.metadata.get("zmp_measured")
            zmp = balance.zmp_from_motion(gen.motion, gen.robot) if zmp is None else zmp
            down = support.contact.any(axis=1)
            soles = (balance.zmp_margins(np.asarray(zmp)[:, :2], support)[down].min()
                     if down.any() else float("nan"))
            depth = float(support.corners[..., 2].min())
            left = Counter(x["kind"] for x in r["faults"] if not x["fixed"])
            clean += not left
            removed = sum("step removed" in str(m.get("what")) for m in r["modifications"])
            print(f"  {Path(f).name:42s} {r['duration_s']:5.1f} s  angle {r['max_angle_ratio']:.3f}"
                  f"  speed {r['max_velocity_ratio']:.3f}  ZMP margin {r['zmp_min_margin_m']:+8.3f} m"
                  f" (soles {soles:+8.3f})  legs {r['min_leg_distance_m']:+.3f} m"
                  f"  sole {100 * depth:+5.1f} cm  slide {r['max_sole_slide_mps']:.3f} m/s"
                  f" (retargeted {max(quality.sole_slide(gen.source_motion, gen.robot).values()):.3f})"
                  f"  unfixed "
                  f"{dict(left) or 'none'}, steps removed {removed}"
                  f"  ({time.perf_counter() - t:.1f} s)")
        print(f"  {clean} of {len(files)} without an unfixed fault")


if __name__ == "__main__":
    main()
