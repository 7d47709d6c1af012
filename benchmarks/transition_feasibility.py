"""Feasibility of a policy's failed inverted-after-upright gates on the paper's 200 random tracks
(seed 0): from the state at the previous upright gate in the eval flight, transitions.solve
for each target step; prints the solved share by gate height.

    .venv/bin/python benchmarks/transition_feasibility.py RUN_OR_POLICY
"""
import sys, time, numpy as np, jax, jax.numpy as jnp
from aster_jax import evaluate, tracks as tr, dynamics as dyn, so3, transitions as T
pol = sys.argv[1]
policy, cfg = evaluate.load_eval_policy(pol)[:2]
tracks = evaluate.random_tracks(200, 10, seed=0)
res = evaluate.evaluate_tracks(policy, tracks, evaluate.eval_env_config(tracks=tracks), record=True)
P = dyn.DynamicsParams.nominal()
S = []
for m, t, f in zip(res.metrics, tracks, res.flights):
    k = m["waypoints_passed"]; inv = np.asarray(tr.is_inverted(t.rot))
    if not (0 < k < 10 and inv[k] and not inv[k - 1]): continue
    i0 = int(round(m["gate_time_s"][k - 1] / 0.01))
    if i0 + 2 >= len(f.t): continue
    S.append((f.x_q[i0], f.x_l[i0], (f.x_q[i0+1]-f.x_q[i0-1])/0.02, (f.x_l[i0+1]-f.x_l[i0-1])/0.02, f.rot[i0], t.pos[k], t.rot[k], t.pos[k-1]))
n = len(S); print(n, "failed inverted-after-upright gates")
st = jax.vmap(lambda a, b, c, d, R: dyn.make_state(P, a, x_l=b, v_q=c, v_l=d, quat=so3.rot_to_quat(R)))(
    *[jnp.asarray(np.stack([s[i] for s in S]), jnp.float32) for i in range(5)])
cfgp = T.ProblemConfig()
@jax.jit
def run(st, gp, gr, pp):
    def one(s, g, r, p):
        def per_t(t):
            pb = T.Problem(state=s, gate_pos=g, gate_rot=r, prev_pos=p, t_gate=t)
            u, _ = T.solve(P, pb, cfgp); ok, tp, _ = T.check(P, pb, u, cfgp); return ok, tp
        ok, tp = jax.vmap(per_t)(jnp.asarray(cfgp.t_gate, jnp.float32))
        return jnp.any(ok), tp[jnp.argmax(ok)]
    return jax.vmap(one)(st, gp, gr, pp)
t0 = time.time()
ok, tp = run(st, *[jnp.asarray(np.stack([s[i] for s in S]), jnp.float32) for i in (5, 6, 7)])
ok = np.asarray(ok); h = np.array([s[5][2] for s in S])
print(f"solved {ok.sum()}/{n} ({ok.mean():.0%}) in {time.time()-t0:.0f} s; by gate height:")
for lo in (0.5, 1.0, 1.5, 2.0, 2.5):
    sel = (h >= lo) & (h < lo + 0.5); print(f"  {lo:.1f}-{lo+0.5:.1f} m: {ok[sel].sum()}/{sel.sum()}")
