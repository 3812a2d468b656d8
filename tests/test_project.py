"""The *.smproj document: round trips, migration, refusal, validation, atomic saves, edits."""
from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from stylemotion.errors import StylemotionError
from stylemotion.project import (Beats, CaptureOptions, ExportPreset, Keypose, Project,
                                 SafetyBounds, StyleSettings, TempoSegment, load_project,
                                 new_project, save_project)


def full_project(root: Path) -> Project:
    """A project with every field away from its default."""
    return Project(
        name="Bon odori, take 3",
        capture=root / "captures" / "take3.bvh",
        capture_options=CaptureOptions(units="cm", up_axis="y",
                                       mapping={"left_hand": "LeftWrist", "head": "Head_end"}),
        robot="g1",
        keyposes=[Keypose(0.25, "detected", False), Keypose(1.5, "manual", True),
                  Keypose(2.75, "detected", True), Keypose(4.0, "manual", False)],
        beats=Beats(tempo_bpm=96.5, offset_s=0.125, times_s=[0.125, 0.75, 1.375],
                    audio=root / "music" / "song.wav", bpm_hint=88.0),
        tempo=1.2,
        tempo_map=[TempoSegment(0, 0.85), TempoSegment(2, 1.2)],
        styles=StyleSettings(files=[root / "styles" / "player_a.json", root.parent / "shared.json"],
                             lambda_ring=10.0, lambda_limits=0.5,
                             weights={"hand_position": 2.0, "torso_yaw": 0.25}),
        safety=SafetyBounds(angle_band=0.7, speed_fraction=0.5,
                            joints={"arm_left_4_joint": {"angle_band": 0.6, "lower": -1.0,
                                                         "upper": 0.5, "velocity": 2.0}}),
        export_presets=[ExportPreset("show", ["csv", "seq", "bvh"], 200.0, [0.85, 1.0, 1.2],
                                     ["talos", "g1"]),
                        ExportPreset("quick", ["npz"], None, [], [])],
        method="proportional")


def test_save_load_equality_over_every_field(tmp_path):
    project = full_project(tmp_path)
    path = tmp_path / "piece.smproj"
    save_project(project, path)
    loaded = load_project(path)
    assert loaded == project
    # Field by field too, so a failure names the field that did not survive.
    for name in Project.__dataclass_fields__:
        if name != "path":
            assert getattr(loaded, name) == getattr(project, name), name
    doc = json.loads(path.read_text())
    assert doc["format_version"] == 2
    # Paths are stored relative to the project file (POSIX separators), absolute in memory.
    assert doc["capture"]["path"] == "captures/take3.bvh"
    assert doc["beats"]["audio"] == "music/song.wav"
    assert doc["styles"]["files"] == ["styles/player_a.json", "../shared.json"]
    assert loaded.capture.is_absolute() and loaded.capture == tmp_path / "captures" / "take3.bvh"
    assert loaded.path == path


def test_moving_the_project_folder_moves_its_paths(tmp_path):
    first = tmp_path / "a"
    save_project(full_project(first), first / "piece.smproj")
    moved = tmp_path / "b"
    first.rename(moved)
    loaded = load_project(moved / "piece.smproj")
    assert loaded.capture == moved / "captures" / "take3.bvh"
    assert loaded.beats.audio == moved / "music" / "song.wav"


def test_to_dict_from_dict_round_trip_without_a_file(tmp_path):
    project = full_project(tmp_path)
    document = project.to_dict(base_dir=tmp_path)
    assert Project.from_dict(json.loads(json.dumps(document)), base_dir=tmp_path) == project


def test_version_1_sample_migrates_forward(tmp_path):
    v1 = {"format_version": 1, "name": "folk sample", "capture": "folk_dance.bvh",
          "robot": "talos", "beats": {"tempo_bpm": 100.0, "offset_s": 0.3},
          "keyposes": [{"time_s": 0.6, "source": "detected", "locked": False},
                       {"time_s": 1.8, "source": "manual", "locked": True}],
          "tempo": 1.0}
    path = tmp_path / "folk.smproj"
    path.write_text(json.dumps(v1))
    project = load_project(path)
    assert project.name == "folk sample"
    assert project.capture == tmp_path / "folk_dance.bvh"
    assert project.robot == "talos"
    assert (project.beats.tempo_bpm, project.beats.offset_s, project.beats.kind) == (100.0, 0.3, "grid")
    assert project.keyposes == [Keypose(0.6, "detected", False), Keypose(1.8, "manual", True)]
    assert project.tempo == 1.0 and project.tempo_map == []
    assert project.method == "styles" and project.export_presets == []
    assert project.capture_options == CaptureOptions()
    # Saving writes the current version; reading that back gives the same project.
    save_project(project, path)
    assert json.loads(path.read_text())["format_version"] == 2
    assert load_project(path) == project


