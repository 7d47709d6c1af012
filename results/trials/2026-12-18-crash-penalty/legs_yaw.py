"""One-off (sixteenth session; no test). legs_yaw.py EVAL.csv: U<-U leg time by heading change between the two gates."""
import csv, sys, math
import numpy as np
from aster_jax import evaluate as ev, tracks as tr
rows = list(csv.DictReader(open(sys.argv[1])))
seed = int(rows[0]["track"].split("-")[1][1:])
tracks = ev.random_tracks(len(rows), 10, seed=seed)
dpsi, T, D = [], [], []
for r, t in zip(rows, tracks):
    g = [float(x) for x in r["gate_time_s"].split() if x != "-"]
    inv = np.asarray(tr.is_inverted(t.rot))
    h = np.arctan2(t.rot[:, 1, 0], t.rot[:, 0, 0])
    for i in range(1, len(g)):
        if inv[i] or inv[i-1]: continue
        d = abs((h[i] - h[i-1] + math.pi) % (2 * math.pi) - math.pi)
        dpsi.append(math.degrees(d)); T.append(g[i] - g[i-1]); D.append(np.linalg.norm(t.pos[i] - t.pos[i-1]))
dpsi, T, D = map(np.asarray, (dpsi, T, D))
for lo in range(0, 180, 30):
    m = (dpsi >= lo) & (dpsi < lo + 30)
    print(f"dpsi {lo:3d}-{lo+30:3d} deg n={m.sum():4d}  leg {T[m].mean():.2f} s  dist {D[m].mean():.2f} m  yaw-rate bound {math.radians(lo+15)/3:.2f} s")
