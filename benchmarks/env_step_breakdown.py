"""Where the env step's time goes: the hover-only env step with parts switched off, against
``dynamics.step`` alone (4096 envs x 300 steps, random actions, one process, best of 3).

    .venv/bin/python benchmarks/env_step_breakdown.py [--envs 4096] [--steps 300]

Parts are switched off by monkeypatching one env instance: ``_auto_reset`` / ``_resample``
replaced by "keep the default", ``env.observe`` by zeros. Results: ``results_env.md``.
"""

import argparse
import time

import jax
import jax.numpy as jnp

import aster_jax.env as E
from aster_jax import dynamics as dyn
from aster_jax import hdss
from aster_jax.config import EnvConfig
from aster_jax.env import AsterEnv

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--envs", type=int, default=4096, help="batch size (default 4096)")
ap.add_argument("--steps", type=int, default=300, help="scan length per timed run (default 300)")
ap.add_argument("--repeats", type=int, default=3, help="timed runs per program (the best is reported)")
args = ap.parse_args()
N, T = args.envs, args.steps


def env_run(env):
    def run(state, key):
        def body(s, k):
            a = jax.random.uniform(k, (N, 4), minval=-1.0, maxval=1.0)
            s = jax.vmap(env.step)(s, a)
            return s, s.done.sum()
        state, d = jax.lax.scan(body, state, jax.random.split(key, T))
        return state, d.sum()
    st = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), N))
    f = jax.jit(run).lower(st, jax.random.PRNGKey(1)).compile()
    st, _ = f(st, jax.random.PRNGKey(2))
    jax.block_until_ready(st)
    return f, st


def keep_default(pred, op, default):
    return default


def without(cfg, reset=False, resample=False):
    e = AsterEnv(cfg)
    if reset:
        e._auto_reset = keep_default
    if resample:
        e._resample = keep_default
    return e


cfg = EnvConfig(hdss=hdss.HDSSConfig(hdss_fraction=0.0))
V = {}
V["hover"] = env_run(AsterEnv(cfg))
V["no_reset"] = env_run(without(cfg, reset=True))
V["no_resample"] = env_run(without(cfg, resample=True))
V["no_reset_no_resample"] = env_run(without(cfg, reset=True, resample=True))
orig_obs = E.observe  # the env step calls the module's observe when it is traced
E.observe = lambda cfg, s: jnp.zeros(cfg.observation_size)
try:
    V["also_no_obs"] = env_run(without(cfg, reset=True, resample=True))
finally:
    E.observe = orig_obs
p = dyn.DynamicsParams.nominal()


def dyn_only():
    def run(state, key):
        def body(s, k):
            a = jax.random.uniform(k, (N, 4), minval=-1.0, maxval=1.0)
            return jax.vmap(lambda x, u: dyn.step(p, x, u))(s, a), 0
        s, _ = jax.lax.scan(body, state, jax.random.split(key, T))
        return s, 0
    st = jax.vmap(lambda k: dyn.hover_state(p, jnp.array([0., 0., 4.])))(jnp.arange(N))
    return jax.jit(run).lower(st, jax.random.PRNGKey(1)).compile(), st


V["dyn"] = dyn_only()
best = {k: 1e9 for k in V}
for r in range(args.repeats):
    for k, (f, st) in V.items():
        t0 = time.perf_counter()
        out = f(st, jax.random.PRNGKey(3 + r))
        jax.block_until_ready(out)
        best[k] = min(best[k], time.perf_counter() - t0)
for k, dt in best.items():
    print(f"{k:22s} {N*T/dt/1e6:6.3f} M env-steps/s ({dt*1e3/T:.3f} ms/step)")
