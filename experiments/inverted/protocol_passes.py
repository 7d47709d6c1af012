"""In what state does a policy leave the protocol's inverted gates? (issue 35): for every
inverted gate passed after a gate the policy passed itself (the eval's ``inverted_from_flight``
passes and the inverted gates passed after inverted ones; not where the episode ends in the same
step) on the protocol's random tracks, flown as
``aster-jax eval RUN --track random --seed 2`` flies them (the deterministic policy, the
nominal vehicle, the same resets), the state right after the pass, tested by
``recoverable.py``'s simple recovery controller and printed by the gate's height as there.

    .venv/bin/python experiments/inverted/protocol_passes.py RUN_OR_POLICY [...] [--num-tracks 1000] [--seed 2]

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


def protocol_passes(policy, num_tracks=1000, seed=2):
    """(states after the passes, their vehicles, gate heights, the floor) of the inverted gates
    passed from flight on the protocol's ``num_tracks`` random tracks of ``seed``."""
    saved = report.load_policy(policy)
    tracks = evaluate.resolve_tracks("random", num_tracks, 10, seed, saved.env_config)
    cfg = evaluate.eval_env_config(saved.env_config, 1.0, 1.0, tracks)
    env = AsterEnv(cfg, track=tracks[0])
    nets = networks.make_networks(saved.policy.network)
    params = saved.policy.params
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(seed), i))(jnp.arange(len(tracks)))
    n_steps = max(int(round(t.time_limit_s / cfg.dt)) for t in tracks)

    def one(c, _):
        st, alive = c
        s0 = st.pipeline_state
        out = jax.vmap(env.step)(st, nets.deterministic_action(params, st.obs))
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policy", nargs="+")
    ap.add_argument("--num-tracks", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=2)
    a = ap.parse_args(argv)
    for p in a.policy:
        table(f"{p}: inverted gates passed from flight on the protocol's {a.num_tracks} tracks (seed {a.seed})",
              *protocol_passes(p, a.num_tracks, a.seed))
    return 0


if __name__ == "__main__":
    sys.exit(main())
