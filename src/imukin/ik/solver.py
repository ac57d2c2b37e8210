"""Orientation-based inverse kinematics on an OpenSim model (OpenSense's problem, solved exactly).

For each frame, minimise C(q) = sum_i w_i a_i^2 / (2 sum_i w_i), a_i the angle
between model sensor frame i and its measured orientation (OpenSense's IMU IK
cost); NaN measurements are skipped; clamped ranges are bounds; locked
coordinates stay at their default; coupled coordinates follow their
constraint; translations are locked as in OpenSense. Coordinates that move no
sensor are reported as unobserved and held (see :class:`IKSettings`).

Missing data (NaN orientations): a frame is solved only when the sensors it has
(weight > 0) still observe every coordinate the full sensor set observes, i.e.
the stacked Jacobian of their orientations has full rank in those coordinates
(:meth:`OrientationIK.solvable`). Other frames are NaN in the result (and the
.mot), never a pose carried over; after such a gap the solve restarts from the
start pose, as at the first frame. Each sensor's missing stretches and the
frames left unsolved are in ``IKResult.missing`` / ``unsolved`` and its notes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from imukin.errors import InputError
from imukin.io.table import MotionTable
from imukin.ik import kernels
from imukin.model import Model
from imukin.model.elements import OP_ROT
from imukin.rotation import quat_to_matrix
from imukin.rotation import rotation_angle

__all__ = ["IKSettings", "IKResult", "OrientationIK", "StreamingIK", "solve_orientation_ik", "stretches"]


@dataclass
class IKSettings:
    """Solver settings.

    max_iterations: LM iterations per frame; tolerance_rad: step size [rad] at
    which a frame has converged; unobserved: value of coordinates no sensor
    depends on: "default" (the model's default value) or "range_center" (the
    middle of a clamped range, where OpenSense's interior-point solver drifts
    them); lock_translations: hold translational coordinates at their
    defaults (OpenSense does).
    """

    max_iterations: int = 100
    tolerance_rad: float = 1e-8
    unobserved: str = "default"
    lock_translations: bool = True

    def __post_init__(self):
        if self.unobserved not in ("default", "range_center"):
            raise InputError(f"IKSettings.unobserved must be 'default' or 'range_center', not {self.unobserved!r}")
        if self.max_iterations < 1:
            raise InputError("IKSettings.max_iterations must be >= 1")


@dataclass
class IKResult:
    """IK output. q: (N, n_coord) in rad / m (all model coordinates, model order);
    errors_rad: (N, S) sensor orientation errors (NaN where no measurement);
    cost: (N,) OpenSense cost at the solution; iterations: (N,); notes: what
    the solver wants the user to know (frames held, frames not converged)."""

    time_s: np.ndarray
    q: np.ndarray
    coordinate_names: list[str]
    rotational: np.ndarray
    sensor_names: list[str]
    errors_rad: np.ndarray
    cost: np.ndarray
    iterations: np.ndarray
    free: list[str]
    unobserved: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    unsolved: np.ndarray | None = None
    missing: dict[str, list[tuple[float, float, int]]] = field(default_factory=dict)

    @property
    def n_unsolved(self) -> int:
        """Frames left NaN because their sensors could not observe every coordinate."""
        return 0 if self.unsolved is None else int(np.count_nonzero(self.unsolved))

    def to_motion(self, name: str = "ik") -> MotionTable:
        """Coordinates as a .mot table (inDegrees=yes) as OpenSim reads it back: coordinates whose OpenSim
        motion type is Rotational in degrees, the rest (translations [m], Coupled ones such as
        knee_angle_r_beta [rad]) as they are: OpenSim's Storage converts only Rotational columns."""
        vals = self.q.copy()
        vals[:, self.rotational] = np.degrees(vals[:, self.rotational])
        return MotionTable(self.time_s.copy(), list(self.coordinate_names), vals, in_degrees=True, name=name)

    def errors_table(self) -> MotionTable:
        """Per-sensor orientation errors [rad], OpenSense's ``_orientationErrors.sto`` layout."""
        return MotionTable(self.time_s.copy(), list(self.sensor_names), self.errors_rad.copy(), in_degrees=False,
                           name="OrientationErrors")

    def coordinate(self, name: str, degrees: bool = True) -> np.ndarray:
        k = self.coordinate_names.index(name)
        v = self.q[:, k]
        return np.degrees(v) if degrees and self.rotational[k] else v.copy()


