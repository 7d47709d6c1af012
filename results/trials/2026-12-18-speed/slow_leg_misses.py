"""One-off analysis (twenty-second session; no test): what happens on a slow leg. Records a
policy on the first 200 validation tracks (seed 2); for each leg slower than 1.6 s, counts
the earlier crossings of the gate ahead's plane in the +x_T direction that did not count
as a traversal, and why (farther than L = 0.75 m from the gate centre, or the attitude
error at least eps_theta = 25 deg), and the path flown.

    .venv/bin/python results/trials/2026-12-18-speed/slow_leg_misses.py [POLICY]   (default results/policy)
"""
import sys

import numpy as np

from aster_jax import evaluate as ev
from aster_jax.env import EnvConfig

policy, cfg, _ = ev.load_eval_policy(sys.argv[1] if len(sys.argv) > 1 else "results/policy")
tracks = ev.random_tracks(200, 10, ev.paper_sampler(EnvConfig()), 2)
res = ev.evaluate_tracks(policy, tracks, ev.eval_env_config(cfg, tracks=tracks), record=True)
dt, L, eps = res.config.dt, res.config.L, res.config.eps_theta
n_slow, n_miss_far, n_miss_att, n_miss_both, n_no_cross, paths, straight = 0, 0, 0, 0, 0, [], []
for m, t, f in zip(res.metrics, tracks, res.flights):
    gt = [g for g in m["gate_time_s"] if g is not None]
    for k in range(len(gt) - 1):
        if gt[k + 1] - gt[k] <= 1.6:
            continue
        n_slow += 1
        i0, i1 = int(round(gt[k] / dt)), int(round(gt[k + 1] / dt))
        p, R = t.pos[k + 1], t.rot[k + 1]
        s = (f.x_q[i0:i1] - p) @ R[:, 0]
        cross = np.nonzero((s[:-1] <= 0) & (s[1:] > 0))[0] + 1  # crossings before the counted one
        cross = cross[cross < len(s) - 1]
        if len(cross) == 0:
            n_no_cross += 1
        for c in cross:
            far = np.linalg.norm(f.x_q[i0 + c] - p) >= L
            rel = R.T @ f.rot[i0 + c]
            att = np.degrees(np.arccos(np.clip((np.trace(rel) - 1) / 2, -1, 1))) >= eps
            n_miss_both += far and att
            n_miss_far += far and not att
            n_miss_att += att and not far
        paths.append(np.sum(np.linalg.norm(np.diff(f.x_q[i0:i1 + 1], axis=0), axis=1)))
        straight.append(np.linalg.norm(p - t.pos[k]))
print(f"{n_slow} slow legs (> 1.6 s) in 200 tracks; path flown {np.mean(paths):.2f} m for {np.mean(straight):.2f} m straight")
print(f"failed crossings of the gate plane before the pass: too far only {n_miss_far}, attitude only {n_miss_att}, "
      f"both {n_miss_both}; slow legs without a failed crossing {n_no_cross}")
