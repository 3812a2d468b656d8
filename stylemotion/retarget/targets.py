"""What the robot should do, frame by frame: the performer scaled to the robot.

Pelvis and feet scale by the leg-length ratio, hands and elbows by the arm-length ratio
relative to the shoulders. Feet the capture shows on the floor are pinned for the whole
contact (flat, at the position and yaw where the contact starts); between contacts the
swing follows the capture, blended so that it leaves and reaches the pins smoothly.
The feet keep a minimum stance width (``min_stance_width``): a performer's feet may
stand together or walk on a line, a robot's wider hips then put its feet and shins
inside each other; a foot landing too near the standing one lands farther out, and
crossed feet pointing the same way are uncrossed (a robot's legs cannot cross).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import gaussian_filter1d, maximum_filter1d
from scipy.spatial.transform import Rotation

from stylemotion.easing import minimum_jerk
from stylemotion.errors import StylemotionError
from stylemotion.retarget import contacts as contact_mod
from stylemotion.robot.capsules import segment_distance

KINDS = ("foot", "pelvis", "chest", "hand", "elbow", "forearm", "head")
SIDES = ("left", "right")


@dataclass
class Target:
    """One task: make ``frame`` follow ``pos`` (F,3) and/or ``rot`` (F,3,3).

    ``relative_to``: a frame whose position is subtracted (hands, elbows follow the
    shoulder-relative vector). ``weight_pos`` (3,) per world axis, ``weight_rot``.
    """
    name: str
    kind: str
    frame: str
    pos: np.ndarray | None
    rot: np.ndarray | None
    weight_pos: np.ndarray
    weight_rot: float
    relative_to: str | None = None
    contact: np.ndarray | None = None   # feet: (F,) bool
    reach: float | None = None          # hands/elbows: the robot's reach from the shoulder


@dataclass
class Targets:
    rate_hz: float
    leg_scale: float
    arm_scale: float
    tasks: list[Target]
    measures: dict = field(default_factory=dict)
    # (F, n_joints) posture the IK is pulled towards (default posture, arms on their
    # selected IK branch) and (n_joints,) the weight of that pull; None: default posture.
    posture: np.ndarray | None = None
    posture_weight: np.ndarray | None = None

    def by_kind(self, kind: str) -> list[Target]:
        return [t for t in self.tasks if t.kind == kind]


def required_joints(robot) -> list[str]:
    """Common-skeleton joints the robot's target map needs from a capture."""
    need = {"left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
            "left_toe", "right_toe"}
    for entry in robot.config.get("retarget", {}).get("targets", []):
        kind, joint = entry["kind"], entry["joint"]
        side = joint.split("_")[0]
        need.add(joint)
        if kind in ("hand", "elbow", "forearm"):
            need.update({f"{side}_shoulder", f"{side}_elbow", f"{side}_hand"})
        elif kind == "pelvis":
            need.update({"spine"})
        elif kind == "chest":
            need.update({"left_shoulder", "right_shoulder", "neck", "chest"})
        elif kind == "head":
            need.update({"left_shoulder", "right_shoulder", "neck", "head"})
    return sorted(need)


def check_capture(capture, robot) -> None:
    """StylemotionError when the capture lacks (or has gaps in) joints the map needs."""
    missing, gaps = [], []
    for joint in required_joints(robot):
        if joint not in capture.joint_names:
            missing.append(joint)
            continue
        track = capture.joint(joint)
        if not np.isfinite(track).any():
            missing.append(joint)
        elif not np.isfinite(track).all():
            gaps.append(joint)
    meta = capture.metadata or {}
    source = meta.get("source_path") or meta.get("source")
    if missing:
        raise StylemotionError(
            f"the capture has no track for {', '.join(missing)}, which retargeting to "
            f"{robot.name} needs: map those joints when importing the capture", path=source)
    if gaps:
        raise StylemotionError(
            f"the capture has gaps (missing frames) in {', '.join(gaps)}: fill them on import",
            path=source)
    if capture.n_frames < 2:
        raise StylemotionError(f"the capture has {capture.n_frames} frame(s); a motion needs "
                               "at least two", path=source)


