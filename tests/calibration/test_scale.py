"""imukin's ScaleTool against OpenSim 4.6's on gait2354 subject01 (reference made here with ``opensim``).

Both tools run the shared setup rewritten with absolute input paths, writing into their own tmp folder.
"""

from __future__ import annotations

import json
import re
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from tests.conftest import SHARED, need

GAIT = SHARED / "gait2354"
INPUTS = ("gait2354_simbody.osim", "gait2354_Scale_MarkerSet.xml", "subject01_static.trc")


def _setup_text(edit=None) -> str:
    txt = need(GAIT / "subject01_Setup_Scale.xml").read_text()
    txt = txt.replace("<output_marker_file> Unassigned", "<output_marker_file> subject01_markers_placed.xml")
    return edit(txt) if edit else txt


def _write_setup(folder: Path, edit=None) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for n in INPUTS:   # OpenSim joins the setup's folder and an input path as strings: links, not absolute paths
        if not (folder / n).exists():
            (folder / n).symlink_to(need(GAIT / n))
    p = folder / "setup.xml"
    p.write_text(_setup_text(edit))
    return p


@pytest.fixture(scope="module")
def reference(tmp_path_factory, opensim):
    """OpenSim 4.6's ScaleTool outputs in a tmp folder."""
    d = tmp_path_factory.mktemp("opensim_scale")
    setup = _write_setup(d)
    assert opensim.ScaleTool(str(setup)).run()
    return d


@pytest.fixture(scope="module")
def ours(tmp_path_factory):
    from imukin.calibration.scale import run_scale_setup
    d = tmp_path_factory.mktemp("imukin_scale")
    setup = _write_setup(d)
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        res = run_scale_setup(setup)
    res.caught = [str(x.message) for x in w]
    return d, res


@pytest.fixture(scope="module")
def ours_exact(tmp_path_factory):
    """imukin's ScaleTool with MarkerPlacer's static pose at the exact minimum (--solver exact)."""
    from imukin.calibration.scale import run_scale_setup
    d = tmp_path_factory.mktemp("imukin_scale_exact")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_scale_setup(_write_setup(d), solver="exact")
    return d, res


def _scales(path: Path) -> dict[str, np.ndarray]:
    root = ET.parse(path).getroot()
    return {s.findtext("segment").strip(): np.array([float(v) for v in s.findtext("scales").split()])
            for s in root.iter("Scale")}


def test_scale_factors_match_shipped_and_opensim(ours, reference):
    _, res = ours
    shipped = _scales(need(GAIT / "subject01_scaleSet_applied.xml"))
    for body, s in shipped.items():
        # the shipped file holds 6 significant digits: ours rounded the same way must equal it
        assert [float(f"{v:g}") for v in res.scales[body]] == list(s), body
        assert np.abs(res.scales[body] - s).max() <= 5e-6 * abs(s).max()
    # full precision: OpenSim writes the factor into each body's mesh scale_factors (1 1 1 before)
    ref = ET.parse(reference / "subject01_scaledOnly.osim").getroot()
    for b in ref.iter("Body"):
        mesh = b.find("attached_geometry/Mesh")
        if mesh is not None:
            full = np.array([float(v) for v in mesh.findtext("scale_factors").split()])
            assert np.abs(res.scales[b.get("name")] - full).max() < 1e-12, b.get("name")


def test_bodies_unlike_any_in_the_model_are_named_and_ignored(ours):
    """The shipped setup (written for gait2392) scales patella_r/l, which gait2354 lacks: OpenSim ignores them
    silently, imukin names them (a near miss such as femur_ll is an error: test_bad_setup...)."""
    _, res = ours
    for b in ("patella_r", "patella_l"):
        assert any(f"body '{b}'" in w and "ignored" in w for w in res.caught), res.caught
        assert any(f"body '{b}'" in w for w in res.warnings)


def test_scale_set_applied_layout_matches_opensim(ours, reference):
    d, _ = ours
    a = (d / "subject01_scaleSet_applied.xml").read_text()
    b = (reference / "subject01_scaleSet_applied.xml").read_text()
    assert a == b


def _frames_in_ground(osim, path: Path, q: dict | None = None):
    m = osim.Model(str(path))
    s = m.initSystem()
    if q:
        for c in m.getCoordinateSet():
            if c.getName() in q:
                c.setValue(s, q[c.getName()], False)
        m.realizePosition(s)
    out = {}
    for fr in m.getComponentsList():
        cn = fr.getConcreteClassName()
        if cn in ("PhysicalOffsetFrame", "Body"):
            pf = osim.PhysicalFrame.safeDownCast(fr)
            T = pf.getTransformInGround(s)
            out[pf.getAbsolutePathString()] = (np.array([T.p()[i] for i in range(3)]),
                                                np.array([[T.R().get(i, j) for j in range(3)] for i in range(3)]))
    mk = {}
    for mm in m.getMarkerSet():
        loc = mm.getLocationInGround(s)
        mk[mm.getName()] = np.array([loc[i] for i in range(3)])
    return m, s, out, mk


def test_scaled_model_matches_opensim(ours, reference, opensim):
    d, _ = ours
    mine, ref = d / "subject01_scaledOnly.osim", reference / "subject01_scaledOnly.osim"
    rng = np.random.default_rng(7)
    m_ref = opensim.Model(str(ref))
    names = [c.getName() for c in m_ref.getCoordinateSet()]
    poses = [None] + [{n: float(rng.uniform(-0.4, 0.4)) for n in names} for _ in range(3)]
    worst_frame = worst_marker = 0.0
    for q in poses:
        ma, sa, fa, ka = _frames_in_ground(opensim, mine, q)
        mb, sb, fb, kb = _frames_in_ground(opensim, ref, q)
        assert fa.keys() == fb.keys() and ka.keys() == kb.keys()
        for k in fb:
            worst_frame = max(worst_frame, np.abs(fa[k][0] - fb[k][0]).max(), np.abs(fa[k][1] - fb[k][1]).max())
        for k in kb:
            worst_marker = max(worst_marker, np.abs(ka[k] - kb[k]).max())
    print("scaled model vs OpenSim in ground: frames", worst_frame, "markers", worst_marker)
    assert worst_frame < 1e-6 and worst_marker < 1e-6, (worst_frame, worst_marker)
    # joint frames, markers, masses, inertias, muscles as properties
    for a, b in zip(ma.getBodySet(), mb.getBodySet()):
        assert abs(a.getMass() - b.getMass()) < 1e-6, a.getName()
        ia, ib = a.getInertia(), b.getInertia()
        for v in ("getMoments", "getProducts"):
            x, y = getattr(ia, v)(), getattr(ib, v)()
            assert max(abs(x[i] - y[i]) for i in range(3)) < 1e-9, a.getName()
        x, y = a.getMassCenter(), b.getMassCenter()
        assert max(abs(x[i] - y[i]) for i in range(3)) < 1e-9
    assert abs(ma.getTotalMass(sa) - 72.6) < 1e-9
    for a, b in zip(ma.getMuscles(), mb.getMuscles()):
        assert abs(a.getOptimalFiberLength() - b.getOptimalFiberLength()) < 1e-9, a.getName()
        assert abs(a.getTendonSlackLength() - b.getTendonSlackLength()) < 1e-9, a.getName()
        assert abs(a.getLength(sa) - b.getLength(sb)) < 1e-9, a.getName()   # path points incl. moving ones


