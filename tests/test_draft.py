"""stylemotion.draft.retime: a motion re-timed through two keypose-anchored warps."""
from __future__ import annotations

import numpy as np
import pytest

from stylemotion.draft import retime
from stylemotion.motion import RobotMotion
from stylemotion.temporal import TimeWarp

RATE = 120.0


def _motion(duration_s=4.0):
    t = np.arange(int(duration_s * RATE) + 1) / RATE
    yaw = 0.4 * t
    quat = np.column_stack([np.cos(yaw / 2), np.zeros_like(t), np.zeros_like(t), np.sin(yaw / 2)])
    return RobotMotion(rate_hz=RATE, base_pos=np.column_stack([0.1 * t, 0 * t, 0.9 + 0 * t]),
                       base_quat=quat, joint_names=("a", "b"),
                       q=np.column_stack([np.sin(t), t ** 2 / 16]),
                       metadata={"contact": np.column_stack([t < 2, t >= 1])})


def test_same_warp_gives_the_same_motion():
    m = _motion()
    warp = TimeWarp.build([1.0, 2.5], 4.0, 1.0)
    out = retime(m, warp, warp)
    assert out.n_frames == m.n_frames
    assert np.allclose(out.q, m.q, atol=1e-12) and np.allclose(out.base_quat, m.base_quat)
    assert out.metadata["draft"] is True and np.array_equal(out.metadata["contact"],
                                                            m.metadata["contact"])


def test_a_faster_tempo_plays_the_same_poses_sooner():
    m = _motion()
    keys = [1.0, 2.5]
    out = retime(m, TimeWarp.build(keys, 4.0, 1.0), TimeWarp.build(keys, 4.0, 2.0))
    t = out.times
    assert out.duration_s == pytest.approx(2.0)
    assert np.abs(out.q[:, 0] - np.sin(2 * t)).max() < 1e-3       # linear interpolation error
    assert np.abs(out.base_pos[:, 0] - 0.2 * t).max() < 1e-9
    yaw = 2 * np.arctan2(out.base_quat[:, 3], out.base_quat[:, 0])
    assert np.abs(yaw - 0.8 * t).max() < 1e-4
    assert np.allclose(np.linalg.norm(out.base_quat, axis=1), 1.0)


def test_a_tempo_map_moves_each_keypose_pose_to_its_new_time():
    m = _motion()
    keys = [1.0, 2.5]
    before = TimeWarp.build(keys, 4.0, 1.25)          # what the shown motion was timed by
    shown = retime(m, TimeWarp.build(keys, 4.0, 1.0), before)
    after = TimeWarp.build(keys, 4.0, [(0, 1.0), (1, 0.5)])   # second keypose on: half speed
    out = retime(shown, before, after)
    assert out.duration_s == pytest.approx(after.duration_out, abs=1 / RATE)
    for k in keys:
        frame = int(round(float(after.to_out(k)) * RATE))
        assert out.q[frame, 0] == pytest.approx(np.sin(k), abs=2e-3)
    # the half-speed part lasts twice as long as in the source
    assert after.duration_out == pytest.approx(1.0 + 1.5 + 2 * 1.5)
