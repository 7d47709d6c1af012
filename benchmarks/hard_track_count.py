"""How many of the paper's random evaluation tracks hold an inverted gate of the kinds the
transition optimiser almost never flew (results/transitions/sampler_feasibility.md): below
1 m, or more than 1 m below the waypoint before it.

    .venv/bin/python benchmarks/hard_track_count.py [NUM_TRACKS] [SEED]   # default 200 0
"""

import sys

import numpy as np

from aster_jax import evaluate


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    n, seed = (int(argv[0]) if argv else 200), (int(argv[1]) if len(argv) > 1 else 0)
    low = drop = either = 0
    for t in evaluate.random_tracks(n, 10, seed=seed):
        inv, z = np.asarray(t.inverted, bool), t.pos[:, 2]
        is_low = bool(np.any(inv & (z < 1.0)))
        is_drop = bool(np.any(inv[1:] & (z[1:] - z[:-1] < -1.0)))
        low, drop, either = low + is_low, drop + is_drop, either + (is_low or is_drop)
    print(f"{n} random tracks (seed {seed}): an inverted waypoint below 1 m in {low}; one more than 1 m "
          f"below the waypoint before it in {drop}; either in {either}; neither in {n - either}")


if __name__ == "__main__":
    main()
