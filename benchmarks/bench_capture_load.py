"""Load time of the 63 s Bandai dance (goal: under 1 s). Prints figures; asserts nothing.

    .venv/bin/python benchmarks/bench_capture_load.py [CAPTURE] [--repeat N]
"""
from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DANCE = ROOT.parent / "shared" / "captures" / "bandai" / "dataset-1_dance-short_normal_001.bvh"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("capture", nargs="?", default=str(DANCE))
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    start = time.perf_counter()
    from stylemotion.capture import bvh, load  # noqa: F401  imports (numpy, scipy) counted apart
    import_s = time.perf_counter() - start
    times = []
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        capture = load(args.capture)
        times.append(time.perf_counter() - t0)
    meta = capture.metadata
    print(f"capture        {args.capture}")
    print(f"source         {meta['source_frames']} frames at {meta['source_rate_hz']:g} Hz, "
          f"{capture.duration_s:.1f} s -> {capture.n_frames} frames at {capture.rate_hz:g} Hz")
    print(f"import         {import_s:.3f} s (once per process)")
    print(f"load (first)   {times[0]:.3f} s")
    print(f"load (median)  {statistics.median(times):.3f} s over {len(times)} runs  (goal < 1 s)")


if __name__ == "__main__":
    main()
