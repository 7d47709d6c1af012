"""One-off analysis of an eval's metrics.csv (fourteenth session; no test): the share of
reached gates that ended the flight, by gate kind (as benchmarks/gate_pass_rates.py) and
height band, with the end causes; and the mean seconds between consecutive traversals.

    .venv/bin/python results/trials/2026-12-17-pure-ppo/where_it_fails.py EVAL.csv
"""
import collections
import csv
import sys

import numpy as np

from aster_jax import evaluate as ev
from aster_jax import tracks as tr

rows = list(csv.DictReader(open(sys.argv[1])))
seed = int(rows[0]["track"].split("-")[1][1:])
tracks = ev.random_tracks(len(rows), 10, seed=seed)
reached, failed, causes = collections.Counter(), collections.Counter(), collections.Counter()
gaps = []
for r, t in zip(rows, tracks):
    n = int(r["waypoints_passed"])
    inv = np.asarray(tr.is_inverted(t.rot))
    for i in range(min(n + 1, 10)):
        z = t.pos[i, 2]
        key = (("I" if inv[i] else "U") + "<-" + ("start" if i == 0 else ("I" if inv[i - 1] else "U")),
               "z<1" if z < 1 else ("z<2" if z < 2 else "z>=2"))
        reached[key] += 1
        if i == n:
            failed[key] += 1
            causes[key, r["crash_cause"] or ("timeout" if r["timed_out"] == "True" else "?")] += 1
    times = [float(x) for x in r["gate_time_s"].split() if x != "-"]
    gaps += list(np.diff(times))
for k in sorted(reached):
    print(*k, f"ended {failed[k]}/{reached[k]} = {failed[k] / reached[k]:.2f}",
          {c: v for (kk, c), v in causes.items() if kk == k})
print(f"{np.mean(gaps):.2f} s per gate (mean), {np.median(gaps):.2f} s (median), {len(gaps)} gate-to-gate legs")
