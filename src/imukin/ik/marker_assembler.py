"""OpenSim's own marker IK solver, reproduced: Simbody's Assembler and the optimizer it picks, frame by frame.

OpenSim 4.6's InverseKinematicsTool and MarkerPlacer do not find the minimum of their cost: they run
Simbody's ``Assembler`` once per frame (``assemble`` from the default pose on the first frame, then
``track`` from the previous frame's pose on every frame, the first included; MarkerPlacer ``assemble``
once) and keep wherever its optimizer stops at ``accuracy`` (MarkerPlacer: the AssemblySolver's default
1e-4, which it does not change). :class:`OpenSimMarkerIK` poses the problem as the Assembler does and
runs the optimizer Simbody's ``Optimizer`` picks for it:

- the goal: Simbody's ``Markers`` goal (weight 1), one ``QValue`` goal per coordinate task, and, with a
  finite ``constraint_weight``, the system constraints' errors (locks, couplers) times that weight, the
  cost :class:`imukin.ik.markers.MarkerIK` minimises;
- variables: every coordinate but those a coordinate task on a locked coordinate locks (``lockQ``),
  in Simbody's q order; coordinates nothing moves have a zero gradient and stay where they start;
- with equality constraints (``constraint_weight`` inf and a locked or coupled coordinate): IPOPT with
  Simbody's options (:func:`imukin.ik.assembler.ipopt_problem`, as OpenSense's replica);
- without, and without a clamped coordinate: Simbody's own L-BFGS, step for step
  (:mod:`imukin.ik.simbody_lbfgs`; gait2354 is this case);
- without, but with a clamped coordinate: Simbody's L-BFGS-B 2.1 (``factr`` 1e7, ``pgtol`` = accuracy),
  NOT reproduced: scipy's L-BFGS-B 3.0 run to ``pgtol`` = accuracy stands in (with factr it stops far
  short of where Simbody's gets), and the result's notes say so.

Simbody's short cuts are kept: a frame whose goal at its start is below (accuracy/10)^2 is not solved,
and ``assemble`` keeps its start when its optimizer made the goal worse.
"""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np

from imukin.errors import InputError
from imukin.ik import marker_kernels as mk
from imukin.ik.assembler import OpenSenseSolverSettings, _constraints, ipopt_problem, simbody_q_order
from imukin.ik.markers import MarkerIK, MarkerIKResult, MarkerIKSettings, _marker_array
from imukin.ik.simbody_lbfgs import lbfgs
from imukin.model import Model

__all__ = ["OpenSimMarkerIK", "SOLVER_NAMES"]

#: what each algorithm is called in summaries
SOLVER_NAMES = {"lbfgs": "Simbody's L-BFGS", "lbfgsb": "L-BFGS-B", "ipopt": "IPOPT"}


