"""``imukin opensim scale SETUP.xml``: OpenSim's ScaleTool (:func:`imukin.calibration.scale.run_scale_setup`).

The parser lives in :mod:`imukin.cli.main`; :func:`run` takes its namespace and returns the lines to print
(with ``--json`` one line of JSON, nothing else on stdout; warnings go to stderr).
"""

from __future__ import annotations

import json

__all__ = ["run", "add_arguments"]


def add_arguments(c) -> None:
    """The options of ``imukin opensim scale``."""
    c.add_argument("setup", metavar="SETUP_XML", help="OpenSim ScaleTool setup file (GenericModelMaker, "
                   "ModelScaler, MarkerPlacer); relative paths resolve against its folder, as in OpenSim")
    c.add_argument("-o", "--output", metavar="OSIM", help="the final model (default: the MarkerPlacer's "
                   "<output_model_file>, or the ModelScaler's when no markers are placed); the setup's other "
                   "outputs are written as it names them, or into --results-dir")
    c.add_argument("--results-dir", metavar="DIR", help="folder for every output the setup names, each under its "
                   "own file name (default: where the setup names them, relative to the setup file as in OpenSim)")
    c.add_argument("--solver", choices=("opensim", "exact"), default="opensim",
                   help="MarkerPlacer's static pose: opensim: OpenSim's own solve, stopping where OpenSim 4.6 stops "
                        "(accuracy 1e-4), so the placed markers are OpenSim's; exact: the exact minimum of its cost "
                        "(markers up to ~9 mm from OpenSim's on gait2354) (default: %(default)s)")
    c.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    c.add_argument("--json", action="store_true", help="print the summary as JSON only (scale factors, "
                   "measurements, markers moved [m], files written)")


def run(a) -> list[str]:
    from imukin.calibration.scale import run_scale_setup
    res = run_scale_setup(a.setup, a.output, overwrite=a.overwrite, progress=getattr(a, "progress", None),
                          solver=a.solver, results_dir=a.results_dir)
    if a.json:
        return [json.dumps(res.to_dict())]
    return res.summary().splitlines()
