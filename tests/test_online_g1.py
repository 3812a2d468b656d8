"""On-line generation on G1 (issue 6's done-when names TALOS and G1; TALOS is in
test_online.py): the schedule 0.85 -> 1.0 -> 1.2 on the sample dance, grafted segment
by segment, stays inside the joint band and speed bound in every frame of the CSV read
back, keeps the joint speed continuous at the grafts and the ZMP in the support
polygon, including the blend intervals."""
from __future__ import annotations

import numpy as np
import pytest

from stylemotion.export.csv_motion import read_csv
from stylemotion.robot.limits import AngleLimit, SpeedLimit
from stylemotion.temporal.online import OnlineGenerator, choreography_of, schedule_tempo

from conftest import graft_speed_ratios, online_quasi_run, online_sample_project

SCHEDULE = [(0, 0.85), (3, 1.0), (6, 1.2)]


@pytest.fixture(scope="module")
def project(tmp_path_factory):
    return online_sample_project(tmp_path_factory.mktemp("online_g1"), "g1")


@pytest.fixture(scope="module")
def chor(project):
    return choreography_of(project, "g1")


@pytest.fixture(scope="module")
def quasi(chor, tmp_path_factory):
    choreography, robot = chor
    return online_quasi_run(choreography, robot, SCHEDULE,
                            tmp_path_factory.mktemp("online_g1_csv"))


def test_g1_grafted_csv_stays_inside_the_band_and_speed_bound(quasi):
    gen, _, back = quasi
    robot = gen.robot
    assert robot.name == "g1"
    assert gen.done and len(gen.segments) == gen.n_keyposes + 1
    assert sorted(set(gen.tempi)) == [0.85, 1.0, 1.2]
    angle, speed = AngleLimit().max_ratio(back, robot), SpeedLimit().max_ratio(back, robot)
    print(f"G1 grafted: angle ratio {angle:.4f}, speed ratio {speed:.4f}")
    assert angle <= 0.8 + 1e-6 and speed <= 0.65 + 1e-6
    assert not AngleLimit().find_faults(back, robot) and not SpeedLimit().find_faults(back, robot)


def test_g1_joint_speed_is_continuous_at_the_grafts(quasi):
    gen, _, back = quasi
    worst = {f: round(r, 3) for f, r in graft_speed_ratios(back, gen.segments).items()}
    print("G1 graft speed-change ratios:", worst)
    assert max(worst.values()) <= 1.2, worst


def test_g1_zmp_stays_in_the_support_polygon_including_the_blends(quasi):
    from stylemotion import balance

    gen, _, back = quasi
    zmp = balance.zmp_from_motion(back, gen.robot)
    margins = balance.zmp_margins(zmp, balance.support_track(back, gen.robot))
    blends = {}
    for s in gen.segments[1:]:
        n = int(round(s.graft_jump["blend_s"] * back.rate_hz))
        assert n > 10
        blends[s.index] = round(float(margins[s.first_frame:s.first_frame + n].min()), 4)
    print(f"G1 ZMP min margin {margins[2:-2].min():.4f} m; per blend: {blends}")
    assert margins[2:-2].min() >= -0.01
    assert min(blends.values()) >= -0.01


def test_g1_tempo_changes_were_really_grafted(quasi):
    gen, _, _ = quasi
    changed = [s for s in gen.segments[1:] if s.tempo != gen.tempi[s.index - 1]]
    assert [s.first_keypose for s in changed] == [3, 6]
    for s in changed:
        assert s.graft_jump["waist_m"] > 1e-3 or s.graft_jump["legs_rad"] > 1e-3


def test_g1_a_graft_without_a_jump_reproduces_the_plan(chor, quasi):
    """Segments 1-3 play at the lead-in's tempo: the upper-body filter starts on the plan's
    own state there, so (with the target's acceleration fed forward) the grafted motion
    is the full plan itself. Without the feed-forward the filter lagged G1's arms and
    waist by up to 0.02 rad and moved the ZMP 4 cm out of the support polygon."""
    from stylemotion.temporal import scale

    choreography, robot = chor
    gen, motion, _ = quasi
    plan = gen.cache.get(("styles", ((0, 0.85),))) or scale(choreography, robot, 0.85)
    end = gen.segments[4].first_frame
    # (not 0: where the plan runs into the joint band's edge faster than the filter's
    # speed bound, which falls to zero there, allows, the filter departs from it)
    deviation = np.abs(motion.q[:end] - plan.motion.q[:end]).max()
    print(f"G1 segments 0-3 vs the full plan: {deviation:.2e} rad")
    assert deviation < 1e-3
    assert np.abs(motion.base_pos[:end] - plan.motion.base_pos[:end]).max() < 1e-9


@pytest.fixture(scope="module")
def windowed(chor):
    choreography, robot = chor
    gen = OnlineGenerator(choreography=choreography, robot=robot, window=True)
    plans = []
    while not gen.done:
        gen.next_segment(schedule_tempo(SCHEDULE, len(gen.segments)))
        plans.append(gen.last_plan)
    return gen, gen.motion(), plans


# Window planning once failed on G1 (scale on a mid-dance window missed the feet by up
# to 0.67 m, grafts then met 3 rad leg jumps); since G1's swing-foot tilt the windows
# plan clean, and the graft keeps the blended legs inside the band.
def test_g1_window_planning_keeps_bounds_grafts_and_balance(windowed):
    from stylemotion import balance

    gen, m, plans = windowed
    robot = gen.robot
    # every segment from a window, the first one too (it used to plan the whole dance:
    # the show's first segment waited 40-66 % of its duration)
    assert all(p.startswith("window") for p in plans), plans
    first_end = int(plans[0].split("-")[-1])
    assert first_end < gen.n_keyposes + 1
    assert AngleLimit().max_ratio(m, robot) <= 0.8 + 1e-6
    assert SpeedLimit().max_ratio(m, robot) <= 0.65 + 1e-6
    worst = {f: round(r, 3) for f, r in graft_speed_ratios(m, gen.segments).items()}
    margins = balance.zmp_margins(balance.zmp_from_motion(m, robot),
                                  balance.support_track(m, robot))
    print(f"G1 window: graft ratios {worst}, ZMP min margin {margins[2:-2].min():.4f} m")
    assert max(worst.values()) <= 1.2, worst
    assert margins[2:-2].min() >= -0.01


def test_cli_live_on_g1_writes_the_csv_with_no_fault(project, quasi, tmp_path):
    """The CLI's run equals the generator's (same schedule), and its report lists no
    fault (the CLI refuses to write a grafted motion outside the bounds)."""
    import json

    from stylemotion.cli import main

    gen, motion, _ = quasi
    out, rep = tmp_path / "live.csv", tmp_path / "live.json"
    assert main(["live", str(project.capture), "--robot", "g1", "--schedule",
                 "0:0.85,3:1.0,6:1.2", "-o", str(out), "--report", str(rep)]) == 0
    report = json.loads(rep.read_text())
    assert report["robot"] == "g1" and report["faults"] == [] and report["faults_remaining"] == 0
    assert [s["tempo"] for s in report["segments"]] == gen.tempi
    back = read_csv(out)
    assert back.n_frames == motion.n_frames
    assert np.abs(back.q - motion.q).max() < 1e-5          # the CSV's precision
