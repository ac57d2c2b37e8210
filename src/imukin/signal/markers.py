"""Gap filling of optical marker trajectories: cubic spline, pattern, rigid-body and PCA fills, and ``auto``.

Positions are ``(N, M, 3)`` float arrays in metres (N frames on axis 0, M markers), NaN where a marker is
missing; a marker counts as missing in a frame when any of its three coordinates is NaN (the whole marker
is then treated as missing). A *gap* is a maximal run of frames in which one marker is missing.

Every method fills a gap whole or not at all (a gap it cannot fill stays NaN and is reported with the
reason), and within one method the donors come from its input, never from what it has just filled itself:

- :func:`fill_spline` -- a cubic spline (scipy ``CubicSpline``) through the marker's own valid samples
  around the gap, for interior gaps of at most ``max_gap_frames``; needs two valid samples each side.
- :func:`fill_pattern` -- Nexus' pattern fill: the gap follows a donor marker's trajectory, with the
  target-donor offset blended linearly from its value at the frame before the gap to its value at the
  frame after it; needs the donor present through the gap and at both ends (interior gaps only).
- :func:`fill_rigid` -- rigid-body fill from >= 3 non-collinear markers of the same segment: per frame the
  least-squares rigid transform (Kabsch / Soederkvist-Wedin SVD, reflection guarded) from a reference
  frame to the frame, applied to the target's position in the reference frame. The references are the
  frames bordering the gap (the last before, the first after), and the two predictions are blended
  linearly across the gap: a reference from all complete frames (a mean cluster shape) would leave a
  step at the gap's ends wherever skin motion or cluster deformation makes the shape drift over the
  trial; the bordering frames make the fill continuous with the data at both ends.
- :func:`fill_pca` -- low-rank reconstruction from all other markers after Gloersen & Federolf (2016),
  *Predicting missing marker trajectories in human motion data using marker intercorrelations*, PLoS ONE
  11(3): e0152616: the mean trajectory of the donors is subtracted, every coordinate normalised to unit
  variance over the training frames, donors weighted by ``exp(-d^2 / (2 sigma^2))`` of their distance
  to the target (sigma = 0.2 m, their 200 mm), PCA on the frames where the target and all donors are
  present, components kept up to 99 % of the sum of singular values; the target is then predicted from
  the donors' component scores by least squares (principal-component regression: the limit of their
  small weight 0.02 on the missing marker going to 0). Exact on data of rank <= the kept components.
- :func:`fill_gaps` -- one method, or ``auto``: spline for short gaps, then rigid (when ``segments``
  name clusters), then pattern (the donor of the same segment whose offset to the target varies least
  near the gap), then PCA; returns the filled array and a report of every gap (:class:`GapFillResult`).

Gaps touching the first or last frame are never filled by spline or pattern (they would extrapolate in
time); rigid and PCA fill them only with ``fill_ends=True``.
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from imukin.errors import ConfigError, InputError, close_names

__all__ = ["METHODS", "MarkerGap", "GapFillResult", "PcaSettings", "fill_spline", "fill_pattern", "fill_rigid",
           "fill_pca", "fill_gaps", "read_segments", "check_segments", "marker_gaps"]

METHODS = ("auto", "spline", "pattern", "rigid", "pca")
_CHAIN = ("spline", "rigid", "pattern", "pca")  # auto's order
_SPLINE_WINDOW = 10  # valid samples each side of the gap the spline passes through (at most)
_MIN_SIDE = 2  # valid samples the spline needs on each side of a gap
_COLLINEAR_M = 1e-3  # RMS distance of the donors from their best-fit line [m] below which they are collinear


@dataclass(frozen=True)
class PcaSettings:
    """Gloersen & Federolf (2016) reconstruction settings.

    weight_scale_m: sigma of the distance weights ``exp(-d^2 / (2 sigma^2))`` [m] (their 200 mm);
    min_cum_sv: components kept until their singular values reach this fraction of the sum [0-1] (their 0.99);
    min_frames: training frames (target and every donor present) at least [frames];
    min_markers: donor markers present throughout the gap at least [count].
    """

    weight_scale_m: float = 0.2
    min_cum_sv: float = 0.99
    min_frames: int = 20
    min_markers: int = 3

    def __post_init__(self):
        if not (self.weight_scale_m > 0 and math.isfinite(self.weight_scale_m)):
            raise ConfigError(f"PcaSettings.weight_scale_m={self.weight_scale_m!r} must be a positive distance [m]")
        if not 0 < self.min_cum_sv <= 1:
            raise ConfigError(f"PcaSettings.min_cum_sv={self.min_cum_sv!r} must be in (0, 1]")
        if int(self.min_frames) < 2 or int(self.min_markers) < 1:
            raise ConfigError("PcaSettings.min_frames must be >= 2 and min_markers >= 1")


@dataclass(frozen=True)
class MarkerGap:
    """One gap of one marker: frames ``first_frame``..``last_frame`` (0-based rows, inclusive), ``n_frames``
    long, ``duration_s`` = n_frames / rate_hz [s]; ``method`` filled it (spline | rigid | pattern | pca) or
    is ``"unfilled"``; ``detail`` names the donors used, or why no method could fill it."""

    marker: str
    marker_index: int
    first_frame: int
    last_frame: int
    n_frames: int
    duration_s: float
    method: str
    detail: str = ""

    @property
    def filled(self) -> bool:
        return self.method != "unfilled"


@dataclass(frozen=True, eq=False)
class GapFillResult:
    """positions (N, M, 3) [m]: the input with the filled gaps (read-only); names (M,); rate_hz [Hz];
    gaps: every gap of every marker, in marker then frame order."""

    positions: np.ndarray
    names: tuple[str, ...]
    rate_hz: float
    gaps: tuple[MarkerGap, ...] = field(default_factory=tuple)

    @property
    def unfilled(self) -> tuple[MarkerGap, ...]:
        return tuple(g for g in self.gaps if not g.filled)

    @property
    def by_method(self) -> dict[str, int]:
        """Number of gaps per method (``unfilled`` included), in auto's order."""
        out = {m: 0 for m in (*_CHAIN, "unfilled")}
        for g in self.gaps:
            out[g.method] += 1
        return out

    @property
    def missing_frames(self) -> int:
        """Marker-frames still missing after filling."""
        return int(sum(g.n_frames for g in self.unfilled))

    def summary(self) -> str:
        """One line: gaps per method and marker-frames still missing."""
        c = self.by_method
        filled = ", ".join(f"{m} {n}" for m, n in c.items() if m != "unfilled" and n)
        return (f"{len(self.gaps)} gap(s) in {len({g.marker_index for g in self.gaps})} marker(s): "
                f"filled {filled or 'none'}; unfilled {c['unfilled']} ({self.missing_frames} marker-frames "
                "still missing)")

    def records(self) -> list[dict]:
        """The report as rows (marker, first_frame, last_frame, n_frames, duration_s, method, detail)."""
        return [{"marker": g.marker, "first_frame": g.first_frame, "last_frame": g.last_frame,
                 "n_frames": g.n_frames, "duration_s": g.duration_s, "method": g.method, "detail": g.detail}
                for g in self.gaps]


