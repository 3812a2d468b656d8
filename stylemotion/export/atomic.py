"""Atomic file writes: a crash never leaves a half-written output or project."""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

from stylemotion.errors import StylemotionError


def writable_path(path) -> Path:
    """``path`` as a Path whose folder exists (made if missing); a folder given as the
    file, or a folder that cannot be made, is a user error that says so."""
    path = Path(path)
    if path.is_dir():
        raise StylemotionError(f"{path} is a folder: give a file name in it, e.g. "
                               f"{path / ('motion' + (path.suffix or '.csv'))}")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        if not os.access(path.parent, os.W_OK):
            raise PermissionError(13, "permission denied")
    except OSError as error:
        raise StylemotionError(f"cannot write {path}: {error.strerror or error}; "
                               "choose another folder") from None
    return path


@contextlib.contextmanager
def atomic_write(path, mode: str = "w", **open_kwargs):
    """Write to a temporary file in the same folder, fsync, then rename over ``path``."""
    path = writable_path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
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
