"""Marker IK (imukin.ik.markers) against OpenSim 4.6's InverseKinematicsTool on gait2354 walk1, against
OpenSim's shipped result, and against scipy's least squares on synthetic data (NaN markers, coordinate tasks)."""

from __future__ import annotations

import shutil
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from imukin.errors import InputError
from imukin.ik.markers import CoordinateTask, MarkerIK, MarkerIKSettings
from imukin.io import read_mot
from imukin.io.markers import read_trc
from imukin.io.marker_setup import read_marker_ik_setup
from imukin.model import load_osim
from tests.conftest import SHARED, need

GAIT = SHARED / "gait2354"
SETUP = GAIT / "subject01_Setup_IK.xml"

# the acceptance figures (issue 11) and what is measured (docs/markers.md)
SHIPPED_RMS_DEG, SHIPPED_MAX_DEG = 0.05, 0.2     # vs subject01_walk1_ik.mot: 0.036 / 0.121 deg measured
COST_MARGIN = 1e-9                                 # cost <= OpenSim's + this on every frame
MARKER_ERR_M = 1e-5                                # 0.01 mm


def read_walk(path):
    """(time (N,) s, names, positions (N, M, 3) m) of a TRC, by imukin.io.read_trc."""
    tab = read_trc(path)
    return tab.time_s, tab.names, tab.positions_m


def _setup_tasks(setup_path, model):
    st = read_marker_ik_setup(setup_path)
    tasks = []
    for c in st.coordinate_tasks:
        if c.apply:
            tasks.append(CoordinateTask(c.name, c.weight, value=c.value if c.value_type == "manual_value" else None))
    return st, tasks


def _run_opensim(osim, tmp, setup_text, name):
    """OpenSim 4.6's InverseKinematicsTool on a setup (text) in ``tmp``; returns (q table, errors, locations)."""
    d = tmp / name
    d.mkdir()
    for f in ("subject01_simbody.osim", "subject01_walk1.trc"):
        shutil.copy(GAIT / f, d / f)
    # OpenSim 4.6 opens <model_file> relative to the working directory (the rest relative to the setup)
    (d / "setup.xml").write_text(setup_text.replace("<model_file>subject01_simbody.osim",
                                                    f"<model_file>{d / 'subject01_simbody.osim'}"))
    tool = osim.InverseKinematicsTool(str(d / "setup.xml"))
    tool.set_report_marker_locations(True)
    tool.setResultsDir(str(d / "res"))
    tool.setOutputMotionFileName(str(d / "out.mot"))
    (d / "res").mkdir()
    assert tool.run()
    return (read_mot(d / "out.mot"), read_mot(d / "res" / "subject01_ik_marker_errors.sto"),
            read_mot(d / "res" / "subject01_ik_model_marker_locations.sto"), d / "setup.xml")


@pytest.fixture(scope="module")
def gait():
    need(SETUP)
    model = load_osim(GAIT / "subject01_simbody.osim")
    t, names, P = read_walk(GAIT / "subject01_walk1.trc")
    return model, t, names, P


@pytest.fixture(scope="module")
def reference(opensim, tmp_path_factory):
    """OpenSim 4.6 on the setup as shipped (accuracy 1e-5) and with accuracy 1e-9 (run to its minimum)."""
    tmp = tmp_path_factory.mktemp("osim_ik")
    text = need(SETUP).read_text()
    default = _run_opensim(opensim, tmp, text, "default")
    tight = _run_opensim(opensim, tmp, text.replace("<accuracy>1e-005</accuracy>", "<accuracy>1e-9</accuracy>"),
                         "tight")
    return default, tight


def _q_of(model, table, rot):
    q = np.zeros((table.values.shape[0], len(model.coordinates)))
    for k, c in enumerate(model.coordinate_names):
        v = table.column(c)
        q[:, k] = np.radians(v) if rot[k] else v
    return q


def _diff_deg(a, b, rot):
    d = a - b
    d[:, rot] = np.degrees(d[:, rot])
    return d


def _solve_setup(model, t, names, P, setup_path=SETUP):
    st, tasks = _setup_tasks(setup_path, model)
    ik = MarkerIK(model, st.marker_weights, tasks, MarkerIKSettings(constraint_weight=st.constraint_weight))
    a = int(np.argmin(np.abs(t - st.time_range[0])))
    b = int(np.argmin(np.abs(t - st.time_range[1])))
    sel = slice(a, b + 1)
    return ik, ik.solve(t[sel], P[sel], names), sel


