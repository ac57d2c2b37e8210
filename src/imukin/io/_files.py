"""Atomic, non-clobbering file output shared by every writer."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from imukin.errors import InputError


def atomic_write_text(path: str | os.PathLike, text: str, *, overwrite: bool = False) -> Path:
    """Write ``text`` to ``path`` through a temporary file and a rename.

    An existing file is kept (InputError) unless ``overwrite``: earlier results
    are never replaced without being asked.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise InputError("exists already; not overwritten", path=path,
                         hint="choose another output name or pass overwrite=True (--overwrite on the CLI)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w", newline="\n") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def read_text(path: str | os.PathLike) -> str:
    """Whole text file, with one clear error for a missing or unreadable file."""
    path = Path(path)
    if not path.is_file():
        raise InputError("file not found" if not path.exists() else "not a regular file", path=path)
    try:
        return path.read_text(encoding="utf-8", errors="strict")
    except UnicodeDecodeError as exc:
        try:
            return path.read_text(encoding="latin-1")
        except Exception:  # pragma: no cover - latin-1 decodes anything
            raise InputError(f"not a text file ({exc.reason})", path=path) from None