def test_nan_marker_distance_warns_and_uses_the_frames_with_both(tmp_path):
    """OpenSim's ModelScaler leaves a body at 1 when a marker is NaN in one averaged frame; imukin warns and
    averages the distance over the frames that have both markers."""
    from imukin.calibration.scale import run_scale_setup
    from imukin.io.markers import read_trc, write_trc
    tab = read_trc(need(GAIT / "subject01_static.trc"))
    k = tab.names.index("Top.Head")
    pos = tab.positions_m.copy()
    cut = np.flatnonzero((tab.time_s > 1.2) & (tab.time_s < 1.3))
    pos[cut, k] = np.nan
    full = tab.positions_m
    import dataclasses
    write_trc(dataclasses.replace(tab, positions_m=pos), tmp_path / "static_gap.trc")
    setup = _write_setup(tmp_path, lambda t: t.replace("subject01_static.trc", "static_gap.trc"))
    with pytest.warns(UserWarning) as w:
        res = run_scale_setup(setup, write=False)
    msg = [str(x.message) for x in w if "missing in" in str(x.message)]
    assert len(msg) == 1 and "'torso'" in msg[0] and "Top.Head" in msg[0]
    assert f"frames {cut[0] + 1}-{cut[-1] + 1}" in msg[0]
    # independent: the mean distance over the frames of 1-2 s without the cut ones, over the model distance
    sel = np.flatnonzero((tab.time_s >= 1.0 - 1e-9) & (tab.time_s <= 2.0 + 1e-9))
    sel = [i for i in sel if i not in set(cut)]
    j = tab.names.index("V.Sacral")
    de = np.linalg.norm(full[sel, k] - full[sel, j], axis=1).mean()
    torso = next(m for m in res.measurements if m.name == "torso")
    assert torso.pairs[0][4] == len(sel)
    assert abs(torso.factor - de / torso.pairs[0][2]) < 1e-12
    assert abs(res.scales["torso"][0] - torso.factor) < 1e-15 and torso.factor != 1.0


def _marker_locations(path: Path) -> dict[str, np.ndarray]:
    root = ET.parse(path).getroot()
    return {m.get("name"): np.array([float(v) for v in m.findtext("location").split()]) for m in root.iter("Marker")}


def _static_frame(osim, setup_dir: Path):
    """MarkerPlacer's static pose solved by OpenSim's own InverseKinematicsSolver to accuracy 1e-10 (its
    MarkerPlacer stops at the assembler's 1e-4), on OpenSim's scaled model; returns (state, model)."""
    from imukin.io.scale_setup import read_scale_setup
    setup = read_scale_setup(setup_dir / "setup.xml")
    model = osim.Model(str(setup_dir / "subject01_scaledOnly.osim"))
    ws = osim.SetMarkerWeights()
    for t in setup.placer.tasks:
        if t.kind == "marker" and t.apply:
            ws.cloneAndAppend(osim.MarkerWeight(t.name, t.weight))
    # time range 1-1.01 s: TimeSeriesTable::averageRow holds the one row at 1.0 s, the nearest row at t = 1
    mref = osim.MarkersReference(str(setup_dir / "subject01_static.trc"), ws)
    crefs = osim.SimTKArrayCoordinateReference()
    for t in setup.placer.tasks:
        if t.kind == "coordinate" and t.apply:
            c = osim.CoordinateReference(t.name, osim.Constant(0.0))   # default_value and manual 0: both 0 here
            c.setWeight(t.weight)
            crefs.push_back(c)
    s = model.initSystem()
    s.setTime(1.0)
    ik = osim.InverseKinematicsSolver(model, mref, crefs, float("inf"))
    ik.setAccuracy(1e-10)
    ik.assemble(s)
    model.realizePosition(s)
    return s, model


def _placed_marker_gap(mine: Path, theirs: Path) -> float:
    """Largest coordinate difference [m] of the same marker (in its body) between two placed models."""
    a, b = _marker_locations(mine), _marker_locations(theirs)
    assert a.keys() == b.keys()
    return max(np.abs(a[k] - b[k]).max() for k in b)


# measured on this machine (docs/markers.md): 9.1e-7 m with the OpenSim solver, 8.9e-3 m with the exact one
PLACED_AS_SHIPPED_M = 2e-5


def test_placed_markers_match_opensim_as_shipped(ours, ours_exact, reference):
    """The default MarkerPlacer solve is OpenSim's own (Simbody's L-BFGS at MarkerPlacer's accuracy 1e-4, from
    the default pose): the placed markers are OpenSim 4.6's as shipped, well within the acceptance 0.1 mm, where
    the exact minimum is millimetres away from them (OpenSim stops short of it)."""
    d, res = ours
    gap = _placed_marker_gap(d / "subject01_simbody.osim", reference / "subject01_simbody.osim")
    gap_exact = _placed_marker_gap(ours_exact[0] / "subject01_simbody.osim", reference / "subject01_simbody.osim")
    print(f"placed markers vs OpenSim as shipped: opensim solver {gap:.2e} m, exact solver {gap_exact:.2e} m")
    assert gap < PLACED_AS_SHIPPED_M, gap
    assert gap_exact > 1e-3, gap_exact          # the case is not trivial: the minimum is elsewhere (8.9 mm)
    qa, qb = _mot_values(d / "subject01_static_output.mot"), _mot_values(reference / "subject01_static_output.mot")
    assert max(abs(qa[k] - qb[k]) for k in qb) < 1e-4     # the static pose (the .mot has 8 decimals)
    assert "opensim (Simbody's L-BFGS, accuracy 0.0001" in res.placement.solver
    assert res.to_dict()["placement"]["solver"] == res.placement.solver
    assert any(line.startswith("static pose solver: opensim") for line in res.summary().splitlines())
    assert ours_exact[1].placement.solver.startswith("exact")


