"""``imukin bench openaxes DIR -o OUT``: imukin on a real robot arm (the OpenAXES example robot dataset).

Webering, Fahnemann, Stanislawski (2023), *OpenAXES Example Robot Dataset*, doi:10.25835/psqqs9w0. A UR5 arm
moves a chain of links humerus -> radius -> carpus -> digitus; IMUs (ADXL355 accelerometer, gyroscope, no
magnetometer) are strapped to the radius and the carpus; the truth is each link's orientation in the robot's
base frame from the joint encoders. The folder holds, per scenario ``<shape>-<speed>``,
``groundtruth/robot-<scenario>/{radius,carpus}.csv`` (``TIME`` [us], ``QUATERNION_0..3`` w, x, y, z) and
``synced_imu/<scenario>/{radius,carpus}_adx.csv`` (index, ``acc_x..z`` [m/s^2], ``gyr_x..z`` [rad/s], on the
truth's timestamps).

For every scenario, imukin's pipeline from the raw signals (6D):

1. sync check (:func:`sync_quality`): the IMU's angular speed against the truth's, and padded stretches
   (rows repeated where the IMU recording did not cover the truth's span); a scenario failing it is reported
   as unusable and not scored;
2. fusion, :func:`imukin.fusion.fuse` (``settings.fusion``, 6D) of each IMU;
3. calibration from the IMU data (:func:`imukin.calibration.functional_axes`, :mod:`imukin.calibration.hinge`): the
   hinge axis in both sensor frames from the gyroscopes (Seel et al. 2012); the relative heading of the two 6D estimates from that axis (a hinge fixes
   it); each sensor's mounting on its link from the axis and the direction of gravity at the first sample, with
   the robot's start pose (as its controller reports it: the truth's first sample, nothing later) giving
   gravity in each link frame;
4. orientation IK (:class:`imukin.ik.OrientationIK`) on the arm model of :func:`arm_osim` (radius free to
   rotate, carpus on a PinJoint about the radius link's x axis) with the calibrated IMU frames;
5. the hinge coordinate ``radius_carpus`` against the truth's (:func:`truth_angle`), RMSE / bias / max (and
   r, R², limits of agreement) after the first ``settings.skip_s`` seconds, by :func:`imukin.validate.compare`.

The one thing 6D data cannot tell: with the hinge horizontal (it is, on this arm), turning both IMUs' axis
estimates around gives the mirror-image motion with identical gyroscope and inclination signals. Which way the
hinge axis points is taken from the setup (``settings.axis_hint``: the radius IMU's axis the hinge runs along,
with its direction, as the IMU is strapped on). The carpus IMU's axis sign relative to it comes from the data
(:func:`imukin.calibration.functional_axes`: with the wrong relative sign the integrated hinge rate also gathers
the radius link's own turning about the parallel shoulder and elbow axes).

Outputs in OUT: ``<scenario>/joint_angle.mot`` (``radius_carpus`` [deg], time from the scenario's first truth
sample), ``<scenario>/arm.osim`` (the calibrated model), ``<scenario>/joint_angle.png``; ``scenarios.csv``,
``table.md`` / ``table.csv`` (RMSE by shape and speed, the layout of the thesis's Tables 3.7-3.9),
``rmse.png``, ``openaxes.json``, ``summary.txt``.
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

from imukin.calibration.functional import functional_axes
from imukin.calibration.hinge import hinge_heading, two_vector_rotation
from imukin.errors import ImukinError, InputError
from imukin.fusion import fuse
from imukin.ik import OrientationIK
from imukin.io.files import atomic_write_text, check_outputs, output_group, read_text
from imukin.io.storage import write_mot
from imukin.io.table import MotionTable
from imukin.model import load_osim
from imukin.rotation import matrix_to_body_fixed_xyz, matrix_to_quat, quat_conj, quat_mul, quat_to_matrix
from imukin.simulate.osim_xml import body, coordinate, fmt_vec, offset_frame, transform_axis
from imukin.validate import compare

__all__ = ["OpenAxesSettings", "Scenario", "SyncQuality", "ScenarioResult", "arm_osim", "truth_angle",
           "load_scenario", "find_scenarios", "sync_quality", "error_stats", "run_scenario", "run_openaxes",
           "LINKS", "COORD"]

LINKS = ("radius", "carpus")
COORD = "radius_carpus"
HINGE_AXIS_LINK = np.array([1.0, 0.0, 0.0])   # the radius-carpus hinge in the links' frames (UR5 wrist 1)
_TRUTH_COLS = ("TIME", "QUATERNION_0", "QUATERNION_1", "QUATERNION_2", "QUATERNION_3")
_IMU_COLS = ("acc_x", "acc_y", "acc_z", "gyr_x", "gyr_y", "gyr_z")


@dataclass(frozen=True)
class OpenAxesSettings:
    """One set of settings for every scenario (docs/validation.md, "OpenAXES robot arm").

    fusion: :func:`imukin.fusion.fuse` method, 6D, with ``fusion_params`` (its parameters by name);
    axis_min_rate_rad_s: samples used for the hinge axis;
    axis_hint: the radius IMU's sensor-frame direction the hinge axis runs along (its global sign, see the
    module docstring; the carpus IMU's relative sign is from the data); heading_window_s: averaging window of the relative heading; skip_s: start of the scored
    span [s]; sync: min_speed_r (Pearson r of |gyro| against the truth's angular speed, per IMU), pad_min_s
    (identical consecutive rows counted as padding from this length), moving_rad_s (truth moving above this),
    max_padded_moving_s (padding allowed while the robot moves), max_lag_s (lag of |gyro| against the truth);
    max_axis_residual_rad_s: RMS of the hinge-axis residual above which the two IMUs are taken not to move about
    one hinge (the scenario is then not scored: its calibration would be meaningless).
    """

    fusion: str = "imukin-offline"
    fusion_params: dict = field(default_factory=dict)
    axis_min_rate_rad_s: float = 0.05
    axis_hint: tuple = (0.0, 0.0, -1.0)
    heading_window_s: float = 4.0
    skip_s: float = 5.0
    min_speed_r: float = 0.9
    pad_min_s: float = 0.1
    moving_rad_s: float = 0.05
    max_padded_moving_s: float = 0.5
    max_lag_s: float = 0.04
    max_axis_residual_rad_s: float = 0.05


@dataclass
class Scenario:
    """One scenario's data: time_s (N,) from the first truth sample; truth (link -> (N, 4) link-to-base
    quaternions); acc / gyr (link -> (N, 3), sensor frame, m/s^2 and rad/s)."""

    name: str
    time_s: np.ndarray
    truth: dict
    acc: dict
    gyr: dict
    files: dict = field(default_factory=dict)

    @property
    def rate_hz(self) -> float:
        return 1.0 / float(np.median(np.diff(self.time_s)))

    @property
    def shape_speed(self) -> tuple[str, float | None]:
        return shape_speed(self.name)


@dataclass
class SyncQuality:
    """Whether the IMU and truth clocks agree: usable, the reason, and per IMU the Pearson r of |gyro|
    against the truth's angular speed, the lag [s] maximising it, padded samples [s] (all / while moving)."""

    usable: bool
    reason: str
    speed_r: dict
    lag_s: dict
    padded_s: dict
    padded_moving_s: dict

    def figures(self) -> dict:
        return {"speed_r": self.speed_r, "lag_s": self.lag_s, "padded_s": self.padded_s,
                "padded_moving_s": self.padded_moving_s}


