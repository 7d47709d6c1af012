"""How often a policy passes the inverted gate of a roll seed (``plugins.RollSeedEnv``):
every environment starts on a feasible roll seed and flies its deterministic policy (``--stochastic``:
as in training) for ``--steps`` steps; a success is the seed's inverted gate passed. Split by
where the seed starts: upright (tilt < 90 deg: the roll still to be begun or half done) or
past 90 deg; the open-loop commands of the seed pass 100 % (``roll_stats.py``).

    .venv/bin/python experiments/inverted/roll_eval.py RUN_OR_POLICY [--envs 2048] [--steps N] [--turn] [--reveal D [--cone DEG]]

``--turn``: the seeds of ``plugins.TurnRollSeedEnv`` (a banked turn before the roll).
"""

import argparse
import json
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import plugins  # noqa: E402
import reveal  # noqa: E402
from aster_jax import networks, rundir, so3  # noqa: E402


class RollOnlyEnv(plugins.RollSeedEnv):
    """Every reset a roll seed; ``is_hdss`` marks the feasible ones (the rest are not counted)."""

    def _training_start(self, params, k_seed, k_wp):
        k_roll, k_next = jax.random.split(jax.random.fold_in(k_seed, 0x5011), 2)[:2]
        sys_, a_prev, p1, r1, ok, _ = self.roll_seed(k_roll, params)
        p2, r2 = self.sample_next_waypoint(k_next, p1)
        return sys_, a_prev, jnp.stack([p1, p2]), jnp.stack([r1, r2]), ok


class TurnRollOnlyEnv(RollOnlyEnv, plugins.TurnRollSeedEnv):
    """``RollOnlyEnv`` on the seeds of ``plugins.TurnRollSeedEnv``."""


def measure(policy, envs=2048, steps=80, stochastic=False, seed=0, turn=False, reveal_d=None, cone=None):
    sp = rundir.open_policy(policy)
    cfg = sp.env_config
    env = (TurnRollOnlyEnv if turn else RollOnlyEnv)(cfg)
    if reveal_d is not None:
        reveal.install(cfg.obs, reveal_d, cone)
    nets = networks.make_networks(sp.policy.network)
    params = sp.policy.params
    state = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(seed), envs))
    s0 = state.pipeline_state
    ok = s0.is_hdss
    tilt = jnp.degrees(jnp.arccos(jnp.clip(jax.vmap(so3.quat_to_rot)(s0.sys.quat)[:, 2, 2], -1, 1)))

    def one(carry, key):
        st, alive, passed = carry
        dp = nets.dist_params(params, st.obs)
        a = jnp.tanh(nets.dist.sample_no_postprocessing(dp, key)) if stochastic else nets.dist.mode(dp)
        out = jax.vmap(env.step)(st, a)
        hit = alive & (out.metrics["inverted_traversals"] > 0)
        return (out, alive & ~(out.done > 0) & ~hit, passed | hit), None

    keys = jax.random.split(jax.random.PRNGKey(seed + 1), steps)
    (_, _, passed), _ = jax.jit(lambda c, k: jax.lax.scan(one, c, k))((state, ok, jnp.zeros(envs, bool)), keys)
    up = ok & (tilt < 90.0)
    dn = ok & (tilt >= 90.0)
    f = lambda m: float(jnp.sum(passed & m) / jnp.maximum(jnp.sum(m), 1))  # noqa: E731
    return {"policy": str(policy), "turn": turn, "stochastic": stochastic, "feasible_seeds": int(jnp.sum(ok)),
            "passed": f(ok), "passed_from_upright": f(up), "upright_seeds": int(jnp.sum(up)),
            "passed_from_past_90deg": f(dn), "past_90deg_seeds": int(jnp.sum(dn))}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policy", nargs="+")
    ap.add_argument("--envs", type=int, default=2048)
    ap.add_argument("--steps", type=int, default=None, help="steps flown (default 80, with --turn 150)")
    ap.add_argument("--stochastic", action="store_true")
    ap.add_argument("--turn", action="store_true", help="the seeds of plugins.TurnRollSeedEnv")
    ap.add_argument("--reveal", type=float, default=None, metavar="D",
                    help="the policy sees reveal.py's observation (the reveal arms)")
    ap.add_argument("--cone", type=float, default=None, metavar="DEG", help="reveal.py's cone (with --reveal)")
    a = ap.parse_args(argv)
    for p in a.policy:
        print(json.dumps(measure(p, a.envs, a.steps or (150 if a.turn else 80), a.stochastic, turn=a.turn,
                                 reveal_d=a.reveal, cone=a.cone)), flush=True)


if __name__ == "__main__":
    main()
