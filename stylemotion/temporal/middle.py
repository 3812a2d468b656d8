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

    def as_squat(self) -> Squat:
        ratio = self.depth_m / max(self.squat.depth_m, 1e-9)
        return Squat(time_s=self.time_s, start_s=self.start_s, end_s=self.end_s,
                     depth_m=self.depth_m, start_depth_m=self.squat.start_depth_m * ratio,
                     end_depth_m=self.squat.end_depth_m * ratio)


def plan_squats(squats, warp) -> list[SquatPlan]:
    return [SquatPlan(squat=q, time_s=float(warp.to_out(q.time_s)),
                      start_s=float(warp.to_out(q.start_s)), end_s=float(warp.to_out(q.end_s)),
                      depth_m=q.depth_m) for q in squats]


def depth(plans: list[SquatPlan], times: np.ndarray) -> np.ndarray:
    """(F,) depth below standing; where two squats share an edge the later owns it."""
    out = np.zeros(len(times))
    for p in plans:
        if p.removed:
            continue
        inside = (times >= p.start_s) & (times <= p.end_s)
        out[inside] = squat_depth_profile(p.as_squat(), times[inside])
    return out


def max_acceleration(plan: SquatPlan, rate_hz: float) -> float:
    t = np.arange(np.floor(plan.start_s * rate_hz), np.ceil(plan.end_s * rate_hz) + 1) / rate_hz
    if len(t) < 3:
        return np.inf
    d = squat_depth_profile(plan.as_squat(), t)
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

    def err(z):
        return float(np.sqrt(np.mean(np.sum((z - desired) ** 2, axis=1))))

    waist = np.asarray(waist_xy if warm is None else warm, float).copy()
    zmp = zmp_of(waist)
    best, best_rms = waist, err(zmp)
    history = [best_rms]
    last_is_best = True
    for _ in range(iterations):
        if best_rms < tol_m:
            break
        trial = best + cart_table_correction(desired - zmp, com_height, dt)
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
