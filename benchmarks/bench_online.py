"""Prints each on-line segment's compute time as a fraction of its duration.

Goal (issue 6): at most 2 % (>= 50x faster than real time). The schedule
0.85 -> 1.0 -> 1.2 (keyposes 0, 3, 6) on the sample folk dance (100 BPM, 2 cycles),
on TALOS and G1 (issue 6's done-when names both), in both planning modes of
OnlineGenerator: "full" (a segment at an unchanged tempo reuses the plan, a tempo
change re-plans the whole dance) and "window" (each segment plans a window of about
four keyposes), and window planning with each segment planned ahead at the tempo
playing (OnlineGenerator.prepare, as a paced LiveSession does while it waits: compute_s
is then what is left when the segment is asked for, ahead_s the planning done before);
and a paced LiveSession (window planning) fed by live music whose tempo changes reach
it ANNOUNCE_S (half a beat) before the keypose they apply from, so while it waits (the
waits skipped: FastForwardClock; compute_s is what the segment cost at its decision);
each mode also prints the grafted motion's angle and speed ratios. --fresh also times, in full mode,
each segment's plan computed anew (what a tempo change there would cost).
Run: .venv/bin/python benchmarks/bench_online.py [--fresh] [--robot talos|g1]
"""
from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

SCHEDULE = [(0, 0.85), (3, 1.0), (6, 1.2)]
ANNOUNCE_S = 0.3


def main() -> None:
    from stylemotion.capture.bvh_write import save_bvh
    from stylemotion.project import new_project
    from stylemotion.samples import folk_dance

    robots = ([sys.argv[sys.argv.index("--robot") + 1]] if "--robot" in sys.argv
              else ["talos", "g1"])
    with tempfile.TemporaryDirectory() as folder:
        sample = folk_dance(bpm=100, cycles=2, seed=0)
        project = new_project(save_bvh(sample.capture, Path(folder) / "folk.bvh"))
        for name in robots:
            bench_robot(project, name)


def bench_robot(project, name: str) -> None:
    """The schedule on one robot, in both planning modes."""
    from stylemotion.robot.limits import AngleLimit, SpeedLimit
    from stylemotion.temporal import scale
    from stylemotion.temporal.live import FastForwardClock, LiveSession
    from stylemotion.temporal.online import OnlineGenerator, choreography_of, schedule_tempo

    print(f"\n==== {name.upper()}")
    t = time.perf_counter()
    chor, robot = choreography_of(project, name)
    print(f"setup (capture, retarget, analyse, choreography): {time.perf_counter() - t:.2f} s")
    starts = None
    for window, ahead in ((False, False), (True, False), (True, True), (True, "live")):
        gen = OnlineGenerator(choreography=chor, robot=robot, window=window)
        plans = []
        if ahead == "live":
            # each change ANNOUNCE_S before the keypose it applies from (the schedule's)
            feed = [(0.0, SCHEDULE[0][1])] + [(starts[k + 1] - ANNOUNCE_S, tempo)
                                              for k, tempo in SCHEDULE[1:]]
            LiveSession(gen, iter(feed), realtime=True, clock=FastForwardClock(),
                        on_segment=lambda m, info: plans.append(gen.last_plan)).run()
        while not gen.done:
            tempo = schedule_tempo(SCHEDULE, len(gen.segments))
            if ahead:       # what a paced LiveSession does while it waits
                gen.prepare(gen.tempi[-1] if gen.tempi else tempo)
            gen.next_segment(tempo)
            plans.append(gen.last_plan)
        starts = [s.start_s for s in gen.segments]
        mode = (f"live session, tempo changes {ANNOUNCE_S} s ahead" if ahead == "live" else
                ("window" if window else "full") + (", planned ahead" if ahead else ""))
        print(f"\n{name} {mode} planning")
        print("segment  keyposes  tempo  duration_s  compute_s  fraction  ahead_s  plan")
        for s, plan in zip(gen.segments, plans):
            dur = s.end_s - s.start_s
            print(f"{s.index:7d}  {s.first_keypose:3d}->{s.last_keypose:<3d}  {s.tempo:5.2f}  "
                  f"{dur:10.3f}  {s.compute_s:9.4f}  {s.compute_s / dur:7.1%}  "
                  f"{s.prepared_s:7.3f}  {plan}")
        total = sum(s.compute_s for s in gen.segments)
        worst = max(s.compute_s / (s.end_s - s.start_s) for s in gen.segments)
        print(f"{name} {mode}: {total:.2f} s for {gen.segments[-1].end_s:.2f} s of dance "
              f"({total / gen.segments[-1].end_s:.1%}); worst segment {worst:.1%} "
              f"(goal <= 2 %)")
        m = gen.motion()
        print(f"{name} {mode}: grafted motion's angle ratio "
              f"{AngleLimit().max_ratio(m, robot):.3f} (bound 0.8), speed ratio "
              f"{SpeedLimit().max_ratio(m, robot):.3f} (bound 0.65)")
        if not window and "--fresh" in sys.argv:
            for s in gen.segments:
                probe = OnlineGenerator.__new__(OnlineGenerator)
                probe.tempi = gen.tempi[:s.index]
                t = time.perf_counter()
                scale(chor, robot, probe.tempo_map(gen.tempi[s.index]))
                fresh = time.perf_counter() - t
                print(f"  fresh plan for segment {s.index}: {fresh:.3f} s = "
                      f"{fresh / (s.end_s - s.start_s):.0%} of its duration")


if __name__ == "__main__":
    main()