def default_pos_of(robot, frame: str) -> np.ndarray:
    robot.kinematics(robot.default_configuration())
    return robot.data.oMf[robot.frame_id(frame)].translation.copy()


def target_unit(v: np.ndarray) -> np.ndarray:
    return _unit(v)


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, 1e-9)


def axes_frame(y_axis: np.ndarray, z_hint: np.ndarray) -> np.ndarray:
    """(F,3,3) rotations with y along ``y_axis`` and z as close to ``z_hint`` as allowed."""
    y = _unit(y_axis)
    z = _unit(z_hint - np.sum(z_hint * y, axis=-1, keepdims=True) * y)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=-1)


def elbow_on_circle(hand: np.ndarray, elbow_dir: np.ndarray, upper: float, fore: float,
                    side: str) -> np.ndarray:
    """(F,3) elbow positions (shoulder-relative) of a two-link arm (``upper``, ``fore``)
    whose hand is at ``hand`` (F,3), swivelled towards ``elbow_dir`` (F,3). Where the
    swivel is undefined (the performer's arm straight) it fades to elbow down and out."""
    d = np.linalg.norm(hand, axis=1)
    axis = hand / np.maximum(d, 1e-9)[:, None]
    dc = np.clip(d, abs(upper - fore) + 1e-6, upper + fore)
    x = (upper ** 2 - fore ** 2 + dc ** 2) / (2 * dc)
    r = np.sqrt(np.maximum(upper ** 2 - x ** 2, 0.0))
    lateral = 1.0 if side == "left" else -1.0
    fallback = np.broadcast_to(np.array([0.0, 0.5 * lateral, -1.0]), hand.shape)

    def perp(v):
        return v - np.sum(v * axis, axis=1, keepdims=True) * axis

    cue = perp(_unit(elbow_dir)) + 0.05 * perp(fallback)
    return x[:, None] * axis + r[:, None] * _unit(cue)


def rot_z(yaw: np.ndarray) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.zeros(np.shape(yaw) + (3, 3))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1] = c, -s, s, c
    out[..., 2, 2] = 1.0
    return out


def rot_y(pitch: np.ndarray) -> np.ndarray:
    c, s = np.cos(pitch), np.sin(pitch)
    out = np.zeros(np.shape(pitch) + (3, 3))
    out[..., 0, 0], out[..., 0, 2], out[..., 2, 0], out[..., 2, 2] = c, s, -s, c
    out[..., 1, 1] = 1.0
    return out


def yaw_of(rot: np.ndarray) -> np.ndarray:
    return np.arctan2(rot[..., 1, 0], rot[..., 0, 0])


def upright(rot: np.ndarray) -> np.ndarray:
    """Remove the performer's habitual tilt: the mean tilt (the rotation left once the
    heading is taken out) over the whole capture counts as upright."""
    tilt = np.einsum("fji,fjk->fik", rot_z(yaw_of(rot)), rot)
    mean_tilt = Rotation.from_matrix(tilt).mean().as_matrix()
    return rot @ mean_tilt.T


def _unwrap_blend(values: np.ndarray, contact: np.ndarray, pinned: np.ndarray) -> np.ndarray:
    """Per frame: ``pinned`` during contacts; in between, ``values`` shifted by an offset
    that goes linearly from (pin - value) at lift-off to (pin - value) at landing, so
    the track is continuous at both ends. values/pinned (F, k)."""
    out = values.copy()
    n = len(values)
    out[contact] = pinned[contact]
    for s, e in contact_mod.runs(~contact):
        before, after = s - 1, e + 1
        off_a = pinned[before] - values[before] if before >= 0 else None
        off_b = pinned[after] - values[after] if after < n else None
        if off_a is None and off_b is None:
            continue
        if off_a is None:
            off_a = off_b
        if off_b is None:
            off_b = off_a
        u = (np.arange(s, e + 1) - before) / float(after - before)
        out[s:e + 1] = values[s:e + 1] + (1 - u)[:, None] * off_a + u[:, None] * off_b
    return out


