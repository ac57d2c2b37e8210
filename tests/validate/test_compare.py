"""imukin.validate.compare and ``imukin validate``: statistics against hand and numpy/scipy computations, the lag
recovered on a real joint-angle trial, offsets, NaN frames, bad input through the CLI, --json purity."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import warnings

import numpy as np
import pytest
from scipy.interpolate import CubicSpline
from scipy.stats import pearsonr

from imukin.cli.main import is_progress_line, main
from imukin.errors import InputError
from imukin.io import MotionTable, read_mot, write_mot
from imukin.validate.agreement import compare, read_angle_table
from tests.conftest import SHARED, need

RUNNING = SHARED / "gait_kinematics" / "hamner_subject02_running_ik.mot"


def table(t, cols: dict, in_degrees=True, name="t") -> MotionTable:
    return MotionTable(np.asarray(t, float), list(cols), np.column_stack([np.asarray(v, float) for v in cols.values()]),
                       in_degrees=in_degrees, header={}, name=name)


def run(*args):
    """Exit code, stdout, stderr (progress lines removed) of the CLI in a fresh interpreter."""
    p = subprocess.run([sys.executable, "-m", "imukin.cli.main", *map(str, args)], capture_output=True, text=True)
    return p.returncode, p.stdout, "".join(ln for ln in p.stderr.splitlines(True) if not is_progress_line(ln))


def shifted_running(lag_s, rate_hz=100.0, noise_deg=0.0, seed=0):
    """The real running trial as the reference, and a test sampled at ``rate_hz`` from a cubic spline of it
    (scipy, independent of imukin) with test(t) = reference(t - lag_s), plus white noise."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ref = read_mot(need(RUNNING))
    cs = CubicSpline(ref.time_s, ref.values, axis=0)
    t = np.arange(ref.time_s[0] + lag_s + 0.05, ref.time_s[-1] + lag_s - 0.05, 1.0 / rate_hz)
    vals = cs(t - lag_s) + np.random.default_rng(seed).normal(0, noise_deg, (t.size, ref.values.shape[1]))
    return MotionTable(t, list(ref.labels), vals, True, {}, "test"), ref


# --------------------------------------------------------------------------------------------- statistics

def test_statistics_by_hand():
    # e = test - ref = [0, 1, -1, 2]
    res = compare(table([0, 1, 2, 3], {"a": [1, 2, 3, 4]}), table([0, 1, 2, 3], {"a": [1, 1, 4, 2]}), sync="none")
    s = res.stats("a")
    assert s.unit == "deg" and s.n_frames == 4 and s.n_nan_dropped == 0
    assert s.rmse == pytest.approx(math.sqrt(6 / 4), abs=1e-14)
    assert s.bias == pytest.approx(0.5, abs=1e-14)
    assert s.max_abs == pytest.approx(2.0, abs=1e-14) and s.time_of_max_s == 3.0
    assert s.sd_diff == pytest.approx(math.sqrt(5 / 3), abs=1e-14)          # deviations -.5 .5 -1.5 1.5
    assert s.loa_low == pytest.approx(0.5 - 1.96 * math.sqrt(5 / 3), abs=1e-14)
    assert s.loa_high == pytest.approx(0.5 + 1.96 * math.sqrt(5 / 3), abs=1e-14)
    assert s.pearson_r == pytest.approx(3 / math.sqrt(30), abs=1e-14)       # Σdxdy 3, Σdx² 5, Σdy² 6
    assert s.r2 == pytest.approx(0.0, abs=1e-14)                            # SS_res 6 = SS_tot 6
    assert (s.rom_test, s.rom_reference) == (3.0, 3.0)
    assert s.offset_removed == 0.0 and res.lag_s == 0.0


