"""STEP/STAND and SQUAT task models: exact on the synthetic folk dance, faithful on the
Bandai dance, honest about what they cannot describe."""
from __future__ import annotations

import numpy as np
import pytest

from conftest import BANDAI_DANCE, need_shared
from stylemotion.capture.model import Capture
from stylemotion.samples import folk_dance
from stylemotion.tasks import squats as SQ
from stylemotion.tasks import steps as ST

FRAME = 1.0 / 120.0
CASES = [(60, 0), (80, 3), (100, 1), (120, 4), (140, 2)]


@pytest.fixture(scope="module")
def samples():
    return {c: folk_dance(c[0], 4, c[1]) for c in CASES}


@pytest.fixture(scope="module")
def bandai():
    from stylemotion.capture import load
    cap = load(need_shared(BANDAI_DANCE))
    return cap, ST.detect_steps(cap)


@pytest.mark.parametrize("case", CASES)
def test_step_stand_sequence_matches_truth(samples, case):
    s = samples[case]
    lower = ST.detect_steps(s.capture)
    truth = s.truth
    assert [x.foot for x in lower.steps] == [x["foot"] for x in truth.steps]
    start = np.array([x.start_s for x in lower.steps]) - [x["start_s"] for x in truth.steps]
    end = np.array([x.end_s for x in lower.steps]) - [x["end_s"] for x in truth.steps]
    assert np.abs(start).max() <= 2 * FRAME
    assert np.abs(end).max() <= 2 * FRAME
    assert len(lower.stands) == len(truth.stands)
    for got, want in zip(lower.stands, truth.stands):
        assert abs(got.start_s - want["start_s"]) <= 2 * FRAME
        assert abs(got.end_s - want["end_s"]) <= 2 * FRAME
    landing = np.array([x.landing_pos[:2] for x in lower.steps])
    assert np.abs(landing - [x["landing_xy"] for x in truth.steps]).max() < 0.005
    heights = np.array([x.height_m for x in lower.steps]) - [x["height_m"] for x in truth.steps]
    assert np.abs(heights).max() < 0.005
    assert lower.unsupported == []
    # STEPs and STANDs alternate and each STEP knows its neighbours
    for k, step in enumerate(lower.steps):
        assert step.stand_before == k and step.stand_after == k + 1


@pytest.mark.parametrize("case", CASES)
def test_squats_match_truth(samples, case):
    s = samples[case]
    lower = ST.detect_steps(s.capture)
    support = lower.contact.down["left"] & lower.contact.down["right"]
    middle = SQ.detect_squats(s.capture, support=support)
    truth = s.truth.squats
    assert len(middle.squats) == len(truth)
    for got, want in zip(middle.squats, truth):
        for key in ("time_s", "start_s", "end_s"):
            assert abs(getattr(got, key) - want[key]) <= 2 * FRAME, key
        assert abs(got.depth_m - want["depth_m"]) < 0.002


def test_squat_reconstruction_is_still_at_keyposes(samples):
    s = samples[(100, 1)]
    middle = SQ.detect_squats(s.capture)
    t = np.arange(s.capture.n_frames) / 120.0
    z = SQ.pelvis_height(middle, t)
    rms = np.sqrt(np.mean((z - s.capture.joint("pelvis")[:, 2]) ** 2))
    assert rms < 0.003
    h = 1e-4
    for q in middle.squats:
        for at in (q.start_s, q.time_s, q.end_s):
            d = [SQ.squat_depth_profile(q, [at + k * h])[0] for k in (-1, 0, 1)]
            assert abs(d[2] - d[0]) / (2 * h) < 1e-3                  # speed ~ 0
            assert abs(d[2] - 2 * d[1] + d[0]) / h ** 2 < 0.5          # acceleration ~ 0
    # in the middle of the descent the waist moves clearly
    q = middle.squats[1]
    mid = 0.5 * (q.start_s + q.time_s)
    v = (SQ.squat_depth_profile(q, [mid + h])[0] - SQ.squat_depth_profile(q, [mid - h])[0]) / (2 * h)
    assert v > 0.1


