"""BVH import: real Bandai captures, synthetic files of known geometry, presets, overrides."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import BANDAI, need_shared
from stylemotion.capture import load
from stylemotion.capture.normalise import up_rotation
from stylemotion.errors import StylemotionError
from stylemotion.skeleton import COMMON_JOINTS, PARENT

# ----------------------------------------------------------------- synthetic files

# The common skeleton standing in z-up metres, facing +x (left = +y): offsets from parents.
OFFSETS = {
    "pelvis": (0.0, 0.0, 0.0), "spine": (0.0, 0.0, 0.10), "chest": (0.0, 0.0, 0.15),
    "neck": (0.0, 0.0, 0.20), "head": (0.0, 0.0, 0.10),
    "left_shoulder": (0.0, 0.18, 0.15), "left_elbow": (0.0, 0.0, -0.28),
    "left_wrist": (0.0, 0.0, -0.25), "left_hand": (0.0, 0.0, -0.08),
    "right_shoulder": (0.0, -0.18, 0.15), "right_elbow": (0.0, 0.0, -0.28),
    "right_wrist": (0.0, 0.0, -0.25), "right_hand": (0.0, 0.0, -0.08),
    "left_hip": (0.0, 0.09, -0.05), "left_knee": (0.0, 0.0, -0.42),
    "left_ankle": (0.0, 0.0, -0.40), "left_toe": (0.14, 0.0, -0.06),
    "right_hip": (0.0, -0.09, -0.05), "right_knee": (0.0, 0.0, -0.42),
    "right_ankle": (0.0, 0.0, -0.40), "right_toe": (0.14, 0.0, -0.06),
}
END_SITES = {"head": (0.0, 0.0, 0.12), "left_hand": (0.0, 0.0, -0.05),
             "right_hand": (0.0, 0.0, -0.05), "left_toe": (0.04, 0.0, 0.0),
             "right_toe": (0.04, 0.0, 0.0)}
CHILDREN = {j: [c for c in COMMON_JOINTS if PARENT[c] == j] for j in COMMON_JOINTS}


def synthetic_motion(frames: int = 40, yaw_deg: float = 90.0, seed: int = 0):
    """Local rotations (Rotation per joint, F each) and root positions, z-up metres."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / 30.0
    local = {}
    for j in COMMON_JOINTS:
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        amp = rng.uniform(0.1, 0.5)
        angle = amp * np.sin(2 * np.pi * rng.uniform(0.3, 1.2) * t + rng.uniform(0, 6))
        local[j] = Rotation.from_rotvec(angle[:, None] * axis)
    # Keep the performer upright and facing +y (so the loader must turn it).
    local["pelvis"] = Rotation.from_euler("z", np.full((frames, 1), yaw_deg), degrees=True) * \
        Rotation.from_rotvec(0.05 * np.sin(t)[:, None] * np.array([1.0, 0.0, 0.0]))
    root = np.stack([0.3 + 0.2 * t, 0.1 * np.sin(t), 0.97 + 0.02 * np.sin(3 * t)], axis=1)
    return local, root


def world_positions(local, root, *, toe_tips: bool = False) -> np.ndarray:
    """Independent forward kinematics of the synthetic skeleton (F, J, 3), z-up metres.

    With ``toe_tips`` also the two toe End Sites (F, 2, 3)."""
    frames = len(root)
    rot, pos = {}, {}
    for j in COMMON_JOINTS:  # parents come first in COMMON_JOINTS
        p = PARENT[j]
        if p is None:
            rot[j], pos[j] = local[j], root.copy()
        else:
            rot[j] = rot[p] * local[j]
            pos[j] = pos[p] + rot[p].apply(np.tile(OFFSETS[j], (frames, 1)))
    joints = np.stack([pos[j] for j in COMMON_JOINTS], axis=1)
    if toe_tips:
        tips = np.stack([pos[t] + rot[t].apply(np.tile(END_SITES[t], (frames, 1)))
                         for t in ("left_toe", "right_toe")], axis=1)
        return joints, tips
    return joints


