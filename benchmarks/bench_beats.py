"""Beat tracking speed and accuracy: from_audio on a 60 s synthesised drum track with a
tempo step, from_motion on a 63 s speed signal, tempo_map on a 10-minute beat list.

    .venv/bin/python benchmarks/bench_beats.py
"""
from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from stylemotion import beats as B


def _best(fn, repeat=3):
    best = float("inf")
    out = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        for kind, ext in (("drums", "wav"), ("click", "ogg"), ("drums", "mp3")):
            path = Path(tmp) / f"bench_{kind}.{ext}"
            segments = [(0.0, 104.0), (31.3, 124.0)]
            truth = B.synth_clicks(path, segments, 60.0, kind=kind, offset_s=0.5)
            t0 = time.perf_counter()
            B.from_audio(path)
            first = time.perf_counter() - t0
            best, det = _best(lambda: B.from_audio(path))
            _, near = det.nearest(truth[2:])
            err = np.abs(near - truth[2:])
            tm = det.tempo_map()
            print(f"from_audio 60 s {kind} {ext}: {best * 1000:.0f} ms (best of 3; first call "
                  f"{first * 1000:.0f} ms incl. librosa/numba warm-up) = "
                  f"{60.0 / best:.0f}x real time; beats {len(det)}/{len(truth)}, "
                  f"within 30 ms {np.mean(err <= 0.03) * 100:.1f} %, median error "
                  f"{np.median(err) * 1000:.1f} ms; tempo map "
                  + ", ".join(f"{t:.2f} s {b:.2f} BPM" for t, b in tm))

    rate = 120.0
    t = np.arange(int(63 * rate)) / rate
    ph = (t - 0.3) * 112 / 60.0
    speed = np.sin(np.pi * ph) ** 2 + 0.05 * np.random.default_rng(0).normal(size=len(t))
    best, b = _best(lambda: B.from_motion(speed, rate))
    print(f"from_motion 63 s at 120 Hz: {best * 1000:.1f} ms, tempo {b.tempo_bpm:.2f} BPM "
          "(truth 112)")

    rng = np.random.default_rng(1)
    times = B.from_tempo_map([(0, 100), (200, 120), (400, 90)], 600.0).times_s
    times = times + rng.normal(0, 0.002, len(times))
    beats = B.from_list(times)
    best, tm = _best(beats.tempo_map)
    print(f"tempo_map on {len(times)} beats (10 min): {best * 1000:.0f} ms, {len(tm)} segments: "
          + ", ".join(f"{t:.1f} s {b:.2f}" for t, b in tm))


if __name__ == "__main__":
    main()
