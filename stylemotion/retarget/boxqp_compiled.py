"""boxqp.solve_box_qp_hybrid compiled with numba: the same answers, bit for bit.

Why: the retargeting IK solves some 50,000 of these 32-38 variable box QPs a dance,
and in numpy each costs ~80 us, nearly all of it call overhead (a dozen small numpy
calls per pivoting step). Compiled, a solve costs a few microseconds of arithmetic.

Why bit for bit, and how: the IK's result is chaotic in rounding (see
solve_box_qp_hybrid), so a faster solver must not change a single answer. Every
floating-point operation that is not exact elementwise arithmetic goes to the very
routine numpy itself calls for it, in numpy's own OpenBLAS (found next to numpy,
called through its address): LAPACK dgesv for numpy.linalg.solve, and for
ndarray.dot what numpy's cblas_matrixproduct picks by shape (dgemv for a matrix,
ddot for a single row, one product for a single column). numba's own np.linalg and
np.dot would call scipy's OpenBLAS, another build whose dgesv rounds differently.
A self-check against the numpy version on random problems runs before first use;
if anything is missing or differs (another numpy build), the numpy version is used.

Compiled once per machine (numba's cache, a few seconds), loaded in ~0.3 s after.
STYLEMOTION_COMPILED_QP=0 turns it off (the numpy version, for comparison).
"""
from __future__ import annotations

import ctypes
import glob
import os

import numba
import numpy as np
from llvmlite import ir
from numba import types
from numba.extending import intrinsic

_state = {"kernel": None, "tried": False}


def _openblas_functions():
    """Addresses of dgesv, dgemv and ddot in numpy's own OpenBLAS (ILP64, as numpy's
    wheels ship it), or None."""
    libs = sorted(glob.glob(os.path.join(os.path.dirname(np.__file__), os.pardir,
                                         "numpy.libs", "libscipy_openblas64_*.so")))
    if not libs:
        return None
    lib = ctypes.CDLL(libs[0])
    try:
        return np.array([ctypes.cast(getattr(lib, name), ctypes.c_void_p).value
                         for name in ("scipy_dgesv_64_", "scipy_dgemv_64_", "scipy_ddot_64_")],
                        dtype=np.int64)
    except AttributeError:
        return None


# Calls of a C function by address with pointer arguments (given as integers): an
# address passed at run time keeps the compiled code cacheable (a ctypes global would
# not be), and module-level functions keep numba's cache keys stable between runs.
def _codegen(n_args, returns_double):
    def codegen(context, builder, signature, args):
        ptr_t = ir.IntType(8).as_pointer()
        ret = ir.DoubleType() if returns_double else ir.VoidType()
        fn = builder.inttoptr(args[0], ir.FunctionType(ret, [ptr_t] * n_args).as_pointer())
        out = builder.call(fn, [builder.inttoptr(v, ptr_t) for v in args[1:]])
        return out if returns_double else context.get_dummy_value()
    return codegen


@intrinsic
def call8(typingctx, addr, p0, p1, p2, p3, p4, p5, p6, p7):
    return types.void(types.int64, *([types.intp] * 8)), _codegen(8, False)


@intrinsic
def call11(typingctx, addr, p0, p1, p2, p3, p4, p5, p6, p7, p8, p9, p10):
    return types.void(types.int64, *([types.intp] * 11)), _codegen(11, False)


@intrinsic
def call5(typingctx, addr, p0, p1, p2, p3, p4):
    return types.float64(types.int64, *([types.intp] * 5)), _codegen(5, True)


# The GIL held (nogil=False): the workspace is shared. numpy's error model: a float
# division by zero gives inf as in numpy, with no check for Python's exception.
jit = numba.njit(cache=True, nogil=False, error_model="numpy")


# Fortran arguments by reference: ints [n, nrhs 1, lda, info, inc 1, trans "T", m, n]
# (int64: ILP64), doubles [alpha 1.0, beta 0.0].
@jit
def dgemv(fns, A, x, y, ints, doubles):
    # y = A x for a C-ordered A (m x k): cblas_dgemv(RowMajor, NoTrans) is the
    # Fortran dgemv('T', k, m, 1, A, k, x, 1, 0, y, 1).
    m, k = A.shape
    y[:m] = 0.0
    ints[5] = 84   # 'T'
    ints[6] = k
    ints[7] = m
    p = ints.ctypes.data
    d = doubles.ctypes.data
    call11(fns[1], p + 40, p + 48, p + 56, d, A.ctypes.data, p + 48, x.ctypes.data,
           p + 32, d + 8, y.ctypes.data, p + 32)

