"""One-off analysis of an eval's metrics.csv (twenty-first session; no test): what the time
between consecutive gate passes of the successful random tracks depends on. A least-squares
fit of each leg's interval on its horizontal length, its climb and its drop, whether the
gate left and the gate ahead are inverted, and how far the leg's direction u is from the
gates' x_T (1 - u.x_T of the gate left, "exit", and of the gate ahead, "entry"); and the
mean interval by the change of gate heading (yaw of x_T) and by the leg's length.

    .venv/bin/python results/trials/2026-12-18-stall/leg_times.py EVAL.csv
"""
import csv
import sys

import numpy as np

from aster_jax import evaluate as ev
from aster_jax.env import EnvConfig

rows = list(csv.DictReader(open(sys.argv[1])))
seed = int(rows[0]["track"].split("-")[1][1:])  # random-s{seed}-{i}
tracks = ev.random_tracks(len(rows), 10, ev.paper_sampler(EnvConfig()), seed)
X, Y, dpsi, dist = [], [], [], []
for r, t in zip(rows, tracks):
    if r["success"] != "True":
        continue
    gt = [float(v) for v in r["gate_time_s"].split()]
    inv = t.rot[:, 2, 2] < 0
    psi = np.arctan2(t.rot[:, 1, 0], t.rot[:, 0, 0])
    for k in range(len(gt) - 1):
        dv = t.pos[k + 1] - t.pos[k]
        u = dv / np.linalg.norm(dv)
        X.append([1, np.linalg.norm(dv[:2]), max(dv[2], 0), max(-dv[2], 0), float(inv[k]), float(inv[k + 1]),
                  1 - u @ t.rot[k][:, 0], 1 - u @ t.rot[k + 1][:, 0]])
        Y.append(gt[k + 1] - gt[k])
        dist.append(np.linalg.norm(dv))
        dpsi.append(np.degrees(abs((psi[k + 1] - psi[k] + np.pi) % (2 * np.pi) - np.pi)))
X, Y, dpsi, dist = np.array(X), np.array(Y), np.array(dpsi), np.array(dist)
names = ["const s", "s per m horizontal", "s per m climb", "s per m drop", "gate left inverted", "gate ahead inverted",
         "exit misalignment", "entry misalignment"]
c, *_ = np.linalg.lstsq(X, Y, rcond=None)
r2 = 1 - ((Y - X @ c) ** 2).sum() / ((Y - Y.mean()) ** 2).sum()
print(f"{len(Y)} legs; interval 10/50/90th percentile {np.percentile(Y, 10):.2f} / {np.median(Y):.2f} / "
      f"{np.percentile(Y, 90):.2f} s, mean {Y.mean():.3f} s; least squares (R^2 {r2:.2f}):")
print("| term | coefficient | mean of the term |\n|---|---:|---:|")
for n, v, m in zip(names, c, X.mean(0)):
    print(f"| {n} | {v:.3f} | {m:.2f} |")
print("\n| heading change deg | legs | mean interval s |\n|---|---:|---:|")
for lo, hi in [(0, 30), (30, 60), (60, 90), (90, 120), (120, 180.1)]:
    m = (dpsi >= lo) & (dpsi < hi)
    print(f"| {lo}-{min(hi, 180):.0f} | {m.sum()} | {Y[m].mean():.3f} |")
print("\n| leg length m (3D, gate to gate) | legs | mean interval s | mean of length / interval m/s |\n|---|---:|---:|---:|")
for lo, hi in [(0, 1), (1, 1.5), (1.5, 2), (2, 2.5), (2.5, 6)]:
    m = (dist >= lo) & (dist < hi)
    print(f"| {lo}-{hi} | {m.sum()} | {Y[m].mean():.3f} | {np.mean(dist[m] / Y[m]):.2f} |")
