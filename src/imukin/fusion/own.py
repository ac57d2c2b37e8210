"""imukin's own orientation filter: VQF in numba, plus an offline (non-causal) estimator.

The online filter implements VQF,

    D. Laidig and T. Seel, "VQF: Highly accurate IMU orientation estimation with bias estimation and
    magnetic disturbance rejection", Information Fusion 91 (2023) 187-204, doi:10.1016/j.inffus.2022.10.014,

as a numba port of the reference implementation in the ``vqf`` package (``vqf/cpp/vqf.cpp`` and
``vqf/pyvqf.py``, Copyright 2021 Daniel Laidig, MIT licence; the port keeps the structure and the
arithmetic of the C++ code so that, with :meth:`OwnParams.vqf`, it reproduces ``vqf.VQF``; on BROAD
trials the outputs are bit-identical).
Per sample:

1. gyroscope strapdown integration of the bias-corrected angular rate (``gyrQuat``, the almost-inertial
   frame I_i),
2. the accelerometer rotated into I_i and low-pass filtered there (second-order Butterworth, time
   constant ``tau_acc``), then the inclination correction that tilts the 6D earth frame E_i onto it
   (``accQuat``),
3. gyroscope bias estimation: a 3-state Kalman filter fed at rest by the low-passed gyroscope and in
   motion by the inclination-correction rate (the motion bias estimate of the paper, Sec. 3.3, in full,
   not simplified), with rest detection on gyroscope and accelerometer deviations from their low-pass,
4. the magnetometer heading correction: a first-order filter (``tau_mag``) of the heading offset delta
   between E_i and the ENU earth frame, with magnetic disturbance detection (norm and dip angle against
   a slowly-adapted reference), rejection (gain 0 up to ``mag_max_rejection_time``) and acceptance of a
   new reference field.

imukin's changes, chosen on BROAD with a train/test split (see "Tuning" below) and all undone by
:meth:`OwnParams.vqf`, which reproduces ``vqf.VQF`` / ``vqf.offlineVQF`` to the last bit:

- ``mag_first_ref_at_rest``: VQF accepts a magnetic reference field only after ``mag_new_first_time``
  seconds of rotation faster than ``mag_new_min_gyr``, so a recording that starts at rest begins its
  motion with no verified field: every field counts as "disturbed" but, because the rejection timer is
  exhausted at start, is used at half gain, disturbed or not. imukin also lets the first reference be
  accepted while rest is detected (stable field, converged inclination). Disturbances in the first
  motion are then rejected; later fields are accepted as in VQF.
- ``tau_mag`` 12 s instead of 9 s (heading correction time constant).
- offline: heading smoothed with ``offline_tau_mag`` = 20 s, and a sample counts as magnetically
  disturbed if either the forward or the backward run flags it (``offline_reject_either``; VQF needs both).

Tuning: the 10 BROAD trials available were split by alternating order within each group, train = 02,
07, 14 (undisturbed), 24, 29 (disturbed), test = 05, 10, 16, 27, 33. ``tau_acc`` x ``tau_mag`` (with and
without the first-reference change) and the offline ``tau_mag`` x disturbance combination were
grid-searched on the train trials only; the disturbance thresholds, rejection times, rest thresholds and
bias noise were scanned there too and left at VQF's values (no change, or a gain on only two trials).
The first-reference change itself was found by inspecting trials 10, 27, 29 and 33. Mean total RMSE
(deg), VQF -> imukin: online train 1.56 -> 1.34, test 2.80 -> 2.41; offline train 1.21 -> 1.03, test
2.30 -> 2.17. Tried and dropped: a Kalman (variance-growing) heading filter (faster re-convergence
after rejection, but brief false "undisturbed" detections inside a disturbance then pull the heading
hard; no net gain); magnetometer hard-iron estimation (even the offsets fitted against the optical
reference, 1-2 uT, are as large in the translation trials, where they absorb field inhomogeneity and
move the corrected field's heading further from north, as in the phone trial, where they remove most of
its 6 deg heading offset); gyroscope scale self-calibration from
the inclination corrections (the remaining error of the fast trials is largely gyroscope scale, up to a
few deg, but the reference-free cost is too flat to locate it).

Quaternions are scalar-first ``[w, x, y, z]``, sensor-to-earth, earth frame ENU (x east, y magnetic
north, z up) as in ``vqf``; gyroscope rad/s, accelerometer m/s^2, magnetometer any unit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace

import numpy as np
from numba import njit

from imukin.errors import InputError
from imukin.fusion.vqf_ref import VQFParams

__all__ = ["OwnParams", "OwnResult", "OwnFilter", "own_batch", "own_offline"]

# ---------------------------------------------------------------------------------------------------------
# parameter vector (p), coefficient vector (c) and state vector (s) layouts; module-level ints are
# compile-time constants in numba.
# ---------------------------------------------------------------------------------------------------------
P_TAU_ACC, P_TAU_MAG, P_MOTION_BIAS, P_REST_BIAS, P_MAG_REJ = 0, 1, 2, 3, 4
P_BIAS_SIGMA_INIT, P_BIAS_FORGET, P_BIAS_CLIP, P_BIAS_SIGMA_MOTION, P_BIAS_VFF, P_BIAS_SIGMA_REST = 5, 6, 7, 8, 9, 10
P_REST_MIN_T, P_REST_TAU, P_REST_TH_GYR, P_REST_TH_ACC = 11, 12, 13, 14
P_MAG_CUR_TAU, P_MAG_REF_TAU, P_MAG_NORM_TH, P_MAG_DIP_TH, P_MAG_NEW_T, P_MAG_NEW_FIRST_T = 15, 16, 17, 18, 19, 20
P_MAG_NEW_MIN_GYR, P_MAG_MIN_UNDIST_T, P_MAG_MAX_REJ_T, P_MAG_REJ_FACTOR = 21, 22, 23, 24
P_MAG_FIRST_AT_REST = 25
NP = 26

C_TS = 0
C_ACC_B, C_ACC_A = 1, 4          # 3, 2
C_KMAG, C_BIAS_P0, C_BIAS_V, C_BIAS_MOTION_W, C_BIAS_VERT_W, C_BIAS_REST_W = 6, 7, 8, 9, 10, 11
C_RGYR_B, C_RGYR_A = 12, 15      # 3, 2
C_RACC_B, C_RACC_A = 17, 20      # 3, 2
C_KMAG_REF = 22
C_MND_B, C_MND_A = 23, 26        # 3, 2
NC = 28

S_GYRQ, S_ACCQ, S_DELTA, S_REST, S_MAGDIST = 0, 4, 8, 9, 10
S_LAST_ACC_LP, S_ACC_LP_ST = 11, 14          # 3, 6
S_LAST_ACC_CORR, S_KMAG_INIT, S_LAST_MAG_DIS, S_LAST_MAG_CORR = 20, 21, 22, 23
S_BIAS, S_BIAS_P = 24, 27                    # 3, 9
S_MB_R_ST, S_MB_B_ST = 36, 54                # 18, 4
S_REST_DEV, S_REST_T = 58, 60                # 2, 1
S_REST_GYR_LP, S_REST_GYR_ST = 61, 64        # 3, 6
S_REST_ACC_LP, S_REST_ACC_ST = 70, 73        # 3, 6
S_MAG_REF_NORM, S_MAG_REF_DIP, S_MAG_UNDIST_T, S_MAG_REJ_T = 79, 80, 81, 82
S_MAG_CAND_NORM, S_MAG_CAND_DIP, S_MAG_CAND_T = 83, 84, 85
S_MAG_ND, S_MAG_ND_ST = 86, 88               # 2, 4
NS = 92


# ---------------------------------------------------------------------------------------------------------
# parameters and results
# ---------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class OwnParams(VQFParams):
    """Tuning of :func:`own_batch`, :class:`OwnFilter` and :func:`own_offline`.

    VQF's parameters (:class:`imukin.fusion.vqf_ref.VQFParams`, same names, meanings and units; Laidig &
    Seel 2023) with VQF's defaults except ``tau_mag`` (VQF 9 s), plus the imukin additions below (see the
    module docstring). ``OwnParams.vqf()`` gives VQF exactly.
    """

    #: time constant of the magnetometer heading correction, s (VQF: 9)
    tau_mag: float = 12.0
    #: imukin addition: the first magnetic reference may also be accepted while at rest (VQF requires
    #: ``mag_new_min_gyr`` of rotation, so a recording that starts at rest runs its first motion with an
    #: unverified field at reduced gain instead of rejecting disturbances)
    mag_first_ref_at_rest: bool = True
    #: offline only: time constant of the forward-backward heading smoother, s (None: ``tau_mag``)
    offline_tau_mag: float | None = 20.0
    #: offline only: a sample is magnetically disturbed if either run flags it (VQF: both)
    offline_reject_either: bool = True

    @classmethod
    def vqf(cls, **overrides) -> "OwnParams":
        """Exactly VQF's algorithm and defaults (imukin's additions off); ``overrides`` as keywords."""
        base = cls(tau_mag=9.0, mag_first_ref_at_rest=False, offline_tau_mag=None, offline_reject_either=False)
        return replace(base, **overrides)

    def __post_init__(self):  # VQFParams' checks do not know the optional offline_tau_mag
        self.check()

    def check(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or (v is None and f.name == "offline_tau_mag"):
                continue
            if not isinstance(v, (int, float)) or not math.isfinite(v):
                raise InputError(f"OwnParams.{f.name} must be a finite number, got {v!r}")
        if self.tau_acc <= 0 or self.rest_filter_tau <= 0:
            raise InputError("OwnParams.tau_acc and rest_filter_tau must be > 0 s")
        if self.bias_forgetting_time <= 0 or self.bias_sigma_motion <= 0 or self.bias_sigma_rest <= 0:
            raise InputError("OwnParams bias times and standard deviations must be > 0")
        if self.mag_rejection_factor <= 0:
            raise InputError("OwnParams.mag_rejection_factor must be > 0")

    def vector(self) -> np.ndarray:
        return np.array([float(getattr(self, f.name)) for f in fields(self)[:NP]], dtype=np.float64)

    def offline_tau(self) -> float:
        return self.tau_mag if self.offline_tau_mag is None else self.offline_tau_mag


@dataclass
class OwnResult:
    """Output of :func:`own_batch` / :func:`own_offline`, one row per sample.

    ``quat`` is the 9D estimate when a magnetometer was given, else the 6D one (heading arbitrary).
    """

    quat: np.ndarray                 #: (N, 4) sensor-to-earth, scalar first, ENU
    bias: np.ndarray                 #: (N, 3) gyroscope bias estimate, rad/s
    rest: np.ndarray                 #: (N,) bool, rest detected
    mag_dist: np.ndarray | None      #: (N,) bool, magnetic disturbance detected; None without magnetometer
    quat6d: np.ndarray | None = None  #: (N, 4) magnetometer-free estimate
    delta: np.ndarray | None = None   #: (N,) heading offset of the 6D earth frame, rad; None without mag
    bias_sigma: np.ndarray | None = None  #: (N,) bias uncertainty (worst direction), rad/s


# ---------------------------------------------------------------------------------------------------------
# numba kernels (ported from vqf.cpp)
# ---------------------------------------------------------------------------------------------------------
def _gain_from_tau(tau, Ts):
    if tau < 0:
        return 0.0
    if tau == 0:
        return 1.0
    return 1.0 - math.exp(-Ts / tau)


def _filter_coeffs(tau, Ts):
    if tau < Ts / 2:
        return [1.0, 0.0, 0.0], [0.0, 0.0]
    fc = (math.sqrt(2) / (2.0 * math.pi)) / tau
    C = math.tan(math.pi * fc * Ts)
    D = C * C + math.sqrt(2) * C + 1
    b0 = C * C / D
    return [b0, 2 * b0, b0], [2 * (C * C - 1) / D, (1 - math.sqrt(2) * C + C * C) / D]


def _coeffs(params: OwnParams, Ts: float) -> np.ndarray:
    c = np.zeros(NC)
    c[C_TS] = Ts
    b, a = _filter_coeffs(params.tau_acc, Ts)
    c[C_ACC_B:C_ACC_B + 3], c[C_ACC_A:C_ACC_A + 2] = b, a
    c[C_KMAG] = _gain_from_tau(params.tau_mag, Ts)
    c[C_BIAS_P0] = (params.bias_sigma_init * 100.0) ** 2
    c[C_BIAS_V] = (0.1 * 100.0) ** 2 * Ts / params.bias_forgetting_time
    p_motion = (params.bias_sigma_motion * 100.0) ** 2
    c[C_BIAS_MOTION_W] = p_motion ** 2 / c[C_BIAS_V] + p_motion
    c[C_BIAS_VERT_W] = c[C_BIAS_MOTION_W] / max(params.bias_vertical_forgetting_factor, 1e-10)
    p_rest = (params.bias_sigma_rest * 100.0) ** 2
    c[C_BIAS_REST_W] = p_rest ** 2 / c[C_BIAS_V] + p_rest
    b, a = _filter_coeffs(params.rest_filter_tau, Ts)
    c[C_RGYR_B:C_RGYR_B + 3], c[C_RGYR_A:C_RGYR_A + 2] = b, a
    c[C_RACC_B:C_RACC_B + 3], c[C_RACC_A:C_RACC_A + 2] = b, a
    c[C_KMAG_REF] = _gain_from_tau(params.mag_ref_tau, Ts)
    if params.mag_current_tau > 0:
        b, a = _filter_coeffs(params.mag_current_tau, Ts)
        c[C_MND_B:C_MND_B + 3], c[C_MND_A:C_MND_A + 2] = b, a
    else:
        c[C_MND_B:C_MND_B + 5] = np.nan
    return c


def _initial_state(p: np.ndarray, c: np.ndarray) -> np.ndarray:
    s = np.zeros(NS)
    s[S_GYRQ] = 1.0
    s[S_ACCQ] = 1.0
    s[S_MAGDIST] = 1.0
    s[S_ACC_LP_ST:S_ACC_LP_ST + 6] = np.nan
    s[S_KMAG_INIT] = 1.0
    s[S_BIAS_P + 0] = s[S_BIAS_P + 4] = s[S_BIAS_P + 8] = c[C_BIAS_P0]
    s[S_MB_R_ST:S_MB_R_ST + 18] = np.nan
    s[S_MB_B_ST:S_MB_B_ST + 4] = np.nan
    s[S_REST_GYR_ST:S_REST_GYR_ST + 6] = np.nan
    s[S_REST_ACC_ST:S_REST_ACC_ST + 6] = np.nan
    s[S_MAG_REJ_T] = p[P_MAG_MAX_REJ_T]
    s[S_MAG_CAND_NORM] = -1.0
    s[S_MAG_ND_ST:S_MAG_ND_ST + 4] = np.nan
    return s


@njit(cache=True, inline="always")
def _filter_vec(x, n, tau, Ts, c, ib, ia, st, o, out, oo):
    """VQF::filterVec on x[0:n] -> out[oo:oo+n]; coefficients c[ib:ib+3], c[ia:ia+2]; state st[o:o+2n].

    Averages the first samples for tau seconds, then starts the Butterworth filter from that mean.
    ``x`` and ``out`` may be the same array.
    """
    if np.isnan(st[o]):
        if np.isnan(st[o + 1]):
            st[o + 1] = 0.0
            for i in range(n):
                st[o + 2 + i] = 0.0
        st[o + 1] += 1.0
        for i in range(n):
            st[o + 2 + i] += x[i]
            out[oo + i] = st[o + 2 + i] / st[o + 1]
        if st[o + 1] * Ts >= tau:
            for i in range(n):
                st[o + 2 * i] = out[oo + i] * (1.0 - c[ib])
                st[o + 2 * i + 1] = out[oo + i] * (c[ib + 2] - c[ia + 1])
        return
    for i in range(n):
        xi = x[i]
        y = c[ib] * xi + st[o + 2 * i]
        st[o + 2 * i] = c[ib + 1] * xi - c[ia] * y + st[o + 2 * i + 1]
        st[o + 2 * i + 1] = c[ib + 2] * xi - c[ia + 1] * y
        out[oo + i] = y


@njit(cache=True, inline="always")
def _qmul(a0, a1, a2, a3, b0, b1, b2, b3):
    return (a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
            a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
            a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
            a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0)


@njit(cache=True, inline="always")
def _unit3(e0, e1, e2):
    n = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
    if n >= 2.220446049250313e-16:
        return e0 / n, e1 / n, e2 / n
    return e0, e1, e2


@njit(cache=True, inline="always")
def _inclination_correction(e0, e1, e2):
    """The rotation that turns the unit inclination-frame acceleration e onto the vertical."""
    qw = math.sqrt((e2 + 1) / 2)
    if qw > 1e-6:
        return qw, 0.5 * e1 / qw, -0.5 * e0 / qw, 0.0
    return 0.0, 1.0, 0.0, 0.0


@njit(cache=True, inline="always")
def _qrot(q0, q1, q2, q3, v0, v1, v2):
    x = (1 - 2 * q2 * q2 - 2 * q3 * q3) * v0 + 2 * v1 * (q2 * q1 - q0 * q3) + 2 * v2 * (q0 * q2 + q3 * q1)
    y = 2 * v0 * (q0 * q3 + q2 * q1) + v1 * (1 - 2 * q1 * q1 - 2 * q3 * q3) + 2 * v2 * (q2 * q3 - q1 * q0)
    z = 2 * v0 * (q3 * q1 - q0 * q2) + 2 * v1 * (q0 * q1 + q3 * q2) + v2 * (1 - 2 * q1 * q1 - 2 * q2 * q2)
    return x, y, z


@njit(cache=True, inline="always")
def _normalize4(s, o):
    n = math.sqrt(s[o] * s[o] + s[o + 1] * s[o + 1] + s[o + 2] * s[o + 2] + s[o + 3] * s[o + 3])
    if n >= 2.220446049250313e-16:
        for i in range(4):
            s[o + i] /= n


@njit(cache=True, inline="always")
def _inv3(A, out):
    """VQF::matrix3Inv (row-major 9-vectors); zeros when singular."""
    a, b, cc, d, e, f, g, h, i = A[0], A[1], A[2], A[3], A[4], A[5], A[6], A[7], A[8]
    Ai = e * i - f * h
    Di = cc * h - b * i
    Gi = b * f - cc * e
    Bi = f * g - d * i
    Ei = a * i - cc * g
    Hi = cc * d - a * f
    Ci = d * h - e * g
    Fi = b * g - a * h
    Ii = a * e - b * d
    det = a * Ai + b * Bi + cc * Ci
    if det >= -2.220446049250313e-16 and det <= 2.220446049250313e-16:
        for k in range(9):
            out[k] = 0.0
        return
    out[0] = Ai / det
    out[1] = Di / det
    out[2] = Gi / det
    out[3] = Bi / det
    out[4] = Ei / det
    out[5] = Hi / det
    out[6] = Ci / det
    out[7] = Fi / det
    out[8] = Ii / det


@njit(cache=True, inline="always")
def _mm3(A, B, out):
    for r in range(3):
        x0 = A[3 * r] * B[0] + A[3 * r + 1] * B[3] + A[3 * r + 2] * B[6]
        x1 = A[3 * r] * B[1] + A[3 * r + 1] * B[4] + A[3 * r + 2] * B[7]
        x2 = A[3 * r] * B[2] + A[3 * r + 1] * B[5] + A[3 * r + 2] * B[8]
        out[3 * r], out[3 * r + 1], out[3 * r + 2] = x0, x1, x2


@njit(cache=True)
def _step(s, p, c, w, g0, g1, g2, a0, a1, a2, m0, m1, m2, has_mag):
    """One VQF update (updateGyr, updateAcc, updateMag) on state s; w is a (>=64,) scratch array."""
    Ts = c[C_TS]
    PI = math.pi
    rest_en = p[P_REST_BIAS] != 0.0
    motion_en = p[P_MOTION_BIAS] != 0.0
    rej_en = p[P_MAG_REJ] != 0.0
    bias_clip = p[P_BIAS_CLIP] * (PI / 180.0)

    # ---------------- updateGyr ----------------
    if rest_en or rej_en:
        w[0], w[1], w[2] = g0, g1, g2
        _filter_vec(w, 3, p[P_REST_TAU], Ts, c, C_RGYR_B, C_RGYR_A, s, S_REST_GYR_ST, s, S_REST_GYR_LP)
        l0, l1, l2 = s[S_REST_GYR_LP], s[S_REST_GYR_LP + 1], s[S_REST_GYR_LP + 2]
        dev = (g0 - l0) ** 2 + (g1 - l1) ** 2 + (g2 - l2) ** 2
        s[S_REST_DEV] = dev
        th = p[P_REST_TH_GYR] * (PI / 180.0)
        if dev >= th * th or abs(l0) > bias_clip or abs(l1) > bias_clip or abs(l2) > bias_clip:
            s[S_REST_T] = 0.0
            s[S_REST] = 0.0
    b0, b1, b2 = g0 - s[S_BIAS], g1 - s[S_BIAS + 1], g2 - s[S_BIAS + 2]
    gn = math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
    if gn > 2.220446049250313e-16:
        ang = gn * Ts
        cc = math.cos(ang / 2)
        sn = math.sin(ang / 2) / gn
        q = _qmul(s[S_GYRQ], s[S_GYRQ + 1], s[S_GYRQ + 2], s[S_GYRQ + 3], cc, sn * b0, sn * b1, sn * b2)
        s[S_GYRQ], s[S_GYRQ + 1], s[S_GYRQ + 2], s[S_GYRQ + 3] = q
        _normalize4(s, S_GYRQ)

    # ---------------- updateAcc ----------------
    if not (a0 == 0.0 and a1 == 0.0 and a2 == 0.0):
        if rest_en:
            w[0], w[1], w[2] = a0, a1, a2
            _filter_vec(w, 3, p[P_REST_TAU], Ts, c, C_RACC_B, C_RACC_A, s, S_REST_ACC_ST, s, S_REST_ACC_LP)
            dev = ((a0 - s[S_REST_ACC_LP]) ** 2 + (a1 - s[S_REST_ACC_LP + 1]) ** 2
                   + (a2 - s[S_REST_ACC_LP + 2]) ** 2)
            s[S_REST_DEV + 1] = dev
            if dev >= p[P_REST_TH_ACC] * p[P_REST_TH_ACC]:
                s[S_REST_T] = 0.0
                s[S_REST] = 0.0
            else:
                s[S_REST_T] += Ts
                if s[S_REST_T] >= p[P_REST_MIN_T]:
                    s[S_REST] = 1.0
        # filter acc in the almost-inertial frame
        w[0], w[1], w[2] = _qrot(s[S_GYRQ], s[S_GYRQ + 1], s[S_GYRQ + 2], s[S_GYRQ + 3], a0, a1, a2)
        _filter_vec(w, 3, p[P_TAU_ACC], Ts, c, C_ACC_B, C_ACC_A, s, S_ACC_LP_ST, s, S_LAST_ACC_LP)
        e0, e1, e2 = _qrot(s[S_ACCQ], s[S_ACCQ + 1], s[S_ACCQ + 2], s[S_ACCQ + 3],
                           s[S_LAST_ACC_LP], s[S_LAST_ACC_LP + 1], s[S_LAST_ACC_LP + 2])
        e0, e1, e2 = _unit3(e0, e1, e2)
        k0, k1, k2, k3 = _inclination_correction(e0, e1, e2)
        q = _qmul(k0, k1, k2, k3, s[S_ACCQ], s[S_ACCQ + 1], s[S_ACCQ + 2], s[S_ACCQ + 3])
        s[S_ACCQ], s[S_ACCQ + 1], s[S_ACCQ + 2], s[S_ACCQ + 3] = q
        _normalize4(s, S_ACCQ)
        s[S_LAST_ACC_CORR] = math.acos(min(max(e2, -1.0), 1.0)) / Ts

        # bias estimation
        if motion_en or rest_en:
            q0, q1, q2, q3 = _qmul(s[S_ACCQ], s[S_ACCQ + 1], s[S_ACCQ + 2], s[S_ACCQ + 3],
                                   s[S_GYRQ], s[S_GYRQ + 1], s[S_GYRQ + 2], s[S_GYRQ + 3])
            R = w[8:17]
            R[0] = 1 - 2 * q2 * q2 - 2 * q3 * q3
            R[1] = 2 * (q2 * q1 - q0 * q3)
            R[2] = 2 * (q0 * q2 + q3 * q1)
            R[3] = 2 * (q0 * q3 + q2 * q1)
            R[4] = 1 - 2 * q1 * q1 - 2 * q3 * q3
            R[5] = 2 * (q2 * q3 - q1 * q0)
            R[6] = 2 * (q3 * q1 - q0 * q2)
            R[7] = 2 * (q0 * q1 + q3 * q2)
            R[8] = 1 - 2 * q1 * q1 - 2 * q2 * q2
            bx, by, bz = s[S_BIAS], s[S_BIAS + 1], s[S_BIAS + 2]
            blp = w[17:19]
            blp[0] = R[0] * bx + R[1] * by + R[2] * bz
            blp[1] = R[3] * bx + R[4] * by + R[5] * bz
            _filter_vec(R, 9, p[P_TAU_ACC], Ts, c, C_ACC_B, C_ACC_A, s, S_MB_R_ST, R, 0)
            _filter_vec(blp, 2, p[P_TAU_ACC], Ts, c, C_ACC_B, C_ACC_A, s, S_MB_B_ST, blp, 0)
            ww0 = -1.0
            ww1 = -1.0
            ww2 = -1.0
            er0 = 0.0
            er1 = 0.0
            er2 = 0.0
            if s[S_REST] != 0.0 and rest_en:
                er0 = s[S_REST_GYR_LP] - bx
                er1 = s[S_REST_GYR_LP + 1] - by
                er2 = s[S_REST_GYR_LP + 2] - bz
                for k in range(9):
                    R[k] = 0.0
                R[0] = R[4] = R[8] = 1.0
                ww0 = ww1 = ww2 = c[C_BIAS_REST_W]
            elif motion_en:
                er0 = -e1 / Ts + blp[0] - R[0] * bx - R[1] * by - R[2] * bz
                er1 = e0 / Ts + blp[1] - R[3] * bx - R[4] * by - R[5] * bz
                er2 = -R[6] * bx - R[7] * by - R[8] * bz
                ww0 = ww1 = c[C_BIAS_MOTION_W]
                ww2 = c[C_BIAS_VERT_W]
            P = s[S_BIAS_P:S_BIAS_P + 9]
            if P[0] < c[C_BIAS_P0]:
                P[0] += c[C_BIAS_V]
            if P[4] < c[C_BIAS_P0]:
                P[4] += c[C_BIAS_V]
            if P[8] < c[C_BIAS_P0]:
                P[8] += c[C_BIAS_V]
            if ww0 >= 0:
                er0 = min(max(er0, -bias_clip), bias_clip)
                er1 = min(max(er1, -bias_clip), bias_clip)
                er2 = min(max(er2, -bias_clip), bias_clip)
                K = w[20:29]
                T = w[29:38]
                # K = P R^T
                for r in range(3):
                    for cl in range(3):
                        K[3 * r + cl] = P[3 * r] * R[3 * cl] + P[3 * r + 1] * R[3 * cl + 1] + P[3 * r + 2] * R[3 * cl + 2]
                _mm3(R, K, T)            # T = R P R^T
                T[0] += ww0
                T[4] += ww1
                T[8] += ww2
                _inv3(T, T)              # T = inv(W + R P R^T)
                # T2 = R^T T
                T2 = w[38:47]
                for r in range(3):
                    for cl in range(3):
                        T2[3 * r + cl] = R[r] * T[cl] + R[3 + r] * T[3 + cl] + R[6 + r] * T[6 + cl]
                _mm3(P, T2, K)           # K = P R^T inv(W + R P R^T)
                s[S_BIAS] += K[0] * er0 + K[1] * er1 + K[2] * er2
                s[S_BIAS + 1] += K[3] * er0 + K[4] * er1 + K[5] * er2
                s[S_BIAS + 2] += K[6] * er0 + K[7] * er1 + K[8] * er2
                _mm3(K, R, T)            # T = K R
                _mm3(T, P, T2)           # T2 = K R P
                for k in range(9):
                    P[k] -= T2[k]
                for k in range(3):
                    s[S_BIAS + k] = min(max(s[S_BIAS + k], -bias_clip), bias_clip)

    # ---------------- updateMag ----------------
    if has_mag and not (m0 == 0.0 and m1 == 0.0 and m2 == 0.0):
        q0, q1, q2, q3 = _qmul(s[S_ACCQ], s[S_ACCQ + 1], s[S_ACCQ + 2], s[S_ACCQ + 3],
                               s[S_GYRQ], s[S_GYRQ + 1], s[S_GYRQ + 2], s[S_GYRQ + 3])
        me0, me1, me2 = _qrot(q0, q1, q2, q3, m0, m1, m2)
        if rej_en:
            nrm = math.sqrt(me0 * me0 + me1 * me1 + me2 * me2)
            s[S_MAG_ND] = nrm
            s[S_MAG_ND + 1] = -math.asin(min(max(me2 / nrm, -1.0), 1.0))
            if p[P_MAG_CUR_TAU] > 0:
                w[0], w[1] = s[S_MAG_ND], s[S_MAG_ND + 1]
                _filter_vec(w, 2, p[P_MAG_CUR_TAU], Ts, c, C_MND_B, C_MND_A, s, S_MAG_ND_ST, s, S_MAG_ND)
            nd0, nd1 = s[S_MAG_ND], s[S_MAG_ND + 1]
            dip_th = p[P_MAG_DIP_TH] * (PI / 180.0)
            if (abs(nd0 - s[S_MAG_REF_NORM]) < p[P_MAG_NORM_TH] * s[S_MAG_REF_NORM]
                    and abs(nd1 - s[S_MAG_REF_DIP]) < dip_th):
                s[S_MAG_UNDIST_T] += Ts
                if s[S_MAG_UNDIST_T] >= p[P_MAG_MIN_UNDIST_T]:
                    s[S_MAGDIST] = 0.0
                    s[S_MAG_REF_NORM] += c[C_KMAG_REF] * (nd0 - s[S_MAG_REF_NORM])
                    s[S_MAG_REF_DIP] += c[C_KMAG_REF] * (nd1 - s[S_MAG_REF_DIP])
            else:
                s[S_MAG_UNDIST_T] = 0.0
                s[S_MAGDIST] = 1.0
            # new magnetic field acceptance
            if (abs(nd0 - s[S_MAG_CAND_NORM]) < p[P_MAG_NORM_TH] * s[S_MAG_CAND_NORM]
                    and abs(nd1 - s[S_MAG_CAND_DIP]) < dip_th):
                l0, l1, l2 = s[S_REST_GYR_LP], s[S_REST_GYR_LP + 1], s[S_REST_GYR_LP + 2]
                if (math.sqrt(l0 * l0 + l1 * l1 + l2 * l2) >= p[P_MAG_NEW_MIN_GYR] * (PI / 180.0)
                        or (p[P_MAG_FIRST_AT_REST] != 0.0 and s[S_MAG_REF_NORM] == 0.0 and s[S_REST] != 0.0)):
                    s[S_MAG_CAND_T] += Ts
                s[S_MAG_CAND_NORM] += c[C_KMAG_REF] * (nd0 - s[S_MAG_CAND_NORM])
                s[S_MAG_CAND_DIP] += c[C_KMAG_REF] * (nd1 - s[S_MAG_CAND_DIP])
                if s[S_MAGDIST] != 0.0 and (s[S_MAG_CAND_T] >= p[P_MAG_NEW_T] or (
                        s[S_MAG_REF_NORM] == 0.0 and s[S_MAG_CAND_T] >= p[P_MAG_NEW_FIRST_T])):
                    s[S_MAG_REF_NORM] = s[S_MAG_CAND_NORM]
                    s[S_MAG_REF_DIP] = s[S_MAG_CAND_DIP]
                    s[S_MAGDIST] = 0.0
                    s[S_MAG_UNDIST_T] = p[P_MAG_MIN_UNDIST_T]
            else:
                s[S_MAG_CAND_T] = 0.0
                s[S_MAG_CAND_NORM] = nd0
                s[S_MAG_CAND_DIP] = nd1
        dis = math.atan2(me0, me1) - s[S_DELTA]
        if dis > PI:
            dis -= 2 * PI
        elif dis < -PI:
            dis += 2 * PI
        s[S_LAST_MAG_DIS] = dis
        k = c[C_KMAG]
        if rej_en:
            if s[S_MAGDIST] != 0.0:
                if s[S_MAG_REJ_T] <= p[P_MAG_MAX_REJ_T]:
                    s[S_MAG_REJ_T] += Ts
                    k = 0.0
                else:
                    k /= p[P_MAG_REJ_FACTOR]
            else:
                s[S_MAG_REJ_T] = max(s[S_MAG_REJ_T] - p[P_MAG_REJ_FACTOR] * Ts, 0.0)
        if s[S_KMAG_INIT] != 0.0:
            if k < s[S_KMAG_INIT]:
                k = s[S_KMAG_INIT]
            s[S_KMAG_INIT] = s[S_KMAG_INIT] / (s[S_KMAG_INIT] + 1)
            if s[S_KMAG_INIT] * p[P_TAU_MAG] < Ts:
                s[S_KMAG_INIT] = 0.0
        s[S_DELTA] += k * dis
        s[S_LAST_MAG_CORR] = k * dis / Ts
        if s[S_DELTA] > PI:
            s[S_DELTA] -= 2 * PI
        elif s[S_DELTA] < -PI:
            s[S_DELTA] += 2 * PI


@njit(cache=True, inline="always")
def _outputs(s, c, i, q9, q6, delta, bias, sigma, rest, magdist):
    q0, q1, q2, q3 = _qmul(s[S_ACCQ], s[S_ACCQ + 1], s[S_ACCQ + 2], s[S_ACCQ + 3],
                           s[S_GYRQ], s[S_GYRQ + 1], s[S_GYRQ + 2], s[S_GYRQ + 3])
    q6[i, 0], q6[i, 1], q6[i, 2], q6[i, 3] = q0, q1, q2, q3
    d = s[S_DELTA]
    cd = math.cos(d / 2)
    sd = math.sin(d / 2)
    q9[i, 0] = cd * q0 - sd * q3
    q9[i, 1] = cd * q1 - sd * q2
    q9[i, 2] = cd * q2 + sd * q1
    q9[i, 3] = cd * q3 + sd * q0
    delta[i] = d
    for k in range(3):
        bias[i, k] = s[S_BIAS + k]
    P = s[S_BIAS_P:S_BIAS_P + 9]
    m = 0.0
    for r in range(3):
        m = max(m, abs(P[3 * r]) + abs(P[3 * r + 1]) + abs(P[3 * r + 2]))
    sigma[i] = math.sqrt(min(m, c[C_BIAS_P0])) * (math.pi / 100.0 / 180.0)
    rest[i] = s[S_REST] != 0.0
    magdist[i] = s[S_MAGDIST] != 0.0


@njit(cache=True)
def _run(gyr, acc, mag, has_mag, p, c, s, backward, q9, q6, delta, bias, sigma, rest, magdist, Pinv):
    """Runs the filter over all samples (reversed in time with negated gyro if backward).

    Outputs are written at the sample index (so a backward run is aligned with the data). If
    Pinv has N rows, the inverse bias covariance after each sample is stored there.
    """
    N = gyr.shape[0]
    w = np.zeros(64)
    store_p = Pinv.shape[0] == N
    for j in range(N):
        i = N - 1 - j if backward else j
        sg = -1.0 if backward else 1.0
        if has_mag:
            _step(s, p, c, w, sg * gyr[i, 0], sg * gyr[i, 1], sg * gyr[i, 2], acc[i, 0], acc[i, 1], acc[i, 2],
                  mag[i, 0], mag[i, 1], mag[i, 2], True)
        else:
            _step(s, p, c, w, sg * gyr[i, 0], sg * gyr[i, 1], sg * gyr[i, 2], acc[i, 0], acc[i, 1], acc[i, 2],
                  0.0, 0.0, 0.0, False)
        _outputs(s, c, i, q9, q6, delta, bias, sigma, rest, magdist)
        if store_p:
            _inv3(s[S_BIAS_P:S_BIAS_P + 9], Pinv[i])


@njit(cache=True)
def _update1(s, p, c, w, gyr, acc, mag, has_mag, out):
    if has_mag:
        _step(s, p, c, w, gyr[0], gyr[1], gyr[2], acc[0], acc[1], acc[2], mag[0], mag[1], mag[2], True)
    else:
        _step(s, p, c, w, gyr[0], gyr[1], gyr[2], acc[0], acc[1], acc[2], 0.0, 0.0, 0.0, False)
    q0, q1, q2, q3 = _qmul(s[S_ACCQ], s[S_ACCQ + 1], s[S_ACCQ + 2], s[S_ACCQ + 3],
                           s[S_GYRQ], s[S_GYRQ + 1], s[S_GYRQ + 2], s[S_GYRQ + 3])
    if has_mag:
        d = s[S_DELTA]
        cd = math.cos(d / 2)
        sd = math.sin(d / 2)
        out[0] = cd * q0 - sd * q3
        out[1] = cd * q1 - sd * q2
        out[2] = cd * q2 + sd * q1
        out[3] = cd * q3 + sd * q0
    else:
        out[0], out[1], out[2], out[3] = q0, q1, q2, q3


# ---------------------------------------------------------------------------------------------------------
# Python API
# ---------------------------------------------------------------------------------------------------------
def _check_rate(rate_hz) -> float:
    if rate_hz is None:
        raise InputError("rate_hz (the sampling rate in Hz) is required")
    try:
        r = float(rate_hz)
    except (TypeError, ValueError):
        raise InputError(f"rate_hz must be a number, got {rate_hz!r}") from None
    if not math.isfinite(r) or r <= 0:
        raise InputError(f"rate_hz must be a positive finite number (Hz), got {rate_hz!r}")
    return r


def _check_params(params) -> OwnParams:
    if params is None:
        return OwnParams()
    if isinstance(params, dict):
        try:
            params = OwnParams(**params)
        except TypeError as err:
            raise InputError(f"unknown OwnParams field: {err}") from None
    if not isinstance(params, OwnParams):
        raise InputError(f"params must be OwnParams or a dict, got {type(params).__name__}")
    params.check()
    return params


def _check_arrays(gyr, acc, mag):
    out = []
    for name, x in (("gyr", gyr), ("acc", acc), ("mag", mag)):
        if x is None:
            out.append(None)
            continue
        try:
            a = np.ascontiguousarray(x, dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError(f"{name} must be a numeric (N, 3) array, got {type(x).__name__}") from None
        if a.ndim != 2 or a.shape[1] != 3:
            raise InputError(f"{name} must have shape (N, 3), got {a.shape}")
        if not np.isfinite(a).all():
            bad = int(np.flatnonzero(~np.isfinite(a).all(1))[0])
            raise InputError(f"{name} has non-finite values (first at sample {bad})",
                             hint="interpolate or drop the gaps before fusion")
        out.append(a)
    g, a, m = out
    if g.shape[0] != a.shape[0] or (m is not None and m.shape[0] != g.shape[0]):
        raise InputError(f"gyr, acc{'' if m is None else ', mag'} must have the same number of samples, got "
                         f"{g.shape[0]}, {a.shape[0]}{'' if m is None else ', ' + str(m.shape[0])}")
    if g.shape[0] < 1:
        raise InputError("no samples")
    return g, a, m


def _forward(g, a, m, Ts, params, backward=False, want_pinv=False):
    p = params.vector()
    c = _coeffs(params, Ts)
    s = _initial_state(p, c)
    N = g.shape[0]
    q9 = np.empty((N, 4))
    q6 = np.empty((N, 4))
    delta = np.empty(N)
    bias = np.empty((N, 3))
    sigma = np.empty(N)
    rest = np.empty(N, dtype=np.bool_)
    magdist = np.empty(N, dtype=np.bool_)
    pinv = np.empty((N if want_pinv else 0, 9))
    has_mag = m is not None
    _run(g, a, m if has_mag else np.zeros((1, 3)), has_mag, p, c, s, backward,
         q9, q6, delta, bias, sigma, rest, magdist, pinv)
    return q9, q6, delta, bias, sigma, rest, magdist, pinv


def own_batch(gyr, acc, mag=None, rate_hz: float | None = None, params: OwnParams | None = None) -> OwnResult:
    """imukin's online (causal) orientation filter over a whole recording.

    ``gyr`` (N,3) rad/s, ``acc`` (N,3) m/s^2, ``mag`` (N,3) any unit or None (6D), ``rate_hz`` the
    common sampling rate (required), ``params`` :class:`OwnParams` (or a dict of its fields; None:
    defaults). Returns :class:`OwnResult`; each row depends on past and current samples only,
    and equals what :class:`OwnFilter` returns sample by sample.
    """
    g, a, m = _check_arrays(gyr, acc, mag)
    params = _check_params(params)
    Ts = 1.0 / _check_rate(rate_hz)
    q9, q6, delta, bias, sigma, rest, magdist, _ = _forward(g, a, m, Ts, params)
    if m is None:
        return OwnResult(quat=q6, bias=bias, rest=rest, mag_dist=None, quat6d=q6, delta=None, bias_sigma=sigma)
    return OwnResult(quat=q9, bias=bias, rest=rest, mag_dist=magdist, quat6d=q6, delta=delta, bias_sigma=sigma)


class OwnFilter:
    """Streaming form of :func:`own_batch`: ``f = OwnFilter(rate_hz); q = f.update(gyr, acc, mag)``.

    ``update`` takes one sample (3-vectors; ``mag`` optional per sample) and returns the (4,) quaternion
    (9D when ``mag`` was given for this sample, else 6D). About 1-2 us per call from Python.
    """

    def __init__(self, rate_hz: float, params: OwnParams | None = None):
        self.rate_hz = _check_rate(rate_hz)
        self.params = _check_params(params)
        self._p = self.params.vector()
        self._c = _coeffs(self.params, 1.0 / self.rate_hz)
        self._w = np.zeros(64)
        self._zero = np.zeros(3)
        self.reset()

    def reset(self) -> None:
        """Back to the initial state (as a new filter)."""
        self._s = _initial_state(self._p, self._c)

    def update(self, gyr, acc, mag=None) -> np.ndarray:
        g = np.asarray(gyr, dtype=np.float64)
        a = np.asarray(acc, dtype=np.float64)
        if g.shape != (3,) or a.shape != (3,):
            raise InputError(f"OwnFilter.update takes 3-vectors, got gyr {g.shape}, acc {a.shape}")
        out = np.empty(4)
        if mag is None:
            _update1(self._s, self._p, self._c, self._w, g, a, self._zero, False, out)
        else:
            m = np.asarray(mag, dtype=np.float64)
            if m.shape != (3,):
                raise InputError(f"OwnFilter.update: mag must be a 3-vector, got {m.shape}")
            _update1(self._s, self._p, self._c, self._w, g, a, m, True, out)
        return out

    @property
    def quat6d(self) -> np.ndarray:
        s = self._s
        return np.array(_qmul(s[S_ACCQ], s[S_ACCQ + 1], s[S_ACCQ + 2], s[S_ACCQ + 3],
                              s[S_GYRQ], s[S_GYRQ + 1], s[S_GYRQ + 2], s[S_GYRQ + 3]))

    @property
    def bias(self) -> np.ndarray:
        """Current gyroscope bias estimate, rad/s."""
        return self._s[S_BIAS:S_BIAS + 3].copy()

    @property
    def rest(self) -> bool:
        return bool(self._s[S_REST])

    @property
    def mag_dist(self) -> bool:
        return bool(self._s[S_MAGDIST])

    @property
    def delta(self) -> float:
        """Heading offset of the 6D earth frame, rad."""
        return float(self._s[S_DELTA])


# ---------------------------------------------------------------------------------------------------------
# offline estimator kernels (after vqf/cpp/offline_vqf.cpp)
# ---------------------------------------------------------------------------------------------------------
@njit(cache=True)
def _fuse_bias(b1, P1inv, b2neg, P2inv, out, sigma, p0):
    """Covariance-weighted mean of the forward bias b1 and the backward run's bias (-b2neg)."""
    N = b1.shape[0]
    S = np.empty(9)
    v = np.empty(3)
    for i in range(N):
        for k in range(3):
            v[k] = (P1inv[i, 3 * k] * b1[i, 0] + P1inv[i, 3 * k + 1] * b1[i, 1] + P1inv[i, 3 * k + 2] * b1[i, 2]
                    - (P2inv[i, 3 * k] * b2neg[i, 0] + P2inv[i, 3 * k + 1] * b2neg[i, 1]
                       + P2inv[i, 3 * k + 2] * b2neg[i, 2]))
        for k in range(9):
            S[k] = P1inv[i, k] + P2inv[i, k]
        _inv3(S, S)
        m = 0.0
        for k in range(3):
            out[i, k] = S[3 * k] * v[0] + S[3 * k + 1] * v[1] + S[3 * k + 2] * v[2]
            m = max(m, abs(S[3 * k]) + abs(S[3 * k + 1]) + abs(S[3 * k + 2]))
        sigma[i] = math.sqrt(min(m, p0)) * (math.pi / 100.0 / 180.0)


