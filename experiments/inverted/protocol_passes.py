"""In what state does a policy leave the protocol's inverted gates? (issue 35): for every
inverted gate passed after a gate the policy passed itself (the eval's ``inverted_from_flight``
passes and the inverted gates passed after inverted ones; not where the episode ends in the same
step) on the protocol's random tracks, flown as
``aster-jax eval RUN --track random --seed 2`` flies them (the deterministic policy, the
nominal vehicle, the same resets), the state right after the pass, tested by
``recoverable.py``'s simple recovery controller and printed by the gate's height as there.

    .venv/bin/python experiments/inverted/protocol_passes.py RUN_OR_POLICY [...] [--num-tracks 1000] [--seed 2]

``--approach``: instead, the flight before each inverted gate passed after an upright one
(from the eval's recorded flights): the height above the gate, the vertical speed and the tilt
0.8 ... 0 s before the pass, medians by the gate's height.

The training-env twins are ``recoverable.py --policy RUN [--arm ARM]`` (stochastic actions in a
training env) and ``pass_eval.py`` (a policy flown from H10's pass seeds).
"""
import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from recoverable import table  # noqa: E402

from aster_jax import evaluate, networks, report  # noqa: E402
from aster_jax import tracks as tr  # noqa: E402
from aster_jax.env import AsterEnv  # noqa: E402


def protocol(policy, num_tracks, seed):
    """(the saved policy, the protocol's random tracks, the eval's env config), as ``aster-jax eval``."""
    saved = report.load_policy(policy)
    tracks = evaluate.resolve_tracks("random", num_tracks, 10, seed, saved.env_config)
    return saved, tracks, evaluate.eval_env_config(saved.env_config, 1.0, 1.0, tracks)


def protocol_env(policy, num_tracks, seed):
    """(the eval's env, the deterministic ``obs -> action``, the reset keys, the steps, the
    tracks, the env config) of the protocol, for flying it step by step."""
    saved, tracks, cfg = protocol(policy, num_tracks, seed)
    nets = networks.make_networks(saved.policy.network)
    params = saved.policy.params
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(seed), i))(jnp.arange(len(tracks)))
    n_steps = max(int(round(t.time_limit_s / cfg.dt)) for t in tracks)
    return AsterEnv(cfg, track=tracks[0]), lambda obs: nets.deterministic_action(params, obs), keys, n_steps, tracks, cfg


def protocol_passes(policy, num_tracks=1000, seed=2):
    """(states after the passes, their vehicles, gate heights, the floor) of the inverted gates
    passed from flight on the protocol's ``num_tracks`` random tracks of ``seed``."""
    env, act, keys, n_steps, tracks, cfg = protocol_env(policy, num_tracks, seed)

    def one(c, _):
        st, alive = c
        s0 = st.pipeline_state
        out = jax.vmap(env.step)(st, act(st.obs))
        keep = alive & (out.metrics["inverted_traversals"] > 0) & (s0.n_traversed > 0) & (out.done <= 0)
        return (out, alive & (out.done <= 0)), (keep, out.pipeline_state.sys, out.pipeline_state.params,
                                                 s0.wp_pos[:, 0, 2])

    def run(keys, arrays):
        st = jax.vmap(env.reset_with_track)(keys, arrays)
        return jax.lax.scan(one, (st, jnp.ones(len(tracks), bool)), None, length=n_steps)[1]

    keep, state, vehicle, h = jax.jit(run)(keys, tr.stack_tracks(tracks))
    keep = np.asarray(keep).reshape(-1)
    flat = lambda a: np.asarray(a).reshape((-1,) + a.shape[2:])[keep]  # noqa: E731
    return jax.tree.map(flat, state), jax.tree.map(flat, vehicle), flat(h), float(cfg.episode.workspace_lo[2])


def approach(policy, num_tracks=1000, seed=2, offsets=(-0.8, -0.6, -0.4, -0.2, 0.0)):
    """The approach to each inverted gate passed after an upright one (the eval's
    ``inverted_from_flight`` passes), from ``evaluate_tracks``' recorded flights: at each time
    offset from the pass, the quadrotor's height above the gate, its vertical speed (central
    difference of the recorded positions) and its tilt; medians, split by the gate's height."""
    saved, tracks, cfg = protocol(policy, num_tracks, seed)
    res = evaluate.evaluate_tracks(saved.policy, tracks, cfg, seed=seed, record=True)
    dt = cfg.dt
    rows = []  # (gate height, gap since the upright gate [s], [dz, v_z, tilt] per offset)
    for t, m, f in zip(res.tracks, res.metrics, res.flights):
        times = m["gate_time_s"]
        for k in range(1, len(times)):
            if not (t.inverted[k] and not t.inverted[k - 1] and times[k] is not None and times[k - 1] is not None):
                continue
            i0 = int(round(times[k] / dt))
            per = []
            for o in offsets:
                i = min(max(i0 + int(round(o / dt)), 1), len(f.t) - 2)
                vz = (f.x_q[i + 1, 2] - f.x_q[i - 1, 2]) / (2 * dt)
                tilt = np.degrees(np.arccos(np.clip(f.rot[i, 2, 2], -1, 1)))
                per.append((f.x_q[i, 2] - t.pos[k, 2], vz, tilt))
            rows.append((t.pos[k, 2], times[k] - times[k - 1], np.array(per)))
    print(f"\n{policy}: the approach to its {len(rows)} inverted gates passed after an upright one "
          f"({num_tracks} protocol tracks, seed {seed}); medians of height above the gate [m] / v_z [m/s] / tilt [deg]")
    print("| gate height | n | time since the upright gate [s] | " + " | ".join(f"{o:+.1f} s" for o in offsets) + " |")
    print("|---|---|---|" + "---|" * len(offsets))
    for lo, hi in ((0.5, 1.0), (1.0, 1.5), (1.5, 2.0), (2.0, 3.01)):
        sel = [r for r in rows if lo <= r[0] < hi]
        if not sel:
            continue
        per = np.median(np.stack([r[2] for r in sel]), axis=0)
        gap = np.median([r[1] for r in sel])
        cells = " | ".join(f"{d:+.2f} / {v:+.1f} / {a:.0f}" for d, v, a in per)
        print(f"| {lo:.1f}-{min(hi, 3.0):.1f} m | {len(sel)} | {gap:.2f} | {cells} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policy", nargs="+")
    ap.add_argument("--num-tracks", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=2)
    ap.add_argument("--approach", action="store_true",
                    help="instead: the approach to the inverted gates (height above the gate, v_z, tilt before the pass)")
    a = ap.parse_args(argv)
    for p in a.policy:
        if a.approach:
            approach(p, a.num_tracks, a.seed)
            continue
        table(f"{p}: inverted gates passed from flight on the protocol's {a.num_tracks} tracks (seed {a.seed})",
              *protocol_passes(p, a.num_tracks, a.seed))
    return 0


if __name__ == "__main__":
    sys.exit(main())