def test_walk1_matches_opensims_shipped_result(gait):
    model, t, names, P = gait
    ik, res, sel = _solve_setup(model, t, names, P)
    ref = read_mot(need(GAIT / "subject01_walk1_ik.mot"))
    np.testing.assert_allclose(res.time_s, ref.time_s, atol=5e-4)  # its times are 1/60 s, the TRC's rounded
    d = _diff_deg(res.q, _q_of(model, ref, res.rotational), res.rotational)
    rms = np.sqrt(np.mean(d ** 2, axis=0))
    assert rms.max() < SHIPPED_RMS_DEG, model.coordinate_names[int(np.argmax(rms))]
    assert np.abs(d).max() < SHIPPED_MAX_DEG, model.coordinate_names[int(np.argmax(np.abs(d).max(axis=0)))]
    # and the cost is at or below the one of OpenSim's pose on every frame
    c_ref = ik.cost(_q_of(model, ref, res.rotational), P[sel], names)
    assert np.all(res.cost <= c_ref + COST_MARGIN)


def test_walk1_cost_and_errors_against_opensim_4_6(gait, reference):
    model, t, names, P = gait
    (q_def, e_def, _, _), (q_tight, e_tight, loc_tight, _) = reference
    ik, res, sel = _solve_setup(model, t, names, P)
    rot = res.rotational
    # OpenSim as shipped (accuracy 1e-5): our cost at or below its cost on every frame
    qd = _q_of(model, q_def, rot)
    c_def = ik.cost(qd, P[sel], names)
    assert np.all(res.cost <= c_def + COST_MARGIN), (res.cost - c_def).max()
    assert (c_def - res.cost).max() > 1e-10  # OpenSim stops short of the minimum on some frames
    # our error computation at OpenSim's pose gives OpenSim's reported total squared error (printed to 1e-8)
    obs = P[sel][:, [names.index(m) for m in res.marker_names]]
    tse = ((model.marker_positions(qd, res.marker_names) - obs) ** 2).sum(axis=2).sum(axis=1)
    np.testing.assert_allclose(tse, e_def.column("total_squared_error"), rtol=0, atol=1e-8)
    np.testing.assert_allclose(res.rms_m, e_def.column("marker_error_RMS"), rtol=0, atol=MARKER_ERR_M)
    d = _diff_deg(res.q, qd, rot)
    assert np.sqrt(np.mean(d ** 2, axis=0)).max() < SHIPPED_RMS_DEG and np.abs(d).max() < SHIPPED_MAX_DEG
    # OpenSim run to its minimum (accuracy 1e-9) is the same solution: angles, errors and marker locations
    d = _diff_deg(res.q, _q_of(model, q_tight, rot), rot)
    assert np.abs(d).max() < 1e-4
    for col, ours in (("total_squared_error", res.total_squared_error_m2), ("marker_error_RMS", res.rms_m),
                      ("marker_error_max", res.max_m)):
        np.testing.assert_allclose(ours, e_tight.column(col), rtol=0, atol=MARKER_ERR_M, err_msg=col)
    assert loc_tight.labels == res.locations_table().labels
    np.testing.assert_allclose(res.locations_table().values, loc_tight.values, rtol=0, atol=MARKER_ERR_M)
    assert np.all(res.cost <= ik.cost(_q_of(model, q_tight, rot), P[sel], names) + COST_MARGIN)


def test_coordinate_task_manual_value_and_strict_constraints_against_opensim(gait, opensim, tmp_path):
    """A soft manual-value task (0.2 rad, weight 5) and constraint_weight Infinity: OpenSim at accuracy 1e-9."""
    model, t, names, P = gait
    text = need(SETUP).read_text().replace("<accuracy>1e-005</accuracy>", "<accuracy>1e-9</accuracy>")
    text = text.replace("<constraint_weight>20</constraint_weight>", "<constraint_weight>Inf</constraint_weight>")
    root = ET.fromstring(text.split("?>", 1)[1])
    for task in root.iter("IKCoordinateTask"):
        if task.get("name") == "subtalar_angle_r":
            task.find("value_type").text = "manual_value"
            task.find("value").text = "0.2"
            task.find("weight").text = "5"
    text = '<?xml version="1.0" encoding="UTF-8" ?>\n' + ET.tostring(root, encoding="unicode")
    q_ref, e_ref, _, setup = _run_opensim(opensim, tmp_path, text, "task")
    st = read_marker_ik_setup(setup)
    assert st.constraint_weight == np.inf
    ik, res, sel = _solve_setup(model, t, names, P, setup)
    k = model.coord_index("subtalar_angle_r")
    assert 0.02 < np.abs(res.q[:, k]).max()  # the task pulls subtalar off its default: the case is not trivial
    d = _diff_deg(res.q, _q_of(model, q_ref, res.rotational), res.rotational)
    assert np.abs(d).max() < 1e-4, model.coordinate_names[int(np.argmax(np.abs(d).max(axis=0)))]
    np.testing.assert_allclose(res.rms_m, e_ref.column("marker_error_RMS"), rtol=0, atol=MARKER_ERR_M)