def test_swing_cubic_through_three_points_at_rest_at_the_ends():
    r0, r1, rf = np.array([0, 0.1, 0.08]), np.array([0.1, 0.1, 0.15]), np.array([0.2, 0.1, 0.08])
    t = np.linspace(0.0, 0.5, 501)
    x = ST.swing_trajectory(0.0, r0, 0.25, r1, 0.5, rf, t)
    assert np.allclose(x[0], r0) and np.allclose(x[250], r1) and np.allclose(x[-1], rf)
    v = np.gradient(x, t, axis=0)
    assert np.abs(v[0]).max() < 0.02 and np.abs(v[-1]).max() < 0.02
    assert np.abs(v[250]).max() > 0.3


def test_rebuilt_swings_follow_the_sample(samples):
    s = samples[(100, 1)]
    lower = ST.detect_steps(s.capture)
    rms = [ST.step_tracking_rms(x, s.capture) for x in lower.steps]
    assert all(not x.stylistic for x in lower.steps)
    assert max(rms) < 0.03   # the thesis cubic vs the sample's quintic timing: ~2.3 cm


def _with(capture, joints, frames, dz):
    pos = capture.positions.copy()
    names = capture.joint_names
    for j in joints:
        pos[frames, names.index(j), 2] += dz
    return Capture(pos, capture.rate_hz)


def test_jump_and_kneeling_are_unsupported(samples):
    s = samples[(100, 1)]
    cap = s.capture
    # a jump: the whole body 15 cm up, smoothly, during the first STAND of cycle 2
    stand = s.truth.stands[5]
    mid = 0.5 * (stand["start_s"] + stand["end_s"])
    t = cap.times
    lift = 0.15 * np.clip(1 - ((t - mid) / 0.12) ** 2, 0, None)
    pos = cap.positions.copy()
    pos[:, :, 2] += lift[:, None]
    lower = ST.detect_steps(Capture(pos, cap.rate_hz))
    jumps = [u for u in lower.unsupported if "no foot" in u.reason]
    assert len(jumps) == 1
    assert jumps[0].start_s < mid < jumps[0].end_s
    assert jumps[0].end_s - jumps[0].start_s < 0.5
    assert len(lower.steps) == len(s.truth.steps)
    # kneeling: a knee at the floor for 0.3 s
    f = np.flatnonzero(np.abs(t - mid) < 0.15)
    knee = cap.joint("left_knee")[f, 2]
    lower = ST.detect_steps(_with(cap, ["left_knee"], f, 0.05 - knee))
    assert [u.reason for u in lower.unsupported] == ["knee on the floor"]
    u = lower.unsupported[0]
    assert abs(u.start_s - t[f[0]]) < 2 * FRAME and abs(u.end_s - t[f[-1]]) < 2 * FRAME


def test_bandai_rebuilt_swings_and_unsupported(bandai):
    cap, lower = bandai
    normal = [s for s in lower.steps if not s.stylistic]
    stylistic = [s for s in lower.steps if s.stylistic]
    rms_n = np.array([ST.step_tracking_rms(s, cap) for s in normal])
    rms_s = np.array([ST.step_tracking_rms(s, cap) for s in stylistic])
    print(f"\nBandai: {len(lower.steps)} steps, {len(normal)} normal (pooled RMS "
          f"{np.sqrt(np.mean(rms_n ** 2)) * 100:.2f} cm, worst {rms_n.max() * 100:.2f} cm), "
          f"{len(stylistic)} stylistic (pooled RMS {np.sqrt(np.mean(rms_s ** 2)) * 100:.2f} cm)")
    assert len(normal) >= 3
    assert np.sqrt(np.mean(rms_n ** 2)) < 0.03
    # stylistic steps are the ones whose captured mid point is far from eq. 3.13's
    assert all(s.mid_deviation_m > 0.03 for s in stylistic)
    assert all(s.mid_deviation_m <= 0.03 for s in normal)
    for u in lower.unsupported:
        print(f"  unsupported {u.start_s:7.3f}-{u.end_s:7.3f} s  {u.reason}")
    assert lower.unsupported, "the Bandai dance has jumps and a deep crouch"
    # the deep crouch near 41 s puts other body parts on the floor
    crouch = [u for u in lower.unsupported if u.start_s < 41.5 and u.end_s > 40.8]
    assert crouch and any("floor" in u.reason and "foot" not in u.reason for u in crouch)
    # nothing overlaps: STEP, STAND and unsupported intervals tile the timeline
    spans = sorted([(s.start_s, s.end_s) for s in lower.steps]
                   + [(u.start_s, u.end_s) for u in lower.unsupported])
    same_foot = {}
    for s in lower.steps:
        same_foot.setdefault(s.foot, []).append((s.start_s, s.end_s))
    for iv in same_foot.values():
        iv.sort()
        assert all(b[0] >= a[1] - 1e-9 for a, b in zip(iv, iv[1:]))
    for s in lower.steps:
        for u in lower.unsupported:
            assert s.end_s <= u.start_s + 1e-9 or s.start_s >= u.end_s - 1e-9
    assert spans


