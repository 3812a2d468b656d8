"""C3D import: both sample marker sets, joint-centre plausibility, gaps, missing markers."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import C3D_DIR, need_shared
from stylemotion.capture import load
from stylemotion.errors import StylemotionError
from stylemotion.skeleton import COMMON_JOINTS


@pytest.fixture(scope="module")
def captures():
    return {name: load(need_shared(C3D_DIR / f"{name}.c3d")) for name in ("Qualisys", "BTS")}


@pytest.mark.parametrize("name,preset,up,rate", [("Qualisys", "qualisys_cast", "z", 200.0),
                                                  ("BTS", "bts_davis", "y", 100.0)])
def test_c3d_files_load_with_their_presets(captures, name, preset, up, rate):
    cap = captures[name]
    meta = cap.metadata
    assert meta["preset"] == preset and meta["units"] == "mm" and meta["up_axis"] == up
    assert meta["source_rate_hz"] == rate and cap.rate_hz == 120.0
    assert cap.joint_names == COMMON_JOINTS and np.isfinite(cap.positions).all()
    assert cap.n_frames > 100
    assert 1.4 < meta["height_m"] < 2.0


@pytest.mark.parametrize("name", ["Qualisys", "BTS"])
def test_c3d_joint_centres_are_plausible(captures, name):
    cap = captures[name]
    pelvis_z = cap.joint("pelvis")[:, 2]
    assert pelvis_z.min() >= 0.8 and pelvis_z.max() <= 1.1
    for side in ("left", "right"):
        hip, knee, ankle = (cap.joint(f"{side}_{j}") for j in ("hip", "knee", "ankle"))
        assert ((knee[:, 2] < hip[:, 2]) & (knee[:, 2] > ankle[:, 2])).all()
        axis = ankle - hip
        along = np.sum((knee - hip) * axis, axis=1) / np.sum(axis * axis, axis=1)
        assert along.min() > 0.0 and along.max() < 1.0
        # Thigh and shank lengths of an adult, steady over the trial (rigid segments).
        for a, b in ((hip, knee), (knee, ankle)):
            length = np.linalg.norm(b - a, axis=1)
            assert 0.3 < length.mean() < 0.5 and length.std() < 0.02
        # Hip centres lie below and inside the pelvis markers' mean.
        assert (hip[:, 2] < cap.joint("pelvis")[:, 2]).all()
    width = np.linalg.norm(cap.joint("left_hip") - cap.joint("right_hip"), axis=1)
    assert 0.12 < width.mean() < 0.25
    # Facing +x: the left hip is on +y at the start; head above the pelvis.
    assert cap.joint("left_hip")[0, 1] > cap.joint("right_hip")[0, 1]
    assert (cap.joint("head")[:, 2] > pelvis_z + 0.4).all()


def test_gait_set_marks_its_estimated_joints_and_reports_filled_gaps(captures):
    bts = captures["BTS"].metadata
    assert {"left_elbow", "right_wrist", "head"} <= set(bts["estimated"])
    assert "left_knee" not in bts["estimated"]
    assert captures["Qualisys"].metadata["estimated"] == {}
    assert len(bts["gaps_filled"]) > 0
    for gap in bts["gaps_filled"]:
        assert gap["duration_s"] <= bts["max_gap_s"] + 1e-9
        assert gap["marker"] in ("sacrum", "r met", "l knee 1", "l heel", "l met", "c7",
                                 "r should", "l should", "r asis", "l asis", "r knee 1", "r heel")
    first, last = bts["used_frames"]
    assert 0 < first < last < bts["file_frames"]


@pytest.fixture(scope="module")
def qualisys_with_gap(tmp_path_factory):
    import ezc3d
    src = need_shared(C3D_DIR / "Qualisys.c3d")
    c3d = ezc3d.c3d(str(src))
    k = c3d["parameters"]["POINT"]["LABELS"]["value"].index("L_FLE")
    points = c3d["data"]["points"]
    truth = points[:3, k, 150:160].copy() / 1000.0
    points[:3, k, 150:160] = np.nan      # 10 frames = 50 ms at 200 Hz
    c3d["data"]["points"] = points
    out = tmp_path_factory.mktemp("c3d") / "gap.c3d"
    c3d.write(str(out))
    return out, truth


def test_short_gaps_are_filled_by_cubic_interpolation(qualisys_with_gap, captures):
    path, _ = qualisys_with_gap
    cap = load(path, max_gap_s=0.1)
    gaps = cap.metadata["gaps_filled"]
    assert [(g["marker"], g["start_frame"], g["frames"]) for g in gaps] == [("L_FLE", 150, 10)]
    assert cap.n_frames == captures["Qualisys"].n_frames
    # The filled knee follows the true one within a few millimetres.
    err = np.abs(cap.joint("left_knee") - captures["Qualisys"].joint("left_knee")).max()
    assert err < 0.005


def test_long_gaps_are_reported_and_the_capture_cut(qualisys_with_gap, captures):
    path, _ = qualisys_with_gap
    cap = load(path, max_gap_s=0.02)
    assert cap.metadata["gaps_filled"] == []
    assert [(g["marker"], g["frames"]) for g in cap.metadata["gaps_unfilled"]] == [("L_FLE", 10)]
    first, last = cap.metadata["used_frames"]
    assert (first, last) == (160, 339)       # the longer of the two spans around the gap
    assert cap.n_frames < captures["Qualisys"].n_frames


def _copy_with(tmp_path, name, edit):
    import ezc3d
    c3d = ezc3d.c3d(str(need_shared(C3D_DIR / name)))
    edit(c3d)
    out = tmp_path / f"edited_{name}"
    c3d.write(str(out))
    return out


def test_marker_never_visible_is_a_clear_error(tmp_path):
    def hide(c3d):
        k = c3d["parameters"]["POINT"]["LABELS"]["value"].index("R_FME")
        pts = c3d["data"]["points"]
        pts[:3, k, :] = np.nan
        c3d["data"]["points"] = pts
    path = _copy_with(tmp_path, "Qualisys.c3d", hide)
    with pytest.raises(StylemotionError) as info:
        load(path)
    assert "right_knee" in str(info.value) and "R_FME" in str(info.value)
    assert str(path) in str(info.value)


def test_missing_mapped_markers_are_named(tmp_path):
    path = need_shared(C3D_DIR / "Qualisys.c3d")
    mapping = tmp_path / "mine.toml"
    from importlib import resources
    preset = resources.files("stylemotion.capture.presets").joinpath("c3d_qualisys_cast.toml")
    mapping.write_text(preset.read_text().replace('"L_FLE"', '"L_KNEE_LAT"'))
    with pytest.raises(StylemotionError) as info:
        load(path, mapping=mapping)
    assert "L_KNEE_LAT" in str(info.value) and "mine.toml" in str(info.value)
    # The same mapping with the real label loads and gives the preset's result.
    mapping.write_text(preset.read_text())
    cap = load(path, mapping=mapping)
    assert cap.metadata["preset"] == "mapping:mine.toml"


def test_labels_no_preset_covers_are_a_clear_error(tmp_path):
    def rename(c3d):
        labels = c3d["parameters"]["POINT"]["LABELS"]["value"]
        labels[labels.index("L_FLE")] = "KNEE_OUT"
        c3d["parameters"]["POINT"]["LABELS"]["value"] = labels
    path = _copy_with(tmp_path, "Qualisys.c3d", rename)
    with pytest.raises(StylemotionError) as info:
        load(path)
    assert "L_FLE" in str(info.value) and "mapping" in str(info.value)


def test_units_override_scales_the_capture():
    path = need_shared(C3D_DIR / "BTS.c3d")
    cap = load(path, units="cm")
    assert cap.metadata["units"] == "cm"
    assert cap.metadata["height_m"] > 10.0


# ---------------------------------------------------------------- units and zero gaps

def _points_edit(scale=1.0, units=None, marker=None, frames=slice(None), value=None):
    """An edit for _copy_with: scale the coordinates, relabel POINT:UNITS, and/or set one
    marker's coordinates (and residual) over ``frames`` to ``value``."""
    def edit(c3d):
        pts = c3d["data"]["points"]
        pts[:3] *= scale
        if marker is not None:
            k = c3d["parameters"]["POINT"]["LABELS"]["value"].index(marker)
            pts[:3, k, frames] = value
            res = c3d["data"]["meta_points"]["residuals"]
            res[0, k, frames] = 0.0          # the exporter's convention: residual 0, not -1
            c3d["data"]["meta_points"]["residuals"] = res
        c3d["data"]["points"] = pts
        if units is not None:
            c3d["parameters"]["POINT"]["UNITS"]["value"] = [units]
    return edit


