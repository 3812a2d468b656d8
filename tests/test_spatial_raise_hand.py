"""Raise-hand spatial styles on the real Bandai trials (issue 7): recognition of held-out
trials, and TALOS motions imitating each style, measured the same way from the CSV."""
from __future__ import annotations

import numpy as np
import pytest

from conftest import BANDAI, need_shared

STYLES = ("active", "elderly", "exhausted", "feminine", "masculine", "normal", "youthful")


def _path(style, i):
    return BANDAI / f"dataset-2_raise-up-right-hand_{style}_{i:03d}.bvh"


@pytest.fixture(scope="module")
def bandai_tracks():
    from stylemotion.capture import load
    from stylemotion.spatial.taskmodel import track_from_capture
    need_shared(_path("normal", 1))
    return {s: [track_from_capture(load(_path(s, i)), f"{s}_{i:03d}") for i in range(1, 21)]
            for s in STYLES}


@pytest.fixture(scope="module")
def styles(bandai_tracks):
    from stylemotion.spatial.style import extract_style
    return [extract_style("raise-hand", bandai_tracks[s][:15], s) for s in STYLES]


def test_every_trial_fits_and_styles_record_their_demos(styles):
    for style in styles:
        assert style.rejected == []
        assert len(style.demonstrations) == 15
        assert set(style.tasks) == {"RAISE", "LOWER"}
        assert style.tasks["RAISE"].n == 15


def test_held_out_trials_are_recognised(bandai_tracks, styles):
    from stylemotion.spatial.style import classify
    from stylemotion.spatial.taskmodel import RAISE_HAND
    confusion = np.zeros((7, 7), dtype=int)
    for i, s in enumerate(STYLES):
        for track in bandai_tracks[s][15:]:
            best, ll = classify(RAISE_HAND.skills(track), styles)
            assert set(ll) == set(STYLES)
            confusion[i, STYLES.index(best)] += 1
    print("\nconfusion (rows: true style, columns: classified)\n", STYLES, "\n", confusion)
    assert confusion.sum() == 35
    assert np.trace(confusion) / 35 >= 0.80


@pytest.fixture(scope="module")
def talos_imitations(styles, tmp_path_factory):
    from stylemotion.export import read_csv, write_csv
    from stylemotion.robot import load_robot
    from stylemotion.spatial.optimise import imitate
    robot = load_robot("talos")
    out = {}
    folder = tmp_path_factory.mktemp("imitations")
    for style in styles:
        result = imitate(style, robot)
        path = write_csv(result.motion, folder / f"{style.name}.csv")
        out[style.name] = (read_csv(path), result)
    return robot, out


def test_talos_imitation_is_recognised_as_its_style(styles, talos_imitations):
    from stylemotion.spatial.style import classify
    from stylemotion.spatial.taskmodel import RAISE_HAND, track_from_robot
    robot, out = talos_imitations
    got = {}
    for name, (motion, _result) in out.items():
        track = track_from_robot(motion, robot, name)
        got[name] = classify(RAISE_HAND.skills(track), styles)[0]
    print("\nTALOS imitation classified as:", got)
    assert sum(got[s] == s for s in STYLES) >= 6


def test_talos_imitation_respects_the_bounds(talos_imitations):
    from stylemotion.robot.limits import AngleLimit, SpeedLimit
    robot, out = talos_imitations
    for name, (motion, result) in out.items():
        assert AngleLimit().max_ratio(motion, robot) <= 0.8 + 1e-6, name
        assert SpeedLimit().max_ratio(motion, robot) <= 0.65 + 1e-6, name
        configs = list(robot.motion_configurations(motion))
        gap = min(robot.capsule_distance(q, arm, "torso") for q in configs[::3]
                  for arm in ("right_upper_arm", "right_forearm", "right_hand"))
        assert gap > 0.0, name
        assert "ring" not in result.report        # raise-hand has no ring term
        assert result.terms["E_ring"] == 0.0
