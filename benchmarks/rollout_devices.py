"""The rollout on one host device against the same rollout split over two (issue 38): is the
single-threaded env step's time halved by a second device? Timing only, no training.

    XLA_FLAGS=--xla_force_host_platform_device_count=2 .venv/bin/python benchmarks/rollout_devices.py

Both from the same state after a few training iterations: ``ppo.Trainer.rollout`` jitted on one
device (512 envs), and the same function under ``shard_map`` over a 2-device mesh with 256 envs
per device (each shard its own env batch, resets compacted per shard; the same key on both
shards, so the action noise repeats: timing only). Best of ``--repeats`` calls after a warm-up.
"""
import argparse
import dataclasses
import time

import jax
import jax.numpy as jnp
from jax.sharding import Mesh, PartitionSpec as P

from aster_jax import config as C, ppo
from aster_jax.env import AsterEnv


def best(fn, args, repeats):
    jax.block_until_ready(fn(*args))
    out = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        out = min(out, time.perf_counter() - t)
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--num-envs", type=int, default=512)
    ap.add_argument("--repeats", type=int, default=7)
    a = ap.parse_args()
    assert len(jax.devices()) >= 2, "set XLA_FLAGS=--xla_force_host_platform_device_count=2"
    cfg = C.preset("default")
    env = AsterEnv(cfg.env)
    pcfg = dataclasses.replace(cfg.ppo, num_envs=a.num_envs)
    full = ppo.Trainer(pcfg, env, mesh=None)
    half = ppo.Trainer(dataclasses.replace(pcfg, num_envs=a.num_envs // 2), env, mesh=None)
    state = jax.jit(full.init)(jax.random.PRNGKey(0))
    state = jax.block_until_ready(jax.jit(lambda s: full.run_pure(s, 3))(state)[0])
    key = jax.random.PRNGKey(1)
    one = jax.jit(lambda p, e, ep, k: full.rollout(p, e, ep, k)[2].reward)
    t1 = best(one, (state.params, state.env_state, state.episodes, key), a.repeats)

    mesh = Mesh(jax.devices()[:2], ("data",))
    B = a.num_envs
    spec = lambda tree: jax.tree_util.tree_map(  # noqa: E731
        lambda x: P("data") if getattr(x, "ndim", 0) >= 1 and x.shape[0] == B else P(), tree)
    f = jax.shard_map(lambda p, e, ep, k: half.rollout(p, e, ep, k)[2].reward, mesh=mesh,
                      in_specs=(P(), spec(state.env_state), spec(state.episodes), P()),
                      out_specs=P(None, "data"), check_vma=False)
    put = lambda tree: jax.device_put(tree, jax.tree_util.tree_map(  # noqa: E731
        lambda s: jax.sharding.NamedSharding(mesh, s), spec(tree)))
    args = (jax.device_put(state.params, jax.sharding.NamedSharding(mesh, P())), put(state.env_state),
            put(state.episodes), jax.device_put(key, jax.sharding.NamedSharding(mesh, P())))
    t2 = best(jax.jit(f), args, a.repeats)
    steps = B * pcfg.unroll_length
    print(f"rollout of {B} envs x {pcfg.unroll_length} steps: one device {t1 * 1e3:.1f} ms, two devices "
          f"(shard_map, {B // 2} envs each) {t2 * 1e3:.1f} ms: {t1 / t2:.2f}x "
          f"({steps / t1:,.0f} vs {steps / t2:,.0f} env-steps/s)")


if __name__ == "__main__":
    main()
