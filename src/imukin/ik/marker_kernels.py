"""numba kernels of marker IK (OpenSim's InverseKinematicsTool problem).

Per frame, over the free coordinates x (q = q(x) through the couplers when constraints are strict):

    C(q) = sum_i w_i |p_i(q) - o_i|^2 / (2 sum_i w_i)        markers present on the frame (Simbody Markers goal)
         + sum_j v_j (q_j - t_j)^2 / 2                       coordinate tasks (Simbody QValue goals)
         + c sum_k (q_dep,k - s_k f_k(q_ind,k))^2 / 2        couplers, only when constraint_weight c is finite

solved by the bounded Levenberg-Marquardt core of :mod:`imukin.ik.kernels` (``lm_step``) on the
Gauss-Newton normal equations: the marker Jacobian is exact (joint axes crossed with the lever arm to
the marker, translation axes, both through the joint functions' slopes and the couplers).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from imukin.ik.kernels import (OP_FIXED, OP_ROT, _axis_rot, _copy33, _matmul3, apply_couplers, fn_eval,
                               fn_eval2, lm_step)


@njit(cache=True)
def poses(q, active, node_parent, node_op0, node_op1, op_kind, op_axis, op_R, op_p, op_coord, op_fn,
          fn_bp0, fn_nbp, fn_bp, fn_row0, fn_coefs, fn_orig, Rg, pg, axG, orgG, dfn, ddfn):
    """Ground poses (Rg[n], pg[n]) of the active nodes; per ROT/TRANS op its ground axis, the ground point
    it acts at, f'(q) and f''(q)."""
    Rt = np.empty((3, 3))
    Rr = np.empty((3, 3))
    R = np.empty((3, 3))
    t = np.empty(3)
    for a in range(active.shape[0]):
        n = active[a]
        p = node_parent[n]
        for i in range(3):
            t[i] = 0.0 if p < 0 else pg[p, i]
            for j in range(3):
                R[i, j] = (1.0 if i == j else 0.0) if p < 0 else Rg[p, i, j]
        for o in range(node_op0[n], node_op1[n]):
            k = op_kind[o]
            if k == OP_FIXED:
                for i in range(3):
                    t[i] += R[i, 0] * op_p[o, 0] + R[i, 1] * op_p[o, 1] + R[i, 2] * op_p[o, 2]
                _matmul3(R, op_R[o], Rt)
                _copy33(Rt, R)
            else:
                v, d, dd = fn_eval2(op_fn[o], q[op_coord[o]], fn_bp0, fn_nbp, fn_bp, fn_row0, fn_coefs, fn_orig)
                ddfn[o] = dd
                for i in range(3):
                    axG[o, i] = R[i, 0] * op_axis[o, 0] + R[i, 1] * op_axis[o, 1] + R[i, 2] * op_axis[o, 2]
                    orgG[o, i] = t[i]
                dfn[o] = d
                if k == OP_ROT:
                    _axis_rot(op_axis[o], v, Rr)
                    _matmul3(R, Rr, Rt)
                    _copy33(Rt, R)
                else:
                    for i in range(3):
                        t[i] += axG[o, i] * v
        _copy33(R, Rg[n])
        for i in range(3):
            pg[n, i] = t[i]


