"""Capture import into the common configuration (THESIS-NOTES §A).

``load(path, **options)`` picks the reader by extension (.bvh, .c3d) and returns a
Capture at 120 Hz, in metres, z-up, floor at z = 0, facing +x in the first frame.
"""
from __future__ import annotations

from pathlib import Path

from stylemotion.capture.model import Capture
from stylemotion.errors import StylemotionError

__all__ = ["Capture", "load"]


def load(path, **options) -> Capture:
    path = Path(path)
    if not path.exists():
        raise StylemotionError("the capture file does not exist", path=path)
    suffix = path.suffix.lower()
    if suffix == ".bvh":
        from stylemotion.capture import bvh
        return bvh.load(path, **options)
    if suffix == ".c3d":
        from stylemotion.capture import c3d
        return c3d.load(path, **options)
    raise StylemotionError(
        f"unknown capture format '{suffix or '(none)'}': Stylemotion reads .bvh and .c3d files",
        path=path)
