"""Simbody's L-BFGS (``SimTKmath/Optimizers/src/lbfgs.cpp``), step for step.

Simbody's Assembler hands a problem with no equality constraint and no bounds to this optimizer (not to
IPOPT): Nocedal's 1990 L-BFGS with the More-Thuente line search (``mcsrch``/``mcstep``), as Simbody
modified it:

- the first step is 1/||g||_2 along -g; later ones start at 1 along the two-loop direction (diagonal
  scaling y's/y'y, ``m`` pairs, Simbody's Assembler uses 50);
- convergence: max_i |g_i| * max(1, |x_i|) / max(0.1, |f|) <= eps (Simbody's scaled infinity norm, not
  Nocedal's), tested before the first iteration and after each line search;
- line search: ftol 1e-4, gtol 0.9, at most 20 evaluations, xtol = SignificantReal = eps^0.875,
  stpmin 1e-20, stpmax 1e20; mcstep's bisection safeguard uses the float constant 0.66f;
- a failed line search ends the solve at the last point evaluated (Simbody throws, the Assembler catches
  and keeps that point when no constraint is violated).

:func:`lbfgs` returns where Simbody's optimizer stops, so a solver built on it stops where OpenSim stops.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["lbfgs", "SIGNIFICANT_REAL"]

#: SimTK::SignificantReal (double): the line search's xtol in Simbody's LBFGSOptimizer
SIGNIFICANT_REAL = float(np.finfo(float).eps ** 0.875)
_P66F = float(np.float32(0.66))  # mcstep's ".66f"
_FTOL, _GTOL, _STPMIN, _STPMAX, _MAXFEV, _XTRAPF = 1e-4, 0.9, 1e-20, 1e20, 20, 4.0


@njit(cache=True)
def _converged(x, f, g, eps) -> bool:
    """Simbody's scaled infinity norm of the gradient at or below eps."""
    fscale = 1.0 / max(0.1, abs(f))
    gn = 0.0
    for i in range(x.shape[0]):
        gn = max(gn, abs(g[i]) * fscale * max(1.0, abs(x[i])))
    return gn <= eps


def lbfgs(fg, x0, eps: float, m: int = 50, xtol: float = SIGNIFICANT_REAL):
    """Minimise ``fg(x) -> (f, g)`` from x0 (n,) as Simbody's LBFGSOptimizer does with convergence
    tolerance ``eps``. Returns (x, f, iterations, evaluations, status): status "converged" or the line
    search's failure (Simbody's exception text, shortened), x the point Simbody keeps."""
    x = np.array(x0, dtype=float)
    n = x.size
    f, g = fg(x)
    nfun = 1
    if n == 0 or _converged(x, float(f), g, eps):
        return x, f, 0, nfun, "converged"
    S = np.zeros((m, n))
    Y = np.zeros((m, n))
    rho = np.zeros(m)
    alpha = np.zeros(m)
    S[0] = -g
    stp1 = 1.0 / np.sqrt(g @ g)
    point = 0
    it = 0
    while True:
        it += 1
        bound = it - 1
        if it != 1:
            bound = min(bound, m)
            _direction(g, S, Y, rho, alpha, point, bound, m)
        stp = stp1 if it == 1 else 1.0
        g_old = g.copy()
        x, f, g, stp, info, nfev = _mcsrch(fg, x, f, g, S[point], stp, xtol)
        nfun += nfev
        if info != 1:
            return x, f, it, nfun, _FAIL.get(info, f"line search info {info}")
        S[point] *= stp
        Y[point] = g - g_old
        point = point + 1 if point + 1 < m else 0
        if _converged(x, float(f), g, eps):
            return x, f, it, nfun, "converged"


