"""numba kernels of the orientation IK solver.

The cost is OpenSense's, C(q) = sum_i w_i a_i(q)^2 / (2 sum_i w_i), with a_i the
angle of R_i(q) R_meas,i^T. Each frame is solved by bounded Levenberg-Marquardt:
residual r_i = log(R_i R_meas,i^T) in ground, Jacobian J_l^{-1}(r_i) J_i with J_i the
ground-frame angular Jacobian of sensor i (joint axes times function slopes, chained
through coordinate couplers), an active set for the clamped ranges. Frames are
warm-started from the previous solution, as OpenSense does.
"""

from __future__ import annotations

import numpy as np
from numba import njit

OP_FIXED, OP_ROT, OP_TRANS = 0, 1, 2


@njit(cache=True)
def fn_eval(f, u, fn_bp0, fn_nbp, fn_bp, fn_row0, fn_coefs, fn_orig):
    b0 = fn_bp0[f]
    lo = 0
    hi = fn_nbp[f]
    while lo < hi:
        mid = (lo + hi) // 2
        if fn_bp[b0 + mid] <= u:
            lo = mid + 1
        else:
            hi = mid
    row = fn_row0[f] + lo
    du = u - fn_orig[row]
    v = 0.0
    d = 0.0
    for k in range(fn_coefs.shape[1] - 1, -1, -1):
        d = d * du + v
        v = v * du + fn_coefs[row, k]
    return v, d


@njit(cache=True)
def fn_eval2(f, u, fn_bp0, fn_nbp, fn_bp, fn_row0, fn_coefs, fn_orig):
    """f(u), f'(u), f''(u) of function f."""
    b0 = fn_bp0[f]
    lo = 0
    hi = fn_nbp[f]
    while lo < hi:
        mid = (lo + hi) // 2
        if fn_bp[b0 + mid] <= u:
            lo = mid + 1
        else:
            hi = mid
    row = fn_row0[f] + lo
    du = u - fn_orig[row]
    v = 0.0
    d = 0.0
    dd = 0.0
    for k in range(fn_coefs.shape[1] - 1, -1, -1):
        dd = dd * du + 2.0 * d
        d = d * du + v
        v = v * du + fn_coefs[row, k]
    return v, d, dd


@njit(cache=True)
def _axis_rot(ax, ang, out):
    x, y, z = ax[0], ax[1], ax[2]
    c = np.cos(ang)
    s = np.sin(ang)
    C = 1.0 - c
    out[0, 0] = c + x * x * C
    out[0, 1] = x * y * C - z * s
    out[0, 2] = x * z * C + y * s
    out[1, 0] = y * x * C + z * s
    out[1, 1] = c + y * y * C
    out[1, 2] = y * z * C - x * s
    out[2, 0] = z * x * C - y * s
    out[2, 1] = z * y * C + x * s
    out[2, 2] = c + z * z * C


@njit(cache=True)
def _matmul3(A, B, out):
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@njit(cache=True)
def _copy33(A, out):
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, j]


@njit(cache=True)
def _logmap(E, r):
    """r = log(E) as rotation vector; returns angle in [0, pi] (Shepperd's quaternion)."""
    tr = E[0, 0] + E[1, 1] + E[2, 2]
    if tr > E[0, 0] and tr > E[1, 1] and tr > E[2, 2]:
        w = 0.5 * np.sqrt(max(1.0 + tr, 0.0))
        f = 0.25 / w
        x = (E[2, 1] - E[1, 2]) * f
        y = (E[0, 2] - E[2, 0]) * f
        z = (E[1, 0] - E[0, 1]) * f
    elif E[0, 0] >= E[1, 1] and E[0, 0] >= E[2, 2]:
        x = 0.5 * np.sqrt(max(1.0 + E[0, 0] - E[1, 1] - E[2, 2], 0.0))
        f = 0.25 / x
        w = (E[2, 1] - E[1, 2]) * f
        y = (E[0, 1] + E[1, 0]) * f
        z = (E[0, 2] + E[2, 0]) * f
    elif E[1, 1] >= E[2, 2]:
        y = 0.5 * np.sqrt(max(1.0 - E[0, 0] + E[1, 1] - E[2, 2], 0.0))
        f = 0.25 / y
        w = (E[0, 2] - E[2, 0]) * f
        x = (E[0, 1] + E[1, 0]) * f
        z = (E[1, 2] + E[2, 1]) * f
    else:
        z = 0.5 * np.sqrt(max(1.0 - E[0, 0] - E[1, 1] + E[2, 2], 0.0))
        f = 0.25 / z
        w = (E[1, 0] - E[0, 1]) * f
        x = (E[0, 2] + E[2, 0]) * f
        y = (E[1, 2] + E[2, 1]) * f
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    vn = np.sqrt(x * x + y * y + z * z)
    ang = 2.0 * np.arctan2(vn, w)
    if vn < 1e-300:
        r[0] = 2.0 * x
        r[1] = 2.0 * y
        r[2] = 2.0 * z
    else:
        s = ang / vn
        r[0] = x * s
        r[1] = y * s
        r[2] = z * s
    return ang


