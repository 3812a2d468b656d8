"""Hierarchical B-splines of the upper-body joint trajectories (THESIS-NOTES §B,
Fig. 3.15, [LS99, SKNI07]).

Layer 1 is a cubic B-spline with knots on the beat grid; each next layer fits the
residual left by the layers above it with knots twice as dense. Fig. 3.15 samples the
trajectory more densely around keyposes so their postures are kept; in a weighted
least-squares fit a denser sampling is the same as a larger weight, so every frame is
used with a weight that rises around each keypose (a Gaussian bump). On top of that,
layer 1 passes exactly through the keypose postures and every finer layer is zero at
the keyposes (a weighted least-squares fit with equality constraints, solved on the
sparse normal equations of scipy's B-spline design matrix; without keyposes it is
scipy.interpolate.make_lsq_spline): a retargeted robot arm does not always stop as
still as the dancer did, and weights alone then trade the keypose posture against the
fit elsewhere. So any layer weights keep the keyposes, as the thesis requires (U-1).
The layers are scipy BSplines.

Reconstruction sums the layers, each with its weight: the temporal-scaling stage lowers
the weights of the fine layers when a faster tempo would exceed a joint speed (Fig.
3.16). ``evaluate`` takes source times, so a time warp (new time -> source time) is
applied by evaluating at the warped times; ``evaluate_warped`` does the chain rule for
speeds.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import BSpline, make_lsq_spline

K = 3  # cubic

# Robot joints that belong to the legs (everything else actuated is upper body).
_LEG_WORDS = ("leg", "hip", "knee", "ankle", "foot", "toe")
_SKIP_WORDS = ("gripper", "finger", "thumb", "index", "middle_", "ring_", "pinky", "hand_")


def upper_body_joints(joint_names) -> tuple[str, ...]:
    """Arm, torso/waist and head joints of a robot, by URDF name (legs and fingers out)."""
    out = []
    for n in joint_names:
        low = n.lower()
        if any(w in low for w in _LEG_WORDS) or any(w in low for w in _SKIP_WORDS):
            continue
        out.append(n)
    return tuple(out)


@dataclass
class SplineLayer:
    spacing_s: float
    knots: np.ndarray           # full knot vector (with K+1 repeated ends)
    coeffs: np.ndarray          # (n_coef, N)

    def spline(self) -> BSpline:
        return BSpline(self.knots, self.coeffs, K, extrapolate=False)


@dataclass
class HierarchicalSpline:
    joint_names: tuple[str, ...]
    start_s: float
    end_s: float
    beat_period_s: float
    keypose_times_s: np.ndarray
    layers: list[SplineLayer] = field(default_factory=list)
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def n_layers(self) -> int:
        return len(self.layers)

    def _splines(self):
        if "splines" not in self._cache:
            self._cache["splines"] = [layer.spline() for layer in self.layers]
        return self._cache["splines"]

    def layer_values(self, times_s, derivative: int = 0) -> np.ndarray:
        """(L, T, N) each layer's contribution at source times (clamped to the span)."""
        t = np.clip(np.asarray(times_s, float), self.start_s, self.end_s)
        vals = []
        for s in self._splines():
            f = s if derivative == 0 else s.derivative(derivative)
            v = f(t)
            vals.append(np.nan_to_num(v))
        return np.stack(vals)

    def evaluate(self, times_s, layer_weights=None, derivative: int = 0) -> np.ndarray:
        """(T, N) joint values at source times. layer_weights: None (all 1), (L,), (L, N)
        per joint, or (L, T, N); layers beyond the given weights count 0."""
        vals = self.layer_values(times_s, derivative)
        if layer_weights is None:
            return vals.sum(axis=0)
        w = np.asarray(layer_weights, float)
        L = vals.shape[0]
        if w.shape[0] < L:   # missing fine layers are dropped
            pad = np.zeros((L - w.shape[0],) + w.shape[1:])
            w = np.concatenate([w, pad])
        w = w[:L]
        if w.ndim == 1:
            w = w[:, None, None]
        elif w.ndim == 2:
            w = w[:, None, :]
        return (vals * w).sum(axis=0)

    def evaluate_warped(self, out_times_s, warp, warp_rate=None, layer_weights=None,
                        derivative: int = 0) -> np.ndarray:
        """Values (derivative 0) or speeds (derivative 1) at new times, where
        warp(out_times) gives the source times and warp_rate(out_times) their derivative
        (d source / d new; by finite differences when omitted)."""
        t_out = np.asarray(out_times_s, float)
        src = np.asarray(warp(t_out), float)
        if derivative == 0:
            return self.evaluate(src, layer_weights)
        if derivative != 1:
            raise ValueError("evaluate_warped supports derivative 0 or 1")
        rate = np.asarray(warp_rate(t_out), float) if warp_rate else np.gradient(src, t_out)
        return self.evaluate(src, layer_weights, derivative=1) * rate[:, None]


