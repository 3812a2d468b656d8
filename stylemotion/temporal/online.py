"""On-line generation for a changing tempo (THESIS-NOTES §E, thesis §3.3.2).

A robot dancing to live music changes its tempo at keyposes only (discrete changes,
±20 % assumed by the thesis). ``OnlineGenerator(project, robot)`` produces the dance
one keypose-to-keypose segment at a time; ``next_segment(tempo)`` returns the frames
from the current keypose to the next at ``tempo`` (a ratio to the capture's tempo),
starting from the exact end state of the previous segment.

How a segment is made (a pragmatic use of the temporal-scaling machinery):

1. The choreography is scaled (``stylemotion.temporal.scale``) with the tempo map
   "the tempi already played, then ``tempo`` from the current keypose on", so every
   anchor before the current keypose keeps its timing, and the window between the
   current keypose and the next is cut out by its output times
   (``report["keyposes_output_s"]``) and resampled onto the grafted motion's 120 Hz
   grid, so keyposes land exactly where the equivalent tempo map puts them.
2. The graft (Fig. 3.18-3.20):

   * upper body: the Pollard et al. tracking filter (eq. 3.5-3.10, ``pollard_track``):
     the filtered angle starts from the previous segment's angle and speed and tracks
     the new trajectory with a stiffness ramped up over the first ``ramp_frames``;
     its speed is clamped between bounds that fall linearly to zero within ``alpha``
     of the joint band's edges and never exceed the speed bound, so the band and
     the speed bound hold by construction. The new trajectory's own acceleration is
     fed forward, so the filter only removes the jump: where there is none the
     segment is the plan itself (the plan's ZMP holds), where there is one it decays
     critically damped. (Feedback alone lagged G1's arms and waist joints by up to
     0.02 rad and put its ZMP 4 cm outside the support polygon.)
   * lower body and waist vertical: keyposes sit in STANDs where the feet rest and
     the waist's vertical speed is zero, so the new segment starts where the last
     STAND left them; the tiny residual (the whole plan is re-solved) is removed
     like the horizontal waist below.
   * waist horizontal (and the legs that follow it): the jump between the previous
     segment's end and the new segment's start is blended away over the new
     segment's first STAND/STEP with the quintic r(u) = 6u^5 - 15u^4 + 10u^3
     (eq. 3.14). The correction is (dp + dv t)(1 - r(t/T)): the thesis blends the
     position jump only; the ``dv t`` term also removes the velocity jump, so the
     joint speed stays continuous at the graft (r'(0) = r''(0) = 0).

3. The segment is checked against the bounds (AngleLimit / SpeedLimit ratios); the
   figures and the compute time go to ``segments`` (``SegmentInfo``).

Tempo changes larger than ``max_change`` (default 0.5: ±50 %) between consecutive
segments are refused with a StylemotionError; within it they work (tested for
±20 % and ±50 %).

Two planning modes:

* ``window=False`` (default): each segment whose tempo map changed re-scales the
  whole choreography (a segment at an unchanged tempo reuses the plan: scaling is a
  pure function of the tempo map). Exact: the grafted motion equals the full plan
  of the equivalent tempo map except across the grafts.
* ``window=True``: only a window of the choreography is planned: from the last
  anchor at least one segment back that no STEP or SQUAT crosses (re-planned at its
  own tempo, as the thesis recomputes the waist from before the previous segment's
  last STEP) to the first such anchor at least one segment ahead (look-ahead for the
  ZMP filter), the feet starting where the grafted motion had them. Cost per
  segment follows the window's length, not the dance's.

Weak points, said plainly:

* a plan costs what ``scale`` costs on its span, so a segment that re-plans takes
  far more than the issue's 2 % of its duration (``benchmarks/bench_online.py``,
  2026-12-14, while scale's speed work was under way: TALOS 40-60 % in full mode,
  17-24 % per window; G1 60-125 % in full mode); a segment that reuses its plan
  takes 0.2-0.6 %. A live robot must be fed ahead of time (see
  ``stylemotion.temporal.live``).
* window planning holds the bounds, the grafts and the ZMP on TALOS and G1 on the
  sample (tests/test_online.py, tests/test_online_g1.py), but a window's plan is not
  the full plan: its waist and feet start from the grafted motion's state.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from stylemotion.errors import StylemotionError
from stylemotion.faults import sole_slides
from stylemotion.motion import RobotMotion
from stylemotion.robot.limits import AngleLimit, SpeedLimit

# Pollard filter: final stiffness (1/s), frames over which it ramps up, safety band
# width alpha as a fraction of the joint's half-range.
POLLARD_KS = 40.0
POLLARD_RAMP_FRAMES = 24
POLLARD_ALPHA = 0.05


def quintic(u):
    """Eq. 3.14: 0 at u = 0, 1 at u = 1, first and second derivatives zero at both."""
    u = np.clip(u, 0.0, 1.0)
    return u ** 3 * (10.0 - 15.0 * u + 6.0 * u ** 2)


def pollard_track(target: np.ndarray, dt: float, start_angle: np.ndarray,
                  start_speed: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                  vmax: np.ndarray, ks: float = POLLARD_KS,
                  ramp_frames: int = POLLARD_RAMP_FRAMES, alpha=None,
                  target_before=None) -> np.ndarray:
    """Eq. 3.5-3.10: (T, N) angles tracking ``target`` (T, N) from the state
    (start_angle, start_speed) one frame before target[0].

    theta_dd = theta_dd_target + 2 ks (theta_d_target - theta_d_F)
               + ks^2 (theta_target - theta_F);
    theta_d_F is clamped to [vL(theta_F), vU(theta_F)], which equal -vmax, vmax and
    fall linearly to zero within ``alpha`` (N,) of ``lower`` / ``upper``; ks ramps
    up linearly over the first ``ramp_frames`` frames.

    The target's own acceleration is fed forward (the thesis' eq. 3.6 has only the
    two feedback terms): the filter then acts on the deviation from the target, so a
    graft with no jump reproduces the target exactly and a jump decays as a
    critically damped error. Without it the filter lags an accelerating target by
    theta_dd / ks^2 (0.02 rad on G1's wrists, more while ks ramps up), and on a light
    robot the lag's acceleration moves the ZMP by centimetres (G1: 4 cm).

    ``target_before`` (2, N): the target at the two frames before target[0], which
    give its speed there; default: extrapolated from target[0..1] at constant speed."""
    target = np.asarray(target, float)
    T, n = target.shape
    lower, upper, vmax = (np.broadcast_to(np.asarray(a, float), (n,)) for a in (lower, upper, vmax))
    if alpha is None:
        alpha = POLLARD_ALPHA * (upper - lower)
    # alpha >= vmax dt keeps the filter from stepping over the band's edge (eq. 3.9)
    alpha = np.maximum(np.broadcast_to(np.asarray(alpha, float), (n,)), vmax * dt * 1.001)
    if target_before is None:
        step = target[1] - target[0] if T > 1 else np.zeros(n)
        target_before = np.stack([target[0] - 2 * step, target[0] - step])
    before = np.asarray(target_before, float).reshape(2, n)
    out = np.empty_like(target)
    theta = np.asarray(start_angle, float).copy()
    speed = np.asarray(start_speed, float).copy()
    prev_target = before[1].copy()
    prev_target_speed = (before[1] - before[0]) / dt
    for i in range(T):
        k = ks * min(1.0, (i + 1) / max(ramp_frames, 1))
        target_speed = (target[i] - prev_target) / dt                # eq. 3.5
        # the deviation from the target one frame back, in position and speed
        e_x = theta - prev_target
        e_v = speed - prev_target_speed
        # eq. 3.6 on the deviation (semi-implicit Euler), plus the target's own step
        e_v = e_v - (2.0 * k * e_v + k * k * e_x) * dt
        new_speed = target_speed + e_v
        v_up = vmax * np.minimum(1.0, (upper - theta) / alpha)
        v_lo = -vmax * np.minimum(1.0, (theta - lower) / alpha)
        speed = np.clip(new_speed, v_lo, np.maximum(v_up, v_lo))
        speed = np.clip(speed, -vmax, vmax)
        theta = theta + speed * dt
        out[i] = theta
        prev_target, prev_target_speed = target[i], target_speed
    return out


@dataclass
class SegmentInfo:
    index: int
    first_keypose: int         # -1: the start of the dance
    last_keypose: int          # n_keyposes: the end of the dance
    tempo: float
    start_s: float             # in the grafted motion
    end_s: float
    compute_s: float
    first_frame: int           # first frame of this segment in the grafted motion
    n_frames: int
    max_angle_ratio: float
    max_velocity_ratio: float
    graft_jump: dict = field(default_factory=dict)
    plan: str = "full"         # "full", or "window W-E" (the anchors planned)
    prepared_s: float = 0.0    # planning done ahead (OnlineGenerator.prepare), not in compute_s

    def to_dict(self) -> dict:
        return {"first_keypose": self.first_keypose, "last_keypose": self.last_keypose,
                "tempo": self.tempo, "start_s": round(self.start_s, 6),
                "end_s": round(self.end_s, 6), "compute_s": round(self.compute_s, 4),
                "max_angle_ratio": round(self.max_angle_ratio, 6),
                "max_velocity_ratio": round(self.max_velocity_ratio, 6),
                "graft_jump": self.graft_jump, "plan": self.plan,
                "prepared_s": round(self.prepared_s, 4)}


def choreography_of(project, robot=None, pipeline=None):
    """(Choreography, robot model) of a project through the pipeline's cached stages."""
    from stylemotion.pipeline import default_pipeline

    pl = pipeline or default_pipeline()
    capture_key, capture = pl.capture(project)
    if robot is None or isinstance(robot, str):
        robot_key, robot_model = pl.robot(project, robot)
    else:
        robot_key, robot_model = (robot.name, id(robot)), robot
    source_key, source = pl.retargeted(capture_key, capture, robot_key, robot_model)
    sequence_key, sequence = pl.sequence(project, capture_key, capture, source_key, source)
    return pl.choreography(sequence_key, sequence, source, robot_model), robot_model


def _resample(motion: RobotMotion, t: np.ndarray):
    """(q, base_pos, base_quat) of ``motion`` at times ``t`` (linear; quaternions
    normalised-linear, fine between 120 Hz frames)."""
    times = motion.times
    t = np.clip(t, 0.0, times[-1])
    i = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    w = ((t - times[i]) * motion.rate_hz)[:, None]

    def lerp(a):
        return a[i] * (1 - w) + a[i + 1] * w

    qa, qb = motion.base_quat[i], motion.base_quat[i + 1]
    qb = np.where((np.sum(qa * qb, axis=1) < 0)[:, None], -qb, qb)
    quat = qa * (1 - w) + qb * w
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    return lerp(motion.q), lerp(motion.base_pos), quat


class OnlineGenerator:
    """Keypose-to-keypose segments of a project's dance at changing tempi.

    ``next_segment(tempo)`` -> RobotMotion of the next segment (frames after the
    previous segment's last one; the first segment includes frame 0);
    ``segments`` -> list of SegmentInfo; ``motion()`` -> the grafted whole so far;
    ``done`` -> True after the segment that ends the dance."""

    def __init__(self, project=None, robot=None, *, choreography=None, pipeline=None,
                 method: str = "styles", max_change: float = 0.5, cache: dict | None = None,
                 window: bool = False):
        if not 0.0 < float(max_change) < float("inf"):     # NaN fails too: no check at all
            raise StylemotionError(f"the largest tempo change between segments must be a "
                                   f"positive fraction (0.5: +-50 %), not {max_change}")
        if choreography is None:
            if project is None:
                raise StylemotionError("OnlineGenerator needs a project or a choreography")
            choreography, robot = choreography_of(project, robot, pipeline)
        elif robot is None or isinstance(robot, str):
            raise StylemotionError("with a choreography, pass the robot model it was built for")
        self.chor = choreography
        self.robot = robot
        self.method = method
        self.max_change = float(max_change)
        self.window = bool(window)
        # {(method, tempo map): ScalingResult}: scaling is a pure function of the tempo
        # map, so a segment whose map is unchanged (the tempo did not change) reuses
        # the plan; pass a dict to share it between generators of one choreography
        self.cache = {} if cache is None else cache
        self.rate = float(choreography.rate_hz)
        kp = np.sort(np.asarray(choreography.keyposes_s, float))
        self.keyposes_s = kp[(kp > 0.0) & (kp < choreography.duration_s)]
        self.n_keyposes = len(self.keyposes_s)
        names = list(robot.joint_names)
        self.upper_cols = np.array([names.index(j) for j in choreography.upper.joint_names])
        self.other_cols = np.array([k for k in range(len(names)) if k not in set(self.upper_cols)])
        self.tempi: list[float] = []
        self.segments: list[SegmentInfo] = []
        self._parts: list[RobotMotion] = []
        self._t_end = 0.0            # exact output time of the last segment's end
        self._last = None            # (q, base_pos, base_quat) of the last two frames
        self.last_plan = None        # how the last segment was planned (SegmentInfo.plan)
        self._prepared = (-1, 0.0)   # (segment, seconds) planned ahead by prepare()

    # -- state -------------------------------------------------------------------------
    @property
    def n_segments(self) -> int:
        """Segments in the whole dance: start -> keypose 0 -> ... -> end."""
        return self.n_keyposes + 1

    @property
    def done(self) -> bool:
        return len(self.segments) >= self.n_segments

    @property
    def current_keypose(self) -> int:
        """The keypose the next segment starts from (-1: the start)."""
        return len(self.segments) - 1

    def tempo_map(self, tempo: float | None = None) -> list[tuple[int, float]]:
        """The tempo map (first keypose index, ratio) of the tempi played so far, plus
        ``tempo`` for the next segment on. Segment j >= 1 starts at keypose j - 1;
        segment 0 (the lead-in) shares the entry of keypose 0 (see segment_tempi)."""
        tempi = list(self.tempi) + ([float(tempo)] if tempo is not None else [])
        return tempo_map_for(tempi)

    # -- generation ----------------------------------------------------------------------
    def next_segment(self, tempo: float) -> RobotMotion:
        started = time.perf_counter()
        if self.done:
            raise StylemotionError("the dance is over: every segment has been generated")
        self.last_plan = "full"
        tempo = float(tempo)
        if not (np.isfinite(tempo) and tempo > 0):
            raise StylemotionError(f"tempo {tempo} is not a positive ratio")
        if self.tempi:
            change = tempo / self.tempi[-1] - 1.0
            if abs(change) > self.max_change + 1e-9:
                raise StylemotionError(
                    f"a tempo change of {change:+.0%} at keypose {self.current_keypose} "
                    f"is more than the ±{self.max_change:.0%} a graft allows: change the "
                    "tempo in smaller steps over several keyposes")
        j = len(self.segments)
        motion, a, b = self._plan(j, tempo)
        seg_start, seg_end = self._t_end, self._t_end + (b - a)
        first = int(np.floor(seg_start * self.rate + 1e-9)) + 1 if j else 0
        last = int(np.floor(seg_end * self.rate + 1e-9))
        if j == self.n_segments - 1:
            last = max(last, first)
        frames = np.arange(first, last + 1)
        q, base_pos, base_quat = _resample(motion, a + frames / self.rate - seg_start)
        jumps = {}
        if j and len(frames):
            q, base_pos, base_quat, jumps = self._graft(motion, a, seg_start, frames, q,
                                                        base_pos, base_quat)
        part = RobotMotion(rate_hz=self.rate, base_pos=base_pos, base_quat=base_quat,
                           joint_names=self.robot.joint_names, q=q)
        part.metadata.update({"segment": j, "tempo": tempo, "first_frame": first,
                              "robot": self.robot.name})
        # the check includes the junction with the previous segment's last frame
        check = part
        if self._last is not None and len(frames):
            check = RobotMotion(rate_hz=self.rate,
                                base_pos=np.vstack([self._last[1][-1:], base_pos]),
                                base_quat=np.vstack([self._last[2][-1:], base_quat]),
                                joint_names=self.robot.joint_names,
                                q=np.vstack([self._last[0][-1:], q]))
        angle = AngleLimit().max_ratio(check, self.robot) if check.n_frames else 0.0
        speed = SpeedLimit().max_ratio(check, self.robot) if check.n_frames > 1 else 0.0
        self._parts.append(part)
        self.tempi.append(tempo)
        self._t_end = seg_end
        if len(frames):
            prev = self._last
            qs, ps, rs = q[-2:], base_pos[-2:], base_quat[-2:]
            if len(frames) == 1 and prev is not None:
                qs, ps, rs = (np.vstack([prev[0][-1:], q]), np.vstack([prev[1][-1:], base_pos]),
                              np.vstack([prev[2][-1:], base_quat]))
            self._last = (qs, ps, rs)
        self.segments.append(SegmentInfo(
            index=j, first_keypose=j - 1, last_keypose=j, tempo=tempo, start_s=seg_start,
            end_s=seg_end, compute_s=time.perf_counter() - started, first_frame=first,
            n_frames=len(frames), max_angle_ratio=float(angle),
            max_velocity_ratio=float(speed), graft_jump=jumps, plan=self.last_plan,
            prepared_s=self._prepared[1] if self._prepared[0] == j else 0.0))
        return part

    def _plan(self, j: int, tempo: float):
        """(planned motion, a, b): the plan segment j is cut from at ``tempo``, its
        output times a..b; planned now or found in the cache."""
        from stylemotion.temporal import scale

        sub = self._window_choreography(j, tempo) if self.window else None
        if sub is not None:
            chor, tmap, local, window = sub
            # the window's plan depends on its tempo map and on where the feet were at
            # its start (the whole history before it)
            key = (self.method, window, tuple(tmap), tuple(self.tempi[:window[0]]))
            if key in self.cache:
                result = self.cache[key]
            else:
                result = scale(chor, self.robot, tmap, method=self.method)
                self.cache[key] = result
            motion = result.motion
            anchors = np.concatenate([[0.0],
                                      np.asarray(result.report["keyposes_output_s"], float),
                                      [motion.duration_s]])
            return motion, float(anchors[local]), float(anchors[local + 1])
        tmap = self.tempo_map(tempo)
        key = (self.method, tuple(tmap))
        if key in self.cache:
            result = self.cache[key]
        else:
            result = scale(self.chor, self.robot, tmap, method=self.method)
            self.cache[key] = result
        motion = result.motion
        anchors = np.concatenate([[0.0],
                                  np.asarray(result.report["keyposes_output_s"], float),
                                  [motion.duration_s]])
        if len(anchors) != self.n_keyposes + 2:
            raise StylemotionError("the scaled motion's keyposes do not match the "
                                   "choreography's")
        a, b = float(anchors[j]), float(anchors[j + 1])
        if j == self.n_segments - 1:
            # the full plan's last frame, not the warp's exact end
            b = min(b, motion.duration_s)
        return motion, a, b

    def prepare(self, tempo: float) -> float:
        """Plan the next segment at ``tempo`` before it is asked for: the live session
        does it while it waits for the segment's decision time, at the tempo playing,
        so that if the tempo has not changed by then next_segment only cuts and
        grafts (the plan is the one next_segment would make: scaling is a pure
        function of its inputs). Returns the seconds spent (0 when nothing was to
        plan: the dance is over, or the tempo is one next_segment would refuse)."""
        tempo = float(tempo)
        if self.done or not (np.isfinite(tempo) and tempo > 0) or (
                self.tempi and abs(tempo / self.tempi[-1] - 1.0) > self.max_change + 1e-9):
            return 0.0
        started = time.perf_counter()
        plan, j = self.last_plan, len(self.segments)
        self._plan(j, tempo)
        self.last_plan = plan
        spent = time.perf_counter() - started
        self._prepared = (j, (self._prepared[1] if self._prepared[0] == j else 0.0) + spent)
        return spent

    def _graft(self, motion, a, seg_start, frames, q, base_pos, base_quat):
        """Continuity with the previous segment's end state (see the module doc)."""
        dt = 1.0 / self.rate
        prev_q, prev_p, prev_r = self._last
        # the new plan's state at the previous segment's last frame (one frame earlier)
        t_prev = a + (frames[0] - 1) / self.rate - seg_start
        q0, p0, r0 = _resample(motion, np.array([t_prev - dt, t_prev]))
        # blend window: to the end of the segment's first STEP (else its first STAND)
        T = self._blend_duration(frames)
        t = (frames - frames[0] + 1) * dt
        fade = 1.0 - quintic(t / T)
        # waist (base) position, the legs and other non-upper joints: position and
        # velocity jump removed with the quintic (eq. 3.14 extended by dv t)
        dp = prev_p[-1] - p0[-1]
        dv = (prev_p[-1] - prev_p[-2]) / dt - (p0[-1] - p0[-2]) / dt
        base_pos = base_pos + (dp[None] + dv[None] * t[:, None]) * fade[:, None]
        oc = self.other_cols
        dq = prev_q[-1, oc] - q0[-1, oc]
        dqv = (prev_q[-1, oc] - prev_q[-2, oc]) / dt - (q0[-1, oc] - q0[-2, oc]) / dt
        q = q.copy()
        q[:, oc] += (dq[None] + dqv[None] * t[:, None]) * fade[:, None]
        # Both ends are inside the band, but the faded velocity term can carry a joint
        # the new plan holds at its band edge (G1's ankle roll) a little past it.
        q[:, oc] = np.clip(q[:, oc], self.robot.safe_lower[oc], self.robot.safe_upper[oc])
        # base orientation: the rotation jump faded out the same way
        base_quat = _fade_rotation(base_quat, prev_r[-1], r0[-1], fade)
        # upper body: the Pollard tracking filter from the previous end state
        uc = self.upper_cols
        robot = self.robot
        q[:, uc] = pollard_track(q[:, uc], dt, prev_q[-1, uc],
                                 (prev_q[-1, uc] - prev_q[-2, uc]) / dt,
                                 robot.safe_lower[uc], robot.safe_upper[uc],
                                 robot.safe_velocity[uc] * (1 - 1e-4),
                                 target_before=q0[:, uc])
        jumps = {"waist_m": round(float(np.linalg.norm(dp)), 6),
                 "waist_speed_m_s": round(float(np.linalg.norm(dv)), 6),
                 "legs_rad": round(float(np.abs(dq).max()) if len(dq) else 0.0, 6),
                 "upper_rad": round(float(np.abs(prev_q[-1, uc] - q0[-1, uc]).max()), 6),
                 "blend_s": round(float(T), 4)}
        return q, base_pos, base_quat, jumps

    def _window_choreography(self, j, tempo):
        """(choreography, tempo map, local anchor index of segment j) of a window of
        the dance: from the last clean anchor at least one segment back (the previous
        segment is re-planned at its own tempo, as the thesis recomputes the waist from
        before the previous segment's last STEP) to the first clean anchor at least one
        segment ahead (look-ahead for the ZMP filter); a clean anchor has no STEP or
        SQUAT across it. The window starts one frame before its first anchor so that
        anchor is a keypose of the window and takes its own tempo; the feet start where
        the grafted motion had them there (the last STAND state, §E); the first
        segment's window starts at the dance's start, its feet where the choreography
        starts them. None when the window would be the whole dance (the full plan is
        used)."""
        from stylemotion.temporal.kinematics import BatchKinematics, quat_to_matrix, yaw_of
        from stylemotion.temporal.scaling import source_effort_weights

        chor, rate = self.chor, self.rate
        tol = 2.0 / rate
        anchors = np.concatenate([[0.0], self.keyposes_s, [chor.duration_s]])

        def clean(t):
            return not any(a < t - tol and b > t + tol for a, b in
                           [(st.t0, st.tf) for st in chor.steps]
                           + [(q.start_s, q.end_s) for q in chor.squats])

        w = next((i for i in range(j - 1, 0, -1) if clean(anchors[i])), 0)
        e = next((i for i in range(j + 2, len(anchors) - 1) if clean(anchors[i])),
                 len(anchors) - 1)
        if w == 0 and e == len(anchors) - 1:
            return None
        i0 = max(int(np.floor(anchors[w] * rate + 1e-9)) - 1, 0) if w else 0
        i1 = min(int(np.ceil(anchors[e] * rate - 1e-9)), chor.n_frames - 1)
        lo, hi = i0 / rate, i1 / rate
        span = hi - lo

        def shift(t):
            return float(np.clip(float(t) - lo, 0.0, span))

        def inside(t0, t1):
            return t0 >= lo - tol and t1 <= hi + tol

        if w == 0:
            start_feet = chor.start_feet
        else:
            kin = BatchKinematics(self.robot)
            whole = self.motion()
            f = int(np.clip(round((self.segments[w].start_s - (anchors[w] - lo)) * rate), 0,
                            whole.n_frames - 1))
            R, p = kin.joint_poses(whole.base_pos[f:f + 1],
                                   quat_to_matrix(whole.base_quat[f:f + 1]), whole.q[f:f + 1])
            start_feet = {}
            for side in ("left", "right"):
                Rf, pf = kin.frame_poses(R, p, self.robot.role_frame(f"{side}_foot"))
                start_feet[side] = (np.array([pf[0, 0], pf[0, 1], 0.0]), float(yaw_of(Rf)[0]))
        steps = [replace(st, t0=shift(st.t0), tf=shift(st.tf), t1=shift(st.t1))
                 for st in chor.steps if inside(st.t0, st.tf)]
        squats = [replace(q, time_s=shift(q.time_s), start_s=shift(q.start_s),
                          end_s=shift(q.end_s)) for q in chor.squats if inside(q.start_s, q.end_s)]
        stands = [(shift(a), shift(b)) for a, b in chor.stands if b > lo and a < hi]
        kp_idx = [k for k in range(self.n_keyposes) if w - 1 <= k <= e - 2]
        kp = [shift(self.keyposes_s[k]) for k in kp_idx]
        m = chor.source_motion
        src = RobotMotion(rate_hz=rate, base_pos=m.base_pos[i0:i1 + 1],
                          base_quat=m.base_quat[i0:i1 + 1], joint_names=m.joint_names,
                          q=m.q[i0:i1 + 1])
        # the whole dance's effort lowering, sliced: a window lowers an arm exactly as
        # the full plan does (and does not search for it again)
        effort = source_effort_weights(chor, self.robot)
        sub = replace(chor, duration_s=span, steps=steps, stands=stands,
                      effort_weights=None if effort is None
                      else (effort[0], effort[1][i0:i1 + 1]),
                      squats=squats, keyposes_s=np.asarray(kp, float),
                      upper=_ShiftedSpline(chor.upper, lo, hi),
                      base_rot=chor.base_rot[i0:i1 + 1], heading=chor.heading[i0:i1 + 1],
                      start_feet=start_feet, source_motion=src, modifications=[],
                      beats_s=np.asarray([shift(b) for b in chor.beats_s if lo <= b <= hi]))
        # global segment g (from anchor g) is local segment g - w + lead
        lead = 1 if w else 0
        tempi = list(self.tempi[w:j]) + [float(tempo)]
        if lead:           # the one-frame lead-in plays at the window's first tempo
            tempi = tempi[:1] + tempi
        tmap = tempo_map_for(tempi)
        self.last_plan = f"window {w}-{e}"
        return sub, tmap, j - w + lead, (w, e)

    def _blend_duration(self, frames) -> float:
        """The new segment's first STAND and STEP (eq. 3.14's interval), in output
        time: from the source choreography, scaled by the segment's tempo; at least
        a tenth of a second, at most the segment."""
        j = len(self.segments)
        src_a = 0.0 if j == 0 else self.keyposes_s[j - 1]
        src_b = self.chor.duration_s if j >= self.n_keyposes else self.keyposes_s[j]
        tempo_len = (frames[-1] - frames[0] + 1) / self.rate
        scale_ = tempo_len / max(src_b - src_a, 1e-9)
        steps = [st for st in self.chor.steps if st.t0 >= src_a - 1e-9 and st.t0 < src_b]
        end_src = steps[0].tf if steps else src_b
        T = (min(end_src, src_b) - src_a) * scale_
        return float(np.clip(T, 0.1, max(tempo_len, 0.1)))

    def motion(self, n_segments: int | None = None) -> RobotMotion:
        """The grafted motion so far (or of its first ``n_segments``: what a live show
        sent before it stopped)."""
        parts, segments = self._parts[:n_segments], self.segments[:n_segments]
        if not parts:
            raise StylemotionError("no segment generated yet")
        m = RobotMotion(rate_hz=self.rate,
                        base_pos=np.vstack([p.base_pos for p in parts]),
                        base_quat=np.vstack([p.base_quat for p in parts]),
                        joint_names=self.robot.joint_names,
                        q=np.vstack([p.q for p in parts]))
        m.metadata.update({"robot": self.robot.name,
                           "tempi": list(self.tempi[:n_segments]),
                           "segments": [s.to_dict() for s in segments]})
        return m

    def run(self, tempo_for_segment) -> RobotMotion:
        """Every remaining segment; ``tempo_for_segment(j)`` gives segment j's tempo."""
        while not self.done:
            self.next_segment(tempo_for_segment(len(self.segments)))
        return self.motion()

    def report(self, n_segments: int | None = None) -> dict:
        """The run's figures (of its first ``n_segments``; none: zeros)."""
        segments = self.segments[:n_segments]
        m = self.motion(n_segments) if segments else None
        # each keypose reached, where the capture has it and where the grafted motion
        # puts it (a segment starts or ends on one): generate's report has these too
        reached = {}
        for s in segments:
            for k, t in ((s.first_keypose, s.start_s), (s.last_keypose, s.end_s)):
                if 0 <= k < self.n_keyposes:
                    reached[k] = t
        order = sorted(reached)
        return {"robot": self.robot.name, "tempo_map": [list(e) for e in self.tempo_map()],
                "keyposes_source_s": [round(float(self.keyposes_s[k]), 6) for k in order],
                "keyposes_output_s": [round(float(reached[k]), 6) for k in order],
                "duration_s": round(m.duration_s, 6) if m else 0.0,
                "segments": [s.to_dict() for s in segments],
                "max_angle_ratio": round(AngleLimit().max_ratio(m, self.robot), 6) if m else 0.0,
                "max_velocity_ratio": (round(SpeedLimit().max_ratio(m, self.robot), 6)
                                       if m else 0.0),
                # a sole flat within 5 mm of the floor: how fast it moves (generate's too)
                "max_sole_slide_mps": (round(float(max(
                    v.max() for v in sole_slides(m, self.robot).values())), 6) if m else 0.0),
                "compute_s": round(sum(s.compute_s for s in segments), 4)}


class _ShiftedSpline:
    """The upper-body spline seen from a window starting at source time ``offset``."""

    def __init__(self, spline, offset: float, end: float):
        self.spline, self.offset = spline, float(offset)
        self.start_s = max(spline.start_s - offset, 0.0)
        self.end_s = min(spline.end_s, end) - offset
        self.joint_names = spline.joint_names

    def layer_values(self, times_s, derivative: int = 0):
        return self.spline.layer_values(np.asarray(times_s, float) + self.offset,
                                        derivative=derivative)

    def __getattr__(self, name):
        return getattr(self.spline, name)


def schedule_tempo(schedule, segment: int) -> float:
    """Tempo of segment ``segment`` (starting at keypose segment - 1) under a schedule
    [(first_keypose, ratio), ...], as the temporal scaling reads a tempo map."""
    from stylemotion.temporal.timeline import segment_tempi

    if not list(schedule):
        raise StylemotionError("the tempo schedule is empty")
    return float(segment_tempi(max(int(segment), 1), list(schedule))[int(segment)])


def tempo_map_for(tempi) -> list[tuple[int, float]]:
    """A tempo map that gives segment g the tempo ``tempi[g]`` under
    ``segment_tempi`` (which is the reference: it is checked, not assumed). Segment 0
    (before the first keypose) and segment 1 share an entry: if they differ, the map
    re-times segment 0 (used when segment 0 is already played)."""
    from stylemotion.temporal.timeline import segment_tempi

    tempi = [float(x) for x in tempi]
    for shift in (1, 0):          # key of segment g: g - 1 (keypose it starts at), or g
        entries = []
        for g, s_ in enumerate(tempi):
            key = max(g - shift, 0)
            if entries and entries[-1][0] == key:
                entries[-1] = (key, s_)
            elif not entries or entries[-1][1] != s_:
                entries.append((key, s_))
        got = segment_tempi(max(len(tempi), 2), entries)[:len(tempi)]
        if np.allclose(got, tempi):
            return entries
    if len(tempi) >= 2 and tempi[0] != tempi[1]:
        # the lead-in and the first keypose segment share one entry: when segment 1
        # is planned the lead-in has been played already, so its plan may be re-timed
        return tempo_map_for([tempi[1]] + tempi[1:])
    raise StylemotionError("this tempo sequence cannot be written as a tempo map")


def _fade_rotation(quats, prev_end, new_start, fade):
    """quats (T, 4) w,x,y,z with the rotation prev_end * new_start^-1 applied with
    weight ``fade`` (1 -> 0)."""
    from scipy.spatial.transform import Rotation

    def rot(qw):
        qw = np.atleast_2d(qw)
        return Rotation.from_quat(qw[:, [1, 2, 3, 0]])

    delta = (rot(prev_end) * rot(new_start).inv()).as_rotvec()[0]
    fixed = Rotation.from_rotvec(fade[:, None] * delta[None]) * rot(quats)
    xyzw = fixed.as_quat()
    out = xyzw[:, [3, 0, 1, 2]]
    return out * np.where(np.sum(out * quats, axis=1) < 0, -1.0, 1.0)[:, None]


__all__ = ["OnlineGenerator", "SegmentInfo", "choreography_of", "pollard_track", "quintic",
           "schedule_tempo", "tempo_map_for"]
