"""Robot motion files, one writer (and reader) per format.

Format names used everywhere (CLI, batch, app): see ``FORMATS``.
"""
from __future__ import annotations

from stylemotion.export.csv_motion import read_csv, write_csv

__all__ = ["read_csv", "write_csv"]
