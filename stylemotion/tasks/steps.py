"""Lower-body task models: STEP and STAND from foot–floor contact (THESIS-NOTES §B).

A foot is *down* when its toe or its heel/ankle is near its resting height above the
floor and that point is nearly still (so a foot on its toe or on its heel still
supports). Contact is found with hysteresis on height and speed, short flickers are
removed by minimum durations, and each contact's edges are then refined to the frame
where the foot actually leaves (or reaches) its resting place, so times are exact to a
frame or two on clean data and robust on jittery mocap.

STEP = one foot swings while the other supports; STAND = both feet down. Intervals
with neither foot down (jumps) or with another body part on the floor (knee, pelvis,
hands) are *unsupported*: reported with a reason, never forced into STEP/STAND.

Swing trajectories are rebuilt from skill parameters by the cubic through the start,
middle and landing points of eq. 3.11; the middle point is the normal-step point of
eq. 3.12–3.13 unless the capture's mid point is farther than a threshold from it, in
which case the step is *stylistic* and uses the captured highest point.
"""
from __future__ import annotations

from dataclasses import dataclass, field, asdict, replace

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.ndimage import gaussian_filter1d

from stylemotion import defaults
from stylemotion.retarget.contacts import fill_supported_gaps
from stylemotion.tasks._edges import minjerk_edges

FEET = ("left", "right")

# Thesis values that are not in stylemotion.defaults yet (the lead may move them there).
NORMAL_STEP_HEIGHT_M = getattr(defaults, "NORMAL_STEP_HEIGHT_M", None)
STYLISTIC_STEP_THRESHOLD_M = getattr(defaults, "STYLISTIC_STEP_THRESHOLD_M", 0.03)
# A fitted lift-off never crosses the other foot's landing where the capture has a
# foot down (_keep_support); False is the fit alone, as the walks' retry tests were built.
KEEP_SUPPORT = True


@dataclass
class StepParams:
    """Thresholds of contact detection (metres, seconds, metres per second)."""
    down_height_m: float = 0.025     # a point this close to its rest height can be down
    up_height_m: float = 0.045       # ... and is up once higher than this (hysteresis)
    down_speed_mps: float = 0.25     # a point slower than this can be down
    up_speed_mps: float = 0.5        # ... and is moving once faster than this
    min_contact_s: float = 0.05      # shorter contacts are jitter, part of a swing
    # A foot held still and low for a while rests on the floor even if higher than the
    # down height (mocap floors are not flat to the centimetre; toes curl).
    rest_height_m: float = 0.045
    rest_speed_mps: float = 0.08
    rest_min_s: float = 0.2
    min_swing_s: float = 0.07        # shorter lifts are jitter, part of a contact
    refine_eps_m: float = 0.002      # edge refinement: the foot left its rest place
    refine_window_s: float = 0.15    # how far the edge may move when refined
    smooth_sigma_s: float = 0.01     # Gaussian smoothing of positions before speeds
    min_flight_s: float = 0.04       # shorter both-feet-up gaps are contact-edge noise
    # eq. 3.13's h: None uses each step's own captured height (the skill parameter the
    # temporal scaling shrinks, eq. 3.4), so "stylistic" means a swing whose *shape*
    # differs from a normal step; a number is the thesis' fixed normal step height.
    normal_step_height_m: float | None = NORMAL_STEP_HEIGHT_M
    stylistic_threshold_m: float = STYLISTIC_STEP_THRESHOLD_M
    # Other body parts on the floor: joint-centre heights below which they touch it.
    knee_floor_m: float = 0.12
    pelvis_floor_m: float = 0.30
    hand_floor_m: float = 0.08
    min_other_contact_s: float = 0.05
    # A short both-feet-up gap in which the pelvis does not fall is double support
    # (stylemotion.retarget.contacts.fill_supported_gaps).
    supported_gap_max_s: float = 0.25
    flight_accel_mps2: float = -2.5

    def scaled(self, k: float) -> "StepParams":
        """The thresholds for a performer ``k`` times an adult's size: every length
        (``*_m``) and speed (``*_mps``); times, and the fall of a flight (gravity's), are
        the same for anyone (capture.normalise.performer_scale)."""
        changes = {name: value * k for name, value in asdict(self).items()
                   if value is not None and (name.endswith("_m") or name.endswith("_mps"))}
        return replace(self, **changes)