# ---------------------------------------------------------------------------------------------- helpers

def _positions(pos) -> np.ndarray:
    """A float copy of ``pos`` (N, M, 3) with every partly missing marker made wholly NaN."""
    p = np.array(pos, dtype=float, copy=True)
    if p.ndim != 3 or p.shape[2] != 3:
        raise InputError(f"marker positions must be an (N, M, 3) array [m], not shape {p.shape}")
    if np.isinf(p).any():
        raise InputError("marker positions contain infinite values", hint="mark missing markers with NaN")
    p[np.isnan(p).any(axis=2)] = np.nan
    return p


def _present(p: np.ndarray) -> np.ndarray:
    """(N, M) bool: marker present in frame."""
    return ~np.isnan(p[:, :, 0])


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of the runs where ``mask`` (N,) is True."""
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    d = np.diff(m.astype(np.int8))
    return [(int(a), int(b)) for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1))]


def marker_gaps(pos) -> list[tuple[int, int, int]]:
    """Every gap of ``pos`` (N, M, 3) as (marker index, start, stop) with frames [start, stop), marker order."""
    ok = _present(_positions(pos))
    return [(j, a, b) for j in range(ok.shape[1]) for a, b in _runs(~ok[:, j])]


def _index(which, m: int, what: str) -> int:
    try:
        j = int(which)
    except (TypeError, ValueError):
        raise InputError(f"{what}={which!r} must be a marker index (0..{m - 1})") from None
    if not 0 <= j < m:
        raise InputError(f"{what}={which!r} is outside the markers (0..{m - 1})")
    return j


def _end_reason(a: int, b: int, n: int) -> str | None:
    if a == 0 and b == n:
        return "missing in every frame"
    if a == 0:
        return "at the trial's start"
    if b == n:
        return "at the trial's end"
    return None


# ---------------------------------------------------------------------------------------------- spline

def _spline_gap(p: np.ndarray, ok: np.ndarray, j: int, a: int, b: int, max_gap_frames: int):
    """(values (b-a, 3), detail) or (None, reason)."""
    from scipy.interpolate import CubicSpline
    n = p.shape[0]
    end = _end_reason(a, b, n)
    if end:
        return None, f"{end}; a spline would extrapolate"
    if b - a > max_gap_frames:
        return None, f"longer than max_gap_frames={max_gap_frames}"
    before = np.flatnonzero(ok[max(0, a - _SPLINE_WINDOW):a, j]) + max(0, a - _SPLINE_WINDOW)
    after = np.flatnonzero(ok[b:b + _SPLINE_WINDOW, j]) + b
    if len(before) < _MIN_SIDE or len(after) < _MIN_SIDE:
        return None, f"fewer than {_MIN_SIDE} valid samples on a side within {_SPLINE_WINDOW} frames"
    x = np.concatenate([before, after])
    spline = CubicSpline(x.astype(float), p[x, j], axis=0)
    return spline(np.arange(a, b, dtype=float)), f"cubic spline through {len(x)} samples"


def fill_spline(pos, max_gap_frames: int = 20) -> np.ndarray:
    """``pos`` (N, M, 3) [m] with every interior gap of at most ``max_gap_frames`` frames filled by a cubic
    spline through up to 10 valid samples of that marker on each side (two at least); longer gaps and
    gaps at the trial's ends stay NaN."""
    p = _positions(pos)
    mg = _max_gap(max_gap_frames)
    ok = _present(p)
    out = p.copy()
    for j, a, b in marker_gaps(p):
        v, _ = _spline_gap(p, ok, j, a, b, mg)
        if v is not None:
            out[a:b, j] = v
    return out


