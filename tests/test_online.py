"""On-line generation for a changing tempo (issue 6): keypose segments grafted at
tempo changes stay inside the joint band and speed bound, with a continuous joint
speed at the grafts; the Pollard filter; live mode equals the quasi-online run."""
from __future__ import annotations

import json

import numpy as np
import pytest

from stylemotion.errors import StylemotionError
from stylemotion.export.csv_motion import read_csv
from stylemotion.robot import load_robot
from stylemotion.robot.limits import AngleLimit, SpeedLimit
from stylemotion.temporal.live import FastForwardClock, LiveSession
from stylemotion.temporal.online import (OnlineGenerator, choreography_of, pollard_track,
                                         quintic, schedule_tempo)

from conftest import graft_speed_ratios, online_quasi_run, online_sample_project

SCHEDULE = [(0, 0.85), (3, 1.0), (6, 1.2)]


@pytest.fixture(scope="module")
def project(tmp_path_factory):
    return online_sample_project(tmp_path_factory.mktemp("online"), "talos")


@pytest.fixture(scope="module")
def chor(project):
    return choreography_of(project, "talos")


@pytest.fixture(scope="module")
def quasi(chor, tmp_path_factory):
    """The schedule 0.85 -> 1.0 -> 1.2 segment by segment, written and read back."""
    choreography, robot = chor
    return online_quasi_run(choreography, robot, SCHEDULE,
                            tmp_path_factory.mktemp("online_csv"))


def test_grafted_csv_stays_inside_the_band_and_speed_bound(quasi):
    gen, _, back = quasi
    robot = gen.robot
    assert gen.done and len(gen.segments) == gen.n_keyposes + 1
    assert sorted(set(gen.tempi)) == [0.85, 1.0, 1.2]
    assert AngleLimit().max_ratio(back, robot) <= 0.8 + 1e-6
    assert SpeedLimit().max_ratio(back, robot) <= 0.65 + 1e-6
    assert not AngleLimit().find_faults(back, robot) and not SpeedLimit().find_faults(back, robot)


def test_segments_tile_the_output_time_at_the_schedule_keyposes(quasi, chor):
    gen, motion, back = quasi
    choreography, _ = chor
    segs = gen.segments
    assert segs[0].start_s == 0.0
    for a, b in zip(segs[:-1], segs[1:]):
        assert b.start_s == pytest.approx(a.end_s)
        assert b.first_frame == a.first_frame + a.n_frames
    # each segment lasts its source span divided by its tempo
    anchors = np.concatenate([[0.0], gen.keyposes_s, [choreography.duration_s]])
    for s in segs:
        span = anchors[s.last_keypose + 1] - anchors[s.first_keypose + 1]
        # (the last ends on the scaled motion's last frame)
        tol = 1.0 / motion.rate_hz if s is segs[-1] else 1e-6
        assert s.end_s - s.start_s == pytest.approx(span / s.tempo, abs=tol)
    assert back.n_frames == motion.n_frames == sum(s.n_frames for s in segs)
    assert back.duration_s == pytest.approx(segs[-1].end_s, abs=1.0 / motion.rate_hz)


def test_joint_speed_is_continuous_at_the_grafts(quasi):
    gen, _, back = quasi
    ratios = graft_speed_ratios(back, gen.segments)
    assert max(ratios.values()) <= 1.2, ratios


def test_zmp_stays_in_the_support_polygon_including_the_blends(quasi):
    """The bound of the temporal-scaling tests (1 cm), over the whole grafted motion and
    over each graft's quintic blend interval."""
    from stylemotion import balance

    gen, _, back = quasi
    zmp = balance.zmp_from_motion(back, gen.robot)
    margins = balance.zmp_margins(zmp, balance.support_track(back, gen.robot))
    assert margins[2:-2].min() >= -0.01
    for s in gen.segments[1:]:
        n = int(round(s.graft_jump["blend_s"] * back.rate_hz))
        assert n > 10 and margins[s.first_frame:s.first_frame + n].min() >= -0.01


def test_tempo_changes_were_really_grafted(quasi):
    """The grafts at tempo changes met a real jump (so the test above means something)."""
    gen, _, _ = quasi
    changed = [s for s in gen.segments[1:] if s.tempo != gen.tempi[s.index - 1]]
    assert [s.first_keypose for s in changed] == [3, 6]
    for s in changed:
        assert s.graft_jump["waist_m"] > 1e-3 or s.graft_jump["legs_rad"] > 1e-3