@njit(cache=True)
def evaluate(q, free, obs, valid, w, mk_node, mk_loc, mk_ops, mk_cols, coord_nz, qt_coord, qt_value, qt_w, pen_w, active,
             node_parent, node_op0, node_op1, op_kind, op_axis, op_R, op_p, op_coord, op_fn, fn_bp0, fn_nbp, fn_bp,
             fn_row0, fn_coefs, fn_orig, cp_dep, cp_ind, cp_fn, cp_scale, pen_dep, pen_ind, pen_fn, pen_scale,
             Rg, pg, axG, orgG, dfn, ddfn, E, g, H, D, err_out, loc_out, mode):
    """Cost at q (free entries set; dependents filled here), gradient g and Hessian H over the free
    coordinates (Gauss-Newton plus the markers' second-order term; D the Gauss-Newton diagonal, to scale the
    damping); err_out (M,) marker distances [m] (NaN where absent), loc_out (M, 3) model markers.
    ``mode``: 0 cost only, 1 also the gradient, 2 also the Hessian.
    Returns (cost, weight of the present markers)."""
    nf = free.shape[0]
    nq = q.shape[0]
    apply_couplers(q, free, E, cp_dep, cp_ind, cp_fn, cp_scale, fn_bp0, fn_nbp, fn_bp, fn_row0, fn_coefs, fn_orig)
    poses(q, active, node_parent, node_op0, node_op1, op_kind, op_axis, op_R, op_p, op_coord, op_fn,
          fn_bp0, fn_nbp, fn_bp, fn_row0, fn_coefs, fn_orig, Rg, pg, axG, orgG, dfn, ddfn)
    if mode >= 1:
        for k in range(nf):
            g[k] = 0.0
    if mode == 2:
        for k in range(nf):
            for l in range(nf):
                H[k, l] = 0.0
    wsum = 0.0
    for i in range(mk_node.shape[0]):
        if valid[i]:
            wsum += w[i]
    Jq = np.zeros((3, nq))
    J = np.zeros((3, nf))
    L = mk_ops.shape[1]
    bv = np.empty((L, 3))   # d p / d theta of each op of the chain
    tv = np.empty((L, 3))   # e x axis (rotations)
    Hq = np.zeros((nq, nq) if mode == 2 else (1, 1))  # second-order term in coordinate space
    H2 = np.zeros((nf, nf) if mode == 2 else (1, 1))
    n_nodes = node_parent.shape[0]
    Ev = np.empty((n_nodes, 3))  # per node, then per subtree: sum w_i e_i / sum w
    Cv = np.empty((n_nodes, 3))  # sum w_i p_i x e_i / sum w
    gq = np.empty(nq)
    e = np.empty(3)
    pm = np.empty(3)
    cost_m = 0.0
    if mode == 1:
        # gradient by bodies: for a rotation op (axis a through o) sum_i w_i e_i . (a x (p_i - o)) =
        # a . (sum_i w_i p_i x e_i - o x sum_i w_i e_i) over the markers downstream of it; for a translation
        # a . sum_i w_i e_i. Ev, Cv: those sums per node, then per subtree (O(markers + ops), not
        # O(markers x chain length) as the marker loop below)
        for a in range(active.shape[0]):
            n = active[a]
            for r in range(3):
                Ev[n, r] = 0.0
                Cv[n, r] = 0.0
    for i in range(mk_node.shape[0]):
        n = mk_node[i]
        for r in range(3):
            pm[r] = pg[n, r] + Rg[n, r, 0] * mk_loc[i, 0] + Rg[n, r, 1] * mk_loc[i, 1] + Rg[n, r, 2] * mk_loc[i, 2]
            loc_out[i, r] = pm[r]
        if not valid[i]:
            err_out[i] = np.nan
            continue
        for r in range(3):
            e[r] = pm[r] - obs[i, r]
        d2 = e[0] * e[0] + e[1] * e[1] + e[2] * e[2]
        err_out[i] = np.sqrt(d2)
        cost_m += w[i] * d2
        if mode == 0 or w[i] == 0.0:
            continue
        if mode == 1:  # gradient only: the weighted errors and their moments, summed per body (below)
            wi = w[i] / wsum
            Ev[n, 0] += wi * e[0]
            Ev[n, 1] += wi * e[1]
            Ev[n, 2] += wi * e[2]
            Cv[n, 0] += wi * (pm[1] * e[2] - pm[2] * e[1])
            Cv[n, 1] += wi * (pm[2] * e[0] - pm[0] * e[2])
            Cv[n, 2] += wi * (pm[0] * e[1] - pm[1] * e[0])
            continue
        for m in range(mk_ops.shape[1]):
            o = mk_ops[i, m]
            if o < 0:
                break
            c = op_coord[o]
            for r in range(3):
                Jq[r, c] = 0.0
        for m in range(mk_cols.shape[1]):
            k = mk_cols[i, m]
            if k < 0:
                break
            J[0, k] = 0.0
            J[1, k] = 0.0
            J[2, k] = 0.0
        for m in range(mk_ops.shape[1]):
            o = mk_ops[i, m]
            if o < 0:
                break
            c = op_coord[o]
            f = dfn[o]
            if op_kind[o] == OP_ROT:
                lx = pm[0] - orgG[o, 0]
                ly = pm[1] - orgG[o, 1]
                lz = pm[2] - orgG[o, 2]
                Jq[0, c] += f * (axG[o, 1] * lz - axG[o, 2] * ly)
                Jq[1, c] += f * (axG[o, 2] * lx - axG[o, 0] * lz)
                Jq[2, c] += f * (axG[o, 0] * ly - axG[o, 1] * lx)
            else:
                Jq[0, c] += f * axG[o, 0]
                Jq[1, c] += f * axG[o, 1]
                Jq[2, c] += f * axG[o, 2]
        # second-order term e . d2p/dq_a dq_b: for op j at or before op k (root first), d/dtheta_j of
        # d p/d theta_k is a_j x (d p/d theta_k) for a rotation j and 0 for a translation j
        wi = w[i] / wsum
        nop = 0
        for m in range(L if mode == 2 else 0):
            o = mk_ops[i, m]
            if o < 0:
                break
            nop += 1
            if op_kind[o] == OP_ROT:
                lx = pm[0] - orgG[o, 0]
                ly = pm[1] - orgG[o, 1]
                lz = pm[2] - orgG[o, 2]
                bv[m, 0] = axG[o, 1] * lz - axG[o, 2] * ly
                bv[m, 1] = axG[o, 2] * lx - axG[o, 0] * lz
                bv[m, 2] = axG[o, 0] * ly - axG[o, 1] * lx
                tv[m, 0] = e[1] * axG[o, 2] - e[2] * axG[o, 1]
                tv[m, 1] = e[2] * axG[o, 0] - e[0] * axG[o, 2]
                tv[m, 2] = e[0] * axG[o, 1] - e[1] * axG[o, 0]
            else:
                bv[m, 0] = axG[o, 0]
                bv[m, 1] = axG[o, 1]
                bv[m, 2] = axG[o, 2]
        for m1 in range(nop):
            o1 = mk_ops[i, m1]
            c1 = op_coord[o1]
            f1 = dfn[o1]
            if ddfn[o1] != 0.0:
                Hq[c1, c1] += wi * ddfn[o1] * (e[0] * bv[m1, 0] + e[1] * bv[m1, 1] + e[2] * bv[m1, 2])
            if op_kind[o1] != OP_ROT or f1 == 0.0:
                continue
            for m2 in range(m1, nop):
                o2 = mk_ops[i, m2]
                v = wi * f1 * dfn[o2] * (tv[m1, 0] * bv[m2, 0] + tv[m1, 1] * bv[m2, 1] + tv[m1, 2] * bv[m2, 2])
                c2 = op_coord[o2]
                Hq[c1, c2] += v
                if m2 != m1:
                    Hq[c2, c1] += v
        # J = Jq E over the coordinates of this marker's chain; each op's coordinate once
        for m in range(mk_ops.shape[1]):
            o = mk_ops[i, m]
            if o < 0:
                break
            c = op_coord[o]
            if Jq[0, c] == 0.0 and Jq[1, c] == 0.0 and Jq[2, c] == 0.0:
                continue
            for z in range(coord_nz.shape[1]):
                k = coord_nz[c, z]
                if k < 0:
                    break
                ek = E[c, k]
                J[0, k] += Jq[0, c] * ek
                J[1, k] += Jq[1, c] * ek
                J[2, k] += Jq[2, c] * ek
            Jq[0, c] = 0.0  # a coordinate driving several ops of the chain: counted once
            Jq[1, c] = 0.0
            Jq[2, c] = 0.0
        for a in range(mk_cols.shape[1]):
            k = mk_cols[i, a]
            if k < 0:
                break
            g[k] += wi * (J[0, k] * e[0] + J[1, k] * e[1] + J[2, k] * e[2])
            if mode < 2:
                continue
            for b in range(mk_cols.shape[1]):
                l = mk_cols[i, b]
                if l < 0:
                    break
                if l >= k:
                    H[k, l] += wi * (J[0, k] * J[0, l] + J[1, k] * J[1, l] + J[2, k] * J[2, l])
    cost = cost_m / (2.0 * wsum) if wsum > 0.0 else 0.0
    if mode == 1 and wsum > 0.0:
        for a in range(active.shape[0] - 1, -1, -1):  # children after their parents in ``active``
            n = active[a]
            p = node_parent[n]
            if p >= 0:
                for r in range(3):
                    Ev[p, r] += Ev[n, r]
                    Cv[p, r] += Cv[n, r]
        for c in range(nq):
            gq[c] = 0.0
        for a in range(active.shape[0]):
            n = active[a]
            for o in range(node_op0[n], node_op1[n]):
                c = op_coord[o]
                if op_kind[o] == OP_FIXED or c < 0:
                    continue
                if op_kind[o] == OP_ROT:
                    ox, oy, oz = orgG[o, 0], orgG[o, 1], orgG[o, 2]
                    tx = Cv[n, 0] - (oy * Ev[n, 2] - oz * Ev[n, 1])
                    ty = Cv[n, 1] - (oz * Ev[n, 0] - ox * Ev[n, 2])
                    tz = Cv[n, 2] - (ox * Ev[n, 1] - oy * Ev[n, 0])
                    gq[c] += dfn[o] * (axG[o, 0] * tx + axG[o, 1] * ty + axG[o, 2] * tz)
                else:
                    gq[c] += dfn[o] * (axG[o, 0] * Ev[n, 0] + axG[o, 1] * Ev[n, 1] + axG[o, 2] * Ev[n, 2])
        for c in range(nq):
            if gq[c] == 0.0:
                continue
            for z in range(coord_nz.shape[1]):
                k = coord_nz[c, z]
                if k < 0:
                    break
                g[k] += gq[c] * E[c, k]
    if mode == 2:  # H += E^T Hq E (the couplers' own curvature is left out)
        for c1 in range(nq):
            for c2 in range(nq):
                h = Hq[c1, c2]
                if h == 0.0:
                    continue
                for z1 in range(coord_nz.shape[1]):
                    k = coord_nz[c1, z1]
                    if k < 0:
                        break
                    for z2 in range(coord_nz.shape[1]):
                        l = coord_nz[c2, z2]
                        if l < 0:
                            break
                        if l >= k:
                            H2[k, l] += E[c1, k] * h * E[c2, l]
    # coordinate tasks: v_j (q_j - t_j)^2 / 2
    for j in range(qt_coord.shape[0]):
        c = qt_coord[j]
        r = q[c] - qt_value[j]
        cost += 0.5 * qt_w[j] * r * r
        if mode >= 1:
            for k in range(nf):
                if E[c, k] != 0.0:
                    g[k] += qt_w[j] * r * E[c, k]
                    for l in range(k, nf if mode == 2 else 0):
                        H[k, l] += qt_w[j] * E[c, k] * E[c, l]
    # couplers as a penalty (finite constraint weight): r = q_dep - s f(q_ind)
    row = np.empty(nf)
    for j in range(pen_dep.shape[0]):
        v, d = fn_eval(pen_fn[j], q[pen_ind[j]], fn_bp0, fn_nbp, fn_bp, fn_row0, fn_coefs, fn_orig)
        r = q[pen_dep[j]] - pen_scale[j] * v
        cost += 0.5 * pen_w * r * r
        if mode >= 1:
            for k in range(nf):
                row[k] = E[pen_dep[j], k] - pen_scale[j] * d * E[pen_ind[j], k]
            for k in range(nf):
                g[k] += pen_w * r * row[k]
                for l in range(k, nf if mode == 2 else 0):
                    H[k, l] += pen_w * row[k] * row[l]
    if mode == 2:
        for k in range(nf):
            D[k] = H[k, k]
            for l in range(k, nf):
                H[k, l] += H2[k, l]
            for l in range(k + 1, nf):
                H[l, k] = H[k, l]
    return cost, wsum