def _max_gap(v) -> int:
    try:
        k = int(v)
    except (TypeError, ValueError):
        raise ConfigError(f"max_gap_frames={v!r} must be a whole number of frames") from None
    if k != v or k < 0:
        raise ConfigError(f"max_gap_frames={v!r} must be a whole number of frames >= 0")
    return k


# ---------------------------------------------------------------------------------------------- pattern

def _pattern_gap(p: np.ndarray, ok: np.ndarray, j: int, d: int, a: int, b: int):
    n = p.shape[0]
    end = _end_reason(a, b, n)
    if end:
        return None, f"{end}; pattern fill needs the offset at both ends"
    if not ok[a - 1, d] or not ok[b, d]:
        return None, "donor missing at an end of the gap"
    if not ok[a:b, d].all():
        return None, "donor missing within the gap"
    off0 = p[a - 1, j] - p[a - 1, d]
    off1 = p[b, j] - p[b, d]
    w = ((np.arange(a, b) - (a - 1)) / (b - (a - 1)))[:, None]
    return p[a:b, d] + (1 - w) * off0 + w * off1, None


def fill_pattern(pos, target, donor) -> np.ndarray:
    """``pos`` (N, M, 3) [m] with the interior gaps of marker ``target`` (index) filled from marker ``donor``:
    target = donor + offset, the offset blended linearly between its values at the frames bordering the
    gap. Gaps where the donor is missing (in the gap or at its ends) or at the trial's ends stay NaN."""
    p = _positions(pos)
    m = p.shape[1]
    j, d = _index(target, m, "target"), _index(donor, m, "donor")
    if j == d:
        raise InputError("target and donor are the same marker")
    ok = _present(p)
    out = p.copy()
    for a, b in _runs(~ok[:, j]):
        v, _ = _pattern_gap(p, ok, j, d, a, b)
        if v is not None:
            out[a:b, j] = v
    return out


