"""Batch export: many projects x tempos x robots, on this machine or a Dask cluster.

Every job goes the one path (``stylemotion.pipeline.generate`` then
``stylemotion.export.export``) under the product's safety rule: a motion whose report
still has unfixed faults is not exported unless ``allow_faults`` (the rule is
``stylemotion.export.report.check_faults``, shared with ``stylemotion generate``).

Jobs. Each project gives one *plan* per export preset (or one plan when it has none):
tempos = the preset's, else the project's own (its tempo map if it has one, else its
tempo); robots = the preset's, else the project's robot; formats = the preset's, else
csv; rate = the preset's, else the motion's (120 Hz). ``tempos``, ``robots``,
``formats`` and ``rate_hz`` given to ``run_batch`` (the command-line options) replace the
corresponding field of every plan. Jobs that land on the same output stem merge their
formats. A project that cannot be read becomes failed jobs carrying its error, so one
broken file never stops the others.

Output names (deterministic: the same job always writes the same files)::

    OUTDIR/<project stem>/<robot>/<project stem>_<robot>_x<tempo><extension>

``<tempo>`` is the ratio's shortest exact spelling without a trailing ".0" (0.85, 1,
1.2), or ``map`` for the project's tempo map; the extensions are the formats' (see
``stylemotion.export.FORMATS``). Beside them, ``<same stem>.report.json`` is the
pipeline's report plus a ``batch`` section (inputs, settings, files, package version);
it is written last, even when the export is refused, and marks the job complete.

Up to date. A job is skipped when its report and every output exist, all are newer
than every input (the project file, the capture, the beat audio and style files if any,
the robot's robot.toml), and the report was written by this stylemotion version with
the same method and rate and, when faults remained, with ``allow_faults`` still given.
Failed jobs always run again. A job refused by the safety rule deletes its own motion
files left from an earlier run (one with ``allow_faults``, say), so OUTDIR never holds a
motion its report disowns.

Workers. Jobs are grouped per (project, robot) so one worker reuses the pipeline's
per-process caches (capture, retargeting, task analysis) for all tempos of a group.
``jobs=1`` runs in this process; ``jobs=N`` runs N worker processes (forkserver with
the pipeline preloaded where the platform has it, else spawn);
``scheduler=ADDRESS`` (or a ``dask.distributed.Client``) runs the same groups on a Dask
cluster, whose workers must see the projects, captures and OUTDIR at the same paths.
When there are fewer groups than workers, the biggest groups are halved. BLAS runs
single-threaded inside every job (threadpoolctl) so results are the same bytes
whichever way the batch ran (give Dask workers one thread each: the limit is per
process). Scripts that call ``run_batch(jobs=N)`` need the ``if __name__ ==
"__main__":`` guard (workers are spawned). Every file is written atomically, so Ctrl-C
or a lost worker never leaves a half-written output; Ctrl-C stops local workers at their
next stage, while a task already running on a cluster may still finish.
"""
from __future__ import annotations

import glob
import json
import os
import signal
import sys
import threading
import time
import uuid
from collections import OrderedDict
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

import stylemotion
from stylemotion.blas import one_blas_thread
from stylemotion.errors import StylemotionError

PROJECT_SUFFIX = ".smproj"
REPORT_SUFFIX = ".report.json"
STATUSES = ("ok", "failed", "skipped", "cancelled")


