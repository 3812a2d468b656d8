"""Analysis time of the 63 s Bandai dance (goal: under 0.5 s). Prints figures.

    .venv/bin/python benchmarks/bench_analyse.py [CAPTURE]
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DEFAULT = ROOT.parent / "shared" / "captures" / "bandai" / "dataset-1_dance-short_normal_001.bvh"


def main(argv=None) -> int:
    from stylemotion.capture import load
    from stylemotion.tasks import analyse

    path = Path((argv or sys.argv[1:] or [DEFAULT])[0])
    if not path.exists():
        print(f"capture {path} not present")
        return 1
    t0 = time.perf_counter()
    capture = load(path)
    t_load = time.perf_counter() - t0
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        seq = analyse(capture)
        times.append(time.perf_counter() - t0)
    print(f"capture: {path.name}, {capture.duration_s:.1f} s, {capture.n_frames} frames "
          f"at {capture.rate_hz:g} Hz (load {t_load:.2f} s, not counted)")
    print(f"analyse (tempo from motion): median {np.median(times):.3f} s, "
          f"best {min(times):.3f} s over {len(times)} runs (goal < 0.5 s)")
    print(f"  {len(seq.steps)} steps, {len(seq.stands)} stands, {len(seq.squats)} squats, "
          f"{len(seq.keyposes)} keyposes, {len(seq.unsupported)} unsupported, "
          f"tempo {seq.tempo_bpm:.2f} BPM")
    return 0


if __name__ == "__main__":
    sys.exit(main())
