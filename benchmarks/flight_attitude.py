"""A policy's attitude along one named track: the quadrotor position and the body axes
z_B (thrust) and x_B (nose) in the world frame every few control steps, with the
waypoints, their inverted flags and the gate-pass times (the deterministic flight of
``aster-jax eval``).

    .venv/bin/python benchmarks/flight_attitude.py POLICY [TRACK] [EVERY]   # ribbon, every 5 steps
"""

import sys

import numpy as np

from aster_jax import evaluate
from aster_jax import tracks as tr


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if not argv:
        raise SystemExit(__doc__)
    name = argv[1] if len(argv) > 1 else "ribbon"
    every = int(argv[2]) if len(argv) > 2 else 5
    policy = evaluate.load_eval_policy(argv[0])[0]
    track = tr.named_track(name)
    res = evaluate.evaluate_tracks(policy, [track], evaluate.eval_env_config(tracks=[track]), record=True)
    m, f = res.metrics[0], res.flights[0]
    print(f"{name}: passed {m['waypoints_passed']}/{track.n_waypoints}, crashed {m['crashed']}, "
          f"gate times {m['gate_time_s']}")
    for p, inv in zip(np.round(track.pos, 2).tolist(), np.asarray(track.inverted).tolist()):
        print(f"  waypoint {p} {'inverted' if inv else 'upright'}")
    print("   t s   x_q (m)               z_B                   x_B")
    for i in range(0, len(f.t), every):
        R = np.asarray(f.rot[i])
        print(f"{f.t[i]:6.2f}  {np.round(f.x_q[i], 2)}  {np.round(R[:, 2], 2)}  {np.round(R[:, 0], 2)}")


if __name__ == "__main__":
    main()
