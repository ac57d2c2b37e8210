"""``imukin markers fill``: the command-line side of :mod:`imukin.signal.markers` (docs/markers.md).

The parser lives in :mod:`imukin.cli.main` (:func:`add_parser` registers it); :func:`run` takes its
namespace, writes the filled .trc (and the report), prints the summary on stderr and returns the lines
for stdout (the JSON with ``--json``, else nothing).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from imukin.errors import ConfigError

__all__ = ["add_parser", "run", "report_records"]

METHODS = ("auto", "spline", "pattern", "rigid", "pca")  # imukin.signal.markers.METHODS (not imported: --help stays fast)
_REPORT_COLUMNS = ("marker", "first_frame", "last_frame", "first_time_s", "last_time_s", "n_frames", "duration_s",
                   "method", "detail")


def add_parser(sub, overwrite_help: str, json_help: str) -> None:
    """Register ``imukin markers fill`` on the main parser's sub-parsers."""
    p = sub.add_parser("markers", help="optical marker files (.trc, .c3d): gap filling")
    ms = p.add_subparsers(dest="markers_cmd", required=True)
    c = ms.add_parser("fill", help="fill marker gaps (spline, pattern, rigid-body, PCA; auto chains them) -> .trc "
                                   "and a report of every gap")
    c.add_argument("input", metavar="IN", help="marker file (.trc or .c3d)")
    c.add_argument("-o", "--output", required=True, metavar="OUT.trc",
                   help="filled marker file (.trc, in the input's units; written atomically, an existing one "
                        "needs --overwrite)")
    c.add_argument("--max-gap-frames", type=_frames, default=20, metavar="N",
                   help="longest gap the cubic spline fills [frames] (the other methods have no length limit; "
                        "default: %(default)s)")
    c.add_argument("--method", default="auto", choices=list(METHODS),  # imukin.signal.markers.METHODS
                   help="auto: spline for short gaps, then rigid and pattern (with --segments), then PCA "
                        "(default: %(default)s)")
    c.add_argument("--segments", metavar="SEGMENTS.toml",
                   help="marker clusters per segment ([segments] table, docs/markers.md); needed by rigid and "
                        "pattern (default: none)")
    c.add_argument("--fill-ends", action="store_true",
                   help="let rigid and PCA fill gaps touching the first or last frame (default: those stay NaN)")
    c.add_argument("--report", metavar="REPORT.json|csv",
                   help="write every gap (marker, frames, times, length, method or why unfilled) as JSON or CSV "
                        "(default: none)")
    c.add_argument("--json", action="store_true", help=json_help)
    c.add_argument("--overwrite", action="store_true", help=overwrite_help)
    p.set_defaults(func=run)


