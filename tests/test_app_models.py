"""The Qt item models on their own: every edit through them changes the project exactly
as the same edit through the Project's methods does, and undo / redo are exact."""
from __future__ import annotations

from pathlib import Path

import pytest

pytest.importorskip("PySide6")
pytest.importorskip("pytestqt")

from PySide6.QtCore import Qt  # noqa: E402

from app.document import Document  # noqa: E402
from app.models import KeyposeModel, TempoMapModel  # noqa: E402
from stylemotion.errors import StylemotionError  # noqa: E402
from stylemotion.project import TempoSegment, load_project  # noqa: E402

SAMPLE = Path(__file__).resolve().parents[1] / "projects" / "folk_dance.smproj"


@pytest.fixture
def doc(qtbot):
    return Document(load_project(SAMPLE))


def test_keypose_edits_match_the_core_api(doc):
    model = KeyposeModel(doc)
    original = doc.project.copy()
    twin = doc.project.copy()
    n = len(twin.keyposes)
    assert model.rowCount() == n > 3

    assert model.add(1.5) == twin.add_keypose(1.5)
    assert doc.project == twin
    assert model.rowCount() == n + 1
    new_index = model.move(3, 3.9)
    assert new_index == twin.move_keypose(3, 3.9)
    assert doc.project == twin
    model.set_locked(0, True)
    twin.set_locked(0, True)
    model.remove(2)
    twin.remove_keypose(2)
    assert doc.project == twin
    assert doc.project.keyposes[0].locked and doc.project.keyposes[new_index - 1].source in (
        "manual", "detected")

    stack = doc.undo_stack
    assert stack.count() == 4
    for _ in range(4):
        stack.undo()
    assert doc.project == original
    for _ in range(4):
        stack.redo()
    assert doc.project == twin


def test_set_data_moves_and_locks_through_commands(doc):
    model = KeyposeModel(doc)
    twin = doc.project.copy()
    assert model.setData(model.index(1, model.TIME), "2.5")
    twin.move_keypose(1, 2.5)
    assert doc.project == twin
    assert model.data(model.index(1, model.SOURCE)) == "manual"
    assert model.setData(model.index(1, model.LOCKED), Qt.Checked, Qt.CheckStateRole)
    twin.set_locked(1, True)
    assert doc.project == twin
    assert model.data(model.index(1, model.LOCKED), Qt.CheckStateRole) == Qt.Checked
    assert doc.undo_stack.count() == 2


def test_refused_edits_leave_project_and_stack_untouched(doc):
    model = KeyposeModel(doc)
    model.set_locked(4, True)
    before = doc.project.copy()
    count = doc.undo_stack.count()
    with pytest.raises(StylemotionError, match="locked"):
        model.move(4, 4.0)
    with pytest.raises(StylemotionError, match="already a keypose"):
        model.add(doc.project.keyposes[2].time_s)
    with pytest.raises(StylemotionError):
        model.move(1, -3.0)
    errors = []
    doc.error.connect(errors.append)
    assert not model.setData(model.index(4, model.TIME), 1.0)   # locked: reported, refused
    assert errors and "locked" in errors[0]
    assert doc.project == before and doc.undo_stack.count() == count


def test_tempo_map_follows_keypose_indices_like_the_core(doc):
    keyposes, tempo_map = KeyposeModel(doc), TempoMapModel(doc)
    twin = doc.project.copy()
    tempo_map.add(3, 1.2)
    tempo_map.add(0, 0.9)
    twin.tempo_map = [TempoSegment(0, 0.9), TempoSegment(3, 1.2)]
    assert doc.project == twin
    assert tempo_map.rowCount() == 2
    assert tempo_map.data(tempo_map.index(1, tempo_map.FIRST)) == 4    # shown from 1
    # a keypose added before keypose 3 shifts the segment, as Project.add_keypose does
    keyposes.add(0.2)
    twin.add_keypose(0.2)
    assert doc.project == twin and doc.project.tempo_map[1].first_keypose == 4
    keyposes.remove(1)
    twin.remove_keypose(1)
    assert doc.project == twin
    assert tempo_map.setData(tempo_map.index(1, tempo_map.TEMPO), "1.5")
    twin.tempo_map[1].tempo = 1.5
    assert doc.project == twin
    # a non-increasing map is refused by the project's own validation
    # (named as the app shows it: tempo change 3, keyposes counted from 1)
    n = len(doc.project.keyposes)
    with pytest.raises(StylemotionError, match=f"tempo change 3: its first keypose must be a "
                                               f"keypose from 1 to {n}$"):
        tempo_map.add(n + 5, 1.1)
    tempo_map.remove(0)
    twin.tempo_map.pop(0)
    assert doc.project == twin
    while doc.undo_stack.canUndo():
        doc.undo_stack.undo()
    assert doc.project == load_project(SAMPLE)


def test_an_edit_outside_what_a_plan_is_made_for_is_refused_in_the_apps_words(doc):
    from app import commands
    before = doc.project.copy()
    for value in (0.05, 40.0):
        assert not doc.try_push(commands.SetTempo(value))
        assert doc.project == before and not doc.dirty
    errors = []
    doc.error.connect(errors.append)
    assert not doc.try_push(commands.SetTempoMap([(0, 1.0), (3, 1e9)]))
    assert errors == ["tempo change 2: its tempo must be a tempo ratio (1 = as captured, "
                      "2 = twice as fast) of at most 10, not 1e+09"]
    assert doc.project == before


