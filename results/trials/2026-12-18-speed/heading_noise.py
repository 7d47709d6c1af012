"""One-off check (twenty-second session; no test): the shipped policy on the protocol's 200
random tracks of seed 0 with the gate-heading noise h changed (the protocol's x_T is the
direction of travel from the previous waypoint turned by U(-h, h), h = 45 deg, a choice of
this project: the paper gives none).

    .venv/bin/python results/trials/2026-12-18-speed/heading_noise.py 45 0
"""
import dataclasses
import sys

from aster_jax import evaluate as ev
from aster_jax.env import EnvConfig

policy, cfg, _ = ev.load_eval_policy("results/policy")
for h in [float(x) for x in sys.argv[1:]]:
    tracks = ev.random_tracks(200, 10, dataclasses.replace(EnvConfig(), heading_noise_deg=h), 0)
    s = ev.evaluate_tracks(policy, tracks, ev.eval_env_config(cfg, tracks=tracks)).summary()
    print(f"h {h:g} deg: {s['successes']} / {s['tracks']} successful, mean completion {s['mean_completion_time_s']:.2f} s, "
          f"mean speed {s['mean_avg_speed_mps']:.2f} m/s, crashes {s['crashes']}, time-outs {s['timeouts']}")
