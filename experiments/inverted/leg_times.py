"""How long the legs of the protocol's random tracks take (issue 35): for each evaluated run,
the time between consecutive gates passed, by the kinds of the two gates (U upright, I
inverted), with the straight-line distance between them.

    .venv/bin/python experiments/inverted/leg_times.py RUN/eval/metrics.csv [...]
    .venv/bin/python experiments/inverted/leg_times.py --yaw RUN/eval/metrics.csv [...]

``--yaw``: the upright-to-upright legs only, split by the heading change between the two
gates' ``x_T`` (the yaw the traversal test's full rotation asks the vehicle to turn by).

The tracks are regenerated as in ``track_ends.py`` (``evaluate.random_tracks(1000, 10, None, 2)``);
a leg counts only where both gates were passed (``gate_time_s`` in the eval metrics.csv).
"""

import csv
import math
import sys

import numpy as np

from aster_jax import evaluate


def legs(rows, tracks) -> dict:
    """{kind "U->I": [(seconds, metres, heading change deg), ...]} over the legs flown."""
    out = {}
    for track, row in zip(tracks, rows):
        rot, pos = np.asarray(track.rot), np.asarray(track.pos)
        inv = rot[:, 2, 2] < 0
        t = [float(x) for x in row["gate_time_s"].split() if x != "-"]
        for k in range(1, len(t)):
            kind = ("I" if inv[k - 1] else "U") + "->" + ("I" if inv[k] else "U")
            turn = math.degrees(math.acos(float(np.clip(rot[k - 1][:, 0] @ rot[k][:, 0], -1.0, 1.0))))
            out.setdefault(kind, []).append((t[k] - t[k - 1], float(np.linalg.norm(pos[k] - pos[k - 1])), turn))
    return out


def by_turn(v, edges=(0, 30, 60, 90, 120, 150, 180)):
    """[(lo, hi, n, s p50, m p50, m/s p50)] of legs ``v`` by their heading change in [lo, hi) deg."""
    a = np.array(v)
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (a[:, 2] >= lo) & ((a[:, 2] < hi) if hi < edges[-1] else (a[:, 2] <= hi))
        if m.any():
            out.append((lo, hi, int(m.sum()), float(np.median(a[m, 0])), float(np.median(a[m, 1])),
                        float(np.median(a[m, 1] / a[m, 0]))))
    return out


def main(paths) -> int:
    tracks = evaluate.random_tracks(1000, 10, None, 2)
    if paths and paths[0] == "--yaw":
        print("| run | heading change deg | n | s p50 | m p50 | m/s p50 |")
        print("|---|---|---|---|---|---|")
        for path in paths[1:]:
            with open(path, newline="") as f:
                rows = list(csv.DictReader(f))
            for lo, hi, n, s, m, v in by_turn(legs(rows, tracks).get("U->U", [])):
                print(f"| {path} | {lo}-{hi} | {n} | {s:.2f} | {m:.2f} | {v:.2f} |")
        return 0
    print("| run | leg | n | s p50 | s p90 | m p50 | m/s p50 |")
    print("|---|---|---|---|---|---|---|")
    for path in paths:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
        for kind, v in sorted(legs(rows, tracks).items()):
            a = np.array(v)
            print(f"| {path} | {kind} | {len(a)} | {np.median(a[:, 0]):.2f} | {np.percentile(a[:, 0], 90):.2f} | "
                  f"{np.median(a[:, 1]):.2f} | {np.median(a[:, 1] / a[:, 0]):.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
