"""OpenSense's own IK solver, reproduced: Simbody's Assembler driving IPOPT, frame by frame.

OpenSim 4.6's IMUInverseKinematicsTool does not find the minimum of its cost;
it runs Simbody's ``Assembler`` (IPOPT, accuracy 1e-4) once per frame from the
previous frame's pose and keeps wherever IPOPT stops. Two things follow that no
exact solver reproduces: on many frames OpenSense stops short of the minimum,
and coordinates no sensor moves (arms in a lower-limb IMU set) drift towards
the middle of their range at a rate set by IPOPT's barrier parameter.

:class:`OpenSenseIK` poses the problem exactly as the Assembler hands it to
IPOPT and solves it with IPOPT (``cyipopt``) with the options Simbody sets:

- variables: every coordinate of the model, in Simbody's mobilizer order;
  bounds on clamped coordinates (±inf otherwise);
- equality constraints: locked coordinates (and the translations OpenSense
  locks) at their default values, then each CoordinateCouplerConstraint;
- objective: OpenSense's cost, gradient analytic (Simbody's
  ``OrientationSensors`` goal, to round-off);
- ``tol``/``dual_inf_tol``/``compl_inf_tol``/``acceptable_*`` = accuracy,
  ``constr_viol_tol`` = accuracy/10, ``mu_strategy adaptive``,
  ``hessian_approximation limited-memory`` with 50 pairs, ``max_iter 3000``
  (Simbody ``InteriorPointOptimizer`` and ``Assembler::initialize``);
- ``mu_min`` = min(tol, compl_inf_tol)/(barrier_tol_factor+1), the default of
  the 2006 IPOPT that Simbody bundles (newer IPOPT defaults to 1e-11, which
  changes the barrier path and with it the drift of unobserved coordinates);
- the first frame is assembled from the default pose and then tracked again,
  as ``IMUInverseKinematicsTool`` does.

On OpenSim's own example (7.25-15 s) this gives OpenSense's angles to 1e-5 deg
on every coordinate, arms included, and its cost to 1e-11 on every frame.
Where OpenSense's path is decided by round-off (the subject standing still,
solved from the default pose: a 1e-12 rad change of the start moves the first
seconds by degrees, and OpenSim itself run with its setup file's -1.570796
instead of -pi/2 differs from its own reference by up to 2.8 deg there) no
implementation can match it bit for bit; the paths join again once the
subject moves. See docs/benchmarks.md.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from numba import njit

from imukin.errors import InputError
from imukin.ik import kernels
from imukin.ik.solver import IKResult, IKSettings, OrientationIK, _as_matrices, missing_data_notes
from imukin.model import Model

__all__ = ["OpenSenseSolverSettings", "OpenSenseIK", "simbody_q_order", "ipopt_problem"]


@dataclass(frozen=True)
class OpenSenseSolverSettings:
    """IPOPT settings of OpenSim 4.6's IMU IK (defaults are OpenSense's).

    accuracy: IPOPT tol (IMUInverseKinematicsTool fixes 1e-4);
    constraint_tolerance: None = accuracy/10 (Simbody's default);
    max_iterations: per frame; lbfgs_history: limited-memory pairs.
    """

    accuracy: float = 1e-4
    constraint_tolerance: float | None = None
    max_iterations: int = 3000
    lbfgs_history: int = 50

    def __post_init__(self):
        if not (self.accuracy > 0):
            raise InputError("OpenSenseSolverSettings.accuracy must be > 0")
        if self.max_iterations < 1 or self.lbfgs_history < 1:
            raise InputError("OpenSenseSolverSettings.max_iterations and lbfgs_history must be >= 1")

    def ipopt_options(self) -> dict:
        acc = float(self.accuracy)
        ctol = float(self.constraint_tolerance) if self.constraint_tolerance else acc / 10
        barrier_tol_factor = 10.0  # IPOPT default, as in Simbody's copy
        return {"tol": acc, "dual_inf_tol": acc, "constr_viol_tol": ctol, "compl_inf_tol": acc,
                "acceptable_tol": acc, "acceptable_dual_inf_tol": acc, "acceptable_constr_viol_tol": ctol,
                "acceptable_compl_inf_tol": acc, "max_iter": int(self.max_iterations), "mu_strategy": "adaptive",
                "hessian_approximation": "limited-memory", "limited_memory_max_history": int(self.lbfgs_history),
                "mu_min": acc / (barrier_tol_factor + 1), "print_level": 0, "sb": "yes"}


@njit(cache=True)
def _constraints(q, locked, qdef, cp_dep, cp_ind, cp_fn, cp_scale, fn_bp0, fn_nbp, fn_bp, fn_row0, fn_coefs,
                 fn_orig, pos, out, J):
    """Equality constraints in Simbody's order (locks, then couplers dep - scale*f(ind)) and their Jacobian
    rows for the couplers (the lock rows are constant)."""
    nl = locked.shape[0]
    for r in range(nl):
        out[r] = q[locked[r]] - qdef[locked[r]]
    for k in range(cp_dep.shape[0]):
        v, d = kernels.fn_eval(cp_fn[k], q[cp_ind[k]], fn_bp0, fn_nbp, fn_bp, fn_row0, fn_coefs, fn_orig)
        out[nl + k] = q[cp_dep[k]] - cp_scale[k] * v
        J[nl + k, pos[cp_dep[k]]] = 1.0
        J[nl + k, pos[cp_ind[k]]] = -cp_scale[k] * d


def ipopt_problem(n: int, m: int, objective, gradient, constraints, jacobian, lb, ub, options: dict, it: list):
    """A cyipopt problem as Simbody's InteriorPointOptimizer poses it: n variables in [lb, ub], m equality
    constraints c(x) = 0 with a dense Jacobian (row-major, m*n values); ``it[0]`` holds the iteration count
    after a solve. ``objective(x) -> f``, ``gradient(x) -> (n,)``, ``constraints(x) -> (m,)``,
    ``jacobian(x) -> (m*n,)``."""
    import cyipopt

    rows, cols = np.nonzero(np.ones((m, n))) if m else (np.zeros(0, int), np.zeros(0, int))

    class _Problem:
        def objective(self, x):
            return objective(x)

        def gradient(self, x):
            return gradient(x)

        def constraints(self, x):
            return constraints(x)

        def jacobian(self, x):
            return jacobian(x)

        def jacobianstructure(self):
            return rows, cols

        def intermediate(self, alg_mod, iter_count, *a):
            it[0] = iter_count
            return True

    nlp = cyipopt.Problem(n=n, m=m, problem_obj=_Problem(), lb=lb, ub=ub, cl=np.zeros(m), cu=np.zeros(m))
    for k, v in options.items():
        nlp.add_option(k, v)
    return nlp


def simbody_q_order(model: Model) -> np.ndarray:
    """Coordinate indices in Simbody's q order: mobilized bodies level by level from ground
    (OpenSim's multibody graph), each joint's coordinates in model order."""
    nodes = model.nodes

    def body_depth(i: int) -> int:
        d = 0
        while i >= 0:
            if nodes[i].kind == "body":
                d += 1
            i = nodes[i].parent
        return d

    cm = model.compiled()
    depth = np.full(len(model.coordinates), 10**6)
    for n in range(len(nodes)):
        for o in range(cm.node_op0[n], cm.node_op1[n]):
            c = int(cm.op_coord[o])
            if c >= 0:
                depth[c] = min(depth[c], body_depth(n))
    return np.argsort(depth, kind="stable")


class OpenSenseIK:
    """OpenSense's IK answers, frame by frame, with OpenSense's solver (see module docstring).

    ``OpenSenseIK(model, sensors, weights).solve(time_s, orientations)`` takes
    the same inputs as :class:`~imukin.ik.OrientationIK` and returns the same
    :class:`~imukin.ik.IKResult`. Needs ``cyipopt`` (IPOPT). Speed is
    OpenSense's order (IPOPT per frame); use OrientationIK for the exact
    minimum at ~100x that speed.
    """

    def __init__(self, model: Model, sensor_names: list[str], weights: dict[str, float] | None = None,
                 settings: OpenSenseSolverSettings | None = None):
        try:
            import cyipopt  # noqa: F401
        except ImportError:  # pragma: no cover - a declared dependency
            raise InputError("the OpenSense solver needs IPOPT", hint="pip install cyipopt-wheels") from None
        self.model = model
        self.settings = settings or OpenSenseSolverSettings()
        # the exact solver's set-up gives the sensor chains, weights and validation
        self._exact = OrientationIK(model, sensor_names, weights, IKSettings(unobserved="default"))
        self.sensor_names = self._exact.sensor_names
        self.weights = self._exact.weights
        self.ignored_weights = self._exact.ignored_weights
        n = len(model.coordinates)
        self.order = simbody_q_order(model)
        self.q_default = np.array([c.default for c in model.coordinates], dtype=float)
        lock = [i for i in self.order if model.coordinates[i].locked
                or model.coordinates[i].motion_type == "translational"]
        self.locked = np.array(lock, dtype=np.int64)
        lb = np.array([c.range[0] if c.clamped else -np.inf for c in model.coordinates])
        ub = np.array([c.range[1] if c.clamped else np.inf for c in model.coordinates])
        self.lbx, self.ubx = lb[self.order], ub[self.order]
        self.n_cons = len(self.locked) + len(model.couplers)
        self._n = n
        self._build()

    # ------------------------------------------------------------------ set-up
    def _build(self):
        n, m, order = self._n, self.n_cons, self.order
        ex = self._exact
        cm = ex.cm
        allv = np.arange(n, dtype=np.int64)
        ei = np.zeros(0, dtype=np.int64)
        ef = np.zeros(0)
        Rg = np.zeros((len(self.model.nodes), 3, 3))
        axG = np.zeros((cm.op_kind.shape[0], 3))
        dfn = np.zeros(cm.op_kind.shape[0])
        E = np.zeros((n, n))
        g = np.zeros(n)
        H = np.zeros((n, n))
        ang = np.zeros(len(self.sensor_names))
        q = np.zeros(n)
        state = self._state = {"Rm": None, "valid": None}
        args = (ex.sens_node, ex.sens_ops, ex.active, cm.node_parent, cm.node_op0, cm.node_op1, cm.op_kind,
                cm.op_axis, cm.op_R, cm.op_coord, cm.op_fn, cm.fn_bp0, cm.fn_nbp, cm.fn_bp, cm.fn_row0,
                cm.fn_coefs, cm.fn_orig, ei, ei, ei, ef, Rg, axG, dfn, E, g, H, ang)
        w = self.weights
        locked = self.locked
        pos = np.empty(n, dtype=np.int64)
        pos[order] = np.arange(n)
        qdef = self.q_default
        cons_v = np.zeros(m)
        J = np.zeros((m, n))
        for r, i in enumerate(locked):
            J[r, pos[i]] = 1.0
        fn = (cm.fn_bp0, cm.fn_nbp, cm.fn_bp, cm.fn_row0, cm.fn_coefs, cm.fn_orig)
        last = {"x": None, "f": 0.0}

        def evaluate(x):
            """Cost, gradient, constraints and their Jacobian at x, once per distinct x (IPOPT asks for
            f and g, then their derivatives, at the same points)."""
            x = np.asarray(x, dtype=float)
            if last["x"] is not None and np.array_equal(x, last["x"]):
                return
            q[order] = x
            last["f"], _ = kernels._evaluate(q, allv, state["Rm"], state["valid"], w, *args, True)
            _constraints(q, locked, qdef, cm.cp_dep, cm.cp_ind, cm.cp_fn, cm.cp_scale, *fn, pos, cons_v, J)
            last["x"] = x.copy()

        self._last = last

        self._iter = [0]
        self._nlp = ipopt_problem(
            n, m, lambda x: (evaluate(x), last["f"])[1], lambda x: (evaluate(x), g[order])[1],
            lambda x: (evaluate(x), cons_v.copy())[1], lambda x: (evaluate(x), J.ravel().copy())[1],
            self.lbx, self.ubx, self.settings.ipopt_options(), self._iter)

    # ------------------------------------------------------------------ solve
    def _ipopt(self, x0, Rm, valid):
        self._state["Rm"], self._state["valid"] = Rm, valid
        self._last["x"] = None  # new measurements: nothing cached applies
        x, info = self._nlp.solve(np.array(x0, dtype=float))
        status = {0: "Solve_Succeeded", 1: "Solved_To_Acceptable_Level"}.get(int(info["status"]),
                                                                             f"IPOPT status {info['status']}")
        return np.asarray(x, dtype=float), int(self._iter[0]), status

    def solve(self, time_s: np.ndarray, orientations: np.ndarray, q0: np.ndarray | None = None,
              progress=None) -> IKResult:
        """Every frame as OpenSense solves it: assemble at the first frame from ``q0``
        (default: the model's default pose), then track each frame from the previous result.

        time_s (N,); orientations (N, S, 4) quaternions or (N, S, 3, 3) matrices,
        sensor-to-ground in the model's ground frame. Frames whose sensors cannot
        observe every coordinate (:meth:`OrientationIK.solvable`) are NaN, and the
        next frame is assembled from the default pose again (OpenSense would carry
        the last pose on); frames where IPOPT does not succeed keep IPOPT's last
        point and are listed in ``result.notes``.
        """
        time_s = np.asarray(time_s, dtype=float)
        Rm, valid = _as_matrices(orientations, self.sensor_names)
        N = Rm.shape[0]
        if time_s.shape[0] != N:
            raise InputError(f"time has {time_s.shape[0]} rows, orientations {N}")
        if N == 0:
            raise InputError("no frames to solve")
        n, order = self._n, self.order
        q = self.q_default.copy() if q0 is None else np.asarray(q0, dtype=float).copy()
        if q.shape != (n,) or not np.all(np.isfinite(q)):
            raise InputError(f"q0 must be {n} finite coordinate values (model order, rad / m), got shape {q.shape}")
        q_out = np.empty((N, n))
        its = np.zeros(N, dtype=np.int64)
        failed = []
        ok = self._exact.solvable(valid)
        x = q[order]
        first = True
        for i in range(N):
            if not ok[i]:  # too few sensors to observe every coordinate: NaN, and a fresh start after the gap
                q_out[i] = np.nan
                if not first:
                    x, first = self.q_default[order].copy(), True
                if progress is not None and ((i + 1) % 100 == 0 or i + 1 == N):
                    progress(i + 1, N)
                continue
            else:
                if first:  # IMUInverseKinematicsTool: assemble(s0) at times[0], then track(times[0])
                    x, _, _ = self._ipopt(x, Rm[i], valid[i])
                    first = False
                x_new, it, status = self._ipopt(x, Rm[i], valid[i])
                its[i] = it
                if status not in ("Solve_Succeeded", "Solved_To_Acceptable_Level"):
                    failed.append((float(time_s[i]), status))
                if np.all(np.isfinite(x_new)):
                    x = x_new
            q_out[i, order] = x
            if progress is not None and ((i + 1) % 100 == 0 or i + 1 == N):
                progress(i + 1, N)
        cost, ang = self._exact.cost(np.where(ok[:, None], q_out, self.q_default), orientations)
        cost = np.where(ok, cost, np.nan)
        ang = np.where(ok[:, None], ang, np.nan)
        missing, notes = missing_data_notes(time_s, valid, self.sensor_names, ~ok)
        if not self.n_cons:
            notes.append("the model has no locked, coupled or translational coordinate: Simbody then uses L-BFGS "
                         "instead of IPOPT, so OpenSense's early stops may differ from these")
        res = IKResult(time_s, q_out, self.model.coordinate_names, self._exact.rotational.copy(),
                       list(self.sensor_names), ang, cost, its,
                       [c.name for i, c in enumerate(self.model.coordinates) if i not in set(self.locked.tolist())
                        and not self.model.dependent[i]], list(self._exact.unobserved), notes, ~ok, missing)
        if failed:
            res.notes.append(f"IPOPT did not succeed on {len(failed)} frame(s) (first at {failed[0][0]:.3f} s: "
                             f"{failed[0][1]}); OpenSense would stop there")
            warnings.warn(res.notes[-1], RuntimeWarning, stacklevel=2)
        return res