def test_tempo_edits_merge_into_one_undo_step(doc):
    from app import commands
    for value in (1.05, 1.1, 1.15):
        doc.push(commands.SetTempo(value))
    assert doc.project.tempo == 1.15
    assert doc.undo_stack.count() == 1
    doc.undo_stack.undo()
    assert doc.project.tempo == 1.0
    doc.undo_stack.redo()
    assert doc.project.tempo == 1.15


def test_autosave_writes_a_loadable_copy_beside_the_project(doc, tmp_path):
    from app import commands
    from app.document import autosave_path
    from stylemotion.project import save_project
    path = tmp_path / "piece.smproj"
    save_project(doc.project, path)
    doc.push(commands.AddKeypose(0.5))
    written = doc.autosave()
    assert written == autosave_path(path) and written.exists()
    assert doc.project.path == path.resolve()          # the document's own path unchanged
    assert load_project(written) == doc.project
    assert load_project(path) != doc.project           # the project file untouched
    doc.save()
    assert not written.exists() and load_project(path) == doc.project


def test_an_autosave_the_projects_folder_refuses_goes_to_the_fallback_said_once(tmp_path):
    # a read-only project folder opened a warning box per edit and autosaved nothing
    from app import commands
    from app.document import Document, autosave_path
    fallback = tmp_path / "app" / "untitled.smproj.autosave"
    doc = Document(load_project(SAMPLE), autosave_fallback=fallback)
    blocker = tmp_path / "blocker"
    blocker.write_text("a file where the project's folder should be")
    doc.project.path = blocker / "piece.smproj"          # no autosave can go beside it
    said = []
    doc.error.connect(said.append)
    for t in (0.5, 0.7, 0.9):
        doc.push(commands.AddKeypose(t))
        assert doc.autosave() == fallback
    assert len(said) == 1 and "autosaving to" in said[0] and str(fallback) in said[0]
    assert load_project(fallback) == doc.project
    # the fallback refusing too is said once, not per edit
    doc.autosave_fallback = tmp_path / "blocker" / "x.autosave"
    for t in (1.1, 1.3):
        doc.push(commands.AddKeypose(t))
        assert doc.autosave() is None
    assert len(said) == 2 and said[1].startswith("autosave failed")
    # saved somewhere writable, the autosaves of both names are gone
    fallback2 = tmp_path / "piece2.smproj"
    doc.autosave_fallback = fallback
    doc.save(fallback2)
    assert not fallback.exists() and not autosave_path(fallback2).exists()


def test_save_as_removes_the_autosave_of_the_name_it_had(doc, tmp_path):
    # reopening the old name offered back changes already saved under the new one
    from app import commands
    from app.document import autosave_path
    from stylemotion.project import save_project
    old = tmp_path / "piece.smproj"
    save_project(doc.project, old)
    doc.push(commands.AddKeypose(0.5))
    assert doc.autosave() == autosave_path(old)
    doc.save(tmp_path / "renamed.smproj")
    assert not autosave_path(old).exists()


def test_the_timer_autosave_writes_in_the_background_and_a_save_removes_it(doc, tmp_path, qtbot):
    from app import commands
    from app.document import AUTOSAVE_DELAY_MS, autosave_path
    from stylemotion.project import save_project
    path = tmp_path / "piece.smproj"
    save_project(doc.project, path)
    doc.push(commands.AddKeypose(0.5))
    target = autosave_path(path)
    assert not target.exists()
    qtbot.waitUntil(lambda: target.exists() and doc.last_autosave == target,
                    timeout=AUTOSAVE_DELAY_MS + 5000)
    assert load_project(target) == doc.project
    # an autosave of an edit that a save overtook is never written after the save
    doc.push(commands.AddKeypose(0.7))
    doc.autosave_in_background()
    doc.save()
    qtbot.wait(300)
    assert not target.exists() and load_project(path) == doc.project


def test_the_fault_panel_summary_gives_the_legs_and_the_floor(qtbot):
    from app.docks import FaultPanel
    from app.models import FaultModel
    panel = FaultPanel(FaultModel())
    qtbot.addWidget(panel)
    panel.set_report({"tempo": 1.0, "robot": "g1", "method": "styles",
                      "max_angle_ratio": 0.8, "max_velocity_ratio": 0.6, "angle_bound": 0.8,
                      "velocity_bound": 0.65, "zmp_min_margin_m": -0.021,
                      "min_leg_distance_m": 0.057, "lowest_sole_point_m": -0.085,
                      "faults": [{"kind": "floor", "subject": "left foot", "start_frame": 133,
                                  "end_frame": 271, "value": -0.085, "bound": -0.005,
                                  "fixed": False, "note": "the left sole 8.5 cm below"}],
                      "modifications": []})
    text = panel.summary.text()
    assert "ZMP margin -2.1 cm" in text and "closest legs 5.7 cm" in text
    assert "lowest sole -8.5 cm" in text and "1 fault(s) remain" in text