def _layer_knots(beats_s: np.ndarray, start: float, end: float, level: int,
                 period: float) -> tuple[np.ndarray, float]:
    """Interior knots of a layer: the beat grid (level 0) subdivided 2**level times,
    extended past the first and last beat with the local spacing."""
    sub = 2 ** level
    grid = []
    b = np.asarray(beats_s, float)
    b = b[(b > start - period) & (b < end + period)]
    if len(b) >= 2:
        for a, c in zip(b[:-1], b[1:]):
            grid.extend(a + (c - a) * np.arange(sub) / sub)
        grid.append(b[-1])
        first, last = b[0], b[-1]
    else:
        first = last = start
        grid = [start]
    spacing = period / sub
    before = first - spacing * np.arange(1, int((first - start) / spacing) + 2)
    after = last + spacing * np.arange(1, int((end - last) / spacing) + 2)
    grid = np.concatenate([before[::-1], grid, after])
    # interior knots only, none too close to the ends (keeps Schoenberg-Whitney easy)
    margin = 0.5 * spacing
    grid = grid[(grid > start + margin) & (grid < end - margin)]
    return np.unique(grid), spacing


def sample_weights(times: np.ndarray, keypose_times_s, weight: float = 3.0,
                   sigma_s: float = 0.03) -> np.ndarray:
    """Fig. 3.15 as weights: 1 everywhere plus a Gaussian bump of height `weight`
    around each keypose."""
    w = np.ones_like(times)
    for tk in np.asarray(keypose_times_s, float):
        w += weight * np.exp(-0.5 * ((times - tk) / sigma_s) ** 2)
    return w


def _fit_layer(t, y, knots, w, key_t, key_y) -> np.ndarray:
    """Weighted least-squares B-spline coefficients, passing exactly through (key_t,
    key_y): the KKT system of the sparse (banded) normal equations. Without keyposes
    it is scipy's make_lsq_spline."""
    if len(key_t) == 0:
        return make_lsq_spline(t, y, knots, k=K, w=w, axis=0).c
    from scipy import sparse
    from scipy.sparse.linalg import spsolve
    B = BSpline.design_matrix(t, knots, K)
    C = BSpline.design_matrix(key_t, knots, K)
    Bw = B.multiply(w[:, None] ** 2).tocsr()      # make_lsq_spline's w weighs residuals
    A = (B.T @ Bw).tocsc()
    rhs = np.asarray(Bw.T @ y)
    n = A.shape[0]
    kkt = sparse.bmat([[A, C.T], [C, None]], format="csc")
    sol = spsolve(kkt, np.vstack([rhs, key_y]))
    sol = np.asarray(sol).reshape(n + len(key_t), -1)
    if not np.all(np.isfinite(sol)):      # dependent constraints: least-squares way out
        dense = kkt.toarray()
        sol = np.linalg.lstsq(dense, np.vstack([rhs, key_y]), rcond=None)[0]
    return sol[:n]


def fit_hierarchical(times_s, values, beats_s, keypose_times_s=(), joint_names=None,
                     n_layers: int | None = None, finest_spacing_s: float = 0.04,
                     keypose_weight: float = 3.0, keypose_sigma_s: float = 0.03
                     ) -> HierarchicalSpline:
    """Fit the hierarchical B-spline to (T,) times and (T, N) values.

    n_layers default: enough halvings of the beat period to reach finest_spacing_s."""
    t = np.asarray(times_s, float)
    y = np.asarray(values, float)
    if y.ndim == 1:
        y = y[:, None]
    beats = np.asarray(beats_s, float)
    period = float(np.median(np.diff(beats))) if len(beats) >= 2 else (t[-1] - t[0]) / 4
    if n_layers is None:
        n_layers = 1 + max(0, math.ceil(math.log2(period / finest_spacing_s)))
    start, end = float(t[0]), float(t[-1])
    w = sample_weights(t, keypose_times_s, keypose_weight, keypose_sigma_s)
    residual = y.copy()
    layers = []
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    kt = np.asarray([k for k in np.asarray(keypose_times_s, float) if start <= k <= end])
    y_key = np.stack([np.interp(kt, t, y[:, j]) for j in range(y.shape[1])], axis=1) \
        if len(kt) else np.zeros((0, y.shape[1]))
    for level in range(n_layers):
        interior, spacing = _layer_knots(beats, start, end, level, period)
        if spacing < 1.5 * dt:      # finer than the samples: nothing left to fit
            break
        knots = np.concatenate([[start] * (K + 1), interior, [end] * (K + 1)])
        # Layer 1 passes exactly through the keypose postures; every finer layer is
        # zero there, so whatever weights the layers get, the keyposes are kept.
        target = y_key if level == 0 else np.zeros_like(y_key)
        coeffs = _fit_layer(t, residual, knots, w, kt, target)
        spl = BSpline(knots, coeffs, K, extrapolate=False)
        residual = residual - spl(t)
        layers.append(SplineLayer(spacing_s=spacing, knots=knots, coeffs=coeffs))
    names = tuple(joint_names) if joint_names is not None else tuple(
        f"j{i}" for i in range(y.shape[1]))
    return HierarchicalSpline(joint_names=names, start_s=start, end_s=end,
                              beat_period_s=period,
                              keypose_times_s=np.asarray(keypose_times_s, float),
                              layers=layers)


def fit_robot_motion(robot_motion, beats_s, keypose_times_s=(), joint_names=None,
                     **kwargs) -> HierarchicalSpline:
    """Hierarchical B-spline of a RobotMotion's upper-body columns (retargeted at the
    source tempo)."""
    names = tuple(joint_names) if joint_names is not None else upper_body_joints(
        robot_motion.joint_names)
    cols = [robot_motion.joint_names.index(n) for n in names]
    return fit_hierarchical(robot_motion.times, robot_motion.q[:, cols], beats_s,
                            keypose_times_s, joint_names=names, **kwargs)