def write_bvh(path, *, up: str = "z", scale: float = 1.0, order: str = "XYZ",
              positions_everywhere: bool = False, names: dict | None = None,
              frames: int = 40, seed: int = 0, yaw_deg: float = 90.0,
              motion_z_up: bool = False):
    """A BVH of the synthetic motion with the given up axis, unit scale and Euler order.

    motion_z_up: the rest pose is written with ``up`` as vertical but the root's rotation
    and position turn the motion back to z-up (a rig exported in one convention and
    animated in another)."""
    names = names or {}
    local, root = synthetic_motion(frames, yaw_deg, seed)
    m = up_rotation(up)              # file axes -> z-up; the file holds m.T @ v
    conv = Rotation.from_matrix(m.T)

    def vec(v):
        return tuple(float(x) for x in (m.T @ np.asarray(v, float)) * scale)

    rot_names = " ".join(f"{a}rotation" for a in order)
    lines = ["HIERARCHY"]
    todo = [("open", "pelvis", 0)]
    order_list = []
    while todo:
        kind, j, depth = todo.pop()
        pad = "  " * depth
        if kind == "close":
            lines.append(pad + "}")
        elif kind == "end":
            lines += [pad + "End Site", pad + "{", pad + "  OFFSET %.9g %.9g %.9g" % vec(END_SITES[j]),
                      pad + "}"]
        else:
            order_list.append(j)
            word = "ROOT" if PARENT[j] is None else "JOINT"
            lines += [f"{pad}{word} {names.get(j, j)}", pad + "{",
                      pad + "  OFFSET %.9g %.9g %.9g" % vec(OFFSETS[j])]
            six = PARENT[j] is None or positions_everywhere
            lines.append(pad + (f"  CHANNELS 6 Xposition Yposition Zposition {rot_names}" if six
                                else f"  CHANNELS 3 {rot_names}"))
            todo.append(("close", j, depth))
            for c in reversed(CHILDREN[j]):
                todo.append(("open", c, depth + 1))
            if j in END_SITES:
                todo.append(("end", j, depth + 1))
    lines += ["MOTION", f"Frames: {frames}", "Frame Time: 0.0333333333"]
    columns = []
    for j in order_list:
        r_file = conv * local[j] * conv.inv()
        if PARENT[j] is None and motion_z_up:
            r_file = local[j] * conv.inv()              # world = R_root m (m.T offsets)
        angles = r_file.as_euler(order, degrees=True)
        if PARENT[j] is None:
            columns.append((root if motion_z_up else root @ m) * scale)  # (m.T @ p) per row
        elif positions_everywhere:
            columns.append(np.tile(vec(OFFSETS[j]), (frames, 1)))
        columns.append(angles)
    data = np.concatenate(columns, axis=1)
    lines += [" ".join("%.10g" % v for v in row) for row in data]
    path.write_text("\n".join(lines) + "\n")
    return world_positions(local, root)


def transform_expected(expected: np.ndarray, capture) -> np.ndarray:
    """Apply the turn and floor shift the loader reports to the true positions."""
    turn = Rotation.from_euler("z", capture.metadata["facing_turn_deg"], degrees=True)
    out = turn.apply(expected.reshape(-1, 3)).reshape(expected.shape)
    out[..., 2] += capture.metadata["floor_shift_m"]
    return out


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    folder = tmp_path_factory.mktemp("bvh")
    files = {}
    files["z_m_xyz"] = folder / "z_m_xyz.bvh"
    expected = write_bvh(files["z_m_xyz"], up="z", scale=1.0, order="XYZ")
    files["y_cm_zxy"] = folder / "y_cm_zxy.bvh"
    write_bvh(files["y_cm_zxy"], up="y", scale=100.0, order="ZXY")
    files["y_cm_yxz_pos"] = folder / "y_cm_yxz_pos.bvh"
    write_bvh(files["y_cm_yxz_pos"], up="y", scale=100.0, order="YXZ", positions_everywhere=True)
    files["z_inch_zyx"] = folder / "z_inch_zyx.bvh"
    write_bvh(files["z_inch_zyx"], up="z", scale=1 / 0.0254, order="ZYX")
    return files, expected


def test_synthetic_files_in_different_axes_units_and_orders_give_the_same_positions(synthetic):
    files, expected = synthetic
    caps = {k: load(p) for k, p in files.items()}
    assert caps["z_m_xyz"].metadata["units"] == "m" and caps["z_m_xyz"].metadata["up_axis"] == "z"
    assert caps["y_cm_zxy"].metadata["units"] == "cm" and caps["y_cm_zxy"].metadata["up_axis"] == "y"
    assert caps["z_inch_zyx"].metadata["units"] == "inch"
    assert all(c.metadata["preset"] == "stylemotion" for c in caps.values())
    ref = caps["z_m_xyz"].positions
    for key, cap in caps.items():
        assert cap.positions.shape == ref.shape
        assert np.abs(cap.positions - ref).max() < 1e-6, key


