"""Baselines every prediction is reported beside (numpy only).

All act on the IMU-derived angle of each joint, frame by frame, causally (only the current and past
frames), and predict the true angle ``h`` samples ahead:

* ``hold``: the last value, x[t].
* ``constant-velocity``: linear extrapolation x[t] + h v[t], v the least-squares slope of the last
  ``span`` samples (``span = 2``: the two-point difference). The span is chosen per joint and horizon
  on the training data (2 .. window) so the baseline is as strong as it can be.
* ``ar``: a linear autoregressive model fitted per joint and horizon by ridge least squares on the
  training data, predicting directly h ahead from the last p samples of *every* predicted joint (a
  vector AR, the linear counterpart of the networks; p from {window, 2 window, 4 window} chosen on the
  tail of each training trial, then refitted on all of it; frames with less history than p use the
  order-window model):
  y_j[t+h] = x_j[t] + b + sum_k sum_i a_ki x_k[t-i], i = 0..p-1.

The fitted parameters are plain numbers (:meth:`Baselines.to_dict`), saved with every model.
"""

from __future__ import annotations

import numpy as np

__all__ = ["BASELINES", "BASELINE_LABELS", "hold", "slope", "constant_velocity", "lag_matrix", "ar_design", "fit_ar",
           "ar_predict", "fit_cv_span", "Baselines"]

BASELINES = ("hold", "constant-velocity", "ar")
BASELINE_LABELS = {"hold": "hold last value", "constant-velocity": "constant velocity", "ar": "linear AR"}


def hold(x: np.ndarray, h: int) -> np.ndarray:
    """Prediction of x[t + h] made at t: x[t]."""
    return np.asarray(x, float).copy()


def slope(x: np.ndarray, span: int) -> np.ndarray:
    """(N,) least-squares slope [per sample] of the last ``span`` samples ending at each t (NaN before)."""
    x = np.asarray(x, float)
    n = x.shape[0]
    out = np.full(n, np.nan)
    if span < 2:
        raise ValueError("span must be >= 2")
    if n < span:
        return out
    k = np.arange(span, dtype=float)
    w = (k - k.mean()) / np.sum((k - k.mean()) ** 2)
    from numpy.lib.stride_tricks import sliding_window_view
    out[span - 1:] = sliding_window_view(x, span) @ w
    return out


def constant_velocity(x: np.ndarray, h: int, span: int = 2) -> np.ndarray:
    """Prediction of x[t + h]: x[t] + h * slope over the last ``span`` samples."""
    return np.asarray(x, float) + h * slope(x, span)


def lag_matrix(x: np.ndarray, p: int, pad: bool = False) -> np.ndarray:
    """(N, p): column i is x[t - i]; before the first sample NaN, or with ``pad`` the first sample."""
    x = np.asarray(x, float)
    n = x.shape[0]
    out = np.full((n, p), x[0] if (pad and n) else np.nan)
    for i in range(p):
        out[i:, i] = x[: n - i] if i else x
    return out


def ar_design(x: np.ndarray, p: int) -> np.ndarray:
    """(N, J p + 1) regressors of the AR model: p padded lags of each column of ``x`` (N,) or (N, J), and 1."""
    x = np.asarray(x, float)
    cols = x[:, None] if x.ndim == 1 else x
    return np.column_stack([lag_matrix(cols[:, k], p, pad=True) for k in range(cols.shape[1])] + [np.ones(x.shape[0])])


def _solve(G, c, ridge):
    m = G.shape[0] - 1
    lam = ridge * max(np.trace(G[:m, :m]) / max(m, 1), 1e-12)
    R = np.zeros_like(G)
    R[np.arange(m), np.arange(m)] = lam              # no penalty on the intercept
    return np.linalg.solve(G + R, c)


