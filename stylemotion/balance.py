"""Balance: the ZMP of a motion, support polygons, and the horizontal-waist ZMP filter.

* ``zmp_from_motion``: the ZMP the multibody dynamics of a motion demand (pinocchio's
  centroidal momentum rate; the floor is z = 0). This is the figure every check uses.
* ``desired_zmp``: where the ZMP should be: under the stance foot while a foot swings,
  moving to the next support foot during STANDs (THESIS-NOTES §D).
* ``initial_waist``: Algorithm 3.1 of the thesis, the horizontal waist start point.
* ``compensate_waist``: Nishiwaki et al.'s iterative ZMP compensation. We use it rather
  than a preview controller because the whole trajectory is known off-line (and per
  segment on-line), so the exact whole-body ZMP error can be measured after each pass
  and removed with one banded solve of the cart-table relation; two or three passes
  converge, and the boundary states stay exactly where the segment grafting needs them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline, PchipInterpolator
from scipy.linalg import solve_banded

from stylemotion.defaults import GRAVITY
from stylemotion.easing import minimum_jerk
from stylemotion.motion import Fault, RobotMotion


# --------------------------------------------------------------------------- ZMP

# Below this fraction of the weight on the floor the robot is in the air: no ZMP.
FLIGHT_FORCE_FRACTION = 0.02
# Algorithm 3.1's cubic may pass its knots by this much before PCHIP replaces it.
OVERSHOOT_M = 0.03
# A STAND at least LONG_STAND_S long (a pause between phrases, seconds of a wide stance)
# rests the ZMP and the waist between the feet: they travel from the last stance foot
# to the feet's midpoint in its first ZMP_TRANSFER_S and on to the next stance foot in
# its last, instead of drifting across the whole STAND. (The thesis's dances step
# every beat; over the Bandai dance's 2-6 s STANDs between two STEPs of the same foot
# the plan kept the waist over the other foot for seconds, with the stepping foot
# 0.63 m away: beyond TALOS's leg by 20 cm.) Shorter STANDs are as the thesis has them.
LONG_STAND_S = 1.5
ZMP_TRANSFER_S = 0.5


def zmp_from_motion(motion: RobotMotion, robot, com_out: list | None = None,
                    three_point: bool = False) -> np.ndarray:
    """(F, 2) ZMP on the floor z = 0 from the whole-body dynamics of ``motion``.

    Velocities and accelerations come from central differences of the configuration
    (pinocchio.difference, so the free-flyer is handled on SE(3)); ``three_point``: the
    accelerations from the 3-point second difference instead, (q[i+1] - 2 q[i] +
    q[i-1]) / dt^2 (the central difference of central differences sees only a quarter
    of a one-frame kink; a check of a file may use either). The contact wrench
    about the CoM is the rate of change of centroidal momentum minus gravity; the ZMP
    is the floor point where its horizontal moment vanishes. Frames where the floor
    would have to pull or carry almost nothing (a flight phase) have no ZMP: NaN.
    """
    import pinocchio as pin

    model, data = robot.model, robot.data
    n = motion.n_frames
    dt = motion.dt
    qs = [robot.configuration(motion.base_pos[i], motion.base_quat[i], motion.q[i])
          for i in range(n)]
    if n < 3:
        vs = [np.zeros(model.nv)] * n
        accs = [np.zeros(model.nv)] * n
    else:
        vs = []
        for i in range(n):
            a, b = max(i - 1, 0), min(i + 1, n - 1)
            vs.append(pin.difference(model, qs[a], qs[b]) / ((b - a) * dt))
        accs = []
        if three_point:
            ahead = [pin.difference(model, qs[i], qs[i + 1]) / dt for i in range(n - 1)]
            for i in range(n):
                a, b = min(max(i - 1, 0), n - 3), min(max(i, 1), n - 2)
                accs.append((ahead[b] - ahead[a]) / dt)
        else:
            for i in range(n):
                a, b = max(i - 1, 0), min(i + 1, n - 1)
                accs.append((vs[b] - vs[a]) / ((b - a) * dt))
    mass = sum(inertia.mass for inertia in model.inertias)
    gravity = np.array([0.0, 0.0, -GRAVITY])
    zmp = np.empty((n, 2))
    coms = np.empty((n, 3))
    for i in range(n):
        dh = pin.computeCentroidalMomentumTimeVariation(model, data, qs[i], vs[i], accs[i])
        c = data.com[0].copy()
        force = dh.linear - mass * gravity          # contact force needed
        moment = dh.angular                          # contact moment about the CoM
        coms[i] = c
        fz = force[2]
        if fz < FLIGHT_FORCE_FRACTION * mass * GRAVITY:
            zmp[i] = np.nan
            continue
        zmp[i, 0] = c[0] - (moment[1] + c[2] * force[0]) / fz
        zmp[i, 1] = c[1] + (moment[0] - c[2] * force[1]) / fz
    if com_out is not None:
        com_out.append(coms)
    return zmp


# ----------------------------------------------------------------- support polygon


def convex_hull_2d(points: np.ndarray) -> np.ndarray:
    """Counter-clockwise hull of 2-D points (Andrew's monotone chain).

    Hand-written because scipy's Qhull refuses the degenerate and tiny inputs a support
    polygon produces every frame, and this is called per frame on 4-8 points."""
    pts = np.unique(np.round(np.asarray(points, float), 12), axis=0)
    if len(pts) <= 2:
        return pts
    pts = pts[np.lexsort((pts[:, 1], pts[:, 0]))]

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in pts[::-1]:
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def polygon_margin(point: np.ndarray, polygon: np.ndarray) -> float:
    """Signed distance from ``point`` to the polygon's boundary: > 0 inside."""
    point = np.asarray(point, float)
    if len(polygon) == 0:
        return -np.inf
    if len(polygon) == 1:
        return -float(np.linalg.norm(point - polygon[0]))
    if len(polygon) == 2:
        a, b = polygon
        t = np.clip(np.dot(point - a, b - a) / max(np.dot(b - a, b - a), 1e-18), 0, 1)
        return -float(np.linalg.norm(point - (a + t * (b - a))))
    distances = []
    inside = True
    for k in range(len(polygon)):
        a, b = polygon[k], polygon[(k + 1) % len(polygon)]
        edge = b - a
        normal = np.array([edge[1], -edge[0]]) / max(np.linalg.norm(edge), 1e-18)
        side = np.dot(point - a, normal)   # > 0 outside for a counter-clockwise polygon
        if side > 0:
            inside = False
        t = np.clip(np.dot(point - a, edge) / max(np.dot(edge, edge), 1e-18), 0, 1)
        distances.append(np.linalg.norm(point - (a + t * edge)))
    d = float(min(distances))
    return d if inside else -d


def hull_margins(points: np.ndarray, point: np.ndarray) -> np.ndarray:
    """polygon_margin(point[b], convex_hull_2d(points[b])) for B point sets at once:
    points (B, n, 2), point (B, 2) -> (B,).

    The hull's edges are the point pairs with every other point on their left (a
    tolerance of 1e-12 m keeps the edges through collinear corners, the usual case of
    two soles side by side); inside is on the left of all of them, and the distance
    is to the nearest of them (collinear pairs overlap on the same boundary)."""
    P = np.round(np.asarray(points, float), 12)     # as convex_hull_2d
    x = np.asarray(point, float)
    n = P.shape[1]
    ia, ib = np.nonzero(~np.eye(n, dtype=bool))
    A = P[:, ia]
    E = P[:, ib] - A                                           # (B, m, 2)
    L = np.sqrt((E ** 2).sum(axis=-1))
    rel = P[:, None, :, :] - A[:, :, None, :]                  # (B, m, n, 2)
    cross = E[..., None, 0] * rel[..., 1] - E[..., None, 1] * rel[..., 0]
    edge = (L > 1e-12) & (cross >= -1e-12 * L[..., None]).all(axis=-1)
    rp = x[:, None, :] - A
    side = E[..., 0] * rp[..., 1] - E[..., 1] * rp[..., 0]     # < 0: outside that edge
    t = np.clip((rp * E).sum(axis=-1) / np.maximum(L ** 2, 1e-18), 0, 1)
    dist = np.sqrt(((rp - t[..., None] * E) ** 2).sum(axis=-1))
    d = np.where(edge, dist, np.inf).min(axis=1)
    inside = ~(edge & (side < 0)).any(axis=1)
    return np.where(inside, d, -d)


@dataclass
class SupportTrack:
    """Which feet touch the floor at each frame and their sole corners.

    contact (F, 2) bool for (left, right); corners (F, 2, 4, 3) world sole corners."""
    contact: np.ndarray
    corners: np.ndarray

    def polygon(self, frame: int) -> np.ndarray:
        pts = [self.corners[frame, s, :, :2] for s in (0, 1) if self.contact[frame, s]]
        if not pts:
            return np.zeros((0, 2))
        return convex_hull_2d(np.concatenate(pts))


def support_track(motion: RobotMotion, robot, height_tol: float = 0.005,
                  contact: np.ndarray | None = None) -> SupportTrack:
    """Sole corners per frame; feet in contact from ``contact`` or, failing that, from
    the motion's metadata, or from sole height (all corners within ``height_tol``)."""
    n = motion.n_frames
    corners = np.empty((n, 2, 4, 3))
    for i in range(n):
        qfull = robot.configuration(motion.base_pos[i], motion.base_quat[i], motion.q[i])
        corners[i, 0] = robot.sole_corners(qfull, "left")
        corners[i, 1] = robot.sole_corners(qfull, "right")
    if contact is None and "contact" in motion.metadata:
        contact = np.asarray(motion.metadata["contact"], bool)
    if contact is None:
        contact = np.all(corners[..., 2] < height_tol, axis=2)
    return SupportTrack(contact=np.asarray(contact, bool), corners=corners)


def zmp_margins(zmp: np.ndarray, support: SupportTrack) -> np.ndarray:
    """(F,) signed distance of the ZMP to the support polygon edge (> 0 inside);
    -inf where there is no ZMP (flight) so that it counts as outside."""
    return np.array([polygon_margin(zmp[i], support.polygon(i)) if np.all(np.isfinite(zmp[i]))
                     else -np.inf for i in range(len(zmp))])


class ZmpLimit:
    """The balance bound as a limit object: the ZMP stays inside the support polygon of
    the feet in contact, with ``tolerance_m`` of slack (the issue's 1 cm)."""

    kind = "zmp"

    def __init__(self, tolerance_m: float = 0.01):
        self.tolerance_m = tolerance_m

    def margins(self, motion: RobotMotion, robot) -> np.ndarray:
        zmp = motion.metadata.get("zmp_measured")
        if zmp is None:
            zmp = zmp_from_motion(motion, robot)
        return zmp_margins(np.asarray(zmp)[:, :2], support_track(motion, robot))

    def find_faults(self, motion: RobotMotion, robot, margins: np.ndarray | None = None):
        if margins is None:
            margins = self.margins(motion, robot)
        bad = margins < -self.tolerance_m
        faults = []
        for start, end in _runs(bad):
            seg = margins[start:end]
            if np.isinf(seg).all():
                # (a run with no polygon, or no ZMP, has no distance: said in words, not
                # as "inf cm", and with a value a JSON report can hold)
                faults.append(Fault(kind="zmp", start_frame=start, end_frame=end - 1,
                                    subject="no support", value=0.0,
                                    bound=self.tolerance_m, fixed=False,
                                    note="no foot on the floor under the ZMP, or no ZMP "
                                         "(the floor carries nothing) with a foot planned "
                                         "on it"))
                continue
            worst = float(seg[np.isfinite(seg)].min())
            faults.append(Fault(kind="zmp", start_frame=start, end_frame=end - 1,
                                subject="support polygon", value=-worst,
                                bound=self.tolerance_m, fixed=False,
                                note=f"ZMP {-worst * 100:.1f} cm outside the support polygon"
                                     + (", and frames with no foot under it"
                                        if np.isinf(seg).any() else "")))
        return faults


def _runs(mask: np.ndarray):
    """(start, end) index pairs of the True runs of a boolean array."""
    padded = np.concatenate([[False], np.asarray(mask, bool), [False]])
    edges = np.flatnonzero(padded[1:] != padded[:-1])
    return list(zip(edges[::2], edges[1::2]))


def resting_stands(times: np.ndarray, swing: np.ndarray) -> list[tuple[int, int]]:
    """(start, end) frame pairs of the STANDs between two STEPs that last at least
    LONG_STAND_S: where the ZMP and the waist rest between the feet (see LONG_STAND_S)."""
    times = np.asarray(times, float)
    n = len(times)
    if n < 2:
        return []
    dt = (times[-1] - times[0]) / (n - 1)
    swing = np.asarray(swing, int)
    return [(a, b) for a, b in _runs(swing == 0)
            if a > 0 and b < n and (b - a) * dt >= LONG_STAND_S]


# ----------------------------------------------------------------- desired ZMP


def desired_zmp(times: np.ndarray, left_xy: np.ndarray, right_xy: np.ndarray,
                swing: np.ndarray) -> np.ndarray:
    """(F, 2) desired ZMP.

    swing (F,) int: 0 both feet down, 1 left foot swinging, 2 right foot swinging. While
    a foot swings the ZMP sits under the stance foot; during a STAND it travels smoothly
    (eq. 3.14's quintic) from the previous stance foot to the next one, by way of a rest
    between the feet in a STAND of LONG_STAND_S or more; before the first and after the
    last STEP it rests between the feet."""
    n = len(times)
    swing = np.asarray(swing, int)
    centre = 0.5 * (left_xy + right_xy)
    # The stance foot of each frame, -1 where both feet are down.
    stance = np.full(n, -1)
    stance[swing == 1] = 1      # left swings, right supports
    stance[swing == 2] = 0      # right swings, left supports
    target = np.where(stance[:, None] == 0, left_xy, np.where(stance[:, None] == 1, right_xy,
                                                               centre))
    out = target.copy()
    feet = (left_xy, right_xy)
    rests = set(resting_stands(times, swing))
    dt = (times[-1] - times[0]) / max(n - 1, 1)
    for start, end in _runs(stance < 0):
        before = stance[start - 1] if start > 0 else -1
        after = stance[end] if end < n else -1
        a = feet[before][start:end] if before >= 0 else centre[start:end]
        b = feet[after][start:end] if after >= 0 else centre[start:end]
        if (start, end) in rests:
            # to the midpoint, a rest there, on to the next stance foot (LONG_STAND_S)
            k = min(int(round(ZMP_TRANSFER_S / dt)), (end - start) // 2)
            mid = centre[start:end]
            ease_in = minimum_jerk(np.arange(1, end - start + 1) / (k + 1))[:, None]
            ease_out = minimum_jerk((end - start - np.arange(end - start)) / (k + 1))[:, None]
            out[start:end] = np.where(np.arange(end - start)[:, None] < (end - start) // 2,
                                      a + ease_in * (mid - a), b + ease_out * (mid - b))
            continue
        u = np.linspace(0.0, 1.0, end - start + 2)[1:-1]
        blend = 6 * u ** 5 - 15 * u ** 4 + 10 * u ** 3
        out[start:end] = a + blend[:, None] * (b - a)
    return out


# ------------------------------------------------------- Algorithm 3.1 and the filter


def initial_waist(times: np.ndarray, left_xy: np.ndarray, right_xy: np.ndarray,
                  steps: list[tuple[float, float, str]], weight: float = 0.8,
                  rests: list[tuple[float, float]] = ()) -> np.ndarray:
    """Algorithm 3.1: the initial horizontal waist trajectory (F, 2).

    steps: (start_s, mid_s, swinging foot "left"|"right") per STEP. A cubic through the
    feet midpoint at the start, a point weighted ``weight`` toward the support foot (as
    it was at the STEP's start) at each STEP's mid time, and the midpoint at the end.
    rests: (start_s, end_s) of long STANDs (resting_stands, LONG_STAND_S): beyond the
    thesis, two more knots at the feet midpoint, ZMP_TRANSFER_S inside each end."""
    t_last = float(times[-1])
    knots_t = [float(times[0])]
    kept = []
    for k, (start_s, mid_s, foot) in enumerate(steps):
        if not (knots_t[-1] + 1e-6 < mid_s < t_last - 1e-6):
            continue
        knots_t.append(float(mid_s))
        kept.append(k)
    knots_t.append(t_last)
    first = 0.5 * (left_xy[0] + right_xy[0])
    if len(knots_t) < 2 or knots_t[-1] <= knots_t[0]:
        return np.repeat(first[None], len(times), axis=0)
    # the feet at every kept STEP's start, one interpolation per coordinate
    start = np.array([steps[k][0] for k in kept], float)
    lefty = np.array([steps[k][2] == "left" for k in kept], bool)[:, None]
    at = {name: np.column_stack([np.interp(start, times, track[:, c]) for c in range(2)])
          for name, track in (("left", left_xy), ("right", right_xy))}
    support = np.where(lefty, at["right"], at["left"])
    other = np.where(lefty, at["left"], at["right"])
    kp = np.concatenate([first[None], support * weight + other * (1 - weight),
                         (0.5 * (left_xy[-1] + right_xy[-1]))[None]])
    if len(rests):
        centre = 0.5 * (left_xy + right_xy)
        extra = [t for a, b in rests for t in (a + ZMP_TRANSFER_S, b - ZMP_TRANSFER_S)
                 if knots_t[0] + 1e-6 < t < t_last - 1e-6]
        extra = [t for t in extra if min(abs(t - k) for k in knots_t) > 1e-6]
        if extra:
            mids = np.column_stack([np.interp(extra, times, centre[:, c]) for c in range(2)])
            order = np.argsort(np.concatenate([knots_t, extra]), kind="stable")
            knots_t = list(np.concatenate([knots_t, extra])[order])
            kp = np.concatenate([kp, mids])[order]
    out = CubicSpline(knots_t, kp, bc_type="clamped")(times)
    # A clamped cubic through unevenly spaced knots (a long STAND next to quick steps)
    # can swing far past them (metres on the Bandai dance), leaving the waist off the
    # feet; then a shape-preserving interpolation (PCHIP: never beyond its neighbouring
    # knots, level at a turn) is used instead.
    seg = np.clip(np.searchsorted(knots_t, times, side="right") - 1, 0, len(knots_t) - 2)
    lo = np.minimum(kp[seg], kp[seg + 1])
    hi = np.maximum(kp[seg], kp[seg + 1])
    if (np.maximum(lo - out, out - hi) > OVERSHOOT_M).any():
        out = PchipInterpolator(knots_t, kp, axis=0)(times)
    return out


def cart_zmp(waist_xy: np.ndarray, com_height: float, dt: float) -> np.ndarray:
    """(F, k) the cart-table model's ZMP x - (z/g) x'' of a waist trajectory, with the
    second difference cart_table_correction solves with (the end frames: x itself)."""
    w = np.asarray(waist_xy, float)
    acc = np.zeros_like(w)
    acc[1:-1] = (w[2:] - 2 * w[1:-1] + w[:-2]) / dt ** 2
    return w - com_height / GRAVITY * acc


def cart_feasible_waist(waist_xy: np.ndarray, desired: np.ndarray, com_height: float,
                        dt: float, radius: float, where: np.ndarray | None = None):
    """``waist_xy`` (F, 2) moved just enough that its cart-table ZMP (x - z/g x'') stays
    within ``radius`` of the desired ZMP (in the frames ``where``, default all): the
    part of the error beyond the radius is removed by one exact cart-table solve.

    Algorithm 3.1 puts the waist 80 % of the way over the support foot at each STEP's
    middle; at a human walk's pace (a STEP every 0.2-0.3 s) that asks the waist for
    accelerations of 30 m/s^2 and more, a ZMP metres away that the multibody passes,
    whose per-frame error is capped, cannot bring back. Returns (waist, largest move)."""
    w = np.asarray(waist_xy, float)
    e = desired - cart_zmp(w, com_height, dt)
    norm = np.linalg.norm(e, axis=1, keepdims=True)
    excess = e * np.maximum(0.0, 1.0 - radius / np.maximum(norm, 1e-12))
    if where is not None:
        excess[~np.asarray(where, bool)] = 0.0
    if not excess.any():
        return w.copy(), 0.0
    dx = cart_table_correction(excess, com_height, dt)
    return w + dx, float(np.abs(dx).max())


def cart_table_correction(zmp_error: np.ndarray, com_height: float, dt: float,
                          fix_start: bool = True, fix_end: bool = True) -> np.ndarray:
    """Waist shift dx (F, k) whose cart-table ZMP change equals ``zmp_error``.

    Solves dx_i - (z/g)(dx_{i+1} - 2 dx_i + dx_{i-1}) / dt^2 = e_i (Nishiwaki et al.'s
    tridiagonal system) with dx = 0 at the fixed ends, so the boundary states of a
    segment do not move."""
    e = np.asarray(zmp_error, float)
    n = e.shape[0]
    c = com_height / GRAVITY / dt ** 2
    banded = np.zeros((3, n))
    banded[0, 1:] = -c
    banded[1, :] = 1 + 2 * c
    banded[2, :-1] = -c
    rhs = e.copy()
    if fix_start:
        banded[1, 0], banded[0, 1] = 1.0, 0.0
        rhs[0] = 0.0
    else:   # free end: zero acceleration at the boundary
        banded[1, 0], banded[0, 1] = 1 + c, -c
    if fix_end:
        banded[1, -1], banded[2, -2] = 1.0, 0.0
        rhs[-1] = 0.0
    else:
        banded[1, -1], banded[2, -2] = 1 + c, -c
    return solve_banded((1, 1), banded, rhs)


def compensate_waist(waist_xy: np.ndarray, zmp_of, desired: np.ndarray, com_height: float,
                     dt: float, iterations: int = 3, tol_m: float = 0.002,
                     fix_start: bool = True, fix_end: bool = True):
    """Nishiwaki's iterative ZMP compensation of the horizontal waist trajectory.

    zmp_of(waist_xy) -> (F, 2): the whole-body ZMP of the motion rebuilt with that waist
    (the caller re-solves the legs). Returns (waist_xy, zmp, history of RMS errors).

    Guard: a pass whose error grows (or is not finite) is not taken and the passes
    stop: a frame the legs cannot reach corrupts its ZMP, and feeding that back
    diverges (errors of 1e29 were seen). The best waist so far is returned; the
    history still records the rejected pass, so the caller can see it happened."""
    waist = np.asarray(waist_xy, float).copy()
    zmp = zmp_of(waist)
    history = [float(np.sqrt(np.mean(np.sum((zmp - desired) ** 2, axis=1))))]
    best = history[0]
    for _ in range(iterations):
        if best < tol_m or not np.isfinite(best):
            break
        trial = waist + cart_table_correction(desired - zmp, com_height, dt,
                                              fix_start=fix_start, fix_end=fix_end)
        z = zmp_of(trial)
        err = float(np.sqrt(np.mean(np.sum((z - desired) ** 2, axis=1))))
        history.append(err)
        if not np.isfinite(err) or err >= best:
            break
        waist, zmp, best = trial, z, err
    return waist, zmp, history