def stretches(time_s: np.ndarray, mask: np.ndarray) -> list[tuple[float, float, int]]:
    """Runs of True in ``mask`` (N,) as (start time [s], end time [s], frames)."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.diff(m.astype(np.int8))
    a, b = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return [(float(time_s[i]), float(time_s[j - 1]), int(j - i)) for i, j in zip(a, b)]


def _stretch_text(st: list[tuple[float, float, int]], limit: int = 4) -> str:
    out = ", ".join(f"{t0:.3f}-{t1:.3f} s ({n} frame{'s' if n > 1 else ''})" for t0, t1, n in st[:limit])
    return out + (f" and {len(st) - limit} more" if len(st) > limit else "")


def missing_data_notes(time_s: np.ndarray, valid: np.ndarray, names: list[str], unsolved: np.ndarray
                       ) -> tuple[dict[str, list[tuple[float, float, int]]], list[str]]:
    """Each sensor's missing stretches and the summary lines for them and for the unsolved frames."""
    missing = {s: stretches(time_s, ~valid[:, k]) for k, s in enumerate(names)}
    missing = {s: v for s, v in missing.items() if v}
    notes = []
    none = ~valid.any(axis=1)
    if none.any() and len(names) > 1:
        notes.append(f"warning: no sensor has data on {int(none.sum())} frame(s): {_stretch_text(stretches(time_s, none))}")
    for k, s in enumerate(names):
        st = stretches(time_s, ~valid[:, k] & ~none) if len(names) > 1 else missing.get(s, [])
        if st:
            notes.append(f"warning: {s} has no data on {sum(n for *_, n in st)} "
                         f"{'more ' if none.any() and len(names) > 1 else ''}frame(s): {_stretch_text(st)}")
    n_bad = int(np.count_nonzero(unsolved))
    if n_bad:
        notes.append(f"warning: {n_bad} of {len(unsolved)} frame(s) not solved (NaN in the output): their sensors do "
                     f"not observe every coordinate: {_stretch_text(stretches(time_s, unsolved))}; the solve "
                     "restarts from the start pose after each such gap")
    return missing, notes


def _as_matrices(orientations: np.ndarray, names: list[str]) -> tuple[np.ndarray, np.ndarray]:
    o = np.asarray(orientations, dtype=float)
    if o.ndim == 3 and o.shape[-1] == 4:
        R = quat_to_matrix(o)
    elif o.ndim == 4 and o.shape[-2:] == (3, 3):
        R = o
    else:
        raise InputError(f"orientations must be (N, S, 4) quaternions or (N, S, 3, 3) matrices, got {o.shape}")
    if R.shape[1] != len(names):
        raise InputError(f"orientations have {R.shape[1]} sensors, {len(names)} names given")
    valid = np.all(np.isfinite(R), axis=(2, 3))
    R = np.where(valid[..., None, None], R, np.eye(3))
    return np.ascontiguousarray(R), valid


