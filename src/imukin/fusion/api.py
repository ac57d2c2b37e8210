"""Orientation estimation from gyroscope, accelerometer and (optionally) magnetometer recordings.

:func:`fuse` runs one method over a whole recording and returns a :class:`FusionResult`;
:func:`stream` returns an object whose ``update(gyr, acc, mag=None)`` takes one sample at a time.

Methods (``method=``):

==================  ==============================================================================
``"vqf"``           (default) the ``vqf`` package's ``VQF.updateBatch``; outputs passed through
                    unchanged (9D when ``mag`` is given, else 6D), with bias, rest and magnetic
                    disturbance detection. Parameters: :class:`~imukin.fusion.vqf_ref.VQFParams`.
``"vqf-offline"``   ``vqf.offlineVQF`` (non-causal). Same parameters.
``"imukin"``        imukin's own VQF-class filter (:mod:`imukin.fusion.own`); ``"imukin-offline"``
                    its offline variant. Parameters: ``OwnParams``.
``"madgwick"``      Madgwick 2010/2011 gradient descent, :class:`MadgwickParams` (beta).
``"mahony"``        Mahony et al. 2008 explicit complementary filter with bias, :class:`MahonyParams`.
``"ekf"``           quaternion extended Kalman filter, :class:`EKFParams`.
``"complementary"`` gyroscope integration with first-order accelerometer / magnetometer corrections,
                    :class:`ComplementaryParams`.
``"strapdown"``     gyroscope integration only (exact exponential map), :class:`StrapdownParams`.
==================  ==============================================================================

All quaternions are scalar-first, sensor-to-earth, earth frame ENU (docs/conventions.md). Keyword
parameters are checked against the method's parameter dataclass: a name it does not have is an
:class:`~imukin.errors.InputError` that lists the valid names. The sampling rate ``rate_hz`` is always
required.
"""

from __future__ import annotations

import difflib
import importlib
from dataclasses import dataclass, field, fields, replace
from typing import Any, Callable

import numpy as np

from imukin.errors import InputError
from imukin.methods import FUSION_METHODS
from imukin.fusion.complementary import ComplementaryFilter, ComplementaryParams, run_complementary
from imukin.fusion.ekf import EKFFilter, EKFParams, run_ekf
from imukin.fusion.madgwick import MadgwickFilter, MadgwickParams, run_madgwick
from imukin.fusion.mahony import MahonyFilter, MahonyParams, run_mahony
from imukin.fusion.base import check_q0, check_rate
from imukin.fusion.strapdown import StrapdownFilter, StrapdownParams, run_strapdown
from imukin.fusion.vqf_ref import VQF_NAMES, VQFParams, VQFStream, run_vqf, run_vqf_offline

__all__ = ["FusionResult", "fuse", "stream", "METHODS", "params_class"]

METHODS = FUSION_METHODS

_GAP_HINT = "fill or interpolate the gaps first, e.g. with imukin.signal.fill_gaps"


@dataclass(frozen=True)
class FusionResult:
    """Output of :func:`fuse`, one row per input sample.

    ``quat`` (N, 4): orientation, scalar-first, sensor-to-earth, ENU (heading arbitrary without a
    magnetometer). ``bias`` (N, 3): gyroscope bias estimate in rad/s, or None when the method has
    none. ``rest`` (N,) bool: rest detected, or None. ``mag_disturbance`` (N,) bool: magnetic
    disturbance detected, or None (no magnetometer, or no detection). ``params``: the parameter
    dataclass used (defaults filled in). ``extras``: method-specific outputs (``vqf``: ``quat6d``,
    ``bias_sigma`` and, 9D, ``delta``; ``ekf``: final ``covariance`` and ``mag_ref``).
    """

    quat: np.ndarray
    method: str
    rate_hz: float
    params: Any
    bias: np.ndarray | None = None
    rest: np.ndarray | None = None
    mag_disturbance: np.ndarray | None = None
    extras: dict = field(default_factory=dict)

    @property
    def n_samples(self) -> int:
        return int(self.quat.shape[0])


# ------------------------------------------------------------------------------------------------------
# methods
# ------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class _Method:
    params: Callable[[], type]
    batch: Callable | None       # (g, a, m, rate_hz, q0, params) -> dict (own filters) or None
    streamer: Callable | None    # (rate_hz, params, q0) -> stream object
    takes_q0: bool = True
    aliases: dict = field(default_factory=dict)