# ----------------------------------------------------------------------------- jobs
@dataclass(frozen=True)
class Job:
    """One motion: a project at one tempo on one robot, written in some formats.
    ``tempo`` None means the project's tempo map. ``error`` set: the job cannot run
    (its project is broken) and is reported failed with that message."""
    project_file: Path
    stem: Path                      # output stem: OUTDIR/p/robot/p_robot_xT
    robot: str | None = None
    tempo: float | None = None
    formats: tuple[str, ...] = ("csv",)
    rate_hz: float | None = None
    method: str | None = None
    error: str | None = None

    @property
    def outputs(self) -> list[Path]:
        from stylemotion.export import output_paths
        return output_paths(self.stem, self.formats)

    @property
    def report_path(self) -> Path:
        return Path(str(self.stem) + REPORT_SUFFIX)

    @property
    def label(self) -> str:
        """How the job is named in the summary: its stem with the format extensions."""
        if self.error is not None and self.robot is None:
            return str(self.stem)
        from stylemotion.export import FORMATS
        extensions = [e for f in self.formats for e in FORMATS[f].extensions]
        return f"{self.stem}{{{','.join(extensions)}}}" if len(extensions) > 1 \
            else f"{self.stem}{extensions[0]}"


@dataclass
class JobResult:
    job: Job
    status: str                     # ok / failed / skipped / cancelled
    message: str = ""
    files: list[Path] = field(default_factory=list)
    seconds: float = 0.0

    def line(self) -> str:
        """The job's line in the summary."""
        text = f"{self.status:<9} {self.job.label}"
        if self.status == "ok":
            return text + f"  ({self.seconds:.1f} s)"
        if self.status == "skipped":
            return text + "  (up to date)"
        return text + f": {self.message}"


@dataclass
class Group:
    """Jobs of one project on one robot: they run in one worker, sharing its caches."""
    project: object                 # stylemotion.project.Project
    robot: str
    jobs: list[Job]
    allow_faults: bool = False
    cost: float = 0.0               # a size estimate, to start the big groups first
    topic: str | None = None        # Dask: the event topic announcing finished jobs


@dataclass
class BatchResult:
    results: list[JobResult]
    seconds: float = 0.0

    def count(self, status: str) -> int:
        return sum(1 for r in self.results if r.status == status)

    @property
    def exit_status(self) -> int:
        """1 if any job failed (or was cancelled), else 0."""
        return 1 if any(r.status in ("failed", "cancelled") for r in self.results) else 0

    def lines(self) -> list[str]:
        return [r.line() for r in self.results]

    def summary(self) -> str:
        parts = [f"{self.count('ok')} ok", f"{self.count('failed')} failed",
                 f"{self.count('skipped')} skipped (up to date)"]
        if self.count("cancelled"):
            parts.append(f"{self.count('cancelled')} cancelled")
        return f"{', '.join(parts)} in {self.seconds:.1f} s"


# ----------------------------------------------------------------------------- planning
def tempo_label(tempo: float | None) -> str:
    """0.85 -> '0.85', 1.0 -> '1', 1.2 -> '1.2', None (tempo map) -> 'map'. Exact and
    one-to-one: repr is the shortest text that reads back as the same float."""
    if tempo is None:
        return "map"
    text = repr(float(tempo))
    return text[:-2] if text.endswith(".0") else text


def robot_label(robot: str) -> str:
    """A robot's folder name in OUTDIR: its name, or for a robot.toml path its folder."""
    path = Path(robot)
    if robot.endswith(".toml"):
        return path.resolve().parent.name
    if len(path.parts) > 1 or path.is_dir():
        return path.resolve().name
    return robot


def output_stem(outdir, project_stem: str, robot: str, tempo: float | None) -> Path:
    robot = robot_label(robot)
    return Path(outdir) / project_stem / robot / \
        f"{project_stem}_{robot}_x{tempo_label(tempo)}"


