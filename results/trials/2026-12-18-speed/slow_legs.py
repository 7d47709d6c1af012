"""One-off analysis (twenty-second session; no test): which legs of an eval's random tracks
are slow. For every leg flown (gate k passed, then gate k+1; failed tracks included up to
their last pass) the seconds between the two passes, by kind: upright or inverted gates on
either side; the turn, i.e. the angle between the horizontal x_T of the gate left (where it
was flown through) and the horizontal direction to the gate ahead (0: straight on, 180:
behind it); the horizontal length; the climb. "slow": more than 1.6 s, about twice the
median, where the policy usually overshoots, comes back or circles.

    .venv/bin/python results/trials/2026-12-18-speed/slow_legs.py EVAL/metrics.csv
"""
import csv
import sys

import numpy as np

from aster_jax import evaluate as ev
from aster_jax.env import EnvConfig

rows = list(csv.DictReader(open(sys.argv[1])))
seed = int(rows[0]["track"].split("-")[1][1:])  # random-s{seed}-{i}
tracks = ev.random_tracks(len(rows), 10, ev.paper_sampler(EnvConfig()), seed)
kind, Y = [], []
for r, t in zip(rows, tracks):
    gt = [float(v) for v in r["gate_time_s"].split() if v not in ("", "-", "None", "nan")]
    inv = t.rot[:, 2, 2] < 0
    for k in range(len(gt) - 1):
        dv = t.pos[k + 1] - t.pos[k]
        x = t.rot[k][:2, 0] / np.linalg.norm(t.rot[k][:2, 0])
        turn = np.degrees(np.arccos(np.clip(dv[:2] @ x / np.linalg.norm(dv[:2]), -1, 1)))
        kind.append((inv[k], inv[k + 1], turn, np.linalg.norm(dv[:2]), dv[2]))
        Y.append(gt[k + 1] - gt[k])
Y, K = np.array(Y), np.array(kind, float)
slow = Y > 1.6
print(f"{len(Y)} legs of {len(rows)} tracks ({sys.argv[1]}): median {np.median(Y):.2f} s, "
      f"{100 * slow.mean():.1f} % slower than 1.6 s, {100 * (Y > 2).mean():.1f} % slower than 2 s\n")
print("| legs | count | slower than 1.6 s | mean s |\n|---|---:|---:|---:|")


def row(name, m):
    print(f"| {name} | {m.sum()} | {100 * slow[m].mean():.1f} % | {Y[m].mean():.2f} |")


row("all", np.ones(len(Y), bool))
for a in (0, 1):
    for b in (0, 1):
        row(f"{'inverted' if a else 'upright'} gate to {'inverted' if b else 'upright'} gate", (K[:, 0] == a) & (K[:, 1] == b))
for lo, hi in [(0, 45), (45, 90), (90, 135), (135, 181)]:
    row(f"turn {lo}-{min(hi, 180)} deg", (K[:, 2] >= lo) & (K[:, 2] < hi))
for lo, hi in [(0, 0.75), (0.75, 1.5), (1.5, 3)]:
    row(f"horizontal {lo}-{hi} m", (K[:, 3] >= lo) & (K[:, 3] < hi))
for lo, hi in [(-3, -1), (-1, 0), (0, 1), (1, 3)]:
    row(f"climb {lo} to {hi} m", (K[:, 4] >= lo) & (K[:, 4] < hi))
for b in (0, 1):
    for lo, hi in [(0, 90), (90, 181)]:
        for hl, hh in [(0, 1.5), (1.5, 3)]:
            row(f"to an {'inverted' if b else 'upright'} gate, turn {lo}-{min(hi, 180)} deg, horizontal {hl}-{hh} m",
                (K[:, 1] == b) & (K[:, 2] >= lo) & (K[:, 2] < hi) & (K[:, 3] >= hl) & (K[:, 3] < hh))
