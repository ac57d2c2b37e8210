import numpy as np
import pytest

from imukin.errors import InputError
from imukin.signal import fill_gaps

RATE = 100.0


def test_short_gap_filled_linear_exact_long_gap_flagged():
    t = np.arange(500) / RATE
    x = np.column_stack([2 * t + 1, -t])
    x[100:110] = np.nan  # 0.10 s
    x[300:360] = np.nan  # 0.60 s
    r = fill_gaps(x, RATE, max_gap_s=0.2)
    np.testing.assert_allclose(r.values[100:110], np.column_stack([2 * t + 1, -t])[100:110], atol=1e-12)
    assert np.isnan(r.values[300:360]).all()
    assert r.filled_mask[100:110].all() and r.filled_mask.sum() == 10
    assert [(g.start_s, g.duration_s, g.filled) for g in r.gaps] == [
        (pytest.approx(1.0), pytest.approx(0.1), True), (pytest.approx(3.0), pytest.approx(0.6), False)]
    assert "max_gap_s" in r.gaps[1].reason and r.n_missing == 60


def test_boundary_and_edges_not_extrapolated():
    x = np.arange(50, dtype=float)
    x[:3] = np.nan
    x[20:30] = np.nan  # exactly 0.10 s: filled at max_gap_s = 0.1
    x[-2:] = np.nan
    r = fill_gaps(x, RATE, 0.1)
    np.testing.assert_allclose(r.values[20:30], np.arange(20, 30), atol=1e-12)
    assert np.isnan(r.values[:3]).all() and np.isnan(r.values[-2:]).all()
    edge = [g for g in r.gaps if not g.filled]
    assert [(g.start_index, g.n_samples) for g in edge] == [(0, 3), (48, 2)]
    assert all("extrapolated" in g.reason for g in edge)


def test_cubic_fills_a_cubic_exactly():
    t = np.arange(200) / RATE
    x = t ** 3 - t
    x[80:85] = np.nan
    r = fill_gaps(x, RATE, 0.1, "cubic")
    np.testing.assert_allclose(r.values[80:85], (t ** 3 - t)[80:85], atol=1e-9)


def test_slerp_fill():
    t = np.arange(100) / RATE
    w = 3.0
    q = np.column_stack([np.cos(w * t / 2), 0 * t, 0 * t, np.sin(w * t / 2)])
    qn = q.copy()
    qn[40:45] = np.nan
    qn[46:] *= -1  # sign flip after the gap
    qn[70:90] = np.nan
    r = fill_gaps(qn, RATE, 0.1, "slerp")
    np.testing.assert_allclose(np.linalg.norm(r.values[np.isfinite(r.values[:, 0])], axis=1), 1, atol=1e-12)
    s = np.sign(np.einsum("ij,ij->i", r.values[40:45], q[40:45]))[:, None]
    np.testing.assert_allclose(r.values[40:45] * s, q[40:45], atol=1e-12)
    assert np.isnan(r.values[70:90]).all() and not r.gaps[1].filled
    ok = r.values[np.isfinite(r.values[:, 0])]
    assert np.all(np.einsum("ij,ij->i", ok[1:], ok[:-1]) > 0)


def test_errors():
    with pytest.raises(InputError, match="max_gap_s"):
        fill_gaps(np.zeros(10), RATE, -1)
    with pytest.raises(InputError, match="slerp"):
        fill_gaps(np.zeros((10, 3)), RATE, 0.1, "slerp")
    with pytest.raises(InputError, match="method"):
        fill_gaps(np.zeros(10), RATE, 0.1, "spline")
