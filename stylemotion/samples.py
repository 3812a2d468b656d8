"""Synthetic performances with exact ground truth (the project's own data).

``folk_dance`` builds a folk-dance-like capture on the common skeleton together with
what an analysis should find in it (keyposes, STEP/STAND, SQUAT). ``ring_toss`` builds
right-handed ring-toss demonstrations of three synthetic players. Nobody was captured:
every frame comes from the kinematic model below, and the result is labelled
``synthetic`` in ``capture.metadata``.

Kinematics: a ~1.70 m performer as a tree of rigid segments. The torso, head and arms
are forward kinematics of angles (so every bone keeps its length exactly), the legs are
two-link IK from the hip to an ankle that follows a planned foot trajectory, with the
knee bending forward. Stance feet are flat and fixed on the floor; swing feet follow a
smooth lift (zero velocity and acceleration at lift-off and landing).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.optimize import brentq
from scipy.spatial.transform import Rotation

from stylemotion.capture.model import Capture
from stylemotion.defaults import RATE_HZ
from stylemotion.skeleton import COMMON_JOINTS, JOINT_INDEX

__all__ = ["SampleTruth", "Sample", "folk_dance", "ring_toss", "BODY", "whole_body_speed"]


# --------------------------------------------------------------------------- body
@dataclass(frozen=True)
class Body:
    """Segment dimensions (metres) of the synthetic 1.70 m performer."""
    pelvis_z: float = 1.00          # standing pelvis joint height
    hip: tuple = (0.0, 0.09, -0.08)  # left hip in the pelvis frame (right: y mirrored)
    spine: tuple = (-0.01, 0.0, 0.10)
    chest: tuple = (0.0, 0.0, 0.20)
    neck: tuple = (0.0, 0.0, 0.16)
    head: tuple = (0.02, 0.0, 0.13)
    shoulder: tuple = (-0.01, 0.18, 0.13)  # left shoulder in the chest frame
    thigh: float = 0.44
    shin: float = 0.43
    ankle_z: float = 0.08           # ankle joint height with the foot flat
    toe: tuple = (0.14, 0.0, -0.05)  # toe in the foot frame (flat foot: toe z = 0.03)
    upper_arm: float = 0.29
    forearm: float = 0.26
    hand: float = 0.09
    height_m: float = 1.70          # standing height (head top), for metadata


BODY = Body()
_HOME = {"left": np.array([-0.03, 0.10]), "right": np.array([-0.03, -0.10])}
_PELVIS_AHEAD = 0.03                 # pelvis sits this far ahead of the ankles' midpoint


@dataclass
class SampleTruth:
    """Ground truth of a synthetic capture (times in seconds from the first frame).

    steps: {"foot": "left"|"right", "start_s" (lift-off), "end_s" (landing),
    "landing_xy": ankle x, y at landing, "height_m": ankle lift above its stance height}.
    stands: {"start_s", "end_s"}: both feet flat on the floor.
    squats: {"time_s" (maximum depth), "start_s", "end_s", "depth_m" (pelvis lowering)}.
    """
    bpm: float
    beats_s: np.ndarray
    keypose_times_s: np.ndarray
    steps: list[dict] = field(default_factory=list)
    stands: list[dict] = field(default_factory=list)
    squats: list[dict] = field(default_factory=list)
    beat_offset_s: float = 0.0

    def to_dict(self) -> dict:
        out = asdict(self)
        out["beats_s"] = [float(t) for t in self.beats_s]
        out["keypose_times_s"] = [float(t) for t in self.keypose_times_s]
        return _plain(out)


@dataclass
class Sample:
    capture: Capture
    truth: SampleTruth
    name: str


def _plain(value):
    """JSON-ready copy (numpy scalars and arrays to Python)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.ndarray):
        return _plain(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    return value


# ------------------------------------------------------------------ time profiles
def _quintic(u):
    """Smooth 0→1 with zero velocity and acceleration at both ends."""
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


def _bump(u):
    """0→1→0 on [0, 1], peak 1 at 0.5, zero velocity and acceleration at the ends."""
    u = np.clip(u, 0.0, 1.0)
    return 64.0 * (u * (1.0 - u)) ** 3


def _swing_path_parameter(u, stride: float, height: float):
    """Path parameter (0..1) of a swing foot at normalised time u.

    The ankle path is a parabolic arch over the stride (lift 4 h sigma (1 - sigma));
    the foot travels along it with a quintic arc-length profile, so its speed is a
    single hump, zero (with zero acceleration) at lift-off and at landing.
    """
    grid = np.linspace(0.0, 1.0, 401)
    pts = np.column_stack([stride * grid, 4.0 * height * grid * (1.0 - grid)])
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    return np.interp(_quintic(u) * arc[-1], arc, grid)


def whole_body_speed(capture: Capture) -> np.ndarray:
    """Mean joint speed (m/s) per frame, central differences (Shiratori's measure)."""
    vel = np.gradient(capture.positions, 1.0 / capture.rate_hz, axis=0)
    return np.linalg.norm(vel, axis=2).mean(axis=1)


# ------------------------------------------------------------------- arm geometry
# An arm pose is (theta, phi, psi, alpha, beta) in degrees, in the chest frame of the
# LEFT arm: theta = upper-arm angle from hanging straight down, phi = its azimuth
# (0 forward, 90 out to the side), psi = direction of the elbow bend around the upper
# arm (0 = towards increasing theta), alpha = elbow flexion, beta = wrist flexion.
# The right arm uses the mirror image (phi and psi negated). The spherical frame
# (u, e_theta, e_phi) is defined for every angle, so poses interpolate without jumps.
_ARM_POSES = {
    "down":      (12.0, 25.0, 0.0, 18.0, 5.0),
    "hip":       (42.0, 100.0, 180.0, 105.0, 10.0),
    "overhead":  (160.0, 55.0, 0.0, 20.0, 10.0),
    "side":      (88.0, 85.0, 0.0, 12.0, 0.0),
    "forward":   (82.0, 15.0, -60.0, 35.0, 15.0),
    "elbow_up":  (105.0, 80.0, 0.0, 115.0, 0.0),
    "chest":     (55.0, 20.0, -90.0, 95.0, 0.0),
    "diagonal":  (128.0, 70.0, 20.0, 30.0, 5.0),
}
_KEY_ARM_POSES = tuple(k for k in _ARM_POSES if k != "down")


def _arm_dirs(theta, phi, psi, alpha, beta, side: str):
    """Unit directions (F, 3) of upper arm, forearm and hand in the chest frame."""
    if side == "right":
        phi, psi = -phi, -psi
    th, ph, ps, al, be = (np.radians(a) for a in (theta, phi, psi, alpha, beta))
    st, ct, sp, cp = np.sin(th), np.cos(th), np.sin(ph), np.cos(ph)
    u = np.stack([st * cp, st * sp, -ct], axis=-1)
    e_th = np.stack([ct * cp, ct * sp, st], axis=-1)
    e_ph = np.stack([-sp, cp, np.zeros_like(sp)], axis=-1)
    b = np.cos(ps)[..., None] * e_th + np.sin(ps)[..., None] * e_ph
    f = np.cos(al)[..., None] * u + np.sin(al)[..., None] * b
    g = -np.sin(al)[..., None] * u + np.cos(al)[..., None] * b
    h = np.cos(be)[..., None] * f + np.sin(be)[..., None] * g
    return u, f, h


def _hand_point(pose, side: str) -> np.ndarray:
    """Wrist position relative to the shoulder (chest frame) of one pose, for spacing."""
    u, f, _ = _arm_dirs(*(np.array([a]) for a in pose), side=side)
    return (BODY.upper_arm * u + BODY.forearm * f)[0]


# ---------------------------------------------------------------- legs, feet, FK
def _leg_ik(hip, ankle, pole, thigh, shin):
    """Knee positions (F, 3) for hips and ankles (F, 3), the knee bending towards pole."""
    d_vec = ankle - hip
    d = np.linalg.norm(d_vec, axis=1)
    if np.any(d > thigh + shin - 1e-3) or np.any(d < abs(thigh - shin) + 0.05):
        raise RuntimeError(
            f"synthetic leg out of reach (hip-ankle {d.min():.3f}..{d.max():.3f} m, "
            f"leg {thigh + shin:.3f} m): the dance plan is infeasible")
    e = d_vec / d[:, None]
    x = (thigh ** 2 - shin ** 2 + d ** 2) / (2.0 * d)
    r = np.sqrt(np.maximum(thigh ** 2 - x ** 2, 0.0))
    n = pole - np.sum(pole * e, axis=1)[:, None] * e
    n /= np.linalg.norm(n, axis=1)[:, None]
    return hip + x[:, None] * e + r[:, None] * n


def _rot(axis: str, deg) -> Rotation:
    return Rotation.from_euler(axis, np.asarray(deg, dtype=float).reshape(-1, 1), degrees=True)


def _assemble(t, pelvis_pos, pelvis_yaw, torso, arms, ankles, foot_pitch, foot_yaw):
    """World joint positions (F, 21, 3) from the planned trajectories.

    torso: dict of angle arrays (degrees) spine_pitch, spine_roll, chest_yaw,
    chest_pitch, head_pitch, head_yaw. arms: {"left"|"right": (F, 5) pose angles}.
    ankles / foot_pitch: {"left"|"right": (F, 3) / (F,)}; foot_yaw: {side: degrees}.
    """
    b = BODY
    n = len(t)
    pos = np.zeros((n, len(COMMON_JOINTS), 3))

    def put(name, value):
        pos[:, JOINT_INDEX[name]] = value

    r_pelvis = _rot("z", pelvis_yaw)
    r_spine = r_pelvis * _rot("x", torso["spine_roll"]) * _rot("y", torso["spine_pitch"])
    r_chest = r_spine * _rot("z", torso["chest_yaw"]) * _rot("y", torso["chest_pitch"])
    r_neck = r_chest * _rot("y", torso["head_pitch"]) * _rot("z", torso["head_yaw"])
    put("pelvis", pelvis_pos)
    spine = pelvis_pos + r_pelvis.apply(b.spine)
    chest = spine + r_spine.apply(b.chest)
    neck = chest + r_chest.apply(b.neck)
    put("spine", spine)
    put("chest", chest)
    put("neck", neck)
    put("head", neck + r_neck.apply(b.head))
    pelvis_fwd = r_pelvis.apply([1.0, 0.0, 0.0])
    for side, sign in (("left", 1.0), ("right", -1.0)):
        shoulder = chest + r_chest.apply(np.array(b.shoulder) * [1, sign, 1])
        a = arms[side]
        u, f, h = _arm_dirs(a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4], side=side)
        elbow = shoulder + r_chest.apply(b.upper_arm * u)
        wrist = elbow + r_chest.apply(b.forearm * f)
        put(f"{side}_shoulder", shoulder)
        put(f"{side}_elbow", elbow)
        put(f"{side}_wrist", wrist)
        put(f"{side}_hand", wrist + r_chest.apply(b.hand * h))
        hip = pelvis_pos + r_pelvis.apply(np.array(b.hip) * [1, sign, 1])
        r_foot = _rot("z", np.full(n, foot_yaw[side])) * _rot("y", foot_pitch[side])
        foot_fwd = r_foot.apply([1.0, 0.0, 0.0]) * [1, 1, 0]
        knee = _leg_ik(hip, ankles[side], pelvis_fwd + foot_fwd, b.thigh, b.shin)
        put(f"{side}_hip", hip)
        put(f"{side}_knee", knee)
        put(f"{side}_ankle", ankles[side])
        put(f"{side}_toe", ankles[side] + r_foot.apply(b.toe))
    return pos


