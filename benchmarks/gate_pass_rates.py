"""Where random tracks fail: the pass rate of each kind of gate, from an eval's metrics.csv.

``aster-jax eval POLICY --track random`` writes one row per track with the number of
waypoints passed; the first gate not passed is where the flight ended. This regenerates the
same tracks (``evaluate.random_tracks``, the paper's sampler, the seed read from the track
names ``random-s{seed}-{i}`` that ``aster-jax eval --seed`` writes) and
counts, for every gate a policy reached, whether it was passed, by kind: ``I`` inverted,
``U`` upright, after an inverted (``<-I``) or upright (``<-U``) gate, or first (``<-start``,
from the hover start 1 m behind it); the inverted gates by height; and the inverted gates
after upright ones split into those at least 1 m high and less than 0.5 m below their
predecessor (what ``EnvConfig(wp_height_inverted_lo=1.0, wp_inverted_max_drop=0.5)``
samples) and the rest (results/transitions/sampler_feasibility.md: the optimiser flew 3 of
31 below 1 m and none of 19 more than 1 m below an upright gate).

    .venv/bin/aster-jax eval results/policy --track random --no-figure --out /tmp/ev
    .venv/bin/python benchmarks/gate_pass_rates.py /tmp/ev/metrics.csv
"""

from __future__ import annotations

import collections
import csv
import re
import sys

import numpy as np

from aster_jax import evaluate
from aster_jax import tracks as tr


def reachable(z: float, z_prev: float) -> bool:
    """An inverted gate at least 1 m high and less than 0.5 m below the gate before it."""
    return z >= 1.0 and z_prev - z < 0.5


def track_seed(rows: list[dict]) -> int:
    """The ``--seed`` of the random tracks named in ``rows`` (``random-s{seed}-{i:03d}``, in
    order from 0); ValueError when the names are not one seed's tracks in order."""
    seeds = set()
    for i, row in enumerate(rows):
        m = re.fullmatch(r"random-s(\d+)-(\d+)", row["track"])
        if m is None or int(m.group(2)) != i:
            raise ValueError(f"row {i}: track {row['track']!r} is not random-s<seed>-{i:03d}")
        seeds.add(int(m.group(1)))
    if len(seeds) != 1:
        raise ValueError(f"tracks of several seeds: {sorted(seeds)}")
    return seeds.pop()


def gate_pass_rates(rows: list[dict], n_waypoints: int = 10, seed: int = 0):
    """``(by_kind, by_height)``: ``{kind: (failed, reached)}`` and ``{height: (failed, reached)}``
    for inverted gates (heights rounded to 0.5 m). Kinds include ``I<-U reachable`` and
    ``I<-U low/dropping`` (see ``reachable``), a split of ``I<-U``."""
    tracks = evaluate.random_tracks(len(rows), n_waypoints, seed=seed)
    failed, reached = collections.Counter(), collections.Counter()
    h_failed, h_reached = collections.Counter(), collections.Counter()
    for row, t in zip(rows, tracks):
        k = int(row["waypoints_passed"])
        inv = np.asarray(tr.is_inverted(t.rot))
        for i in range(min(k + 1, n_waypoints)):
            before = "start" if i == 0 else ("I" if inv[i - 1] else "U")
            kind = ("I" if inv[i] else "U") + "<-" + before
            reached[kind] += 1
            sub = None
            if kind == "I<-U":
                sub = "I<-U " + ("reachable" if reachable(float(t.pos[i][2]), float(t.pos[i - 1][2])) else "low/dropping")
                reached[sub] += 1
            h = round(float(t.pos[i][2]) * 2) / 2
            if inv[i]:
                h_reached[h] += 1
            if i == k:
                failed[kind] += 1
                if sub is not None:
                    failed[sub] += 1
                if inv[i]:
                    h_failed[h] += 1
    return ({k: (failed[k], reached[k]) for k in sorted(reached)},
            {h: (h_failed[h], h_reached[h]) for h in sorted(h_reached)})


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 1:
        raise SystemExit(__doc__)
    rows = [r for r in csv.DictReader(open(argv[0])) if r["track"].startswith("random-")]
    if not rows:
        raise SystemExit(f"{argv[0]}: no random-track rows (an eval of --track random writes them)")
    try:
        seed = track_seed(rows)
    except ValueError as e:
        raise SystemExit(f"{argv[0]}: {e}") from None
    by_kind, by_height = gate_pass_rates(rows, int(rows[0]["n_waypoints"]), seed)
    print(f"{len(rows)} random tracks (seed {seed}); gate kind: passed / reached")
    for kind, (f, n) in by_kind.items():
        print(f"  {kind:20s} {n - f:4d} / {n:4d}  ({(n - f) / n:.0%})")
    print("inverted gates by height: passed / reached")
    for h, (f, n) in by_height.items():
        print(f"  z ~ {h:.1f} m: {n - f} / {n}")


if __name__ == "__main__":
    main()
