"""Leg self-collision (§D): the minimal swing-foot translation.

For a run of frames where a leg capsule pair comes closer than the clearance, the STEP
responsible is the one swinging then (or, in a STAND, the one that landed last). Its
landing target (or, early in the swing, its middle point) is moved by dr solving

    minimise |dr|^2  subject to  d_p + J_d dr >= clearance   for every pair p,

d_p the pair's distance over the run and J_d its finite-difference Jacobian with respect
to the horizontal foot translation, both on the motion as this pass's refinement left
the plan (rebuilt once per pass: feet, Algorithm 3.1's waist, leg IK of the runs'
frames) — the thesis' J_d dr <= C with C = clearance - d. The Jacobian moves only the
swing foot (as the feet would be rebuilt, lower.swing_shift) and re-solves the legs' IK
on each pair's closest frame of the run, the waist held: the waist's own answer to a
landing point a centimetre away is left to the next pass's inspection (a whole rebuild
per perturbation cost 2/3 of the Bandai dance's generate time; with Algorithm 3.1's
waist following the landing, the Jacobian came 17 % instead of 23 % off the rebuild's
and the Bandai figures no better, at twice the cost). A handful of constraints in two
unknowns: scipy's SLSQP. The translation is written back into the STEP's skill
parameters; a later run of the same pass sees the foot moved by the earlier ones.
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

from stylemotion import defaults
from stylemotion.temporal import lower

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


def _next_start(plan, sp) -> float:
    """When the foot of ``sp`` lifts off again (its next STEP kept), else infinity."""
    later = [o.t0 for o in plan.steps if o is not sp and not o.removed and o.foot == sp.foot
             and o.t0 >= sp.tf]
    return min(later, default=np.inf)


def _displacement(plan, sp, which, times, deltas) -> list:
    """[(T, 3)] how far the foot of ``sp`` moves at ``times`` when its parameter moves
    by each of ``deltas``: from lift-off until the foot's next STEP (what that STEP
    does with a moved start is left to the next rebuild)."""
    inside = (times >= sp.t0) & (times < _next_start(plan, sp))
    out = [np.zeros((len(times), 3)) for _ in deltas]
    if inside.any():
        for o, moved in zip(out, lower.swing_shift(sp, times[inside], which, deltas)):
            o[inside] = moved
    return out


def _distances_and_jacobians(plan, feet, problems) -> list:
    """[(min distance per pair over the frames (P,), d of it / d dr (P, 2))] of each
    problem (STEP, which, frames, feet positions there, (base_pos, base_rot, q) there):
    the legs' IK of the frames (as a rebuild solves them, warm started from q) at those
    feet and with the swing foot moved by EPS_M along x and y. All copies of all problems
    go through one solve (each frame is its own IK problem), so the differences measure
    the move alone."""
    pos = {"left": [], "right": []}
    base_pos, base_rot, q, at, sizes = [], [], [], [], []
    for sp, which, frames, foot_pos, pose in problems:
        m = len(frames)
        sizes.append(m)
        moved = _displacement(plan, sp, which, plan.times[frames],
                              [np.eye(3)[k] * EPS_M for k in range(2)])
        for s in ("left", "right"):
            for k in range(3):
                pos[s].append(foot_pos[s] + (moved[k - 1] if k and s == sp.foot else 0.0))
        for k in range(3):
            base_pos.append(pose[0])
            base_rot.append(pose[1])
            q.append(pose[2])
            at.append(frames)
    idx = np.concatenate(at)
    pos = {s: np.concatenate(v) for s, v in pos.items()}
    rot = {s: feet.rot(s)[idx] for s in ("left", "right")}
    bp, br = np.concatenate(base_pos), np.concatenate(base_rot)
    qq, resid = plan.ik.solve(bp, br, pos, rot, np.concatenate(q), iterations=8)
    qq, _ = plan._relax_swing(feet, bp, br, pos, rot, feet.contact[idx], qq, resid)
    R, p, _ = plan.kin.joint_poses_cl(bp, br, qq, joints=plan.caps.joints)
    d = plan.caps.distances_cl(R, p)
    out, row = [], 0
    for m in sizes:
        dm = d[row:row + 3 * m].reshape(3, m, -1).min(axis=1)
        row += 3 * m
        out.append((dm[0], (dm[1:] - dm[0]).T / EPS_M))
    return out


def resolve(plan, ins, feet, waist=None) -> bool:
    """The minimal swing-foot translations for the collisions ``ins`` found, written
    into the STEPs (see the module's docstring); False when nothing moved. ``waist``
    (F, 2): the horizontal waist to measure under (default Algorithm 3.1's, as the
    loop's passes inspect; a finished pass's balanced waist for scaling's
    _collision_retry, whose collisions the balance brought)."""
    clearance = defaults.LEG_CLEARANCE_M
    target = 2.0 * clearance
    # the plan as this pass's refinement left it (durations, strides, dips)
    now = plan.feet()
    runs, done = [], set()
    for a, b in _runs(ins.collision_frames):
        f = a + int(np.argmin(ins.distances[a:b].min(axis=1)))
        j, which = _responsible(plan, f)
        if j is None or (j, which) in done:
            continue
        done.add((j, which))
        runs.append((a, b, j, which))
    if not runs:
        return False
    frames = np.concatenate([np.arange(a, b) for a, b, _, _ in runs])
    # the base and legs of the runs' frames only (the IK is per frame)
    waist = plan.initial_waist(now) if waist is None else waist
    base_pos, base_rot, q, _ = plan.solve(now, waist, window=frames)
    R, p, _ = plan.kin.joint_poses_cl(base_pos, base_rot, q, joints=plan.caps.joints)
    d = plan.caps.distances_cl(R, p)
    problems, row = [], 0
    for a, b, j, which in runs:
        # each pair's closest frame of the run: the minimum's derivative is the one there
        rows = row + np.unique(np.argmin(d[row:row + b - a], axis=0))
        row += b - a
        fr = frames[rows]
        problems.append((plan.steps[j], which, fr,
                         {s: now.pos[s][fr].copy() for s in ("left", "right")},
                         (base_pos[rows], base_rot[rows], q[rows])))
    # every run's distances and Jacobian at once; a run whose foot an earlier run of
    # this pass moved is solved again with that foot moved
    first = _distances_and_jacobians(plan, now, problems)
    changed = False
    applied = []     # (STEP, which, dr) of this pass
    for problem, (d0, J) in zip(problems, first):
        sp, which, fr, foot_pos, pose = problem
        moved = False
        for other, how, by in applied:    # (its parameter already holds the move)
            back = _displacement(plan, other, how, plan.times[fr], [-by])[0]
            if back.any():
                foot_pos[other.foot] -= back
                moved = True
        if moved:
            d0, J = _distances_and_jacobians(plan, now, [(sp, which, fr, foot_pos, pose)])[0]
        active = d0 < 4 * target
        if not active.any():
            continue        # no pair near the clearance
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
        applied.append((sp, which, shift))
        plan.mods.append({"task": sp.step.label, "phase": "collision",
                          "what": "landing point" if which == "target" else "middle point",
                          "by": [round(float(dr[0]), 4), round(float(dr[1]), 4)],
                          "min_distance_m": round(float(d0.min()), 4)})
        changed = True
    return changed