@njit(cache=True)
def solve_frame(q, free, lb, ub, hold, obs, valid, w, mk_node, mk_loc, mk_ops, mk_cols, coord_nz, qt_coord, qt_value, qt_w, pen_w,
                active, node_parent, node_op0, node_op1, op_kind, op_axis, op_R, op_p, op_coord, op_fn, fn_bp0,
                fn_nbp, fn_bp, fn_row0, fn_coefs, fn_orig, cp_dep, cp_ind, cp_fn, cp_scale, pen_dep, pen_ind, pen_fn,
                pen_scale, max_iter, tol, lagged, err_out, loc_out, H_keep, D_keep, reuse):
    """Bounded LM on one frame from q (n_coord,), updated in place; ``hold`` (nf,) free coordinates kept
    where they are (undetermined on this frame); ``lagged``: q is a warm start (the Hessian is refreshed every
    third step only). ``H_keep`` (nf, nf), ``D_keep`` (nf,): the last Hessian and its damping scale, left there
    on return; ``reuse``: start from them (the previous frame's, at a nearby pose, same markers) instead of a
    fresh Hessian (the steps are chord Newton steps on the exact gradient: the same minimum).
    Returns (cost, iterations)."""
    nf = free.shape[0]
    nq = q.shape[0]
    n_nodes = node_parent.shape[0]
    n_ops = op_kind.shape[0]
    M = mk_node.shape[0]
    Rg = np.empty((n_nodes, 3, 3))
    pg = np.empty((n_nodes, 3))
    axG = np.zeros((n_ops, 3))
    orgG = np.zeros((n_ops, 3))
    dfn = np.zeros(n_ops)
    ddfn = np.zeros(n_ops)
    E = np.zeros((nq, nf))
    g = np.zeros(nf)
    H = np.zeros((nf, nf))
    D = np.zeros(nf)
    gn = np.zeros(nf)
    Hn = np.zeros((nf, nf))
    Dn = np.zeros(nf)
    errn = np.empty(M)
    locn = np.empty((M, 3))
    x = np.empty(nf)
    for k in range(nf):
        x[k] = min(max(q[free[k]], lb[k]), ub[k])
        q[free[k]] = x[k]
    args = (mk_node, mk_loc, mk_ops, mk_cols, coord_nz, qt_coord, qt_value, qt_w, pen_w, active, node_parent, node_op0, node_op1,
            op_kind, op_axis, op_R, op_p, op_coord, op_fn, fn_bp0, fn_nbp, fn_bp, fn_row0, fn_coefs, fn_orig,
            cp_dep, cp_ind, cp_fn, cp_scale, pen_dep, pen_ind, pen_fn, pen_scale, Rg, pg, axG, orgG, dfn, ddfn, E)
    if reuse:
        cost, _ = evaluate(q, free, obs, valid, w, *args, g, H, D, err_out, loc_out, 1)
        for k in range(nf):
            D[k] = D_keep[k]
            for l in range(nf):
                H[k, l] = H_keep[k, l]
    else:
        cost, _ = evaluate(q, free, obs, valid, w, *args, g, H, D, err_out, loc_out, 2)
    if nf == 0:
        return cost, 0
    lam = 1e-8
    A = np.empty((nf, nf))
    rhs = np.empty(nf)
    dx = np.empty(nf)
    xn = np.empty(nf)
    act = np.zeros(nf, dtype=np.bool_)
    it = 0
    fresh = 0
    while it < max_iter:
        it += 1
        lam, step = lm_step(x, lb, ub, g, H, D, lam, hold, A, rhs, dx, xn, act)
        if step < 0.0:
            break
        for k in range(nf):
            q[free[k]] = xn[k]
        # derivatives at the trial point only when another step will follow it: none after a step below tol;
        # on a warm start the Hessian of the frame's start serves the next steps (chord Newton, refreshed every
        # third step); a cold start takes a fresh one each step
        mode = 0 if step < tol else (2 if (not lagged or fresh >= 2) else 1)
        cn, _ = evaluate(q, free, obs, valid, w, *args, gn, Hn, Dn, errn, locn, mode)
        if cn <= cost:
            dec = cost - cn
            cost = cn
            for k in range(nf):
                x[k] = xn[k]
            for i in range(M):
                err_out[i] = errn[i]
                for r in range(3):
                    loc_out[i, r] = locn[i, r]
            lam = max(lam * 0.2, 1e-12)
            if mode == 0 or dec <= 1e-22 * (1.0 + cost):
                break
            for k in range(nf):
                g[k] = gn[k]
            if mode == 2:
                fresh = 0
                for k in range(nf):
                    D[k] = Dn[k]
                    for l in range(nf):
                        H[k, l] = Hn[k, l]
            else:
                fresh += 1
        else:
            for k in range(nf):
                q[free[k]] = x[k]
            lam *= 10.0
            if step < tol or lam > 1e12:
                break
    for k in range(nf):
        q[free[k]] = x[k]
        D_keep[k] = D[k]
        for l in range(nf):
            H_keep[k, l] = H[k, l]
    apply_couplers(q, free, E, cp_dep, cp_ind, cp_fn, cp_scale, fn_bp0, fn_nbp, fn_bp, fn_row0, fn_coefs, fn_orig)
    return cost, it


