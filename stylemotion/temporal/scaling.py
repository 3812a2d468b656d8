"""Temporal scaling of a Choreography to a tempo (THESIS-NOTES §D, thesis §3.3.1, §3.4.1).

``scale(choreography, robot, tempo)`` runs the whole algorithm:

1. keypose-anchored time warp (timeline.TimeWarp); lower-body Phase 1 (task times
   divided by s per group, MNSI); SQUAT times divided by s (and free-fall check);
   upper body: Shiratori's layer attenuation (upper.attenuate).
2. the fault inspector loop (Fig. 3.24): reconstruct (feet from the STEP parameters,
   waist height from the SQUATs, waist orientation from the warped source, upper body
   from the splines) -> leg IK -> inspect (speed, reach, leg collisions) -> refine:
   Phase 2/3a/3b for STEPs (velocity excess ratio E, eq. 3.1-3.2; re-timing inside
   the group; stride and height x alpha(E), eq. 3.3-3.4), depth -> period -> removal
   for SQUATs, the minimal swing-foot translation for collisions (collision.py).
   The ZMP filter (Nishiwaki's compensation from Algorithm 3.1's initial waist) is
   skipped while faults remain, then applied; if it re-creates a fault the loop goes
   on with the filter in every pass.
3. a final check of the finished motion with the limit objects; a speed fault left
   anywhere is removed by time-local attenuation and reported, never hidden.

``method="proportional"`` is the baseline: the retargeted motion resampled at t*s
(Choreonoid's time-scale ratio), inspected the same way, not refined.
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.ndimage import (distance_transform_edt, gaussian_filter1d, maximum_filter1d,
                           minimum_filter1d)
from scipy.spatial.transform import Rotation, Slerp

from stylemotion import balance, defaults
from stylemotion.easing import minimum_jerk
from stylemotion.errors import Cancelled, StylemotionError
from stylemotion.motion import Fault, RobotMotion
from stylemotion.robot.limits import AngleLimit, SpeedLimit, soft_clip
from stylemotion.retarget.targets import min_stance_width
from stylemotion.temporal import collision as collision_mod
from stylemotion.temporal import effort, lower, middle, upper
from stylemotion.temporal.kinematics import (BatchKinematics, LegCapsules, LegIK,
                                             matrix_to_quat, quat_to_matrix, rot_z, yaw_of)
from stylemotion.temporal.timeline import LowerTimeline, TimeWarp

# the loop's passes, one line each (logging.getLogger("stylemotion.temporal.scaling")
# at DEBUG level): what each pass left, for whoever tunes the loop
log = logging.getLogger(__name__)
FAULT_RATIO = 0.985      # inside the loop a speed above this x bound is a fault
REACH_TOL_M = 0.002      # a foot the leg IK misses by more than this is a fault
ZMP_TOUCH_M = 0.005      # a sole whose lowest corner is this close to the floor touches it
# A foot on or near the floor whose miss (however small) grows faster than this is
# missed: its sole slides (G1's lift-offs, the leaving leg's ankle roll at its band:
# 0.4-0.5 mm a frame, within REACH_TOL_M, 0.05-0.1 m/s); below STANCE_SLIP_MPS for a
# margin (0: off). "Near": within this of its stance height, as a check of the file may
# count a sole 1 cm up as standing (lower.TOUCHDOWN_CLEARANCE_M's reason).
STANCE_CREEP_MPS = 0.04
CREEP_CLEARANCE_M = 0.01
STANCE_SLIP_MPS = defaults.SOLE_SLIDE_MPS   # a sole on the floor moving faster slides
SLIDE_LEAD_S = 0.05      # a miss's slide is looked for this long before and after it
# A swing foot that cannot be placed level may tilt, less the nearer it is to the floor
SWING_TILT_CLEARANCE_M = 0.01
SWING_TILT_WEIGHT = 0.05
SWING_TILT_EASE_S = 0.05   # ... eased in and out over this much of the swing (0: not)
# With both feet down, a stretched leg missing by up to this lowers the waist (G1)
STANCE_LOWER_MAX_MISS_M = 0.005
# The waist is kept under the legs' reach over the feet (a walk's long strides), eased
# over this Gaussian sigma and by at most this much (beyond, the loop's own reach
# faults take over).
REACH_CEILING = True
REACH_CEILING_SMOOTH_S = 0.05
REACH_CEILING_ACCEL = 0.3
REACH_CEILING_MAX_M = 0.25
ZMP_WARM_START = True     # the ZMP filter starts from the previous pass's correction
# ZMP faults the filter leaves: passes with the initial waist made cart-table feasible
# around them (frames within ZMP_RETRY_REACH_S; faults that near a foot the legs miss
# are left), its cart ZMP within ZMP_RETRY_RADIUS_M of the plan; the best result is
# kept (see _zmp_retries)
ZMP_RETRIES = 2
ZMP_RETRY_REACH_S = 0.3
ZMP_RETRY_RADIUS_M = 0.03
ZMP_RETRY_REACH_M = 0.01   # a retry may leave a foot this far off its plan (or the loop's)
# ... and its legs this much closer (not into each other), a foot this much further:
# a millimetre is nothing against a ZMP that leaves the feet
RETRY_SLACK_M = 0.001
# passes of a floor retry (_floor_retries) from the loop's result and from the last
# other retry; 1 kept half of what 2 bought on the Bandai walks, 0 turns them off
FLOOR_RETRIES = 2
# Refinement passes before the ZMP filter is forced on: a budget counted in passes, not
# seconds, so that the same inputs give the same motion on any machine and under any
# load (the CLI, the app and batch workers must write identical files).
LOOP_BUDGET_PASSES = 12
# The pelvis yaw no faster than the hip yaw joints turn (_Plan._limit_yaw_rate);
# False: the clamp alone (the tests compare the two)
YAW_RATE_LIMIT = True
YAW_EASE_S = 0.02         # the rate-limited pelvis yaw's corners rounded over this
MAX_TILT_RAD = 0.35       # pelvis tilt off vertical a standing robot may take (20 deg)
TILT_EASE = True          # False: the plain clip (the tests compare the two)
TILT_ACCEL = 10.0         # rad/s^2: the eased tilt limit's angular acceleration
# the swing foot's peak acceleration (m/s^2) Phase 3a's re-timing of other STEPs may
# ask for (_swing_floor)
SWING_ACCEL_MAX = 20.0
# A leg that cannot reach its foot can jump between IK solutions from one frame to the
# next as the joints its band holds change (the Bandai dance: a hip pitch accelerating
# at 340-650 rad/s^2 for a frame, the exported ZMP 13-32 cm out of the feet there). The
# kink retry smooths each leg's joints where they accelerate beyond KINK_ACCELS within
# KINK_NEAR_S of the frames it misses its foot; a candidate for _finish_best.
KINK_ACCELS = (250.0, 150.0)   # rad/s^2, tried in turn: the best kept
KINK_NEAR_S = 0.05
KINK_WINDOW_S = 0.1
KINK_FLOOR_SLACK_M = 0.005
KINK_MISS_SLACK_M = 0.01
# Retries with the pelvis levelled where a foot hangs on a hip roll at its band
# (_roll_retries), and the levelling's reach either side of the missed frames
ROLL_RETRIES = 2
ROLL_EASE_HALF_S = 0.2
# ... not tried where a foot is this far off its plan anywhere: that body is not the
# planned one (floor work, a crouch beyond the legs), which a level pelvis does not
# change (retried and refused on the Bandai dance, 2 s more for nothing)
ROLL_RETRY_MAX_MISS_M = 0.3


@dataclass
class ScalingResult:
    motion: RobotMotion
    report: dict


_TOOLS: dict = {}


def tools(robot):
    """Batched kinematics, leg IK and leg capsules of a robot (cached per model)."""
    key = id(robot)
    if key not in _TOOLS or _TOOLS[key][0].robot is not robot:
        kin = BatchKinematics(robot)
        _TOOLS[key] = (kin, LegIK(robot, kin), LegCapsules(robot, kin))
    return _TOOLS[key]


def source_effort_weights(chor, robot) -> tuple | None:
    """(fraction, (F, N) weights) lowering the source postures' upper body within
    ``fraction`` of the effort limits (effort.lowering_weights; [temporal]
    effort_fraction in robot.toml, 0 turns it off: None), cached on the choreography."""
    fraction = float(robot.config.get("temporal", {}).get("effort_fraction",
                                                          effort.EFFORT_FRACTION))
    if fraction <= 0:
        return None
    cache = chor.effort_weights
    if cache is None or cache[0] != fraction:
        m = chor.source_motion
        cols = [list(robot.joint_names).index(j) for j in chor.upper.joint_names]
        cache = (fraction, effort.lowering_weights(robot, chor.base_rot, m.q, m.rate_hz,
                                                   cols, fraction))
        chor.effort_weights = cache
    return cache


# ------------------------------------------------------------------ the state


class _Plan:
    """Everything the loop refines, and how to rebuild the motion from it."""

    def __init__(self, chor, robot, warp: TimeWarp):
        self.chor, self.robot, self.warp = chor, robot, warp
        self.kin, self.ik, self.caps = tools(robot)
        self.rate = chor.rate_hz
        n = int(np.floor(warp.duration_out * self.rate + 1e-9)) + 1
        self.times = np.arange(n) / self.rate
        self.src = warp.to_src(self.times)
        self.mods: list[dict] = list(chor.modifications)
        names = robot.joint_names
        self.leg_cols = self.ik.leg_columns
        self.upper_cols = [names.index(j) for j in chor.upper.joint_names]
        self.other_cols = [k for k in range(len(names))
                           if k not in self.leg_cols and k not in self.upper_cols]
        self.vbound = robot.safe_velocity.copy()
        # the sideways distance the retargeting kept the feet apart: landings keep it
        self.stance_width = min_stance_width(robot)
        # Lower body, Phase 1: every task time through the keypose-anchored warp ...
        step_times = [(float(warp.to_out(s.t0)), float(warp.to_out(s.tf))) for s in chor.steps]
        self.timeline = LowerTimeline(step_times, warp.out)
        # ... and no STAND shorter than MNSI (half at the ends of a group).
        self.mods += self.timeline.enforce_mnsi()
        self.steps = [lower.StepPlan(step=s, t0=t[0], tf=t[1])
                      for s, t in zip(chor.steps, self.timeline.times)]
        self.squats = middle.plan_squats(chor.squats, warp)
        self._squat_free_fall()
        self._upper_body()
        self._source_tracks()
        self._upper_effort()
        self.q_prev = None
        self.dip = np.zeros(len(self.times))
        self.roll_scale = np.ones(len(self.times))   # the pelvis roll kept (ease_roll)
        self.cart_mask = None   # frames whose initial waist is made cart-table feasible

    # ---------------------------------------------------------- middle body
    def _squat_free_fall(self):
        g = defaults.GRAVITY
        for p in self.squats:
            while not p.removed and middle.max_acceleration(p, self.rate, self.squats) > 0.9 * g:
                what, by = middle.reduce(p, 0.85, self.warp.duration_out, self.squats)
                self.mods.append({"task": p.label, "phase": "middle", "what": what,
                                  "by": round(by, 4),
                                  "reason": "waist acceleration beyond free fall"})

    # ---------------------------------------------------------- upper body
    def _upper_body(self):
        spline = self.chor.upper
        bound = self.vbound[self.upper_cols] * defaults.SPEED_PLAN_MARGIN
        weights, changes = upper.attenuate(spline, self.warp, self.times, bound)
        self.layer_weights = weights
        for g, j, w in changes:
            # a weight a rounding below 0 (or -0.0) reads "x0.00", never "x-0.00"
            layers = [(f"layer {k + 1}" if k else "layer 1 beyond the keyposes")
                      + f" x{max(float(w[k]), 0.0) + 0.0:.2f}"
                      for k in range(len(w)) if w[k] < 1 - 1e-6]
            self.mods.append({"task": f"upper body segment {g + 1}", "phase": "upper",
                              "what": "layer weights", "joint": spline.joint_names[j],
                              "by": round(float(np.prod(w)), 4), "layers": layers})
        q_up = upper.evaluate(spline, self.warp, self.times, weights, bound)
        lo, hi = self.robot.safe_lower[self.upper_cols], self.robot.safe_upper[self.upper_cols]
        # Inside the band without a dead stop at its edge (robot.limits.soft_clip).
        q_up = soft_clip(q_up, lo, hi)
        # [temporal] upper_accel_limit (rad/s^2, robot.toml): the arms may not whip
        # faster than the ZMP can bear (light robots); smoothed where they would.
        amax = self.robot.config.get("temporal", {}).get("upper_accel_limit")
        if amax:
            q_up, change = upper.limit_acceleration(q_up, float(amax), self.rate)
            for j in np.flatnonzero(change > 1e-4):
                self.mods.append({"task": f"upper body {spline.joint_names[j]}",
                                  "phase": "upper", "what": "acceleration smoothing "
                                  f"(beyond {float(amax):g} rad/s^2)",
                                  "by": round(float(change[j]), 4)})
            q_up = soft_clip(q_up, lo, hi)
        # Where even the keypose skeleton is too fast (the new tempo leaves less time
        # between two keyposes than the joint needs), time-local attenuation: the joint
        # arrives as close to the keypose as its speed bound allows, and that is reported.
        vdt = bound / self.rate
        kp_frames = np.clip(np.round(self.warp.keyposes_out * self.rate).astype(int), 0,
                            len(self.times) - 1)
        for k in np.flatnonzero((np.abs(np.diff(q_up, axis=0)) > vdt).any(axis=0)):
            before = q_up[:, k].copy()
            q_up[:, k] = upper.rate_limit(q_up[:, k:k + 1], vdt[k:k + 1])[:, 0]
            err = float(np.abs(q_up[kp_frames, k] - before[kp_frames]).max()) if len(kp_frames) else 0.0
            self.mods.append({"task": f"upper body {spline.joint_names[k]}", "phase": "upper",
                              "what": "time-local speed attenuation (keypose skeleton too fast)",
                              "by": round(float(np.abs(q_up[:, k] - before).max()), 4),
                              "keypose_error_rad": round(err, 4)})
        if amax:
            # The speed attenuation stops joints dead at the bound; smooth those corners
            # too (a Gaussian of a speed-bounded track keeps the bound), then re-assert it.
            q_up, change = upper.limit_acceleration(q_up, float(amax), self.rate)
            q_up = upper.rate_limit(soft_clip(q_up, lo, hi), vdt)
            for j in np.flatnonzero(change > 1e-4):
                self.mods.append({"task": f"upper body {spline.joint_names[j]}",
                                  "phase": "upper", "what": "acceleration smoothing after "
                                  f"speed attenuation (beyond {float(amax):g} rad/s^2)",
                                  "by": round(float(change[j]), 4)})
        self.q_upper = q_up

    def _upper_effort(self):
        """Upper-body gravity torques inside the effort limits
        (stylemotion.temporal.effort); [temporal] effort_fraction in robot.toml (0 turns
        it off). The lowering is found on the source postures, once per choreography,
        and follows the warp: the same at every tempo (keypose postures kept); a
        second pass catches what the layer attenuation moved at this tempo."""
        cache = source_effort_weights(self.chor, self.robot)
        if cache is None:
            return
        fraction, w_src = cache
        robot, cols, m = self.robot, self.upper_cols, self.chor.source_motion
        if not w_src.any():
            return
        q = self.q_src.copy()
        q[:, cols] = self.q_upper
        before = effort.gravity_ratio(robot, self.base_rot_src, q, cols, fraction).max(axis=0)
        weight = np.stack([np.interp(self.src, m.times, w_src[:, c])
                           for c in range(w_src.shape[1])], axis=1)
        q = effort.lower_towards_default(robot, q, weight)
        extra = effort.lowering_weights(robot, self.base_rot_src, q, self.rate, cols, fraction)
        if extra.any():
            q = effort.lower_towards_default(robot, q, extra)
            weight = 1.0 - (1.0 - weight) * (1.0 - extra)
        after = effort.gravity_ratio(robot, self.base_rot_src, q, cols, fraction).max(axis=0)
        vdt = self.vbound[cols] * defaults.SPEED_PLAN_MARGIN / self.rate
        self.q_upper = upper.rate_limit(q[:, cols], vdt)
        for j, c in enumerate(cols):
            if weight[:, c].max() < 1e-3:
                continue
            self.mods.append({"task": f"upper body {robot.joint_names[c]}", "phase": "upper",
                              "what": "lowered towards the default posture: gravity torque "
                              f"over {fraction:.0%} of the effort limit",
                              "by": round(float(weight[:, c].max()), 4),
                              "mean_by": round(float(weight[:, c].mean()), 4),
                              "torque_ratio_before": round(float(before[j]) * fraction, 4),
                              "torque_ratio_after": round(float(after[j]) * fraction, 4)})

    def _source_tracks(self):
        m = self.chor.source_motion
        t_src = m.times
        self.q_src = np.stack([np.interp(self.src, t_src, m.q[:, k])
                               for k in range(m.q.shape[1])], axis=1)
        rots = Rotation.from_matrix(self.chor.base_rot)
        self.base_rot_src = Slerp(t_src, rots)(np.clip(self.src, 0, t_src[-1])).as_matrix()
        self.heading_src = np.interp(self.src, t_src, self.chor.heading)
        self._limit_tilt()

    def _limit_tilt(self):
        """The robot keeps its feet on the floor where the performer rolled, sat or
        lay down (held STANDs): a pelvis tilted 60-130 degrees off vertical cannot sit
        on standing legs. The tilt (roll/pitch, the swing of the base's z axis off the
        vertical) is soft-limited to [temporal] max_pelvis_tilt_rad (default
        MAX_TILT_RAD), untouched below 3/4 of it where it tilts slowly (a brisk tilt is
        slowed earlier, see TILT_ACCEL); the turn about the vertical is kept."""
        amax = float(self.robot.config.get("temporal", {}).get("max_pelvis_tilt_rad",
                                                               MAX_TILT_RAD))
        R = self.base_rot_src
        bz = R[:, :, 2]
        angle = np.arccos(np.clip(bz[:, 2], -1.0, 1.0))
        knee = 0.75 * amax
        over = angle > knee
        if not over.any():
            return
        limited = angle.copy()
        limited[over] = knee + (amax - knee) * np.tanh((angle[over] - knee) / (amax - knee))
        if TILT_EASE:
            # The clip bends the tilt's track at the knee as sharply as the performer
            # moves (a brisk bow's pelvis at 3 rad/s stops within 30 ms: a 3 cm ZMP
            # spike): the tilt is scaled down by a factor eased in time, an envelope
            # (widened minimum, then a Gaussian) that stays under the clip's, so the
            # waist's angular acceleration stays under TILT_ACCEL (rad/s^2).
            scale = np.divide(limited, angle, out=np.ones_like(angle), where=angle > 1e-12)
            # a Gaussian-eased cut of depth D peaks at 0.242 D / sigma^2 (base_height)
            depth = float((angle - limited).max())
            sigma = max(0.05, np.sqrt(0.242 * depth / TILT_ACCEL)) * self.rate
            width = int(6 * sigma) | 1
            eased = gaussian_filter1d(minimum_filter1d(scale, width, mode="nearest"), sigma,
                                      mode="nearest")
            limited = angle * np.clip(np.minimum(scale, eased), 0.0, 1.0)
        axis = np.column_stack([-bz[:, 1], bz[:, 0], np.zeros(len(bz))])   # z x bz
        norm = np.linalg.norm(axis, axis=1)
        # a tilt beyond 90 degrees about an undefined axis (bz straight down) keeps x
        axis[norm < 1e-9] = [1.0, 0.0, 0.0]
        axis /= np.maximum(np.linalg.norm(axis, axis=1), 1e-12)[:, None]
        tilt = Rotation.from_rotvec(axis * angle[:, None])
        new_tilt = Rotation.from_rotvec(axis * limited[:, None])
        twist = tilt.inv() * Rotation.from_matrix(R)
        self.base_rot_src = (new_tilt * twist).as_matrix()
        self.mods.append({"task": "waist orientation", "phase": "middle",
                          "what": f"pelvis tilt limited to {np.degrees(amax):.0f} degrees "
                                  "(standing legs)",
                          "by": round(float((angle - limited).max()), 4),
                          "frames": int(over.sum()),
                          "max_source_tilt_rad": round(float(angle.max()), 4)})

    # ---------------------------------------------------------- reconstruction
    def feet(self):
        for plan, t in zip(self.steps, self.timeline.times):
            plan.t0, plan.tf = t
        feet = lower.feet(self.steps, self.chor.start_feet, self.times, self.stance_width)
        # what is derived from the feet (and the STEP plans feet() just filled) is
        # computed once per rebuild: see _of_feet
        self._latest_feet, self._feet_cache = feet, {}
        return feet

    def _of_feet(self, feet, name, make):
        """make(), kept while ``feet`` is the latest rebuild (the STEP plans only
        change through the refinement, which rebuilds the feet before they are used
        again); for an older Feet it is computed afresh, as before."""
        if feet is not getattr(self, "_latest_feet", None):
            return make()
        cache = self._feet_cache
        if name not in cache:
            value = make()
            value.flags.writeable = False    # shared: nobody may change it in place
            cache[name] = value
        return cache[name]

    def _squat_depth(self):
        """middle.depth of the SQUAT plans, recomputed only when one of them changed."""
        key = tuple((p.time_s, p.start_s, p.end_s, p.depth_m, p.removed) for p in self.squats)
        cached = getattr(self, "_depth", None)
        if cached is None or cached[0] != key:
            cached = self._depth = (key, middle.depth(self.squats, self.times))
        return cached[1]

    def base_height(self, feet=None):
        """The waist height: standing level, less the SQUATs' depth and the dips the
        loop dug; with ``feet``, also kept under the legs' reach over Algorithm 3.1's
        waist (a long stride needs a lower waist: a walk's double support), smoothly."""
        z = target_z = (self.chor.standing_height_m - self._squat_depth() - self.dip)
        if feet is None or not REACH_CEILING:
            return z
        cached = getattr(self, "_ceiling", None)   # same feet, same squats and dips
        if cached is not None and cached[0] is feet and np.array_equal(cached[1], target_z):
            return cached[2]
        ceiling = self.ik.reach_ceiling(self.initial_waist(feet), self.base_rotation(feet),
                                        feet.pos, {s: feet.rot(s) for s in ("left", "right")})
        self.reach_lowering_m = 0.0
        if (z > ceiling).any():
            # a lower envelope, eroded then smoothed so it stays under the ceiling and
            # the waist does not drop faster than it may (eased over ~0.3 s)
            floor_z = z - REACH_CEILING_MAX_M
            target = np.clip(np.minimum(z, ceiling), floor_z, None)
            # a Gaussian-eased drop of depth D peaks at 0.242 D / sigma^2 of vertical
            # acceleration: sigma keeps it under REACH_CEILING_ACCEL (a fraction of g)
            drop = float((z - target).max())
            sigma = max(REACH_CEILING_SMOOTH_S, np.sqrt(0.242 * drop / (
                REACH_CEILING_ACCEL * defaults.GRAVITY))) * self.rate
            width = int(6 * sigma) | 1
            eased = gaussian_filter1d(minimum_filter1d(target, width, mode="nearest"), sigma,
                                      mode="nearest")
            z = np.minimum(z, eased)
            self.reach_lowering_m = float((target_z - z).max())
        self._ceiling = (feet, target_z.copy(), z)
        return z

    def lower_waist(self, frames, resid, too_far):
        """Add a smooth dip of the waist height over each run of ``frames`` (a foot out
        of reach there), as deep as the miss plus a margin; a rise where the leg cannot
        fold enough (the foot is too close to the hip)."""
        half = int(round(0.25 * self.rate))
        n = len(self.times)
        padded = np.concatenate([[False], frames, [False]])
        edges = np.flatnonzero(padded[1:] != padded[:-1])
        for a, b in zip(edges[::2], edges[1::2]):
            amount = min(1.5 * float(resid[a:b].max()) + 0.004, 0.05)
            if too_far[a:b].sum() < 0:
                amount = -amount
            lo, hi = max(a - half, 0), min(b + half, n)
            t = np.arange(lo, hi)
            # a run at the motion's first or last frame is lowered right to that end
            ramp_in = np.clip((t - lo) / max(a - lo, 1), 0, 1) if a > 0 else np.ones(len(t))
            ramp_out = (np.clip((hi - 1 - t) / max(hi - 1 - b, 1), 0, 1) if b < n
                        else np.ones(len(t)))
            u = np.minimum(ramp_in, ramp_out)
            bump = u ** 3 * (10 - 15 * u + 6 * u ** 2)
            self.dip[lo:hi] += amount * bump     # a repeated miss digs deeper
            self.mods.append({"task": f"waist {a / self.rate:.2f}-{b / self.rate:.2f} s",
                              "phase": "middle", "what": "waist lowered to reach the feet"
                              if amount > 0 else "waist raised (legs fully folded)",
                              "by": round(amount, 4)})

    def base_rotation(self, feet):
        return self._of_feet(feet, "base_rotation", lambda: self._base_rotation(feet))

    def _base_rotation(self, feet):
        yl, yr = feet.yaw["left"], feet.yaw["right"]
        d = yr - yl
        # the feet's mean heading; a circular mean where the yaws sit on branches
        # more than pi apart (their plain mean is then pi off)
        heading = np.where(np.abs(d) <= np.pi, 0.5 * (yl + yr),
                           yl + 0.5 * np.angle(np.exp(1j * d)))
        R = rot_z(heading - self.heading_src) @ self.base_rot_src
        eased = np.flatnonzero(self.roll_scale < 1.0)
        if len(eased):
            # R = Rz Ry Rx(roll) (ZYX): a right factor Rx((s - 1) roll) keeps s * roll
            R = R.copy()
            turn = (self.roll_scale[eased] - 1.0) * self._source_roll()[eased]
            c, s = np.cos(turn), np.sin(turn)
            Rx = np.zeros((len(eased), 3, 3))
            Rx[:, 0, 0] = 1.0
            Rx[:, 1, 1], Rx[:, 1, 2], Rx[:, 2, 1], Rx[:, 2, 2] = c, -s, s, c
            R[eased] = R[eased] @ Rx
        # The pelvis may turn against the planted feet only as far as the hip yaw
        # joints allow (a performer lying on the side or sitting turned away cannot be
        # copied on standing legs): with the hip yaw q = foot yaw - pelvis yaw, each
        # leg's safe hip-yaw band bounds the pelvis yaw; the tracks keep a tanh knee
        # at the edge (as robot.limits.soft_clip) and are unchanged inside it.
        lo, hi = self._pelvis_yaw_band(feet, heading)
        if lo is None:
            return R
        psi = heading + np.angle(np.exp(1j * (yaw_of(R) - heading)))
        w = np.minimum(0.25 * 0.5 * np.maximum(hi - lo, 0.0), 0.1)
        w = np.maximum(w, 1e-6)
        top, bottom = hi - w, lo + w
        mid = 0.5 * (lo + hi)
        top, bottom = np.maximum(top, mid), np.minimum(bottom, mid)
        lim = psi.copy()
        up, down = psi > top, psi < bottom
        lim[up] = top[up] + w[up] * np.tanh((psi[up] - top[up]) / w[up])
        lim[down] = bottom[down] - w[down] * np.tanh((bottom[down] - psi[down]) / w[down])
        if (up | down).any() and not getattr(self, "_twist_logged", False):
            self._twist_logged = True
            self.mods.append({"task": "waist orientation", "phase": "middle",
                              "what": "pelvis turn against the feet kept inside the hip "
                                      "yaw bands", "by": round(float(np.abs(psi - lim).max()), 4),
                              "frames": int((up | down).sum())})
        if YAW_RATE_LIMIT:
            lim = self._limit_yaw_rate(lim)
        if np.array_equal(lim, psi):
            return R
        return rot_z(lim - psi) @ R

    def _limit_yaw_rate(self, yaw):
        """The pelvis yaw track no faster than the legs' hip yaw joints may turn
        (SPEED_PLAN_MARGIN of their speed bound): against a planted foot the pelvis
        turns only by turning that hip yaw. Why: a performer spinning on the spot (the
        Bandai dance, 600-700 deg/s) turns the pelvis far faster, and past 180 degrees
        against the planted feet the hip yaw bands' clamp jumps from one edge to the
        other (50 degrees in a frame on TALOS); the time-local attenuation
        (upper.rate_limit) leaves every track within the bound exactly as it was."""
        cols = [self._hip_joint(side, 2) for side in ("left", "right")]
        if None in cols or len(yaw) < 2:
            return yaw
        v = float(self.robot.safe_velocity[cols].min()) * defaults.SPEED_PLAN_MARGIN / self.rate
        out = upper.rate_limit(yaw[:, None], np.array([v]))[:, 0]
        changed = out != yaw
        if changed.any() and YAW_EASE_S > 0:
            # The clamped passes bend the track as sharply as the bound: its speed jumps
            # between v/2 and v from one frame to the next (the forward and backward
            # passes meet at the frame the clamp jumped: a turn on steps' ZMP 32 cm out
            # of the feet there by the 3-point second difference). Those corners are
            # rounded over YAW_EASE_S (a Gaussian of a speed-bounded track keeps the
            # bound), near where the limit acted only, the bound then re-asserted.
            sigma = YAW_EASE_S * self.rate
            reach = int(np.ceil(3 * sigma))
            near = maximum_filter1d(changed.astype(float), 2 * reach + 1, mode="constant")
            mask = gaussian_filter1d(near, sigma, mode="nearest").clip(0.0, 1.0)
            out = out + mask * (gaussian_filter1d(out, sigma, mode="nearest") - out)
            out = upper.rate_limit(out[:, None], np.array([v]))[:, 0]
        if not np.array_equal(out, yaw) and not getattr(self, "_yaw_rate_logged", False):
            self._yaw_rate_logged = True
            turned = np.abs(out - yaw)
            self.mods.append({"task": "waist orientation", "phase": "middle",
                              "what": "pelvis turn slowed to the hip yaw joints' speed bound",
                              "by": round(float(turned.max()), 4),
                              "frames": int((turned > 0).sum())})
        return out

    def _source_roll(self) -> np.ndarray:
        """(F,) the planned pelvis roll about its forward axis (ZYX Euler)."""
        R = self.base_rot_src
        return np.arctan2(R[:, 2, 1], R[:, 2, 2])

    def ease_roll(self, frames, resid, q) -> np.ndarray:
        """Where a foot the legs miss (``frames``, ``resid`` (F, 2)) hangs on a leg whose
        hip roll sits at its band and the performer's pelvis roll pushes it there (a
        human pelvis drops on the swing side; G1's hip roll may adduct only 10 degrees
        inside its band), level the pelvis there, eased in and out over
        ROLL_EASE_HALF_S: rotating the pelvis by d about its forward axis turns the hip
        roll by about -d (lowering the waist does not move that joint). ``q`` (F, N):
        the solved motion. Returns (F,) the frames it eased (none for legs without a
        hip roll joint)."""
        helped = np.zeros(len(self.times), bool)
        roll = self._source_roll()
        for s, side in enumerate(("left", "right")):
            c = self._hip_joint(side, 0)
            if c is None:
                continue
            lo, hi = self.ik.lo[c], self.ik.hi[c]
            at_lo, at_hi = q[:, c] <= lo + 1e-3, q[:, c] >= hi - 1e-3
            helped |= (frames & (resid[:, s] > REACH_TOL_M)
                       & ((at_lo & (roll > 1e-3)) | (at_hi & (roll < -1e-3)))
                       & (self.roll_scale > 1e-3))
        if not helped.any():
            return helped
        half = int(round(ROLL_EASE_HALF_S * self.rate))
        target = np.where(_near(helped, half), 0.0, 1.0)
        kernel = np.hanning(2 * half + 1)
        kernel /= kernel.sum()
        eased = np.convolve(np.pad(target, half, mode="edge"), kernel, mode="valid")
        self.roll_scale = np.minimum(self.roll_scale, eased)
        on = np.flatnonzero(helped)
        self.mods.append({"task": f"waist orientation {on[0] / self.rate:.2f}-"
                                  f"{on[-1] / self.rate:.2f} s", "phase": "middle",
                          "what": "pelvis roll eased toward level (a stance hip roll at "
                                  "its band)",
                          "by": round(float(self.roll_scale[on].min()), 4),
                          "frames": [int(on[0]), int(on[-1])]})
        return helped

    def _hip_joint(self, side, axis: int) -> int | None:
        """The column of the first joint of ``side``'s leg turning about ``axis`` (0:
        the hip roll, 2: the hip yaw), or None."""
        chain, cols, _, _ = self.ik.legs[side]
        return next((c for j, c in zip(chain, cols) if self.kin.axis[j] == axis), None)

    def _pelvis_yaw_band(self, feet, heading):
        """(lo, hi) (F,) pelvis yaw the two legs' hip-yaw bands allow (near ``heading``),
        or (None, None) for a leg without a vertical-axis joint."""
        lo, hi = np.full(len(heading), -np.inf), np.full(len(heading), np.inf)
        for side in ("left", "right"):
            c = self._hip_joint(side, 2)
            if c is None:
                return None, None
            yaw = heading + np.angle(np.exp(1j * (feet.yaw[side] - heading)))
            lo = np.maximum(lo, yaw - self.robot.safe_upper[c])
            hi = np.minimum(hi, yaw - self.robot.safe_lower[c])
        return lo, hi

    def initial_waist(self, feet):
        return self._of_feet(feet, "initial_waist", lambda: self._initial_waist(feet))

    def _initial_waist(self, feet):
        c = middle.sole_centres(feet, self.robot)
        steps = []
        for p in self.steps:
            if p.removed:
                continue
            t1, _ = p.middle(p.r0, p.rf)
            steps.append((p.t0, t1, p.foot))
        rests = [(self.times[a], self.times[b - 1])
                 for a, b in balance.resting_stands(self.times, feet.swing)]
        waist = balance.initial_waist(self.times, c["left"], c["right"], steps, rests=rests)
        if self.cart_mask is not None:
            # around ZMP faults the ZMP filter left (see _zmp_retries): no faster than
            # the cart-table model lets the ZMP stay on its plan
            waist, _ = balance.cart_feasible_waist(
                waist, _desired(self, feet), _com_height(self), 1.0 / self.rate,
                ZMP_RETRY_RADIUS_M, where=self.cart_mask)
        # the base sits above the feet as in the source standing posture
        return waist + self.base_offset

    @property
    def base_offset(self):
        if not hasattr(self, "_base_offset"):
            m = self.chor.source_motion
            kin = self.kin
            R, p = kin.joint_poses(m.base_pos[:1], self.chor.base_rot[:1], m.q[:1])
            com = kin.com(R, p)[0]
            # put the CoM (not the base origin) over the feet: base - CoM offset
            self._base_offset = (m.base_pos[0, :2] - com[:2])
        return self._base_offset

    def solve(self, feet, waist_xy, window: slice | None = None):
        """Base pose and leg IK of every frame; with ``window`` only those frames (the
        IK is per frame, so they come out as in a whole solve) and the warm start of
        the next solve is left as it was."""
        base_pos = np.column_stack([waist_xy, self.base_height(feet)])
        base_rot = self.base_rotation(feet)
        rows = slice(None) if window is None else window
        n = len(self.times[rows])
        q0 = np.empty((n, self.robot.n_joints))
        q0[:, self.upper_cols] = self.q_upper[rows]
        q0[:, self.other_cols] = self.q_src[rows][:, self.other_cols]
        q0[:, self.leg_cols] = (self.q_prev[rows][:, self.leg_cols] if self.q_prev is not None
                                else self.q_src[rows][:, self.leg_cols])
        foot_pos = feet.pos
        foot_rot = {s: feet.rot(s) for s in ("left", "right")}
        iterations = 8 if self.q_prev is not None else 20
        contact = feet.contact
        if window is not None:
            base_pos, base_rot = base_pos[window], base_rot[window]
            foot_pos = {s: v[window] for s, v in foot_pos.items()}
            foot_rot = {s: v[window] for s, v in foot_rot.items()}
            contact = contact[window]
        # a whole timeline's lost frames are solved again from their neighbours
        # (LegIK._rescue); a window's frames start from the last whole solve's
        q, resid = self.ik.solve(base_pos, base_rot, foot_pos, foot_rot, q0,
                                 iterations=iterations, rescue=window is None)
        q, resid = self._relax_swing(feet, base_pos, base_rot, foot_pos, foot_rot, contact,
                                     q, resid)
        if window is None:
            self.q_prev = q
        return base_pos, base_rot, q, resid

    def _relax_swing(self, feet, base_pos, base_rot, foot_pos, foot_rot, contact, q, resid):
        """A swing foot in the air that the leg cannot place with the sole level (an
        ankle roll at its band, G1's is +-0.21 rad) may tilt: its position is the
        task, its attitude matters only near the floor. Those frames are solved again
        with the orientation weighted down by the foot's height above its stance
        height (0.5 at lift-off, SWING_TILT_WEIGHT from SWING_TILT_CLEARANCE_M up);
        every other frame keeps its solution."""
        miss = (resid > REACH_TOL_M) & ~contact
        if not miss.any():
            return q, resid
        # The relaxation is eased in and out over SWING_TILT_EASE_S of the swing around
        # the missed frames: switched on at a miss, the weight stepped from 1 to 0.5 in
        # a frame and the hip roll took over the sole's tilt in that frame (G1 at a
        # lift-off: -0.04 -> -0.38 -> -0.16 rad/s, a 3-point ZMP 2 cm out of the soles).
        reach = int(round(SWING_TILT_EASE_S * self.rate))
        ease = miss.astype(float)
        for s in range(2):
            if reach and miss[:, s].any():
                gap = distance_transform_edt(~miss[:, s])
                u = np.clip(1.0 - gap / (reach + 1), 0.0, 1.0)
                ease[:, s] = np.where(contact[:, s], 0.0, minimum_jerk(u))
        frames = np.flatnonzero((ease > 0).any(axis=1))
        weight = np.ones((len(frames), 2))
        for s, side in enumerate(("left", "right")):
            stance_z = _stance_z(feet, s, side)
            if stance_z is None:
                continue
            clearance = foot_pos[side][frames, 2] - stance_z
            relaxed = np.clip(0.5 * (1.0 - clearance / SWING_TILT_CLEARANCE_M),
                              SWING_TILT_WEIGHT, 0.5)
            weight[:, s] = 1.0 - (1.0 - relaxed) * ease[frames, s]
        too_far = self.ik.too_far.copy()
        q_f, resid_f = self.ik.solve(base_pos[frames], base_rot[frames],
                                     {k: v[frames] for k, v in foot_pos.items()},
                                     {k: v[frames] for k, v in foot_rot.items()}, q[frames],
                                     iterations=20, rot_weight=weight)
        better = resid_f.max(axis=1) < resid[frames].max(axis=1)
        q, resid = q.copy(), resid.copy()
        q[frames[better]], resid[frames[better]] = q_f[better], resid_f[better]
        too_far[frames[better]] = self.ik.too_far[better]
        self.ik.too_far = too_far
        return q, resid

    def zmp_of_factory(self, feet):
        # The filter moves only the waist horizontally and re-solves the legs: the
        # other links' share of the ZMP is computed once (BatchKinematics.zmp_split).
        legs = self.ik.legs["left"][0] + self.ik.legs["right"][0]
        rot, height = self.base_rotation(feet), self.base_height(feet)
        cached = getattr(self, "_split", None)
        # the other links' share depends on the base rotation and height only (the
        # upper body and the other joints are the plan's): kept while they are equal
        if (cached is not None and np.array_equal(cached[0], rot)
                and np.array_equal(cached[1], height)):
            split = cached[2]
        else:
            q0 = np.zeros((len(self.times), self.robot.n_joints))
            q0[:, self.upper_cols] = self.q_upper
            q0[:, self.other_cols] = self.q_src[:, self.other_cols]
            split = self.kin.zmp_split(rot, height, q0, legs, 1.0 / self.rate)
            self._split = (rot.copy(), height.copy(), split)
        ends = [self.ik.legs[s][0][-1] for s in ("left", "right")]

        def zmp_of(waist_xy):
            base_pos, base_rot, q, _ = self.solve(feet, waist_xy)
            R, p, _ = self.kin.joint_poses_cl(base_pos, base_rot, q, joints=ends)
            return self.kin.zmp_moving(split, R, p, waist_xy, 1.0 / self.rate)
        return zmp_of


# ------------------------------------------------------------------ inspection


def _speed_ratio(q: np.ndarray, rate: float, bound: np.ndarray) -> np.ndarray:
    """(F, N) |qdot| / bound, backward differences (as SpeedLimit)."""
    r = np.zeros_like(q)
    if len(q) > 1:
        r[1:] = np.abs(np.diff(q, axis=0)) * rate / bound
        r[0] = r[1]
    return r


def support_margins(zmp, feet, robot, hull_inside: bool = False) -> np.ndarray:
    """(F,) signed distance of the ZMP to the support polygon (> 0 inside): exact per
    rectangle in single support; in double support the larger rectangle margin, and
    the convex hull (balance.polygon_margin) where the ZMP is outside both soles, or
    everywhere with ``hull_inside`` (the same faults: inside a sole, the hull's margin
    is only larger; the report's figure, as a check of the CSV measures it)."""
    sole = robot.sole
    n = len(zmp)
    rect = np.full((n, 2), -np.inf)
    corners = {}
    for k, side in enumerate(("left", "right")):
        c, s = np.cos(feet.yaw[side]), np.sin(feet.yaw[side])
        d = zmp - feet.pos[side][:, :2]
        lx, ly = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
        ox = np.maximum(sole["x_min"] - lx, lx - sole["x_max"])
        oy = np.maximum(sole["y_min"] - ly, ly - sole["y_max"])
        outside = np.hypot(np.maximum(ox, 0), np.maximum(oy, 0))
        inside = np.minimum(-ox, -oy)
        m = np.where((ox <= 0) & (oy <= 0), inside, -outside)
        rect[:, k] = np.where(feet.contact[:, k], m, -np.inf)
        loc = robot.sole_corners_local[:, :2]
        corners[side] = (feet.pos[side][:, None, :2]
                         + np.stack([c[:, None] * loc[None, :, 0] - s[:, None] * loc[None, :, 1],
                                     s[:, None] * loc[None, :, 0] + c[:, None] * loc[None, :, 1]],
                                    axis=-1))
    out = rect.max(axis=1)
    both = np.flatnonzero(feet.contact.all(axis=1) & ((out < 0) | hull_inside))
    if len(both):
        out[both] = balance.hull_margins(
            np.concatenate([corners["left"][both], corners["right"][both]], axis=1), zmp[both])
    return out


@dataclass
class _Inspection:
    ratio: np.ndarray        # (F, N) speed / safe bound
    resid: np.ndarray        # (F, 2)
    distances: np.ndarray    # (F, P)
    speed_frames: np.ndarray
    reach_frames: np.ndarray
    collision_frames: np.ndarray

    @property
    def clean(self) -> bool:
        return not (self.speed_frames.any() or self.reach_frames.any()
                    or self.collision_frames.any())


def _inspect(plan: _Plan, base_pos, base_rot, q, resid, feet) -> _Inspection:
    ratio = _speed_ratio(q, plan.rate, plan.vbound)
    R, p, _ = plan.kin.joint_poses_cl(base_pos, base_rot, q, joints=plan.caps.joints)
    d = plan.caps.distances_cl(R, p)
    speed = ratio[:, plan.leg_cols].max(axis=1) > FAULT_RATIO
    reach = resid.max(axis=1) > REACH_TOL_M
    if STANCE_CREEP_MPS > 0:
        creep = _creeping(plan, feet, resid)
        reach[1:] |= creep
        reach[:-1] |= creep
    coll = d.min(axis=1) < defaults.LEG_CLEARANCE_M
    return _Inspection(ratio, resid, d, speed, reach, coll)


def _creeping(plan: _Plan, feet, resid) -> np.ndarray:
    """(F - 1,) between frames f and f + 1: a foot planned down, or within
    CREEP_CLEARANCE_M of its stance height, in both, whose miss changes by more than
    STANCE_CREEP_MPS. Such a foot slides on the floor however small its miss (the size
    only: a lower bound of the sole's slide, which the report checks in full), so
    _refine moves the waist or the STEP for it as for a miss beyond REACH_TOL_M."""
    near = feet.contact.copy()
    for k, side in enumerate(("left", "right")):
        z = _stance_z(feet, k, side)
        if z is not None:
            near[:, k] |= feet.pos[side][:, 2] - z < CREEP_CLEARANCE_M
    growing = np.abs(np.diff(resid, axis=0)) * plan.rate > STANCE_CREEP_MPS
    return (growing & near[1:] & near[:-1]).any(axis=1)


# ------------------------------------------------------------------ refinement


def _stride(sp) -> float:
    s = sp.step
    return float(np.linalg.norm(np.asarray(s.rf)[:2] - np.asarray(s.r0)[:2]))


def _refine(plan: _Plan, ins: _Inspection, feet, iteration: int) -> bool:
    """Refine skill parameters for the faults found; False when nothing could change."""
    rate = plan.rate
    n = len(plan.times)
    leg_ratio = ins.ratio[:, plan.leg_cols].max(axis=1)
    changed = False
    covered = np.zeros(n, bool)
    E = {}
    spans = {}
    for j, sp in enumerate(plan.steps):
        if sp.removed:
            continue
        a = max(int(np.floor(sp.t0 * rate)), 0)
        b = min(int(np.ceil(sp.tf * rate)) + 2, n)
        spans[j] = (a, b)
        e = float(leg_ratio[a:b].max()) if b > a else 0.0
        E[j] = e
        if e > FAULT_RATIO:
            covered[a:b] = True
    # Phase 3a / 3b in descending order of the velocity excess ratio; a STEP gives
    # time to another only down to the swing its balance can carry (_swing_floor)
    floors = {j: _swing_floor(plan.steps[j]) for j in E}
    for j in sorted((j for j in E if E[j] > FAULT_RATIO), key=lambda j: -E[j]):
        sp = plan.steps[j]
        label = sp.step.label
        factor = plan.timeline.lengthen(j, E[j], E, defaults.SPEED_PLAN_MARGIN,
                                        floors=floors)
        if factor > 1.005:
            plan.mods.append({"task": label, "phase": "3a", "what": "duration",
                              "by": round(factor, 4), "E": round(E[j], 4)})
            changed = True
            continue
        a = lower.alpha_of(E[j])
        sp.alpha *= a
        if sp.alpha < defaults.STRIDE_FLOOR:
            sp.removed = True
            plan.mods.append({"task": label, "phase": "3b", "what": "step removed "
                              "(the foot stays down; the upper body dances)", "by": 0.0,
                              "E": round(E[j], 4)})
        else:
            plan.mods.append({"task": label, "phase": "3b", "what": "stride and swing height",
                              "by": round(a, 4), "total": round(sp.alpha, 4),
                              "E": round(E[j], 4)})
        changed = True
    # Faults no STEP explains: the SQUAT that holds them (middle body)
    # A foot out of the leg's reach (knee at its band with the waist where balance
    # put it): lower the waist there, smoothly (middle body).
    reach = ins.reach_frames.copy()
    if reach.any() and getattr(plan, "zmp_on", False) and plan.robot.config.get(
            "temporal", {}).get("stride_for_reach", False):
        # With the balancing waist over the stance foot, a swing foot beyond the
        # swing leg's reach (a narrow ankle-roll band, G1) is a stride the robot
        # cannot make: Phase 3b shrinks that STEP (eq. 3.4's alpha) rather than the
        # balance giving way.
        for j, (a, b) in spans.items():
            sp = plan.steps[j]
            col = 0 if sp.foot == "left" else 1
            hit = reach[a:b] & (ins.resid[a:b, col] > REACH_TOL_M)
            if not hit.any():
                continue
            _shrink_for_reach(plan, sp, float(ins.resid[a:b, col].max()),
                              "out of reach under the balancing waist")
            reach[a:b] = False
            changed = True
        # a miss while both feet are down (the waist swaying between wide feet): the
        # STEP that landed last before it set that stance width; it gives way
        # (a miss of a few millimetres with a leg stretched is the waist a little too
        # high there: lower_waist below bends the knees instead of narrowing the stance)
        # A foot the leg cannot bring close enough (too_far < 0: the knee folded, or
        # G1's ankle roll at its band tilting a stance foot whose hip the quasi-static
        # balance of a slow tempo put far to its side) is not the stance's width: the
        # waist rises there (lower_waist below). Shrinking the STEP that landed last
        # did not move that foot (the sample at 0.5 on G1: ten shrinks, the 5 mm miss
        # left).
        last = {}
        stretched = ((ins.resid.max(axis=1) <= STANCE_LOWER_MAX_MISS_M)
                     & (plan.ik.too_far.max(axis=1) > 0))
        missed = ins.resid > REACH_TOL_M
        too_close = ((missed & (plan.ik.too_far < 0)).any(axis=1)
                     & ~(missed & (plan.ik.too_far > 0)).any(axis=1))
        for f in np.flatnonzero(reach & ~stretched & ~too_close):
            t = f / rate
            done = [j for j in spans if plan.steps[j].tf <= t + 1e-9]
            if done:
                last.setdefault(max(done, key=lambda j: plan.steps[j].tf), []).append(f)
        for j, frames in last.items():
            sp = plan.steps[j]
            _shrink_for_reach(plan, sp, float(ins.resid[frames].max()),
                              "stance too wide for the balancing waist")
            reach[frames] = False
            changed = True
    if reach.any():
        plan.lower_waist(reach, ins.resid.max(axis=1), plan.ik.too_far)
        changed = True
    rest = ins.speed_frames & ~covered
    if rest.any():
        for sq in plan.squats:
            if sq.removed:
                continue
            a, b = int(np.floor(sq.start_s * rate)), int(np.ceil(sq.end_s * rate)) + 1
            if not rest[a:b].any():
                continue
            e = max(float(leg_ratio[a:b][rest[a:b]].max()), 1.0)
            factor = float(np.clip(0.95 / e, 0.6, 0.9))
            what, by = middle.reduce(sq, factor, plan.warp.duration_out, plan.squats)
            plan.mods.append({"task": sq.label, "phase": "middle", "what": what,
                              "by": round(by, 4), "E": round(e, 4)})
            rest[a:b] = False
            changed = True
    # Self-collision of the legs: the minimal swing-foot translation (QP)
    if ins.collision_frames.any():
        changed |= collision_mod.resolve(plan, ins, feet)
    return changed


# ------------------------------------------------------------------ the loop


def _swing_floor(sp) -> float:
    """The shortest duration a STEP may be given by Phase 3a's re-timing of others
    (beyond the thesis, whose donors go down to their own speed bound): a minimum-jerk
    swing over stride d in T peaks at 5.77 d / T^2, and a swing leg accelerated that
    hard throws the ZMP off the sole (a walk's 0.8 s STEP squeezed to 0.13 s, 0.57 m,
    swung TALOS's ZMP 16 cm out), so T >= sqrt(5.77 d / SWING_ACCEL_MAX)."""
    d = sp.alpha * _stride(sp)
    return float(np.sqrt(5.77 * d / SWING_ACCEL_MAX))


def _shrink_for_reach(plan, sp, miss: float, why: str) -> None:
    """Phase 3b for a foot the legs miss by ``miss`` metres: shrink the STEP's stride in
    proportion to the miss (removed below the stride floor), and record it."""
    a_fac = float(np.clip(1.0 - 2.0 * miss / max(_stride(sp), 1e-3), 0.6, 0.92))
    sp.alpha *= a_fac
    if sp.alpha < defaults.STRIDE_FLOOR:
        sp.removed = True
    plan.mods.append({"task": sp.step.label, "phase": "3b",
                      "what": f"step removed ({why})" if sp.removed else f"stride ({why})",
                      "by": round(a_fac, 4), "total": round(sp.alpha, 4),
                      "miss_m": round(miss, 4)})


def _check_cancel(progress, cancel, done, total):
    if cancel is not None and (cancel.is_set() if hasattr(cancel, "is_set") else cancel()):
        raise Cancelled("temporal scaling cancelled")
    if progress is not None and progress(done, total) is False:
        raise Cancelled("temporal scaling cancelled")


def scale(choreography, robot, tempo, method: str = "styles", progress=None,
          cancel=None) -> ScalingResult:
    """The choreography at ``tempo`` (a float s, or [(first_keypose_index, s), ...])
    on ``robot``. ``progress(done, total)`` returning False, or ``cancel()`` /
    ``cancel.is_set()`` true, cancels (stylemotion.errors.Cancelled)."""
    started = time.perf_counter()
    if choreography.robot != robot.name:
        raise StylemotionError(f"the choreography was built for robot {choreography.robot}, "
                               f"not {robot.name}")
    if method not in ("styles", "proportional"):
        raise StylemotionError(f"unknown scaling method '{method}' (styles or proportional)")
    warp = TimeWarp.build(choreography.keyposes_s, choreography.duration_s, tempo)
    if method == "proportional":
        return _proportional(choreography, robot, warp, tempo, started)
    plan = _Plan(choreography, robot, warp)
    plan.cancel = cancel       # heard by the retries' passes too (_balanced_pass)
    cap = defaults.INSPECTOR_ITERATIONS
    zmp_on = False
    waist = None
    zmp_history = []
    iterations = 0
    # The loop's budget: a choreographer waits seconds, not minutes. When it runs out
    # the loop ends with what it has; the final guard and the report then say honestly
    # what is left (faults are listed, never hidden).
    budget = LOOP_BUDGET_PASSES
    stopped = None
    ins = None
    zmp_delta = None
    last_pass = False
    for iteration in range(cap):
        if (iteration and ins is not None and not last_pass and iteration >= budget):
            stopped = (f"budget of {budget} refinement passes used up"
                       + ("" if ins.clean else " with faults left"))
            if zmp_history:
                break
            zmp_on, last_pass = True, True    # the ZMP filter still runs, once
        iterations = iteration + 1
        _check_cancel(progress, cancel, iteration, cap)
        feet = plan.feet()
        plan.zmp_on = zmp_on
        if zmp_on:
            waist, zmp_history, zmp_delta = _balanced_waist(plan, feet, zmp_delta)
        else:
            waist = plan.initial_waist(feet)
        base_pos, base_rot, q, resid = plan.solve(feet, waist)
        ins = _inspect(plan, base_pos, base_rot, q, resid, feet)
        if log.isEnabledFor(logging.DEBUG):
            log.debug("pass %d (ZMP filter %s): speed faults in %d frames, feet missed in %d, "
                      "legs colliding in %d; leg speed ratio %.3f, worst miss %.4f m",
                      iteration, "on" if zmp_on else "off", ins.speed_frames.sum(),
                      ins.reach_frames.sum(), ins.collision_frames.sum(),
                      ins.ratio[:, plan.leg_cols].max(), resid.max())
        if last_pass:
            break
        if ins.clean:
            if zmp_on:
                break
            zmp_on = True          # faults gone: now the ZMP filter, then inspect again
            continue
        if not _refine(plan, ins, feet, iteration):
            if zmp_on:
                stopped = f"nothing left to refine after {iterations} iterations"
                break
            # faults left that nothing refines (an arm too fast, a held STAND): the
            # balance still applies, and what it moves is inspected and refined again
            zmp_on = True
    else:
        if not (ins.clean and zmp_on):
            stopped = f"iteration cap {cap} reached with faults left"
    candidates = [_Candidate(feet, base_pos, base_rot, q, ins, zmp_history,
                             reach_lowering_m=getattr(plan, "reach_lowering_m", 0.0),
                             steps=_step_state(plan))]
    if zmp_history:
        c = candidates[0]
        planned = _zmp_faults(plan, c.feet, c.base_pos, c.base_rot, c.q)
        if planned.any():    # a retry is kept only for a better ZMP (_finish_best)
            candidates += _zmp_retries(plan, c, zmp_delta, planned)
            candidates += _roll_retries(plan, c, zmp_delta)
        # from the loop's result and from the last ZMP or roll retry (its cart-feasible
        # waist or levelled pelvis kept): what that retry bought the ZMP stays
        for start in [c] + candidates[1:][-1:]:
            candidates += _floor_retries(plan, start, zmp_delta)
    return _finish_best(plan, candidates, tempo, started, iterations, stopped,
                        retry_collisions=bool(zmp_history))


class _Candidate(NamedTuple):
    """A finished pass of the loop: what _finish needs, and for a ZMP retry its
    cart-feasible frames and the modifications its pass made."""
    feet: object
    base_pos: np.ndarray
    base_rot: np.ndarray
    q: np.ndarray
    ins: _Inspection
    history: list
    mask: np.ndarray | None = None
    mods: tuple | list = ()
    reach_lowering_m: float = 0.0   # the waist lowered under the legs' reach (base_height)
    roll: np.ndarray | None = None  # a roll retry's pelvis roll scale (_Plan.ease_roll)
    steps: tuple = ()               # the STEP plans its feet were built from (_step_state)


def _finish_best(plan, candidates, tempo, started, iterations, stopped,
                 retry_collisions: bool = False):
    """The loop's result finished (see _finish), with the modifications that close the
    loop (the waist lowered for reach, an early stop); with ZMP retries (_zmp_retries),
    each one finished too and the best report kept: a retry wins if its exported motion's
    ZMP is better in one figure and worse in none (frames without a ZMP, the worst
    distance outside the polygon, the frames outside) or, the ZMP no worse, its lowest
    sole is higher (a floor retry, _floor_retries), its legs come no
    closer than the loop's result's (or the clearance), no foot misses its plan by
    more than the loop's result's worst miss or ZMP_RETRY_REACH_M (both within
    RETRY_SLACK_M, and legs never into each other that were not), no sole goes deeper
    under the floor than the best so far's or the floor bound (within RETRY_SLACK_M),
    and it has no more angle or speed faults. (A foot a few millimetres off its plan is
    a far smaller fault than a robot whose ZMP leaves its feet.) If the best has its
    legs into each other, one more candidate with them moved apart (_collision_retry,
    with ``retry_collisions``) wins on the same terms if it clears them and costs the
    ZMP no more than RETRY_SLACK_M."""
    mods = list(plan.mods)
    best = None
    first = None

    def finished(c):
        plan.mods = mods + list(c.mods)
        if c.reach_lowering_m > 1e-3:
            plan.mods.append({"task": "waist", "phase": "middle",
                              "what": "waist kept within the legs' reach over the feet",
                              "by": round(c.reach_lowering_m, 4)})
        if stopped is not None:
            plan.mods.append({"task": "fault inspector loop", "phase": "loop",
                              "what": "stopped early", "by": iterations, "reason": stopped})
        if c.mask is not None:
            on = np.flatnonzero(c.mask)
            plan.mods.append({"task": "waist", "phase": "middle",
                              "what": "made cart-table feasible around ZMP faults the "
                                      "filter left", "by": round(len(on) / plan.rate, 3),
                              "frames": [int(on[0]), int(on[-1])]})
        return _finish(plan, c.feet, c.base_pos, c.base_rot, c.q, c.ins, tempo, started,
                       iterations, c.history)

    def better(figures) -> bool:
        zmp, held = figures["zmp"], best[0]["zmp"]
        legs_floor = min(first["legs"], defaults.LEG_CLEARANCE_M) - RETRY_SLACK_M
        if first["legs"] >= 0.0:
            legs_floor = max(legs_floor, 0.0)     # never into a collision
        higher = figures["floor"] > best[0]["floor"] + RETRY_SLACK_M
        # legs into each other cleared (_collision_retry), the ZMP within the slack
        cleared = (best[0]["legs"] < 0.0 <= figures["legs"] and zmp[0] <= held[0]
                   and zmp[1] <= held[1] + RETRY_SLACK_M)
        return ((cleared or (all(a <= b for a, b in zip(zmp, held)) and (zmp != held or higher)))
                and figures["legs"] >= (0.0 if cleared else legs_floor)
                and figures["reach"] <= max(first["reach"], ZMP_RETRY_REACH_M) + RETRY_SLACK_M
                and figures["floor"] >= (min(best[0]["floor"], -defaults.FLOOR_TOLERANCE_M)
                                         - RETRY_SLACK_M)
                and figures["bounds"] <= first["bounds"])

    for c in candidates:
        result = finished(c)
        figures = _fault_figures(result.report)
        if best is None:
            first = figures
            best = (figures, result, plan.mods, c)
        elif better(figures):
            best = (figures, result, plan.mods, c)
    if retry_collisions and best[0]["legs"] < 0.0:
        for c in _collision_retry(plan, best[3]):
            result = finished(c)
            figures = _fault_figures(result.report)
            if better(figures):
                best = (figures, result, plan.mods, c)
    if retry_collisions and (best[0]["zmp"][0] or best[0]["zmp"][1] > 0.0):
        for c in _kink_retry(plan, best[3]):
            result = finished(c)
            figures = _fault_figures(result.report)
            if better(figures):
                best = (figures, result, plan.mods, c)
    plan.mods = best[2]
    result = best[1]
    result.report.update(torque_report(plan.robot, result.motion))
    result.report["compute_s"] = round(time.perf_counter() - started, 4)
    return result


def torque_report(robot, motion) -> dict:
    """The planned torques of the joints above the legs (effort.planned_torques: exact
    there, whatever the floor's forces) against each URDF effort limit. A figure, not a
    bound the planner holds (beyond the thesis' angle and speed bounds; the upper body's
    gravity torque is one, temporal.effort): TALOS's shoulders (22.3 N m) are asked for
    more on fast arm swings. The legs' torques depend on how the feet share the load,
    which the physics check (stylemotion.sim) models."""
    cols = [c for c in effort.contact_free_columns(robot)
            if robot.model.effortLimit[6 + c] > 0]
    if not cols or motion.n_frames < 3:
        return {}
    tau = effort.planned_torques(robot, motion, cols)
    ratio = np.abs(tau) / np.asarray(robot.model.effortLimit[6:], float)[cols]
    over = []
    for j in np.argsort(-ratio.max(axis=0)):
        frames = np.flatnonzero(ratio[:, j] > 1.0)
        if len(frames):
            over.append({"joint": robot.joint_names[cols[j]],
                         "ratio": round(float(ratio[:, j].max()), 4),
                         "frames": int(len(frames)),
                         "start_s": round(frames[0] / motion.rate_hz, 4),
                         "end_s": round(frames[-1] / motion.rate_hz, 4)})
    return {"max_upper_torque_ratio": round(float(ratio.max()), 4),
            "upper_torque_over_limit": over}


def _fault_figures(report) -> dict:
    """What _finish_best compares: the ZMP's frames without a ZMP where a foot is
    down, its worst distance outside the polygon and its frames outside, the closest
    leg capsules, the worst foot miss, the lowest sole corner, the number of angle and
    speed faults."""
    faults = [f for f in report["faults"] if not f["fixed"]]
    zmp = [f for f in faults if f["kind"] == "zmp"]

    def frames(fs):
        return sum(f["end_frame"] - f["start_frame"] + 1 for f in fs)
    no_zmp = [f for f in zmp if f["subject"] == "floor force"]
    outside = [f for f in zmp if f["subject"] != "floor force"]
    worst = max([float(f["value"]) for f in outside] + [0.0])
    return {"zmp": (frames(no_zmp), worst, frames(outside)),
            "legs": float(report["min_leg_distance_m"]),
            # (every miss, held or not: what the loop's candidates are compared on)
            "reach": max([float(f["value"]) for f in report["faults"]
                          if f["kind"] == "reach"] + [0.0]),
            "floor": float(report.get("lowest_sole_point_m", 0.0)),
            "bounds": sum(f["kind"] in ("angle", "speed") for f in faults)}


def _balanced_waist(plan, feet, zmp_delta):
    """The horizontal waist of a pass with the ZMP filter on: Algorithm 3.1 (the
    plan's initial waist), then Nishiwaki's compensation. Returns (waist, RMS history,
    the correction to warm-start the next pass with)."""
    robot = plan.robot
    waist0 = plan.initial_waist(feet)
    # warm start: the previous pass's correction carried onto the new Algorithm 3.1
    # waist; the refinement since then was local, so it is most of the answer (fewer
    # IK + ZMP passes)
    waist, history = middle.compensate(
        waist0, plan.zmp_of_factory(feet), _desired(plan, feet), _com_height(plan),
        1.0 / plan.rate,
        warm=None if zmp_delta is None or not ZMP_WARM_START else waist0 + zmp_delta)
    delta = waist - waist0
    if robot.config.get("temporal", {}).get("ease_for_reach", robot.name == "g1"):
        waist = _keep_reach(plan, feet, waist0, waist)
    return waist, history, delta


def _zmp_faults(plan, feet, base_pos, base_rot, q) -> np.ndarray:
    """(F,) frames with a foot down whose planned whole-body ZMP is more than the ZMP
    bound outside the support polygon, or has none (the floor would have to pull)."""
    R, p, _ = plan.kin.joint_poses_cl(base_pos, base_rot, q)
    zmp = plan.kin.zmp_cl(R, p, 1.0 / plan.rate)
    finite = np.isfinite(zmp).all(axis=1)
    margins = support_margins(np.where(finite[:, None], zmp, 0.0), feet, plan.robot)
    return feet.contact.any(axis=1) & (~finite | (margins < -balance.ZmpLimit().tolerance_m))


def _balanced_pass(plan, zmp_delta, mask=None) -> _Candidate:
    """One pass of a retry: the feet rebuilt, the balanced waist, the legs, inspected;
    the candidate carries plan.mods as the pass left them. The retries run after the
    loop's last check, seconds on a long dance: a cancel is heard before each pass."""
    _check_cancel(None, getattr(plan, "cancel", None), 0, 1)
    feet = plan.feet()
    waist, history, _ = _balanced_waist(plan, feet, zmp_delta)
    base_pos, base_rot, q, resid = plan.solve(feet, waist)
    return _Candidate(feet, base_pos, base_rot, q,
                      _inspect(plan, base_pos, base_rot, q, resid, feet),
                      history, mask, plan.mods, getattr(plan, "reach_lowering_m", 0.0),
                      steps=_step_state(plan))


def _zmp_retries(plan, result: _Candidate, zmp_delta, planned) -> list[_Candidate]:
    """ZMP faults the filter left (beyond the thesis, whose filter is the last word):
    where Algorithm 3.1's waist asks for more acceleration than the balance can give
    (steps at a walk's pace: 30 m/s^2 and more), up to ZMP_RETRIES more passes with the
    initial waist made cart-table feasible around the faults
    (balance.cart_feasible_waist), the region growing with each pass. Returns the
    passes as candidates for _finish_best (none when the loop's planned ZMP faults,
    ``planned`` (F,) from _zmp_faults, are all ones the waist cannot fix); plan.mods
    is left as it was."""
    reach = int(round(ZMP_RETRY_REACH_S * plan.rate))

    def retry_frames(c: _Candidate, faults=None) -> np.ndarray:
        # a ZMP fault near a foot the legs miss is the miss's (the rebuilt body is not
        # the planned one there), not the waist's: the balance cannot fix it
        missed = _near(c.ins.reach_frames, reach)
        if faults is None:
            faults = _zmp_faults(plan, c.feet, c.base_pos, c.base_rot, c.q)
        return faults & ~missed

    bad = retry_frames(result, planned)
    out = []
    mask = np.zeros(len(plan.times), bool)
    mods = plan.mods
    for _ in range(ZMP_RETRIES):
        grown = mask | _near(bad, reach)
        if grown.sum() == mask.sum():
            break    # no fault, or only where the last pass already made the waist feasible
        mask = grown
        plan.cart_mask = mask.copy()
        plan.mods = []
        trial = _balanced_pass(plan, zmp_delta, mask.copy())
        out.append(trial)
        bad = retry_frames(trial)
    plan.cart_mask = None
    plan.mods = mods
    return out


def _roll_retries(plan, result: _Candidate, zmp_delta) -> list[_Candidate]:
    """Feet the legs miss because a hip roll sits at its band where the performer's
    pelvis rolls against it (G1's hip roll may adduct only 10 degrees inside its band;
    a human pelvis drops on the swing side): up to ROLL_RETRIES more passes with the
    pelvis levelled there (_Plan.ease_roll), the balance recomputed. Candidates for
    _finish_best, kept only if better (levelling inside the loop helped some walks and
    sent others' refinement elsewhere: it is judged on the finished motion, as the ZMP
    retries are). plan.mods and the pelvis roll are left as they were."""
    out = []
    if float(result.ins.resid.max()) > ROLL_RETRY_MAX_MISS_M:
        return out    # floor work the legs cannot follow (the Bandai dance's 0.96 m)
    mods = plan.mods
    c = result
    for _ in range(ROLL_RETRIES):
        plan.mods = list(c.mods) if c is not result else []
        if not plan.ease_roll(c.ins.reach_frames, c.ins.resid, c.q).any():
            break
        c = _balanced_pass(plan, zmp_delta)._replace(roll=plan.roll_scale.copy())
        out.append(c)
    plan.roll_scale = np.ones(len(plan.times))
    plan.mods = mods
    return out


def _floor_retries(plan, result: _Candidate, zmp_delta) -> list[_Candidate]:
    """A stance foot the legs push under the floor (the leg cannot fold enough or reach
    where the balancing waist left it: G1's trailing foot in a walk, its ankle pitch at
    the band, 8.5 cm down): up to FLOOR_RETRIES more passes with the waist raised there
    (_Plan.lower_waist) and the STEP then under way (or the one that landed last)
    shrunk (_shrink_for_reach), the balance recomputed: the loop refines under
    Algorithm 3.1's waist, and these misses appear under the balanced one, in its last
    pass. Candidates for _finish_best (kept only if no figure gets worse and the floor
    or the ZMP gets better); plan.mods, the waist dips and the STEP plans are left as
    they were."""
    out = []
    saved = (plan.mods, plan.dip.copy(), _step_state(plan))
    kin, rate = plan.kin, plan.rate
    n = len(plan.times)
    c = result
    plan.cart_mask = None if result.mask is None else result.mask.copy()
    if result.roll is not None:
        plan.roll_scale = result.roll.copy()
    for _ in range(FLOOR_RETRIES):
        low = _exported_soles(kin, plan.robot, RobotMotion(
            rate_hz=rate, base_pos=c.base_pos, base_quat=matrix_to_quat(c.base_rot),
            joint_names=plan.robot.joint_names, q=c.q), c.feet.contact).lowest
        deep = (low < -defaults.FLOOR_TOLERANCE_M) & c.feet.contact
        if not deep.any():
            break
        plan.mods = list(c.mods)
        depth = np.where(deep, -low, 0.0).max(axis=1)
        frames = deep.any(axis=1)
        plan.lower_waist(frames, depth, np.where(deep, -1.0, 0.0))
        shrunk = set()
        for f in np.flatnonzero(frames):
            t = f / rate
            live = [j for j, sp in enumerate(plan.steps)
                    if not sp.removed and sp.t0 - 1e-9 <= t <= sp.tf + 1e-9]
            done = [j for j, sp in enumerate(plan.steps) if not sp.removed and sp.tf <= t]
            j = live[0] if live else (max(done, key=lambda j: plan.steps[j].tf)
                                      if done else None)
            if j is not None and j not in shrunk:
                shrunk.add(j)
                a, b = max(int(np.floor(plan.steps[j].t0 * rate)), 0), min(
                    int(np.ceil(plan.steps[j].tf * rate)) + 1, n)
                _shrink_for_reach(plan, plan.steps[j], float(depth[a:b].max(initial=0.0)),
                                  "a stance foot pushed under the floor")
        c = _balanced_pass(plan, zmp_delta,
                           None if plan.cart_mask is None else plan.cart_mask.copy())
        out.append(c)
    plan.mods, plan.dip, plan.cart_mask = saved[0], saved[1], None
    plan.roll_scale = np.ones(len(plan.times))
    _set_step_state(plan, saved[2])
    return out


def _step_state(plan) -> tuple:
    """The STEP plans' refinable parameters (stride scale, removal, landing target,
    middle-point shift), as a candidate's feet were built from them."""
    return tuple((sp.alpha, sp.removed, sp.target.copy(), sp.mid_shift.copy())
                 for sp in plan.steps)


def _set_step_state(plan, state: tuple) -> None:
    for sp, (alpha, removed, target, mid_shift) in zip(plan.steps, state):
        sp.alpha, sp.removed, sp.target, sp.mid_shift = (alpha, removed, target.copy(),
                                                         mid_shift.copy())


def _collision_retry(plan, result: _Candidate) -> list[_Candidate]:
    """Legs into each other in the best candidate (the balanced waist brings them: a
    pass that used up the loop's budget finds collisions it can no longer refine, the
    Bandai dance's thighs 0.1 mm into each other at a lift-off): the minimal swing-foot
    translation (collision.resolve, measured under this candidate's waist, from the STEP
    plans its feet were built from) applied, and only the frames whose foot plan it
    moved solved again, the base kept: a candidate for _finish_best (kept if it clears
    the legs and costs the ZMP no more than RETRY_SLACK_M). A whole pass again would
    change the dance everywhere (the loop is that sensitive) and bring collisions of its
    own. plan.mods and the STEP plans are left as they were."""
    if result.ins.distances.size == 0 or result.ins.distances.min() >= 0.0:
        return []
    saved = (plan.mods, _step_state(plan))
    plan.mods = list(result.mods)
    out = []
    try:
        if result.steps:
            _set_step_state(plan, result.steps)
        before = plan.feet()
        if any((before.pos[s] != result.feet.pos[s]).any() for s in ("left", "right")):
            return out      # not the plans this candidate was built from: left alone
        if not collision_mod.resolve(plan, result.ins, result.feet,
                                     waist=result.base_pos[:, :2]):
            return out
        feet = plan.feet()
        moved = np.zeros(len(plan.times), bool)
        for side in ("left", "right"):
            moved |= (feet.pos[side] != before.pos[side]).any(axis=1)
            moved |= (feet.rot(side) != before.rot(side)).any(axis=(1, 2))
        idx = np.flatnonzero(moved)
        if not len(idx):
            return out
        bp, br = result.base_pos[idx], result.base_rot[idx]
        pos = {s: feet.pos[s][idx] for s in ("left", "right")}
        rot = {s: feet.rot(s)[idx] for s in ("left", "right")}
        qi, ri = plan.ik.solve(bp, br, pos, rot, result.q[idx], iterations=20)
        qi, ri = plan._relax_swing(feet, bp, br, pos, rot, feet.contact[idx], qi, ri)
        q, resid = result.q.copy(), result.ins.resid.copy()
        q[idx], resid[idx] = qi, ri
        out.append(result._replace(
            feet=feet, q=q, mods=plan.mods, steps=_step_state(plan),
            ins=_inspect(plan, result.base_pos, result.base_rot, q, resid, feet)))
        return out
    finally:
        plan.mods = saved[0]
        _set_step_state(plan, saved[1])


def _kink_retry(plan, result: _Candidate) -> list[_Candidate]:
    """ZMP faults left in the best candidate: where a leg misses its foot (within
    KINK_NEAR_S), its joints smoothed in time wherever they accelerate beyond
    one of KINK_ACCELS (upper.limit_acceleration; the base, the upper body and the legs
    elsewhere kept). A missed foot is not where its plan puts it in any case; a smooth
    miss is one the floor can carry, a jump between two solutions is not (a frame's
    acceleration spike is a ZMP spike). The smoothing is blended in around each run
    of ZMP faults it reaches (KINK_WINDOW_S either side), the threshold that does best
    there kept, and only if it brings the exported motion's ZMP closer to the soles
    (its worst frame, and no more frames outside the bound) with the feet no further
    off their plans nor lower under the floor (within KINK_MISS_SLACK_M and
    KINK_FLOOR_SLACK_M); the ZMP at a frame depends on its neighbours only, so each run
    is judged on its own. The result is a candidate for _finish_best."""
    near = int(round(KINK_NEAR_S * plan.rate))
    missed = result.ins.resid > REACH_TOL_M
    if not missed.any():
        return []
    smooths = []
    for accel in KINK_ACCELS:
        amax = np.full(result.q.shape, np.inf)
        for s, side in enumerate(("left", "right")):
            amax[np.ix_(_near(missed[:, s], near), plan.ik.legs[side][1])] = accel
        smooths.append(upper.limit_acceleration(result.q, amax, plan.rate)[0])
    moved = np.any([np.abs(s - result.q).max(axis=1) > 1e-6 for s in smooths], axis=0)
    if not moved.any():
        return []
    n = len(result.q)
    margins, _ = _exported_margins(plan, result.feet, result.base_pos, result.base_rot,
                                   result.q)
    tol = balance.ZmpLimit().tolerance_m
    under = -defaults.FLOOR_TOLERANCE_M
    half = int(round(KINK_WINDOW_S * plan.rate))
    q, resid = result.q.copy(), result.ins.resid.copy()
    kept = np.zeros(n, bool)
    worst_miss = float(resid.max()) + RETRY_SLACK_M
    for a, b in balance._runs(_near((margins < -tol) & moved, half)):
        # full weight on the faults' frames, eased to none over the window's ends
        u = np.arange(a, b, dtype=float)
        ramp = np.clip(np.minimum(u - a + 1, b - u) / half, 0.0, 1.0)
        w = (ramp * ramp * (3 - 2 * ramp))[:, None]
        rows = slice(max(a - 3, 0), min(b + 3, n))
        inner = slice(a - rows.start, b - rows.start)
        m0, low0 = _exported_margins(plan, result.feet, result.base_pos, result.base_rot,
                                     q[rows], rows)
        m0, low0 = m0[inner], low0[inner]
        best = None
        for smooth in smooths:
            trial = q[a:b] + w * (smooth[a:b] - q[a:b])
            q_try = q[rows].copy()
            q_try[inner] = trial
            m1, low1 = _exported_margins(plan, result.feet, result.base_pos,
                                         result.base_rot, q_try, rows)
            m1, low1 = m1[inner], low1[inner]
            if not (m1.min() > m0.min() and (m1 < -tol).sum() <= (m0 < -tol).sum()):
                continue
            if best is not None and m1.min() <= best[0]:
                continue
            # no sole newly under the floor; one already under it at most
            # KINK_FLOOR_SLACK_M deeper (the ZMP has come back into the feet)
            if (((low1 < under - RETRY_SLACK_M) & (low0 >= under)).any()
                    or low1.min() < min(float(low0.min()), under) - KINK_FLOOR_SLACK_M):
                continue
            too_far = plan.ik.too_far
            try:
                # the feet where the smoothed legs put them (no iteration: the misses at q)
                _, r1 = plan.ik.solve(
                    result.base_pos[a:b], result.base_rot[a:b],
                    {s: result.feet.pos[s][a:b] for s in ("left", "right")},
                    {s: result.feet.rot(s)[a:b] for s in ("left", "right")}, trial,
                    iterations=0)
            finally:
                plan.ik.too_far = too_far
            # a foot that misses its plan there may miss it by up to KINK_MISS_SLACK_M
            # more, never by more than the worst miss of the whole motion
            if r1.max() > min(resid[a:b].max() + KINK_MISS_SLACK_M, worst_miss):
                continue
            best = (float(m1.min()), trial, r1)
        if best is not None:
            q[a:b], resid[a:b], kept[a:b] = best[1], best[2], True
    if not kept.any():
        return []
    mods = list(result.mods)
    on = np.flatnonzero(kept)
    for k in np.flatnonzero(np.abs(q - result.q).max(axis=0) > 1e-4):
        mods.append({"task": f"joint {plan.robot.joint_names[k]}", "phase": "lower",
                     "what": "smoothed where the leg misses its foot and accelerates "
                             f"beyond {min(KINK_ACCELS):g}-{max(KINK_ACCELS):g} rad/s^2 "
                             "(ZMP spikes)",
                     "by": round(float(np.abs(q[:, k] - result.q[:, k]).max()), 4),
                     "frames": [int(on[0]), int(on[-1])]})
    return [result._replace(q=q, mods=mods, ins=_inspect(plan, result.base_pos,
                                                           result.base_rot, q, resid,
                                                           result.feet))]


def _exported_margins(plan, feet, base_pos, base_rot, q, rows: slice = slice(None)
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Over the frames ``rows`` (q holds only those): the ZMP's margin inside the
    support polygon of the soles where this motion puts them, as _report measures it
    (-inf where a foot is down and the floor would have to pull, +inf where no foot is
    down), and the lowest sole corner."""
    motion = RobotMotion(rate_hz=plan.rate, base_pos=base_pos[rows],
                         base_quat=matrix_to_quat(base_rot[rows]),
                         joint_names=plan.robot.joint_names, q=q)
    zmp = balance.zmp_from_motion(motion, plan.robot)
    finite = np.isfinite(zmp).all(axis=1)
    contact = feet.contact[rows]
    soles = _exported_soles(plan.kin, plan.robot, motion, contact)
    margins = support_margins(np.where(finite[:, None], zmp, 0.0), soles, plan.robot,
                              hull_inside=True)
    margins = np.where(contact.any(axis=1), np.where(finite, margins, -np.inf), np.inf)
    return margins, soles.lowest.min(axis=1)


def _near(frames: np.ndarray, half: int) -> np.ndarray:
    """(F,) bool: the frames within ``half`` frames of one of ``frames``. (A dilation:
    np.convolve's "same" returned the kernel's length on a window shorter than it, and
    a 4x window plan of 64 frames met a 73-frame kernel.)"""
    return maximum_filter1d(frames.astype(np.uint8), 2 * half + 1, mode="constant") > 0


def _keep_reach(plan, feet, waist0, waist, passes: int = 4):
    """Where the compensated waist takes a foot out of the legs' reach (an ankle at its
    band), pull the waist back toward Algorithm 3.1's (reachable) one there, smoothly;
    the ZMP margin pays, and the final report measures it."""
    lam = np.ones(len(waist))
    half = int(round(0.2 * plan.rate))
    for _ in range(passes):
        w = waist0 + lam[:, None] * (waist - waist0)
        _, _, _, resid = plan.solve(feet, w)
        bad = resid.max(axis=1) > REACH_TOL_M * 0.5
        if not bad.any():
            return w
        target = np.where(_near(bad, half), 0.5 * lam, lam)
        kernel = np.hanning(2 * half + 1)
        kernel /= kernel.sum()
        lam = np.minimum(lam, np.convolve(np.pad(target, half, mode="edge"), kernel,
                                          mode="valid"))
        plan.mods.append({"task": "waist", "phase": "middle",
                          "what": "ZMP compensation eased to keep the feet in reach",
                          "by": round(float(lam.min()), 4)})
    return waist0 + lam[:, None] * (waist - waist0)


def _desired(plan, feet):
    """Desired ZMP: balance.desired_zmp over the sole centres; with the robot.toml
    option [temporal] zmp_inner_point = true (experimental, for G1) over, per foot, the
    point of its sole nearest
    the feet's midpoint, ``[temporal] zmp_plan_margin_m`` (default
    defaults.ZMP_PLAN_MARGIN_M, at most 40 % of the sole) inside its edge: as safe as the
    sole centre for balance, and the waist sways less (robots with a narrow ankle-roll
    band, G1, cannot carry the waist over a sole's centre)."""
    robot = plan.robot
    if not robot.config.get("temporal", {}).get("zmp_inner_point", False):
        c = middle.sole_centres(feet, robot)
        return balance.desired_zmp(plan.times, c["left"], c["right"], feet.swing)
    sole = robot.sole
    margin = float(robot.config.get("temporal", {}).get("zmp_plan_margin_m",
                                                        defaults.ZMP_PLAN_MARGIN_M))
    mid = 0.5 * (feet.pos["left"][:, :2] + feet.pos["right"][:, :2])
    pts = {}
    for side in ("left", "right"):
        c, s = np.cos(feet.yaw[side]), np.sin(feet.yaw[side])
        d = mid - feet.pos[side][:, :2]
        lx, ly = c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]
        mx = min(margin, 0.4 * (sole["x_max"] - sole["x_min"]))
        my = min(margin, 0.4 * (sole["y_max"] - sole["y_min"]))
        lx = np.clip(lx, sole["x_min"] + mx, sole["x_max"] - mx)
        ly = np.clip(ly, sole["y_min"] + my, sole["y_max"] - my)
        pts[side] = feet.pos[side][:, :2] + np.column_stack([c * lx - s * ly, s * lx + c * ly])
    return balance.desired_zmp(plan.times, pts["left"], pts["right"], feet.swing)