@dataclass
class FootContact:
    """Per-foot contact analysis of a capture (arrays of length F)."""
    down: dict                 # foot -> (F,) bool
    ankle_rest_m: float        # resting ankle-joint height (floor contact)
    toe_rest_m: float
    clearance: dict            # foot -> (F,) lowest-point height above its rest (m)
    noise_m: float             # estimated jitter of a resting foot
    swings: dict = field(default_factory=dict)   # foot -> [(a, b, t_lift, t_land)]


@dataclass
class Step:
    """One STEP task and its skill parameters (positions: the ankle joint, world, m)."""
    foot: str
    start_s: float
    end_s: float
    start_pos: np.ndarray        # (3,) ankle at lift-off
    landing_pos: np.ndarray      # (3,) ankle at touch-down
    start_yaw_rad: float         # foot heading (ankle -> toe) at lift-off
    landing_yaw_rad: float
    apex_time_s: float           # the highest point of the swing and its time
    apex_pos: np.ndarray
    height_m: float              # clearance of the highest point above the rest height
    mid_time_s: float            # the middle point (t1, r1) used by eq. 3.11
    mid_pos: np.ndarray
    mid_deviation_m: float       # |captured mid point - normal mid point|
    stylistic: bool
    rest_height_m: float = 0.0   # ankle height of a foot flat on the floor
    normal_height_m: float | None = None   # eq. 3.13's h (None: height_m)
    stand_before: int | None = None   # index into TaskSequence.stands
    stand_after: int | None = None

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s

    def middle_point(self) -> tuple[float, np.ndarray]:
        """(t1, r1) of eq. 3.11 from the current skill parameters: the normal-step point
        of eq. 3.12-3.13 (follows edits of times, landing and height), or for a
        stylistic step the captured highest point, moved with the stride."""
        if self.stylistic:
            return self.mid_time_s, self.mid_pos
        h = self.height_m if self.normal_height_m is None else self.normal_height_m
        return (0.5 * (self.start_s + self.end_s),
                normal_mid_point(self.start_pos, self.landing_pos, self.rest_height_m, h))

    @property
    def stride(self) -> np.ndarray:
        """(2,) horizontal stride vector from the start position."""
        return (self.landing_pos - self.start_pos)[:2]

    @property
    def stride_m(self) -> float:
        return float(np.linalg.norm(self.stride))

    @property
    def yaw_change_rad(self) -> float:
        return float(np.angle(np.exp(1j * (self.landing_yaw_rad - self.start_yaw_rad))))

    def to_dict(self) -> dict:
        return {
            "foot": self.foot, "start_s": _r(self.start_s), "end_s": _r(self.end_s),
            "stride_m": _r(self.stride_m), "stride_xy": [_r(v) for v in self.stride],
            "landing_xy": [_r(v) for v in self.landing_pos[:2]],
            "landing_yaw_rad": _r(self.landing_yaw_rad), "yaw_change_rad": _r(self.yaw_change_rad),
            "height_m": _r(self.height_m), "apex_time_s": _r(self.apex_time_s),
            "apex_pos": [_r(v) for v in self.apex_pos],
            "mid_deviation_m": _r(self.mid_deviation_m), "stylistic": bool(self.stylistic),
            "stand_before": self.stand_before, "stand_after": self.stand_after,
        }


@dataclass
class Stand:
    """One STAND task: both feet down from start_s to end_s."""
    start_s: float
    end_s: float

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s

    def to_dict(self) -> dict:
        return {"start_s": _r(self.start_s), "end_s": _r(self.end_s)}


