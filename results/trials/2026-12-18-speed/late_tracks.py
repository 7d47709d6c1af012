"""One-off analysis (twenty-second session; no test): are the tracks that finish after the
10 s limit slow throughout, or slow on one leg? Reads an eval with a longer limit (e.g.
``--time-limit 15``) and, for the tracks completed after 10 s, counts their legs slower
than 1.6 s and how many would finish within 10 s if their slowest such leg (or all of
them) had taken 0.9 s, the mean leg.

    .venv/bin/python results/trials/2026-12-18-speed/late_tracks.py results/trials/2026-12-18-stall/eval_random_15s_R1t15.csv
"""
import csv
import sys

late, one, every, n_slow, longest = 0, 0, 0, [], []
for r in csv.DictReader(open(sys.argv[1])):
    if r["success"] != "True":
        continue
    gt = [float(v) for v in r["gate_time_s"].split()]
    if gt[-1] <= 10.0:
        continue
    legs = [b - a for a, b in zip(gt, gt[1:])]
    excess = sorted((leg - 0.9 for leg in legs if leg > 1.6), reverse=True)
    late += 1
    one += gt[-1] - sum(excess[:1]) <= 10.0
    every += gt[-1] - sum(excess) <= 10.0
    n_slow.append(len(excess))
    longest.append(max(legs))
print(f"{late} tracks completed after 10 s ({sys.argv[1]}); legs slower than 1.6 s per such track: "
      f"{sorted(n_slow)}; their longest leg: mean {sum(longest) / late:.2f} s")
print(f"within 10 s if the slowest slow leg took 0.9 s: {one} of {late}; if every slow leg did: {every} of {late}")