@pytest.fixture(scope="module")
def windowed(chor):
    choreography, robot = chor
    gen = OnlineGenerator(choreography=choreography, robot=robot, window=True)
    plans = []
    while not gen.done:
        gen.next_segment(schedule_tempo(SCHEDULE, len(gen.segments)))
        plans.append(gen.last_plan)
    return gen, gen.motion(), plans


def test_window_planning_keeps_bounds_grafts_and_balance(windowed):
    from stylemotion import balance

    gen, m, plans = windowed
    robot = gen.robot
    # every segment from a window, the first one too (it used to plan the whole dance:
    # the show's first segment waited 40-66 % of its duration)
    assert all(p.startswith("window") for p in plans), plans
    first_end = int(plans[0].split("-")[-1])
    assert first_end < gen.n_keyposes + 1
    assert m.duration_s == pytest.approx(gen.segments[-1].end_s, abs=1 / m.rate_hz)
    assert AngleLimit().max_ratio(m, robot) <= 0.8 + 1e-6
    assert SpeedLimit().max_ratio(m, robot) <= 0.65 + 1e-6
    ratios = graft_speed_ratios(m, gen.segments)
    assert max(ratios.values()) <= 1.2, ratios
    margins = balance.zmp_margins(balance.zmp_from_motion(m, robot),
                                  balance.support_track(m, robot))
    assert margins[2:-2].min() >= -0.01


def test_planning_ahead_gives_the_same_motion_and_leaves_only_the_cut(windowed, chor):
    # the live session plans each segment at the tempo playing while it waits
    # (OnlineGenerator.prepare): the motion is the same to the bit, and a segment whose
    # tempo did not change makes no plan when it is asked for, even where it starts a
    # new window (those cost 17-28 % of their duration when planned on request)
    choreography, robot = chor
    plain_gen, plain, plain_plans = windowed
    gen = OnlineGenerator(choreography=choreography, robot=robot, window=True)
    made_on_request = []
    while not gen.done:
        tempo = schedule_tempo(SCHEDULE, len(gen.segments))
        playing = gen.tempi[-1] if gen.tempi else tempo
        assert gen.prepare(playing) >= 0.0
        plans = len(gen.cache)
        gen.next_segment(tempo)
        made_on_request.append(len(gen.cache) > plans)
    m = gen.motion()
    np.testing.assert_array_equal(m.q, plain.q)
    np.testing.assert_array_equal(m.base_pos, plain.base_pos)
    changed = [k > 0 and s.tempo != gen.segments[k - 1].tempo
               for k, s in enumerate(gen.segments)]
    new_window = [k == 0 or p != plain_plans[k - 1] for k, p in enumerate(plain_plans)]
    assert sum(w and not c for w, c in zip(new_window, changed)) >= 2   # the case exists
    assert made_on_request == changed
    for s, w, c in zip(gen.segments, new_window, changed):
        if w and not c:
            assert s.prepared_s > 0.0, s.index
    assert gen.prepare(1.0) == 0.0                      # the dance is over: nothing to plan