# ------------------------------------------------------------------ OpenSim's own solver (--solver opensim)
def _write_perturbed(folder, setup_text, dm):
    """The walk1 trial with every marker coordinate moved by ``dm`` [m], written beside a copy of the setup."""
    from imukin.io.markers import MarkerTable, write_trc
    folder.mkdir()
    shutil.copy(GAIT / "subject01_simbody.osim", folder / "subject01_simbody.osim")
    tab = read_trc(GAIT / "subject01_walk1.trc")
    write_trc(MarkerTable(tab.time_s, tab.names, tab.positions_m + dm, tab.rate_hz), folder / "subject01_walk1.trc",
              units="mm")
    (folder / "setup.xml").write_text(setup_text.replace("<model_file>subject01_simbody.osim",
                                                         f"<model_file>{folder / 'subject01_simbody.osim'}"))
    return folder / "setup.xml"


def _opensim_on(osim, setup):
    tool = osim.InverseKinematicsTool(str(setup))
    tool.setResultsDir(str(setup.parent / "res"))
    tool.setOutputMotionFileName(str(setup.parent / "out.mot"))
    (setup.parent / "res").mkdir()
    assert tool.run()
    return read_mot(setup.parent / "out.mot"), read_mot(setup.parent / "res" / "subject01_ik_marker_errors.sto")


@pytest.fixture(scope="module")
def opensim_band(opensim, tmp_path_factory):
    """How far OpenSim 4.6 at the shipped accuracy (1e-5) moves when every marker moves by 1e-12 m (1e-9 mm,
    round-off): (angles [deg/m], RMS column [m], max column [m]), the largest over frames. Its early stops are
    decided by round-off, so this is the closest any other implementation can be expected to come to it."""
    tmp = tmp_path_factory.mktemp("osim_band")
    text = need(SETUP).read_text()
    qa, ea = _opensim_on(opensim, _write_perturbed(tmp / "a", text, 0.0))
    qb, eb = _opensim_on(opensim, _write_perturbed(tmp / "b", text, 1e-12))
    return (np.abs(qa.values - qb.values).max(), np.abs(ea.column("marker_error_RMS") - eb.column("marker_error_RMS")).max(),
            np.abs(ea.column("marker_error_max") - eb.column("marker_error_max")).max())