def test_synthetic_positions_match_the_known_geometry(synthetic):
    files, expected = synthetic
    cap = load(files["y_cm_zxy"])
    assert cap.rate_hz == 120.0 and cap.metadata["source_rate_hz"] == 30.0
    assert cap.n_frames == 4 * (expected.shape[0] - 1) + 1
    truth = transform_expected(expected, cap)
    # The 120 Hz grid passes through every source frame (every 4th sample).
    assert np.abs(cap.positions[::4] - truth).max() < 1e-6
    # The performer faced +y in the file; the loader turns it to face +x.
    # (Facing comes from the hips and shoulders, which the random pose turns a little.)
    assert cap.metadata["facing_turn_deg"] == pytest.approx(-90.0, abs=10.0)
    left = cap.joint("left_hip")[0] - cap.joint("right_hip")[0]
    assert left[1] > 0.17 and abs(left[0]) < 0.02
    # Floor: the lowest foot point (ankles, toes, toe End Sites) over the first second
    # (31 source frames at 30 Hz), taken robustly (10th percentile), is z = 0.
    joints, tips = world_positions(*synthetic_motion(), toe_tips=True)
    feet = np.concatenate([joints[:, [COMMON_JOINTS.index(j) for j in
                                      ("left_ankle", "left_toe", "right_ankle", "right_toe")]],
                           tips], axis=1)[:31, :, 2]
    assert cap.metadata["floor_shift_m"] == pytest.approx(-np.percentile(feet.min(axis=1), 10),
                                                          abs=1e-9)
    # Orientations are unit quaternions, w first.
    q = cap.orientations
    assert q.shape == (cap.n_frames, len(COMMON_JOINTS), 4)
    assert np.allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-9)


def test_synthetic_orientations_match_the_known_rotations(synthetic):
    files, _ = synthetic
    local, _ = synthetic_motion()
    cap = load(files["y_cm_zxy"])
    world = local["pelvis"] * local["left_hip"] * local["left_knee"]
    # The y-up file's joint frames are the z-up frames with permuted axes: the loader
    # reports the source's own joint frames, so that basis change stays on the right.
    world = world * Rotation.from_matrix(up_rotation("y"))
    turn = Rotation.from_euler("z", cap.metadata["facing_turn_deg"], degrees=True)
    got = Rotation.from_quat(cap.orientations[::4, COMMON_JOINTS.index("left_knee")], scalar_first=True)
    err = ((turn * world).inv() * got).magnitude()
    assert err.max() < 1e-6


def test_overrides_for_units_and_up_axis(synthetic):
    files, _ = synthetic
    auto = load(files["y_cm_zxy"])
    given = load(files["y_cm_zxy"], units="cm", up_axis="y")
    assert np.abs(given.positions - auto.positions).max() < 1e-9
    assert given.metadata["units_detected"] is False
    mm = load(files["y_cm_zxy"], units="mm")
    assert mm.metadata["height_m"] == pytest.approx(auto.metadata["height_m"] / 10, rel=1e-3)
    lying = load(files["y_cm_zxy"], up_axis="z")
    assert lying.metadata["height_m"] < 0.8 * auto.metadata["height_m"]
    with pytest.raises(StylemotionError, match="unknown length unit"):
        load(files["y_cm_zxy"], units="furlong")


def test_unknown_joint_names_need_a_mapping_file(tmp_path, synthetic):
    _, expected = synthetic
    odd = {j: "rig_" + j.replace("_", "") for j in COMMON_JOINTS}
    path = tmp_path / "odd.bvh"
    write_bvh(path, up="y", scale=100.0, order="ZXY", names=odd)
    with pytest.raises(StylemotionError) as info:
        load(path)
    text = str(info.value)
    assert str(path) in text and "pelvis" in text and "mapping" in text
    mapping = tmp_path / "odd.toml"
    mapping.write_text("[joints]\n" + "".join(f'{j} = "{n}"\n' for j, n in odd.items()))
    cap = load(path, mapping=mapping)
    assert cap.metadata["joint_map"]["left_knee"] == "rig_leftknee"
    truth = transform_expected(expected, cap)
    assert np.abs(cap.positions[::4] - truth).max() < 1e-6
    bad = tmp_path / "bad.toml"
    bad.write_text('[joints]\npelvis = "NoSuchJoint"\n')
    with pytest.raises(StylemotionError, match="NoSuchJoint"):
        load(path, mapping=bad)