def _foot_values(j, side, contact, pelvis_forward, scale_xy, leg_scale, measures):
    """(F, 5) ankle x, y, z (scaled, above the floor), yaw and pitch of one foot."""
    ankle, toe = j(f"{side}_ankle"), j(f"{side}_toe")
    along = toe - ankle
    # The foot's heading from ankle to toe; a pointed foot (toe under the ankle)
    # has none, so it fades to the pelvis' heading as the projection shrinks.
    flat = along[:, :2]
    length = np.linalg.norm(flat, axis=1)
    w = np.clip((length - 0.04) / 0.05, 0.0, 1.0)[:, None]
    heading = w * flat / np.maximum(length, 1e-9)[:, None] + (1 - w) * pelvis_forward
    yaw = np.unwrap(np.arctan2(heading[:, 1], heading[:, 0]))
    elevation = np.arctan2(along[:, 2], np.linalg.norm(along[:, :2], axis=1))
    ref = np.median(elevation[contact]) if contact.any() else np.median(elevation)
    pitch = np.clip(-(elevation - ref), -0.6, 0.6)
    raw = scale_xy(ankle)
    raw[:, 2] = leg_scale * (ankle[:, 2] - measures["ankle_floor_m"][side])
    return np.column_stack([raw, yaw, pitch])


# A swing foot travels (x, y, yaw) only while its sole is not flat within this height
# of the floor (its highest corner above it): it lifts before it moves and stops
# before it comes down flat, as the scaled swings do
# (temporal.lower.TOUCHDOWN_CLEARANCE_M). A performer's foot comes down at a shallow
# angle (the sample's soles at 0.28-0.34 m/s within 2-5 mm of the floor on TALOS), which a
# sole on a real floor scuffs and a check counting a sole that near the floor as
# standing reads as a slide. 0: the performer's timing.
SWING_CLEARANCE_M = 0.01
# The re-timed travel speeds up and slows down over this share of it at each end (the
# speed at the middle is 1 / (1 - share) of a plain linear re-timing).
SWING_TRAVEL_RAMP = 0.25


def _travel_while_clear(track: np.ndarray, contact: np.ndarray, highest: np.ndarray,
                        clearance: float = None) -> np.ndarray:
    """``track`` (F, 5: x, y, z, yaw, pitch) with the horizontal travel and turn of each
    swing between two contacts re-timed into the frames where ``highest`` (F,), the
    sole's highest corner, is at least ``clearance`` above the floor (a heel or toe
    lifted counts: the foot rolls, it does not slide flat): the same path, the same
    height and pitch profile, the travel starting and ending at rest. A swing whose sole
    never clears that height (a foot slid along the floor) is left as the performer
    made it."""
    clearance = SWING_CLEARANCE_M if clearance is None else clearance
    out = track.copy()
    n = len(track)
    if clearance <= 0.0:
        return out
    for s, e in contact_mod.runs(~contact):
        before, after = s - 1, e + 1
        if before < 0 or after >= n:
            continue                # the capture starts or ends with this foot up
        clear = np.flatnonzero(highest[s:e + 1] >= clearance)
        if len(clear) < 2:
            continue
        a, b = s + clear[0], s + clear[-1]
        frames = np.arange(before, after + 1, dtype=float)
        # the warp's speed: a trapezoid over [a, b], integrated and scaled to the swing
        u = np.clip((frames - a) / float(b - a), 0.0, 1.0)
        speed = np.minimum(1.0, np.minimum(u, 1.0 - u) / SWING_TRAVEL_RAMP)
        speed[(frames < a) | (frames > b)] = 0.0
        warp = np.concatenate([[0.0], np.cumsum(0.5 * (speed[1:] + speed[:-1]))])
        warp = before + (after - before) * warp / warp[-1]
        for k in (0, 1, 3):
            out[before:after + 1, k] = np.interp(warp, frames, track[before:after + 1, k])
    return out


STANCE_WIDTH_CLEARANCE_M = 0.02   # leg capsules this far apart at the minimum width


# Feet whose yaws differ by less than this are uncrossed when crossed (they point the
# same way: crossed legs); turned further apart (a pivot, a spin) they are not.
UNCROSS_MAX_TURN_RAD = np.radians(45.0)


