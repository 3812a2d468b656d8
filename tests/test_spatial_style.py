"""Style parameters: JSON round trip, rejected demonstrations, blending, CLI."""
from __future__ import annotations

import json

import numpy as np
import pytest

from stylemotion import samples
from stylemotion.spatial.style import blend, extract_style, load_style
from stylemotion.spatial.taskmodel import NoFit, RAISE_HAND, RINGTOSS, Track, track_from_capture


@pytest.fixture(scope="module")
def throws():
    return {p: [track_from_capture(c, f"{p}_{i}") for i, c in enumerate(samples.ring_toss(p, 6, 3))]
            for p in ("A", "C")}


def test_a_still_demo_is_reported_not_dropped(throws):
    still = Track("still", 120.0, np.repeat(throws["A"][0].points[:1], 200, 0),
                  throws["A"][0].arm_length)
    style = extract_style(RINGTOSS, throws["A"] + [still], "A")
    assert len(style.demonstrations) == 6
    assert [r["demo"] for r in style.rejected] == ["still"]
    assert style.rejected[0]["reason"]
    with pytest.raises(NoFit):
        RAISE_HAND.segment(still)


def test_json_round_trip(throws, tmp_path):
    style = extract_style(RINGTOSS, throws["A"], "A")
    back = load_style(style.save(tmp_path / "a.json"))
    for name, ts in style.tasks.items():
        np.testing.assert_allclose(back.tasks[name].mean, ts.mean)
        np.testing.assert_allclose(back.tasks[name].variance, ts.variance)
    assert back.demonstrations == style.demonstrations
    data = json.loads((tmp_path / "a.json").read_text())
    assert set(data["samples"]) == set(style.demonstrations)


def test_blends(throws):
    a = extract_style(RINGTOSS, throws["A"], "A")
    c = extract_style(RINGTOSS, throws["C"], "C")
    for method in ("wasserstein", "mixture"):
        b0, b1 = blend(a, c, 0.0, method), blend(a, c, 1.0, method)
        np.testing.assert_allclose(b0.tasks["RELEASE"].mean, a.tasks["RELEASE"].mean, atol=1e-12)
        np.testing.assert_allclose(b1.tasks["RELEASE"].variance, c.tasks["RELEASE"].variance,
                                   rtol=1e-9)
    half_w, half_m = blend(a, c, 0.5, "wasserstein"), blend(a, c, 0.5, "mixture")
    ta, tc = a.tasks["RELEASE"], c.tasks["RELEASE"]
    # the mixture widens by the spread of the means; the W2 blend does not
    assert np.all(half_m.tasks["RELEASE"].variance >= half_w.tasks["RELEASE"].variance - 1e-12)
    assert np.all(half_w.tasks["RELEASE"].variance <= np.maximum(ta.variance, tc.variance) + 1e-12)
    # a blended demonstration sits between its parents in likelihood
    skills = {t: a.tasks[t].mean + 0.5 * a.tasks[t].deviation(c.tasks[t].mean)
              for t in a.tasks}       # halfway, on the circle for the angles
    assert half_w.log_likelihood(skills) > max(a.log_likelihood(skills), c.log_likelihood(skills))


