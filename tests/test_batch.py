"""Batch export (issue 10 item 3): 4 projects (one broken) x 3 tempos x 2 robots.

Kept fast: short synthetic dances (5.5 s, ``folk_dance(bpm=120, cycles=1)``), the
proportional method (the baseline, ~0.2 s per tempo after the retargeting) with
--allow-faults, csv only except one all-formats job. Each scenario runs the batch once
(module-scoped fixtures, chained so they run in order).
"""
from __future__ import annotations

import contextlib
import io
import json
import os
from pathlib import Path

import numpy as np
import pytest

from stylemotion.batch import (Job, output_stem, plan_batch, run_batch, run_group,
                               tempo_label)
from stylemotion.cli import main
from stylemotion.export import FORMAT_NAMES, output_paths, read_csv
from stylemotion.project import ExportPreset, load_project, new_project, save_project

TEMPOS = (0.85, 1.0, 1.2)
ROBOTS = ("talos", "g1")
DANCES = ("dance0", "dance1", "dance2")
COMMON = ["--tempos", "0.85,1,1.2", "--robots", "talos,g1", "--formats", "csv",
          "--method", "proportional", "--allow-faults", "--no-progress"]


def batch(*argv) -> tuple[int, list[str]]:
    """Run `stylemotion batch ...`; (exit status, the result lines on stdout)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main(["batch", *map(str, argv)])
    return status, out.getvalue().splitlines()


def snapshot(folder: Path) -> dict[str, tuple[int, bytes]]:
    """Every motion file under ``folder``: relative path -> (mtime_ns, bytes)."""
    return {str(p.relative_to(folder)): (p.stat().st_mtime_ns, p.read_bytes())
            for p in sorted(folder.rglob("*")) if p.is_file() and p.suffix != ".json"}


@pytest.fixture(scope="module")
def library(tmp_path_factory):
    """Three dance projects and one broken project file (a bad field)."""
    from stylemotion.capture.bvh_write import save_bvh
    from stylemotion.samples import folk_dance

    folder = tmp_path_factory.mktemp("library")
    durations = {}
    for k, name in enumerate(DANCES):
        sample = folk_dance(bpm=120, cycles=1, seed=k)
        capture = save_bvh(sample.capture, folder / f"{name}.bvh")
        save_project(new_project(capture, "talos"), folder / f"{name}.smproj")
        durations[name] = sample.capture.duration_s
    (folder / "broken.smproj").write_text(json.dumps(
        {"format_version": 2, "name": "broken", "capture": {"path": "dance0.bvh"},
         "tempo": -1}))
    return folder, durations


@pytest.fixture(scope="module")
def first(library, tmp_path_factory):
    folder, _ = library
    out = tmp_path_factory.mktemp("out_jobs1")
    status, lines = batch(folder / "*.smproj", "-o", out, *COMMON)
    return out, status, lines, snapshot(out)


@pytest.fixture(scope="module")
def second(first, library):
    out = first[0]
    status, lines = batch(library[0] / "*.smproj", "-o", out, *COMMON)
    return status, lines, snapshot(out)


@pytest.fixture(scope="module")
def touched(second, first, library):
    out = first[0]
    os.utime(library[0] / "dance1.smproj")      # now: newer than every output
    status, lines = batch(library[0] / "*.smproj", "-o", out, *COMMON)
    return status, lines, snapshot(out)


def by_status(lines):
    table = {}
    for line in lines:
        status, rest = line.split(None, 1)
        table.setdefault(status, []).append(rest)
    return table


# ----------------------------------------------------------------------------- the batch
def test_first_run_exports_18_and_reports_the_broken_projects_6(first, library):
    out, status, lines, files = first
    _, durations = library
    assert status == 1
    table = by_status(lines)
    assert len(lines) == 24 and len(table["ok"]) == 18 and len(table["failed"]) == 6
    for rest in table["failed"]:
        assert "broken" in rest and "tempo must be a tempo ratio" in rest
    assert not (out / "broken").exists()
    # Every ok output: the motion at its tempo on its robot, with the report beside it.
    from stylemotion.robot import load_robot
    joints = {name: load_robot(name).joint_names for name in ROBOTS}
    assert len(files) == 18
    for dance in DANCES:
        for robot in ROBOTS:
            for tempo in TEMPOS:
                stem = output_stem(out, dance, robot, tempo)
                motion = read_csv(str(stem) + ".csv")
                assert motion.joint_names == joints[robot]
                assert abs(motion.duration_s - durations[dance] / tempo) <= 2 / 120
                report = json.loads(Path(str(stem) + ".report.json").read_text())
                assert report["batch"]["tempo"] == tempo
                assert report["batch"]["robot"] == robot and report["robot"] == robot
                assert report["batch"]["exported"] is True


def test_second_run_skips_all_18_as_up_to_date(first, second):
    status, lines, files = second
    table = by_status(lines)
    assert status == 1                                  # the broken project still fails
    assert len(table["skipped"]) == 18 and len(table["failed"]) == 6
    assert "ok" not in table
    assert all(r.endswith("(up to date)") for r in table["skipped"])
    assert files == first[3]                            # not one file rewritten


def test_touching_one_project_reruns_only_its_6(first, touched):
    status, lines, files = touched
    table = by_status(lines)
    assert len(table["ok"]) == 6 and len(table["skipped"]) == 12
    assert all("/dance1/" in r for r in table["ok"])
    before = first[3]
    rewritten = {k for k in files if files[k][0] != before[k][0]}
    assert rewritten == {k for k in files if k.startswith("dance1/")} and len(rewritten) == 6
    # Same inputs, same bytes.
    assert all(files[k][1] == before[k][1] for k in files)


def test_jobs_2_writes_the_same_bytes_as_jobs_1(first, library, tmp_path_factory):
    out = tmp_path_factory.mktemp("out_jobs2")
    status, lines = batch(library[0] / "*.smproj", "-o", out, *COMMON, "--jobs", "2")
    assert status == 1
    assert [l.split()[0] for l in lines] == [l.split()[0] for l in first[2]]
    files = snapshot(out)
    assert set(files) == set(first[3])
    assert all(files[k][1] == first[3][k][1] for k in files)


def test_dask_local_cluster_writes_the_same_bytes(first, library, tmp_path_factory):
    distributed = pytest.importorskip("dask.distributed")
    out = tmp_path_factory.mktemp("out_dask")
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        status, lines = batch(library[0] / "*.smproj", "-o", out, *COMMON,
                              "--scheduler", cluster.scheduler_address)
    assert status == 1
    table = by_status(lines)
    assert len(table["ok"]) == 18 and len(table["failed"]) == 6
    files = snapshot(out)
    assert set(files) == set(first[3])
    assert all(files[k][1] == first[3][k][1] for k in files)


@pytest.mark.parametrize("address", ["tcp://127.0.0.1:9", "not an address"])
def test_an_unreachable_scheduler_is_a_clear_error(library, tmp_path, monkeypatch, address):
    """Port 9 (discard) refuses connections; the other is not an address at all."""
    pytest.importorskip("dask.distributed")
    import stylemotion.batch as batch_module
    monkeypatch.setattr(batch_module, "SCHEDULER_TIMEOUT_S", 1)
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        status = main(["batch", str(library[0] / "*.smproj"), "-o", str(tmp_path / "out"),
                       "--scheduler", address, "--no-progress"])
    assert status == 2
    assert f"cannot reach the Dask scheduler at '{address}'" in err.getvalue()
    assert "leave out --scheduler" in err.getvalue()
    assert not (tmp_path / "out").exists()


@pytest.fixture(scope="module")
def all_formats(first, library, tmp_path_factory):
    out = tmp_path_factory.mktemp("out_all")
    status, lines = batch(library[0] / "dance0.smproj", "-o", out, "--formats",
                          ",".join(FORMAT_NAMES), "--method", "proportional",
                          "--allow-faults", "--no-progress")
    return out, status, lines


def test_one_job_in_every_format(first, all_formats):
    out, status, lines = all_formats
    assert status == 0 and len(lines) == 1 and lines[0].startswith("ok")
    stem = output_stem(out, "dance0", "talos", 1.0)      # the project's robot and tempo
    paths = output_paths(stem, FORMAT_NAMES)
    assert {p.suffix for p in paths} == {".csv", ".seq", ".pos", ".waist", ".zmp", ".pkl",
                                         ".npz", ".bvh"}
    assert all(p.stat().st_size > 0 for p in paths)
    # The csv is the csv-only run's, byte for byte; the npz holds the same joint angles.
    csv_only = output_stem(first[0], "dance0", "talos", 1.0)
    assert Path(str(stem) + ".csv").read_bytes() == Path(str(csv_only) + ".csv").read_bytes()
    from stylemotion.export.mujoco_qpos import read_npz
    motion = read_csv(str(stem) + ".csv")
    npz = read_npz(str(stem) + ".npz")
    assert npz["qpos"].shape == (motion.q.shape[0], 7 + motion.q.shape[1])
    columns = [npz["joint_names"].index(n) for n in motion.joint_names]
    assert np.max(np.abs(npz["qpos"][:, 7:][:, columns] - motion.q)) < 1e-6


def test_refused_without_allow_faults_and_older_files_removed(all_formats, library):
    """The product's safety rule, in batch as in `generate`."""
    out, _, _ = all_formats
    stem = output_stem(out, "dance0", "talos", 1.0)
    status, lines = batch(library[0] / "dance0.smproj", "-o", out,
                          "--formats", ",".join(FORMAT_NAMES),
                          "--method", "proportional", "--no-progress")
    report = json.loads(Path(str(stem) + ".report.json").read_text())
    # The proportional baseline fixes nothing: its ZMP leaves the feet on this dance.
    assert report["faults_remaining"] > 0
    assert status == 1 and lines[0].startswith("failed")
    assert f"refusing to export: {report['faults_remaining']} fault(s) remain" in lines[0]
    assert report["batch"]["exported"] is False and report["exported_despite_faults"] is False
    assert not any(p.exists() for p in output_paths(stem, FORMAT_NAMES))


