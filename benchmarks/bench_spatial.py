"""Optimisation time per style (issue 7 goal: under 2 s): ring toss players on TALOS and
G1 (soft: Levenberg-Marquardt; hard: SLSQP warm-started at the soft answer), and the
Bandai raise-hand styles on TALOS when ../shared is present. Times are wall-clock of the
whole imitate() call (IK start, optimisation, motion, report); the load average is
printed because the machine is shared."""
from __future__ import annotations

import os
import time
from pathlib import Path

from stylemotion import samples
from stylemotion.robot import load_robot
from stylemotion.spatial.optimise import imitate
from stylemotion.spatial.style import extract_style
from stylemotion.spatial.taskmodel import track_from_capture

BANDAI = Path(__file__).resolve().parents[1].parent / "shared" / "captures" / "bandai"
GOAL_S = 2.0


def _load() -> str:
    return " ".join(f"{v:.2f}" for v in os.getloadavg())


def main() -> None:
    print(f"load average (1, 5, 15 min): {_load()} on {os.cpu_count()} cores")
    times = []
    styles = {p: extract_style("ringtoss", [track_from_capture(c) for c in
                                            samples.ring_toss(p, 12, 0)], p) for p in "ABC"}
    for robot_name in ("talos", "g1"):
        robot = load_robot(robot_name)
        for hard in (False, True):
            for p, style in styles.items():
                t = time.perf_counter()
                r = imitate(style, robot, 2.5, hard=hard)
                dt = time.perf_counter() - t
                times.append(dt)
                extra = f", kept {r.solver['kept']}" if hard else ""
                print(f"ringtoss {robot_name:5s} {'hard' if hard else 'soft'} player {p}: "
                      f"{dt:6.2f} s, ring {r.report['ring']['distance_to_goal_m'] * 100:.2f} cm"
                      f"{extra}")
    if BANDAI.exists():
        from stylemotion.capture import load
        robot = load_robot("talos")
        for s in ("active", "elderly", "exhausted", "feminine", "masculine", "normal", "youthful"):
            tracks = [track_from_capture(load(BANDAI / f"dataset-2_raise-up-right-hand_{s}_{i:03d}.bvh"))
                      for i in range(1, 16)]
            style = extract_style("raise-hand", tracks, s)
            t = time.perf_counter()
            imitate(style, robot)
            dt = time.perf_counter() - t
            times.append(dt)
            print(f"raise-hand talos soft {s:9s}: {dt:6.2f} s")
    under = sum(t < GOAL_S for t in times)
    print(f"worst {max(times):.2f} s, mean {sum(times) / len(times):.2f} s; {under} of "
          f"{len(times)} under {GOAL_S:g} s; load average now {_load()}")


if __name__ == "__main__":
    main()