def find_projects(patterns) -> tuple[list[Path], list[str]]:
    """Project files named by ``patterns`` (files, folders searched for *.smproj
    recursively, or glob patterns; ``**`` recurses) in order, each once; and the
    patterns that matched nothing."""
    found: list[Path] = []
    seen: set[str] = set()
    unmatched: list[str] = []
    for pattern in patterns:
        text = str(pattern)
        path = Path(text)
        if glob.has_magic(text):
            matches = sorted(Path(m) for m in glob.glob(text, recursive=True)
                             if m.lower().endswith(PROJECT_SUFFIX) and Path(m).is_file())
        elif path.is_dir():
            matches = sorted(p for p in path.rglob(f"*{PROJECT_SUFFIX}") if p.is_file())
        else:
            # A named file is always a job (a missing one fails with a clear message);
            # a capture file becomes a new project around it.
            matches = [path]
        if not matches:
            unmatched.append(text)
        for match in matches:
            key = os.path.normcase(os.path.abspath(match))
            if key not in seen:
                seen.add(key)
                found.append(match)
    return found, unmatched


def _project_plans(project, tempos, robots, formats, rate_hz):
    """(preset name, tempos, robots, formats, rate) per plan of ``project``."""
    own_tempo = None if project.tempo_map else project.tempo
    presets = project.export_presets or [None]
    for preset in presets:
        yield (preset.name if preset else None,
               list(tempos) if tempos else (list(preset.tempos) if preset and preset.tempos
                                            else [own_tempo]),
               list(robots) if robots else (list(preset.robots) if preset and preset.robots
                                            else [project.robot]),
               list(formats) if formats else (list(preset.formats) if preset else ["csv"]),
               rate_hz if rate_hz is not None else (preset.rate_hz if preset else None))


def plan_batch(patterns, outdir, *, tempos=None, robots=None, formats=None,
               rate_hz: float | None = None, method: str | None = None,
               allow_faults: bool = False) -> tuple[list[Group], list[Job], list[Job]]:
    """The work of a batch: groups of runnable jobs, jobs that already failed (broken
    projects, patterns matching nothing, name clashes), and every job in report order
    (the projects' order, then robot, then tempo)."""
    from stylemotion import pipeline
    from stylemotion.export import parse_formats

    formats = parse_formats(formats) if formats else None
    _check_tempos(tempos)
    _check_robots(robots)
    if Path(outdir).exists() and not Path(outdir).is_dir():
        raise StylemotionError(f"-o {outdir} is a file: batch export writes into a folder")
    from stylemotion.export.csv_motion import check_rate
    check_rate(rate_hz)
    outdir = Path(outdir)
    files, unmatched = find_projects(patterns)
    # A pattern that matched nothing is reported under its own text.
    failed: list[Job] = [Job(Path(p), Path(p), error="no project file matches this pattern")
                         for p in unmatched]
    ordered: list[Job] = list(failed)
    groups: "OrderedDict[tuple, Group]" = OrderedDict()
    stems: dict[str, Path] = {}
    for file in files:
        stem_name = file.stem
        if stem_name in stems:
            failed.append(Job(file, outdir / stem_name, error=(
                f"another project ({stems[stem_name]}) has the same name and writes to "
                f"{outdir / stem_name}; rename one of them")))
            ordered.append(failed[-1])
            continue
        stems[stem_name] = file

        def broken(message, robot_list=robots, tempo_list=tempos):
            # Without the project we only know the command line's tempos and robots.
            if robot_list and tempo_list:
                return [Job(file, output_stem(outdir, stem_name, r, t), robot=r, tempo=t,
                            formats=tuple(formats or ["csv"]), error=message)
                        for r in robot_list for t in tempo_list]
            return [Job(file, outdir / stem_name, error=message)]

        try:
            project = pipeline.project_from_input(file)
        except StylemotionError as error:
            jobs = broken(str(error))
            failed += jobs
            ordered += jobs
            continue
        project_method = method or project.method
        merged: "OrderedDict[Path, tuple[Job, str | None]]" = OrderedDict()
        for preset, p_tempos, p_robots, p_formats, p_rate in _project_plans(
                project, tempos, robots, formats, rate_hz):
            for robot in p_robots:
                for tempo in p_tempos:
                    job = Job(file, output_stem(outdir, stem_name, robot, tempo), robot=robot,
                              tempo=tempo, formats=tuple(p_formats), rate_hz=p_rate,
                              method=project_method)
                    if job.stem not in merged:
                        merged[job.stem] = (job, preset)
                        continue
                    first, first_preset = merged[job.stem]
                    if first.rate_hz != job.rate_hz:
                        merged[job.stem] = (replace(first, error=(
                            f"export presets '{first_preset}' and '{preset}' write the same "
                            f"files at different rates ({first.rate_hz or 'motion'} vs "
                            f"{job.rate_hz or 'motion'} Hz); give them the same rate or "
                            "different tempos or robots")), first_preset)
                    else:
                        union = tuple(dict.fromkeys(first.formats + job.formats))
                        merged[job.stem] = (replace(first, formats=union), first_preset)
        size = _size(project.capture)
        for job, _ in merged.values():
            ordered.append(job)
            if job.error is not None:
                failed.append(job)
                continue
            key = (str(file), job.robot)
            if key not in groups:
                groups[key] = Group(project, job.robot, [], allow_faults=allow_faults)
            groups[key].jobs.append(job)
            groups[key].cost += size
    return list(groups.values()), failed, ordered


