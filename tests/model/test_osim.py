"""Model loading and forward kinematics against OpenSim 4.6 itself."""

from __future__ import annotations

import numpy as np
import pytest
import xml.etree.ElementTree as ET

from imukin.errors import ModelError
from imukin.model import load_osim
from imukin.model.functions import parse_function
from tests.conftest import REFERENCE, SHARED, need


def _opensim_poses(osim, path, model, n=6, seed=0):
    om = osim.Model(str(path))
    s = om.initSystem()
    rng = np.random.default_rng(seed)
    cs = om.getCoordinateSet()
    worst_R = worst_p = 0.0
    for k in range(n):
        q = model.default_q + (rng.uniform(-0.6, 0.6, len(model.coordinates)) if k else 0)
        for i, c in enumerate(model.coordinates):
            if c.clamped:
                q[i] = np.clip(q[i], *c.range)
            if c.locked:
                q[i] = c.default
        q = model.complete(q)
        for i, c in enumerate(model.coordinates):
            cs.get(c.name).setValue(s, q[i], False)
        om.realizePosition(s)
        R, p = model.forward_kinematics(q[None])
        for j, node in enumerate(model.nodes):
            if node.kind == "ground":
                continue
            X = osim.PhysicalFrame.safeDownCast(om.getComponent(node.path)).getTransformInGround(s)
            Ro = np.array([[X.R().get(a, b) for b in range(3)] for a in range(3)])
            po = np.array([X.p().get(a) for a in range(3)])
            worst_R = max(worst_R, np.abs(Ro - R[0, j]).max())
            worst_p = max(worst_p, np.abs(po - p[0, j]).max())
    return worst_R, worst_p


@pytest.mark.parametrize("rel", ["opensense_reference/Rajagopal_2015_calibrated.osim",
                                 "gait2354/subject01_simbody.osim"])
def test_forward_kinematics_matches_opensim(opensim, rel):
    path = need(SHARED / rel)
    model = load_osim(path)
    wR, wp = _opensim_poses(opensim, path, model)
    assert wR < 1e-9 and wp < 1e-9


def test_rajagopal_structure():
    m = load_osim(need(REFERENCE / "Rajagopal_2015_calibrated.osim"))
    assert len(m.coordinates) == 39 and len(m.couplers) == 2
    assert m.coordinates[m.coord_index("subtalar_angle_r")].locked
    assert m.coordinates[m.coord_index("pelvis_tx")].motion_type == "translational"
    q = m.default_q.copy()
    q[m.coord_index("knee_angle_r")] = 0.7
    assert m.complete(q)[m.coord_index("knee_angle_r_beta")] == pytest.approx(0.7)


@pytest.mark.parametrize("tag", ["SimmSpline", "PiecewiseLinearFunction"])
def test_spline_functions_match_opensim(opensim, tag):
    x = np.array([0, 0.17, 0.35, 0.52, 0.7, 0.87, 1.05, 1.22, 1.4, 1.57])
    y = np.sin(3 * x) + x ** 2
    el = ET.fromstring(f"<{tag}><x>{' '.join(map(str, x))}</x><y>{' '.join(map(str, y))}</y></{tag}>")
    f = parse_function(el, "test")
    o = getattr(opensim, tag)()
    for a, b in zip(x, y):
        o.addPoint(a, b)
    u = np.linspace(-0.5, 2.2, 300)  # includes extrapolation on both sides
    ref = np.array([o.calcValue(opensim.Vector(1, v)) for v in u])
    dref = np.array([o.calcDerivative(opensim.StdVectorInt([0]), opensim.Vector(1, v)) for v in u])
    np.testing.assert_allclose(f(u), ref, atol=1e-12)
    np.testing.assert_allclose(f.derivative(u), dref, atol=1e-10)


def test_polynomial_matches_opensim(opensim):
    o = opensim.PolynomialFunction(opensim.Vector([1.0, -2.0, 3.0, 4.0]))
    f = parse_function(ET.fromstring("<PolynomialFunction><coefficients>1 -2 3 4</coefficients></PolynomialFunction>"), "t")
    u = np.linspace(-3, 3, 50)
    np.testing.assert_allclose(f(u), [o.calcValue(opensim.Vector(1, v)) for v in u], atol=1e-12)


