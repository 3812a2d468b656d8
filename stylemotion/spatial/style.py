"""Style parameters (THESIS-NOTES §F, eq. 4.1-4.3): per task, the mean and variance of
each skill parameter over the demonstrations of one person; recognition (Gaussian
log-likelihood, diagonal) and interpolation of styles (the thesis' future work).

Angles are averaged on the circle (circular mean, variance of the wrapped deviations).
Variances are floored (VARIANCE_FLOOR by unit) wherever they divide: a parameter that
happened to vary little in a few demonstrations must not dominate a likelihood.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stylemotion.errors import StylemotionError
from stylemotion.spatial.features import wrap
from stylemotion.spatial.taskmodel import (TASK_MODELS, TaskModel, Track, segment_all,
                                           task_model)

FORMAT = "stylemotion-style"
VERSION = 1
# Standard deviations below which a variance is not trusted, by unit.
STD_FLOOR = {"arm length": 0.02, "rad": np.radians(2.0), "s": 0.03, "fraction": 0.03}


@dataclass
class TaskStyle:
    """Style parameter d = (mean, variance) of one task."""
    parameters: list[str]
    units: list[str]
    angle: np.ndarray            # bool mask of angular parameters
    mean: np.ndarray
    variance: np.ndarray
    n: int

    @property
    def floored_variance(self) -> np.ndarray:
        floor = np.array([STD_FLOOR[u] for u in self.units]) ** 2
        return np.maximum(self.variance, floor)

    def deviation(self, values: np.ndarray) -> np.ndarray:
        d = np.asarray(values, dtype=float) - self.mean
        d[self.angle] = wrap(d[self.angle])
        return d


@dataclass
class Style:
    name: str
    task_model: str
    tasks: dict[str, TaskStyle]
    demonstrations: list[str] = field(default_factory=list)
    samples: dict[str, dict[str, list[float]]] = field(default_factory=dict)
    rejected: list[dict] = field(default_factory=list)
    metadata: dict = field(default_factory=dict)

    # ------------------------------------------------------------ measures
    def log_likelihood(self, skills: dict[str, np.ndarray]) -> float:
        """Gaussian log-likelihood (diagonal, floored variances) of one demonstration's
        skill parameters, summed over the tasks."""
        total = 0.0
        for name, ts in self.tasks.items():
            if name not in skills:
                raise StylemotionError(f"the demonstration has no {name} task")
            var = ts.floored_variance
            d = ts.deviation(skills[name])
            total += -0.5 * float(np.sum(d * d / var + np.log(2 * np.pi * var)))
        return total

    def mahalanobis(self, skills: dict[str, np.ndarray], tasks=None) -> float:
        """Mahalanobis distance (diagonal, floored) of skill parameters to the mean;
        ``tasks`` limits the sum (default all); parameters may be a subset by name
        when ``skills`` values are dicts {parameter: value}."""
        total = 0.0
        for name, ts in self.tasks.items():
            if tasks is not None and name not in tasks:
                continue
            values = skills[name]
            if isinstance(values, dict):
                idx = [ts.parameters.index(p) for p in values]
                vec = ts.mean.copy()
                vec[idx] = [values[p] for p in values]
                d = ts.deviation(vec)[idx]
                var = ts.floored_variance[idx]
            else:
                d, var = ts.deviation(values), ts.floored_variance
            total += float(np.sum(d * d / var))
        return float(np.sqrt(total))

    # ------------------------------------------------------------ files
    def to_dict(self) -> dict:
        return {
            "format": FORMAT, "version": VERSION, "name": self.name,
            "task_model": self.task_model,
            "demonstrations": list(self.demonstrations),
            "rejected": list(self.rejected),
            "tasks": {name: {"parameters": ts.parameters, "units": ts.units,
                             "mean": [float(v) for v in ts.mean],
                             "variance": [float(v) for v in ts.variance], "n": ts.n}
                      for name, ts in self.tasks.items()},
            "samples": self.samples,
            "metadata": self.metadata,
        }

    def save(self, path) -> Path:
        from stylemotion.export.atomic import atomic_write
        path = Path(path)
        with atomic_write(path, "w") as handle:
            json.dump(self.to_dict(), handle, indent=1)
        return path


def _is_number(value) -> bool:
    # bool is an int to Python but never a figure in a style file
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def validate_style_document(data, path=None) -> None:
    """Refuse (StylemotionError, naming the field) a style document this code cannot
    use: every command reads styles through here, so a damaged file stops with one
    clear line instead of a traceback (or, worse, after a whole optimisation, or with
    NaN variances written into a blend)."""
    def fail(field_path: str, problem: str):
        raise StylemotionError(f"{field_path} {problem}", path=path)

    if not isinstance(data, dict):
        raise StylemotionError(f"not a Stylemotion style file: the top level is "
                               f"{_kind(data)}, not an object", path=path)
    if data.get("format") != FORMAT:
        raise StylemotionError(f"not a Stylemotion style file (format must be '{FORMAT}')",
                               path=path)
    version = data.get("version", VERSION)
    if not _is_number(version) or version != int(version) or version < 1:
        fail("version", f"must be a whole number from 1, not {version!r}")
    if version > VERSION:
        raise StylemotionError(
            f"this style was made by a newer Stylemotion (version {version}); this version "
            f"reads up to {VERSION}. Update Stylemotion to use it.", path=path)
    if "task_model" not in data:
        fail("task_model", "is missing: give ringtoss or raise-hand")
    if not isinstance(data["task_model"], str):
        fail("task_model", f"must be a task model name, not {data['task_model']!r}")
    if data["task_model"] not in TASK_MODELS:
        fail("task_model", f"is '{data['task_model']}', an unknown task model: use "
                           + " or ".join(TASK_MODELS))
    model = task_model(data["task_model"])
    for key, kind in (("name", str), ("demonstrations", list), ("rejected", list),
                      ("samples", dict), ("metadata", dict)):
        if key in data and not isinstance(data[key], kind):
            fail(key, f"must be {_KINDS[kind]}, not {_kind(data[key])}")
    if any(not isinstance(d, str) for d in data.get("demonstrations", [])):
        fail("demonstrations", "must list file names (strings)")
    tasks = data.get("tasks")
    if not isinstance(tasks, dict):
        fail("tasks", f"must be an object of tasks by name, not {_kind(tasks)}")
    expected = [t.name for t in model.tasks]
    for name in tasks:
        if name not in expected:
            fail(f"tasks.{name}", f"is not a task of the {model.name} model (its tasks are "
                                  f"{', '.join(expected)})")
    for name in expected:
        if name not in tasks:
            fail("tasks", f"has no {name} task: the {model.name} model needs "
                          f"{', '.join(expected)}")
    names, units = model.parameter_names(), model.parameter_units()
    for name in expected:
        entry, where = tasks[name], f"tasks.{name}"
        if not isinstance(entry, dict):
            fail(where, f"must be an object, not {_kind(entry)}")
        for key in ("parameters", "units", "mean", "variance", "n"):
            if key not in entry:
                fail(f"{where}.{key}", "is missing")
        for key in ("parameters", "units", "mean", "variance"):
            if not isinstance(entry[key], list):
                fail(f"{where}.{key}", f"must be a list, not {_kind(entry[key])}")
            if len(entry[key]) != len(names):
                fail(f"{where}.{key}", f"has {len(entry[key])} values, the {model.name} "
                                       f"model has {len(names)}")
        if entry["parameters"] != names:
            i = next(i for i, (a, b) in enumerate(zip(entry["parameters"], names)) if a != b)
            fail(f"{where}.parameters[{i}]", f"is {entry['parameters'][i]!r}; the "
                                             f"{model.name} model's is '{names[i]}'")
        for i, (unit, want) in enumerate(zip(entry["units"], units)):
            if unit != want:
                fail(f"{where}.units[{i}]", f"is {unit!r}; the {model.name} model measures "
                                            f"{names[i]} in '{want}'")
        for key in ("mean", "variance"):
            for i, value in enumerate(entry[key]):
                if not _is_number(value) or not np.isfinite(value):
                    fail(f"{where}.{key}[{i}]", f"({names[i]}) must be a finite number, "
                                                f"not {value!r}")
                if key == "variance" and value < 0:
                    fail(f"{where}.variance[{i}]", f"({names[i]}) is {value!r}: a variance "
                                                   "cannot be negative")
        n = entry["n"]
        if not _is_number(n) or n != int(n) or n < 1:
            fail(f"{where}.n", f"must be the number of demonstrations (a whole number from "
                               f"1), not {n!r}")


_KINDS = {str: "a string", list: "a list", dict: "an object"}


def _kind(value) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "a boolean"
    if _is_number(value):
        return f"a number ({value!r})"
    for kind, text in _KINDS.items():
        if isinstance(value, kind):
            return text
    return type(value).__name__


def style_from_dict(data: dict, path=None) -> Style:
    validate_style_document(data, path)
    model = task_model(data["task_model"])
    tasks = {}
    for t in model.tasks:
        entry = data["tasks"][t.name]
        tasks[t.name] = TaskStyle(list(entry["parameters"]), list(entry["units"]),
                                  model.angle_mask(), np.asarray(entry["mean"], float),
                                  np.asarray(entry["variance"], float), int(entry["n"]))
    return Style(name=str(data.get("name", "")), task_model=model.name, tasks=tasks,
                 demonstrations=list(data.get("demonstrations", [])),
                 samples=data.get("samples", {}), rejected=list(data.get("rejected", [])),
                 metadata=dict(data.get("metadata", {})))


def load_style(path) -> Style:
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise StylemotionError("the style file does not exist", path=path) from None
    except UnicodeDecodeError:
        raise StylemotionError("not a style file: it is not UTF-8 text (a style is the JSON "
                               "`stylemotion style extract` writes)", path=path) from None
    except (OSError, json.JSONDecodeError) as error:
        raise StylemotionError(f"cannot read the style file: {error}", path=path) from error
    style = style_from_dict(data, path)
    if not style.name:
        style.name = path.stem
    return style


# ------------------------------------------------------------------- extraction
def _stats(values: np.ndarray, angle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mean = values.mean(axis=0)
    circ = np.arctan2(np.sin(values[:, angle]).mean(axis=0), np.cos(values[:, angle]).mean(axis=0))
    mean[angle] = circ
    dev = values - mean
    dev[:, angle] = wrap(dev[:, angle])
    ddof = 1 if len(values) > 1 else 0
    return mean, (dev ** 2).sum(axis=0) / max(len(values) - ddof, 1)


def style_from_skills(model: TaskModel, name: str, skills: list[dict[str, np.ndarray]],
                      demos: list[str], rejected: list[dict] | None = None) -> Style:
    if not skills:
        raise StylemotionError(f"no demonstration fits the {model.name} task model"
                               + (": " + "; ".join(f"{r['demo']}: {r['reason']}"
                                                   for r in rejected) if rejected else ""))
    tasks = {}
    for task in model.tasks:
        values = np.array([s[task.name] for s in skills])
        mean, var = _stats(values, model.angle_mask())
        tasks[task.name] = TaskStyle(model.parameter_names(), model.parameter_units(),
                                     model.angle_mask(), mean, var, len(values))
    samples = {d: {t: [float(v) for v in s[t]] for t in s} for d, s in zip(demos, skills)}
    return Style(name=name, task_model=model.name, tasks=tasks, demonstrations=list(demos),
                 samples=samples, rejected=list(rejected or []))


def extract_style(model: TaskModel | str, tracks: list[Track], name: str = "") -> Style:
    """Phase 1: segment every demonstration, measure its skill parameters, and take
    their mean and variance per task. Demonstrations that do not fit are listed in
    ``style.rejected`` ({demo, reason})."""
    if isinstance(model, str):
        model = task_model(model)
    fitted, rejected = segment_all(model, tracks)
    return style_from_skills(model, name, [s for _, s, _ in fitted],
                             [t.name for t, _, _ in fitted], rejected)


# ------------------------------------------------------------------- recognition
def classify(skills: dict[str, np.ndarray], styles: list[Style]) -> tuple[str, dict[str, float]]:
    """The most likely style and every style's log-likelihood."""
    if not styles:
        raise StylemotionError("give at least one style to classify against")
    models = {s.task_model for s in styles}
    if len(models) > 1:
        raise StylemotionError("the styles come from different task models: "
                               + ", ".join(sorted(models)))
    names = [s.name for s in styles]
    if len(set(names)) != len(names):
        raise StylemotionError("two styles have the same name: " + ", ".join(names))
    ll = {s.name: s.log_likelihood(skills) for s in styles}
    return max(ll, key=ll.get), ll


