"""How often a policy passes the banked inverted gate when started along a banked transition
(p_transition = 1, deterministic policy, 1024 starts), by the start's position along the way.
The traversal test is the evaluation's (``eps_theta`` = 25 deg at every gate): before
2026-12-16 (fifth session) this script kept a run's ``eps_inverted_start`` curriculum, which
at the env's step 0 accepts inverted gates at any attitude, so its earlier figures counted
passes that evaluation would not.

    .venv/bin/python benchmarks/bank_start_pass_rates.py RUN_OR_POLICY results/transitions/bank.npz
"""
import sys, numpy as np, jax, jax.numpy as jnp
from aster_jax import evaluate, transitions as T
from aster_jax.env import AsterEnv
pol = sys.argv[1]; bankp = sys.argv[2]
policy, cfg = evaluate.load_eval_policy(pol)[:2]
# the evaluation's traversal test: eps_theta for every gate (no training curriculum on the tolerance)
cfg = cfg.replace(transition_bank=bankp, p_transition=1.0, randomize={}, eps_inverted_start=None)
env = AsterEnv(cfg); bank = T.load_bank(bankp)
n = 1024
st = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(11), n))
gates = np.asarray(bank.gate_pos); xq0 = np.asarray(st.pipeline_state.sys.x_q)
# find (i, k) of each start
ik = []
for j in range(n):
    i = int(np.argmin(np.linalg.norm(gates - np.asarray(st.pipeline_state.wp_pos[j, 0]), axis=1)))
    k = int(np.argmin(np.linalg.norm(np.asarray(bank.states.x_q[i]) - xq0[j], axis=1)))
    ik.append((i, k / int(bank.t_pass[i])))
frac = np.array([x[1] for x in ik])
@jax.jit
def fly(st):
    def body(c, _):
        s, alive, passed = c
        s1 = jax.vmap(env.step)(s, jax.vmap(policy)(s.obs))
        passed = passed | (alive & (s1.metrics["inverted_traversals"] > 0))
        alive = alive & (s1.done == 0) & (s1.metrics["traversals"] == 0)
        return (s1, alive, passed), None
    (s, alive, passed), _ = jax.lax.scan(body, (st, jnp.ones(n, bool), jnp.zeros(n, bool)), None, length=150)
    return passed
p = np.asarray(fly(st))
print(f"{pol}: passed the banked inverted gate from {p.mean():.0%} of {n} bank starts")
for lo, w in ((0.0, 0.05), (0.05, 0.05), (0.1, 0.1), (0.2, 0.1)):
    sel = (frac >= lo) & (frac < lo + w); print(f"  fine {lo:.2f}-{lo+w:.2f}: {p[sel].mean():.0%} of {sel.sum()}")
for lo in (0.0, 0.25, 0.5, 0.75):
    sel = (frac >= lo) & (frac < lo + 0.25); print(f"  start at {lo:.2f}-{lo+0.25:.2f} of the way: {p[sel].mean():.0%} of {sel.sum()}")