@njit(cache=True)
def _direction(g, S, Y, rho, alpha, point, bound, m):
    """Nocedal's two-loop recursion as lbfgs.cpp runs it; the direction goes into S[point]."""
    n = g.shape[0]
    last = point - 1 if point > 0 else m - 1
    ys = 0.0
    yy = 0.0
    for i in range(n):
        ys += Y[last, i] * S[last, i]
        yy += Y[last, i] * Y[last, i]
    diag = ys / yy
    rho[last] = 1.0 / ys
    w = np.empty(n)
    for i in range(n):
        w[i] = -g[i]
    cp = point
    for _ in range(bound):
        cp = cp - 1 if cp > 0 else m - 1
        sq = 0.0
        for i in range(n):
            sq += S[cp, i] * w[i]
        alpha[cp] = rho[cp] * sq
        for i in range(n):
            w[i] += -alpha[cp] * Y[cp, i]
    for i in range(n):
        w[i] *= diag
    for _ in range(bound):
        yr = 0.0
        for i in range(n):
            yr += Y[cp, i] * w[i]
        beta = alpha[cp] - rho[cp] * yr
        for i in range(n):
            w[i] += beta * S[cp, i]
        cp = cp + 1 if cp + 1 < m else 0
    for i in range(n):
        S[point, i] = w[i]


_FAIL = {2: "line search: relative width of the interval of uncertainty at most xtol",
         3: "line search: more than 20 function evaluations", 4: "line search: step too small",
         5: "line search: step too large", 6: "line search: rounding errors prevent further progress",
         8: "line search: not a descent direction"}


def _mcsrch(fg, x, f, g, s, stp, xtol):
    """More-Thuente line search as Simbody's ``mcsrch_``: returns (x, f, g, stp, info, nfev)."""
    dginit = float(g @ s)
    if dginit >= 0.0:
        return x, f, g, stp, 8, 0
    brackt, stage1 = False, True
    nfev = 0
    finit = f
    dgtest = _FTOL * dginit
    width = _STPMAX - _STPMIN
    width1 = 2 * width
    wa = x.copy()
    stx, fx, dgx = 0.0, finit, dginit
    sty, fy, dgy = 0.0, finit, dginit
    infoc = 1
    while True:
        if brackt:
            stmin, stmax = min(stx, sty), max(stx, sty)
        else:
            stmin, stmax = stx, stp + _XTRAPF * (stp - stx)
        stp = min(max(stp, _STPMIN), _STPMAX)
        if ((brackt and (stp <= stmin or stp >= stmax)) or nfev >= _MAXFEV - 1 or infoc == 0
                or (brackt and stmax - stmin <= xtol * stmax)):
            stp = stx
        x = wa + stp * s
        f, g = fg(x)
        nfev += 1
        info = 0
        dg = float(g @ s)
        ftest1 = finit + stp * dgtest
        if (brackt and (stp <= stmin or stp >= stmax)) or infoc == 0:
            info = 6
        if stp == _STPMAX and f <= ftest1 and dg <= dgtest:
            info = 5
        if stp == _STPMIN and (f > ftest1 or dg >= dgtest):
            info = 4
        if nfev >= _MAXFEV:
            info = 3
        if brackt and stmax - stmin <= xtol * stmax:
            info = 2
        if f <= ftest1 and abs(dg) <= _GTOL * (-dginit):
            info = 1
        if info != 0:
            return x, f, g, stp, info, nfev
        if stage1 and f <= ftest1 and dg >= min(_FTOL, _GTOL) * dginit:
            stage1 = False
        if stage1 and f <= fx and f > ftest1:
            fm = f - stp * dgtest
            fxm = fx - stx * dgtest
            fym = fy - sty * dgtest
            dgm = dg - dgtest
            dgxm = dgx - dgtest
            dgym = dgy - dgtest
            stx, fxm, dgxm, sty, fym, dgym, stp, brackt, infoc = _mcstep(
                stx, fxm, dgxm, sty, fym, dgym, stp, fm, dgm, brackt, stmin, stmax)
            fx = fxm + stx * dgtest
            fy = fym + sty * dgtest
            dgx = dgxm + dgtest
            dgy = dgym + dgtest
        else:
            stx, fx, dgx, sty, fy, dgy, stp, brackt, infoc = _mcstep(
                stx, fx, dgx, sty, fy, dgy, stp, f, dg, brackt, stmin, stmax)
        if brackt:
            if abs(sty - stx) >= 0.66 * width1:
                stp = stx + (sty - stx) / 2
            width1 = width
            width = abs(sty - stx)