def _replica_against(model, t, names, P, setup, q_ref, e_ref, tmp, band):
    """--solver opensim on ``setup`` against OpenSim's outputs on it: figures, and the asserts they share."""
    from imukin.workflow import run_marker_ik_setup
    out = run_marker_ik_setup(setup, results_dir=tmp, solver="opensim")
    res = out.result
    rot = res.rotational
    q_os = _q_of(model, q_ref, rot)
    d = np.abs(_diff_deg(res.q, q_os, rot)).max()
    rms = np.abs(res.rms_m - e_ref.column("marker_error_RMS")).max()
    mx = np.abs(res.max_m - e_ref.column("marker_error_max")).max()
    tse = np.abs(res.total_squared_error_m2 - e_ref.column("total_squared_error")).max()
    st, tasks = _setup_tasks(setup, model)
    ik = MarkerIK(model, st.marker_weights, tasks, MarkerIKSettings(constraint_weight=st.constraint_weight))
    sel = slice(int(np.argmin(np.abs(t - st.time_range[0]))), int(np.argmin(np.abs(t - st.time_range[1]))) + 1)
    exact = ik.solve(t[sel], P[sel], names)
    c_os = ik.cost(q_os, P[sel], names)
    print(f"--solver opensim vs OpenSim: angles {d:.3g} deg, total squared {tse:.2g} m^2, RMS {rms * 1e3:.4f} mm, "
          f"max {mx * 1e3:.4f} mm; OpenSim vs itself (markers +1e-12 m): angles {band[0]:.3g} deg, RMS "
          f"{band[1] * 1e3:.4f} mm, max {band[2] * 1e3:.4f} mm; cost above the minimum: ours mean "
          f"{(res.cost - exact.cost).mean():.3g}, OpenSim's {(c_os - exact.cost).mean():.3g}")
    # as close to OpenSim as OpenSim is to itself under a round-off change of its input
    assert d < 2 * band[0] and rms < 2 * band[1] and mx < 2 * band[2], (d, rms, mx, band)
    # the cost per frame: OpenSim's (both stop short of the minimum by the same amounts, on average)
    np.testing.assert_allclose(res.cost, c_os, rtol=1e-4, atol=0)
    assert np.all(res.cost >= exact.cost - 1e-12)
    gap_ours, gap_os = (res.cost - exact.cost).mean(), (c_os - exact.cost).mean()
    assert 0.5 < gap_ours / gap_os < 2, (gap_ours, gap_os)
    assert any("OpenSim solver: Simbody's L-BFGS at accuracy 1e-05" in line for line in out.lines), out.lines
    assert any("stopped short of the minimum on" in line for line in out.lines), out.lines
    return out


def test_opensim_solver_reproduces_opensim_as_shipped(gait, reference, opensim_band, tmp_path):
    """--solver opensim (Simbody's L-BFGS replica, the setup's accuracy 1e-5, assemble then track) against
    OpenSim 4.6 on the setup as shipped: angles, the three marker-error columns and the cost per frame."""
    model, t, names, P = gait
    (q_def, e_def, _, setup), _ = reference
    assert opensim_band[2] > 5e-5   # OpenSim's own round-off band on the max column: 0.104 mm measured
    out = _replica_against(model, t, names, P, setup, q_def, e_def, tmp_path / "ours", opensim_band)
    assert "imukin_solver=opensim" in out.mot_path.read_text()


def test_opensim_solver_with_a_manual_task_and_strict_constraints(gait, opensim, opensim_band, tmp_path):
    """A second setup: a soft manual-value task (subtalar_angle_r at 0.2 rad, weight 5) and constraint_weight
    Infinity, at the shipped accuracy, against OpenSim 4.6 on the same setup."""
    model, t, names, P = gait
    text = need(SETUP).read_text().replace("<constraint_weight>20</constraint_weight>",
                                           "<constraint_weight>Inf</constraint_weight>")
    root = ET.fromstring(text.split("?>", 1)[1])
    for task in root.iter("IKCoordinateTask"):
        if task.get("name") == "subtalar_angle_r":
            task.find("value_type").text = "manual_value"
            task.find("value").text = "0.2"
            task.find("weight").text = "5"
    text = '<?xml version="1.0" encoding="UTF-8" ?>\n' + ET.tostring(root, encoding="unicode")
    q_ref, e_ref, _, setup = _run_opensim(opensim, tmp_path, text, "task")
    _replica_against(model, t, names, P, setup, q_ref, e_ref, tmp_path / "ours", opensim_band)


# ------------------------------------------------------------------------------------------- synthetic
def _scipy_frame(model, ik, obs, valid, weights, tasks, q0):
    """Independent minimum of the same cost: scipy least squares on the numpy forward kinematics."""
    from scipy.optimize import least_squares
    names = list(weights)
    w = np.array([weights[m] for m in names])
    W = w[valid].sum()
    free = ik.free

    def res(x):
        q = q0.copy()
        q[free] = x
        q = model.complete(q[None])
        e = (model.marker_positions(q, names)[0] - obs)[valid] * np.sqrt(w[valid] / W)[:, None]
        r = [e.ravel()]
        for t in tasks:
            r.append([np.sqrt(t.weight) * (q[0, model.coord_index(t.name)] - (t.value or 0.0))])
        return np.concatenate(r)

    sol = least_squares(res, q0[free], xtol=1e-15, ftol=1e-15, gtol=1e-15, method="lm")
    q = q0.copy()
    q[free] = sol.x
    return q, 0.5 * np.sum(sol.fun ** 2)