def _jitter(rng, t, amp_deg: float, count: int = 4):
    """Small smooth mocap-like wobble (degrees), zero at t = 0."""
    out = np.zeros_like(t)
    for _ in range(count):
        f = rng.uniform(0.4, 2.5)
        out += rng.uniform(0.3, 1.0) * amp_deg / count * np.sin(2 * np.pi * f * t) * \
            np.sign(rng.uniform(-1, 1))
    return out


# ------------------------------------------------------------------- folk dance
_TORSO_KEYS = ("spine_pitch", "spine_roll", "chest_yaw", "chest_pitch", "head_pitch",
               "head_yaw", "pelvis_yaw")


def _random_torso(rng) -> np.ndarray:
    lim = np.array([7.0, 5.0, 12.0, 4.0, 10.0, 15.0, 5.0])
    return rng.uniform(-1.0, 1.0, size=len(lim)) * lim + np.array([3, 0, 0, 0, 0, 0, 0])


def _random_arm(rng, name: str) -> np.ndarray:
    base = np.array(_ARM_POSES[name])
    return base + rng.uniform(-1.0, 1.0, 5) * np.array([8.0, 8.0, 10.0, 10.0, 8.0])


def _keypose_arms(rng, count: int) -> list[dict]:
    """Arm poses per keypose, each clearly different from the one before."""
    poses, prev = [], {"left": np.array(_ARM_POSES["down"]),
                       "right": np.array(_ARM_POSES["down"])}
    for _ in range(count):
        for _attempt in range(200):
            cand = {s: _random_arm(rng, str(rng.choice(_KEY_ARM_POSES)))
                    for s in ("left", "right")}
            moves = [np.linalg.norm(_hand_point(cand[s], s) - _hand_point(prev[s], s))
                     for s in ("left", "right")]
            if min(moves) > 0.12 and sum(moves) > 0.5:
                break
        poses.append(cand)
        prev = cand
    return poses


