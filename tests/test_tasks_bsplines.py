"""Hierarchical B-splines of the robot's upper-body joints (Fig. 3.15)."""
from __future__ import annotations

import numpy as np
import pytest

from stylemotion import beats as B
from stylemotion.samples import folk_dance
from stylemotion.tasks import bsplines as BS
from stylemotion.tasks.keyposes import detect_keyposes


@pytest.fixture(scope="module")
def fitted():
    try:
        from stylemotion.retarget import retarget
        from stylemotion.robot import load_robot
        robot = load_robot("talos")
    except Exception as error:  # noqa: BLE001
        pytest.skip(f"robot retargeting not available: {error}")
    s = folk_dance(100, 2, 0)
    motion = retarget(s.capture, robot)
    beats = B.from_tempo(100, s.truth.beat_offset_s, s.capture.duration_s)
    kps = np.array([k.time_s for k in detect_keyposes(s.capture, beats)])
    spline = BS.fit_robot_motion(motion, beats.times_s, kps)
    cols = [motion.joint_names.index(n) for n in spline.joint_names]
    return motion, motion.q[:, cols], spline, kps, beats


def test_upper_body_joints_are_arms_torso_head(fitted):
    motion, _, spline, _, _ = fitted
    names = spline.joint_names
    assert any("arm" in n for n in names) and any("torso" in n for n in names)
    assert not any("leg" in n or "gripper" in n for n in names)


def test_all_layers_reproduce_the_retargeted_trajectories(fitted):
    motion, q, spline, _, _ = fitted
    err = np.degrees(spline.evaluate(motion.times) - q)
    rms = np.sqrt(np.mean(err ** 2, axis=0))
    print(f"\nall {spline.n_layers} layers: worst joint RMS {rms.max():.3f} deg")
    assert rms.max() < 0.5
    # layers: knots on the beat grid, each next one twice as dense
    spacing = [layer.spacing_s for layer in spline.layers]
    assert spacing[0] == pytest.approx(0.6)
    assert np.allclose(np.array(spacing[:-1]) / spacing[1:], 2.0)
    # coarser reconstructions are worse: the fine layers carry real detail
    coarse = [np.sqrt(np.mean(np.degrees(spline.evaluate(motion.times, np.eye(spline.n_layers)[:k]
                                                         .sum(0)) - q) ** 2)) for k in (1, 2, 3)]
    assert coarse[0] > coarse[1] > coarse[2] > rms.mean()


def test_keyposes_kept_by_layers_one_and_two(fitted):
    motion, q, spline, kps, _ = fitted
    want = np.stack([np.interp(kps, motion.times, q[:, j]) for j in range(q.shape[1])], axis=1)
    w = np.zeros(spline.n_layers)
    w[:2] = 1.0
    err = np.degrees(np.abs(spline.evaluate(kps, w) - want))
    print(f"\nkeyposes with layers 1+2: worst {err.max():.4f} deg over {len(kps)} keyposes")
    assert err.max() < 0.2
    # and with the fine layers attenuated to any weight
    w = np.array([1.0, 1.0, 0.3, 0.1, 0.0][: spline.n_layers])
    assert np.degrees(np.abs(spline.evaluate(kps, w) - want)).max() < 0.2


def test_time_warp_evaluation(fitted):
    motion, _, spline, _, _ = fitted
    s = 1.25                                   # a faster tempo: source time = s * new time
    t_new = np.linspace(0.0, spline.end_s / s, 300)
    warped = spline.evaluate_warped(t_new, lambda t: s * t)
    assert np.allclose(warped, spline.evaluate(s * t_new))
    v = spline.evaluate_warped(t_new, lambda t: s * t, lambda t: np.full_like(t, s), derivative=1)
    assert np.allclose(v, s * spline.evaluate(s * t_new, derivative=1))
    v_fd = spline.evaluate_warped(t_new, lambda t: s * t, derivative=1)
    assert np.allclose(v_fd, v, atol=1e-6)


def test_per_joint_layer_weights():
    t = np.arange(0, 6, 1 / 120)
    y = np.stack([np.sin(2 * np.pi * 0.5 * t), np.sin(2 * np.pi * 0.5 * t)
                  + 0.1 * np.sin(2 * np.pi * 6 * t)], axis=1)
    beats = np.arange(0, 6.01, 0.5)
    h = BS.fit_hierarchical(t, y, beats)
    full = h.evaluate(t)
    assert np.abs(full - y).max() < 1e-2
    w = np.ones((h.n_layers, 2))
    w[1:, 1] = 0.0                              # joint 1 keeps only layer 1
    part = h.evaluate(t, w)
    assert np.allclose(part[:, 0], full[:, 0])
    assert np.abs(part[:, 1] - y[:, 1]).max() > 0.05