def _own():
    try:
        own = importlib.import_module("imukin.fusion.own")
    except ImportError as err:
        raise InputError(f"method 'imukin' not available ({err})") from None
    for name in ("OwnParams", "own_batch"):
        if not hasattr(own, name):
            raise InputError(f"method 'imukin' not available (imukin.fusion.own has no {name})")
    return own


_VQF_ALIASES = {v: k for k, v in VQF_NAMES.items()}

_TABLE = {
    "strapdown": _Method(lambda: StrapdownParams, run_strapdown, StrapdownFilter),
    "complementary": _Method(lambda: ComplementaryParams, run_complementary, ComplementaryFilter),
    "madgwick": _Method(lambda: MadgwickParams, run_madgwick, MadgwickFilter),
    "mahony": _Method(lambda: MahonyParams, run_mahony, MahonyFilter),
    "ekf": _Method(lambda: EKFParams, run_ekf, EKFFilter),
    "vqf": _Method(lambda: VQFParams, None, lambda r, p, q0: VQFStream(r, p), False, _VQF_ALIASES),
    "vqf-offline": _Method(lambda: VQFParams, None, None, False, _VQF_ALIASES),
    "imukin": _Method(lambda: _own().OwnParams, None, lambda r, p, q0: _own().OwnFilter(r, p), False),
    "imukin-offline": _Method(lambda: _own().OwnParams, None, None, False),
}


def _method(method) -> _Method:
    if not isinstance(method, str) or method not in _TABLE:
        near = difflib.get_close_matches(str(method), METHODS, n=1)
        raise InputError(f"unknown fusion method {method!r}" + (f" (did you mean {near[0]!r}?)" if near else ""),
                         hint="methods: " + ", ".join(METHODS))
    return _TABLE[method]


def params_class(method: str) -> type:
    """The parameter dataclass of ``method`` (e.g. ``params_class("madgwick") is MadgwickParams``)."""
    return _method(method).params()


def _make_params(method: str, spec: _Method, kwargs: dict):
    cls = spec.params()
    kwargs = dict(kwargs)
    base = kwargs.pop("params", None)
    if base is not None and not isinstance(base, cls):
        raise InputError(f"params= for method '{method}' must be a {cls.__name__}, got {type(base).__name__}")
    valid = [f.name for f in fields(cls)]
    resolved: dict = {}
    unknown = []
    for k, v in kwargs.items():
        name = spec.aliases.get(k, k)
        if name not in valid:
            unknown.append(k)
            continue
        if name in resolved:
            raise InputError(f"parameter {name!r} of method '{method}' given twice ({k!r} is an alias)")
        resolved[name] = v
    if unknown:
        sugg = []
        for k in unknown:
            near = difflib.get_close_matches(k, valid + list(spec.aliases), n=1)
            sugg.append(f"{k!r}" + (f" (did you mean {near[0]!r}?)" if near else ""))
        names = ", ".join(valid) if valid else "none"
        raise InputError(f"unknown parameter{'s' if len(unknown) > 1 else ''} {', '.join(sugg)} for method "
                         f"'{method}'", hint=f"valid parameters of {cls.__name__}: {names}"
                         + (" (vqf's camelCase names are accepted too)" if spec.aliases else ""))
    try:
        params = replace(base, **resolved) if base is not None else cls(**resolved)
    except TypeError as err:
        raise InputError(f"bad parameters for method '{method}': {err}") from None
    check = getattr(params, "check", None)
    if callable(check):
        check()
    return params


def _series(name: str, x, n: int | None = None) -> np.ndarray:
    if x is None:
        raise InputError(f"{name} is required: an (N, 3) array")
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a numeric (N, 3) array, got {type(x).__name__}") from None
    if a.ndim != 2 or a.shape[1] != 3:
        raise InputError(f"{name} must have shape (N, 3) (time on axis 0), got shape {a.shape}")
    if a.shape[0] == 0:
        raise InputError(f"{name} has no samples")
    if n is not None and a.shape[0] != n:
        raise InputError(f"{name} has {a.shape[0]} samples, the gyroscope {n}: the series must be sampled together")
    ok = np.isfinite(a).all(axis=1)
    if not ok.all():
        bad = np.flatnonzero(~ok)
        raise InputError(f"{name} has {bad.size} non-finite sample{'s' if bad.size > 1 else ''} (NaN or inf; "
                         f"first at sample {int(bad[0])})", hint=_GAP_HINT)
    return np.ascontiguousarray(a)


