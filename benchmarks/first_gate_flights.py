"""How a policy fails the inverted first gate of random tracks: per flight, the smallest
attitude error to the gate's z-axis, when it happened, and the distance to the gate and
the position along its x_T then (negative: short of the gate's plane).

    .venv/bin/python benchmarks/first_gate_flights.py RUN [N]   # the first N (10) such tracks
"""

import sys

import numpy as np

from aster_jax import evaluate as E


def main(argv=None):
    argv = sys.argv[1:] if argv is None else argv
    if not argv:
        raise SystemExit(__doc__)
    n = int(argv[1]) if len(argv) > 1 else 10
    policy, cfg, _ = E.load_eval_policy(argv[0])
    tracks = [t for t in E.random_tracks(200, 10, seed=0) if bool(t.inverted[0])][:n]
    res = E.evaluate_tracks(policy, tracks, E.eval_env_config(cfg, 1.0, 1.0, tracks), record=True)
    for t, f, m in zip(tracks, res.flights, res.metrics):
        g, r = t.pos[0], t.rot[0]
        d = f.x_q - g
        att = np.degrees(np.arccos(np.clip(f.rot[:, :, 2] @ r[:, 2], -1.0, 1.0)))
        i = int(np.argmin(att))
        print(f"{t.name}: passed {m['waypoints_passed']}; closest attitude {att[i]:.0f} deg at t = {f.t[i]:.2f} s, "
              f"{np.linalg.norm(d[i]):.2f} m from the gate, {d[i] @ r[:, 0]:+.2f} m along x_T; "
              f"flight ends at {f.t[-1]:.2f} s")


if __name__ == "__main__":
    main()