def folk_dance(bpm: float = 100.0, cycles: int = 4, seed: int = 0) -> Sample:
    """A folk-dance-like synthetic capture with its exact ground truth.

    This is the project's own synthetic data (nobody was captured), labelled
    ``synthetic`` in ``capture.metadata`` together with the truth.

    Structure: a lead-in of 1.5 beats from a relaxed standing pose, then ``cycles``
    cycles of 8 beats (2 bars of 4), then a final keypose and a lead-out of 1.5 beats
    back to the relaxed pose. Keyposes fall on every second beat (beats 1 and 3 of
    each bar, a few ms of timing jitter): the whole body slows to a stop there (speed
    ~ (t - t_key)^2), holding the posture for about 0.1-0.2 s, and moves clearly in
    between (arms between distinct poses, with a finer oscillating layer on top).
    Between two keyposes one foot steps (feet alternate left, right, ...): per cycle
    forward / side, then back home, so the dance stays in place. A squat (pelvis down
    8-15 cm, zero vertical speed at its start, bottom and end) reaches its maximum
    depth at beat 1 of every bar. Tempos from 60 to 140 BPM work.

    The seed changes the arm and torso keyposes, stride lengths, step heights, squat
    depths, timing jitter and a small smooth mocap-like wobble of the upper body; the
    truth always describes the generated frames exactly.
    """
    bpm = float(bpm)
    cycles = int(cycles)
    if not 30.0 <= bpm <= 200.0:
        raise ValueError("bpm must be between 30 and 200")
    if cycles < 1:
        raise ValueError("cycles must be at least 1")
    rng = np.random.default_rng(seed)
    b = BODY
    period = 60.0 / bpm
    lead = 1.5 * period
    n_key = 4 * cycles + 1
    key_t = lead + 2.0 * period * np.arange(n_key) + rng.uniform(-0.004, 0.004, n_key)
    duration = key_t[-1] + 1.5 * period
    n_frames = int(round(duration * RATE_HZ)) + 1
    t = np.arange(n_frames) / RATE_HZ
    duration = t[-1]
    beat_offset = 0.5 * period
    beats = beat_offset + period * np.arange(int(np.floor((duration - beat_offset) / period)) + 1)

    # ---- upper body: keyframes at 0, the keyposes, the end; quintic in between
    knot_t = np.concatenate([[0.0], key_t, [duration]])
    arm_keys = [{"left": np.array(_ARM_POSES["down"]), "right": np.array(_ARM_POSES["down"])}]
    arm_keys += _keypose_arms(rng, n_key)
    arm_keys.append({"left": np.array(_ARM_POSES["down"]), "right": np.array(_ARM_POSES["down"])})
    torso_keys = [np.zeros(len(_TORSO_KEYS))] + [_random_torso(rng) for _ in range(n_key)] \
        + [np.zeros(len(_TORSO_KEYS))]
    for name in ("pelvis_yaw", "chest_yaw"):      # lead-in keeps the heading at +x
        torso_keys[1][_TORSO_KEYS.index(name)] = 0.0
    seg = np.clip(np.searchsorted(knot_t, t, side="right") - 1, 0, len(knot_t) - 2)
    tau = (t - knot_t[seg]) / (knot_t[seg + 1] - knot_t[seg])
    w = _quintic(tau)[:, None]
    env = (np.sin(np.pi * tau) ** 2)[:, None]
    arms = {}
    for side in ("left", "right"):
        start = np.array([k[side] for k in arm_keys])
        value = start[seg] + (start[seg + 1] - start[seg]) * w
        # finer layer: an oscillation of elbow, wrist and arm azimuth inside each
        # segment, phased so that its velocity adds to the main motion at mid-segment
        # (an off-beat speed dip then falls half a beat away from any beat).
        n_seg = len(knot_t) - 1
        m = 2
        sign = np.where(start[1:] - start[:-1] >= 0.0, 1.0, -1.0)
        amp = rng.uniform(6.0, 11.0, (n_seg, 5)) * np.array([0.3, 0.6, 0.0, 1.0, 1.0]) * sign
        osc = np.sin(2 * np.pi * m * tau - np.pi * m)[:, None]
        value = value + amp[seg] * env * osc
        value = value + np.stack([_jitter(rng, t, 0.03) for _ in range(5)], axis=1)
        arms[side] = value
    tk = np.array(torso_keys)
    torso_v = tk[seg] + (tk[seg + 1] - tk[seg]) * w
    # No wobble on the heading angles: the first frames must face exactly +x (readers
    # turn a capture by the hips' and shoulders' heading over its first 0.25 s).
    torso = {k: torso_v[:, i] + (_jitter(rng, t, 0.02) if "yaw" not in k else 0.0)
             for i, k in enumerate(_TORSO_KEYS)}

    # ---- lower body: one step per keypose-to-keypose segment, feet alternate
    feet = {s: _HOME[s].copy() for s in ("left", "right")}
    ankle_xy = {s: np.tile(_HOME[s], (n_frames, 1)) for s in ("left", "right")}
    lift = {s: np.zeros(n_frames) for s in ("left", "right")}
    pitch = {s: np.zeros(n_frames) for s in ("left", "right")}
    pelvis_xy = np.zeros((n_frames, 2))
    stand_centres = [(_HOME["left"] + _HOME["right"]) / 2]
    steps = []
    for c in range(cycles):
        stride = rng.uniform(0.18, 0.25)
        width = rng.uniform(0.13, 0.20)
        if c % 2 == 0:
            plan = [("left", [stride, 0.0]), ("right", [0.0, -width]),
                    ("left", [0.0, 0.0]), ("right", [0.0, 0.0])]
        else:
            plan = [("left", [0.0, width]), ("right", [-stride, 0.0]),
                    ("left", [0.0, 0.0]), ("right", [0.0, 0.0])]
        for k, (side, off) in enumerate(plan):
            i = 4 * c + k
            t0, t1 = key_t[i], key_t[i + 1]
            span = t1 - t0
            dur = min(0.5 * span, 0.75) * rng.uniform(0.95, 1.05)
            mid = 0.5 * (t0 + t1) + rng.uniform(-0.01, 0.01)
            s_start, s_end = mid - dur / 2, mid + dur / 2
            height = rng.uniform(0.08, 0.12)
            p0 = feet[side].copy()
            p1 = _HOME[side] + np.array(off)
            u = (t - s_start) / dur
            inside = (t > s_start) & (t < s_end)
            sigma = _swing_path_parameter(u, np.linalg.norm(p1 - p0), height)
            sel = t > s_start
            ankle_xy[side][sel] = (p0 + (p1 - p0) * sigma[:, None])[sel]
            arc = 4.0 * sigma * (1.0 - sigma)
            lift[side] += np.where(inside, height * arc, 0.0)
            pitch[side] += np.where(inside, 10.0 * arc, 0.0)
            feet[side] = p1
            other = "right" if side == "left" else "left"
            # weight shift: the pelvis leans a little towards the stance foot
            centre0 = stand_centres[-1]
            centre1 = (feet["left"] + feet["right"]) / 2
            stand_centres.append(centre1)
            seg_in = (t >= t0) & (t <= t1)
            su = _quintic((t - t0) / span)[:, None]
            shift = 0.12 * (feet[other] - (centre0 + centre1) / 2) * \
                np.where(inside, _bump(u), 0.0)[:, None]
            pelvis_xy[seg_in] = (centre0 + (centre1 - centre0) * su + shift)[seg_in]
            steps.append({"foot": side, "start_s": float(s_start), "end_s": float(s_end),
                          "landing_xy": [float(p1[0]), float(p1[1])],
                          "height_m": float(height)})
    home_centre = (_HOME["left"] + _HOME["right"]) / 2
    pelvis_xy[t < key_t[0]] = home_centre
    pelvis_xy[t > key_t[-1]] = stand_centres[-1]
    pelvis_xy = pelvis_xy + [_PELVIS_AHEAD, 0.0]

    # ---- squats: maximum depth at beat 1 of every bar (keyposes 0, 2, 4, ...); the
    # pelvis goes down from the keypose before and is back up at the keypose after, so
    # its vertical speed is zero at every keypose and peaks between them.
    squat_drop = np.zeros(n_frames)
    squats = []
    for i in range(0, n_key, 2):
        depth = rng.uniform(0.08, 0.15)
        k = key_t[i]
        k0 = key_t[i - 1] if i > 0 else 0.0
        k1 = key_t[i + 1] if i + 1 < n_key else duration
        before = (t > k0) & (t <= k)
        after = (t > k) & (t < k1)
        squat_drop[before] = depth * _quintic((t[before] - k0) / (k - k0))
        squat_drop[after] = depth * (1.0 - _quintic((t[after] - k) / (k1 - k)))
        squats.append({"time_s": float(k), "start_s": float(k0),
                       "end_s": float(k1), "depth_m": float(depth)})

    pelvis_pos = np.column_stack([pelvis_xy, b.pelvis_z - squat_drop])
    ankles = {s: np.column_stack([ankle_xy[s], b.ankle_z + lift[s]]) for s in ankle_xy}
    yaw_out = rng.uniform(3.0, 8.0)
    positions = _assemble(t, pelvis_pos, torso["pelvis_yaw"], torso, arms, ankles, pitch,
                          {"left": yaw_out, "right": -yaw_out})

    stands, prev_end = [], 0.0
    for s in steps:
        stands.append({"start_s": prev_end, "end_s": s["start_s"]})
        prev_end = s["end_s"]
    stands.append({"start_s": prev_end, "end_s": float(duration)})

    truth = SampleTruth(bpm=bpm, beats_s=beats, keypose_times_s=key_t, steps=steps,
                        stands=stands, squats=squats, beat_offset_s=float(beat_offset))
    name = f"folk_dance_{bpm:g}bpm_{cycles}c_seed{seed}"
    capture = Capture(positions=positions, rate_hz=RATE_HZ, metadata=_metadata(
        name, n_frames, truth.to_dict(),
        {"kind": "folk_dance", "bpm": bpm, "cycles": cycles, "seed": seed}))
    return Sample(capture=capture, truth=truth, name=name)


