"""One-off check (twenty-second session; no test): is the protocol's gate heading what makes
its random tracks slower than the paper's? The shipped policy on the protocol's 200 random
tracks of seed 0 as they are (x_T: the direction from the previous waypoint, turned by
U(-45, 45) deg, a choice of this project: the paper gives none), and on the same positions
and upright/inverted flags with x_T turned to the horizontal BISECTOR of the incoming and
outgoing legs (as a racing gate faces; the last gate: the incoming leg), so the turn at a
gate is split between its two sides.

    .venv/bin/python results/trials/2026-12-18-speed/gate_heading.py
"""
import dataclasses

import numpy as np

from aster_jax import evaluate as ev
from aster_jax import tracks as tr
from aster_jax.env import EnvConfig


def unit_xy(v):
    return v[:2] / (np.linalg.norm(v[:2]) + 1e-12)


def bisector(t: tr.Track) -> tr.Track:
    rot = []
    for k in range(t.n_waypoints):
        d_in = unit_xy(t.pos[k] - t.pos[k - 1]) if k > 0 else np.array([t.rot[0][0, 0], t.rot[0][1, 0]])
        d = d_in + unit_xy(t.pos[k + 1] - t.pos[k]) if k + 1 < t.n_waypoints else d_in
        d = d if np.linalg.norm(d) > 1e-6 else d_in  # a reversal: keep the incoming leg
        rot.append(np.asarray(tr.waypoint_rot(float(np.arctan2(d[1], d[0])), bool(t.rot[k][2, 2] < 0))))
    t2 = dataclasses.replace(t, name=t.name + "-bisector", rot=np.array(rot), start_pos=None)
    start, _ = t2.resolved_start()
    lo, hi = np.asarray(EnvConfig().workspace_lo) + 0.2, np.asarray(EnvConfig().workspace_hi) - 0.2
    return dataclasses.replace(t2, start_pos=np.clip(start, lo, hi))  # as evaluate.random_tracks does


policy, cfg, _ = ev.load_eval_policy("results/policy")
base = ev.random_tracks(200, 10, ev.paper_sampler(EnvConfig()), 0)
for name, tracks in [("protocol", base), ("bisector", [bisector(t) for t in base])]:
    s = ev.evaluate_tracks(policy, tracks, ev.eval_env_config(cfg, tracks=tracks)).summary()
    print(f"{name}: {s['successes']} / {s['tracks']} successful, mean completion {s['mean_completion_time_s']:.2f} s, "
          f"mean speed {s['mean_avg_speed_mps']:.2f} m/s, crashes {s['crashes']}, time-outs {s['timeouts']}")