def _com_height(plan) -> float:
    m = plan.chor.source_motion
    R, p = plan.kin.joint_poses(m.base_pos[:1], plan.chor.base_rot[:1], m.q[:1])
    return float(plan.kin.com(R, p)[0, 2])


# ------------------------------------------------------------------ finishing


def _finish(plan, feet, base_pos, base_rot, q, ins, tempo, started, iterations, zmp_history):
    robot = plan.robot
    rate = plan.rate
    # The final guard: the speed bound holds in every frame, whatever the loop left.
    vdt = robot.safe_velocity / rate * (1 - 1e-4)
    over = np.abs(np.diff(q, axis=0)) > vdt
    if over.any():
        for k in np.flatnonzero(over.any(axis=0)):
            frames = np.flatnonzero(over[:, k])
            before = float((np.abs(np.diff(q[:, k])) / vdt[k]).max())
            q[:, k] = upper.rate_limit(q[:, k:k + 1], vdt[k:k + 1])[:, 0]
            plan.mods.append({"task": f"joint {robot.joint_names[k]}", "phase": "final",
                              "what": "time-local speed attenuation", "by": round(1 / before, 4),
                              "frames": [int(frames[0]), int(frames[-1])]})
    motion = RobotMotion(rate_hz=rate, base_pos=base_pos, base_quat=matrix_to_quat(base_rot),
                         joint_names=robot.joint_names, q=q)
    R, p, _ = plan.kin.joint_poses_cl(base_pos, base_rot, q)
    zmp_planned = plan.kin.zmp_cl(R, p, 1.0 / rate)
    motion.metadata["zmp"] = zmp_planned
    motion.metadata["contact"] = feet.contact.copy()
    motion.metadata["robot"] = robot.name
    report = _report(plan.chor, robot, motion, feet, plan.warp, tempo, "styles", plan.mods,
                     iterations, started, resid=ins.resid)
    report["zmp_filter_rms_m"] = [round(h, 5) for h in zmp_history]
    report["loop_stopped"] = next((m["reason"] for m in plan.mods
                                   if m.get("phase") == "loop"), None)
    return ScalingResult(motion=motion, report=report)