@pytest.fixture(scope="module")
def synthetic(gait):
    """Markers of the model in a walking pose (OpenSim's walk1 result), 1 mm noise."""
    model, *_ = gait
    ref = read_mot(need(GAIT / "subject01_walk1_ik.mot"))
    rot = np.array([c.opensim_motion_type == "rotational" for c in model.coordinates])
    q = _q_of(model, ref, rot)[::6][:10]
    names = model.marker_names
    rng = np.random.default_rng(7)
    P = model.marker_positions(q, names) + rng.normal(0, 1e-3, (len(q), len(names), 3))
    return model, q, names, P


def test_nan_markers_leave_the_cost_never_count_as_zero(synthetic):
    """OpenSim issue #2058: a NaN marker is dropped from the frame's cost and its weight sum."""
    model, q_true, names, P = synthetic
    weights = {m: (10.0 if "ASIS" in m or "Heel" in m else 1.0) for m in names}
    ik = MarkerIK(model, weights)
    P = P.copy()
    P[2, names.index("R.Heel")] = np.nan
    P[3, names.index("L.ASIS")] = np.nan
    P[3, names.index("Sternum")] = np.nan
    t = np.arange(len(P)) / 60
    with pytest.warns(UserWarning, match=r"R\.Heel on 1 frame"):
        res = ik.solve(t, P, names)
    assert np.isnan(res.errors_m[2, names.index("R.Heel")]) and not res.present[3, names.index("L.ASIS")]
    assert not res.held.any()  # the other markers still determine every coordinate
    for i in (2, 3):
        valid = np.isfinite(P[i]).all(axis=1)
        q_sp, c_sp = _scipy_frame(model, ik, P[i], valid, weights, [], res.q[i - 1].copy())
        assert res.cost[i] <= c_sp + 1e-13
        d = _diff_deg(res.q[i:i + 1], q_sp[None], res.rotational)
        assert np.abs(d).max() < 1e-5
    # counting the NaN marker as a zero error (or its weight in the sum) would give a different cost
    valid = np.isfinite(P[2]).all(axis=1)
    w = np.array([weights[m] for m in names])
    e2 = ((model.marker_positions(res.q[2:3], names)[0] - np.nan_to_num(P[2])) ** 2).sum(axis=1)
    assert abs(res.cost[2] - (w[valid] * e2[valid]).sum() / (2 * w[valid].sum())) < 1e-15
    assert abs(res.cost[2] - (w[valid] * e2[valid]).sum() / (2 * w.sum())) > 1e-9
    # the errors file counts only the markers present
    n3 = res.present[3].sum()
    assert n3 == len(names) - 2
    assert res.rms_m[3] == pytest.approx(np.sqrt(np.nansum(res.errors_m[3] ** 2) / n3), rel=1e-12)


def test_a_foot_without_markers_is_reported_not_invented(synthetic):
    model, q_true, names, P = synthetic
    ik = MarkerIK(model, {m: 1.0 for m in names})
    P = P.copy()
    foot = [m for m in names if m.startswith("L.") and any(k in m for k in ("Heel", "Toe", "Midfoot"))]
    P[4:6, [names.index(m) for m in foot]] = np.nan
    t = np.arange(len(P)) / 60
    with pytest.warns(UserWarning) as rec:
        res = ik.solve(t, P, names)
    msgs = [str(w.message) for w in rec]
    assert any("on 2 of 10 frame(s) the markers present cannot determine" in m for m in msgs), msgs
    assert any("L.Heel on 2 frame(s)" in m for m in msgs), msgs
    held = {model.coordinate_names[k] for k in np.flatnonzero(res.held[4])}
    assert {"ankle_angle_l", "subtalar_angle_l"} <= held
    assert "knee_angle_l" not in held and not res.held[3].any()
    assert np.all(np.isnan(res.q[4:6, model.coord_index("ankle_angle_l")]))
    assert np.isfinite(res.q[4:6, model.coord_index("knee_angle_l")]).all()
    hold = MarkerIK(model, {m: 1.0 for m in names}, settings=MarkerIKSettings(undetermined="hold"))
    with pytest.warns(UserWarning):
        r2 = hold.solve(t, P, names)
    k = model.coord_index("ankle_angle_l")
    assert r2.q[4, k] == r2.q[3, k] == r2.q[5, k]