def test_placer_solve_is_opensims_step_for_step(tmp_path, opensim, monkeypatch):
    """The static-pose solve follows OpenSim's own: OpenSim 4.6's debug log of MarkerPlacer's assemble (goal
    before and after, number of goal gradients) against what imukin's replica of Simbody's L-BFGS did."""
    import imukin.ik.marker_assembler as ma
    from imukin.calibration.scale import run_scale_setup
    log = tmp_path / "opensim.log"
    # OpenSim opens its default opensim.log sink at its first message and then refuses a second file sink:
    # drop it first, or the test depends on whether another test ran OpenSim before
    opensim.Logger.removeFileSink()
    opensim.Logger.addFileSink(str(log))
    opensim.Logger.setLevelString("debug")
    try:
        assert opensim.ScaleTool(str(_write_setup(tmp_path / "opensim"))).run()
    finally:
        opensim.Logger.setLevelString("info")
        opensim.Logger.removeFileSink()
    text = log.read_text()
    before = float(re.findall(r"UNASSEMBLED CONFIGURATION \(.*cost=([-0-9.e+]+)\)", text)[-1])
    after = float(re.findall(r"ASSEMBLED CONFIGURATION \(acc=.*cost=([-0-9.e+]+)\)", text)[-1])
    grads = int(re.findall(r"evals: goal=\d+ grad=(\d+)", text)[-1])
    runs = []
    real = ma.lbfgs

    def spy(fg, x0, eps, m=50, **kw):
        out = real(fg, x0, eps, m, **kw)
        runs.append((fg(x0)[0], out[1], out[3], eps, m))
        return out
    monkeypatch.setattr(ma, "lbfgs", spy)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        run_scale_setup(_write_setup(tmp_path / "imukin"), write=False)
    assert len(runs) == 1
    f0, f1, nfun, eps, m = runs[0]
    print(f"OpenSim: goal {before!r} -> {after!r}, {grads} gradients; imukin: {f0!r} -> {f1!r}, {nfun}")
    assert (eps, m) == (1e-4, 50)
    assert abs(f0 - before) <= 1e-12 * before       # the same problem at the start
    assert nfun == grads                            # the same number of steps and line-search trials (125)
    assert abs(f1 - after) <= 1e-6 * after          # stopped at the same point (measured 1e-8 apart)


def test_placed_markers_match_opensim_with_other_tasks(tmp_path, opensim):
    """Not tuned to one file: other coordinate tasks (lumbar_extension held at 0.2 rad with weight 5, mtp_angle_r
    task off) and other marker weights, against OpenSim 4.6's ScaleTool on the same edited setup."""
    from imukin.calibration.scale import run_scale_setup

    def edit(t):
        i = t.index('<IKCoordinateTask name="lumbar_extension">')
        j, k = t.index("<value>", i), t.index("</value>", i)
        t = t[:j] + "<value> 0.2 " + t[k:]
        j, k = t.index("<weight>", i), t.index("</weight>", i)
        t = t[:j] + "<weight> 5 " + t[k:]
        i = t.index('<IKCoordinateTask name="mtp_angle_r">')
        j, k = t.index("<apply>", i), t.index("</apply>", i)
        t = t[:j] + "<apply> false " + t[k:]
        i = t.index('<IKMarkerTask name="R.ASIS">')
        j, k = t.index("<weight>", i), t.index("</weight>", i)
        return t[:j] + "<weight> 3 " + t[k:]
    ref, mine = tmp_path / "opensim", tmp_path / "imukin"
    assert opensim.ScaleTool(str(_write_setup(ref, edit))).run()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = run_scale_setup(_write_setup(mine, edit))
        exact = run_scale_setup(_write_setup(tmp_path / "exact", edit), solver="exact")
    k = res.placement.coordinate_names.index("lumbar_extension")
    assert abs(res.placement.q[k] - 0.2) < 0.1 and abs(res.placement.q[k]) > 0.05   # the task pulls it
    gap = _placed_marker_gap(mine / "subject01_simbody.osim", ref / "subject01_simbody.osim")
    gap_exact = _placed_marker_gap(tmp_path / "exact" / "subject01_simbody.osim", ref / "subject01_simbody.osim")
    print(f"edited tasks: placed markers vs OpenSim {gap:.2e} m (exact solver {gap_exact:.2e} m)")
    assert gap < PLACED_AS_SHIPPED_M, gap
    assert exact.placement.solver.startswith("exact")