@dataclass
class Unsupported:
    """An interval the STEP/STAND model does not describe, and why."""
    start_s: float
    end_s: float
    reason: str

    def to_dict(self) -> dict:
        return {"start_s": _r(self.start_s), "end_s": _r(self.end_s), "reason": self.reason}


@dataclass
class LowerBody:
    steps: list[Step] = field(default_factory=list)
    stands: list[Stand] = field(default_factory=list)
    unsupported: list[Unsupported] = field(default_factory=list)
    contact: FootContact | None = None


def _r(x: float) -> float:
    return round(float(x), 6)


# ----------------------------------------------------------------------------- contact

def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[(a, b)] half-open runs of True in a boolean array."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(d[0::2].tolist(), d[1::2].tolist()))


def _fill_short(mask: np.ndarray, value: bool, min_len: int) -> np.ndarray:
    """Turn runs of `value` shorter than min_len into the other value (interior runs only
    when value is False, so a capture that starts in the air is not called a contact)."""
    out = mask.copy()
    n = len(mask)
    for a, b in _runs(mask == value):
        if b - a >= min_len:
            continue
        if not value and (a == 0 or b == n):
            continue
        out[a:b] = not value
    return out


def _hysteresis(height: np.ndarray, speed: np.ndarray, p: StepParams) -> np.ndarray:
    """Down/up state machine of one contact point: enter when low and still, leave when
    high or moving."""
    enter = (height < p.down_height_m) & (speed < p.down_speed_mps)
    leave = (height > p.up_height_m) | (speed > p.up_speed_mps)
    state = np.zeros(len(height), bool)
    cur = bool(enter[0])
    for i in range(len(height)):
        if cur:
            if leave[i]:
                cur = False
        elif enter[i]:
            cur = True
        state[i] = cur
    return state


def foot_contact(capture, params: StepParams | None = None) -> FootContact:
    """Which frames each foot is down, and each swing's refined lift-off and landing
    times (see the module doc)."""
    p = params or StepParams()
    rate = capture.rate_hz
    sigma = max(p.smooth_sigma_s * rate, 0.0)
    pts = {}
    for foot in FEET:
        for part in ("ankle", "toe"):
            x = capture.joint(f"{foot}_{part}")
            if sigma > 0:
                x = gaussian_filter1d(x, sigma, axis=0, mode="nearest")
            pts[foot, part] = x
    # Resting heights pooled over both feet: a low percentile, robust to the odd frame
    # where a marker dips below the floor.
    ankle_rest = float(np.percentile(np.concatenate([pts[f, "ankle"][:, 2] for f in FEET]), 3))
    toe_rest = float(np.percentile(np.concatenate([pts[f, "toe"][:, 2] for f in FEET]), 3))

    down, clearance, swings = {}, {}, {}
    min_c = max(1, int(round(p.min_contact_s * rate)))
    min_s = max(1, int(round(p.min_swing_s * rate)))
    residuals = []
    for foot in FEET:
        ankle, toe = pts[foot, "ankle"], pts[foot, "toe"]
        heights = [ankle[:, 2] - ankle_rest, toe[:, 2] - toe_rest]
        h = np.minimum(heights[0], heights[1])
        # Contact speed: the slowest point along the foot (ankle .. toe tip), so a foot
        # pivoting on its ball or heel, or rolling onto its toe, counts as still.
        v = np.min([np.linalg.norm(np.gradient(ankle + lam * (toe - ankle), axis=0), axis=1)
                    for lam in np.linspace(0.0, 1.0, 5)], axis=0) * rate
        d = _hysteresis(h, v, p)
        min_rest = max(1, int(round(p.rest_min_s * rate)))
        still = (h < p.rest_height_m) & (v < p.rest_speed_mps)
        for a, b in _runs(still):
            if b - a >= min_rest:
                d[a:b] = True
        d = _fill_short(d, False, min_s)
        d = _fill_short(d, True, min_c)
        clearance[foot] = h
        d, res = _refine_edges(d, pts[foot, "ankle"], pts[foot, "toe"], p, rate)
        residuals.extend(res)
        down[foot] = d
    if "pelvis" in capture.joint_names:
        fill_supported_gaps(down["left"], down["right"], capture.joint("pelvis")[:, 2], rate,
                            p.supported_gap_max_s, p.flight_accel_mps2)
    for foot in FEET:
        swings[foot] = _swing_times(down[foot], pts[foot, "ankle"], p, rate)
    if KEEP_SUPPORT:
        _keep_support(swings, rate, max(1, int(round(p.min_flight_s * rate))))
    noise = float(np.median(residuals)) if residuals else 0.0
    return FootContact(down=down, ankle_rest_m=ankle_rest, toe_rest_m=toe_rest,
                       clearance=clearance, noise_m=noise, swings=swings)


