"""``imukin opensim ...``: drop-ins for OpenSim's marker-based tools (same setup files), and the marker mode of
``imukin ik`` (``--markers``).

The parsers are registered by :func:`register` (the ``opensim`` group) and :func:`add_ik_marker_options`
(``imukin ik``'s marker options) from :mod:`imukin.cli.main`; the commands return the lines to print.
"""

from __future__ import annotations

import json

from imukin.cli.streams import warnings_to_stderr

__all__ = ["register", "add_ik_marker_options", "cmd_opensim_ik", "cmd_ik_markers"]

_OVERWRITE = "replace existing outputs"
_JSON = "print the results as JSON on stdout (summary and progress go to stderr)"


def _json_lines(out, lines: list[str]) -> list[str]:
    res = out.result
    doc = {
        "motion": str(out.mot_path) if out.mot_path else None,
        "marker_errors": str(out.errors_path) if out.errors_path else None,
        "marker_locations": str(out.locations_path) if out.locations_path else None,
        "frames": res.n_frames, "frames_per_s": out.fps, "markers": list(res.marker_names),
        "marker_error_rms_m": float(_nanmean(res.rms_m)), "marker_error_max_m": float(_nanmax(res.max_m)),
        "at_limits": dict(res.at_limits), "unobserved": list(res.unobserved), "summary": lines,
    }
    return [json.dumps(doc)]


def _nanmean(a):
    import numpy as np
    return np.nanmean(a) if np.isfinite(a).any() else float("nan")


def _nanmax(a):
    import numpy as np
    return np.nanmax(a) if np.isfinite(a).any() else float("nan")


def _outputs(out) -> list[str]:
    lines = [f"joint angles -> {out.mot_path}"] if out.mot_path else []
    if out.errors_path:
        lines.append(f"marker errors -> {out.errors_path}")
    if out.locations_path:
        lines.append(f"model marker locations -> {out.locations_path}")
    return lines


def cmd_opensim_ik(a) -> list[str]:
    from imukin.workflow import run_marker_ik_setup
    out = run_marker_ik_setup(a.setup, a.model, a.results_dir, a.overwrite, progress=a.progress, solver=a.solver)
    lines = out.lines + _outputs(out)
    shown = warnings_to_stderr(lines)
    return _json_lines(out, lines) if a.json else shown


def cmd_ik_markers(a) -> list[str]:
    """``imukin ik --markers TRIAL.trc``: the marker mode of ``imukin ik``."""
    from imukin.errors import ConfigError
    from imukin.workflow import native_marker_ik
    if getattr(a, "orientations", None):
        raise ConfigError("give --markers (marker IK) or --orientations (IMU IK), not both")
    out = native_marker_ik(a.model, a.markers, a.output, tasks=a.tasks, time_s=a.time, overwrite=a.overwrite,
                           progress=a.progress)
    lines = out.lines + _outputs(out)
    shown = warnings_to_stderr(lines)
    return _json_lines(out, lines) if getattr(a, "json", False) else shown


def register(sub) -> None:
    """Add the ``opensim`` command group to the top-level subparsers ``sub``."""
    g = sub.add_parser("opensim", help="drop-ins for OpenSim's marker-based tools (same setup files)")
    gs = g.add_subparsers(dest="tool", required=True)
    c = gs.add_parser("ik", help="InverseKinematicsTool setup (marker IK) -> .mot, _ik_marker_errors.sto "
                                 "(and _ik_model_marker_locations.sto)")
    c.add_argument("setup", metavar="SETUP.xml", help="OpenSim InverseKinematicsTool setup file")
    c.add_argument("--model", metavar="OSIM", help="model in place of the setup's <model_file> (default: <model_file>)")
    c.add_argument("--results-dir", metavar="DIR",
                   help="folder for every output, the .mot included (default: the setup's <results_directory>, "
                        "the .mot where <output_motion_file> says, both relative to the setup file as in OpenSim)")
    c.add_argument("--solver", choices=("exact", "opensim"), default="exact",
                   help="exact: the exact minimum of OpenSim's cost, at or below OpenSim's cost on every frame, fast; "
                        "opensim: OpenSim's own per-frame solve (Simbody's Assembler and the optimizer it picks, at "
                        "the setup's <accuracy>), its answers frame by frame, slower (default: %(default)s)")
    c.add_argument("--overwrite", action="store_true", help=_OVERWRITE)
    c.add_argument("--json", action="store_true", help=_JSON)
    c.set_defaults(func=cmd_opensim_ik, progress_unit="frames")
    from imukin.cli import opensim_scale   # argparse and json only: keeps --help fast
    c = gs.add_parser("scale", help="ScaleTool setup -> scaled .osim, applied ScaleSet, placed markers")
    opensim_scale.add_arguments(c)
    c.set_defaults(func=opensim_scale.run)
    from imukin.cli import opensim_pipeline   # argparse only: keeps --help fast
    c = gs.add_parser("pipeline", help="the optical chain: static trial -> fill -> scale -> trial -> fill -> marker "
                                       "IK -> .mot, errors, error plot, summary (resumable)")
    opensim_pipeline.add_arguments(c)
    c.set_defaults(func=opensim_pipeline.run, progress_unit="frames")


def add_ik_marker_options(c) -> None:
    """``imukin ik``'s marker mode: --markers, --tasks, --json."""
    c.add_argument("--markers", metavar="TRC",
                   help="marker IK: marker trajectories (.trc or .c3d) instead of --orientations; writes -o .mot "
                        "and <name>_marker_errors.sto beside it (default: none, orientation IK)")
    c.add_argument("--tasks", metavar="XML",
                   help="with --markers: an IKTaskSet (marker weights, coordinate tasks) or an InverseKinematicsTool "
                        "setup whose IKTaskSet is used (default: every model marker in the data, weight 1)")
    c.add_argument("--json", action="store_true", help=_JSON + " (with --markers)")
