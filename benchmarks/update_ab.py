"""Issue 38, side by side: ``ppo.Trainer`` now against the update it had before, in one
process, timed in alternation, and the numbers compared.

The reference (``DirectTrainer``) is ``ppo.Trainer`` with ``update`` as it was at a7bb13e:
``V(obs)`` and ``V(final_obs)`` on all ``T x B`` rows, ``jax.random.permutation`` and
``x[perm]`` per leaf. "shuffle" changes only the minibatch shuffle: ``ppo.permutation`` (the
same permutation by single-operand radix passes) and ``ppo.shuffled_minibatches`` (the float
leaves packed, one gather). "new" is ``ppo.Trainer`` as it is now: the shuffle and
``ppo.bootstrap_values`` (``final_obs_t == obs_{t+1}`` where no episode ended, so the value net
runs on the final observations only where one did, compacted) and, above ``ppo.GRAD_BLOCK_ROWS``
rows per minibatch, each minibatch's gradient summed over row blocks (``ppo.ppo_loss_grad``);
"unblocked" is ``ppo.Trainer`` without the row blocks. All start from the same state; after ``--check-iters``
iterations the parameters are compared (sha256 printed): the shuffle alone ("shuffle") must
keep every number; the value rows ("new") differ by float rounding (XLA's dot rows depend on
how many rows a dot has and which dots it merges).

    .venv/bin/python benchmarks/update_ab.py                        # default preset's settings
    .venv/bin/python benchmarks/update_ab.py --preset aster         # the aster preset's env
    .venv/bin/python benchmarks/update_ab.py --num-envs 4096 --minibatches 4 --epochs 5 --iters-per-call 2
    .venv/bin/python benchmarks/update_ab.py --curves 600             # learning curves, seeds 0 and 1
    ... --num-envs 4096 --minibatches 4 --epochs 5 --curves 50       # the recipe's (windows of 50)
    .venv/bin/python benchmarks/update_ab.py --num-envs 32 --rounds 2 --check-iters 4   # a quick try
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import statistics
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

from aster_jax import config as C
from aster_jax import ppo
from aster_jax.env import AsterEnv


class DirectTrainer(ppo.Trainer):
    """``ppo.Trainer`` with the update of a7bb13e (the reference for timing and numbers); with
    ``fast_shuffle = True`` the new shuffle (``ppo.permutation``, ``ppo.shuffled_minibatches``)
    and the old value rows: the change that keeps every number."""

    fast_shuffle = False

    def update(self, params, opt_state, data, key):
        cfg, nets = self.config, self.networks
        value = nets.value(params, data.obs)
        next_value = nets.value(params, data.final_obs)
        advantage, target = ppo.compute_gae(data.reward * cfg.reward_scaling, value, next_value, data.done,
                                            data.truncation, cfg.gamma, cfg.gae_lambda)
        batch = ppo.Batch(obs=data.obs, raw_action=data.raw_action, log_prob=data.log_prob,
                          advantage=advantage, target=target)
        n = cfg.steps_per_iteration
        batch = jax.tree_util.tree_map(lambda x: x.reshape((n,) + x.shape[2:]), batch)

        def loss_fn(w, b):
            return ppo.ppo_loss(nets, ppo._with_weights(params, w), b, cfg)

        grad_fn = jax.grad(loss_fn, has_aux=True)

        def minibatch_step(carry, minibatch):
            weights, opt_state = carry
            grads, metrics = grad_fn(weights, minibatch)
            metrics["loss/grad_norm"] = optax.tree.norm(grads)
            updates, opt_state = self.optimizer.update(grads, opt_state, weights)
            return (optax.apply_updates(weights, updates), opt_state), metrics

        def epoch_step(carry, key_epoch):
            if self.fast_shuffle:
                minibatches = ppo.shuffled_minibatches(batch, ppo.permutation(key_epoch, n), cfg.num_minibatches)
            else:
                perm = jax.random.permutation(key_epoch, n)
                minibatches = jax.tree_util.tree_map(
                    lambda x: x[perm].reshape((cfg.num_minibatches, n // cfg.num_minibatches) + x.shape[1:]), batch)
            return jax.lax.scan(minibatch_step, carry, minibatches)

        (weights, opt_state), metrics = jax.lax.scan(epoch_step, (ppo._weights(params), opt_state),
                                                     jax.random.split(key, cfg.num_epochs))
        return ppo._with_weights(params, weights), opt_state, jax.tree_util.tree_map(jnp.mean, metrics)


class ShuffleTrainer(DirectTrainer):
    fast_shuffle = True


class UnblockedTrainer(ppo.Trainer):
    """``ppo.Trainer`` without the row blocks of a minibatch's gradient (changes 1-3 only)."""

    grad_block_rows = 1 << 30


