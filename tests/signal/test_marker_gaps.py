"""Marker gap filling (imukin.signal.markers): analytic cases where each method must be exact, the limits
(ends, too long, too few donors) that must leave NaN and say why, segments.toml, and real trials with cut
gaps compared against the withheld true positions."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from imukin.errors import ConfigError, InputError
from imukin.io.markers import read_trc
from imukin.signal.markers import (
    GapFillResult, PcaSettings, fill_gaps, fill_pattern, fill_pca, fill_rigid, fill_spline, read_segments,
)
from tests.conftest import ROOT, SHARED, need

RATE = 100.0


def _cubic_markers(n=200, m=4):
    t = np.arange(n) / RATE
    return np.stack([np.stack([1 + 2 * t - 3 * t ** 2 + t ** 3 + k, 0.3 * t ** 3 - t + 0.1 * k,
                               0.5 * t ** 2 - 0.2 * k * t], axis=1) for k in range(m)], axis=1)


def _rigid_cluster(n=300, seed=1):
    """(n, 5, 3): a rigid body of 5 markers (marker 0 the target) turning and translating; the rotations
    and translations are known, so every marker is R(t) @ local + p(t)."""
    rng = np.random.default_rng(seed)
    local = rng.normal(scale=0.08, size=(5, 3))
    t = np.arange(n) / RATE
    rot = Rotation.from_rotvec(np.column_stack([np.sin(2 * t), 0.7 * np.cos(1.3 * t), 1.5 * t]))
    trans = np.column_stack([t, 0.2 * np.sin(3 * t), 1.0 + 0.1 * t ** 2])
    return np.stack([rot.apply(local[k]) + trans for k in range(5)], axis=1)


# ------------------------------------------------------------------------------------------ spline

def test_spline_exact_on_a_cubic_and_limits_left_nan():
    true = _cubic_markers()
    p = true.copy()
    p[50:65, 1] = np.nan  # 15 frames: filled
    p[:5, 2] = np.nan  # at the start: never extrapolated
    p[195:, 0] = np.nan  # at the end
    p[100:150, 3] = np.nan  # 50 frames: too long
    out = fill_spline(p, max_gap_frames=20)
    np.testing.assert_allclose(out[50:65, 1], true[50:65, 1], atol=1e-12)
    assert np.isnan(out[:5, 2]).all() and np.isnan(out[195:, 0]).all() and np.isnan(out[100:150, 3]).all()
    np.testing.assert_array_equal(out[~np.isnan(p)], p[~np.isnan(p)])  # present samples untouched

    r = fill_gaps(p, method="spline", max_gap_frames=20, rate_hz=RATE, names=["a", "b", "c", "d"])
    assert isinstance(r, GapFillResult)
    got = {(g.marker, g.first_frame, g.last_frame, g.n_frames, g.method) for g in r.gaps}
    assert got == {("b", 50, 64, 15, "spline"), ("c", 0, 4, 5, "unfilled"), ("a", 195, 199, 5, "unfilled"),
                   ("d", 100, 149, 50, "unfilled")}
    why = {g.marker: g.detail for g in r.unfilled}
    assert "start" in why["c"] and "end" in why["a"] and "max_gap_frames=20" in why["d"]
    assert r.by_method["spline"] == 1 and r.by_method["unfilled"] == 3 and r.missing_frames == 60
    assert [g.duration_s for g in r.gaps if g.marker == "b"] == [pytest.approx(0.15)]
    with pytest.raises(ValueError):
        r.positions[0, 0, 0] = 1.0  # the result is read-only


def test_spline_max_gap_is_inclusive_and_partial_nan_is_missing():
    true = _cubic_markers(m=1)
    p = true.copy()
    p[40:60, 0] = np.nan  # exactly 20
    p[100, 0, 1] = np.nan  # one coordinate: the marker is missing there
    out = fill_spline(p, 20)
    np.testing.assert_allclose(out[40:60, 0], true[40:60, 0], atol=1e-12)
    np.testing.assert_allclose(out[100, 0], true[100, 0], atol=1e-12)
    assert np.isnan(fill_spline(p, 19)[40:60, 0]).all()


# ------------------------------------------------------------------------------------------ pattern

def test_pattern_exact_for_a_constant_and_a_linearly_drifting_offset():
    rng = np.random.default_rng(3)
    n = 200
    donor = np.cumsum(rng.normal(scale=0.01, size=(n, 3)), axis=0)  # a random walk: no spline could follow it
    drift = np.outer(np.arange(n) / n, [0.02, -0.01, 0.005])
    p = np.stack([donor + [0.1, 0.2, -0.05], donor, donor + [0.3, 0, 0] + drift], axis=1)
    true = p.copy()
    p[60:120, 0] = np.nan
    p[30:90, 2] = np.nan
    out = fill_pattern(p, 0, 1)
    np.testing.assert_allclose(out[60:120, 0], true[60:120, 0], atol=1e-12)
    out = fill_pattern(out, 2, 1)
    np.testing.assert_allclose(out[30:90, 2], true[30:90, 2], atol=1e-12)


def test_pattern_needs_the_donor_through_the_gap_and_not_at_ends():
    p = _cubic_markers(m=2)
    p[50:70, 0] = np.nan
    p[60, 1] = np.nan  # donor lost inside the gap
    p[:10, 1] = np.nan
    p[:5, 0] = np.nan  # target's gap at the start
    out = fill_pattern(p, 0, 1)
    assert np.isnan(out[50:70, 0]).all() and np.isnan(out[:5, 0]).all()
    with pytest.raises(InputError, match="same marker"):
        fill_pattern(p, 1, 1)


# ------------------------------------------------------------------------------------------ rigid

def test_rigid_exact_on_a_moving_rigid_cluster():
    true = _rigid_cluster()
    p = true.copy()
    p[80:200, 0] = np.nan  # 120 frames
    p[100:130, 3] = np.nan  # a donor lost for part of the gap: 3 remain
    out = fill_rigid(p, 0, [1, 2, 3, 4])
    np.testing.assert_allclose(out[80:200, 0], true[80:200, 0], atol=1e-10)


def test_rigid_reflection_guard_with_three_donors():
    """Three donors are always coplanar: without the det guard the SVD's free third axis may reflect the
    target through their plane. The target lies well off that plane, so a reflection would be seen."""
    true = _rigid_cluster(seed=7)
    p = true[:, :4].copy()
    p[20:280, 0] = np.nan
    out = fill_rigid(p, 0, [1, 2, 3])
    np.testing.assert_allclose(out[20:280, 0], true[20:280, 0], atol=1e-10)


def test_rigid_limits_too_few_collinear_and_ends():
    true = _rigid_cluster()
    p = true.copy()
    p[50:60, 0] = np.nan
    p[55, 1:3] = np.nan  # only 2 donors in frame 55
    assert np.isnan(fill_rigid(p, 0, [1, 2, 3, 4])[50:60, 0]).all()
    r = fill_gaps(p, method="rigid", segments={"body": ["m0", "m1", "m2", "m3", "m4"]}, rate_hz=RATE,
                  names=[f"m{k}" for k in range(5)])
    g = [g for g in r.gaps if g.marker == "m0"][0]
    assert g.method == "unfilled" and "frame 55" in g.detail

    # collinear donors: no rotation about their line is defined
    line = np.zeros((40, 4, 3))
    line[:, :, 0] = np.arange(4)[None, :] * 0.1 + np.linspace(0, 1, 40)[:, None]
    line[:, 0, 1] = 0.05  # the target off the line
    line[10:20, 0] = np.nan
    assert np.isnan(fill_rigid(line, 0, [1, 2, 3])[10:20, 0]).all()

    q = true.copy()
    q[:30, 0] = np.nan
    assert np.isnan(fill_rigid(q, 0, [1, 2, 3, 4])[:30, 0]).all()
    np.testing.assert_allclose(fill_rigid(q, 0, [1, 2, 3, 4], fill_ends=True)[:30, 0], true[:30, 0], atol=1e-10)
    with pytest.raises(InputError, match="at least 3"):
        fill_rigid(q, 0, [1, 2])


# ------------------------------------------------------------------------------------------ PCA

def test_pca_exact_on_rank_deficient_data():
    """12 markers driven by 3 latent signals (rank 3 plus a constant): the target's gap is reconstructed
    exactly from the others."""
    rng = np.random.default_rng(5)
    n, m = 400, 12
    t = np.arange(n) / RATE
    z = np.column_stack([np.sin(2 * np.pi * 0.9 * t), np.cos(2 * np.pi * 0.37 * t + 1), np.sin(2 * np.pi * 1.7 * t) * 0.8])
    mix = rng.normal(scale=0.1, size=(3, m * 3))
    base = rng.normal(scale=0.3, size=m * 3)
    true = (base + z @ mix).reshape(n, m, 3)
    p = true.copy()
    p[100:220, 4] = np.nan  # 120 frames
    p[300:340, 9] = np.nan  # a second marker's gap elsewhere
    out = fill_pca(p)
    np.testing.assert_allclose(out[100:220, 4], true[100:220, 4], atol=1e-9)
    np.testing.assert_allclose(out[300:340, 9], true[300:340, 9], atol=1e-9)


def test_pca_limits_reported():
    true = _rigid_cluster()
    p = true.copy()
    p[10:290, 0] = np.nan  # leaves 20 training frames: enough at min_frames=20 ...
    r = fill_gaps(p, method="pca", rate_hz=RATE)
    assert r.gaps[0].method == "pca"
    r = fill_gaps(p, method="pca", rate_hz=RATE, pca=PcaSettings(min_frames=21))  # ... not at 21
    assert r.gaps[0].method == "unfilled" and "only 20 frame(s)" in r.gaps[0].detail
    q = true.copy()
    q[50:60, 0] = np.nan
    q[55, 1:3] = np.nan  # only 2 markers present throughout the gap
    r = fill_gaps(q, method="pca", rate_hz=RATE)
    g = [g for g in r.gaps if g.marker_index == 0][0]
    assert g.method == "unfilled" and "only 2 other marker(s)" in g.detail


# ------------------------------------------------------------------------------------------ auto

def test_auto_chains_spline_rigid_pattern_pca_and_reports_each_gap():
    rng = np.random.default_rng(11)
    true = _rigid_cluster(n=300)
    n = true.shape[0]
    walk = np.cumsum(rng.normal(scale=0.005, size=(n, 3)), axis=0)
    extra = np.stack([walk, walk + [0.05, 0.0, 0.0]], axis=1)  # a second "segment" of 2 markers
    names = ["t", "a", "b", "c", "d", "p", "q"]
    p = np.concatenate([true, extra], axis=1)
    full = p.copy()
    p[40:45, 0] = np.nan  # short: spline
    p[100:160, 0] = np.nan  # long, on a 5-marker segment: rigid
    p[100:160, 5] = np.nan  # long, 2-marker segment: pattern from q
    p[:8, 1] = np.nan  # at the start: stays NaN
    segs = {"body": ["t", "a", "b", "c", "d"], "pair": ["p", "q"]}
    r = fill_gaps(p, segments=segs, rate_hz=RATE, names=names)
    meth = {(g.marker, g.first_frame): g.method for g in r.gaps}
    assert meth == {("t", 40): "spline", ("t", 100): "rigid", ("p", 100): "pattern", ("a", 0): "unfilled"}
    np.testing.assert_allclose(r.positions[100:160, 0], full[100:160, 0], atol=1e-10)
    np.testing.assert_allclose(r.positions[100:160, 5], full[100:160, 5], atol=1e-12)
    assert [g.detail for g in r.gaps if g.marker == "p"] == ["donor q"]
    assert "start" in [g.detail for g in r.gaps if g.marker == "a"][0]
    assert r.summary().startswith("4 gap(s) in 3 marker(s): filled spline 1, rigid 1, pattern 1; unfilled 1")

    # without segments auto is spline then PCA
    r = fill_gaps(p, rate_hz=RATE, names=names)
    assert {(g.marker, g.first_frame): g.method for g in r.gaps}[("t", 100)] == "pca"


def test_bad_arguments_are_clear_errors():
    p = _cubic_markers()
    with pytest.raises(ConfigError, match="method='cubic' must be one of"):
        fill_gaps(p, method="cubic", rate_hz=RATE)
    with pytest.raises(ConfigError, match="needs segments"):
        fill_gaps(p, method="rigid", rate_hz=RATE)
    with pytest.raises(ConfigError, match="max_gap_frames"):
        fill_gaps(p, max_gap_frames=2.5, rate_hz=RATE)
    with pytest.raises(ConfigError, match="rate_hz"):
        fill_gaps(p, rate_hz=0)
    with pytest.raises(InputError, match=r"\(N, M, 3\)"):
        fill_gaps(p[:, :, :2], rate_hz=RATE)
    q = p.copy()
    q[3, 0, 0] = np.inf
    with pytest.raises(InputError, match="infinite"):
        fill_spline(q)
    with pytest.raises(InputError, match="duplicate marker names: a"):
        fill_gaps(p, rate_hz=RATE, names=["a", "a", "b", "c"])
    with pytest.raises(InputError, match="3 marker names for 4 markers"):
        fill_gaps(p, rate_hz=RATE, names=["a", "b", "c"])
    with pytest.raises(ConfigError, match=r"unknown marker\(s\) in the segments: 'R.ASIZ' \(closest: R.ASIS"):
        fill_gaps(p, segments={"pelvis": ["R.ASIZ", "L.ASIS"]}, rate_hz=RATE,
                  names=["R.ASIS", "L.ASIS", "V.Sacral", "X"])


# ------------------------------------------------------------------------------------------ segments.toml

def test_segments_toml(tmp_path):
    names = ["R.ASIS", "L.ASIS", "V.Sacral", "R.Heel"]
    f = tmp_path / "segments.toml"
    f.write_text('[segments]\npelvis = ["R.ASIS", "L.ASIS", "V.Sacral"]\n')
    assert read_segments(f, names) == {"pelvis": ("R.ASIS", "L.ASIS", "V.Sacral")}
    f.write_text('[segments]\npelvis = ["R.ASIS", "L.ASIS", "V.Sacrum"]\n')
    with pytest.raises(ConfigError, match=r"segments.toml: unknown marker\(s\) in the segments: 'V.Sacrum' "
                                          r"\(closest: V.Sacral\)"):
        read_segments(f, names)
    f.write_text('[segment]\npelvis = ["R.ASIS", "L.ASIS"]\n')
    with pytest.raises(ConfigError, match="unknown table.*segment"):
        read_segments(f, names)
    f.write_text('[segments]\npelvis = "R.ASIS"\n')
    with pytest.raises(ConfigError, match="list of marker names"):
        read_segments(f, names)
    f.write_text('[segments]\npelvis = ["R.ASIS", "R.ASIS"]\n')
    with pytest.raises(ConfigError, match="more than once"):
        read_segments(f, names)
    f.write_text('[segments\n')
    with pytest.raises(ConfigError, match="not valid TOML"):
        read_segments(f, names)
    with pytest.raises(ConfigError, match="not found"):
        read_segments(tmp_path / "nope.toml", names)


# ------------------------------------------------------------------------------------------ real trials

def _rmse_mm(a, b):
    return 1000 * float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=-1))))


def test_walk_trial_cut_gaps_filled_within_bounds():
    """gait2354 walk (60 Hz): gaps cut into markers of several segments, filled by auto with the gait2354
    segments, compared with the withheld positions. Bounds (the errors measured here and in
    benchmarks/bench_gapfill.py, with margin): spline gaps of 10 frames within 10 mm RMSE, a 60-frame foot gap (rigid)
    within 10 mm, a 60-frame thigh gap (pattern) within 50 mm, and PCA on a 60-frame gap within 10 mm."""
    table = read_trc(need(SHARED / "gait2354" / "subject01_walk1.trc"))
    names, rate, true = table.names, table.rate_hz, table.positions_m
    segs = read_segments(ROOT / "docs" / "segments_gait2354.toml", names)
    assert not np.isnan(true).any()
    cut = {"R.ASIS": (30, 40), "L.Shank.Front": (70, 80), "R.Heel": (40, 100), "L.Thigh.Front": (50, 110)}
    p = true.copy()
    for nm, (a, b) in cut.items():
        p[a:b, names.index(nm)] = np.nan
    r = fill_gaps(p, segments=segs, rate_hz=rate, names=names)
    meth = {g.marker: g.method for g in r.gaps}
    assert meth == {"R.ASIS": "spline", "L.Shank.Front": "spline", "R.Heel": "rigid", "L.Thigh.Front": "pattern"}
    err = {nm: _rmse_mm(r.positions[a:b, names.index(nm)], true[a:b, names.index(nm)]) for nm, (a, b) in cut.items()}
    assert err["R.ASIS"] < 10 and err["L.Shank.Front"] < 10, err
    assert err["R.Heel"] < 10 and err["L.Thigh.Front"] < 50, err
    j = names.index("L.Thigh.Front")
    q = true.copy()
    q[50:110, j] = np.nan
    assert _rmse_mm(fill_pca(q)[50:110, j], true[50:110, j]) < 10


def test_chain_trial_rigid_and_pca_against_withheld_positions():
    """The chain (30 Hz, 4 markers per segment, very rigid clusters): rows the authors filled with straight
    lines are set NaN (real gaps); gaps of 60 frames cut in clean stretches are filled by rigid within
    0.01 mm (the clusters are rigid to about 0.05 mm) and by PCA within 10 mm RMSE."""
    path = need(SHARED / "chain" / "trial1" / "omc.csv")
    with open(path) as f:
        f.readline(), f.readline()
        hdr = f.readline().strip().split(",")
        data = np.genfromtxt(f, delimiter=",", filling_values=np.nan)
    names = [f"seg{s}_marker{k}" for s in range(1, 6) for k in range(1, 5)]
    true = data[:, [[hdr.index(f"{nm}_{c}") for c in "xyz"] for nm in names]]
    occluded = np.zeros(len(data), bool)
    for s in range(1, 6):
        occluded |= np.isnan(data[:, hdr.index(f"seg{s}_quat_w")])
    assert occluded.any()  # the pre-filled occlusions are there
    p = true.copy()
    p[occluded] = np.nan
    segs = {f"seg{s}": names[4 * (s - 1):4 * s] for s in range(1, 6)}
    cuts = [(2, 520, 580), (9, 1100, 1160), (17, 1550, 1610)]
    for j, a, b in cuts:
        assert not occluded[a - 3:b + 3].any()
        p[a:b, j] = np.nan
    r = fill_gaps(p, method="rigid", segments=segs, rate_hz=30.0, names=names)
    for j, a, b in cuts:
        assert _rmse_mm(r.positions[a:b, j], true[a:b, j]) < 0.01
    q = fill_pca(p, targets=[j for j, _, _ in cuts])
    for j, a, b in cuts:
        assert _rmse_mm(q[a:b, j], true[a:b, j]) < 10