@dataclass
class ScenarioResult:
    """Outcome of one scenario: usable / reason; when scored, the statistics [deg] after ``skip_s``, the series
    (time_s, estimate_deg, truth_deg), the calibration figures and the model text."""

    name: str
    usable: bool
    reason: str
    sync: SyncQuality | None = None
    stats: dict | None = None
    time_s: np.ndarray | None = None
    estimate_deg: np.ndarray | None = None
    truth_deg: np.ndarray | None = None
    calibration: dict | None = None
    model_text: str | None = None

    def to_json(self) -> dict:
        shape, speed = shape_speed(self.name)
        d = {"usable": self.usable, "reason": self.reason, "shape": shape, "speed": speed}
        if self.sync is not None:
            d["sync"] = self.sync.figures()
        if self.stats is not None:
            d.update(self.stats)
        if self.calibration is not None:
            d["calibration"] = self.calibration
        return d


def shape_speed(name: str) -> tuple[str, float | None]:
    """``circle-150`` -> ("circle", 150.0); a name without a numeric ``-<speed>`` tail -> (name, None)."""
    head, _, tail = name.rpartition("-")
    try:
        return (head, float(tail)) if head else (name, None)
    except ValueError:
        return name, None


# ------------------------------------------------------------------------------------------------ files
def _read_csv(path: Path, want: tuple[str, ...], what: str) -> np.ndarray:
    """Columns ``want`` of a comma-separated file with a header line, as floats (N, len(want)); an empty or
    non-numeric cell is an InputError naming the file and line (NaN cells are kept: checked by the caller)."""
    lines = read_text(path).splitlines()
    if not lines:
        raise InputError(f"empty {what} file", path=path)
    head = [c.strip() for c in lines[0].split(",")]
    miss = [c for c in want if c not in head]
    if miss:
        raise InputError(f"{what} file has no column(s) {', '.join(miss)} (has: {', '.join(h for h in head if h)})",
                         path=path, line=1)
    cols = [head.index(c) for c in want]
    out = []
    for k, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        cells = line.split(",")
        if len(cells) < len(head):
            raise InputError(f"{len(cells)} cells, the header has {len(head)}", path=path, line=k)
        try:
            out.append([float(cells[c]) for c in cols])
        except ValueError:
            raise InputError("a cell is not a number", path=path, line=k) from None
    if not out:
        raise InputError(f"{what} file has a header and no rows", path=path)
    return np.array(out, dtype=float)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, length) of the runs of True in ``mask``."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.diff(m.astype(np.int8))
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return [(int(s), int(e - s)) for s, e in zip(starts, ends)]


