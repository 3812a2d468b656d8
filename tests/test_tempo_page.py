"""The tempo page (docs/tempo_changes.py): its tables, built from the sample generated at
tempo 1.0 and 2.0, say what changed, and agree with the motion they describe."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "docs" / "tempo_changes.py"


def _load_script():
    spec = importlib.util.spec_from_file_location("tempo_changes_page", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module      # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def page():
    return _load_script()


@pytest.fixture(scope="module")
def tables(page):
    project = page.load_sample()
    gens = {s: page.generate_at(project, s) for s in (1.0, 2.0)}
    chor = page.choreography_of(gens[1.0])
    return {s: page.tempo_table(g, chor, s) for s, g in gens.items()}, gens


def test_every_modification_names_task_phase_and_amount(page, tables):
    tabs, gens = tables
    for s, g in gens.items():
        mods = g.report["modifications"]
        assert mods, f"no modification recorded at tempo {s}"
        assert page.modification_problems(mods) == [], s
        assert tabs[s].problems == []


def test_amount_of_rejects_records_without_a_number(page):
    assert page.amount_of({"by": 0.5}) == 0.5
    assert page.amount_of({"by": [0.03, 0.04]}) == pytest.approx(0.05)
    assert page.amount_of({"by": "a lot"}) is None
    assert page.amount_of({"task": "STEP 1"}) is None
    assert page.modification_problems([{"task": "STEP 1", "phase": "3a"}]) != []


def test_twice_the_tempo_needs_lower_body_changes_absent_at_one(page, tables):
    tabs, _ = tables
    new = page.new_modifications(tabs[2.0], tabs[1.0])
    assert new, "tempo 2.0 recorded nothing that tempo 1.0 did not"
    lower = {k for k in new if k[1] in ("3a", "3b")}
    assert lower, f"no new STEP re-timing or shrinking at 2.0: {sorted(new)[:5]}"
    assert tabs[2.0].summary["steps_retimed"] > tabs[1.0].summary["steps_retimed"]


def test_step_rows_agree_with_the_soles_of_the_motion(page, tables):
    tabs, gens = tables
    for s, tab in tabs.items():
        rate = gens[s].motion.rate_hz
        assert len(tab.steps) == 16
        for r in tab.steps:
            assert not r["removed"] and r["stride_m"] > 0, (s, r["task"])
            # stride measured on the soles = alpha x the source stride (no collision
            # shift on the sample)
            if r["collision_moves"] == 0:
                assert r["stride_m"] == pytest.approx(r["alpha"] * r["source_stride_m"],
                                                      abs=0.005), (s, r["task"])
            # time in the air = Phase 1 duration x the recorded 3a factors: a STEP
            # re-timed without a record (or the other way round) shows here
            assert abs(r["swing_s"] - r["phase1_swing_s"] * r["retime"]) <= 3 / rate, \
                (s, r["task"], r["swing_s"], r["phase1_swing_s"], r["retime"])


def test_faster_tempo_attenuates_more_of_the_upper_body(page, tables):
    tabs, _ = tables
    lost = {s: sum(float((1 - seg["mean_weight"]).sum()) for seg in t.segments)
            for s, t in tabs.items()}
    assert lost[2.0] > lost[1.0] > 0
    assert page.keypose_rms_rad(tabs[2.0], tabs[1.0]) > 0


def test_bounds_and_keyposes_as_the_page_states_them(tables):
    tabs, _ = tables
    for s, tab in tabs.items():
        m = tab.summary
        assert m["max_velocity_ratio"] <= m["velocity_bound"] + 1e-6, s
        assert m["max_angle_ratio"] <= m["angle_bound"] + 1e-6, s
        assert m["keypose_error_frames"] <= 1.0, s
        assert np.isfinite(m["zmp_min_margin_m"]) and np.isfinite(m["min_leg_distance_m"])


def test_markdown_carries_the_run_figures(page, tables):
    tabs, _ = tables
    order = [tabs[1.0], tabs[2.0]]
    md = page.render_markdown(order, None, None)
    for r in tabs[2.0].steps:
        assert f"| {r['task']} |" in md
    speed = f"{tabs[2.0].summary['max_velocity_ratio']:.3f}"
    assert speed in md
    retimed = [r for r in tabs[2.0].steps if r["passes_3a"]]
    assert f"x{retimed[0]['retime']:.2f} ({retimed[0]['passes_3a']})" in md
    assert page.COMMAND in md