def test_coordinate_tasks_against_scipy(synthetic):
    model, q_true, names, P = synthetic
    weights = {m: 1.0 for m in names}
    tasks = [CoordinateTask("knee_angle_r", 0.05, value=-0.3), CoordinateTask("mtp_angle_l", 1000.0)]
    ik = MarkerIK(model, weights, tasks)
    res = ik.solve(np.arange(len(P)) / 60, P, names)
    assert ik.unobserved == ["mtp_angle_r"]  # no tracked marker on the right toes and no task: held at default
    for i in (0, 5):
        q0 = res.q[i].copy()
        q0[ik.free] += 0.01
        q_sp, c_sp = _scipy_frame(model, ik, P[i], np.ones(len(names), bool), weights, tasks, q0)
        assert res.cost[i] <= c_sp + 1e-13
        assert np.abs(_diff_deg(res.q[i:i + 1], q_sp[None], res.rotational)).max() < 1e-5
    assert np.all(res.cost == pytest.approx(ik.cost(res.q, P, names), abs=1e-15))


def test_streaming_is_the_batch_solve(synthetic):
    model, q_true, names, P = synthetic
    ik = MarkerIK(model, {m: 1.0 for m in names}, settings=MarkerIKSettings(tolerance=1e-10))
    res = ik.solve(np.arange(len(P)) / 60, P, names)
    s = ik.streaming(marker_names=names)
    Q = np.array([s.update(p) for p in P])
    assert np.abs(_diff_deg(Q, res.q, res.rotational)).max() < 1e-6
    with pytest.raises(InputError, match=r"update\(\) takes"):
        s.update(P[0, :3])


def test_bad_input(synthetic):
    model, q_true, names, P = synthetic
    with pytest.raises(InputError, match=r"no marker 'R\.Hele' \(closest: R\.Heel"):
        MarkerIK(model, {"R.Hele": 1.0})
    with pytest.raises(InputError, match="no coordinate 'knee_angle'"):
        MarkerIK(model, {"R.Heel": 1.0}, [CoordinateTask("knee_angle", 1.0)])
    ik = MarkerIK(model, {m: 1.0 for m in names})
    t = np.arange(len(P)) / 60
    with pytest.raises(InputError, match="unit problem"):
        ik.solve(t, P * 1000, names)   # millimetres read as metres
    with pytest.raises(InputError, match="unit problem"):
        ik.solve(t, P / 1000, names)
    # markers absent from the whole trial: a warning naming them; an error when too few remain
    drop = [k for k, m in enumerate(names) if m != "Top.Head"]
    with pytest.warns(UserWarning, match="no data in the whole trial and are not tracked: Top.Head"):
        ik.solve(t, P[:, drop], [names[k] for k in drop])
    keep = [k for k, m in enumerate(names) if not m.startswith("L.")]
    with pytest.raises(InputError, match="too few markers remain"):
        ik.solve(t, P[:, keep], [names[k] for k in keep])


# ------------------------------------------------------------------ another model: couplers, locks, bounds
@pytest.fixture(scope="module")
def rajagopal(opensim, tmp_path_factory):
    """Rajagopal 2015 (knee couplers, locked subtalar/mtp/wrists, clamped ranges) with three markers added on
    every body through OpenSim's API, and a synthetic 20-frame trial written as a TRC (2 mm noise, one marker
    missing on one frame)."""
    from tests.conftest import EXAMPLE
    from imukin.io.markers import MarkerTable, write_trc
    tmp = tmp_path_factory.mktemp("rajagopal")
    m = opensim.Model(str(need(EXAMPLE / "Rajagopal_2015.osim")))
    rng = np.random.default_rng(3)
    bodies = [m.getBodySet().get(i).getName() for i in range(m.getBodySet().getSize())]
    for b in bodies:
        for k in range(3):
            loc = rng.normal(0, 0.07, 3)
            m.addMarker(opensim.Marker(f"{b}_{k}", m.getBodySet().get(b), opensim.Vec3(*loc)))
    m.finalizeConnections()
    m.printToXML(str(tmp / "model.osim"))
    model = load_osim(tmp / "model.osim")
    q = np.tile(model.default_q, (20, 1))
    ph = np.linspace(0, 2 * np.pi, 20)
    for i, c in enumerate(model.coordinates):
        if c.locked or i in {cp.dependent for cp in model.couplers}:
            continue
        lo, hi = (c.range if c.clamped else (-1.0, 1.0))
        mid, amp = 0.5 * (lo + hi), 0.25 * (hi - lo)
        q[:, i] = mid + amp * np.sin(ph + i) if c.motion_type == "rotational" else q[:, i] + 0.05 * np.sin(ph + i)
    q = model.complete(q)
    P = model.marker_positions(q) + rng.normal(0, 2e-3, (20, len(model.markers), 3))
    P[7, 5] = np.nan
    write_trc(MarkerTable(np.arange(20) / 100, model.marker_names, P, 100.0), tmp / "trial.trc", units="mm")
    return model, tmp


