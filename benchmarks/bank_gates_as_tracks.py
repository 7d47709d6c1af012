"""A bank's gates flown as evaluation tracks: each banked inverted gate becomes a two-waypoint
track (the gate, then a waypoint after it from the run's sampler) flown by
``evaluate.evaluate_tracks`` from the track's hover start, which for a hover-start bank
(``ProblemConfig(start="hover")``) is the bank's own first state. Compares with the
evaluation tracks' inverted first gates (200 random tracks, seed 0).

    .venv/bin/python benchmarks/bank_gates_as_tracks.py RUN_OR_POLICY results/transitions/bank_hover.npz
"""
import dataclasses
import sys

import jax
import jax.numpy as jnp
import numpy as np

from aster_jax import evaluate, transitions as T
from aster_jax import tracks as tr

pol, bank_path = sys.argv[1], sys.argv[2]
policy, cfg = evaluate.load_eval_policy(pol)[:2]
bank = T.load_bank(bank_path)
sp = tr.SamplerParams.from_config(cfg)
lo, hi = np.asarray(cfg.workspace_lo) + 0.2, np.asarray(cfg.workspace_hi) - 0.2
tracks = []
for i in range(bank.size):
    g, R = np.asarray(bank.gate_pos[i], float), np.asarray(bank.gate_rot[i], float)
    p2, r2 = tr.sample_next_waypoint(jax.random.PRNGKey(100 + i), jnp.asarray(g, jnp.float32), sp)
    t = tr.Track(name=f"bank{i}", pos=np.stack([g, np.asarray(p2, float)]), rot=np.stack([R, np.asarray(r2, float)]),
                 time_limit_s=15.0)
    tracks.append(dataclasses.replace(t, start_pos=np.clip(t.resolved_start()[0], lo, hi)))
gap = max(float(np.abs(t.start_pos - np.asarray(bank.states.x_q[i, 0])).max()) for i, t in enumerate(tracks))
print(f"largest |track start - bank state 0|: {gap:.2g} m (small for a hover-start bank)")
res = evaluate.evaluate_tracks(policy, tracks, evaluate.eval_env_config(cfg, tracks=tracks))
n = sum(m["waypoints_passed"] >= 1 for m in res.metrics)
print(f"{pol}: the bank's gates flown as tracks: {n} / {len(tracks)} passed")
ev = [t for t in evaluate.random_tracks(200, 10, evaluate.paper_sampler(cfg), seed=0) if t.inverted[0]]
res = evaluate.evaluate_tracks(policy, ev, evaluate.eval_env_config(cfg, tracks=ev))
print(f"{pol}: the evaluation tracks' inverted first gates: {sum(m['waypoints_passed'] >= 1 for m in res.metrics)} / {len(ev)} passed")