class _Soles(NamedTuple):
    """The feet as the exported motion places them, in support_margins' terms (pos,
    yaw, the planned contact), and each sole's lowest corner (F, 2) above the floor."""
    pos: dict
    yaw: dict
    contact: np.ndarray
    lowest: np.ndarray


def _exported_soles(kin, robot, motion, contact, poses=None) -> _Soles:
    """The soles where ``motion`` puts them (``poses``: faults.foot_poses of it, if
    already computed)."""
    from stylemotion.faults import foot_poses, lowest_sole_corner
    poses = foot_poses(kin, robot, motion) if poses is None else poses
    return _Soles({side: pf for side, (_, pf) in poses.items()},
                  {side: yaw_of(Rf) for side, (Rf, _) in poses.items()}, contact,
                  np.column_stack([lowest_sole_corner(robot, *poses[side])
                                   for side in ("left", "right")]))


def _sole_slides(robot, motion, poses) -> dict:
    """faults.sole_slides from the foot poses _report has computed."""
    from stylemotion.faults import sole_slide
    return {side: sole_slide(robot, Rf, pf, motion.rate_hz) for side, (Rf, pf) in poses.items()}


def _stance_z(feet, s: int, side: str) -> float | None:
    """The planned stance height of a foot (the median of its planned contacts), None
    for a foot never planned down; kept with the feet it was measured on."""
    key = ("stance_z", side)
    if key not in feet.derived:
        down = feet.contact[:, s]
        feet.derived[key] = float(np.median(feet.pos[side][down, 2])) if down.any() else None
    return feet.derived[key]