def _check_tempos(tempos) -> None:
    from stylemotion.temporal.timeline import check_tempo
    for tempo in tempos or []:
        if isinstance(tempo, bool) or not isinstance(tempo, (int, float)) or not tempo > 0:
            raise StylemotionError(f"a tempo is a positive ratio (1.2 = 20 % faster), "
                                   f"not {tempo!r}")
        check_tempo(tempo)          # before any job runs, not once per job


def _check_robots(robots) -> None:
    # as the jobs will resolve them: a built-in name in any case, a robot.toml or its folder
    from stylemotion.robot.config import resolve_robot_toml
    for robot in robots or []:
        resolve_robot_toml(robot)


def _size(path) -> float:
    try:
        return float(Path(path).stat().st_size)
    except (OSError, TypeError):
        return 1.0


# ----------------------------------------------------------------------------- up to date
def job_inputs(project, robot: str) -> list[Path]:
    """The files a job's outputs are made from."""
    from stylemotion.robot.config import resolve_robot_toml

    inputs = []
    if project.path is not None:
        inputs.append(Path(project.path))
    if project.capture is not None:
        inputs.append(Path(project.capture))
    if project.beats.audio is not None:
        inputs.append(Path(project.beats.audio))
    inputs += [Path(p) for p in project.styles.files]
    inputs.append(resolve_robot_toml(robot))
    return inputs


def is_up_to_date(job: Job, inputs, allow_faults: bool = False) -> bool:
    """True when re-running ``job`` would write the same files (see the module doc)."""
    try:
        newest_input = max(Path(p).stat().st_mtime_ns for p in inputs)
        outputs = [job.report_path] + job.outputs
        oldest_output = min(p.stat().st_mtime_ns for p in outputs)
        report = json.loads(job.report_path.read_text(encoding="utf-8"))
    except (OSError, ValueError, StylemotionError):
        return False        # an input or an output is missing, or the report is unreadable
    if oldest_output <= newest_input:
        return False
    made = report.get("batch", {}) if isinstance(report, dict) else {}
    if not made.get("exported") \
            or made.get("stylemotion_version") != stylemotion.__version__ \
            or made.get("method") != job.method or made.get("rate_hz") != job.rate_hz:
        return False
    # Exported despite faults last time, not allowed now: the safety rule decides again.
    return allow_faults or not report.get("exported_despite_faults", False)


# ----------------------------------------------------------------------------- workers
# Set in worker processes by _init_worker: where to announce finished jobs, and the
# flag the parent raises on Ctrl-C.
_EVENTS = None
_CANCEL = None


def _init_worker(events, cancel) -> None:
    global _EVENTS, _CANCEL
    # Ctrl-C reaches the whole process group; the parent alone decides, through _CANCEL.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _EVENTS, _CANCEL = events, cancel


