"""What happens after an inverted gate on the protocol's random tracks (issue 35): for each
evaluated run, the gates that follow a passed inverted gate, split by that inverted gate's
height and by the next gate's kind, with how the track ended when the next gate was missed.

    .venv/bin/python experiments/inverted/after_inverted.py NAME=RUN/eval/metrics.csv [...]

The tracks are the protocol's (``evaluate.random_tracks(1000, 10, None, 2)``, those of
``aster-jax eval --track random --seed 2 --num-tracks 1000``); a track that passed ``k`` gates
ended at gate ``k`` (its ``crash_cause`` or ``timed_out`` says how). Seconds of CPU, no flight.
"""

import csv
import sys
from collections import Counter

import numpy as np

from aster_jax import evaluate

BINS = ((0.5, 1.0), (1.0, 1.5), (1.5, 2.0), (2.0, 3.01))


def after_inverted(rows, tracks) -> list[dict]:
    """One record per passed inverted gate that has a gate after it."""
    out = []
    for track, row in zip(tracks, rows):
        pos = np.asarray(track.pos)
        inv = np.asarray(track.rot)[:, 2, 2] < 0
        passed = int(row["waypoints_passed"])
        for j in range(min(passed, len(inv) - 1)):  # gate j passed, gate j + 1 exists
            if not inv[j]:
                continue
            ok = passed > j + 1
            end = "passed" if ok else ("timeout" if row["timed_out"] == "True" else row["crash_cause"] or "?")
            out.append(dict(z=float(pos[j, 2]), dz=float(pos[j + 1, 2] - pos[j, 2]),
                            next_inv=bool(inv[j + 1]), ok=ok, end=end))
    return out


def table(name: str, recs: list[dict]) -> list[str]:
    lines = []
    for kind, sel in (("upright next", [r for r in recs if not r["next_inv"]]),
                      ("inverted next", [r for r in recs if r["next_inv"]])):
        cells = []
        for lo, hi in BINS:
            b = [r for r in sel if lo <= r["z"] < hi]
            cells.append(f"{sum(r['ok'] for r in b)}/{len(b)}" if b else "-")
        missed = Counter(r["end"] for r in sel if not r["ok"])
        lines.append(f"| {name} | {kind} | " + " | ".join(cells)
                     + f" | {sum(r['ok'] for r in sel)}/{len(sel)} | "
                     + ", ".join(f"{k} {v}" for k, v in missed.most_common()) + " |")
    return lines


def main(args) -> int:
    tracks = evaluate.random_tracks(1000, 10, None, 2)
    print("| run | gate after the inverted one | " + " | ".join(f"inverted gate at {lo}-{hi:.1f} m" for lo, hi in BINS)
          + " | all | how the missed ones ended |")
    print("|---|---|" + "---|" * (len(BINS) + 2))
    for arg in args:
        name, _, path = arg.rpartition("=")
        rows = list(csv.DictReader(open(path)))
        if len(rows) != len(tracks) or rows[0]["track"] != "random-s2-000":
            print(f"{path}: not the protocol's 1000 tracks of seed 2", file=sys.stderr)
            return 2
        print("\n".join(table(name or path, after_inverted(rows, tracks))))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
