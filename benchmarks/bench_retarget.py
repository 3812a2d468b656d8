"""Retargeting speed: frames per second for TALOS on the 63 s Bandai dance at 120 Hz.

Run: .venv/bin/python benchmarks/bench_retarget.py [--robot talos] [--repeat 1]
Prints the IK-only rate and the whole ``retarget`` call (targets, IK, tracking figures).
"""
from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")       # one core, honestly
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

DANCE = Path(__file__).resolve().parents[1].parent / "shared/captures/bandai/" \
    "dataset-1_dance-short_normal_001.bvh"


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--robot", default="talos")
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument("--capture", default=str(DANCE))
    parser.add_argument("--legacy", action="store_true",
                        help="the solver as before strict contacts and the hybrid box QP")
    args = parser.parse_args()

    from stylemotion.capture import load
    from stylemotion.retarget import ik, targets
    from stylemotion.retarget import retarget_with_details
    from stylemotion.robot import load_robot

    capture = load(args.capture)
    robot = load_robot(args.robot)
    print(f"capture: {capture.n_frames} frames at {capture.rate_hz:g} Hz "
          f"({capture.duration_s:.1f} s); robot {robot.name} ({robot.n_joints} joints)")
    settings = ik.SolverSettings(strict_contacts=False, qp_solver="pivot") if args.legacy \
        else ik.SolverSettings()
    for _ in range(args.repeat):
        started = time.perf_counter()
        tg = targets.build(capture, robot)
        t_targets = time.perf_counter() - started
        started = time.perf_counter()
        result = ik.solve(robot, tg, settings)
        t_ik = time.perf_counter() - started
        started = time.perf_counter()
        retarget_with_details(capture, robot, solver_settings=settings)
        t_all = time.perf_counter() - started
        n = capture.n_frames
        print(f"targets {t_targets:.2f} s; IK {t_ik:.2f} s = {n / t_ik:.0f} frames/s "
              f"({result.solves / n:.2f} box-QP solves per frame); whole retarget "
              f"{t_all:.2f} s = {n / t_all:.0f} frames/s")


if __name__ == "__main__":
    main()