def _rajagopal_setup(tmp, cw: str, name: str) -> str:
    tasks = "".join(f'<IKMarkerTask name="{mk}"><apply>true</apply><weight>{1 + (k % 3)}</weight></IKMarkerTask>'
                    for k, mk in enumerate(load_osim(tmp / "model.osim").marker_names))
    return (f'<?xml version="1.0" encoding="UTF-8" ?><OpenSimDocument Version="40000">'
            f'<InverseKinematicsTool name="{name}"><model_file>{tmp / "model.osim"}</model_file>'
            f'<constraint_weight>{cw}</constraint_weight><accuracy>1e-9</accuracy>'
            f'<IKTaskSet><objects>{tasks}</objects></IKTaskSet><marker_file>{tmp / "trial.trc"}</marker_file>'
            f'<time_range>0 0.19</time_range><output_motion_file>{tmp / (name + ".mot")}</output_motion_file>'
            f'<results_directory>{tmp / name}</results_directory>'
            f'</InverseKinematicsTool></OpenSimDocument>')


@pytest.mark.parametrize("cw", ["Inf", "10"])
def test_rajagopal_couplers_locks_and_bounds_against_opensim(rajagopal, opensim, cw):
    """Strict constraints (locked coordinates exact, knee_beta through its coupler) and a finite constraint
    weight (both as penalties), against OpenSim 4.6 run to its minimum, on a model with clamped ranges."""
    from imukin.workflow import run_marker_ik_setup
    model, tmp = rajagopal
    name = f"raj_{cw}"
    (tmp / f"{name}.xml").write_text(_rajagopal_setup(tmp, cw, name))
    (tmp / name).mkdir()
    assert opensim.InverseKinematicsTool(str(tmp / f"{name}.xml")).run()
    ref = read_mot(tmp / f"{name}.mot")
    (tmp / f"{name}.mot").unlink()
    out = run_marker_ik_setup(tmp / f"{name}.xml", results_dir=tmp / f"{name}_imukin")
    assert any("1 marker(s) missing on some frames" in line for line in out.lines), out.lines
    ours = read_mot(out.mot_path)
    assert ours.labels == ref.labels
    d = np.abs(ours.values - ref.values)   # each column in the unit OpenSim writes it (deg, m, rad for beta)
    print(f"constraint_weight {cw}: max |imukin - OpenSim| {d.max():.2e} ({ref.labels[int(np.argmax(d.max(axis=0)))]})")
    assert d.max() < 5e-4, ref.labels[int(np.argmax(d.max(axis=0)))]  # 1.8e-4 measured
    rot = out.result.rotational
    q_ref = np.column_stack([np.radians(ref.column(c)) if rot[k] else ref.column(c)
                             for k, c in enumerate(model.coordinate_names)])
    from imukin.ik.markers import MarkerIK, MarkerIKSettings
    ik = MarkerIK(model, read_marker_ik_setup(tmp / f"{name}.xml").marker_weights,
                  settings=MarkerIKSettings(constraint_weight=float(cw.replace("Inf", "inf"))))
    tab = read_trc(tmp / "trial.trc")
    c_ref = ik.cost(q_ref, tab.positions_m, tab.names)
    assert np.all(out.result.cost <= c_ref + COST_MARGIN)
    k = model.coord_index("knee_angle_r_beta")
    if cw == "Inf":   # exact: locks at their default, beta on its coupler
        for c in ("subtalar_angle_r", "mtp_angle_l", "wrist_flex_r"):
            assert np.all(out.result.q[:, model.coord_index(c)] == model.default_q[model.coord_index(c)])
        np.testing.assert_allclose(out.result.q[:, k], model.complete(out.result.q)[:, k], atol=1e-12)
    else:             # penalised: they give a little, as in OpenSim (which the comparison above matched)
        assert np.abs(out.result.q[:, k] - model.complete(out.result.q)[:, k]).max() > 1e-8
        j = model.coord_index("subtalar_angle_r")
        assert np.abs(out.result.q[:, j] - model.default_q[j]).max() > 1e-6


