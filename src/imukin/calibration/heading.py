"""Heading refinement: one angle about the vertical, from the movement after the static pose.

A static pose cannot show that the base IMU's heading axis is turned out of
the sagittal plane. A wrong heading rotates every sensor's calibration about
the vertical, so joints with fewer than 3 DOF (knee, ankle) can no longer
follow the measured motion and IK leaves residuals; the correct heading
minimises them. We minimise the mean IK cost over (a subsample of) the
movement frames over the heading angle, with a coarse grid then Brent's method.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from imukin.calibration.placer import Calibration, CalibrationSettings, apply_calibration, calibrate
from imukin.errors import InputError
from imukin.io.table import ImuTable
from imukin.model import Model
from imukin.rotation import quat_to_matrix, space_fixed_xyz
from imukin.ik.solver import IKSettings, OrientationIK

__all__ = ["HeadingRefinement", "refine_heading", "SensorHeadingRefinement", "refine_sensor_headings"]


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


def _movement_frames(table, settings, movement_s, max_frames):
    """Indices of (at most ``max_frames``, evenly spread) frames of the movement after the static pose."""
    t = table.time_s
    if movement_s is None:
        start = settings.static_window_s[1] if settings.static_window_s else t[0] + 1.0
        movement_s = (start, t[-1])
    idx = np.flatnonzero((t >= movement_s[0]) & (t <= movement_s[1]))
    if idx.size < 10:
        raise InputError(f"only {idx.size} frames of movement in {movement_s[0]:.2f}-{movement_s[1]:.2f} s: too few "
                         "to refine headings", path=table.source.get("path"),
                         hint="record some movement after the static pose or turn heading refinement off")
    if idx.size > max_frames:
        idx = idx[np.linspace(0, idx.size - 1, max_frames).round().astype(int)]
    return idx


def _residual(model, table, st, sensors, idx, heading, weights=None):
    """(mean IK cost, RMS sensor error [deg], calibration) with heading ``heading`` (None: the settings')."""
    cal = calibrate(model, table, st, sensors, heading_rad=heading)
    m = apply_calibration(model, cal)
    q = table.orientations(sensors)[idx]
    R = np.stack([cal.data_rotation(s) @ quat_to_matrix(q[:, k]) for k, s in enumerate(sensors)], axis=1)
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
    idx = _movement_frames(table, settings, movement_s, max_frames)
    h0 = base.heading_rad
    f = lambda h: _residual(model, table, settings, sensors, idx, h, weights)[0]  # noqa: E731
    grid = h0 + np.radians(np.arange(-search_deg, search_deg + 1e-9, 5.0))
    vals = [f(h) for h in grid]
    k = int(np.argmin(vals))
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    from scipy.optimize import minimize_scalar  # imported when used: scipy.optimize slows every command's start
    r = minimize_scalar(f, bounds=(lo, hi), method="bounded", options={"xatol": 1e-5})
    h1 = float(r.x) if r.fun <= vals[k] else float(grid[k])
    _, before, _ = _residual(model, table, settings, sensors, idx, h0, weights)
    _, after, cal = _residual(model, table, settings, sensors, idx, h1, weights)
    return HeadingRefinement(cal, h0, h1, before, after, int(idx.size))


@dataclass
class SensorHeadingRefinement:
    """Per-sensor heading offsets [rad] (6D data) found on the movement; residual RMS [deg] before/after."""

    calibration: Calibration
    sensor_heading_rad: dict
    residual_before_deg: float
    residual_after_deg: float
    n_frames: int
    evaluations: int
    notes: list = field(default_factory=list)
    unobserved: list = field(default_factory=list)   # sensors whose heading could not be determined

    def report_lines(self) -> list[str]:
        return [f"per-sensor headings refined over {self.n_frames} movement frames ({self.evaluations} IK runs); "
                f"IK residual RMS {self.residual_before_deg:.3f} -> {self.residual_after_deg:.3f} deg"] + \
               [f"  {s}: {np.degrees(v):+.2f} deg" for s, v in self.sensor_heading_rad.items()] + \
               [f"  {n}" for n in self.notes]


def _sensor_tree(model: Model, sensors: list[str]) -> dict:
    """{sensor: (parent sensor or None, number of rotational coordinates between them, joint names)}: each
    sensor's nearest instrumented ancestor body (a second sensor on the same body joins the first with 0)."""
    body_of = {s: s[:-4] for s in sensors}   # calibrate's rule: <body>_imu
    body_sensor: dict = {}
    for s in sensors:
        body_sensor.setdefault(body_of[s], s)
    out = {}
    for s in sensors:
        body = body_of[s]
        if body_sensor[body] != s:
            out[s] = (body_sensor[body], 0, [])
            continue
        parent, coords = _chain_to_parent(model, body, body_sensor)
        out[s] = (parent, len(coords), sorted({model.coordinates[c].joint for c in coords}))
    return out


def _chain_to_parent(model: Model, body: str, body_sensor: dict, keep=None) -> tuple[str | None, list[int]]:
    """Walking from ``body`` towards ground: the sensor of the first instrumented ancestor body (None when there
    is none) and the independent rotational coordinates passed on the way (a coupler's dependent counted as
    its independent; only those in ``keep`` when given), in the order met."""
    from imukin.model.elements import OP_ROT
    dep = {cp.dependent: cp.independent for cp in model.couplers}
    i = model.frame_index(f"/bodyset/{body}")
    coords: list[int] = []
    while i >= 0:
        node = model.nodes[i]
        if node.kind == "body" and node.body != body and node.body in body_sensor:
            return body_sensor[node.body], coords
        for op in node.ops:
            if op.kind == OP_ROT and op.coord is not None and op.coord >= 0:
                c = int(op.coord)
                while c in dep:
                    c = int(dep[c])
                if (keep is None or c in keep) and c not in coords:
                    coords.append(c)
        i = node.parent
    return None, coords


def _ground_orientations(table, settings, sensors, idx):
    R_so = space_fixed_xyz(settings.sensor_to_opensim_rad)
    q = table.orientations(sensors)[idx]
    return {s: R_so @ quat_to_matrix(q[:, k]) for k, s in enumerate(sensors)}


def refine_sensor_headings(model: Model, table: ImuTable, settings: CalibrationSettings,
                           sensors: list[str] | None = None, movement_s: tuple[float, float] | None = None,
                           max_frames: int = 200, weights=None, use_raw: bool = True) -> SensorHeadingRefinement:
    """6D data: every sensor's earth frame has its own heading, which no static pose reveals. Find one heading
    offset per sensor (the base IMU's, or else the first sensor's, stays 0; the common heading is the base-IMU
    correction):

    - where the table has gyroscopes and accelerometers, each sensor's heading relative to its parent sensor's
      from the acceleration of the joint centre between them (:func:`joint_centre_heading`, any joint,
      3-DOF hips and lumbar included);
    - without an accelerometer estimate (``use_raw`` False, no raw signals, or a joint centre that did not move),
      the offsets minimising the mean IK cost over the movement (a coarse grid, then Powell's method), for the
      sensors with a joint of fewer than 3 DOF at or below them that moved over 15 deg (the static pose ties a
      heading to the mounting, and a knee cannot follow a turned thigh-shank pair);
    - the others (a torso above a 3-DOF lumbar joint without raw signals; no movement): not observable, named in a
      warning with the joint, and given their parent's heading (``unobserved``)."""
    import dataclasses
    import warnings
    from scipy.optimize import minimize
    from imukin.calibration.joint_heading import joint_centre_heading
    sensors = sensors or table.names
    idx = _movement_frames(table, settings, movement_s, max_frames)
    fixed = settings.base_imu if settings.base_imu in sensors else sensors[0]
    tree = _sensor_tree(model, sensors)
    notes: list[str] = []
    # every sensor's heading from the joint-centre accelerations, outwards from the fixed sensor
    t = table.time_s
    start = t[idx[0]]
    full = np.flatnonzero((t >= start) & (t <= t[idx[-1]]))
    raw = {s for s in sensors if use_raw and table.sensors[s].acc_m_s2 is not None
           and table.sensors[s].gyr_rad_s is not None}
    G = _ground_orientations(table, settings, sensors, full)
    acc_heading: dict = {fixed: 0.0}
    # the tree rooted at the fixed sensor (edges are undirected for the headings)
    adj: dict = {s: [] for s in sensors}
    for s, (p, n, js) in tree.items():
        if p is not None:
            adj[s].append((p, n, js))
            adj[p].append((s, n, js))
    order, seen, edge_n, parent_of, joint_of, why = [fixed], {fixed}, {}, {}, {}, {}
    k = 0
    while k < len(order):
        a = order[k]
        k += 1
        for b, n, js in adj[a]:
            if b in seen:
                continue
            seen.add(b)
            order.append(b)
            edge_n[b], parent_of[b], joint_of[b] = n, a, "+".join(js) or "(same body)"
            acc_heading[b] = None
            if a in raw and b in raw and acc_heading.get(a) is not None:
                try:
                    jh = joint_centre_heading(G[a], table.sensors[a].gyr_rad_s[full], table.sensors[a].acc_m_s2[full],
                                              G[b], table.sensors[b].gyr_rad_s[full], table.sensors[b].acc_m_s2[full],
                                              table.rate_hz, joint=joint_of[b])
                    acc_heading[b] = acc_heading[a] + jh.theta_rad
                    notes.append(f"{b}: heading {np.degrees(jh.theta_rad):+.2f} deg relative to {a} from the "
                                 f"accelerations of joint {joint_of[b]} (residual {jh.residual_m_s2:.2f} m/s^2)")
                except InputError as e:
                    why[b] = e.message
    for s in sensors:   # sensors not connected to the fixed one (another tree): left at 0
        acc_heading.setdefault(s, 0.0)
    # Without an accelerometer estimate a heading is found on the movement (IK cost) when a joint with fewer than
    # 3 DOF at or below the sensor moved: the static pose ties a heading to the mounting, and a knee cannot follow a
    # turned thigh-shank pair. Otherwise (a torso above a 3-DOF lumbar joint, or no movement) it is not
    # observable: named, and tied to its parent's heading.
    def moved(b):
        Rr = np.einsum("nji,njk->nik", G[parent_of[b]], G[b])
        Rr = np.einsum("ji,njk->nik", Rr[0], Rr)
        ang = np.degrees(np.arccos(np.clip((np.trace(Rr, axis1=1, axis2=2) - 1) / 2, -1, 1)))
        return np.nanpercentile(ang, 98) >= 15.0
    desc = {s: [] for s in sensors}
    for c in order[1:]:
        p_ = parent_of[c]
        while p_ is not None:
            desc[p_].append(c)
            p_ = parent_of.get(p_)
    tied, unobserved = {}, []
    for b in order[1:]:
        if acc_heading[b] is not None:
            continue
        seen_by = [c for c in [b] + desc[b] if edge_n[c] < 3 and acc_heading[c] is None and moved(c)]
        if seen_by:
            continue
        a = parent_of[b]
        if b in why:
            msg = f"{b}: {why[b]}; its heading is taken as {a}'s"
        elif edge_n[b] >= 3 and not any(edge_n[c] < 3 for c in desc[b]):
            msg = (f"heading of {b} relative to {a} is not observable: joined only by 3-DOF joint {joint_of[b]}, "
                   "any relative rotation is a joint angle; give its gyroscope and accelerometer data (fuse raw "
                   f"signals) or use a magnetometer. Its heading is taken as {a}'s")
        else:
            msg = (f"heading of {b} relative to {a} is not observable: no joint with fewer than 3 DOF at or below "
                   f"joint {joint_of[b]} moved over 15 deg; walk, or flex the knees and ankles. Its heading is taken "
                   f"as {a}'s")
        warnings.warn(msg, stacklevel=2)
        notes.append(msg)
        unobserved.append(b)
        tied[b] = a
    # (accelerometer estimates are kept as they are: refining them on the IK cost as well moved the shank and foot
    # headings 10-15 deg away on simulated VQF-fused walking, and the joint angles got worse)
    free = [s for s in order if s != fixed and acc_heading[s] is None and s not in tied]
    base_x = {s: (v or 0.0) for s, v in acc_heading.items() if s != fixed}

    def full_h(x):
        h = dict(base_x)
        h.update(zip(free, x))
        for b in order:
            if b in tied:
                h[b] = h.get(tied[b], 0.0)
        return h
    evals = [0]

    def run(x):
        evals[0] += 1
        st = dataclasses.replace(settings, sensor_heading_rad=full_h(x))
        return _residual(model, table, st, sensors, idx, None, weights)

    def f(x):
        return run(x)[0]

    x0 = np.array([base_x[s] for s in free])
    # no accelerometer estimate: coarse search per sensor first (headings of 6D filters can be anywhere)
    for j, s in enumerate(free):
        grid = np.radians(np.arange(-180, 180, 30.0))
        vals = []
        for g in grid:
            x = x0.copy()
            x[j] = g
            vals.append(f(x))
        x0[j] = grid[int(np.argmin(vals))]
    if free:
        r = minimize(f, x0, method="Powell", options={"xtol": 1e-4, "ftol": 1e-12, "maxfev": 4000})
        x = np.asarray(r.x)
    else:
        x = x0
    out = full_h(np.asarray(x, float))
    out = {s: float((v + np.pi) % (2 * np.pi) - np.pi) for s, v in out.items()}
    _, before, _ = _residual(model, table, settings, sensors, idx, None, weights)
    _, after, cal = _residual(model, table, dataclasses.replace(settings, sensor_heading_rad=out), sensors, idx,
                              None, weights)
    return SensorHeadingRefinement(cal, out, before, after, int(idx.size), evals[0], notes, unobserved)