def fit_ar(xs, ys, p: int, ridge: float = 1e-6, joint: int | None = None, rows=None) -> np.ndarray:
    """AR coefficients (J p + 1,) of y[t] - x_j[t] = b + sum_k sum_i a_ki x_k[t - i] by ridge least squares
    over every frame of every (x, y) pair where y is finite (y[t]: the value to predict at frame t).

    x: (N,) (univariate; joint ignored) or (N, J) with ``joint`` the column predicted; rows: optional
    list of (N,) boolean masks of the frames to fit on.
    """
    m = ar_design(np.asarray(xs[0], float)[:1], p).shape[1]
    G, c, n = np.zeros((m, m)), np.zeros(m), 0
    for i, (x, y) in enumerate(zip(xs, ys)):
        x = np.asarray(x, float)
        A = ar_design(x, p)
        base = x if x.ndim == 1 else x[:, joint]
        r = np.asarray(y, float) - base
        ok = np.isfinite(r) & (np.arange(r.shape[0]) >= p - 1)      # padded lags are not fitted on
        if rows is not None:
            ok &= rows[i]
        A, r = A[ok], r[ok]
        G += A.T @ A
        c += A.T @ r
        n += int(ok.sum())
    return _solve(G, c, ridge) if n >= m else np.zeros(m)


def ar_predict(x: np.ndarray, coef: np.ndarray, joint: int | None = None) -> np.ndarray:
    """Prediction made at each frame by the AR model ``coef`` (see :func:`fit_ar`)."""
    x = np.asarray(x, float)
    cols = 1 if x.ndim == 1 else x.shape[1]
    p = (coef.size - 1) // cols
    base = x if x.ndim == 1 else x[:, joint]
    return base + ar_design(x, p) @ coef


def fit_cv_span(xs, ys, h: int, max_span: int) -> int:
    """The span (2..max_span) whose constant-velocity prediction has the least squared error on the
    training pairs (x, y)."""
    best, best_err = 2, np.inf
    for s in range(2, max(2, max_span) + 1):
        err, n = 0.0, 0
        for x, y in zip(xs, ys):
            d = constant_velocity(x, h, s) - y
            ok = np.isfinite(d)
            err += float(np.sum(d[ok] ** 2))
            n += int(ok.sum())
        if n and err / n < best_err - 1e-12:
            best, best_err = s, err / n
    return best


