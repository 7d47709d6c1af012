"""A PPO iteration whose rollout runs on two host devices and whose update runs on one, against
the one-device ``ppo.Trainer`` (issue 38): is that the step from 1.5x to 2x brax? Timing only.

    XLA_FLAGS=--xla_force_host_platform_device_count=2 .venv/bin/python benchmarks/split_rollout.py
    ... --num-envs 32 --iterations 2 --rounds 1        # a dry run

One process, two CPU devices, the same state reached by a few training iterations; timed in
rotation, ``--rounds`` times each, ``--iterations`` iterations per timed call (median ms per
iteration):

- ``one device, chunk``: ``Trainer.run_pure`` over ``--iterations`` iterations in one compiled
  call (what ``aster-jax train`` runs);
- ``one device, per iteration``: ``Trainer.iteration_step`` jitted, called once per iteration
  from the host (the loop the split form needs);
- ``split``: per iteration, ``Trainer.rollout`` under ``shard_map`` over the two devices (half
  the envs on each, the resets compacted per half, the same action-noise key on both halves:
  NOT the same numbers as one device), the rollout data copied to device 0, ``Trainer.update``
  and the observation statistics there (its matrix products on the process's thread pool, both
  cores), the parameters copied back to both devices.
"""
from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import jax
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P, SingleDeviceSharding

from aster_jax import config as C, ppo
from aster_jax.env import AsterEnv


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--num-envs", type=int, default=512)
    ap.add_argument("--minibatches", type=int, default=None)
    ap.add_argument("--epochs", type=int, default=None)
    ap.add_argument("--iterations", type=int, default=10, help="iterations per timed call")
    ap.add_argument("--rounds", type=int, default=5)
    a = ap.parse_args()
    devs = jax.devices()
    assert len(devs) >= 2, "set XLA_FLAGS=--xla_force_host_platform_device_count=2"
    cfg = C.preset("default")
    env = AsterEnv(cfg.env)
    pcfg = dataclasses.replace(cfg.ppo, num_envs=a.num_envs,
                               num_minibatches=a.minibatches or cfg.ppo.num_minibatches,
                               num_epochs=a.epochs or cfg.ppo.num_epochs)
    full = ppo.Trainer(pcfg, env, mesh=None)
    half = ppo.Trainer(dataclasses.replace(pcfg, num_envs=a.num_envs // 2), env, mesh=None)
    d0 = SingleDeviceSharding(devs[0])
    state = jax.jit(full.init)(jax.device_put(jax.random.PRNGKey(0), d0))
    state = jax.block_until_ready(jax.jit(lambda s: full.run_pure(s, 3))(state)[0])
    n = a.iterations

    chunk = jax.jit(lambda s: full.run_pure(s, n)[0])
    step = jax.jit(lambda s: full.iteration_step(s)[0])

    mesh = Mesh(devs[:2], ("data",))
    B = a.num_envs
    spec = lambda tree: jax.tree_util.tree_map(  # noqa: E731
        lambda x: P("data") if getattr(x, "ndim", 0) >= 1 and x.shape[0] == B else P(), tree)
    se, sep = spec(state.env_state), spec(state.episodes)

    def shard_rollout(params, env_state, episodes, key):
        env_state, episodes, data, finished = half.rollout(params, env_state, episodes, key)
        return env_state, episodes, data, jax.lax.psum(finished, "data")

    data_spec = P(None, "data")
    rollout2 = jax.jit(jax.shard_map(shard_rollout, mesh=mesh, in_specs=(P(), se, sep, P()),
                                     out_specs=(se, sep, data_spec, P()), check_vma=False))
    rep = NamedSharding(mesh, P())
    put = lambda tree, specs: jax.device_put(tree, jax.tree_util.tree_map(  # noqa: E731
        lambda s: NamedSharding(mesh, s), specs))

    def update1(params, opt_state, data, key):
        params, opt_state, metrics = full.update(params, opt_state, data, key)
        params = full.networks.update_obs_stats(params, data.obs.reshape((-1, data.obs.shape[-1])))
        return params, opt_state, metrics

    update1 = jax.jit(update1)

    def split_run(s):
        params, opt_state, key = s.params, s.opt_state, s.key
        env_state, episodes = put(s.env_state, se), put(s.episodes, sep)
        for _ in range(n):
            key, k1, k2 = jax.random.split(key, 3)
            env_state, episodes, data, _ = rollout2(jax.device_put(params, rep), env_state, episodes,
                                                    jax.device_put(k1, rep))
            params, opt_state, _ = update1(params, opt_state, jax.device_put(data, d0), k2)
        return params

    def step_run(s):
        for _ in range(n):
            s = step(s)
        return s.params

    # the split's two parts alone (fixed inputs, the same calls as in split_run)
    p_rep, k_rep = jax.device_put(state.params, rep), jax.device_put(state.key, rep)
    e2, ep2 = put(state.env_state, se), put(state.episodes, sep)
    data0 = jax.device_put(rollout2(p_rep, e2, ep2, k_rep)[2], d0)

    def rollout_part(s):
        out = None
        for _ in range(n):
            out = rollout2(jax.device_put(s.params, rep), e2, ep2, k_rep)[2].reward
        return out

    def update_part(s):
        out = None
        for _ in range(n):
            out = update1(s.params, s.opt_state, data0, s.key)[0]
        return out

    def rollout_one(s):
        out = None
        for _ in range(n):
            out = rollout1(s.params, s.env_state, s.episodes, s.key)
        return out

    rollout1 = jax.jit(lambda p, e, ep, k: full.rollout(p, e, ep, k)[2].reward)
    trials = {"one device, chunk": lambda s: chunk(s).params, "one device, per iteration": step_run,
              "split": split_run, "  its rollout (two devices)": rollout_part,
              "  its update (device 0)": update_part, "one device's rollout": rollout_one}
    times = {k: [] for k in trials}
    for name, fn in trials.items():  # compile and warm
        t = time.perf_counter()
        jax.block_until_ready(fn(state))
        print(f"{name}: first call (compile) {time.perf_counter() - t:.1f} s", flush=True)
    for _ in range(a.rounds):
        for name, fn in trials.items():
            t = time.perf_counter()
            jax.block_until_ready(fn(state))
            times[name].append((time.perf_counter() - t) / n)
    ref = statistics.median(times["one device, chunk"])
    steps = pcfg.steps_per_iteration
    print(f"{B} envs x {pcfg.unroll_length} steps, {pcfg.num_minibatches} minibatches x {pcfg.num_epochs} epochs; "
          f"{n} iterations per call, {a.rounds} rounds")
    for name, ts in times.items():
        m = statistics.median(ts)
        print(f"  {name:28s} median {m * 1e3:7.1f} ms per iteration ({steps / m:,.0f} env-steps/s), "
              f"best {min(ts) * 1e3:.1f}; chunk / this {ref / m:.2f}")


if __name__ == "__main__":
    main()
