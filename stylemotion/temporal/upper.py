"""Upper body (Shiratori et al., §D, Fig. 3.16): every B-spline layer is scaled in time
with the keyposes; where a joint would exceed its speed bound, the finest layer's
weight is lowered (the least that removes the excess: speed is linear in a layer's
weight, so the largest admissible weight is found exactly), down to zero, then the
next coarser layer's, and so on. Weights are per keypose segment and per joint, with
a short smooth blend across each keypose; every layer but the coarsest is zero at the
keyposes (tasks.bsplines), so the keypose postures stay whatever the weights.
"""
from __future__ import annotations

import numpy as np

BLEND_S = 0.06


def _largest_weight(a: np.ndarray, b: np.ndarray, ub: float) -> float:
    """Largest w in [0, 1] with |a + w b| <= ub at every sample, or -1 if none."""
    lo, hi = 0.0, 1.0
    pos, neg = b > 1e-12, b < -1e-12
    if pos.any():
        hi = min(hi, float(((ub - a[pos]) / b[pos]).min()))
        lo = max(lo, float(((-ub - a[pos]) / b[pos]).max()))
    if neg.any():
        hi = min(hi, float(((-ub - a[neg]) / b[neg]).min()))
        lo = max(lo, float(((ub - a[neg]) / b[neg]).max()))
    still = ~(pos | neg)
    if still.any() and np.abs(a[still]).max() > ub:
        return -1.0
    return hi if hi >= lo else -1.0


def _ramp(u, r, derivative):
    """Normalised move 0 -> 1 over u in [0, 1]: speed ramps up smoothly over a fraction
    r, holds, ramps down over r (C2 position). derivative 0: position, 1: d/du."""
    u = np.clip(u, 0.0, 1.0)
    x = np.clip(u / r, 0, 1)
    y = np.clip((1 - u) / r, 0, 1)
    if derivative:
        phi = np.where(u < r, x * x * (3 - 2 * x), np.where(u > 1 - r, y * y * (3 - 2 * y), 1.0))
        return phi / (1 - r)
    p = np.where(u < r, r * (x ** 3 - 0.5 * x ** 4),
                 np.where(u > 1 - r, (1 - r) - r * (y ** 3 - 0.5 * y ** 4), 0.5 * r + (u - r)))
    return p / (1 - r)


def keypose_track(spline, warp, times: np.ndarray, bound=None, derivative: int = 0):
    """(T, N) the keypose skeleton K of the coarsest layer at output times: from the
    start posture through each keypose posture to the end posture, at rest at each,
    moving with a smooth ramp-hold-ramp speed profile whose ramps are as long as the
    speed bound allows (min-jerk-like when there is time, nearly constant speed when
    the new tempo leaves just enough). Speeds are per output second."""
    lo, hi = spline.start_s + 1e-9, spline.end_s - 1e-9
    anchors = np.clip(warp.src, lo, hi)
    post = spline.layer_values(anchors)[0]           # layer 1 holds the keyposes
    t = np.asarray(times, float)
    seg = warp.segment_of(t)
    a, b = warp.out[seg], warp.out[seg + 1]
    T = np.maximum(b - a, 1e-9)
    u = (t - a) / T
    d = post[seg + 1] - post[seg]                     # (T, N)
    if bound is None:
        r = np.full(d.shape, 0.5)
    else:
        mean = np.abs(d) / T[:, None]
        r = np.clip(1 - mean / bound[None, :], 0.1, 0.5)
    if derivative == 0:
        return post[seg] + _ramp(u[:, None], r, 0) * d
    return _ramp(u[:, None], r, 1) * d / T[:, None]


def components(spline, warp, times: np.ndarray, derivative: int = 0, bound=None):
    """(K (T, N), layers (L, T, N)) at output times: the keypose skeleton K and the
    layers to weigh, coarsest first: layer 1 - K (zero at the keyposes), then the
    finer layers. Derivatives are per output second (the warp's rate applied)."""
    src = np.clip(warp.to_src(times), spline.start_s + 1e-9, spline.end_s - 1e-9)
    vals = spline.layer_values(src, derivative=derivative)
    K0 = keypose_track(spline, warp, times, bound, 0)
    if derivative:
        vals = vals * warp.rate(times)[None, :, None]
        K = keypose_track(spline, warp, times, bound, 1)
        # layer 1 - K, differentiated: d/dt of layer 1 minus K's speed
        vals[0] = vals[0] - K
        return K, vals
    vals[0] = vals[0] - K0
    return K0, vals


def attenuate(spline, warp, times: np.ndarray, bound: np.ndarray):
    """Per-segment weights (S, L, N) of the layers of ``components`` that keep
    |qdot| <= bound (N,), finest layer first (Fig. 3.16); the coarsest layer's part
    beyond the keypose skeleton comes last, so keypose postures are always kept.
    Returns (weights, changes [(segment, joint, weights)])."""
    seg = warp.segment_of(times)
    K, vel = components(spline, warp, times, derivative=1, bound=bound)
    L, _, N = vel.shape
    S = len(warp.tempi)
    weights = np.ones((S, L, N))
    changes = []
    for g in range(S):
        idx = np.flatnonzero(seg == g)
        if len(idx) == 0:
            continue
        v = vel[:, idx, :]
        for j in range(N):
            w = weights[g, :, j]
            total = K[idx, j] + v[:, :, j].T @ w
            if np.abs(total).max() <= bound[j]:
                continue
            for layer in range(L - 1, -1, -1):
                others = total - w[layer] * v[layer, :, j]
                best = _largest_weight(others, v[layer, :, j], bound[j])
                w[layer] = min(w[layer], max(best, 0.0))
                total = others + w[layer] * v[layer, :, j]
                if best >= 0:
                    break
            changes.append((g, j, w.copy()))
    return weights, changes