def test_placed_markers_match_opensim(ours_exact, reference, opensim):
    """With --solver exact, after MarkerPlacer, every marker in its body within 0.1 mm of OpenSim's own solver
    run to convergence on the same static pose, and OpenSim's moveModelMarkersToPose done with OpenSim's calls."""
    from imukin.calibration.scale import average_markers
    from imukin.io.markers import read_trc
    d, res = ours_exact
    s, model = _static_frame(opensim, reference)
    q_os = {c.getName(): c.getValue(s) for c in model.getCoordinateSet()}
    dq = max(abs(q_os[n] - v) for n, v in zip(res.placement.coordinate_names, res.placement.q))
    print('static pose vs OpenSim IK at 1e-10: max |dq|', dq)
    assert dq < 5e-7, dq                       # the static pose: the same minimum (measured 6.7e-8 rad)
    tab = read_trc(reference / "subject01_static.trc")
    pose = average_markers(tab, 1.0, 1.01)     # MarkerData::averageFrames: frames at 1.0 and 1.0167 s
    ground = model.getGround()
    mine = _marker_locations(d / "subject01_simbody.osim")
    worst = 0.0
    for mk in model.getMarkerSet():
        x = pose[tab.names.index(mk.getName())]
        loc = ground.findStationLocationInAnotherFrame(s, opensim.Vec3(*x), mk.getParentFrame())
        worst = max(worst, np.abs(mine[mk.getName()] - np.array([loc[i] for i in range(3)])).max())
    print('placed markers vs OpenSim: max', worst, 'm')
    assert worst < 1e-6, worst                  # acceptance 0.1 mm; measured 5.3e-8 m
    assert set(mine) == {mk.getName() for mk in model.getMarkerSet()}
    # OpenSim's MarkerPlacer as shipped stops early: its pose has a higher cost than ours
    ref_q = _mot_values(reference / "subject01_static_output.mot")
    assert _cost(res, [ref_q[n] for n in res.placement.coordinate_names]) >= _cost(res, res.placement.q) - 1e-15
    # the relocation itself, at OpenSim's MarkerPlacer pose (its .mot, 8 decimals), lands on its markers
    from imukin.calibration.scale import relocate_markers
    from imukin.model import load_osim
    scaled = load_osim(d / "subject01_scaledOnly.osim")
    moved, _ = relocate_markers(scaled, np.array([ref_q[n] for n in scaled.coordinate_names]), pose, tab.names)
    theirs = _marker_locations(reference / "subject01_simbody.osim")
    worst_r = max(np.abs(m.location_m - theirs[m.name]).max() for m in moved.markers)
    print('relocation at OpenSim MarkerPlacer pose: max', worst_r, 'm')
    assert worst_r < 1e-6, worst_r
    opensim.Model(str(d / "subject01_simbody.osim")).initSystem()   # the placed model loads in OpenSim


def _cost(res, q):
    """Simbody's assembly goal for the static pose: sum w|e|^2 / (2 sum w) + sum w_c (q_c - v_c)^2 / 2."""
    from imukin.io.markers import read_trc
    from imukin.model import load_osim
    setup = res.setup
    tab = read_trc(setup.placer.marker_file)
    x = tab.positions_m[np.flatnonzero(np.isclose(tab.time_s, 1.0))[0]]
    model = load_osim(setup.path.parent / "subject01_scaledOnly.osim")
    w = {t.name: t.weight for t in setup.placer.tasks if t.kind == "marker" and t.apply}
    names = [n for n in w if n in tab.names]
    q = np.asarray(q, float)
    p = model.marker_positions(q[None], names)[0]
    e = ((p - x[[tab.names.index(n) for n in names]]) ** 2).sum(axis=1)
    W = sum(w[n] for n in names)
    goal = sum(w[n] * v for n, v in zip(names, e)) / (2 * W)
    for t in setup.placer.tasks:
        if t.kind == "coordinate" and t.apply:
            goal += t.weight * (q[model.coord_index(t.name)] - 0.0) ** 2 / 2
    return goal


def test_static_motion_and_marker_files_match_opensim_layout(ours, reference):
    d, _ = ours
    assert _mot_labels(d / "subject01_static_output.mot") == _mot_labels(reference / "subject01_static_output.mot")
    a, b = _marker_locations(d / "subject01_markers_placed.xml"), _marker_locations(d / "subject01_simbody.osim")
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)

    def frames(p):
        return [(m.get("name"), m.findtext("socket_parent_frame").strip(), m.findtext("fixed").strip())
                for m in ET.parse(p).getroot().iter("Marker")]
    assert frames(d / "subject01_markers_placed.xml") == frames(reference / "subject01_markers_placed.xml")


def _mot_labels(path: Path) -> list[str]:
    lines = path.read_text().splitlines()
    i = next(k for k, l in enumerate(lines) if l.strip() == "endheader")
    return lines[i + 1].split("\t")


def _mot_values(path: Path) -> dict[str, float]:
    lines = path.read_text().splitlines()
    i = next(k for k, l in enumerate(lines) if l.strip() == "endheader")
    lab, val = lines[i + 1].split("\t"), [float(v) for v in lines[i + 2].split()]
    return {a.split("/")[-2]: v for a, v in zip(lab, val) if a.endswith("/value")}


# --------------------------------------------------------------------------------------------- bad input
def _cli(argv, capsys):
    from imukin.cli.main import main
    rc = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


def _error_line(err: str) -> str:
    lines = [l for l in err.splitlines() if l.startswith("imukin: error:")]
    assert len(lines) == 1, err
    return lines[0]


def _only_inputs(folder: Path) -> None:
    """Nothing written: the folder holds only the links, the setup and what the test put there."""
    made = {p.name for p in folder.iterdir()} - set(INPUTS) - {"setup.xml", "static.trc"}
    assert not made, made


@pytest.mark.parametrize("edit, expect", [
    (lambda t: t.replace('<BodyScale name="femur_l">', '<BodyScale name="femur_ll">'),
     ["body 'femur_ll'", "closest: femur_l", "measurement 'thigh'"]),
    (lambda t: t.replace("<segment> tibia_r </segment>", "<segment> tibia_rr </segment>"),
     ["ScaleSet", "body 'tibia_rr'", "closest: tibia_r"]),
    (lambda t: t.replace("<markers> R.ASIS L.ASIS </markers>", "<markers> R.ASIS L.ASIZ </markers>"),
     ["measurement 'pelvis'", "marker 'L.ASIZ'", "closest: L.ASIS"]),
    (lambda t: t.replace("<time_range>       1.00000000       2.00000000 </time_range>",
                         "<time_range> 10 20 </time_range>"),
     ["ModelScaler", "time_range", "10-20 s", "outside the marker data", "0-4.98"]),
    (lambda t: t.replace("<preserve_mass_distribution>", "<preserve_mass_distributon>")
               .replace("</preserve_mass_distribution>", "</preserve_mass_distributon>"),
     ["setup.xml:", "<preserve_mass_distributon>", "did you mean <preserve_mass_distribution>"]),
    (lambda t: t.replace("<scaling_order> measurements manualScale </scaling_order>",
                         "<scaling_order> measurements manualscale </scaling_order>"),
     ["<scaling_order>", "'manualscale'"]),
    # a body unlike any in the model is ignored beside real ones (the patellas), but a measurement or a manual
    # scale left with nothing to scale is a setup for another model
    (lambda t: t.replace('<BodyScale name="pelvis">', '<BodyScale name="banana">', 1),
     ["measurement 'pelvis' scales no body", "banana"]),
    (lambda t: t.replace("<segment> tibia_r </segment>", "<segment> banana </segment>"),
     ["ScaleSet", "body 'banana'", "does not have"]),
])
def test_bad_setup_is_one_line_exit_2_nothing_written(tmp_path, capsys, edit, expect):
    setup = _write_setup(tmp_path, edit)
    rc, out, err = _cli(["opensim", "scale", setup], capsys)
    assert rc == 2
    line = _error_line(err)
    for e in expect:
        assert e in line, (e, line)
    _only_inputs(tmp_path)