@njit(cache=True)
def solve_sequence(q0, free, lb, ub, hold_all, obs_all, valid_all, w, mk_node, mk_loc, mk_ops, mk_cols, coord_nz,
                   qt_coord,
                   qt_value_all, qt_w, pen_w, active, node_parent, node_op0, node_op1, op_kind, op_axis, op_R, op_p,
                   op_coord, op_fn, fn_bp0, fn_nbp, fn_bp, fn_row0, fn_coefs, fn_orig, cp_dep, cp_ind, cp_fn,
                   cp_scale, pen_dep, pen_ind, pen_fn, pen_scale, max_iter, tol, q_out, err_out, loc_out, cost_out,
                   it_out):
    """Frames in order, each warm-started from the previous solution (OpenSim's Assembler.track), extrapolated
    from the frames before it (quadratic through three, linear through two: fewer iterations, the same
    minimum); held coordinates stay."""
    q = q0.copy()
    nf = free.shape[0]
    H_keep = np.zeros((nf, nf))
    D_keep = np.zeros(nf)
    # run: frames just before i solved with every coordinate determined. Only those may be extrapolated
    # from or lend their Hessian: a frame whose markers were missing holds a stale pose, and extrapolating
    # from it into the first solved frame after it throws the start far away (found cold: two blank
    # leading frames made every later frame diverge)
    run = 0
    for i in range(obs_all.shape[0]):
        same = run >= 2
        for j in range(valid_all.shape[1] if same else 0):
            if valid_all[i, j] != valid_all[i - 1, j]:
                same = False
                break
        if run >= 3:
            for k in range(free.shape[0]):
                if not hold_all[i, k]:
                    c = free[k]
                    q[c] = min(max(3.0 * (q_out[i - 1, c] - q_out[i - 2, c]) + q_out[i - 3, c], lb[k]), ub[k])
        elif run >= 2:
            for k in range(free.shape[0]):
                if not hold_all[i, k]:
                    c = free[k]
                    q[c] = min(max(2.0 * q_out[i - 1, c] - q_out[i - 2, c], lb[k]), ub[k])
        c, it = solve_frame(q, free, lb, ub, hold_all[i], obs_all[i], valid_all[i], w, mk_node, mk_loc, mk_ops,
                            mk_cols, coord_nz,
                            qt_coord, qt_value_all[i], qt_w, pen_w, active, node_parent, node_op0, node_op1,
                            op_kind, op_axis, op_R, op_p, op_coord, op_fn, fn_bp0, fn_nbp, fn_bp, fn_row0,
                            fn_coefs, fn_orig, cp_dep, cp_ind, cp_fn, cp_scale, pen_dep, pen_ind, pen_fn,
                            pen_scale, max_iter, tol, run >= 2, err_out[i], loc_out[i], H_keep, D_keep, same)
        for k in range(q.shape[0]):
            q_out[i, k] = q[k]
        run += 1
        for k in range(nf):
            if hold_all[i, k]:
                run = 0
                break
        cost_out[i] = c
        it_out[i] = it
