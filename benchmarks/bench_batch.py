"""Batch export throughput: jobs per minute with --jobs 1, --jobs 2 and a 2-worker Dask
LocalCluster (goal: --jobs 2 at least 1.7x --jobs 1 on a 2-core machine).

Run: .venv/bin/python benchmarks/bench_batch.py [--projects 4] [--tempos 0.85,1,1.2]
     [--robots talos,g1] [--method styles] [--bpm 120] [--cycles 4] [--repeats 3]

The library is made of synthetic dances (stylemotion.samples.folk_dance) in a
temporary folder; by default 17.5 s long (--cycles 4), about the bundled sample's 21 s.
Shorter clips (--cycles 1: 5.5 s) show less speed-up: every process pays ~1.5 s of
imports (scipy, pinocchio, MuJoCo) that a 2-worker run cannot share out. Each mode runs ``stylemotion batch`` as a fresh process into an empty
OUTDIR, so every mode pays its own imports and retargeting, as a user would; the Dask
cluster is started before the clock (a cluster is long-lived in practice) but its
workers start cold. --allow-faults, so every job writes its file whatever the inspector
says (the export, not the safety verdict, is what is timed).
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def make_library(folder: Path, n: int, bpm: float, cycles: int) -> float:
    from stylemotion.capture.bvh_write import save_bvh
    from stylemotion.project import new_project, save_project
    from stylemotion.samples import folk_dance

    seconds = 0.0
    for k in range(n):
        sample = folk_dance(bpm=bpm, cycles=cycles, seed=k)
        capture = save_bvh(sample.capture, folder / f"dance{k}.bvh")
        save_project(new_project(capture, "talos"), folder / f"dance{k}.smproj")
        seconds += sample.capture.duration_s
    return seconds


def run(label: str, argv: list[str], n_jobs: int, baseline: float | None) -> float:
    """One ``stylemotion batch`` process; its wall time in seconds."""
    started = time.perf_counter()
    done = subprocess.run([sys.executable, "-m", "stylemotion", "batch", *argv,
                           "--no-progress"], cwd=ROOT, capture_output=True, text=True)
    seconds = time.perf_counter() - started
    ok = sum(1 for line in done.stdout.splitlines() if line.startswith("ok"))
    if ok != n_jobs:
        print(done.stdout[-2000:], done.stderr[-2000:], file=sys.stderr)
        raise SystemExit(f"{label}: {ok} of {n_jobs} jobs ok (exit {done.returncode})")
    speedup = "" if baseline is None else f"   {baseline / seconds:.2f}x --jobs 1"
    print(f"{label:<28} {n_jobs} jobs in {seconds:6.1f} s = {60.0 * n_jobs / seconds:6.1f} "
          f"jobs/min{speedup}", flush=True)
    return seconds


def _spin(_=None) -> float:
    started = time.perf_counter()
    x = 0
    for i in range(20_000_000):
        x += i
    return time.perf_counter() - started


def machine_parallelism() -> float:
    """How much faster two busy processes get through two loops than one does, right
    now: 2.0 on an idle 2-core machine, less when other programs hold the cores. The
    batch speedup can only be read against this."""
    import concurrent.futures as cf
    import multiprocessing

    one = _spin()
    with cf.ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn")) as pool:
        list(pool.map(_spin, range(2)))             # start the workers first
        started = time.perf_counter()
        list(pool.map(_spin, range(2)))
        two = time.perf_counter() - started
    return 2 * one / two


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--projects", type=int, default=4)
    parser.add_argument("--tempos", default="0.85,1,1.2")
    parser.add_argument("--robots", default="talos,g1")
    parser.add_argument("--method", default="styles", choices=("styles", "proportional"))
    parser.add_argument("--formats", default="csv")
    parser.add_argument("--bpm", type=float, default=120.0)
    parser.add_argument("--cycles", type=int, default=4,
                        help="8-beat cycles per dance (default 4: 17.5 s dances)")
    parser.add_argument("--repeats", type=int, default=3,
                        help="interleaved rounds of --jobs 1 and --jobs 2 (default 3)")
    args = parser.parse_args()

    n_jobs = args.projects * len(args.tempos.split(",")) * len(args.robots.split(","))
    with tempfile.TemporaryDirectory(prefix="bench_batch_") as tmp:
        tmp = Path(tmp)
        library = tmp / "library"
        library.mkdir()
        capture_s = make_library(library, args.projects, args.bpm, args.cycles)
        load = os.getloadavg()
        print(f"{args.projects} projects ({capture_s / args.projects:.1f} s dances) x "
              f"tempos {args.tempos} x robots {args.robots}, method {args.method}, formats "
              f"{args.formats}; {os.cpu_count()} cores, load average {load[0]:.1f} before")
        common = [str(library / "*.smproj"), "--tempos", args.tempos, "--robots",
                  args.robots, "--formats", args.formats, "--method", args.method,
                  "--allow-faults"]
        print(f"machine parallelism now: {machine_parallelism():.2f}x (two busy processes "
              "vs one; the ceiling for any 2-worker figure below)", flush=True)
        # Interleaved rounds: on a shared machine other programs come and go, so one
        # pair of runs can mislead; the median of the rounds' ratios is the figure.
        ratios = []
        for round_ in range(args.repeats):
            out = tmp / f"round{round_}"
            one = run("--jobs 1", common + ["-o", str(out / "jobs1")], n_jobs, None)
            two = run("--jobs 2", common + ["-o", str(out / "jobs2"), "--jobs", "2"],
                      n_jobs, one)
            ratios.append(one / two)
        from dask.distributed import LocalCluster
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                          dashboard_address=None) as cluster:
            run("Dask LocalCluster, 2 workers",
                common + ["-o", str(tmp / "dask"), "--scheduler", cluster.scheduler_address],
                n_jobs, one)
        print(f"--jobs 2 vs --jobs 1 over {len(ratios)} rounds: median "
              f"{statistics.median(ratios):.2f}x (each: "
              f"{', '.join(f'{r:.2f}' for r in ratios)}; goal >= 1.7x)")
        print(f"machine parallelism after: {machine_parallelism():.2f}x, load average "
              f"{os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
