"""Keyposes: detection on beats (given or estimated from the motion) and editing."""
from __future__ import annotations

import numpy as np
import pytest

from conftest import BANDAI, BANDAI_DANCE, need_shared
from stylemotion import beats as B
from stylemotion.samples import folk_dance
from stylemotion.tasks import keyposes as K

TOL = 2.0 / 120.0
CASES = [(60, 0), (75, 5), (90, 3), (100, 1), (120, 4), (140, 2)]


@pytest.fixture(scope="module")
def results():
    out = {}
    for bpm, seed in CASES:
        s = folk_dance(bpm, 4, seed)
        cap, truth = s.capture, s.truth
        speed = K.body_speed(cap)
        given = B.from_tempo(bpm, truth.beat_offset_s, cap.duration_s)
        motion = K.resolve_beats(None, cap, speed)
        out[bpm, seed] = (truth, K.detect_keyposes(cap, given, speed=speed),
                          K.detect_keyposes(cap, motion, speed=speed), motion)
    return out


@pytest.mark.parametrize("which", ["given", "motion"])
def test_keypose_precision_recall_on_sample(results, which):
    found = matched = n_truth = 0
    for case, (truth, given, motion, _) in results.items():
        ks = given if which == "given" else motion
        m, p, r = K.match_times([k.time_s for k in ks], truth.keypose_times_s, TOL)
        found += len(ks)
        matched += m
        n_truth += len(truth.keypose_times_s)
        assert p >= 0.94 and r >= 0.94, (case, p, r)   # at most one miss per take
        assert all(k.source == "detected" and not k.locked for k in ks)
    precision, recall = matched / found, matched / n_truth
    print(f"\n{which} beats: precision {precision:.3f} recall {recall:.3f} "
          f"over {len(results)} takes, {n_truth} keyposes")
    assert precision >= 0.95 and recall >= 0.95


def test_tempo_from_motion_on_sample(results):
    for (bpm, _), (_, _, _, motion) in results.items():
        assert abs(motion.tempo_bpm - bpm) / bpm < 0.01
        assert motion.source == "motion"


def test_a_beat_inside_a_held_pose_is_a_keypose():
    # A hold whose jitter puts its local minima at its two ends, none near the beat:
    # moving, held 1.8-2.6 s (a small hump of speed mid-hold), moving again.
    from types import SimpleNamespace
    rate, bpm = 120.0, 90.0
    t = np.arange(0, 4.0, 1 / rate)
    speed = 0.4 + 0.2 * np.sin(2 * np.pi * t / 0.9)
    hold = (t > 1.8) & (t < 2.6)
    speed[hold] = 0.006 + 0.006 * np.exp(-((t[hold] - 2.2) / 0.12) ** 2)
    ramp = (t > 1.6) & (t <= 1.8) | (t >= 2.6) & (t < 2.8)
    edge = np.where(t[ramp] <= 1.8, 1.8 - t[ramp], t[ramp] - 2.6) / 0.2
    speed[ramp] = 0.006 + edge * (0.4 + 0.2 * np.sin(2 * np.pi * t[ramp] / 0.9) - 0.006)
    beats = B.from_tempo(bpm, 2.2 % (60 / bpm), t[-1])
    clip = SimpleNamespace(rate_hz=rate, duration_s=float(t[-1]))
    ks = K.detect_keyposes(clip, beats, speed=speed, fine_speed=speed)
    held = [k.time_s for k in ks if 1.8 < k.time_s < 2.6]
    assert len(held) == 1
    # on the beat's window (0.15 beat), where the body is stopped
    assert abs(held[0] - 2.2) <= 0.15 * 60 / bpm + 0.5 / rate
    assert speed[int(round(held[0] * rate))] < 0.02


def test_a_bows_bottom_is_a_keypose():
    from stylemotion.capture import load
    from stylemotion.tasks import analyse
    cap = load(need_shared(BANDAI / "dataset-1_bow_normal_001.bvh"))
    times = [k.time_s for k in analyse(cap).keyposes]
    # the performer holds the bow's bottom from about 1.9 to 2.5 s (body speed < 2 cm/s)
    assert any(1.9 <= t <= 2.5 for t in times), times


def test_redetection_keeps_the_users_keyposes():
    # Editing itself is stylemotion.project's (tests/test_project.py); analysis merges.
    ks = [K.Keypose(0.9, "manual", False), K.Keypose(2.0, "detected", True)]
    # re-detection keeps the user's keyposes, replaces the other detected ones
    ks = ks + [K.Keypose(3.0, "detected", False)]
    merged = K.merge_detection(ks, [K.Keypose(2.01, "detected"), K.Keypose(4.0, "detected")])
    assert [(k.time_s, k.source) for k in merged] == [(0.9, "manual"), (2.0, "detected"),
                                                      (4.0, "detected")]
    assert merged[1].locked


def test_bandai_keyposes_with_tempo_from_motion():
    from stylemotion.capture import load
    cap = load(need_shared(BANDAI_DANCE))
    speed = K.body_speed(cap)
    beats = K.resolve_beats(None, cap, speed)
    ks = K.detect_keyposes(cap, beats, speed=speed)
    times = np.array([k.time_s for k in ks])
    print(f"\nBandai: tempo from motion {beats.tempo_bpm:.2f} BPM, {len(ks)} keyposes at "
          + ", ".join(f"{t:.2f}" for t in times))
    assert 40 <= beats.tempo_bpm <= 200
    assert len(ks) >= 5
    # each is a stop on a beat: within the window, and much slower than around it
    period = 60.0 / beats.tempo_bpm
    near = np.min(np.abs(times[:, None] - beats.times_s[None, :]), axis=1)
    assert near.max() <= 0.15 * period + 1.5 / cap.rate_hz
    f = np.round(times * cap.rate_hz).astype(int)
    w = int(round(period * cap.rate_hz))
    for i in f:
        local = speed[max(0, i - w): i + w + 1]
        assert speed[i] < 0.5 * local.mean()


def _first_seconds(capture, seconds):
    import dataclasses
    n = int(round(seconds * capture.rate_hz))
    fields = {f.name: getattr(capture, f.name) for f in dataclasses.fields(capture)}
    cut = {k: v[:n] for k, v in fields.items()
           if isinstance(v, np.ndarray) and v.ndim and len(v) == capture.n_frames}
    return dataclasses.replace(capture, **cut)


def test_a_clip_too_short_for_a_tempo_gets_keyposes_on_an_assumed_grid():
    """A 2.5 s clip (a single gesture, a short C3D trial) has too few stops for the
    tempo estimate (it needs 3.6 s); its keyposes are still its stops, on an assumed
    grid, and the beats say so (this used to stop `generate` with an error)."""
    sample = folk_dance(120, 1, 0)
    cap = _first_seconds(sample.capture, 2.5)
    speed = K.body_speed(cap)
    with pytest.raises(Exception, match="too short"):
        B.from_motion(speed, cap.rate_hz)
    beats = K.resolve_beats(None, cap, speed)
    assert "assumed 100 BPM grid" in beats.metadata["assumed"]
    assert np.allclose(np.diff(beats.times_s), 0.6)
    found = [k.time_s for k in K.detect_keyposes(cap, beats, speed=speed)]
    truth = sample.truth.keypose_times_s[sample.truth.keypose_times_s < 2.5 - 0.3]
    assert len(found) >= 1
    # every keypose found is a true stop of the motion (within two frames)
    assert all(np.abs(truth - t).min() <= TOL for t in found), (found, truth)