def _metadata(name: str, n_frames: int, truth: dict, generator: dict) -> dict:
    return {
        "source": f"stylemotion.samples ({name})",
        "source_format": "synthetic",
        "synthetic": True,
        "note": "the project's own synthetic data; nobody was captured",
        "source_frames": int(n_frames),
        "source_rate_hz": RATE_HZ,
        "units": "m",
        "up_axis": "z",
        "joint_map": {j: j for j in COMMON_JOINTS},
        "gaps_filled": [],
        "height_m": BODY.height_m,
        "generator": generator,
        "truth": truth,
    }


# -------------------------------------------------------------------- ring toss
# Three right-handed synthetic players after the thesis' Fig. 4.14-4.16: A takes the
# ring back slightly and releases high in front with little bending; B takes it back
# lower, bends deeper and releases lower in front; C takes it back slowly and widely
# and throws from the side with a deep bend and a strong twist.
# Each value is (mean, standard deviation over demonstrations).
RING_GOAL_M = 2.5
_PLAYERS = {
    "A": {"ready": ((35, 5), (10, 5), (-60, 8), (85, 6), (0, 4)),
          "aim": ((30, 4), (80, 6), (-20, 8), (60, 6), (-25, 5)),
          "finish": ((112, 5), (6, 4), (0, 6), (12, 4), (10, 4)),
          "bend_aim": (4, 1.5), "bend_finish": (7, 2), "twist_aim": (-8, 2.5),
          "twist_finish": (5, 2), "stance": (0, 2), "takeback_s": (0.50, 0.04),
          "release_s": (0.34, 0.03)},
    "B": {"ready": ((30, 5), (5, 5), (-50, 8), (75, 6), (0, 4)),
          "aim": ((32, 4), (165, 5), (0, 8), (20, 5), (-15, 5)),
          "finish": ((78, 5), (2, 4), (0, 6), (15, 4), (5, 4)),
          "bend_aim": (15, 2), "bend_finish": (20, 2.5), "twist_aim": (-14, 3),
          "twist_finish": (6, 2), "stance": (6, 2), "takeback_s": (0.60, 0.05),
          "release_s": (0.38, 0.03)},
    "C": {"ready": ((40, 5), (25, 5), (-40, 8), (80, 6), (0, 4)),
          "aim": ((72, 5), (132, 6), (10, 8), (50, 6), (-30, 5)),
          "finish": ((88, 5), (38, 5), (0, 6), (20, 4), (5, 4)),
          "bend_aim": (20, 2.5), "bend_finish": (25, 2.5), "twist_aim": (-34, 4),
          "twist_finish": (14, 3), "stance": (25, 3), "takeback_s": (1.00, 0.07),
          "release_s": (0.44, 0.04)},
}
_HOLD_S = 0.4