def run_group(group: Group, on_done: Callable[[JobResult], None] | None = None,
              cancel: Callable[[], bool] | None = None) -> list[JobResult]:
    """Run a group's jobs one after the other in this process (top level, so worker
    processes and Dask can pickle it). Never raises for a job's failure."""
    if cancel is None and _CANCEL is not None:
        cancel = _CANCEL.is_set
    results = []
    # one BLAS thread: workers do not fight over cores, and the bytes are the same
    # whether the batch ran in 1, N or a cluster of workers
    with one_blas_thread():
        for job in group.jobs:
            if cancel is not None and cancel():
                result = JobResult(job, "cancelled", "cancelled before it started")
            else:
                result = run_job(group.project, job, group.allow_faults, cancel)
            results.append(result)
            if on_done is not None:
                on_done(result)
            _announce(group, job)
    return results


def _announce(group: Group, job: Job) -> None:
    """Tell the parent (worker process) or the Dask client that a job finished, so the
    progress bar moves per job."""
    if _EVENTS is not None:
        _EVENTS.put(str(job.stem))
    elif group.topic is not None and "distributed" in sys.modules:
        from distributed import get_worker
        try:
            get_worker().log_event(group.topic, str(job.stem))
        except ValueError:      # not inside a Dask worker after all
            pass


def run_job(project, job: Job, allow_faults: bool = False,
            cancel: Callable[[], bool] | None = None) -> JobResult:
    """Generate, check the safety rule, export and write the report of one job."""
    from stylemotion import pipeline
    from stylemotion.export.report import check_faults, write_report
    from stylemotion.export import export

    started = time.perf_counter()
    try:
        result = pipeline.generate(project, tempo=job.tempo, robot=job.robot,
                                   method=job.method, cancel=cancel)
        report = dict(result.report)
        report["compute_s"] = round(time.perf_counter() - started, 4)
        refusal = check_faults(report, allow_faults)
        if refusal:
            files = []
            removed = _remove_stale(job)
            if removed:
                refusal += f"; removed the older {', '.join(p.name for p in removed)}"
        else:
            files = export(result.motion, result.robot, job.stem, job.formats,
                           rate_hz=job.rate_hz)
        report["batch"] = {
            "stylemotion_version": stylemotion.__version__,
            "project": str(job.project_file),
            "inputs": [str(p) for p in job_inputs(project, job.robot)],
            "robot": job.robot, "tempo": job.tempo, "method": job.method,
            "rate_hz": job.rate_hz, "formats": list(job.formats),
            "exported": refusal is None, "files": [p.name for p in files]}
        # Last: a report newer than the motion files marks the job complete.
        write_report(report, job.report_path)
    except pipeline.Cancelled:
        return JobResult(job, "cancelled", "cancelled", seconds=time.perf_counter() - started)
    except KeyboardInterrupt:
        # The scaler's way of honouring ``cancel``; a real Ctrl-C in this process
        # (jobs=1) goes up to run_batch.
        if cancel is not None and cancel():
            return JobResult(job, "cancelled", "cancelled",
                             seconds=time.perf_counter() - started)
        raise
    except StylemotionError as error:
        return JobResult(job, "failed", str(error), seconds=time.perf_counter() - started)
    except Exception as error:      # a bug on one project must not stop the others
        return JobResult(job, "failed", f"internal error: {type(error).__name__}: {error}",
                         seconds=time.perf_counter() - started)
    seconds = time.perf_counter() - started
    if refusal:
        return JobResult(job, "failed", f"{refusal} ({job.report_path.name})", seconds=seconds)
    return JobResult(job, "ok", files=files, seconds=seconds)


def _remove_stale(job: Job) -> list[Path]:
    """A refused job's files from an earlier run (say one with allow_faults) would
    contradict its new report; OUTDIR must hold only motions the safety rule passed."""
    removed = []
    for path in job.outputs:
        try:
            path.unlink()
            removed.append(path)
        except FileNotFoundError:
            pass
    return removed


