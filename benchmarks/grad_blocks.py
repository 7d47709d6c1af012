"""One PPO minibatch gradient over all its rows at once against the same gradient summed over
row blocks (issue 38): do large minibatches (the recipe's 32,768 rows) lose FP32 throughput to
the cache, and does accumulating over blocks win it back? Timing and a numbers check only.

    .venv/bin/python benchmarks/grad_blocks.py                     # 2,048 and 32,768 rows
    .venv/bin/python benchmarks/grad_blocks.py --rows 32768 --blocks 1 2 4 8 16

The loss is ``ppo.ppo_loss`` (the default networks, 2 x 128 tanh, 37 observations; random
data). The blocked form normalises the advantages over the whole minibatch first (as
``ppo_loss`` does), then sums each block's share of the mean losses, so it is the same
function up to float summation order; the script prints the largest relative difference of
the gradients. Best of ``--repeats`` calls after the compile, FLOPs from the jaxpr.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from train_throughput import count_flops, cpu_peak_flops  # noqa: E402

from aster_jax import config as C, ppo  # noqa: E402
from aster_jax.networks import gaussian_entropy, make_networks  # noqa: E402


def blocked_grad(nets, cfg, params, batch, blocks):
    """The gradient of ``ppo_loss`` (w.r.t. the weights, ``ppo._weights``) accumulated over
    ``blocks`` row blocks (a ``lax.scan``)."""
    rows = batch.obs.shape[0]
    adv = batch.advantage
    if cfg.normalize_advantage:
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    batch = batch.replace(advantage=adv)

    def block_loss(w, b):
        p = ppo._with_weights(params, w)
        dp = nets.dist_params(p, b.obs)
        log_ratio = nets.dist.log_prob(dp, b.raw_action) - b.log_prob
        ratio = jnp.exp(log_ratio)
        surrogate = jnp.minimum(ratio * b.advantage,
                                jnp.clip(ratio, 1.0 - cfg.clip_eps, 1.0 + cfg.clip_eps) * b.advantage)
        value = nets.value(p, b.obs)
        total = (-surrogate.sum() + cfg.value_coef * 0.5 * jnp.sum(jnp.square(value - b.target))
                 - cfg.entropy_coef * gaussian_entropy(nets.dist, dp).sum())
        return total / rows

    g = jax.grad(block_loss)
    split = jax.tree_util.tree_map(lambda x: x.reshape((blocks, rows // blocks) + x.shape[1:]), batch)

    def body(acc, b):
        return jax.tree_util.tree_map(jnp.add, acc, g(ppo._weights(params), b)), None

    zero = jax.tree_util.tree_map(jnp.zeros_like, ppo._weights(params))
    return jax.lax.scan(body, zero, split)[0]


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rows", type=int, nargs="+", default=[2048, 32768])
    ap.add_argument("--blocks", type=int, nargs="+", default=[1, 4, 8, 16])
    ap.add_argument("--repeats", type=int, default=7)
    a = ap.parse_args()
    cfg = C.preset("default")
    nets = make_networks(cfg.ppo.network)
    params = nets.init(jax.random.PRNGKey(0))
    peak = cpu_peak_flops()[0]
    for rows in a.rows:
        k = jax.random.split(jax.random.PRNGKey(1), 5)
        batch = ppo.Batch(obs=jax.random.normal(k[0], (rows, nets.config.observation_size)),
                          raw_action=jax.random.normal(k[1], (rows, nets.config.action_size)),
                          log_prob=jax.random.normal(k[2], (rows,)) - 3.0,
                          advantage=jax.random.normal(k[3], (rows,)), target=jax.random.normal(k[4], (rows,)))
        full = lambda p, b: jax.grad(  # noqa: E731
            lambda w: ppo.ppo_loss(nets, ppo._with_weights(p, w), b, cfg.ppo)[0])(ppo._weights(p))
        ref = jax.jit(full)(params, batch)
        for blocks in a.blocks:
            if rows % blocks:
                continue
            fn = full if blocks == 1 else (lambda p, b, n=blocks: blocked_grad(nets, cfg.ppo, p, b, n))
            compiled = jax.jit(fn).lower(params, batch).compile()
            out = jax.block_until_ready(compiled(params, batch))
            best = float("inf")
            for _ in range(a.repeats):
                t = time.perf_counter()
                jax.block_until_ready(compiled(params, batch))
                best = min(best, time.perf_counter() - t)
            flops = count_flops(jax.make_jaxpr(fn)(params, batch).jaxpr)[1]
            diff = max(float(jnp.max(jnp.abs(x - y)) / (jnp.max(jnp.abs(y)) + 1e-30))
                       for x, y in zip(jax.tree_util.tree_leaves(out), jax.tree_util.tree_leaves(ref)))
            print(f"{rows:6d} rows, {blocks:3d} blocks of {rows // blocks:6d}: {best * 1e3:8.2f} ms, "
                  f"{flops / best / 1e9:6.1f} GFLOP/s ({flops / best / peak * 100:4.1f} % of FP32 peak), "
                  f"{best / rows * 1e9:6.0f} ns per row; max relative difference to one block {diff:.1e}", flush=True)


if __name__ == "__main__":
    main()
