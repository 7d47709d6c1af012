"""Where the transitions of flight fail (issue 35): each attempt (an upright gate passed, an
inverted one next; ``attempts.py``) flown with the policy's stochastic actions in the training
env, classified by its end (pass, the quadrotor or the payload on the floor, another crash,
stall, time) with the largest tilt reached during it: whether the policy tried to turn over.

    .venv/bin/python experiments/inverted/attempt_tilt.py RUN_OR_POLICY [--straight] [--reveal D [--cone DEG]]

``--straight``: the transitions of ``plugins.StraightTransitionEnv``; ``--reveal D``: the
policy sees the observation of ``reveal.py`` (as trained by the ``reveal`` arms). 512 envs x
1500 steps. Printed also: the same geometry at the step an attempt first comes within 1.5 m
(3-D) of the inverted gate (``reveal.py``'s distance), the body still upright: how the flight
meets the gate when the reveal shows it.
"""
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import attempts, plugins, reveal
from aster_jax import networks, rundir, so3
pol = sys.argv[1]
straight = "--straight" in sys.argv[2:]
sp = rundir.open_policy(pol)
if "--reveal" in sys.argv[2:]:
    cone = float(sys.argv[sys.argv.index("--cone") + 1]) if "--cone" in sys.argv else None
    reveal.install(sp.env_config.obs, float(sys.argv[sys.argv.index("--reveal") + 1]), cone)
env = (attempts.StraightRetryEnv if straight else plugins.RetryEnv)(sp.env_config, p_retry=0.0)
nets = networks.make_networks(sp.policy.network); params = sp.policy.params
E, T = 512, 1500
def one(c, key):
    st, open_, maxtilt, age, d0, near, vz_over = c
    s0 = st.pipeline_state
    was_over = maxtilt > 90.0
    dp = nets.dist_params(params, st.obs)
    a = jnp.tanh(nets.dist.sample_no_postprocessing(dp, key))
    out = jax.vmap(env.step)(st, a)
    m = out.metrics; done = out.done > 0
    passed = m["traversals"] > 0; cur_inv = s0.wp_rot[:, 0, 2, 2] < 0
    start = out.info["attempt_start"]
    tilt = jnp.degrees(jnp.arccos(jnp.clip(jax.vmap(so3.quat_to_rot)(s0.sys.quat)[:, 2, 2], -1, 1)))
    maxtilt = jnp.where(open_, jnp.maximum(maxtilt, tilt), maxtilt)
    # where the turn-over happens: the first step of an attempt past 90 deg of tilt
    over = open_ & ~was_over & (maxtilt > 90.0)
    dx = s0.wp_pos[:, 0] - s0.sys.x_q
    vh = s0.sys.v_q[:, :2]
    cosb = jnp.sum(vh * dx[:, :2], -1) / jnp.maximum(jnp.linalg.norm(vh, axis=-1) * jnp.linalg.norm(dx[:, :2], axis=-1), 1e-6)
    geo = jnp.stack([jnp.linalg.norm(dx[:, :2], axis=-1), dx[:, 2], s0.sys.x_q[:, 2], s0.sys.v_q[:, 2],
                     jnp.linalg.norm(s0.sys.v_q, axis=-1), age * 0.01, d0,
                     jnp.degrees(jnp.arccos(jnp.clip(cosb, -1, 1)))], -1)
    # the reveal's moment: the first step of an attempt within 1.5 m of the gate, the body upright
    close = open_ & ~near & (jnp.linalg.norm(dx, axis=-1) < 1.5) & (tilt < 90.0)
    near = (near | close) & open_
    vz_over = jnp.where(over, s0.sys.v_q[:, 2], vz_over)
    succ = open_ & passed & cur_inv; ended = succ | (open_ & done)
    # record (maxtilt, outcome code) at each ended attempt: 0 success 1 crash-quad_ground 2 payload_ground 3 other crash 4 stall 5 time
    code = jnp.where(succ, 0, jnp.where(m["crash/quad_ground"] > 0, 1, jnp.where(m["crash/payload_ground"] > 0, 2, jnp.where(m["crash"] > 0, 3, jnp.where(m["stalled"] > 0, 4, 5)))))
    o = jnp.where(ended, code, -1)
    mt = jnp.where(ended, maxtilt, -1.0)
    vo = jnp.where(ended & (maxtilt > 90.0), vz_over, jnp.nan)
    open_ = (open_ & ~ended) | start
    maxtilt = jnp.where(start | ended, 0.0, maxtilt)
    # steps since the attempt began (the upright gate passed) and the horizontal distance then
    d_new = jnp.linalg.norm(out.pipeline_state.wp_pos[:, 0, :2] - out.pipeline_state.sys.x_q[:, :2], axis=-1)
    age = jnp.where(start, 0.0, age + 1.0)
    d0 = jnp.where(start, d_new, d0)
    near = jnp.where(start | ended, False, near)
    return (out, open_, maxtilt, age, d0, near, vz_over), (o, mt, vo, jnp.where(over[:, None], geo, jnp.nan),
                                                  jnp.where(close[:, None], jnp.concatenate([geo, tilt[:, None]], -1), jnp.nan))