MIXAMO = {"pelvis": "Hips", "spine": "Spine", "chest": "Spine2", "neck": "Neck", "head": "Head",
          "left_shoulder": "LeftArm", "left_elbow": "LeftForeArm", "left_wrist": "LeftHand",
          "left_hand": "LeftHandMiddle1", "right_shoulder": "RightArm",
          "right_elbow": "RightForeArm", "right_wrist": "RightHand",
          "right_hand": "RightHandMiddle1", "left_hip": "LeftUpLeg", "left_knee": "LeftLeg",
          "left_ankle": "LeftFoot", "left_toe": "LeftToe_End", "right_hip": "RightUpLeg",
          "right_knee": "RightLeg", "right_ankle": "RightFoot", "right_toe": "RightToe_End"}
CMU = dict(MIXAMO, chest="Spine1", left_hand="LeftFingerBase", right_hand="RightFingerBase",
           left_toe="LeftToeBase", right_toe="RightToeBase")


@pytest.mark.parametrize("names,preset", [
    ({j: "mixamorig:" + n for j, n in MIXAMO.items()}, "mixamo"),
    (MIXAMO, "mixamo"),
    (CMU, "cmu"),
])
def test_presets_are_chosen_from_the_joint_names(tmp_path, synthetic, names, preset):
    _, expected = synthetic
    path = tmp_path / "named.bvh"
    write_bvh(path, up="y", scale=100.0, order="ZXY", names=names)
    cap = load(path, units="cm")
    assert cap.metadata["preset"] == preset
    truth = transform_expected(expected, cap)
    # The toe joint of these rigs has an End Site beyond it: CMU's toe is that tip.
    compare = [j for j in COMMON_JOINTS if not j.endswith("_toe")]
    idx = [COMMON_JOINTS.index(j) for j in compare]
    assert np.abs(cap.positions[::4][:, idx] - truth[:, idx]).max() < 1e-6


# ----------------------------------------------------------------- real captures

@pytest.fixture(scope="module")
def dance():
    path = need_shared(BANDAI / "dataset-1_dance-short_normal_001.bvh")
    return load(path)


def test_bandai_dance_frames_rates_and_duration(dance):
    meta = dance.metadata
    assert meta["source_frames"] == 1901
    assert meta["source_rate_hz"] == pytest.approx(30.0, abs=1e-6)
    assert dance.rate_hz == 120.0
    assert dance.duration_s == pytest.approx(63.3, abs=0.05)
    assert dance.n_frames == 7601
    assert meta["units"] == "cm" and meta["up_axis"] == "y" and meta["preset"] == "bandai"
    assert meta["joint_map"]["left_shoulder"] == "UpperArm_L"
    assert meta["joint_map"]["pelvis"] == "Hips"
    for key in ("source_path", "source_format", "joint_map", "height_m", "gaps_filled", "preset"):
        assert key in meta


def test_bandai_dance_height_and_feet_on_the_floor(dance):
    assert 1.5 <= dance.metadata["height_m"] <= 1.9
    first_second = slice(0, 121)
    for side in ("left", "right"):
        lowest = np.minimum(dance.joint(f"{side}_ankle")[first_second, 2],
                            dance.joint(f"{side}_toe")[first_second, 2])
        assert np.abs(lowest).max() < 0.03, side


def test_bandai_dance_faces_plus_x_with_left_on_plus_y(dance):
    hips = dance.joint("left_hip")[0] - dance.joint("right_hip")[0]
    shoulders = dance.joint("left_shoulder")[0] - dance.joint("right_shoulder")[0]
    for axis in (hips, shoulders):
        horizontal = axis[:2] / np.linalg.norm(axis[:2])
        assert horizontal[1] > 0.9
    # Independent of how facing was computed: the standing left foot points forward.
    foot = dance.joint("left_toe")[0] - dance.joint("left_ankle")[0]
    assert foot[0] > 0.03
    # Head above pelvis above the ankles.
    assert dance.joint("head")[0, 2] > dance.joint("pelvis")[0, 2] > dance.joint("left_ankle")[0, 2]


def test_all_raise_up_right_hand_trials_load_with_every_joint():
    need_shared(BANDAI)
    files = sorted(BANDAI.glob("dataset-2_raise-up-right-hand_*.bvh"))
    assert len(files) == 140
    for path in files:
        cap = load(path)
        assert cap.joint_names == COMMON_JOINTS
        assert np.isfinite(cap.positions).all(), path.name
        assert cap.metadata["preset"] == "bandai"
        assert 0.7 < cap.joint("pelvis")[0, 2] < 1.2, path.name
        # The right hand is raised, the left is not: left/right come out the right way.
        right, left = cap.joint("right_wrist")[:, 2], cap.joint("left_wrist")[:, 2]
        assert right.max() - right[0] > 0.3, path.name
        assert left.max() - left[0] < 0.2, path.name


