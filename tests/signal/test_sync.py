import warnings

import numpy as np
import pytest

from imukin.errors import InputError
from imukin.io.table import ImuTable, SensorData
from imukin.signal import packet_gaps, synchronise, unwrap_counter


def test_packet_gaps_with_wraparound():
    c = np.array([65530, 65531, 65533, 65535, 0, 1, 5, 6]) % 65536
    g = packet_gaps(c)
    # 65532 missing before sample 2; 65534 before 3; 2,3,4 before 6
    np.testing.assert_array_equal(g, [[2, 1], [3, 1], [6, 3]])
    np.testing.assert_array_equal(unwrap_counter(c)[-1], 65536 + 6)
    assert packet_gaps(np.arange(10)).shape == (0, 2)
    with pytest.raises(InputError, match="repeated or backwards"):
        packet_gaps([1, 2, 2, 3])
    with pytest.raises(InputError, match="0..65535"):
        packet_gaps([1, 2, 70000])


def test_sync_on_packets_reports_exact_drops():
    full = (np.arange(65500, 65500 + 120)) % 65536  # wraps inside the record
    x = np.arange(120, dtype=float)
    keep_a = np.ones(120, bool)
    keep_a[[10, 11, 12, 50]] = False  # 2 runs: 3 + 1 (one run across the wrap at index 36)
    keep_a[36] = False
    keep_b = np.ones(120, bool)
    keep_b[:5] = False  # b starts later: outside the common span, not "missing"
    keep_b[80:90] = False
    a = (full[keep_a], np.column_stack([x, x])[keep_a])
    b = (full[keep_b], SensorData(acc_m_s2=np.column_stack([x, x, x])[keep_b]))
    with pytest.warns(UserWarning, match="dropped packets") as rec:
        r = synchronise({"a": a, "b": b}, on="packet", rate_hz=100.0)
    assert len(rec) == 2
    assert r.counter_span == (full[5], full[-1])
    assert len(r.time_s) == 115
    np.testing.assert_allclose(r.time_s[1], 0.01)
    da, db = r.dropped["a"], r.dropped["b"]
    assert da.n_missing == 5 and db.n_missing == 10
    np.testing.assert_array_equal(da.runs, [[5, 3], [31, 1], [45, 1]])  # rows relative to counter start
    np.testing.assert_array_equal(db.runs, [[75, 10]])
    assert da.trimmed_start == 5 and db.trimmed_start == 0
    # values land on the right rows; missing rows are NaN, not interpolated
    va = r.arrays["a"][:, 0]
    assert np.isnan(va[[5, 6, 7, 31, 45]]).all()
    ok = np.isfinite(va)
    np.testing.assert_array_equal(va[ok], (np.arange(115) + 5)[ok])
    acc = r.table.sensors["b"].acc_m_s2
    assert np.isnan(acc[75:85]).all() and np.isfinite(acc[:75]).all()
    assert r.n_missing == {"a": 5, "b": 10}


def test_sync_on_time_with_dropped_samples():
    rate = 50.0
    t = np.arange(300) / rate
    keep = np.ones(300, bool)
    keep[[100, 101, 200]] = False
    s1 = SensorData(acc_m_s2=np.tile([0, 0, 9.81], (300, 1)))
    tab1 = ImuTable(t[keep] - t[keep][0], rate, {"x": s1.__class__(acc_m_s2=s1.acc_m_s2[keep])},
                    {"time_start_s": 10.0})
    tab2 = ImuTable(t[:250], rate, {"y": SensorData(gyr_rad_s=np.zeros((250, 3)))}, {"time_start_s": 10.2 + 0.003})
    with pytest.warns(UserWarning, match=r"'thigh'.*3 samples missing in 2 run"):
        r = synchronise({"thigh": tab1, "shank": tab2})
    assert r.rate_hz == rate
    assert r.start_s == pytest.approx(10.2 + 0.003)
    assert r.dropped["thigh"].n_missing == 3
    np.testing.assert_array_equal(r.dropped["thigh"].runs, [[90, 2], [190, 1]])
    assert r.dropped["thigh"].trimmed_start == 10
    assert r.dropped["shank"].n_missing == 0
    assert r.dropped["thigh"].max_offset_s == pytest.approx(0.003, abs=1e-9)
    assert set(r.table.sensors) == {"thigh", "shank"}
    assert np.isnan(r.table.sensors["thigh"].acc_m_s2[[90, 91, 190]]).all()


def test_sync_errors():
    t = np.arange(100) / 100.0
    with pytest.raises(InputError, match="different rates"):
        synchronise([(t, np.zeros(100)), (np.arange(100) / 50.0, np.zeros(100))])
    with pytest.raises(InputError, match="do not overlap"):
        synchronise([(t, np.zeros(100)), (t + 5, np.zeros(100))])
    with pytest.raises(InputError, match="rate_hz"):
        synchronise([(np.arange(10), np.zeros(10))], on="packet")
    with pytest.raises(InputError, match="on="):
        synchronise([(t, np.zeros(100))], on="clock")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        r = synchronise([(t, np.zeros(100)), (t + 0.5, np.ones(100))])
    assert len(r.time_s) == 50 and r.arrays["1"][0] == 1.0
