"""Middle-body task model: SQUAT, a lowering of the waist (THESIS-NOTES §B).

Depth is measured below the standing pelvis height. A SQUAT is a local maximum of the
depth deeper than a threshold; it starts where the waist leaves its standing height and
ends where it is back (or at the shallowest point between two squats that follow each
other without standing up). Skill parameters: depth, time of maximum depth, start, end.

Reconstruction is piecewise quintic (minimum-jerk, 6u^5 - 15u^4 + 10u^3, the blend of
eq. 3.14): standing -> bottom -> standing with zero vertical speed and acceleration at
the start, at the bottom and at the end, which are keypose instants in the thesis.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.signal import find_peaks

from stylemotion.tasks._edges import minjerk_span


@dataclass
class SquatParams:
    min_depth_m: float = 0.05        # shallower dips are waist bobbing, not SQUATs
    prominence_m: float = 0.04       # a squat must rise at least this much on both sides
    edge_fraction: float = 0.03      # start/end: depth back within this fraction of max
    edge_eps_m: float = 0.002        # ... or within this many metres of standing
    standing_percentile: float = 98.0
    smooth_sigma_s: float = 0.01

    def scaled(self, k: float) -> "SquatParams":
        """The depths for a performer ``k`` times an adult's size
        (capture.normalise.performer_scale)."""
        return replace(self, min_depth_m=self.min_depth_m * k,
                       prominence_m=self.prominence_m * k, edge_eps_m=self.edge_eps_m * k)


@dataclass
class Squat:
    time_s: float          # time of maximum depth
    start_s: float
    end_s: float
    depth_m: float         # below the standing height
    start_depth_m: float = 0.0   # depth at start/end (0 when the waist stands up fully)
    end_depth_m: float = 0.0

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s

    def to_dict(self) -> dict:
        return {"time_s": round(self.time_s, 6), "depth_m": round(self.depth_m, 6),
                "start_s": round(self.start_s, 6), "end_s": round(self.end_s, 6)}


@dataclass
class MiddleBody:
    standing_height_m: float
    squats: list[Squat] = field(default_factory=list)
    depth: np.ndarray | None = None   # (F,) depth below standing, for plots


def standing_height(pelvis_z: np.ndarray, params: SquatParams | None = None,
                    support=None) -> float:
    """The standing pelvis height: a high percentile of the pelvis height over the
    frames with both feet down (support), so jumps do not raise it and squats, however
    many, do not lower it."""
    p = params or SquatParams()
    z = pelvis_z if support is None or not np.any(support) else pelvis_z[support]
    return float(np.percentile(z, p.standing_percentile))


def detect_squats(capture, params: SquatParams | None = None, standing_m: float | None = None,
                  exclude=None, support=None) -> MiddleBody:
    """SQUAT tasks of a capture. exclude: optional (F,) bool, frames (unsupported
    intervals) where no squat may be placed; support: (F,) bool, frames with both feet
    down, for the standing height."""
    p = params or SquatParams()
    rate = capture.rate_hz
    z = capture.joint("pelvis")[:, 2]
    if p.smooth_sigma_s > 0:
        z = gaussian_filter1d(z, p.smooth_sigma_s * rate, mode="nearest")
    stand = standing_height(z, p, support) if standing_m is None else float(standing_m)
    depth = stand - z
    peaks, _ = find_peaks(depth, height=p.min_depth_m, prominence=p.prominence_m)
    if exclude is not None:
        peaks = np.array([k for k in peaks if not exclude[k]], int)
    squats = []
    n = len(depth)
    t_all = np.arange(n) / rate
    for idx, k in enumerate(peaks):
        dmax = depth[k]
        level = max(p.edge_eps_m, p.edge_fraction * dmax)
        lo = peaks[idx - 1] if idx > 0 else 0
        hi = peaks[idx + 1] if idx + 1 < len(peaks) else n - 1
        # walk out from the bottom while the waist keeps rising, until it stands again
        # (depth within `level`) or reaches a shallowest point shared with a neighbour
        a = k
        while a > lo and depth[a] > level and depth[a - 1] <= depth[a]:
            a -= 1
        b = k
        while b < hi and depth[b] > level and depth[b + 1] <= depth[b]:
            b += 1
        base_a = max(float(depth[a]), 0.0) if depth[a] > level else 0.0
        base_b = max(float(depth[b]), 0.0) if depth[b] > level else 0.0
        # the edges of the smooth descent and rise (stylemotion.tasks._edges); the
        # bottom time is refined by a parabola through the deepest three frames
        t_peak = _parabolic(t_all, depth, k)
        lo_a = a
        while lo_a > lo and depth[lo_a - 1] <= depth[lo_a] + 1e-12 and k - lo_a < 4 * (k - a + 1):
            lo_a -= 1
        start, _ = minjerk_span(t_all[lo_a:k + 1], (depth[lo_a:k + 1] - base_a) / (dmax - base_a))
        hi_b = b
        while hi_b < hi and depth[hi_b + 1] <= depth[hi_b] + 1e-12 and hi_b - k < 4 * (b - k + 1):
            hi_b += 1
        rt = -t_all[k:hi_b + 1][::-1]
        rp = (depth[k:hi_b + 1][::-1] - base_b) / (dmax - base_b)
        end_neg, _ = minjerk_span(rt, rp)
        start = float(np.clip(start, t_all[lo], t_peak))
        end = float(np.clip(-end_neg, t_peak, t_all[hi]))
        squats.append(Squat(time_s=t_peak, start_s=start, end_s=end,
                            depth_m=float(dmax), start_depth_m=base_a, end_depth_m=base_b))
    _meet_at_the_top(squats, peaks, depth, t_all, p)
    return MiddleBody(standing_height_m=stand, squats=squats, depth=depth)


def _meet_at_the_top(squats, peaks, depth, t_all, p: SquatParams) -> None:
    """SQUATs one after another whose fitted edges overlap (a plie that never stands
    still between its bends: each min-jerk fit reaches past the shallowest point) meet
    there instead, at the depth the waist has there (in place). Overlapping, the later
    one took over mid-rise and the waist height jumped (2 mm in a frame, a ZMP 19 cm
    out)."""
    for i in range(len(squats) - 1):
        a, b = squats[i], squats[i + 1]
        if a.end_s <= b.start_s:
            continue
        k0, k1 = int(peaks[i]), int(peaks[i + 1])
        m = k0 + int(np.argmin(depth[k0:k1 + 1]))
        level = max(p.edge_eps_m, p.edge_fraction * min(a.depth_m, b.depth_m))
        d = max(float(depth[m]), 0.0) if depth[m] > level else 0.0
        a.end_s = b.start_s = float(t_all[m])
        a.end_depth_m = b.start_depth_m = d


def _parabolic(t, y, k) -> float:
    if k <= 0 or k >= len(y) - 1:
        return float(t[k])
    a, b, c = y[k - 1], y[k], y[k + 1]
    den = a - 2 * b + c
    off = 0.5 * (a - c) / den if den != 0 else 0.0
    return float(t[k] + np.clip(off, -0.5, 0.5) * (t[1] - t[0]))


def _min_jerk(u):
    u = np.clip(u, 0.0, 1.0)
    return u ** 3 * (10 - 15 * u + 6 * u ** 2)


def squat_depth_profile(squat: Squat, times) -> np.ndarray:
    """Depth (m, positive down) of one SQUAT at the given times: quintic segments with
    zero speed and acceleration at start, bottom and end; zero outside it."""
    t = np.asarray(times, float)
    out = np.zeros_like(t)
    down = (t >= squat.start_s) & (t <= squat.time_s)
    up = (t > squat.time_s) & (t <= squat.end_s)
    if squat.time_s > squat.start_s:
        u = (t[down] - squat.start_s) / (squat.time_s - squat.start_s)
        out[down] = squat.start_depth_m + (squat.depth_m - squat.start_depth_m) * _min_jerk(u)
    else:
        out[down] = squat.depth_m
    if squat.end_s > squat.time_s:
        u = (t[up] - squat.time_s) / (squat.end_s - squat.time_s)
        out[up] = squat.depth_m + (squat.end_depth_m - squat.depth_m) * _min_jerk(u)
    return out


def pelvis_height(middle: MiddleBody, times, squats=None) -> np.ndarray:
    """Pelvis height rebuilt from the SQUAT tasks: standing minus the squat depths.
    Where two squats share an edge (no full stand between), the later one owns it."""
    t = np.asarray(times, float)
    depth = np.zeros_like(t)
    for s in (middle.squats if squats is None else squats):
        inside = (t >= s.start_s) & (t <= s.end_s)
        depth[inside] = squat_depth_profile(s, t[inside])
    return middle.standing_height_m - depth