# ----------------------------------------------------------------------------- planning
def test_tempo_labels_and_names_are_exact_and_deterministic(tmp_path):
    assert [tempo_label(t) for t in (0.85, 1.0, 1.2, 2, None)] == \
        ["0.85", "1", "1.2", "2", "map"]
    assert tempo_label(1 / 3) != tempo_label(0.333333)
    assert output_stem(tmp_path, "piece", "g1", 1.2) == \
        tmp_path / "piece" / "g1" / "piece_g1_x1.2"


def test_export_presets_drive_the_jobs_and_conflicting_rates_fail(tmp_path, library):
    folder, _ = library
    project = new_project(folder / "dance0.bvh", "talos", name="preset")
    project.export_presets = [
        ExportPreset("team", formats=["csv", "bvh"], rate_hz=60.0, tempos=[0.9, 1.1],
                     robots=["g1"]),
        ExportPreset("viewer", formats=["npz"], rate_hz=60.0, tempos=[1.1], robots=["g1"]),
        ExportPreset("own", formats=["seq"])]
    save_project(project, tmp_path / "preset.smproj")
    groups, failed, ordered = plan_batch([tmp_path / "preset.smproj"], tmp_path / "out")
    assert failed == []
    jobs = {(j.robot, j.tempo): j for g in groups for j in g.jobs}
    assert set(jobs) == {("g1", 0.9), ("g1", 1.1), ("talos", 1.0)}
    assert jobs[("g1", 1.1)].formats == ("csv", "bvh", "npz")     # merged presets
    assert jobs[("g1", 0.9)].rate_hz == 60.0 and jobs[("talos", 1.0)].formats == ("seq",)
    assert len(groups) == 2                                        # one per robot
    # The command line replaces the presets' tempos; a clash of rates fails that job.
    project.export_presets[1].rate_hz = 30.0
    save_project(project)
    groups, failed, _ = plan_batch([tmp_path / "preset.smproj"], tmp_path / "out",
                                   tempos=[1.1])
    assert [j.stem.name for j in failed] == ["preset_g1_x1.1"]
    assert "'team' and 'viewer'" in failed[0].error and "different rates" in failed[0].error
    assert [j.stem.name for g in groups for j in g.jobs] == ["preset_talos_x1.1"]


