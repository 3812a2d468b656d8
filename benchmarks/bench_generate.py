"""Prints the temporal-scaling ("generate") time for the Bandai dance at 1.2 on TALOS.

Goal (issue 5): under 1.3 s for the 63 s dance on one core (50x faster than the motion).
Retargeting and analysis are the cached stages before it and are timed separately.
Run: .venv/bin/python benchmarks/bench_generate.py [tempo] [--repeat N]
       the first scale() of a choreography (it also finds the source's effort
       lowering, kept on the choreography) and the median of N more (default 3)
     .venv/bin/python benchmarks/bench_generate.py --sample [repeats]
       the sample project (projects/folk_dance.smproj) at 1.0, 1.5 and 2.0 on TALOS and
       G1: median scale() time of the repeats (the choreography built once through the
       pipeline), inspector passes and leg-IK solves, against the 50x goal.
Times are CPU seconds of this process (time.process_time: steadier than wall time when
other work shares the cores) and wall seconds; the load average is printed with them.
"""
from __future__ import annotations

import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BANDAI = ROOT.parent / "shared" / "captures" / "bandai" / "dataset-1_dance-short_normal_001.bvh"


def _timed(fn):
    c, w = time.process_time(), time.perf_counter()
    out = fn()
    return out, time.process_time() - c, time.perf_counter() - w


def _load() -> str:
    return "load %.2f %.2f %.2f" % os.getloadavg()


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
    print(_load())
    for name in ("talos", "g1"):
        ck, capture = pipe.capture(project)
        rk, robot = pipe.robot(project, name)
        sk, source = pipe.retargeted(ck, capture, rk, robot)
        qk, seq = pipe.sequence(project, ck, capture, sk, source)
        chor = pipe.choreography(qk, seq, source, robot)
        scale(chor, robot, 1.0)     # warm the per-robot caches
        for tempo in (1.0, 1.5, 2.0):
            cpu, wall = [], []
            for _ in range(repeats):
                solves[0] = 0
                result, c, w = _timed(lambda: scale(chor, robot, tempo))
                cpu.append(c)
                wall.append(w)
            rep = result.report
            out_s = rep["duration_s"]
            med, wmed = statistics.median(cpu), statistics.median(wall)
            print(f"sample {capture.duration_s:.1f} s, {name}, tempo {tempo}: scale median "
                  f"{med:.3f} s CPU, {wmed:.3f} s wall of {repeats} (min CPU {min(cpu):.3f}; "
                  f"{out_s / med:.0f}x faster than the {out_s:.1f} s output, goal 50x = "
                  f"{out_s / 50:.3f} s); passes {rep['iterations']}, leg-IK solves {solves[0]}")
    print(_load())


def main() -> None:
    args = sys.argv[1:]
    if args and args[0] == "--sample":
        sample(int(args[1]) if len(args) > 1 else 3)
        return
    repeat = 3
    if "--repeat" in args:
        k = args.index("--repeat")
        repeat = int(args[k + 1])
        del args[k:k + 2]
    from stylemotion.capture import load
    from stylemotion.retarget import retarget
    from stylemotion.robot import load_robot
    from stylemotion.tasks import analyse
    from stylemotion.temporal import build_choreography, scale

    tempo = float(args[0]) if args else 1.2
    if not BANDAI.exists():
        print(f"skipped: {BANDAI} not present")
        return
    capture = load(BANDAI)
    robot = load_robot("talos")
    motion, t_retarget, _ = _timed(lambda: retarget(capture, robot))
    chor, t_analyse, _ = _timed(lambda: build_choreography(analyse(capture, None, motion),
                                                           motion, robot))
    print(_load())
    result, c_first, w_first = _timed(lambda: scale(chor, robot, tempo))
    cpu, wall = [], []
    for _ in range(repeat):
        _, c, w = _timed(lambda: scale(chor, robot, tempo))
        cpu.append(c)
        wall.append(w)
    out_s = capture.duration_s / tempo
    rep = result.report
    print(f"Bandai dance {capture.duration_s:.1f} s, TALOS, tempo {tempo}")
    print(f"  retarget (cached stage):   {t_retarget:.2f} s CPU")
    print(f"  analyse + choreography:    {t_analyse:.2f} s CPU")
    print(f"  generate (temporal scale): first {c_first:.2f} s CPU ({w_first:.2f} s wall, "
          f"{out_s / c_first:.1f}x faster than the output motion; goal < 1.3 s)")
    if repeat:
        med = statistics.median(cpu)
        print(f"    again (source effort lowering kept): median {med:.2f} s CPU, "
              f"{statistics.median(wall):.2f} s wall of {repeat} ({out_s / med:.1f}x)")
    print(f"  iterations {rep['iterations']}, modifications {len(rep['modifications'])}, "
          f"max speed ratio {rep['max_velocity_ratio']}, max angle ratio {rep['max_angle_ratio']}, "
          f"ZMP margin {rep['zmp_min_margin_m']} m, min leg distance {rep['min_leg_distance_m']} m")
    print(_load())


if __name__ == "__main__":
    main()
