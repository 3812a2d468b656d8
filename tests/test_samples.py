"""The synthetic folk dance: human kinematics and an exact ground truth."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from stylemotion.samples import BODY, folk_dance, whole_body_speed
from stylemotion.skeleton import JOINT_INDEX, PARENT

ROOT = Path(__file__).resolve().parents[1]
CASES = [(60.0, 1), (100.0, 0), (140.0, 2), (120.0, 5)]


@pytest.fixture(scope="module", params=CASES, ids=lambda c: f"{c[0]:g}bpm-seed{c[1]}")
def sample(request):
    bpm, seed = request.param
    return folk_dance(bpm=bpm, cycles=2, seed=seed)


def _frames(capture, start, end):
    t = capture.times
    return (t >= start) & (t <= end)


def _foot_down_intervals(sample, foot):
    """Intervals where ``foot`` is in stance: between its own steps."""
    steps = [s for s in sample.truth.steps if s["foot"] == foot]
    edges = [0.0] + [x for s in steps for x in (s["start_s"], s["end_s"])] + \
        [sample.capture.duration_s]
    return list(zip(edges[::2], edges[1::2]))


def test_bone_lengths_are_constant(sample):
    p = sample.capture.positions
    worst = max(np.ptp(np.linalg.norm(p[:, JOINT_INDEX[j]] - p[:, JOINT_INDEX[parent]], axis=1))
                for j, parent in PARENT.items() if parent)
    assert worst < 1e-3


def test_feet_never_below_floor_and_flat_in_stance(sample):
    c = sample.capture
    for foot in ("left", "right"):
        ankle, toe = c.joint(f"{foot}_ankle"), c.joint(f"{foot}_toe")
        assert min(ankle[:, 2].min(), toe[:, 2].min()) > -1e-3
        for start, end in _foot_down_intervals(sample, foot):
            sel = _frames(c, start, end)
            assert np.allclose(ankle[sel, 2], BODY.ankle_z, atol=1e-4)
            assert np.all((toe[sel, 2] >= 0.02) & (toe[sel, 2] <= 0.05))


def test_stance_feet_do_not_slide(sample):
    c = sample.capture
    for foot in ("left", "right"):
        for joint in (f"{foot}_ankle", f"{foot}_toe"):
            p = c.joint(joint)
            for start, end in _foot_down_intervals(sample, foot):
                sel = p[_frames(c, start, end)]
                assert np.linalg.norm(sel - sel[0], axis=1).max() < 2e-3


def test_truth_steps_match_foot_heights(sample):
    c = sample.capture
    t = c.times
    for step in sample.truth.steps:
        lift = c.joint(f"{step['foot']}_ankle")[:, 2] - BODY.ankle_z
        inner = (t > step["start_s"] + 0.5 / c.rate_hz) & (t < step["end_s"] - 0.5 / c.rate_hz)
        assert lift[inner].min() > 1e-7                       # up during the whole step
        quarter = (step["end_s"] - step["start_s"]) / 4
        middle = (t > step["start_s"] + quarter) & (t < step["end_s"] - quarter)
        assert lift[middle].min() > 0.01                      # clearly up mid-step
        assert abs(lift[inner].max() - step["height_m"]) < 1e-3
        assert 0.08 <= step["height_m"] <= 0.12
        landed = c.joint(f"{step['foot']}_ankle")[t >= step["end_s"]][0, :2]
        assert np.linalg.norm(landed - step["landing_xy"]) < 1e-3
    for stand in sample.truth.stands:
        sel = _frames(c, stand["start_s"], stand["end_s"])
        for foot in ("left", "right"):
            assert np.abs(c.joint(f"{foot}_ankle")[sel, 2] - BODY.ankle_z).max() < 1e-4


def test_steps_alternate_and_the_dance_stays_in_place(sample):
    steps = sample.truth.steps
    feet = [s["foot"] for s in steps]
    assert feet == ["left", "right"] * (len(steps) // 2)
    c = sample.capture
    for foot in ("left", "right"):
        a = c.joint(f"{foot}_ankle")[:, :2]
        assert np.linalg.norm(a[-1] - a[0]) < 1e-3                 # back home at the end
        assert np.linalg.norm(a - a[0], axis=1).max() > 0.1        # but it travelled
    # every step lands a stride away from where the foot was
    prev = {f: c.joint(f"{f}_ankle")[0, :2] for f in ("left", "right")}
    for s in steps:
        assert np.linalg.norm(np.array(s["landing_xy"]) - prev[s["foot"]]) > 0.1
        prev[s["foot"]] = np.array(s["landing_xy"])
    # stands: both feet down, between and around the steps, covering the capture
    stands = sample.truth.stands
    assert len(stands) == len(steps) + 1
    assert stands[0]["start_s"] == 0.0 and stands[-1]["end_s"] == pytest.approx(c.duration_s)
    for stand, step in zip(stands[1:], steps):
        assert stand["start_s"] == step["end_s"]


def test_squats_depth_timing_and_zero_speed(sample):
    c = sample.capture
    t = c.times
    z = c.joint("pelvis")[:, 2]
    vz = np.gradient(z, 1.0 / c.rate_hz)
    squats = sample.truth.squats
    assert len(squats) == len(sample.truth.keypose_times_s[::2])
    for sq in squats:
        sel = _frames(c, sq["start_s"], sq["end_s"])
        depth = BODY.pelvis_z - z[sel].min()
        assert abs(depth - sq["depth_m"]) < 5e-3
        assert 0.08 <= sq["depth_m"] <= 0.15
        assert abs(t[sel][np.argmin(z[sel])] - sq["time_s"]) <= 1.5 / c.rate_hz
        for moment in (sq["start_s"], sq["time_s"], sq["end_s"]):
            assert abs(np.interp(moment, t, vz)) < 0.01


def test_keyposes_sit_on_every_second_beat(sample):
    tr = sample.truth
    period = 60.0 / tr.bpm
    assert np.allclose(np.diff(tr.beats_s), period)
    keys = tr.keypose_times_s
    nearest = np.abs(keys[:, None] - tr.beats_s[None]).min(axis=1)
    assert nearest.max() < 0.006                       # a few ms of timing jitter
    assert np.allclose(np.diff(keys), 2 * period, atol=0.012)
    # squats at beat 1 of each bar = every other keypose
    assert [s["time_s"] for s in tr.squats] == pytest.approx(list(keys[::2]))


def test_keyposes_are_whole_body_speed_minima(sample):
    c = sample.capture
    t = c.times
    speed = whole_body_speed(c)
    keys = sample.truth.keypose_times_s
    far = (np.abs(t[:, None] - keys[None]).min(axis=1) > 0.2) & (t > keys[0]) & (t < keys[-1])
    moving = np.median(speed[far])
    for k in keys:
        near = np.abs(t - k) < 0.1
        i = np.flatnonzero(near)[np.argmin(speed[near])]
        assert abs(t[i] - k) < 0.025                     # the minimum is at the keypose
        assert speed[i] < 0.02 * moving
        # held: near zero for ~0.1 s around the keypose beat
        assert speed[np.abs(t - k) < 0.04].max() < 0.15 * moving
    # between keyposes the body clearly moves
    key_speed = max(speed[np.argmin(np.abs(t - k))] for k in keys)
    assert speed[far].min() > 10 * key_speed


def _shiratori(capture, beats, window=0.1, depth=0.1):
    """Keyposes as Shiratori: local minima of whole-body speed, below ``depth`` times
    the median speed, within ``window`` seconds of a beat."""
    speed = whole_body_speed(capture)
    t = capture.times
    i = np.flatnonzero((speed[1:-1] < speed[:-2]) & (speed[1:-1] <= speed[2:])) + 1
    i = i[speed[i] < depth * np.median(speed)]
    i = i[np.abs(t[i][:, None] - beats[None]).min(axis=1) < window]
    # one keypose per beat: the lowest minimum near it
    out = {}
    for k in i:
        b = int(np.argmin(np.abs(beats - t[k])))
        if b not in out or speed[k] < speed[out[b]]:
            out[b] = k
    return np.array(sorted(t[k] for k in out.values()))


def test_beat_near_speed_minima_are_exactly_the_truth_keyposes(sample):
    found = _shiratori(sample.capture, sample.truth.beats_s)
    keys = sample.truth.keypose_times_s
    assert len(found) == len(keys)
    assert np.abs(found - keys).max() < 0.025


def test_seed_changes_details_not_structure():
    a, b = folk_dance(100, 2, seed=0), folk_dance(100, 2, seed=1)
    assert a.capture.n_frames == pytest.approx(b.capture.n_frames, abs=2)
    assert len(a.truth.steps) == len(b.truth.steps) == 8
    assert len(a.truth.keypose_times_s) == len(b.truth.keypose_times_s) == 9
    n = min(a.capture.n_frames, b.capture.n_frames)
    hands = JOINT_INDEX["left_hand"]
    assert np.abs(a.capture.positions[:n, hands] - b.capture.positions[:n, hands]).max() > 0.1
    again = folk_dance(100, 2, seed=0)
    assert np.array_equal(again.capture.positions, a.capture.positions)


def test_start_faces_plus_x_on_the_floor_and_is_labelled_synthetic(sample):
    c = sample.capture
    p0 = c.positions[0]
    left, right = p0[JOINT_INDEX["left_hip"]], p0[JOINT_INDEX["right_hip"]]
    assert left[1] > right[1] and abs(left[0] - right[0]) < 1e-9
    ls, rs = p0[JOINT_INDEX["left_shoulder"]], p0[JOINT_INDEX["right_shoulder"]]
    assert abs(ls[0] - rs[0]) < 1e-9
    assert abs(p0[JOINT_INDEX["pelvis"], 0]) < 1e-9 and abs(p0[JOINT_INDEX["pelvis"], 1]) < 1e-9
    assert 1.55 < p0[JOINT_INDEX["head"], 2] + 0.1 < 1.8
    assert c.rate_hz == 120.0
    meta = c.metadata
    assert meta["synthetic"] is True and meta["source_format"] == "synthetic"
    assert meta["truth"]["keypose_times_s"] == pytest.approx(list(sample.truth.keypose_times_s))
    json.dumps(meta)                                       # JSON-ready


def test_task_analysis_finds_the_truth():
    tasks = pytest.importorskip("stylemotion.tasks")
    beats = pytest.importorskip("stylemotion.beats")
    s = folk_dance(100, 2, seed=3)
    grid = beats.from_tempo(s.truth.bpm, s.truth.beat_offset_s, s.capture.duration_s)
    seq = tasks.analyse(s.capture, grid)
    keys = s.truth.keypose_times_s
    found = np.array([k.time_s for k in seq.keyposes])
    assert len(found) == len(keys) and np.abs(found - keys).max() < 0.03
    assert [st.foot for st in seq.steps] == [st["foot"] for st in s.truth.steps]
    assert len(seq.squats) == len(s.truth.squats)


# ------------------------------------------------------------ CLI and bundled files
def test_cli_sample_writes_a_file_that_loads(tmp_path):
    from stylemotion.capture import load
    from stylemotion.cli import main

    out = tmp_path / "dance.bvh"
    project = tmp_path / "p" / "dance.smproj"
    assert main(["sample", "folk-dance", "--bpm", "120", "--cycles", "1", "--seed", "4",
                 "-o", str(out), "--project", str(project)]) == 0
    ref = folk_dance(120, 1, seed=4)
    loaded = load(out)
    assert loaded.n_frames == ref.capture.n_frames
    assert np.abs(loaded.positions - ref.capture.positions).max() < 1e-3
    truth = json.loads((tmp_path / "dance.truth.json").read_text())
    assert truth["keypose_times_s"] == pytest.approx(list(ref.truth.keypose_times_s))
    assert truth["synthetic"] is True
    doc = json.loads(project.read_text())
    assert (project.parent / doc["capture"]).resolve() == out.resolve()
    assert [k["time_s"] for k in doc["keyposes"]] == pytest.approx(
        list(ref.truth.keypose_times_s), abs=1e-6)


def test_cli_sample_rejects_bad_settings(tmp_path, capsys):
    from stylemotion.cli import main

    out = tmp_path / "x.bvh"
    assert main(["sample", "folk-dance", "--bpm", "300", "-o", str(out)]) == 2
    assert main(["sample", "folk-dance", "-o", str(tmp_path / "x.csv")]) == 2
    assert "bpm" in capsys.readouterr().err
    assert not out.exists()


def test_bundled_sample_is_the_documented_command_output():
    from stylemotion.capture import load

    bvh = ROOT / "resources" / "samples" / "folk_dance.bvh"
    ref = folk_dance(100, 4, seed=0)
    loaded = load(bvh)
    assert loaded.n_frames == ref.capture.n_frames
    assert np.abs(loaded.positions - ref.capture.positions).max() < 1e-3
    truth = json.loads((ROOT / "resources" / "samples" / "folk_dance.truth.json").read_text())
    assert truth["keypose_times_s"] == pytest.approx(list(ref.truth.keypose_times_s))
    doc = json.loads((ROOT / "projects" / "folk_dance.smproj").read_text())
    assert doc["format_version"] == 1
    assert (ROOT / "projects" / doc["capture"]).resolve() == bvh.resolve()
    assert doc["beats"]["tempo_bpm"] == 100.0
    assert doc["beats"]["offset_s"] == pytest.approx(ref.truth.beat_offset_s)
    assert [k["time_s"] for k in doc["keyposes"]] == pytest.approx(
        list(ref.truth.keypose_times_s), abs=1e-6)


# ------------------------------------------------------------------ ring toss
@pytest.fixture(scope="module")
def throws():
    from stylemotion.samples import ring_toss
    return {p: ring_toss(p, 6, seed=0) for p in "ABC"}


def _state_frame(capture, state):
    return int(round(capture.metadata["ring_toss"]["states"][state] * capture.rate_hz))


def test_ring_toss_throws_are_human_and_labelled(throws):
    from stylemotion.samples import RING_GOAL_M
    for player, captures in throws.items():
        assert len(captures) == 6
        for c in captures:
            p = c.positions
            worst = max(np.ptp(np.linalg.norm(p[:, JOINT_INDEX[j]] - p[:, JOINT_INDEX[q]], axis=1))
                        for j, q in PARENT.items() if q)
            assert worst < 1e-3
            for foot in ("left_ankle", "right_ankle", "left_toe", "right_toe"):
                assert np.ptp(c.joint(foot), axis=0).max() < 1e-9      # feet planted
            meta = c.metadata
            assert meta["synthetic"] is True and meta["ring_toss"]["player"] == player
            rt = meta["ring_toss"]
            assert rt["states"]["READY"] < rt["states"]["AIM"] < rt["states"]["FINISH"]
            speed = np.linalg.norm(np.gradient(c.joint("right_hand"), 1 / c.rate_hz, axis=0), axis=1)
            peak = speed.max()
            assert speed[_state_frame(c, "AIM")] < 0.02 * peak          # the hand stops at AIM
            assert speed[_state_frame(c, "FINISH")] < 0.02 * peak       # ... and at FINISH
            i_peak = int(np.argmax(speed))
            assert _state_frame(c, "AIM") < i_peak < _state_frame(c, "FINISH")
            assert abs(i_peak / c.rate_hz - rt["release_s"]) < 1.5 / c.rate_hz
            # the hand is pulled back at AIM and reaches towards the goal at FINISH
            hand = c.joint("right_hand")
            assert hand[_state_frame(c, "FINISH"), 0] > hand[_state_frame(c, "AIM"), 0] + 0.25
            assert np.linalg.norm(np.array(rt["landing_xy"]) - [RING_GOAL_M, 0.0]) < 0.4


def test_ring_toss_players_have_distinct_styles(throws):
    def mean_at(player, state, joint, axis):
        return np.mean([c.joint(joint)[_state_frame(c, state), axis] for c in throws[player]])

    # A releases high, B low (thesis Fig. 4.14/4.15)
    assert mean_at("A", "FINISH", "right_hand", 2) > mean_at("B", "FINISH", "right_hand", 2) + 0.3
    # C takes the ring back high and wide, B low
    assert mean_at("C", "AIM", "right_hand", 2) > mean_at("B", "AIM", "right_hand", 2) + 0.3
    # C stands sideways (waist turned), A square to the goal
    stance = {p: np.mean([c.metadata["ring_toss"]["stance_yaw_deg"] for c in throws[p]])
              for p in "ABC"}
    assert stance["C"] > stance["A"] + 15
    # C takes back slowly
    takeback = {p: np.mean([c.metadata["ring_toss"]["tasks"][0]["end_s"]
                            - c.metadata["ring_toss"]["tasks"][0]["start_s"] for c in throws[p]])
                for p in "ABC"}
    assert takeback["C"] > takeback["A"] + 0.2
    # within-player variance: no two throws are the same
    for captures in throws.values():
        z = [c.joint("right_hand")[_state_frame(c, "FINISH"), 2] for c in captures]
        assert np.std(z) > 0.005


def test_ring_toss_rejects_unknown_player():
    from stylemotion.samples import ring_toss
    with pytest.raises(ValueError):
        ring_toss("D", 1)