@njit(cache=True)
def rotations(q, active, node_parent, node_op0, node_op1, op_kind, op_axis, op_R, op_coord, op_fn,
              fn_bp0, fn_nbp, fn_bp, fn_row0, fn_coefs, fn_orig, Rg, axG, dfn):
    """Ground rotations Rg[n] of the active nodes; for ROT ops also the ground axis and f'(q)."""
    Rt = np.empty((3, 3))
    Rr = np.empty((3, 3))
    R = np.empty((3, 3))
    for a in range(active.shape[0]):
        n = active[a]
        p = node_parent[n]
        for i in range(3):
            for j in range(3):
                R[i, j] = (1.0 if i == j else 0.0) if p < 0 else Rg[p, i, j]
        for o in range(node_op0[n], node_op1[n]):
            k = op_kind[o]
            if k == OP_FIXED:
                _matmul3(R, op_R[o], Rt)
                _copy33(Rt, R)
            elif k == OP_ROT:
                ang, dang = fn_eval(op_fn[o], q[op_coord[o]], fn_bp0, fn_nbp, fn_bp, fn_row0, fn_coefs, fn_orig)
                for i in range(3):
                    axG[o, i] = R[i, 0] * op_axis[o, 0] + R[i, 1] * op_axis[o, 1] + R[i, 2] * op_axis[o, 2]
                dfn[o] = dang
                _axis_rot(op_axis[o], ang, Rr)
                _matmul3(R, Rr, Rt)
                _copy33(Rt, R)
        _copy33(R, Rg[n])


@njit(cache=True)
def apply_couplers(q, free, E, cp_dep, cp_ind, cp_fn, cp_scale, fn_bp0, fn_nbp, fn_bp, fn_row0, fn_coefs, fn_orig):
    """Dependent coordinate values, and E = dq/dx (n_coord, n_free)."""
    for i in range(E.shape[0]):
        for k in range(E.shape[1]):
            E[i, k] = 0.0
    for k in range(free.shape[0]):
        E[free[k], k] = 1.0
    for c in range(cp_dep.shape[0]):
        v, d = fn_eval(cp_fn[c], q[cp_ind[c]], fn_bp0, fn_nbp, fn_bp, fn_row0, fn_coefs, fn_orig)
        q[cp_dep[c]] = cp_scale[c] * v
        for k in range(free.shape[0]):
            E[cp_dep[c], k] = cp_scale[c] * d * E[cp_ind[c], k]


