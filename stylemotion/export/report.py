"""Reports beside the motion files, and the safety rule that decides whether a motion
may be exported at all (shared by `generate`, `batch`, `live` and the app)."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from stylemotion.export.atomic import atomic_write


def check_faults(report: dict, allow_faults: bool) -> str | None:
    """Record the faults the inspector could not fix in ``report`` (``faults_remaining``,
    ``exported_despite_faults``) and return why the motion must not be exported, or
    None when it may be. Overriding needs ``allow_faults``, and the report says so."""
    remaining = [f for f in report.get("faults", []) if not f.get("fixed", False)]
    report["faults_remaining"] = len(remaining)
    report["exported_despite_faults"] = bool(remaining) and bool(allow_faults)
    if remaining and not allow_faults:
        kinds = sorted({f.get("kind", "?") for f in remaining})
        return (f"refusing to export: {len(remaining)} fault(s) remain "
                f"({', '.join(kinds)}); see the report, or pass --allow-faults")
    return None


def write_report(report: dict, path) -> Path:
    """The report as indented JSON, written atomically (numpy values made plain)."""
    path = Path(path)
    with atomic_write(path, "w", encoding="utf-8") as handle:
        json.dump(report, handle, indent=2, default=_jsonable)
        handle.write("\n")
    return path


def _jsonable(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")
