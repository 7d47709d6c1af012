"""What happens when a policy, flown as in training (stochastic actions, the training env),
meets an inverted gate right after passing an upright one (issue 35, hypotheses 4 and 5).

    .venv/bin/python experiments/inverted/attempts.py RUN [--envs 512] [--steps 3000]
        [--p-retry 0.5] [--deterministic] [--std 0.6 ...] [--straight] [--reveal D [--reveal-cone DEG]]

An *attempt* starts at the step an upright gate is passed whose successor is inverted, and
ends at the first of: the inverted gate passed (success), a crash, the stall limit, the time
limit. Printed: attempts, the share of each outcome, the summed reward from the start to the
outcome per outcome, and the attempts per 1000 env-steps. ``--p-retry`` flies
``plugins.RetryEnv`` (failed attempts restart from their start), so the figure is what a
retry arm would see at its first iteration. ``--std S`` flies the policy's mean with a fixed
pre-tanh std S (state-independent) instead of its own: how much exploration noise a policy's
inverted pass tolerates. ``own_std_mean`` is the policy's own std, averaged over the steps.
``--reveal D``: the policy sees ``reveal.py``'s observation (as the ``reveal`` arms trained).
"""

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

import plugins  # noqa: E402
from aster_jax import rundir  # noqa: E402
import reveal  # noqa: E402
from aster_jax import networks  # noqa: E402

OUTCOMES = ("success", "crash", "stall", "time")


class StraightRetryEnv(plugins.StraightTransitionEnv, plugins.RetryEnv):
    """RetryEnv's attempt bookkeeping on StraightTransitionEnv's transitions."""

    def __init__(self, config=None, track=None, p_retry=0.0):
        plugins.StraightTransitionEnv.__init__(self, config, track)
        self.p_retry, self.max_uses = float(p_retry), 4


def measure(policy_path, envs=512, steps=3000, p_retry=0.0, deterministic=False, seed=0, std=None, straight=False):
    sp = rundir.open_policy(policy_path)
    env = (StraightRetryEnv if straight else plugins.RetryEnv)(sp.env_config, p_retry=p_retry)
    nets = networks.make_networks(sp.policy.network)  # by the module: reveal.install replaces it
    params = sp.policy.params
    reset, step = jax.vmap(env.reset), jax.vmap(env.step)

    def one(carry, key):
        state, open_, ret, tot = carry
        s0 = state.pipeline_state
        dp = nets.dist_params(params, state.obs)
        if std is not None:  # the policy's mean with a fixed pre-tanh std in place of its own
            raw = dp[..., :4] + std * jax.random.normal(key, dp[..., :4].shape)
        else:
            raw = nets.dist.sample_no_postprocessing(dp, key)
        a = nets.dist.mode(dp) if deterministic else jnp.tanh(raw)
        out = step(state, a)
        m, done = out.metrics, out.done > 0
        passed = m["traversals"] > 0
        cur_inv = s0.wp_rot[:, 0, 2, 2] < 0.0
        start = out.info["attempt_start"]  # RetryEnv's own test: an upright gate passed, an inverted one next
        ret = ret + jnp.where(open_, out.reward, 0.0)
        ends = {"success": open_ & passed & cur_inv,
                "crash": open_ & (m["crash"] > 0), "stall": open_ & (m["stalled"] > 0),
                "time": open_ & (m["truncated"] > 0)}
        ended = ends["success"] | done
        tot = dict(tot)
        for k, e in ends.items():
            tot[k] = tot[k] + jnp.sum(e)
            tot["ret_" + k] = tot["ret_" + k] + jnp.sum(jnp.where(e, ret, 0.0))
        tot["attempts"] = tot["attempts"] + jnp.sum(start)
        tot["own_std"] = tot["own_std"] + jnp.mean(jax.nn.softplus(dp[..., 4:]) + 0.001)
        tot["retries"] = tot["retries"] + jnp.sum(out.info["retried"])
        tot["inverted_traversals"] = tot["inverted_traversals"] + jnp.sum(m["inverted_traversals"])
        open_ = (open_ & ~ended) | start | (out.info["retried"] > 0)
        ret = jnp.where(open_ & ~start & ~(out.info["retried"] > 0), ret, 0.0)
        return (out, open_, ret, tot), None

    keys = jax.random.split(jax.random.PRNGKey(seed), steps + 1)
    state = reset(jax.random.split(keys[0], envs))
    names = ["attempts", "retries", "inverted_traversals", "own_std"] + list(OUTCOMES) + ["ret_" + k for k in OUTCOMES]
    tot = {k: jnp.zeros((), jnp.float32) for k in names}
    carry = (state, jnp.zeros((envs,), bool), jnp.zeros((envs,), jnp.float32), tot)
    t0 = time.time()
    carry, _ = jax.jit(lambda c, k: jax.lax.scan(one, c, k))(carry, keys[1:])
    tot = {k: float(v) for k, v in carry[3].items()}
    n = sum(tot[k] for k in OUTCOMES)
    row = {"policy": str(policy_path), "straight": straight, "envs": envs, "steps": steps, "p_retry": p_retry,
           "deterministic": deterministic, "std": std, "own_std_mean": tot["own_std"] / steps,
           "attempts": tot["attempts"], "retries": tot["retries"],
           "attempts_per_1000_steps": 1000 * tot["attempts"] / (envs * steps),
           "inverted_traversals_per_1000_steps": 1000 * tot["inverted_traversals"] / (envs * steps),
           "wall_s": round(time.time() - t0, 1)}
    for k in OUTCOMES:
        row["share_" + k] = tot[k] / max(n, 1)
        row["mean_return_" + k] = tot["ret_" + k] / max(tot[k], 1)
    return row


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policy")
    ap.add_argument("--envs", type=int, default=512)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--p-retry", type=float, default=0.0)
    ap.add_argument("--deterministic", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--std", type=float, action="append",
                    help="fly the policy's mean with this fixed pre-tanh std instead of its own (repeatable)")
    ap.add_argument("--straight", action="store_true",
                    help="the transitions of plugins.StraightTransitionEnv (the inverted gate 2-4 m ahead of the upright one)")
    ap.add_argument("--reveal", type=float, default=None, metavar="D",
                    help="show the policy reveal.py's observation (the gate revealed within D m)")
    ap.add_argument("--reveal-cone", type=float, default=None, metavar="DEG")
    a = ap.parse_args(argv)
    if a.reveal is not None:
        reveal.install(rundir.open_policy(a.policy).env_config.obs, a.reveal, a.reveal_cone)
    for std in a.std or [None]:
        print(json.dumps(measure(a.policy, a.envs, a.steps, a.p_retry, a.deterministic, a.seed, std, a.straight)), flush=True)


if __name__ == "__main__":
    main()