@njit(cache=True)
def _evaluate(q, free, Rm, valid, w, sens_node, sens_ops, active, node_parent, node_op0, node_op1, op_kind,
              op_axis, op_R, op_coord, op_fn, fn_bp0, fn_nbp, fn_bp, fn_row0, fn_coefs, fn_orig,
              cp_dep, cp_ind, cp_fn, cp_scale, Rg, axG, dfn, E, g, H, ang_out, want_jac):
    nf = free.shape[0]
    apply_couplers(q, free, E, cp_dep, cp_ind, cp_fn, cp_scale, fn_bp0, fn_nbp, fn_bp, fn_row0, fn_coefs, fn_orig)
    rotations(q, active, node_parent, node_op0, node_op1, op_kind, op_axis, op_R, op_coord, op_fn,
              fn_bp0, fn_nbp, fn_bp, fn_row0, fn_coefs, fn_orig, Rg, axG, dfn)
    if want_jac:
        for k in range(nf):
            g[k] = 0.0
            for l in range(nf):
                H[k, l] = 0.0
    Es = np.empty((3, 3))
    RmT = np.empty((3, 3))
    r = np.empty(3)
    J = np.empty((3, nf))
    Jr = np.empty((3, nf))
    Jl = np.empty((3, 3))
    cost = 0.0
    wsum = 0.0
    for s in range(sens_node.shape[0]):
        if not valid[s]:
            ang_out[s] = np.nan
            continue
        for i in range(3):
            for j in range(3):
                RmT[i, j] = Rm[s, j, i]
        _matmul3(Rg[sens_node[s]], RmT, Es)
        th = _logmap(Es, r)
        ang_out[s] = th
        cost += w[s] * th * th
        wsum += w[s]
        if not want_jac:
            continue
        for i in range(3):
            for k in range(nf):
                J[i, k] = 0.0
        for m in range(sens_ops.shape[1]):
            o = sens_ops[s, m]
            if o < 0:
                break
            c = op_coord[o]
            for k in range(nf):
                e = E[c, k]
                if e != 0.0:
                    f = dfn[o] * e
                    J[0, k] += axG[o, 0] * f
                    J[1, k] += axG[o, 1] * f
                    J[2, k] += axG[o, 2] * f
        # J_l^{-1}(r) = I - 1/2 [r]x + beta [r]x^2
        if th < 1e-4:
            beta = 1.0 / 12.0
        else:
            beta = 1.0 / (th * th) - (1.0 + np.cos(th)) / (2.0 * th * np.sin(th)) if th < np.pi - 1e-9 else 1.0 / (th * th)
        rx, ry, rz = r[0], r[1], r[2]
        rr = rx * rx + ry * ry + rz * rz
        Jl[0, 0] = 1.0 + beta * (rx * rx - rr)
        Jl[0, 1] = 0.5 * rz + beta * rx * ry
        Jl[0, 2] = -0.5 * ry + beta * rx * rz
        Jl[1, 0] = -0.5 * rz + beta * ry * rx
        Jl[1, 1] = 1.0 + beta * (ry * ry - rr)
        Jl[1, 2] = 0.5 * rx + beta * ry * rz
        Jl[2, 0] = 0.5 * ry + beta * rz * rx
        Jl[2, 1] = -0.5 * rx + beta * rz * ry
        Jl[2, 2] = 1.0 + beta * (rz * rz - rr)
        for i in range(3):
            for k in range(nf):
                Jr[i, k] = Jl[i, 0] * J[0, k] + Jl[i, 1] * J[1, k] + Jl[i, 2] * J[2, k]
        for k in range(nf):
            g[k] += w[s] * (Jr[0, k] * r[0] + Jr[1, k] * r[1] + Jr[2, k] * r[2])
            for l in range(k, nf):
                H[k, l] += w[s] * (Jr[0, k] * Jr[0, l] + Jr[1, k] * Jr[1, l] + Jr[2, k] * Jr[2, l])
    if wsum <= 0.0:
        return np.nan, 0.0
    if want_jac:
        for k in range(nf):
            g[k] /= wsum
            for l in range(k, nf):
                H[k, l] /= wsum
                H[l, k] = H[k, l]
    return cost / (2.0 * wsum), wsum


