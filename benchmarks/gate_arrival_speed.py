"""How fast a policy flies through the upright gate before an inverted one, against the
start speeds of the transition bank (results/transitions/bank.json: 1.5 / 2.4 / 3.7 m/s,
p10 / p50 / p90).

    .venv/bin/python benchmarks/gate_arrival_speed.py RUN_OR_POLICY

Flies the paper's 200 random 10-waypoint tracks (seed 0) deterministically with recording
and, for every gate of kind U (upright, after an upright gate or first) that was passed and
is followed by a gate that was reached, reports the quadrotor's speed at its closest
approach to the passed gate, split by the kind of the next gate (I inverted / U upright) and
by whether that next gate was passed.
"""

import sys

import numpy as np

from aster_jax import evaluate as E


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if not argv:
        raise SystemExit(__doc__)
    policy, cfg, _ = E.load_eval_policy(argv[0])
    tracks = E.random_tracks(200, 10, seed=0)
    res = E.evaluate_tracks(policy, tracks, E.eval_env_config(cfg, 1.0, 1.0, tracks), record=True)
    speeds = {}
    for t, f, m in zip(tracks, res.flights, res.metrics):
        passed = int(m["waypoints_passed"])
        inv = t.inverted
        for j in range(1, min(passed + 1, t.n_waypoints)):  # gate j reached, gate j-1 passed
            if inv[j - 1]:
                continue
            k = int(np.argmin(np.linalg.norm(f.x_q - t.pos[j - 1], axis=1)))
            key = ("I" if inv[j] else "U", "passed" if passed > j else "failed")
            speeds.setdefault(key, []).append(float(f.speed[k]))
    print(f"{argv[0]}: speed (m/s) through an upright gate, by the next gate; p10 / p50 / p90 (count)")
    for key in sorted(speeds):
        v = np.asarray(speeds[key])
        p = np.percentile(v, [10, 50, 90])
        print(f"  next {key[0]} {key[1]:6s}  {p[0]:5.2f} / {p[1]:5.2f} / {p[2]:5.2f}  ({v.size})")


if __name__ == "__main__":
    main()
