"""Prints the temporal-scaling ("generate") time for the Bandai dance at 1.2 on TALOS.

Goal (issue 5): under 1.3 s for the 63 s dance on one core (50x faster than the motion).
Retargeting and analysis are the cached stages before it and are timed separately.
Run: .venv/bin/python benchmarks/bench_generate.py [tempo]
     .venv/bin/python benchmarks/bench_generate.py --sample [repeats]
       the sample project (projects/folk_dance.smproj) at 1.0, 1.5 and 2.0 on TALOS and
       G1: median scale() time of the repeats (the choreography built once through the
       pipeline), inspector passes and leg-IK solves, against the 50x goal.
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BANDAI = ROOT.parent / "shared" / "captures" / "bandai" / "dataset-1_dance-short_normal_001.bvh"


def sample(repeats: int = 3) -> None:
    from stylemotion import pipeline
    from stylemotion.temporal import kinematics, scale

    solves = [0]
    solve = kinematics.LegIK.solve

    def counted(self, *args, **kwargs):
        solves[0] += 1
        return solve(self, *args, **kwargs)
    kinematics.LegIK.solve = counted
    pipe = pipeline.Pipeline()
    project = pipeline.project_from_input(ROOT / "projects" / "folk_dance.smproj")
    for name in ("talos", "g1"):
        ck, capture = pipe.capture(project)
        rk, robot = pipe.robot(project, name)
        sk, source = pipe.retargeted(ck, capture, rk, robot)
        qk, seq = pipe.sequence(project, ck, capture, sk, source)
        chor = pipe.choreography(qk, seq, source, robot)
        scale(chor, robot, 1.0)     # warm the per-robot caches
        for tempo in (1.0, 1.5, 2.0):
            times = []
            for _ in range(repeats):
                solves[0] = 0
                t = time.perf_counter()
                result = scale(chor, robot, tempo)
                times.append(time.perf_counter() - t)
            rep = result.report
            out_s = rep["duration_s"]
            med = sorted(times)[len(times) // 2]
            print(f"sample {capture.duration_s:.1f} s, {name}, tempo {tempo}: scale median "
                  f"{med:.3f} s of {repeats} (min {min(times):.3f}; {out_s / med:.0f}x faster "
                  f"than the {out_s:.1f} s output, goal 50x = {out_s / 50:.3f} s); "
                  f"passes {rep['iterations']}, leg-IK solves {solves[0]}")


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--sample":
        sample(int(sys.argv[2]) if len(sys.argv) > 2 else 3)
        return
    from stylemotion.capture import load
    from stylemotion.retarget import retarget
    from stylemotion.robot import load_robot
    from stylemotion.tasks import analyse
    from stylemotion.temporal import build_choreography, scale

    tempo = float(sys.argv[1]) if len(sys.argv) > 1 else 1.2
    if not BANDAI.exists():
        print(f"skipped: {BANDAI} not present")
        return
    capture = load(BANDAI)
    robot = load_robot("talos")
    t = time.perf_counter()
    motion = retarget(capture, robot)
    t_retarget = time.perf_counter() - t
    t = time.perf_counter()
    seq = analyse(capture, None, motion)
    chor = build_choreography(seq, motion, robot)
    t_analyse = time.perf_counter() - t
    t = time.perf_counter()
    result = scale(chor, robot, tempo)
    t_scale = time.perf_counter() - t
    rep = result.report
    print(f"Bandai dance {capture.duration_s:.1f} s, TALOS, tempo {tempo}")
    print(f"  retarget (cached stage):   {t_retarget:.2f} s")
    print(f"  analyse + choreography:    {t_analyse:.2f} s")
    print(f"  generate (temporal scale): {t_scale:.2f} s  "
          f"({capture.duration_s / tempo / t_scale:.1f}x faster than the output motion; goal < 1.3 s)")
    print(f"  iterations {rep['iterations']}, modifications {len(rep['modifications'])}, "
          f"max speed ratio {rep['max_velocity_ratio']}, max angle ratio {rep['max_angle_ratio']}, "
          f"ZMP margin {rep['zmp_min_margin_m']} m, min leg distance {rep['min_leg_distance_m']} m")


if __name__ == "__main__":
    main()
