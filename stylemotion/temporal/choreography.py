"""Choreography: the task sequence in robot space, at the source timing.

``build_choreography(sequence, source_motion, robot)`` measures every skill parameter
of the TaskSequence on the motion retargeted at the source tempo (so positions are the
robot's soles and base, not the performer's ankles and pelvis):

* RobotStep per STEP: times, start/landing sole position and yaw, middle point (normal
  step, eq. 3.12-3.13 with ``defaults.ROBOT_STEP_HEIGHT_M``, or stylistic: the robot
  sole at the captured middle time), swing height. Landing positions are the *targets*
  of the plan: the temporal scaling shrinks each STEP toward its start (eq. 3.3) and
  the next STEP of that foot starts wherever the foot actually is.
* RobotSquat per SQUAT: the base height profile (standing minus depth, min-jerk with
  zero speed and acceleration at the keyposes and ends), depth measured on the robot.
* the base orientation track and the feet's heading (to re-yaw the base when a STEP's
  turn is shrunk), the upper-body hierarchical B-spline, the keypose times.
* unsupported intervals (jumps, a knee on the floor): the robot holds a STAND there
  (its feet stay where they are); ``modifications`` says so, and the floor pattern
  after each one is moved rigidly onto the feet the robot kept
  (_reanchor_after_unsupported).
* standing height: the base level with both feet on the floor (a jump's flight does
  not count).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from stylemotion import defaults
from stylemotion.easing import minimum_jerk
from stylemotion.errors import StylemotionError
from stylemotion.temporal.kinematics import BatchKinematics, quat_to_matrix, yaw_of


@dataclass
class RobotStep:
    index: int
    foot: str                  # the swinging foot
    t0: float
    tf: float
    r0: np.ndarray             # (3,) sole at lift-off as measured (z = 0)
    yaw0: float
    rf: np.ndarray             # (3,) landing target (z = 0)
    yawf: float
    t1: float                  # middle point (eq. 3.11)
    r1: np.ndarray
    height: float              # swing height h (sole above the floor at the middle point)
    stylistic: bool
    # the stylistic middle point as an offset from the straight start-landing line at
    # fraction u of the swing, so it follows a shrunk stride (eq. 3.3) and height (3.4)
    mid_u: float = 0.5
    mid_offset: np.ndarray = field(default_factory=lambda: np.zeros(3))

    @property
    def label(self) -> str:
        return f"STEP {self.index + 1} ({self.foot})"


@dataclass
class RobotSquat:
    index: int
    time_s: float
    start_s: float
    end_s: float
    depth_m: float
    start_depth_m: float = 0.0
    end_depth_m: float = 0.0

    @property
    def label(self) -> str:
        return f"SQUAT {self.index + 1}"


@dataclass
class Choreography:
    robot: str
    rate_hz: float
    duration_s: float
    steps: list[RobotStep]
    stands: list[tuple[float, float]]
    squats: list[RobotSquat]
    standing_height_m: float       # base z when standing
    keyposes_s: np.ndarray
    upper: object                  # HierarchicalSpline of the robot's upper-body joints
    base_rot: np.ndarray           # (F, 3, 3) source base orientation
    heading: np.ndarray            # (F,) mean yaw of the feet in the source motion
    start_feet: dict               # side -> (pos (3,), yaw) at t = 0
    source_motion: object          # the retargeted RobotMotion (baseline, other joints)
    modifications: list = field(default_factory=list)
    beats_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    # (effort fraction, (F, N) blend weights towards the default posture) of the source
    # postures (temporal.effort), found once per choreography and reused at every tempo
    # and by every on-line window (a window carries its slice); None until first needed
    effort_weights: tuple | None = field(default=None, repr=False, compare=False)

    @property
    def n_frames(self) -> int:
        return int(self.base_rot.shape[0])


def _planned_yaw(yaw: np.ndarray, steps, rate: float) -> np.ndarray:
    """A foot's yaw track (F,) with each of its STEPs' swings turning as temporal
    scaling plans them (lift-off yaw to landing yaw, minimum jerk: lower.feet) instead
    of as the retargeted foot turned in the air. The source heading is measured on
    these, so that the waist, which keeps its yaw relative to the feet's heading,
    does not copy a swinging foot's wobble (a walk's toe-out swing turned TALOS's
    pelvis at 5 rad/s against feet whose STEPs had shrunk) and a STEP danced as the
    performer did leaves the waist exactly the performer's."""
    out = np.array(yaw, dtype=float)
    times = np.arange(len(out)) / rate
    for st in steps:
        inside = (times > st.t0 + 1e-9) & (times < st.tf - 1e-9)
        if not inside.any():
            continue
        y0 = st.yaw0
        yf = y0 + float(np.angle(np.exp(1j * (st.yawf - y0))))
        u = (times[inside] - st.t0) / max(st.tf - st.t0, 1e-9)
        out[inside] = y0 + (yf - y0) * minimum_jerk(u)
    return out


