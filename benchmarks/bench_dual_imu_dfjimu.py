"""The dual-IMU joint trials scored the way ``imukin bench dual-imu`` scores imukin, for the authors' own method:
dfjimu's MEKF-acc (online) and MAP-acc (offline), Weygers & Kok (2020), which use the joint's connection inside
the fusion (lever arms r_12, r_21 from the files, as dfjimu's tests/evaluate_package.py passes them; q_init
identity; MAP-acc with dfjimu's evaluation covariances and 10 iterations). Same joint axes (from Vicon), same
window (scored after 2 s), same ``imukin.validate.compare`` defaults (xcorr lag, no offset). dfjimu needs no
heading fit against Vicon; imukin's 6D fusion does (first 2 s).

Usage: PYTHONPATH=src .venv/bin/python benchmarks/bench_dual_imu_dfjimu.py [DATA_DIR]   (needs: pip install dfjimu)
"""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path

import numpy as np
import scipy.io as sio

from imukin.apps.dual_imu_bench import joint_angles, joint_frame, run_trial
from imukin.io import MotionTable
from imukin.rotation import quat_conj, quat_mul, quat_to_matrix
from imukin.validate import compare

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "dual_imu_joint"


def dfjimu_rows(path: Path):
    from dfjimu import map_acc, mekf_acc
    d = sio.loadmat(path, squeeze_me=True, struct_as_record=False)["data"]
    s = d.sensorData
    a1, g1, a2, g2 = s[:, 0:3], s[:, 3:6], s[:, 6:9], s[:, 9:12]
    r1, r2 = -np.atleast_1d(d.r_12), -np.atleast_1d(d.r_21)
    rate = float(d.rate)
    n_dof = int(path.name.split("_")[1][0])
    ref = quat_mul(quat_conj(d.ref[:, 0:4]), d.ref[:, 4:8])
    Rr = quat_to_matrix(ref)
    A, R0 = joint_frame(Rr, n_dof)
    jr = joint_angles(Rr, A, R0, n_dof)
    q0 = np.array([1.0, 0.0, 0.0, 0.0])
    runs = {"dfjimu MEKF-acc": lambda: mekf_acc(g1, g2, a1, a2, r1, r2, rate, q0),
            "dfjimu MAP-acc": lambda: map_acc(g1, g2, a1, a2, r1, r2, rate, q0, np.eye(6) * 0.01, np.eye(3) * 0.1,
                                              np.eye(3), iterations=10)}
    t = np.arange(len(ref)) / rate
    sel = t >= 2.0
    cols = list(range(n_dof)) + [3]
    labels = [f"dof{k + 1}" for k in range(n_dof)] + ["rotation_angle"]
    for name, fn in runs.items():
        t0 = time.perf_counter()
        q1, q2 = fn()
        dt = time.perf_counter() - t0
        ji = joint_angles(quat_to_matrix(quat_mul(quat_conj(q1), q2)), A, R0, n_dof)
        c = compare(MotionTable(t[sel], labels, ji[sel][:, cols]), MotionTable(t[sel], labels, jr[sel][:, cols]))
        yield name, dt, c


def main():
    data = Path(sys.argv[1]) if len(sys.argv) > 1 else DATA
    warnings.simplefilter("ignore")
    print("| trial | method | lag [s] | " + " | ".join(f"{c} RMSE [deg] (R²)" for c in ("dof1", "dof2", "dof3"))
          + " | rotation_angle RMSE [deg] | time [s] |\n|---|---|---|---|---|---|---|---|")
    for f in sorted(data.glob("data_*D_*.mat")):
        t0 = time.perf_counter()
        tr = run_trial(f)
        rows = [("imukin (vqf 6D, heading from Vicon's first 2 s)", time.perf_counter() - t0, tr.comparison)]
        rows += list(dfjimu_rows(f))
        for name, dt, c in rows:
            cells = []
            for k in ("dof1", "dof2", "dof3"):
                s = next((x for x in c.coordinates if x.name == k), None)
                cells.append(f"{s.rmse:.2f} ({s.r2:.4f})" if s else "")
            print(f"| {f.stem} | {name} | {c.lag_s:+.3f} | " + " | ".join(cells)
                  + f" | {c.stats('rotation_angle').rmse:.2f} | {dt:.1f} |")


if __name__ == "__main__":
    main()
