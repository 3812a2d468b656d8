"""BVH writer: the common skeleton out and back in, positions kept within 1 mm."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from stylemotion.capture.bvh_write import bvh_channels, save_bvh
from stylemotion.capture.model import Capture
from stylemotion.errors import StylemotionError
from stylemotion.samples import folk_dance
from stylemotion.skeleton import COMMON_JOINTS, PARENT

try:
    from stylemotion.capture.bvh import load as _reader_load  # noqa: F401
    HAVE_READER = True
except ImportError:  # pragma: no cover - the reader is another module of the project
    HAVE_READER = False
need_reader = pytest.mark.skipif(not HAVE_READER, reason="stylemotion.capture.bvh (the reader) "
                                 "is not available")


@pytest.fixture(scope="module", params=[(60.0, 1), (100.0, 0), (140.0, 2)],
                ids=lambda c: f"{c[0]:g}bpm-seed{c[1]}")
def sample(request):
    bpm, seed = request.param
    return folk_dance(bpm=bpm, cycles=2, seed=seed)


def _own_fk(order, offsets, motion, sequences):
    """Forward kinematics of the written channels, independent of the reader."""
    n = motion.shape[0]
    world_r, world_p = {}, {}
    col = 3
    for k, joint in enumerate(order):
        local = Rotation.from_euler(sequences[k], motion[:, col:col + 3], degrees=True)
        col += 3
        parent = PARENT[joint]
        if parent is None:
            world_r[joint], world_p[joint] = local, motion[:, :3]
        else:
            world_p[joint] = world_p[parent] + world_r[parent].apply(np.tile(offsets[k], (n, 1)))
            world_r[joint] = world_r[parent] * local
    return np.stack([world_p[j] for j in COMMON_JOINTS], axis=1)


def test_written_channels_reproduce_positions_exactly(sample):
    order, offsets, _, motion, rate, seqs = bvh_channels(sample.capture)
    assert rate == 120.0 and motion.shape == (sample.capture.n_frames, 6 + 3 * 20)
    assert np.abs(_own_fk(order, offsets, motion, seqs) - sample.capture.positions).max() < 1e-6
    # first frame is the rest pose: every rotation zero
    assert np.abs(motion[0, 3:]).max() < 1e-6


def test_euler_channels_are_continuous(sample):
    _, _, _, motion, _, _ = bvh_channels(sample.capture)
    assert np.abs(np.diff(motion[:, 3:], axis=0)).max() < 30.0   # degrees per 1/120 s


@need_reader
def test_round_trip_through_the_reader_within_1mm(sample, tmp_path):
    from stylemotion.capture import load

    path = save_bvh(sample.capture, tmp_path / "s.bvh")
    loaded = load(path)
    assert loaded.n_frames == sample.capture.n_frames
    assert loaded.rate_hz == 120.0
    err = np.linalg.norm(loaded.positions - sample.capture.positions, axis=2)
    assert err.max() < 1e-3
    meta = loaded.metadata
    assert meta["units"] == "m" and meta["up_axis"] == "z" and meta["preset"] == "stylemotion"
    assert abs(meta["floor_shift_m"]) < 1e-4 and abs(meta["facing_turn_deg"]) < 1e-3 + 1e-9
    assert 1.6 < meta["height_m"] < 1.8


@need_reader
def test_lower_rate_writes_that_rate(tmp_path):
    from stylemotion.capture import load

    s = folk_dance(100, 1, seed=0)
    path = save_bvh(s.capture, tmp_path / "s30.bvh", rate_hz=30)
    text = path.read_text()
    frames = int(text.split("Frames:")[1].split()[0])
    assert frames == (s.capture.n_frames - 1) // 4 + 1
    assert "Frame Time: 0.03333333" in text
    loaded = load(path)                      # resampled to 120 Hz by the reader
    assert loaded.metadata["source_rate_hz"] == 30.0
    # at the written instants the positions are the original ones
    err = np.abs(loaded.positions[::4] - s.capture.positions[::4][:loaded.positions[::4].shape[0]])
    assert err.max() < 1e-3


def test_hierarchy_uses_common_names_and_channels(tmp_path):
    s = folk_dance(100, 1, seed=0)
    text = save_bvh(s.capture, tmp_path / "h.bvh").read_text()
    header = text.split("MOTION")[0]
    assert header.count("JOINT ") == len(COMMON_JOINTS) - 1
    assert "ROOT pelvis" in header and header.count("End Site") == 5
    for joint in COMMON_JOINTS:
        assert f" {joint}\n" in header
    assert header.count("CHANNELS 6 Xposition Yposition Zposition") == 1
    assert header.count("CHANNELS 3 ") == len(COMMON_JOINTS) - 1
    assert header.count("OFFSET 0.000000 0.000000 0.000000") == 1       # the root only


def test_failed_write_leaves_the_old_file(tmp_path):
    s = folk_dance(100, 1, seed=0)
    path = tmp_path / "keep.bvh"
    save_bvh(s.capture, path)
    before = path.read_bytes()
    broken = s.capture.positions.copy()
    broken[10, 3] = np.nan
    with pytest.raises(StylemotionError):
        save_bvh(Capture(positions=broken), path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.bvh"]
    partial = Capture(positions=s.capture.positions[:, :5], joint_names=COMMON_JOINTS[:5])
    with pytest.raises(StylemotionError, match="lacks"):
        save_bvh(partial, tmp_path / "partial.bvh")
    assert not (tmp_path / "partial.bvh").exists()
