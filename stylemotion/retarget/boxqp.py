"""Box-constrained quadratic programme: min 1/2 x'Hx - g'x, lo <= x <= hi.

Why hand-written: retargeting solves one such problem (about 38 variables) two or
three times per frame, 7,600 frames a dance. scipy.optimize.lsq_linear(method="bvls")
costs around a millisecond per call in Python overhead alone, which is the whole frame
budget; no QP library is among the project's dependencies. The problems are small,
dense and well conditioned (damped), and consecutive frames activate nearly the same
bounds, so block principal pivoting (Judice & Pires 1994; Portugal et al. 1994) warm
started from the previous frame's active set usually finishes in one or two linear
solves.
"""
from __future__ import annotations

import numpy as np



def _public_solve1(a, b):
    return np.linalg.solve(a, b)


def _checked_solve1():
    """numpy.linalg.solve's own LAPACK gufunc (private: same bits without the argument
    checks), if this numpy has it and, called as here, it agrees with the public call
    on a test system and fills its answer with NaN when LAPACK fails (a singular
    system: see _lapack_failed); else the public call. It is called on float64 arrays
    without numpy.linalg.solve's signature="dd->d": the ufunc then picks that same loop
    itself, and parsing the signature string would cost a third of a 32-variable solve."""
    try:
        from numpy.linalg._umath_linalg import solve1
        a = np.array([[4.0, 1.0], [1.0, 3.0]])
        b = np.array([1.0, 2.0])
        with np.errstate(all="ignore"):
            singular = solve1(np.ones((2, 2)), b)
        if np.array_equal(solve1(a, b), np.linalg.solve(a, b)) and np.isnan(singular).all():
            return solve1
    except Exception:   # pragma: no cover - another numpy: the public call
        pass
    return _public_solve1


_solve1 = _checked_solve1()


def _solve_free(H, g, x, free, out):
    """out[free] = the minimiser over the free variables with the others held at x."""
    fi = np.flatnonzero(free)
    bi = np.flatnonzero(~free)
    rhs = g[fi]
    if len(bi):
        rhs = rhs - H[fi[:, None], bi] @ x[bi]
    out[fi] = np.linalg.solve(H[fi[:, None], fi], rhs)


def _pivot(H, g, lo, hi, state, x, tol, gtol):
    """One block-pivoting step: x solved with the bounds ``state`` marks as active,
    and the masks of the variables that break feasibility or optimality (free ones
    beyond a bound, bound ones whose multiplier has the wrong sign)."""
    at_lo, at_hi = state < 0, state > 0
    free = ~(at_lo | at_hi)
    x[at_lo] = lo[at_lo]
    x[at_hi] = hi[at_hi]
    if free.any():
        _solve_free(H, g, x, free, x)
    grad = H @ x - g   # gradient of the objective; multipliers of the bound variables
    below = free & (x < lo - tol)
    above = free & (x > hi + tol)
    # At lo the multiplier is grad >= 0 (raising x would not help); at hi grad <= 0.
    wrong = (at_lo & (grad < -gtol)) | (at_hi & (grad > gtol))
    return below, above, wrong


def solve_box_qp(H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                 active: np.ndarray | None = None, max_iter: int = 25,
                 tol: float = 1e-12) -> tuple[np.ndarray, np.ndarray, int]:
    """Solve the box QP. ``active`` (n,) int8 is the initial guess of bounds that bind:
    -1 at lo, +1 at hi, 0 free (the previous frame's answer). Returns (x, active, solves).

    The answer always lies in the box: if pivoting has not settled after ``max_iter``
    solves (degenerate problems), scipy's BVLS finishes the job.
    """
    n = g.shape[0]
    state = np.zeros(n, dtype=np.int8) if active is None else active.astype(np.int8).copy()
    x = np.empty(n)
    solves = 0
    # Judice & Pires' safeguard: full exchanges while the number of infeasible
    # variables falls (with a few tries of grace); otherwise exchange only the
    # highest-index infeasible variable (Murty's rule), which cannot cycle.
    best, grace = n + 1, 3
    # Multipliers carry rounding in proportion to the problem's scale (stiff rows make
    # H large): compare them with a tolerance relative to it.
    gtol = tol + 1e-12 * (np.abs(g).max() + np.abs(H).max() * max(np.abs(lo).max(), np.abs(hi).max()))
    for solves in range(1, max_iter + 1):
        below, above, wrong = _pivot(H, g, lo, hi, state, x, tol, gtol)
        bad = below | above | wrong
        count = int(bad.sum())
        if count == 0:
            return x, state, solves
        if count < best:
            best, grace = count, 3
        elif grace > 0:
            grace -= 1
        else:
            only = np.zeros(n, dtype=bool)
            only[np.flatnonzero(bad)[-1]] = True
            below, above, wrong = below & only, above & only, wrong & only
        state[below] = -1
        state[above] = 1
        state[wrong] = 0
    # Not settled (degenerate pivoting): scipy's bounded-variable least squares on the
    # Cholesky factor, slower but sure.
    from scipy.optimize import lsq_linear
    L = np.linalg.cholesky(H)
    x = lsq_linear(L.T, np.linalg.solve(L, g), bounds=(lo, hi), method="bvls").x
    np.clip(x, lo, hi, out=x)
    state = np.where(x <= lo + tol, -1, np.where(x >= hi - tol, 1, 0)).astype(np.int8)
    return x, state, solves


