"""Which 6D fusion method for ``imukin bench openaxes``: RMSE [deg] of the hinge angle per usable scenario and
fusion method (everything else at the defaults); the sensitivity to the relative-heading window and to the
filter's accelerometer time constant; and starts in motion (each usable scenario cut to start at 6, 8, 11, 14 s).

    PYTHONPATH=src python benchmarks/bench_openaxes_fusion.py [DIR]   (DIR default ../shared/data/openaxes)

Evidence for docs/validation.md ("OpenAXES robot arm"); not a timed benchmark.
"""

from __future__ import annotations

import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

from imukin.apps.openaxes import OpenAxesSettings, Scenario, find_scenarios, load_scenario, run_scenario, sync_quality

METHODS = ("imukin-offline", "vqf-offline", "imukin", "vqf", "madgwick", "mahony", "ekf", "complementary")
WINDOWS_S = (0.0, 1.0, 4.0, 16.0)
TAU_ACC_S = (2.0, 3.0, 6.0)
STARTS_S = (6.0, 8.0, 11.0, 14.0)


def _cut(sc: Scenario, t0: float) -> Scenario:
    k = int(round(t0 * sc.rate_hz))
    return Scenario(sc.name, sc.time_s[k:] - sc.time_s[k], {a: v[k:] for a, v in sc.truth.items()},
                    {a: v[k:] for a, v in sc.acc.items()}, {a: v[k:] for a, v in sc.gyr.items()})


def main(root: Path) -> None:
    base = OpenAxesSettings()
    scen = []
    for n in find_scenarios(root):
        sc = load_scenario(root, n)
        sy = sync_quality(sc, base)
        if sy.usable:
            scen.append((sc, sy))
    names = [sc.name for sc, _ in scen]
    print("fusion method    " + " ".join(f"{n:>11s}" for n in names) + "        mean")
    for m in METHODS:
        st = replace(base, fusion=m)
        r = [run_scenario(sc, st, sy).stats["rmse_deg"] for sc, sy in scen]
        print(f"{m:<16s} " + " ".join(f"{x:11.3f}" for x in r) + f" {np.mean(r):11.3f}")
    print("\nheading window [s] (fusion " + base.fusion + ")")
    for w in WINDOWS_S:
        st = replace(base, heading_window_s=w)
        r = [run_scenario(sc, st, sy).stats["rmse_deg"] for sc, sy in scen]
        print(f"{w:<16g} " + " ".join(f"{x:11.3f}" for x in r) + f" {np.mean(r):11.3f}")
    print("\ntau_acc_s (not the default settings: sensitivity only)")
    for tau in TAU_ACC_S:
        st = replace(base, fusion_params={"tau_acc_s": tau})
        r = [run_scenario(sc, st, sy).stats["rmse_deg"] for sc, sy in scen]
        print(f"{tau:<16g} " + " ".join(f"{x:11.3f}" for x in r) + f" {np.mean(r):11.3f}")
    print("\nstarts in motion (default settings): start [s], RMSE / bias [deg]")
    rm, bi = [], []
    for sc, _ in scen:
        for t0 in STARTS_S:
            s = run_scenario(_cut(sc, t0), base).stats
            rm.append(s["rmse_deg"])
            bi.append(s["bias_deg"])
            print(f"  {sc.name} from {t0:g} s: {s['rmse_deg']:.3f} / {s['bias_deg']:+.3f}")
    print(f"  RMSE {min(rm):.3f} .. {max(rm):.3f}, mean {np.mean(rm):.3f}; |bias| up to {max(map(abs, bi)):.3f}")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path(__file__).resolve().parents[1].parent / "shared" / "data"
         / "openaxes")