def min_stance_width(robot) -> float:
    """The narrowest distance between the feet, sideways, the robot may stand with:
    [retarget] min_stance_width_m, or the width at which its legs, parallel as in the
    default posture, keep STANCE_WIDTH_CLEARANCE_M between their closest capsules."""
    rcfg = robot.config.get("retarget", {})
    if "min_stance_width_m" in rcfg:
        return float(rcfg["min_stance_width_m"])
    from stylemotion.robot.capsules import LEG_COLLISION_PAIRS
    qfull = robot.default_configuration()
    robot.kinematics(qfull)
    feet = [robot.data.oMf[robot.frame_id(robot.role_frame(f"{s}_foot"))].translation
            for s in SIDES]
    default_width = float(abs(feet[0][1] - feet[1][1]))
    names = {c.name for c in robot.capsules}
    gaps = [robot.capsule_distance(qfull, a, b) for a, b in LEG_COLLISION_PAIRS
            if a in names and b in names]
    if not gaps:
        return 0.0
    return float(np.clip(default_width - min(gaps) + STANCE_WIDTH_CLEARANCE_M, 0.0,
                         default_width))


def foot_capsules_in_sole(robot) -> dict | None:
    """side -> (a, b, radius) of the foot's capsule in its sole frame, horizontal
    coordinates (the feet stand flat: a pair's distance is then a 2D one), or None if
    the robot has no foot capsules."""
    names = {c.name for c in robot.capsules}
    if not {"left_foot", "right_foot"} <= names:
        return None
    qfull = robot.default_configuration()
    robot.kinematics(qfull)
    out = {}
    for side in SIDES:
        cap = robot.capsule(f"{side}_foot")
        sole = robot.data.oMf[robot.frame_id(robot.role_frame(f"{side}_foot"))]
        link = robot.data.oMf[robot.frame_id(cap.link)]
        rel = sole.inverse() * link
        a, b = (rel.rotation @ np.asarray(p, float) + rel.translation for p in (cap.a, cap.b))
        out[side] = (a[:2], b[:2], float(cap.radius))
    return out


def _feet_gap(capsules, pos: dict, yaw: dict) -> float:
    """Distance between the foot capsules of feet at pos (xy) and yaw."""
    ends = {}
    for side in SIDES:
        a, b, _ = capsules[side]
        c, s = np.cos(yaw[side]), np.sin(yaw[side])
        R = np.array([[c, -s], [s, c]])
        ends[side] = (pos[side] + R @ a, pos[side] + R @ b)
    d = segment_distance(*ends["left"], *ends["right"])
    return d - capsules["left"][2] - capsules["right"][2]


def _capsule_deficit(capsules, p: dict, yaw: dict, side: str, shift_dir, clearance: float
                     ) -> float:
    """How much further ``side``'s foot must move along ``shift_dir`` (a unit xy
    vector) for the feet's capsules to keep ``clearance``: 0 if they do (feet turned
    out with their heels together, or in with their toes, can touch at a stance width
    that keeps parallel legs apart)."""
    def gap(extra):
        moved = dict(p)
        moved[side] = p[side] + extra * shift_dir
        return _feet_gap(capsules, moved, yaw)
    if gap(0.0) >= clearance:
        return 0.0
    lo, hi = 0.0, 0.05
    while gap(hi) < clearance and hi < 0.4:
        hi *= 2.0
    for _ in range(30):     # bisection (the gap grows as the feet move apart)
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if gap(mid) < clearance else (lo, mid)
    return hi


def _left_axis(yaw):
    return np.stack([-np.sin(yaw), np.cos(yaw)], axis=-1)


def _pin_frames(contact: np.ndarray, observed: np.ndarray) -> dict:
    """contact run start -> the frame whose pose pins it: the run's first frame the
    detector itself saw down (``observed``), else its first frame."""
    out = {}
    for s, e in contact_mod.runs(contact):
        seen = np.flatnonzero(observed[s:e + 1])
        out[s] = s + int(seen[0]) if len(seen) else s
    return out