class OpenSimMarkerIK:
    """OpenSim's marker IK answers, frame by frame, with OpenSim's solver (see the module docstring).

    Same constructor and ``solve`` as :class:`imukin.ik.markers.MarkerIK` (whose checks, notes and
    undetermined-coordinate report it shares); ``settings.accuracy`` is OpenSim's ``accuracy``.
    ``algorithm``: "lbfgs", "lbfgsb" or "ipopt", the optimizer Simbody uses for this problem.
    """

    def __init__(self, model: Model, marker_weights: dict[str, float], coordinate_tasks=(),
                 settings: MarkerIKSettings | None = None):
        self.exact = ex = MarkerIK(model, marker_weights, coordinate_tasks, settings)
        self.settings = st = ex.settings
        if not (st.accuracy > 0):
            raise InputError(f"accuracy must be > 0, got {st.accuracy}")
        self.model = model
        coords = model.coordinates
        strict = ex.strict
        # a coordinate task on a locked coordinate locks it (lockQ: not a variable); other locks are constraints
        task_locked = {t.name for t in ex.tasks if t.weight > 0}
        self.lock_cons = [i for i, c in enumerate(coords) if c.locked and c.name not in task_locked] if strict else []
        self.coupler_cons = list(range(len(model.couplers))) if strict else []
        if self.lock_cons or self.coupler_cons:
            self.algorithm = "ipopt"   # every coordinate a variable, the constraints as equalities
            self._var = MarkerIK(model, marker_weights, coordinate_tasks, replace(st, constraint_weight=1.0))
        else:
            self._var = ex
            clamped = any(c.clamped for i, c in enumerate(coords) if i not in ex.locked_exact)
            self.algorithm = "lbfgsb" if clamped else "lbfgs"
        var = self._var
        pos = {int(c): k for k, c in enumerate(simbody_q_order(model))}
        self._perm = np.array(sorted(range(len(var.free)), key=lambda k: pos[int(var.free[k])]), dtype=np.int64)
        self.free = var.free[self._perm]          # the variables, Simbody's q order
        self.lb, self.ub = var.lb[self._perm], var.ub[self._perm]

    @property
    def solver_name(self) -> str:
        return SOLVER_NAMES[self.algorithm]

    def warm_up(self, marker_names: list[str] | None = None, streaming: bool = False) -> None:
        """Load the compiled kernels (those of the exact solve, which this one shares) before a timed solve."""
        self.exact.warm_up(marker_names, streaming=streaming)

    # ------------------------------------------------------------------ one frame
    def _frame_fg(self, q, obs, valid, karr, qt, pen_w, margs, scratch):
        """f, g over the variables (Simbody order) at x, q (n_coord,) updated in place."""
        var, free, perm = self._var, self._var.free, self._perm
        w, mk_node, mk_loc, mk_ops, mk_cols, coord_nz, active = karr
        qt_c, qt_v, qt_w = qt
        Rg, pg, axG, orgG, dfn, ddfn, E, g, H, D, err, loc = scratch

        def fg(x, mode=1):
            q[self.free] = x
            cost, _ = mk.evaluate(q, free, obs, valid, w, mk_node, mk_loc, mk_ops, mk_cols, coord_nz, qt_c, qt_v,
                                  qt_w, pen_w, active, *margs, Rg, pg, axG, orgG, dfn, ddfn, E, g, H, D, err, loc,
                                  mode)
            return cost, g[perm].copy()
        del var
        return fg

    def _optimize(self, fg, x0, cons):
        """Run Simbody's optimizer from x0; returns (x, iterations, status)."""
        acc = float(self.settings.accuracy)
        if self.algorithm == "lbfgs":
            x, _, it, _, status = lbfgs(fg, x0, acc, m=50)
            return x, it, status
        if self.algorithm == "lbfgsb":
            # scipy's L-BFGS-B 3.0 with factr's relative-reduction stop crawls to a halt far short of where
            # Simbody's 2.1 gets (Rajagopal, accuracy 1e-9: 7.7 deg off OpenSim); run to pgtol alone it agrees
            # with OpenSim to 1.8e-4 deg there. Not Simbody's steps: the note in solve() says so.
            from scipy.optimize import minimize
            r = minimize(fg, x0, jac=True, method="L-BFGS-B", bounds=list(zip(self.lb, self.ub)),
                         options={"maxcor": 50, "ftol": 0.0, "gtol": acc,
                                  "maxiter": 100000, "maxfun": 1000000, "maxls": 20})
            return np.asarray(r.x, float), int(r.nit), "converged" if r.success else str(r.message)
        return cons(x0)

    def _ipopt(self, fg, q):
        """An IPOPT solve on this frame's goal with the locks and couplers as equality constraints."""
        var, cm = self._var, self._var.cm
        nx = len(self.free)
        pos = -np.ones(cm.n_coord, dtype=np.int64)
        pos[self.free] = np.arange(nx)
        locked = np.array([i for i in self.lock_cons if pos[i] >= 0], dtype=np.int64)
        keep = [k for k in self.coupler_cons if pos[cm.cp_dep[k]] >= 0 and pos[cm.cp_ind[k]] >= 0]
        cp = (cm.cp_dep[keep], cm.cp_ind[keep], cm.cp_fn[keep], cm.cp_scale[keep])
        m = len(locked) + len(keep)
        qdef = var.model.default_q
        cons_v = np.zeros(m)
        J = np.zeros((m, nx))
        for r, i in enumerate(locked):
            J[r, pos[i]] = 1.0
        fn = (cm.fn_bp0, cm.fn_nbp, cm.fn_bp, cm.fn_row0, cm.fn_coefs, cm.fn_orig)
        cache = {"x": None}

        def ev(x):
            x = np.asarray(x, float)
            if cache["x"] is None or not np.array_equal(x, cache["x"]):
                cache["f"], cache["g"] = fg(x)
                _constraints(q, locked, qdef, *cp, *fn, pos, cons_v, J)
                cache["x"] = x.copy()
            return cache

        it = [0]
        nlp = ipopt_problem(nx, m, lambda x: ev(x)["f"], lambda x: ev(x)["g"], lambda x: (ev(x), cons_v.copy())[1],
                            lambda x: (ev(x), J.ravel().copy())[1], self.lb, self.ub,
                            OpenSenseSolverSettings(accuracy=float(self.settings.accuracy)).ipopt_options(), it)

        def run(x0):
            x, info = nlp.solve(np.array(x0, float))
            status = {0: "converged", 1: "converged"}.get(int(info["status"]), f"IPOPT status {info['status']}")
            return np.asarray(x, float), int(it[0]), status
        return run

    # ----------------------------------------------------------------------- solving
    def solve(self, time_s, positions_m, marker_names, q0: np.ndarray | None = None, progress=None,
              source=None, assemble_only: bool = False) -> MarkerIKResult:
        """Every frame as OpenSim solves it: ``assemble`` at the first frame from q0 (default: the model's
        default pose), then ``track`` each frame (the first included) from the previous result;
        ``assemble_only``: one ``assemble`` per frame from q0 (MarkerPlacer's static pose).

        Inputs and result as :meth:`MarkerIK.solve`; ``result.iterations`` are the optimizer's, and a
        frame where it stopped on a failure (OpenSim keeps that point too) is listed in the notes."""
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")   # the checks and notes of the exact solve, re-issued below
            ref = self.exact.solve(time_s, positions_m, marker_names, q0=q0, source=source)
        time_s = np.asarray(time_s, float)
        marker_names = list(marker_names)
        tracked = ref.marker_names
        obs_all, valid_all = _marker_array(np.asarray(positions_m, float)[:, [marker_names.index(m) for m in tracked]],
                                           len(tracked))
        var = self._var
        karr = var._kernel_arrays(tracked)
        qt_c, qt_v, qt_w = var._goals(time_s)
        if self.algorithm == "ipopt":   # the tasks only: the constraints are equalities, not penalties
            G = len(var._qt)
            qt_c, qt_v, qt_w = qt_c[:G], np.ascontiguousarray(qt_v[:, :G]), qt_w[:G]
            pen_w = 0.0
        else:
            pen_w = 0.0 if var.strict else float(self.settings.constraint_weight)
        margs = var._model_args()
        cm = var.cm
        n_nodes, n_ops, nq, nf, M = cm.node_parent.shape[0], cm.op_kind.shape[0], cm.n_coord, len(var.free), len(tracked)
        scratch = (np.empty((n_nodes, 3, 3)), np.empty((n_nodes, 3)), np.zeros((n_ops, 3)), np.zeros((n_ops, 3)),
                   np.zeros(n_ops), np.zeros(n_ops), np.zeros((nq, nf)), np.zeros(nf), np.zeros((nf, nf)),
                   np.zeros(nf), np.empty(M), np.empty((M, 3)))
        N = len(time_s)
        start = self.model.default_q.copy() if q0 is None else np.asarray(q0, float).copy()
        q = start.copy()
        q_out = np.full((N, nq), np.nan)
        err = np.full((N, M), np.nan)
        loc = np.full((N, M, 3), np.nan)
        cost = np.full(N, np.nan)
        its = np.zeros(N, np.int64)
        failed: list[tuple[float, str]] = []
        tol2 = (float(self.settings.accuracy) / 10) ** 2
        first = True
        for i in range(N):
            fg = self._frame_fg(q, obs_all[i], valid_all[i], karr, (qt_c, qt_v[i], qt_w), pen_w, margs, scratch)
            cons = self._ipopt(fg, q) if self.algorithm == "ipopt" else None
            steps = []
            if assemble_only:
                q[:] = start
                steps = ["assemble"]
            elif first:
                steps = ["assemble", "track"]
            else:
                steps = ["track"]
            first = False
            x = q[self.free].copy()
            for kind in steps:
                f0, _ = fg(x)
                if f0 <= tol2:   # Simbody's short cut: already good enough
                    continue
                xn, it, status = self._optimize(fg, x, cons)
                its[i] += it
                if status != "converged":
                    failed.append((float(time_s[i]), status))
                fn_, _ = fg(xn)
                if kind == "assemble" and fn_ > f0:   # Assembler::assemble reverts when the goal got worse
                    continue
                x = xn
            cost[i], _ = fg(x, 0)
            err[i], loc[i] = scratch[10], scratch[11]
            q_out[i] = q
            if progress is not None and ((i + 1) % 100 == 0 or i + 1 == N):
                progress(i + 1, N)
        held = ref.held
        if self.settings.undetermined == "nan":
            q_out[held] = np.nan
        notes = list(ref.notes)
        if self.algorithm == "lbfgsb":
            notes.append("warning: with clamped coordinates and no equality constraint OpenSim uses Simbody's L-BFGS-B "
                         "2.1, which imukin does not reproduce step for step (scipy's L-BFGS-B, run to the projected-"
                         "gradient tolerance = accuracy, stands in): OpenSim's early stops may differ from these")
        if failed:
            notes.append(f"warning: OpenSim's optimizer stopped on a failure on {len(failed)} frame(s) (first at "
                         f"{failed[0][0]:.3f} s: {failed[0][1]}); the point it stopped at is kept, as OpenSim keeps it")
        for n_ in notes:
            warnings.warn(n_, stacklevel=2)
        return MarkerIKResult(time_s, q_out, self.model.coordinate_names, ref.rotational.copy(), tracked, err, loc,
                              valid_all, cost, its, list(ref.free), held, list(ref.unobserved),
                              self.exact._at_limits(q_out), notes)
