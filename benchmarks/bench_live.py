"""``imukin live`` end-to-end latency and sustainable rate: 8 IMUs at 100 Hz over loopback UDP, with and without
prediction.

Usage: PYTHONPATH=src .venv/bin/python benchmarks/bench_live.py [--walk-s S] [--predict MODEL_DIR] [--json]

Simulates a subject (8 IMUs, mems-industrial noise, 2 s still then --walk-s of walking at 100 Hz), fuses and
calibrates it as ``imukin demo`` does (heading and mountings refined on the walking), then:

1. sends the raw acc/gyr/mag samples as imukin live packets over loopback UDP at 1x real time from a thread
   to ``run_live("udp://127.0.0.1:0")`` (online VQF 9D per sensor -> data rotation -> streaming IK -> a .mot),
   and reports the latency per frame from the packet's arrival to the output (p50 / p99 / max), the frames
   dropped (samples sent - frames out), the missing/late/malformed counts and the per-stage split;
2. the same with orientation packets (no fusion);
3. both again with ``--predict``: MODEL_DIR, or (default) a thesis-size LSTM+MSK (200 hidden units, Table 4.1)
   for 6 joints x 3 horizons at the stream's 100 Hz, so that every frame runs the network (the worst case; a
   20 Hz model such as ``imukin demo``'s runs on every 5th frame), trained for one epoch on the batch IK
   angles of the same trial (latency does not depend on how well it is trained);
4. the sustainable rate of each: ``replay:FILE@max`` (no pacing, same decoder and pipeline): the stream's
   duration over the wall time from the first packet to the last frame = how many times real time one process
   keeps up.

Targets (issue 14): p99 <= 5 ms, no frame dropped at 1x.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import threading
import time
from pathlib import Path


def make_data(d: Path, walk_s: float):
    from imukin.io import ImuTable, SensorData, write_csv, write_sto
    from imukin.io.files import atomic_write_text
    from imukin.simulate import GaitParams, SimulationSettings, lower_limb_osim, simulate_imu, trial
    from imukin.apps.demo import forward_axis
    from imukin.model import load_osim
    from imukin.workflow import fuse_table, native_calibrate
    atomic_write_text(d / "true.osim", lower_limb_osim(1.75, 75.0, imus=True))
    atomic_write_text(d / "model.osim", lower_limb_osim(1.75, 75.0, imus=False))
    motion = trial(static_s=2.0, walk_s=walk_s, rate_hz=100.0, params=GaitParams(seed=1))
    m = simulate_imu(d / "true.osim", motion, settings=SimulationSettings(noise="mems-industrial", seed=1,
                                                                         mounting_rotation_sd_deg=0.0)).measured
    raw = ImuTable(m.time_s, m.rate_hz, {n: SensorData(quat=None, acc_m_s2=s.acc_m_s2, gyr_rad_s=s.gyr_rad_s,
                                                        mag=s.mag, mag_unit=s.mag_unit) for n, s in m.sensors.items()},
                   {})
    write_csv(raw, d / "raw.csv")
    fused, _ = fuse_table(raw, "vqf")
    write_sto(fused, d / "orient.sto")
    # as imukin demo calibrates (the defaults: heading and mountings refined on the walking)
    native_calibrate(d / "model.osim", d / "orient.sto", d / "cal.osim", base_imu="pelvis_imu",
                     base_heading=forward_axis(load_osim(d / "true.osim"), "pelvis_imu"),
                     sensor_to_opensim_deg=(-90.0, 0.0, 0.0), static_window_s=(0.0, 1.6))


def make_predictor(d: Path) -> Path:
    """A thesis-size LSTM+MSK at 100 Hz on the batch IK angles of the trial (one epoch)."""
    import numpy as np
    from imukin.io import read_mot
    from imukin.predict.train import TrainConfig, train
    from imukin.predict.trial import Trial
    from imukin.workflow import native_ik
    native_ik(d / "cal.osim", d / "orient.sto", d / "batch.mot")
    b = read_mot(d / "batch.mot")
    joints = ("hip_flexion_r", "knee_angle_r", "ankle_angle_r", "hip_flexion_l", "knee_angle_l", "ankle_angle_l")
    tr = Trial(b.time_s, 100.0, list(joints), np.column_stack([b.column(j) for j in joints]), None, name="walk")
    r = train([tr], TrainConfig(model="lstm-msk", joints=joints, horizons_ms=(50, 100, 200), max_epochs=1))
    return r.predictor.save(d / "predictor")


def udp_run(d: Path, table, out: Path, predict=None):
    from imukin.apps import live
    rate, packets = live.table_packets(table)
    ready, box = threading.Event(), {}

    def target():
        box["r"] = live.run_live("udp://127.0.0.1:0", d / "cal.osim", out=[str(out)], predict=predict,
                                 on_ready=lambda a: (box.update(a=a), ready.set()),
                                 settings=live.LiveSettings(idle_s=5.0))

    th = threading.Thread(target=target)
    th.start()
    ready.wait(120)
    live.send_packets(packets, box["a"], rate, speed=1.0)
    th.join()
    stats, _ = box["r"]
    return stats, len(packets) - 2


def summary(stats, sent):
    return {"frames_sent": sent, "frames_out": stats.frames, "dropped": sent - stats.frames,
            "missing": stats.missing, "late": stats.late, "malformed": stats.malformed,
            "p50_ms": round(stats.percentile_ms(50), 3), "p99_ms": round(stats.percentile_ms(99), 3),
            "max_ms": round(stats.percentile_ms(100), 3),
            "stages_p50_p99_ms": {k: [round(a, 3), round(b, 3)] for k, (a, b) in stats.stage_percentiles_ms().items()}}


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--walk-s", type=float, default=10.0)
    ap.add_argument("--predict", type=Path, metavar="MODEL_DIR",
                    help="a predictor saved by imukin predict train (default: train a thesis-size LSTM+MSK)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    from imukin.apps import live
    from imukin.io import read_csv, read_sto
    res = {"date": time.strftime("%Y-%m-%d %H:%M"), "machine": f"{platform.machine()}, {os.cpu_count()} cores",
           "nice": os.nice(0), "load_before": round(os.getloadavg()[0], 1), "imus": 8, "rate_hz": 100.0}
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        make_data(d, a.walk_s)
        pdir = a.predict or make_predictor(d)
        res["predictor"] = str(a.predict) if a.predict else "lstm-msk, 200 hidden, 6 joints x 3 horizons, 100 Hz"
        runs = (("raw_vqf9d", "raw.csv", read_csv, None), ("orientations", "orient.sto", read_sto, None),
                ("raw_vqf9d_predict", "raw.csv", read_csv, pdir),
                ("orientations_predict", "orient.sto", read_sto, pdir))
        for name, f, reader, pred in runs:
            st, sent = udp_run(d, reader(d / f), d / f"{name}.mot", predict=pred)
            res[f"udp_1x_{name}"] = summary(st, sent)
        for name, f, _, pred in runs:
            st, _ = live.run_live(f"replay:{d / f}@max", d / "cal.osim", out=[], predict=pred)
            res[f"sustainable_{name}_x_real_time"] = round(st.x_real_time, 1)
    res["load_after"] = round(os.getloadavg()[0], 1)
    if a.json:
        print(json.dumps(res, indent=1))
    else:
        for k, v in res.items():
            print(f"{k}: {v}")


if __name__ == "__main__":
    main()
