"""Captures of performers of other sizes and rigs nobody here recorded: a child's copy of
the sample (every length x0.6), the same child written in centimetres, and a Mixamo rig
whose chest is "Spine2" with no "Spine1"."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from conftest import BANDAI, need_shared
from stylemotion.capture import load
from stylemotion.capture.normalise import performer_scale
from stylemotion.tasks import analyse

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "resources" / "samples" / "folk_dance.bvh"


def rewrite_bvh(src: Path, dst: Path, offset, channel) -> Path:
    """``src`` with each OFFSET replaced by ``offset(xyz)`` and each frame value by
    ``channel(name, value)`` (name: the channel's, e.g. "Xposition")."""
    out, channels, in_motion, header = [], [], False, 0
    for line in src.read_text().splitlines():
        words = line.split()
        if not in_motion:
            if words and words[0] == "OFFSET":
                indent = line[:len(line) - len(line.lstrip())]
                xyz = offset(np.array(words[1:4], float))
                line = indent + "OFFSET " + " ".join(f"{x:.6f}" for x in xyz)
            elif words and words[0] == "CHANNELS":
                channels += words[2:]
            elif words and words[0] == "MOTION":
                in_motion = True
            out.append(line)
            continue
        if header < 2:          # Frames: / Frame Time:
            out.append(line)
            header += 1
            continue
        if words:
            values = [channel(name, float(v)) for name, v in zip(channels, words)]
            out.append(" ".join(f"{v:.6f}" for v in values))
    dst.write_text("\n".join(out) + "\n")
    return dst


def scaled_bvh(src: Path, dst: Path, k: float) -> Path:
    """``src`` with every length (offsets, position channels) times ``k``."""
    return rewrite_bvh(src, dst, lambda xyz: k * xyz,
                       lambda name, v: k * v if name.endswith("position") else v)


def test_a_childs_copy_of_the_dance_keeps_its_steps(tmp_path):
    # the sample's thresholds were absolute metres: at 0.6 of the size the feet rose
    # less than the 4.5 cm a swing needed, and STEPs were lost
    adult = load(SAMPLE)
    child = load(scaled_bvh(SAMPLE, tmp_path / "child.bvh", 0.6))
    assert child.metadata["height_m"] == pytest.approx(0.6 * adult.metadata["height_m"], rel=1e-3)
    assert performer_scale(adult) == 1.0
    assert performer_scale(child) == pytest.approx(0.6 * 0.87 / 0.70, abs=0.02)
    steps = [analyse(c).steps for c in (adult, child)]
    assert len(steps[1]) == len(steps[0]) == 16
    for a, b in zip(*steps):
        assert a.foot == b.foot
        assert abs(a.start_s - b.start_s) <= 0.05 and abs(a.end_s - b.end_s) <= 0.05


def test_a_child_recorded_in_centimetres_is_read_in_centimetres(tmp_path):
    # a 0.91 m child's head-to-ankle chain is 0.87 m; the same numbers in inches would
    # be a 2.3 m giant, which the symmetric log distance from 1.5 m preferred
    child = load(scaled_bvh(SAMPLE, tmp_path / "child_cm.bvh", 55.0))
    assert child.metadata["units"] == "cm"
    assert child.metadata["height_m"] == pytest.approx(0.55 * 1.6605, rel=1e-3)
    # an adult written in inches is still read in inches
    adult_in = load(scaled_bvh(SAMPLE, tmp_path / "adult_in.bvh", 1 / 0.0254))
    assert adult_in.metadata["units"] == "inch"
    assert adult_in.metadata["height_m"] == pytest.approx(1.6605, rel=1e-3)


MIXAMO_NAMES = {"Hips": "Hips", "Spine": "Spine", "Chest": "Spine2", "Neck": "Neck",
                "Head": "Head", "UpperLeg_L": "LeftUpLeg", "LowerLeg_L": "LeftLeg",
                "Foot_L": "LeftFoot", "Toes_L": "LeftToeBase", "UpperLeg_R": "RightUpLeg",
                "LowerLeg_R": "RightLeg", "Foot_R": "RightFoot", "Toes_R": "RightToeBase",
                **{f"{a}_{s}": f"{side}{b}" for s, side in (("L", "Left"), ("R", "Right"))
                   for a, b in (("Shoulder", "Shoulder"), ("UpperArm", "Arm"),
                                ("LowerArm", "ForeArm"), ("Hand", "Hand"))}}


def test_a_mixamo_rig_without_spine1_is_read_with_the_mixamo_preset(tmp_path):
    # CMU's preset (no chest) and Mixamo's found as many names; the first in file order
    # won and the file was refused for want of a chest
    text = need_shared(BANDAI / "dataset-1_bow_normal_001.bvh").read_text()
    text = re.sub(r"^(\s*JOINT\s+)(\S+)", lambda m: m[1] + "mixamorig:" + MIXAMO_NAMES.get(m[2], m[2]),
                  text, flags=re.M)
    path = tmp_path / "mixamo.bvh"
    path.write_text(text)
    capture = load(path)
    assert capture.metadata["preset"] == "mixamo"
    assert capture.metadata["joint_map"]["chest"] == "mixamorig:Spine2"


def mirrored_bvh(src: Path, dst: Path) -> Path:
    """``src`` reflected through its file's x = 0 plane, joint names kept (a left-handed
    exporter's file): x offsets and positions negated, rotations about y and z too."""
    return rewrite_bvh(src, dst, lambda xyz: xyz * np.array([-1.0, 1.0, 1.0]),
                       lambda name, v: -v if name in ("Xposition", "Yrotation", "Zrotation")
                       else v)


def test_a_mirrored_file_is_read_back_as_the_performer_danced(tmp_path):
    # read as it was, the robot's toes pointed backwards and its knees bent the wrong way
    original = load(SAMPLE)
    mirrored = load(mirrored_bvh(SAMPLE, tmp_path / "mirrored.bvh"))
    assert mirrored.metadata.get("mirrored") and "mirrored" in " ".join(mirrored.metadata["notes"])
    assert not original.metadata.get("mirrored")
    np.testing.assert_allclose(mirrored.positions, original.positions, atol=1e-5)
    assert mirrored.orientations is None       # left-handed joint frames, dropped


@pytest.mark.parametrize("name", ["bandai/dataset-1_dance-short_normal_001.bvh",
                                  "bandai/dataset-1_bow_proud_001.bvh",
                                  "c3d/Qualisys.c3d", "c3d/BTS.c3d"])
def test_real_captures_are_not_taken_for_mirrored(name):
    from stylemotion.capture.normalise import handedness_evidence
    capture = load(need_shared(BANDAI.parent / name))
    share, counted = handedness_evidence(capture.positions)
    assert counted > 100 and share < 0.05
    assert not capture.metadata.get("mirrored")


@pytest.mark.parametrize("name", ["Qualisys.c3d", "BTS.c3d"])
def test_a_mirrored_c3d_gives_the_joint_centres_of_the_lab_that_was_not(tmp_path, name):
    # a left-handed lab (x negated): the pelvis frame's up axis, forward x left, pointed
    # down, and the hip centres came out 16-20 cm above the pelvis
    import ezc3d
    c3d = ezc3d.c3d(str(need_shared(BANDAI.parent / "c3d" / name)))
    points = c3d["data"]["points"]
    points[0] *= -1.0
    c3d["data"]["points"] = points
    path = tmp_path / f"mirrored_{name}"
    c3d.write(str(path))
    original, mirrored = load(need_shared(BANDAI.parent / "c3d" / name)), load(path)
    assert mirrored.metadata.get("mirrored") and not original.metadata.get("mirrored")
    assert any("mirrored" in n for n in mirrored.metadata["notes"])
    assert np.linalg.norm(mirrored.positions - original.positions, axis=2).max() < 0.005