def find_scenarios(root: str | Path) -> list[str]:
    """Scenario names in a folder laid out like the dataset: ``synced_imu/<s>/`` and ``groundtruth/robot-<s>/``
    (the union of both, sorted by shape then speed; a scenario present in only one is kept so it is reported)."""
    root = Path(root)
    if not root.is_dir():
        raise InputError("not a folder", path=root, hint="give the OpenAXES folder (groundtruth/, synced_imu/)")
    imu = {p.name for p in (root / "synced_imu").glob("*") if p.is_dir()}
    gt = {p.name[len("robot-"):] for p in (root / "groundtruth").glob("robot-*") if p.is_dir()}
    names = imu | gt
    if not names:
        raise InputError("no scenario found (expected groundtruth/robot-<scenario>/ and synced_imu/<scenario>/)",
                         path=root)
    return sorted(names, key=lambda n: (shape_speed(n)[0], shape_speed(n)[1] or 0.0, n))


def load_scenario(root: str | Path, name: str) -> Scenario:
    """Read one scenario (radius and carpus). One InputError for a missing file, a row-count mismatch, NaN in
    the truth, a non-uniform or non-increasing truth clock."""
    root = Path(root)
    files = {}
    for link in LINKS:
        files[f"truth_{link}"] = root / "groundtruth" / f"robot-{name}" / f"{link}.csv"
        files[f"imu_{link}"] = root / "synced_imu" / name / f"{link}_adx.csv"
    missing = [p for p in files.values() if not p.is_file()]
    if missing:
        raise InputError(f"scenario {name}: file missing: " + ", ".join(str(p) for p in missing),
                         hint="each scenario needs groundtruth/robot-<s>/{radius,carpus}.csv and "
                              "synced_imu/<s>/{radius,carpus}_adx.csv")
    truth, acc, gyr = {}, {}, {}
    t_us = None
    for link in LINKS:
        p = files[f"truth_{link}"]
        a = _read_csv(p, _TRUTH_COLS, "truth")
        bad = ~np.all(np.isfinite(a), axis=1)
        if bad.any():
            r = _runs(bad)
            s, n = r[0]
            raise InputError(f"scenario {name}: truth has NaN in {int(bad.sum())} row(s) ({len(r)} run(s), the first "
                             f"{n} row(s) from line {s + 2}); the encoder record has gaps, scenario not scored",
                             path=p)
        if t_us is None:
            t_us = a[:, 0]
        elif a.shape[0] != t_us.size or np.any(a[:, 0] != t_us):
            raise InputError(f"scenario {name}: {link} truth has {a.shape[0]} rows / other timestamps than the "
                             f"{LINKS[0]} truth ({t_us.size} rows)", path=p)
        q = a[:, 1:]
        norm = np.linalg.norm(q, axis=1)
        if np.any(np.abs(norm - 1.0) > 1e-3):
            k = int(np.argmax(np.abs(norm - 1.0)))
            raise InputError(f"scenario {name}: truth quaternion of norm {norm[k]:.4g} (not a unit quaternion)",
                             path=p, line=k + 2)
        truth[link] = q / norm[:, None]
    for link in LINKS:
        p = files[f"imu_{link}"]
        a = _read_csv(p, _IMU_COLS, "IMU")
        if a.shape[0] != t_us.size:
            raise InputError(f"scenario {name}: {a.shape[0]} IMU rows but {t_us.size} truth rows; the IMU must be "
                             "resampled onto the truth's timestamps (synced_imu), scenario not scored", path=p)
        bad = ~np.all(np.isfinite(a), axis=1)
        if bad.any():
            raise InputError(f"scenario {name}: IMU has NaN/inf in {int(bad.sum())} row(s), the first at line "
                             f"{int(np.argmax(bad)) + 2}", path=p)
        acc[link], gyr[link] = a[:, :3], a[:, 3:]
    if t_us.size < 10:
        raise InputError(f"scenario {name}: only {t_us.size} rows", path=files["truth_radius"])
    dt = np.diff(t_us)
    if np.any(dt <= 0) or np.max(np.abs(dt - np.median(dt))) > 0.01 * np.median(dt):
        raise InputError(f"scenario {name}: truth TIME is not uniformly increasing (steps {dt.min():g} .. "
                         f"{dt.max():g} us)", path=files["truth_radius"])
    return Scenario(name, (t_us - t_us[0]) * 1e-6, truth, acc, gyr, {k: str(v) for k, v in files.items()})


