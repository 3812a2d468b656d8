"""Natural cubic spline (thesis §4.3.2) as a linear map from the key values.

With the knot times fixed, a natural cubic spline is linear in the values it passes
through: y(t) = B(t) @ y_keys. The optimisation needs that basis at hundreds of sample
times for every residual and every perturbation of the key postures, so it is built
once per set of knot times (a small tridiagonal solve) instead of constructing a
scipy CubicSpline per call; tests/test_spatial_kinematics.py checks it against
scipy's CubicSpline(bc_type="natural") to 1e-12.
"""
from __future__ import annotations

import numpy as np


def second_derivative_map(knots: np.ndarray) -> np.ndarray:
    """(n, n) matrix S with the spline's second derivatives at the knots M = S @ y:
    M_0 = M_{n-1} = 0, and for the interior knots
    h_{i-1} M_{i-1} + 2 (h_{i-1} + h_i) M_i + h_i M_{i+1} = 6 (dy_i/h_i - dy_{i-1}/h_{i-1})."""
    x = np.asarray(knots, float)
    n = len(x)
    h = np.diff(x)
    if np.any(h <= 0):
        raise ValueError("spline knots must increase")
    S = np.zeros((n, n))
    if n > 2:
        r = np.arange(n - 2)
        A = np.zeros((n - 2, n - 2))
        A[r, r] = 2 * (h[:-1] + h[1:])
        A[r[1:], r[1:] - 1] = h[1:-1]
        A[r[:-1], r[:-1] + 1] = h[1:-1]
        R = np.zeros((n - 2, n))
        R[r, r] = 6 / h[:-1]
        R[r, r + 1] = -6 / h[:-1] - 6 / h[1:]
        R[r, r + 2] = 6 / h[1:]
        S[1:-1] = np.linalg.solve(A, R)
    return S


def natural_spline_basis(knots: np.ndarray, t: np.ndarray, deriv: int = 0,
                         S: np.ndarray | None = None) -> np.ndarray:
    """(len(t), len(knots)) matrix B with spline(t) = B @ values (derivative ``deriv``
    0, 1 or 2); outside the knots the end pieces extend, as scipy's CubicSpline.
    ``S``: :func:`second_derivative_map` of the knots, when already known."""
    x = np.asarray(knots, float)
    t = np.asarray(t, float)
    n = len(x)
    h = np.diff(x)
    if S is None:
        S = second_derivative_map(x)
    seg = np.clip(np.searchsorted(x, t, side="right") - 1, 0, n - 2)
    hi = h[seg]
    u = t - x[seg]                  # from the left knot
    w = x[seg + 1] - t              # to the right knot
    B = np.zeros((len(t), n))
    rows = np.arange(len(t))
    if deriv == 0:
        cy0, cy1 = w / hi, u / hi
        cm0 = w ** 3 / (6 * hi) - hi * w / 6
        cm1 = u ** 3 / (6 * hi) - hi * u / 6
    elif deriv == 1:
        cy0, cy1 = -1 / hi, 1 / hi
        cm0 = -w ** 2 / (2 * hi) + hi / 6
        cm1 = u ** 2 / (2 * hi) - hi / 6
    elif deriv == 2:
        cy0 = cy1 = np.zeros_like(t)
        cm0, cm1 = w / hi, u / hi
    else:
        raise ValueError("deriv must be 0, 1 or 2")
    B[rows, seg] += cy0
    B[rows, seg + 1] += cy1
    B += cm0[:, None] * S[seg] + cm1[:, None] * S[seg + 1]
    return B
