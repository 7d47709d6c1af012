"""An on-policy transition bank (cbG's extra 79 and the held-out bank of TRAINING.md): the
states a policy reaches at upright gates followed by an inverted gate (random tracks, not the
evaluation's seed 0), each solved by transitions.solve/check as in build_bank.

    .venv/bin/python benchmarks/onpolicy_transition_bank.py RUN OUT.npz 400 1
"""
import sys, time, numpy as np, jax, jax.numpy as jnp
from aster_jax import evaluate, tracks as tr, dynamics as dyn, so3, transitions as T
pol, out, n_tracks, seed = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
policy, cfg = evaluate.load_eval_policy(pol)[:2]
tracks = evaluate.random_tracks(n_tracks, 10, seed=seed)
res = evaluate.evaluate_tracks(policy, tracks, evaluate.eval_env_config(tracks=tracks), record=True)
P = dyn.DynamicsParams.nominal()
S = []
for m, t, f in zip(res.metrics, tracks, res.flights):
    inv = np.asarray(tr.is_inverted(t.rot))
    for k in range(1, min(m["waypoints_passed"] + 1, 10)):
        if inv[k] and not inv[k - 1]:
            i0 = int(round(m["gate_time_s"][k - 1] / 0.01))
            if i0 + 2 < len(f.t):
                S.append((f.x_q[i0], f.x_l[i0], (f.x_q[i0+1]-f.x_q[i0-1])/0.02, (f.x_l[i0+1]-f.x_l[i0-1])/0.02, f.rot[i0], t.pos[k], t.rot[k], t.pos[k-1]))
print(len(S), "upright gates followed by an inverted one", flush=True)
cfgp = T.ProblemConfig()
@jax.jit
def run(xq, xl, vq, vl, R, gp, gr, pp):
    def one(a, b, c, d, r, g, gr_, p):
        s = dyn.make_state(P, a, x_l=b, v_q=c, v_l=d, quat=so3.rot_to_quat(r))
        def per_t(t):
            pb = T.Problem(state=s, gate_pos=g, gate_rot=gr_, prev_pos=p, t_gate=t)
            u, _ = T.solve(P, pb, cfgp); ok, tp, states = T.check(P, pb, u, cfgp); return jnp.tanh(u), ok, tp, states
        a_, ok, tp, states = jax.vmap(per_t)(jnp.asarray(cfgp.t_gate, jnp.float32))
        j = jnp.argmax(ok); pick = lambda x: x[j]
        return pick(a_), jnp.any(ok), pick(tp), jax.tree_util.tree_map(pick, states), g, gr_
    return jax.vmap(one)(xq, xl, vq, vl, R, gp, gr, pp)
B = 128; kept = []; t0 = time.time()
for b in range(0, len(S), B):
    chunk = S[b:b + B]
    if len(chunk) < B: chunk = chunk + [chunk[-1]] * (B - len(chunk)); real = len(S) - b
    else: real = B
    arrs = [jnp.asarray(np.stack([s[i] for s in chunk]), jnp.float32) for i in range(8)]
    a, ok, tp, states, g, gr = jax.device_get(run(*arrs))
    ok = np.asarray(ok).copy(); ok[real:] = False
    kept.append((jax.tree_util.tree_map(lambda x: x[ok], states), a[ok], tp[ok], g[ok], gr[ok]))
    print(f"batch {b // B + 1}: {sum(int(k[2].shape[0]) for k in kept)}/{min(b + B, len(S))} solved ({time.time()-t0:.0f} s)", flush=True)
cat = lambda *xs: np.concatenate(xs, 0)
states = jax.tree_util.tree_map(cat, *[k[0] for k in kept]); t_pass = cat(*[k[2] for k in kept]).astype(np.int32)
m = int(t_pass.max()) + 1
bank = T.TransitionBank(states=jax.tree_util.tree_map(lambda x: x[:, :m], states), actions=cat(*[k[1] for k in kept])[:, :m],
                        t_pass=t_pass, gate_pos=cat(*[k[3] for k in kept]), gate_rot=cat(*[k[4] for k in kept]))
T.save_bank(out, bank); print("saved", bank.size, "transitions to", out)
