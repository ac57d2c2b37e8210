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


#: [rad or m] a step below this is followed by a chord step (the last Hessian), above it by a Newton step
CHORD_BELOW = 1e-4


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
    Gradient and Hessian are summed by bodies, not by markers: the weighted moments of the markers' positions
    and errors per node, then per subtree; every op pair then takes O(1) from the moments of the deeper op's
    subtree (O(markers + op pairs), not O(markers x chain length^2)). mk_ops and mk_cols are not used here.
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
    n_nodes = node_parent.shape[0]
    big = mode == 2
    Ev = np.empty((n_nodes, 3))  # per node, then per subtree: sum w_i e_i / sum w
    Cv = np.empty((n_nodes, 3))  # sum w_i p_i x e_i / sum w
    S0 = np.empty(n_nodes if big else 0)  # sum w_i / sum w
    S1 = np.empty((n_nodes if big else 0, 3))  # sum w_i p_i / sum w
    S2 = np.empty((n_nodes if big else 0, 3, 3))  # sum w_i p_i p_i^T / sum w
    Mm = np.empty((n_nodes if big else 0, 3, 3))  # sum w_i e_i p_i^T / sum w
    gq = np.empty(nq)
    e = np.empty(3)
    pm = np.empty(3)
    cost_m = 0.0
    if mode >= 1:
        # gradient by bodies: for a rotation op (axis a through o) sum_i w_i e_i . (a x (p_i - o)) =
        # a . (sum_i w_i p_i x e_i - o x sum_i w_i e_i) over the markers downstream of it; for a translation
        # a . sum_i w_i e_i. Ev, Cv: those sums per node, then per subtree (O(markers + ops), not
        # O(markers x chain length))
        for a in range(active.shape[0]):
            n = active[a]
            for r in range(3):
                Ev[n, r] = 0.0
                Cv[n, r] = 0.0
            if big:
                S0[n] = 0.0
                for r in range(3):
                    S1[n, r] = 0.0
                    for s in range(3):
                        S2[n, r, s] = 0.0
                        Mm[n, r, s] = 0.0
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
        wi = w[i] / wsum
        Ev[n, 0] += wi * e[0]
        Ev[n, 1] += wi * e[1]
        Ev[n, 2] += wi * e[2]
        Cv[n, 0] += wi * (pm[1] * e[2] - pm[2] * e[1])
        Cv[n, 1] += wi * (pm[2] * e[0] - pm[0] * e[2])
        Cv[n, 2] += wi * (pm[0] * e[1] - pm[1] * e[0])
        if big:
            S0[n] += wi
            for r in range(3):
                wp = wi * pm[r]
                S1[n, r] += wp
                for s in range(3):
                    S2[n, r, s] += wp * pm[s]
                    Mm[n, r, s] += wi * e[r] * pm[s]
    cost = cost_m / (2.0 * wsum) if wsum > 0.0 else 0.0
    if mode >= 1 and wsum > 0.0:
        for a in range(active.shape[0] - 1, -1, -1):  # children after their parents in ``active``
            n = active[a]
            p = node_parent[n]
            if p >= 0:
                for r in range(3):
                    Ev[p, r] += Ev[n, r]
                    Cv[p, r] += Cv[n, r]
                if big:
                    S0[p] += S0[n]
                    for r in range(3):
                        S1[p, r] += S1[n, r]
                        for s in range(3):
                            S2[p, r, s] += S2[n, r, s]
                            Mm[p, r, s] += Mm[n, r, s]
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
    if big:
        # coordinate-space Gauss-Newton (Gq) and second-order (Hq) terms, op pair by op pair: o2 on node n,
        # o1 at or before it on n or on an ancestor of n; their common markers are those of n's subtree
        Gq = np.zeros((nq, nq))
        V2 = np.empty((3, 3))
        Hq = np.zeros((nq, nq))
        if wsum > 0.0:
            for a in range(active.shape[0]):
                n = active[a]
                if S0[n] == 0.0:
                    continue
                s0 = S0[n]
                for o2 in range(node_op0[n], node_op1[n]):
                    c2 = op_coord[o2]
                    if op_kind[o2] == OP_FIXED or c2 < 0:
                        continue
                    f2 = dfn[o2]
                    rot2 = op_kind[o2] == OP_ROT
                    b0, b1, b2 = axG[o2, 0], axG[o2, 1], axG[o2, 2]
                    t0, t1, t2 = orgG[o2, 0], orgG[o2, 1], orgG[o2, 2]
                    E0, E1, E2 = Ev[n, 0], Ev[n, 1], Ev[n, 2]
                    if rot2:
                        # moments about o2's point t: V1 = sum w (p - t), V2 = sum w (p - t)(p - t)^T
                        v0 = S1[n, 0] - s0 * t0
                        v1 = S1[n, 1] - s0 * t1
                        v2 = S1[n, 2] - s0 * t2
                        for r in range(3):
                            tr_ = orgG[o2, r]
                            for c in range(3):
                                V2[r, c] = S2[n, r, c] - S1[n, r] * orgG[o2, c] - tr_ * S1[n, c] + s0 * tr_ * orgG[o2, c]
                        trV = V2[0, 0] + V2[1, 1] + V2[2, 2]
                        # GN with a rotation o1 (a, r), d = t - r: sum (a x (v + d)) . (b x v) = a . (K b + d x (b x V1)),
                        # K = tr(V2) I - V2; with a translation o1 (a): a . (b x V1)
                        kb0 = trV * b0 - (V2[0, 0] * b0 + V2[0, 1] * b1 + V2[0, 2] * b2)
                        kb1 = trV * b1 - (V2[1, 0] * b0 + V2[1, 1] * b1 + V2[1, 2] * b2)
                        kb2 = trV * b2 - (V2[2, 0] * b0 + V2[2, 1] * b1 + V2[2, 2] * b2)
                        bv0 = b1 * v2 - b2 * v1
                        bv1 = b2 * v0 - b0 * v2
                        bv2 = b0 * v1 - b1 * v0
                        # second order with a rotation o1 (a): e . (a x (b x (p - t))) = a . (M^T b - (b.Ev) t - (tr M - Ev.t) b)
                        bE = b0 * E0 + b1 * E1 + b2 * E2
                        trM = Mm[n, 0, 0] + Mm[n, 1, 1] + Mm[n, 2, 2]
                        Et = E0 * t0 + E1 * t1 + E2 * t2
                        sv0 = Mm[n, 0, 0] * b0 + Mm[n, 1, 0] * b1 + Mm[n, 2, 0] * b2 - bE * t0 - (trM - Et) * b0
                        sv1 = Mm[n, 0, 1] * b0 + Mm[n, 1, 1] * b1 + Mm[n, 2, 1] * b2 - bE * t1 - (trM - Et) * b1
                        sv2 = Mm[n, 0, 2] * b0 + Mm[n, 1, 2] * b1 + Mm[n, 2, 2] * b2 - bE * t2 - (trM - Et) * b2
                    else:
                        # GN with a rotation o1 (a, r): (a x (S1 - s0 r)) . b = a . (S1 x b - s0 r x b); with a
                        # translation: s0 a . b. Second order with a rotation o1: e . (a x b) = a . (b x Ev)
                        kb0 = S1[n, 1] * b2 - S1[n, 2] * b1
                        kb1 = S1[n, 2] * b0 - S1[n, 0] * b2
                        kb2 = S1[n, 0] * b1 - S1[n, 1] * b0
                        bv0 = bv1 = bv2 = 0.0
                        sv0 = b1 * E2 - b2 * E1
                        sv1 = b2 * E0 - b0 * E2
                        sv2 = b0 * E1 - b1 * E0
                    if ddfn[o2] != 0.0:  # f'' e . d p/d theta, as the gradient
                        if rot2:
                            tx = Cv[n, 0] - (t1 * E2 - t2 * E1)
                            ty = Cv[n, 1] - (t2 * E0 - t0 * E2)
                            tz = Cv[n, 2] - (t0 * E1 - t1 * E0)
                            Hq[c2, c2] += ddfn[o2] * (b0 * tx + b1 * ty + b2 * tz)
                        else:
                            Hq[c2, c2] += ddfn[o2] * (b0 * E0 + b1 * E1 + b2 * E2)
                    m = n
                    last = o2 + 1
                    while m >= 0:
                        for o1 in range(node_op0[m], last):
                            c1 = op_coord[o1]
                            k1 = op_kind[o1]
                            if k1 == OP_FIXED or c1 < 0:
                                continue
                            a0, a1, a2 = axG[o1, 0], axG[o1, 1], axG[o1, 2]
                            if k1 == OP_ROT:
                                so = a0 * sv0 + a1 * sv1 + a2 * sv2
                                if rot2:
                                    d0 = t0 - orgG[o1, 0]
                                    d1 = t1 - orgG[o1, 1]
                                    d2 = t2 - orgG[o1, 2]
                                    gn = (a0 * (kb0 + d1 * bv2 - d2 * bv1) + a1 * (kb1 + d2 * bv0 - d0 * bv2)
                                          + a2 * (kb2 + d0 * bv1 - d1 * bv0))
                                else:
                                    r0, r1, r2 = orgG[o1, 0], orgG[o1, 1], orgG[o1, 2]
                                    gn = (a0 * (kb0 - s0 * (r1 * b2 - r2 * b1)) + a1 * (kb1 - s0 * (r2 * b0 - r0 * b2))
                                          + a2 * (kb2 - s0 * (r0 * b1 - r1 * b0)))
                            else:
                                so = 0.0
                                if rot2:
                                    gn = a0 * bv0 + a1 * bv1 + a2 * bv2
                                else:
                                    gn = s0 * (a0 * b0 + a1 * b1 + a2 * b2)
                            ff = dfn[o1] * f2
                            Gq[c1, c2] += ff * gn
                            Hq[c1, c2] += ff * so
                            if o1 != o2:
                                Gq[c2, c1] += ff * gn
                                Hq[c2, c1] += ff * so
                        m = node_parent[m]
                        if m >= 0:
                            last = node_op1[m]
        # H += E^T Gq E, H2 = E^T Hq E (the couplers' own curvature is left out)
        H2 = np.zeros((nf, nf))
        for c1 in range(nq):
            for c2 in range(nq):
                h = Gq[c1, c2]
                h2 = Hq[c1, c2]
                if h == 0.0 and h2 == 0.0:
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
                            ee = E[c1, k] * E[c2, l]
                            H[k, l] += ee * h
                            H2[k, l] += ee * h2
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
    fresh Hessian (the steps are chord Newton steps on the exact gradient: the same minimum). Without
    ``lagged`` every step is a Newton step, but one after a step below CHORD_BELOW reuses the Hessian.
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
        if step < tol:
            mode = 0
        elif lagged:
            mode = 2 if fresh >= 2 else 1
        else:  # Newton; after a step below CHORD_BELOW the Hessian has barely moved: a chord step follows
            mode = 1 if (step < CHORD_BELOW and fresh < 2) else 2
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
    minimum); held coordinates stay. Each frame takes Newton steps on a fresh Hessian (a second-order
    evaluation costs about two gradient-only ones since it is summed per subtree: cheaper than the chord
    steps on the previous frame's Hessian, which converge linearly)."""
    q = q0.copy()
    nf = free.shape[0]
    H_keep = np.zeros((nf, nf))
    D_keep = np.zeros(nf)
    # run: frames just before i solved with every coordinate determined. Only those may be extrapolated
    # from: a frame whose markers were missing holds a stale pose, and extrapolating
    # from it into the first solved frame after it throws the start far away (found cold: two blank
    # leading frames made every later frame diverge)
    run = 0
    for i in range(obs_all.shape[0]):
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
                            pen_scale, max_iter, tol, False, err_out[i], loc_out[i], H_keep, D_keep, False)
        for k in range(q.shape[0]):
            q_out[i, k] = q[k]
        run += 1
        for k in range(nf):
            if hold_all[i, k]:
                run = 0
                break
        cost_out[i] = c
        it_out[i] = it


@njit(cache=True)
def data_size(P, present, rows):
    """Median distance [data units] of the markers present from their frame's centre, over frames ``rows``
    of P (N, M, 3), present (N, M) (the unit check's size of the data); NaN if none is present."""
    M = P.shape[1]
    d = np.empty(rows.shape[0] * M)
    k = 0
    c = np.empty(3)
    for i in rows:
        n = 0
        c[0] = c[1] = c[2] = 0.0
        for j in range(M):
            if present[i, j]:
                n += 1
                for r in range(3):
                    c[r] += P[i, j, r]
        if n == 0:
            continue
        for r in range(3):
            c[r] /= n
        for j in range(M):
            if present[i, j]:
                d[k] = np.sqrt((P[i, j, 0] - c[0]) ** 2 + (P[i, j, 1] - c[1]) ** 2 + (P[i, j, 2] - c[2]) ** 2)
                k += 1
    return np.median(d[:k]) if k else np.nan