# ------------------------------------------------------------------- interpolation
BLEND_METHODS = ("wasserstein", "mixture")


def blend(a: Style, b: Style, weight: float, method: str = "wasserstein",
          name: str = "") -> Style:
    """A style between ``a`` (weight 0) and ``b`` (weight 1).

    wasserstein (default): the 2-Wasserstein geodesic between the two diagonal
    Gaussians — mean and standard deviation both interpolate linearly, so the blend is
    as tight a style as its parents. mixture: moment matching of the mixture
    (1-w) N_a + w N_b — variance (1-w) v_a + w v_b + w (1-w) (m_a - m_b)^2, which widens
    between distinct styles (and so weakens the style term)."""
    if a.task_model != b.task_model:
        raise StylemotionError("cannot blend styles of different task models "
                               f"({a.task_model}, {b.task_model})")
    if not 0.0 <= weight <= 1.0:
        raise StylemotionError(f"the blend weight must be in [0, 1], not {weight}")
    if method not in BLEND_METHODS:
        raise StylemotionError(f"unknown blend method '{method}': use " + " or ".join(BLEND_METHODS))
    w = float(weight)
    tasks = {}
    for task, ta in a.tasks.items():
        tb = b.tasks[task]
        delta = tb.mean - ta.mean
        delta[ta.angle] = wrap(delta[ta.angle])
        mean = ta.mean + w * delta
        mean[ta.angle] = wrap(mean[ta.angle])
        if method == "wasserstein":
            var = ((1 - w) * np.sqrt(ta.variance) + w * np.sqrt(tb.variance)) ** 2
        else:
            var = (1 - w) * ta.variance + w * tb.variance + w * (1 - w) * delta ** 2
        tasks[task] = TaskStyle(ta.parameters, ta.units, ta.angle, mean, var,
                                min(ta.n, tb.n))
    return Style(name=name or f"{a.name}+{b.name}@{w:g}", task_model=a.task_model, tasks=tasks,
                 demonstrations=a.demonstrations + b.demonstrations,
                 metadata={"blend": {"a": a.name, "b": b.name, "weight": w, "method": method}})