def test_statistics_against_numpy_and_scipy_with_nan_frames():
    rng = np.random.default_rng(3)
    n = 500
    t = np.arange(n) / 50.0
    ref = {"knee": 30 * np.sin(t) + 5, "hip": 20 * np.cos(0.7 * t)}
    test = {k: v * 1.05 + rng.normal(0.3, 2.0, n) for k, v in ref.items()}
    test["knee"][[10, 11, 200]] = np.nan
    ref["hip"][[5, 400, 401, 402]] = np.nan
    res = compare(table(t, test), table(t, ref), sync="none")
    for k in ("knee", "hip"):
        ok = np.isfinite(test[k]) & np.isfinite(ref[k])
        x, y = test[k][ok], ref[k][ok]
        e = x - y
        s = res.stats(k)
        assert (s.n_frames, s.n_nan_dropped) == (ok.sum(), n - ok.sum())
        assert s.rmse == pytest.approx(np.sqrt(np.mean(e ** 2)), rel=1e-12)
        assert s.bias == pytest.approx(e.mean(), rel=1e-12)
        assert s.max_abs == pytest.approx(np.abs(e).max(), rel=1e-12)
        assert s.pearson_r == pytest.approx(pearsonr(x, y)[0], rel=1e-12)
        assert s.r2 == pytest.approx(1 - np.sum(e ** 2) / np.sum((y - y.mean()) ** 2), rel=1e-12)
        assert s.sd_diff == pytest.approx(np.std(e, ddof=1), rel=1e-12)
        assert s.rom_test == pytest.approx(np.ptp(x)) and s.rom_reference == pytest.approx(np.ptp(y))
    assert any("knee: 3 of 500" in n_ for n_ in res.notes) and any("hip: 4 of 500" in n_ for n_ in res.notes)


def test_units_radians_and_translations():
    t = np.arange(10) / 10
    deg = np.linspace(0, 90, 10)
    ref = table(t, {"knee_angle_r": deg, "pelvis_tx": np.linspace(0, 1, 10)}, in_degrees=True)
    test = table(t, {"knee_angle_r": np.radians(deg + 1.0), "pelvis_tx": np.linspace(0, 1, 10) + 0.01},
                 in_degrees=False)
    res = compare(test, ref, sync="none")
    k, tx = res.stats("knee_angle_r"), res.stats("pelvis_tx")
    assert k.unit == "deg" and k.bias == pytest.approx(1.0, abs=1e-12)
    assert tx.unit == "m" and tx.bias == pytest.approx(0.01, abs=1e-12)   # translations are never converted


def test_nan_is_never_bridged_by_the_resampling():
    tr = np.arange(0, 2, 0.01)
    ref = table(tr, {"a": np.sin(tr)})
    tt = np.arange(0.005, 2, 0.02)
    v = np.sin(tt)
    v[50] = np.nan                      # test sample at 1.005 s: reference frames 1.00 and 1.01 ... 1.02 touch it
    res = compare(table(tt, {"a": v}), ref, sync="none")
    nan_t = res.time_s[np.isnan(res.test[:, 0])]
    assert np.allclose(nan_t, [0.99, 1.0, 1.01, 1.02]), nan_t
    assert res.stats("a").n_nan_dropped == 4
    # elsewhere linear interpolation: within the linearisation error of sin over 20 ms
    assert res.stats("a").max_abs < (0.02 ** 2) / 8 + 1e-12


# ---------------------------------------------------------------------------------------------- xcorr lag

@pytest.mark.parametrize("lag_s", [0.237, -0.0613])
def test_xcorr_recovers_a_known_lag_on_a_real_trial(lag_s):
    test, ref = shifted_running(lag_s, rate_hz=100.0, noise_deg=0.5)
    res = compare(test, ref)
    # 100 Hz test against the 60 Hz reference: sub-sample, better than 1 ms (a sample is 10 ms)
    assert abs(res.lag_s - lag_s) < 1e-3, res.lag_s
    assert res.lag_correlation > 0.8   # the mean over all 37 coordinates, some of them barely moving (noise)
    # after alignment the error is the noise (0.5 deg) plus linear interpolation of the test
    knee = res.stats("knee_angle_r")
    assert knee.rmse < 0.8 and abs(knee.bias) < 0.1 and knee.pearson_r > 0.999
    # without it the same comparison is much worse
    assert compare(test, ref, sync="none").stats("knee_angle_r").rmse > 5 * knee.rmse


def test_a_lag_beyond_the_limit_is_refused():
    test, ref = shifted_running(0.6)
    with pytest.raises(InputError, match=r"lags the reference .* by \+0\.60.* beyond the limit of ±0\.3 s"):
        compare(test, ref, max_lag_s=0.3)
    assert abs(compare(test, ref, max_lag_s=1.0).lag_s - 0.6) < 1e-3


# ------------------------------------------------------------------------------------------------ offsets

