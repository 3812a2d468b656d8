"""A hand-made joint map that no skeleton explains is said in the capture's notes (the
app's status line and generate's stderr show them): one source joint for two common
joints, a pelvis on an end site. The app's Skeleton panel took both without a word."""
from __future__ import annotations

from pathlib import Path

from stylemotion.capture import load
from stylemotion.capture.mapping import END

SAMPLE = Path(__file__).resolve().parents[1] / "resources" / "samples" / "folk_dance.bvh"


def _doubts(capture):
    return [n for n in capture.metadata["notes"] if "check the joint map" in n]


def test_a_source_joint_for_two_common_joints_is_said():
    capture = load(SAMPLE, mapping={"left_hand": "right_hand"})
    assert _doubts(capture) == ["left_hand and right_hand both come from the source joint "
                                "right_hand: check the joint map"]


def test_a_pelvis_on_an_end_site_is_said():
    capture = load(SAMPLE, mapping={"pelvis": "left_toe" + END})
    assert any("the pelvis comes from an end site" in n for n in _doubts(capture))


def test_the_presets_own_maps_raise_no_doubt():
    assert _doubts(load(SAMPLE)) == []
