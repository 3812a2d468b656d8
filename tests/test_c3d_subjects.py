"""C3D files with several performers, and a capture cut by its gaps said in its notes.

A partner dance recorded in one trial labels each performer's markers with a prefix
("Anna:L_FLE", "Ben:L_FLE"). The reader matched labels without their prefix and took
the first of each name, so a marker one performer lacked was taken from the other,
2 m away: a knee built from two people, a 0.55 m "performer", and generate exited 0.
Figures asserted: which performer is read, every joint's markers from that one only,
the performer's height, the notes and errors that say so.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import C3D_DIR, need_shared
from stylemotion.capture import load
from stylemotion.errors import StylemotionError


def _two_performers(folder, drop_from_first=None, name="two.c3d"):
    """Qualisys.c3d as "Anna" and, 2 m along x, "Ben"; ``drop_from_first``: a label
    Anna lacks."""
    import ezc3d
    src = ezc3d.c3d(str(need_shared(C3D_DIR / "Qualisys.c3d")))
    points = np.asarray(src["data"]["points"], float)[:3]
    labels = list(src["parameters"]["POINT"]["LABELS"]["value"])
    partner = points.copy()
    partner[0] += 2000.0                                   # mm
    keep = [i for i, label in enumerate(labels) if label != drop_from_first]
    xyz = np.concatenate([points[:, keep], partner], axis=1)
    out = ezc3d.c3d()
    out["parameters"]["POINT"]["RATE"]["value"] = [float(
        src["parameters"]["POINT"]["RATE"]["value"][0])]
    out["parameters"]["POINT"]["LABELS"]["value"] = tuple(
        [f"Anna:{labels[i]}" for i in keep] + [f"Ben:{label}" for label in labels])
    out.add_parameter("POINT", "UNITS", ["mm"])
    data = np.ones((4,) + xyz.shape[1:])
    data[:3] = xyz
    out["data"]["points"] = data
    path = folder / name
    out.write(str(path))
    return path


@pytest.fixture(scope="module")
def single():
    return load(need_shared(C3D_DIR / "Qualisys.c3d"))


def _prefixes(capture) -> set:
    """The subjects of every marker the joint map names."""
    import re
    return {term.split(":")[0] for value in capture.metadata["joint_map"].values()
            for term in re.split(r"[ +,()]+", value) if ":" in term}


def test_a_marker_one_performer_lacks_is_never_taken_from_the_other(tmp_path, single):
    path = _two_performers(tmp_path, drop_from_first="L_FLE")
    cap = load(path)
    assert cap.metadata["subject"] == "Ben"
    assert _prefixes(cap) == {"Ben"}
    assert abs(cap.metadata["height_m"] - single.metadata["height_m"]) < 0.01
    assert any("2 performers (Anna, Ben)" in note and "Ben's markers" in note
               for note in cap.metadata["notes"])
    # Ben is Anna 2 m along x: the same dance there
    shift = cap.joint("left_knee") - single.joint("left_knee")
    assert np.allclose(np.linalg.norm(shift, axis=1), 2.0, atol=0.01)


def test_the_first_of_two_complete_performers_is_read_and_another_can_be_chosen(tmp_path,
                                                                              single):
    path = _two_performers(tmp_path)
    first = load(path)
    assert first.metadata["subject"] == "Anna" and _prefixes(first) == {"Anna"}
    assert np.abs(first.joint("left_knee") - single.joint("left_knee")).max() < 1e-9
    ben = load(path, subject="Ben")
    assert ben.metadata["subject"] == "Ben" and _prefixes(ben) == {"Ben"}
    assert not any("performers" in note for note in ben.metadata["notes"])


def test_a_performer_that_lacks_markers_or_does_not_exist_is_a_clear_error(tmp_path):
    path = _two_performers(tmp_path, drop_from_first="L_FLE")
    with pytest.raises(StylemotionError, match=r"subject Anna.*L_FLE"):
        load(path, subject="Anna")
    with pytest.raises(StylemotionError, match=r"no subject 'Carl'.*Anna, Ben"):
        load(path, subject="Carl")
    with pytest.raises(StylemotionError, match="no subject prefix"):
        load(need_shared(C3D_DIR / "Qualisys.c3d"), subject="Anna")


def test_a_projects_capture_subject_is_kept_and_read(tmp_path):
    from stylemotion import pipeline
    from stylemotion.project import load_project, new_project, save_project
    path = _two_performers(tmp_path)
    project = new_project(path)
    project.capture_options.subject = "Ben"
    saved = save_project(project, tmp_path / "duet.smproj")
    assert json.loads(saved.read_text())["capture"]["subject"] == "Ben"
    again = load_project(saved)
    assert again.capture_options.subject == "Ben"
    _, capture = pipeline.Pipeline().capture(again)
    assert capture.metadata["subject"] == "Ben"


def test_a_capture_cut_by_a_long_gap_says_so_in_its_notes(tmp_path):
    import ezc3d
    c3d = ezc3d.c3d(str(need_shared(C3D_DIR / "Qualisys.c3d")))
    k = c3d["parameters"]["POINT"]["LABELS"]["value"].index("L_FLE")
    points = c3d["data"]["points"]
    points[:3, k, 0:100] = np.nan                         # 0.5 s at 200 Hz
    c3d["data"]["points"] = points
    path = tmp_path / "cut.c3d"
    c3d.write(str(path))
    cap = load(path)
    assert cap.metadata["used_frames"] == [100, 339]
    note = next(n for n in cap.metadata["notes"] if n.startswith("only frames"))
    assert "100-339" in note and "left_knee" in note and "340" in note