def _refine_edges(down, ankle, toe, p: StepParams, rate):
    """Move each contact's edges to where the foot leaves its resting place.

    During a contact the supporting point sits still; the foot is away once both its
    ankle and toe are more than eps from where they rested. eps adapts to the jitter
    measured inside the contact so noisy mocap does not split contacts."""
    n = len(down)
    out = down.copy()
    win = int(round(p.refine_window_s * rate))
    residuals = []
    runs = _runs(down)
    for k, (a, b) in enumerate(runs):
        q = (b - a) // 4
        core = slice(a + q, b - q) if b - a >= 4 else slice(a, b)
        ra = np.median(ankle[core], axis=0)
        rt = np.median(toe[core], axis=0)
        dist = np.minimum(np.linalg.norm(ankle - ra, axis=1), np.linalg.norm(toe - rt, axis=1))
        noise = float(np.median(dist[core]))
        residuals.append(noise)
        eps = max(p.refine_eps_m, 4.0 * noise)
        lo_lim = runs[k - 1][1] + 1 if k > 0 else 0
        hi_lim = runs[k + 1][0] - 1 if k + 1 < len(runs) else n
        i = a
        while i - 1 >= max(lo_lim, a - win) and dist[i - 1] <= eps:
            i -= 1
        while i < b - 1 and dist[i] > eps and i < a + win:
            i += 1
        j = b  # half-open end
        while j < min(hi_lim, b + win) and dist[j] <= eps:
            j += 1
        while j > i + 1 and dist[j - 1] > eps and j > b - win:
            j -= 1
        out[a:b] = False
        out[i:j] = True
    return out, residuals


def _swing_times(down, ankle, p: StepParams, rate):
    """[(a, b, t_lift, t_land)] per interior swing: frame run [a, b) of the foot away,
    and lift-off / landing times of the minimum-jerk swing that matches the ankle's
    travelled path (stylemotion.tasks._edges), kept within the resting frames."""
    out = []
    n = len(down)
    runs = _runs(~down)
    contacts = _runs(down)
    win = int(round(p.refine_window_s * rate))
    for a, b in runs:
        if a == 0 or b == n:
            out.append((a, b, a / rate, b / rate))
            continue
        prev_start = max([c0 for c0, c1 in contacts if c1 <= a] or [0])
        next_end = min([c1 for c0, c1 in contacts if c0 >= b] or [n])
        lo = max(prev_start, a - 1 - win)
        hi = min(next_end - 1, b + win)
        seg = ankle[lo:hi + 1]
        path = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(seg, axis=0), axis=1))])
        if path[-1] <= 1e-6:
            out.append((a, b, (a - 1) / rate, b / rate))
            continue
        t = np.arange(lo, hi + 1) / rate
        t0, tf = minjerk_edges(t, path / path[-1])
        # within reason: not before the window, not past the first/last moving frame
        t0 = float(np.clip(t0, lo / rate, a / rate))
        tf = float(np.clip(tf, (b - 1) / rate, hi / rate))
        out.append((a, b, t0, tf))
    # a short contact between two swings keeps its place: refined edges may not cross
    for k in range(len(out) - 1):
        a0, b0, s0, e0 = out[k]
        a1, b1, s1, e1 = out[k + 1]
        if e0 > s1:
            mid = 0.5 * (b0 + a1 - 1) / rate
            e0 = max(b0 / rate, min(e0, mid))
            s1 = min((a1 - 1) / rate, max(s1, mid))
            out[k], out[k + 1] = (a0, b0, s0, e0), (a1, b1, s1, e1)
    return out


