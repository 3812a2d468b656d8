"""Atomic file writes: a crash never leaves a half-written output or project."""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

from stylemotion.errors import StylemotionError


_FILE_SUFFIXES = {".csv", ".json", ".seq", ".pos", ".waist", ".zmp", ".pkl", ".npz", ".bvh",
                  ".png", ".mp4", ".smproj"}


def writable_path(path) -> Path:
    """``path`` as a Path whose folder exists (made if missing); a folder given as the
    file, or a folder that cannot be made, is a user error that says so."""
    path = Path(path)
    if path.is_dir():
        # the example keeps the suffix of a file name given for a folder (out.seq/), not
        # the tail of a dotted folder name (tmp.I3hT/)
        suffix = path.suffix if path.suffix.lower() in _FILE_SUFFIXES else ".csv"
        raise StylemotionError(f"{path} is a folder: give a file name in it, e.g. "
                               f"{path / ('motion' + suffix)}")
    blocker = next((a for a in path.parents if a.exists()), None)
    if blocker is not None and not blocker.is_dir():
        raise StylemotionError(f"cannot write {path}: {blocker} is a file, not a folder; "
                               "choose another folder")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        if not os.access(path.parent, os.W_OK):
            raise PermissionError(13, "permission denied")
    except OSError as error:
        raise StylemotionError(f"cannot write {path}: {error.strerror or error}; "
                               "choose another folder") from None
    return path


def check_outputs(outputs: dict, inputs=()) -> None:
    """StylemotionError when an output file (option -> path, or -> list of paths) is one
    of the ``inputs`` or another output: ``generate dance.bvh -o dance.bvh`` replaced the
    capture with the robot's BVH, ``--report`` equal to ``-o`` lost one of the two."""
    def key(p):
        return os.path.normcase(os.path.realpath(p))

    taken = {key(p): str(p) for p in inputs if p is not None}
    written = {}
    for option, paths in outputs.items():
        for p in ([paths] if isinstance(paths, (str, os.PathLike)) else paths or []):
            k = key(p)
            if k in taken:
                raise StylemotionError(f"{option} {p} is an input of this command: writing it "
                                       "would destroy it; give another file name")
            if k in written and written[k] != option:
                raise StylemotionError(f"{option} and {written[k]} name the same file ({p}): "
                                       "one would overwrite the other")
            written[k] = option


def check_writable(outputs: dict) -> None:
    """writable_path for every output (option -> path, or -> list of paths; None
    skipped), before a command does its work: a report that cannot be written was found
    only after the motion had been written, which then stayed behind alone."""
    for paths in outputs.values():
        for p in ([paths] if isinstance(paths, (str, os.PathLike)) else paths or []):
            writable_path(p)


@contextlib.contextmanager
def atomic_write(path, mode: str = "w", **open_kwargs):
    """Write to a temporary file in the same folder, fsync, then rename over ``path``."""
    path = writable_path(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as error:    # a read-only file system, a full disk, /proc
        raise StylemotionError(f"cannot write {path}: {error.strerror or error}; "
                               "choose another folder") from None
    # mkstemp makes the file 0600; give it the mode an ordinary open() would have.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)
    try:
        with os.fdopen(fd, mode, **open_kwargs) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