def _stance_width_offsets(values: dict, contacts: dict, width: float, rate: float,
                          pin_at: dict, capsules: dict | None = None) -> dict:
    """side -> (F, 2) horizontal shifts that keep each foot at least ``width`` sideways
    (in the standing foot's frame) from the other, and a standing pair's foot
    ``capsules`` (foot_capsules_in_sole) STANCE_WIDTH_CLEARANCE_M apart: a contact that
    starts too near the other, standing foot is shifted out as a whole (its pin moves,
    it never slides); both starting together share the shift; a swing passing too near
    the standing foot bulges out smoothly, and vanishes at lift-off and landing."""
    n = len(contacts["left"])
    offsets = {side: np.zeros((n, 2)) for side in SIDES}
    if width <= 0:
        return offsets
    sign = {"left": 1.0, "right": -1.0}
    other = {"left": "right", "right": "left"}
    starts = sorted((s, side, e) for side in SIDES for s, e in contact_mod.runs(contacts[side]))
    done = set()
    for s, side, e in starts:
        if (s, side) in done:
            continue
        o = other[side]
        if not contacts[o][s]:
            continue          # landing from a flight: nothing stands to keep clear of
        o_run = next((a, b) for a, b in contact_mod.runs(contacts[o]) if a <= s <= b)
        p = {k: values[k][pin_at[k][a], :2] + offsets[k][s]
             for k, a in ((side, s), (o, o_run[0]))}
        together = o_run[0] == s
        yaw = (0.5 * (values["left"][s, 3] + values["right"][s, 3]) if together
               else values[o][s, 3])
        axis = _left_axis(yaw)
        sep = float((p["left"] - p["right"]) @ axis)
        # Crossed feet pointing the same way (a catwalk's cross-over) are uncrossed: the
        # legs cannot cross (walk_proud's put TALOS's shins 13 cm into each other). Feet
        # turned apart (a pivot, a spin) are kept on the side they are on: pushing one
        # round the other would take it out of the legs' reach.
        turned = abs(float(np.angle(np.exp(1j * (values[side][s, 3] - values[o][s, 3])))))
        side_of = 1.0 if sep >= 0 or turned < UNCROSS_MAX_TURN_RAD else -1.0
        deficit = max(width - side_of * sep, 0.0)
        if capsules is not None:
            direction = side_of * sign[side] * axis
            p_now = {side: p[side] + deficit * direction, o: p[o]}
            pinned_yaw = {k: values[k][pin_at[k][a], 3] for k, a in ((side, s), (o, o_run[0]))}
            deficit += _capsule_deficit(capsules, p_now, pinned_yaw, side, direction,
                                        STANCE_WIDTH_CLEARANCE_M)
        if deficit <= 0:
            continue
        if together:        # both feet start down here: each moves half
            done.add((s, o))
            for k in SIDES:
                run = next((a, b) for a, b in contact_mod.runs(contacts[k]) if a == s)
                offsets[k][run[0]:run[1] + 1] += side_of * sign[k] * 0.5 * deficit * axis
        else:
            offsets[side][s:e + 1] += side_of * sign[side] * deficit * axis
    # swings: the shift goes linearly from the pin's before to the pin's after, then any
    # frame still too near the standing foot is pushed out (a smooth bulge)
    smooth = max(1.0, 0.03 * rate)
    for side in SIDES:
        o = other[side]
        off = offsets[side]
        for a, b in contact_mod.runs(~contacts[side]):
            before, after = a - 1, b + 1
            off_a = off[before] if before >= 0 else (off[after] if after < n else 0.0)
            off_b = off[after] if after < n else off_a
            # eased (minimum jerk): a linear blend lands the foot with the shift's speed
            u = minimum_jerk((np.arange(a, b + 1) - before) / float(after - before))[:, None]
            off[a:b + 1] = (1 - u) * off_a + u * off_b
            pos = values[side][a:b + 1, :2] + off[a:b + 1]
            other_pos = values[o][a:b + 1, :2] + offsets[o][a:b + 1]
            axis = _left_axis(values[o][a:b + 1, 3])
            sep = sign[side] * np.einsum("fi,fi->f", pos - other_pos, axis)
            turned = np.abs(np.angle(np.exp(1j * (values[side][a:b + 1, 3]
                                                  - values[o][a:b + 1, 3]))))
            own = (sep >= 0) | (turned < UNCROSS_MAX_TURN_RAD)     # as the pins above
            deficit = np.where(contacts[o][a:b + 1],
                               np.maximum(width - np.where(own, sep, -sep), 0.0), 0.0)
            if not deficit.any():
                continue
            # out to the foot's own side, or to the side it crossed over to where the
            # feet are turned apart: each side's push is a smoothed upper envelope of
            # the deficit there
            bulge = np.zeros(len(deficit))
            for side_of in (1.0, -1.0):
                d = np.where(own == (side_of > 0), deficit, 0.0)
                if d.any():
                    bulge += side_of * gaussian_filter1d(maximum_filter1d(
                        d, int(4 * smooth) | 1, mode="nearest"), smooth, mode="nearest")
            # the bulge fades out toward a lift-off and a landing, not toward the
            # capture's first or last frame (a foot in the air there is held down)
            k = np.arange(b - a + 1)
            rise = (k + 1) if a > 0 else np.full(len(k), np.inf)
            fall = (b - a + 1 - k) if b < n - 1 else np.full(len(k), np.inf)
            taper = np.minimum(1.0, np.minimum(rise, fall) / (2 * smooth))
            bulge *= np.sin(0.5 * np.pi * taper) ** 2
            off[a:b + 1] += sign[side] * bulge[:, None] * axis
    return offsets