def _quintic_track(t, knot_t, values):
    """Piecewise quintic through (knot_t, values (K, D)): stops (zero velocity and
    acceleration) at every knot."""
    seg = np.clip(np.searchsorted(knot_t, t, side="right") - 1, 0, len(knot_t) - 2)
    tau = (t - knot_t[seg]) / (knot_t[seg + 1] - knot_t[seg])
    return values[seg] + (values[seg + 1] - values[seg]) * _quintic(tau)[:, None]


def _ring_landing(p, v, g=9.8):
    """Where a ring leaving at p with velocity v lands on the floor (no drag)."""
    disc = v[2] ** 2 + 2 * g * p[2]
    flight = (v[2] + np.sqrt(max(disc, 0.0))) / g
    return p[:2] + v[:2] * flight


def _ring_throw(player: dict, rng, release_scale: float | None = None):
    draw = lambda spec: rng.normal(spec[0], spec[1])          # noqa: E731
    arm = {k: np.array([draw(x) for x in player[k]]) for k in ("ready", "aim", "finish")}
    bend = (draw(player["bend_aim"]), draw(player["bend_finish"]))
    twist = (draw(player["twist_aim"]), draw(player["twist_finish"]))
    stance = draw(player["stance"])
    d1 = max(0.25, draw(player["takeback_s"]))
    d2 = max(0.2, draw(player["release_s"]))
    return arm, bend, twist, stance, d1, d2


