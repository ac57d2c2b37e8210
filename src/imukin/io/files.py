"""Atomic, non-clobbering file output shared by every writer, and delimited-text helpers for the readers.

Public helpers (used across packages): :func:`atomic_write_text` for text and :func:`atomic_write` for any
output produced by a function that writes to a path (figures, ``.npz``, TorchScript) write one file
(temporary file beside it, then a rename; the umask's mode); :func:`check_outputs` refuses a command's whole output list before the
first is written; :func:`output_group` makes several outputs appear together; :func:`track_outputs`
records what was planned and finished (the CLI's message when interrupted).
"""

from __future__ import annotations

import contextvars
import hashlib
import os
import signal
import tempfile
import threading
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from imukin.errors import InputError


def atomic_write_text(path: str | os.PathLike, text: str, *, overwrite: bool = False) -> Path:
    """Write ``text`` to ``path`` through a temporary file and a rename (see :func:`atomic_write`).

    An existing file is kept (InputError) unless ``overwrite``: earlier results
    are never replaced without being asked.
    """
    def write(tmp: Path) -> None:
        with open(tmp, "w", newline="\n") as fh:
            fh.write(text)

    return atomic_write(path, write, overwrite=overwrite)


def atomic_write(path: str | os.PathLike, write, *, overwrite: bool = False, suffix: str | None = None) -> Path:
    """Produce ``path`` by calling ``write(tmp_path)`` on a temporary file beside it, then renaming it.

    ``write`` writes the whole output to the path it is given (e.g. ``fig.savefig``,
    ``np.savez_compressed``, ``torch.jit.save``). ``suffix`` is the temporary file's
    suffix (default: ``path``'s own, so writers that pick a format by extension keep it).
    An existing ``path`` is kept (InputError) unless ``overwrite``; on any error or
    interruption (KeyboardInterrupt, SIGTERM through the CLI) the temporary file is
    removed and ``path`` is untouched. The file gets the mode a plain ``open`` would
    give it (``0o666`` less the umask), not the temporary file's private ``0o600``.
    Inside :func:`output_group` the rename waits for the end of the group.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise InputError("exists already; not overwritten", path=path,
                         hint="choose another output name or pass overwrite=True (--overwrite on the CLI)")
    path.parent.mkdir(parents=True, exist_ok=True)  # mode 0o777 less the umask
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=(path.suffix if suffix is None else suffix) or ".tmp",
                               dir=path.parent)
    os.close(fd)
    try:
        write(Path(tmp))
        publish_temporary(tmp, path)
    except BaseException:
        _unlink_quietly(tmp)
        raise
    return path


def publish_temporary(tmp: str | os.PathLike, path: Path) -> None:
    """The last step of every atomic write: give the finished temporary file ``tmp`` the umask's mode and
    rename it onto ``path`` (or, inside :func:`output_group`, stage the rename for the group's end)."""
    os.chmod(tmp, 0o666 & ~current_umask())
    groups = _GROUPS.get()
    if groups:
        groups[-1].append((str(tmp), path))
        return
    os.replace(tmp, path)
    _record_written(path)


def current_umask() -> int:
    """The process's umask (read without changing it where the OS allows)."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)  # no /proc: the classic set-and-restore
    os.umask(mask)
    return mask


def _unlink_quietly(tmp) -> None:
    try:
        os.unlink(tmp)
    except FileNotFoundError:
        pass


# --- which outputs a command plans and has finished (for the CLI's refusal and interruption messages) ---

@dataclass
class OutputLog:
    """Outputs a command announced (``planned``, by :func:`check_outputs`) and finished (``written``)."""

    planned: list[Path] = field(default_factory=list)
    written: list[Path] = field(default_factory=list)
    hints: list[str] = field(default_factory=list)  # what to do after an interruption (e.g. rerun to resume)

    def not_written(self) -> list[Path]:
        done = {p.resolve() for p in self.written}
        return [p for p in dict.fromkeys(self.planned) if p.resolve() not in done]


_LOGS: list[OutputLog] = []
# the open output_group()s of this thread / task (a ContextVar: another thread's writes are never staged here)
_GROUPS: contextvars.ContextVar[tuple[list[tuple[str, Path]], ...]] = contextvars.ContextVar("imukin_output_groups",
                                                                                             default=())


def _record_written(path: Path) -> None:
    for log in _LOGS:
        log.written.append(path)


@contextmanager
def track_outputs():
    """Collect, in an :class:`OutputLog`, every output planned and atomically written inside the block."""
    log = OutputLog()
    _LOGS.append(log)
    try:
        yield log
    finally:
        _LOGS.remove(log)


def add_interruption_hint(text: str) -> None:
    """A line the CLI prints if the command is interrupted (e.g. how to resume)."""
    for log in _LOGS:
        if text not in log.hints:
            log.hints.append(text)


def check_outputs(paths, *, overwrite: bool = False, hint: str | None = None) -> list[Path]:
    """Refuse before anything is written: one InputError naming every one of ``paths`` that exists.

    Commands writing several files call this with the full list first, so a clash with any
    output (say the ``_orientationErrors.sto``) is found before the first (the ``.mot``) is written.
    """
    paths = [Path(p) for p in paths]
    for log in _LOGS:
        log.planned.extend(paths)
    if overwrite:
        return paths
    clash = [p for p in paths if p.exists()]
    if clash:
        shown = ", ".join(str(p) for p in clash[1:4]) + (", ..." if len(clash) > 4 else "")
        more = f" (and {len(clash) - 1} more: {shown})" if len(clash) > 1 else ""
        raise InputError(f"exists already{more}; not overwritten, nothing was written", path=clash[0],
                         hint=hint or "pass --overwrite to replace, or choose another output (-o)")
    return paths


@contextmanager
def output_group():
    """Outputs written inside the block appear together at its end, or (on any error or interruption) none.

    Each file is written to its temporary file as usual; the renames happen at the end with
    SIGINT and SIGTERM held back, so an interruption cannot leave a mix of new and previous
    files (say a new ``.mot`` beside the previous orientation errors). Code in the block must not
    read back what it wrote.
    """
    staged: list[tuple[str, Path]] = []
    token = _GROUPS.set(_GROUPS.get() + (staged,))
    try:
        yield
    except BaseException:
        for tmp, _ in staged:
            _unlink_quietly(tmp)
        raise
    finally:
        _GROUPS.reset(token)
    blocked = _block_signals()
    try:
        for tmp, path in staged:
            os.replace(tmp, path)
            _record_written(path)
    except BaseException:
        for tmp, _ in staged:
            if os.path.exists(tmp):
                _unlink_quietly(tmp)
        raise
    finally:
        _unblock_signals(blocked)


def _block_signals():
    if not hasattr(signal, "pthread_sigmask") or threading.current_thread() is not threading.main_thread():
        return None
    return signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})


def _unblock_signals(old) -> None:
    if old is not None:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def is_file(path: str | os.PathLike) -> bool:
    """``Path.is_file`` that answers False for a path the OS cannot even look up (a name too long)."""
    try:
        return Path(path).is_file()
    except OSError:
        return False


_BOMS = ((b"\xef\xbb\xbf", "utf-8"), (b"\xff\xfe\x00\x00", "utf-32-le"), (b"\x00\x00\xfe\xff", "utf-32-be"),
         (b"\xff\xfe", "utf-16-le"), (b"\xfe\xff", "utf-16-be"))


def read_text(path: str | os.PathLike) -> str:
    """Whole text file, with one clear error for a missing, unreadable or binary file.

    A byte-order mark selects UTF-8/16/32 (Windows tools save "Unicode" text as
    UTF-16); without one the text is UTF-8, else latin-1. NUL bytes without a
    byte-order mark are refused (a binary file, or UTF-16 without its mark).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("file not found" if not path.exists() else "not a regular file", path=path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot be read ({exc.strerror})", path=path) from None
    for bom, enc in _BOMS:
        if data.startswith(bom):
            try:
                return data[len(bom):].decode(enc)
            except UnicodeDecodeError as exc:
                raise InputError(f"not valid {enc.upper()} text, though it starts with that byte-order mark "
                                 f"(byte {exc.start + len(bom)})", path=path,
                                 hint="save the file again as UTF-8 text") from None
    if b"\x00" in data:
        k = data.index(b"\x00")
        raise InputError("holds NUL bytes: a binary file, or UTF-16/32 text without a byte-order mark", path=path,
                         line=data.count(b"\n", 0, k) + 1, hint="save the file as UTF-8 text")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        return data.decode("latin-1")


# --- delimited numeric text, shared by the IMU readers -------------------------------------------

def detect_delimiter(label_line: str) -> str | None:
    """The delimiter of a label row: tab, ';' or ',' (in that preference), else None for whitespace."""
    for d in ("\t", ";", ","):
        if d in label_line:
            return d
    return None


def split_cells(line: str, delim: str | None) -> list[str]:
    return line.split(delim) if delim is not None else line.split()


def split_rows(lines: list[str], start: int, delim: str | None, ncol: int, path, *,
               skip_prefix: str | None = None, what: str = "the label row",
               hint: str | None = None, single_space: bool = False) -> tuple[list[list[str]], list[int]]:
    """Data rows ``lines[start:]`` (blank lines skipped) split into ``ncol`` cells each.

    Returns (rows, 1-based line numbers). A row with another cell count is an
    InputError naming its line (a truncated row, or another delimiter).
    ``single_space`` (with ``delim`` None): when the rows do not split into
    ``ncol`` cells on runs of whitespace but all do on each single space, the
    delimiter is one space and a run of n+1 spaces holds n empty cells (MT
    Manager 2022 exports; OpenSim reads them so).
    """
    rows: list[list[str]] = []
    linenos: list[int] = []
    for j in range(start, len(lines)):
        raw = lines[j]
        if not raw.strip() or (skip_prefix is not None and raw.lstrip().startswith(skip_prefix)):
            continue
        rows.append(split_cells(raw, delim))
        linenos.append(j + 1)
    lens = np.fromiter((len(r) for r in rows), dtype=np.int64, count=len(rows))
    bad = np.flatnonzero(lens != ncol)
    name = {"\t": "tab", ";": "';'", ",": "','", None: "whitespace"}[delim]
    if bad.size and delim is None and single_space:
        spaced = [lines[j - 1].split(" ") for j in linenos]
        lens1 = np.fromiter((len(r) for r in spaced), dtype=np.int64, count=len(spaced))
        bad1 = np.flatnonzero(lens1 != ncol)
        if not bad1.size:
            return spaced, linenos
        if bad1.size < bad.size:  # report against the delimiter most rows follow
            lens, bad, name = lens1, bad1, "single-space"
    if bad.size:
        k = int(bad[0])
        more = f" ({bad.size} such rows)" if bad.size > 1 else ""
        raise InputError(f"row has {lens[k]} {name}-separated cells, {what} has {ncol}{more}", path=path,
                         line=linenos[k],
                         hint=hint or ("the file may be truncated or mix delimiters; fix or remove the row"))
    return rows, linenos


_NAN_TEXT = ("nan", "-nan", "+nan", "nan(ind)", "-nan(ind)")


def parse_columns(rows: list[list[str]], linenos: list[int], cols: list[int], labels: list[str],
                  path) -> tuple[np.ndarray, np.ndarray]:
    """Numbers of columns ``cols`` of split ``rows`` -> (values (N, len(cols)) float, missing (N, len(cols)) bool).

    Blank cells and NaN text give NaN (``missing`` True); any other text (and
    inf) is an InputError naming the file, line and column.
    """
    n, k = len(rows), len(cols)
    if n == 0 or k == 0:
        return np.empty((n, k)), np.zeros((n, k), dtype=bool)
    flat = [r[c] or "nan" for r in rows for c in cols]
    try:  # fast path: every cell is a plain number, 'nan' or empty
        vals = np.fromiter(map(float, flat), dtype=float, count=n * k).reshape(n, k)
        ok = not np.isinf(vals).any()
    except ValueError:
        ok = False
    if not ok:
        vals = np.empty(n * k)
        for m, cell in enumerate(flat):
            s = cell.strip()
            if s == "" or s.lower() in _NAN_TEXT:
                vals[m] = np.nan
                continue
            try:
                v = float(s)
            except ValueError:
                v = np.inf
            if np.isinf(v):
                i, j = divmod(m, k)
                raise InputError(f"column '{labels[cols[j]]}': '{s}' is not a number", path=path,
                                 line=linenos[i],
                                 hint="numeric cells must hold a number, be blank or 'NaN'")
            vals[m] = v
        vals = vals.reshape(n, k)
    return vals, np.isnan(vals)


def table_columns(lines: list[str], start: int, delim: str, ncol: int, labels: list[str], path, *,
                  skip_prefix: str | None = None, what: str = "the label row", hint: str | None = None):
    """The data rows ``lines[start:]`` of a delimited table -> (columns, line numbers): ``columns(cols)``
    gives (values, missing) as :func:`parse_columns` does; the line numbers are 1-based, blank lines
    (and ``skip_prefix`` lines) skipped.

    A block of plain numbers is parsed at once (numpy's C parser; memory O(values), not O(cells) Python
    strings); anything else takes :func:`split_rows` / :func:`parse_columns`, whose errors name the line.
    """
    from imukin.io.bulk import parse_block
    block = lines[start:]
    plain = None
    if delim == "," and not (skip_prefix and any(ln.lstrip().startswith(skip_prefix) for ln in block)):
        plain = parse_block(block, ncol, 1, ",")
        if plain is not None and np.isinf(plain).any():
            plain = None  # parse_columns refuses inf, with the line
    if plain is not None:
        linenos = [j + 1 for j, ln in enumerate(block, start) if ln.strip()]

        def columns(cols):
            v = plain[:, cols]
            return v, np.isnan(v)
        return columns, linenos
    rows, linenos = split_rows(lines, start, delim, ncol, path, skip_prefix=skip_prefix, what=what, hint=hint)
    return (lambda cols: parse_columns(rows, linenos, cols, labels, path)), linenos


class AtomicTextWriter:
    """Text written to a temporary file beside ``path``, renamed onto ``path`` when the ``with``
    block ends without an error (on an error or interrupt the temporary file is removed and an
    existing ``path`` is untouched). An existing ``path`` is refused unless ``overwrite``.

    For outputs too long to hold as one string: ``with AtomicTextWriter(p) as w: w.write(chunk)``.
    The file gets the permissions the user's umask gives a new file.
    """

    def __init__(self, path: str | os.PathLike, *, overwrite: bool = False):
        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise InputError("exists already; not overwritten", path=self.path,
                             hint="choose another output name or pass overwrite=True (--overwrite on the CLI)")
        self._fh = None
        self._tmp = None

    def __enter__(self) -> "AtomicTextWriter":
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, self._tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp", dir=self.path.parent)
        self._fh = os.fdopen(fd, "w", newline="\n", encoding="utf-8")
        return self

    def write(self, text: str) -> None:
        self._fh.write(text)

    def __exit__(self, exc_type, exc, tb) -> bool:
        try:
            self._fh.close()
            if exc_type is None:
                publish_temporary(self._tmp, self.path)  # the umask's mode; staged inside output_group()
                return False
        except BaseException:
            _unlink_if_there(self._tmp)
            raise
        _unlink_if_there(self._tmp)
        return False


def _unlink_if_there(tmp) -> None:
    if os.path.exists(tmp):
        os.unlink(tmp)


def file_digest(path: Path) -> str:
    """SHA-256 of a file, or of a folder's regular files (names and contents, not recursive: a reader's folder)."""
    h = hashlib.sha256()
    files = [path] if path.is_file() else sorted(
        f for f in path.iterdir() if f.is_file() and not f.name.startswith("."))
    for f in files:
        if path.is_dir():
            h.update(f.name.encode() + b"\0")
        with open(f, "rb") as fh:
            while chunk := fh.read(1 << 20):
                h.update(chunk)
        h.update(b"\0")
    return h.hexdigest()