def _chain_length(robot, frames: list[str]) -> float:
    """Summed distances between consecutive frames with every joint at zero."""
    import pinocchio as pin
    q0 = pin.neutral(robot.model)
    robot.kinematics(q0)
    pts = [robot.data.oMf[robot.frame_id(f)].translation.copy() for f in frames]
    return float(sum(np.linalg.norm(b - a) for a, b in zip(pts[:-1], pts[1:])))


def performer_measures(capture, contacts: dict[str, np.ndarray],
                       settings=contact_mod.ContactSettings()) -> dict:
    j = capture.joint
    leg, arm, ankle_floor, toe_floor = [], [], {}, {}
    for side in SIDES:
        leg.append(np.median(np.linalg.norm(j(f"{side}_hip") - j(f"{side}_knee"), axis=1))
                   + np.median(np.linalg.norm(j(f"{side}_knee") - j(f"{side}_ankle"), axis=1)))
        ankle_floor[side], toe_floor[side] = contact_mod.floor_levels(
            j(f"{side}_ankle"), j(f"{side}_toe"), settings)
        if f"{side}_shoulder" in capture.joint_names and f"{side}_hand" in capture.joint_names \
                and np.isfinite(j(f"{side}_hand")).all():
            arm.append(np.median(np.linalg.norm(j(f"{side}_shoulder") - j(f"{side}_elbow"), axis=1))
                       + np.median(np.linalg.norm(j(f"{side}_elbow") - j(f"{side}_hand"), axis=1)))
    ankle_h = float(np.mean(list(ankle_floor.values())))
    hip_centre = 0.5 * (j("left_hip") + j("right_hip"))
    both = contacts["left"] & contacts["right"]
    heights = hip_centre[both, 2] if both.sum() > 0.1 * len(both) else hip_centre[:, 2]
    return {"leg_length_m": float(np.mean(leg)) + ankle_h,
            "arm_length_m": float(np.mean(arm)) if arm else float("nan"),
            "ankle_floor_m": ankle_floor, "toe_floor_m": toe_floor,
            "standing_hip_height_m": float(np.percentile(heights, 80))}