def test_offset_modes():
    t = np.arange(0, 10, 0.01)
    ref = {"a": 40 * np.sin(t), "b": 10 * np.cos(2 * t)}
    rng = np.random.default_rng(1)
    test = {"a": ref["a"] + 7.0 + rng.normal(0, 0.2, t.size), "b": ref["b"] - 3.0 + 0.1 * t}  # b drifts
    T, R = table(t, test), table(t, ref)
    none = compare(T, R, sync="none")
    assert none.stats("a").offset_removed == 0 and none.stats("a").bias == pytest.approx(7.0, abs=0.05)
    mean = compare(T, R, sync="none", offset="mean")
    for k in "ab":
        d = test[k] - ref[k]
        assert mean.stats(k).offset_removed == pytest.approx(d.mean(), abs=1e-12)
        assert mean.stats(k).bias == pytest.approx(0.0, abs=1e-10)
    static = compare(T, R, sync="none", offset="static", static_window=(0.0, 1.0))
    w = (t >= 0) & (t <= 1.0)
    for k in "ab":
        d = test[k] - ref[k]
        assert static.stats(k).offset_removed == pytest.approx(d[w].mean(), abs=1e-12)
        e = d - d[w].mean()
        assert static.stats(k).rmse == pytest.approx(np.sqrt(np.mean(e ** 2)), rel=1e-12)
    assert static.static_window_s == (0.0, 1.0)
    # the default static window: the first second of the overlap
    assert compare(T, R, sync="none", offset="static").static_window_s == (0.0, 1.0)


# --------------------------------------------------------------------------------------------- readers

def test_csv_angle_table_reads_as_the_mot(tmp_path):
    t = np.arange(5) * 0.01
    tab = table(t, {"knee": [1.5, 2, 3, np.nan, 5], "hip": [0, 1, 2, 3, 4]})
    write_mot(tab, tmp_path / "a.mot")
    (tmp_path / "a.csv").write_text("# inDegrees: yes\ntime,knee,hip\n" + "".join(
        f"{float(a)!r},{'' if np.isnan(b) else repr(float(b))},{float(c)!r}\n"
        for a, b, c in zip(t, tab.values[:, 0], tab.values[:, 1])))
    m, c = read_angle_table(tmp_path / "a.mot"), read_angle_table(tmp_path / "a.csv")
    assert c.labels == m.labels and c.in_degrees
    np.testing.assert_array_equal(c.values, m.values)
    np.testing.assert_array_equal(c.time_s, m.time_s)


# -------------------------------------------------------------------------------------------------- CLI

@pytest.fixture
def pair(tmp_path):
    test, ref = shifted_running(0.1, noise_deg=0.3)
    write_mot(test, tmp_path / "test.mot")
    write_mot(ref, tmp_path / "ref.mot")
    return tmp_path / "test.mot", tmp_path / "ref.mot"


def _one_error_line(rc, err, *needles):
    assert rc == 2
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("imukin: error: "), err
    for n in needles:
        assert n in lines[0], lines[0]


def test_cli_writes_tables_and_plots(pair, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["validate", str(pair[0]), str(pair[1]), "-o", str(out), "--coords", "knee_angle_r",
                 "hip_flexion_r"]) == 0
    err = capsys.readouterr().err
    assert "knee_angle_r: RMSE" in err and "hip_flexion_r: RMSE" in err and "lag +0.100" in err
    names = sorted(p.name for p in out.iterdir())
    assert names == ["bland_altman_hip_flexion_r.png", "bland_altman_knee_angle_r.png", "comparison.csv",
                     "comparison.json", "comparison.md", "overlay_hip_flexion_r.png", "overlay_knee_angle_r.png"]
    doc = json.loads((out / "comparison.json").read_text())
    assert abs(doc["lag_s"] - 0.1) < 1e-3                       # --coords order kept
    assert [c["name"] for c in doc["coordinates"]] == ["knee_angle_r", "hip_flexion_r"]
    assert (out / "overlay_knee_angle_r.png").read_bytes()[:4] == b"\x89PNG"
    md = (out / "comparison.md").read_text()
    assert "| knee_angle_r | deg |" in md
    # again without --overwrite: refused, nothing changed
    before = (out / "comparison.csv").read_bytes()
    assert main(["validate", str(pair[0]), str(pair[1]), "-o", str(out), "--coords", "knee_angle_r"]) == 2
    err = capsys.readouterr().err
    assert "exists already" in err and (out / "comparison.csv").read_bytes() == before
    assert "RMSE" not in err and "and 2 more" in err  # refused before comparing; the clash list is short


def test_cli_json_stdout_holds_only_json(pair, tmp_path):
    rc, out, err = run("validate", *pair, "-o", tmp_path / "j", "--coords", "knee_angle_r", "--json", "--no-plots")
    assert rc == 0, err
    doc = json.loads(out)
    assert doc["coordinates"][0]["name"] == "knee_angle_r" and "knee_angle_r: RMSE" in err


