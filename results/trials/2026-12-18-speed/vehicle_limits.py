"""One-off analysis (twenty-second session; no test): how close a policy flies to the
vehicle's limits. Records it on the first 40 validation tracks (seed 2) and prints, over
the successful flights, percentiles of the quadrotor's specific force |a_q + g| (second
differences of the recorded positions; the thrust alone gives at most T_max / m_q =
3.5 g (m_q + m_l) / m_q = 38.2 m/s^2, less the cable's pull) and of its rotation rate
(the angle between consecutive recorded attitudes over dt; the commanded body rates are
limited to 10, 10, 3 rad/s).

    .venv/bin/python results/trials/2026-12-18-speed/vehicle_limits.py [POLICY]   (default results/policy)
"""
import sys

import numpy as np

from aster_jax import evaluate as ev
from aster_jax.env import EnvConfig

policy, cfg, _ = ev.load_eval_policy(sys.argv[1] if len(sys.argv) > 1 else "results/policy")
tracks = ev.random_tracks(40, 10, ev.paper_sampler(EnvConfig()), 2)
res = ev.evaluate_tracks(policy, tracks, ev.eval_env_config(cfg, tracks=tracks), record=True)
dt = res.config.dt
force, rate = [], []
for m, f in zip(res.metrics, res.flights):
    if not m["success"]:
        continue
    force.append(np.linalg.norm(np.diff(f.x_q, 2, axis=0) / dt ** 2 + np.array([0.0, 0.0, 9.81]), axis=1))
    rel = np.einsum("nji,njk->nik", f.rot[:-1], f.rot[1:])
    rate.append(np.arccos(np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)) / dt)
force, rate = np.concatenate(force), np.concatenate(rate)
print(f"specific force m/s^2, 10/50/90/99th percentile: {' / '.join(f'{x:.1f}' for x in np.percentile(force, [10, 50, 90, 99]))}; "
      f"share of the time above 25 m/s^2: {100 * np.mean(force > 25):.0f} %")
print(f"rotation rate rad/s, 10/50/90/99th percentile: {' / '.join(f'{x:.1f}' for x in np.percentile(rate, [10, 50, 90, 99]))}; "
      f"share of the time above 8 rad/s: {100 * np.mean(rate > 8):.0f} %")