def _held_yaw(yaw: np.ndarray, unsupported, rate: float) -> np.ndarray:
    """A foot's yaw track (F,) held from where the capture's last unsupported interval
    starts when the capture ends in it (a foot in the air at the end: the robot keeps
    both feet down to the end). The waist keeps its yaw relative to the feet's
    heading; without this, a walk's last lifted foot spun G1's pelvis at 10 rad/s over
    the feet it kept down (a 0.7 m ZMP spike). (Inside the capture the performer's
    feet land again, and the heading of a spin or a jump is the dance's.)"""
    out = np.array(yaw, dtype=float)
    n = len(out)
    for u in unsupported:
        a = max(int(np.floor(u.start_s * rate)), 0)
        if int(np.ceil(u.end_s * rate)) >= n - 1 and a < n - 1:
            out[a + 1:] = out[a]
    return out


def _unwrap_near(value: float, ref: float) -> float:
    return ref + float(np.angle(np.exp(1j * (value - ref))))


def _rot2(theta: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def _reanchor_after_unsupported(steps, unsupported, pos_at, yaw_at, end_s: float) -> None:
    """The robot holds a STAND through an unsupported interval (a jump, a knee on the
    floor), so whatever the performer travelled or turned there is not danced: the
    floor pattern after it is moved rigidly (a rotation and a translation on the
    floor) so that the performer's feet, where they next stand after the interval,
    land on the feet the robot kept (best fit of both feet: their mean turn and their
    midpoint). Without this the first STEPs after a travelling jump try to catch up
    metres of floor in one stride. In place, on the RobotSteps (time order)."""
    intervals = sorted(unsupported, key=lambda u: u.start_s)
    if not intervals:
        return
    theta, shift = 0.0, np.zeros(2)      # robot floor = rot(theta) source + shift
    starts = [float(u.start_s) for u in intervals]
    for k, u in enumerate(intervals):
        robot, src = {}, {}
        for side in ("left", "right"):
            before = [st for st in steps if st.foot == side and st.tf <= u.start_s + 1e-6]
            after = [st for st in steps if st.foot == side and st.t0 >= u.end_s - 1e-6]
            if before:     # the robot's foot: its last landing, already re-anchored
                robot[side] = (before[-1].rf[:2].copy(), before[-1].yawf)
            else:
                p0 = pos_at(side, 0.0)[:2]
                robot[side] = (_rot2(theta) @ p0 + shift, yaw_at(side, 0.0) + theta)
            # where the performer's foot next stands: when it next lifts (its next
            # STEP, or the next unsupported interval), or at the end
            later = [t for t in starts[k + 1:] if t >= u.end_s] + [end_s]
            t_next = min(([after[0].t0] if after else []) + later)
            src[side] = (pos_at(side, t_next)[:2], yaw_at(side, t_next))
        turn = [robot[s_][1] - src[s_][1] for s_ in ("left", "right")]
        theta_new = turn[0] + 0.5 * float(np.angle(np.exp(1j * (turn[1] - turn[0]))))
        mid_r = 0.5 * (robot["left"][0] + robot["right"][0])
        mid_s = 0.5 * (src["left"][0] + src["right"][0])
        shift = mid_r - _rot2(theta_new) @ mid_s
        R = _rot2(theta_new)
        for st in steps:
            if st.t0 < u.end_s - 1e-6 or (k + 1 < len(intervals)
                                           and st.t0 >= intervals[k + 1].end_s - 1e-6):
                continue
            for name in ("r0", "rf", "r1"):
                v = getattr(st, name).copy()
                v[:2] = R @ v[:2] + shift
                setattr(st, name, v)
            off = st.mid_offset.copy()
            off[:2] = R @ off[:2]
            st.mid_offset = off
            st.yaw0 += theta_new
            st.yawf += theta_new
        theta = theta_new


def build_choreography(sequence, source_motion, robot) -> Choreography:
    """Robot-space elements of ``sequence`` (a TaskSequence) measured on
    ``source_motion`` (the capture retargeted onto ``robot`` at the source tempo)."""
    if sequence.upper is None:
        raise StylemotionError("the task sequence has no upper-body splines: analyse the "
                               "capture together with its retargeted robot motion")
    robot.check_joint_names(source_motion.joint_names)
    motion = source_motion
    rate = motion.rate_hz
    n = motion.n_frames
    kin = BatchKinematics(robot)
    base_rot = quat_to_matrix(motion.base_quat)
    R, p = kin.joint_poses(motion.base_pos, base_rot, motion.q)
    # The waist's orientation is the performer's (the retargeting's pelvis target), not
    # the one the retargeting IK settled for at the capture's tempo: that IK trades it
    # away where a leg at its speed bound cannot follow a swing foot (a walk's pelvis
    # flung 0.2-0.45 rad within 40 ms, 12 rad/s, where the performer's turns 1.8 rad/s),
    # and temporal scaling re-solves the legs at each tempo anyway. The feet above are
    # the IK's (where the robot really stood).
    wanted = motion.metadata.get("base_rot_target")
    if wanted is not None and np.shape(wanted) == base_rot.shape:
        base_rot = np.array(wanted, dtype=float)
    feet = {}
    for side in ("left", "right"):
        Rf, pf = kin.frame_poses(R, p, robot.role_frame(f"{side}_foot"))
        feet[side] = (pf, np.unwrap(yaw_of(Rf)))

    def at(track, t):
        return np.interp(t, motion.times, track)

    def pos_at(side, t):
        pf = feet[side][0]
        return np.array([at(pf[:, k], t) for k in range(3)])

    h_normal = float(robot.config.get("temporal", {}).get("step_height_m",
                                                          defaults.ROBOT_STEP_HEIGHT_M))
    steps = []
    for k, s in enumerate(sorted(sequence.steps, key=lambda s: s.start_s)):
        side = s.foot
        r0 = pos_at(side, s.start_s)
        rf = pos_at(side, s.end_s)
        r0[2] = rf[2] = 0.0
        yaw0 = float(at(feet[side][1], s.start_s))
        yawf = float(at(feet[side][1], s.end_s))
        i0, i1 = int(round(s.start_s * rate)), int(round(s.end_s * rate))
        z = feet[side][0][i0:i1 + 1, 2]
        measured_h = float(z.max()) if len(z) else h_normal
        if s.stylistic:
            t1 = float(s.mid_time_s)
            r1 = pos_at(side, t1)
            r1[2] = max(r1[2], 0.01)
            u = (t1 - s.start_s) / max(s.end_s - s.start_s, 1e-9)
            offset = r1 - (r0 + u * (rf - r0))
            height = float(r1[2])
        else:
            t1 = 0.5 * (s.start_s + s.end_s)
            height = h_normal
            r1 = np.array([(r0[0] + rf[0]) / 2, (r0[1] + rf[1]) / 2, height])
            u, offset = 0.5, np.array([0.0, 0.0, height])
        steps.append(RobotStep(index=k, foot=side, t0=float(s.start_s), tf=float(s.end_s),
                               r0=r0, yaw0=yaw0, rf=rf, yawf=yawf, t1=t1, r1=r1,
                               height=height if s.stylistic else h_normal,
                               stylistic=bool(s.stylistic), mid_u=float(u),
                               mid_offset=offset))
        del measured_h

    # Base height: standing level and each squat's depth measured on the robot's base.
    base_z = motion.base_pos[:, 2]
    standing = float(np.percentile(base_z, 98.0))
    # A dance with jumps lifts the base in flight: standing is the level with both feet
    # on the floor (else the held STANDs ask for a waist above the straight leg).
    down = ((feet["left"][0][:, 2] < 0.01) & (feet["right"][0][:, 2] < 0.01))
    if down.sum() >= max(int(rate * 0.5), 3):
        standing = min(standing, float(np.percentile(base_z[down], 98.0)))
    src_stand = sequence.middle.standing_height_m
    squats = []
    for k, q in enumerate(sorted(sequence.squats, key=lambda q: q.time_s)):
        depth = standing - float(at(base_z, q.time_s))
        if depth <= 0.005:
            continue
        ratio = depth / max(q.depth_m, 1e-6)
        squats.append(RobotSquat(index=len(squats), time_s=float(q.time_s),
                                 start_s=float(q.start_s), end_s=float(q.end_s),
                                 depth_m=depth, start_depth_m=q.start_depth_m * ratio,
                                 end_depth_m=q.end_depth_m * ratio))
    del src_stand

    mods = []
    for u in sequence.unsupported:
        mods.append({"task": f"unsupported {u.start_s:.2f}-{u.end_s:.2f} s", "phase": "build",
                     "what": "held STAND", "by": 0.0,
                     "note": f"{u.reason}: the robot keeps both feet down and only the upper "
                             "body and waist move"})
    stands = [(float(s.start_s), float(s.end_s)) for s in sequence.stands]
    # the feet's mean heading as a circular mean: the two unwrapped yaw tracks can sit
    # on branches 2 pi apart (a spin in the air), and their plain mean is then pi off
    yl, yr = (_held_yaw(_planned_yaw(feet[side][1], [st for st in steps if st.foot == side],
                                     rate), sequence.unsupported, rate)
              for side in ("left", "right"))
    heading = np.unwrap(yl + 0.5 * np.angle(np.exp(1j * (yr - yl))))
    _reanchor_after_unsupported(steps, sequence.unsupported, pos_at,
                                lambda side, t: float(at(feet[side][1], t)), motion.duration_s)
    start_feet = {side: (np.array([feet[side][0][0, 0], feet[side][0][0, 1], 0.0]),
                         float(feet[side][1][0])) for side in ("left", "right")}
    return Choreography(robot=robot.name, rate_hz=rate, duration_s=motion.duration_s,
                        steps=steps, stands=stands, squats=squats,
                        standing_height_m=standing,
                        keyposes_s=np.asarray(sequence.keypose_times_s, float),
                        upper=sequence.upper, base_rot=base_rot, heading=heading,
                        start_feet=start_feet, source_motion=motion, modifications=mods,
                        beats_s=np.asarray(sequence.beats_s, float))


__all__ = ["Choreography", "RobotStep", "RobotSquat", "build_choreography", "replace"]