def digest(tree) -> str:
    h = hashlib.sha256()
    for x in jax.tree_util.tree_leaves(tree):
        h.update(np.asarray(x).tobytes())
    return h.hexdigest()[:16]


def settings(args):
    """The preset's config and its PPO config with the command line's overrides."""
    cfg = C.preset(args.preset)
    over = {k: v for k, v in (("num_envs", args.num_envs), ("num_minibatches", args.minibatches),
                              ("num_epochs", args.epochs)) if v is not None}
    return cfg, dataclasses.replace(cfg.ppo, **over)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="default", help="whose env and PPO settings (default: %(default)s)")
    ap.add_argument("--num-envs", type=int, default=None, help="override ppo.num_envs")
    ap.add_argument("--minibatches", type=int, default=None, help="override ppo.num_minibatches")
    ap.add_argument("--epochs", type=int, default=None, help="override ppo.num_epochs")
    ap.add_argument("--iters-per-call", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=6, help="alternating timed calls per trainer")
    ap.add_argument("--warm-iters", type=int, default=10, help="training iterations before timing")
    ap.add_argument("--check-iters", type=int, default=10, help="iterations compared for equal numbers")
    ap.add_argument("--json", default=None, help="write the figures here")
    ap.add_argument("--curves", type=int, default=0, metavar="ITERS",
                    help="instead: train reference and new ITERS iterations from each --seeds and compare "
                         "their learning curves")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--block-rows", type=int, default=None, metavar="ROWS",
                    help="also time ppo.Trainer with its gradients over row blocks of at most ROWS ('blocksROWS')")
    args = ap.parse_args(argv)
    if args.curves:
        return curves(args)

    cfg, pcfg = settings(args)
    if pcfg.desired_kl > 0.0 or pcfg.expert_coef > 0.0:
        raise SystemExit("update_ab.py: the reference update has no adaptive learning rate or expert")
    env = AsterEnv(cfg.env)
    trainers = {"reference": DirectTrainer(pcfg, env), "shuffle": ShuffleTrainer(pcfg, env),
                "unblocked": UnblockedTrainer(pcfg, env), "new": ppo.Trainer(pcfg, env)}
    if args.block_rows:
        trainers[f"blocks{args.block_rows}"] = type("BlockTrainer", (ppo.Trainer,), {"grad_block_rows": args.block_rows})(
            pcfg, env)
    print(f"preset {args.preset}: {pcfg.num_envs} envs x {pcfg.unroll_length} steps, {pcfg.num_minibatches} "
          f"minibatches x {pcfg.num_epochs} epochs; {jax.devices()[0].device_kind}", flush=True)

    state0 = jax.jit(trainers["new"].init)(jax.random.PRNGKey(0))
    # Same numbers: check_iters iterations in one call each, from the same state.
    runs = {name: tr.run(state0, args.check_iters) for name, tr in trainers.items()}
    digests = {name: digest(r[0].params) for name, r in runs.items()}
    m_ref = runs["reference"][1]
    worst = {name: max(float(np.max(np.abs(np.asarray(r[1][k]) - np.asarray(m_ref[k])))) for k in m_ref)
             for name, r in runs.items()}
    ends = float(np.sum(np.asarray(m_ref["episode/count"])))
    print(f"after {args.check_iters} iterations ({ends:.0f} episode ends), params sha256: "
          + ", ".join(f"{k} {v} (metrics differ by <= {worst[k]:.3g})" for k, v in digests.items()), flush=True)

    # Timing: compile, warm up on real training states, then alternate (rotating the order).
    compile_s, compiled = {}, {}
    for name, tr in trainers.items():
        t = time.perf_counter()
        compiled[name] = tr.compiled_run(args.iters_per_call).lower(state0).compile()
        compile_s[name] = time.perf_counter() - t
    state = runs["reference"][0]
    for _ in range(max(0, args.warm_iters - args.check_iters) // args.iters_per_call):
        state = jax.block_until_ready(compiled["reference"](state)[0])
    names = list(trainers)
    times = {k: [] for k in names}
    for r in range(args.rounds):
        for name in names[r % len(names):] + names[:r % len(names)]:
            t = time.perf_counter()
            jax.block_until_ready(compiled[name](state))
            times[name].append((time.perf_counter() - t) / args.iters_per_call)
    steps = pcfg.num_envs * pcfg.unroll_length
    ratio = {k: statistics.median(o / n for o, n in zip(times["reference"], times[k])) for k in names}
    for name in names:
        t = times[name]
        print(f"{name:>9}: compile {compile_s[name]:5.1f} s | per iteration best {1e3 * min(t):6.1f} ms, median "
              f"{1e3 * statistics.median(t):6.1f} ms ({steps / statistics.median(t):,.0f} env-steps/s) | "
              f"reference / this, median of {args.rounds} rounds: {ratio[name]:.3f}", flush=True)
    if args.json:
        res = {"preset": args.preset, "num_envs": pcfg.num_envs, "iters_per_call": args.iters_per_call,
               "rounds": args.rounds, "params_sha256": digests, "largest_metric_difference": worst,
               "compile_s": compile_s, "ms_per_iteration": {k: [1e3 * t for t in v] for k, v in times.items()},
               "median_ratio_reference_over": ratio}
        with open(args.json, "w") as f:
            json.dump(res, f, indent=1)
    return 0 if digests["shuffle"] == digests["reference"] else 1


CURVE_KEYS = ("episode/return", "episode/traversals", "episode/length", "loss/value")


def curves(args) -> int:
    """Learning curves of the reference and the new update from the same seeds: mean of each
    metric over windows of 50 iterations; the difference new - reference beside the spread
    between the seeds (the criterion of issue 38 for a change of the arithmetic)."""
    cfg, pcfg = settings(args)
    env = AsterEnv(cfg.env)
    chunk = 50
    out = {}
    for name, tr in (("reference", DirectTrainer(pcfg, env)), ("new", ppo.Trainer(pcfg, env))):
        for seed in args.seeds:
            t0 = time.perf_counter()
            state = jax.jit(tr.init)(jax.random.PRNGKey(seed))
            rows = []
            for _ in range(args.curves // chunk):
                state, m = tr.run(state, chunk)
                rows.append({k: float(np.mean(np.asarray(m[k]))) for k in CURVE_KEYS if k in m})
            out[f"{name}/{seed}"] = rows
            if not rows:
                raise SystemExit(f"--curves {args.curves}: fewer than one window of {chunk} iterations")
            print(f"{name} seed {seed}: {time.perf_counter() - t0:.0f} s; " + ", ".join(
                f"{k} {rows[-1][k]:.3f}" for k in rows[-1]), flush=True)
    steps = pcfg.num_envs * pcfg.unroll_length * chunk
    print(f"window means (each {chunk} iterations = {steps:,} env-steps): reference / new, per seed")
    for k in CURVE_KEYS:
        print(k)
        for w in range(args.curves // chunk):
            vals = {key: rows[w][k] for key, rows in out.items()}
            print(f"  {(w + 1) * steps / 1e6:6.1f}M  " + "  ".join(
                f"s{seed}: {vals[f'reference/{seed}']:8.3f} / {vals[f'new/{seed}']:8.3f}" for seed in args.seeds))
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"preset": args.preset, "num_envs": pcfg.num_envs, "window_iterations": chunk,
                       "curves": out}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