def _ring_capture(arm, bend, twist, stance, d1, d2, left_wobble, release_only=False):
    """Frames of one throw; ``release_only`` computes just the RELEASE frames (and
    one either side), for the aiming search."""
    b = BODY
    knot_t = np.array([0.0, _HOLD_S, _HOLD_S + d1, _HOLD_S + d1 + d2,
                       2 * _HOLD_S + d1 + d2])
    n_frames = int(round(knot_t[-1] * RATE_HZ)) + 1
    t = np.arange(n_frames) / RATE_HZ
    if release_only:
        t = t[(t >= knot_t[2] - 1.5 / RATE_HZ) & (t <= knot_t[3] + 1.5 / RATE_HZ)]
        n_frames = len(t)
    right = np.array([arm["ready"], arm["ready"], arm["aim"], arm["finish"], arm["finish"]])
    left_down = np.array(_ARM_POSES["down"]) + np.array([8.0, 10.0, 0.0, 10.0, 0.0])
    left = np.array([left_down, left_down, left_down + [10 + left_wobble, -15, 0, 15, 0],
                     left_down + [5, 10, 0, 5, 0], left_down + [5, 10, 0, 5, 0]])
    torso_v = np.zeros((5, len(_TORSO_KEYS)))
    torso_v[:, _TORSO_KEYS.index("spine_pitch")] = [2, 2, 0.6 * bend[0], 0.6 * bend[1],
                                                    0.6 * bend[1]]
    torso_v[:, _TORSO_KEYS.index("chest_pitch")] = [0, 0, 0.4 * bend[0], 0.4 * bend[1],
                                                    0.4 * bend[1]]
    torso_v[:, _TORSO_KEYS.index("chest_yaw")] = [0, 0, twist[0], twist[1], twist[1]]
    torso_v[:, _TORSO_KEYS.index("head_pitch")] = [0, 0, -0.5 * bend[0], -0.5 * bend[1],
                                                   -0.5 * bend[1]]
    torso_v[:, _TORSO_KEYS.index("head_yaw")] = [0, 0, -0.6 * twist[0], -0.6 * twist[1],
                                                 -0.6 * twist[1]]
    torso_v[:, _TORSO_KEYS.index("pelvis_yaw")] = stance
    arms = {"right": _quintic_track(t, knot_t, right), "left": _quintic_track(t, knot_t, left)}
    tv = _quintic_track(t, knot_t, torso_v)
    torso = {k: tv[:, i] for i, k in enumerate(_TORSO_KEYS)}
    # knees give a little with the bend (the pelvis sinks 2 mm per degree)
    sink = 0.002 * np.maximum(torso["spine_pitch"] + torso["chest_pitch"], 0.0)
    pelvis = np.column_stack([np.full(n_frames, (_HOME["left"][0] + _PELVIS_AHEAD)),
                              np.zeros(n_frames), b.pelvis_z - sink])
    ankles = {s: np.tile([*_HOME[s], b.ankle_z], (n_frames, 1)) for s in ("left", "right")}
    zeros = {s: np.zeros(n_frames) for s in ("left", "right")}
    positions = _assemble(t, pelvis, torso["pelvis_yaw"], torso, arms, ankles, zeros,
                          {"left": 5.0, "right": -5.0})
    return t, knot_t, positions


