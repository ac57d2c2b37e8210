"""What goes to stdout and what to stderr: stdout holds only what was asked for (a summary, or the JSON
with ``--json``); warnings, progress and timing go to stderr."""

from __future__ import annotations

import sys

__all__ = ["warnings_to_stderr"]


def warnings_to_stderr(lines: list[str]) -> list[str]:
    """Print the ``warning: ...`` lines of a summary on stderr; return the others (for stdout).

    stdout holds only what was asked for (the summary, or the JSON with ``--json``), so a pipe or a log
    parser never takes a warning for a result, and a warning is never lost in a redirected stdout."""
    warn = [ln for ln in lines if ln.lstrip().startswith("warning:")]
    if warn:
        print("\n".join(ln.lstrip() for ln in warn), file=sys.stderr, flush=True)
    return [ln for ln in lines if not ln.lstrip().startswith("warning:")]