def evaluate(spline, warp, times, weights, bound=None) -> np.ndarray:
    """(T, N) upper-body joints at output times with per-segment layer weights."""
    K, vals = components(spline, warp, times, bound=bound)
    w = blended_weights(weights, warp, times)
    return K + (vals * w).sum(axis=0)


def blended_weights(weights: np.ndarray, warp, times: np.ndarray) -> np.ndarray:
    """(L, T, N) per-frame weights: each segment's, blended smoothly (min-jerk over
    BLEND_S) across the keypose between two segments, the lower of the two held at the
    keypose itself."""
    seg = warp.segment_of(times)
    w = weights[seg]                      # (T, L, N)
    for k, tk in enumerate(warp.out[1:-1]):
        a, b = weights[k], weights[k + 1]
        if np.allclose(a, b):
            continue
        low = np.minimum(a, b)
        for side, other in ((-1, a), (1, b)):
            lo, hi = (tk - BLEND_S, tk) if side < 0 else (tk, tk + BLEND_S)
            m = (times >= lo) & (times <= hi)
            u = np.abs(times[m] - tk) / BLEND_S
            s = u ** 3 * (10 - 15 * u + 6 * u ** 2)
            w[m] = low[None] + s[:, None, None] * (other - low)[None]
    return np.transpose(w, (1, 0, 2))


def rate_limit(q: np.ndarray, vdt: np.ndarray) -> np.ndarray:
    """Time-local attenuation, the last resort: the trajectory nearest to q whose steps
    stay within vdt, by a forward and a backward clamped pass averaged (each pass
    lags; their mean is centred), repeated until it holds."""
    out = np.array(q, float, copy=True)
    vdt = np.broadcast_to(np.asarray(vdt, float), out.shape[1:])
    for j in range(out.shape[1]):
        # per column on plain floats: the clamped passes are sequential recurrences,
        # and np.clip per frame costs ~30x a float min/max
        out[:, j] = _rate_limit_column(out[:, j], float(vdt[j]))
    return out


def _clamped_pass(x: list, v: float, backward: bool = False) -> list:
    """y[k] = min(max(x[k], y[k-1] - v), y[k-1] + v) (backward: from the end).

    Where x itself steps within v, y equals x, so the loop only walks the runs from
    each step beyond v until y has caught x up again (the same float operations as a
    loop over every frame, in a fraction of the time)."""
    if backward:
        return _clamped_pass(x[::-1], v)[::-1]
    xa = np.asarray(x, float)
    y = list(x)
    starts = np.flatnonzero((xa[1:] < xa[:-1] - v) | (xa[1:] > xa[:-1] + v)) + 1
    n, done = len(y), 0
    for k in starts.tolist():
        if k < done:
            continue
        prev = y[k - 1]
        while k < n:
            xk = y[k]
            prev = min(max(xk, prev - v), prev + v)
            y[k] = prev
            k += 1
            if prev == xk:
                break
        done = k
    return y


def _rate_limit_column(x: np.ndarray, v: float) -> np.ndarray:
    out = x.copy()
    for _ in range(20):
        if (np.abs(np.diff(out)) <= v + 1e-12).all():
            break
        lst = out.tolist()
        out = 0.5 * (np.array(_clamped_pass(lst, v)) + np.array(_clamped_pass(lst, v, True)))
    # a final forward pass makes the bound exact
    return np.array(_clamped_pass(out.tolist(), v))


def limit_acceleration(q: np.ndarray, amax: np.ndarray, rate_hz: float,
                       passes: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Time-local smoothing of joint tracks where |qddot| exceeds ``amax`` (rad/s^2).

    Why: the speed bound alone lets an arm reverse in two frames; on a light robot
    (G1, 33 kg) such a whip puts the whole-body ZMP metres outside the feet, which no
    waist motion can compensate. Only the frames around an excess are touched (a
    Gaussian blended in with a smooth window, widening pass by pass), so keyposes away
    from the whip keep their posture. Returns (q, per-column max change)."""
    from scipy.ndimage import gaussian_filter1d, maximum_filter1d
    out = np.array(q, float, copy=True)
    # per column (N,) or per frame and column (F, N) (np.inf: never smoothed there)
    amax = np.broadcast_to(np.asarray(amax, float), out.shape)
    n = len(out)
    if n < 5:
        return out, np.zeros(out.shape[1])
    for k in range(passes):
        acc = np.zeros_like(out)
        acc[1:-1] = np.abs(out[2:] - 2 * out[1:-1] + out[:-2]) * rate_hz ** 2
        bad = acc > amax * (1 + 1e-6)
        if not bad.any():
            break
        sigma = 2.0 * 1.5 ** k
        reach = int(np.ceil(3 * sigma))
        for j in np.flatnonzero(bad.any(axis=0)):
            # the frames within reach of a bad one (a dilation: np.convolve's "same"
            # is the kernel's length on a segment shorter than it)
            near = maximum_filter1d(bad[:, j].astype(float), 2 * reach + 1, mode="constant")
            mask = gaussian_filter1d(near, sigma, mode="nearest").clip(0, 1)
            smooth = gaussian_filter1d(out[:, j], sigma, mode="nearest")
            out[:, j] = out[:, j] + mask * (smooth - out[:, j])
    return out, np.abs(out - q).max(axis=0)
