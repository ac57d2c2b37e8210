"""Agreement of joint angles with a reference: time alignment, offsets and per-coordinate statistics.

:func:`compare` (also ``imukin.validate.compare``) takes two joint-angle tables (imukin's ``.mot`` against marker IK, encoders or another
tool), aligns them in time and returns a :class:`ComparisonResult`:

- **Units.** Rotational coordinates are compared in degrees, translations (names ending ``_tx``/``_ty``/
  ``_tz``, or, with ``model=``, the model's translational coordinates) in metres; a ``.mot`` with
  ``inDegrees=no`` is converted. With a model, OpenSim's rule holds: coupled coordinates
  (``knee_angle_r_beta``) are stored in radians even in an ``inDegrees=yes`` file.
- **Time.** ``sync="xcorr"`` estimates the lag of the test behind the reference from the angle signals
  (both tables linearly interpolated onto grids of one rate, four times the faster table's; the Pearson
  correlation at every whole-sample lag with an overlap of at least half the shorter table, averaged over
  the common coordinates, each weighted equally; the best lag refined to sub-sample precision by the
  vertex of the parabola through the peak and its neighbours). A best lag beyond ``max_lag_s`` is refused
  (the message gives the best lag within the limit too). ``sync="none"`` takes the two clocks as one.
- **Common times.** The reference's own time stamps inside the overlap of the two (after the lag; a lag
  under half a test sample keeps the frames within the lag of the ends, at the end sample, so tables in
  step lose no edge frame to a lag estimate of a fraction of a sample); the test is linearly interpolated
  onto them. A value next to a NaN stays NaN (gaps are never bridged).
- **Offsets.** ``offset="static"`` subtracts from the test, per coordinate, the mean difference over
  ``static_window`` (reference clock, s; default the first second of the overlap); ``"mean"`` the mean
  difference over the whole overlap (the bias is then 0 by construction). The value removed is always
  in the result (0 with ``"none"``).
- **Statistics** (per coordinate, over the frames where both are finite; the others are counted):
  e = test - reference; RMSE = sqrt(mean e²); bias = mean e (also the Bland–Altman bias); max = max |e|;
  Pearson r; R² = 1 - Σe² / Σ(ref - mean ref)², the coefficient of determination of the test as a
  prediction of the reference (≤ 1, negative when the test is worse than the reference's mean);
  range of motion (max - min) of each; Bland–Altman 95 % limits of agreement bias ± 1.96·SD(e), SD with
  ddof = 1.
"""

from __future__ import annotations

import difflib
import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from imukin.errors import ConfigError, InputError
from imukin.io import MotionTable, read_mot
from imukin.io.files import detect_delimiter, read_text, split_cells, table_columns

__all__ = ["CoordinateStats", "ComparisonResult", "compare", "read_angle_table", "coordinate_stats",
           "estimate_lag", "SYNC_MODES", "OFFSET_MODES", "DEFAULT_MAX_LAG_S", "DEFAULT_STATIC_S"]

SYNC_MODES = ("xcorr", "none")
OFFSET_MODES = ("none", "static", "mean")
#: largest lag (s) xcorr accepts unless told otherwise
DEFAULT_MAX_LAG_S = 2.0
#: length (s) of the default static window: the first second of the overlap
DEFAULT_STATIC_S = 1.0
#: a lag is only considered where the overlap holds at least this fraction of the shorter signal
MIN_OVERLAP_FRACTION = 0.5
#: the lag search runs on a grid this many times faster than the faster table (limits the parabola's bias)...
XCORR_UPSAMPLE = 4
#: ... unless that grid would have more samples than this over the two tables' span
XCORR_MAX_GRID = 200_000
#: a best lag whose mean correlation is below this is reported with a warning (and in the notes)
WEAK_LAG_CORRELATION = 0.5
#: the 95 % limits of agreement: bias ± LOA_Z · SD
LOA_Z = 1.96
_TRANSLATION_SUFFIXES = ("_tx", "_ty", "_tz")


