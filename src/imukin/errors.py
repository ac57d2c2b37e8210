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


#: a suggested name must be at least this similar (difflib ratio) to the unknown one ...
CLOSE_CUTOFF = 0.6
#: ... and within this of the best suggestion (R.Hel: R.Heel and L.Heel, not R.Temple)
CLOSE_MARGIN = 0.15


def close_names(name: str, valid, n: int = 3) -> list[str]:
    """Up to ``n`` names of ``valid`` like ``name`` (difflib ratio >= CLOSE_CUTOFF and within CLOSE_MARGIN
    of the best), best first; [] when none is: an unrelated name is no suggestion."""
    import difflib
    valid = [str(v) for v in valid]
    scored = []
    for v in valid:
        sm = difflib.SequenceMatcher(None, name, v)
        if sm.real_quick_ratio() >= CLOSE_CUTOFF and sm.quick_ratio() >= CLOSE_CUTOFF and sm.ratio() >= CLOSE_CUTOFF:
            scored.append((sm.ratio(), v))
    scored.sort(key=lambda rv: -rv[0])   # stable: equal ratios keep the file's order
    if not scored:
        return []
    best = scored[0][0]
    return [v for r, v in scored if r >= best - CLOSE_MARGIN][:n]


def names_hint(name: str, valid, what: str = "markers", owner: str = "the file", shown: int = 5) -> str:
    """The hint for an unknown ``name``: "closest: a, b", or when nothing is close, how many ``what``
    ``owner`` has and the first ``shown`` of them ("nothing close; the file has 41 markers: R.ASIS, ...")."""
    near = close_names(name, valid)
    if near:
        return "closest: " + ", ".join(near)
    valid = [str(v) for v in valid]
    if not valid:
        return f"{owner} has no {what}"
    head = ", ".join(valid[:shown]) + (" ..." if len(valid) > shown else "")
    return f"nothing close; {owner} has {len(valid)} {what}: {head}"
