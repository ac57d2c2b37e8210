"""``imukin report RESULTS -o report.html``: the HTML report of one trial (docs/report.md).

The parser lives here and is registered by :mod:`imukin.cli.main` (:func:`add_parser`); the report itself is
:mod:`imukin.report`.
"""

from __future__ import annotations

import sys
from pathlib import Path

from imukin.errors import ConfigError

__all__ = ["add_parser", "run"]


def add_parser(sub, overwrite_help: str) -> None:
    c = sub.add_parser("report", help="one self-contained HTML report of a trial (IMU or optical): joint angles, "
                                      "gait cycles, IK errors, calibration or scaling, validation, the model in 3-D")
    c.add_argument("results", nargs="?", metavar="RESULTS",
                   help="an `imukin run`, `imukin demo` or `imukin opensim pipeline` output folder (its "
                        "imukin-run.json names the files), or an `imukin batch` trial folder OUT/SUBJECT/TRIAL "
                        "(or give --model and --motion)")
    c.add_argument("-o", "--output", required=True, metavar="HTML", help="report file (.html; written atomically)")
    c.add_argument("--model", metavar="OSIM", help="the (calibrated) model the IK ran on (default: from RESULTS)")
    c.add_argument("--motion", metavar="MOT", help="joint angles .mot (default: from RESULTS)")
    c.add_argument("--errors", metavar="STO", help="the IK's <name>_orientationErrors.sto (default: from RESULTS, "
                                                   "or beside --motion)")
    c.add_argument("--reference", metavar="FILE", help="reference joint angles (.mot/.sto/.csv): adds the "
                                                       "validation tables and Bland–Altman plots (default: none)")
    c.add_argument("--validation", metavar="JSON", help="an `imukin validate` comparison.json: the same comparison "
                                                        "(its reference, sync, offset, coordinates) shown as tables "
                                                        "and Bland–Altman plots (default: a comparison.json of the "
                                                        "motion in RESULTS or a subfolder)")
    c.add_argument("--chain", choices=["auto", "imu", "markers"], default="auto",
                   help="which trial of RESULTS: the IMU chain's, or the optical chain's ([markers], `imukin opensim "
                        "pipeline`) (default: %(default)s: the IMU one when both ran)")
    c.add_argument("--marker-errors", metavar="STO", help="marker IK errors (.sto: `imukin ik --markers`'s "
                                                          "<name>_marker_errors.sto, OpenSim's _ik_marker_errors.sto) "
                                                          "(default: the one beside --motion, if any)")
    c.add_argument("--title", metavar="TEXT", help="page title (default: from the motion's name)")
    c.add_argument("--overwrite", action="store_true", help=overwrite_help)
    c.set_defaults(func=run)


def run(a) -> list[str]:
    from imukin.report import ReportInputs, find_results, write_report

    out = Path(a.output)
    if out.suffix.lower() not in (".html", ".htm"):
        raise ConfigError(f"-o {a.output}: the report is an .html file")
    if a.model and a.motion:
        inp = ReportInputs(model=Path(a.model), motion=Path(a.motion))
    elif a.results is not None:
        inp = find_results(a.results, chain=a.chain, motion=a.motion, model=a.model)
        if a.model:
            inp.model = Path(a.model)
        if a.motion:
            inp.motion, inp.errors = Path(a.motion), None
    else:
        raise ConfigError("give an `imukin run` output folder (RESULTS), or both --model and --motion")
    if a.errors:
        inp.errors = Path(a.errors)
    elif inp.errors is None:
        beside = inp.motion.with_name(inp.motion.stem + "_orientationErrors.sto")
        inp.errors = beside if beside.is_file() else None
    if a.reference and a.validation:
        raise ConfigError("give --reference or --validation, not both (--validation names its reference)")
    inp.reference = Path(a.reference) if a.reference else None
    if a.validation:
        inp.validation = Path(a.validation)
    elif a.reference:
        inp.validation = None
    if a.marker_errors:
        inp.marker_errors = Path(a.marker_errors)
    else:   # a marker run: <stem>_marker_errors.sto (imukin ik --markers), _ik_marker_errors.sto (OpenSim)
        found = [p for p in (inp.motion.with_name(inp.motion.stem + "_marker_errors.sto"),
                             inp.motion.with_name(inp.motion.stem + "_ik_marker_errors.sto")) if p.is_file()]
        inp.marker_errors = found[0] if found else None
    inp.title = a.title or inp.title
    inp.command = ["imukin"] + sys.argv[1:] if sys.argv and "report" in sys.argv else ["imukin", "report"]
    return write_report(inp, out, overwrite=a.overwrite).lines
