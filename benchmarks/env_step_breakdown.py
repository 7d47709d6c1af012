"""Where the env step's time goes: the hover-only env step with parts switched off, against
``dynamics.step`` alone (4096 envs x 300 steps, random actions, one process, best of 3).

    .venv/bin/python benchmarks/env_step_breakdown.py

Parts are switched off by monkeypatching one env instance: ``_auto_reset`` / ``_resample``
replaced by "keep the default", ``env.observation`` by zeros. Results: ``results_env.md``.
"""

import time

import jax
import jax.numpy as jnp

import aster_jax.env as E
from aster_jax import hdss, dynamics as dyn
from aster_jax.env import AsterEnv, EnvConfig
N, T = 4096, 300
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
    st, _ = f(st, jax.random.PRNGKey(2)); jax.block_until_ready(st)
    return f, st
cfg = EnvConfig(hdss=hdss.HDSSConfig(hdss_fraction=0.0))
V = {}
V["hover"] = env_run(AsterEnv(cfg))
e = AsterEnv(cfg); e._auto_reset = lambda pred, op, default: default; V["no_reset"] = env_run(e)
e = AsterEnv(cfg); e._resample = lambda pred, op, default: default; V["no_resample"] = env_run(e)
e = AsterEnv(cfg); e._auto_reset = lambda pred, op, default: default; e._resample = lambda pred, op, default: default
orig_obs = E.observation
V["no_reset_no_resample"] = env_run(e)
E.observation = lambda cfg, s: jnp.zeros(37); e2 = AsterEnv(cfg); e2._auto_reset = lambda pred, op, default: default; e2._resample = lambda pred, op, default: default
V["also_no_obs"] = env_run(e2); E.observation = orig_obs
p = dyn.DynamicsParams.nominal()
def dyn_only():
    def run(state, key):
        def body(s, k):
            a = jax.random.uniform(k, (N, 4), minval=-1.0, maxval=1.0)
            return jax.vmap(lambda x, u: dyn.step(p, x, u))(s, a), 0
        s, _ = jax.lax.scan(body, state, jax.random.split(key, T)); return s, 0
    st = jax.vmap(lambda k: dyn.hover_state(p, jnp.array([0., 0., 4.])))(jnp.arange(N))
    return jax.jit(run).lower(st, jax.random.PRNGKey(1)).compile(), st
V["dyn"] = dyn_only()
best = {k: 1e9 for k in V}
for r in range(3):
    for k, (f, st) in V.items():
        t0 = time.perf_counter(); out = f(st, jax.random.PRNGKey(3 + r)); jax.block_until_ready(out); best[k] = min(best[k], time.perf_counter() - t0)
for k, dt in best.items():
    print(f"{k:22s} {N*T/dt/1e6:6.3f} M env-steps/s ({dt*1e3/T:.3f} ms/step)")