def build(capture, robot, settings=contact_mod.ContactSettings()) -> Targets:
    """The per-frame targets of every task in robot.toml's [[retarget.targets]]."""
    check_capture(capture, robot)
    rcfg = robot.config.get("retarget", {})
    j = capture.joint
    rate = float(capture.rate_hz)
    n = capture.n_frames
    contacts = {side: contact_mod.detect(j(f"{side}_ankle"), j(f"{side}_toe"), rate, settings)
                for side in SIDES}
    observed = {side: c.copy() for side, c in contacts.items()}
    if "pelvis" in capture.joint_names:
        contact_mod.fill_supported_gaps(contacts["left"], contacts["right"],
                                        j("pelvis")[:, 2], rate)
    # a contact a double-support gap extended back in time (the landing heel) is
    # pinned where the foot came to rest, not where the heel first touched
    pin_at = {side: _pin_frames(contacts[side], observed[side]) for side in SIDES}
    measures = performer_measures(capture, contacts, settings)
    robot_leg = _chain_length(robot, rcfg["leg_chain"])
    robot_arm = _chain_length(robot, rcfg["arm_chain"])
    leg_scale = robot_leg / measures["leg_length_m"]
    arm_scale = robot_arm / measures["arm_length_m"] if np.isfinite(measures["arm_length_m"]) \
        else leg_scale
    measures.update(robot_leg_length_m=robot_leg, robot_arm_length_m=robot_arm,
                    leg_scale=leg_scale, arm_scale=arm_scale)

    # The robot starts where the performer's hips start; the rest scales about there.
    hip_centre = 0.5 * (j("left_hip") + j("right_hip"))
    origin = np.array([hip_centre[0, 0], hip_centre[0, 1], 0.0])

    def scale_xy(p):
        out = p.copy()
        out[:, :2] = origin[:2] + leg_scale * (p[:, :2] - origin[:2])
        return out

    # Default robot frame orientations (standing, heading +x) the targets are relative to.
    robot.kinematics(robot.default_configuration())
    default_rot = {}
    default_pos = {}
    for entry in rcfg.get("targets", []):
        fid = robot.frame_id(entry["frame"])
        default_rot[entry["frame"]] = robot.data.oMf[fid].rotation.copy()
        default_pos[entry["frame"]] = robot.data.oMf[fid].translation.copy()
    shoulder_pos = {s: robot.data.oMf[robot.frame_id(robot.role_frame(f"{s}_shoulder"))]
                    .translation.copy() for s in SIDES}
    sole_local = robot.sole_corners_local

    lateral_hips = j("left_hip") - j("right_hip")
    pelvis_forward = _unit(np.column_stack([lateral_hips[:, 1], -lateral_hips[:, 0]]))
    foot_values = {side: _foot_values(j, side, contacts[side], pelvis_forward, scale_xy,
                                      leg_scale, measures) for side in SIDES}
    width = min_stance_width(robot)
    measures["min_stance_width_m"] = width
    for side, offset in _stance_width_offsets(foot_values, contacts, width, rate, pin_at,
                                              foot_capsules_in_sole(robot)).items():
        foot_values[side][:, :2] += offset
    tasks: list[Target] = []
    for entry in rcfg.get("targets", []):
        kind, joint, frame = entry["kind"], entry["joint"], entry["frame"]
        if kind not in KINDS:
            raise StylemotionError(f"retarget target {joint}: unknown kind '{kind}' "
                                   f"(one of {', '.join(KINDS)})", path=robot.source)
        wp = np.broadcast_to(np.asarray(entry.get("position_weight", 0.0), dtype=float),
                             (3,)).copy()
        wr = float(entry.get("orientation_weight", 0.0))
        pos = rot = relative = contact = reach = None
        side = joint.split("_")[0]
        R0 = default_rot[frame]
        if kind == "foot":
            contact = contacts[side]
            values = foot_values[side]
            pinned = values.copy()
            for s, e in contact_mod.runs(contact):
                k = pin_at[side][s]
                pinned[s:e + 1] = [values[k, 0], values[k, 1], 0.0, values[k, 3], 0.0]
            track = _unwrap_blend(values, contact, pinned)
            rot = rot_z(track[:, 3]) @ rot_y(track[:, 4]) @ R0
            highest = track[:, 2] + np.einsum("fij,cj->fci", rot, sole_local)[:, :, 2].max(axis=1)
            track = _travel_while_clear(track, contact, highest)
            rot = rot_z(track[:, 3]) @ rot_y(track[:, 4]) @ R0
            pos = track[:, :3]
            # Never below the floor: the lowest sole corner stays at z >= 0.
            corner_z = np.einsum("fij,cj->fci", rot, sole_local)[:, :, 2]
            pos[:, 2] = np.maximum(pos[:, 2], -corner_z.min(axis=1))
            pos[contact, 2] = np.maximum(0.0, -corner_z[contact].min(axis=1))
        elif kind == "pelvis":
            human = axes_frame(lateral_hips, j("spine") - hip_centre)
            rot = upright(human) @ R0
            pos = scale_xy(hip_centre)
            pos[:, 2] = default_pos[frame][2] + leg_scale * (
                hip_centre[:, 2] - measures["standing_hip_height_m"])
        elif kind == "chest":
            human = axes_frame(j("left_shoulder") - j("right_shoulder"), j("neck") - j("chest"))
            rot = upright(human) @ R0
            pos = scale_xy(j(joint))
        elif kind == "head":
            human = axes_frame(j("left_shoulder") - j("right_shoulder"), j("head") - j("neck"))
            rot = upright(human) @ R0
            pos = scale_xy(j(joint))
        elif kind == "forearm":
            # The forearm's direction (hand from elbow) at the robot's forearm length:
            # with the elbow's direction it fixes the upper-arm twist, which the hand's
            # position alone leaves to a local minimum.
            relative = robot.role_frame(f"{side}_elbow")
            reach = float(np.linalg.norm(default_pos[frame] - default_pos_of(robot, relative)))
            pos = reach * target_unit(j(f"{side}_hand") - j(f"{side}_elbow"))
        else:  # hand, elbow: shoulder-relative, arm ratio
            relative = robot.role_frame(f"{side}_shoulder")
            if kind == "hand":
                pos = arm_scale * (j(joint) - j(f"{side}_shoulder"))
                reach = robot_arm
            else:
                # The elbow where the robot's own arm puts it for the scaled hand target:
                # on the circle of elbow positions that reach the hand, at the swivel the
                # performer's elbow shows. A target off that circle (the performer's elbow
                # direction at the robot's upper-arm length) fights the hand and drags the
                # IK into a wrong humeral rotation.
                upper = float(np.linalg.norm(default_pos[frame] - shoulder_pos[side]))
                hand_frame = robot.role_frame(f"{side}_hand")
                fore = float(np.linalg.norm(default_pos_of(robot, hand_frame)
                                            - default_pos_of(robot, frame)))
                hand = arm_scale * (j(f"{side}_hand") - j(f"{side}_shoulder"))
                pos = elbow_on_circle(hand, j(joint) - j(f"{side}_shoulder"), upper, fore, side)
                reach = upper
        tasks.append(Target(name=f"{side}_forearm" if kind == "forearm" else joint, kind=kind, frame=frame, pos=pos, rot=rot,
                            weight_pos=wp, weight_rot=wr, relative_to=relative,
                            contact=contact, reach=reach))
    posture, posture_weight = _arm_posture(robot, tasks, rate)
    return Targets(rate_hz=rate, leg_scale=leg_scale, arm_scale=arm_scale, tasks=tasks,
                   measures=measures, posture=posture, posture_weight=posture_weight)


