"""Environment throughput: env-steps/s with random actions, auto-resets included.

For each batch size, one program is compiled: ``jax.jit`` of a ``lax.scan`` over
``jax.vmap(env.step)`` with uniform random actions in [-1, 1]^4 (drawn inside the program).
Compile time is measured apart (``lower().compile()``); the timed run starts from the state
the warm-up run left, so the reset rate is that of random-action episodes in steady state.

    .venv/bin/python benchmarks/env_throughput.py                  # default env (90 % HDSS)
    .venv/bin/python benchmarks/env_throughput.py --hover          # hover-only resets
    .venv/bin/python benchmarks/env_throughput.py --first 8        # all 8 HDSS candidates in one round
    .venv/bin/python benchmarks/env_throughput.py --sizes 1 64 4096 --steps 200 --markdown
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import time

import jax

from aster_jax import hdss
from aster_jax.env import AsterEnv, EnvConfig


def make_run(env: AsterEnv, n_env: int, n_steps: int):
    def run(state, key):
        def body(s, k):
            a = jax.random.uniform(k, (n_env, 4), minval=-1.0, maxval=1.0)
            s = jax.vmap(env.step)(s, a)
            return s, s.done.sum()

        state, dones = jax.lax.scan(body, state, jax.random.split(key, n_steps))
        return state, dones.sum()

    return jax.jit(run, donate_argnums=0)


def measure(env: AsterEnv, n_env: int, n_steps: int, seed: int = 0) -> dict:
    keys = jax.random.split(jax.random.PRNGKey(seed), n_env)
    state = jax.jit(jax.vmap(env.reset))(keys)
    jax.block_until_ready(state)
    run = make_run(env, n_env, n_steps)
    t0 = time.perf_counter()
    compiled = run.lower(state, jax.random.PRNGKey(1)).compile()
    t_compile = time.perf_counter() - t0
    state, _ = compiled(state, jax.random.PRNGKey(2))  # warm-up (and reach steady state)
    jax.block_until_ready(state)
    t0 = time.perf_counter()
    state, dones = compiled(state, jax.random.PRNGKey(3))
    jax.block_until_ready(state)
    t_run = time.perf_counter() - t0
    steps = n_env * n_steps
    return dict(n_env=n_env, n_steps=n_steps, compile_s=t_compile, run_s=t_run, steps_per_s=steps / t_run,
                resets_per_1k_steps=1000.0 * float(dones) / steps)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 16, 256, 4096, 65536])
    ap.add_argument("--steps", type=int, default=0, help="scan length (0: ~2e6 env-steps per size, 100..2000)")
    ap.add_argument("--hover", action="store_true", help="hover-only resets (hdss_fraction = 0)")
    ap.add_argument("--candidates", type=int, default=None, help="override HDSSConfig.n_candidates")
    ap.add_argument("--first", type=int, default=None,
                    help="override HDSSConfig.n_first (candidates drawn for every seed; == candidates: one round)")
    ap.add_argument("--markdown", action="store_true", help="print a markdown table")
    args = ap.parse_args(argv)

    h = hdss.HDSSConfig()
    if args.hover:
        h = hdss.HDSSConfig(hdss_fraction=0.0)
    if args.candidates is not None or args.first is not None:
        n = args.candidates if args.candidates is not None else h.n_candidates
        h = dataclasses.replace(h, n_candidates=n, n_first=min(n, args.first if args.first is not None else h.n_first))
    env = AsterEnv(EnvConfig(hdss=h))
    print(f"# jax {jax.__version__}, backend {jax.default_backend()}, {os.cpu_count()} CPUs, {platform.processor() or platform.machine()}")
    print(f"# resets: hdss_fraction={h.hdss_fraction}, n_candidates={h.n_candidates}, n_first={h.n_first}; "
          f"load: {os.getloadavg()}")
    rows = []
    for n in args.sizes:
        n_steps = args.steps or int(min(2000, max(100, 2_000_000 // n)))
        r = measure(env, n, n_steps)
        rows.append(r)
        print(f"n_env={n:6d}  steps={n_steps:5d}  {r['steps_per_s']:12,.0f} env-steps/s  compile {r['compile_s']:6.1f} s  "
              f"run {r['run_s']:6.2f} s  resets/1k steps {r['resets_per_1k_steps']:.1f}  load {os.getloadavg()[0]:.1f}", flush=True)
    if args.markdown:
        print("\n| envs | scan steps | env-steps/s | compile (s) | run (s) | resets per 1000 env-steps |")
        print("|---:|---:|---:|---:|---:|---:|")
        for r in rows:
            print(f"| {r['n_env']} | {r['n_steps']} | {r['steps_per_s']:,.0f} | {r['compile_s']:.1f} | {r['run_s']:.2f} | {r['resets_per_1k_steps']:.1f} |")


if __name__ == "__main__":
    main()
