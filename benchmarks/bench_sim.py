"""Simulation figures on this machine: offscreen rendering frames/s at 640x480
(goal >= 30) and physics rollout speed as a multiple of real time (goal >= 5x).

    .venv/bin/python benchmarks/bench_sim.py [--robot talos] [--frames 120]
"""
from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

from stylemotion.robot import load_robot  # noqa: E402
from stylemotion.sim import probes, rollout, scene  # noqa: E402
from stylemotion.sim.render import Renderer  # noqa: E402


def bench_render(robot, frames: int, shadows: bool) -> float:
    motion = probes.sway(robot, duration_s=frames / 120.0)
    with Renderer(scene(robot), 640, 480, shadows=shadows) as renderer:
        renderer.frame()                              # warm-up (context, textures)
        start = time.perf_counter()
        count = sum(1 for _ in renderer.motion_frames(motion))
        return count / (time.perf_counter() - start)


def bench_rollout(robot, duration_s: float, feedforward: bool) -> float:
    motion = probes.sway(robot, duration_s=duration_s)
    scene(robot)                                      # compile once, outside the timing
    start = time.perf_counter()
    report = rollout(motion, robot, feedforward=feedforward)
    elapsed = time.perf_counter() - start
    return report.simulated_s / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--robot", action="append", help="talos, g1 (default both)")
    parser.add_argument("--frames", type=int, default=120)
    parser.add_argument("--duration", type=float, default=10.0)
    args = parser.parse_args()
    print(f"MUJOCO_GL={os.environ['MUJOCO_GL']}")
    for name in args.robot or ["talos", "g1"]:
        robot = load_robot(name)
        fps = bench_render(robot, args.frames, shadows=False)
        fps_shadows = bench_render(robot, max(args.frames // 4, 10), shadows=True)
        print(f"{name}: render 640x480 {fps:.1f} frames/s (goal >= 30); "
              f"with shadows/reflection {fps_shadows:.1f} frames/s")
        for feedforward in (False, True):
            speed = bench_rollout(robot, args.duration, feedforward)
            print(f"{name}: rollout {args.duration:.0f} s sway, feedforward={feedforward}: "
                  f"{speed:.1f}x real time (goal >= 5x)")


if __name__ == "__main__":
    main()
