"""The error types imukin raises at its public entry points.

Every error carries what a user needs to fix the input: the file (and line or
sensor when known), what is wrong, and what to do. The CLI prints ``str(err)``
as one line and exits with status 2; nothing else is shown.
"""

from __future__ import annotations

import os


class ImukinError(Exception):
    """Base class of every error imukin raises on purpose."""


class InputError(ImukinError, ValueError):
    """A data file or array given by the user is unusable as it is.

    ``InputError(msg, path=..., line=..., sensor=..., hint=...)`` renders as
    ``path:line: [sensor] msg (hint)``.
    """

    def __init__(self, message: str, *, path: str | os.PathLike | None = None,
                 line: int | None = None, sensor: str | None = None,
                 hint: str | None = None):
        self.message = message
        self.path = None if path is None else os.fspath(path)
        self.line = line
        self.sensor = sensor
        self.hint = hint
        super().__init__(self._render())

    def _render(self) -> str:
        where = ""
        if self.path is not None:
            where = self.path + (f":{self.line}" if self.line is not None else "") + ": "
        elif self.line is not None:
            where = f"line {self.line}: "
        who = f"sensor '{self.sensor}': " if self.sensor else ""
        tail = f"; {self.hint}" if self.hint else ""
        return f"{where}{who}{self.message}{tail}"


class ModelError(InputError):
    """An .osim model cannot be represented (unsupported component, bad reference)."""


class ConfigError(InputError):
    """A setup file, TOML configuration or command-line option is invalid."""