class OrientationIK:
    """Orientation IK for one model and a fixed set of sensors (frames of the model).

    ``OrientationIK(model, ["pelvis_imu", ...], weights={"pelvis_imu": 1.0})``;
    ``.solve(time_s, orientations)`` for a trial (sensor-to-ground quaternions
    (N, S, 4) already in the model's ground frame).
    """

    def __init__(self, model: Model, sensor_names: list[str], weights: dict[str, float] | None = None,
                 settings: IKSettings | None = None):
        self.model = model
        self.settings = settings or IKSettings()
        self.sensor_names = list(sensor_names)
        if not self.sensor_names:
            raise InputError("no sensors to track")
        missing = [s for s in self.sensor_names if not model.has_frame(s)]
        if missing:
            raise InputError(f"the model has no frame for sensor(s) {', '.join(missing)}", path=model.source,
                             hint="calibrate the model first (it adds <body>_imu frames) or rename the data columns")
        weights = weights or {}
        unknown = set(weights) - set(self.sensor_names)
        self.weights = np.array([float(weights.get(s, 1.0)) for s in self.sensor_names])
        if np.any(self.weights < 0) or not np.all(np.isfinite(self.weights)):
            raise InputError("orientation weights must be finite and >= 0")
        self.ignored_weights = sorted(unknown)
        if not np.any(self.weights > 0):
            raise InputError("every orientation weight is 0: no sensor is tracked",
                             hint="give at least one sensor a weight > 0")
        # a zero weight switches a sensor off, as in Simbody's OrientationSensors (only weight > 0 is active):
        # it leaves the cost, and coordinates that move only such sensors are unobserved
        self.untracked = [s for s, w in zip(self.sensor_names, self.weights) if w == 0]
        cm = model.compiled()
        self.cm = cm
        self.sens_node = np.array([model.frame_index(s) for s in self.sensor_names], dtype=np.int64)
        chains = []
        active = set()
        for n in self.sens_node:
            chain = []
            i = int(n)
            while i >= 0:
                chain.append(i)
                active.add(i)
                i = int(model.nodes[i].parent)
            chains.append(chain[::-1])
        self.active = np.array(sorted(active), dtype=np.int64)
        ops = [[o for node in ch for o in range(cm.node_op0[node], cm.node_op1[node]) if cm.op_kind[o] == OP_ROT]
               for ch in chains]
        L = max([len(o) for o in ops] + [1])
        self.sens_ops = -np.ones((len(ops), L), dtype=np.int64)
        for s, o in enumerate(ops):
            self.sens_ops[s, :len(o)] = o
        # which coordinates move a tracked sensor (directly or through a coupler)
        direct = {int(cm.op_coord[o]) for row, w in zip(ops, self.weights) if w > 0 for o in row}
        observed = set(direct)
        changed = True
        while changed:
            changed = False
            for dep, ind in zip(cm.cp_dep, cm.cp_ind):
                if int(dep) in observed and int(ind) not in observed:
                    observed.add(int(ind))
                    changed = True
        dependent = model.dependent
        free, lb, ub = [], [], []
        self.unobserved = []
        q0 = model.default_q.copy()
        for i, c in enumerate(model.coordinates):
            if dependent[i] or c.locked:
                continue
            if self.settings.lock_translations and c.motion_type == "translational":
                continue
            if i not in observed:
                self.unobserved.append(c.name)
                if self.settings.unobserved == "range_center" and c.clamped and np.all(np.isfinite(c.range)):
                    q0[i] = 0.5 * (c.range[0] + c.range[1])
                continue
            free.append(i)
            lb.append(c.range[0] if c.clamped else -np.inf)
            ub.append(c.range[1] if c.clamped else np.inf)
        self.free = np.array(free, dtype=np.int64)
        self.lb = np.array(lb, dtype=float)
        self.ub = np.array(ub, dtype=float)
        self.q_start = model.complete(q0)
        self._jac = None
        self._solvable_cache: dict[bytes, bool] = {}
        # the columns a .mot holds in degrees: OpenSim's Rotational coordinates, the ones its Storage converts
        # (a Coupled one such as knee_angle_r_beta stays in radians, as OpenSim writes and reads it)
        self.rotational = np.array([c.opensim_motion_type == "rotational" for c in model.coordinates])

    def _args(self):
        cm = self.cm
        return (self.sens_node, self.sens_ops, self.active, cm.node_parent, cm.node_op0, cm.node_op1, cm.op_kind,
                cm.op_axis, cm.op_R, cm.op_coord, cm.op_fn, cm.fn_bp0, cm.fn_nbp, cm.fn_bp, cm.fn_row0, cm.fn_coefs,
                cm.fn_orig, cm.cp_dep, cm.cp_ind, cm.cp_fn, cm.cp_scale)

    def _sensor_jacobian(self) -> np.ndarray:
        """(S, 3, F) d(sensor orientation)/d(free coordinate) at a generic pose (finite differences)."""
        if self._jac is None:
            q = self.q_start.copy()
            f = self.free
            q[f] = np.clip(q[f] + 0.0737, self.lb, self.ub)   # off the default pose (no special angles)
            h = 1e-6
            Q = np.tile(q, (len(f) + 1, 1))
            Q[1 + np.arange(len(f)), f] += h
            R, _ = self.model.forward_kinematics(self.model.complete(Q), self.sensor_names)  # (F+1, S, 3, 3)
            D = np.einsum("sji,fsjk->fsik", R[0], R[1:])          # R0^T R: small rotations
            w = 0.5 * np.stack([D[..., 2, 1] - D[..., 1, 2], D[..., 0, 2] - D[..., 2, 0],
                                D[..., 1, 0] - D[..., 0, 1]], axis=-1) / h   # (F, S, 3)
            self._jac = np.transpose(w, (1, 2, 0))
        return self._jac

    def solvable(self, valid: np.ndarray) -> np.ndarray:
        """(N,) whether each frame's present sensors (valid (N, S), weight > 0) observe every coordinate the
        whole sensor set observes: their stacked orientation Jacobian has the rank of the whole set's
        (relative tolerance 1e-6)."""
        valid = np.asarray(valid, bool) & (self.weights > 0)
        out = np.zeros(valid.shape[0], bool)
        if valid.shape[0] == 0:
            return out
        J = self._sensor_jacobian()

        def rank(pat):
            if not pat.any() or not self.free.size:
                return 0
            sv = np.linalg.svd(J[pat].reshape(-1, self.free.size), compute_uv=False)
            return int(np.count_nonzero(sv > 1e-6 * max(sv[0], 1e-300)))

        full = rank(self.weights > 0)
        pats, inv = np.unique(valid, axis=0, return_inverse=True)
        for k, pat in enumerate(pats):
            key = pat.tobytes()
            if key not in self._solvable_cache:
                self._solvable_cache[key] = bool(pat.any()) and rank(pat) == full
            out[inv.reshape(-1) == k] = self._solvable_cache[key]
        return out

    def solve(self, time_s: np.ndarray, orientations: np.ndarray, q0: np.ndarray | None = None,
              progress=None) -> IKResult:
        """Solve every frame in order, each warm-started from the previous one.

        time_s (N,); orientations (N, S, 4) quaternions or (N, S, 3, 3) matrices,
        sensor-to-ground in the model's ground frame; q0 (n_coord,) start of the
        first frame (default: the model's default pose). ``progress(done, total)``
        is called between chunks of frames. Frames whose sensors cannot observe every coordinate
        (:meth:`solvable`) are NaN; the frame after such a gap starts from the start pose again.
        """
        time_s = np.asarray(time_s, dtype=float)
        Rm, valid = _as_matrices(orientations, self.sensor_names)
        N = Rm.shape[0]
        if time_s.shape[0] != N:
            raise InputError(f"time has {time_s.shape[0]} rows, orientations {N}")
        start = self.q_start.copy() if q0 is None else np.asarray(q0, dtype=float).copy()
        n = self.cm.n_coord
        q_out = np.full((N, n), np.nan)
        ang = np.full((N, len(self.sensor_names)), np.nan)
        cost = np.full(N, np.nan)
        its = np.zeros(N, dtype=np.int64)
        ok = self.solvable(valid)
        chunk = max(1, min(N, 500)) if progress else max(N, 1)
        st = self.settings
        for t0, t1, m in stretches(np.arange(N, dtype=float), ok):
            q = start.copy()
            start = self.q_start  # after a gap: from the start pose, not the pose before the gap
            lo, hi = int(t0), int(t1) + 1
            for a in range(lo, hi, chunk):
                b = min(hi, a + chunk)
                kernels.solve_sequence(q, self.free, self.lb, self.ub, Rm[a:b], valid[a:b], self.weights,
                                       *self._args(), st.max_iterations, st.tolerance_rad, q_out[a:b], ang[a:b],
                                       cost[a:b], its[a:b])
                q = q_out[b - 1].copy()
                if progress:
                    progress(b, N)
        if progress and N and not ok[-1]:
            progress(N, N)
        missing, notes = missing_data_notes(time_s, valid, self.sensor_names, ~ok)
        return IKResult(time_s, q_out, self.model.coordinate_names, self.rotational.copy(), list(self.sensor_names),
                        ang, cost, its, [self.model.coordinates[i].name for i in self.free], list(self.unobserved),
                        notes, ~ok, missing)

    def cost(self, q: np.ndarray, orientations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """OpenSense cost (N,) and sensor errors (N, S) of given poses q (N, n_coord)."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        Rm, valid = _as_matrices(orientations, self.sensor_names)
        Rs, _ = self.model.forward_kinematics(self.model.complete(q), self.sensor_names)
        a = rotation_angle(np.einsum("nsij,nskj->nsik", Rs, Rm))
        a = np.where(valid, a, np.nan)
        w = np.where(valid, self.weights, 0.0)
        ws = w.sum(axis=1)
        c = np.full(ws.shape, np.nan)
        np.divide(np.nansum(w * a**2, axis=1), 2 * ws, out=c, where=ws > 0)
        return c, a

    def streaming(self, q0: np.ndarray | None = None) -> "StreamingIK":
        return StreamingIK(self, q0)


class StreamingIK:
    """One frame at a time, warm-started from the last: ``update(quats (S,4)) -> q (n_coord,)``."""

    def __init__(self, ik: OrientationIK, q0: np.ndarray | None = None):
        self.ik = ik
        self.q = ik.q_start.copy() if q0 is None else np.asarray(q0, float).copy()
        self._args = ik._args()
        self.errors_rad = np.full(len(ik.sensor_names), np.nan)
        self.cost = np.nan
        self.iterations = 0

    def update(self, quats: np.ndarray) -> np.ndarray:
        quats = np.asarray(quats, dtype=float)
        if quats.shape != (len(self.ik.sensor_names), 4):
            raise InputError(f"update() takes ({len(self.ik.sensor_names)}, 4) quaternions, got {quats.shape}")
        Rm, valid = _as_matrices(quats[None], self.ik.sensor_names)
        st = self.ik.settings
        self.cost, self.iterations = kernels.solve_frame(
            self.q, self.ik.free, self.ik.lb, self.ik.ub, Rm[0], valid[0], self.ik.weights, *self._args,
            st.max_iterations, st.tolerance_rad, self.errors_rad)
        return self.q.copy()

    def update_matrices(self, R: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """:meth:`update` without conversions or checks, for a caller that made them once (``imukin live``):
        R (S, 3, 3) C-contiguous float64 sensor-to-ground matrices (an absent sensor's row: any finite matrix),
        valid (S,) bool, the sensors present. Returns q (n_coord,) [rad, m]."""
        st = self.ik.settings
        self.cost, self.iterations = kernels.solve_frame(
            self.q, self.ik.free, self.ik.lb, self.ik.ub, R, valid, self.ik.weights, *self._args,
            st.max_iterations, st.tolerance_rad, self.errors_rad)
        return self.q.copy()


def solve_orientation_ik(model: Model, time_s, orientations, sensor_names, weights=None, settings=None) -> IKResult:
    """Functional form of ``OrientationIK(model, sensor_names, weights, settings).solve(time_s, orientations)``."""
    return OrientationIK(model, sensor_names, weights, settings).solve(time_s, orientations)