def test_future_version_is_refused_with_a_clear_message(tmp_path):
    path = tmp_path / "future.smproj"
    path.write_text(json.dumps({"format_version": 7, "name": "x", "hologram": True}))
    with pytest.raises(StylemotionError) as caught:
        load_project(path)
    message = str(caught.value)
    assert "made by a newer Stylemotion (format 7)" in message
    assert "reads up to 2" in message
    assert str(path) in message


BAD_FIELDS = [
    (lambda d: d["keyposes"][3].__setitem__("time_s", "soon"),
     "keyposes[3].time_s must be a number of seconds"),
    (lambda d: d["keyposes"][1].__setitem__("time_s", -1),
     "keyposes[1].time_s must be a number of seconds of at least 0"),
    (lambda d: d["keyposes"][2].__setitem__("time_s", 0.1), "keyposes[2].time_s must be later"),
    (lambda d: d["keyposes"][0].__setitem__("source", "guessed"),
     "keyposes[0].source must be one of detected, manual"),
    (lambda d: d["keyposes"][0].__setitem__("locked", "yes"), "keyposes[0].locked must be true or false"),
    (lambda d: d.__setitem__("tempo", 0), "tempo must be a tempo ratio (1 = as captured, 2 = twice as fast) of at least 0.1, not 0"),
    (lambda d: d["beats"].__setitem__("tempo_bpm", "fast"), "beats.tempo_bpm must be a tempo"),
    # 5000 BPM: a beat every 1.5 frames, the keypose splines came out empty (a traceback)
    (lambda d: d["beats"].__setitem__("tempo_bpm", 5000),
     "beats.tempo_bpm must be a tempo in beats per minute of at most 400"),
    (lambda d: d["beats"].__setitem__("times_s", [0.5, 0.4]), "beats.times_s[1] must be later"),
    (lambda d: d["beats"].__setitem__("bpm_hint", 2),
     "beats.bpm_hint must be the music's rough tempo in beats per minute of at least 10"),
    (lambda d: d["tempo_map"][1].__setitem__("first_keypose", 9), "tempo_map[1].first_keypose must be"),
    (lambda d: d["export_presets"][0]["formats"].__setitem__(1, "fbx"),
     "export_presets[0].formats[1] must be one of csv, seq, openhrp, gmr, npz, bvh"),
    (lambda d: d["export_presets"][1].__setitem__("rate_hz", -5), "export_presets[1].rate_hz"),
    (lambda d: d["safety"].__setitem__("angle_band", 1.5), "safety.angle_band must be a fraction"),
    (lambda d: d["safety"]["joints"]["arm_left_4_joint"].__setitem__("stiffness", 3),
     "safety.joints.arm_left_4_joint.stiffness is not a joint bound"),
    (lambda d: d["styles"]["weights"].__setitem__("torso_yaw", -1), "styles.weights.torso_yaw"),
    (lambda d: d["capture"].__setitem__("up_axis", "w"), "capture.up_axis must be one of x, y, z"),
    (lambda d: d.__setitem__("method", "magic"), "method must be one of styles, proportional"),
    (lambda d: d.pop("name"), "name must be a non-empty text"),
    (lambda d: d.__setitem__("keyposes", {"0": 1}), "keyposes must be a list"),
]


@pytest.mark.parametrize("damage, expected", BAD_FIELDS)
def test_a_bad_field_is_named_in_the_message(tmp_path, damage, expected):
    document = full_project(tmp_path).to_dict(base_dir=tmp_path)
    damage(document)
    path = tmp_path / "bad.smproj"
    path.write_text(json.dumps(document))
    with pytest.raises(StylemotionError) as caught:
        load_project(path)
    assert expected in str(caught.value)