def split_groups(groups: list[Group], workers: int) -> list[Group]:
    """Biggest first (the slowest finish soonest), and when there are fewer groups than
    workers, halve the biggest until every worker has one: a second worker repeating
    the retargeting beats an idle core."""
    groups = list(groups)
    while groups and len(groups) < workers:
        groups.sort(key=lambda g: (-g.cost, -len(g.jobs)))
        big = groups[0]
        if len(big.jobs) < 2:
            break
        half = (len(big.jobs) + 1) // 2
        share = big.cost / len(big.jobs)
        groups[0:1] = [replace(big, jobs=big.jobs[:half], cost=share * half),
                       replace(big, jobs=big.jobs[half:], cost=share * (len(big.jobs) - half))]
    return sorted(groups, key=lambda g: -g.cost)


# ----------------------------------------------------------------------------- running
def run_batch(patterns, outdir, *, tempos=None, robots=None, formats=None,
              rate_hz: float | None = None, method: str | None = None,
              allow_faults: bool = False, jobs: int = 1, scheduler=None,
              progress: bool | Callable[[int, int], None] = True,
              console=None) -> BatchResult:
    """Plan, skip what is up to date, run the rest; results in plan order.

    ``scheduler``: a Dask scheduler address or a ``dask.distributed.Client``.
    ``progress``: True draws a rich progress bar (on ``console``, default stderr);
    a callable gets (done, total). Ctrl-C cancels: running jobs stop at their next
    stage, finished files stay, and KeyboardInterrupt is raised with the partial
    result in ``.args[0]``."""
    started = time.perf_counter()
    if not isinstance(jobs, int) or jobs < 1:
        raise StylemotionError(f"--jobs must be a whole number from 1, not {jobs!r}")
    if isinstance(scheduler, str):
        # Connected first, so the cluster's workers import while this process plans.
        client = connect_scheduler(scheduler)
        try:
            return run_batch(patterns, outdir, tempos=tempos, robots=robots,
                             formats=formats, rate_hz=rate_hz, method=method,
                             allow_faults=allow_faults, jobs=jobs, scheduler=client,
                             progress=progress, console=console)
        finally:
            client.close()
    groups, failed, ordered = plan_batch(patterns, outdir, tempos=tempos, robots=robots,
                                         formats=formats, rate_hz=rate_hz, method=method,
                                         allow_faults=allow_faults)
    order = {_key(job): i for i, job in enumerate(ordered)}
    results: list[JobResult] = [JobResult(job, "failed", job.error) for job in failed]
    todo: list[Group] = []
    for group in groups:
        try:
            inputs = job_inputs(group.project, group.robot)
        except StylemotionError:
            inputs = None       # unknown robot: let the job run and report it
        pending = []
        for job in group.jobs:
            if inputs is not None and is_up_to_date(job, inputs, allow_faults):
                results.append(JobResult(job, "skipped"))
            else:
                pending.append(job)
        if pending:
            todo.append(replace(group, jobs=pending,
                                cost=group.cost * len(pending) / len(group.jobs)))
    total = sum(len(g.jobs) for g in todo)
    skipped = len(results) - len(failed)
    done_results: list[JobResult] = []
    with _progress(progress, total, skipped, len(failed), console) as advance:
        try:
            if scheduler is not None:
                _run_dask(todo, scheduler, advance, done_results)
            elif jobs == 1 or total <= 1:
                for group in split_groups(todo, 1):
                    run_group(group, on_done=lambda r: (done_results.append(r), advance(1)))
            else:
                _run_processes(todo, jobs, advance, done_results)
        except KeyboardInterrupt:
            partial = _finish(results + done_results, todo, order, started, cancelled=True)
            raise KeyboardInterrupt(partial) from None
    return _finish(results + done_results, todo, order, started)