def test_a_paced_session_plans_a_tempo_change_that_arrives_while_it_waits(windowed, chor):
    # live music: each tempo change reaches the session half a beat (0.3 s) before the
    # keypose it applies from, while the session waits for that segment's decision. The
    # paced session plans again at the newer tempo as it waits (and the first segment
    # before the show starts): no segment makes a plan when it is asked for, and the
    # motion is the quasi-online schedule's to the bit. (Planned only when the wait
    # begins, at the tempo then playing, both tempo changes were planned on request.)
    choreography, robot = chor
    plain_gen, plain, _ = windowed
    segs = plain_gen.segments
    feed = [(0.0, 0.85), (segs[4].start_s - 0.3, 1.0), (segs[7].start_s - 0.3, 1.2)]
    assert segs[3].start_s < feed[1][0] and segs[6].start_s < feed[2][0]
    gen = OnlineGenerator(choreography=choreography, robot=robot, window=True)
    made_on_request = []
    ask = gen.next_segment

    def counted(tempo):
        plans = len(gen.cache)
        out = ask(tempo)
        made_on_request.append(len(gen.cache) > plans)
        return out
    gen.next_segment = counted
    clock = FastForwardClock()
    decided = []
    session = LiveSession(gen, iter(feed), realtime=True, clock=clock,
                          on_segment=lambda motion, info: decided.append(session._elapsed()))
    m = session.run()
    # paced, as on stage: no segment decided before its start, and most time spent waiting
    assert all(t >= s.start_s for t, s in zip(decided, gen.segments))
    assert clock.skipped > 0.5 * gen.segments[-1].start_s
    assert gen.tempi == plain_gen.tempi
    np.testing.assert_array_equal(m.q, plain.q)
    np.testing.assert_array_equal(m.base_pos, plain.base_pos)
    # the first segment was planned before the performance clock started
    assert made_on_request == [False] * len(gen.segments)
    assert gen.segments[0].prepared_s > 0.0
    for k in (4, 7):
        assert gen.segments[k].tempo != gen.segments[k - 1].tempo
        assert gen.segments[k].prepared_s > 0.0


def test_a_window_shorter_than_the_retry_reach_plans(chor):
    # at 4x the last window is 64 frames, shorter than the ZMP retries' 73-frame reach:
    # np.convolve(mode="same") returned 73 and the plan crashed (a numpy broadcast
    # error in show/live at tempi the project accepts); G1 at 3x in the upper-body
    # acceleration limit likewise
    choreography, robot = chor
    gen = OnlineGenerator(choreography=choreography, robot=robot, window=True)
    m = gen.run(lambda j: 4.0)
    assert len(gen.segments) == gen.n_segments
    assert m.duration_s == pytest.approx(gen.segments[-1].end_s, abs=1 / m.rate_hz)
    assert m.duration_s == pytest.approx(choreography.duration_s / 4.0, rel=0.05)
    assert AngleLimit().max_ratio(m, robot) <= 0.8 + 1e-6


