"""How long the legs of the protocol's random tracks take (issue 35): for each evaluated run,
the time between consecutive gates passed, by the kinds of the two gates (U upright, I
inverted), with the straight-line distance between them.

    .venv/bin/python experiments/inverted/leg_times.py RUN/eval/metrics.csv [...]

The tracks are regenerated as in ``track_ends.py`` (``evaluate.random_tracks(1000, 10, None, 2)``);
a leg counts only where both gates were passed (``gate_time_s`` in the eval metrics.csv).
"""

import csv
import sys

import numpy as np

from aster_jax import evaluate


def legs(rows, tracks) -> dict:
    """{kind "U->I": [(seconds, metres), ...]} over the legs flown."""
    out = {}
    for track, row in zip(tracks, rows):
        inv = np.asarray(track.rot)[:, 2, 2] < 0
        pos = np.asarray(track.pos)
        t = [float(x) for x in row["gate_time_s"].split() if x != "-"]
        for k in range(1, len(t)):
            kind = ("I" if inv[k - 1] else "U") + "->" + ("I" if inv[k] else "U")
            out.setdefault(kind, []).append((t[k] - t[k - 1], float(np.linalg.norm(pos[k] - pos[k - 1]))))
    return out


def main(paths) -> int:
    tracks = evaluate.random_tracks(1000, 10, None, 2)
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
