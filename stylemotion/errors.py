"""The one exception type for errors a user can cause (bad file, impossible setting).

The CLI prints ``str(error)`` and exits with status 2; the app shows it in a dialog
and keeps the open document intact. The message must say what to do, in words.
"""
from __future__ import annotations


class StylemotionError(Exception):
    """A problem the user can act on. ``path``/``where`` locate it when known."""

    def __init__(self, message: str, *, path: str | None = None, where: str | None = None):
        self.message = message
        self.path = str(path) if path is not None else None
        self.where = where
        super().__init__(self._compose())

    def _compose(self) -> str:
        prefix = ""
        if self.path:
            prefix = f"{self.path}"
            if self.where:
                prefix += f" ({self.where})"
            prefix += ": "
        elif self.where:
            prefix = f"{self.where}: "
        return prefix + self.message


class Cancelled(Exception):
    """Long work stopped because its caller asked (a progress callback returned False,
    or the cancel flag was set). Not an error: nothing is written."""