def _rank_donors(p: np.ndarray, ok: np.ndarray, j: int, cands: Sequence[int], a: int, b: int) -> list[int]:
    """Candidates ordered by how little their offset to the target varies in the frames around the gap
    (what pattern fill assumes constant); those never present with the target there are dropped."""
    w = max(b - a, 10)
    lo, hi = max(0, a - w), min(p.shape[0], b + w)
    scored = []
    for d in cands:
        both = ok[lo:hi, j] & ok[lo:hi, d]
        if both.sum() < 2:
            continue
        off = p[lo:hi, j][both] - p[lo:hi, d][both]
        scored.append((float(off.var(axis=0).sum()), d))
    return [d for _, d in sorted(scored)]


# ---------------------------------------------------------------------------------------------- rigid

def _kabsch(ref: np.ndarray, cur: np.ndarray):
    """Least-squares rigid transform (R, t) with cur ~ R ref + t, for (k, 3) point sets, no reflection."""
    cr, cc = ref.mean(axis=0), cur.mean(axis=0)
    h = (ref - cr).T @ (cur - cc)
    u, _, vt = np.linalg.svd(h)
    s = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    r = vt.T @ np.diag([1.0, 1.0, s]) @ u.T
    return r, cc - r @ cr


def _collinear(pts: np.ndarray) -> bool:
    if len(pts) < 3:
        return True
    sv = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
    return sv[1] / math.sqrt(len(pts)) < _COLLINEAR_M


def _rigid_gap(p: np.ndarray, ok: np.ndarray, j: int, cluster: Sequence[int], a: int, b: int, fill_ends: bool):
    n = p.shape[0]
    end = _end_reason(a, b, n)
    if end and (not fill_ends or (a, b) == (0, n)):
        return None, end if (a, b) == (0, n) else f"{end}; not filled (fill_ends=False)"
    cl = [k for k in cluster if k != j]
    refs = [r for r in (a - 1, b) if 0 <= r < n]
    preds, resid = [], 0.0
    for r in refs:
        don_r = [k for k in cl if ok[r, k]]
        if len(don_r) < 3:
            return None, f"fewer than 3 cluster markers present at frame {r}"
        out = np.empty((b - a, 3))
        for f in range(a, b):
            ks = [k for k in don_r if ok[f, k]]
            if len(ks) < 3 or _collinear(p[r, ks]):
                why = "fewer than 3" if len(ks) < 3 else "only collinear"
                return None, f"{why} cluster markers present at frame {f}"
            rot, t = _kabsch(p[r, ks], p[f, ks])
            out[f - a] = rot @ p[r, j] + t
            resid = max(resid, float(np.max(np.linalg.norm(p[r, ks] @ rot.T + t - p[f, ks], axis=1))))
        preds.append(out)
    if len(preds) == 2:
        w = ((np.arange(a, b) - (a - 1)) / (b - (a - 1)))[:, None]
        vals = (1 - w) * preds[0] + w * preds[1]
    else:
        vals = preds[0]
    return vals, f"max donor fit residual {resid * 1000:.1f} mm"


