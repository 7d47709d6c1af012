"""Where the protocol's random tracks end (issue 35): for each evaluated run, the gate at which
each of its tracks stopped, by that gate's kind and the kind of the gate before it.

    .venv/bin/python experiments/inverted/track_ends.py RUN/eval/metrics.csv [...]

The tracks are regenerated from the protocol (``evaluate.random_tracks(1000, 10, None, 2)``,
the 1000 tracks of ``aster-jax eval --track random --seed 2 --num-tracks 1000``); a track that
passed ``k`` of its gates ended at gate ``k``. "first": the first gate, flown from the hover
start 1 m behind it (``tracks.sampled_track``).
"""

import csv
import sys

import numpy as np

from aster_jax import evaluate

KINDS = ("first inverted", "first upright", "inverted after upright", "inverted after inverted",
         "upright after inverted", "upright after upright", "completed")


def ends(rows, tracks) -> dict:
    out = dict.fromkeys(KINDS, 0)
    for track, row in zip(tracks, rows):
        inv = np.asarray(track.rot)[:, 2, 2] < 0
        k = int(row["waypoints_passed"])
        if k >= len(inv):
            kind = "completed"
        elif k == 0:
            kind = "first " + ("inverted" if inv[0] else "upright")
        else:
            kind = ("inverted" if inv[k] else "upright") + " after " + ("inverted" if inv[k - 1] else "upright")
        out[kind] += 1
    return out


def main(paths) -> int:
    tracks = evaluate.random_tracks(1000, 10, None, 2)
    first_inv = sum(bool(np.asarray(t.rot)[0, 2, 2] < 0) for t in tracks)
    print(f"{len(tracks)} tracks, {first_inv} with an inverted first gate")
    print("| run | " + " | ".join(KINDS) + " |")
    print("|---|" + "---|" * len(KINDS))
    for path in paths:
        rows = list(csv.DictReader(open(path)))
        if len(rows) != len(tracks) or rows[0]["track"] != "random-s2-000":
            print(f"{path}: not the protocol's 1000 tracks of seed 2", file=sys.stderr)
            return 2
        e = ends(rows, tracks)
        print(f"| {path} | " + " | ".join(str(e[k]) for k in KINDS) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
