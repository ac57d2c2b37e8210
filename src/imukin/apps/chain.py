"""``imukin bench chain DIR -o OUT``: imukin on a real 5-segment kinematic chain with optical markers (RING data).

Bachhuber et al., *Recurrent Inertial Graph-based Estimator (RING)*, supplementary data. Five box segments
``seg1``..``seg5``: ``seg1`` free, ``seg2`` on a spherical joint to ``seg1``, ``seg3`` a hinge about x to ``seg2``,
``seg4`` about y to ``seg3``, ``seg5`` about z to ``seg4`` (the authors' ``arm.xml``). Per segment four optical
markers and two 9D IMUs (``imu_rigid.csv``: fixed; ``imu_nonrigid.csv``: loosely on foam). Each trial folder
(``DIR/<trial>/``, or DIR itself when it holds the files) has ``omc.csv`` (30 Hz) and the two IMU files (40 Hz),
each with a ``# sampling frequency: F`` first line, a units line and a header.

Per trial:

1. optical: the rows where the dataset's segment quaternion is NaN are occlusions the authors bridged with straight
   lines: those marker samples are made gaps and filled with :func:`imukin.signal.markers.fill_gaps` (``auto``,
   the segments' clusters given); the segment orientation is a rigid (Kabsch) fit of each frame's four markers to
   the segment's marker layout (in the dataset's segment frame, the median over frames with a quaternion), checked
   against the dataset's own quaternions (:func:`check_against_dataset`); optical joint angles from these;
2. clock offset: the lag of the IMU clock against the optical one maximising the correlation of the IMUs'
   summed gyroscope magnitude with the summed optical angular speed (sub-sample parabola, within +-``max_lag_s``);
   the optical orientations are then resampled (slerp) onto the IMU samples shifted by that lag;
3. IMUs, per set: 6D fusion (:func:`imukin.fusion.fuse`, ``settings.fusion``) of each IMU; calibration: the
   mounting of each IMU on its segment from the joint description (the IMU bodies of ``arm.xml`` sit on the
   segments unrotated), the heading of each 6D estimate against its parent's from the hinge (the hinge axis must
   point the same way in the world seen from both segments: :func:`imukin.calibration.hinge.hinge_heading` over
   a centred window of ``heading_window_s``), chained outward from ``seg2``; ``seg1`` (on the spherical joint,
   whose relative heading no 6D signal fixes) from the magnetometers (``spherical_heading="mag"``: the
   9D-minus-6D heading of ``seg1`` against that of ``seg2``, smoothed over ``mag_window_s``) or left as fused
   (``"none"``); ``"auto"`` (default) uses the magnetometers only when both look calibrated (|mag| nearly constant);
4. orientation IK (:class:`imukin.ik.OrientationIK`) on the chain model of :func:`chain_osim` (hinges about the
   dataset's axes): joint angles, and each segment's orientation relative to its parent from them;
5. scores after ``skip_s`` on the rows where both segments are optically tracked (no gap): per joint the mean angle
   between estimated and optical relative orientation (the authors' metric) and the RMSE of each joint angle.

Outputs in OUT: ``<trial>/<set>/relative_orientations.sto`` (quaternions, scalar first, one column per child
segment relative to its parent, time 0 at the first IMU sample), ``<trial>/<set>/joint_angles.mot`` [deg],
``<trial>/optical_joint_angles.mot``, ``<trial>/chain.osim``, the :mod:`imukin.validate.report` tables and plots of
the joint angles in ``<trial>/<set>/`` (``comparison.csv|json|md``, ``overlay_*.png``, ``bland_altman_*.png``);
``chain.json``, ``table.md``, ``summary.txt``.
The 9D variant (plain fusion, no joint structure) is scored beside it and written under ``<trial>/<set>_9d/``.
"""

from __future__ import annotations

import json
import math
import tempfile
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from imukin.calibration.hinge import hinge_heading
from imukin.errors import ImukinError, InputError
from imukin.fusion import fuse
from imukin.ik import OrientationIK
from imukin.io.files import atomic_write_text, check_outputs, output_group, read_text
from imukin.io.storage import MotWriter, StoWriter
from imukin.model import load_osim
from imukin.rotation import (axis_rotation, matrix_to_body_fixed_xyz, matrix_to_quat, quat_conj, quat_continuous,
                             quat_mul, quat_to_matrix)
from imukin.io.table import MotionTable
from imukin.signal.markers import fill_gaps
from imukin.simulate.osim_xml import body, coordinate, fmt_vec, offset_frame, transform_axis
from imukin.validate import compare
from imukin.validate.report import comparison_outputs, write_comparison_files

__all__ = ["ChainSettings", "ChainTrial", "load_trial", "find_trials", "marker_orientations", "check_against_dataset",
           "estimate_lag", "chain_osim", "run_trial", "run_chain", "SEGMENTS", "HINGES", "IMU_SETS"]

SEGMENTS = ("seg1", "seg2", "seg3", "seg4", "seg5")
PARENT = {"seg2": "seg1", "seg3": "seg2", "seg4": "seg3", "seg5": "seg4"}
#: hinge axis of each hinge child in its parent's (and its own) frame, from arm.xml (rx, ry, rz)
HINGES = {"seg3": np.array([1.0, 0.0, 0.0]), "seg4": np.array([0.0, 1.0, 0.0]), "seg5": np.array([0.0, 0.0, 1.0])}
IMU_SETS = ("rigid", "nonrigid")
FILES = {"omc": "omc.csv", "rigid": "imu_rigid.csv", "nonrigid": "imu_nonrigid.csv"}
SEG_LENGTH_M = 0.2   # arm.xml: each child 0.2 m along its parent's x (orientation only: lengths play no part)


