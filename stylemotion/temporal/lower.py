"""Lower body: feet rebuilt from the STEP skill parameters at the new timing.

A foot stands exactly where it landed (sole flat on z = 0, its landing yaw) until its
next STEP; the swing follows eq. 3.11 through start, middle and landing point. Each
STEP carries a stride scale alpha (Phase 3b, eq. 3.3-3.4): it lands at
r0 + alpha (target - r0) with height alpha h, r0 being wherever the foot actually is,
so a shrunk STEP is caught up by the next one toward the dance's original floor
pattern, and alpha -> 0 is standing still (always feasible). The catching up never
asks for a stride longer than the performer's: where the original place is farther
(a walk, whose every shrunk step leaves the feet farther behind the capture's), the
foot lands where the performer's foot landed relative to the other, standing foot,
moved toward the original place as far as that stride allows. Without this a walk
cascades: each short step makes the next one longer, until every step is removed.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import CubicSpline

from stylemotion.easing import minimum_jerk
from stylemotion.tasks.steps import swing_trajectory
from stylemotion.temporal.kinematics import rot_z

# A sole lifts straight up and lands straight down: its travel and turn start once it is
# this high above where it stood and are over before it comes down through this height
# again. Eq. 3.11's one spline brings height and travel to rest together, so a sole
# still moved at 0.04-0.14 m/s within 2 mm of the floor, 0.09-0.37 m/s within 1 cm (the
# sample at 0.5-2.0, both robots): a slide to any check that counts a sole that close to
# the floor as standing, and a scuff on a real floor. 0: the travel spans the whole
# swing, as eq. 3.11 is written.
TOUCHDOWN_CLEARANCE_M = 0.01
# ... but the travel keeps at least this share of each half of the swing (lift-off to
# the middle point, middle point to landing): a STEP too low to clear the height travels
# as near the floor as it is planned.
TRAVEL_SHARE_MIN = 0.6
# A STEP lifts its foot at least this high however far Phase 3b shrinks its height
# (alpha h): a walk's STEPs shrunk to alpha 0.07-0.25 while their landings caught up
# toward the capture's kept strides of 0.1-0.25 m, and the soles shuffled 2-10 mm above
# the floor at up to 1.4 m/s (TALOS, Bandai walk_active). 0: alpha h as the thesis has it.
MIN_SWING_HEIGHT_M = 0.025


@dataclass
class StepPlan:
    """The skill parameters of one STEP as the scaling has them now."""
    step: object               # the RobotStep (source parameters, never modified)
    t0: float
    tf: float
    alpha: float = 1.0         # stride / height scale (eq. 3.3-3.4)
    target: np.ndarray = None  # landing target (source landing + collision shifts)
    mid_shift: np.ndarray = field(default_factory=lambda: np.zeros(3))
    removed: bool = False      # alpha fell below the floor: the foot stays down
    # as rebuilt (filled by feet()):
    r0: np.ndarray = None
    rf: np.ndarray = None
    yaw0: float = 0.0
    yawf: float = 0.0
    # what the landing was computed from (the other foot then, its source landing,
    # whether it stood): swing_shift redoes the landing for a moved target
    landing_from: tuple = field(default=None, repr=False)

    def __post_init__(self):
        if self.target is None:
            self.target = self.step.rf.copy()

    @property
    def foot(self) -> str:
        return self.step.foot

    def middle(self, r0, rf):
        """(t1, r1) from the current parameters."""
        s = self.step
        u = s.mid_u if s.stylistic else 0.5
        t1 = self.t0 + u * (self.tf - self.t0)
        if s.stylistic:
            r1 = r0 + u * (rf - r0) + self.alpha * s.mid_offset
        else:
            r1 = np.array([(r0[0] + rf[0]) / 2, (r0[1] + rf[1]) / 2, self.alpha * s.height])
        r1 = r1 + self.alpha * self.mid_shift
        lowest = 0.0
        if MIN_SWING_HEIGHT_M > 0.0 and not self.removed:
            lowest = max(r0[2], rf[2]) + MIN_SWING_HEIGHT_M
        r1[2] = max(r1[2], lowest)
        return t1, r1

    def travel_window(self, r0, t1, r1, rf) -> tuple[float, float]:
        """(ta, tb): when the sole's horizontal travel and turn start and end, the
        height (eq. 3.11's clamped spline through r0, r1, rf) being TOUCHDOWN_CLEARANCE_M
        above the lift-off and the landing point then."""
        t0, tf = self.t0, self.tf
        if TOUCHDOWN_CLEARANCE_M <= 0.0:
            return t0, tf
        t1 = min(max(t1, t0 + 1e-6), tf - 1e-6)     # as swing_trajectory
        ta_max = t0 + (1.0 - TRAVEL_SHARE_MIN) * (t1 - t0)
        tb_min = tf - (1.0 - TRAVEL_SHARE_MIN) * (tf - t1)
        z = CubicSpline([t0, t1, tf], [r0[2], r1[2], rf[2]], bc_type="clamped")
        up = z.solve(r0[2] + TOUCHDOWN_CLEARANCE_M, extrapolate=False)
        down = z.solve(rf[2] + TOUCHDOWN_CLEARANCE_M, extrapolate=False)
        up, down = up[(up > t0) & (up <= t1)], down[(down >= t1) & (down < tf)]
        ta = min(float(up[0]), ta_max) if len(up) else ta_max
        tb = max(float(down[-1]), tb_min) if len(down) else tb_min
        return ta, tb


@dataclass
class Feet:
    pos: dict          # side -> (F, 3) sole position
    yaw: dict          # side -> (F,)
    contact: np.ndarray  # (F, 2) bool (left, right)
    swing: np.ndarray    # (F,) 0 both down, 1 left swings, 2 right swings
    # values derived from these feet, computed once (sole rotations, stance heights)
    derived: dict = field(default_factory=dict, repr=False, compare=False)

    def rot(self, side):
        """(F, 3, 3) sole rotations (computed once per Feet: read-only)."""
        key = ("rot", side)
        if key not in self.derived:
            rot = rot_z(self.yaw[side])
            rot.flags.writeable = False
            self.derived[key] = rot
        return self.derived[key]


def feet(plans: list[StepPlan], start_feet: dict, times: np.ndarray,
         stance_width: float = 0.0) -> Feet:
    """Sole poses of both feet at ``times`` from the STEP plans (in time order). A
    landing beside a standing foot keeps at least ``stance_width`` sideways from it, on
    its own side (_kept_apart)."""
    n = len(times)
    dt = times[1] - times[0] if n > 1 else 1.0
    pos, yaw = {}, {}
    contact = np.ones((n, 2), bool)
    swing = np.zeros(n, int)
    cur = {side: (np.array(p, float), float(y)) for side, (p, y) in start_feet.items()}
    for side in ("left", "right"):
        pos[side] = np.empty((n, 3))
        yaw[side] = np.empty(n)
    last = {"left": 0, "right": 0}
    ordered = sorted(plans, key=lambda p: p.t0)
    source = {side: (np.array(p, float), float(y)) for side, (p, y) in start_feet.items()}
    # the other foot stands through a STEP's landing: no STEP of it spans that instant
    is_left = np.array([o.foot == "left" for o in ordered], bool)
    t0s = np.array([o.t0 for o in ordered], float)
    tfs = np.array([o.tf for o in ordered], float)
    spans = ((is_left[None, :] != is_left[:, None]) & (t0s[None, :] < tfs[:, None])
             & (tfs[None, :] > tfs[:, None]))
    others_down = ~spans.any(axis=1)
    for n_done, plan in enumerate(ordered):
        side = plan.foot
        other = "right" if side == "left" else "left"
        r0, y0 = cur[side]
        other_down = bool(others_down[n_done])
        target, target_yaw = _reachable_target(plan, r0, cur[other], source[other],
                                               other_down)
        source[side] = (np.asarray(plan.step.rf, float), float(plan.step.yawf))
        if plan.removed:
            rf, yf = r0.copy(), y0
        else:
            rf = r0 + plan.alpha * (target - r0)
            rf[2] = 0.0
            if other_down:
                rf = _kept_apart(rf, side, cur[other], stance_width)
            yf0 = y0 + float(np.angle(np.exp(1j * (target_yaw - y0))))
            yf = y0 + plan.alpha * (yf0 - y0)
        plan.r0, plan.rf, plan.yaw0, plan.yawf = r0, rf, y0, yf
        plan.landing_from = (cur[other], source[other], other_down, stance_width)
        i0 = int(min(max(np.ceil(plan.t0 / dt - 1e-9), 0), n))
        i1 = int(min(max(np.floor(plan.tf / dt + 1e-9), 0), n - 1))
        pos[side][last[side]:i0] = r0
        yaw[side][last[side]:i0] = y0
        if i1 >= i0 and not plan.removed:
            t = times[i0:i1 + 1]
            t1, r1 = plan.middle(r0, rf)
            # the inspector loop rebuilds the feet every pass and refines a few STEPs:
            # the others' swings are kept from the last build (same inputs, same swing)
            key = (plan.t0, t1, plan.tf, y0, yf, i0, i1, r0.tobytes(), r1.tobytes(),
                   rf.tobytes())
            cached = getattr(plan, "_swing", None)
            if cached is not None and cached[0] is times and cached[1] == key:
                traj, yaw_seg, inside = cached[2], cached[3], cached[4]
            else:
                ta, tb = plan.travel_window(r0, t1, r1, rf)
                traj = swing_trajectory(plan.t0, r0, t1, r1, plan.tf, rf, t)
                traj[:, :2] = swing_trajectory(ta, r0, t1, r1, tb, rf, t)[:, :2]
                traj[:, 2] = np.maximum(traj[:, 2], 0.0)
                u = (t - ta) / max(tb - ta, 1e-9)
                yaw_seg = y0 + (yf - y0) * minimum_jerk(u)
                # in the air strictly between lift-off and landing
                inside = (t > plan.t0 + 1e-9) & (t < plan.tf - 1e-9)
                plan._swing = (times, key, traj, yaw_seg, inside)
            pos[side][i0:i1 + 1] = traj
            yaw[side][i0:i1 + 1] = yaw_seg
            k = 0 if side == "left" else 1
            contact[i0:i1 + 1, k] &= ~inside
            swing[i0:i1 + 1][inside] = 1 + k
        elif i1 >= i0:
            pos[side][i0:i1 + 1] = r0
            yaw[side][i0:i1 + 1] = y0
        last[side] = max(i1 + 1, i0)
        cur[side] = (rf, yf)
    for side in ("left", "right"):
        pos[side][last[side]:] = cur[side][0]
        yaw[side][last[side]:] = cur[side][1]
    return Feet(pos=pos, yaw=yaw, contact=contact, swing=swing)


def swing_shift(plan: StepPlan, times: np.ndarray, which: str, deltas) -> list:
    """[(T, 3)] how the foot of a STEP moves at ``times`` (inside its swing or after it,
    before the foot's next STEP) when feet() rebuilds it with its landing target moved by
    each of ``deltas`` (which = "target"; _reachable_target redone from what the
    landing was computed from) or its middle point moved by it (which = "mid",
    mid_shift += delta / alpha), the other STEPs as they are. The swing is a spline
    through (r0, r1, rf) (swing_trajectory), linear in them: the move is the same
    clamped spline through (0, dr1, drf) over the travel window, its two basis functions
    computed once."""
    out = [np.zeros((len(times), 3)) for _ in deltas]
    if plan.removed:
        return out
    r0, rf = plan.r0, plan.rf
    t1, r1 = plan.middle(r0, rf)
    t1 = min(max(t1, plan.t0 + 1e-6), plan.tf - 1e-6)     # as swing_trajectory
    ta, tb = plan.travel_window(r0, t1, r1, rf)
    basis = CubicSpline([ta, t1, tb], np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]),
                        bc_type="clamped", axis=0)(np.clip(times, ta, tb))
    other_now, other_source, other_down, stance_width = plan.landing_from
    for k, delta in enumerate(deltas):
        delta = np.asarray(delta, float)
        if which == "target":
            target, _ = _reachable_target(plan, r0, other_now, other_source, other_down,
                                          target=plan.target + delta)
            moved = r0 + plan.alpha * (target - r0)
            moved[2] = 0.0
            if other_down:
                moved = _kept_apart(moved, plan.foot, other_now, stance_width)
            drf = moved - rf
            dr1 = plan.middle(r0, moved)[1] - r1
        else:
            drf, dr1 = np.zeros(3), delta
        # the height is untouched (a horizontal move; feet() clamps only z)
        out[k] = basis[:, :1] * dr1 + basis[:, 1:] * drf
        out[k][:, 2] = 0.0
    return out


def _kept_apart(rf, side: str, other, width: float):
    """Landing ``rf`` at least ``width`` sideways from the standing ``other`` foot
    (position, yaw), on its own side, in that foot's frame: a stride shrunk toward its
    lift-off point (Phase 3b), a landing moved by the collision QP or relative to a
    moved foot can come nearer than the robot's stance width
    (retarget.targets.min_stance_width), where the feet and shins touch."""
    if width <= 0.0:
        return rf
    (p_other, y_other), sign = other, (1.0 if side == "left" else -1.0)
    axis = np.array([-np.sin(y_other), np.cos(y_other), 0.0])
    sep = sign * float((rf - p_other) @ axis)
    return rf if sep >= width else rf + sign * (width - sep) * axis


def _reachable_target(plan: StepPlan, r0, other_now, other_source, other_down: bool,
                      target=None):
    """(landing target, landing yaw) of a STEP starting from r0 (see the module doc):
    the original target when it is no farther than the performer's stride, otherwise
    the performer's landing relative to the standing other foot, moved toward the
    original target while the stride stays within the performer's. ``target``: the
    STEP's landing target if None."""
    target = np.asarray(plan.target if target is None else target, float)
    yaw = float(plan.step.yawf)
    stride = float(np.linalg.norm((np.asarray(plan.step.rf) - plan.step.r0)[:2]))
    if not other_down or np.linalg.norm((target - r0)[:2]) <= stride + 1e-6:
        return target, yaw
    (p_now, y_now), (p_src, y_src) = other_now, other_source
    turn = y_now - y_src
    c, s = np.cos(turn), np.sin(turn)
    d = target - p_src
    relative = p_now + np.array([c * d[0] - s * d[1], s * d[0] + c * d[1], d[2]])
    yaw_rel = yaw + turn
    # the largest lam in [0, 1] with |relative + lam (target - relative) - r0| <= limit
    limit = max(stride, float(np.linalg.norm((relative - r0)[:2])))
    a, b = (relative - r0)[:2], (target - relative)[:2]
    bb, ab, aa = float(b @ b), float(a @ b), float(a @ a) - limit ** 2
    lam = 0.0
    if bb > 1e-12:
        lam = float(np.clip((-ab + np.sqrt(max(ab * ab - bb * aa, 0.0))) / bb, 0.0, 1.0))
    dyaw = float(np.angle(np.exp(1j * (yaw - yaw_rel))))
    return relative + lam * (target - relative), yaw_rel + lam * dyaw


def alpha_of(E: float, floor: float = 0.5) -> float:
    """Phase 3b's alpha(E): joint speeds of a STEP grow about linearly with its stride
    at a fixed duration, so 1/E would just remove the excess; the plan margin takes a
    little more, and ``floor`` keeps each pass from shrinking more than half (speeds
    also carry parts that do not scale with the stride, so the loop re-measures)."""
    return float(np.clip(0.97 / max(E, 1e-9), floor, 1.0))