def _mcstep(stx, fx, dx, sty, fy, dy, stp, fp, dp, brackt, stpmin, stpmax):
    """Simbody's ``mcstep_``: safeguarded cubic/quadratic step; returns the updated
    (stx, fx, dx, sty, fy, dy, stp, brackt, info)."""
    if ((brackt and (stp <= min(stx, sty) or stp >= max(stx, sty))) or dx * (stp - stx) >= 0.0
            or stpmax < stpmin):
        return stx, fx, dx, sty, fy, dy, stp, brackt, 9
    sgnd = dp * (dx / abs(dx))
    if fp > fx:
        info, bound = 1, True
        theta = (fx - fp) * 3 / (stp - stx) + dx + dp
        s = max(abs(theta), abs(dx), abs(dp))
        d = theta / s
        gamma = s * np.sqrt(d * d - dx / s * (dp / s))
        if stp < stx:
            gamma = -gamma
        p = gamma - dx + theta
        q = gamma - dx + gamma + dp
        r = p / q
        stpc = stx + r * (stp - stx)
        stpq = stx + dx / ((fx - fp) / (stp - stx) + dx) / 2 * (stp - stx)
        stpf = stpc if abs(stpc - stx) < abs(stpq - stx) else stpc + (stpq - stpc) / 2
        brackt = True
    elif sgnd < 0.0:
        info, bound = 2, False
        theta = (fx - fp) * 3 / (stp - stx) + dx + dp
        s = max(abs(theta), abs(dx), abs(dp))
        d = theta / s
        gamma = s * np.sqrt(d * d - dx / s * (dp / s))
        if stp > stx:
            gamma = -gamma
        p = gamma - dp + theta
        q = gamma - dp + gamma + dx
        r = p / q
        stpc = stp + r * (stx - stp)
        stpq = stp + dp / (dp - dx) * (stx - stp)
        stpf = stpc if abs(stpc - stp) > abs(stpq - stp) else stpq
        brackt = True
    elif abs(dp) < abs(dx):
        info, bound = 3, True
        theta = (fx - fp) * 3 / (stp - stx) + dx + dp
        s = max(abs(theta), abs(dx), abs(dp))
        d = theta / s
        d = d * d - dx / s * (dp / s)
        gamma = s * np.sqrt(max(0.0, d))
        if stp > stx:
            gamma = -gamma
        p = gamma - dp + theta
        q = gamma + (dx - dp) + gamma
        r = p / q
        if r < 0.0 and gamma != 0.0:
            stpc = stp + r * (stx - stp)
        elif stp > stx:
            stpc = stpmax
        else:
            stpc = stpmin
        stpq = stp + dp / (dp - dx) * (stx - stp)
        if brackt:
            stpf = stpc if abs(stp - stpc) < abs(stp - stpq) else stpq
        else:
            stpf = stpc if abs(stp - stpc) > abs(stp - stpq) else stpq
    else:
        info, bound = 4, False
        if brackt:
            theta = (fp - fy) * 3 / (sty - stp) + dy + dp
            s = max(abs(theta), abs(dy), abs(dp))
            d = theta / s
            gamma = s * np.sqrt(d * d - dy / s * (dp / s))
            if stp > sty:
                gamma = -gamma
            p = gamma - dp + theta
            q = gamma - dp + gamma + dy
            r = p / q
            stpc = stp + r * (sty - stp)
            stpf = stpc
        elif stp > stx:
            stpf = stpmax
        else:
            stpf = stpmin
    if fp > fx:
        sty, fy, dy = stp, fp, dp
    else:
        if sgnd < 0.0:
            sty, fy, dy = stx, fx, dx
        stx, fx, dx = stp, fp, dp
    stpf = max(stpmin, min(stpmax, stpf))
    stp = stpf
    if brackt and bound:
        d = stx + (sty - stx) * _P66F
        stp = min(d, stp) if sty > stx else max(d, stp)
    return stx, fx, dx, sty, fy, dy, stp, brackt, info