@pytest.mark.parametrize("lead, markers", [(2, "all"), (5, "all"), (5, 20)])
def test_blank_leading_frames_do_not_derail_the_rest(lead, markers):
    """Frames whose markers cannot determine the pose are NaN; the frames after them are the same minimum as
    without them, in batch and streaming (found cold: two blank leading frames made every later frame diverge,
    the extrapolated warm start reaching from the held start pose into the first solved frame)."""
    model = load_osim(need(GAIT / "subject01_simbody.osim"))
    t = read_trc(need(GAIT / "subject01_walk1.trc"))
    n = 30
    P = t.positions_m[:n].copy()
    P[:lead, :(None if markers == "all" else markers)] = np.nan
    w = {m: 1.0 for m in model.marker_names if m in t.names}
    ref = MarkerIK(model, w).solve(t.time_s[:n], t.positions_m[:n], t.names)
    got = MarkerIK(model, w).solve(t.time_s[:n], P, t.names)
    assert np.isnan(got.q[:lead]).any(axis=1).all()
    np.testing.assert_allclose(got.q[lead:], ref.q[lead:], rtol=0, atol=1e-6)
    assert np.nanmax(got.rms_m[lead:]) < 0.05
    st = MarkerIK(model, w).streaming(marker_names=t.names)
    q = np.array([st.update(P[i]) for i in range(n)])
    np.testing.assert_allclose(q[lead:], ref.q[lead:], rtol=0, atol=1e-6)


@pytest.mark.parametrize("cw, algorithm", [("Inf", "ipopt"), ("10", "lbfgsb")])
def test_rajagopal_opensim_solver_picks_simbodys_optimizer(rajagopal, opensim, cw, algorithm):
    """--solver opensim on a model with locks, a coupler and clamped ranges: IPOPT with the locks and the coupler
    as equalities (constraint_weight Infinity), L-BFGS-B within the ranges (a finite weight), as Simbody picks;
    against OpenSim 4.6 on the same setup (accuracy 1e-9). Simbody's L-BFGS-B 2.1 is not reproduced step for
    step (scipy's stands in): the result says so."""
    from imukin.ik.marker_assembler import OpenSimMarkerIK
    from imukin.workflow import run_marker_ik_setup
    model, tmp = rajagopal
    name = f"rajos_{cw}"
    # L-BFGS-B to pgtol 1e-9 takes ~800 iterations a frame: ten frames are enough there
    (tmp / f"{name}.xml").write_text(_rajagopal_setup(tmp, cw, name).replace(
        "<time_range>0 0.19</time_range>", "<time_range>0 0.19</time_range>" if cw == "Inf" else
        "<time_range>0 0.09</time_range>"))
    (tmp / name).mkdir()
    assert opensim.InverseKinematicsTool(str(tmp / f"{name}.xml")).run()
    ref = read_mot(tmp / f"{name}.mot")
    (tmp / f"{name}.mot").unlink()
    st = read_marker_ik_setup(tmp / f"{name}.xml")
    ik = OpenSimMarkerIK(model, st.marker_weights, settings=MarkerIKSettings(constraint_weight=st.constraint_weight,
                                                                             accuracy=st.accuracy))
    assert ik.algorithm == algorithm
    out = run_marker_ik_setup(tmp / f"{name}.xml", results_dir=tmp / f"{name}_imukin", solver="opensim")
    assert any(ik.solver_name in line for line in out.lines), out.lines
    ours = read_mot(out.mot_path)
    assert ours.labels == ref.labels
    d = np.abs(ours.values - ref.values)
    print(f"{algorithm}: max |imukin - OpenSim| {d.max():.2e} ({ref.labels[int(np.argmax(d.max(axis=0)))]})")
    assert d.max() < (5e-5 if cw == "Inf" else 5e-4), ref.labels[int(np.argmax(d.max(axis=0)))]  # 9.6e-6, 1.8e-4
    assert any("does not reproduce step for step" in line for line in out.lines) == (algorithm == "lbfgsb")
    if cw == "Inf":   # the equalities hold
        k = model.coord_index("knee_angle_r_beta")
        np.testing.assert_allclose(out.result.q[:, k], model.complete(out.result.q)[:, k], atol=1e-8)
        j = model.coord_index("subtalar_angle_r")
        np.testing.assert_allclose(out.result.q[:, j], model.default_q[j], atol=1e-8)