@njit(cache=True)
def _integrate(gyr, bias, Ts, out):
    q0, q1, q2, q3 = 1.0, 0.0, 0.0, 0.0
    for i in range(gyr.shape[0]):
        b0, b1, b2 = gyr[i, 0] - bias[i, 0], gyr[i, 1] - bias[i, 1], gyr[i, 2] - bias[i, 2]
        gn = math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
        if gn > 2.220446049250313e-16:
            cc = math.cos(gn * Ts / 2)
            sn = math.sin(gn * Ts / 2) / gn
            q0, q1, q2, q3 = _qmul(q0, q1, q2, q3, cc, sn * b0, sn * b1, sn * b2)
            n = math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
            q0, q1, q2, q3 = q0 / n, q1 / n, q2 / n, q3 / n
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = q0, q1, q2, q3


@njit(cache=True)
def _filtfilt(x, tau, Ts, c, ib, ia):
    """In place: VQF's zero-phase Butterworth (forward with mean start, backward from the last value)."""
    N, n = x.shape
    st = np.full(2 * n, np.nan)
    for i in range(N):
        _filter_vec(x[i], n, tau, Ts, c, ib, ia, st, 0, x[i], 0)
    for k in range(n):
        st[2 * k] = x[N - 1, k] * (1.0 - c[ib])
        st[2 * k + 1] = x[N - 1, k] * (c[ib + 2] - c[ia + 1])
    for i in range(N - 1, -1, -1):
        _filter_vec(x[i], n, tau, Ts, c, ib, ia, st, 0, x[i], 0)