def test_broken_json_and_missing_file_are_user_errors(tmp_path):
    path = tmp_path / "broken.smproj"
    path.write_text('{"format_version": 2, "name": ')
    with pytest.raises(StylemotionError, match="JSON is broken at line 1"):
        load_project(path)
    with pytest.raises(StylemotionError, match="does not exist"):
        load_project(tmp_path / "nothing.smproj")


@pytest.mark.parametrize("failing", ["fsync", "replace", "write"])
def test_a_save_killed_halfway_leaves_the_previous_project_intact(tmp_path, monkeypatch, failing):
    path = tmp_path / "piece.smproj"
    original = full_project(tmp_path)
    save_project(original, path)
    before = path.read_bytes()

    changed = original.copy()
    changed.tempo = 0.85
    changed.keyposes.append(Keypose(9.0))

    class Killed(RuntimeError):
        pass

    def die(*args, **kwargs):
        raise Killed("power cut")

    if failing == "write":
        # Die after half the document reached the temporary file.
        import io
        real_fdopen = os.fdopen

        def half_writer(fd, *args, **kwargs):
            handle = real_fdopen(fd, *args, **kwargs)
            real_write = handle.write

            def write(text):
                real_write(text[:len(text) // 2])
                handle.flush()
                raise Killed("power cut")
            handle.write = write
            return handle
        monkeypatch.setattr(os, "fdopen", half_writer)
        assert io  # (the handle is a normal text wrapper; only its write is replaced)
    else:
        monkeypatch.setattr(os, failing, die)
    with pytest.raises(Killed):
        save_project(changed, path)
    monkeypatch.undo()
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["piece.smproj"]
    assert load_project(path) == original


def test_save_refuses_an_invalid_project_and_keeps_the_file(tmp_path):
    path = tmp_path / "piece.smproj"
    project = full_project(tmp_path)
    save_project(project, path)
    before = path.read_bytes()
    project.tempo = -1.0
    with pytest.raises(StylemotionError, match="tempo must be"):
        save_project(project, path)
    assert path.read_bytes() == before


def test_new_project_defaults(tmp_path):
    project = new_project(tmp_path / "caps" / "solo.c3d")
    assert project.name == "solo" and project.robot == "talos"
    assert project.capture == tmp_path / "caps" / "solo.c3d"
    assert project.keyposes == [] and project.tempo == 1.0 and project.method == "styles"
    path = save_project(project, tmp_path / "solo.smproj")
    assert json.loads(path.read_text())["capture"]["path"] == "caps/solo.c3d"


# ------------------------------------------------------------------ keypose editing
def _times(project):
    return [k.time_s for k in project.keyposes]


def test_add_keypose_keeps_order_and_refuses_a_taken_time(tmp_path):
    project = full_project(tmp_path)
    assert project.add_keypose(2.0) == 2
    assert _times(project) == [0.25, 1.5, 2.0, 2.75, 4.0]
    assert project.keyposes[2] == Keypose(2.0, "manual", False)
    # The tempo segment that started at keypose 2 (t = 2.75) still starts there.
    assert [s.first_keypose for s in project.tempo_map] == [0, 3]
    with pytest.raises(StylemotionError, match="already a keypose at 2.000 s"):
        project.add_keypose(2.0)
    with pytest.raises(StylemotionError, match="number of seconds"):
        project.add_keypose(-0.5)


def test_move_keypose_refuses_a_locked_one_and_resorts(tmp_path):
    project = full_project(tmp_path)
    with pytest.raises(StylemotionError, match="locked"):
        project.move_keypose(1, 1.6)
    assert _times(project) == [0.25, 1.5, 2.75, 4.0]
    assert project.move_keypose(0, 3.5) == 2
    assert _times(project) == [1.5, 2.75, 3.5, 4.0]
    assert project.keyposes[2].source == "manual"
    with pytest.raises(StylemotionError, match="already a keypose"):
        project.move_keypose(3, 3.5)
    project.set_locked(1, False)
    assert project.move_keypose(1, 2.5) == 1 and _times(project)[1] == 2.5


def test_remove_keypose_shifts_the_tempo_map(tmp_path):
    project = full_project(tmp_path)
    removed = project.remove_keypose(1)
    assert removed == Keypose(1.5, "manual", True)
    assert _times(project) == [0.25, 2.75, 4.0]
    assert [(s.first_keypose, s.tempo) for s in project.tempo_map] == [(0, 0.85), (1, 1.2)]
    with pytest.raises(StylemotionError, match="no keypose 7"):
        project.remove_keypose(7)
    # The edited project is still a valid document.
    save_project(project, tmp_path / "edited.smproj")
    assert load_project(tmp_path / "edited.smproj") == project
    # a tempo change from the last keypose on goes with it (there is no next keypose)
    project.remove_keypose(len(project.keyposes) - 1)
    assert [(s.first_keypose, s.tempo) for s in project.tempo_map] == [(0, 0.85), (1, 1.2)]
    last = len(project.keyposes) - 1
    project.tempo_map[-1].first_keypose = last
    project.remove_keypose(last)
    assert [(s.first_keypose, s.tempo) for s in project.tempo_map] == [(0, 0.85)]
    save_project(project, tmp_path / "edited.smproj")
    assert load_project(tmp_path / "edited.smproj") == project


def test_a_tempo_outside_what_a_plan_is_made_for_is_refused_where_it_is_given(tmp_path):
    import json
    project = full_project(tmp_path)
    save_project(project, tmp_path / "ok.smproj")
    document = json.loads((tmp_path / "ok.smproj").read_text())
    for key, value, where in (("tempo", 0.05, "tempo must be"), ("tempo", 1e9, "at most 10"),
                              ("tempo_map", [{"first_keypose": 0, "tempo": 40.0}],
                               "tempo_map.0..tempo")):
        bad = dict(document, **{key: value})
        (tmp_path / "bad.smproj").write_text(json.dumps(bad))
        with pytest.raises(StylemotionError, match=where):
            load_project(tmp_path / "bad.smproj")
    # JSON no reader can take: brackets nested 100,000 deep, a 5000-digit number
    for text in ("[" * 100000 + "]" * 100000, '{"tempo": ' + "9" * 5000 + "}"):
        (tmp_path / "bad.smproj").write_text(text)
        with pytest.raises(StylemotionError, match="not a Stylemotion project"):
            load_project(tmp_path / "bad.smproj")


def test_replace_detected_keeps_manual_and_locked_keyposes(tmp_path):
    project = full_project(tmp_path)
    project.replace_detected([0.5, 1.5, 3.0, 2.75])
    assert [(k.time_s, k.source, k.locked) for k in project.keyposes] == [
        (0.5, "detected", False), (1.5, "manual", True), (2.75, "detected", True),
        (3.0, "detected", False), (4.0, "manual", False)]


def test_atomic_write_refuses_a_folder_and_an_unmakeable_folder(tmp_path):
    """Every writer goes through atomic_write: a folder given as the file (was an
    IsADirectoryError traceback from `live -o FOLDER`) or a folder that cannot be made
    is a StylemotionError naming the path, and nothing is left behind."""
    from stylemotion.export.atomic import atomic_write
    with pytest.raises(StylemotionError, match="is a folder: give a file name in it"):
        with atomic_write(tmp_path) as handle:
            handle.write("x")
    blocker = tmp_path / "plain_file"
    blocker.write_text("not a folder")
    with pytest.raises(StylemotionError, match="cannot write"):
        with atomic_write(blocker / "sub" / "motion.csv") as handle:
            handle.write("x")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["plain_file"]


def test_the_projects_own_joint_map_is_read(tmp_path):
    # capture.mapping (common joint -> source joint) reached the BVH reader as a file
    # name: every project with one failed with an 'internal error'
    import numpy as np

    from stylemotion import pipeline
    from stylemotion.skeleton import COMMON_JOINTS
    root = Path(__file__).resolve().parents[1]
    project = pipeline.project_from_input(root / "projects" / "folk_dance.smproj")
    _, plain = pipeline.Pipeline().capture(project)
    project.capture_options.mapping = {"left_hand": "left_wrist"}
    _, mapped = pipeline.Pipeline().capture(project)
    assert mapped.metadata["joint_map"]["left_hand"] == "left_wrist"
    hand, wrist = COMMON_JOINTS.index("left_hand"), COMMON_JOINTS.index("left_wrist")
    np.testing.assert_allclose(mapped.positions[:, hand], plain.positions[:, wrist], atol=1e-9)
    project.capture_options.mapping = {"left_hand": "LeftHand"}
    with pytest.raises(StylemotionError, match=r"the project's joint map.*does not have: "
                                               r"left_hand = 'LeftHand'"):
        pipeline.Pipeline().capture(project)
