"""``imukin bench dual-imu``: two IMUs across a 1-, 2- or 3-DOF mechanical joint against Vicon, reported
through :func:`imukin.validate.compare` (the tables of ``imukin validate``).

Data: the Weygers & Kok (2020) trials as shipped by dfjimu (``data_<n>D_<k>.mat``: ``rate`` [Hz],
``sensorData`` (N, 12) = acc1 [m/s²], gyr1 [rad/s], acc2, gyr2 in each sensor's frame, ``ref`` (N, ≥8) = the
Vicon orientations of the two sensor frames, scalar-first quaternions).

Per trial:

1. raw signals -> :func:`imukin.fusion.fuse` with the default method (``vqf``, 6D: there is no
   magnetometer) -> each sensor's orientation in its own earth frame;
2. relative orientation ``R_rel = R1ᵀ R2`` (sensor 2 in sensor 1). Two 6D filters have unrelated
   headings, so one rotation about the vertical between their earth frames is fitted on the first
   ``calib_s`` seconds against the reference (as a static calibration would); only the frames after that
   window are scored;
3. joint angles: the relative rotation since the zero pose (the reference's first frame, ``R0``),
   ``R_J = Aᵀ R_rel R0ᵀ A``, split into ``dof1, dof2, dof3`` (:func:`joint_angles`; unwrapped). ``A``'s
   axes are identified once from the reference and applied to both: 1 DOF, x = the principal axis of the
   rotation vectors (the hinge); 2 DOF, x = ``j1`` and y = ``R0 j2`` (made orthogonal), where ``j1`` (in
   segment 1) and ``j2`` (in segment 2) minimise the spread of ``j1ᵀ R_rel j2`` (a universal joint's
   constraint); 3 DOF, the principal axes. Also ``rotation_angle``, the whole angle of ``R_rel R0ᵀ``.
   The first ``n`` DOFs of an ``n``-DOF trial are compared (the others are not joint motion);
4. :func:`imukin.validate.compare` of the IMU angles (test) against the Vicon angles (reference) with its
   defaults (``sync="xcorr"``, ``offset="none"``, ``max_lag_s=2``), over the frames after the window.

Also reported: the RMSE of the relative-orientation error angle (the geodesic distance between the IMU and
Vicon relative orientations), the figure of the earlier ``benchmarks/bench_dual_imu.py``.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from imukin.errors import InputError
from imukin.io import MotionTable
from imukin.io.files import atomic_write_text, check_outputs, output_group
from imukin.io.storage import MotWriter
from imukin.rotation import quat_conj, quat_mul, quat_to_matrix
from imukin.validate.agreement import ComparisonResult, compare
from imukin.validate.report import comparison_outputs, json_ready, write_comparison_files

__all__ = ["DualImuSettings", "DualImuTrial", "load_trial", "joint_frame", "joint_angles", "run_trial",
           "run_dual_imu_bench"]

_NAME = re.compile(r"data_(\d)D_\w+\.mat$")


@dataclass(frozen=True)
class DualImuSettings:
    """method: fusion method (``imukin fuse --method``); calib_s: heading window at the start [s]."""

    method: str = "vqf"
    calib_s: float = 2.0


@dataclass(frozen=True)
class DualImuTrial:
    """One trial's outcome: n_dof, heading_deg (fitted between the two earth frames), rel_rmse_deg (relative
    orientation error angle, RMSE after the window), duration_s, the IMU and Vicon angle tables (deg) and
    the comparison."""

    name: str
    n_dof: int
    duration_s: float
    heading_deg: float
    rel_rmse_deg: float
    imu: MotionTable
    optical: MotionTable
    comparison: ComparisonResult


def load_trial(path) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int]:
    """(rate_hz, acc1, gyr1, acc2, gyr2 (N,3), q1_ref, q2_ref (N,4)) and the DOF count from the file name."""
    import scipy.io as sio
    path = Path(path)
    m = _NAME.search(path.name)
    if not m or not 1 <= int(m.group(1)) <= 3:
        raise InputError("name does not say the joint's DOF count", path=path,
                         hint="name the trials data_<1|2|3>D_<k>.mat, as in dfjimu")
    try:
        d = sio.loadmat(path, squeeze_me=True, struct_as_record=False)["data"]
    except Exception as exc:   # scipy's MatReadError, a missing 'data' key, a truncated or foreign file
        raise InputError(f"not a dfjimu trial (.mat with a 'data' struct): {exc}", path=path) from None
    for f in ("rate", "sensorData", "ref"):
        if not hasattr(d, f):
            raise InputError(f"the 'data' struct has no field '{f}'", path=path)
    rate = float(d.rate)
    s, ref = np.asarray(d.sensorData, float), np.asarray(d.ref, float)
    if s.ndim != 2 or s.shape[1] < 12 or ref.ndim != 2 or ref.shape[1] < 8 or ref.shape[0] != s.shape[0]:
        raise InputError(f"sensorData {s.shape} and ref {ref.shape}: expected (N, 12) and (N, >=8) with the same N",
                         path=path)
    if not np.isfinite(s[:, :12]).all():
        raise InputError("sensorData holds NaN or inf", path=path, hint="fill the gaps first")
    return (rate, s[:, 0:3], s[:, 3:6], s[:, 6:9], s[:, 9:12], ref[:, 0:4], ref[:, 4:8], int(m.group(1)))


def _principal_axes(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation
    v = Rotation.from_matrix(R).as_rotvec()
    v = v[np.isfinite(v).all(axis=1)]
    w, V = np.linalg.eigh(v.T @ v)
    V = V[:, ::-1].copy()
    for k in range(2):   # a deterministic sign: the largest component positive
        if V[np.argmax(np.abs(V[:, k])), k] < 0:
            V[:, k] *= -1
    V[:, 2] = np.cross(V[:, 0], V[:, 1])
    return V


def _universal_axes(R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """j1 (segment 1), j2 (segment 2) minimising the spread of j1ᵀ R j2 over the frames (R (N,3,3))."""
    from scipy.optimize import least_squares

    def sph(a):
        return np.array([np.cos(a[0]) * np.cos(a[1]), np.cos(a[0]) * np.sin(a[1]), np.sin(a[0])])
    best = None
    starts = ((0.0, 0.0), (0.0, np.pi / 2), (np.pi / 2, 0.0))
    for a0 in starts:
        for b0 in starts:
            res = least_squares(lambda p: np.einsum("i,nij,j->n", sph(p[:2]), R, sph(p[2:4])) - p[4],
                                [*a0, *b0, 0.0])
            if best is None or res.cost < best.cost:
                best = res
    return sph(best.x[:2]), sph(best.x[2:4])


def joint_frame(R_rel_ref: np.ndarray, n_dof: int) -> tuple[np.ndarray, np.ndarray]:
    """(A (3,3) joint axes as columns, in segment 1; R0 (3,3) the zero pose) from the reference (N,3,3)."""
    ok = np.isfinite(R_rel_ref).all(axis=(1, 2))
    if not ok.any():
        raise InputError("the reference has no finite frame")
    R0 = R_rel_ref[np.flatnonzero(ok)[0]]
    D = R_rel_ref[ok] @ R0.T           # rotation since the zero pose, in segment 1
    if n_dof == 2:
        j1, j2 = _universal_axes(R_rel_ref[ok])
        y = R0 @ j2
        y = y - (y @ j1) * j1
        y /= np.linalg.norm(y)
        A = np.column_stack([j1, y, np.cross(j1, y)])
    else:
        A = _principal_axes(D)
    return A, R0


def joint_angles(R_rel: np.ndarray, A: np.ndarray, R0: np.ndarray, n_dof: int) -> np.ndarray:
    """(N, 4) [deg]: dof1-3 of R_J = Aᵀ R_rel R0ᵀ A (unwrapped over time) and the rotation angle of R_rel R0ᵀ.

    1 and 2 DOF: the hinge angles of R_J = Rx(θ1) Ry(θ2), each from one axis (no gimbal lock): θ1 =
    atan2(R_J[2,1], R_J[1,1]), the turn of the second axis about the first; θ2 = atan2(R_J[0,2], R_J[0,0]),
    of the first about the second; dof3 = 0 for such a joint. 3 DOF: intrinsic X-Y-Z Euler angles."""
    from scipy.spatial.transform import Rotation
    import warnings
    RJ = A.T @ R_rel @ R0.T @ A
    if n_dof == 3:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)   # gimbal lock: any split is valid
            e = Rotation.from_matrix(RJ).as_euler("XYZ")
    else:
        e = np.column_stack([np.arctan2(RJ[:, 2, 1], RJ[:, 1, 1]), np.arctan2(RJ[:, 0, 2], RJ[:, 0, 0]),
                             np.arctan2(RJ[:, 1, 0], RJ[:, 0, 0])])
    e = np.unwrap(e, axis=0)
    ang = Rotation.from_matrix(R_rel @ R0.T).magnitude()
    return np.degrees(np.column_stack([e, ang]))


def _align_heading(q1, q2, ref_rel, idx) -> float:
    """Rotation [rad] about the earth z axis between the two filters' earth frames that best explains the
    reference on frames ``idx``: rel = conj(q1) * Rz(psi) * q2."""
    from scipy.optimize import minimize_scalar

    def rel(psi, sel):
        rz = np.array([np.cos(psi / 2), 0, 0, np.sin(psi / 2)])
        return quat_mul(quat_conj(q1[sel]), quat_mul(np.broadcast_to(rz, q2[sel].shape), q2[sel]))

    def cost(psi):
        e = quat_mul(quat_conj(ref_rel[idx]), rel(psi, idx))
        return float(np.mean((2 * np.arctan2(np.linalg.norm(e[:, 1:], axis=1), np.abs(e[:, 0]))) ** 2))
    grid = np.linspace(-np.pi, np.pi, 73)
    best = grid[int(np.argmin([cost(g) for g in grid]))]
    return float(minimize_scalar(cost, bounds=(best - 0.1, best + 0.1), method="bounded").x)


def run_trial(path, settings: DualImuSettings = DualImuSettings()) -> DualImuTrial:
    from imukin import fusion
    path = Path(path)
    rate, a1, g1, a2, g2, q1r, q2r, n_dof = load_trial(path)
    n = a1.shape[0]
    q1 = fusion.fuse(g1, a1, rate_hz=rate, method=settings.method).quat
    q2 = fusion.fuse(g2, a2, rate_hz=rate, method=settings.method).quat
    ref = quat_mul(quat_conj(q1r), q2r)
    ok = np.isfinite(ref).all(axis=1)
    n0 = int(round(settings.calib_s * rate))
    idx = np.flatnonzero(ok[:n0])
    if idx.size < 2 or n0 >= n - 2:
        raise InputError(f"the first {settings.calib_s:g} s hold {idx.size} finite reference frames of {n}: too few "
                         "to fit the heading, or nothing left to score", path=path)
    psi = _align_heading(q1, q2, ref, idx)
    rz = np.array([np.cos(psi / 2), 0, 0, np.sin(psi / 2)])
    rel = quat_mul(quat_conj(q1), quat_mul(np.broadcast_to(rz, q2.shape), q2))
    err = quat_mul(quat_conj(ref), rel)
    err_deg = np.degrees(2 * np.arctan2(np.linalg.norm(err[:, 1:], axis=1), np.abs(err[:, 0])))
    Rr, Ri = quat_to_matrix(ref), quat_to_matrix(rel)
    A, R0 = joint_frame(Rr, n_dof)
    ji, jr = joint_angles(Ri, A, R0, n_dof), joint_angles(Rr, A, R0, n_dof)
    jr[~ok] = np.nan
    t = np.arange(n) / rate
    labels = ["dof1", "dof2", "dof3", "rotation_angle"]
    keep = [f"dof{k + 1}" for k in range(n_dof)] + ["rotation_angle"]
    cols = [labels.index(c) for c in keep]
    imu = MotionTable(t, keep, ji[:, cols], in_degrees=True, header={}, name=f"{path.stem} IMU")
    opt = MotionTable(t, keep, jr[:, cols], in_degrees=True, header={}, name=f"{path.stem} Vicon")
    sel = t >= settings.calib_s
    cmp_ = compare(MotionTable(t[sel], keep, ji[sel][:, cols], True, {}, f"{path.stem}: IMU (vqf 6D)"),
                   MotionTable(t[sel], keep, jr[sel][:, cols], True, {}, f"{path.stem}: Vicon"))
    rel_rmse = float(np.sqrt(np.mean(err_deg[sel & ok] ** 2)))
    return DualImuTrial(path.stem, n_dof, n / rate, math.degrees(psi), rel_rmse, imu, opt, cmp_)


def _table_md(trials: list[DualImuTrial], failed: list[str], st: DualImuSettings) -> str:
    lines = ["# Dual-IMU mechanical joints: IMU joint angles against Vicon", "",
             f"Fusion `{st.method}` 6D; heading between the two earth frames fitted on the first {st.calib_s:g} s "
             f"against Vicon; scored after it; `imukin validate` defaults (xcorr lag, no offset removed).", "",
             "| trial | DOF | coordinate | frames | lag [s] | RMSE [deg] | bias [deg] | max [deg] | r | R² | "
             "LoA [deg] | ROM IMU/Vicon [deg] | rel. orientation RMSE [deg] |", "|" + "---|" * 13]
    for tr in trials:
        c = tr.comparison
        for s in c.coordinates:
            lines.append(f"| {tr.name} | {tr.n_dof} | {s.name} | {s.n_frames} | {c.lag_s:+.3f} | {s.rmse:.2f} | "
                         f"{s.bias:+.2f} | {s.max_abs:.2f} | {s.pearson_r:.4f} | {s.r2:.4f} | "
                         f"{s.loa_low:+.2f} … {s.loa_high:+.2f} | {s.rom_test:.1f}/{s.rom_reference:.1f} | "
                         f"{tr.rel_rmse_deg:.2f} |")
    for f in failed:
        lines.append(f"\nnot scored: {f}")
    return "\n".join(lines) + "\n"


def _doc(trials, failed, st) -> dict:
    return json_ready({"settings": {"method": st.method, "calib_s": st.calib_s},
                       "trials": [{"trial": t.name, "n_dof": t.n_dof, "duration_s": t.duration_s,
                                   "heading_deg": t.heading_deg, "rel_orientation_rmse_deg": t.rel_rmse_deg,
                                   "comparison": t.comparison.to_dict()} for t in trials],
                       "failed": failed})


def run_dual_imu_bench(data_dir, out_dir, *, settings: DualImuSettings = DualImuSettings(), overwrite: bool = False,
                       as_json: bool = False, stderr=None) -> list[str]:
    """Every ``data_<n>D_<k>.mat`` in ``data_dir``: per trial ``<out>/<trial>/`` (IMU and Vicon angle .mot,
    comparison tables and plots) and ``<out>/dual_imu.md|json``. A trial that cannot be read is named in one
    line and the others still run; then InputError (exit 2)."""
    import sys
    stderr = stderr or sys.stderr
    data_dir, out = Path(data_dir), Path(out_dir)
    if not data_dir.is_dir():
        raise InputError("no such folder", path=data_dir, hint="give the folder of the data_<n>D_<k>.mat trials")
    files = sorted(data_dir.glob("data_*D_*.mat"))
    if not files:
        raise InputError("no data_<n>D_<k>.mat trial in the folder", path=data_dir)
    trials, failed = [], []
    for f in files:
        try:
            tr = run_trial(f, settings)
        except InputError as exc:
            failed.append(str(exc))
            stderr.write(f"imukin: error: {exc}\n")
            continue
        trials.append(tr)
        c = tr.comparison
        for s in c.coordinates:
            stderr.write(f"{tr.name}: {s.summary()}; lag {c.lag_s:+.4f} s\n")
    planned = []
    for tr in trials:
        planned += [out / tr.name / "imu_angles.mot", out / tr.name / "vicon_angles.mot"]
        planned += comparison_outputs(tr.comparison, out / tr.name)
    planned += [out / "dual_imu.md", out / "dual_imu.json"]
    check_outputs(planned, overwrite=overwrite)
    with output_group():
        for tr in trials:
            for tab, fname in ((tr.imu, "imu_angles.mot"), (tr.optical, "vicon_angles.mot")):
                with MotWriter(out / tr.name / fname, tab.labels, name=tab.name, overwrite=overwrite) as w:
                    w.write(tab.time_s, tab.values)
            write_comparison_files(tr.comparison, out / tr.name, overwrite=overwrite,
                                   title=f"Dual-IMU joint {tr.name}: IMU against Vicon")
        atomic_write_text(out / "dual_imu.md", _table_md(trials, failed, settings), overwrite=overwrite)
        atomic_write_text(out / "dual_imu.json", json.dumps(_doc(trials, failed, settings), indent=1) + "\n",
                          overwrite=overwrite)
    if failed:
        raise InputError(f"{len(failed)} of {len(files)} trials not scored (named above); the others are in {out}/")
    if as_json:
        return [json.dumps(_doc(trials, failed, settings), indent=1)]
    return _table_md(trials, failed, settings).splitlines()[4:] + [f"-> {out}/ (dual_imu.md, dual_imu.json, one folder "
                                                                   "per trial)"]