def _sliding(kin, robot, motion, feet, lowest) -> np.ndarray:
    """(F, 2) how fast each exported sole slides (m/s): its fastest corner's horizontal
    speed into or out of a frame where it touches the floor (``lowest`` (F, 2), lowest
    corner within ZMP_TOUCH_M) while the plan has it standing or already up in the air;
    0 elsewhere. (A plan's swing travels only once its sole is lower.TOUCHDOWN_CLEARANCE_M
    up; where a low one still skims the floor, the sole moves as planned: not a miss of
    the legs.)"""
    from stylemotion.faults import foot_poses
    out = np.zeros((motion.n_frames, 2))
    local = robot.sole_corners_local
    for s, (side, (Rf, pf)) in enumerate(foot_poses(kin, robot, motion).items()):
        corners = pf[:, None, :2] + np.einsum("fij,cj->fci", Rf, local)[..., :2]
        v = np.linalg.norm(np.diff(corners, axis=0), axis=2).max(axis=1) * motion.rate_hz
        speed = np.zeros(motion.n_frames)
        speed[1:] = v
        speed[:-1] = np.maximum(speed[:-1], v)
        down = feet.contact[:, s]
        stance_z = _stance_z(feet, s, side)
        up = ~down & (feet.pos[side][:, 2] - (stance_z or 0.0) >= ZMP_TOUCH_M)
        out[:, s] = np.where((lowest[:, s] <= ZMP_TOUCH_M) & (down | up), speed, 0.0)
    return out