def ring_toss(player: str, n: int = 20, seed: int = 0) -> list[Capture]:
    """``n`` synthetic right-handed ring-toss demonstrations of player "A", "B" or "C".

    The project's own synthetic data (labelled ``synthetic`` in each capture's
    metadata): the performer stands facing +x with the goal RING_GOAL_M ahead on the
    x axis; each throw is READY (held) -> TAKEBACK -> AIM (the hand stops after being
    pulled back) -> RELEASE -> FINISH (the hand stops, extended towards the goal),
    then held. The players differ as in the thesis (see _PLAYERS); every throw draws
    its poses, bend, twist, stance and timing from the player's distribution, and the
    release duration is then set so the ring, leaving the hand at peak speed in a
    drag-free flight, lands near the goal (within the player's aim scatter).
    metadata["ring_toss"] holds the states' times, the release instant and the
    landing point.
    """
    key = str(player).upper()
    if key not in _PLAYERS:
        raise ValueError(f"unknown ring-toss player {player!r}: use A, B or C")
    if n < 1:
        raise ValueError("n must be at least 1")
    rng = np.random.default_rng([seed, ord(key)])
    hand = JOINT_INDEX["right_hand"]
    out = []
    for trial in range(int(n)):
        arm, bend, twist, stance, d1, d2 = _ring_throw(_PLAYERS[key], rng)
        wobble = rng.normal(0.0, 3.0)
        target = np.array([RING_GOAL_M, 0.0]) + rng.normal(0.0, 0.06, 2)   # aim scatter

        def landing(duration, phi, full=False):
            arm_now = dict(arm, finish=arm["finish"] + [0.0, phi, 0.0, 0.0, 0.0])
            t, knot_t, pos = _ring_capture(arm_now, bend, twist, stance, d1, duration,
                                           wobble, release_only=not full)
            vel = np.gradient(pos[:, hand], 1.0 / RATE_HZ, axis=0)
            rel = (t >= knot_t[2]) & (t <= knot_t[3])
            i = np.flatnonzero(rel)[np.argmax(np.linalg.norm(vel[rel], axis=1))]
            return _ring_landing(pos[i, hand], vel[i]), t[i], (t, knot_t, pos)

        # Aim like a thrower: the finishing arm azimuth sets the side-to-side direction,
        # the release duration the distance (shorter = faster hand = farther).
        def solve(fun, lo, hi, tol):
            f_lo, f_hi = fun(lo), fun(hi)
            if f_lo * f_hi > 0:
                grid = np.linspace(lo, hi, 7)
                return float(grid[np.argmin([abs(fun(g)) for g in grid])])
            return brentq(fun, lo, hi, xtol=tol)

        duration, phi = d2, 0.0
        for _round in range(2):
            phi = solve(lambda a: landing(duration, a)[0][1] - target[1], -60.0, 60.0, 0.2)
            duration = solve(lambda d: landing(d, phi)[0][0] - target[0], 0.12, 1.5, 2e-4)
        land, release_t, (t, knot_t, pos) = landing(duration, phi, full=True)
        # the hand is fastest in RELEASE (AIM comes just before peak speed): a take-back
        # as fast as the throw is slowed down (its timing does not change the flight)
        speed = np.linalg.norm(np.gradient(pos[:, hand], 1.0 / RATE_HZ, axis=0), axis=1)
        back = speed[(t >= knot_t[1]) & (t <= knot_t[2])].max()
        if back > 0.8 * speed.max() or back >= speed[(t >= knot_t[2]) & (t <= knot_t[3])].max():
            d1 *= back / (0.8 * speed[(t >= knot_t[2]) & (t <= knot_t[3])].max())
            land, release_t, (t, knot_t, pos) = landing(duration, phi, full=True)
        arm["finish"] = arm["finish"] + [0.0, phi, 0.0, 0.0, 0.0]
        name = f"ring_toss_{key}_{trial + 1:02d}"
        meta = _metadata(name, len(t), {}, {"kind": "ring_toss", "player": key,
                                            "trial": trial + 1, "seed": seed})
        meta.pop("truth")
        meta["ring_toss"] = {
            "player": key, "trial": trial + 1, "handedness": "right",
            "goal_xy": [RING_GOAL_M, 0.0],
            "states": {"READY": float(knot_t[1]), "AIM": float(knot_t[2]),
                       "FINISH": float(knot_t[3])},
            "tasks": [{"task": "TAKEBACK", "start_s": float(knot_t[1]), "end_s": float(knot_t[2])},
                      {"task": "RELEASE", "start_s": float(knot_t[2]), "end_s": float(knot_t[3])}],
            "release_s": float(release_t),
            "landing_xy": [float(land[0]), float(land[1])],
            "stance_yaw_deg": float(stance),
        }
        out.append(Capture(positions=pos, rate_hz=RATE_HZ, metadata=meta))
    return out
