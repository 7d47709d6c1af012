"""Where do training-distribution misses happen? Fly a policy (deterministic and with its
exploration noise) in its run's training env with miss flagging on (miss_penalty set, so a
miss ends the episode) for one episode per env; report the share of episodes ending in a
miss, by HDSS/hover start and by the index of the gate missed (0 = the seeded gate)."""
import sys, json
import jax, jax.numpy as jnp, numpy as np
from aster_jax import evaluate, env as envm
from aster_jax.networks import make_networks

path = sys.argv[1]
n = int(sys.argv[2]) if len(sys.argv) > 2 else 2048
policy, cfg, _ = evaluate.load_eval_policy(path)
cfg = cfg.replace(miss_penalty=50.0)
e = envm.AsterEnv(cfg)
nets = make_networks(policy.network)
T = cfg.episode_steps

def run(stochastic, key):
    keys = jax.random.split(key, n)
    st = jax.vmap(e.reset)(keys)
    def body(c, k):
        st, alive, out = c
        dp = nets.dist_params(policy.params, st.obs)
        if stochastic:
            a = nets.dist.sample(dp, k)
        else:
            a = nets.dist.mode(dp)
        ps = st.pipeline_state
        st1 = jax.vmap(e.step)(st, a)
        m = st1.metrics
        ev = alive & (st1.done > 0)
        kind = jnp.where(m["missed"] > 0, 1, jnp.where(m["stalled"] > 0, 2, jnp.where(m["crash"] > 0, 3, jnp.where(m["truncated"] > 0, 4, 0))))
        out = dict(
            kind=jnp.where(ev, kind, out["kind"]),
            idx=jnp.where(ev, ps.n_traversed, out["idx"]),
            hdss=jnp.where(ev, ps.is_hdss, out["hdss"]),
            inv=jnp.where(ev, ps.wp_rot[:, 0, 2, 2] < 0, out["inv"]),
        )
        return (st1, alive & ~ev, out), None
    z = jnp.zeros(n, jnp.int32)
    out0 = dict(kind=z, idx=z, hdss=jnp.zeros(n, bool), inv=jnp.zeros(n, bool))
    (st, alive, out), _ = jax.lax.scan(body, (st, jnp.ones(n, bool), out0), jax.random.split(jax.random.fold_in(key, 1), T))
    return {k: np.asarray(v) for k, v in out.items()}

for stoch in (False, True):
    o = run(stoch, jax.random.PRNGKey(7))
    print(f"{path} {'stochastic' if stoch else 'deterministic'}: episodes {n}")
    names = {1: "missed", 2: "stalled", 3: "crash", 4: "time limit", 0: "?"}
    for k in (1, 2, 3, 4):
        sel = o["kind"] == k
        print(f"  {names[k]:>10}: {sel.mean():.3f}", end="")
        if k == 1 and sel.any():
            idx = o["idx"][sel]
            print(f"  | at gate 0: {np.mean(idx == 0):.2f} (HDSS start: {np.mean(o['hdss'][sel & (o['idx'] == 0)]) if np.any(sel & (o['idx']==0)) else 0:.2f}), "
                  f"1: {np.mean(idx == 1):.2f}, 2+: {np.mean(idx >= 2):.2f}; inverted gate: {np.mean(o['inv'][sel]):.2f}", end="")
        print()