def test_marker_data_in_the_wrong_unit_is_a_unit_problem(tmp_path, capsys):
    """mm numbers under 'Units m': every distance ratio is ~1000, an error naming the unit problem."""
    text = need(GAIT / "subject01_static.trc").read_text()
    lines = text.splitlines(keepends=True)
    lines[2] = lines[2].replace("\tmm\t", "\tm\t")
    assert "\tm\t" in lines[2]
    setup = _write_setup(tmp_path, lambda t: t.replace("subject01_static.trc", "static.trc"))
    (tmp_path / "static.trc").write_text("".join(lines))
    rc, out, err = _cli(["opensim", "scale", setup], capsys)
    assert rc == 2
    line = _error_line(err)
    assert "unit problem" in line and "mm data read as m" in line and "ratio of" in line, line
    _only_inputs(tmp_path)


def test_existing_outputs_are_not_clobbered_and_json_is_pure(tmp_path, capsys):
    setup = _write_setup(tmp_path)
    (tmp_path / "subject01_static_output.mot").write_text("keep me")
    rc, out, err = _cli(["opensim", "scale", setup], capsys)
    assert rc == 2 and "exists already" in _error_line(err) and "subject01_static_output.mot" in err
    assert (tmp_path / "subject01_static_output.mot").read_text() == "keep me"
    assert not (tmp_path / "subject01_scaledOnly.osim").exists()
    rc, out, err = _cli(["opensim", "scale", setup, "-o", tmp_path / "final.osim", "--overwrite", "--json"], capsys)
    assert rc == 0
    import json
    doc = json.loads(out)
    assert abs(doc["scales"]["pelvis"][0] - 1.0245770378331935) < 1e-12
    assert doc["placement"]["markers_moved"] == 39
    assert (tmp_path / "final.osim").exists() and not (tmp_path / "subject01_simbody.osim").exists()
    assert (tmp_path / "subject01_static_output.mot").read_text() != "keep me"


def test_setup_schema_is_opensims(opensim):
    """The element names imukin accepts are OpenSim 4.6's property names of each class."""
    from imukin.io.scale_setup import SCALE_TOOL_SCHEMA as S

    def props(obj):
        return [obj.getPropertyByIndex(i).getName() for i in range(obj.getNumProperties())]

    assert list(S) == props(opensim.ScaleTool())
    assert list(S["GenericModelMaker"]) == props(opensim.GenericModelMaker())
    assert list(S["ModelScaler"]) == props(opensim.ModelScaler())
    assert list(S["MarkerPlacer"]) == props(opensim.MarkerPlacer())
    m = S["ModelScaler"]["MeasurementSet"]["objects"]["Measurement"]
    assert list(m) == props(opensim.Measurement())
    assert list(m["MarkerPairSet"]["objects"]["MarkerPair"]) == props(opensim.MarkerPair())
    assert list(m["BodyScaleSet"]["objects"]["BodyScale"]) == props(opensim.BodyScale())
    assert list(S["ModelScaler"]["ScaleSet"]["objects"]["Scale"]) == props(opensim.Scale())
    t = S["MarkerPlacer"]["IKTaskSet"]["objects"]
    assert list(t["IKMarkerTask"]) == props(opensim.IKMarkerTask())
    assert list(t["IKCoordinateTask"]) == props(opensim.IKCoordinateTask())


# ------------------------------------------------- another model: non-uniform manual scales, wrap cylinders
MANUAL = {"pelvis": (1.1, 1.1, 1.1), "femur_r": (1.1, 0.9, 1.05), "tibia_l": (0.9, 1.15, 1.0),
          "torso": (1.2, 1.0, 0.95), "humerus_r": (0.95, 1.1, 1.02), "patella_r": (1.05, 1.05, 1.05)}


def _manual_setup(folder: Path, preserve: bool, mass: float) -> Path:
    from tests.conftest import EXAMPLE
    folder.mkdir(parents=True, exist_ok=True)
    model = folder / "Rajagopal_2015.osim"
    if not model.exists():
        model.symlink_to(need(EXAMPLE / "Rajagopal_2015.osim"))
    scales = "".join(f"<Scale><scales>{' '.join(map(str, s))}</scales><segment>{b}</segment><apply>true</apply>"
                     "</Scale>" for b, s in MANUAL.items())
    text = f"""<?xml version="1.0" encoding="UTF-8" ?>
<OpenSimDocument Version="40600"><ScaleTool name="manual"><mass>{mass}</mass>
<GenericModelMaker><model_file>Rajagopal_2015.osim</model_file></GenericModelMaker>
<ModelScaler><apply>true</apply><scaling_order> manualScale</scaling_order>
<ScaleSet><objects>{scales}</objects><groups/></ScaleSet>
<preserve_mass_distribution>{'true' if preserve else 'false'}</preserve_mass_distribution>
<output_model_file>scaled.osim</output_model_file><output_scale_file>applied.xml</output_scale_file>
</ModelScaler></ScaleTool></OpenSimDocument>
"""
    p = folder / "setup.xml"
    p.write_text(text)
    return p