@jit
def matvec(fns, A, x, y, ints, doubles):
    """numpy's A.dot(x) into y[:m] for a C-ordered A (m x k), k >= 1 (see above)."""
    m, k = A.shape
    if k == 1:
        for i in range(m):
            y[i] = A[i, 0] * x[0]
    elif m == 1:
        ints[6] = k
        p = ints.ctypes.data
        # (numpy's DOUBLE_dot adds the ddot to a sum of 0.0: a -0.0 becomes 0.0)
        y[0] = 0.0 + call5(fns[2], p + 48, A.ctypes.data, p + 32, x.ctypes.data, p + 32)
    else:
        dgemv(fns, A, x, y, ints, doubles)

@jit
def free_minimiser(fns, H, g, x, state, out, lu, piv, rhs_buf, ints, doubles):
    """out[free] = numpy.linalg.solve(H_FF, g_F - H_FB.dot(x_B)); returns the number
    of free variables and LAPACK's info (> 0: a singular block)."""
    n = state.shape[0]
    nf = 0
    for i in range(n):
        if state[i] == 0:
            nf += 1
    if nf == 0:
        return 0, 0
    fi = np.empty(nf, np.intp)
    bi = np.empty(n - nf, np.intp)
    a = b = 0
    for i in range(n):
        if state[i] == 0:
            fi[a] = i
            a += 1
        else:
            bi[b] = i
            b += 1
    rhs = rhs_buf[:nf]
    for r in range(nf):
        rhs[r] = g[fi[r]]
    if n - nf:
        Hb = np.empty((nf, n - nf))
        xb = np.empty(n - nf)
        for r in range(nf):
            for c in range(n - nf):
                Hb[r, c] = H[fi[r], bi[c]]
        for c in range(n - nf):
            xb[c] = x[bi[c]]
        prod = np.empty(nf)
        matvec(fns, Hb, xb, prod, ints, doubles)
        for r in range(nf):
            rhs[r] = rhs[r] - prod[r]
    # dgesv on H_FF in column order (numpy's linearised copy; H is symmetric anyway)
    for c in range(nf):
        for r in range(nf):
            lu[c * nf + r] = H[fi[r], fi[c]]
    ints[0] = nf
    ints[1] = 1
    ints[2] = nf
    ints[3] = 0
    p = ints.ctypes.data
    call8(fns[0], p, p + 8, lu.ctypes.data, p + 16, piv.ctypes.data, rhs.ctypes.data,
          p + 16, p + 24)
    info = ints[3]
    for r in range(nf):
        out[fi[r]] = rhs[r]
    return nf, info

@jit
def gtol_of(H, g, lo, hi, tol):
    return tol + 1e-12 * (np.abs(g).max() + np.abs(H).max() * max(np.abs(lo).max(), np.abs(hi).max()))