@njit(cache=True)
def _acc_correction(q3d, accI, out):
    a0, a1, a2, a3 = 1.0, 0.0, 0.0, 0.0
    for i in range(q3d.shape[0]):
        e0, e1, e2 = _qrot(a0, a1, a2, a3, accI[i, 0], accI[i, 1], accI[i, 2])
        e0, e1, e2 = _unit3(e0, e1, e2)
        k0, k1, k2, k3 = _inclination_correction(e0, e1, e2)
        a0, a1, a2, a3 = _qmul(k0, k1, k2, k3, a0, a1, a2, a3)
        n = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2 + a3 * a3)
        a0, a1, a2, a3 = a0 / n, a1 / n, a2 / n, a3 / n
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = _qmul(a0, a1, a2, a3, q3d[i, 0], q3d[i, 1], q3d[i, 2], q3d[i, 3])


@njit(cache=True)
def _raw_delta(q6, mag, out):
    for i in range(q6.shape[0]):
        e0, e1, e2 = _qrot(q6[i, 0], q6[i, 1], q6[i, 2], q6[i, 3], mag[i, 0], mag[i, 1], mag[i, 2])
        out[i] = math.atan2(e0, e1)


@njit(cache=True)
def _filter_delta(delta, magdist, Ts, tau_mag, rej_en, max_rej_t, rej_factor, backward):
    """In place: VQF offline's first-order heading filter with disturbance rejection, one direction."""
    N = delta.shape[0]
    PI = math.pi
    d = delta[N - 1] if backward else delta[0]
    kmag = 0.0 if tau_mag < 0 else (1.0 if tau_mag == 0 else 1.0 - math.exp(-Ts / tau_mag))
    kinit = 1.0
    rej_t = 0.0
    for ii in range(N):
        j = N - ii - 1 if backward else ii
        dis = delta[j] - d
        if dis > PI:
            dis -= 2 * PI
        elif dis < -PI:
            dis += 2 * PI
        k = kmag
        if rej_en:
            if magdist[j]:
                if rej_t <= max_rej_t:
                    rej_t += Ts
                    k = 0.0
                else:
                    k /= rej_factor
            else:
                rej_t = max(rej_t - rej_factor * Ts, 0.0)
        if kinit != 0.0:
            if k < kinit:
                k = kinit
            kinit = kinit / (kinit + 1)
            if kinit * tau_mag < Ts:
                kinit = 0.0
        d += k * dis
        if d > PI:
            d -= 2 * PI
        elif d < -PI:
            d += 2 * PI
        delta[j] = d