@pytest.mark.parametrize("preserve, mass", [(False, -1.0), (True, 80.0), (False, 65.0)])
def test_non_uniform_manual_scaling_matches_opensim(tmp_path, opensim, preserve, mass):
    from imukin.calibration.scale import run_scale_setup
    ref_dir, my_dir = tmp_path / "opensim", tmp_path / "imukin"
    assert opensim.ScaleTool(str(_manual_setup(ref_dir, preserve, mass))).run()
    run_scale_setup(_manual_setup(my_dir, preserve, mass))
    a = ET.parse(my_dir / "scaled.osim").getroot()
    b = ET.parse(ref_dir / "scaled.osim").getroot()

    def nums(root, tag, prop):
        return {(e.get("name"), k): np.array([float(v) for v in (e.findtext(prop) or "").split()])
                for k, e in enumerate(root.iter(tag))}

    checked = 0
    for tag, prop, tol in (("Body", "mass", 1e-9), ("Body", "inertia", 1e-9), ("Body", "mass_center", 1e-12),
                           ("PhysicalOffsetFrame", "translation", 1e-12), ("WrapCylinder", "radius", 1e-12),
                           ("WrapCylinder", "length", 1e-12), ("WrapCylinder", "translation", 1e-12),
                           ("Mesh", "scale_factors", 1e-12), ("Marker", "location", 1e-12),
                           ("PathPoint", "location", 1e-12)):
        x, y = nums(a, tag, prop), nums(b, tag, prop)
        assert x.keys() == y.keys(), (tag, prop)
        for k in y:
            assert np.abs(x[k] - y[k]).max() <= tol, (tag, prop, k, x[k], y[k])
            checked += 1
    assert checked > 200
    # the kinematics: every frame in ground in random poses, through OpenSim, both models
    rng = np.random.default_rng(3)
    ma, mb = opensim.Model(str(my_dir / "scaled.osim")), opensim.Model(str(ref_dir / "scaled.osim"))
    sa, sb = ma.initSystem(), mb.initSystem()
    worst = 0.0
    for _ in range(3):
        for ca, cb in zip(ma.getCoordinateSet(), mb.getCoordinateSet()):
            v = float(rng.uniform(-0.3, 0.3))
            ca.setValue(sa, v, False)
            cb.setValue(sb, v, False)
        ma.assemble(sa)
        mb.assemble(sb)
        for fa, fb in zip(ma.getBodySet(), mb.getBodySet()):
            pa, pb = fa.getPositionInGround(sa), fb.getPositionInGround(sb)
            worst = max(worst, max(abs(pa[i] - pb[i]) for i in range(3)))
    assert worst < 1e-9, worst
    if mass > 0:
        assert abs(ma.getTotalMass(sa) - mass) < 1e-9
    assert (my_dir / "applied.xml").read_text() == (ref_dir / "applied.xml").read_text()


def test_measurement_axes_and_mass_distribution_match_opensim(tmp_path, opensim):
    """A measurement on some axes only (torso: X Y), manual scales after it, masses scaled with the volume."""
    from imukin.calibration.scale import run_scale_setup

    def edit(t):
        t = t.replace("<axes> X Y Z </axes>", "<axes> X Y </axes>", 1)   # the torso's BodyScale
        t = t.replace("<preserve_mass_distribution> true", "<preserve_mass_distribution> false")
        return t.replace("<MarkerPlacer name=\"\">\n\t\t\t<!--Whether or not to use the marker placer during "
                         "scale-->\n\t\t\t<apply> true", "<MarkerPlacer name=\"\">\n\t\t\t<apply> false")
    ref_dir, my_dir = tmp_path / "opensim", tmp_path / "imukin"
    setup_ref = _write_setup(ref_dir, edit)
    assert "<apply> false" in setup_ref.read_text() and "<axes> X Y </axes>" in setup_ref.read_text()
    opensim.ScaleTool(str(setup_ref)).run()   # False: MarkerPlacer's processModel "fails" when not applied
    assert (ref_dir / "subject01_scaledOnly.osim").exists()
    res = run_scale_setup(_write_setup(my_dir, edit))
    assert res.placement is None and res.scales["torso"][2] == 1.0 != res.scales["torso"][0]
    name = "subject01_scaleSet_applied.xml"
    assert (my_dir / name).read_text() == (ref_dir / name).read_text()
    a = {b.get("name"): b for b in ET.parse(my_dir / "subject01_scaledOnly.osim").getroot().iter("Body")}
    b = {b.get("name"): b for b in ET.parse(ref_dir / "subject01_scaledOnly.osim").getroot().iter("Body")}
    for k in b:
        for prop in ("mass", "inertia", "mass_center"):
            x = np.array([float(v) for v in a[k].findtext(prop).split()])
            y = np.array([float(v) for v in b[k].findtext(prop).split()])
            assert np.abs(x - y).max() < 1e-9, (k, prop, x, y)


def test_max_marker_movement_warns_per_marker_in_file_units(tmp_path):
    """max_marker_movement is compared in the marker file's units (mm here), per axis, over the averaged
    frames (OpenSim's MarkerData::averageFrames); every marker above it is named."""
    from imukin.calibration.scale import run_scale_setup
    from imukin.io.markers import read_trc

    def edit(t):
        t = t.replace("<time_range>       1.00000000       1.01000000 </time_range>", "<time_range> 1 2 </time_range>")
        return t.replace("<max_marker_movement>      -1.00000000", "<max_marker_movement> 2")
    setup = _write_setup(tmp_path, edit)
    with pytest.warns(UserWarning) as w:
        run_scale_setup(setup, write=False)
    warned = {re.search(r"marker (\S+) moves", str(x.message)).group(1) for x in w if " moves " in str(x.message)}
    # independent: the raw file's mm numbers, frames 60..120 (1.0 s to 2.0 s at 60 Hz)
    tab = read_trc(GAIT / "subject01_static.trc")
    raw = tab.positions_m[60:121] * 1000.0
    span = (np.nanmax(raw, axis=0) - np.nanmin(raw, axis=0)).max(axis=1)
    expect = {n for n, s in zip(tab.names, span) if s > 2.0}
    assert warned == expect and 0 < len(expect) < len(tab.names), (warned, expect)


def test_time_range_past_the_data_warns_and_uses_the_frames_inside(tmp_path):
    from imukin.calibration.scale import run_scale_setup
    from imukin.io.markers import read_trc
    setup = _write_setup(tmp_path, lambda t: t.replace(
        "<time_range>       1.00000000       2.00000000 </time_range>", "<time_range> 4 10 </time_range>"))
    with pytest.warns(UserWarning, match=r"ModelScaler: <time_range> 4-10 s reaches past the marker data"):
        res = run_scale_setup(setup, write=False)
    t = read_trc(GAIT / "subject01_static.trc").time_s
    frames = len(t) - np.flatnonzero(t <= 4.0)[-1]
    assert all(p[4] == frames for m in res.measurements for p in m.pairs), frames


