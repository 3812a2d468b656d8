"""Property-based fuzzing of both readers: only StylemotionError ever escapes, nothing hangs.

Examples are derandomised (the same each run, so CI is reproducible) and bounded;
each must finish within the hypothesis deadline.
"""
from __future__ import annotations

import struct
import uuid

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from conftest import C3D_DIR, need_shared
from stylemotion.capture import load
from stylemotion.errors import StylemotionError
from stylemotion.skeleton import COMMON_JOINTS
from test_capture_bvh import write_bvh

FUZZ = settings(max_examples=40, deadline=3000, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


def outcome(path, **options) -> str:
    """'ok' or 'error'; anything but a StylemotionError fails the test."""
    try:
        load(path, **options)
    except StylemotionError as error:
        # The readers wrap unexpected exceptions as "internal error": that is a bug here.
        assert "internal error" not in str(error), str(error)
        assert str(path) in str(error)
        return "error"
    return "ok"


@pytest.fixture(scope="module")
def bvh_text(tmp_path_factory):
    path = tmp_path_factory.mktemp("fuzz") / "base.bvh"
    write_bvh(path, up="y", scale=100.0, order="ZXY", frames=6)
    return path.read_text()


@pytest.fixture(scope="module")
def scratch(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz_cases")


def _write(folder, data, suffix):
    path = folder / f"{uuid.uuid4().hex}{suffix}"
    path.write_bytes(data if isinstance(data, bytes) else data.encode())
    return path


@FUZZ
@given(cut=st.integers(min_value=0, max_value=10**6))
def test_bvh_truncated_anywhere(bvh_text, scratch, cut):
    cut = cut % (len(bvh_text) + 1)
    result = outcome(_write(scratch, bvh_text[:cut], ".bvh"))
    if cut < bvh_text.index("MOTION"):
        assert result == "error"


@FUZZ
@given(data=st.one_of(st.binary(max_size=3000), st.text(max_size=2000),
                      st.binary(max_size=2000).map(lambda b: b"HIERARCHY\nROOT " + b)))
def test_bvh_random_bytes(scratch, data):
    assert outcome(_write(scratch, data, ".bvh")) == "error"


@FUZZ
@given(where=st.integers(min_value=0, max_value=10**6),
       value=st.one_of(st.sampled_from(["nan", "inf", "-inf", "1e400", "-1e400", "1e308",
                                        "-1e308", "1e30", "NaN", "x", "1e-320"]),
                       st.floats(allow_nan=True, allow_infinity=True).map(repr)))
def test_bvh_huge_and_non_finite_numbers(bvh_text, scratch, where, value):
    head, motion = bvh_text.split("Frame Time: 0.0333333333\n")
    tokens = motion.split(" ")
    tokens[where % len(tokens)] = value
    outcome(_write(scratch, head + "Frame Time: 0.0333333333\n" + " ".join(tokens), ".bvh"))


def deep_chain(depth: int, frames: int = 2) -> tuple[str, str]:
    """A chain of ``depth`` joints and a mapping that uses joints along it."""
    lines = ["HIERARCHY"]
    for i in range(depth):
        word = "ROOT" if i == 0 else "JOINT"
        channels = "CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation" \
            if i == 0 else "CHANNELS 3 Zrotation Xrotation Yrotation"
        lines += [f"{word} j{i}", "{", "OFFSET 0 1 0" if i else "OFFSET 0 0 0", channels]
    lines += ["End Site", "{", "OFFSET 0 1 0", "}"] + ["}"] * depth
    n = 6 + 3 * (depth - 1)
    lines += ["MOTION", f"Frames: {frames}", "Frame Time: 0.01"]
    lines += [" ".join(["0"] * n)] * frames
    picks = np.linspace(0, depth - 1, len(COMMON_JOINTS)).astype(int)
    mapping = "[joints]\n" + "".join(f'{j} = "j{k}"\n' for j, k in zip(COMMON_JOINTS, picks))
    return "\n".join(lines) + "\n", mapping


def test_bvh_5000_nested_joints_load_without_recursion(scratch):
    text, mapping = deep_chain(5000)
    path = _write(scratch, text, ".bvh")
    map_path = _write(scratch, mapping, ".toml")
    cap = load(path, mapping=map_path, units="cm", up_axis="y")
    assert cap.metadata["source_joints"] == 5000
    assert np.isfinite(cap.positions).all()


@settings(FUZZ, max_examples=8)
@given(depth=st.integers(min_value=1, max_value=4000), cut=st.floats(0.0, 1.0))
def test_bvh_deep_hierarchies_cut_short(scratch, depth, cut):
    text, mapping = deep_chain(depth)
    path = _write(scratch, text[: int(len(text) * cut)], ".bvh")
    outcome(path, mapping=_write(scratch, mapping, ".toml"))


# ---------------------------------------------------------------- C3D

@pytest.fixture(scope="module")
def c3d_bytes():
    return need_shared(C3D_DIR / "Qualisys.c3d").read_bytes()


@FUZZ
@given(cut=st.integers(min_value=0, max_value=10**7))
def test_c3d_truncated_anywhere(c3d_bytes, scratch, cut):
    cut = cut % len(c3d_bytes)      # every proper prefix is missing data
    assert outcome(_write(scratch, c3d_bytes[:cut], ".c3d")) == "error"


@FUZZ
@given(data=st.one_of(st.binary(max_size=5000),
                      st.binary(min_size=0, max_size=5000).map(lambda b: b"\x02\x50" + b)))
def test_c3d_random_bytes(scratch, data):
    assert outcome(_write(scratch, data, ".c3d")) == "error"


@FUZZ
@given(changes=st.lists(st.tuples(st.integers(0, 15000), st.integers(0, 255)),
                        min_size=1, max_size=8))
def test_c3d_damaged_header_and_parameters(c3d_bytes, scratch, changes):
    data = bytearray(c3d_bytes)
    for where, value in changes:
        data[where] = value
    outcome(_write(scratch, bytes(data), ".c3d"))


@FUZZ
@given(changes=st.lists(st.tuples(st.integers(0, 10**7),
                                  st.sampled_from([np.nan, np.inf, -np.inf, 1e38, -1e38, 3e30])),
                        min_size=1, max_size=20))
def test_c3d_huge_and_non_finite_marker_values(c3d_bytes, scratch, changes):
    data = bytearray(c3d_bytes)
    start = (struct.unpack("<H", c3d_bytes[16:18])[0] - 1) * 512
    words = (len(c3d_bytes) - start) // 4
    for where, value in changes:
        k = start + 4 * (where % words)
        data[k:k + 4] = struct.pack("<f", value)
    outcome(_write(scratch, bytes(data), ".c3d"))


@settings(FUZZ, max_examples=12)
@given(exponent=st.integers(min_value=-6, max_value=6), label=st.sampled_from(["mm", "cm", "m"]))
def test_c3d_any_power_of_ten_scale_gives_the_true_height_or_a_clear_error(scratch, exponent,
                                                                          label):
    # The file's numbers are the millimetres times 10**exponent, under any unit label: only
    # m (10**-3), cm (10**-1) and mm (10**0) make a person, so either the loader finds the
    # true 1.566 m performer or it refuses with words; never a 1.6 mm or 1.6 km one.
    import ezc3d
    c3d = ezc3d.c3d(str(need_shared(C3D_DIR / "Qualisys.c3d")))
    pts = c3d["data"]["points"]
    pts[:3] *= 10.0 ** exponent
    c3d["data"]["points"] = pts
    c3d["parameters"]["POINT"]["UNITS"]["value"] = [label]
    path = scratch / f"{uuid.uuid4().hex}.c3d"
    c3d.write(str(path))
    unit = {-3: "m", -1: "cm", 0: "mm"}.get(exponent)
    if unit is None:
        with pytest.raises(StylemotionError) as info:
            load(path)
        assert str(path) in str(info.value) and "POINT:UNITS" in str(info.value)
        return
    meta = load(path).metadata
    assert meta["units"] == unit and meta["height_m"] == pytest.approx(1.5658, abs=1e-3)
    assert meta["units_from"] == ("POINT:UNITS" if unit == label else "body size")