# ----------------------------------------------------------------- input quirks

def test_a_utf8_bom_loads_exactly_like_the_file_without_it(tmp_path, synthetic):
    files, _ = synthetic
    plain = load(files["y_cm_zxy"])
    path = tmp_path / "bom.bvh"
    path.write_bytes(b"\xef\xbb\xbf" + files["y_cm_zxy"].read_bytes())   # as Windows tools save
    cap = load(path)
    assert cap.metadata["height_m"] == plain.metadata["height_m"]
    assert cap.metadata["height_m"] == pytest.approx(1.63, abs=0.005)
    assert cap.metadata["units"] == "cm" and cap.metadata["up_axis"] == "y"
    assert np.array_equal(cap.positions, plain.positions)
    assert np.array_equal(cap.orientations, plain.orientations)
    # Notepad's "Unicode" (UTF-16 with its BOM) is the same text too.
    wide = tmp_path / "utf16.bvh"
    wide.write_bytes(files["y_cm_zxy"].read_text().encode("utf-16"))
    assert np.array_equal(load(wide).positions, plain.positions)


def _with_frame_time(src, folder, value: str):
    text = src.read_text().replace("Frame Time: 0.0333333333", f"Frame Time: {value}")
    path = folder / f"ft_{value}.bvh"
    path.write_text(text)
    return path


def test_a_frame_time_above_10_khz_is_refused(tmp_path, synthetic):
    files, _ = synthetic
    for value in ("1e-9", "0.00005"):
        path = _with_frame_time(files["z_m_xyz"], tmp_path, value)
        with pytest.raises(StylemotionError) as info:
            load(path)
        text = str(info.value)
        assert str(path) in text and "Frame Time" in text and "10000 Hz" in text
    # 10 kHz itself is still a (fast) capture: 40 frames over 3.9 ms.
    cap = load(_with_frame_time(files["z_m_xyz"], tmp_path, "0.0001"))
    assert cap.metadata["source_rate_hz"] == 10000.0


def test_fewer_frame_lines_than_the_header_declares_is_a_clear_error(tmp_path, synthetic):
    files, _ = synthetic
    path = tmp_path / "short.bvh"
    path.write_text(files["z_m_xyz"].read_text().replace("Frames: 40", "Frames: 50"))
    with pytest.raises(StylemotionError) as info:
        load(path)
    text = str(info.value)
    assert str(path) in text and "declares 50 frames" in text and "has 40" in text
    assert "Frames: 40" in text          # says how to repair a complete file
    last = files["z_m_xyz"].read_text().splitlines().index("MOTION") + 1 + 2 + 40
    assert f"(line {last})" in text      # the last frame line the file has


def test_extra_frame_lines_are_counted_in_the_metadata(tmp_path, synthetic):
    files, _ = synthetic
    lines = files["z_m_xyz"].read_text().splitlines()
    path = tmp_path / "extra.bvh"
    path.write_text("\n".join(lines + lines[-3:]) + "\n")
    cap = load(path)
    plain = load(files["z_m_xyz"])
    assert cap.metadata["ignored_extra_frame_lines"] == 3
    assert cap.metadata["source_frames"] == 40
    assert np.array_equal(cap.positions, plain.positions)
    assert any("3 motion lines" in note for note in cap.metadata["notes"])
    assert "ignored_extra_frame_lines" not in plain.metadata and plain.metadata["notes"] == []


def test_rest_pose_y_up_with_z_up_motion_is_read_z_up(tmp_path):
    # An exporter that converted axes on the root's rotation alone: taken y-up from the
    # rest pose (as it once was), the performer lay on the floor, 0.2 m tall
    path = tmp_path / "resty_motionz.bvh"
    expected = write_bvh(path, up="y", scale=1.0, order="XYZ", motion_z_up=True)
    cap = load(path)
    assert cap.metadata["up_axis"] == "z" and "motion" in cap.metadata["up_axis_from"]
    assert cap.metadata["height_m"] == pytest.approx(1.63, abs=0.005)
    assert "height_warning" not in cap.metadata
    truth = transform_expected(expected, cap)
    assert np.abs(cap.positions[::4] - truth).max() < 1e-6
    # Forced y-up, the performer lies down, and the warning says what to try.
    lying = load(path, up_axis="y")
    assert lying.metadata["height_m"] < 0.8
    warning = lying.metadata["height_warning"]
    assert f"{lying.metadata['height_m']:.2f} m" in warning and "up axis" in warning
    assert warning in lying.metadata["notes"]