def test_cli_extract_classify_blend(tmp_path, capsys):
    from stylemotion.capture.bvh_write import save_bvh
    from stylemotion.cli import main
    files = {}
    for p in ("A", "C"):
        files[p] = [str(save_bvh(c, tmp_path / f"{p}{i}.bvh"))
                    for i, c in enumerate(samples.ring_toss(p, 5, 11))]
        assert main(["style", "extract", *files[p][:4], "--task", "ringtoss",
                     "-o", str(tmp_path / f"{p}.json")]) == 0
    capsys.readouterr()
    assert main(["style", "classify", files["A"][4], files["C"][4], "--styles",
                 str(tmp_path / "A.json"), str(tmp_path / "C.json"), "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)
    assert [r["style"] for r in rows] == ["A", "C"]
    assert set(rows[0]["log_likelihood"]) == {"A", "C"}
    assert main(["style", "blend", str(tmp_path / "A.json"), str(tmp_path / "C.json"),
                 "--weight", "0.3", "-o", str(tmp_path / "AC.json")]) == 0
    assert load_style(tmp_path / "AC.json").metadata["blend"]["weight"] == 0.3
    assert main(["style", "blend", str(tmp_path / "A.json"), str(tmp_path / "C.json"),
                 "--weight", "3", "-o", str(tmp_path / "x.json")]) == 2


def test_a_skill_parameter_weight_pulls_that_parameter_to_the_style():
    """The app's per-parameter weights reach E_style: weighting 'duration' (or
    'hand_z') 100x brings the robot's value of it much closer to the style's mean, in
    units of the style's own spread, and an unknown name is refused."""
    from stylemotion import samples
    from stylemotion.errors import StylemotionError
    from stylemotion.robot import load_robot
    from stylemotion.spatial.optimise import imitate
    from stylemotion.spatial.style import extract_style
    from stylemotion.spatial.taskmodel import track_from_capture

    style = extract_style("ringtoss", [track_from_capture(c)
                                       for c in samples.ring_toss("B", 12, 0)], "B")
    robot = load_robot("talos")

    def z(result, kind):
        out = []
        for task, values in result.report["skill_parameters"].items():
            ts = style.tasks[task]
            for i, name in enumerate(values):
                if name.split(".", 1)[-1] == kind:
                    out.append(abs(values[name] - ts.mean[i]) / np.sqrt(ts.floored_variance[i]))
        return max(out)

    plain = imitate(style, robot, 2.5)
    for kind in ("duration", "hand_z"):
        weighted = imitate(style, robot, 2.5, weights={kind: 100.0})
        assert weighted.report["weights"] == {kind: 100.0}
        assert z(weighted, kind) < 0.5 * z(plain, kind), (kind, z(weighted, kind), z(plain, kind))
        assert weighted.report["ring"]["distance_to_goal_m"] < 0.05
    with pytest.raises(StylemotionError, match="unknown skill parameter 'wingspan'"):
        imitate(style, robot, 2.5, weights={"wingspan": 2.0})


@pytest.mark.parametrize("weight, message", [("duration=x", "give PARAMETER=NUMBER"),
                                             ("wingspan=2", "unknown skill parameter"),
                                             ("duration=-1", "must be a number >= 0")])
def test_style_imitate_cli_refuses_a_bad_weight(weight, message, tmp_path, capsys):
    from stylemotion.cli import main
    style = extract_style("ringtoss", [track_from_capture(c)
                                       for c in samples.ring_toss("A", 6, 0)], "A")
    path = style.save(tmp_path / "a.json")
    out = tmp_path / "im.csv"
    assert main(["style", "imitate", str(path), "--weight", weight, "-o", str(out)]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


# ---------------------------------------------------------------- damaged style files
def _damage(doc, change):
    import copy
    doc = copy.deepcopy(doc)
    change(doc)
    return doc


def _parent(doc, keys):
    for k in keys[:-1]:
        doc = doc[k]
    return doc


def _set(*keys_value):
    *keys, value = keys_value
    return lambda doc: _parent(doc, keys).__setitem__(keys[-1], value)


def _del(*keys):
    return lambda doc: _parent(doc, keys).__delitem__(keys[-1])


# (case, how the document is damaged, text the message must contain: the field)
DAMAGE = [
    ("top-list", lambda d: [1, 2, 3], "the top level is a list"),
    ("top-null", lambda d: None, "the top level is null"),
    ("top-string", lambda d: "hello", "the top level is a string"),
    ("no-task-model", lambda d: _damage(d, _del("task_model")), "task_model is missing"),
    ("task-model-int", lambda d: _damage(d, _set("task_model", 5)), "task_model must be"),
    ("task-model-unknown", lambda d: _damage(d, _set("task_model", "juggling")),
     "task_model is 'juggling'"),
    ("relabelled", lambda d: _damage(d, _set("task_model", "raise-hand")),
     "tasks.TAKEBACK is not a task of the raise-hand model"),
    ("tasks-list", lambda d: _damage(d, _set("tasks", [])), "tasks must be an object"),
    ("tasks-empty", lambda d: _damage(d, _set("tasks", {})), "tasks has no TAKEBACK task"),
    ("task-missing", lambda d: _damage(d, _del("tasks", "RELEASE")), "tasks has no RELEASE"),
    ("task-extra", lambda d: _damage(d, _set("tasks", "EXTRA", d["tasks"]["RELEASE"])),
     "tasks.EXTRA is not a task"),
    ("task-int", lambda d: _damage(d, _set("tasks", "RELEASE", 5)),
     "tasks.RELEASE must be an object"),
    ("mean-short", lambda d: _damage(d, _set("tasks", "RELEASE", "mean",
                                             d["tasks"]["RELEASE"]["mean"][:3])),
     "tasks.RELEASE.mean has 3 values, the ringtoss model has 35"),
    ("mean-string", lambda d: _damage(d, _set("tasks", "RELEASE", "mean", "abc")),
     "tasks.RELEASE.mean must be a list"),
    ("mean-null", lambda d: _damage(d, _set("tasks", "RELEASE", "mean", 0, None)),
     "tasks.RELEASE.mean[0] (start.hand_x) must be a finite number"),
    ("mean-nan", lambda d: _damage(d, _set("tasks", "RELEASE", "mean", 4, float("nan"))),
     "tasks.RELEASE.mean[4]"),
    ("variance-negative", lambda d: _damage(d, _set("tasks", "TAKEBACK", "variance", 2, -1.0)),
     "tasks.TAKEBACK.variance[2]"),
    ("variance-missing", lambda d: _damage(d, _del("tasks", "TAKEBACK", "variance")),
     "tasks.TAKEBACK.variance is missing"),
    ("unit", lambda d: _damage(d, _set("tasks", "RELEASE", "units", 0, "furlong")),
     "tasks.RELEASE.units[0] is 'furlong'"),
    ("parameter", lambda d: _damage(d, _set("tasks", "RELEASE", "parameters", 1, "wingspan")),
     "tasks.RELEASE.parameters[1] is 'wingspan'"),
    ("n-string", lambda d: _damage(d, _set("tasks", "RELEASE", "n", "x")), "tasks.RELEASE.n"),
    ("demos-int", lambda d: _damage(d, _set("demonstrations", 5)), "demonstrations must be"),
    ("meta-list", lambda d: _damage(d, _set("metadata", [1])), "metadata must be an object"),
    ("version-newer", lambda d: _damage(d, _set("version", 99)), "newer Stylemotion (version 99)"),
    ("version-string", lambda d: _damage(d, _set("version", "1")), "version must be"),
]


@pytest.fixture(scope="module")
def style_document():
    style = extract_style(RINGTOSS, [track_from_capture(c)
                                     for c in samples.ring_toss("A", 5, 0)], "A")
    return style.to_dict()


@pytest.mark.parametrize("case, damage, field", DAMAGE, ids=[c[0] for c in DAMAGE])
def test_a_damaged_style_file_is_refused_naming_the_field(case, damage, field, style_document,
                                                          tmp_path):
    from stylemotion.errors import StylemotionError
    path = tmp_path / f"{case}.json"
    path.write_text(json.dumps(damage(style_document)))
    with pytest.raises(StylemotionError) as error:
        load_style(path)
    assert field in str(error.value)
    assert str(path) in str(error.value)


@pytest.mark.parametrize("content", [bytes(range(256)), b"", b'{"format": "stylemotion-st'],
                         ids=["binary", "empty", "truncated"])
def test_an_unreadable_style_file_is_refused(content, tmp_path):
    from stylemotion.errors import StylemotionError
    path = tmp_path / "s.json"
    path.write_bytes(content)
    with pytest.raises(StylemotionError, match="s.json: (not a style file|cannot read)"):
        load_style(path)


@pytest.mark.parametrize("command", ["imitate", "blend", "classify"])
def test_every_style_command_exits_2_on_a_damaged_style(command, style_document, tmp_path,
                                                        capsys):
    from stylemotion.capture.bvh_write import save_bvh
    from stylemotion.cli import main
    good = tmp_path / "good.json"
    good.write_text(json.dumps(style_document))
    bad = tmp_path / "bad.json"
    doc = json.loads(json.dumps(style_document))
    doc["tasks"]["EXTRA"] = doc["tasks"]["RELEASE"]     # once found only after optimising
    bad.write_text(json.dumps(doc))
    out = tmp_path / "out.csv"
    if command == "imitate":
        argv = ["style", "imitate", str(bad), "-o", str(out)]
    elif command == "blend":
        argv = ["style", "blend", str(good), str(bad), "--weight", "0.5", "-o", str(out)]
    else:
        demo = save_bvh(samples.ring_toss("A", 1, 3)[0], tmp_path / "d.bvh")
        argv = ["style", "classify", str(demo), "--styles", str(good), str(bad)]
    assert main(argv) == 2
    assert "tasks.EXTRA is not a task of the ringtoss model" in capsys.readouterr().err
    assert not out.exists()


def test_a_written_style_reads_back_valid(style_document, tmp_path):
    """The validator accepts what the code writes (and a blend of it)."""
    from stylemotion.spatial.style import style_from_dict, validate_style_document
    validate_style_document(style_document)
    style = style_from_dict(style_document)
    validate_style_document(blend(style, style, 0.5).to_dict())