def _report(chor, robot, motion, feet, warp, tempo, method, mods, iterations, started,
            resid=None) -> dict:
    zmp = balance.zmp_from_motion(motion, robot)
    motion.metadata["zmp_measured"] = zmp
    # No ZMP (NaN) where the floor carries (almost) no weight. In a flight (no foot in
    # contact) that is the motion, and the frame has no support polygon to check; with
    # a foot planned on the floor it is a fault (the waist falls faster than gravity:
    # the floor would have to pull), reported as such, not folded into the margin.
    finite = np.isfinite(zmp).all(axis=1)
    supported = feet.contact.any(axis=1)
    from stylemotion.faults import CollisionLimit, FloorLimit
    kin, _, caps = tools(robot)
    from stylemotion.faults import foot_poses
    poses = foot_poses(kin, robot, motion)
    soles = _exported_soles(kin, robot, motion, feet.contact, poses)
    # the support polygon of the soles where the exported motion puts them (a foot
    # that misses its plan moves its polygon), as any check of the CSV sees it
    margins = support_margins(np.where(finite[:, None], zmp, 0.0), soles, robot,
                              hull_inside=True)
    margins[~finite] = np.nan
    # No foot planned down, yet the floor carries the robot (a finite ZMP; in a true
    # flight the robot falls freely and has none): the ZMP is checked against the
    # soles the exported motion has on the floor (lowest corner within ZMP_TOUCH_M),
    # and with none there it is a fault. Such frames were once left out of the check:
    # a march's lift-offs fitted early planned both feet up for 0.2 s while the ZMP sat
    # 14 cm off the one sole on the floor, and the export passed.
    flight = finite & ~supported
    lifted = np.zeros(len(margins), bool)
    if flight.any():
        touching = soles.lowest <= ZMP_TOUCH_M
        on_floor = support_margins(np.where(finite[:, None], zmp, 0.0),
                                   soles._replace(contact=touching), robot, hull_inside=True)
        margins[flight] = on_floor[flight]
        lifted = flight & ~touching.any(axis=1)
        margins[lifted] = np.nan
    zlimit = balance.ZmpLimit()
    faults = (AngleLimit().find_faults(motion, robot) + SpeedLimit().find_faults(motion, robot)
              + zlimit.find_faults(motion, robot, margins=margins)
              + FloorLimit().find_faults(motion, robot, heights=soles.lowest))
    for a, b in balance._runs(~finite & supported):
        faults.append(Fault(kind="zmp", start_frame=int(a), end_frame=int(b - 1),
                            subject="floor force", value=0.0,
                            bound=balance.FLIGHT_FORCE_FRACTION, fixed=False,
                            note="no ZMP with a foot on the floor: the floor carries under "
                                 f"{balance.FLIGHT_FORCE_FRACTION:.0%} of the weight (the "
                                 "waist falls faster than gravity)"))
    for a, b in balance._runs(lifted):
        faults.append(Fault(kind="zmp", start_frame=int(a), end_frame=int(b - 1),
                            subject="no support", value=0.0, bound=0.0, fixed=False,
                            note="no foot on the floor while the floor carries the robot "
                                 "(a flight the motion does not make)"))
    checked = margins[np.isfinite(margins)]
    climit = CollisionLimit()
    R, p, _ = kin.joint_poses_cl(motion.base_pos, quat_to_matrix(motion.base_quat), motion.q,
                                 joints=caps.joints)
    d = caps.distances_cl(R, p)
    faults += climit.find_faults(motion, robot, distances=(d, caps.pairs))
    f, k = np.unravel_index(np.argmin(d), d.shape)
    qfull = robot.configuration(motion.base_pos[f], motion.base_quat[f], motion.q[f])
    min_dist = float(robot.capsule_distance(qfull, *caps.pairs[k]))
    if resid is not None:
        # every run of frames where a foot misses its planned pose, per foot, as the
        # other limits report theirs (not only the worst frame of the whole motion).
        # What a miss costs is judged on the exported soles: one that slides on the
        # floor faster than STANCE_SLIP_MPS (_sliding) is a fault; one that stands a
        # few millimetres off its plan, or misses in the air, is listed as held (the
        # ZMP and floor checks above use the soles where the motion puts them).
        slide = _sliding(kin, robot, motion, feet, soles.lowest)
        for s, side in enumerate(("left", "right")):
            for a, b in balance._runs(resid[:, s] > REACH_TOL_M):
                worst = float(resid[a:b, s].max())
                # (a sole the legs drag starts sliding before the miss reaches
                # REACH_TOL_M: G1's lift-offs at 0.8, 0.1 m/s two frames before)
                w = int(round(SLIDE_LEAD_S * motion.rate_hz))
                fast = float(slide[max(a - w, 0):b + w, s].max())
                held = fast <= STANCE_SLIP_MPS
                faults.append(Fault(
                    kind="reach", start_frame=int(a), end_frame=int(b - 1),
                    subject=f"{side} foot", value=worst, bound=REACH_TOL_M, fixed=held,
                    note=f"the {side} foot misses its planned pose by up to "
                         f"{100 * worst:.1f} cm (beyond the leg's reach inside its band)"
                         + (", without sliding on the floor" if held else
                            f", sliding on the floor at {fast:.2f} m/s")))
    # A foot planned standing whose exported sole, flat on the floor, moves faster than
    # STANCE_SLIP_MPS slides, however little the legs miss its pose (a G1 heel-toe
    # dance's stance sole at 0.16 m/s over four frames, each within 2 mm of its plan).
    # (A sole that skims the floor at a lift-off or a landing is in max_sole_slide_mps.)
    slides = _sole_slides(robot, motion, poses)
    for s, side in enumerate(("left", "right")):
        standing = feet.contact[:, s].copy()
        standing[1:] &= feet.contact[:-1, s]
        for a, b in balance._runs((slides[side] > STANCE_SLIP_MPS) & standing):
            worst = float(slides[side][a:b].max())
            faults.append(Fault(
                kind="slide", start_frame=int(a), end_frame=int(b - 1),
                subject=f"{side} foot", value=worst, bound=STANCE_SLIP_MPS, fixed=False,
                note=f"the {side} foot slides on the floor at up to {worst:.2f} m/s "
                     f"while it stands (its legs keep it within "
                     f"{100 * REACH_TOL_M:.1f} cm of its plan, not in place)"))
    motion.faults = sorted(faults, key=lambda x: (x.start_frame, x.kind, x.subject))
    return {
        "tempo": tempo if np.isscalar(tempo) else [list(map(float, e)) for e in tempo],
        "robot": robot.name,
        "method": method,
        "duration_s": round(motion.duration_s, 6),
        "keyposes_source_s": [round(float(t), 6) for t in warp.src[1:-1]],
        "keyposes_output_s": [round(float(t), 6) for t in warp.keyposes_out],
        "max_angle_ratio": round(AngleLimit().max_ratio(motion, robot), 6),
        "max_velocity_ratio": round(SpeedLimit().max_ratio(motion, robot), 6),
        "angle_bound": round(float(np.max((robot.safe_upper - robot.centre) / robot.half_range)), 6),
        "velocity_bound": round(float(np.max(robot.safe_velocity / robot.velocity_limit)), 6),
        # over the frames with support and a ZMP (flight frames have no polygon)
        "zmp_min_margin_m": round(float(checked.min()), 6) if len(checked) else float("nan"),
        "zmp_frames_without_zmp": int((~finite).sum()),
        "min_leg_distance_m": round(min_dist, 6),
        "lowest_sole_point_m": round(float(soles.lowest.min()), 6),
        # a sole with every corner within 5 mm of the floor stands, to a check of the
        # file alone: how fast the fastest such sole moves (issue 3's slip is 0.05 m/s)
        "max_sole_slide_mps": round(float(max(v.max() for v in slides.values())), 6),
        "modifications": mods,
        "faults": [x.to_dict(motion.rate_hz) for x in motion.faults],
        "compute_s": round(time.perf_counter() - started, 4),
        "iterations": iterations,
    }


