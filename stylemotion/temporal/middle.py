"""Middle body: SQUATs at the new timing (vertical) and the balancing waist (horizontal).

Vertical (M-1, M-2): SQUAT times are warped with the keyposes (divided by s); a SQUAT
whose joint speeds exceed the bound, or whose waist acceleration exceeds free fall,
has its depth reduced gradually down to a floor, then its period expanded, then it is
removed (§D). The profile is tasks.squats' min-jerk (zero speed and acceleration at
start, bottom and end).

Horizontal: Algorithm 3.1 (balance.initial_waist) then Nishiwaki's iterative ZMP
compensation (balance.compensate_waist) against the desired ZMP (balance.desired_zmp).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stylemotion import defaults
from stylemotion.tasks.squats import Squat, squat_depth_profile

RAMP_MIN_S = 0.4   # shortest ramp from or to standing at a SQUAT that starts or ends low


@dataclass
class SquatPlan:
    squat: object           # RobotSquat (source parameters)
    time_s: float
    start_s: float
    end_s: float
    depth_m: float
    expansions: int = 0
    removed: bool = False

    @property
    def label(self) -> str:
        return self.squat.label

    @property
    def ratio(self) -> float:
        return self.depth_m / max(self.squat.depth_m, 1e-9)

    def as_squat(self, plans=()) -> Squat:
        """The SQUAT at its planned depth. An edge it shares with another live SQUAT
        of ``plans`` (one's end, the next one's start) takes the shallower of the two
        ratios, so the waist height is continuous there: each scaled by its own, a
        plie's SQUATs met 2 mm apart (a 30 m/s^2 step), and the free-fall refinement
        cut them to 38 % without ever closing the gap."""
        start_ratio = end_ratio = self.ratio
        for q in plans:
            if q is self or q.removed:
                continue
            if abs(q.end_s - self.start_s) < 1e-6:
                start_ratio = min(start_ratio, q.ratio)
            if abs(q.start_s - self.end_s) < 1e-6:
                end_ratio = min(end_ratio, q.ratio)
        return Squat(time_s=self.time_s, start_s=self.start_s, end_s=self.end_s,
                     depth_m=self.depth_m, start_depth_m=self.squat.start_depth_m * start_ratio,
                     end_depth_m=self.squat.end_depth_m * end_ratio)


def plan_squats(squats, warp) -> list[SquatPlan]:
    return [SquatPlan(squat=q, time_s=float(warp.to_out(q.time_s)),
                      start_s=float(warp.to_out(q.start_s)), end_s=float(warp.to_out(q.end_s)),
                      depth_m=q.depth_m) for q in squats]


def _min_jerk(u):
    u = np.clip(u, 0.0, 1.0)
    return u ** 3 * (10 - 15 * u + 6 * u ** 2)


def _ramp_s(d: float) -> float:
    """Time to leave or reach standing from depth ``d`` with a min-jerk ramp whose
    peak acceleration (5.77 d / T^2) stays under half of g."""
    return max(RAMP_MIN_S, float(np.sqrt(5.78 * abs(d) / (0.5 * defaults.GRAVITY))))


def _ramps(plans: list[SquatPlan]) -> list[tuple[float, float, float, float]]:
    """(t0, d0, t1, d1) min-jerk ramps to and from standing where a SQUAT starts or
    ends below standing and no SQUAT continues it there (a captured squat running into
    an unsupported interval, or cut by the recognition): without them the waist height
    jumps, an infinite speed. A ramp never reaches into another SQUAT."""
    live = sorted((p for p in plans if not p.removed), key=lambda p: p.start_s)
    out = []
    for k, p in enumerate(live):
        sq = p.as_squat(live)
        others = live[:k] + live[k + 1:]
        if sq.start_depth_m > 1e-9 and not any(q.start_s < sq.start_s <= q.end_s + 1e-9
                                               for q in others):
            before = max([q.end_s for q in others if q.end_s <= sq.start_s] + [-np.inf])
            t0 = max(sq.start_s - _ramp_s(sq.start_depth_m), before)
            if sq.start_s > t0:
                out.append((t0, 0.0, sq.start_s, sq.start_depth_m))
        if sq.end_depth_m > 1e-9 and not any(q.start_s - 1e-9 <= sq.end_s < q.end_s
                                             for q in others):
            after = min([q.start_s for q in others if q.start_s >= sq.end_s] + [np.inf])
            t1 = min(sq.end_s + _ramp_s(sq.end_depth_m), after)
            if t1 > sq.end_s:
                out.append((sq.end_s, sq.end_depth_m, t1, 0.0))
    return out


def depth(plans: list[SquatPlan], times: np.ndarray) -> np.ndarray:
    """(F,) depth below standing: each SQUAT's task-model profile (where two share an
    edge the later owns it), plus the ramps of :func:`_ramps`."""
    t = np.asarray(times, float)
    out = np.zeros(len(t))
    for p in plans:
        if p.removed:
            continue
        inside = (t >= p.start_s) & (t <= p.end_s)
        out[inside] = squat_depth_profile(p.as_squat(plans), t[inside])
    for t0, d0, t1, d1 in _ramps(plans):
        inside = (t > t0) & (t < t1)
        out[inside] = d0 + (d1 - d0) * _min_jerk((t[inside] - t0) / (t1 - t0))
    return out


def max_acceleration(plan: SquatPlan, rate_hz: float, plans=None) -> float:
    """Peak |vertical waist acceleration| of one SQUAT with its ramps (``plans``: the
    SQUATs around it, which decide where ramps are needed; default the SQUAT alone)."""
    ramps = _ramps([plan] if plans is None else plans)
    start = min([plan.start_s] + [r[0] for r in ramps if r[2] >= plan.start_s - 1e-9
                                  and r[0] <= plan.end_s])
    end = max([plan.end_s] + [r[2] for r in ramps if r[0] <= plan.end_s + 1e-9
                              and r[2] >= plan.start_s])
    t = np.arange(np.floor(start * rate_hz), np.ceil(end * rate_hz) + 1) / rate_hz
    if len(t) < 3:
        return np.inf
    own = [plan] + [q for q in (plans or []) if q is not plan and not q.removed
                    and q.end_s > start and q.start_s < end]
    d = depth(own, t)
    return float(np.abs(np.gradient(np.gradient(d, t), t)).max())


def reduce(plan: SquatPlan, factor: float, duration_out: float, neighbours) -> tuple[str, float]:
    """One refinement of a faulty SQUAT: depth x factor down to the floor, then one
    expansion of its period (into free time around it), then removal. Returns (what, by)."""
    floor = defaults.SQUAT_DEPTH_FLOOR * plan.squat.depth_m
    if plan.depth_m > floor + 1e-6:
        new = max(plan.depth_m * factor, floor)
        by = new / plan.depth_m
        plan.depth_m = new
        return "depth", by
    if plan.expansions < defaults.SQUAT_EXPAND_STEPS:
        lo = max([q.end_s for q in neighbours if not q.removed and q.end_s <= plan.start_s + 1e-9]
                 + [0.0])
        hi = min([q.start_s for q in neighbours if not q.removed and q.start_s >= plan.end_s - 1e-9]
                 + [duration_out])
        grow = 0.25 * (plan.end_s - plan.start_s)
        new_start, new_end = max(lo, plan.start_s - grow), min(hi, plan.end_s + grow)
        plan.expansions += 1
        if new_end - new_start > plan.end_s - plan.start_s + 1e-4:
            by = (new_end - new_start) / (plan.end_s - plan.start_s)
            plan.start_s, plan.end_s = new_start, new_end
            return "period", by
    plan.removed = True
    return "removed", 0.0


def sole_centres(feet, robot) -> dict:
    """(F, 2) world centre of each sole rectangle."""
    cx = 0.5 * (robot.sole["x_min"] + robot.sole["x_max"])
    cy = 0.5 * (robot.sole["y_min"] + robot.sole["y_max"])
    out = {}
    for side in ("left", "right"):
        c, s = np.cos(feet.yaw[side]), np.sin(feet.yaw[side])
        p = feet.pos[side]
        out[side] = np.column_stack([p[:, 0] + c * cx - s * cy, p[:, 1] + s * cx + c * cy])
    return out


ZMP_ERROR_CAP_M = 0.5   # the largest ZMP error per frame the waist filter corrects


def compensate(waist_xy, zmp_of, desired, com_height, dt, iterations: int = 4,
               tol_m: float = 0.002, warm=None):
    """balance.compensate_waist's passes (Nishiwaki: measure the whole-body ZMP, remove
    its error with the cart-table relation) keeping the best pass: a pass that makes
    the error grow (a frame out of the legs' reach corrupts its ZMP) is not taken.
    ``warm``: a better start than waist_xy (the loop's previous correction carried
    onto the new Algorithm 3.1 waist: after a local refinement it is most of the
    answer, so fewer passes, each one leg IK and one ZMP, are needed); the history
    then starts at the warm start's error. Returns (waist_xy, RMS error history)."""
    from stylemotion.balance import cart_table_correction

    def error(z):
        # a frame whose floor force nearly vanishes (the waist falling about as fast
        # as gravity) has a ZMP metres or kilometres away: its error is bounded, so it
        # neither swamps the RMS nor throws the cart-table correction off everywhere
        e = np.where(np.isfinite(z), desired - z, 0.0)
        norm = np.linalg.norm(e, axis=1, keepdims=True)
        return e * np.minimum(1.0, ZMP_ERROR_CAP_M / np.maximum(norm, 1e-12))

    def err(z):
        return float(np.sqrt(np.mean(np.sum(error(z) ** 2, axis=1))))

    waist = np.asarray(waist_xy if warm is None else warm, float).copy()
    zmp = zmp_of(waist)
    best, best_rms = waist, err(zmp)
    history = [best_rms]
    last_is_best = True
    for _ in range(iterations):
        if best_rms < tol_m:
            break
        trial = best + cart_table_correction(error(zmp), com_height, dt)
        z = zmp_of(trial)
        r = err(z)
        history.append(r)
        if not np.isfinite(r) or r >= best_rms:
            last_is_best = False
            break
        best, best_rms, zmp = trial, r, z
    if not last_is_best:
        zmp_of(best)    # leave the caller's warm start (the leg IK) at the kept waist
    return best, history