def _tiny(joint_xml: str, extra: str = "") -> str:
    return f"""<?xml version="1.0"?><OpenSimDocument Version="40000"><Model name="t"><Ground name="ground"/>
    <BodySet><objects><Body name="a"><mass>1</mass><mass_center>0 0 0</mass_center></Body></objects></BodySet>
    <JointSet><objects>{joint_xml}</objects></JointSet>{extra}</Model></OpenSimDocument>"""


def test_unsupported_joint_is_named(tmp_path):
    p = tmp_path / "m.osim"
    p.write_text(_tiny('<EllipsoidJoint name="ell"><socket_parent_frame>/ground</socket_parent_frame>'
                       '<socket_child_frame>/bodyset/a</socket_child_frame></EllipsoidJoint>'))
    with pytest.raises(ModelError, match="EllipsoidJoint") as e:
        load_osim(p)
    assert str(p) in str(e.value)


def test_unsupported_constraint_is_named(tmp_path):
    p = tmp_path / "m.osim"
    p.write_text(_tiny('<WeldJoint name="w"><socket_parent_frame>/ground</socket_parent_frame>'
                       '<socket_child_frame>/bodyset/a</socket_child_frame></WeldJoint>',
                       '<ConstraintSet><objects><PointConstraint name="pc"><isEnforced>true</isEnforced>'
                       '</PointConstraint></objects></ConstraintSet>'))
    with pytest.raises(ModelError, match="PointConstraint"):
        load_osim(p)


def test_missing_and_broken_files(tmp_path):
    with pytest.raises(ModelError, match="not found"):
        load_osim(tmp_path / "nope.osim")
    p = tmp_path / "bad.osim"
    p.write_text("<OpenSimDocument><Model>")
    with pytest.raises(ModelError, match="XML"):
        load_osim(p)


def test_markers_match_opensim_in_random_poses(opensim):
    """Model markers (OpenSim 4 MarkerSet) in ground against OpenSim's Marker::getLocationInGround."""
    path = need(SHARED / "gait2354/subject01_simbody.osim")
    model = load_osim(path)
    assert len(model.markers) == 39 and model.marker("R.ASIS").frame == "/bodyset/pelvis"
    om = opensim.Model(str(path))
    s = om.initSystem()
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(4):
        q = model.complete(np.clip(model.default_q + rng.uniform(-0.5, 0.5, len(model.coordinates)),
                                   [c.range[0] for c in model.coordinates], [c.range[1] for c in model.coordinates]))
        for i, c in enumerate(model.coordinates):
            om.getCoordinateSet().get(c.name).setValue(s, q[i], False)
        om.realizePosition(s)
        P = model.marker_positions(q[None])[0]
        for k, m in enumerate(model.markers):
            worst = max(worst, np.abs(om.getMarkerSet().get(m.name).getLocationInGround(s).to_numpy() - P[k]).max())
    assert worst < 1e-12


def test_marker_set_file_replaces_and_names_unknown_bodies(tmp_path):
    from imukin.model.osim import load_marker_set
    generic = load_osim(need(SHARED / "gait2354/gait2354_simbody.osim"))
    assert generic.markers == []
    with_set = load_marker_set(need(SHARED / "gait2354/gait2354_Scale_MarkerSet.xml"), generic)
    assert len(with_set.markers) == 39
    np.testing.assert_array_equal(with_set.marker("Sternum").location_m, [0.07, 0.3, 0.0])
    bad = tmp_path / "bad.xml"
    bad.write_text('<OpenSimDocument Version="20302"><MarkerSet><objects><Marker name="X"><body>femur_x</body>'
                   '<location>0 0 0</location></Marker></objects></MarkerSet></OpenSimDocument>')
    with pytest.raises(ModelError, match="femur_x"):
        load_marker_set(bad, generic)
    with pytest.raises(ModelError, match="closest: Sternum"):
        with_set.marker("Sternun")
