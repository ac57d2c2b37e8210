"""``imukin batch STUDY -o OUT``: a whole study on Dask (the work is in :mod:`imukin.apps.batch`)."""

from __future__ import annotations

import sys
import threading
import time

__all__ = ["add_parser", "run"]


def add_parser(sub, overwrite_help: str) -> None:
    c = sub.add_parser("batch", help="every trial of a study (TOML or BIDS-motion-like folder) on Dask; resumable "
                                     "(docs/batch.md)")
    c.add_argument("study", metavar="STUDY", help="study TOML, or a folder of sub-<label>/ subjects (docs/batch.md)")
    c.add_argument("-o", "--output", required=True, metavar="OUT", help="output folder; a rerun resumes")
    c.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler, e.g. tcp://host:8786 "
                   "(default: a local cluster)")
    c.add_argument("--workers", type=_positive, metavar="N", help="local worker processes, one thread each "
                   "[count] (default: the machine's cores)")
    c.add_argument("--dashboard", action="store_true", help="start the local cluster's Dask dashboard (its "
                   "address is printed; off by default: it costs start-up time and CPU)")
    c.add_argument("--no-report", action="store_true", help="do not write each trial's report.html nor the "
                   "cohort report OUT/cohort_report.html (docs/batch.md, docs/report.md)")
    c.add_argument("--overwrite", action="store_true", help=overwrite_help + " (redoes every trial)")
    c.set_defaults(func=run)


def _positive(v: str) -> int:
    import argparse
    try:
        n = int(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{v!r} is not a whole number") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{v} must be at least 1")
    return n


class _BatchProgress:
    """Trials (and frames of the running trials) on stderr: rich bars on a terminal, else a plain line
    ``imukin batch: 3/60 jobs, running S01/walk 1,200/3,000 frames, 12.0 s`` at most every ``every_s``."""

    def __init__(self, stream=None, every_s: float = 5.0):
        self.stream = stream or sys.stderr
        self.every_s = every_s
        self.t0 = time.perf_counter()
        self.done = self.total = 0
        self.running: dict[str, tuple[str, int, int]] = {}
        self.finished: set[str] = set()
        self._lock = threading.Lock()
        self._last = 0.0
        self._bar = None

    def __enter__(self):
        if getattr(self.stream, "isatty", lambda: False)():
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
            self._bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                                 TimeElapsedColumn(), console=Console(file=self.stream), transient=True)
            self._trials = self._bar.add_task("jobs (calibrations + trials)", total=None)
            self._frames: dict[str, int] = {}
            self._bar.start()
        return self

    def __exit__(self, *exc):
        if self._bar is not None:
            self._bar.stop()
        return False

    def __call__(self, event: str, key: str, done: int, total: int) -> None:
        with self._lock:
            if event == "dashboard":
                (self._bar.console.print if self._bar is not None else
                 lambda t: print(t, file=self.stream, flush=True))(f"imukin batch: Dask dashboard at {key}")
                return
            if event == "trials":
                self.done, self.total = done, total
                self.running.pop(key, None)
                self.finished.add(key)
                if self._bar is not None:
                    self._bar.update(self._trials, completed=done, total=total)
                    if key in self._frames:
                        self._bar.remove_task(self._frames.pop(key))
            elif key not in self.finished:   # a job's last events can arrive after its result
                self.running[key] = (event, done, total)
                if self._bar is not None and event == "frames" and total and key not in self.finished:
                    if key not in self._frames:
                        self._frames[key] = self._bar.add_task(f"  {key} frames", total=total)
                    self._bar.update(self._frames[key], completed=done, total=total)
            if self._bar is None:
                self._line()

    def _line(self) -> None:
        now = time.perf_counter()
        if now - self.t0 < 1.0 or (now - self._last < self.every_s and self.done < self.total):
            return
        self._last = now
        what = f"{self.done}/{self.total} jobs"
        run = [f"{k} {d:,}/{t:,} frames" if ev == "frames" and t else f"{k} {ev}"
               for k, (ev, d, t) in list(self.running.items())[:3]]
        if run:
            what += ", running " + "; ".join(run)
        print(f"imukin batch: {what}, {now - self.t0:.1f} s", file=self.stream, flush=True)


def run(a) -> list[str]:
    from imukin.apps.batch import run_batch
    if getattr(a, "progress", None) is not None:
        a.progress.__exit__(None, None, None)   # the batch draws its own trial and frame bars
    with _BatchProgress() as prog:
        res = run_batch(a.study, a.output, scheduler=a.scheduler, workers=a.workers, overwrite=a.overwrite,
                        progress=prog, dashboard=a.dashboard,
                        report=not a.no_report)
    if res.failed:   # the others ran and were written; a script must still see that the study is not complete
        a.exit_code = 1
        print(f"imukin batch: {len(res.failed)} of {len(res.rows)} job(s) failed (listed above); exit status 1",
              file=sys.stderr)
    return res.lines