def fill_rigid(pos, target, cluster, *, fill_ends: bool = False) -> np.ndarray:
    """``pos`` (N, M, 3) [m] with the gaps of marker ``target`` (index) filled as a rigid body with the
    markers ``cluster`` (indices, the same segment): per frame, the least-squares rigid transform of the
    cluster markers present there from the frame bordering the gap, applied to the target's position
    there; with a frame on both sides the two predictions are blended linearly across the gap. A gap is
    filled only if every frame has >= 3 non-collinear cluster markers present (with the reference);
    gaps at the trial's ends only with ``fill_ends``."""
    p = _positions(pos)
    m = p.shape[1]
    j = _index(target, m, "target")
    cl = sorted({_index(k, m, "cluster marker") for k in cluster} - {j})
    if len(cl) < 3:
        raise InputError(f"a rigid-body fill needs at least 3 other cluster markers, got {len(cl)}")
    ok = _present(p)
    out = p.copy()
    for a, b in _runs(~ok[:, j]):
        v, _ = _rigid_gap(p, ok, j, cl, a, b, fill_ends)
        if v is not None:
            out[a:b, j] = v
    return out


# ---------------------------------------------------------------------------------------------- PCA

def _pca_gap(p: np.ndarray, ok: np.ndarray, j: int, a: int, b: int, s: PcaSettings, fill_ends: bool):
    n, m = ok.shape
    end = _end_reason(a, b, n)
    if end and (not fill_ends or (a, b) == (0, n)):
        return None, end if (a, b) == (0, n) else f"{end}; not filled (fill_ends=False)"
    donors = [k for k in range(m) if k != j and ok[a:b, k].all()]
    if len(donors) < s.min_markers:
        return None, f"only {len(donors)} other marker(s) present throughout the gap (PCA needs {s.min_markers})"
    train = ok[:, j] & ok[:, donors].all(axis=1)
    # a donor with gaps of its own costs training frames: drop the costliest while too few remain
    while train.sum() < s.min_frames and len(donors) > s.min_markers:
        cost = [(int((ok[:, j] & ok[:, [d for d in donors if d != k]].all(axis=1)).sum()), k) for k in donors]
        donors.remove(max(cost)[1])
        train = ok[:, j] & ok[:, donors].all(axis=1)
    nt = int(train.sum())
    if nt < s.min_frames:
        return None, f"only {nt} frame(s) with the marker and its donors all present (PCA needs {s.min_frames})"
    rows = np.flatnonzero(train)
    gap = np.arange(a, b)
    # Gloersen & Federolf: a coordinate system moving with the subject (the donors' mean trajectory) ...
    centre = p[:, donors].mean(axis=1, keepdims=True)
    x = (p[:, donors] - centre).reshape(n, -1)
    y = (p[:, j] - centre[:, 0])
    # ... unit variance per coordinate over the training frames ...
    mx, sx = x[rows].mean(axis=0), x[rows].std(axis=0)
    my, sy = y[rows].mean(axis=0), y[rows].std(axis=0)
    sx[sx < 1e-12] = 1.0
    sy[sy < 1e-12] = 1.0
    # ... donors weighted by their distance to the target
    dist = np.linalg.norm(p[rows][:, donors] - p[rows, j][:, None], axis=2).mean(axis=0)
    wt = np.repeat(np.exp(-dist ** 2 / (2 * s.weight_scale_m ** 2)), 3)
    zx = (x - mx) / sx * wt
    zy = (y - my) / sy
    u, sv, vt = np.linalg.svd(zx[rows], full_matrices=False)
    keep = sv > sv[0] * 1e-10 if sv.size and sv[0] > 0 else np.zeros(0, bool)
    if not keep.any():
        return None, "the donors do not move in the training frames"
    sv_k = sv[keep]
    k = int(np.searchsorted(np.cumsum(sv_k) / sv_k.sum(), s.min_cum_sv - 1e-12) + 1)
    k = min(k, int(keep.sum()), nt - 1)
    v = vt[:k].T
    coef, *_ = np.linalg.lstsq(zx[rows] @ v, zy[rows], rcond=None)
    pred = (zx[gap] @ v) @ coef * sy + my + centre[gap, 0]
    return pred, f"PCA, {k} component(s) from {len(donors)} markers over {nt} frames"