def _keep_support(swings: dict, rate: float, min_flight: int) -> None:
    """A landing and the other foot's next lift-off, as the minimum-jerk fit of each
    swing places them, never cross where the capture has a foot down between them, or
    has both up for fewer than ``min_flight`` frames (contact-edge noise, not a flight).
    The fit extrapolates an edge up to refine_window_s into the foot's own contact, and
    feet that leave and reach the floor fast are not minimum-jerk: on the Bandai walks
    nearly every edge went the whole 0.15 s, and a march with sine-shaped knee lifts
    had its lift-offs 0.15 s early, into the other foot's swing: the plans had flights
    at every step (1.1-2.8 s a walk) that the performers never made. Crossing edges are
    moved back to the measured ones (the last frame down before the lift, the first
    frame down after the landing), or to the middle when those touch. In place."""
    for first, second in (("left", "right"), ("right", "left")):
        for i, (a1, b1, lift1, land1) in enumerate(swings[first]):
            for j, (a2, b2, lift2, land2) in enumerate(swings[second]):
                # the first foot lands (frame b1 down) before the second lifts (frame
                # a2 away), or within noise of it: the capture is not in the air there
                if not (a1 < a2 and b1 - a2 < min_flight and land1 > lift2):
                    continue
                land = min(land1, b1 / rate)
                lift = max(lift2, (a2 - 1) / rate)
                if land > lift:          # no frame with both feet down: they meet
                    land = lift = 0.5 * (b1 + a2 - 1) / rate
                swings[first][i] = (a1, b1, lift1, land)
                swings[second][j] = (a2, b2, lift, land2)
                land1 = land


# --------------------------------------------------------------- other parts on floor

def other_floor_contact(capture, params: StepParams | None = None) -> list[tuple[int, int, str]]:
    """[(a, b, reason)] frame runs where knees, pelvis or hands are on the floor."""
    p = params or StepParams()
    rate = capture.rate_hz
    min_len = max(1, int(round(p.min_other_contact_s * rate)))
    checks = (
        ("knee on the floor", ("left_knee", "right_knee"), p.knee_floor_m),
        ("pelvis on the floor", ("pelvis",), p.pelvis_floor_m),
        ("hand on the floor", ("left_hand", "right_hand", "left_wrist", "right_wrist"),
         p.hand_floor_m),
    )
    out = []
    for reason, joints, limit in checks:
        low = np.zeros(capture.n_frames, bool)
        for j in joints:
            if j in capture.joint_names:
                low |= capture.joint(j)[:, 2] < limit
        for a, b in _runs(low):
            if b - a >= min_len:
                out.append((a, b, reason))
    return out


# ------------------------------------------------------------------- STEP / STAND

def _yaw(ankle, toe) -> float:
    d = toe[:2] - ankle[:2]
    return float(np.arctan2(d[1], d[0]))


def normal_mid_point(start_pos, landing_pos, rest_height_m, height_m) -> np.ndarray:
    """Eq. 3.13: halfway in x, y; at the normal step height above the rest height."""
    return np.array([(start_pos[0] + landing_pos[0]) / 2, (start_pos[1] + landing_pos[1]) / 2,
                     rest_height_m + height_m])