def test_cli_bad_inputs_one_line_exit_2_nothing_written(pair, tmp_path, capsys):
    test, ref = pair
    t = np.arange(100) / 100
    other = tmp_path / "other.mot"
    write_mot(table(t, {"elbow_flex": t, "wrist_dev": t}), other)
    late = tmp_path / "late.mot"
    r = read_mot(ref)
    write_mot(MotionTable(r.time_s + 100.0, r.labels, r.values, True, {}, "late"), late)
    cases = [
        (["validate", test, other], ["no coordinate in common", "elbow_flex, wrist_dev", "knee_angle_r"]),
        (["validate", test, ref, "--max-lag", "0.05"], ["beyond the limit of ±0.05 s"]),
        (["validate", test, late, "--sync", "none"], ["no common time span"]),
        (["validate", test, ref, "--coords", "knee_angle"], ["unknown coordinate 'knee_angle'", "knee_angle_r"]),
    ]
    for k, (args, needles) in enumerate(cases):
        out = tmp_path / f"o{k}"
        rc = main([str(a) for a in args] + ["-o", str(out)])
        so, err = capsys.readouterr()
        _one_error_line(rc, err, *needles)
        assert not out.exists() and so == ""


def test_cli_several_pairs_give_the_table_4_3_layout(tmp_path):
    files, per = [], {}
    for k, (subj, lag) in enumerate([("S1", 0.05), ("S1", 0.08), ("S2", -0.03), ("S3", 0.02)]):
        test, ref = shifted_running(lag, noise_deg=0.2 + 0.3 * k, seed=k)
        write_mot(test, tmp_path / f"t{k}.mot")
        write_mot(ref, tmp_path / f"r{k}.mot")
        files.append((subj, f"trial{k}", tmp_path / f"t{k}.mot", tmp_path / f"r{k}.mot"))
    (tmp_path / "pairs.toml").write_text("".join(
        f'[[pair]]\nsubject = "{s}"\ntrial = "{tr}"\ntest = "{t.name}"\nreference = "{r.name}"\n\n'
        for s, tr, t, r in files))
    out = tmp_path / "out"
    assert main(["validate", "--pairs", str(tmp_path / "pairs.toml"), "-o", str(out), "--coords", "knee_angle_r",
                 "--no-plots"]) == 0
    tab = json.loads((out / "table.json").read_text())
    for (s, tr, _, _), p in zip(files, tab["trials"]):
        one = json.loads((out / s / tr / "comparison.json").read_text())["coordinates"][0]
        assert p["coordinates"]["knee_angle_r"]["rmse"] == one["rmse"]
        per.setdefault(s, []).append(one["rmse"])
    subj_means = [np.mean(v) for v in per.values()]                      # a subject's trials averaged first
    summ = tab["mean_sd_over_subjects"]["knee_angle_r"]
    assert summ["rmse_mean"] == pytest.approx(np.mean(subj_means), rel=1e-12)
    assert summ["rmse_sd"] == pytest.approx(np.std(subj_means, ddof=1), rel=1e-12)
    md = (out / "table.md").read_text()
    assert "| mean ± SD | 3 subjects |" in md and "knee_angle_r RMSE [deg]" in md


def test_cli_pairs_file_errors(tmp_path, capsys):
    p = tmp_path / "pairs.toml"
    p.write_text('[[pair]]\nsubject = "S1"\ntest = "a.mot"\nrefrence = "b.mot"\n')
    rc = main(["validate", "--pairs", str(p), "-o", str(tmp_path / "o")])
    _one_error_line(rc, capsys.readouterr().err, "unknown key 'refrence'", "did you mean 'reference'")
    rc = main(["validate", str(tmp_path / "a.mot"), "-o", str(tmp_path / "o")])
    _one_error_line(rc, capsys.readouterr().err, "they go in pairs")
    assert not (tmp_path / "o").exists()


