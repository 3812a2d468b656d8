"""Simulation figures on this machine: offscreen rendering frames/s at 640x480
(goal >= 30) and physics rollout speed as a multiple of real time (goal >= 5x).

    .venv/bin/python benchmarks/bench_sim.py [--robot talos] [--frames 120] [--compare]

Rendering: frames of a sway motion through ``Renderer.motion_frames`` (the preview's
path: kinematics, scene update, mjr_render, pixel read-back), and where a frame's
time goes: ``render+read`` (mjr_render and glReadPixels, timed by re-rendering the
current scene) and ``floor+sky`` (a frame with the robot hidden). ``--compare``
renders, interleaved frame by frame so that other load on the CPU hits both alike,
the scene with its visual meshes vertex-clustered like the collision meshes (the
scene before visual decimation).
"""
from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from stylemotion.robot import load_robot  # noqa: E402
from stylemotion.sim import probes, qpos_from_motion, rollout, scene  # noqa: E402
from stylemotion.sim.render import Renderer  # noqa: E402

SIZE = (640, 480)


def visual_faces(model) -> int:
    import mujoco
    mesh = (model.geom_group == 1) & (model.geom_type == mujoco.mjtGeom.mjGEOM_MESH)
    return int(model.mesh_facenum[model.geom_dataid[mesh]].sum())


def bench_render(robot, frames: int, shadows: bool) -> dict:
    """Frames/s over ``frames`` frames of a sway, plus a per-stage breakdown (ms)."""
    motion = probes.sway(robot, duration_s=frames / 120.0)
    with Renderer(scene(robot), *SIZE, shadows=shadows) as renderer:
        renderer.frame()                              # warm-up (context, textures)
        start = time.perf_counter()
        count = sum(1 for _ in renderer.motion_frames(motion))
        fps = count / (time.perf_counter() - start)
        out = {"fps": fps, "faces": visual_faces(renderer.model)}
        if shadows:
            return out
        qpos = qpos_from_motion(renderer.model, motion)
        frame_ms, render_ms, empty_ms = [], [], []
        for q in qpos[::max(1, len(qpos) // 30)]:
            t0 = time.perf_counter()
            renderer.frame(q)
            t1 = time.perf_counter()
            renderer._renderer.render()               # the same scene again: GL only
            t2 = time.perf_counter()
            renderer.show_robot = False
            renderer.frame(q)
            renderer.show_robot = True
            t3 = time.perf_counter()
            frame_ms.append(t1 - t0)
            render_ms.append(t2 - t1)
            empty_ms.append(t3 - t2)
        frame, render = 1e3 * np.median(frame_ms), 1e3 * np.median(render_ms)
        out.update(frame_ms=frame, render_ms=render, other_ms=max(frame - render, 0.0),
                   empty_ms=1e3 * np.median(empty_ms))
        return out


def compare_render(robot, frames: int) -> dict:
    """Median frame time (ms) of the scene and of its clustered-visuals variant,
    frame by frame alternately."""
    motion = probes.sway(robot, duration_s=frames / 120.0)
    variants = {"decimated visuals": scene(robot),
                "clustered visuals": scene(robot, visual_face_fraction=0.0)}
    renderers = {name: Renderer(model, *SIZE) for name, model in variants.items()}
    try:
        times = {name: [] for name in renderers}
        qpos = qpos_from_motion(variants["decimated visuals"], motion)
        for r in renderers.values():
            r.frame(qpos[0])
        for q in qpos:
            for name, r in renderers.items():
                start = time.perf_counter()
                r.frame(q)
                times[name].append(time.perf_counter() - start)
        return {name: (1e3 * float(np.median(t)), visual_faces(variants[name]))
                for name, t in times.items()}
    finally:
        for r in renderers.values():
            r.close()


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
    parser.add_argument("--compare", action="store_true",
                        help="also time the clustered-visuals scene, interleaved")
    parser.add_argument("--no-rollout", action="store_true", help="rendering figures only")
    args = parser.parse_args()
    print(f"MUJOCO_GL={os.environ['MUJOCO_GL']}; load average {os.getloadavg()[0]:.2f} "
          f"on {os.cpu_count()} CPUs")
    for name in args.robot or ["talos", "g1"]:
        robot = load_robot(name)
        plain = bench_render(robot, args.frames, shadows=False)
        shadowed = bench_render(robot, max(args.frames // 4, 10), shadows=True)
        print(f"{name}: render 640x480 {plain['fps']:.1f} frames/s (goal >= 30); "
              f"with shadows/reflection {shadowed['fps']:.1f} frames/s")
        print(f"{name}:   median frame {plain['frame_ms']:.1f} ms = render+read "
              f"{plain['render_ms']:.1f} ms + kinematics/scene/overlays {plain['other_ms']:.1f} ms; "
              f"floor+sky alone {plain['empty_ms']:.1f} ms; {plain['faces']} visual faces")
        if args.compare:
            for variant, (ms, faces) in compare_render(robot, args.frames).items():
                print(f"{name}:   interleaved, {variant} ({faces} faces): median frame "
                      f"{ms:.1f} ms = {1e3 / ms:.1f} frames/s")
        if args.no_rollout:
            continue
        for feedforward in (False, True):
            speed = bench_rollout(robot, args.duration, feedforward)
            print(f"{name}: rollout {args.duration:.0f} s sway, feedforward={feedforward}: "
                  f"{speed:.1f}x real time (goal >= 5x)")


if __name__ == "__main__":
    main()