def test_coordinate_task_from_file_equals_the_same_manual_value(tmp_path):
    """A from_file task reads the coordinate file (degrees -> radians) at the static pose's time: a constant
    column of 5 deg gives the pose a manual_value of 5 deg in radians gives."""
    from imukin.calibration.scale import run_scale_setup
    task = ('<IKCoordinateTask name="lumbar_extension">', "<value_type> manual_value </value_type>")

    def manual(t):
        i = t.index(task[0])
        j = t.index("<value>", i)
        k = t.index("</value>", j)
        return t[:j] + f"<value> {float(np.deg2rad(5.0))!r} " + t[k:]

    def from_file(t):
        i = t.index(task[0])
        j = t.index(task[1], i)
        t = t[:j] + "<value_type> from_file </value_type>" + t[j + len(task[1]):]
        return t.replace("<coordinate_file> </coordinate_file>", "<coordinate_file> coords.mot </coordinate_file>")
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "coords.mot").write_text("coords\nversion=1\nnRows=3\nnColumns=2\ninDegrees=yes\nendheader\n"
                                               "time\tlumbar_extension\n0\t5\n1\t5\n2\t5\n")
    ra = run_scale_setup(_write_setup(tmp_path / "a", manual), write=False)
    rb = run_scale_setup(_write_setup(tmp_path / "b", from_file), write=False)
    k = ra.placement.coordinate_names.index("lumbar_extension")
    assert abs(ra.placement.q[k]) > 0.01   # the task pulls it off 0
    assert np.abs(ra.placement.q - rb.placement.q).max() < 1e-9


def test_missing_files_and_a_marker_absent_from_the_whole_trial(tmp_path, capsys):
    # model file missing
    setup = _write_setup(tmp_path / "a", lambda t: t.replace("gait2354_simbody.osim", "nothere.osim"))
    rc, _, err = _cli(["opensim", "scale", setup], capsys)
    assert rc == 2 and "nothere.osim" in _error_line(err) and "not found" in err
    # marker file missing
    setup = _write_setup(tmp_path / "b", lambda t: t.replace("subject01_static.trc", "nothere.trc"))
    rc, _, err = _cli(["opensim", "scale", setup], capsys)
    assert rc == 2 and "nothere.trc" in _error_line(err) and "not found" in err
    # a measured marker that is NaN in every frame of the range
    from imukin.io.markers import read_trc, write_trc
    import dataclasses
    tab = read_trc(need(GAIT / "subject01_static.trc"))
    pos = tab.positions_m.copy()
    pos[:, tab.names.index("R.Heel")] = np.nan
    (tmp_path / "c").mkdir()
    write_trc(dataclasses.replace(tab, positions_m=pos), tmp_path / "c" / "static.trc")
    setup = _write_setup(tmp_path / "c", lambda t: t.replace("subject01_static.trc", "static.trc"))
    rc, _, err = _cli(["opensim", "scale", setup], capsys)
    line = _error_line(err)
    assert rc == 2 and "measurement 'foot'" in line and "R.Heel" in line and "never both present" in line, line
    _only_inputs(tmp_path / "c")


def test_fixed_markers_stay_and_unfixed_ones_land_on_the_data(tmp_path):
    """fixed=true markers keep their scaled location; every other one sits on its averaged data position."""
    from imukin.calibration.scale import average_markers, run_scale_setup
    from imukin.io.markers import read_trc
    from imukin.model import load_osim
    ms = need(GAIT / "gait2354_Scale_MarkerSet.xml").read_text()
    i = ms.index('<Marker name="R.ASIS">')
    j = ms.index("<fixed>", i)
    k = ms.index("</fixed>", j)
    (tmp_path / "ms.xml").write_text(ms[:j] + "<fixed> true " + ms[k:])
    setup = _write_setup(tmp_path, lambda t: t.replace("gait2354_Scale_MarkerSet.xml", "ms.xml"))
    res = run_scale_setup(setup)
    scaled = load_osim(tmp_path / "subject01_scaledOnly.osim")
    placed = load_osim(tmp_path / "subject01_simbody.osim")
    assert np.array_equal(placed.marker("R.ASIS").location_m, scaled.marker("R.ASIS").location_m)
    assert "R.ASIS" not in res.placement.moved_m and len(res.placement.moved_m) == len(placed.markers) - 1
    tab = read_trc(GAIT / "subject01_static.trc")
    pose = average_markers(tab, 1.0, 1.01)
    q = res.placement.q[None, :]
    names = [m.name for m in placed.markers if m.name != "R.ASIS"]
    x = placed.marker_positions(q, names)[0]
    assert np.abs(x - pose[[tab.names.index(n) for n in names]]).max() < 1e-12


def test_wrapping_path_forces_are_named_not_silently_scaled():
    """A path that wraps (non-empty PathWrapSet) cannot be measured here: its force keeps its lengths, and a
    warning names it (OpenSim would scale by the wrapped length); the other muscles are scaled."""
    from imukin.model import load_osim
    from imukin.model.scale import scale_model_tree
    root = load_osim(need(GAIT / "gait2354_simbody.osim")).tree
    m = next(f for f in root.iter("Thelen2003Muscle") if f.get("name") == "glut_max1_r")
    objs = m.find("GeometryPath/PathWrapSet/objects")
    pw = ET.SubElement(objs, "PathWrap", name="pw")
    ET.SubElement(pw, "wrap_object").text = "somecylinder"
    s = {b: np.full(3, 1.1) for b in ("pelvis", "femur_r")}
    with pytest.warns(UserWarning, match=r"1 path forces wrap over wrap objects \(glut_max1_r\)"):
        out = scale_model_tree(root, s, preserve_mass_distribution=True)
    get = {f.get("name"): float(f.findtext("optimal_fiber_length")) for f in out.iter("Thelen2003Muscle")}
    before = {f.get("name"): float(f.findtext("optimal_fiber_length")) for f in root.iter("Thelen2003Muscle")}
    assert get["glut_max1_r"] == before["glut_max1_r"]
    assert get["glut_max2_r"] != before["glut_max2_r"]   # pelvis -> femur_r: scaled by 1.1 exactly
    assert abs(get["glut_max2_r"] / before["glut_max2_r"] - 1.1) < 1e-12


