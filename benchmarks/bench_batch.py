"""imukin batch: speed-up of 2 local Dask workers over 1, and batch's per-job overhead.

A synthetic study (``imukin.apps.batch_synth``: simulated subjects as raw Xsens exports, VQF 9D fusion,
static-pose calibration, exact IK) of ``--subjects`` x ``--trials`` walking trials plus one calibration
per subject. Each configuration runs from an empty output folder (cluster start-up included: that is
what a user waits for), ``--repeats`` times; medians are printed as a Markdown table.

The machine may be shared: beside the wall-clock speed-up the CPU-time one is printed, which load from
other processes barely moves: (CPU of the 1-worker run: the ``imukin batch`` process, scheduler included,
plus its worker) / (CPU of the 2-worker run's ``imukin batch`` process plus its busier worker), i.e. the
2-worker wall time on an idle machine when the batch process's own CPU does not overlap the workers'; and
the load average before and after each run.

Overhead: the same jobs run one after another in this process without Dask (``imukin.apps.batch.run_job``,
the workflow calls ``imukin run`` makes), against batch with 1 worker: (batch - serial) / jobs. A shell
loop of ``imukin run`` pays a process start and imports per trial on top: one ``imukin run`` of one trial
(calibration + IK) is timed as a subprocess for comparison.

    nice .venv/bin/python benchmarks/bench_batch.py            # 10 subjects x 5 trials, 3 repeats
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from imukin.apps.batch import plan_jobs  # noqa: E402
from imukin.apps.batch import load_study, run_batch, run_job  # noqa: E402
from imukin.apps.batch_synth import write_synthetic_study  # noqa: E402


def _batch(study: Path, out: Path, n: int) -> dict:
    """One ``run_batch`` with ``n`` local workers: wall [s], CPU [s] of this process and of each worker, load."""
    load0 = os.getloadavg()[0]
    stats: dict = {}
    r0 = resource.getrusage(resource.RUSAGE_SELF)
    t = time.perf_counter()
    res = run_batch(study, out, workers=n, stats=stats)
    wall = time.perf_counter() - t
    r1 = resource.getrusage(resource.RUSAGE_SELF)
    assert not res.failed, res.lines
    main_cpu = r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime
    per: dict[int, float] = {}
    for row in res.rows:   # the jobs' own CPU time (their thread's), per worker process
        per[row["worker"]] = per.get(row["worker"], 0.0) + row["cpu_s"]
    return {"wall": wall, "main_cpu": main_cpu, "worker_cpu": sorted(stats["worker_cpu_s"].values()),
            "job_cpu": sorted(per.values()), "load": (load0, os.getloadavg()[0])}


def _warm(study_dir: Path, out: Path) -> None:
    """One calibration and one trial in this process: every kernel the jobs use is in numba's disk cache."""
    (cal, trials), *_ = plan_jobs(load_study(study_dir), out)
    crow = run_job(cal)
    assert run_job(trials[0], crow)["status"] == "done"


def _serial(study_dir: Path, out: Path) -> float:
    study = load_study(study_dir)
    t = time.perf_counter()
    for cal, trials in plan_jobs(study, out):
        crow = run_job(cal)
        assert crow["status"] == "done", crow
        for j in trials:
            r = run_job(j, crow)
            assert r["status"] == "done", r
    return time.perf_counter() - t