def _merge_intervals(iv):
    iv = sorted(iv)
    out = []
    for a, b, r in iv:
        if out and a <= out[-1][1]:
            pa, pb, pr = out[-1]
            reasons = pr if r in pr.split("; ") else pr + "; " + r
            out[-1] = (pa, max(pb, b), reasons)
        else:
            out.append((a, b, r))
    return out


def detect_steps(capture, params: StepParams | None = None) -> LowerBody:
    """STEP and STAND tasks and unsupported intervals of a capture."""
    p = params or StepParams()
    rate = capture.rate_hz
    n = capture.n_frames
    contact = foot_contact(capture, p)
    L, R = contact.down["left"], contact.down["right"]

    bad = []  # (a, b) half-open frame runs, reason
    flight = ~L & ~R
    min_flight = max(1, int(round(p.min_flight_s * rate)))
    flights = [(a, b) for a, b in _runs(flight) if b - a >= min_flight]
    others = other_floor_contact(capture, p)

    # A swing that overlaps a flight or another body part on the floor is part of that
    # unsupported interval: the interval spans from its first lift-off to its last landing.
    swings = {f: _runs(~contact.down[f]) for f in FEET}
    seeds = [(a, b, "no foot on the floor") for a, b in flights] + list(others)
    for foot in FEET:
        for a, b in swings[foot]:
            if a == 0:
                seeds.append((0, b, "capture starts with a foot in the air"))
            elif b == n:
                seeds.append((a, n, "capture ends with a foot in the air"))
    bad = _merge_intervals(seeds)
    changed = True
    while changed:   # grow by the swings that touch an unsupported interval
        changed = False
        grown = []
        for a, b, r in bad:
            na, nb = a, b
            for foot in FEET:
                for sa, sb in swings[foot]:
                    if sa < nb and sb > na:
                        na, nb = min(na, sa), max(nb, sb)
            if (na, nb) != (a, b):
                changed = True
            grown.append((na, nb, r))
        bad = _merge_intervals(grown)

    in_bad = np.zeros(n, bool)
    for a, b, _ in bad:
        in_bad[a:b] = True

    ankle = {f: capture.joint(f"{f}_ankle") for f in FEET}
    toe = {f: capture.joint(f"{f}_toe") for f in FEET}
    steps = []
    lift_at, land_at = {}, {}   # frame -> refined time, for the STAND edges
    for foot in FEET:
        for a, b, t_lift, t_land in contact.swings[foot]:
            if in_bad[a:b].any():
                continue
            steps.append(_make_step(foot, t_lift, t_land, ankle[foot], toe[foot],
                                    contact.ankle_rest_m, rate, p))
            lift_at[a - 1] = t_lift     # last frame down before the swing
            land_at[b] = t_land         # first frame down after it
    steps.sort(key=lambda s: s.start_s)

    stands = []
    both = L & R & ~in_bad
    # A STAND spans from a landing to the next lift-off: runs of both-down frames are
    # [landing frame, lift-off frame] inclusive; their edges take the refined times.
    for a, b in _runs(both):
        stands.append(Stand(start_s=land_at.get(a, a / rate),
                            end_s=lift_at.get(b - 1, (b - 1) / rate)))
    for s in steps:
        for j, st in enumerate(stands):
            if abs(st.end_s - s.start_s) < 1e-9:
                s.stand_before = j
            if abs(st.start_s - s.end_s) < 1e-9:
                s.stand_after = j
    unsupported = []
    for a, b, r in bad:
        start, end = a / rate, max(b - 1, a) / rate
        # refined STEP edges next to it win: the report shrinks, tasks never overlap it
        for st in steps:
            if st.end_s > start and st.start_s < start:
                start = st.end_s
            if st.start_s < end and st.end_s > end:
                end = st.start_s
        unsupported.append(Unsupported(start, max(end, start), r))
    return LowerBody(steps=steps, stands=stands, unsupported=unsupported, contact=contact)


