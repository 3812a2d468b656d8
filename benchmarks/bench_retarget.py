"""Retargeting speed: frames per second for TALOS on the 63 s Bandai dance at 120 Hz.

Run: .venv/bin/python benchmarks/bench_retarget.py [--robot talos] [--repeat 3]
Prints, per run, the IK-only rate (wall clock and CPU time: on a shared machine the CPU
figure is the steadier one) and the whole ``retarget`` call (targets, IK, tracking
figures); with --repeat N > 1 also the medians, and the load average while measuring.
Goal (issue 3): >= 2,000 IK frames/s on one core.
--set NAME=VALUE overrides a SolverSettings field for trying a setting's speed, e.g.
--set warm_start=1 --set iterations=2 (about 1.4x faster on TALOS, but its output
differs from the default's, and on G1 its worst tracking frames are worse).
--numpy runs the IK's numpy steps instead of the compiled ones (retarget/compiled.py:
the same answers bit for bit; for comparing their speed).
"""
from __future__ import annotations

import argparse
import os
import statistics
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
    parser.add_argument("--numpy", action="store_true",
                        help="the IK's numpy steps, not the compiled ones")
    parser.add_argument("--ik-only", action="store_true", help="skip the whole-retarget timing")
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE",
                        help="a SolverSettings field, e.g. --set warm_start=1 --set iterations=2")
    args = parser.parse_args()

    from stylemotion.capture import load
    from stylemotion.retarget import ik, targets
    from stylemotion.retarget import retarget_with_details
    from stylemotion.robot import load_robot

    from stylemotion.retarget import boxqp
    if args.numpy:
        boxqp._COMPILED[0] = None
    else:   # compiled (or loaded from numba's cache) before timing
        print("IK steps:", "compiled" if boxqp.compiled_kernel() else "numpy (compiled unavailable)")
    capture = load(args.capture)
    robot = load_robot(args.robot)
    n = capture.n_frames
    print(f"capture: {n} frames at {capture.rate_hz:g} Hz "
          f"({capture.duration_s:.1f} s); robot {robot.name} ({robot.n_joints} joints)")
    settings = ik.SolverSettings(strict_contacts=False, qp_solver="pivot") if args.legacy \
        else ik.SolverSettings()
    for item in args.set:
        name, _, value = item.partition("=")
        current = getattr(settings, name)   # AttributeError names a wrong field
        # (a None default is a switch the robot decides: given here, a bool)
        flag = current is None or isinstance(current, bool)
        setattr(settings, name, value.lower() in ("1", "true", "yes") if flag
                else type(current)(value))
    if args.set:
        print("settings:", ", ".join(args.set))
    walls, cpus, wholes, loads = [], [], [], []
    for _ in range(args.repeat):
        started = time.perf_counter()
        tg = targets.build(capture, robot)
        t_targets = time.perf_counter() - started
        started, cpu = time.perf_counter(), time.process_time()
        result = ik.solve(robot, tg, settings)
        t_ik, c_ik = time.perf_counter() - started, time.process_time() - cpu
        walls.append(t_ik)
        cpus.append(c_ik)
        loads.append(os.getloadavg()[0])
        line = (f"targets {t_targets:.2f} s; IK {t_ik:.2f} s = {n / t_ik:.0f} frames/s "
                f"(CPU {c_ik:.2f} s = {n / c_ik:.0f} frames/s; "
                f"{result.solves / n:.2f} box-QP solves per frame)")
        if not args.ik_only:
            started = time.perf_counter()
            retarget_with_details(capture, robot, solver_settings=settings)
            t_all = time.perf_counter() - started
            wholes.append(t_all)
            line += f"; whole retarget {t_all:.2f} s = {n / t_all:.0f} frames/s"
        print(line + f"; load {loads[-1]:.2f}", flush=True)
    if args.repeat > 1:
        wall, cpu = statistics.median(walls), statistics.median(cpus)
        line = (f"median of {args.repeat}: IK {wall:.2f} s = {n / wall:.0f} frames/s "
                f"(CPU {n / cpu:.0f} frames/s)")
        if wholes:
            whole = statistics.median(wholes)
            line += f"; whole retarget {whole:.2f} s = {n / whole:.0f} frames/s"
        print(line + f"; load {statistics.median(loads):.2f}")


if __name__ == "__main__":
    main()
