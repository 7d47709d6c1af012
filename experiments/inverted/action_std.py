"""The exploration noise a policy trains with, per action (issue 35, H19 and H20): the policy
flown stochastically in its own training env (the package's env of its config), and at every
visited state its pre-tanh std ``softplus(scale) + 0.001`` per action, the share of sampled
actions beyond |0.95| (saturated by the tanh), and the deterministic action's magnitude.

    .venv/bin/python experiments/inverted/action_std.py RUN/policy [...] [--envs 64] [--steps 500]

The logged ``loss/entropy`` is the entropy of the pre-tanh Gaussian summed over the four
actions, so one action's std can carry it; this splits it. Actions: thrust, roll, pitch and
yaw rate (normalised).
"""

import argparse
import sys

import jax
import jax.numpy as jnp
import numpy as np

from aster_jax import networks, rundir
from aster_jax.env import AsterEnv

ACTIONS = ("thrust", "roll rate", "pitch rate", "yaw rate")


def measure(policy_path, envs=64, steps=500, seed=0) -> dict:
    """{"std": (steps*envs, 4), "saturated": (4,), "mode_abs": (4,)} over the visited states."""
    sp = rundir.open_policy(policy_path)
    env = AsterEnv(sp.env_config)
    nets = networks.make_networks(sp.policy.network)
    params = sp.policy.params

    def one(state, key):
        dp = nets.dist_params(params, state.obs)
        raw = nets.dist.sample_no_postprocessing(dp, key)
        a = jnp.tanh(raw)
        std = jax.nn.softplus(dp[..., 4:]) + 0.001
        return jax.vmap(env.step)(state, a), (std, jnp.abs(a) > 0.95, jnp.abs(nets.dist.mode(dp)))

    @jax.jit
    def run(key):
        k0, k1 = jax.random.split(key)
        state = jax.vmap(env.reset)(jax.random.split(k0, envs))
        _, out = jax.lax.scan(one, state, jax.random.split(k1, steps))
        return out

    std, sat, mode = (np.asarray(x).reshape(-1, 4) for x in run(jax.random.PRNGKey(seed)))
    return {"std": std, "saturated": sat.mean(0), "mode_abs": mode.mean(0)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policies", nargs="+")
    ap.add_argument("--envs", type=int, default=64)
    ap.add_argument("--steps", type=int, default=500)
    args = ap.parse_args(argv)
    print("| policy | action | std p10 / p50 / p90 | sampled beyond 0.95 | mean abs(tanh(mean)) |")
    print("|---|---|---|---|---|")
    for path in args.policies:
        m = measure(path, args.envs, args.steps)
        for i, name in enumerate(ACTIONS):
            p10, p50, p90 = np.percentile(m["std"][:, i], [10, 50, 90])
            print(f"| {path} | {name} | {p10:.2f} / {p50:.2f} / {p90:.2f} | {100 * m['saturated'][i]:.0f} % "
                  f"| {m['mode_abs'][i]:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
