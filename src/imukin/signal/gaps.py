"""Filling short runs of missing samples (NaN rows); longer runs stay NaN and are reported.

A row counts as missing when any of its values is NaN, and a filled row is
interpolated as a whole. A gap of n missing rows lasts n / rate_hz seconds and
is filled when that is <= ``max_gap_s``. Runs at the start or end of the
series are never extrapolated.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from imukin.errors import InputError
from imukin.signal.filters import _continuous, _positive, _unit_quaternions
from imukin.signal.resample import _slerp, _true_runs

__all__ = ["Gap", "GapFillResult", "fill_gaps"]

_METHODS = ("linear", "cubic", "slerp")


@dataclass(frozen=True)
class Gap:
    """A run of missing rows: starts at ``start_s`` [s] (row ``start_index``), lasts ``duration_s`` =
    n_samples / rate_hz; ``filled`` tells whether it was interpolated, ``reason`` why not."""

    start_s: float
    duration_s: float
    filled: bool
    start_index: int
    n_samples: int
    reason: str = ""


@dataclass
class GapFillResult:
    """values: the series with short gaps filled (shape of the input); filled_mask (N,) bool: rows
    interpolated; gaps: every run of missing rows, filled or not."""

    values: np.ndarray
    filled_mask: np.ndarray
    gaps: list[Gap] = field(default_factory=list)

    @property
    def unfilled(self) -> list[Gap]:
        """The gaps left as NaN."""
        return [g for g in self.gaps if not g.filled]

    @property
    def n_missing(self) -> int:
        """Rows still NaN after filling."""
        return int(sum(g.n_samples for g in self.unfilled))


def fill_gaps(x, rate_hz: float, max_gap_s: float, method: str = "linear", *,
              sensor: str | None = None) -> GapFillResult:
    """Interpolate NaN runs of ``x`` (N,) or (N, ...) uniformly sampled at ``rate_hz`` [Hz] lasting at
    most ``max_gap_s`` [s]; longer runs and runs at either end stay NaN and are reported.

    method: "linear" | "cubic" (a cubic spline through all valid rows) for signals, "slerp" for
    quaternions (N,4) [w,x,y,z] (the result is unit and sign-continuous).
    """
    if method not in _METHODS:
        raise InputError(f"method={method!r} must be one of {', '.join(_METHODS)}", sensor=sensor)
    rate = _positive("rate_hz", rate_hz, sensor)
    try:
        max_gap = float(max_gap_s)
    except (TypeError, ValueError):
        raise InputError(f"max_gap_s={max_gap_s!r} is not a number", sensor=sensor) from None
    if not np.isfinite(max_gap) or max_gap < 0:
        raise InputError(f"max_gap_s={max_gap_s!r} must be a finite number of seconds >= 0", sensor=sensor)
    x = np.asarray(x, dtype=float)
    if x.ndim == 0:
        raise InputError("x must be an array with time on axis 0", sensor=sensor)
    if method == "slerp":
        if x.ndim != 2 or x.shape[1] != 4:
            raise InputError(f"method='slerp' needs quaternions (N, 4), not shape {x.shape}", sensor=sensor)
        x = _continuous(_unit_quaternions(x, sensor))
    elif np.isinf(x).any():
        raise InputError("x contains infinite values", sensor=sensor, hint="mark missing samples with NaN")
    n = x.shape[0]
    flat = x.reshape(n, -1).copy()
    missing = ~np.all(np.isfinite(flat), axis=1) if flat.shape[1] else np.zeros(n, bool)
    good = np.flatnonzero(~missing)
    filled_mask = np.zeros(n, dtype=bool)
    gaps: list[Gap] = []
    tol = 1e-9 * max(1.0, max_gap)
    for a, b in _true_runs(missing):
        a, b = int(a), int(b)
        k = b - a
        dur = k / rate
        if a == 0 or b == n:
            where = "start" if a == 0 else "end"
            reason = "whole series missing" if (a == 0 and b == n) else f"at the {where}; not extrapolated"
            gaps.append(Gap(a / rate, dur, False, a, k, reason))
        elif dur > max_gap + tol:
            gaps.append(Gap(a / rate, dur, False, a, k, f"longer than max_gap_s={max_gap:g}"))
        else:
            gaps.append(Gap(a / rate, dur, True, a, k))
            filled_mask[a:b] = True
    if filled_mask.any():
        rows = np.flatnonzero(filled_mask)
        if method == "linear":
            for j in range(flat.shape[1]):
                flat[rows, j] = np.interp(rows, good, flat[good, j])
        elif method == "cubic":
            from scipy.interpolate import CubicSpline
            flat[rows] = CubicSpline(good.astype(float), flat[good], axis=0)(rows.astype(float))
        else:
            for g in gaps:
                if not g.filled:
                    continue
                a, b = g.start_index, g.start_index + g.n_samples
                w = (np.arange(a, b) - (a - 1)) / (b - (a - 1))
                flat[a:b] = _slerp(np.broadcast_to(flat[a - 1], (b - a, 4)), np.broadcast_to(flat[b], (b - a, 4)), w)
            flat = _continuous(flat)
    return GapFillResult(flat.reshape(x.shape), filled_mask, gaps)