def fuse(gyr_rad_s, acc_m_s2, mag=None, *, rate_hz: float | None = None, method: str = "vqf", q0=None,
             **params) -> FusionResult:
    """Orientation of one IMU over a recording.

    ``gyr_rad_s`` (N, 3) rad/s, ``acc_m_s2`` (N, 3) m/s^2, ``mag`` (N, 3) any unit or None (6D),
    all finite and sampled together at ``rate_hz`` (required, Hz). ``method``: see the module docs.
    ``q0``: orientation before the first sample (4,), for the methods written in imukin (madgwick,
    mahony, ekf, complementary, strapdown); None: measured from the first sample. ``**params``: the
    method's parameters by name (or ``params=`` an instance of its parameter dataclass), e.g.
    ``fuse(g, a, rate_hz=100, method="madgwick", beta=0.1)``.
    """
    spec = _method(method)
    rate = check_rate(rate_hz)
    g = _series("gyr_rad_s", gyr_rad_s)
    a = _series("acc_m_s2", acc_m_s2, g.shape[0])
    m = None if mag is None else _series("mag", mag, g.shape[0])
    p = _make_params(method, spec, params)
    if q0 is not None and not spec.takes_q0:
        raise InputError(f"method '{method}' does not take q0 (it initialises itself from the data)",
                         hint="methods with q0: madgwick, mahony, ekf, complementary, strapdown")
    q = check_q0(q0)
    if spec.batch is not None:
        out = spec.batch(g, a, m, rate, q, p)
        extras = {k: v for k, v in out.items() if k not in ("quat", "bias")}
        return FusionResult(quat=out["quat"], method=method, rate_hz=rate, params=p, bias=out.get("bias"),
                            extras=extras)
    if method in ("vqf", "vqf-offline"):
        out = (run_vqf if method == "vqf" else run_vqf_offline)(g, a, m, rate, p)
        return FusionResult(quat=out["quat"], method=method, rate_hz=rate, params=p, bias=out["bias"],
                            rest=out["rest"], mag_disturbance=out["mag_disturbance"], extras=out["extras"])
    own = _own()
    fn = getattr(own, "own_batch" if method == "imukin" else "own_offline", None)
    if fn is None:
        raise InputError(f"method '{method}' not available (imukin.fusion.own has no "
                         f"{'own_batch' if method == 'imukin' else 'own_offline'})")
    res = fn(g, a, m, rate_hz=rate, params=p)
    extras = {}
    for key in ("quat6d", "delta", "bias_sigma"):
        v = getattr(res, key, None)
        if v is not None:
            extras[key] = v
    return FusionResult(quat=res.quat, method=method, rate_hz=rate, params=p, bias=getattr(res, "bias", None),
                        rest=getattr(res, "rest", None), mag_disturbance=getattr(res, "mag_disturbance", None),
                        extras=extras)


def stream(method: str = "vqf", rate_hz: float | None = None, *, q0=None, **params):
    """A streaming filter: ``f = stream("madgwick", 100.0, beta=0.05); q = f.update(gyr, acc, mag)``.

    ``update`` takes one sample (3-vectors; ``mag`` optional per sample: 9D or 6D update) and returns
    the (4,) orientation after it; fed the samples of a recording it returns the rows of
    :func:`fuse` for the same method, parameters and ``q0``. Offline methods cannot stream.
    """
    spec = _method(method)
    rate = check_rate(rate_hz)
    if spec.streamer is None:
        raise InputError(f"method '{method}' is offline (it needs the whole recording) and cannot stream",
                         hint="use fuse(), or stream an online method such as 'vqf'")
    p = _make_params(method, spec, params)
    if q0 is not None and not spec.takes_q0:
        raise InputError(f"method '{method}' does not take q0 (it initialises itself from the data)")
    check_q0(q0)  # the streaming object normalises q0 itself (once, as fuse does)
    return spec.streamer(rate, p, q0)