def test_model_decides_units_as_opensim_does(tmp_path):
    """OpenSim's own .mot (inDegrees=yes, the coupled knee_angle_*_beta left in radians) against the same angles
    written in radians (inDegrees=no): with the model every coordinate agrees; by name alone the coupled ones
    cannot be told apart, which is why --model exists."""
    from imukin.model import load_osim
    from tests.conftest import REFERENCE
    model = load_osim(need(REFERENCE / "Rajagopal_2015_calibrated.osim"))
    ref = read_mot(need(REFERENCE / "ik_full.mot"))
    kind = {c.name: c.opensim_motion_type for c in model.coordinates}
    rad = ref.values.copy()
    for k, c in enumerate(ref.labels):
        if kind.get(c) == "rotational":
            rad[:, k] = np.radians(rad[:, k])
    write_mot(MotionTable(ref.time_s, ref.labels, rad, False, {}, "rad"), tmp_path / "rad.mot")
    res = compare(tmp_path / "rad.mot", ref, sync="none", model=model)
    worst = max(abs(s.max_abs) for s in res.coordinates if s.n_frames)
    assert worst < 1e-9 and res.stats("knee_angle_r_beta").unit == "deg" and res.stats("pelvis_tx").unit == "m"
    by_name = compare(tmp_path / "rad.mot", ref, sync="none")
    assert by_name.stats("knee_angle_r").max_abs < 1e-9 and by_name.stats("knee_angle_r_beta").max_abs > 1.0


def test_settings_that_cannot_apply_are_refused(pair):
    test, ref = pair
    with pytest.raises(InputError, match="static window is given but the offset mode is not 'static'"):
        compare(test, ref, static_window=(0, 1))
    with pytest.raises(InputError, match="holds no common frame"):
        compare(test, ref, offset="static", static_window=(50, 60))
    with pytest.raises(InputError, match="sync 'xcor' is not one of xcorr, none"):
        compare(test, ref, sync="xcor")


def test_an_orientation_table_is_not_taken_for_angles():
    from tests.conftest import ORIENT
    with pytest.raises(InputError, match="not of joint angles"):
        read_angle_table(need(ORIENT))


def test_a_weak_lag_correlation_is_not_silent():
    t = np.arange(0, 20, 0.01)
    rng = np.random.default_rng(5)
    a, b = table(t, {"q": rng.normal(size=t.size)}), table(t, {"q": rng.normal(size=t.size)})   # unrelated
    with pytest.warns(UserWarning, match="the lag is unreliable"):
        res = compare(a, b, max_lag_s=100.0)
    assert any("unreliable" in n for n in res.notes)


def _noisy_pair(n: int, shift: int = 0, seed: int = 0):
    """Reference: two smooth angles at 100 Hz [deg]; test: the same plus seeded noise, delayed ``shift`` samples
    (test(t) = reference(t - shift / 100)), on the same clock."""
    t = np.arange(n) / 100.0

    def f(tt):
        return np.column_stack([30 * np.sin(2 * np.pi * 0.7 * tt + 0.3) + 5 * tt,
                                10 * np.cos(np.pi * 0.7 * tt) * np.exp(-tt)])
    noise = np.random.default_rng(seed).normal(0.0, 0.5, (n, 2))
    ref = MotionTable(t, ["a", "b"], f(t), True)
    test = MotionTable(t.copy(), ["a", "b"], f(t - shift / 100.0) + noise, True)
    return test, ref


def test_xcorr_in_step_keeps_every_common_frame():
    """Tables in step (true lag 0) whose xcorr estimate is a fraction of a sample off 0: every one of the
    301 shared frames is compared, as with --sync none (an edge frame used to be lost)."""
    test, ref = _noisy_pair(301)
    res = compare(test, ref, sync="xcorr")
    assert res.lag_s != 0.0 and abs(res.lag_s) < 0.005   # the estimate: sub-sample, not exactly 0
    np.testing.assert_array_equal(res.time_s, ref.time_s)
    assert all(s.n_frames == 301 for s in res.coordinates)
    none = compare(test, ref, sync="none")
    np.testing.assert_array_equal(none.time_s, ref.time_s)
    noise = test.values - ref.values   # with one clock, the RMSE is the noise's over all 301 frames
    for k, s in enumerate(none.coordinates):
        assert s.n_frames == 301 and s.rmse == pytest.approx(np.sqrt(np.mean(noise[:, k] ** 2)), rel=1e-12)


def test_xcorr_whole_sample_lag_keeps_only_the_overlap():
    """A test 5 samples late: the overlap is 301 - 5 frames, no edge frame extrapolated."""
    test, ref = _noisy_pair(301, shift=5)
    res = compare(test, ref, sync="xcorr")
    assert res.lag_s == pytest.approx(0.05, abs=0.003)
    # test(t) = reference(t - 0.05): the test covers reference times -0.05 .. 2.95 s, so frames 0 .. 2.95 s
    np.testing.assert_array_equal(res.time_s, ref.time_s[:296])