def fill_pca(pos, targets=None, *, settings: PcaSettings = PcaSettings(), fill_ends: bool = False) -> np.ndarray:
    """``pos`` (N, M, 3) [m] with the gaps of ``targets`` (marker indices; default all) reconstructed from
    the markers present throughout each gap (Gloersen & Federolf 2016; module docstring). A gap stays NaN
    with fewer than ``settings.min_markers`` such markers or ``settings.min_frames`` training frames, and
    at the trial's ends unless ``fill_ends``."""
    p = _positions(pos)
    ok = _present(p)
    want = None if targets is None else {_index(t, p.shape[1], "target") for t in targets}
    out = p.copy()
    for j, a, b in marker_gaps(p):
        if want is None or j in want:
            v, _ = _pca_gap(p, ok, j, a, b, settings, fill_ends)
            if v is not None:
                out[a:b, j] = v
    return out


# ---------------------------------------------------------------------------------------------- segments

def _closest(name: str, names: Sequence[str]) -> str:
    near = close_names(name, names)
    return f"'{name}' (closest: {', '.join(near)})" if near else f"'{name}'"


def check_segments(segments: Mapping[str, Sequence[str]], names: Sequence[str], *, path=None) -> dict[str, tuple[str, ...]]:
    """``segments`` (segment -> marker names) checked against the trial's ``names``: every name must be a
    marker of the trial (else a ConfigError naming the unknown ones and the closest names), no marker
    twice in one segment, at least 2 markers per segment."""
    known = set(names)
    out: dict[str, tuple[str, ...]] = {}
    unknown: list[str] = []
    for seg, markers in segments.items():
        if isinstance(markers, str) or not isinstance(markers, Sequence) or not all(isinstance(x, str) for x in markers):
            raise ConfigError(f"segment '{seg}' must be a list of marker names", path=path)
        dup = sorted({x for x in markers if list(markers).count(x) > 1})
        if dup:
            raise ConfigError(f"segment '{seg}' lists {', '.join(dup)} more than once", path=path)
        if len(markers) < 2:
            raise ConfigError(f"segment '{seg}' has {len(markers)} marker(s); a cluster needs at least 2", path=path)
        unknown += [x for x in markers if x not in known and x not in unknown]
        out[str(seg)] = tuple(markers)
    if unknown:
        raise ConfigError(f"unknown marker(s) in the segments: {'; '.join(_closest(u, names) for u in unknown)}",
                          path=path, hint="use the marker names of the trial file")
    return out


def read_segments(path, names: Sequence[str]) -> dict[str, tuple[str, ...]]:
    """The marker clusters of a ``segments.toml`` (docs/markers.md): one ``[segments]`` table whose keys
    are segment names and values lists of marker names, checked against the trial's ``names``."""
    path = os.fspath(path)
    try:
        with open(path, "rb") as fh:
            doc = tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError("segments file not found", path=path) from None
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"not valid TOML: {e}", path=path) from None
    extra = sorted(set(doc) - {"segments"})
    if extra:
        raise ConfigError(f"unknown table(s) or key(s) {', '.join(extra)}; the file holds one [segments] table",
                          path=path)
    if not isinstance(doc.get("segments"), dict) or not doc["segments"]:
        raise ConfigError("no [segments] table (segment = [\"MARKER\", ...])", path=path)
    return check_segments(doc["segments"], names, path=path)


# ---------------------------------------------------------------------------------------------- fill_gaps

