"""One-off analysis (twenty-second session; no test): how a policy flies the legs between
gates. Records the policy on the first 40 validation tracks (seed 2) and, for each leg
(gate k to gate k+1) of the successful ones, prints the straight length, the path length
flown, the leg's time, the lowest speed and the mean speed profile over the leg's
normalised time (11 samples), by leg length; the speed at the gate passes; and the angle
between the velocity just after a pass and the direction to the next gate.

    .venv/bin/python results/trials/2026-12-18-speed/leg_profile.py [POLICY]   (default results/policy)
"""
import sys

import numpy as np

from aster_jax import evaluate as ev
from aster_jax.env import EnvConfig

policy, cfg, _ = ev.load_eval_policy(sys.argv[1] if len(sys.argv) > 1 else "results/policy")
tracks = ev.random_tracks(40, 10, ev.paper_sampler(EnvConfig()), 2)
res = ev.evaluate_tracks(policy, tracks, ev.eval_env_config(cfg, tracks=tracks), record=True)
dt = res.config.dt
bins = [(0, 1), (1, 1.5), (1.5, 2.5), (2.5, 9)]
legs = {b: [] for b in bins}  # (straight length, path length, duration, min speed, profile)
v_pass, turn = [], []
for m, t, f in zip(res.metrics, tracks, res.flights):
    if not m["success"]:
        continue
    idx = [min(int(round(g / dt)), len(f.speed) - 1) for g in m["gate_time_s"]]
    for k in range(len(idx) - 1):
        i0, i1 = idx[k], idx[k + 1]
        d = float(np.linalg.norm(t.pos[k + 1] - t.pos[k]))
        sp = f.speed[i0:i1 + 1]
        path = float(np.sum(np.linalg.norm(np.diff(f.x_q[i0:i1 + 1], axis=0), axis=1)))
        profile = np.interp(np.linspace(0, 1, 11), np.linspace(0, 1, len(sp)), sp)
        b = next(b for b in bins if b[0] <= d < b[1])
        legs[b].append((d, path, (i1 - i0) * dt, sp.min(), profile))
        v0, u = f.x_q[i0 + 1] - f.x_q[i0], t.pos[k + 1] - f.x_q[i0]
        turn.append(np.degrees(np.arccos(np.clip(v0 @ u / (np.linalg.norm(v0) * np.linalg.norm(u) + 1e-9), -1, 1))))
    v_pass += [f.speed[i] for i in idx]
print(f"{sum(m['success'] for m in res.metrics)} / 40 tracks successful; speed at the gate passes: "
      f"mean {np.mean(v_pass):.2f} m/s, median {np.median(v_pass):.2f} m/s")
print(f"angle between the velocity after a pass and the direction to the next gate: mean {np.mean(turn):.0f} deg, "
      f"median {np.median(turn):.0f} deg\n")
print("| leg length m | legs | straight m | flown m | time s | lowest speed m/s | speed over the leg (0, 0.1, ..., 1) m/s |")
print("|---|---:|---:|---:|---:|---:|---|")
for b in bins:
    if legs[b]:
        d, path, dur, vmin, prof = (np.mean([x[j] for x in legs[b]], axis=0) for j in range(5))
        print(f"| {b[0]}-{b[1]} | {len(legs[b])} | {d:.2f} | {path:.2f} | {dur:.2f} | {vmin:.2f} | "
              + " ".join(f"{x:.1f}" for x in prof) + " |")
