"""``imukin validate`` and ``imukin bench dual-imu``: the command-line side of :func:`imukin.validate.compare`
and :mod:`imukin.apps.dual_imu_bench`.

:func:`add_validate` / :func:`add_dual_imu` fill the sub-parsers that :mod:`imukin.cli.main` creates; the
``run_*`` functions take the parsed namespace and return the lines for stdout (only JSON with ``--json``).
Summary lines per coordinate go to stderr.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

__all__ = ["add_validate", "add_dual_imu", "run_validate", "run_dual_imu", "read_pairs"]

_PAIR_KEYS = ("test", "reference", "subject", "trial")


def add_validate(c) -> None:
    c.add_argument("files", nargs="*", metavar="TEST REFERENCE",
                   help="joint-angle tables (.mot/.sto/.csv), in pairs: the test, then its reference; several "
                        "pairs give the several-trial table")
    c.add_argument("-o", "--output", required=True, metavar="DIR", help="output folder")
    c.add_argument("--pairs", metavar="PAIRS.toml",
                   help="the pairs from a TOML file: [[pair]] tables with test, reference, subject and optional "
                        "trial (paths relative to the TOML file's folder); instead of TEST REFERENCE (default: none)")
    c.add_argument("--labels", nargs="+", metavar="SUBJECT[/TRIAL]",
                   help="one label per pair (default: the test file's name)")
    c.add_argument("--coords", nargs="+", metavar="NAME",
                   help="coordinates to compare (default: every coordinate both tables have)")
    c.add_argument("--sync", default="xcorr", choices=["xcorr", "none"],
                   help="time alignment: estimate the lag by cross-correlating the angles, or take the clocks "
                        "as one (default: %(default)s)")
    c.add_argument("--offset", default="none", choices=["none", "static", "mean"],
                   help="constant offset removed from the test per coordinate, always reported: none, the mean "
                        "difference over --static-window, or over the whole overlap (default: %(default)s)")
    c.add_argument("--max-lag", type=float, default=2.0, metavar="S",
                   help="largest lag xcorr accepts [s] (default: %(default)s)")
    c.add_argument("--static-window", type=float, nargs=2, metavar=("T0", "T1"),
                   help="window of --offset static [s, reference clock] (default: the first 1 s of the overlap)")
    c.add_argument("--model", metavar="MODEL.osim",
                   help="decide which columns are rotations and which translations from the model's coordinates "
                        "(default: names ending _tx/_ty/_tz are translations in m, the others angles)")
    c.add_argument("--no-plots", action="store_true", help="write the tables only (default: also the PNGs)")
    c.add_argument("--json", action="store_true",
                   help="print the results as JSON on stdout (summary lines go to stderr)")
    c.add_argument("--overwrite", action="store_true", help="replace existing outputs")


def add_dual_imu(c) -> None:
    c.add_argument("data", metavar="DIR", help="folder with the dual-IMU joint trials (data_<n>D_<k>.mat)")
    c.add_argument("-o", "--output", required=True, metavar="DIR", help="output folder")
    c.add_argument("--json", action="store_true",
                   help="print the results as JSON on stdout (summary lines go to stderr)")
    c.add_argument("--overwrite", action="store_true", help="replace existing outputs")


def read_pairs(path) -> list[tuple[str, str, str, str]]:
    """(test, reference, subject, trial) of every ``[[pair]]`` in a TOML file; paths against its folder."""
    import difflib
    import tomllib

    from imukin.errors import ConfigError
    from imukin.io.files import read_text
    path = Path(path)
    if not path.is_file():
        raise ConfigError("no such file", path=path, hint="give a TOML file of [[pair]] tables")
    try:
        cfg = tomllib.loads(read_text(path))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"not valid TOML: {exc}", path=path) from None
    extra = [k for k in cfg if k != "pair"]
    if extra:
        near = difflib.get_close_matches(extra[0], ["pair"], n=1)
        raise ConfigError(f"unknown key '{extra[0]}'" + (f"; did you mean '{near[0]}'?" if near else ""), path=path,
                          hint="the file holds [[pair]] tables only")
    pairs = cfg.get("pair")
    if not isinstance(pairs, list) or not pairs:
        raise ConfigError("no [[pair]] table", path=path,
                          hint='write [[pair]] tables with test = "...", reference = "...", subject = "..."')
    out = []
    for k, p in enumerate(pairs, 1):
        if not isinstance(p, dict):
            raise ConfigError(f"pair {k} is not a table", path=path)
        for key in p:
            if key not in _PAIR_KEYS:
                near = difflib.get_close_matches(key, _PAIR_KEYS, n=1)
                raise ConfigError(f"pair {k}: unknown key '{key}'" + (f"; did you mean '{near[0]}'?" if near else "")
                                  + f" (valid: {', '.join(_PAIR_KEYS)})", path=path)
        for key in ("test", "reference"):
            if not isinstance(p.get(key), str) or not p[key]:
                raise ConfigError(f"pair {k}: '{key}' (a file path) is missing", path=path)
        for key in ("subject", "trial"):
            if key in p and not isinstance(p[key], str):
                raise ConfigError(f"pair {k}: '{key}' must be a string", path=path)
        test, ref = (path.parent / p["test"]), (path.parent / p["reference"])
        out.append((str(test), str(ref), p.get("subject") or Path(p["test"]).stem, p.get("trial", "")))
    return out


def _pairs_from_args(a):
    from imukin.errors import ConfigError
    if a.pairs:
        if a.files:
            raise ConfigError("give either TEST REFERENCE files or --pairs, not both")
        if a.labels:
            raise ConfigError("--labels goes with TEST REFERENCE files; with --pairs give subject/trial in the TOML")
        return read_pairs(a.pairs)
    if not a.files:
        raise ConfigError("no files: give TEST REFERENCE (or several pairs, or --pairs PAIRS.toml)")
    if len(a.files) % 2:
        raise ConfigError(f"{len(a.files)} files given: they go in pairs, TEST REFERENCE [TEST REFERENCE ...]")
    n = len(a.files) // 2
    if a.labels and len(a.labels) != n:
        raise ConfigError(f"--labels takes one label per pair ({n}), got {len(a.labels)}")
    out = []
    for k in range(n):
        test, ref = a.files[2 * k], a.files[2 * k + 1]
        lab = a.labels[k] if a.labels else Path(test).stem
        subject, _, trial = lab.partition("/")
        out.append((test, ref, subject, trial))
    return out


def run_validate(a) -> list[str]:
    from imukin.validate.agreement import compare
    from imukin.validate.report import TrialComparison, json_text, multi_table, write_comparison, write_multi
    pairs = _pairs_from_args(a)
    model = None
    if a.model:
        from imukin.model import load_osim
        model = load_osim(a.model)
    kw = dict(coords=a.coords, sync=a.sync, offset=a.offset, max_lag_s=a.max_lag,
              static_window=tuple(a.static_window) if a.static_window else None, model=model)
    out = Path(a.output)
    if not a.overwrite:  # the tables' names are fixed: refuse before computing (the plots are checked later)
        from imukin.io.files import check_outputs
        fixed = ["comparison.csv", "comparison.json", "comparison.md"] if len(pairs) == 1 else \
            ["table.csv", "table.json", "table.md"]
        check_outputs([out / f for f in fixed])
    results = [TrialComparison(s, t, compare(test, ref, **kw)) for test, ref, s, t in pairs]
    for tc in results:
        pre = f"{tc.label}: " if len(results) > 1 else ""
        r = tc.result
        sys.stderr.write(pre + ("lag " + f"{r.lag_s:+.4f} s (xcorr, mean r {r.lag_correlation:.4f})"
                                if r.sync == "xcorr" else "no time alignment") + f", offset {r.offset}, "
                         f"{r.time_s.size} common frames\n")
        for c in r.coordinates:
            sys.stderr.write(pre + c.summary() + "\n")
    if len(results) == 1:
        paths = write_comparison(results[0].result, out, overwrite=a.overwrite, plots=not a.no_plots)
        if a.json:
            return [json_text(results[0].result).rstrip("\n")]
    else:
        paths = write_multi(results, out, overwrite=a.overwrite, plots=not a.no_plots)
        if a.json:
            from imukin.validate.report import json_ready
            doc = {"table": multi_table(results), "trials": [dict(tc.result.to_dict(), subject=tc.subject,
                                                                  trial=tc.trial) for tc in results]}
            return [json.dumps(json_ready(doc), indent=1)]
    return [f"{len(results)} comparison(s), {sum(len(tc.result.coordinates) for tc in results)} coordinate(s) -> "
            f"{out}/ ({len(paths)} files: " + ", ".join(sorted({p.name if p.parent == out else
                                                                 str(p.relative_to(out).parts[0]) + '/'
                                                                 for p in paths})) + ")"]


def run_dual_imu(a) -> list[str]:
    from imukin.apps.dual_imu_bench import run_dual_imu_bench
    return run_dual_imu_bench(a.data, a.output, overwrite=a.overwrite, as_json=a.json)
