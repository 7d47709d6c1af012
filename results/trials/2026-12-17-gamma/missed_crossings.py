"""One-off analysis (thirteenth session; no test): plane crossings of the current gate without a
traversal on the paper's 200 random tracks, by reason (more than L = 0.75 m off, attitude error
over 25 deg). Usage: python missed_crossings.py RUN [TIME_LIMIT_S (default 15)]."""
import collections
import dataclasses
import sys

import numpy as np

from aster_jax import evaluate as ev

run = sys.argv[1]
limit = float(sys.argv[2]) if len(sys.argv) > 2 else 15.0
policy, base, _ = ev.load_eval_policy(run)
tracks = [dataclasses.replace(t, time_limit_s=limit) for t in ev.random_tracks(200, 10, ev.paper_sampler(base), 0)]
cfg = ev.eval_env_config(base, 1.0, 1.0, tracks)
res = ev.evaluate_tracks(policy, tracks, cfg, seed=0, record=True)


def angle_deg(ra, rb):
    return np.degrees(np.arccos(np.clip((np.trace(ra.T @ rb) - 1.0) / 2.0, -1.0, 1.0)))


count = collections.Counter()
for t, m, f in zip(tracks, res.metrics, res.flights):
    n = len(f.x_q)
    current = np.zeros(n, int)  # index of the current gate at each recorded step
    for tt in (x for x in m["gate_time_s"] if x is not None):
        current[int(round(tt / 0.01)):] += 1
    for s in range(1, n):
        g = current[s - 1]
        if g >= len(t.pos) or current[s] != g:
            continue
        x_t = t.rot[g][:, 0]
        if (f.x_q[s - 1] - t.pos[g]) @ x_t <= 0.0 < (f.x_q[s] - t.pos[g]) @ x_t:
            d = np.linalg.norm(f.x_q[s] - t.pos[g])
            if d < 2.0:
                key = ("I" if t.rot[g][2, 2] < 0 else "U") + (" dist" if d >= 0.75 else "") + (
                    " att" if angle_deg(t.rot[g], f.rot[s]) >= 25.0 else "")
                count[key] += 1
print(run, "time limit", limit, "s; success", sum(m["success"] for m in res.metrics),
      "; crossings within 2 m of the current gate without a traversal:", dict(count))
