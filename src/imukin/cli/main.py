"""The ``imukin`` command line. Every command ends with a short summary; errors are one line."""

from __future__ import annotations

import argparse
import re
import signal
import sys
import threading
import time
import warnings
from pathlib import Path

from imukin.errors import ImukinError

__all__ = ["main", "build_parser", "is_progress_line"]

# One set of speed figures (docs/benchmarks.md, benchmarks/bench_ik.py on the OpenSense example; README the same)
SPEEDUP_EXACT = "~150x"
SPEEDUP_REPLICA = "about half"


def _console(stderr: bool = False):
    from rich.console import Console
    return Console(stderr=stderr, highlight=False, soft_wrap=True)


class _Progress:
    """Progress of a long command on stderr, as a ``progress(done, total)`` callback with a ``phase(text)`` method.

    On a terminal: a rich bar (transient), shown at once with the current phase. Otherwise (logs, pipes): plain
    lines ``imukin CMD: <phase or done/total>, <elapsed> s``, the first after ``first_s`` and then at most every
    ``every_s`` seconds, also while nothing reports (loading, numba compiling on first use). stdout is never
    touched, so ``--json`` output stays pure.
    """

    def __init__(self, label: str, unit: str = "", every_s: float = 5.0, first_s: float = 1.0, stream=None):
        self.label, self.unit, self.every_s, self.first_s = label, unit, every_s, first_s
        self.stream = stream if stream is not None else sys.stderr
        self.text, self.done, self.total = "loading imukin's modules", None, None
        self.t0 = time.perf_counter()
        self._last = None
        self._bar = None
        self._stop = None
        self._lock = threading.Lock()

    def __enter__(self):
        self.t0 = time.perf_counter()
        tty = getattr(self.stream, "isatty", lambda: False)()
        if tty:
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn
            self._bar = Progress(TextColumn("{task.description}"), BarColumn(), TextColumn("{task.fields[count]}"),
                                 TimeElapsedColumn(), console=_console(stderr=True), transient=True)
            self._task = self._bar.add_task(self.label, total=None, count="")
            self._bar.start()
        else:
            self._stop = threading.Event()
            threading.Thread(target=self._beat, daemon=True).start()
        return self

    def __exit__(self, *exc):
        if self._bar is not None:
            self._bar.stop()
        if self._stop is not None:
            self._stop.set()
        return False

    def phase(self, text: str) -> None:
        """Name what is happening now (``reading O.sto``, ``compiling the IK kernels``)."""
        self.text, self.done, self.total = text, None, None
        if self._bar is not None:
            self._bar.update(self._task, description=f"{self.label}: {text}", total=None, completed=0, count="")
        else:
            self._line(gap_s=1.0)

    def __call__(self, done: int, total: int) -> None:
        self.done, self.total = done, total
        if self._bar is not None:
            self._bar.update(self._task, completed=done, total=total, count=f"{done:,}/{total:,} {self.unit}")
        else:
            self._line(gap_s=0.0 if done >= total else self.every_s)

    def _beat(self):
        if not self._stop.wait(self.first_s):
            self._line(gap_s=0.0)
            while not self._stop.wait(self.every_s / 2):
                self._line(gap_s=self.every_s)

    def _line(self, gap_s: float) -> None:
        """One plain line, once the command has run ``first_s`` and ``gap_s`` after the last line."""
        now = time.perf_counter()
        with self._lock:
            if now - self.t0 < self.first_s or (self._last is not None and now - self._last < gap_s):
                return
            self._last = now
            what = self.text or "working"
            if self.done is not None and self.total:
                what = (f"{self.done:,}/{self.total:,} {self.unit} ({100 * self.done / self.total:.0f}%)"
                        if self.done < self.total else f"{self.total:,} {self.unit} done")
            print(f"imukin {self.label}: {what}, {now - self.t0:.1f} s", file=self.stream, flush=True)


_PROGRESS_LINE = re.compile(r"^imukin [a-z][\w -]*: .*, \d+\.\d s$")


def is_progress_line(line: str) -> bool:
    """True for a line :class:`_Progress` writes (``imukin CMD: what, 1.2 s``), so logs and tests can drop them."""
    return bool(_PROGRESS_LINE.match(line.strip()))


def _show_warning(message, category, filename, lineno, file=None, line=None):
    print(f"warning: {message}", file=sys.stderr)


def _floats3(v):
    return tuple(float(x) for x in v) if v is not None else None


_CHUNK_DEFAULT = 20_000  # frames (200 s at 100 Hz); the same as imukin.io.storage.CHUNK_FRAMES