@dataclass(frozen=True)
class CoordinateStats:
    """Agreement of one coordinate; every value in ``unit`` ("deg" or "m") except r, R² and the counts.

    n_frames: frames compared (both finite); n_nan_dropped: common frames dropped for a NaN in either;
    bias: mean of test - reference (= the Bland–Altman bias); sd_diff: SD of the differences (ddof 1);
    loa_low/loa_high: bias - 1.96 sd_diff and bias + 1.96 sd_diff; offset_removed: subtracted from the test
    before all of these; time_of_max_s: where the largest |error| is (reference clock; NaN without times).
    """

    name: str
    unit: str
    n_frames: int
    n_nan_dropped: int
    rmse: float
    bias: float
    max_abs: float
    pearson_r: float
    r2: float
    rom_test: float
    rom_reference: float
    sd_diff: float
    loa_low: float
    loa_high: float
    offset_removed: float
    time_of_max_s: float = float("nan")

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}

    def summary(self) -> str:
        u = self.unit
        return (f"{self.name}: RMSE {self.rmse:.3g} {u}, bias {self.bias:+.3g} {u}, max {self.max_abs:.3g} {u}"
                + (f" at {self.time_of_max_s:.3f} s" if math.isfinite(self.time_of_max_s) else "") + ", "
                f"r {self.pearson_r:.3f}, R² {self.r2:.3f}, LoA [{self.loa_low:+.3g}, {self.loa_high:+.3g}] {u}, "
                f"ROM {self.rom_test:.3g}/{self.rom_reference:.3g} {u} (test/ref), offset removed "
                f"{self.offset_removed:+.3g} {u}, {self.n_frames} frames"
                + (f", {self.n_nan_dropped} with NaN dropped" if self.n_nan_dropped else ""))


@dataclass(frozen=True)
class ComparisonResult:
    """The outcome of :func:`compare`.

    time_s (M,): common times, reference clock [s]; test/reference (M, K): the compared values in each
    coordinate's unit (test after the lag and the offset); coordinates: K stats in the same order;
    lag_s: how far the test lags the reference (test time - lag_s = reference time; 0 with sync "none");
    lag_correlation: mean Pearson r at that lag (NaN with sync "none"); only_in_test / only_in_reference:
    columns not compared; static_window_s: the window of offset "static" (reference clock).
    """

    time_s: np.ndarray
    test: np.ndarray
    reference: np.ndarray
    coordinates: tuple[CoordinateStats, ...]
    sync: str
    offset: str
    lag_s: float
    lag_correlation: float
    max_lag_s: float
    static_window_s: tuple[float, float] | None
    test_name: str = "test"
    reference_name: str = "reference"
    only_in_test: tuple[str, ...] = ()
    only_in_reference: tuple[str, ...] = ()
    resampling: str = "linear interpolation of the test onto the reference's time stamps in the overlap"
    notes: tuple[str, ...] = field(default_factory=tuple)

    @property
    def names(self) -> list[str]:
        return [c.name for c in self.coordinates]

    def stats(self, name: str) -> CoordinateStats:
        for c in self.coordinates:
            if c.name == name:
                return c
        raise InputError(f"no coordinate '{name}' in the comparison (has: {', '.join(self.names)})")

    def to_dict(self) -> dict:
        return {"test": self.test_name, "reference": self.reference_name, "sync": self.sync,
                "offset": self.offset, "lag_s": self.lag_s, "lag_correlation": _nan_none(self.lag_correlation),
                "max_lag_s": self.max_lag_s,
                "static_window_s": list(self.static_window_s) if self.static_window_s else None,
                "resampling": self.resampling, "frames": int(self.time_s.size),
                "time_range_s": [float(self.time_s[0]), float(self.time_s[-1])],
                "only_in_test": list(self.only_in_test), "only_in_reference": list(self.only_in_reference),
                "notes": list(self.notes),
                "coordinates": [{k: _nan_none(v) for k, v in c.to_dict().items()} for c in self.coordinates]}


def _nan_none(v):
    return None if isinstance(v, float) and not math.isfinite(v) else v


# ------------------------------------------------------------------------------------------------ reading