@pytest.mark.parametrize("scale,label,read_as", [(0.001, "mm", "m"), (1.0, "m", "mm"),
                                                 (0.1, "mm", "cm")])
def test_mislabelled_units_are_corrected_from_the_body_size(tmp_path, captures, scale, label,
                                                            read_as):
    path = _copy_with(tmp_path, "Qualisys.c3d", _points_edit(scale, label))
    cap = load(path)
    meta, ref = cap.metadata, captures["Qualisys"]
    assert meta["units"] == read_as and meta["units_declared"] == label
    assert meta["units_from"] == "body size"
    assert meta["height_m"] == pytest.approx(ref.metadata["height_m"], abs=1e-3)
    assert 1.5 < meta["height_m"] < 1.6                     # not 0.0016 m or 1566 m
    assert np.abs(cap.positions - ref.positions).max() < 1e-5
    note = " ".join(meta["notes"])
    assert f"POINT:UNITS says {label}" in note and f"read as {read_as}" in note
    # The file as labelled, and a unit the user gives, are taken as they are.
    assert ref.metadata["units_from"] == "POINT:UNITS" and ref.metadata["notes"] == []
    assert load(path, units=label).metadata["units_from"] == "given"


def test_a_body_size_no_unit_makes_human_is_a_clear_error(tmp_path):
    path = _copy_with(tmp_path, "Qualisys.c3d", _points_edit(1e-5, "mm"))   # 0.016 mm tall
    with pytest.raises(StylemotionError) as info:
        load(path)
    text = str(info.value)
    assert str(path) in text and "POINT:UNITS" in text and "--units" in text
    assert "span 0.0145 mm" in text                         # the size it measured