def test_patterns_matching_nothing_and_same_named_projects_are_reported(tmp_path, library):
    folder, _ = library
    other = tmp_path / "other"
    other.mkdir()
    save_project(new_project(folder / "dance0.bvh"), other / "dance0.smproj")
    groups, failed, ordered = plan_batch(
        [folder / "dance0.smproj", other / "dance0.smproj", tmp_path / "none*.smproj"],
        tmp_path / "out")
    assert len(groups) == 1 and len(ordered) == 3
    errors = {j.project_file.name: j.error for j in failed}
    assert errors["none*.smproj"] == "no project file matches this pattern"
    assert "same name" in errors["dance0.smproj"]
    assert str(folder / "dance0.smproj") in errors["dance0.smproj"]


def test_cancel_stops_a_group_before_its_next_job(library, tmp_path):
    folder, _ = library
    project = load_project(folder / "dance2.smproj")
    from stylemotion.batch import Group
    jobs = [Job(folder / "dance2.smproj", output_stem(tmp_path, "dance2", "talos", t),
                robot="talos", tempo=t, method="proportional") for t in TEMPOS]
    results = run_group(Group(project, "talos", jobs), cancel=lambda: True)
    assert [r.status for r in results] == ["cancelled"] * 3
    assert not any(tmp_path.rglob("*"))