@njit(cache=True)
def _chol_solve(A, b, x):
    """Solve A x = b for SPD A (n, n) in place of a copy; False if not positive definite."""
    n = A.shape[0]
    L = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            s = A[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                if s <= 0.0:
                    return False
                L[i, i] = np.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
    y = np.empty(n)
    for i in range(n):
        s = b[i]
        for k in range(i):
            s -= L[i, k] * y[k]
        y[i] = s / L[i, i]
    for i in range(n - 1, -1, -1):
        s = y[i]
        for k in range(i + 1, n):
            s -= L[k, i] * x[k]
        x[i] = s / L[i, i]
    return True


@njit(cache=True)
def lm_step(x, lb, ub, g, H, D, lam, hold, A, rhs, dx, xn, act):
    """One bounded Levenberg-Marquardt step, shared by orientation and marker IK.

    Solves (H + lam D) dx = -g (D: the damping's scale, diag of the Gauss-Newton matrix) over the free set: coordinates in ``hold`` and those at a bound
    with the gradient pushing outwards (the active set) stay put; xn = clip(x + dx, lb, ub).
    Raises the damping until the system is positive definite. Returns (lam, step = max |xn - x|),
    step = -1 when the damping ran away (no descent direction).
    """
    nf = x.shape[0]
    for k in range(nf):
        act[k] = hold[k] or (x[k] <= lb[k] and g[k] > 0.0) or (x[k] >= ub[k] and g[k] < 0.0)
    while True:
        for k in range(nf):
            for l in range(nf):
                if act[k] or act[l]:
                    A[k, l] = 1.0 if k == l else 0.0
                else:
                    A[k, l] = H[k, l]
            if not act[k]:
                A[k, k] += lam * D[k] + 1e-14
            rhs[k] = 0.0 if act[k] else -g[k]
        if _chol_solve(A, rhs, dx):
            break
        lam = max(lam * 10.0, 1e-10)
        if lam > 1e12:
            return lam, -1.0
    step = 0.0
    for k in range(nf):
        xn[k] = min(max(x[k] + dx[k], lb[k]), ub[k])
        step = max(step, abs(xn[k] - x[k]))
    return lam, step


@njit(cache=True)
def solve_frame(q, free, lb, ub, Rm, valid, w, sens_node, sens_ops, active, node_parent, node_op0, node_op1,
                op_kind, op_axis, op_R, op_coord, op_fn, fn_bp0, fn_nbp, fn_bp, fn_row0, fn_coefs, fn_orig,
                cp_dep, cp_ind, cp_fn, cp_scale, max_iter, tol, ang_out):
    """Bounded LM on one frame, q (n_coord,) updated in place. Returns (cost, iterations)."""
    nf = free.shape[0]
    n_nodes = node_parent.shape[0]
    n_ops = op_kind.shape[0]
    Rg = np.empty((n_nodes, 3, 3))
    axG = np.zeros((n_ops, 3))
    dfn = np.zeros(n_ops)
    E = np.zeros((q.shape[0], nf))
    g = np.zeros(nf)
    H = np.zeros((nf, nf))
    gn = np.zeros(nf)
    Hn = np.zeros((nf, nf))
    angn = np.empty(ang_out.shape[0])
    x = np.empty(nf)
    for k in range(nf):
        x[k] = min(max(q[free[k]], lb[k]), ub[k])
        q[free[k]] = x[k]
    cost, wsum = _evaluate(q, free, Rm, valid, w, sens_node, sens_ops, active, node_parent, node_op0, node_op1,
                           op_kind, op_axis, op_R, op_coord, op_fn, fn_bp0, fn_nbp, fn_bp, fn_row0, fn_coefs,
                           fn_orig, cp_dep, cp_ind, cp_fn, cp_scale, Rg, axG, dfn, E, g, H, ang_out, True)
    if wsum <= 0.0 or nf == 0:
        return cost, 0
    lam = 1e-8
    A = np.empty((nf, nf))
    rhs = np.empty(nf)
    dx = np.empty(nf)
    xn = np.empty(nf)
    act = np.zeros(nf, dtype=np.bool_)
    hold = np.zeros(nf, dtype=np.bool_)
    D = np.empty(nf)
    it = 0
    while it < max_iter:
        it += 1
        for k in range(nf):
            D[k] = H[k, k]
        lam, step = lm_step(x, lb, ub, g, H, D, lam, hold, A, rhs, dx, xn, act)
        if step < 0.0:
            return cost, it
        for k in range(nf):
            q[free[k]] = xn[k]
        cn, _ = _evaluate(q, free, Rm, valid, w, sens_node, sens_ops, active, node_parent, node_op0, node_op1,
                          op_kind, op_axis, op_R, op_coord, op_fn, fn_bp0, fn_nbp, fn_bp, fn_row0, fn_coefs,
                          fn_orig, cp_dep, cp_ind, cp_fn, cp_scale, Rg, axG, dfn, E, gn, Hn, angn, True)
        if cn <= cost:
            dec = cost - cn
            cost = cn
            for k in range(nf):
                x[k] = xn[k]
                g[k] = gn[k]
                for l in range(nf):
                    H[k, l] = Hn[k, l]
            for k in range(ang_out.shape[0]):
                ang_out[k] = angn[k]
            lam = max(lam * 0.2, 1e-12)
            if step < tol or dec <= 1e-20:
                break
        else:
            for k in range(nf):
                q[free[k]] = x[k]
            lam *= 10.0
            if step < tol or lam > 1e12:
                break
    # leave q (incl. dependents) consistent with x
    for k in range(nf):
        q[free[k]] = x[k]
    apply_couplers(q, free, E, cp_dep, cp_ind, cp_fn, cp_scale, fn_bp0, fn_nbp, fn_bp, fn_row0, fn_coefs, fn_orig)
    return cost, it


@njit(cache=True)
def solve_sequence(q0, free, lb, ub, Rm_all, valid_all, w, sens_node, sens_ops, active, node_parent, node_op0,
                   node_op1, op_kind, op_axis, op_R, op_coord, op_fn, fn_bp0, fn_nbp, fn_bp, fn_row0, fn_coefs,
                   fn_orig, cp_dep, cp_ind, cp_fn, cp_scale, max_iter, tol, q_out, ang_out, cost_out, it_out):
    """Frames in order, each warm-started from the previous solution."""
    q = q0.copy()
    for i in range(Rm_all.shape[0]):
        c, it = solve_frame(q, free, lb, ub, Rm_all[i], valid_all[i], w, sens_node, sens_ops, active, node_parent,
                            node_op0, node_op1, op_kind, op_axis, op_R, op_coord, op_fn, fn_bp0, fn_nbp, fn_bp,
                            fn_row0, fn_coefs, fn_orig, cp_dep, cp_ind, cp_fn, cp_scale, max_iter, tol, ang_out[i])
        for k in range(q.shape[0]):
            q_out[i, k] = q[k]
        cost_out[i] = c
        it_out[i] = it