def _chunk(v: str) -> int:
    try:
        n = int(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{v!r} is not a whole number of frames") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"{v} must be at least 1 frame")
    return n


def cmd_convert(a):
    from imukin.workflow import convert_trial, mapping_kind
    kind = mapping_kind(a.mapping)
    if a.data_dir and a.data_file:
        raise ImukinError("give --data-dir (Xsens) or --data-file (APDM), not both")
    if kind == "apdm" and a.data_dir:
        raise ImukinError(f"{a.mapping} is an APDMDataReaderSettings mapping: give the APDM .csv with --data-file")
    if kind == "xsens" and a.data_file:
        raise ImukinError(f"{a.mapping} is an XsensDataReaderSettings mapping: give the folder with --data-dir")
    return convert_trial(a.mapping, a.output, data=a.data_file or a.data_dir, rate_hz=a.rate, overwrite=a.overwrite)


def cmd_os_calibrate(a):
    from imukin.workflow import opensense_calibrate
    out = opensense_calibrate(a.setup, a.output, horizontal_heading=a.horizontal_heading, overwrite=a.overwrite)
    return out.lines + [f"calibrated model -> {out.output}"]


def cmd_os_ik(a):
    from imukin.workflow import opensense_ik
    out = opensense_ik(a.setup, a.model, a.results_dir, overwrite=a.overwrite, progress=a.progress, solver=a.solver,
                       chunk_frames=a.chunk_frames)
    return out.lines + [f"joint angles -> {out.mot_path}"] + (
        [f"orientation errors -> {out.errors_path}"] if out.errors_path else ["orientation errors not written "
                                                                            "(<report_errors>false)"])


def cmd_inspect(a):
    if Path(a.file).suffix.lower() == ".osim":
        from imukin.model import describe_model, load_osim
        rep = describe_model(load_osim(a.file))
        if a.json:
            import json
            return [json.dumps(rep.to_dict())]
        return rep.lines()
    from imukin.io import inspect_file
    rep = inspect_file(a.file, rate_hz=a.rate)
    if a.json:
        import dataclasses
        import json
        return [json.dumps(dataclasses.asdict(rep), default=str)]
    return rep.lines()


def cmd_calibrate(a):
    from imukin.workflow import native_calibrate
    out = native_calibrate(a.model, a.orientations, a.output, base_imu=a.base_imu, base_heading=a.base_heading,
                           sensor_to_opensim_deg=_floats3(a.sensor_to_opensim) or (0.0, 0.0, 0.0),
                           static_window_s=a.static_window, heading="opensense" if a.opensense_heading else "horizontal",
                           refine=not a.no_refine_heading, overwrite=a.overwrite, rate_hz=a.rate,
                           per_sensor_heading=a.per_sensor_heading, refine_mountings_mode=a.refine,
                           refine_window_s=a.refine_window, raw_path=a.raw)
    lines = list(out.lines)
    if out.refinement is not None:
        lines += out.refinement.report_lines()
    return lines + [f"calibrated model -> {out.output}"]


def cmd_ik(a):
    if a.markers:  # marker IK (imukin.cli.opensim)
        from imukin.cli.opensim import cmd_ik_markers
        return cmd_ik_markers(a)
    if not a.orientations:
        raise ImukinError("give --orientations (IMU IK) or --markers (marker IK)")
    if a.json or a.tasks:
        raise ImukinError(f"{'--json' if a.json else '--tasks'} is for marker IK (--markers)")
    from imukin.workflow import native_ik
    out = native_ik(a.model, a.orientations, a.output, sensor_to_opensim_deg=_floats3(a.sensor_to_opensim),
                    time_s=a.time, overwrite=a.overwrite, progress=a.progress, rate_hz=a.rate, method=a.method,
                    chunk_frames=a.chunk_frames)
    return out.lines + [f"joint angles -> {out.mot_path}"] + (
        [f"orientation errors -> {out.errors_path}"] if out.errors_path else ["orientation errors not written "
                                                                            "(<report_errors>false)"])


def cmd_run(a):
    from imukin.config import run_config
    return run_config(a.config, overwrite=a.overwrite, report=not a.no_report)


def cmd_demo(a):
    from imukin.apps.demo import run_demo
    return run_demo(a.output, seed=a.seed, report=not a.no_report)


def _params(items):
    out = {}
    for it in items or []:
        if "=" not in it:
            raise ImukinError(f"--param {it!r}: expected NAME=VALUE")
        k, v = it.split("=", 1)
        try:
            out[k] = float(v) if v.lower() not in ("true", "false") else v.lower() == "true"
        except ValueError:
            out[k] = v
    return out


def cmd_fuse(a):
    from imukin.workflow import fuse_file
    out = fuse_file(a.input, a.output, method=a.method, params=_params(a.param), rate_hz=a.rate,
                    cutoff_hz=a.cutoff, use_mag=not a.no_mag, overwrite=a.overwrite, progress=a.progress,
                    chunk_frames=a.chunk_frames)
    return out.lines + [f"orientations -> {out.output}"]


def cmd_bench_estimators(a):
    from imukin.apps.estimator_bench import run_bench
    return run_bench(a.output, n=a.n, seed=a.seed, as_json=a.json, multi_joint=not a.no_multi_joint)


def cmd_bench_robot(a):
    from imukin.apps.robot_bench import CONDITIONS, RobotBenchSettings, run_robot_bench
    from imukin.simulate.robot import robot_protocol
    st = RobotBenchSettings(cycles=a.cycles, fusion=a.fusion, use_mag=not a.no_mag, seed=a.seed, noise=a.noise)
    conditions = CONDITIONS if a.magnetic == "both" else (("disturbed",) if a.magnetic == "on" else ("undisturbed",))
    trials = robot_protocol()
    if a.quick:
        trials = [t for t in trials if t.range_deg in (30.0, 90.0) and t.speed_pct in (5.0, 25.0)]
    return run_robot_bench(a.output, st, conditions=conditions, trials=trials, multi_joint=not a.no_multi_joint,
                           as_json=a.json, progress=a.progress)


def cmd_validate(a):
    from imukin.cli.validate import run_validate
    return run_validate(a)


def cmd_bench_dual_imu(a):
    from imukin.cli.validate import run_dual_imu
    return run_dual_imu(a)


def cmd_bench_openaxes(a):
    from imukin.apps.openaxes import run_openaxes
    return run_openaxes(a.folder, a.output, as_json=a.json, overwrite=a.overwrite, plots=not a.no_plots,
                        progress=a.progress)


def cmd_bench_chain(a):
    from imukin.apps.chain import run_chain
    return run_chain(a.folder, a.output, as_json=a.json, overwrite=a.overwrite, plots=not a.no_plots,
                     progress=a.progress)


def cmd_simulate(a):
    from imukin.simulate.cli_simulate import run_simulate
    from imukin.simulate.imu import SimulationSettings
    out = run_simulate(a.model, a.motion, a.imus, a.output, noise=a.noise, seed=a.seed, rate_hz=a.rate,
                       formats=a.formats, overwrite=a.overwrite,
                       settings=SimulationSettings(gyro_sampling=a.gyro_sampling))
    return out.lines


def cmd_predict(a):
    from imukin.cli.predict import run
    return run(a)


_OUT = "output file (written atomically; an existing one needs --overwrite)"
_OVERWRITE = "replace existing outputs"
_RATE = "sampling rate [Hz] when the file states none (default: the file's own rate)"
_SEED = "random seed [integer] (default: %(default)s)"
_JSON = "print the results as JSON on stdout (summary and progress go to stderr)"


class _Parser(argparse.ArgumentParser):
    """argparse with the project's one-line errors (``imukin: error: ...``, exit 2) instead of a usage block."""

    def error(self, message: str):
        sys.stderr.write(f"imukin: error: {self.prog}: {message}; see '{self.prog} --help'\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    from imukin.cli import opensim as _opensim_cli
    """The argument tree. Every option's help names what it takes, its unit in [brackets] and its default."""
    p = _Parser(prog="imukin", description="IMU recordings to joint angles (OpenSense-compatible).")
    from imukin import __version__
    p.add_argument("--version", action="version", version=f"imukin {__version__}")
    sub = p.add_subparsers(dest="command", required=True)

    os_ = sub.add_parser("opensense", help="drop-in replacements of OpenSense's tools (same setup files)")
    oss = os_.add_subparsers(dest="tool", required=True)
    c = oss.add_parser("convert", help="Xsens export + XsensDataReaderSettings XML, or APDM CSV + "
                                       "APDMDataReaderSettings XML -> orientations .sto")
    c.add_argument("mapping", metavar="MAPPING_XML",
                   help="OpenSense reader settings (XsensDataReaderSettings or APDMDataReaderSettings)")
    c.add_argument("--data-dir", metavar="DIR", help="Xsens: folder of the .txt files (default: the mapping's "
                   "<data_folder>, else the mapping file's folder)")
    c.add_argument("--data-file", metavar="CSV", help="APDM: the .csv export (required for an APDM mapping; "
                   "no default)")
    c.add_argument("-o", "--output", required=True, metavar="STO", help="orientations .sto; " + _OUT)
    c.add_argument("--rate", type=float, metavar="HZ",
                   help="sampling rate [Hz] (default: the files' '// Update Rate' or 'Sample Rate:' line; a given "
                        "rate wins)")
    c.add_argument("--overwrite", action="store_true", help=_OVERWRITE)
    c.set_defaults(func=cmd_convert)
    c = oss.add_parser("calibrate", help="IMUPlacer setup -> calibrated .osim")
    c.add_argument("setup", metavar="SETUP_XML", help="OpenSense's IMUPlacer setup file")
    c.add_argument("-o", "--output", metavar="OSIM",
                   help="calibrated model (default: the setup's <output_model_file>, else <model>_calibrated.osim)")
    c.add_argument("--horizontal-heading", action="store_true",
                   help="heading from the horizontal projection of the base IMU axis (correct when it is tilted; "
                        "default: OpenSense's 3-D angle)")
    c.add_argument("--overwrite", action="store_true", help=_OVERWRITE)
    c.set_defaults(func=cmd_os_calibrate)
    c = oss.add_parser("ik", help="IMUInverseKinematicsTool setup -> .mot and _orientationErrors.sto")
    c.add_argument("setup", metavar="SETUP_XML", help="OpenSense's IMUInverseKinematicsTool setup file")
    c.add_argument("--model", metavar="OSIM", help="calibrated model (default: the setup's <model_file>)")
    c.add_argument("--results-dir", metavar="DIR", help="output folder (default: the setup's <results_directory>)")
    c.add_argument("--solver", choices=("exact", "opensense"), default="exact",
                   help="exact: the exact minimum of OpenSense's cost, at or below OpenSense's cost on every frame, "
                        f"{SPEEDUP_EXACT} OpenSense's speed; opensense: OpenSense's own per-frame IPOPT solve, "
                        f"its answers frame by frame, {SPEEDUP_REPLICA} its speed (default: %(default)s)")
    c.add_argument("--chunk-frames", type=_chunk, default=_CHUNK_DEFAULT, metavar="N",
                   help="with --solver exact, a .sto longer than N rows is read, solved and written N frames at a time; memory grows with N, not with the trial (default: %(default)s)")
    c.add_argument("--overwrite", action="store_true", help=_OVERWRITE)
    c.set_defaults(func=cmd_os_ik, progress_unit="frames")

    _opensim_cli.register(sub)

    c = sub.add_parser("inspect", help="what a reader finds in a file: sensors, rate, channels, rows, NaNs, gaps; "
                                       "for a marker file: markers, units, frames, missing and longest gap per marker; "
                                       "for an .osim model: bodies, coordinates and ranges, IMU frames, couplers")
    c.add_argument("file", metavar="FILE", help="any IMU file or folder imukin reads, a marker file (.trc, .c3d), "
                                               "or an OpenSim .osim model")
    c.add_argument("--rate", type=float, metavar="HZ", help=_RATE)
    c.add_argument("--json", action="store_true", help="print the report as JSON only (model ranges in deg / m; "
                   "default: text)")
    c.set_defaults(func=cmd_inspect)

    c = sub.add_parser("fuse", help="raw acc/gyr/(mag) -> orientations .sto (sensor fusion)")
    c.add_argument("input", metavar="RAW", help="Xsens .txt/folder, APDM or Delsys .csv, imukin CSV")
    c.add_argument("-o", "--output", required=True, metavar="STO", help="orientations .sto; " + _OUT)
    c.add_argument("--method", default="vqf",
                   choices=["vqf", "vqf-offline", "imukin", "imukin-offline", "madgwick", "mahony", "ekf",
                            "complementary", "strapdown"], help="fusion filter (docs/fusion.md; default: %(default)s)")
    c.add_argument("--param", action="append", metavar="NAME=VALUE",
                   help="filter parameter in the filter's own unit (its *Params field, e.g. tau_acc_s=3); "
                        "repeatable (default: the filter's defaults)")
    c.add_argument("--cutoff", type=float, metavar="HZ",
                   help="zero-phase low-pass of the raw signals first [Hz] (default: none)")
    c.add_argument("--no-mag", action="store_true", help="6D: ignore the magnetometer (default: use it when present)")
    c.add_argument("--rate", type=float, metavar="HZ", help=_RATE)
    c.add_argument("--chunk-frames", type=_chunk, default=_CHUNK_DEFAULT, metavar="N",
                   help="with an online method, an APDM or imukin CSV recording longer than N rows is read, fused and written N frames at a time; memory grows with N, not with the trial (default: %(default)s)")
    c.add_argument("--overwrite", action="store_true", help=_OVERWRITE)
    c.set_defaults(func=cmd_fuse, progress_unit="sensors")

    c = sub.add_parser("calibrate", help="static-pose calibration with correct (horizontal, refined) heading")
    c.add_argument("--model", required=True, metavar="OSIM", help="the model to calibrate")
    c.add_argument("--orientations", required=True, metavar="FILE", help="orientations (.sto or any IMU file)")
    c.add_argument("--base-imu", metavar="NAME", help="IMU whose heading aligns the model (e.g. pelvis_imu; "
                   "default: no heading correction)")
    c.add_argument("--base-heading", default="z", choices=["x", "-x", "y", "-y", "z", "-z"],
                   help="axis of the base IMU that points forward (default: %(default)s)")
    c.add_argument("--sensor-to-opensim", nargs=3, type=float, metavar=("RX", "RY", "RZ"),
                   help="rotation of the data into OpenSim's frame, space-fixed X-Y-Z [deg] (default: 0 0 0)")
    c.add_argument("--static-window", nargs=2, type=float, metavar=("T0", "T1"),
                   help="time span of the static pose [s] (default: the first sample, as OpenSense)")
    c.add_argument("--no-refine-heading", action="store_true",
                   help="skip refining the heading on the movement (default: refine when there is movement)")
    c.add_argument("--opensense-heading", action="store_true",
                   help="OpenSense's 3-D heading angle (default: the horizontal projection)")
    c.add_argument("--per-sensor-heading", action="store_true",
                   help="6D data: find each sensor's own heading offset from the movement (docs/fusion.md)")
    c.add_argument("--raw", metavar="FILE",
                   help="with --per-sensor-heading: the raw recording the orientations were fused from (gyroscopes "
                        "and accelerometers, same rows): headings across 3-DOF joints from the joint-centre "
                        "accelerations (docs/calibration.md); default: none (headings from the IK cost only)")
    c.add_argument("--refine", choices=["movement", "none"],
                   help="after the static pose, refine every sensor's mounting on the movement (what the joints "
                        "with fewer than 3 DOF reveal; docs/calibration.md) or not (default: movement)")
    c.add_argument("--refine-window", nargs=2, type=float, metavar=("T0", "T1"),
                   help="time span of the movement the refinement uses [s] (default: after the static window)")
    c.add_argument("--rate", type=float, metavar="HZ", help=_RATE)
    c.add_argument("-o", "--output", required=True, metavar="OSIM", help="calibrated model; " + _OUT)
    c.add_argument("--overwrite", action="store_true", help=_OVERWRITE)
    c.set_defaults(func=cmd_calibrate)

    c = sub.add_parser("ik", help="orientation IK on a calibrated model (or marker IK with --markers)")
    c.add_argument("--model", required=True, metavar="OSIM", help="model calibrated by imukin calibrate")
    c.add_argument("--orientations", metavar="FILE",
                   help="orientations (.sto or any IMU file); required unless --markers (default: none)")
    _opensim_cli.add_ik_marker_options(c)
    c.add_argument("--sensor-to-opensim", nargs=3, type=float, metavar=("RX", "RY", "RZ"),
                   help="rotation of the data into OpenSim's frame, space-fixed X-Y-Z [deg] (default: the "
                        "calibration record's, else 0 0 0)")
    c.add_argument("--time", nargs=2, type=float, metavar=("T0", "T1"),
                   help="time range to solve [s] (default: the whole trial)")
    c.add_argument("--method", default="exact", choices=["exact", "opensense", "euler", "riemannian", "generalized"],
                   help="exact: full-body solver; opensense: OpenSense's own IPOPT solve; others: the thesis's "
                        "estimators on segment pairs (default: %(default)s)")
    c.add_argument("--rate", type=float, metavar="HZ", help=_RATE)
    c.add_argument("--chunk-frames", type=_chunk, default=_CHUNK_DEFAULT, metavar="N",
                   help="with --method exact, a .sto longer than N rows is read, solved and written N frames at a time; memory grows with N, not with the trial (default: %(default)s)")
    c.add_argument("-o", "--output", required=True, metavar="MOT", help="joint angles .mot (and "
                   "<name>_orientationErrors.sto beside it); " + _OUT)
    c.add_argument("--overwrite", action="store_true", help=_OVERWRITE)
    c.set_defaults(func=cmd_ik, progress_unit="frames")

    c = sub.add_parser("run", help="the whole pipeline from one TOML file (docs/config.md)")
    c.add_argument("config", metavar="TOML", help="pipeline configuration (docs/config.md)")
    c.add_argument("--overwrite", action="store_true", help=_OVERWRITE)
    c.add_argument("--no-report", action="store_true", help="do not write <output dir>/report.html (docs/report.md)")
    c.set_defaults(func=cmd_run)

    b = sub.add_parser("bench", help="benchmarks shipped with imukin")
    bs = b.add_subparsers(dest="bench", required=True)
    c = bs.add_parser("estimators", help="thesis Tables 3.5 / 3.6 / 3.11 and Fig 3.7 for the four estimators")
    c.add_argument("-o", "--output", default="imukin-bench-estimators", metavar="DIR",
                   help="output folder (default: %(default)s)")
    c.add_argument("-n", type=int, default=2000, metavar="N", help="targets per set [count] (default: %(default)s)")
    c.add_argument("--seed", type=int, default=0, metavar="N", help=_SEED)
    c.add_argument("--json", action="store_true", help=_JSON)
    c.add_argument("--no-multi-joint", action="store_true", help="skip the multi-joint table (default: include it)")
    c.set_defaults(func=cmd_bench_estimators)
    c = bs.add_parser("robot", help="thesis Tables 3.7-3.11 and Figs 3.8-3.9: the simulated TM5-900 robot trials")
    c.add_argument("-o", "--output", default="imukin-bench-robot", metavar="DIR",
                   help="output folder (default: %(default)s)")
    c.add_argument("--magnetic", default="both", choices=["off", "on", "both"],
                   help="the simulator's magnetic-disturbance model: off, on, or both runs (default: %(default)s)")
    c.add_argument("--fusion", default="vqf", metavar="METHOD",
                   help="fusion method, as imukin fuse --method (default: %(default)s)")
    c.add_argument("--no-mag", action="store_true", help="6D fusion (no magnetometer; default: 9D)")
    c.add_argument("--noise", default="mems-industrial", metavar="PRESET",
                   help="sensor noise preset of the simulator: none, mems-consumer, mems-industrial "
                        "(default: %(default)s)")
    c.add_argument("--cycles", type=int, default=2, metavar="N",
                   help="back-and-forth cycles per sweep [count] (default: %(default)s)")
    c.add_argument("--seed", type=int, default=0, metavar="N", help=_SEED)
    c.add_argument("--quick", action="store_true", help="only ranges +-30/+-90 deg at 5/25 %% speed (12 trials)")
    c.add_argument("--no-multi-joint", action="store_true", help="skip the multi-joint table (default: include it)")
    c.add_argument("--json", action="store_true", help=_JSON)
    c.set_defaults(func=cmd_bench_robot, progress_unit="trials")
    from imukin.cli.validate import add_dual_imu, add_validate
    c = bs.add_parser("dual-imu", help="the dual-IMU mechanical joints (1/2/3 DOF): IMU joint angles against "
                                        "Vicon, through imukin validate's tables")
    add_dual_imu(c)
    c.set_defaults(func=cmd_bench_dual_imu)
    c = bs.add_parser("chain", help="the real 5-segment chain of the RING data: IMU relative orientations and "
                                     "joint angles against the optical markers")
    c.add_argument("folder", metavar="DIR", help="the chain data folder (trial folders with omc.csv, imu_rigid.csv, "
                                                 "imu_nonrigid.csv), or one trial folder")
    c.add_argument("-o", "--output", required=True, metavar="OUT", help="output folder")
    c.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    c.add_argument("--json", action="store_true", help=_JSON)
    c.add_argument("--no-plots", action="store_true", help="skip the overlay and Bland–Altman PNGs")
    c.set_defaults(func=cmd_bench_chain, progress_unit="trials")

    c = bs.add_parser("openaxes", help="the real UR5 robot arm of the OpenAXES dataset: hinge angle from two IMUs "
                                       "against the encoders, per scenario (docs/validation.md)")
    c.add_argument("folder", metavar="DIR", help="folder laid out like the dataset: groundtruth/robot-<scenario>/*.csv, "
                                                 "synced_imu/<scenario>/*_adx.csv")
    c.add_argument("-o", "--output", required=True, metavar="OUT", help="output folder")
    c.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    c.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    c.add_argument("--json", action="store_true", help=_JSON)
    c.set_defaults(func=cmd_bench_openaxes, progress_unit="scenarios")

    c = sub.add_parser("validate", help="joint angles against a reference (.mot/.sto/.csv): lag, offset, RMSE, "
                                        "bias, r, R², Bland–Altman; tables and plots")
    add_validate(c)
    c.set_defaults(func=cmd_validate)

    c = sub.add_parser("demo", help="simulate a subject and run the whole pipeline on it")
    c.add_argument("-o", "--output", default="imukin-demo", metavar="DIR", help="output folder (default: %(default)s)")
    c.add_argument("--seed", type=int, default=1, metavar="N", help=_SEED)
    c.add_argument("--no-report", action="store_true", help="do not write report.html (docs/report.md)")
    c.set_defaults(func=cmd_demo)
    c = sub.add_parser("simulate", help="virtual IMU signals (orientation, gyr, acc, mag) of a model moving as a .mot")
    c.add_argument("--model", required=True, metavar="OSIM",
                   help=".osim file, or 'builtin' (imukin's lower-limb model)")
    c.add_argument("--motion", required=True, metavar="MOT",
                   help=".mot joint angles, or 'walking' / 'trial' (built-in gait)")
    c.add_argument("--imus", metavar="LIST",
                   help="bodies (or IMU frames) to simulate, comma-separated (default: every *_imu frame)")
    c.add_argument("-o", "--output", required=True, metavar="DIR", help="output folder")
    c.add_argument("--noise", default="none", metavar="PRESET",
                   help="sensor error preset: none, mems-consumer, mems-industrial (default: %(default)s)")
    c.add_argument("--seed", type=int, default=0, metavar="N", help=_SEED)
    c.add_argument("--rate", type=float, metavar="HZ", help="sensor sampling rate [Hz] (default: the motion's)")
    c.add_argument("--formats", default="sto", metavar="LIST",
                   help="comma-separated: sto, xsens, apdm (default: %(default)s)")
    c.add_argument("--gyro-sampling", default="instantaneous", choices=["instantaneous", "interval-mean"],
                   help="instantaneous (as OpenSim's IMUDataReporter) or interval-mean (an integrating gyro; "
                        "default: %(default)s)")
    c.add_argument("--overwrite", action="store_true", help=_OVERWRITE)
    c.set_defaults(func=cmd_simulate)

    from imukin.cli.batch import add_parser as add_batch_parser
    add_batch_parser(sub, _OVERWRITE)
    from imukin.cli.markers import add_parser as add_markers_parser
    add_markers_parser(sub, _OVERWRITE, _JSON)
    from imukin.cli.live import add_parser as add_live_parser
    add_live_parser(sub, _OVERWRITE, _JSON)
    from imukin.cli.report import add_parser as add_report_parser
    add_report_parser(sub, _OVERWRITE)

    pr = sub.add_parser("predict", help="motion-intention prediction (thesis ch. 4): train, evaluate, protocols")
    prs = pr.add_subparsers(dest="predict_cmd", required=True)
    _pj = ("hip_flexion_r", "knee_angle_r", "ankle_angle_r", "hip_flexion_l", "knee_angle_l", "ankle_angle_l")
    c = prs.add_parser("train", help=".mot joint angles -> a saved predictor (TorchScript + metadata)")
    c.add_argument("--angles", nargs="+", required=True, metavar="MOT", help="IMU-derived joint angles (.mot)")
    c.add_argument("--truth", nargs="+", metavar="MOT", help="true angles, one per --angles file (targets; "
                   "default: the future values of --angles)")
    c.add_argument("--orientations", nargs="+", metavar="STO", help="IMU orientations, one per --angles file "
                   "(lstm-raw; default: none)")
    c.add_argument("--joints", nargs="+", default=["knee_angle_r"], metavar="COORD",
                   help="coordinates to predict (default: %(default)s)")
    c.add_argument("--input-joints", nargs="+", metavar="COORD", help="MSK models' input angles (default: --joints)")
    c.add_argument("--horizon-ms", nargs="+", type=float, default=[100.0], metavar="MS",
                   help="prediction horizons [ms] (default: %(default)s)")
    c.add_argument("--model", default="lstm-msk", choices=["lstm-msk", "ann-msk", "lstm-raw"],
                   help="predictor (default: %(default)s)")
    c.add_argument("-o", "--output", required=True, metavar="MODEL_DIR", help="folder of the saved predictor")
    c.add_argument("--rate", type=float, metavar="HZ",
                   help="decimate to this rate [Hz] first (default: the files' rate)")
    _train_options(c)
    c.add_argument("--json", action="store_true", help=_JSON)
    c.add_argument("--overwrite", action="store_true", help=_OVERWRITE)
    c = prs.add_parser("evaluate", help="RMSE, R² and lag of a saved predictor and of every baseline")
    c.add_argument("model_dir", metavar="MODEL_DIR", help="a folder written by imukin predict train")
    c.add_argument("--angles", nargs="+", required=True, metavar="MOT", help="IMU-derived joint angles (.mot)")
    c.add_argument("--truth", nargs="+", metavar="MOT",
                   help="true angles, one per --angles file (default: the future values of --angles)")
    c.add_argument("--orientations", nargs="+", metavar="STO",
                   help="IMU orientations, one per --angles file (lstm-raw; default: none)")
    c.add_argument("--json", action="store_true", help=_JSON)
    c = prs.add_parser("protocol", help="thesis | kfold | loso on six simulated subjects (or --angles trials)")
    c.add_argument("name", choices=["thesis", "kfold", "loso"], help="the protocol")
    c.add_argument("-o", "--output", metavar="DIR", help="output folder (default: imukin-predict-<protocol>)")
    c.add_argument("--models", nargs="+", default=["lstm-msk", "ann-msk", "lstm-raw"],
                   choices=["lstm-msk", "ann-msk", "lstm-raw"], help="predictors to compare (default: %(default)s)")
    c.add_argument("--joints", nargs="+", default=list(_pj), metavar="COORD",
                   help="coordinates to predict (default: %(default)s)")
    c.add_argument("--horizons-ms", nargs="+", type=float, default=[50.0, 100.0, 200.0], metavar="MS",
                   help="prediction horizons [ms] (default: %(default)s)")
    c.add_argument("--rate", type=float, default=20.0, metavar="HZ",
                   help="decimate the 100 Hz data to this rate [Hz] (default: %(default)s)")
    _train_options(c)
    c.add_argument("--max-train-s", type=float, metavar="S", help="time limit of one training [s] (default: none)")
    c.add_argument("--subjects", type=int, default=6, metavar="N",
                   help="simulated subjects [count] (default: %(default)s)")
    c.add_argument("--walking-trials", type=int, default=10, metavar="N",
                   help="walking trials per subject [count] (default: %(default)s)")
    c.add_argument("--sts-trials", type=int, default=4, metavar="N",
                   help="sit-to-stand trials per subject [count] (default: %(default)s)")
    c.add_argument("--trial-s", type=float, default=12.0, metavar="S",
                   help="walking trial length [s] (default: %(default)s)")
    c.add_argument("--activity", choices=["walking", "sit_to_stand", "all"],
                   help="trials used (default: walking for thesis, all for kfold / loso)")
    c.add_argument("--k", type=int, default=5, metavar="N",
                   help="kfold folds [count]; 0: leave-one-trial-out (default: %(default)s)")
    c.add_argument("--angles", nargs="+", metavar="MOT",
                   help="use these trials (one subject) instead of simulation (default: simulate)")
    c.add_argument("--truth", nargs="+", metavar="MOT",
                   help="true angles, one per --angles file (default: the future values of --angles)")
    c.add_argument("--orientations", nargs="+", metavar="STO",
                   help="IMU orientations, one per --angles file (lstm-raw; default: none)")
    c.add_argument("--cache", action="store_true", help="keep the simulated data in the user cache folder")
    c.add_argument("--quick", action="store_true", help="tiny settings (a smoke test in seconds)")
    c.add_argument("--json", action="store_true", help=_JSON)
    c.add_argument("--overwrite", action="store_true", help=_OVERWRITE)
    pr.set_defaults(func=cmd_predict)
    return p


def _train_options(c) -> None:
    """Training options shared by predict train and predict protocol (thesis Table 4.1 defaults)."""
    c.add_argument("--window-ms", type=float, default=500.0, metavar="MS",
                   help="input window [ms] (default: %(default)s)")
    c.add_argument("--hidden", type=int, default=200, metavar="N",
                   help="hidden units [count] (thesis Table 4.1; default: %(default)s)")
    c.add_argument("--lr", type=float, default=0.005, metavar="RATE",
                   help="Adam learning rate [1/step] (thesis Table 4.1; default: %(default)s)")
    c.add_argument("--max-epochs", type=int, default=1000, metavar="N",
                   help="training epochs at most [epochs] (thesis Table 4.1; default: %(default)s)")
    c.add_argument("--patience", type=int, default=20, metavar="N",
                   help="early-stopping patience [epochs] (default: %(default)s)")
    if c.prog.endswith("train"):
        c.add_argument("--val-fraction", type=float, default=0.15, metavar="F",
                       help="tail of each trial held out for early stopping [fraction 0-1] (default: %(default)s)")
    c.add_argument("--seed", type=int, default=0, metavar="N", help=_SEED)
    c.add_argument("--threads", type=int, default=1, metavar="N",
                   help="torch CPU threads [count] (default: %(default)s)")


class Interrupted(KeyboardInterrupt):
    """SIGTERM (or SIGINT) turned into the KeyboardInterrupt path: writers remove their temporary files."""

    def __init__(self, signum: int):
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


def _raise_interrupted(signum, frame):
    raise Interrupted(signum)


def _interrupted_lines(signum: int, log) -> list[str]:
    """What an interrupted command finished: the outputs written (complete) and those not written."""
    name = signal.Signals(signum).name
    lines = [f"imukin: interrupted ({name})"]
    planned = {p.resolve() for p in log.planned}
    written = [p for p in dict.fromkeys(log.written) if not planned or p.resolve() in planned]  # not bookkeeping
    if written:
        lines.append("written (complete): " + ", ".join(str(p) for p in written))
    missing = log.not_written()
    if missing:
        lines.append("not written (earlier files, if any, unchanged): " + ", ".join(str(p) for p in missing))
    if not written:
        lines.append("no output was written; no partial or temporary file is left")
    lines += log.hints
    return lines


def _negative_axis_values(argv: list[str]) -> list[str]:
    """``--base-heading -z`` as ``--base-heading=-z``: argparse takes a value starting with ``-`` for an option."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        if argv[i] == "--base-heading" and i + 1 < len(argv) and argv[i + 1] in ("-x", "-y", "-z"):
            out.append(f"--base-heading={argv[i + 1]}")
            i += 2
            continue
        out.append(argv[i])
        i += 1
    return out


def main(argv=None) -> int:
    from imukin.io.files import track_outputs
    prev_term = signal.getsignal(signal.SIGTERM)
    on_main = threading.current_thread() is threading.main_thread()
    if on_main:  # SIGTERM (kill, a job scheduler) takes the same path as Ctrl-C
        signal.signal(signal.SIGTERM, _raise_interrupted)
    try:
        with track_outputs() as log:
            try:
                args = build_parser().parse_args(_negative_axis_values(sys.argv[1:] if argv is None else list(argv)))
                warnings.showwarning = _show_warning
                label = " ".join(x for x in (args.command, getattr(args, "tool", None), getattr(args, "bench", None),
                                             getattr(args, "predict_cmd", None), getattr(args, "markers_cmd", None)) if x)
                t0 = time.perf_counter()
                with _Progress(label, getattr(args, "progress_unit", "")) as args.progress:
                    lines = args.func(args)
                as_json = bool(getattr(args, "json", False))
                con = _console()
                if not as_json:   # every command's warnings on stderr; stdout holds only the summary
                    from imukin.cli.streams import warnings_to_stderr
                    lines = warnings_to_stderr(list(lines or []))
                for line in lines or []:
                    if as_json:
                        print(line, flush=True)  # the JSON as is
                    else:
                        con.print(line, markup=False)
                # timing is progress: on stderr, so stdout holds only the requested output (with --json only JSON)
                _console(stderr=True).print(f"done in {time.perf_counter() - t0:.2f} s", markup=False)
                return int(getattr(args, "exit_code", 0))   # 1: finished, but part of the work failed (batch)
            except ImukinError as exc:
                print(f"imukin: error: {exc}", file=sys.stderr)
                return 2
            except KeyboardInterrupt as exc:
                signum = exc.signum if isinstance(exc, Interrupted) else signal.SIGINT
                if on_main:  # a second Ctrl-C must not turn the report into a traceback
                    prev_int = signal.signal(signal.SIGINT, signal.SIG_IGN)
                    signal.signal(signal.SIGTERM, signal.SIG_IGN)
                try:
                    print("\n".join(_interrupted_lines(signum, log)), file=sys.stderr)
                finally:
                    if on_main:
                        signal.signal(signal.SIGINT, prev_int)
                return 128 + int(signum)
    finally:
        if on_main:
            signal.signal(signal.SIGTERM, prev_term)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