def test_a_plie_that_never_stands_still_gives_squats_that_meet(samples):
    # a slow deep plie, 4 s bends, the waist never resting at the top: each SQUAT's
    # fitted edges reached past the top into the next one (0.29 s of overlap), the
    # later took over mid-rise and the planned waist jumped 2 mm in a frame (a ZMP
    # 19 cm out; the plie was cut to 38 % of its depth and still refused)
    from stylemotion.tasks.squats import squat_depth_profile
    cap = samples[(100, 1)].capture
    rate = cap.rate_hz
    n = int(14 * rate)
    t = np.arange(n) / rate
    pos = np.repeat(cap.positions[:1], n, axis=0)
    dip = 0.15 * (1 - np.cos(2 * np.pi * np.clip(t - 1.0, 0, 12) / 4.0))
    for j, name in enumerate(cap.joint_names):
        if not name.endswith(("ankle", "toe", "heel", "foot")):
            pos[:, j, 2] -= dip
    middle = SQ.detect_squats(Capture(pos, rate))
    squats = middle.squats
    assert len(squats) == 3
    for a, b in zip(squats, squats[1:]):
        assert a.end_s == pytest.approx(b.start_s, abs=1e-9)
        assert a.end_depth_m == pytest.approx(b.start_depth_m, abs=1e-9)
        # the two profiles give the same depth where they meet
        assert squat_depth_profile(a, np.array([a.end_s]))[0] == pytest.approx(
            squat_depth_profile(b, np.array([b.start_s]))[0], abs=1e-4)


def _march(samples):
    """The sample's first frame held, with 30 cm knee lifts shaped as a sine (fast off
    the floor and back onto it, as a performer's feet are): 0.4 s swings every 0.5 s, a
    foot down at every frame, 0.1 s of double support between the steps."""
    cap = samples[(100, 1)].capture
    rate = cap.rate_hz
    n = int(8 * rate)
    pos = np.repeat(cap.positions[:1], n, axis=0)
    t = np.arange(n) / rate
    names = cap.joint_names
    swings = []
    for k, t0 in enumerate(np.arange(1.0, 7.0, 0.5)):
        side = "left" if k % 2 == 0 else "right"
        u = (t - t0) / 0.4
        lift = np.where((u > 0) & (u < 1), 0.30 * np.sin(np.pi * np.clip(u, 0, 1)), 0.0)
        for joint in ("ankle", "toe", "knee"):
            pos[:, names.index(f"{side}_{joint}"), 2] += lift
        swings.append((side, t0, t0 + 0.4))
    return Capture(pos, rate), swings


def test_a_march_with_fast_lifts_keeps_a_foot_down_between_its_steps(samples, monkeypatch):
    # Each swing's minimum-jerk fit put its lift-off 0.15 s early (the whole refine
    # window), into the other foot's swing: the plan had a 0.2 s flight at every step
    # that the performer never made (both soles up, the ZMP under a foot in the air;
    # a march on the spot was refused on both robots). The fitted edges stay, but
    # not across the other foot's landing (steps._keep_support).
    cap, swings = _march(samples)
    lower = ST.detect_steps(cap)
    assert not lower.unsupported
    by_time = sorted(lower.steps, key=lambda s: s.start_s)
    assert [s.foot for s in by_time] == [side for side, _, _ in swings]
    for (before, after), (_, _, land), (_, lift, _) in zip(zip(by_time, by_time[1:]),
                                                         swings, swings[1:]):
        # a STAND between them, inside the performer's double support (0.1 s; the
        # measured edges are up to two frames inside it)
        assert land - 2 * FRAME <= before.end_s and after.start_s <= lift + 2 * FRAME
        assert after.start_s - before.end_s >= 0.1 - 4 * FRAME - 1e-9
    # the fit alone crosses them (what the check above would have caught)
    monkeypatch.setattr(ST, "KEEP_SUPPORT", False)
    alone = sorted(ST.detect_steps(cap).steps, key=lambda s: s.start_s)
    assert max(a.end_s - b.start_s for a, b in zip(alone, alone[1:])) > 0.1