def _proportional(chor, robot, warp, tempo, started) -> ScalingResult:
    """The baseline: the retargeted motion resampled at t*s, inspected, not refined."""
    m = chor.source_motion
    rate = m.rate_hz
    n = int(np.floor(warp.duration_out * rate + 1e-9)) + 1
    times = np.arange(n) / rate
    src = np.clip(warp.to_src(times), 0, m.times[-1])
    q = np.stack([np.interp(src, m.times, m.q[:, k]) for k in range(m.q.shape[1])], axis=1)
    base_pos = np.stack([np.interp(src, m.times, m.base_pos[:, k]) for k in range(3)], axis=1)
    base_rot = Slerp(m.times, Rotation.from_matrix(chor.base_rot))(src).as_matrix()
    motion = RobotMotion(rate_hz=rate, base_pos=base_pos, base_quat=matrix_to_quat(base_rot),
                         joint_names=robot.joint_names, q=q)
    kin, _, _ = tools(robot)
    R, p = kin.joint_poses(base_pos, base_rot, q)
    pos, yaw = {}, {}
    from stylemotion.temporal.kinematics import yaw_of
    for side in ("left", "right"):
        Rf, pf = kin.frame_poses(R, p, robot.role_frame(f"{side}_foot"))
        pos[side], yaw[side] = pf, yaw_of(Rf)
    contact = np.column_stack([pos[s][:, 2] < 0.005 for s in ("left", "right")])
    feet = lower.Feet(pos=pos, yaw=yaw, contact=contact, swing=np.zeros(n, int))
    motion.metadata["zmp"] = kin.zmp(R, p, 1.0 / rate)
    motion.metadata["contact"] = contact
    motion.metadata["robot"] = robot.name
    report = _report(chor, robot, motion, feet, warp, tempo, "proportional", [], 0, started)
    report.update(torque_report(robot, motion))
    return ScalingResult(motion=motion, report=report)
