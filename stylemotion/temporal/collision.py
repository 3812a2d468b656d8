"""Leg self-collision (§D): the minimal swing-foot translation.

For a run of frames where a leg capsule pair comes closer than the clearance, the STEP
responsible is the one swinging then (or, in a STAND, the one that landed last). Its
landing target (or, early in the swing, its middle point) is moved by dr solving

    minimise |dr|^2  subject to  d_p + J_d dr >= clearance   for every pair p,

J_d the finite-difference Jacobian of the pair distances (closest frame of the run)
with respect to the horizontal foot translation — the thesis' J_d dr <= C with
C = clearance - d. A handful of constraints in two unknowns: scipy's SLSQP.
The translation is written back into the STEP's skill parameters.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

from stylemotion import defaults

EPS_M = 0.01


def _runs(mask):
    padded = np.concatenate([[False], np.asarray(mask, bool), [False]])
    edges = np.flatnonzero(padded[1:] != padded[:-1])
    return list(zip(edges[::2], edges[1::2]))


def _responsible(plan, frame: int):
    """(step index, which parameter) for a collision at ``frame``."""
    t = frame / plan.rate
    best, best_tf = None, -np.inf
    for j, sp in enumerate(plan.steps):
        if sp.removed:
            continue
        if sp.t0 <= t <= sp.tf:
            t1, _ = sp.middle(sp.r0, sp.rf)
            return j, ("mid" if t < t1 else "target")
        if sp.tf <= t and sp.tf > best_tf:
            best, best_tf = j, sp.tf
    return (best, "target") if best is not None else (None, None)


def _distances_at(plan, frames, window):
    """Min distance per pair over ``frames`` after rebuilding the motion."""
    feet = plan.feet()
    waist = plan.initial_waist(feet)
    # the leg IK of the window's frames only (per frame, as a whole solve gives them)
    base_pos, base_rot, q, _ = plan.solve(feet, waist, window=slice(window[0], window[1]))
    R, p, _ = plan.kin.joint_poses_cl(base_pos, base_rot, q, joints=plan.caps.joints)
    d = plan.caps.distances_cl(R, p)
    return d[frames - window[0]].min(axis=0)


def resolve(plan, ins, feet) -> bool:
    clearance = defaults.LEG_CLEARANCE_M
    target = 2.0 * clearance
    changed = False
    done = set()
    n = len(plan.times)
    for a, b in _runs(ins.collision_frames):
        f = a + int(np.argmin(ins.distances[a:b].min(axis=1)))
        j, which = _responsible(plan, f)
        if j is None or (j, which) in done:
            continue
        done.add((j, which))
        sp = plan.steps[j]
        frames = np.arange(a, b)
        window = (max(a - 2, 0), min(b + 2, n))
        d0 = _distances_at(plan, frames, window)
        active = d0 < 4 * target
        if not active.any():
            continue        # no pair near the clearance: no Jacobian needed
        J = np.zeros((len(d0), 2))
        for axis in range(2):
            delta = np.zeros(3)
            delta[axis] = EPS_M
            if which == "target":
                sp.target = sp.target + delta
            else:
                sp.mid_shift = sp.mid_shift + delta / max(sp.alpha, 1e-6)
            J[:, axis] = (_distances_at(plan, frames, window) - d0) / EPS_M
            if which == "target":
                sp.target = sp.target - delta
            else:
                sp.mid_shift = sp.mid_shift - delta / max(sp.alpha, 1e-6)
        Ja, da = J[active], d0[active]
        cons = {"type": "ineq", "fun": lambda x: da + Ja @ x - target, "jac": lambda x: Ja}
        res = minimize(lambda x: x @ x, np.zeros(2), jac=lambda x: 2 * x, constraints=[cons],
                       method="SLSQP", options={"maxiter": 50})
        dr = res.x if res.success else (np.linalg.pinv(Ja) @ np.maximum(target - da, 0))
        dr = np.clip(dr, -0.1, 0.1)
        if np.linalg.norm(dr) < 1e-5:
            continue
        shift = np.array([dr[0], dr[1], 0.0])
        if which == "target":
            sp.target = sp.target + shift
        else:
            sp.mid_shift = sp.mid_shift + shift / max(sp.alpha, 1e-6)
        plan.mods.append({"task": sp.step.label, "phase": "collision",
                          "what": "landing point" if which == "target" else "middle point",
                          "by": [round(float(dr[0]), 4), round(float(dr[1]), 4)],
                          "min_distance_m": round(float(d0.min()), 4)})
        changed = True
    return changed
