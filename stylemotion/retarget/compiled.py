"""The retargeting IK's inner steps compiled with numba: the same answers, bit for bit.

Why: per frame the IK (ik.solve) takes a few Gauss-Newton steps, each a box QP of
32-38 variables (boxqp.solve_box_qp_hybrid) on normal equations assembled from the
task rows; 7,600 frames a dance, some 26,000 steps and 80,000 linear solves. In numpy
each step is dozens of calls on small arrays, and the call overhead, not arithmetic,
was most of the time. Compiled here: the task rows and the floor rows of a step
(``task_rows``, ``floor_rows``), the root foot's base elimination
(``eliminate_base``), the box QP (``hybrid``) and the step with a root foot
(``rooted_step``: the normal equations, the QP, the step), which is nearly every step.

Why bit for bit, and how: the IK's result is chaotic in rounding (see
solve_box_qp_hybrid), so a faster version must not change a single bit. Elementwise
arithmetic is the same IEEE operation compiled (numba does not fuse multiply-adds
without fastmath); every product and solve goes to the routine numpy itself calls for
it, in numpy's own OpenBLAS (found next to numpy, called through its address):
LAPACK dgesv for numpy.linalg.solve, and for ndarray.dot what numpy's
cblas_matrixproduct picks by shape and memory order (dgemm, dgemv with either
transpose, ddot for a single row, one product for a single column, dsyrk and the
mirrored triangle for A.T.dot(A)). numba's own np.linalg and np.dot would call
scipy's OpenBLAS, another build whose dgesv rounds differently. A self-check against
the numpy versions on random problems runs before first use; if anything is missing
or differs (another numpy build), the numpy versions run.

Compiled once per machine into numba's cache (~10 s), loaded in ~1 s after.
STYLEMOTION_COMPILED_IK=0 turns it off (boxqp.compiled_kernel: the numpy versions).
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
    """Addresses of _ROUTINES in numpy's own OpenBLAS (ILP64, as numpy's
    wheels ship it), or None."""
    libs = sorted(glob.glob(os.path.join(os.path.dirname(np.__file__), os.pardir,
                                         "numpy.libs", "libscipy_openblas64_*.so")))
    if not libs:
        return None
    lib = ctypes.CDLL(libs[0])
    try:
        return np.array([ctypes.cast(getattr(lib, f"scipy_{name}_64_"), ctypes.c_void_p).value
                         for name in _ROUTINES], dtype=np.int64)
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
def call13(typingctx, addr, p0, p1, p2, p3, p4, p5, p6, p7, p8, p9, p10, p11, p12):
    return types.void(types.int64, *([types.intp] * 13)), _codegen(13, False)


@intrinsic
def call10(typingctx, addr, p0, p1, p2, p3, p4, p5, p6, p7, p8, p9):
    return types.void(types.int64, *([types.intp] * 10)), _codegen(10, False)


@intrinsic
def call5(typingctx, addr, p0, p1, p2, p3, p4):
    return types.float64(types.int64, *([types.intp] * 5)), _codegen(5, True)


# The GIL held (nogil=False): the workspace is shared. numpy's error model: a float
# division by zero gives inf as in numpy, with no check for Python's exception.
jit = numba.njit(cache=True, nogil=False, error_model="numpy")


# Fortran arguments by reference (int64: numpy's OpenBLAS is ILP64): ``args`` holds
# constants in its first slots and each call's sizes after them; ``doubles`` is
# [alpha 1.0, beta 0.0]. ``blas``: the addresses, in _ROUTINES' order.
ONE, CHAR_T, CHAR_N, CHAR_L, INFO, S0 = 0, 1, 2, 3, 4, 5
_ROUTINES = ("dgesv", "dgemv", "ddot", "dgemm", "dsyrk")


def _new_args():
    args = np.zeros(16, dtype=np.int64)
    args[ONE], args[CHAR_T], args[CHAR_N], args[CHAR_L] = 1, ord("T"), ord("N"), ord("L")
    return args


@jit
def _dgemv(blas, trans, rows, cols, A, x, y, args, doubles):
    """The Fortran dgemv(trans, rows, cols, 1, A, rows, x, 1, 0, y, 1) (column order)."""
    args[S0], args[S0 + 1] = rows, cols
    p, d = args.ctypes.data, doubles.ctypes.data
    call11(blas[1], p + 8 * trans, p + 8 * S0, p + 8 * (S0 + 1), d, A.ctypes.data,
           p + 8 * S0, x.ctypes.data, p + 8 * ONE, d + 8, y.ctypes.data, p + 8 * ONE)


@jit
def gemv_c(blas, A, x, y, args, doubles):
    """y = A x for a C-ordered A (m x k), as numpy's dot does it: cblas_dgemv(RowMajor,
    NoTrans), i.e. the Fortran dgemv('T', k, m, 1, A, k, x, 1, 0, y, 1)."""
    m, k = A.shape
    y[:m] = 0.0
    _dgemv(blas, CHAR_T, k, m, A, x, y, args, doubles)


@jit
def gemv_ct(blas, A, x, y, args, doubles):
    """y = A^T x for a C-ordered A (k x m), as numpy's A.T.dot(x) does it (A.T is an
    F-ordered matrix): cblas_dgemv(ColMajor, NoTrans), i.e. the Fortran
    dgemv('N', m, k, 1, A, m, x, 1, 0, y, 1)."""
    k, m = A.shape
    y[:m] = 0.0
    _dgemv(blas, CHAR_N, m, k, A, x, y, args, doubles)


@jit
def matvec(blas, A, x, y, args, doubles):
    """numpy's A.dot(x) into y[:m] for a C-ordered A (m x k), k >= 1: what numpy's
    cblas_matrixproduct picks by shape."""
    m, k = A.shape
    if k == 1:
        for i in range(m):
            y[i] = A[i, 0] * x[0]
    elif m == 1:
        args[S0] = k
        p = args.ctypes.data
        # (numpy's DOUBLE_dot adds the ddot to a sum of 0.0: a -0.0 becomes 0.0)
        y[0] = 0.0 + call5(blas[2], p + 8 * S0, A.ctypes.data, p + 8 * ONE, x.ctypes.data,
                           p + 8 * ONE)
    else:
        gemv_c(blas, A, x, y, args, doubles)


@jit
def gemm_c(blas, A, B, C, args, doubles):
    """C = A B for C-ordered A (r x k), B (k x n), C (r x n), r, k, n > 1, as numpy's
    dot: cblas_dgemm(RowMajor, NoTrans, NoTrans), i.e. the Fortran
    dgemm('N', 'N', n, r, k, 1, B, n, A, k, 0, C, n)."""
    r, k = A.shape
    n = B.shape[1]
    C[:, :] = 0.0
    args[S0], args[S0 + 1], args[S0 + 2] = n, r, k
    p, d = args.ctypes.data, doubles.ctypes.data
    call13(blas[3], p + 8 * CHAR_N, p + 8 * CHAR_N, p + 8 * S0, p + 8 * (S0 + 1),
           p + 8 * (S0 + 2), d, B.ctypes.data, p + 8 * S0, A.ctypes.data, p + 8 * (S0 + 2),
           d + 8, C.ctypes.data, p + 8 * S0)


@jit
def ata_c(blas, A, C, args, doubles):
    """C = A^T A for a C-ordered A (r x n), r, n > 1, as numpy's A.T.dot(A): its syrk
    case, cblas_dsyrk(RowMajor, Upper, Trans) (the Fortran dsyrk('L', 'N', n, r, 1, A,
    n, 0, C, n)), then the upper triangle mirrored."""
    r, n = A.shape
    C[:, :] = 0.0
    args[S0], args[S0 + 1] = n, r
    p, d = args.ctypes.data, doubles.ctypes.data
    call10(blas[4], p + 8 * CHAR_L, p + 8 * CHAR_N, p + 8 * S0, p + 8 * (S0 + 1), d,
           A.ctypes.data, p + 8 * S0, d + 8, C.ctypes.data, p + 8 * S0)
    for i in range(n):
        for j in range(i + 1, n):
            C[j, i] = C[i, j]


@jit
def task_rows(Jflat, plus, minus, wvec, A_out, GP, Tall, pos_slot, pos_rel, pos_rows, ebuf):
    """ik.solve's task rows: A_out[r] = (Jflat[plus[r]] - Jflat[minus[r]]) * wvec[r],
    and the position errors GP - (Tall[pos_slot] - Tall[pos_rel]) put at pos_rows of
    ebuf (elementwise, the same operations as its numpy calls)."""
    rows, cols = A_out.shape
    for r in range(rows):
        a, b, w = plus[r], minus[r], wvec[r]
        for c in range(cols):
            A_out[r, c] = (Jflat[a, c] - Jflat[b, c]) * w
    for i in range(pos_rows.shape[0]):
        for j in range(3):
            ebuf[pos_rows[i, j]] = GP[i, j] - (Tall[pos_slot[i], j] - Tall[pos_rel[i], j])


@jit
def floor_rows(blas, corners, rotT, trans, J, watch, floor_a, floor_z, m, world, args,
               doubles):
    """ik.solve's floor rows of one foot: the sole corners below ``watch`` get the row
    J[2] + y J[3] - x J[4] and their height, from row m on; returns the next row.
    (world = corners.dot(rotT), numpy's dgemm.)"""
    gemm_c(blas, corners, rotT, world, args, doubles)
    for i in range(corners.shape[0]):
        z = world[i, 2] + trans[2]
        if z < watch:
            for c in range(J.shape[1]):
                floor_a[m, c] = (J[2, c] + world[i, 1] * J[3, c]) - world[i, 0] * J[4, c]
            floor_z[m] = z
            m += 1
    return m


@jit
def gesv(blas, a, b, n, nrhs, piv, args):
    """LAPACK dgesv on a (n x n, column order) and b (n x nrhs, column order), both
    overwritten (b with the solution); returns info (> 0: singular)."""
    args[S0], args[S0 + 1], args[INFO] = n, nrhs, 0
    p = args.ctypes.data
    call8(blas[0], p + 8 * S0, p + 8 * (S0 + 1), a.ctypes.data, p + 8 * S0, piv.ctypes.data,
          b.ctypes.data, p + 8 * S0, p + 8 * INFO)
    return args[INFO]


@jit
def eliminate_base(blas, Jc, ec, piv, args, doubles):
    """The root foot's pin as an equality: dq_base = t0 + T dq_joints, with
    P = numpy.linalg.inv(Jc[:, :6]) (dgesv against the identity, column order, as
    numpy's inv), T = (-P).dot(Jc[:, 6:]) and t0 = P.dot(ec), as ik.solve computes them.
    Returns (T, t0, info) (info > 0: Jc's base block is singular)."""
    nv = Jc.shape[1]
    a = np.empty(36)
    inv = np.zeros(36)
    for c in range(6):
        inv[c * 7] = 1.0
        for r in range(6):
            a[c * 6 + r] = Jc[r, c]
    T = np.empty((6, nv - 6))
    t0 = np.empty(6)
    info = gesv(blas, a, inv, 6, 6, piv, args)
    if info != 0:
        return T, t0, info
    P = np.empty((6, 6))
    negP = np.empty((6, 6))
    for r in range(6):
        for c in range(6):
            P[r, c] = inv[c * 6 + r]
            negP[r, c] = -inv[c * 6 + r]
    gemm_c(blas, negP, np.ascontiguousarray(Jc[:, 6:]), T, args, doubles)
    gemv_c(blas, P, ec, t0, args, doubles)
    return T, t0, 0


@jit
def free_minimiser(blas, H, g, x, state, out, lu, piv, rhs_buf, args, doubles):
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
        matvec(blas, Hb, xb, prod, args, doubles)
        for r in range(nf):
            rhs[r] = rhs[r] - prod[r]
    # dgesv on H_FF in column order (numpy's linearised copy; H is symmetric anyway)
    for c in range(nf):
        for r in range(nf):
            lu[c * nf + r] = H[fi[r], fi[c]]
    info = gesv(blas, lu, rhs, nf, 1, piv, args)
    for r in range(nf):
        out[fi[r]] = rhs[r]
    return nf, info


@jit
def gtol_of(H, g, lo, hi, tol):
    return tol + 1e-12 * (np.abs(g).max() + np.abs(H).max() * max(np.abs(lo).max(), np.abs(hi).max()))

@jit
def hybrid(blas, H, g, lo, hi, state, pivots, max_iter, tol, lu, piv, rhs_buf, hx, args, doubles):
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
        nf, info = free_minimiser(blas, H, g, x, state, x, lu, piv, rhs_buf, args, doubles)
        if info != 0:
            return x, solves, 3
        matvec(blas, H, x, hx, args, doubles)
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
        nf, info = free_minimiser(blas, H, g, x, state, target, lu, piv, rhs_buf, args, doubles)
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
        matvec(blas, H, x, hx, args, doubles)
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


@jit
def rooted_step(blas, Ar, br, T, t0, reg, post, lo, hi, state, pivots, max_iter, tol,
                lu, piv, rhs_buf, hx, args, doubles):
    """One Gauss-Newton step of the retargeting IK with a root foot (ik.solve): with the
    base eliminated (dq_base = t0 + T dq_joints), the task rows Ar (r x nv, C-ordered),
    br give the joints' normal equations, solved as a box QP. The same numpy calls'
    arithmetic as ik.solve's, each product by the routine numpy uses for it:
        Aj = Ar[:, 6:] + Ar[:, :6].dot(T);  bj = br - Ar[:, :6].dot(t0)
        H = Aj.T.dot(Aj) + diag(reg);       g = Aj.T.dot(bj) + post
        dq = [t0 + T.dot(x), x]  (x: the box QP's answer)
    Returns (dq, H, g, solves, status): status as in hybrid (not 0: the caller solves
    the QP on H, g with the numpy version)."""
    r, nv = Ar.shape
    n = nv - 6
    Ab = np.ascontiguousarray(Ar[:, :6])   # (numpy copies the non-contiguous view too)
    AbT = np.empty((r, n))
    gemm_c(blas, Ab, T, AbT, args, doubles)
    Aj = np.empty((r, n))
    for i in range(r):
        for j in range(n):
            Aj[i, j] = Ar[i, 6 + j] + AbT[i, j]
    Abt0 = np.empty(r)
    gemv_c(blas, Ab, t0, Abt0, args, doubles)
    bj = np.empty(r)
    for i in range(r):
        bj[i] = br[i] - Abt0[i]
    H = np.empty((n, n))
    ata_c(blas, Aj, H, args, doubles)
    for i in range(n):
        H[i, i] = H[i, i] + reg[i]
    g = np.empty(n)
    gemv_ct(blas, Aj, bj, g, args, doubles)
    for i in range(n):
        g[i] = g[i] + post[i]
    x, solves, status = hybrid(blas, H, g, lo, hi, state, pivots, max_iter, tol,
                               lu, piv, rhs_buf, hx, args, doubles)
    dq = np.empty(nv)
    if status == 0:
        Tx = np.empty(6)
        gemv_c(blas, T, x, Tx, args, doubles)
        for i in range(6):
            dq[i] = t0[i] + Tx[i]
        for i in range(n):
            dq[6 + i] = x[i]
    return dq, H, g, solves, status


class _Kernel:
    """The compiled pieces with their workspace (one per problem size)."""

    def __init__(self, blas):
        self.blas = blas
        self.work = {}
        self.args = _new_args()
        self.doubles = np.array([1.0, 0.0])

    def _work(self, n):
        w = self.work.get(n)
        if w is None:
            w = self.work[n] = (np.empty(n * n), np.empty(n, dtype=np.int64), np.empty(n),
                                np.empty(n))
        return w

    def __call__(self, H, g, lo, hi, state, pivots, max_iter, tol):
        """boxqp's hybrid solve: (x, solves, status), ``state`` updated in place
        (status not 0: run the numpy version instead)."""
        return hybrid(self.blas, H, g, lo, hi, state, pivots, max_iter, tol,
                      *self._work(g.shape[0]), self.args, self.doubles)

    def task_rows(self, Jflat, plus, minus, wvec, A_out, GP, Tall, pos_slot, pos_rel,
                  pos_rows, ebuf):
        task_rows(Jflat, plus, minus, wvec, A_out, GP, Tall, pos_slot, pos_rel, pos_rows,
                  ebuf)

    def floor_rows(self, corners, rotT, trans, J, watch, floor_a, floor_z, m) -> int:
        """ik.solve's floor rows of one foot from row m on (rotT C-ordered, as
        pinocchio's rotation.T is); returns the next row."""
        world = self.work.get("world")
        if world is None or world.shape != corners.shape:
            world = self.work["world"] = np.empty(corners.shape)
        return floor_rows(self.blas, corners, rotT, trans, J, watch, floor_a, floor_z, m,
                          world, self.args, self.doubles)

    def eliminate_base(self, Jc, ec):
        """(T, t0) of ik.solve's root-foot equality, bit for bit its numpy calls'; None
        where the base block is singular (numpy's inv then raises, as before) or Jc is
        not C-ordered (numpy would multiply an F-ordered Jc[:, 6:] transposed, uncopied:
        pinocchio's Jacobians are C-ordered)."""
        if not Jc.flags.c_contiguous:
            return None
        T, t0, info = eliminate_base(self.blas, Jc, ec, self._work(6)[1], self.args,
                                     self.doubles)
        return None if info else (T, t0)

    def rooted_step(self, Ar, br, T, t0, reg, post, lo, hi, active, pivots,
                    max_iter=200, tol=1e-12):
        """ik.solve's rooted step (see rooted_step): (dq, joints' active set, solves),
        bit for bit what the numpy calls give."""
        state = active.astype(np.int8)
        T = np.ascontiguousarray(T)   # (the products read it as C-ordered)
        dq, H, g, solves, status = rooted_step(
            self.blas, Ar, br, T, t0, reg, post, lo, hi, state, pivots, max_iter, tol,
            *self._work(len(reg)), self.args, self.doubles)
        if status:
            from stylemotion.retarget import boxqp
            x, state, solves = boxqp._solve_box_qp_hybrid_numpy(H, g, lo, hi, active, pivots,
                                                                max_iter, tol)
            dq = np.concatenate([t0 + T.dot(x), x])
        return dq, state, solves


def kernel():
    """The compiled pieces (a _Kernel), or None where they cannot be used."""
    if _state["tried"]:
        return _state["kernel"]
    _state["tried"] = True
    try:
        blas = _openblas_functions()
        if blas is None:
            return None
        k = _Kernel(blas)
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
    return rooted_step_agrees(k, rng, 12)


def rooted_step_agrees(k, rng, trials: int) -> bool:
    """The compiled base elimination and rooted step against ik.solve's numpy calls and
    ik.rooted_step with the numpy box QP, on random problems of the IK's sizes (r task
    rows, 6 + n columns)."""
    from stylemotion.retarget import boxqp, ik
    for trial in range(trials):
        n = int(rng.integers(2, 40))
        r = int(rng.integers(2, 60))
        A = np.zeros((r + 5, 6 + n))
        A[:] = rng.standard_normal(A.shape)
        Ar, br = A[:r], rng.standard_normal(r + 3)[:r]
        T = rng.standard_normal((6, n))
        t0 = rng.standard_normal(6) * 0.01
        reg = rng.uniform(1e-4, 0.05, n)
        post = rng.standard_normal(n) * 0.01
        lo, hi = -rng.uniform(0.0, 0.05, n), rng.uniform(0.0, 0.05, n)
        active = rng.integers(-1, 2, n).astype(np.int8)
        pivots = int(rng.integers(1, 5))
        Jc = rng.standard_normal((6, 6 + n))
        ec = rng.standard_normal(6) * 0.003
        P = np.linalg.inv(Jc[:, :6])
        T_ref, t0_ref = (-P).dot(Jc[:, 6:]), P.dot(ec)
        T_got, t0_got = k.eliminate_base(Jc, ec)
        if not (np.array_equal(T_ref, T_got) and np.array_equal(t0_ref, t0_got)):
            return False
        ref = ik.rooted_step(Ar, br, T, t0, reg, post, lo, hi, active,
                             boxqp._solve_box_qp_hybrid_numpy, pivots)
        got = k.rooted_step(Ar, br, T, t0, reg, post, lo, hi, active, pivots)
        if not (np.array_equal(ref[0], got[0]) and np.array_equal(ref[1], got[1])
                and ref[2] == got[2]):
            return False
    return True
