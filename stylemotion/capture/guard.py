"""One rule for every capture reader: only the project's own error reaches the user."""
from __future__ import annotations

import contextlib

from stylemotion.errors import StylemotionError


@contextlib.contextmanager
def reader_errors(kind: str, path):
    """Turn anything a reader raises into a StylemotionError naming the file (a reader
    bug must still reach the user as words, and fuzz tests check that nothing else
    escapes)."""
    try:
        yield
    except StylemotionError:
        raise
    except MemoryError:
        raise StylemotionError(f"the {kind} file is too large to load in memory",
                               path=path) from None
    except Exception as error:
        raise StylemotionError(
            f"internal error while reading the {kind} file ({type(error).__name__}: "
            f"{error}); please report it with the file", path=path) from error