def _make_step(foot, t0, tf, ankle, toe, rest_z, rate, p: StepParams) -> Step:
    """A STEP's skill parameters from the captured ankle between lift-off and landing."""
    i0 = int(np.clip(round(t0 * rate), 0, len(ankle) - 1))
    i1 = int(np.clip(round(tf * rate), i0, len(ankle) - 1))
    r0, rf = ankle[i0].copy(), ankle[i1].copy()
    seg = ankle[i0:i1 + 1]
    k = int(np.argmax(seg[:, 2]))
    apex_pos = seg[k].copy()
    height = float(apex_pos[2] - rest_z)
    t1 = 0.5 * (t0 + tf)                       # eq. 3.12
    h = height if p.normal_step_height_m is None else p.normal_step_height_m
    normal = normal_mid_point(r0, rf, rest_z, h)   # eq. 3.13
    captured_mid = _sample(ankle, t1 * rate)
    dev = float(np.linalg.norm(captured_mid - normal))
    stylistic = dev > p.stylistic_threshold_m
    if stylistic:   # the middle point is the capture's own highest point
        mid_t, mid_pos = (i0 + k) / rate, apex_pos.copy()
    else:
        mid_t, mid_pos = t1, normal
    return Step(foot=foot, start_s=float(t0), end_s=float(tf), start_pos=r0, landing_pos=rf,
                start_yaw_rad=_yaw(ankle[i0], toe[i0]), landing_yaw_rad=_yaw(ankle[i1], toe[i1]),
                apex_time_s=(i0 + k) / rate, apex_pos=apex_pos, height_m=height,
                mid_time_s=mid_t, mid_pos=mid_pos, mid_deviation_m=dev, stylistic=stylistic,
                rest_height_m=float(rest_z), normal_height_m=p.normal_step_height_m)


def _sample(x: np.ndarray, f: float) -> np.ndarray:
    """Linear interpolation of a (F, 3) array at a fractional frame."""
    i = int(np.floor(f))
    i = min(max(i, 0), len(x) - 2)
    a = f - i
    return (1 - a) * x[i] + a * x[i + 1]


# ----------------------------------------------------------------- reconstruction

def swing_trajectory(t0: float, r0, t1: float, r1, tf: float, rf, times) -> np.ndarray:
    """Eq. 3.11: the swing foot through (t0, r0), (t1, r1), (tf, rf).

    A single cubic cannot pass three points *and* start and land at rest (5 conditions,
    4 coefficients), so this is the clamped cubic spline through the three points: two
    cubic pieces joined C2 at the middle point, zero velocity at lift-off and landing.
    scipy's CubicSpline(bc_type="clamped") is exactly that. Times outside [t0, tf] hold
    the end positions."""
    times = np.asarray(times, float)
    t1 = min(max(t1, t0 + 1e-6), tf - 1e-6)
    spline = CubicSpline([t0, t1, tf], np.vstack([r0, r1, rf]), bc_type="clamped", axis=0)
    return spline(np.clip(times, t0, tf))


def step_trajectory(step: Step, times) -> np.ndarray:
    """(T, 3) ankle positions of a STEP rebuilt from its skill parameters."""
    t1, r1 = step.middle_point()
    return swing_trajectory(step.start_s, step.start_pos, t1, r1, step.end_s,
                            step.landing_pos, times)


def step_tracking_rms(step: Step, capture) -> float:
    """RMS distance (m) between the rebuilt swing and the captured ankle over the swing."""
    rate = capture.rate_hz
    i0, i1 = int(round(step.start_s * rate)), int(round(step.end_s * rate))
    t = np.arange(i0, i1 + 1) / rate
    rebuilt = step_trajectory(step, t)
    cap = capture.joint(f"{step.foot}_ankle")[i0:i1 + 1]
    return float(np.sqrt(np.mean(np.sum((rebuilt - cap) ** 2, axis=1))))


def to_dict_params(p: StepParams) -> dict:
    return asdict(p)