def _key(job: Job):
    # Jobs come back from worker processes as copies: identify them by what they write.
    return (str(job.project_file), str(job.stem))


def _finish(results, todo, order, started, cancelled=False) -> BatchResult:
    seen = {r.job.stem for r in results}
    if cancelled:
        # On a cluster a task already running may still finish (atomically): the next
        # run then skips it.
        results = results + [JobResult(j, "cancelled", "not finished when cancelled")
                             for g in todo for j in g.jobs if j.stem not in seen]
    results.sort(key=lambda r: order.get(_key(r.job), len(order)))
    return BatchResult(results, time.perf_counter() - started)


def _run_processes(groups, workers, advance, out: list) -> None:
    """Groups on ``workers`` local processes; finished jobs are announced through a
    queue so the bar moves per job, not per group."""
    import concurrent.futures as cf
    import queue as queue_mod

    groups = split_groups(groups, workers)
    context = _worker_context()
    events = context.Queue()
    cancel = context.Event()
    announced = 0

    def drain(timeout=0.0):
        nonlocal announced
        try:
            while True:
                events.get(timeout=timeout)
                announced += 1
                advance(1)
                timeout = 0.0
        except queue_mod.Empty:
            pass

    executor = cf.ProcessPoolExecutor(max_workers=min(workers, len(groups)),
                                      mp_context=context, initializer=_init_worker,
                                      initargs=(events, cancel))
    futures = {executor.submit(run_group, g): g for g in groups}
    try:
        pending = set(futures)
        while pending:
            done, pending = cf.wait(pending, timeout=0.2, return_when=cf.FIRST_COMPLETED)
            drain()
            for future in done:
                out += _group_results(future, futures[future])
        # The last announcements may still be in the queue's pipe: wait for them, but
        # only briefly for those of a worker that died mid-group.
        deadline = time.monotonic() + 0.2
        while announced < len(out) and time.monotonic() < deadline:
            drain(0.02)
        # Jobs whose announcement never came (a worker died mid-group) still count.
        if len(out) > announced:
            advance(len(out) - announced)
        executor.shutdown(wait=True)
    except KeyboardInterrupt:
        cancel.set()
        executor.shutdown(wait=True, cancel_futures=True)
        for future, group in futures.items():
            if future.done() and not future.cancelled():
                out += _group_results(future, group)
        raise
    finally:
        events.close()


# Imported once by the fork server; every worker forked from it starts warm instead of
# paying the imports (seconds: scipy, pinocchio, MuJoCo) again.
_PRELOAD = ["stylemotion.batch", "stylemotion.pipeline", "stylemotion.capture",
            "stylemotion.robot", "stylemotion.retarget", "stylemotion.tasks",
            "stylemotion.temporal", "stylemotion.export", "stylemotion.cli.generate"]


def start_workers_early() -> None:
    """Start the fork server now: its imports then run on the other core while this
    process imports and plans, instead of after (about 1.5 s saved on 2 cores)."""
    context = _worker_context()
    if context.get_start_method() == "forkserver":
        from multiprocessing import forkserver
        forkserver.ensure_running()


def _worker_context():
    """forkserver where the platform has it (POSIX), else spawn: never plain fork, which
    would copy this process's threads and locks (rich's refresher, BLAS pools)."""
    import multiprocessing

    if "forkserver" in multiprocessing.get_all_start_methods():
        context = multiprocessing.get_context("forkserver")
        context.set_forkserver_preload(_PRELOAD)
        return context
    return multiprocessing.get_context("spawn")


def _group_results(future, group: Group) -> list[JobResult]:
    try:
        return future.result()
    except Exception as error:      # the worker died (killed, out of memory, ...)
        return [JobResult(job, "failed", f"the worker running it was lost: "
                          f"{type(error).__name__}: {error}") for job in group.jobs]