def test_pollard_filter_stays_in_band_and_speed_bound_and_converges():
    dt = 1 / 120
    t = np.arange(0, 3, dt)
    lo, hi, vmax = np.array([-1.0]), np.array([1.0]), np.array([2.0])
    target = (1.3 * np.sin(2 * np.pi * 0.4 * t))[:, None]      # runs beyond the band
    out = pollard_track(target, dt, np.array([0.5]), np.array([-1.5]), lo, hi, vmax)
    assert out.max() <= hi[0] + 1e-12 and out.min() >= lo[0] - 1e-12
    steps = np.abs(np.diff(np.vstack([[0.5], out]), axis=0)) / dt
    assert steps.max() <= vmax[0] + 1e-9
    # a reachable target (inside the band, slow): the filter converges onto it
    slow = (0.5 * np.sin(2 * np.pi * 0.3 * t))[:, None]
    out = pollard_track(slow, dt, np.array([-0.3]), np.array([1.0]), lo, hi, vmax)
    err = np.abs(out - slow)[:, 0]
    assert err[0] > 0.2 and err[len(t) // 2:].max() < 2e-3
    # started on the target's own state, it follows it closely from the first frame
    same = pollard_track(slow, dt, slow[0] - (slow[1] - slow[0]), (slow[1] - slow[0]) / dt,
                         lo, hi, vmax)
    assert np.abs(same - slow).max() < 2e-3


def test_quintic_blend_is_smooth():
    u = np.linspace(0, 1, 1001)
    r = quintic(u)
    assert r[0] == 0 and r[-1] == 1 and np.all(np.diff(r) >= 0)
    d = np.gradient(r, u)
    assert abs(d[0]) < 1e-2 and abs(d[-1]) < 1e-2 and d.max() == pytest.approx(1.875, abs=1e-3)


def test_live_session_matches_the_quasi_online_run(chor, quasi):
    """Tempo updates arriving mid-performance (between keyposes 2-3 and 5-6) give the
    same motion as the schedule 0.85 -> 1.0 at keypose 3 -> 1.2 at keypose 6."""
    choreography, robot = chor
    gen_q, motion_q, _ = quasi
    segs = gen_q.segments
    t3 = 0.5 * (segs[3].start_s + segs[4].start_s)     # keypose 2 .. keypose 3
    t6 = 0.5 * (segs[6].start_s + segs[7].start_s)
    feed = iter([(0.0, 0.85), (t3, 1.0), (t6, 1.2)])
    received = []
    gen = OnlineGenerator(choreography=choreography, robot=robot)
    session = LiveSession(gen, feed, on_segment=lambda m, info: received.append((m, info)))
    motion = session.start().join(timeout=300)
    assert [info.tempo for _, info in received] == gen_q.tempi
    assert [m.n_frames for m, _ in received] == [s.n_frames for s in segs]
    assert motion.n_frames == motion_q.n_frames
    assert np.abs(motion.q - motion_q.q).max() < 1e-9
    assert np.abs(motion.base_pos - motion_q.base_pos).max() < 1e-9


def test_a_fifty_percent_jump_works_and_a_larger_one_is_refused(chor, quasi):
    choreography, robot = chor
    gen_q, motion_q, _ = quasi
    gen = OnlineGenerator(choreography=choreography, robot=robot, cache=dict(gen_q.cache))
    for _ in range(3):
        gen.next_segment(0.85)
    with pytest.raises(StylemotionError, match="more than"):
        gen.next_segment(0.85 * 1.6)
    gen.next_segment(0.85 * 1.5)
    gen.next_segment(0.85 * 1.5)
    m = gen.motion()
    assert AngleLimit().max_ratio(m, robot) <= 0.8 + 1e-6
    assert SpeedLimit().max_ratio(m, robot) <= 0.65 + 1e-6
    v = np.diff(m.q, axis=0) * m.rate_hz
    dv = np.abs(np.diff(v, axis=0)).max(axis=1)
    f = gen.segments[3].first_frame
    assert dv[f - 3:f + 2].max() <= 1.2 * np.abs(np.diff(np.diff(motion_q.q, axis=0)
                                                        * m.rate_hz, axis=0)).max()


def test_cli_live_writes_csv_and_segment_report(project, tmp_path):
    from stylemotion.cli import main

    out, rep = tmp_path / "live.csv", tmp_path / "live.json"
    code = main(["live", str(project.capture), "--robot", "talos",
                 "--schedule", "0:0.85,3:1.0,6:1.2", "-o", str(out), "--report", str(rep)])
    assert code == 0
    report = json.loads(rep.read_text())
    back = read_csv(out)
    segs = report["segments"]
    assert [s["tempo"] for s in segs][:4] == [0.85] * 4 and segs[-1]["tempo"] == 1.2
    assert {"first_keypose", "last_keypose", "tempo", "start_s", "end_s", "compute_s"} <= set(segs[0])
    assert segs[-1]["end_s"] == pytest.approx(back.duration_s, abs=1 / back.rate_hz)
    assert report["max_angle_ratio"] <= 0.8 + 1e-6 and report["max_velocity_ratio"] <= 0.65 + 1e-6
    # the grafted soles lift before they travel, as generate's do, and the report says
    # how fast one flat on the floor moves, measured on the file
    from stylemotion.faults import sole_slides
    slide = max(v.max() for v in sole_slides(back, load_robot("talos")).values())
    assert report["max_sole_slide_mps"] == pytest.approx(slide, abs=1e-3)
    assert slide <= 0.05
    # the keyposes as generate's report lists them: between two, source time / tempo
    src, out_s = report["keyposes_source_s"], report["keyposes_output_s"]
    assert len(src) == len(out_s) == report["n_keyposes"] > 3
    tempo_from = {s["first_keypose"]: s["tempo"] for s in segs}
    for k in range(len(src) - 1):
        assert out_s[k + 1] - out_s[k] == pytest.approx((src[k + 1] - src[k]) / tempo_from[k],
                                                        abs=2e-6)
    assert main(["live", str(project.capture), "--schedule", "0:0.85,3:2.0",
                 "-o", str(out)]) == 2
    assert main(["live", str(project.capture), "--schedule", "40:1.0", "-o", str(out)]) == 2


def test_cli_live_takes_the_tempo_from_music(project, tmp_path):
    """Synthesised clicks at 85 BPM, then 102 BPM from 6 s, on the 100 BPM dance: the
    segments play at 0.85 and then 1.02 of the capture's tempo."""
    from stylemotion.beats import synth_clicks
    from stylemotion.cli import main

    audio = synth_clicks(tmp_path / "music.wav", [(0.0, 85.0), (6.0, 102.0)], 16.0)
    del audio
    out, rep = tmp_path / "live.csv", tmp_path / "live.json"
    assert main(["live", str(project.capture), "--audio", str(tmp_path / "music.wav"),
                 "-o", str(out), "--report", str(rep)]) == 0
    report = json.loads(rep.read_text())
    tempi = [s["tempo"] for s in report["segments"]]
    assert report["capture_bpm"] == pytest.approx(100.0, rel=0.02)
    assert tempi[0] == pytest.approx(0.85, rel=0.02) and tempi[-1] == pytest.approx(1.02, rel=0.02)
    # the change lands on the first segment that starts after it
    first_fast = next(s for s in report["segments"] if s["tempo"] > 0.95)
    assert 6.0 - 0.6 <= first_fast["start_s"] <= 6.0 + 1.6
    assert report["max_angle_ratio"] <= 0.8 + 1e-6 and report["max_velocity_ratio"] <= 0.65 + 1e-6


def test_tempo_maps_reproduce_the_segment_tempi():
    from stylemotion.temporal import segment_tempi
    from stylemotion.temporal.online import tempo_map_for

    tempi = [0.85, 0.85, 0.85, 0.85, 1.0, 1.0, 1.0, 1.2, 1.2, 1.2]
    assert list(segment_tempi(9, tempo_map_for(tempi))) == tempi
    assert [schedule_tempo(SCHEDULE, j) for j in range(10)] == tempi


def test_a_window_lowers_the_arms_as_the_whole_dance_does(chor):
    # The effort lowering of the source postures is the whole dance's, sliced to the
    # window: a window plan neither searches for it again nor finds a different one
    # at its edges (the lowering is smoothed over 0.4 s, which a cut would change).
    from stylemotion.temporal.scaling import source_effort_weights
    choreography, robot = chor
    whole = source_effort_weights(choreography, robot)
    assert whole is not None and whole[1].max() > 0.1      # TALOS's shoulders are lowered
    gen = OnlineGenerator(choreography=choreography, robot=robot, window=True)
    gen.next_segment(0.85)
    sub, _, _, _ = gen._window_choreography(1, 1.0)
    fraction, weights = sub.effort_weights
    # the window's source frames are a slice of the dance's: find where it starts
    src = choreography.source_motion.q
    i0 = int(np.flatnonzero(np.all(src == sub.source_motion.q[0], axis=1))[0])
    assert fraction == whole[0]
    np.testing.assert_array_equal(weights, whole[1][i0:i0 + len(weights)])
    assert len(weights) == sub.n_frames < choreography.n_frames


def test_cli_live_plays_a_capture_without_keyposes_as_one_segment(tmp_path):
    # a walk never stops: the analysis finds no keypose, and keypose 0 (the schedule's
    # start) is the whole dance; it said "keyposes 0..-1" and exited (found on
    # bow_normal, which since has the keyposes of its held poses)
    from conftest import BANDAI, need_shared
    from stylemotion.cli import main

    path = need_shared(BANDAI / "dataset-1_walk_active_001.bvh")
    out, rep = tmp_path / "walk.csv", tmp_path / "walk.json"
    # (--allow-faults: a human walk's pace leaves TALOS's ZMP a few centimetres off its
    # soles, a known gap that live, checking every limit generate does, now refuses)
    assert main(["live", str(path), "--robot", "talos", "--schedule", "0:1.2",
                 "--allow-faults", "-o", str(out), "--report", str(rep)]) == 0
    report = json.loads(rep.read_text())
    assert {f["kind"] for f in report["faults"]} <= {"zmp", "floor", "collision"}
    assert report["n_keyposes"] == 0
    assert [(s["tempo"], s["start_s"]) for s in report["segments"]] == [(1.2, 0.0)]
    back = read_csv(out)
    assert AngleLimit().ratio(back, load_robot("talos")).max() <= 0.8 + 1e-6
    assert SpeedLimit().ratio(back, load_robot("talos")).max() <= 0.65 + 1e-6
    assert main(["live", str(path), "--robot", "talos", "--schedule", "0:1.0,2:1.2",
                 "-o", str(tmp_path / "no.csv")]) == 2
    assert not (tmp_path / "no.csv").exists()