def _arm_posture(robot, tasks, rate):
    """The per-frame posture with each arm on its selected IK branch (see ``arms``) and
    the weights pulling the IK towards it (robot.toml [retarget] arm_reference_weight)."""
    from stylemotion.retarget import arms
    rcfg = robot.config.get("retarget", {})
    w_arm = float(rcfg.get("arm_reference_weight", 0.5))
    if w_arm <= 0 or not any(t.kind == "hand" for t in tasks):
        return None, None
    chest = next((t for t in tasks if t.kind == "chest" and t.rot is not None), None)
    F = len(tasks[0].pos)
    if chest is not None:
        chest_rot = chest.rot
    else:
        robot.kinematics(robot.default_configuration())
        chest_rot = np.repeat(robot.data.oMf[robot.frame_id(robot.role_frame("chest"))]
                              .rotation[None], F, axis=0)
    weights = {}
    for t in tasks:
        if t.kind in ("hand", "elbow"):
            weights[t.kind] = float(np.mean(t.weight_pos))
    posture = arms.reference(robot, tasks, chest_rot, rate,
                             weights=(weights.get("hand", 5.0), weights.get("elbow", 0.0),
                                      float(rcfg.get("posture_weight", 0.02))))
    if posture is None:
        return None, None
    weight = np.full(robot.n_joints, float(rcfg.get("posture_weight", 0.02)))
    moved = np.any(np.abs(posture - robot.default_q) > 0, axis=0)
    weight[moved] = w_arm
    return posture, weight