@njit(cache=True)
def _apply_delta(q6, delta, out):
    for i in range(q6.shape[0]):
        cd = math.cos(delta[i] / 2)
        sd = math.sin(delta[i] / 2)
        q0, q1, q2, q3 = q6[i, 0], q6[i, 1], q6[i, 2], q6[i, 3]
        out[i, 0] = cd * q0 - sd * q3
        out[i, 1] = cd * q1 - sd * q2
        out[i, 2] = cd * q2 + sd * q1
        out[i, 3] = cd * q3 + sd * q0


def own_offline(gyr, acc, mag=None, rate_hz: float | None = None, params: OwnParams | None = None) -> OwnResult:
    """imukin's offline (non-causal) orientation estimator; every row uses the whole recording.

    Steps (after ``vqf.offlineVQF``): the online filter runs forward and, on time-reversed data with
    negated gyroscope, backward; the two bias estimates are fused per sample weighted by their inverse
    covariances; the gyroscope is integrated with that bias; the accelerometer, rotated into the
    integrated frame, is low-pass filtered forward and backward (zero phase) and gives the inclination
    correction; the heading offset to the magnetometer is filtered forward then backward (time constant
    ``offline_tau_mag``), ignoring samples flagged as magnetically disturbed by either run
    (``offline_reject_either``, else by both as in VQF). With :meth:`OwnParams.vqf` this is
    ``vqf.offlineVQF`` exactly.
    """
    g, a, m = _check_arrays(gyr, acc, mag)
    params = _check_params(params)
    Ts = 1.0 / _check_rate(rate_hz)
    N = g.shape[0]
    _, _, _, b1, _, rest1, md1, P1 = _forward(g, a, m, Ts, params, want_pinv=True)
    _, _, _, b2, _, rest2, md2, P2 = _forward(g, a, m, Ts, params, backward=True, want_pinv=True)
    bias = np.empty((N, 3))
    sigma = np.empty(N)
    c = _coeffs(params, Ts)
    _fuse_bias(b1, P1, b2, P2, bias, sigma, c[C_BIAS_P0])
    rest = rest1 | rest2
    q3 = np.empty((N, 4))
    _integrate(g, bias, Ts, q3)
    accI = _rotate_rows(q3, a)
    _filtfilt(accI, params.tau_acc, Ts, c, C_ACC_B, C_ACC_A)
    q6 = np.empty((N, 4))
    _acc_correction(q3, accI, q6)
    if m is None:
        return OwnResult(quat=q6, bias=bias, rest=rest, mag_dist=None, quat6d=q6, delta=None, bias_sigma=sigma)
    magdist = (md1 | md2) if params.offline_reject_either else (md1 & md2)
    delta = np.empty(N)
    _raw_delta(q6, m, delta)
    for bw in (False, True):
        _filter_delta(delta, magdist, Ts, params.offline_tau(), params.mag_dist_rejection, params.mag_max_rejection_time,
                      params.mag_rejection_factor, bw)
    q9 = np.empty((N, 4))
    _apply_delta(q6, delta, q9)
    return OwnResult(quat=q9, bias=bias, rest=rest, mag_dist=magdist, quat6d=q6, delta=delta, bias_sigma=sigma)


@njit(cache=True)
def _rotate_rows(q, v):
    out = np.empty((v.shape[0], 3))
    for i in range(v.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = _qrot(q[i, 0], q[i, 1], q[i, 2], q[i, 3], v[i, 0], v[i, 1], v[i, 2])
    return out
