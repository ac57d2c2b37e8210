"""Heading refinement: one angle about the vertical, from the movement after the static pose.

A static pose cannot show that the base IMU's heading axis is turned out of
the sagittal plane. A wrong heading rotates every sensor's calibration about
the vertical, so joints with fewer than 3 DOF (knee, ankle) can no longer
follow the measured motion and IK leaves residuals; the correct heading
minimises them. We minimise the mean IK cost over (a subsample of) the
movement frames over the heading angle, with a coarse grid then Brent's method.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize_scalar

from imukin.calibration.placer import Calibration, CalibrationSettings, apply_calibration, calibrate
from imukin.errors import InputError
from imukin.io.table import ImuTable
from imukin.model.osim import Model
from imukin.rotation import quat_to_matrix

__all__ = ["HeadingRefinement", "refine_heading"]


@dataclass
class HeadingRefinement:
    """heading_rad before/after; residual_* = RMS sensor orientation error [deg] over the frames used."""

    calibration: Calibration
    heading_before_rad: float
    heading_after_rad: float
    residual_before_deg: float
    residual_after_deg: float
    n_frames: int

    def report_lines(self) -> list[str]:
        return [f"heading refined {np.degrees(self.heading_before_rad):+.2f} -> {np.degrees(self.heading_after_rad):+.2f} deg "
                f"over {self.n_frames} movement frames; IK residual RMS {self.residual_before_deg:.3f} -> "
                f"{self.residual_after_deg:.3f} deg"]


def _residual(model, table, st, sensors, idx, heading, weights=None):
    from imukin.ik.solver import IKSettings, OrientationIK
    cal = calibrate(model, table, st, sensors, heading_rad=heading)
    m = apply_calibration(model, cal)
    R = cal.R_world_to_ground @ quat_to_matrix(table.orientations(sensors)[idx])
    ik = OrientationIK(m, sensors, weights, IKSettings(tolerance_rad=1e-7, max_iterations=50))
    res = ik.solve(table.time_s[idx], R)
    return float(np.nanmean(res.cost)), float(np.degrees(np.sqrt(np.nanmean(res.errors_rad ** 2)))), cal


def refine_heading(model: Model, table: ImuTable, settings: CalibrationSettings, sensors: list[str] | None = None,
                   movement_s: tuple[float, float] | None = None, max_frames: int = 300,
                   search_deg: float = 60.0, weights=None) -> HeadingRefinement:
    """Refine the heading of ``calibrate(model, table, settings)`` on the movement frames.

    movement_s: time window of the movement (default: everything after the
    static window, or after the first 1 s)."""
    sensors = sensors or table.names
    base = calibrate(model, table, settings, sensors)
    t = table.time_s
    if movement_s is None:
        start = settings.static_window_s[1] if settings.static_window_s else t[0] + 1.0
        movement_s = (start, t[-1])
    idx = np.flatnonzero((t >= movement_s[0]) & (t <= movement_s[1]))
    if idx.size < 10:
        raise InputError(f"only {idx.size} frames of movement in {movement_s[0]:.2f}-{movement_s[1]:.2f} s: too few "
                         "to refine the heading", path=table.source.get("path"),
                         hint="record some movement after the static pose or turn heading refinement off")
    if idx.size > max_frames:
        idx = idx[np.linspace(0, idx.size - 1, max_frames).round().astype(int)]
    h0 = base.heading_rad
    f = lambda h: _residual(model, table, settings, sensors, idx, h, weights)[0]  # noqa: E731
    grid = h0 + np.radians(np.arange(-search_deg, search_deg + 1e-9, 5.0))
    vals = [f(h) for h in grid]
    k = int(np.argmin(vals))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    r = minimize_scalar(f, bounds=(lo, hi), method="bounded", options={"xatol": 1e-5})
    h1 = float(r.x) if r.fun <= vals[k] else float(grid[k])
    _, before, _ = _residual(model, table, settings, sensors, idx, h0, weights)
    _, after, cal = _residual(model, table, settings, sensors, idx, h1, weights)
    return HeadingRefinement(cal, h0, h1, before, after, int(idx.size))
