"""Marker-based inverse kinematics: OpenSim's InverseKinematicsTool problem, solved to its minimum.

The cost per frame is the one Simbody's Assembler minimises for OpenSim (``Markers`` goal with weight 1,
one ``QValue`` goal per coordinate task, the system constraints as a goal when ``constraint_weight`` is
finite)::

    C(q) = sum_i w_i |p_i(q) - o_i|^2 / (2 sum_i w_i)  +  sum_j v_j (q_j - t_j)^2 / 2  [+ c |qerr|^2 / 2]

over the markers present on that frame (a NaN marker leaves the cost and the weight sum, never counts as
a zero error: OpenSim issue #2058). Clamped coordinates are bounds (``restrictQ``); with
``constraint_weight`` = inf (OpenSim's default) locked coordinates stay at their default and coupled ones
follow their CoordinateCouplerConstraint exactly; with a finite weight c those constraints are penalties
c (q - q_lock)^2 / 2 and c (q_dep - s f(q_ind))^2 / 2, as Simbody treats them. A coordinate task on a
locked coordinate locks it outright (OpenSim's ``lockQ``). Translations are free.

Each frame is solved by the bounded Levenberg-Marquardt core shared with orientation IK
(:mod:`imukin.ik.marker_kernels`), warm-started from the previous frame; the first frame starts from the
model's default pose, as OpenSim assembles. OpenSim stops its optimizer at ``accuracy``; this solver goes
to the minimum, so its cost is at or below OpenSim's on every frame.

Missing markers: coordinates that the markers present on a frame (and the coordinate tasks) do not
determine, at full rank, are held at the previous frame's value inside the solve (where OpenSim's
optimizer leaves them: their gradient is zero) and reported: NaN in the result on that frame with
``undetermined="nan"`` (the default), the held value with ``"hold"``; either way ``MarkerIKResult.held``
marks them and a warning names the frames.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from imukin.errors import InputError, close_names
from imukin.io.table import MotionTable
from imukin.ik import marker_kernels as mk
from imukin.ik.solver import _stretch_text, stretches
from imukin.model import Model
from imukin.model.elements import OP_ROT, OP_TRANS

__all__ = ["MarkerIKSettings", "CoordinateTask", "MarkerIK", "MarkerIKResult", "StreamingMarkerIK",
           "UNIT_RATIO_LIMIT"]

#: a median model-to-data marker distance this many times the data's own size (or 1/this) is a unit mix-up
UNIT_RATIO_LIMIT = 30.0


@dataclass
class MarkerIKSettings:
    """Solver settings.

    constraint_weight: OpenSim's ``constraint_weight`` (inf: locked and coupled coordinates exact; finite:
    their constraint errors become a penalty with this weight); accuracy: OpenSim's ``accuracy`` (its
    optimizer's stopping tolerance; kept for the record: this solver converges to ``tolerance``);
    max_iterations: LM iterations per frame; tolerance: step [rad or m] at which a frame has converged;
    undetermined: what the result holds for coordinates a frame's markers cannot determine: "nan" or
    "hold" (the previous frame's value).
    """

    constraint_weight: float = np.inf
    accuracy: float = 1e-5
    max_iterations: int = 100
    tolerance: float = 1e-6
    undetermined: str = "nan"

    def __post_init__(self):
        if self.undetermined not in ("nan", "hold"):
            raise InputError(f"MarkerIKSettings.undetermined must be 'nan' or 'hold', not {self.undetermined!r}")
        if not (self.constraint_weight > 0):
            raise InputError(f"constraint_weight must be > 0 (inf for strict constraints), got "
                             f"{self.constraint_weight}")
        if self.max_iterations < 1:
            raise InputError("MarkerIKSettings.max_iterations must be >= 1")


@dataclass
class CoordinateTask:
    """Track coordinate ``name`` with ``weight``: at its model default (value None), at ``value`` [rad or m],
    or along a time series ``time_s`` (K,), ``values`` (K,) [rad or m] (OpenSim's from_file, interpolated at
    the marker frames)."""

    name: str
    weight: float
    value: float | None = None
    time_s: np.ndarray | None = None
    values: np.ndarray | None = None

    def targets(self, default: float, time_s: np.ndarray) -> np.ndarray:
        """Target (N,) at time_s."""
        if self.values is not None:
            t = np.asarray(self.time_s, float)
            v = np.asarray(self.values, float)
            if t.size < 2:
                return np.full(len(time_s), float(v[0]) if v.size else np.nan)
            if np.any(time_s < t[0] - 1e-9) or np.any(time_s > t[-1] + 1e-9):
                raise InputError(f"coordinate task '{self.name}': the coordinate data cover {t[0]:.4f}-{t[-1]:.4f} s, "
                                 f"the markers {time_s[0]:.4f}-{time_s[-1]:.4f} s")
            from scipy.interpolate import make_interp_spline
            k = min(5, t.size - 1) | 1  # OpenSim fits a quintic GCV spline; odd degree, interpolating
            return make_interp_spline(t, v, k=k)(np.asarray(time_s, float))
        return np.full(len(time_s), default if self.value is None else float(self.value))


@dataclass
class MarkerIKResult:
    """Marker IK output.

    q: (N, n_coord) [rad, m], all model coordinates in model order (NaN where undetermined with
    ``undetermined="nan"``); marker_names: the M markers tracked (data order); errors_m: (N, M) distance
    model-to-data marker [m], NaN where the data marker is absent; locations_m: (N, M, 3) model markers in
    ground [m]; present: (N, M); cost: (N,) the cost minimised; total_squared_error_m2, rms_m, max_m: (N,)
    over the present markers (unweighted, as OpenSim's _ik_marker_errors.sto, but the RMS divides by the
    markers present, not by all of them); held: (N, n_coord) coordinates the frame could not determine;
    at_limits: coordinates at a bound of their range on some frame; notes: warnings for the user.
    """

    time_s: np.ndarray
    q: np.ndarray
    coordinate_names: list[str]
    rotational: np.ndarray
    marker_names: list[str]
    errors_m: np.ndarray
    locations_m: np.ndarray
    present: np.ndarray
    cost: np.ndarray
    iterations: np.ndarray
    free: list[str]
    held: np.ndarray
    unobserved: list[str] = field(default_factory=list)
    at_limits: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def n_frames(self) -> int:
        return int(self.time_s.shape[0])

    @property
    def total_squared_error_m2(self) -> np.ndarray:
        return np.nansum(np.where(self.present, self.errors_m, 0.0) ** 2, axis=1)

    @property
    def rms_m(self) -> np.ndarray:
        n = self.present.sum(axis=1)
        out = np.full(n.shape, np.nan)
        np.divide(self.total_squared_error_m2, n, out=out, where=n > 0)
        return np.sqrt(out)

    @property
    def max_m(self) -> np.ndarray:
        e = np.where(self.present, self.errors_m, -np.inf)
        m = e.max(axis=1) if e.shape[1] else np.full(e.shape[0], -np.inf)
        return np.where(np.isfinite(m), m, np.nan)

    def to_motion(self, name: str = "ik") -> MotionTable:
        """Coordinates as OpenSim writes its IK .mot (inDegrees=yes): Rotational coordinates in degrees, the
        rest (translations [m], Coupled ones) as they are, which is how OpenSim's Storage reads them back."""
        vals = self.q.copy()
        vals[:, self.rotational] = np.degrees(vals[:, self.rotational])
        return MotionTable(self.time_s.copy(), list(self.coordinate_names), vals, in_degrees=True, name=name)

    def errors_table(self) -> MotionTable:
        """OpenSim's ``<trial>_ik_marker_errors.sto``: total_squared_error [m^2], marker_error_RMS [m],
        marker_error_max [m] per frame (present markers only)."""
        vals = np.column_stack([self.total_squared_error_m2, self.rms_m, self.max_m])
        return MotionTable(self.time_s.copy(), ["total_squared_error", "marker_error_RMS", "marker_error_max"],
                           vals, in_degrees=False, name="Model Marker Errors from IK")

    def locations_table(self) -> MotionTable:
        """OpenSim's ``<trial>_ik_model_marker_locations.sto``: <marker>_tx/_ty/_tz [m] per frame."""
        labels = [f"{m}_{a}" for m in self.marker_names for a in ("tx", "ty", "tz")]
        return MotionTable(self.time_s.copy(), labels, self.locations_m.reshape(self.n_frames, -1).copy(),
                           in_degrees=False, name="Model Marker Locations from IK")

    def coordinate(self, name: str, degrees: bool = True) -> np.ndarray:
        k = self.coordinate_names.index(name)
        v = self.q[:, k]
        return np.degrees(v) if degrees and self.rotational[k] else v.copy()


def _marker_array(positions_m, n_markers: int) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(positions_m, dtype=float)
    if p.ndim != 3 or p.shape[1:] != (n_markers, 3):
        raise InputError(f"marker positions must be (N, {n_markers}, 3) [m], got {p.shape}")
    f = np.isfinite(p)
    valid = f[..., 0] & f[..., 1] & f[..., 2]  # (faster than .all(axis=2) over an axis of 3)
    out = np.array(p, order="C")
    out[~valid] = 0.0
    return out, valid


class MarkerIK:
    """Marker IK for one model and a set of weighted markers.

    ``MarkerIK(model, {"R.ASIS": 10.0, ...}, coordinate_tasks=[CoordinateTask("mtp_angle_r", 1000)])``;
    ``.solve(time_s, positions_m (N, M, 3) [m], marker_names)``. Markers with weight 0 are not tracked
    (OpenSim's ``apply=false`` drops them); data columns not in ``marker_weights`` are ignored, as OpenSim
    ignores markers without a task.
    """

    def __init__(self, model: Model, marker_weights: dict[str, float], coordinate_tasks=(),
                 settings: MarkerIKSettings | None = None):
        self.model = model
        self.settings = st = settings or MarkerIKSettings()
        weights = {str(k): float(v) for k, v in dict(marker_weights).items()}
        if not weights:
            raise InputError("no markers to track", hint="give marker weights (an IKTaskSet with IKMarkerTasks)")
        unknown = [m for m in weights if m not in set(model.marker_names)]
        if unknown:
            raise InputError(_unknown_text("marker", unknown, model.marker_names, f"model '{model.name}'"),
                             path=model.source)
        bad = [m for m, w in weights.items() if not (np.isfinite(w) and w >= 0)]
        if bad:
            raise InputError(f"marker weight of {', '.join(bad)} is not a finite number >= 0")
        self.marker_weights = {m: w for m, w in weights.items() if w > 0}
        if not self.marker_weights:
            raise InputError("every marker weight is 0: no marker is tracked")
        self.tasks = list(coordinate_tasks)
        names = model.coordinate_names
        for t in self.tasks:
            if t.name not in names:
                raise InputError(_unknown_text("coordinate", [t.name], names, f"model '{model.name}'"),
                                 path=model.source)
            if not (np.isfinite(t.weight) and t.weight >= 0):
                raise InputError(f"coordinate task '{t.name}': weight must be a finite number >= 0, got {t.weight}")
        self.cm = cm = model.compiled()
        strict = not np.isfinite(st.constraint_weight)
        self.strict = strict
        n = cm.n_coord
        coords = model.coordinates
        task_names = {t.name for t in self.tasks if t.weight > 0}
        # locked coordinates: a task on one locks it outright (lockQ); otherwise the lock is a constraint
        self.locked_exact = {i for i, c in enumerate(coords) if c.locked and (strict or c.name in task_names)}
        dependent = model.dependent if strict else np.zeros(n, bool)
        # marker chains (all markers of the model: the tracked set is chosen per solve)
        self._chain_ops: dict[str, list[int]] = {}
        for m in model.marker_names:
            node = model.marker_frame(m)
            chain = []
            i = int(node)
            while i >= 0:
                chain.append(i)
                i = int(model.nodes[i].parent)
            self._chain_ops[m] = [o for nd in chain[::-1] for o in range(cm.node_op0[nd], cm.node_op1[nd])
                                  if cm.op_kind[o] in (OP_ROT, OP_TRANS) and cm.op_coord[o] >= 0]
        moved = {int(cm.op_coord[o]) for m in self.marker_weights for o in self._chain_ops[m]}
        observed = set(moved) | {names.index(t) for t in task_names}
        if not strict:
            observed |= {i for i, c in enumerate(coords) if c.locked and c.name not in task_names}
        changed = True
        while changed and strict:
            changed = False
            for dep, ind in zip(cm.cp_dep, cm.cp_ind):
                if int(dep) in observed and int(ind) not in observed:
                    observed.add(int(ind))
                    changed = True
        if not strict:  # a penalised coupler ties its two coordinates
            for dep, ind in zip(cm.cp_dep, cm.cp_ind):
                if int(dep) in observed or int(ind) in observed:
                    observed |= {int(dep), int(ind)}
        free, lb, ub = [], [], []
        self.unobserved = []
        for i, c in enumerate(coords):
            if dependent[i] or i in self.locked_exact:
                continue
            if i not in observed:
                self.unobserved.append(c.name)
                continue
            free.append(i)
            lb.append(c.range[0] if c.clamped else -np.inf)
            ub.append(c.range[1] if c.clamped else np.inf)
        self.free = np.array(free, dtype=np.int64)
        self.lb = np.array(lb, float)
        self.ub = np.array(ub, float)
        self.q_start = model.default_q.copy()
        # coordinate goals: the tasks, plus (finite constraint weight) the locks as penalties
        self._qt = [(names.index(t.name), t) for t in self.tasks if t.weight > 0 and names.index(t.name)
                    not in self.locked_exact]
        self._lock_pen = ([] if strict else
                          [i for i, c in enumerate(coords) if c.locked and i not in self.locked_exact])
        self.rotational = np.array([c.opensim_motion_type == "rotational" for c in coords])
        self._jac_cache: dict[tuple, np.ndarray] = {}
        self._und_cache: dict[tuple, np.ndarray] = {}

    # ----------------------------------------------------------------- set-up for a marker list
    def _plan(self, marker_names: list[str]):
        """Tracked columns of the data and the kernel arrays for them."""
        marker_names = list(marker_names)
        dup = sorted({m for m in marker_names if marker_names.count(m) > 1}) if len(set(marker_names)) < len(
            marker_names) else []
        if dup:
            raise InputError(f"marker name(s) {', '.join(dup)} appear more than once in the data")
        cols = [k for k, m in enumerate(marker_names) if m in self.marker_weights]
        tracked = [marker_names[k] for k in cols]
        return cols, tracked

    def _kernel_arrays(self, tracked: list[str]):
        key = ("arrays", tuple(tracked))
        if key not in self._jac_cache:
            self._jac_cache[key] = self._make_kernel_arrays(tracked)
        return self._jac_cache[key]

    def _make_kernel_arrays(self, tracked: list[str]):
        model, cm = self.model, self.cm
        mk_node = np.array([model.marker_frame(m) for m in tracked], dtype=np.int64)
        mk_loc = np.array([model.marker(m).location_m for m in tracked], float).reshape(-1, 3)
        ops = [self._chain_ops[m] for m in tracked]
        L = max([len(o) for o in ops] + [1])
        mk_ops = -np.ones((len(ops), L), dtype=np.int64)
        for i, o in enumerate(ops):
            mk_ops[i, :len(o)] = o
        active = np.array(sorted(model.chain_nodes([int(n) for n in mk_node])), dtype=np.int64)
        w = np.array([self.marker_weights[m] for m in tracked], float)
        # structure of dq/dx: the free coordinates each coordinate depends on (itself, or through couplers)
        fidx = {int(c): k for k, c in enumerate(self.free)}
        nz: dict[int, set[int]] = {c: {k} for c, k in fidx.items()}
        if self.strict:
            for dep, ind in zip(cm.cp_dep, cm.cp_ind):  # evaluation order: independents first
                nz[int(dep)] = set(nz.get(int(ind), set()))
        Z = max([len(v) for v in nz.values()] + [1])
        coord_nz = -np.ones((cm.n_coord, Z), dtype=np.int64)
        for c, v in nz.items():
            coord_nz[c, :len(v)] = sorted(v)
        cols = [sorted({k for o in self._chain_ops[m] for k in nz.get(int(cm.op_coord[o]), ())}) for m in tracked]
        C = max([len(c) for c in cols] + [1])
        mk_cols = -np.ones((len(cols), C), dtype=np.int64)
        for i, c in enumerate(cols):
            mk_cols[i, :len(c)] = c
        return w, mk_node, np.ascontiguousarray(mk_loc), mk_ops, mk_cols, coord_nz, active

    def _model_args(self):
        cm = self.cm
        if self.strict:
            cp = (cm.cp_dep, cm.cp_ind, cm.cp_fn, cm.cp_scale)
            pen = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
        else:
            cp = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
            pen = (cm.cp_dep, cm.cp_ind, cm.cp_fn, cm.cp_scale)
        return (cm.node_parent, cm.node_op0, cm.node_op1, cm.op_kind, cm.op_axis, cm.op_R, cm.op_p, cm.op_coord,
                cm.op_fn, cm.fn_bp0, cm.fn_nbp, cm.fn_bp, cm.fn_row0, cm.fn_coefs, cm.fn_orig, *cp, *pen)

    def _goals(self, time_s: np.ndarray):
        """Coordinate goals: (coord (G,), targets (N, G), weights (G,))."""
        model = self.model
        N = len(time_s)
        coords, vals, ws = [], [], []
        for i, t in self._qt:
            coords.append(i)
            vals.append(t.targets(float(self.q_start[i]), time_s))
            ws.append(t.weight)
        for i in self._lock_pen:
            coords.append(i)
            vals.append(np.full(N, float(model.default_q[i])))
            ws.append(self.settings.constraint_weight)
        qv = np.column_stack(vals) if vals else np.zeros((N, 0))
        return np.array(coords, np.int64), np.ascontiguousarray(qv, dtype=float), np.array(ws, float)

    # ------------------------------------------------------------------ determination
    def _jacobian(self, tracked: tuple[str, ...]) -> np.ndarray:
        """(M, 3, F) d(marker)/d(free coordinate) at a generic pose (finite differences; once for all the
        weighted markers, rows picked per marker list)."""
        if tracked not in self._jac_cache:
            if "all" not in self._jac_cache:
                f = self.free
                q = self.q_start.copy()
                q[f] = np.clip(q[f] + 0.0737, self.lb, self.ub)
                h = 1e-6
                Q = np.tile(q, (len(f) + 1, 1))
                Q[1 + np.arange(len(f)), f] += h
                Q = self.model.complete(Q) if self.strict else Q
                P = self.model.marker_positions(Q, list(self.marker_weights))  # (F+1, M, 3)
                self._jac_cache["all"] = np.transpose((P[1:] - P[0]) / h, (1, 2, 0))
            row = {m: k for k, m in enumerate(self.marker_weights)}
            self._jac_cache[tracked] = self._jac_cache["all"][[row[m] for m in tracked]]
        return self._jac_cache[tracked]

    def _goal_rows(self) -> np.ndarray:
        """Rows of the coordinate goals (and coupler penalties) over the free coordinates."""
        if "goal_rows" not in self._jac_cache:
            self._jac_cache["goal_rows"] = self._make_goal_rows()
        return self._jac_cache["goal_rows"]

    def _make_goal_rows(self) -> np.ndarray:
        fidx = {int(c): k for k, c in enumerate(self.free)}
        rows = []
        E = np.zeros((self.cm.n_coord, len(self.free)))
        for k, c in enumerate(self.free):
            E[c, k] = 1.0
        if self.strict:  # dependents through the couplers (their slopes at a generic pose do not matter here)
            for dep, ind in zip(self.cm.cp_dep, self.cm.cp_ind):
                E[dep] += E[ind]
        for i, _ in self._qt:
            rows.append(E[i])
        for i in self._lock_pen:
            rows.append(E[i])
        if not self.strict:
            for dep, ind in zip(self.cm.cp_dep, self.cm.cp_ind):
                r = np.zeros(len(self.free))
                if int(dep) in fidx:
                    r[fidx[int(dep)]] = 1.0
                if int(ind) in fidx:
                    r[fidx[int(ind)]] -= 0.7
                rows.append(r)
        return np.array(rows).reshape(-1, len(self.free))

    def undetermined(self, tracked: list[str], present: np.ndarray) -> np.ndarray:
        """(N, F) free coordinates that the markers present (``present`` (N, M)) and the coordinate tasks
        do not determine: the null space of their stacked Jacobian (relative tolerance 1e-6) touches them."""
        present = np.asarray(present, bool)
        N, F = present.shape[0], len(self.free)
        out = np.zeros((N, F), bool)
        if F == 0 or N == 0:
            return out
        J = self._jacobian(tuple(tracked))
        G = self._goal_rows()
        if present.all():  # the common case, without sorting the frames
            pats, inv = present[:1], np.zeros(N, np.int64)
        else:
            pats, inv = np.unique(present, axis=0, return_inverse=True)
        for k, pat in enumerate(pats):
            key = (tuple(tracked), pat.tobytes())
            und = self._und_cache.get(key)
            if und is None:
                A = np.vstack([J[pat].reshape(-1, F), G])
                # null space from the eigenvectors of A^T A (F x F; singular values squared)
                ev, V = np.linalg.eigh(A.T @ A) if A.shape[0] else (np.zeros(F), np.eye(F))
                null = V[:, ev <= 1e-12 * max(ev.max(), 1e-300)]
                und = (np.abs(null).max(axis=1) > 1e-8) if null.shape[1] else np.zeros(F, bool)
                self._und_cache[key] = und
            out[inv.reshape(-1) == k] = und
        return out

    # ----------------------------------------------------------------------- checks
    def check_units(self, positions_m: np.ndarray, tracked: list[str], present: np.ndarray, where=None) -> None:
        """A model-to-data scale ~1000x off (mm read as m, or m as mm) is an error naming the likely unit."""
        P = np.asarray(positions_m, float)
        if P.size == 0 or not present.any():
            return
        rows = np.linspace(0, P.shape[0] - 1, min(P.shape[0], 50)).astype(np.int64)  # a sample of frames is enough
        data_size = mk.data_size(np.ascontiguousarray(P), np.ascontiguousarray(present, dtype=np.bool_), rows)
        if not np.isfinite(data_size):  # no marker on the sampled frames
            return
        key = ("size", tuple(tracked))
        if key not in self._jac_cache:
            Pm = self.model.marker_positions(self.q_start[None], tracked)[0]
            self._jac_cache[key] = np.median(np.linalg.norm(Pm - Pm.mean(axis=0), axis=1))
        model_size = self._jac_cache[key]
        if not (np.isfinite(data_size) and data_size > 0 and model_size > 0):
            return
        ratio = data_size / model_size
        if ratio > UNIT_RATIO_LIMIT or ratio < 1.0 / UNIT_RATIO_LIMIT:
            guess = ("the data look like millimetres read as metres" if ratio > 1 else
                     "the data look like metres read as millimetres")
            raise InputError(f"the marker data are {ratio:.3g} times the model's size: {guess} (a unit problem)",
                             path=where, hint="check the Units of the marker file (mm or m) or the model's scale")

    # ----------------------------------------------------------------------- solving
    def solve(self, time_s, positions_m, marker_names, q0: np.ndarray | None = None, progress=None,
              source=None) -> MarkerIKResult:
        """Solve every frame in order, each warm-started from the previous one.

        time_s (N,) [s]; positions_m (N, M, 3) [m] in the model's ground frame, NaN where a marker is
        absent; marker_names (M,) the data's columns (those without a weight are ignored); q0 (n_coord,)
        the first frame's start (default: the model's default pose). ``progress(done, total)`` is called
        between chunks of frames. ``source`` (a path) names the data in errors.
        """
        time_s = np.asarray(time_s, float)
        marker_names = list(marker_names)
        P = np.asarray(positions_m, float)
        if P.ndim != 3 or P.shape[1:] != (len(marker_names), 3):
            raise InputError(f"marker positions must be (N, {len(marker_names)}, 3) [m], got {P.shape}", path=source)
        if time_s.shape[0] != P.shape[0]:
            raise InputError(f"time has {time_s.shape[0]} rows, the markers {P.shape[0]}", path=source)
        cols, tracked = self._plan(marker_names)
        notes: list[str] = []
        absent = [m for m in self.marker_weights if m not in set(marker_names)]
        obs, valid = _marker_array(P[:, cols], len(cols))
        seen = valid.any(axis=0)
        never = [m for k, m in enumerate(tracked) if not seen[k]]
        gone = absent + never
        if gone:
            notes.append(f"warning: {len(gone)} weighted marker(s) have no data in the whole trial and are not "
                         f"tracked: {', '.join(gone)}")
        keep = [k for k, m in enumerate(tracked) if m not in set(never)]
        tracked = [tracked[k] for k in keep]
        obs, valid = np.ascontiguousarray(obs[:, keep]), np.ascontiguousarray(valid[:, keep])
        if not tracked:
            raise InputError("none of the weighted markers is in the data", path=source,
                             hint=_unknown_text("marker", list(self.marker_weights), marker_names, "the data",
                                                only_hint=True))
        if gone:
            full = self.undetermined(list(self.marker_weights), np.ones((1, len(self.marker_weights)), bool))[0]
            now = self.undetermined(tracked, np.ones((1, len(tracked)), bool))[0]
            lost = [self.model.coordinates[self.free[k]].name for k in np.flatnonzero(now & ~full)]
            if lost:
                raise InputError(f"too few markers remain: without {', '.join(gone)} the markers cannot determine "
                                 f"{', '.join(lost)}", path=source,
                                 hint="check the marker names in the data or drop those tasks")
        self.check_units(obs, tracked, valid, where=source)
        w, mk_node, mk_loc, mk_ops, mk_cols, coord_nz, active = self._kernel_arrays(tracked)
        qt_c, qt_v, qt_w = self._goals(time_s)
        N, M = obs.shape[0], len(tracked)
        und = self.undetermined(tracked, valid)
        st = self.settings
        start = self.q_start.copy() if q0 is None else np.asarray(q0, float).copy()
        q_out = np.full((N, self.cm.n_coord), np.nan)
        err = np.full((N, M), np.nan)
        loc = np.full((N, M, 3), np.nan)
        cost = np.full(N, np.nan)
        its = np.zeros(N, np.int64)
        margs = self._model_args()
        pen_w = float(st.constraint_weight) if not self.strict else 0.0
        chunk = max(1, min(N, 200)) if progress else max(N, 1)
        q = start
        for a in range(0, N, chunk):
            b = min(N, a + chunk)
            mk.solve_sequence(q, self.free, self.lb, self.ub, und[a:b], obs[a:b], valid[a:b], w, mk_node, mk_loc,
                              mk_ops, mk_cols, coord_nz, qt_c, qt_v[a:b], qt_w, pen_w, active, *margs, st.max_iterations,
                              st.tolerance, q_out[a:b], err[a:b], loc[a:b], cost[a:b], its[a:b])
            q = q_out[b - 1].copy()
            if progress:
                progress(b, N)
        held = np.zeros((N, self.cm.n_coord), bool)
        held[:, self.free] = und
        if self.strict:  # a dependent follows its independent
            for dep, ind in zip(self.cm.cp_dep, self.cm.cp_ind):
                held[:, dep] |= held[:, ind]
        if held.any():
            rows = held.any(axis=1)
            names = [self.model.coordinates[i].name for i in np.flatnonzero(held.any(axis=0))]
            what = "NaN in the result" if st.undetermined == "nan" else "held at the previous frame's value"
            notes.append(f"warning: on {int(rows.sum())} of {N} frame(s) the markers present cannot determine "
                         f"{', '.join(names)} ({what}): {_stretch_text(stretches(time_s, rows))}")
            if st.undetermined == "nan":
                q_out[held] = np.nan
        some = ~valid.all(axis=0)
        gaps = {m: stretches(time_s, ~valid[:, k]) for k, m in enumerate(tracked) if some[k]}
        gaps = {m: g for m, g in gaps.items() if g}
        if gaps:
            notes.append(f"warning: {len(gaps)} marker(s) missing on some frames (left out of those frames' cost): "
                         + "; ".join(f"{m} on {sum(n for *_, n in g)} frame(s): {_stretch_text(g, 2)}"
                                     for m, g in list(gaps.items())[:8])
                         + (f"; and {len(gaps) - 8} more markers" if len(gaps) > 8 else ""))
        at_limits = self._at_limits(q_out)
        for n_ in notes:
            warnings.warn(n_, stacklevel=2)
        return MarkerIKResult(time_s, q_out, self.model.coordinate_names, self.rotational.copy(), tracked, err, loc,
                              valid, cost, its, [self.model.coordinates[i].name for i in self.free], held,
                              list(self.unobserved), at_limits, notes)

    def warm_up(self, marker_names: list[str] | None = None, streaming: bool = True) -> None:
        """Load (or compile) the numba kernels, on the model's own markers in its default pose, so that a timed
        solve afterwards measures solving only. ``marker_names``: the data's columns (the set-up for them is
        then made here, once, and not in the timed solve); ``streaming``: load the streaming kernel too."""
        names = list(self.marker_weights) if marker_names is None else list(marker_names)
        _, tracked = self._plan(names)
        P = np.full((3, len(names), 3), np.nan)
        if tracked:
            pos = self.model.marker_positions(np.repeat(self.q_start[None], 3, axis=0), tracked)
            P[:, [k for k, m in enumerate(names) if m in self.marker_weights]] = pos
        else:
            names = list(self.marker_weights)
            P = self.model.marker_positions(np.repeat(self.q_start[None], 3, axis=0), names)
        series = [t for _, t in self._qt if t.values is not None and len(t.values)]
        t0 = max([float(np.asarray(t.time_s)[0]) for t in series] + [0.0])
        t1 = min([float(np.asarray(t.time_s)[-1]) for t in series] + [t0 + 0.02])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            self.solve(np.linspace(t0, max(t0, t1), 3), P, names)
            if streaming:
                self.streaming(marker_names=names, time_s=t0).update(P[0])

    def _at_limits(self, q: np.ndarray) -> dict[str, int]:
        out = {}
        for k, i in enumerate(self.free):
            lo, hi = self.lb[k], self.ub[k]
            if np.isfinite(lo) or np.isfinite(hi):
                v = q[:, i]
                n = int(np.count_nonzero((v <= lo + 1e-9) | (v >= hi - 1e-9)))
                if n:
                    out[self.model.coordinates[i].name] = n
        return out

    def cost(self, q, positions_m, marker_names, time_s=None) -> np.ndarray:
        """The cost (N,) of given poses q (N, n_coord) against marker data (N, M, 3) [m] (the function solve()
        minimises; time_s for time-varying coordinate tasks)."""
        q = np.atleast_2d(np.asarray(q, float))
        cols, tracked = self._plan(list(marker_names))
        obs, valid = _marker_array(np.asarray(positions_m, float)[:, cols], len(cols))
        w = np.array([self.marker_weights[m] for m in tracked])
        Pm = self.model.marker_positions(q, tracked)
        d2 = np.where(valid, ((Pm - obs) ** 2).sum(axis=2), 0.0)
        ws = np.where(valid, w, 0.0).sum(axis=1)
        c = np.zeros(q.shape[0])
        np.divide((w * d2).sum(axis=1), 2 * ws, out=c, where=ws > 0)
        t = np.zeros(q.shape[0]) if time_s is None else np.asarray(time_s, float)
        qt_c, qt_v, qt_w = self._goals(t)
        for j, i in enumerate(qt_c):
            c += 0.5 * qt_w[j] * (q[:, i] - qt_v[:, j]) ** 2
        if not self.strict:
            for cp in self.model.couplers:
                c += 0.5 * self.settings.constraint_weight * (
                    q[:, cp.dependent] - cp.scale * cp.function(q[:, cp.independent])) ** 2
        return c

    def streaming(self, q0: np.ndarray | None = None, marker_names: list[str] | None = None,
                  time_s: float = 0.0) -> "StreamingMarkerIK":
        """One frame at a time: ``update(markers (M, 3) [m]) -> q`` (marker_names: the columns of those
        frames; default: the weighted markers in weight order)."""
        return StreamingMarkerIK(self, q0, marker_names, time_s)


class StreamingMarkerIK:
    """Marker IK one frame at a time, warm-started from the last: ``update(markers (M, 3) [m]) -> q (n_coord,)``.

    NaN markers leave that frame's cost; coordinates the present markers cannot determine stay where
    they were (``held`` says which, for the last frame). Time-varying coordinate tasks use ``time_s`` of
    the first frame (a streaming solve has no file of coordinates ahead of it)."""

    def __init__(self, ik: MarkerIK, q0=None, marker_names=None, time_s: float = 0.0):
        self.ik = ik
        names = list(ik.marker_weights) if marker_names is None else list(marker_names)
        self.cols, self.tracked = ik._plan(names)
        if not self.tracked:
            raise InputError("none of the weighted markers is among the streamed markers")
        self.n_markers = len(names)
        self.q = ik.q_start.copy() if q0 is None else np.asarray(q0, float).copy()
        (self._w, self._node, self._loc, self._ops, self._cols, self._nz,
         self._active) = ik._kernel_arrays(self.tracked)
        self._qt_c, qv, self._qt_w = ik._goals(np.array([float(time_s)]))
        self._qt_v = np.ascontiguousarray(qv[0])
        self._margs = ik._model_args()
        self._pen_w = float(ik.settings.constraint_weight) if not ik.strict else 0.0
        self.errors_m = np.full(len(self.tracked), np.nan)
        self.locations_m = np.full((len(self.tracked), 3), np.nan)
        self.held = np.zeros(len(ik.free), bool)
        self.cost = np.nan
        self.iterations = 0
        self._hold_cache: dict[bytes, np.ndarray] = {}
        self._n = 0  # frames solved (the first starts cold)
        self._prev = None
        self._run = 0  # frames just before the next solved with every coordinate determined
        F = len(ik.free)
        self._H, self._D = np.zeros((F, F)), np.zeros(F)  # the last frame's Hessian (a start for the next)
        self._last_valid = None

    def update(self, markers_m: np.ndarray) -> np.ndarray:
        P = np.asarray(markers_m, float)
        if P.shape != (self.n_markers, 3):
            raise InputError(f"update() takes ({self.n_markers}, 3) marker positions [m], got {P.shape}")
        obs = P[self.cols]
        valid = np.isfinite(obs).all(axis=1)
        key = valid.tobytes()
        hold = self._hold_cache.get(key)
        if hold is None:
            hold = self._hold_cache[key] = self.ik.undetermined(self.tracked, valid[None])[0]
        self.held = hold
        obs = np.where(valid[:, None], obs, 0.0)
        st = self.ik.settings
        prev = self.q.copy()
        # as the batch solve: extrapolate only from frames solved with every coordinate determined (a frame
        # with missing markers holds a stale pose, and extrapolating from it throws the start far away)
        if self._run >= 2:
            f, keep = self.ik.free, ~hold
            self.q[f[keep]] = np.clip(2 * self.q[f[keep]] - self._prev[f[keep]], self.ik.lb[keep], self.ik.ub[keep])
        self.cost, self.iterations = mk.solve_frame(
            self.q, self.ik.free, self.ik.lb, self.ik.ub, hold, obs, valid, self._w, self._node, self._loc,
            self._ops, self._cols, self._nz, self._qt_c, self._qt_v, self._qt_w, self._pen_w, self._active, *self._margs,
            st.max_iterations, st.tolerance, self._run >= 1, self.errors_m, self.locations_m, self._H, self._D,
            self._run >= 2 and self._last_valid == key)
        self._last_valid = key
        self._n += 1
        self._run = 0 if hold.any() else self._run + 1
        self._prev = prev
        return self.q.copy()


def _unknown_text(kind: str, names: list[str], valid: list[str], where: str, only_hint: bool = False) -> str:
    parts = []
    for n in names[:6]:
        near = close_names(n, valid)
        parts.append(f"'{n}'" + (f" (closest: {', '.join(near)})" if near else ""))
    more = f" and {len(names) - 6} more" if len(names) > 6 else ""
    if only_hint:
        return f"weighted: {', '.join(parts)}{more}; the data have {', '.join(valid[:12])}" + \
            (" ..." if len(valid) > 12 else "")
    return f"{where} has no {kind} {', '.join(parts)}{more}"