@dataclass(frozen=True)
class ChainSettings:
    """One set of settings for every trial (docs/validation.md, "RING chain").

    fusion: 6D :func:`imukin.fusion.fuse` method (with ``fusion_params``); fusion_9d: the plain 9D variant scored
    beside; heading_window_s: centred window [s] of the hinge heading fit
    (:func:`imukin.calibration.hinge.hinge_heading`); spherical_heading: ``"mag"``, ``"none"`` or ``"auto"`` (the
    magnetometers when both of seg1's and seg2's have an |mag| spread, IQR over median, of at most
    ``max_mag_spread``; see the module docstring); mag_window_s: sigma [s] of its smoothing; max_lag_s:
    clock-offset search range; skip_s: start of the scored span [s]; max_gap_frames: longest optical gap filled.
    """

    fusion: str = "imukin-offline"
    fusion_params: dict = field(default_factory=dict)
    fusion_9d: str = "imukin-offline"
    heading_window_s: float = 16.0
    spherical_heading: str = "auto"
    mag_window_s: float = 10.0
    max_mag_spread: float = 0.25
    max_lag_s: float = 0.1
    skip_s: float = 5.0
    max_gap_frames: int = 20


@dataclass
class ChainTrial:
    """One trial: optical rate_hz / markers {seg: (N, 4, 3)} [m] / quat {seg: (N, 4)} (NaN in gaps); per IMU set
    {set: {seg: {"acc","gyr","mag": (M, 3)}}} at imu_rate_hz."""

    name: str
    omc_rate_hz: float
    markers: dict
    quat: dict
    imu_rate_hz: float
    imu: dict
    files: dict = field(default_factory=dict)


# ------------------------------------------------------------------------------------------------ files
def _read_csv(path: Path, want: list[str], what: str) -> tuple[float, np.ndarray]:
    """(rate_hz, (N, len(want)) floats, empty cells NaN) from a file laid out like the dataset's."""
    lines = read_text(path).splitlines()
    if len(lines) < 4 or "sampling frequency" not in lines[0]:
        raise InputError(f"{what}: expected '# sampling frequency: F', a units line, a header and rows", path=path,
                         line=1)
    try:
        rate = float(lines[0].split(":", 1)[1])
    except ValueError:
        raise InputError(f"{what}: sampling frequency is not a number", path=path, line=1) from None
    if not (rate > 0 and math.isfinite(rate)):
        raise InputError(f"{what}: sampling frequency {rate:g} Hz", path=path, line=1)
    head = [c.strip() for c in lines[2].split(",")]
    miss = [c for c in want if c not in head]
    if miss:
        raise InputError(f"{what}: no column(s) {', '.join(miss[:6])}{' ...' if len(miss) > 6 else ''}",
                         path=path, line=3)
    cols = [head.index(c) for c in want]
    out = np.empty((len(lines) - 3, len(want)))
    n = 0
    for k, line in enumerate(lines[3:], start=4):
        if not line.strip():
            continue
        cells = line.split(",")
        if len(cells) != len(head):
            raise InputError(f"{what}: {len(cells)} cells, the header has {len(head)}", path=path, line=k)
        try:
            out[n] = [float(cells[c]) if cells[c].strip() else np.nan for c in cols]
        except ValueError:
            raise InputError(f"{what}: a cell is not a number", path=path, line=k) from None
        n += 1
    if n < 10:
        raise InputError(f"{what}: only {n} rows", path=path)
    return rate, out[:n]


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, length) of the runs of True."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.diff(m.astype(np.int8))
    s, e = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return [(int(a), int(b - a)) for a, b in zip(s, e)]


def find_trials(root: str | Path) -> list[Path]:
    """Trial folders: ``root`` itself when it holds ``omc.csv`` or an IMU file, else its sub-folders holding any."""
    root = Path(root)
    if not root.is_dir():
        raise InputError("not a folder", path=root, hint="give the chain data folder (trial1/, ...)")
    has = lambda d: any((d / f).is_file() for f in FILES.values())  # noqa: E731
    if has(root):
        return [root]
    out = sorted(d for d in root.iterdir() if d.is_dir() and has(d))
    if not out:
        raise InputError("no trial found (expected <trial>/omc.csv, imu_rigid.csv, imu_nonrigid.csv)", path=root)
    return out