# ------------------------------------------------------------------------------------------------ truth
def _rel_quat(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """q1^-1 q2 (N, 4): link 2 in link 1."""
    return quat_mul(quat_conj(q1), q2)


def _twist(q: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Signed rotation angle [rad] (N,) of quaternions ``q`` about ``axis`` (swing-twist), in (-pi, pi]."""
    a = 2.0 * np.arctan2(q[:, 1:] @ axis, q[:, 0])
    return (a + np.pi) % (2 * np.pi) - np.pi


def truth_angle(q_radius: np.ndarray, q_carpus: np.ndarray) -> np.ndarray:
    """The truth's hinge angle [rad] (N,): rotation of the carpus relative to the radius about the hinge axis
    (+x of the radius link), 0 where the two orientations coincide."""
    return _twist(_rel_quat(q_radius, q_carpus), HINGE_AXIS_LINK)


def _angular_speed(q: np.ndarray, rate_hz: float) -> np.ndarray:
    """|omega| [rad/s] (N,) from orientations (N, 4): central differences (centred on each sample, so a lag
    against the gyroscope is not biased by half a sample); the end samples repeat their neighbours."""
    d = quat_mul(quat_conj(q[:-2]), q[2:])
    w = np.arctan2(np.linalg.norm(d[:, 1:], axis=1), np.abs(d[:, 0])) * rate_hz   # 2 * half-angle / (2 dt)
    return np.concatenate([w[:1], w, w[-1:]])


def _lag_s(ref: np.ndarray, sig: np.ndarray, rate_hz: float, max_s: float = 0.5) -> float:
    """Lag [s] of ``sig`` behind ``ref`` (> 0: ``sig`` late) maximising their correlation within +-max_s, to a
    fraction of a sample (parabola through the peak); NaN when the recording is too short."""
    m = int(max_s * rate_hz)
    n = ref.size
    if n <= 4 * m:
        return float("nan")
    core = ref[m:n - m]
    cs = np.array([np.corrcoef(core, sig[m + k:n - m + k])[0, 1] for k in range(-m, m + 1)])
    i = int(np.nanargmax(cs))
    off = 0.0
    if 0 < i < cs.size - 1:
        y0, y1, y2 = cs[i - 1:i + 2]
        den = y0 - 2 * y1 + y2
        off = 0.5 * (y0 - y2) / den if den < 0 else 0.0
    return float((i - m + off) / rate_hz)


# ------------------------------------------------------------------------------------------------ sync
def sync_quality(sc: Scenario, settings: OpenAxesSettings | None = None) -> SyncQuality:
    """Do the IMU and truth clocks agree? Per IMU: Pearson r of |gyro| against the truth link's angular speed
    (>= ``min_speed_r``), its lag within +-0.5 s (|lag| <= ``max_lag_s``), and padding: runs of identical
    consecutive rows at least ``pad_min_s`` long, unusable when they cover more than ``max_padded_moving_s``
    while the truth moves faster than ``moving_rad_s`` (padding at rest, e.g. after the movement, is harmless)."""
    st = settings or OpenAxesSettings()
    rate = sc.rate_hz
    r, lag, pad, padm, why = {}, {}, {}, {}, []
    for link in LINKS:
        w_t = _angular_speed(sc.truth[link], rate)
        w_i = np.linalg.norm(sc.gyr[link], axis=1)
        rows = np.concatenate([sc.acc[link], sc.gyr[link]], axis=1)
        same = np.concatenate([[False], np.all(rows[1:] == rows[:-1], axis=1)])
        # a padded run: the repeated rows plus the row they copy
        padded = np.zeros(same.size, bool)
        for s, n in _runs(same):
            if n + 1 >= st.pad_min_s * rate:
                padded[max(s - 1, 0):s + n] = True
        pad[link] = float(padded.sum() / rate)
        padm[link] = float(np.sum(padded & (w_t > st.moving_rad_s)) / rate)
        if np.std(w_i) == 0 or np.std(w_t) == 0:
            r[link], lag[link] = float("nan"), float("nan")
        else:
            r[link] = float(np.corrcoef(w_i, w_t)[0, 1])
            lag[link] = _lag_s(w_t, w_i, rate)
        if not (r[link] >= st.min_speed_r):
            why.append(f"{link} IMU: |gyro| against the truth's angular speed r = {r[link]:.3f} "
                       f"(< {st.min_speed_r:g})")
        if padm[link] > st.max_padded_moving_s:
            why.append(f"{link} IMU: {padm[link]:.2f} s padded (repeated rows) while the robot moves "
                       f"(> {st.max_padded_moving_s:g} s; {pad[link]:.2f} s padded in all)")
        if math.isfinite(lag[link]) and abs(lag[link]) > st.max_lag_s:
            why.append(f"{link} IMU: lags the truth by {lag[link] * 1e3:+.0f} ms (> {st.max_lag_s * 1e3:.0f} ms)")
    usable = not why
    reason = "; ".join(why) if why else (
        "clocks agree: r = " + ", ".join(f"{k} {v:.3f}" for k, v in r.items())
        + "; lag " + ", ".join(f"{k} {v * 1e3:+.1f} ms" for k, v in lag.items())
        + "; padded " + ", ".join(f"{k} {v:.2f} s" for k, v in pad.items()) + ", none while the robot moves")
    return SyncQuality(usable, reason, r, lag, pad, padm)


# ------------------------------------------------------------------------------------------------ model
def arm_osim(frames: dict | None = None, name: str = "imukin_openaxes_arm") -> str:
    """OpenSim 4 model text of the two instrumented links: ground -> radius (CustomJoint, body-fixed X-Y-Z
    rotations ``radius_rot_x/y/z``, no translation: the ground is the robot's base frame) -> carpus (PinJoint
    ``radius_carpus`` about the radius link's x axis, the UR5's wrist-1 joint; 0 where the two link frames
    coincide). ``frames``: {link: R_link_sensor (3, 3)} written as ``<link>_imu`` frames. Orientation only:
    the link lengths play no part and are left at 0."""
    frames = frames or {}
    X, Y, Z = np.eye(3)
    bodies = "".join(body(b, 1.0, (0, 0, 0), (0.01, 0.01, 0.01),
                          None if b not in frames else ((0, 0, 0), matrix_to_body_fixed_xyz(np.asarray(frames[b]))))
                     for b in LINKS)
    ind = "\t\t\t\t"
    big = (-2 * np.pi, 2 * np.pi)
    root = (f'{ind}<CustomJoint name="ground_radius">\n'
            f"{ind}\t<socket_parent_frame>ground_offset</socket_parent_frame>\n"
            f"{ind}\t<socket_child_frame>radius_offset</socket_child_frame>\n"
            f"{ind}\t<coordinates>\n"
            + "".join(coordinate(f"radius_rot_{a}", "rotational", big, False, 0.0, ind + "\t\t") for a in "xyz")
            + f"{ind}\t</coordinates>\n{ind}\t<frames>\n"
            + offset_frame("ground_offset", "/ground", (0, 0, 0), (0, 0, 0), ind + "\t\t")
            + offset_frame("radius_offset", "/bodyset/radius", (0, 0, 0), (0, 0, 0), ind + "\t\t")
            + f"{ind}\t</frames>\n{ind}\t<SpatialTransform>\n"
            + "".join(transform_axis(f"rotation{k + 1}", f"radius_rot_{a}", ax, ind + "\t\t")
                      for k, (a, ax) in enumerate(zip("xyz", (X, Y, Z))))
            + "".join(transform_axis(f"translation{k + 1}", None, ax, ind + "\t\t") for k, ax in enumerate((X, Y, Z)))
            + f"{ind}\t</SpatialTransform>\n{ind}</CustomJoint>\n")
    # a PinJoint turns about the z axis of its frames: both frames turned by +90 deg about y put it on link x
    o = (0.0, np.pi / 2, 0.0)
    pin = (f'{ind}<PinJoint name="{COORD}">\n'
           f"{ind}\t<socket_parent_frame>radius_wrist</socket_parent_frame>\n"
           f"{ind}\t<socket_child_frame>carpus_wrist</socket_child_frame>\n"
           f"{ind}\t<coordinates>\n" + coordinate(COORD, "rotational", (-np.pi, np.pi), False, 0.0, ind + "\t\t")
           + f"{ind}\t</coordinates>\n{ind}\t<frames>\n"
           + offset_frame("radius_wrist", "/bodyset/radius", (0, 0, 0), o, ind + "\t\t")
           + offset_frame("carpus_wrist", "/bodyset/carpus", (0, 0, 0), o, ind + "\t\t")
           + f"{ind}\t</frames>\n{ind}</PinJoint>\n")
    credits = ("imukin model of the OpenAXES UR5 arm's radius and carpus links (Webering et al. 2023, "
               "doi:10.25835/psqqs9w0): the radius free to rotate in the robot's base frame, the carpus on the "
               "wrist-1 hinge about the radius link's x axis. Written by imukin.apps.openaxes.arm_osim.")
    return ("<?xml version=\"1.0\" encoding=\"UTF-8\" ?>\n"
            "<!-- Written by imukin.apps.openaxes.arm_osim (orientation-only model; see its docstring). -->\n"
            '<OpenSimDocument Version="40000">\n'
            f'\t<Model name="{name}">\n'
            '\t\t<Ground name="ground">\n\t\t\t<attached_geometry />\n\t\t</Ground>\n'
            f"\t\t<gravity>{fmt_vec((0, 0, -9.80665))}</gravity>\n"
            f"\t\t<credits>{credits}</credits>\n"
            "\t\t<length_units>meters</length_units>\n\t\t<force_units>N</force_units>\n"
            '\t\t<BodySet name="bodyset">\n\t\t\t<objects>\n' + bodies + "\t\t\t</objects>\n\t\t</BodySet>\n"
            '\t\t<JointSet name="jointset">\n\t\t\t<objects>\n' + root + pin + "\t\t\t</objects>\n\t\t</JointSet>\n"
            "\t</Model>\n</OpenSimDocument>\n")


def _load_model_text(text: str):
    with tempfile.TemporaryDirectory(prefix="imukin-openaxes-") as d:
        p = Path(d) / "arm.osim"
        p.write_text(text, encoding="utf-8")
        return load_osim(p)


# ------------------------------------------------------------------------------------------------ stats
def error_stats(estimate_deg: np.ndarray, truth_deg: np.ndarray, time_s: np.ndarray, skip_s: float) -> dict:
    """RMSE, bias (mean of estimate - truth), max |error| [deg], Pearson r, R² and the Bland-Altman limits of
    agreement over ``time_s >= skip_s``, by :func:`imukin.validate.compare` (same clock: no lag, no offset
    removed); n_scored: frames compared."""
    k = time_s >= skip_s
    if np.count_nonzero(k) < 2:
        raise InputError(f"nothing to score after {skip_s:g} s")
    est = MotionTable(time_s[k], [COORD], estimate_deg[k, None], in_degrees=True, name="imukin")
    ref = MotionTable(time_s[k], [COORD], truth_deg[k, None], in_degrees=True, name="encoders")
    c = compare(est, ref, sync="none", offset="none").stats(COORD)
    return {"rmse_deg": float(c.rmse), "bias_deg": float(c.bias), "max_deg": float(c.max_abs),
            "time_of_max_s": float(c.time_of_max_s), "pearson_r": float(c.pearson_r), "r2": float(c.r2),
            "loa_deg": [float(c.loa_low), float(c.loa_high)], "n_scored": int(c.n_frames)}


# ------------------------------------------------------------------------------------------------ pipeline
def _rz(delta: np.ndarray) -> np.ndarray:
    c, s = np.cos(delta), np.sin(delta)
    R = np.zeros(delta.shape + (3, 3))
    R[..., 0, 0], R[..., 0, 1], R[..., 1, 0], R[..., 1, 1], R[..., 2, 2] = c, -s, s, c, 1.0
    return R


def run_scenario(sc: Scenario, settings: OpenAxesSettings | None = None, sync: SyncQuality | None = None
                 ) -> ScenarioResult:
    """imukin's pipeline on one loaded scenario (module docstring); an unusable sync gives an unscored result."""
    st = settings or OpenAxesSettings()
    sync = sync or sync_quality(sc, st)
    if not sync.usable:
        return ScenarioResult(sc.name, False, sync.reason, sync=sync)
    rate = sc.rate_hz
    R, gyr = {}, {}
    for link in LINKS:
        fr = fuse(sc.gyr[link], sc.acc[link], rate_hz=rate, method=st.fusion, **st.fusion_params)
        R[link] = quat_to_matrix(fr.quat)
        gyr[link] = sc.gyr[link] - (fr.bias if fr.bias is not None else 0.0)
    # the relative sign of the two axes comes from the data (functional_axes); only the global one, which 6D
    # data cannot give (module docstring), from the radius IMU's hint
    try:
        fa = functional_axes(gyr1_rad_s=gyr["radius"], gyr2_rad_s=gyr["carpus"], rate_hz=rate, joint=COORD,
                             min_rate_rad_s=st.axis_min_rate_rad_s, hint1=np.asarray(st.axis_hint, float))
    except InputError as exc:
        return ScenarioResult(sc.name, False, f"hinge axis not determined: {exc}; not scored", sync=sync)
    if fa.residual > st.max_axis_residual_rad_s:
        return ScenarioResult(sc.name, False, f"the two IMUs do not turn about one hinge: joint-axis residual "
                              f"{fa.residual:.3f} rad/s RMS (> {st.max_axis_residual_rad_s:g}); not scored",
                              sync=sync, calibration={"axis_residual_rad_s": fa.residual})
    delta = hinge_heading(matrix_to_quat(R["radius"]), matrix_to_quat(R["carpus"]), fa.axis1, fa.axis2, rate_hz=rate,
                          window_s=st.heading_window_s)
    R["carpus"] = _rz(delta) @ R["carpus"]           # carpus IMU in the radius IMU's earth frame
    # mountings: hinge axis exactly, gravity at the start pose as well as it allows
    up = np.array([0.0, 0.0, 1.0])
    M, R0 = {}, {}
    for link, j in (("radius", fa.axis1), ("carpus", fa.axis2)):
        R_base_link0 = quat_to_matrix(sc.truth[link][0])
        M[link] = two_vector_rotation(j, R[link][0].T @ up, HINGE_AXIS_LINK, R_base_link0.T @ up)
        R0[link] = R_base_link0
    R_ground_earth = R0["radius"] @ M["radius"] @ R["radius"][0].T
    tilt = float(np.degrees(np.arccos(np.clip((R_ground_earth @ up)[2], -1, 1))))
    text = arm_osim(M)
    model = _load_model_text(text)
    names = [f"{link}_imu" for link in LINKS]
    q = np.stack([matrix_to_quat(R_ground_earth @ R[link]) for link in LINKS], axis=1)
    ik = OrientationIK(model, names).solve(sc.time_s, q)
    est = np.degrees(ik.q[:, ik.coordinate_names.index(COORD)])
    tru = np.degrees(truth_angle(sc.truth["radius"], sc.truth["carpus"]))
    stats = error_stats(est, tru, sc.time_s, st.skip_s)
    calib = {"j_radius_sensor": fa.axis1.tolist(), "j_carpus_sensor": fa.axis2.tolist(),
             "axis_residual_rad_s": fa.residual, "axis_samples": fa.n_used,
             "heading_offset_deg": {"start": float(np.degrees(delta[0])), "end": float(np.degrees(delta[-1])),
                                    "range": float(np.degrees(np.ptp(np.unwrap(delta))))},
             "ground_tilt_deg": tilt, "fusion": st.fusion,
             "ik_max_error_deg": float(np.degrees(np.nanmax(ik.errors_rad)))}
    return ScenarioResult(sc.name, True, sync.reason, sync=sync, stats=stats, time_s=sc.time_s, estimate_deg=est,
                          truth_deg=tru, calibration=calib, model_text=text)


# ------------------------------------------------------------------------------------------------ report
def _table(results: list[ScenarioResult], key: str = "rmse_deg") -> tuple[list[str], list, list[list]]:
    shapes = sorted({shape_speed(r.name)[0] for r in results})
    speeds = sorted({shape_speed(r.name)[1] for r in results if shape_speed(r.name)[1] is not None})
    rows = []
    for s in shapes:
        row = []
        for v in speeds:
            hit = [r for r in results if shape_speed(r.name) == (s, v)]
            row.append(None if not hit else (hit[0].stats[key] if hit[0].stats else "unusable"))
        rows.append(row)
    return shapes, speeds, rows


def _finite(x):
    """JSON-safe copy: NaN/inf -> None (strict JSON has no NaN), numpy scalars -> float."""
    if isinstance(x, dict):
        return {k: _finite(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite(v) for v in x]
    if isinstance(x, (float, np.floating)):
        return float(x) if math.isfinite(x) else None
    return x


def _cell(x) -> str:
    return "" if x is None else (x if isinstance(x, str) else f"{x:.2f}")


def run_openaxes(root: str | Path, output: str | Path, settings: OpenAxesSettings | None = None, *,
                 as_json: bool = False, overwrite: bool = False, plots: bool = True, progress=None) -> list[str]:
    """Run every scenario under ``root`` and write the outputs into ``output`` (module docstring). A scenario
    that cannot be read or whose clocks disagree is reported (a warning line each) and not scored; an
    InputError when no scenario is usable. Returns the report lines (one JSON text when ``as_json``)."""
    st = settings or OpenAxesSettings()
    t0 = time.perf_counter()
    root, out = Path(root), Path(output)
    names = find_scenarios(root)
    results: list[ScenarioResult] = []
    problems: list[str] = []
    loaded = []
    for n in names:
        try:
            sc = load_scenario(root, n)
        except InputError as e:
            problems.append(str(e))
            warnings.warn(str(e), stacklevel=2)
            results.append(ScenarioResult(n, False, str(e)))
            continue
        sy = sync_quality(sc, st)
        if not sy.usable:
            warnings.warn(f"scenario {n}: unusable, not scored: {sy.reason}", stacklevel=2)
            results.append(ScenarioResult(n, False, sy.reason, sync=sy))
            continue
        loaded.append((sc, sy))
    if not loaded:
        raise InputError(f"no usable scenario among {len(names)} ({', '.join(names)}; the reasons are in the "
                         "warning lines above)", path=root)
    files = [out / sc.name / f for sc, _ in loaded for f in ("joint_angle.mot", "arm.osim")]
    if plots:
        files += [out / sc.name / "joint_angle.png" for sc, _ in loaded] + [out / "rmse.png"]
    files += [out / f for f in ("scenarios.csv", "table.md", "table.csv", "openaxes.json", "summary.txt")]
    check_outputs(files, overwrite=overwrite)
    for k, (sc, sy) in enumerate(loaded):
        try:
            res = run_scenario(sc, st, sy)
            if not res.usable:
                warnings.warn(f"scenario {sc.name}: unusable: {res.reason}", stacklevel=2)
            results.append(res)
        except ImukinError as e:
            msg = f"scenario {sc.name}: {e}"
            problems.append(msg)
            warnings.warn(msg, stacklevel=2)
            results.append(ScenarioResult(sc.name, False, msg, sync=sy))
        if progress:
            progress(k + 1, len(loaded))
    results.sort(key=lambda r: names.index(r.name))
    scored = [r for r in results if r.stats]
    if not scored:
        raise InputError(f"no scenario could be scored ({'; '.join(problems)})", path=root)
    rm = [r.stats["rmse_deg"] for r in scored]
    summary = {"n_scenarios": len(results), "n_usable": len(scored), "mean_rmse_deg": float(np.mean(rm)),
               "max_rmse_deg": float(np.max(rm)), "unusable": [r.name for r in results if not r.usable]}
    result = {"settings": asdict(st), "root": str(root), "summary": summary,
              "scenarios": {r.name: r.to_json() for r in results}, "problems": problems}
    lines = [f"imukin bench openaxes: {len(results)} scenario(s) in {root}; fusion {st.fusion} (6D), hinge axis from "
             f"the gyroscopes, mountings from the start pose; scored after {st.skip_s:g} s", "",
             f"{'scenario':<16s} {'usable':<7s} {'RMSE':>7s} {'bias':>7s} {'max':>7s}  [deg]"]
    for r in results:
        if r.stats:
            s = r.stats
            lines.append(f"{r.name:<16s} {'yes':<7s} {s['rmse_deg']:7.3f} {s['bias_deg']:+7.3f} {s['max_deg']:7.3f}")
        else:
            lines.append(f"{r.name:<16s} {'no':<7s} {'':>7s} {'':>7s} {'':>7s}  {r.reason}")
    lines.append(f"mean RMSE over {len(scored)} usable scenario(s): {summary['mean_rmse_deg']:.3f} deg, "
                 f"worst {summary['max_rmse_deg']:.3f} deg")
    shapes, speeds, rows = _table(results)
    md = ["| shape \\ speed | " + " | ".join(f"{v:g}" for v in speeds) + " |",
          "|---|" + "---|" * len(speeds)]
    md += [f"| {s} | " + " | ".join(_cell(x) for x in row) + " |" for s, row in zip(shapes, rows)]
    csv = ["shape," + ",".join(f"{v:g}" for v in speeds)] + [s + "," + ",".join(_cell(x) for x in row)
                                                          for s, row in zip(shapes, rows)]
    head = ("scenario,shape,speed,usable,rmse_deg,bias_deg,max_deg,n_scored,speed_r_radius,speed_r_carpus,"
            "lag_s_radius,lag_s_carpus,padded_s_radius,padded_s_carpus,reason")
    sc_rows = [head]
    for r in results:
        sh, sp = shape_speed(r.name)
        s = r.stats or {}
        y = r.sync.figures() if r.sync else {}

        def g(d, k):
            v = y.get(d, {}).get(k)
            return "" if v is None else f"{v:.4g}"
        sc_rows.append(",".join([r.name, sh, "" if sp is None else f"{sp:g}", str(r.usable).lower()]
                                + [f"{s[k]:.4f}" if k in s else "" for k in ("rmse_deg", "bias_deg", "max_deg")]
                                + [str(s.get("n_scored", ""))]
                                + [g(d, k) for d in ("speed_r", "lag_s", "padded_s") for k in LINKS]
                                + ['"' + r.reason.replace('"', "'") + '"']))
    result["seconds"] = time.perf_counter() - t0
    lines += ["", "RMSE [deg] by shape and speed (the layout of the thesis's Tables 3.7-3.9):"] + md
    lines += ["", f"outputs -> {out} (<scenario>/joint_angle.mot, arm.osim" + (", joint_angle.png; rmse.png" if plots
                                                                             else "") + "; table.md, openaxes.json)"]
    with output_group():
        for r in scored:
            d = out / r.name
            d.mkdir(parents=True, exist_ok=True)
            tab = MotionTable(r.time_s, [COORD], r.estimate_deg[:, None], in_degrees=True, name="joint_angle")
            write_mot(tab, d / "joint_angle.mot", overwrite=overwrite)
            atomic_write_text(d / "arm.osim", r.model_text, overwrite=overwrite)
            if plots:
                from imukin.apps.openaxes_plots import plot_scenario
                plot_scenario(r.time_s, r.truth_deg, r.estimate_deg, st.skip_s, d / "joint_angle.png",
                              f"OpenAXES {r.name}: RMSE {r.stats['rmse_deg']:.2f} deg after {st.skip_s:g} s")
        out.mkdir(parents=True, exist_ok=True)
        if plots:
            from imukin.apps.openaxes_plots import plot_table
            plot_table(shapes, speeds, rows, out / "rmse.png", "OpenAXES radius-carpus hinge, imukin "
                       f"({st.fusion}, 6D): RMSE after {st.skip_s:g} s")
        atomic_write_text(out / "scenarios.csv", "\n".join(sc_rows) + "\n", overwrite=overwrite)
        atomic_write_text(out / "table.md", "\n".join(md) + "\n", overwrite=overwrite)
        atomic_write_text(out / "table.csv", "\n".join(csv) + "\n", overwrite=overwrite)
        atomic_write_text(out / "openaxes.json", json.dumps(_finite(result), indent=2, default=float),
                          overwrite=overwrite)
        atomic_write_text(out / "summary.txt", "\n".join(lines) + "\n", overwrite=overwrite)
    if as_json:
        return [json.dumps(_finite(result), indent=2, default=float)]
    return lines