def test_sets_in_other_files_read_as_inline(tmp_path):
    """<MeasurementSet file="..."/> and <IKTaskSet file="..."/> (OpenSim reads sets from files): the same results
    as the sets inline; a misspelt element inside such a file is named with that file and line."""
    from imukin.calibration.scale import run_scale_setup
    base = _setup_text()

    def cut(t, tag):
        i = t.index(f"<{tag} ")
        j = t.index(f"</{tag}>", i) + len(f"</{tag}>")
        return t[:i] + f'<{tag} file="{tag}.xml"/>' + t[j:], t[i:j]
    t, ms = cut(base, "MeasurementSet")
    t, ik = cut(t, "IKTaskSet")
    d = tmp_path / "ext"
    d.mkdir()
    (d / "MeasurementSet.xml").write_text(f'<?xml version="1.0"?>\n<OpenSimDocument Version="40000">{ms}</OpenSimDocument>')
    (d / "IKTaskSet.xml").write_text(f'<?xml version="1.0"?>\n<OpenSimDocument Version="40000">{ik}</OpenSimDocument>')
    a = run_scale_setup(_write_setup(d, lambda _: t), write=False)
    b = run_scale_setup(_write_setup(tmp_path / "inline"), write=False)
    assert all(np.array_equal(a.scales[k], b.scales[k]) for k in b.scales)
    assert np.array_equal(a.placement.q, b.placement.q)
    (d / "IKTaskSet.xml").write_text((d / "IKTaskSet.xml").read_text().replace("<weight>", "<wieght>", 1)
                                     .replace("</weight>", "</wieght>", 1))
    from imukin.errors import ConfigError
    with pytest.raises(ConfigError, match=r"IKTaskSet\.xml:\d+: unknown element <wieght>.*did you mean <weight>"):
        run_scale_setup(d / "setup.xml", write=False)


def test_a_setup_naming_no_outputs_says_so(tmp_path):
    from imukin.calibration.scale import run_scale_setup

    def edit(t):
        for tag in ("output_model_file", "output_scale_file", "output_motion_file", "output_marker_file"):
            t = re.sub(rf"<{tag}>[^<]*</{tag}>", f"<{tag}> Unassigned </{tag}>", t)
        return t
    with pytest.warns(UserWarning, match="names no output file"):
        res = run_scale_setup(_write_setup(tmp_path, edit))
    assert res.written == [] and res.placement is not None
    _only_inputs(tmp_path)


def test_placer_range_between_two_frames_is_named(tmp_path):
    from imukin.calibration.scale import run_scale_setup
    setup = _write_setup(tmp_path, lambda t: t.replace(
        "<time_range>       1.00000000       1.01000000 </time_range>", "<time_range> 1.001 1.002 </time_range>"))
    with pytest.warns(UserWarning, match=r"no frame lies in 1.001-1.002 s; the static pose is solved on the frame at 1 s"):
        res = run_scale_setup(setup, write=False)
    assert res.placement is not None and np.isfinite(res.placement.q).all()


@pytest.mark.parametrize("old, new, at", [
    ("<markers> R.ASIS L.ASIS </markers>", "<markers> R.ASIS L.ASIZ </markers>", "<markers> R.ASIS L.ASIZ"),
    ('<BodyScale name="femur_l">', '<BodyScale name="femur_ll">', '<BodyScale name="femur_ll">'),
])
def test_measurement_error_points_at_the_wrong_child(tmp_path, capsys, old, new, at):
    """A marker pair naming an absent marker, a BodyScale naming a misspelt body: the error's line is that
    element's (found here by its text), not its <Measurement>'s."""
    setup = _write_setup(tmp_path, lambda t: t.replace(old, new))
    want = next(k + 1 for k, ln in enumerate(setup.read_text().splitlines()) if at in ln)
    rc, out, err = _cli(["opensim", "scale", setup], capsys)
    assert rc == 2
    line = _error_line(err)
    assert f"{setup}:{want}:" in line, (want, line)
    _only_inputs(tmp_path)


def test_scale_solver_option_is_recorded(tmp_path, capsys):
    """--solver exact|opensim picks MarkerPlacer's static-pose solve; the JSON and the summary name it; a wrong
    value is refused (CLI: argparse, exit 2; API: ConfigError) before anything is written."""
    from imukin.calibration.scale import run_scale_setup
    from imukin.errors import ConfigError
    setup = _write_setup(tmp_path / "a")
    rc, out, err = _cli(["opensim", "scale", setup, "--solver", "exact", "--json"], capsys)
    assert rc == 0, err
    assert json.loads(out)["placement"]["solver"] == "exact (the minimum)"
    setup = _write_setup(tmp_path / "b")
    rc, out, err = _cli(["opensim", "scale", setup], capsys)
    assert rc == 0, err
    assert "static pose solver: opensim (Simbody's L-BFGS, accuracy 0.0001, as OpenSim's MarkerPlacer)" in out
    setup = _write_setup(tmp_path / "c")
    with pytest.raises(SystemExit) as ex:
        _cli(["opensim", "scale", setup, "--solver", "lbfgs"], capsys)
    assert ex.value.code == 2 and "invalid choice: 'lbfgs'" in capsys.readouterr().err
    with pytest.raises(ConfigError, match="MarkerPlacer solver must be one of opensim, exact"):
        run_scale_setup(setup, solver="lbfgs")
    _only_inputs(tmp_path / "c")


def test_results_dir_takes_every_output_and_a_clash_names_the_way_out(tmp_path, capsys):
    """--results-dir DIR writes every output the setup names into DIR under its own name (the setup's folder is
    left as it was); run again, the clash is refused with advice that works (-o alone moves only the model)."""
    setup = _write_setup(tmp_path / "s")
    rc, out, err = _cli(["opensim", "scale", setup, "--results-dir", tmp_path / "res"], capsys)
    assert rc == 0, err
    made = sorted(p.name for p in (tmp_path / "res").iterdir())
    assert made == sorted(["subject01_simbody.osim", "subject01_scaleSet_applied.xml", "subject01_static_output.mot",
                           "subject01_markers_placed.xml", "subject01_scaledOnly.osim"]), made
    _only_inputs(tmp_path / "s")
    rc, out, err = _cli(["opensim", "scale", setup, "--results-dir", tmp_path / "res"], capsys)
    assert rc == 2 and "--results-dir" in _error_line(err) + err