def load_trial(folder: str | Path) -> ChainTrial:
    """Read one trial; one InputError for a missing file, NaN in an IMU file, IMU files of different lengths or
    rates, optical and IMU spans that differ by more than a second, a NaN marker outside the quaternion gaps."""
    folder = Path(folder)
    files = {k: folder / v for k, v in FILES.items()}
    missing = [p.name for p in files.values() if not p.is_file()]
    if missing:
        raise InputError(f"trial {folder.name}: file missing: {', '.join(missing)}", path=folder,
                         hint="each trial needs omc.csv, imu_rigid.csv and imu_nonrigid.csv")
    want = [f"{s}_marker{k}_{a}" for s in SEGMENTS for k in range(1, 5) for a in "xyz"]
    want += [f"{s}_quat_{a}" for s in SEGMENTS for a in "wxyz"]
    rate_o, a = _read_csv(files["omc"], want, "optical")
    markers, quat = {}, {}
    for i, s in enumerate(SEGMENTS):
        markers[s] = a[:, 12 * i:12 * i + 12].reshape(-1, 4, 3).copy()
        quat[s] = a[:, 60 + 4 * i:64 + 4 * i].copy()
        bad_m = np.isnan(markers[s]).any(axis=(1, 2)) & np.isfinite(quat[s]).all(axis=1)
        if bad_m.any():
            k = int(np.argmax(bad_m))
            raise InputError(f"trial {folder.name}: {s} marker NaN in {int(bad_m.sum())} row(s) where the segment "
                             f"has a quaternion, the first at line {k + 4}", path=files["omc"])
    imu, rates, n = {}, {}, {}
    wi = [f"{s}_{c}_{a}" for s in SEGMENTS for c in ("acc", "gyr", "mag") for a in "xyz"]
    for st in IMU_SETS:
        rates[st], b = _read_csv(files[st], wi, f"IMU ({st})")
        bad = ~np.isfinite(b).all(axis=1)
        if bad.any():
            r = _runs(bad)
            raise InputError(f"trial {folder.name}: IMU ({st}) NaN/empty in {int(bad.sum())} row(s), {len(r)} run(s), "
                             f"the first {r[0][1]} row(s) from line {r[0][0] + 4}; fill or cut them first",
                             path=files[st])
        n[st] = b.shape[0]
        imu[st] = {s: {c: b[:, 9 * i + 3 * j:9 * i + 3 * j + 3].copy() for j, c in enumerate(("acc", "gyr", "mag"))}
                   for i, s in enumerate(SEGMENTS)}
    if rates["rigid"] != rates["nonrigid"] or n["rigid"] != n["nonrigid"]:
        raise InputError(f"trial {folder.name}: imu_rigid.csv has {n['rigid']} rows at {rates['rigid']:g} Hz, "
                         f"imu_nonrigid.csv {n['nonrigid']} at {rates['nonrigid']:g} Hz (must match)",
                         path=files["nonrigid"])
    span_o, span_i = a.shape[0] / rate_o, n["rigid"] / rates["rigid"]
    if abs(span_o - span_i) > 1.0:
        raise InputError(f"trial {folder.name}: optical span {span_o:.2f} s, IMU span {span_i:.2f} s: the files do "
                         "not cover the same recording", path=files["omc"])
    return ChainTrial(folder.name, rate_o, markers, quat, rates["rigid"], imu, {k: str(v) for k, v in files.items()})


# ------------------------------------------------------------------------------------------------ optical
def _kabsch(ref: np.ndarray, cur: np.ndarray) -> np.ndarray:
    """R (N, 3, 3) with cur_i - mean ~ R (ref_i - mean), ref (K, 3) centred, cur (N, K, 3)."""
    c = cur - cur.mean(axis=1, keepdims=True)
    H = np.einsum("ki,nkj->nij", ref, c)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.einsum("nij,njk->nik", U, Vt)))
    D = np.zeros((len(d), 3, 3))
    D[:, 0, 0] = D[:, 1, 1] = 1.0
    D[:, 2, 2] = d
    return np.einsum("nji,njk,nlk->nil", Vt, D, U)


def marker_orientations(trial: ChainTrial, settings: ChainSettings | None = None) -> tuple[dict, dict, dict]:
    """Segment orientations from the markers: ({seg: (N, 4) quaternions}, {seg: (N,) bool gap rows},
    {seg: gap-fill summary}). Gap rows (the dataset's quaternion NaN) are made marker gaps and filled
    (:func:`fill_gaps`, auto); the layout is the median, over tracked rows, of the centred markers in the dataset's
    segment frame; each row's orientation is the rigid fit of its four markers to it."""
    st = settings or ChainSettings()
    pos, names = [], []
    gap = {s: ~np.isfinite(trial.quat[s]).all(axis=1) for s in SEGMENTS}
    for s in SEGMENTS:
        p = trial.markers[s].copy()
        p[gap[s]] = np.nan
        pos.append(p)
        names += [f"{s}_marker{k}" for k in range(1, 5)]
    clusters = {s: [f"{s}_marker{k}" for k in range(1, 5)] for s in SEGMENTS}
    res = fill_gaps(np.concatenate(pos, axis=1), "auto", st.max_gap_frames, clusters, rate_hz=trial.omc_rate_hz,
                    names=names)
    inner = [g for g in res.unfilled if 0 < g.first_frame and g.last_frame < res.positions.shape[0] - 1]
    if inner:
        g = inner[0]
        raise InputError(f"trial {trial.name}: optical gap of {g.n_frames} frame(s) of {g.marker} from row "
                         f"{g.first_frame} could not be filled ({g.detail}); {res.summary()}",
                         path=trial.files.get("omc"))
    filled = res.positions
    q, report = {}, {}
    for i, s in enumerate(SEGMENTS):
        p = filled[:, 4 * i:4 * i + 4]
        ok = ~gap[s]
        if ok.sum() < 3:
            raise InputError(f"trial {trial.name}: {s} has no optical quaternion to define its frame",
                             path=trial.files.get("omc"))
        R = quat_to_matrix(trial.quat[s][ok] / np.linalg.norm(trial.quat[s][ok], axis=1, keepdims=True))
        c = p[ok] - p[ok].mean(axis=1, keepdims=True)
        layout = np.median(np.einsum("nji,nkj->nki", R, c), axis=0)
        layout -= layout.mean(axis=0)
        # gaps at the trial's ends stay unfilled (no extrapolation): held at the nearest fitted row, never scored
        fin = np.isfinite(p).all(axis=(1, 2))
        Rk = np.empty((p.shape[0], 3, 3))
        Rk[fin] = _kabsch(layout, p[fin])
        idx = np.flatnonzero(fin)
        Rk[~fin] = Rk[idx[np.clip(np.searchsorted(idx, np.flatnonzero(~fin)), 0, idx.size - 1)]]
        gap[s] = gap[s] | ~fin
        q[s] = quat_continuous(matrix_to_quat(Rk))
        report[s] = {"gap_rows": int(gap[s].sum()), "unfilled_end_rows": int((~fin).sum()),
                     "gaps": sum(1 for gg in res.gaps if gg.marker.startswith(s + "_")),
                     "methods": sorted({gg.method for gg in res.gaps if gg.marker.startswith(s + "_")})}
    return q, gap, report


