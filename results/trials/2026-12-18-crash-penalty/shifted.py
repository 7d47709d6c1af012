"""One-off (sixteenth session; no test). shifted.py RUN DZ [N]: fly N seed-2 random tracks with every gate and the start raised by DZ m."""
import dataclasses, sys
import numpy as np
from aster_jax import evaluate as ev
run, dz = sys.argv[1], float(sys.argv[2]); n = int(sys.argv[3]) if len(sys.argv) > 3 else 1000
policy, cfg, _ = ev.load_eval_policy(run)
cfg = ev.paper_sampler(cfg)
tracks = ev.random_tracks(n, 10, cfg, seed=2)
sh = [dataclasses.replace(t, pos=t.pos + [0, 0, dz], start_pos=np.asarray(t.start_pos) + [0, 0, dz]) for t in tracks]
res = ev.evaluate_tracks(policy, sh, ev.eval_env_config(cfg, tracks=sh))
s = res.summary()
print(run, "dz", dz, {k: s[k] for k in s if not isinstance(s[k], (list, dict))})
print("crash causes", s.get("crash_causes"))