def _run_cli(study_dir: Path, tmp: Path) -> float:
    """One `imukin run` of one trial: the calibration recording's orientations as written by batch."""
    s = load_study(study_dir).subjects[0]
    cfg = tmp / "run.toml"
    import tomllib
    st = tomllib.loads((study_dir / "study.toml").read_text())
    cal = st["calibration"]
    trial = next(iter(s.trials.values()))
    mapping = next(trial.glob("*mappings.xml"))
    cfg.write_text(f'[trial]\nmodel = "{s.model}"\nmapping = "{mapping}"\norientations = "{trial}"\n\n'
                   f'[calibration]\nbase_imu = "pelvis_imu"\nbase_heading = "{cal["base_heading"]}"\n'
                   f'sensor_to_opensim_deg = [-90, 0, 0]\nstatic_window_s = [0.0, 0.8]\nrefine_heading = false\n\n'
                   f'[fusion]\nmethod = "vqf"\n\n[output]\ndir = "{tmp / "run-out"}"\n')
    shutil.rmtree(tmp / "run-out", ignore_errors=True)
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    t = time.perf_counter()
    p = subprocess.run([sys.executable, "-m", "imukin.cli.main", "run", str(cfg)], env=env, capture_output=True,
                       text=True)
    if p.returncode:
        raise SystemExit(f"imukin run failed: {p.stderr}")
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--subjects", type=int, default=10)
    ap.add_argument("--trials", type=int, default=5)
    ap.add_argument("--walk-s", type=float, default=5.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--batch-only", action="store_true", help="skip the serial and `imukin run` timings")
    ap.add_argument("--keep", metavar="DIR", help="write the study here (and reuse it if it is there)")
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="imukin-bench-batch-"))
    study = Path(a.keep) if a.keep else tmp / "study"
    if not (study / "study.toml").exists():
        t = time.perf_counter()
        # heading refinement off: it is a per-subject cost (seconds) that would hide the per-trial scaling
        write_synthetic_study(study, a.subjects, a.trials, walk_s=a.walk_s, refine_heading=False)
        print(f"study written in {time.perf_counter() - t:.1f} s: {study}", file=sys.stderr)
    n_jobs = load_study(study).n_jobs
    _warm(study, tmp / "warm")   # compiles the numba kernels into the disk cache once (the workers load them)
    times: dict[str, list[float]] = {"serial": [], "w1": [], "w2": [], "cli": []}
    cpu: dict[str, list[float]] = {"w1": [], "w2": []}
    loads = []
    for r in range(a.repeats):
        for name, n in (("w1", 1), ("w2", 2)):
            b = _batch(study, tmp / f"out-{name}-{r}", n)
            times[name].append(b["wall"])
            # total CPU (1 worker) or the critical path in CPU time (2 workers: this process + busier worker)
            cpu[name].append(b["main_cpu"] + (sum(b["worker_cpu"]) if n == 1 else max(b["worker_cpu"])))
            loads += b["load"]
            print(f"repeat {r + 1}: {n} worker(s) {b['wall']:.1f} s wall; CPU: batch process {b['main_cpu']:.1f} s, "
                  f"worker processes {', '.join(f'{c:.1f}' for c in b['worker_cpu'])} s, of which in jobs "
                  f"{', '.join(f'{c:.1f}' for c in b['job_cpu'])} s; load {b['load'][0]:.1f} -> "
                  f"{b['load'][1]:.1f}", file=sys.stderr)
        if not a.batch_only:
            times["serial"].append(_serial(study, tmp / f"serial-{r}"))
            times["cli"].append(_run_cli(study, tmp))
            print(f"repeat {r + 1}: serial {times['serial'][-1]:.1f} s, one imukin run {times['cli'][-1]:.1f} s",
                  file=sys.stderr)
    med = {k: statistics.median(v) if v else float("nan") for k, v in times.items()}
    mcpu = {k: statistics.median(v) for k, v in cpu.items()}
    print(f"\n{time.strftime('%Y-%m-%d %H:%M')}, {platform.machine()}, {os.cpu_count()} cores, load average "
          f"{min(loads):.1f}-{max(loads):.1f} (1 min, before and after each batch run); {a.subjects} subjects x "
          f"{a.trials} trials of {a.walk_s:g} s walking (+1 calibration each) = {n_jobs} jobs; medians of "
          f"{a.repeats}\n")
    print("| run | median wall time [s] | per job [s] | wall speed-up | CPU-time speed-up |")
    print("|---|---|---|---|---|")
    print(f"| in-process, serial, no Dask (the workflow calls of `imukin run`) | {med['serial']:.1f} | "
          f"{med['serial'] / n_jobs:.2f} | | |")
    print(f"| `imukin batch --workers 1` | {med['w1']:.1f} | {med['w1'] / n_jobs:.2f} | 1 | 1 |")
    print(f"| `imukin batch --workers 2` | {med['w2']:.1f} | {med['w2'] / n_jobs:.2f} | "
          f"{med['w1'] / med['w2']:.2f}x | {mcpu['w1'] / mcpu['w2']:.2f}x |")
    print(f"| one `imukin run` process (1 trial: read, fuse, calibrate, IK) | {med['cli']:.1f} | | | |")
    print(f"\nbatch overhead per job over in-process serial: {(med['w1'] - med['serial']) / n_jobs:+.2f} s "
          f"(cluster start-up included); all wall times: {times}; CPU (1 worker: total, 2 workers: critical path): "
          f"{cpu}")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