def _qangle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle [rad] (N,) between orientations a and b (N, 4)."""
    d = quat_mul(quat_conj(a), b)
    return 2.0 * np.arctan2(np.linalg.norm(d[:, 1:], axis=1), np.abs(d[:, 0]))


def check_against_dataset(trial: ChainTrial, q: dict, gap: dict) -> dict:
    """Per segment, the mean and max angle [deg] between the marker-fit orientation and the dataset's quaternion
    over the tracked rows."""
    out = {}
    for s in SEGMENTS:
        ok = ~gap[s]
        e = np.degrees(_qangle(q[s][ok], trial.quat[s][ok] / np.linalg.norm(trial.quat[s][ok], axis=1,
                                                                             keepdims=True)))
        out[s] = {"mean_deg": float(e.mean()), "max_deg": float(e.max())}
    return out


def _slerp_at(q: np.ndarray, rate_hz: float, t: np.ndarray) -> np.ndarray:
    """Orientations q (N, 4) sampled at k / rate_hz, interpolated (slerp) at times t (clipped to the span)."""
    from scipy.spatial.transform import Rotation, Slerp
    tq = np.arange(q.shape[0]) / rate_hz
    s = Slerp(tq, Rotation.from_quat(q[:, [1, 2, 3, 0]]))
    return quat_continuous(s(np.clip(t, tq[0], tq[-1])).as_quat()[:, [3, 0, 1, 2]])


def _angular_speed(q: np.ndarray, rate_hz: float) -> np.ndarray:
    """|omega| [rad/s] (N,) by central differences; end samples repeat their neighbours."""
    w = _qangle(q[:-2], q[2:]) * rate_hz / 2.0
    return np.concatenate([w[:1], w, w[-1:]])


def estimate_lag(trial: ChainTrial, q_opt: dict, gap: dict, imu_set: str, max_lag_s: float) -> tuple[float, float]:
    """(lag_s, r): the time the optical clock shows at an IMU sample minus the IMU's own (optical sample at
    ``t_imu + lag``), maximising the Pearson r of the summed gyroscope magnitude with the summed optical angular
    speed (rows next to an optical gap left out), to a fraction of a millisecond by a parabola through the peak."""
    ro, ri = trial.omc_rate_hz, trial.imu_rate_hz
    w_o = sum(_angular_speed(q_opt[s], ro) for s in SEGMENTS)
    bad = np.zeros(w_o.size, bool)
    for s in SEGMENTS:
        g = gap[s]
        bad |= g | np.r_[g[1:], False] | np.r_[False, g[:-1]]
    w_i = sum(np.linalg.norm(trial.imu[imu_set][s]["gyr"], axis=1) for s in SEGMENTS)
    t_i = np.arange(w_i.size) / ri
    t_o = np.arange(w_o.size) / ro
    lags = np.arange(-max_lag_s, max_lag_s + 1e-12, 0.002)
    rs = []
    for lag in lags:
        t = t_i + lag
        k = (t >= t_o[1]) & (t <= t_o[-2])
        x = np.interp(t[k], t_o, w_o)
        okb = np.interp(t[k], t_o, bad.astype(float)) == 0
        rs.append(np.corrcoef(x[okb], w_i[k][okb])[0, 1])
    rs = np.array(rs)
    i = int(np.nanargmax(rs))
    off = 0.0
    if 0 < i < rs.size - 1:
        y0, y1, y2 = rs[i - 1:i + 2]
        den = y0 - 2 * y1 + y2
        off = 0.5 * (y0 - y2) / den if den < 0 else 0.0
    if i in (0, rs.size - 1):
        raise InputError(f"trial {trial.name}: IMU ({imu_set}) clock offset at the search limit "
                         f"+-{max_lag_s * 1e3:.0f} ms (r = {rs[i]:.3f}): the streams are not synchronised",
                         path=trial.files.get(imu_set))
    return float(lags[i] + off * 0.002), float(rs[i])


# ------------------------------------------------------------------------------------------------ model
def chain_osim(name: str = "imukin_ring_chain") -> str:
    """OpenSim 4 model text of the chain (arm.xml): ground -> seg1 (CustomJoint, body-fixed X-Y-Z rotations
    ``seg1_rx/ry/rz``) -> seg2 (CustomJoint ``seg2_rx/ry/rz``, the spherical joint, 0.2 m along seg1's x) -> seg3
    (hinge ``seg3_rx`` about x) -> seg4 (``seg4_ry`` about y) -> seg5 (``seg5_rz`` about z); each child 0.2 m along
    its parent's x; a ``<seg>_imu`` frame on every segment, 0.1 m along it, unrotated (arm.xml's IMU bodies)."""
    X, Y, Z = np.eye(3)
    bodies = "".join(body(s, 1.0, (0.1, 0, 0), (0.001, 0.004, 0.004), ((0.1, 0.0, 0.035), (0, 0, 0)))
                     for s in SEGMENTS)
    ind = "\t\t\t\t"
    big = (-2 * np.pi, 2 * np.pi)

    def joint(jname, parent, child, at, coords):
        """coords: [(name, axis)] for the first rotations; the rest constant about the remaining axes."""
        axes = [ax for _, ax in coords]
        rest = [ax for ax in (X, Y, Z) if not any(np.allclose(ax, a) for a in axes)]
        rot = list(coords) + [(None, ax) for ax in rest]
        pf, cf = f"{parent.split('/')[-1]}_{child}_offset", f"{child}_offset"
        return (f'{ind}<CustomJoint name="{jname}">\n'
                f"{ind}\t<socket_parent_frame>{pf}</socket_parent_frame>\n"
                f"{ind}\t<socket_child_frame>{cf}</socket_child_frame>\n"
                f"{ind}\t<coordinates>\n"
                + "".join(coordinate(c, "rotational", big, False, 0.0, ind + "\t\t") for c, _ in coords)
                + f"{ind}\t</coordinates>\n{ind}\t<frames>\n"
                + offset_frame(pf, parent, at, (0, 0, 0), ind + "\t\t")
                + offset_frame(cf, f"/bodyset/{child}", (0, 0, 0), (0, 0, 0), ind + "\t\t")
                + f"{ind}\t</frames>\n{ind}\t<SpatialTransform>\n"
                + "".join(transform_axis(f"rotation{k + 1}", c, ax, ind + "\t\t") for k, (c, ax) in enumerate(rot))
                + "".join(transform_axis(f"translation{k + 1}", None, ax, ind + "\t\t")
                          for k, ax in enumerate((X, Y, Z)))
                + f"{ind}\t</SpatialTransform>\n{ind}</CustomJoint>\n")

    L = (SEG_LENGTH_M, 0.0, 0.0)
    joints = joint("ground_seg1", "/ground", "seg1", (0, 0, 0), [("seg1_rx", X), ("seg1_ry", Y), ("seg1_rz", Z)])
    joints += joint("seg1_seg2", "/bodyset/seg1", "seg2", L, [("seg2_rx", X), ("seg2_ry", Y), ("seg2_rz", Z)])
    for s, c in (("seg3", "seg3_rx"), ("seg4", "seg4_ry"), ("seg5", "seg5_rz")):
        joints += joint(f"{PARENT[s]}_{s}", f"/bodyset/{PARENT[s]}", s, L, [(c, HINGES[s])])
    credits = ("imukin model of the RING chain (Bachhuber et al., arm.xml): seg1 free to rotate, seg2 spherical, "
               "seg3/seg4/seg5 hinges about x/y/z. Written by imukin.apps.chain.chain_osim.")
    return ("<?xml version=\"1.0\" encoding=\"UTF-8\" ?>\n"
            "<!-- Written by imukin.apps.chain.chain_osim (orientation-only model; see its docstring). -->\n"
            '<OpenSimDocument Version="40000">\n'
            f'\t<Model name="{name}">\n'
            '\t\t<Ground name="ground">\n\t\t\t<attached_geometry />\n\t\t</Ground>\n'
            f"\t\t<gravity>{fmt_vec((0, 0, -9.80665))}</gravity>\n"
            f"\t\t<credits>{credits}</credits>\n"
            "\t\t<length_units>meters</length_units>\n\t\t<force_units>N</force_units>\n"
            '\t\t<BodySet name="bodyset">\n\t\t\t<objects>\n' + bodies + "\t\t\t</objects>\n\t\t</BodySet>\n"
            '\t\t<JointSet name="jointset">\n\t\t\t<objects>\n' + joints + "\t\t\t</objects>\n\t\t</JointSet>\n"
            "\t</Model>\n</OpenSimDocument>\n")


def _load_model_text(text: str):
    with tempfile.TemporaryDirectory(prefix="imukin-chain-") as d:
        p = Path(d) / "chain.osim"
        p.write_text(text, encoding="utf-8")
        return load_osim(p)


COORDS = ("seg2_rx", "seg2_ry", "seg2_rz", "seg3_rx", "seg4_ry", "seg5_rz")


def joint_angles(rel: dict) -> dict:
    """Joint angles [rad] from relative orientations {child: (N, 4)}: seg2 body-fixed X-Y-Z, hinges the twist
    about their axis."""
    out = {}
    e = matrix_to_body_fixed_xyz(quat_to_matrix(rel["seg2"]))
    for k, a in enumerate("xyz"):
        out[f"seg2_r{a}"] = np.unwrap(e[:, k])
    for s, ax in HINGES.items():
        q = rel[s]
        out[f"{s}_r{'xyz'[int(np.argmax(ax))]}"] = np.unwrap(2.0 * np.arctan2(q[:, 1:] @ ax, q[:, 0]))
    return out


def _relative(q: dict) -> dict:
    return {c: quat_continuous(quat_mul(quat_conj(q[p]), q[c])) for c, p in PARENT.items()}


# ------------------------------------------------------------------------------------------------ IMU pipeline
def _smooth(x: np.ndarray, sigma_samples: float) -> np.ndarray:
    from scipy.ndimage import gaussian_filter1d
    return gaussian_filter1d(x, sigma_samples, mode="nearest")


def _rz(delta: np.ndarray) -> np.ndarray:
    return axis_rotation(np.array([0.0, 0.0, 1.0]), delta)


def _heading(R: np.ndarray) -> np.ndarray:
    """Heading [rad] (N,) of rotations R (N, 3, 3) about the vertical: the yaw of their z-y-x decomposition (the
    9D-minus-6D rotations it is used on are turns about vertical, so this is their whole angle)."""
    return np.arctan2(R[:, 1, 0], R[:, 0, 0])


def _mag_spread(mag: np.ndarray) -> float:
    """Interquartile range of |mag| over its median: ~0 for a calibrated magnetometer in a homogeneous field."""
    n = np.linalg.norm(mag, axis=1)
    q25, q50, q75 = np.percentile(n, [25, 50, 75])
    return float((q75 - q25) / q50) if q50 > 0 else float("inf")


def estimate_set(trial: ChainTrial, imu_set: str, settings: ChainSettings, model) -> dict:
    """The IMU pipeline of one set: {"q": {seg: (N, 4) in the common earth frame}, "ik": IKResult, "rel": relative
    orientations from IK, "rel_9d": from plain 9D fusion, "calibration": figures}."""
    st = settings
    rate = trial.imu_rate_hz
    R6, R9, delta = {}, {}, {}
    for s in SEGMENTS:
        d = trial.imu[imu_set][s]
        R6[s] = quat_to_matrix(fuse(d["gyr"], d["acc"], rate_hz=rate, method=st.fusion, **st.fusion_params).quat)
        R9[s] = quat_to_matrix(fuse(d["gyr"], d["acc"], d["mag"], rate_hz=rate, method=st.fusion_9d).quat)
    R = {"seg2": R6["seg2"]}
    for s in ("seg3", "seg4", "seg5"):
        j = HINGES[s]
        delta[s] = np.unwrap(hinge_heading(matrix_to_quat(R[PARENT[s]]), matrix_to_quat(R6[s]), j, j, rate_hz=rate,
                                           window_s=st.heading_window_s))
        R[s] = _rz(delta[s]) @ R6[s]
    mag_spread = {s: _mag_spread(trial.imu[imu_set][s]["mag"]) for s in ("seg1", "seg2")}
    use_mag = st.spherical_heading == "mag" or (
        st.spherical_heading == "auto" and max(mag_spread.values()) <= st.max_mag_spread)
    if st.spherical_heading not in ("auto", "mag", "none"):
        raise InputError(f"spherical_heading={st.spherical_heading!r} must be 'auto', 'mag' or 'none'")
    if use_mag:
        # magnetometer heading of seg1 against seg2: the 9D-minus-6D heading offset of each, differenced, smoothed
        h = [np.unwrap(_heading(np.einsum("nij,nkj->nik", R9[s], R6[s]))) for s in ("seg1", "seg2")]
        sg = st.mag_window_s * rate
        dh = h[0] - h[1]
        delta["seg1"] = np.arctan2(_smooth(np.sin(dh), sg), _smooth(np.cos(dh), sg))
    else:
        delta["seg1"] = np.zeros(R6["seg1"].shape[0])
    R["seg1"] = _rz(delta["seg1"]) @ R6["seg1"]
    time_s = np.arange(R["seg1"].shape[0]) / rate
    names = [f"{s}_imu" for s in SEGMENTS]
    ik = OrientationIK(model, names).solve(time_s, np.stack([R[s] for s in SEGMENTS], axis=1))
    Rb, _ = model.forward_kinematics(ik.q, list(SEGMENTS))
    qb = {s: matrix_to_quat(Rb[:, i]) for i, s in enumerate(SEGMENTS)}
    calib = {"fusion": st.fusion, "mounting": "identity (arm.xml IMU bodies)",
             "seg1_heading": "magnetometers" if use_mag else "as fused (6D)",
             "mag_spread": mag_spread,
             "heading_offset_range_deg": {s: float(np.degrees(np.ptp(d))) for s, d in delta.items()},
             "ik_mean_error_deg": float(np.degrees(np.nanmean(ik.errors_rad)))}
    return {"q": qb, "ik": ik, "rel": _relative(qb), "rel_9d": _relative({s: matrix_to_quat(R9[s])
                                                                          for s in SEGMENTS}),
            "calibration": calib, "time_s": time_s}


def score(rel_est: dict, rel_opt: dict, valid: dict, time_s: np.ndarray, skip_s: float) -> dict:
    """Per child segment: mean relative-orientation error [deg] (the authors' metric), over time >= skip_s and
    the rows ``valid[child]``; per coordinate the :func:`imukin.validate.compare` statistics of the joint angles."""
    out = {"orientation_deg": {}, "angles": {}}
    ja_e, ja_o = joint_angles(rel_est), joint_angles(rel_opt)
    for c in PARENT:
        k = valid[c] & (time_s >= skip_s)
        if not k.any():
            raise InputError(f"nothing to score for {c} after {skip_s:g} s")
        out["orientation_deg"][c] = float(np.degrees(np.mean(_qangle(rel_est[c][k], rel_opt[c][k]))))
    # joint angles through imukin.validate.compare: the clocks are already aligned (estimate_lag), so sync
    # "none", no offset; the reference is NaN where not scored (before skip_s, optical gaps)
    ref = np.full((time_s.size, len(COORDS)), np.nan)
    tst = np.empty_like(ref)
    for i, name in enumerate(COORDS):
        k = valid[name[:4]] & (time_s >= skip_s)
        e, o = np.degrees(ja_e[name]), np.degrees(ja_o[name])
        ref[k, i] = o[k]
        tst[:, i] = o + (e - o + 180.0) % 360.0 - 180.0   # angles agree modulo whole turns
    res = compare(MotionTable(time_s, list(COORDS), tst, in_degrees=True, name="imu"),
                  MotionTable(time_s, list(COORDS), ref, in_degrees=True, name="optical"), sync="none",
                  offset="none")
    for c in res.coordinates:
        out["angles"][c.name] = {"rmse_deg": c.rmse, "bias_deg": c.bias, "max_deg": c.max_abs, "r": c.pearson_r,
                                 "r2": c.r2, "loa_deg": [c.loa_low, c.loa_high], "n_frames": c.n_frames}
    out["comparison"] = res
    h = [out["orientation_deg"][c] for c in HINGES]
    out["hinge_mean_deg"] = float(np.mean(h))
    out["n_scored"] = int(np.sum(valid["seg5"] & (time_s >= skip_s)))
    return out


@dataclass
class TrialResult:
    name: str
    ok: bool
    reason: str = ""
    figures: dict | None = None
    series: dict | None = None
    rate_hz: float = float("nan")


def run_trial(trial: ChainTrial, settings: ChainSettings | None = None, model=None) -> TrialResult:
    """The whole protocol on one loaded trial (module docstring)."""
    st = settings or ChainSettings()
    model = model or _load_model_text(chain_osim())
    q_opt, gap, fill = marker_orientations(trial, st)
    check = check_against_dataset(trial, q_opt, gap)
    fig = {"optical": {"gap_fill": fill, "against_dataset_quat": check}, "sets": {}}
    series = {"sets": {}}
    for imu_set in IMU_SETS:
        lag, r = estimate_lag(trial, q_opt, gap, imu_set, st.max_lag_s)
        n = trial.imu[imu_set]["seg1"]["gyr"].shape[0]
        t = np.arange(n) / trial.imu_rate_hz
        to = t + lag
        qo = {s: _slerp_at(q_opt[s], trial.omc_rate_hz, to) for s in SEGMENTS}
        g = {s: np.interp(to, np.arange(gap[s].size) / trial.omc_rate_hz, gap[s].astype(float)) > 0
             for s in SEGMENTS}
        inside = (to >= 0) & (to <= (gap["seg1"].size - 1) / trial.omc_rate_hz)
        valid = {c: inside & ~g[c] & ~g[p] for c, p in PARENT.items()}
        rel_o = _relative(qo)
        est = estimate_set(trial, imu_set, st, model)
        sc = score(est["rel"], rel_o, valid, t, st.skip_s)
        sc9 = score(est["rel_9d"], rel_o, valid, t, st.skip_s)
        comparison = sc.pop("comparison")
        sc9.pop("comparison")
        fig["sets"][imu_set] = {"clock_offset_ms": lag * 1e3, "clock_offset_r": r, "default": sc, "plain_9d": sc9,
                                "calibration": est["calibration"]}
        series["sets"][imu_set] = {"time_s": t, "rel": est["rel"], "rel_9d": est["rel_9d"], "comparison": comparison,
                                   "angles": joint_angles(est["rel"]), "optical_angles": joint_angles(rel_o)}
    return TrialResult(trial.name, True, "", fig, series, trial.imu_rate_hz)


# ------------------------------------------------------------------------------------------------ report
def _finite(x):
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    return x


def _write_rel(path: Path, t: np.ndarray, rel: dict, rate_hz: float, overwrite: bool) -> None:
    names = list(PARENT)
    with StoWriter(path, names, rate_hz, name="relative_orientations", overwrite=overwrite) as w:
        w.write(t, np.stack([rel[c] for c in names], axis=1))


def _write_angles(path: Path, t: np.ndarray, ang: dict, overwrite: bool) -> None:
    with MotWriter(path, list(COORDS), name="joint_angles", in_degrees=True, overwrite=overwrite) as w:
        w.write(t, np.degrees(np.stack([ang[c] for c in COORDS], axis=1)))


def run_chain(root: str | Path, output: str | Path, settings: ChainSettings | None = None, *,
              as_json: bool = False, overwrite: bool = False, plots: bool = True, progress=None) -> list[str]:
    """Every trial under ``root`` (module docstring); a trial that cannot be read or run is one warning line and
    the others still run; an InputError when none can. Returns the report lines (one JSON text when ``as_json``)."""
    st = settings or ChainSettings()
    t0 = time.perf_counter()
    root, out = Path(root), Path(output)
    folders = find_trials(root)
    model_text = chain_osim()
    model = _load_model_text(model_text)
    results, problems = [], []
    for k, f in enumerate(folders):
        try:
            res = run_trial(load_trial(f), st, model)
        except ImukinError as e:
            msg = str(e) if f.name in str(e) else f"trial {f.name}: {e}"
            problems.append(msg)
            warnings.warn(msg, stacklevel=2)
            res = TrialResult(f.name, False, msg)
        results.append(res)
        if progress:
            progress(k + 1, len(folders))
    done = [r for r in results if r.ok]
    if not done:
        raise InputError(f"no trial could be run ({'; '.join(problems)})", path=root)
    files = []
    for r in done:
        files += [out / r.name / "chain.osim", out / r.name / "optical_joint_angles.mot"]
        for s in IMU_SETS:
            files += [out / r.name / s / "relative_orientations.sto", out / r.name / s / "joint_angles.mot",
                      out / r.name / f"{s}_9d" / "relative_orientations.sto"]
            files += comparison_outputs(r.series["sets"][s]["comparison"], out / r.name / s, plots=plots)
    files += [out / n for n in ("chain.json", "table.md", "summary.txt")]
    check_outputs(files, overwrite=overwrite)
    lines = [f"imukin bench chain: {len(results)} trial(s) in {root}; fusion {st.fusion} (6D), hinge heading "
             f"(window {st.heading_window_s:g} s), seg1 heading {st.spherical_heading}, IK on the chain model; mean "
             f"angle between estimated and optical relative orientations after {st.skip_s:g} s [deg]", "",
             f"{'trial':<10s} {'set':<9s} {'variant':<9s} {'offset':>7s} {'seg2':>6s} {'seg3':>6s} {'seg4':>6s} "
             f"{'seg5':>6s} {'hinges':>7s}"]
    md = ["| trial | IMU set | variant | clock offset [ms] | seg2/seg1 | seg3/seg2 | seg4/seg3 | seg5/seg4 | "
          "hinge mean |", "|---|---|---|---|---|---|---|---|---|"]
    md_a = ["| trial | IMU set | " + " | ".join(COORDS) + " |", "|---|---|" + "---|" * len(COORDS)]
    for r in results:
        if not r.ok:
            lines.append(f"{r.name:<10s} not run: {r.reason}")
            continue
        for s in IMU_SETS:
            f = r.figures["sets"][s]
            for var in ("default", "plain_9d"):
                o = f[var]["orientation_deg"]
                lines.append(f"{r.name:<10s} {s:<9s} {var:<9s} {f['clock_offset_ms']:+6.1f}ms "
                             + " ".join(f"{o[c]:6.2f}" for c in PARENT) + f" {f[var]['hinge_mean_deg']:7.2f}")
                md.append(f"| {r.name} | {s} | {var} | {f['clock_offset_ms']:+.1f} | "
                          + " | ".join(f"{o[c]:.2f}" for c in PARENT) + f" | {f[var]['hinge_mean_deg']:.2f} |")
            a = f["default"]["angles"]
            md_a.append(f"| {r.name} | {s} | " + " | ".join(f"{a[c]['rmse_deg']:.2f}" for c in COORDS) + " |")
        chk = r.figures["optical"]["against_dataset_quat"]
        lines.append(f"{r.name:<10s} markers vs dataset quaternions: mean "
                     + ", ".join(f"{s} {chk[s]['mean_deg']:.3f}" for s in SEGMENTS) + " deg")
    lines += ["", "joint-angle RMSE [deg], default settings:"] + md_a
    result = {"settings": asdict(st), "root": str(root), "problems": problems,
              "trials": {r.name: (r.figures if r.ok else {"ok": False, "reason": r.reason}) for r in results},
              "seconds": time.perf_counter() - t0}
    with output_group():
        for r in done:
            d = out / r.name
            for s in IMU_SETS:
                (d / s).mkdir(parents=True, exist_ok=True)
                (d / f"{s}_9d").mkdir(parents=True, exist_ok=True)
                se = r.series["sets"][s]
                _write_rel(d / s / "relative_orientations.sto", se["time_s"], se["rel"], r.rate_hz, overwrite)
                _write_rel(d / f"{s}_9d" / "relative_orientations.sto", se["time_s"], se["rel_9d"], r.rate_hz,
                           overwrite)
                _write_angles(d / s / "joint_angles.mot", se["time_s"], se["angles"], overwrite)
                write_comparison_files(se["comparison"], d / s, overwrite=overwrite, plots=plots,
                                       title=f"RING chain {r.name}, {s} IMUs: joint angles against the markers")
            se = r.series["sets"]["rigid"]
            _write_angles(d / "optical_joint_angles.mot", se["time_s"], se["optical_angles"], overwrite)
            atomic_write_text(d / "chain.osim", model_text, overwrite=overwrite)
        atomic_write_text(out / "chain.json", json.dumps(_finite(result), indent=2, default=float),
                          overwrite=overwrite)
        atomic_write_text(out / "table.md", "\n".join(md + [""] + md_a) + "\n", overwrite=overwrite)
        atomic_write_text(out / "summary.txt", "\n".join(lines) + "\n", overwrite=overwrite)
    if as_json:
        return [json.dumps(_finite(result), indent=2, default=float)]
    return lines