def _frames(v: str) -> int:
    import argparse
    try:
        n = int(v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{v!r} is not a whole number of frames") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"{v} must be 0 or more frames")
    return n


def report_records(result, table) -> list[dict]:
    """The gaps of ``result`` (GapFillResult) with the file's frame numbers and times [s] of ``table``."""
    fn = table.frame_numbers
    t = table.time_s
    return [{"marker": g.marker, "first_frame": int(fn[g.first_frame]), "last_frame": int(fn[g.last_frame]),
             "first_time_s": float(t[g.first_frame]), "last_time_s": float(t[g.last_frame]),
             "n_frames": g.n_frames, "duration_s": g.duration_s, "method": g.method, "detail": g.detail}
            for g in result.gaps]


def _csv(rows: list[dict]) -> str:
    import csv
    import io
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=_REPORT_COLUMNS, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def _uniform(table):
    """``table`` with the frames its ``Frame#`` column skips put back as missing rows (times interpolated
    from the neighbours), so that every gap, also a skipped frame, is a run of NaN rows; a warning names them."""
    import warnings
    from dataclasses import replace

    import numpy as np

    from imukin.errors import InputError
    fn = np.asarray(table.frame_numbers, dtype=np.int64)
    step = np.diff(fn)
    if (step <= 0).any():
        k = int(np.flatnonzero(step <= 0)[0])
        raise InputError(f"frame numbers do not increase (frame {fn[k]} is followed by {fn[k + 1]})",
                         path=table.source, hint="sort or repair the Frame# column")
    if (step == 1).all():
        return table
    full = np.arange(fn[0], fn[-1] + 1)
    rows = fn - fn[0]
    pos = np.full((len(full),) + table.positions_m.shape[1:], np.nan)
    pos[rows] = table.positions_m
    res = None
    if table.residuals is not None:
        res = np.full((len(full), table.residuals.shape[1]), np.nan)
        res[rows] = table.residuals
    jumps = np.flatnonzero(step > 1)
    where = ", ".join(f"{fn[k] + 1}-{fn[k + 1] - 1}" for k in jumps[:5]) + (" ..." if len(jumps) > 5 else "")
    warnings.warn(f"{table.source}: {len(full) - len(fn)} frame(s) absent from the file (Frame# {where}); "
                  "treated as missing in every marker and filled like any gap", stacklevel=2)
    return replace(table, time_s=np.interp(full, fn, table.time_s), positions_m=pos, frame_numbers=full,
                   residuals=res)


def run(a) -> list[str]:
    from imukin.io import atomic_write_text
    from imukin.io.files import check_outputs, output_group
    from imukin.io.markers import read_markers, write_trc
    from imukin.signal.markers import fill_gaps, read_segments

    out = Path(a.output)
    if out.suffix.lower() != ".trc":
        raise ConfigError(f"-o {a.output}: the output must be a .trc file")
    report = Path(a.report) if a.report else None
    if report is not None and report.suffix.lower() not in (".json", ".csv"):
        raise ConfigError(f"--report {a.report}: must end in .json or .csv")
    paths = [out] + ([report] if report else [])
    if any(p.resolve() == Path(a.input).resolve() for p in paths):
        raise ConfigError(f"the output {a.output if out.resolve() == Path(a.input).resolve() else a.report} is the "
                          "input file; write the filled trial to another file")
    if report is not None and report.resolve() == out.resolve():
        raise ConfigError("--report and -o name the same file")
    check_outputs(paths, overwrite=a.overwrite)

    phase = getattr(getattr(a, "progress", None), "phase", lambda text: None)
    phase(f"reading {Path(a.input).name}")
    table = _uniform(read_markers(a.input))
    segments = read_segments(a.segments, table.names) if a.segments else None
    phase(f"filling gaps ({a.method}) in {len(table.names)} markers x {table.n_frames} frames")
    result = fill_gaps(table.positions_m, method=a.method, max_gap_frames=a.max_gap_frames, segments=segments,
                       rate_hz=table.rate_hz, names=table.names, fill_ends=a.fill_ends)
    rows = report_records(result, table)
    units = table.units if table.units in ("mm", "m") else "mm"
    phase(f"writing {out.name}")
    with output_group():
        write_trc(table.with_positions(result.positions), out, units=units, overwrite=a.overwrite)
        if report is not None:
            text = _csv(rows) if report.suffix.lower() == ".csv" else json.dumps(rows, indent=1) + "\n"
            atomic_write_text(report, text, overwrite=a.overwrite)

    c = result.by_method
    n_mark = len({g.marker for g in result.gaps})
    lines = [f"{a.input}: {len(table.names)} markers, {len(table.time_s)} frames at {table.rate_hz:g} Hz; "
             f"{len(result.gaps)} gap(s) in {n_mark} marker(s)",
             "gaps filled: " + (", ".join(f"{m} {n}" for m, n in c.items() if m != "unfilled" and n) or "none"),
             f"gaps unfilled: {c['unfilled']} ({result.missing_frames} marker-frames still missing)"]
    for g in result.unfilled[:10]:
        lines.append(f"  {g.marker} frames {rows[result.gaps.index(g)]['first_frame']}-"
                     f"{rows[result.gaps.index(g)]['last_frame']} ({g.n_frames}): {g.detail}")
    if len(result.unfilled) > 10:
        lines.append(f"  ... and {len(result.unfilled) - 10} more" + (f" (all in {report})" if report else
                                                                       " (--report lists them all)"))
    lines.append(f"filled markers -> {out}" + (f"; report -> {report}" if report else ""))
    print("\n".join(lines), file=sys.stderr, flush=True)
    if a.json:
        return [json.dumps({"input": str(a.input), "output": str(out), "report": str(report) if report else None,
                            "method": a.method, "max_gap_frames": a.max_gap_frames, "markers": len(table.names),
                            "frames": len(table.time_s), "rate_hz": float(table.rate_hz),
                            "gaps_by_method": c, "missing_marker_frames": result.missing_frames, "gaps": rows})]
    return []