def read_angle_table(path: str | os.PathLike) -> MotionTable:
    """A joint-angle table from a ``.mot``/``.sto`` (OpenSim, :func:`imukin.io.read_mot`) or a ``.csv``.

    CSV: optional ``# key: value`` comment lines (``inDegrees: yes|no``), a label row starting with
    ``time`` [s], then comma-, semicolon- or tab-separated numbers (blank or ``nan`` = missing). Without
    an ``inDegrees`` line the angles are read as degrees, with a warning (as OpenSim does for a .mot).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("no such file", path=path, hint="give a .mot, .sto or .csv of joint angles")
    ext = path.suffix.lower()
    if ext in (".mot", ".sto"):
        head = read_text(path)[:4000].lower()
        if "datatype=quaternion" in head or "datatype=vec3" in head:
            raise InputError("is a table of orientations/vectors, not of joint angles (coordinates)", path=path,
                             hint="solve IK first (imukin ik) and compare its .mot")
        return read_mot(path)
    if ext == ".csv":
        return _read_angle_csv(path)
    raise InputError(f"unknown extension '{path.suffix}'", path=path, hint="give a .mot, .sto or .csv")


def _read_angle_csv(path: Path) -> MotionTable:
    lines = read_text(path).splitlines()
    header: dict = {"path": str(path)}
    i = 0
    while i < len(lines) and (not lines[i].strip() or lines[i].lstrip().startswith("#")):
        s = lines[i].lstrip()[1:].strip()
        if ":" in s:
            k, v = s.split(":", 1)
            header[k.strip()] = v.strip()
        i += 1
    if i >= len(lines):
        raise InputError("no label row", path=path, hint="the first non-comment row names the columns: time,...")
    delim = detect_delimiter(lines[i]) or ","
    labels = [c.strip() for c in split_cells(lines[i], delim)]
    if labels[0].lower() not in ("time", "time_s"):
        raise InputError(f"first column is '{labels[0]}', expected 'time' (seconds)", path=path, line=i + 1)
    if len(set(labels)) != len(labels):
        dup = sorted({x for x in labels if labels.count(x) > 1})
        raise InputError(f"column names repeated: {', '.join(dup)}", path=path, line=i + 1)
    columns, linenos = table_columns(lines, i + 1, delim, len(labels), labels, path)
    if not linenos:
        raise InputError("no data rows", path=path)
    vals, _ = columns(list(range(len(labels))))
    t = vals[:, 0]
    if not np.isfinite(t).all():
        k = int(np.flatnonzero(~np.isfinite(t))[0])
        raise InputError("time column has a missing value", path=path, line=linenos[k])
    if np.any(np.diff(t) <= 0):
        k = int(np.flatnonzero(np.diff(t) <= 0)[0])
        raise InputError(f"time is not increasing ({t[k]} then {t[k + 1]})", path=path, line=linenos[k + 1])
    key = next((k for k in header if k.lower() in ("indegrees", "in_degrees")), None)
    if key is None:
        warnings.warn(f"{path}: no '# inDegrees: yes|no' line; angles read as degrees", stacklevel=3)
        in_deg = True
    else:
        v = header[key].lower()
        if v not in ("yes", "no", "true", "false", "1", "0"):
            raise InputError(f"'{key}: {header[key]}' is not yes or no", path=path)
        in_deg = v in ("yes", "true", "1")
    return MotionTable(t, labels[1:], vals[:, 1:], in_degrees=in_deg, header=header, name=path.stem)


def _as_table(x, what: str) -> tuple[MotionTable, str]:
    if isinstance(x, MotionTable):
        return x, str(x.header.get("path", x.name or what))
    if isinstance(x, (str, os.PathLike)):
        return read_angle_table(x), str(x)
    raise InputError(f"{what}: expected a MotionTable or a path, got {type(x).__name__}")


def _display_units(table: MotionTable, names: list[str], model) -> tuple[np.ndarray, list[str]]:
    """Per column of ``names``: the factor from the stored value to degrees / metres, and the unit."""
    kinds = {}
    if model is not None:
        kinds = {c.name: (c.opensim_motion_type or c.motion_type) for c in model.coordinates}
    factors, units = [], []
    for n in names:
        kind = kinds.get(n)
        if kind is None:
            kind = "translational" if n.endswith(_TRANSLATION_SUFFIXES) else "rotational"
        if kind == "translational":
            factors.append(1.0)
            units.append("m")
        elif kind == "rotational":
            factors.append(1.0 if table.in_degrees else 180.0 / math.pi)
            units.append("deg")
        else:  # OpenSim's Storage converts only Rotational columns: coupled ones are radians in any file
            factors.append(180.0 / math.pi)
            units.append("deg")
    return np.asarray(factors), units


# ------------------------------------------------------------------------------------------------ maths

def _interp(t: np.ndarray, x: np.ndarray, tn: np.ndarray) -> np.ndarray:
    """Linear interpolation of columns x (N, K) at tn (M,) inside [t0, t1]; NaN outside and next to NaN."""
    n = t.size
    out = np.full((tn.size, x.shape[1]), np.nan)
    inside = (tn >= t[0]) & (tn <= t[-1])
    if n < 2 or not inside.any():
        if n == 1:
            out[tn == t[0]] = x[0]
        return out
    tt = tn[inside]
    i = np.clip(np.searchsorted(t, tt, side="right") - 1, 0, n - 2)
    w = ((tt - t[i]) / (t[i + 1] - t[i]))[:, None]
    with np.errstate(invalid="ignore"):
        v = x[i] * (1.0 - w) + x[i + 1] * w
    exact0, exact1 = w[:, 0] == 0.0, w[:, 0] == 1.0   # on a sample: its own value, whatever its neighbour
    v[exact0] = x[i[exact0]]
    v[exact1] = x[i[exact1] + 1]
    out[inside] = v
    return out


def _rate(t: np.ndarray) -> float:
    return float(1.0 / np.median(np.diff(t)))


def _lag_correlation(a: np.ndarray, b: np.ndarray):
    """Pearson r of a (Na, K) against b (Nb, K) at every shift s (a[j + s] paired with b[j]), NaN-aware.

    Returns (shifts (Na+Nb-1,), r (Na+Nb-1, K), n (Na+Nb-1, K) pairs)."""
    from scipy import fft   # scipy.fft, not scipy.signal: the latter takes seconds to import

    m_out = a.shape[0] + b.shape[0] - 1
    size = fft.next_fast_len(m_out, real=True)

    def spec(x, reverse=False):
        return fft.rfft(x[::-1] if reverse else x, size)

    def corr(fx, fy):  # from spectra: c[m] = sum_j x[j + s] y[j], s = m - (Nb - 1)
        return fft.irfft(fx * fy, size)[:m_out]

    r, n = np.full((m_out, a.shape[1]), np.nan), np.zeros((m_out, a.shape[1]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)   # an all-NaN column: its r stays NaN
        mean_a, mean_b = np.nanmean(a, axis=0), np.nanmean(b, axis=0)
    for k in range(a.shape[1]):   # one column at a time: memory O(N), not O(N K)
        ma, mb = np.isfinite(a[:, k]).astype(float), np.isfinite(b[:, k]).astype(float)
        if not (ma.any() and mb.any()):
            continue
        a0 = np.where(ma > 0, a[:, k] - mean_a[k], 0.0)   # centred first: sums of squares stay well scaled
        b0 = np.where(mb > 0, b[:, k] - mean_b[k], 0.0)
        fma, fa0, faa = spec(ma), spec(a0), spec(a0 * a0)
        fmb, fb0, fbb = spec(mb, True), spec(b0, True), spec(b0 * b0, True)
        nk = np.rint(corr(fma, fmb))
        sx, sy, sxy = corr(fa0, fmb), corr(fma, fb0), corr(fa0, fb0)
        sxx, syy = corr(faa, fmb), corr(fma, fbb)
        with np.errstate(invalid="ignore", divide="ignore"):
            vx = nk * sxx - sx * sx
            vy = nk * syy - sy * sy
            rk = (nk * sxy - sx * sy) / np.sqrt(vx * vy)
        rk[(nk < 3) | ~(vx > 1e-12 * np.maximum(nk * sxx, 1e-300)) | ~(vy > 1e-12 * np.maximum(nk * syy, 1e-300))] \
            = np.nan
        r[:, k], n[:, k] = rk, nk
    shifts = np.arange(-(b.shape[0] - 1), a.shape[0])
    return shifts, r, n


def estimate_lag(t_test, x_test, t_ref, x_ref, *, max_lag_s: float = DEFAULT_MAX_LAG_S,
                 names=None, test_name: str = "test", reference_name: str = "reference") -> tuple[float, float]:
    """(lag_s, mean r): how far the test lags the reference, test(t) = reference(t - lag_s).

    t_* (N,) [s], x_* (N, K), same K columns in the same order. Raises InputError when the best lag is
    beyond ``max_lag_s`` or no lag has a usable overlap (see the module docs for the method)."""
    span = max(t_test[-1], t_ref[-1]) - min(t_test[0], t_ref[0])
    fs = max(_rate(t_test), _rate(t_ref))
    fs = min(XCORR_UPSAMPLE * fs, max(fs, XCORR_MAX_GRID / max(span, 1e-9)))
    k0a, k0b = math.ceil(t_test[0] * fs - 1e-9), math.ceil(t_ref[0] * fs - 1e-9)
    ga = np.arange(k0a, math.floor(t_test[-1] * fs + 1e-9) + 1) / fs
    gb = np.arange(k0b, math.floor(t_ref[-1] * fs + 1e-9) + 1) / fs
    a, b = _interp(t_test, x_test, ga), _interp(t_ref, x_ref, gb)
    shifts, r, n = _lag_correlation(a, b)
    lags = shifts + (k0a - k0b)                       # whole-sample lags in samples of 1/fs
    need = MIN_OVERLAP_FRACTION * np.minimum(np.isfinite(a).sum(0), np.isfinite(b).sum(0))
    r = np.where(n >= np.maximum(need, 3), r, np.nan)
    good = np.isfinite(r).any(axis=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        mean_r = np.nanmean(r[:, good], axis=1) if good.any() else np.full(r.shape[0], np.nan)
    if not np.isfinite(mean_r).any():
        raise InputError(f"no time lag gives an overlap of {MIN_OVERLAP_FRACTION:.0%} of the shorter table with "
                         f"varying angles in both (test {test_name}, reference {reference_name})",
                         hint="check that both tables cover the same movement, or pass --sync none")
    m = int(np.nanargmax(mean_r))
    best_lag = lags[m] / fs
    if abs(best_lag) > max_lag_s:
        inside = np.abs(lags / fs) <= max_lag_s
        alt = ""
        if np.isfinite(mean_r[inside]).any():
            mi = int(np.flatnonzero(inside)[np.nanargmax(mean_r[inside])])
            alt = f"; the best within ±{max_lag_s:g} s is {lags[mi] / fs:+.3f} s (r {mean_r[mi]:.3f})"
        raise InputError(f"the test ({test_name}) lags the reference ({reference_name}) by {best_lag:+.3f} s "
                         f"(correlation {mean_r[m]:.3f}), beyond the limit of ±{max_lag_s:g} s{alt}",
                         hint="check that the files are the same trial; raise --max-lag, or align the clocks "
                              "and pass --sync none")
    # sub-sample: the vertex of the parabola through the peak and its two neighbours
    delta, peak = 0.0, float(mean_r[m])
    if 0 < m < mean_r.size - 1 and np.isfinite(mean_r[m - 1:m + 2]).all():
        y0, y1, y2 = mean_r[m - 1], mean_r[m], mean_r[m + 1]
        den = y0 - 2 * y1 + y2
        if den < 0:
            delta = float(np.clip(0.5 * (y0 - y2) / den, -0.5, 0.5))
            peak = float(y1 - 0.25 * (y0 - y2) * delta)
    lag = (lags[m] + delta) / fs
    if abs(lag) > max_lag_s:
        raise InputError(f"the test ({test_name}) lags the reference ({reference_name}) by {lag:+.4f} s, "
                         f"beyond the limit of ±{max_lag_s:g} s", hint="raise --max-lag or pass --sync none")
    return float(lag), peak


def coordinate_stats(test: np.ndarray, reference: np.ndarray, *, name: str = "q", unit: str = "deg",
                     offset_removed: float = 0.0, time_s=None) -> CoordinateStats:
    """Statistics of test against reference (both (N,), same unit) over frames where both are finite;
    time_s (N,) [s], optional, locates the largest error."""
    test, reference = np.asarray(test, float), np.asarray(reference, float)
    ok = np.isfinite(test) & np.isfinite(reference)
    x, y = test[ok], reference[ok]
    n = int(ok.sum())
    nan = float("nan")
    if n == 0:
        return CoordinateStats(name, unit, 0, int(test.size - n), nan, nan, nan, nan, nan, nan, nan, nan, nan, nan,
                               float(offset_removed))
    e = x - y
    bias = float(np.mean(e))
    sd = float(np.std(e, ddof=1)) if n > 1 else nan
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    sx = float(np.sum((x - x.mean()) ** 2))
    r = float(np.sum((x - x.mean()) * (y - y.mean())) / math.sqrt(sx * ss_tot)) if sx > 0 and ss_tot > 0 else nan
    r2 = 1.0 - float(np.sum(e * e)) / ss_tot if ss_tot > 0 else nan
    imax = int(np.argmax(np.abs(e)))
    t_max = float(np.asarray(time_s, float)[ok][imax]) if time_s is not None else nan
    return CoordinateStats(name, unit, n, int(test.size - n), float(np.sqrt(np.mean(e * e))), bias,
                           float(np.abs(e[imax])), r, r2, float(np.ptp(x)), float(np.ptp(y)), sd,
                           bias - LOA_Z * sd, bias + LOA_Z * sd, float(offset_removed), t_max)


# ------------------------------------------------------------------------------------------------ compare

def _pick_coords(tt: MotionTable, rt: MotionTable, coords, tname: str, rname: str) -> list[str]:
    common = [c for c in rt.labels if c in tt.labels]
    if coords is None:
        if not common:
            raise InputError(f"the test and the reference have no coordinate in common: test {tname} has "
                             f"{', '.join(tt.labels) or 'none'}; reference {rname} has "
                             f"{', '.join(rt.labels) or 'none'}",
                             hint="compare tables of the same model's coordinates, or rename the columns")
        return common
    coords = list(coords)
    if not coords:
        raise ConfigError("--coords names no coordinate")
    for c in coords:
        if c in tt.labels and c in rt.labels:
            continue
        pool = common or sorted(set(tt.labels) | set(rt.labels))
        near = difflib.get_close_matches(c, pool, n=3)
        where = ("in neither table" if c not in tt.labels and c not in rt.labels else
                 f"not in the {'reference' if c in tt.labels else 'test'} ({rname if c in tt.labels else tname})")
        raise ConfigError(f"unknown coordinate '{c}': {where}"
                          + (f"; closest: {', '.join(near)}" if near else "")
                          + f" (common to both: {', '.join(common) or 'none'})")
    if len(set(coords)) != len(coords):
        raise ConfigError(f"--coords repeats a name: {', '.join(coords)}")
    return coords


def compare(test, reference, coords=None, *, sync: str = "xcorr", offset: str = "none",
            max_lag_s: float = DEFAULT_MAX_LAG_S, static_window: tuple[float, float] | None = None,
            model=None) -> ComparisonResult:
    """Agreement of a test joint-angle table with a reference (see the module docs for every step).

    test, reference: :class:`~imukin.io.MotionTable` or path (.mot/.sto/.csv); coords: names to compare
    (default: every coordinate in both, in the reference's order); sync: "xcorr" | "none"; offset:
    "none" | "static" | "mean"; max_lag_s: largest lag xcorr accepts [s]; static_window: (t0, t1) on the
    reference clock [s] for offset "static" (default: the first second of the overlap); model: an
    :class:`imukin.model.Model` or .osim path deciding which columns are rotations (default: by name).
    """
    if sync not in SYNC_MODES:
        raise ConfigError(f"sync '{sync}' is not one of {', '.join(SYNC_MODES)}")
    if offset not in OFFSET_MODES:
        raise ConfigError(f"offset '{offset}' is not one of {', '.join(OFFSET_MODES)}")
    if not (isinstance(max_lag_s, (int, float)) and math.isfinite(max_lag_s) and max_lag_s >= 0):
        raise ConfigError(f"max lag {max_lag_s!r} s is not a finite number >= 0")
    if static_window is not None and offset != "static":
        raise ConfigError("a static window is given but the offset mode is not 'static'",
                          hint="pass --offset static, or drop --static-window")
    tt, tname = _as_table(test, "test")
    rt, rname = _as_table(reference, "reference")
    if model is not None and not hasattr(model, "coordinates"):
        from imukin.model import load_osim
        model = load_osim(model)
    names = _pick_coords(tt, rt, coords, tname, rname)
    ft, units = _display_units(tt, names, model)
    fr, _ = _display_units(rt, names, model)
    xt = np.column_stack([tt.column(c) for c in names]) * ft
    xr = np.column_stack([rt.column(c) for c in names]) * fr
    t_t, t_r = np.asarray(tt.time_s, float), np.asarray(rt.time_s, float)
    for t, nm in ((t_t, tname), (t_r, rname)):
        if t.size < 2:
            raise InputError(f"has {t.size} row(s): too few frames to compare", path=nm)
    notes = []
    lag, lag_r = 0.0, float("nan")
    if sync == "xcorr":
        lag, lag_r = estimate_lag(t_t, xt, t_r, xr, max_lag_s=float(max_lag_s), names=names,
                                  test_name=tname, reference_name=rname)
        if not lag_r >= WEAK_LAG_CORRELATION:
            msg = (f"xcorr: the best lag ({lag:+.3f} s) has a mean correlation of only {lag_r:.2f}: the lag is "
                   "unreliable (different movements, or angles that barely move); check the pair or pass --sync none")
            warnings.warn(f"{tname} vs {rname}: {msg}", stacklevel=2)
            notes.append(msg)
    ts = t_t - lag
    lo, hi = max(ts[0], t_r[0]), min(ts[-1], t_r[-1])
    # a sub-sample lag (the xcorr estimate of two tables in step is rarely exactly 0) must not cost the edge
    # frames the unshifted clocks share: a reference frame within |lag| of the test's ends takes the end
    # sample (the clip below), an error no larger than the lag's own uncertainty
    dt_test = float(np.median(np.diff(t_t)))
    tol = abs(lag) + 1e-9 if abs(lag) < 0.5 * dt_test else 1e-9
    keep = (t_r >= lo - tol) & (t_r <= hi + tol)
    if keep.sum() < 2:
        raise InputError(f"the test ({tname}, {t_t[0]:g}-{t_t[-1]:g} s{f', lag {lag:+.3f} s' if lag else ''}) "
                         f"and the reference ({rname}, {t_r[0]:g}-{t_r[-1]:g} s) have no common time span",
                         hint="check the time columns, or let --sync xcorr find the lag")
    time = t_r[keep]
    yt = _interp(ts, xt, np.clip(time, ts[0], ts[-1]))
    yr = xr[keep]
    offsets = np.zeros(len(names))
    window = None
    if offset != "none":
        if offset == "static":
            window = (float(time[0]), float(time[0] + DEFAULT_STATIC_S)) if static_window is None else \
                (float(static_window[0]), float(static_window[1]))
            if not (window[1] > window[0]):
                raise ConfigError(f"static window {window[0]:g}-{window[1]:g} s is empty (end must follow start)")
            sel = (time >= window[0]) & (time <= window[1])
            if not sel.any():
                raise InputError(f"static window {window[0]:g}-{window[1]:g} s holds no common frame (common "
                                 f"times {time[0]:g}-{time[-1]:g} s, reference clock)",
                                 hint="choose --static-window inside the common times")
        else:
            sel = np.ones(time.size, bool)
        for k, c in enumerate(names):
            d = yt[sel, k] - yr[sel, k]
            d = d[np.isfinite(d)]
            if d.size == 0:
                raise InputError(f"coordinate '{c}': no frame with both values finite in the "
                                 f"{'static window' if offset == 'static' else 'overlap'}: no offset can be "
                                 "estimated", hint="choose another --static-window or --offset none")
            offsets[k] = float(np.mean(d))
        yt = yt - offsets
    stats = []
    for k, c in enumerate(names):
        s = coordinate_stats(yt[:, k], yr[:, k], name=c, unit=units[k], offset_removed=float(offsets[k]),
                             time_s=time)
        if s.n_frames == 0:
            warnings.warn(f"coordinate '{c}': no common frame has both values finite; its statistics are NaN",
                          stacklevel=2)
        elif s.n_nan_dropped:
            notes.append(f"{c}: {s.n_nan_dropped} of {time.size} frames dropped (NaN in either table)")
        stats.append(s)
    return ComparisonResult(time, yt, yr, tuple(stats), sync, offset, float(lag), float(lag_r), float(max_lag_s),
                            window, tname, rname, tuple(c for c in tt.labels if c not in rt.labels),
                            tuple(c for c in rt.labels if c not in tt.labels), notes=tuple(notes))
