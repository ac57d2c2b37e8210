"""Set-up of every local ``imukin batch`` worker process (a Dask worker preload: ``dask_setup(worker)``).

- **Ctrl-C is the scheduler side's business.** The local cluster's worker processes are children of the
  ``imukin batch`` process and share its process group, so a Ctrl-C in the terminal reaches them too; a
  worker interrupted in the middle of a job would die with a traceback (or leave its job half done while the
  client still talks to it). Workers ignore SIGINT; the CLI process gets the interrupt, cancels the jobs and
  closes the cluster, which stops the workers. A job stopped that way has not written its record as done, and
  its outputs are written atomically, so a rerun redoes it and skips the finished ones.
- **Warm before the first job:** imukin's pipeline modules are imported here, at worker start, so the first
  job of every worker does not pay them (the numba kernels load on first call, from the disk cache).
"""

from __future__ import annotations

import signal
import threading

__all__ = ["dask_setup", "ignore_sigint"]


def ignore_sigint() -> bool:
    """SIGINT ignored in this process (only possible from its main thread); whether it was set."""
    if threading.current_thread() is not threading.main_thread():
        return False
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    return True


# at import too: the preload is imported (in the worker's main thread) before dask_setup runs
ignore_sigint()


def dask_setup(worker) -> None:
    ignore_sigint()
    import imukin.workflow  # noqa: F401  (reads, fusion, calibration, IK: the job's imports)