def fill_gaps(pos, method: str = "auto", max_gap_frames: int = 20, segments: Mapping[str, Sequence[str]] | None = None,
              *, rate_hz: float, names: Sequence[str] | None = None, fill_ends: bool = False,
              pca: PcaSettings = PcaSettings()) -> GapFillResult:
    """Fill the gaps of ``pos`` (N, M, 3) [m] sampled at ``rate_hz`` [Hz] and report every one.

    method: ``spline`` (gaps <= ``max_gap_frames``), ``rigid`` / ``pattern`` (need ``segments``: segment ->
    marker names, from :func:`read_segments`), ``pca``, or ``auto``: spline for gaps <= max_gap_frames,
    then rigid and pattern (when ``segments`` are given), then PCA for what is left. ``max_gap_frames``
    limits the spline only. names: the M marker names (default ``marker1``...). A gap no method can fill
    stays NaN; its report says why each method could not.
    """
    if method not in METHODS:
        raise ConfigError(f"method={method!r} must be one of {', '.join(METHODS)}")
    mg = _max_gap(max_gap_frames)
    try:
        rate = float(rate_hz)
    except (TypeError, ValueError):
        raise ConfigError(f"rate_hz={rate_hz!r} is not a number") from None
    if not (rate > 0 and math.isfinite(rate)):
        raise ConfigError(f"rate_hz={rate_hz!r} must be a positive rate [Hz]")
    p = _positions(pos)
    n, m = p.shape[:2]
    names = tuple(f"marker{k + 1}" for k in range(m)) if names is None else tuple(str(x) for x in names)
    if len(names) != m:
        raise InputError(f"{len(names)} marker names for {m} markers")
    dup = sorted({x for x in names if names.count(x) > 1})
    if dup:
        raise InputError(f"duplicate marker names: {', '.join(dup)}", hint="every marker needs its own name")
    if method in ("rigid", "pattern") and not segments:
        raise ConfigError(f"method '{method}' needs segments (clusters of markers on one segment)",
                          hint="pass --segments SEGMENTS.toml (docs/markers.md)")
    groups = [[names.index(x) for x in v] for v in check_segments(segments, names).values()] if segments else []
    stages = {"auto": ["spline"] + (["rigid", "pattern"] if groups else []) + ["pca"]}.get(method, [method])

    out = p.copy()
    gaps = marker_gaps(p)
    done: dict[tuple[int, int], tuple[str, str]] = {}
    why: dict[tuple[int, int], list[str]] = {(j, a): [] for j, a, _ in gaps}
    for stage in stages:
        src = out.copy()  # donors come from this stage's input, never from its own fills
        ok = _present(src)
        for j, a, b in gaps:
            if (j, a) in done:
                continue
            mates = sorted({k for g in groups if j in g for k in g} - {j})
            if stage == "spline":
                v, info = _spline_gap(src, ok, j, a, b, mg)
            elif stage == "rigid":
                v, info = (None, "no segment lists this marker with 3 others") if len(mates) < 3 else \
                    _rigid_gap(src, ok, j, mates, a, b, fill_ends)
            elif stage == "pattern":
                v, info = None, "no segment lists this marker with another"
                reasons = []
                for d in _rank_donors(src, ok, j, mates, a, b) if mates else []:
                    v, r = _pattern_gap(src, ok, j, d, a, b)
                    if v is not None:
                        info = f"donor {names[d]}"
                        break
                    reasons.append(f"{names[d]}: {r}")
                if v is None and mates:
                    info = "; ".join(dict.fromkeys(r.split(": ", 1)[1] for r in reasons)) or \
                        "no donor of the segment is present near the gap"
            else:
                v, info = _pca_gap(src, ok, j, a, b, pca, fill_ends)
            if v is None:
                why[(j, a)].append(f"{stage}: {info}")
            else:
                out[a:b, j] = v
                done[(j, a)] = (stage, info)
    report = []
    for j, a, b in gaps:
        meth, info = done.get((j, a), ("unfilled", "; ".join(why[(j, a)])))
        report.append(MarkerGap(names[j], j, a, b - 1, b - a, (b - a) / rate, meth, info))
    out.setflags(write=False)
    return GapFillResult(out, names, rate, tuple(report))