SCHEDULER_TIMEOUT_S = 10


def connect_scheduler(address: str):
    """A Dask client on ``address`` whose workers start importing the pipeline at once
    (a cold worker spends seconds importing scipy, pinocchio and MuJoCo on its first
    job). An unreachable scheduler is a user error, said plainly."""
    try:
        from dask.distributed import Client, fire_and_forget
    except ImportError as error:    # pragma: no cover - dask[distributed] is a dependency
        raise StylemotionError("--scheduler needs dask[distributed] installed") from error
    try:
        client = Client(address, timeout=SCHEDULER_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError) as error:
        raise StylemotionError(
            f"cannot reach the Dask scheduler at '{address}' ({type(error).__name__}: "
            f"{error}); start one (`dask scheduler`, then `dask worker ADDRESS` per "
            "machine) or leave out --scheduler to run here") from None
    # One import task pinned to each worker, not awaited: the jobs queue behind it.
    for worker in client.scheduler_info().get("workers", {}):
        fire_and_forget(client.submit(_preload_modules, workers=[worker],
                                      allow_other_workers=False, pure=False))
    return client


def _preload_modules() -> None:
    import importlib
    for name in _PRELOAD:
        importlib.import_module(name)


def _run_dask(groups, scheduler, advance, out: list) -> None:
    """Groups as Dask tasks; each worker process keeps its own pipeline caches."""
    from dask.distributed import Client, as_completed

    own = not isinstance(scheduler, Client)
    client = connect_scheduler(scheduler) if own else scheduler
    topic = f"stylemotion-batch-{uuid.uuid4().hex}"
    announced: set[str] = set()
    lock = threading.Lock()

    def count(stem: str) -> None:
        with lock:
            if stem not in announced:
                announced.add(stem)
                advance(1)

    # Workers log an event per finished job; the client calls this on its own thread.
    client.subscribe_topic(topic, lambda event: count(str(event[1])))
    try:
        # One group per worker thread at a time.
        groups = split_groups(groups, max(1, sum(client.nthreads().values())))
        groups = [replace(g, topic=topic) for g in groups]
        futures = {client.submit(run_group, g, pure=False): g for g in groups}
        try:
            for future in as_completed(list(futures)):
                results = _group_results(future, futures[future])
                out += results
                for result in results:      # events can come late or not at all
                    count(str(result.job.stem))
        except KeyboardInterrupt:
            # Running tasks finish on their own (atomic files); nothing new starts.
            client.cancel(list(futures))
            raise
    finally:
        client.unsubscribe_topic(topic)
        if own:
            client.close()


@contextmanager
def _progress(progress, total, skipped, failed, console):
    """advance(n) for the run: a rich bar with counts and time left, a callback, or
    nothing."""
    if callable(progress) and progress is not True:
        count = {"done": 0}

        def advance(n):
            count["done"] += n
            progress(count["done"], total)
        yield advance
        return
    if not progress or total == 0:
        yield lambda n: None
        return
    from rich.console import Console
    from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                               TimeElapsedColumn, TimeRemainingColumn)

    note = ", ".join(t for t in (f"{skipped} up to date" if skipped else "",
                                 f"{failed} failed to plan" if failed else "") if t)
    bar = Progress(TextColumn("[bold]generating[/]" + (f" ({note})" if note else "")),
                   BarColumn(), MofNCompleteColumn(), TextColumn("jobs"),
                   TimeElapsedColumn(), TextColumn("left"), TimeRemainingColumn(),
                   console=console or Console(stderr=True), transient=False)
    with bar:
        task = bar.add_task("batch", total=total)
        yield lambda n: bar.advance(task, n)


__all__ = ["BatchResult", "Group", "Job", "JobResult", "find_projects", "is_up_to_date",
           "job_inputs", "output_stem", "plan_batch", "run_batch", "run_group", "run_job",
           "split_groups", "tempo_label"]