class Baselines:
    """The three baselines, fitted for each horizon (samples) and joint."""

    def __init__(self, joints, horizons, window: int, cv_span, ar_coef, ar_coef_short=None):
        self.joints = list(joints)
        self.horizons = [int(h) for h in horizons]
        self.window = int(window)
        self.cv_span = np.asarray(cv_span, int)                          # (H, J)
        self.ar_coef = [[np.asarray(c, float) for c in row] for row in ar_coef]   # (H, J) of (J p + 1,)
        self.ar_coef_short = ([[np.asarray(c, float) for c in row] for row in ar_coef_short]
                              if ar_coef_short is not None else self.ar_coef)
        J = len(self.joints)
        self.ar_order = np.array([[(c.size - 1) // J for c in row] for row in self.ar_coef], int)

    @classmethod
    def fit(cls, xs, ys, joints, horizons, window: int, orders=None, val_fraction: float = 0.15,
            ridge: float = 1e-4) -> "Baselines":
        """xs: list of (N, J) IMU-derived angles; ys: list of (N, H, J) targets (NaN where unknown);
        orders: AR orders to choose from on the last ``val_fraction`` of each trial (default: window,
        2 window, 4 window)."""
        H, J = len(horizons), len(joints)
        orders = sorted({int(o) for o in (orders or (window, 2 * window, 4 * window)) if int(o) >= 1})
        span = np.zeros((H, J), int)
        coef = [[None] * J for _ in range(H)]
        short = [[None] * J for _ in range(H)]
        splits = [x.shape[0] - int(round(val_fraction * x.shape[0])) for x in xs]
        val_rows = [np.arange(x.shape[0]) >= s for x, s in zip(xs, splits)]
        for k, h in enumerate(horizons):
            for j in range(J):
                span[k, j] = fit_cv_span([x[:, j] for x in xs], [y[:, k, j] for y in ys], h, window)
        # AR: for each order, one Gram matrix per horizon serves every joint (same regressors)
        fits = {}
        for p in orders:
            A = [ar_design(x, p) for x in xs]
            for k in range(H):
                fit_rows = [np.arange(x.shape[0]) + horizons[k] < s for x, s in zip(xs, splits)]
                R = [y[:, k, :] - x for x, y in zip(xs, ys)]
                ok = [np.all(np.isfinite(r), axis=1) & (np.arange(r.shape[0]) >= max(window, p) - 1) for r in R]
                m = A[0].shape[1]
                Gf, Cf, Ga, Ca, nf = np.zeros((m, m)), np.zeros((m, J)), np.zeros((m, m)), np.zeros((m, J)), 0
                for a, r, o, f in zip(A, R, ok, fit_rows):
                    af, rf = a[o & f], r[o & f]
                    aa, ra = a[o], r[o]
                    Gf += af.T @ af
                    Cf += af.T @ rf
                    Ga += aa.T @ aa
                    Ca += aa.T @ ra
                    nf += af.shape[0]
                c_all = _solve(Ga, Ca, ridge)
                val = np.full(J, np.inf)
                if len(orders) > 1 and val_fraction > 0 and nf >= m:
                    c_fit = _solve(Gf, Cf, ridge)
                    e = np.concatenate([(a @ c_fit - r)[o & v] for a, r, o, v in zip(A, R, ok, val_rows)])
                    if e.shape[0]:
                        val = np.mean(e * e, axis=0)
                fits[(p, k)] = (c_all, val)
        for k in range(H):
            for j in range(J):
                p = min(orders, key=lambda q: (fits[(q, k)][1][j], q))
                coef[k][j] = fits[(p, k)][0][:, j]
                short[k][j] = fits[(orders[0], k)][0][:, j]
        return cls(joints, horizons, window, span, coef, short)

    def predict(self, x: np.ndarray) -> dict[str, np.ndarray]:
        """{baseline: (N, H, J)} predictions made at each frame of ``x`` (N, J); NaN for the first
        window - 1 frames (the networks' warm-up), so every method is scored on the same frames."""
        x = np.asarray(x, float)
        n = x.shape[0]
        out = {b: np.full((n, len(self.horizons), len(self.joints)), np.nan) for b in BASELINES}
        for k, h in enumerate(self.horizons):
            for j in range(len(self.joints)):
                out["hold"][:, k, j] = hold(x[:, j], h)
                out["constant-velocity"][:, k, j] = constant_velocity(x[:, j], h, int(self.cv_span[k, j]))
                p = int(self.ar_order[k, j])
                a = ar_predict(x, self.ar_coef[k][j], j)
                if p > 1:     # too little history for the chosen order: the shortest order's model
                    a[: p - 1] = ar_predict(x[: p - 1], self.ar_coef_short[k][j], j)
                out["ar"][:, k, j] = a
        w = min(self.window - 1, n)
        for v in out.values():
            v[:w] = np.nan
        return out

    def to_dict(self) -> dict:
        return {"joints": self.joints, "horizons_samples": self.horizons, "window": self.window,
                "cv_span": self.cv_span.tolist(), "ar_order": self.ar_order.tolist(),
                "ar_coef": [[c.tolist() for c in row] for row in self.ar_coef],
                "ar_coef_short": [[c.tolist() for c in row] for row in self.ar_coef_short],
                "ar_form": "y_j[t+h] = x_j[t] + b + sum_k sum_i a_ki x_k[t-i]; coefficients "
                           "[a_00..a_0(p-1), a_10.., ..., b] (joint-major), samples before the first = the first"}

    @classmethod
    def from_dict(cls, d: dict) -> "Baselines":
        return cls(d["joints"], d["horizons_samples"], d["window"], d["cv_span"], d["ar_coef"], d.get("ar_coef_short"))