def solve_box_qp_batch(H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                       max_iter: int = 25, tol: float = 1e-12, state: np.ndarray | None = None,
                       finish: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """solve_box_qp for B independent problems at once (H (B, n, n); g, lo, hi (B, n)),
    started from no active bound, or from ``state`` (B, n) (-1 lo, +1 hi, 0 free: a
    guess of the binding bounds, e.g. the last Gauss-Newton step's, which settles most
    problems in one or two solves). Each problem takes exactly the pivoting steps
    solve_box_qp takes on it; one batched linear solve per step serves all of them
    (the batched leg IK has a few hundred such frames per pass; one Python call each
    cost more than the rest of the pass). Returns (x (B, n), active (B, n), solves (B,)).
    Problems not settled in ``max_iter`` steps are finished one by one (bounded least
    squares) or, with ``finish=False``, left with solves = max_iter + 1 (x undefined).

    The reduced system H_FF x_F = g_F - H_FB x_B of each problem is solved embedded in
    a full-size one whose bound rows are identity rows, so that problems with
    different free sets share one call."""
    H, g = np.asarray(H, float), np.asarray(g, float)
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    B, n = g.shape
    state = (np.zeros((B, n), dtype=np.int8) if state is None
             else np.array(state, dtype=np.int8, copy=True))
    x_out = np.empty((B, n))
    solves = np.full(B, max_iter + 1)
    best, grace = np.full(B, n + 1), np.full(B, 3)
    gtol = tol + 1e-12 * (np.abs(g).max(axis=1) + np.abs(H).max(axis=(1, 2))
                          * np.maximum(np.abs(lo).max(axis=1), np.abs(hi).max(axis=1)))
    diag = np.arange(n)
    todo = np.arange(B)
    for it in range(1, max_iter + 1):
        st, Ht, gt, lt, ht = state[todo], H[todo], g[todo], lo[todo], hi[todo]
        at_lo, at_hi = st < 0, st > 0
        free = ~(at_lo | at_hi)
        xb = np.where(at_lo, lt, np.where(at_hi, ht, 0.0))
        rhs = np.where(free, gt - np.einsum("bij,bj->bi", Ht, xb), xb)
        M = Ht * (free[:, :, None] & free[:, None, :])
        M[:, diag, diag] += ~free
        x = np.linalg.solve(M, rhs[:, :, None])[:, :, 0]
        grad = np.einsum("bij,bj->bi", Ht, x) - gt
        below = free & (x < lt - tol)
        above = free & (x > ht + tol)
        gt_ = gtol[todo][:, None]
        wrong = (at_lo & (grad < -gt_)) | (at_hi & (grad > gt_))
        bad = below | above | wrong
        count = bad.sum(axis=1)
        ok = count == 0
        x_out[todo[ok]] = x[ok]
        solves[todo[ok]] = it
        # Judice & Pires' safeguard per problem (see solve_box_qp)
        b_t, g_t = best[todo], grace[todo]
        better = count < b_t
        spend = ~better & (g_t > 0)
        murty = ~better & ~spend & ~ok
        best[todo[better]] = count[better]
        grace[todo[better]] = 3
        grace[todo[spend]] -= 1
        if murty.any():
            last = n - 1 - np.argmax(bad[:, ::-1], axis=1)
            only = np.zeros_like(bad)
            only[np.arange(len(todo)), last] = True
            only |= ~murty[:, None]
            below, above, wrong = below & only, above & only, wrong & only
        st[below] = -1
        st[above] = 1
        st[wrong] = 0
        state[todo] = st
        todo = todo[~ok]
        if not len(todo):
            return x_out, state, solves
    if not finish:
        return x_out, state, solves
    # Not settled (degenerate pivoting): the single-problem fallback, one by one.
    from scipy.optimize import lsq_linear
    for b in todo:
        L = np.linalg.cholesky(H[b])
        xb = lsq_linear(L.T, np.linalg.solve(L, g[b]), bounds=(lo[b], hi[b]), method="bvls").x
        np.clip(xb, lo[b], hi[b], out=xb)
        x_out[b] = xb
        state[b] = np.where(xb <= lo[b] + tol, -1, np.where(xb >= hi[b] - tol, 1, 0))
    return x_out, state, solves


# Call overhead, not arithmetic, is the cost of these 32-38 variable problems: the
# helpers below use the cheapest numpy calls with the same result (np.count_nonzero
# for .any(), which goes through a Python wrapper; the ndarray methods for the np.*
# functions; a 0-d int8 zero for comparisons of the int8 state, which a Python int
# would first convert).
_ZERO8 = np.zeros((), dtype=np.int8)


def _finite(x) -> bool:
    """np.isfinite(x).all(), in fewer calls."""
    return np.count_nonzero(np.isfinite(x)) == x.size


def _lapack_failed(x) -> bool:
    """Whether numpy's LAPACK gufunc failed on the system whose answer is x: it then
    fills x with NaN, so its first entry tells. (Any other non-finite answer is what
    numpy.linalg.solve returns too, bit for bit, so only a failure needs the public
    call, which raises.)"""
    v = x.item(0)
    return v != v


def _gtol(H, g, lo, hi, tol):
    """solve_box_qp's tolerance on multipliers, relative to the problem's scale."""
    return tol + 1e-12 * (np.abs(g).max() + np.abs(H).max() * max(np.abs(lo).max(), np.abs(hi).max()))


def _primal_active_set(H, g, lo, hi, x, state, max_iter, tol, gtol):
    """Primal active-set method from a feasible ``x``: each step solves on the free set,
    walks towards that solution until a bound blocks (which then binds), or, when
    nothing blocks, frees the bound variable whose multiplier has the wrong sign. For a
    positive definite H the cost falls at every step, so it cannot cycle.

    A bound variable sits exactly at its bound throughout (it is set there, and a step
    is zero on it), so with lo <= hi only free ones can lie outside [lo - tol, hi + tol]:
    the test runs on the whole vector, which needs fewer calls than on the free part."""
    lo_t, hi_t = lo - tol, hi + tol
    solves = 0
    for solves in range(1, max_iter + 1):
        fi = np.logical_not(state).nonzero()[0]
        target = x.copy()
        if fi.size:
            # The minimiser over the free variables with the bound ones held at x: the
            # arithmetic of _solve_free in fewer numpy calls, inline (as below), and
            # numpy.linalg.solve's gufunc without its argument checks (numpy.linalg.solve
            # spends most of its 5 us on them; some 90,000 solves a dance). A singular
            # block (never seen: H is damped) goes through numpy.linalg.solve, which
            # raises as before.
            rhs = g.take(fi)
            Hf = H.take(fi, 0)
            bi = state.nonzero()[0]
            if bi.size:
                rhs = rhs - Hf.take(bi, 1).dot(x.take(bi))
            Hff = Hf.take(fi, 1)
            sol = _solve1(Hff, rhs)
            if _lapack_failed(sol):
                sol = np.linalg.solve(Hff, rhs)
            target[fi] = sol
            idx = ((target < lo_t) | (target > hi_t)).nonzero()[0]
            if idx.size:
                step = target - x
                s_i, x_i = step[idx], x[idx]
                room = np.where(s_i < 0, lo[idx] - x_i, hi[idx] - x_i)
                ratio = np.minimum(np.maximum(room / s_i, 0.0), 1.0)   # np.clip, in fewer calls
                j = int(ratio.argmin())
                x = x + ratio[j] * step
                block = idx[j]
                if s_i[j] < 0:
                    state[block], x[block] = -1, lo[block]
                else:
                    state[block], x[block] = 1, hi[block]
                continue
        x = target
        # state * grad > 0: a bound variable's multiplier of the wrong sign (0 if free).
        wrong = state * (H.dot(x) - g)
        j = int(wrong.argmax())
        if wrong[j] <= gtol:
            np.clip(x, lo, hi, out=x)
            return x, state, solves, True
        state[j] = 0
    return x, state, solves, False


def solve_box_qp_hybrid(H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                        active: np.ndarray | None = None, pivots: int = 8,
                        max_iter: int = 200, tol: float = 1e-12
                        ) -> tuple[np.ndarray, np.ndarray, int]:
    """solve_box_qp's answer, for the retargeting IK (see _solve_box_qp_hybrid_numpy):
    compiled (retarget/compiled.py: bit-identical answers, a few times faster) where
    it can be used and H is C-ordered, the numpy version otherwise and for every case
    the compiled one hands back."""
    compiled = _COMPILED[0]
    if compiled is False:
        compiled = compiled_kernel()
    if compiled is not None and H.flags.c_contiguous:
        state = np.zeros(g.shape[0], dtype=np.int8) if active is None else active.astype(np.int8)
        x, solves, status = compiled(H, g, lo, hi, state, pivots, max_iter, tol)
        if status == 0:
            return x, state, solves
    return _solve_box_qp_hybrid_numpy(H, g, lo, hi, active, pivots, max_iter, tol)


_COMPILED = [False]   # compiled.kernel() once looked for (None: not available)


def compiled_kernel():
    """The IK's compiled steps (retarget/compiled.py), looked for once per process;
    None where they cannot be used or STYLEMOTION_COMPILED_IK=0 (read before numba is
    imported)."""
    if _COMPILED[0] is False:
        import os
        _COMPILED[0] = None
        if os.environ.get("STYLEMOTION_COMPILED_IK", "1") != "0":
            try:
                from stylemotion.retarget import compiled
                _COMPILED[0] = compiled.kernel()
            except ImportError:   # pragma: no cover - no numba: the numpy version
                pass
    return _COMPILED[0]


def _solve_box_qp_hybrid_numpy(H: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                               active: np.ndarray | None = None, pivots: int = 8,
                               max_iter: int = 200, tol: float = 1e-12
                               ) -> tuple[np.ndarray, np.ndarray, int]:
    """solve_box_qp's answer, for the retargeting IK: block principal pivoting from the
    warm-started active set for up to ``pivots`` solves (usually enough: one or two),
    then, instead of scipy's BVLS (milliseconds a call; about one IK frame in ten of
    the Bandai dance needed it), a primal active-set method from the last pivoting
    iterate clipped into the box. BVLS remains the last resort. Needs lo <= hi.

    Written for few numpy calls per solve (each is a 32-38 variable problem, so call
    overhead, not arithmetic, is the cost), with the arithmetic of the plain version
    kept operation for operation: the IK's result is chaotic in rounding (a 1e-9 change
    in one solve moves the Bandai dance's joints by up to 4 rad later on), so its
    answers must not change in the last bit."""
    n = g.shape[0]
    state = np.zeros(n, dtype=np.int8) if active is None else active.astype(np.int8)
    x = np.zeros(n)
    # The multipliers' tolerance (as in solve_box_qp), taken only once a multiplier
    # exceeds tol <= gtol: most calls have none, and its eight reductions are a tenth
    # of a call's time.
    gtol = None
    lo_t, hi_t = lo - tol, hi + tol
    solves = 0
    for solves in range(1, pivots + 1):
        # The bound variables at their bounds (the free ones are overwritten below):
        # np.where(state < 0, lo, hi), in cheaper calls.
        x = hi.copy()
        np.copyto(x, lo, where=np.less(state, _ZERO8))
        fi = np.logical_not(state).nonzero()[0]
        if fi.size:   # the free variables' minimiser (see _primal_active_set)
            rhs = g.take(fi)
            Hf = H.take(fi, 0)
            bi = state.nonzero()[0]
            if bi.size:
                rhs = rhs - Hf.take(bi, 1).dot(x.take(bi))
            x[fi] = _solve1(Hf.take(fi, 1), rhs)
        # A bound variable sits at lo or hi (lo <= hi), so only free ones can be below
        # or above; state * grad > gtol is a multiplier of the wrong sign.
        below = x < lo_t
        above = x > hi_t
        wrong = state * (H.dot(x) - g)
        wrong_tol = wrong > tol
        if np.count_nonzero(wrong_tol):
            if gtol is None:
                gtol = _gtol(H, g, lo, hi, tol)
            wrong_tol = wrong > gtol
        out = below | above
        if not np.count_nonzero(out):
            if not np.count_nonzero(wrong_tol):
                if not _finite(x):   # a singular block (H not damped): as before
                    return solve_box_qp(H, g, lo, hi, active, max_iter=pivots, tol=tol)
                return x, state, solves
        else:
            state[below] = -1
            state[above] = 1
        state[wrong_tol] = 0
    x = np.clip(x, lo, hi)
    state = np.where(x <= lo, -1, np.where(x >= hi, 1, 0)).astype(np.int8)
    if gtol is None:
        gtol = _gtol(H, g, lo, hi, tol)
    x, state, more, ok = _primal_active_set(H, g, lo, hi, x, state, max_iter, tol, gtol)
    if ok:
        return x, state, solves + more
    x, state, last = solve_box_qp(H, g, lo, hi, state, max_iter=1, tol=tol)
    return x, state, solves + more + last