st = jax.vmap(env.reset)(jax.random.split(jax.random.PRNGKey(0), E))
c = (st, jnp.zeros(E, bool), jnp.zeros(E), jnp.zeros(E), jnp.zeros(E), jnp.zeros(E, bool), jnp.zeros(E))
_, (o, mt, vo, geo, geo15) = jax.jit(lambda c, k: jax.lax.scan(one, c, k))(c, jax.random.split(jax.random.PRNGKey(1), T))
o, mt, vo = np.asarray(o).ravel(), np.asarray(mt).ravel(), np.asarray(vo).ravel(); sel = o >= 0; o, mt, vo = o[sel], mt[sel], vo[sel]
names = ["pass", "quad_ground", "payload_ground", "other crash", "stall", "time"]
print(pol, "straight" if straight else "standard", "attempts", len(o))
for k, n in enumerate(names):
    s = o == k
    if s.sum(): print(f"  {n:15s} {s.mean()*100:5.1f} %  max tilt p10/p50/p90 {np.percentile(mt[s],[10,50,90]).round(0)}  share > 90 deg {np.mean(mt[s]>90):.2f}")
def recorded(a, width):
    """The rows of a per-step record where something was recorded (NaN elsewhere)."""
    a = np.asarray(a).reshape(-1, width)
    return a[np.isfinite(a[:, 0])]


def q(x):
    return "/".join(f"{v:.2f}" for v in np.percentile(x, [10, 50, 90]))


geo, geo15 = recorded(geo, 8), recorded(geo15, 9)
if len(geo):
    print(f"  at the turn-over (first step past 90 deg, {len(geo)} attempts), p10/p50/p90: horizontal distance to the gate "
          f"{q(geo[:, 0])} m, gate above the quadrotor {q(geo[:, 1])} m, height {q(geo[:, 2])} m, v_z {q(geo[:, 3])} m/s, "
          f"speed {q(geo[:, 4])} m/s, time since the upright gate {q(geo[:, 5])} s, horizontal distance then "
          f"{q(geo[:, 6])} m, gate bearing from the velocity {q(geo[:, 7])} deg")
if len(geo15):
    print(f"  at 1.5 m from the gate, upright ({len(geo15)} attempts), p10/p50/p90: horizontal distance {q(geo15[:, 0])} m, "
          f"gate above {q(geo15[:, 1])} m, speed {q(geo15[:, 4])} m/s, time since the upright gate {q(geo15[:, 5])} s, "
          f"tilt {q(geo15[:, 8])} deg, gate bearing from the velocity {q(geo15[:, 7])} deg")
# the climb at the turn-over against the outcome (attempts that passed 90 deg)
turned = np.isfinite(vo)
if turned.sum():
    edges = [-np.inf, -0.5, 0.0, 0.5, 1.0, 1.5, 2.0, np.inf]
    cells = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        b = turned & (vo >= lo) & (vo < hi)
        if b.sum():
            cells.append(f"[{lo:g}, {hi:g}): {b.sum()} attempts, {np.mean(o[b] == 0) * 100:.0f} % passed, "
                         f"{np.mean((o[b] == 1) | (o[b] == 2)) * 100:.0f} % on the floor")
    print("  v_z at the turn-over [m/s] against the outcome: " + "; ".join(cells))