def test_ctrl_c_keeps_finished_outputs_and_leaves_no_partial_file(library, tmp_path):
    folder, _ = library
    calls = []

    def interrupt(done, total):
        calls.append((done, total))
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt) as caught:
        run_batch([folder / "dance1.smproj"], tmp_path, tempos=list(TEMPOS),
                  method="proportional", allow_faults=True, progress=interrupt)
    partial = caught.value.args[0]
    assert calls == [(1, 3)]
    assert [r.status for r in partial.results] == ["ok", "cancelled", "cancelled"]
    assert partial.exit_status == 1
    written = sorted(p.name for p in tmp_path.rglob("*") if p.is_file())
    assert written == ["dance1_talos_x0.85.csv", "dance1_talos_x0.85.report.json"]


def test_up_to_date_needs_the_same_settings_and_the_safety_rule(first, touched, library):
    """The files of a job made with other settings, or exported despite faults when
    faults are no longer allowed, are not up to date."""
    from stylemotion.batch import is_up_to_date, job_inputs

    out = first[0]
    project = load_project(library[0] / "dance0.smproj")
    job = Job(library[0] / "dance0.smproj", output_stem(out, "dance0", "g1", 1.2),
              robot="g1", tempo=1.2, method="proportional")
    inputs = job_inputs(project, "g1")
    report = json.loads(job.report_path.read_text())
    assert report["exported_despite_faults"] is True        # written with --allow-faults
    assert is_up_to_date(job, inputs, allow_faults=True)
    assert not is_up_to_date(job, inputs, allow_faults=False)
    assert not is_up_to_date(Job(**{**job.__dict__, "method": "styles"}), inputs, True)
    assert not is_up_to_date(Job(**{**job.__dict__, "rate_hz": 60.0}), inputs, True)
    assert not is_up_to_date(Job(**{**job.__dict__, "formats": ("csv", "seq")}), inputs, True)
    # An input newer than the outputs.
    newest = max(p.stat().st_mtime_ns for p in [job.report_path] + job.outputs)
    robot_toml = inputs[-1]
    assert robot_toml.name == "robot.toml"
    fake = library[0] / "robot.toml"
    fake.write_text("")
    os.utime(fake, ns=(newest + 10**9, newest + 10**9))
    assert not is_up_to_date(job, inputs[:-1] + [fake], True)
