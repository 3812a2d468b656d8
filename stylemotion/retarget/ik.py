"""Per-frame whole-body IK: weighted tasks, joint band and speed as box constraints.

Each frame starts from the previous frame's solution and takes a few Gauss-Newton
steps on  sum_i w_i |J_i dq - e_i|^2 + w_post |q_ref - q - dq|^2 + damping |dq|^2
(q_ref: targets.posture, the default posture with the arms on their selected branch)
subject to  max(band_lo, q_prev - v dt) <= q + dq <= min(band_hi, q_prev + v dt)
for every joint (and a per-step trust bound), so the band and the speed bound hold
exactly while the tasks trade off by weight.

Contacts: as soon as a foot is down, one stance foot is the root — its pin is an
equality that eliminates the base from the solve, so the base moves only through the
speed-bounded legs; another stance foot is weighted far above the rest; the pelvis is
soft and gives way. A capture landing waits until the robot's foot reaches the floor
(the pin follows the foot's x, y, yaw until then). The floor is hard for every sole
corner of a non-root foot: stiff rows added for the corners a step would leave below
z = 0 (active set).

Strict contacts (SolverSettings.strict_contacts, the default): a frame is judged on its
result, not on its last linearisation — it iterates (with shrinking steps) until the
root foot sits on its goal, the other stance feet hold theirs and no sole corner is
below the floor; stance feet close a gap to their pins at most 0.15 mm a frame (no
visible slip); a non-root stance foot and the floor rows are weighted far above every
task. A jump (no foot down in the capture) keeps the last root foot down as the root
until another foot lands: the robot does not leave the floor, and the report says the
jump was given up (IKResult.held_flight).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stylemotion.errors import Cancelled
import pinocchio as pin

from stylemotion.retarget import contacts as contact_mod
from stylemotion.retarget.boxqp import (_lapack_failed, compiled_kernel, solve_box_qp,
                                        solve_box_qp_hybrid)
from stylemotion.retarget.targets import rot_z, yaw_of

LWA = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED



def _checked_inv():
    """numpy.linalg.inv's own LAPACK gufunc (private: same bits without the argument
    checks) if this numpy has it with this signature, it agrees with the public call
    on a test matrix and fills its answer with NaN when LAPACK fails; else the public
    call (see boxqp._checked_solve1)."""
    try:
        from numpy.linalg._umath_linalg import inv
        m = np.array([[4.0, 1.0], [1.0, 3.0]])
        with np.errstate(all="ignore"):
            singular = inv(np.ones((2, 2)), signature="d->d")
        if np.array_equal(inv(m, signature="d->d"), np.linalg.inv(m)) and np.isnan(singular).all():
            return inv
    except Exception:   # pragma: no cover - another numpy: the public call
        pass
    return lambda M, signature=None: np.linalg.inv(M)


_inv_gufunc = _checked_inv()


def _inv(M):
    """numpy.linalg.inv(M), bit for bit, without its argument checks (see boxqp._checked_solve1)."""
    out = _inv_gufunc(M, signature="d->d")
    return np.linalg.inv(M) if _lapack_failed(out) else out   # (raises as before)


@dataclass
class SolverSettings:
    iterations: int = 3            # Gauss-Newton steps per frame (warm started)
    first_frame_iterations: int = 200
    step_tolerance: float = 1e-5   # stop a frame's iterations when max |dq| is below this
    floor_weight: float = 1e6
    # The base (free flyer) has no actuator, but a real robot's pelvis cannot jump
    # either: its speed per frame is bounded (local frame, m/s and rad/s).
    base_speed: float = 3.0
    base_turn_rate: float = 8.0
    # Safety margins inside the band and the speed bound so that rounding in files
    # (9 significant digits) can never push a figure over.
    band_margin: float = 1e-6
    speed_margin: float = 1e-4
    # Largest pin correction of the root foot per step, through the base: the foot
    # settles onto its pin vertically and in tilt, but must not slide (m, m, rad).
    root_slide: float = 0.002
    root_correction: float = 0.003
    root_turn: float = 0.02
    # Largest joint step of one Gauss-Newton iteration (rad): the root foot's equality is
    # linearised, so long steps would let it drift; the frame iterates further instead.
    trust_step: float = 0.05
    extra_iterations: int = 4      # more steps while the root foot is off its pin
    root_tolerance: float = 2e-4   # ... by more than this (m)
    floor_watch: float = 1.0       # sole corners below this height get a floor row (m)
    land_tolerance: float = 0.005  # a landing foot is down once this close to its pin (m)
    land_lever: float = 0.1        # metres per radian of tilt in that distance
    # Strict contacts (False: the behaviour before, kept for comparison). A stance foot's goal in a frame is its
    # pin, but reached from where the foot is by at most hold_slide (m) horizontally and
    # hold_turn (rad) in yaw per frame, so closing a gap to the pin never reads as slip;
    # a frame ends only once its result (not its last linearisation) has the root foot
    # on its goal, the other stance feet within hold_tolerance of theirs and no sole
    # corner below -floor_tolerance, or after strict_iterations more steps. In a jump (no
    # foot down in the capture) the last root foot stays down as the root.
    strict_contacts: bool = True
    hold_slide: float = 0.00015
    hold_turn: float = 0.002
    hold_tolerance: float = 0.00015
    floor_tolerance: float = 0.0005
    strict_iterations: int = 12
    # Pivoting steps of a box-QP solve before it falls back to scipy's BVLS (a milli-
    # second a call): a frame whose speed bounds all change state needs more than 25.
    qp_max_iter: int = 25
    # "pivot": boxqp.solve_box_qp (falls back to scipy's BVLS); "hybrid":
    # boxqp.solve_box_qp_hybrid (a primal active-set method instead, several times
    # faster on the problems that need it), with qp_pivots block-pivoting solves first.
    qp_solver: str = "hybrid"
    qp_pivots: int = 3
    pelvis_floor: float = 0.3       # strict contacts: lowest pelvis height (m)
    strict_stance_factor: float = 1e4  # a non-root stance foot's weight times this
    strict_floor_weight: float = 1e8
    # Each frame's first iterate: the previous solution with the upper body (the joints
    # that do not move a foot) moved on by this fraction of the previous frame's motion;
    # 0: the previous solution itself. With iterations=2 it is ~1.4x faster on TALOS's
    # Bandai dance, but not the default: its output differs (see bench_retarget.py).
    warm_start: float = 0.0
    # base_speed and base_turn_rate also bound a base moved by a root foot's leg in single
    # support (False: only a free base is bounded; None: robot.toml [retarget]
    # bound_rooted_base decides, default false).
    bound_rooted_base: bool | None = None


@dataclass
class IKResult:
    qfull: np.ndarray          # (F, nq)
    band_active: np.ndarray    # (F, N) bool: joint held at the edge of its band
    speed_active: np.ndarray   # (F, N) bool: joint moved at its speed bound
    floor_active: np.ndarray   # (F,) bool: a sole corner had to be pulled up
    solves: int                # linear solves of the box QP in total
    root: np.ndarray | None = None  # (F,) int: task index of the root foot, -1 none
    late_landing: np.ndarray | None = None  # (F,) bool: a capture contact waited for the foot
    held_flight: np.ndarray | None = None   # (F,) bool: no foot down in the capture, one held
    unsettled: np.ndarray | None = None     # (F,) bool: strict contacts not met at the cap


def _repin(target, start: int, end: int, placement, runs) -> None:
    """Pin a contact where the robot's foot is as it lands (on the floor, flat, with
    its yaw) when the swing fell short of the performer's; the following swing carries
    the correction and loses it by the next landing."""
    pos = target.pos
    old_xy = pos[start, :2].copy()
    old_yaw = float(yaw_of(target.rot[start]))
    new_xy = placement.translation[:2]
    new_yaw = float(yaw_of(placement.rotation))
    d_xy = new_xy - old_xy
    d_yaw = (new_yaw - old_yaw + np.pi) % (2 * np.pi) - np.pi
    if np.linalg.norm(d_xy) < 1e-4 and abs(d_yaw) < 1e-4:
        return
    pos[start:end + 1, :2] += d_xy
    # One rotation for the whole run (broadcast: the same product per frame as a stack
    # of copies of it).
    target.rot[start:end + 1] = rot_z(np.array(d_yaw)) @ target.rot[start:end + 1]
    later = [s for s, _ in runs if s > end]
    stop = later[0] if later else len(pos)
    if stop > end + 1:
        u = (np.arange(end + 1, stop) - end) / float(stop - end)
        pos[end + 1:stop, :2] += (1 - u)[:, None] * d_xy
        target.rot[end + 1:stop] = rot_z((1 - u) * d_yaw) @ target.rot[end + 1:stop]


def _held(trans_v, rotT_v, task_slot, stance, root, gp, feet_slots, corners, settings,
          pelvis_slot=-1, body_floor=None) -> bool:
    """Strict contacts: the root foot on its goal, the other stance feet within
    hold_tolerance of theirs (horizontally), no sole corner below the floor and the
    pelvis not below ``body_floor`` (each by more than floor_tolerance).
    (trans_v, rotT_v: the placements' views by slot, see _placement_views.)"""
    for i in stance:
        e = gp[i] - trans_v[task_slot[i]]
        if i == root:
            if float(np.abs(e).max()) > settings.root_tolerance:
                return False
        elif float(np.hypot(e[0], e[1])) > settings.hold_tolerance:
            return False
    for s_ in feet_slots:
        # corners.dot(rotation[2]): the corners' heights above the foot's origin.
        if float(corners.dot(rotT_v[s_][:, 2]).min()) + trans_v[s_][2] < -settings.floor_tolerance:
            return False
    if body_floor is not None and pelvis_slot >= 0 and \
            trans_v[pelvis_slot][2] < body_floor - settings.floor_tolerance:
        return False
    return True



# A pelvis this close to its floor has each step checked on the real placements.
PELVIS_PROBE_M = 0.1


def _placement_views(data, fids):
    """Views of data.oMf[fid].translation and of its rotation's transpose for each fid:
    pinocchio writes the placements in place, so the views follow every update."""
    return ([data.oMf[fid].translation for fid in fids],
            [data.oMf[fid].rotation.T for fid in fids])


def rooted_step(Ar, br, T, t0, reg, post, lo, hi, active, qp, qp_arg):
    """One Gauss-Newton step with a root foot: the base eliminated (dq_base = t0 + T
    dq_joints), the task rows Ar, br give the joints' box QP. Returns (dq, the joints'
    active set, solves). (compiled.rooted_step is this, compiled.)"""
    n = len(reg)
    Ab, Ar_j = Ar[:, :6], Ar[:, 6:]
    Aj = Ar_j + Ab.dot(T)
    bj = br - Ab.dot(t0)
    H = Aj.T.dot(Aj)
    H.ravel()[::n + 1] += reg
    g = Aj.T.dot(bj) + post
    dqj, active_j, solves = qp(H, g, lo, hi, active, qp_arg)
    return np.concatenate([t0 + T.dot(dqj), dqj]), active_j, solves


class _Task:
    __slots__ = ("kind", "fid", "rel_fid", "pos", "rot", "wp", "wr", "name", "scale")


def solve(robot, targets, settings: SolverSettings = SolverSettings(), progress=None,
          q_start: np.ndarray | None = None) -> IKResult:
    model, data = robot.model, robot.data
    nv, n = model.nv, robot.n_joints
    F = len(targets.tasks[0].pos)
    dt = 1.0 / targets.rate_hz

    swing_factor = float(robot.config.get("retarget", {}).get("swing_weight_factor", 0.1))
    tasks = []
    for t in targets.tasks:
        task = _Task()
        task.kind, task.name = t.kind, t.name
        task.fid = robot.frame_id(t.frame)
        task.rel_fid = robot.frame_id(t.relative_to) if t.relative_to else -1
        task.pos = t.pos if np.any(t.weight_pos > 0) else None
        task.rot = t.rot if t.weight_rot > 0 and t.rot is not None else None
        task.wp = np.sqrt(t.weight_pos)
        task.wr = np.sqrt(t.weight_rot)
        # A swinging foot gives way to the stance foot (and may fall short of a kick).
        task.scale = None
        if t.contact is not None:
            task.scale = np.where(t.contact, 1.0, np.sqrt(swing_factor))
        tasks.append(task)
    feet = [robot.frame_id(robot.role_frame(f"{s}_foot")) for s in ("left", "right")]
    # The root contact: a stance foot held exactly (its equality constraint eliminates
    # the base from the solve), so the base moves only through the stance leg's
    # speed-bounded joints and the foot cannot slide. A foot becomes root once it sits
    # on its pin; the previous root stays while it is down; any other stance foot is a
    # heavily weighted task.
    foot_tasks = [i for i, t in enumerate(targets.tasks) if t.kind == "foot"]
    contact_runs = {i: contact_mod.runs(targets.tasks[i].contact) for i in foot_tasks}
    current_root = -1
    corners = robot.sole_corners_local
    rows = sum((3 if t.pos is not None else 0) + (3 if t.rot is not None else 0) for t in tasks)
    rows += 2 * len(corners) + 1   # floor rows: the non-root sole corners, the pelvis
    A = np.zeros((rows, nv))
    b = np.zeros(rows)
    rcfg = robot.config.get("retarget", {})
    w_post = float(rcfg.get("posture_weight", 0.02))
    damping = float(rcfg.get("damping", 1e-4))
    # A stance foot that is not the root: weighted so far above everything else that it
    # holds its pin to a fraction of a millimetre (the pelvis gives way instead).
    stance_boost = np.sqrt(float(rcfg.get("stance_weight_factor", 100.0)))
    if settings.strict_contacts:
        stance_boost = np.sqrt(settings.strict_stance_factor)
    # Posture pull: towards the default posture, the arms towards their selected IK
    # branch (targets.posture) with their own weight.
    post_ref = targets.posture
    w_post_j = np.full(n, w_post) if targets.posture_weight is None \
        else np.asarray(targets.posture_weight, dtype=float)
    reg = np.full(nv, damping)
    reg[6:] += w_post_j
    sqrt_floor = np.sqrt(settings.strict_floor_weight if settings.strict_contacts
                         else settings.floor_weight)
    corr = np.array([settings.root_slide] * 2 + [settings.root_correction]
                    + [settings.root_turn] * 3)
    neg_corr = -corr

    half_band = 0.5 * (robot.safe_upper - robot.safe_lower)
    mid_band = 0.5 * (robot.safe_upper + robot.safe_lower)
    band_lo = mid_band - half_band * (1 - settings.band_margin)
    band_hi = mid_band + half_band * (1 - settings.band_margin)
    vdt = robot.safe_velocity * dt * (1 - settings.speed_margin)
    lo = np.empty(nv)
    hi = np.empty(nv)
    base_step = np.array([settings.base_speed] * 3 + [settings.base_turn_rate] * 3) * dt
    bound_rooted = settings.bound_rooted_base
    if bound_rooted is None:
        bound_rooted = bool(robot.config.get("retarget", {}).get("bound_rooted_base", False))
    q_default = robot.default_q

    qfull = np.empty((F, model.nq))
    speed_active = np.zeros((F, n), dtype=bool)
    floor_active = np.zeros(F, dtype=bool)
    root_of = np.full(F, -1)
    q = robot.default_configuration() if q_start is None else np.array(q_start, dtype=float)
    if q_start is None and post_ref is not None:
        q[7:] = post_ref[0]   # the arms start on their selected branch
    # Start with the pelvis over its first target so the first solve starts close.
    for t in targets.tasks:
        if t.kind == "pelvis":
            robot.kinematics(q)
            q[:3] += t.pos[0] - data.oMf[robot.frame_id(t.frame)].translation
    active = np.zeros(nv, dtype=np.int8)
    total_solves = 0
    log3 = pin.log3
    getJ = pin.getFrameJacobian
    computeJ = pin.computeJointJacobians
    update = pin.updateFramePlacements
    integrate = pin.integrate
    oMf = data.oMf
    step_limit = 1 if progress is None else max(1, F // 100)
    floor_a = np.empty((2 * len(corners) + 1, nv))
    floor_z = np.empty(2 * len(corners) + 1)
    pelvis_fid = next((t.fid for t in tasks if t.kind == "pelvis"), -1)
    body_floor = settings.pelvis_floor if settings.strict_contacts else None
    watch = settings.floor_watch
    tr = settings.trust_step
    landed = {i: True for i in foot_tasks}
    run_end = {}
    for i in foot_tasks:
        run_end[i] = np.full(F, -1)
        for s_, e_ in contact_runs[i]:
            run_end[i][s_:e_ + 1] = e_
    late = np.zeros(F, dtype=bool)
    held = np.zeros(F, dtype=bool)
    unsettled = np.zeros(F, dtype=bool)
    strict = settings.strict_contacts
    # (the sixth positional parameter of both: pivots, max_iter)
    if settings.qp_solver == "hybrid":
        qp, qp_arg = solve_box_qp_hybrid, settings.qp_pivots
    else:
        qp, qp_arg = solve_box_qp, settings.qp_max_iter
    # The IK's steps compiled (retarget/compiled.py: bit for bit the numpy calls'
    # answers): the task and floor rows, the root foot's base elimination, and with the
    # hybrid QP the rooted step
    compiled = compiled_kernel()
    compiled_step = None
    if settings.qp_solver == "hybrid" and compiled is not None:
        compiled_step = compiled.rooted_step
    # (the floor rows' product reads the rotations' transposes as C-ordered arrays)
    compiled_floor = compiled is not None and all(
        v.flags.c_contiguous for v in _placement_views(data, feet)[1]) and \
        corners.flags.c_contiguous and len(corners) > 1
    no_pos = np.zeros((0, 3))

    # Gathering the task rows: one slot per frame whose Jacobian or placement a step
    # uses (plus a zero slot for tasks not relative to another frame); each task's
    # rows are plus_rows minus minus_rows of the stacked Jacobians, in task order.
    slot_of: dict[int, int] = {}
    for fid in [f for t in tasks for f in (t.fid, t.rel_fid) if f >= 0] + feet + [pelvis_fid]:
        if fid >= 0 and fid not in slot_of:
            slot_of[fid] = len(slot_of)
    slot_fids = list(slot_of)
    zero_slot = len(slot_fids)
    zero_jac, zero_pos = np.zeros((6, nv)), np.zeros(3)
    plus, minus, wrows, pos_tasks, pos_slot, pos_rel, pos_rows, rot_tasks, scaled = \
        [], [], [], [], [], [], [], [], []
    task_rows = {}   # task index -> (position row, rotation row), -1 if none
    for ti, t in enumerate(tasks):
        s_, rel = slot_of[t.fid], slot_of.get(t.rel_fid, zero_slot)
        pr = rr = -1
        if t.pos is not None:
            pr = len(plus)
            plus += [6 * s_ + i for i in range(3)]
            minus += [6 * rel + i for i in range(3)]
            wrows += list(np.broadcast_to(t.wp, (3,)))
            pos_tasks.append(ti)
            pos_slot.append(s_)
            pos_rel.append(rel)
            pos_rows.append(list(range(pr, pr + 3)))
        if t.rot is not None:
            rr = len(plus)
            plus += [6 * s_ + 3 + i for i in range(3)]
            minus += [6 * zero_slot + i for i in range(3)]
            wrows += [t.wr] * 3
            rot_tasks.append((ti, rr, s_))
        if t.scale is not None:
            scaled.append((ti, t, pr, rr))
        task_rows[ti] = (pr, rr) if t.rel_fid < 0 else (-1, -1)
    r_tasks = len(plus)
    plus_rows, minus_rows = np.array(plus, dtype=np.intp), np.array(minus, dtype=np.intp)
    wbase = np.array(wrows, dtype=float)
    pos_slot, pos_rel = np.array(pos_slot, dtype=np.intp), np.array(pos_rel, dtype=np.intp)
    pos_rows = np.array(pos_rows, dtype=np.intp).reshape(-1, 3)
    ebuf = np.empty(r_tasks)
    feet_slots = [slot_of[fid] for fid in feet]
    pelvis_slot = slot_of.get(pelvis_fid, -1)
    probe = model.createData()      # placements of a trial step (the pelvis floor)
    A_tasks, b_tasks = A[:r_tasks], b[:r_tasks]
    n_corners = len(corners)
    reg_j = reg[6:].copy()
    # Placements as views into robot.data (pinocchio updates them in place), taken once
    # rather than fetched from data.oMf at every step: translation and R^T per slot.
    trans_v, rotT_v = _placement_views(data, slot_fids)
    trans_v.append(zero_pos)
    # The root foot's error (goal minus placement, its position and log3 rotation) is
    # the same arithmetic as its task rows' error when it is not relative to another
    # frame (t - 0 is t): those rows of ebuf, not a second computation.
    root_rows = {ti: np.r_[pr:pr + 3, rr:rr + 3] for ti, (pr, rr) in task_rows.items()
                 if pr >= 0 and rr >= 0}
    task_slot = [slot_of[t.fid] for t in tasks]
    pos_rows_flat = pos_rows.ravel()
    # The task rows' blocks of A and b (the floor rows follow them when held).
    A_tasks_base, A_tasks_joints = A_tasks[:, :6], A_tasks[:, 6:]

    q_before = None   # the solution two frames back (for the warm start)
    # robot.data holds the Jacobians and placements at q: a frame that ends on its check
    # (strict contacts) leaves them for the next frame's first step.
    lin_q = False
    if settings.warm_start:
        # Joints that move a foot (the legs): their columns of the feet's Jacobians.
        pin.computeJointJacobians(model, data, q)
        leg_cols = np.zeros(n, dtype=bool)
        for fid in feet:
            leg_cols |= np.abs(getJ(model, data, fid, LWA)[:, 6:]).max(axis=0) > 0
    for k in range(F):
        first = k == 0
        q_ref = q_default if post_ref is None else post_ref[k]
        qj_prev = q[7:]   # (read before q changes: the speed box)
        q_last = q.copy() if settings.warm_start else None
        if first:
            jlo, jhi = band_lo, band_hi
        else:
            jlo = np.maximum(band_lo, qj_prev - vdt)
            jhi = np.minimum(band_hi, qj_prev + vdt)
        iterations = settings.first_frame_iterations if first else settings.iterations
        if not first:
            # A landing counts from when the robot's foot is down, not the performer's:
            # until then the pin follows the foot's x, y and yaw (no sideways jump) and
            # the foot is pulled down onto it as a swing foot. The capture's contact is
            # shortened to the robot's (the report notes the late landing).
            if not lin_q:
                pin.framesForwardKinematics(model, data, q)
            for i in foot_tasks:
                tt = targets.tasks[i]
                if not tt.contact[k]:
                    landed[i] = False
                    continue
                if landed[i]:
                    continue
                M = oMf[tasks[i].fid]
                _repin(tt, k, int(run_end[i][k]), M, contact_runs[i])
                gap = float(np.linalg.norm(tt.pos[k] - M.translation)) + settings.land_lever * \
                    float(np.linalg.norm(log3(tt.rot[k] @ M.rotation.T)))
                if gap <= settings.land_tolerance:
                    landed[i] = True
                else:
                    tt.contact[k] = False
                    tasks[i].scale[k] = np.sqrt(swing_factor)
                    late[k] = True
            if strict and current_root >= 0 and not any(
                    targets.tasks[i].contact[k] for i in foot_tasks):
                # A jump (no foot down): the robot cannot leave the floor at the
                # performer's speed, so the last root foot stays down, where it is, as the
                # root until another foot lands (the jump is given up; see held_flight).
                tt = targets.tasks[current_root]
                tt.contact[k] = True
                tt.pos[k] = tt.pos[k - 1]
                tt.rot[k] = tt.rot[k - 1]
                tasks[current_root].scale[k] = 1.0
                held[k] = True
        stance = [i for i in foot_tasks if targets.tasks[i].contact[k]]
        # Root: the previous one while it is down; else, as soon as a foot is down, the
        # stance foot nearest its pin. Waiting for a foot to settle on its pin leaves the
        # base free, and a free base lets speed-bounded legs drag the stance foot.
        if current_root >= 0 and not targets.tasks[current_root].contact[k]:
            current_root = -1
        if current_root < 0 and not first and stance:
            current_root = min(stance, key=lambda i: float(np.linalg.norm(
                targets.tasks[i].pos[k] - oMf[tasks[i].fid].translation)))
        floor_hit = False
        base_moved = np.zeros(6)
        gp = [t.pos[k] if t.pos is not None else None for t in tasks]
        gr = [t.rot[k] if t.rot is not None else None for t in tasks]
        if strict and not first:
            # Stance feet move towards their pins no faster than a slip nobody sees.
            for i in stance:
                M = oMf[tasks[i].fid]
                p = gp[i].copy()
                d = p[:2] - M.translation[:2]
                dn = float(np.hypot(d[0], d[1]))
                if dn > settings.hold_slide:
                    p[:2] = M.translation[:2] + d * (settings.hold_slide / dn)
                gp[i] = p
                dyaw = (float(yaw_of(gr[i]) - yaw_of(M.rotation)) + np.pi) % (2 * np.pi) - np.pi
                if abs(dyaw) > settings.hold_turn:
                    gr[i] = rot_z(np.clip(dyaw, -settings.hold_turn, settings.hold_turn)
                                  - dyaw) @ gr[i]
        if settings.warm_start and q_before is not None:
            # Motion is smooth: the previous frame's velocity carries the upper body's
            # iterate most of the way (inside the speed box: the previous frame was), so
            # fewer steps converge. The base and legs stay: moving them would move the feet.
            v = (q[7:] - q_before[7:]) * settings.warm_start
            v[leg_cols] = 0.0
            q[7:] += v
            qj = q[7:]
            np.minimum(np.maximum(qj, jlo, out=qj), jhi, out=qj)
            lin_q = False
        q_before = None if first else q_last
        it = 0
        last_step = np.inf
        # Task weights of this frame (the feet's depend on contact and root), the same
        # products as t.wp * s_k taken once a frame instead of once a step.
        wvec = wbase.copy()
        for ti, t, pr, rr in scaled:
            s_k = t.scale[k]
            if s_k == 1.0 and ti != current_root:
                s_k = stance_boost
            if pr >= 0:
                wvec[pr:pr + 3] = t.wp * s_k
            if rr >= 0:
                wvec[rr:rr + 3] = t.wr * s_k
        GP = np.array([gp[ti] for ti in pos_tasks]) if pos_tasks else None
        rot_goals = [(rr, gr[ti], rotT_v[s_]) for ti, rr, s_ in rot_tasks]
        wcol = wvec[:, None]
        root_slot = slot_of[tasks[current_root].fid] if current_root >= 0 and not first else -1
        while True:
            if not lin_q:
                computeJ(model, data, q)
                # Every slot's Jacobian, each fetched once. getFrameJacobian also places
                # its frame (data.oMf[fid], the same product as updateFramePlacements),
                # and the slots' placements are all that a step or the check reads: the
                # other frames are placed once, at the end.
                Jall = [getJ(model, data, fid, LWA) for fid in slot_fids]
                lin_q = True
            if strict and not first and it >= 1 and (it >= iterations
                                                      or last_step < settings.step_tolerance):
                # Judge the frame on its result, not on the last linearisation.
                if _held(trans_v, rotT_v, task_slot, stance, current_root, gp, feet_slots,
                         corners, settings, pelvis_slot, body_floor):
                    break
                if it >= iterations + settings.strict_iterations:
                    unsettled[k] = True
                    break
            it += 1
            # Strict contacts: steps beyond the usual count shrink, so that the linearised
            # pins and floor rows converge instead of trading errors step after step.
            tr_k = tr if not strict or it <= iterations else tr * 0.6 ** (it - iterations)
            # The task rows are gathered from the slots' Jacobians and placements in a few
            # array operations with the same arithmetic per entry as a task-by-task
            # assembly. (a.dot(b) below is a @ b, the same BLAS call, in a third of its
            # call overhead on these small arrays; np.minimum(np.maximum()) is np.clip
            # without its Python wrappers.)
            Jflat = np.concatenate(Jall + [zero_jac])
            Tall = np.array(trans_v)
            if compiled is not None:
                compiled.task_rows(Jflat, plus_rows, minus_rows, wvec, A_tasks,
                                   GP if pos_tasks else no_pos, Tall, pos_slot, pos_rel,
                                   pos_rows, ebuf)
            else:
                np.multiply(np.subtract(Jflat.take(plus_rows, 0), Jflat.take(minus_rows, 0)),
                            wcol, out=A_tasks)
                if pos_tasks:   # (take and put: fancy indexing in fewer calls)
                    ebuf.put(pos_rows_flat,
                             GP - (Tall.take(pos_slot, 0) - Tall.take(pos_rel, 0)))
            for rr, G, RT in rot_goals:
                ebuf[rr:rr + 3] = log3(G.dot(RT))
            np.multiply(ebuf, wvec, out=b_tasks)
            r = r_tasks
            # The floor is a hard constraint on every sole corner of a foot that is not
            # the root (the root's pin is on the floor, flat): corners near the floor are
            # watched; those the step would leave below z = 0 are held at z = 0 by a
            # stiff row (active set: solve, add the corners that end below, re-solve).
            m = 0
            for s_ in feet_slots:
                if s_ == root_slot:
                    continue
                if compiled_floor:
                    m = compiled.floor_rows(corners, rotT_v[s_], trans_v[s_], Jall[s_], watch,
                                            floor_a, floor_z, m)
                    continue
                world = corners.dot(rotT_v[s_])
                z = world[:, 2] + trans_v[s_][2]
                near = (z < watch).nonzero()[0]
                c = near.size
                if c:
                    J = Jall[s_]
                    if c < n_corners:
                        world, z = world[near], z[near]
                    # J[2] + y J[3] - x J[4]: the corners' vertical rows
                    np.subtract(np.add(J[2], world[:, 1:2] * J[3]), world[:, 0:1] * J[4],
                                out=floor_a[m:m + c])
                    floor_z[m:m + c] = z
                    m += c
            if body_floor is not None and pelvis_slot >= 0:
                # The pelvis stays above pelvis_floor: without it, a robot whose feet
                # are held on the floor can fold its body through it after a performer
                # rolling on the floor.
                zp = Tall[pelvis_slot, 2] - body_floor
                if zp < watch:
                    floor_a[m] = Jall[pelvis_slot][2]
                    floor_z[m] = zp
                    m += 1
            on = None   # the floor rows held (after a first solve)
            na = 0
            rt = current_root if not first else -1
            qj = q[7:]
            post = w_post_j * (q_ref - qj)
            lo_j = np.maximum(jlo - qj, -tr_k)
            hi_j = np.minimum(jhi - qj, tr_k)
            if rt >= 0:
                Jc = Jall[root_slot]
                rows_rt = root_rows.get(rt)
                if rows_rt is not None:
                    ec = ebuf.take(rows_rt)
                else:
                    ec = np.concatenate([gp[rt] - trans_v[root_slot],
                                         log3(gr[rt].dot(rotT_v[root_slot]))])
                # (read only by the non-strict stop test and on the first frame)
                root_off = float(np.abs(ec[:3]).max()) if not strict or first else None
                np.minimum(np.maximum(ec, neg_corr, out=ec), corr, out=ec)   # np.clip, fewer calls
                # dq_base = t0 + T dq_joints keeps the root foot on its pin (to first order).
                elim = None if compiled is None else compiled.eliminate_base(Jc, ec)
                if elim is not None:
                    T, t0 = elim
                else:
                    P = _inv(Jc[:, :6])
                    T = (-P).dot(Jc[:, 6:])
                    t0 = P.dot(ec)
            else:
                if first:
                    lo[:6], hi[:6] = -0.2, 0.2
                else:
                    lo[:6] = -base_step - base_moved
                    hi[:6] = base_step - base_moved
                lo[6:] = lo_j
                hi[6:] = hi_j
            for _attempt in range(4):
                if na:
                    floor_hit = True
                    A[r:r + na] = floor_a[:m][on] * sqrt_floor
                    b[r:r + na] = -floor_z[:m][on] * sqrt_floor
                    Ar = A[:r + na]
                    br = b[:r + na]
                    Ab, Ar_j = Ar[:, :6], Ar[:, 6:]
                else:
                    Ar, br, Ab, Ar_j = A_tasks, b_tasks, A_tasks_base, A_tasks_joints
                if rt >= 0:
                    if compiled_step is not None:
                        dq, active_j, solves = compiled_step(Ar, br, T, t0, reg_j, post, lo_j,
                                                             hi_j, active[6:], qp_arg)
                    else:
                        dq, active_j, solves = rooted_step(Ar, br, T, t0, reg_j, post, lo_j,
                                                           hi_j, active[6:], qp, qp_arg)
                    active[6:] = active_j
                    active[:6] = 0
                else:
                    H = Ar.T.dot(Ar)
                    H.ravel()[::nv + 1] += reg
                    g = Ar.T.dot(br)
                    g[6:] += post
                    dq, active, solves = qp(H, g, lo, hi, active, qp_arg)
                total_solves += solves
                if m == 0:
                    break
                new = floor_z[:m] + floor_a[:m].dot(dq) < -1e-5
                if on is not None:
                    new &= ~on
                if not np.count_nonzero(new):
                    break
                on = new if on is None else on | new
                na = np.count_nonzero(on)
            if body_floor is not None and pelvis_slot >= 0 and \
                    Tall[pelvis_slot, 2] - body_floor < PELVIS_PROBE_M:
                # The pelvis row is linearised: a step that turns the body a lot can fold
                # it through the floor all the same (1.5 cm on the Bandai dance, beyond
                # what the shrinking strict steps recover); such a step is halved.
                z_now = Tall[pelvis_slot, 2]
                for _half in range(4):
                    pin.framesForwardKinematics(model, probe, integrate(model, q, dq))
                    z_new = probe.oMf[pelvis_fid].translation[2]
                    if z_new >= min(z_now, body_floor) - settings.floor_tolerance:
                        break
                    dq = 0.5 * dq
            if rt >= 0 and bound_rooted and len(stance) == 1 and \
                    (np.abs(base_moved + dq[:6]) > base_step).any():
                # The base moves through the root leg's speed-bounded joints, but six of
                # them together can still turn it faster than a pelvis ever does (a
                # fast robot's leg, G1's, turned it 5 degrees in one step and jammed the
                # swing leg at its bands for the rest of a walk): in single support the
                # base's own bound per frame holds too, the joints' step scaled to it
                # (in double support the other stance foot holds the base, and a
                # scaled step would let that foot slip). The root foot's pin
                # correction is never scaled: a foot held off its pin would slip.
                d = T.dot(dq[6:])             # the base's move the joints make
                correction = dq[:6] - d
                start = base_moved + correction
                room = np.where(d > 0, base_step - start, -base_step - start)
                with np.errstate(divide="ignore", invalid="ignore"):
                    fit = np.where(d != 0, room / d, np.inf)
                scale = float(np.clip(fit.min(), 0.0, 1.0))
                if scale < 1.0:
                    dq = np.concatenate([correction + scale * d, scale * dq[6:]])
            q = integrate(model, q, dq)
            lin_q = False
            base_moved += dq[:6]
            # The joints are additive (1-dof revolute): clip away float drift exactly.
            qj = q[7:]
            np.minimum(np.maximum(qj, jlo, out=qj), jhi, out=qj)
            if it < iterations:   # (the strict check reads it only then)
                last_step = float(np.abs(dq).max())
            if strict and not first:
                continue
            if it >= iterations and (rt < 0 or root_off < settings.root_tolerance
                                     or it >= iterations + settings.extra_iterations):
                break
            if np.abs(dq).max() < settings.step_tolerance and (rt < 0 or root_off < settings.root_tolerance):
                break
        qfull[k] = q
        floor_active[k] = floor_hit
        root_of[k] = current_root
        if progress is not None and (k % step_limit == 0 or k == F - 1):
            update(model, data)   # the callback sees robot.data as before (see below)
            lin_q = False   # the callback may use robot.data
            if progress(k + 1, F) is False:
                raise Cancelled("retargeting cancelled")
    if progress is None:
        # robot.data as before: every frame placed at the last linearisation (the steps
        # placed only the slots' frames; the last progress call did this otherwise).
        update(model, data)
    # Band and speed flags of every frame at once (the same comparisons per frame; a
    # frame's q_prev is the frame before's solution).
    qjs = qfull[:, 7:]
    band_active = (qjs <= band_lo + 1e-9) | (qjs >= band_hi - 1e-9)
    speed_active[1:] = np.abs(qjs[1:] - qjs[:-1]) >= vdt - 1e-9
    return IKResult(qfull=qfull, band_active=band_active, speed_active=speed_active,
                    floor_active=floor_active, solves=total_solves, root=root_of, late_landing=late,
                    held_flight=held, unsettled=unsettled)
