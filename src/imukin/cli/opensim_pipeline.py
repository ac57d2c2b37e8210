"""``imukin opensim pipeline``: the optical chain end to end (:mod:`imukin.apps.optical`): static trial -> fill
-> scale (+ MarkerPlacer) -> walking trial -> fill -> marker IK -> .mot, marker errors, error plot, summary,
report.html.

:func:`add_arguments` sets the options (registered by :func:`imukin.cli.opensim.register`); :func:`run` takes the
namespace and returns the lines to print (with ``--json`` one line of JSON and nothing else on stdout).
"""

from __future__ import annotations

import json

__all__ = ["add_arguments", "run"]

FILL = ("auto", "spline", "pattern", "rigid", "pca", "none")   # imukin.apps.optical.FILL_METHODS (--help stays fast)


from imukin.cli.markers import _frames  # noqa: E402 - the same --max-gap-frames as `imukin markers fill`


def add_arguments(c) -> None:
    """The options of ``imukin opensim pipeline``."""
    c.add_argument("--scale", metavar="SETUP_SCALE.xml", help="OpenSim ScaleTool setup (static trial, "
                   "measurements, MarkerPlacer) (default: none: the IK runs on the IK setup's model, unscaled)")
    c.add_argument("--ik", required=True, metavar="SETUP_IK.xml", help="OpenSim InverseKinematicsTool setup (the "
                   "trial, marker tasks, time range); with --scale its model is the scaled, placed one")
    c.add_argument("-o", "--output", required=True, metavar="DIR", help="folder for every output (created); a "
                   "rerun skips the finished stages (imukin-run.json)")
    c.add_argument("--fill", default="auto", choices=list(FILL), help="gap filling of both trials before use "
                   "(imukin markers fill; none: the trials as they are; default: %(default)s)")
    c.add_argument("--max-gap-frames", type=_frames, default=20, metavar="N",
                   help="longest gap the cubic spline fills [frames] (default: %(default)s)")
    c.add_argument("--segments", metavar="SEGMENTS.toml", help="marker clusters per segment for rigid and pattern "
                   "fill (docs/markers.md; default: none)")
    c.add_argument("--fill-ends", action="store_true", help="let rigid and PCA fill gaps touching a trial's ends")
    c.add_argument("--no-report", action="store_true", help="do not write <DIR>/report.html (joint angles, marker "
                   "error, gaps, scale factors, the scaled model in 3-D; docs/report.md)")
    c.add_argument("--overwrite", action="store_true", help="redo every stage and replace existing outputs")
    c.add_argument("--json", action="store_true", help="print the summary as JSON only (files, markers used, gaps "
                   "by method, marker error RMS/max [m], coordinates at their limits; stage lines go to stderr)")


def run(a) -> list[str]:
    import sys
    from pathlib import Path

    from imukin.apps.optical import OpticalSettings, run_optical_pipeline
    s = OpticalSettings(scale_setup=Path(a.scale) if a.scale else None, ik_setup=Path(a.ik), fill=a.fill,
                        max_gap_frames=a.max_gap_frames, segments=Path(a.segments) if a.segments else None,
                        fill_ends=a.fill_ends)
    opts = (["--scale", a.scale] if a.scale else []) + ["--ik", a.ik, "-o", a.output] \
        + (["--fill", a.fill] if a.fill != "auto" else []) \
        + (["--max-gap-frames", str(a.max_gap_frames)] if a.max_gap_frames != 20 else []) \
        + (["--segments", a.segments] if a.segments else []) + (["--fill-ends"] if a.fill_ends else [])
    cmd = " ".join(["imukin opensim pipeline"] + opts)
    res = run_optical_pipeline(s, a.output, overwrite=a.overwrite, rerun=cmd, progress=getattr(a, "progress", None),
                               report=not a.no_report)
    if a.json:
        print("\n".join(res.lines), file=sys.stderr, flush=True)
        return [json.dumps(res.to_dict())]
    from imukin.cli.streams import warnings_to_stderr
    return warnings_to_stderr(res.lines)
