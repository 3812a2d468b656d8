"""`make demo`: a headless end-to-end run of the pipeline on the bundled sample.

Writes into the folder given (default ``out/``): the capture's reading, its task
analysis, the robot motion (CSV and the other formats) with its report, a rendered
still of the robot, and the physics check. Every stage goes through the same code the
CLI and the app use.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SAMPLE_PROJECT = ROOT / "projects" / "folk_dance.smproj"


def _step(title: str):
    print(f"\n== {title}", flush=True)
    return time.perf_counter()


def _done(started: float, what: str):
    print(f"   {what} ({time.perf_counter() - started:.2f} s)", flush=True)


def main(argv: list[str] | None = None) -> int:
    from stylemotion.sim.gl import ensure_gl_backend
    ensure_gl_backend()
    argv = sys.argv[1:] if argv is None else argv
    out = Path(argv[0] if argv else "out")
    out.mkdir(parents=True, exist_ok=True)

    from stylemotion import pipeline
    from stylemotion.export.report import check_faults, write_report
    from stylemotion.export import export

    project = pipeline.project_from_input(SAMPLE_PROJECT)
    pipe = pipeline.default_pipeline()

    t = _step(f"capture {project.capture.name}")
    _, capture = pipe.capture(project)
    info = {k: capture.metadata.get(k) for k in ("source_frames", "source_rate_hz", "units",
                                                 "up_axis", "height_m")}
    info.update(frames=capture.n_frames, duration_s=round(capture.duration_s, 3))
    (out / "capture_info.json").write_text(json.dumps(info, indent=2, default=str) + "\n")
    _done(t, f"{capture.n_frames} frames at {capture.rate_hz:g} Hz, "
             f"height {capture.metadata.get('height_m', float('nan')):.2f} m")

    # TALOS only for now: temporal scaling on G1 is not there yet (issue 5).
    for robot_name in ("talos",):
        t = _step(f"generate on {robot_name} at tempo {project.tempo:g} and 1.5")
        for tempo in (project.tempo, 1.5):
            result = pipe.generate(project, robot=robot_name, tempo=tempo)
            stem = out / f"folk_dance_{robot_name}_x{tempo:g}"
            r = dict(result.report)
            refusal = check_faults(r, allow_faults=False)   # the product's safety rule
            write_report(r, stem.with_suffix(".report.json"))
            written = [] if refusal else export(result.motion, result.robot, stem,
                                                ["csv", "seq", "npz"])
            if refusal:
                print(f"   x{tempo:g}: {refusal}")
            print(f"   x{tempo:g}: angle ratio {r.get('max_angle_ratio', float('nan')):.3f}, "
                  f"speed ratio {r.get('max_velocity_ratio', float('nan')):.3f}, "
                  f"{len(r.get('modifications', []))} modifications -> "
                  f"{', '.join(p.name for p in written)}")
        _done(t, "generated")

        t = _step(f"render and simulate on {robot_name}")
        from stylemotion.sim import render_still, rollout

        still = out / f"folk_dance_{robot_name}.png"
        render_still(result.motion, result.robot, still,
                                time_s=result.motion.duration_s / 2)
        report = rollout(result.motion, result.robot)
        write_report(report.to_dict(), out / f"folk_dance_{robot_name}_x1.5.sim.json")
        _done(t, f"{still.name}; robot {'FELL' if report.fell else 'stayed up'}")
    print(f"\nDemo outputs in {out.resolve()}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