def _in_source_frame(cap):
    """Undo the loader's facing turn and floor shift (from its metadata)."""
    p = cap.positions.copy()
    p[..., 2] -= cap.metadata["floor_shift_m"]
    turn = Rotation.from_euler("z", -cap.metadata["facing_turn_deg"], degrees=True)
    return turn.apply(p.reshape(-1, 3)).reshape(p.shape)


@pytest.fixture(scope="module")
def qualisys_zero_gap(tmp_path_factory):
    # L_FAL (left ankle) written as (0, 0, 0), residual 0, for 1 s: frames 60-259 at 200 Hz.
    folder = tmp_path_factory.mktemp("zero_gap")
    return _copy_with(folder, "Qualisys.c3d", _points_edit(marker="L_FAL",
                                                           frames=slice(60, 260), value=0.0))


def test_zero_samples_are_gaps_cut_when_longer_than_the_fill_limit(qualisys_zero_gap, captures):
    cap = load(qualisys_zero_gap)
    meta = cap.metadata
    assert [(g["marker"], g["start_frame"], g["frames"]) for g in meta["gaps_unfilled"]] == \
        [("L_FAL", 60, 200)]
    assert meta["gaps_filled"] == [] and meta["used_frames"] == [260, 339]
    # Frame 260 at 200 Hz is 1.3 s: sample 156 of the original's 120 Hz grid.
    ref = _in_source_frame(captures["Qualisys"])[156:156 + cap.n_frames]
    assert np.abs(_in_source_frame(cap) - ref).max() < 0.02
    assert cap.joint("left_ankle")[:, 2].max() < 0.3       # not at the lab origin


def test_zero_samples_within_the_fill_limit_are_filled(qualisys_zero_gap, captures):
    cap = load(qualisys_zero_gap, max_gap_s=1.5)
    gaps = cap.metadata["gaps_filled"]
    assert [(g["marker"], g["start_frame"], g["frames"]) for g in gaps] == [("L_FAL", 60, 200)]
    assert cap.n_frames == captures["Qualisys"].n_frames
    outside = np.r_[0:int(60 * 0.6), int(np.ceil(260 * 0.6)):cap.n_frames]   # 200 -> 120 Hz
    err = np.abs(_in_source_frame(cap) - _in_source_frame(captures["Qualisys"]))[outside]
    assert err.max() < 0.02
    # Inside the gap the ankle is interpolated near the floor, not pulled to the origin.
    assert np.abs(cap.joint("left_ankle")[36:156, 2]).max() < 0.3


@pytest.mark.parametrize("value", [np.nan, 0.0])
def test_an_all_zero_marker_is_as_never_visible_as_an_all_nan_one(tmp_path, value):
    path = _copy_with(tmp_path, "Qualisys.c3d", _points_edit(marker="L_FAL", value=value))
    with pytest.raises(StylemotionError) as info:
        load(path)
    assert str(info.value) == (f"{path}: these joints are never visible in the capture: "
                               "left_ankle needs L_FAL, L_TAM — those markers have no valid "
                               "sample in any frame")


# ---------------------------------------------------------------- messages

def first_frame_only(folder, name="Qualisys.c3d"):
    """A new C3D (markers only, no analog data) holding the first frame of ``name``."""
    import ezc3d
    src = ezc3d.c3d(str(need_shared(C3D_DIR / name)))
    one = ezc3d.c3d()
    for key in ("RATE", "LABELS", "UNITS"):
        one["parameters"]["POINT"][key]["value"] = src["parameters"]["POINT"][key]["value"]
    one["data"]["points"] = src["data"]["points"][:, :, :1]
    path = folder / f"one_frame_{name}"
    one.write(str(path))
    return path


def test_a_one_frame_capture_says_so(tmp_path):
    path = first_frame_only(tmp_path)
    with pytest.raises(StylemotionError) as info:
        load(path)
    text = str(info.value)
    assert text.startswith(f"{path}: ") and "only one frame" in text
    assert "gaps" not in text


def test_gap_errors_name_what_a_user_can_do(tmp_path):
    # Every other frame of a knee marker missing, and nothing filled: no two good frames.
    path = _copy_with(tmp_path, "Qualisys.c3d", _points_edit(marker="L_FLE",
                                                             frames=slice(1, None, 2),
                                                             value=np.nan))
    with pytest.raises(StylemotionError) as info:
        load(path, max_gap_s=0.0)
    text = str(info.value)
    assert str(path) in text and "no two consecutive frames" in text
    assert "raise max_gap_s" not in text and "capture software" in text
    assert "0 s" in text                                    # the limit that applied
    # The default limit fills them (frame 339, the last, is an end, not a gap).
    assert len(load(path).metadata["gaps_filled"]) == 169
