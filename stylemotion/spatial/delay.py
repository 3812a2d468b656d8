"""Delay compensation of slow actuators (THESIS-NOTES §F, thesis eq. 4.13-4.14).

1. Identify each actuator from an input/output record as an ARX model
       y[k] = sum_i a_i y[k-i] + sum_j b_j u[k-d-j] + e[k]
   by the prediction error method: scipy least squares on the one-step prediction
   error, for every dead time d in a range; the d with the smallest error wins.
2. Compensate: the input q that makes the simulated output follow the reference,
       argmin_q sum_i (Ref_i - Sim(q)_i)^2,  lb <= q <= ub.
   The ARX model is linear in q, so Sim(q) = M q + c and scipy.optimize.lsq_linear
   solves the bounded problem exactly. The last d frames of q cannot influence the
   output within the record; they hold the reference.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import lsq_linear

from stylemotion.errors import StylemotionError


@dataclass
class ArxModel:
    a: np.ndarray      # output coefficients a_1..a_na
    b: np.ndarray      # input coefficients b_0..b_{nb-1}
    delay: int         # dead time in samples
    rms_error: float   # one-step prediction error on the identification record

    @property
    def dc_gain(self) -> float:
        return float(np.sum(self.b) / (1.0 - np.sum(self.a)))

    def simulate(self, u: np.ndarray, y0: float | None = None,
                 u_before: float | None = None) -> np.ndarray:
        """Output for input u, the actuator at rest before it: input ``u_before``
        (default u[0]) and output y0 (default its steady state)."""
        u = np.asarray(u, dtype=float)
        n, na, nb, d = len(u), len(self.a), len(self.b), self.delay
        before = u[0] if u_before is None else float(u_before)
        start = self.dc_gain * before if y0 is None else float(y0)
        y = np.full(n, start)
        for k in range(n):
            acc = 0.0
            for i in range(1, na + 1):
                acc += self.a[i - 1] * (y[k - i] if k - i >= 0 else start)
            for j in range(nb):
                idx = k - d - j
                acc += self.b[j] * (u[idx] if idx >= 0 else before)
            y[k] = acc
        return y

    def response_matrix(self, n: int) -> np.ndarray:
        """M (n, n) with Sim(q) = M q for a system at rest at zero (impulse responses)."""
        impulse = np.zeros(n)
        impulse[0] = 1.0
        h = self.simulate(impulse, y0=0.0, u_before=0.0)
        M = np.zeros((n, n))
        for j in range(n):
            M[j:, j] = h[:n - j]
        return M


def identify(u: np.ndarray, y: np.ndarray, na: int = 2, nb: int = 2,
             max_delay: int = 30) -> ArxModel:
    """ARX model of an actuator from an input/output record (prediction error method)."""
    u, y = np.asarray(u, float), np.asarray(y, float)
    if u.shape != y.shape or u.ndim != 1:
        raise StylemotionError("the input and output records must be 1-D and the same length")
    if len(u) < 10 * (na + nb + max_delay):
        raise StylemotionError(f"the record is too short ({len(u)} samples) to identify an "
                               f"actuator with up to {max_delay} samples of delay")
    best = None
    start = max(na, max_delay + nb)
    target = y[start:]
    for d in range(max_delay + 1):
        cols = [y[start - i:len(y) - i] for i in range(1, na + 1)]
        cols += [u[start - d - j:len(u) - d - j] for j in range(nb)]
        phi = np.column_stack(cols)
        theta, *_ = np.linalg.lstsq(phi, target, rcond=None)
        err = float(np.sqrt(np.mean((target - phi @ theta) ** 2)))
        if best is None or err < best.rms_error:
            best = ArxModel(theta[:na], theta[na:], d, err)
    return best


def compensate(model: ArxModel, reference: np.ndarray, lower=-np.inf, upper=np.inf,
               y0: float | None = None) -> np.ndarray:
    """Bounded input q (lower <= q <= upper) whose simulated output follows the
    reference, the actuator starting at rest at reference[0]."""
    ref = np.asarray(reference, dtype=float)
    n = len(ref)
    start = ref[0] if y0 is None else float(y0)
    q0 = start / model.dc_gain
    # superposition: Sim(q) = steady response to q0 + M (q - q0)
    M = model.response_matrix(n)
    lo = np.broadcast_to(np.asarray(lower, float), (n,)) - q0
    hi = np.broadcast_to(np.asarray(upper, float), (n,)) - q0
    if np.any(lo > hi):
        raise StylemotionError("the actuator bounds leave no input")
    d = model.delay
    free = n - d               # inputs after this cannot reach the output in time
    sol = lsq_linear(M[:, :free], ref - start, bounds=(lo[:free], hi[:free]), method="bvls")
    q = np.empty(n)
    q[:free] = sol.x + q0
    q[free:] = np.clip(ref[free:] / model.dc_gain, lo[free:] + q0, hi[free:] + q0)
    return q