@jit
def hybrid(fns, H, g, lo, hi, state, pivots, max_iter, tol, lu, piv, rhs_buf, hx, ints, doubles):
    """solve_box_qp_hybrid's two stages; status 0: solved; otherwise (1 a non-finite
    answer, 2 the active-set stage did not finish, 3 LAPACK found a singular block)
    the caller runs the numpy version, which handles each case as before."""
    n = g.shape[0]
    x = np.zeros(n)
    have_gtol = False
    gtol = 0.0
    lo_t = lo - tol
    hi_t = hi + tol
    solves = 0
    for solves in range(1, pivots + 1):
        x = hi.copy()
        for i in range(n):
            if state[i] < 0:
                x[i] = lo[i]
        nf, info = free_minimiser(fns, H, g, x, state, x, lu, piv, rhs_buf, ints, doubles)
        if info != 0:
            return x, solves, 3
        matvec(fns, H, x, hx, ints, doubles)
        any_out = False
        any_wrong = False
        for i in range(n):
            if x[i] < lo_t[i] or x[i] > hi_t[i]:
                any_out = True
            if state[i] * (hx[i] - g[i]) > tol:
                any_wrong = True
        if any_wrong and not have_gtol:
            gtol = gtol_of(H, g, lo, hi, tol)
            have_gtol = True
        wtol = gtol if any_wrong else tol
        if not any_out:
            clean = True
            for i in range(n):
                if state[i] * (hx[i] - g[i]) > wtol:
                    clean = False
            if clean:
                if not np.isfinite(x).all():
                    return x, solves, 1
                return x, solves, 0
        for i in range(n):
            wrong = state[i] * (hx[i] - g[i]) > wtol
            if x[i] < lo_t[i]:
                state[i] = -1
            elif x[i] > hi_t[i]:
                state[i] = 1
            if wrong:
                state[i] = 0
    x = np.minimum(np.maximum(x, lo), hi)
    for i in range(n):
        state[i] = -1 if x[i] <= lo[i] else (1 if x[i] >= hi[i] else 0)
    if not have_gtol:
        gtol = gtol_of(H, g, lo, hi, tol)
    more = 0
    for more in range(1, max_iter + 1):
        target = x.copy()
        nf, info = free_minimiser(fns, H, g, x, state, target, lu, piv, rhs_buf, ints, doubles)
        if info != 0:
            return x, solves + more, 3
        if nf:
            jb = -1
            best = np.inf
            for i in range(n):
                if target[i] < lo_t[i] or target[i] > hi_t[i]:
                    s = target[i] - x[i]
                    room = lo[i] - x[i] if s < 0 else hi[i] - x[i]
                    r = min(max(room / s, 0.0), 1.0)
                    if jb < 0 or r < best:
                        best, jb = r, i
            if jb >= 0:
                step = target - x
                x = x + best * step
                if step[jb] < 0:
                    state[jb], x[jb] = -1, lo[jb]
                else:
                    state[jb], x[jb] = 1, hi[jb]
                continue
        x = target
        matvec(fns, H, x, hx, ints, doubles)
        j = 0
        wj = state[0] * (hx[0] - g[0])
        for i in range(1, n):
            w = state[i] * (hx[i] - g[i])
            if w > wj:
                j, wj = i, w
        if wj <= gtol:
            return np.minimum(np.maximum(x, lo), hi), solves + more, 0
        state[j] = 0
    return x, solves + more, 2


class _Kernel:
    def __init__(self, hybrid, fns):
        self.hybrid, self.fns = hybrid, fns
        self.work = {}
        self.ints = np.zeros(8, dtype=np.int64)
        self.ints[4] = 1
        self.doubles = np.array([1.0, 0.0])

    def __call__(self, H, g, lo, hi, state, pivots, max_iter, tol):
        n = g.shape[0]
        w = self.work.get(n)
        if w is None:
            w = self.work[n] = (np.empty(n * n), np.empty(n, dtype=np.int64), np.empty(n), np.empty(n))
        return self.hybrid(self.fns, H, g, lo, hi, state, pivots, max_iter, tol, *w,
                           self.ints, self.doubles)


def kernel():
    """The compiled solver (a callable like boxqp's, returning (x, solves, status) and
    updating ``state`` in place), or None where it cannot be used."""
    if _state["tried"]:
        return _state["kernel"]
    _state["tried"] = True
    if os.environ.get("STYLEMOTION_COMPILED_QP", "1") == "0":
        return None
    try:
        fns = _openblas_functions()
        if fns is None:
            return None
        k = _Kernel(hybrid, fns)
        if _agrees(k):
            _state["kernel"] = k
    except Exception:   # pragma: no cover - numba cannot compile here
        _state["kernel"] = None
    return _state["kernel"]


def _agrees(k) -> bool:
    """Bit-identical to the numpy version on random damped problems of the IK's sizes
    and a range of active sets (both stages exercised)."""
    from stylemotion.retarget import boxqp
    rng = np.random.default_rng(7)
    for trial in range(60):
        n = (2, 6, 32, 38)[trial % 4]
        M = rng.standard_normal((n + 4, n))
        H = M.T @ M + 1e-3 * np.eye(n)
        g = rng.standard_normal(n) * 3
        lo = -rng.uniform(0.0, 0.5, n)
        hi = rng.uniform(0.0, 0.5, n)
        active = rng.integers(-1, 2, n).astype(np.int8)
        pivots = (1, 3, 8)[trial % 3]
        x0, s0, n0 = boxqp._solve_box_qp_hybrid_numpy(H, g, lo, hi, active, pivots)
        state = active.copy()
        x1, n1, status = k(H, g, lo, hi, state, pivots, 200, 1e-12)
        if status != 0 or n0 != n1 or not np.array_equal(x0, x1) or not np.array_equal(s0, state):
            return False
    return True
