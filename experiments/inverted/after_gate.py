"""What follows an inverted gate in the training env (issue 35): each inverted traversal of a
policy flown in its run's training env, by the gate's height, with what came next (the next
gate passed, the quadrotor or the payload on the floor, another crash, a stall, the time
limit). The training-side twin of ``after_inverted.py`` (the protocol's tracks).

    .venv/bin/python experiments/inverted/after_gate.py RUN_OR_POLICY [--mean] [--steps T]

``--paths``: also how the flight goes on after each inverted pass (time until upright, the
lowest quadrotor and payload heights before the next gate or the episode's end, the thrust
command over the first 0.15 and 0.3 s, the vertical speed 0.3 s after), medians by the gate's
height, split by whether the next gate was passed.

``--mean``: the deterministic action (tanh of the mean, as deployed) instead of the training's
stochastic one; ``--arm ARM``: the training env of a ``screen.py`` arm (a plug-in env) instead
of the package's env of the run's config. 512 envs x T steps (default 1500). Also printed: the height distribution of
the inverted gates passed, against the protocol's (uniform in the sampler's [0.5, 3.0] m).
"""
import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from aster_jax import networks, rundir, so3
from aster_jax.env import AsterEnv

BINS = (0.5, 1.0, 1.5, 2.0, 3.01)
NAMES = ("next gate passed", "quad_ground", "payload_ground", "other crash", "stall", "time limit")


def policy_action(nets, params, obs, mean, key):
    """The deterministic action (tanh of the mean) or a training-like stochastic one."""
    if mean:
        return nets.deterministic_action(params, obs)
    return jnp.tanh(nets.dist.sample_no_postprocessing(nets.dist_params(params, obs), key))


def outcome(m, none):
    """A step's outcome as an index of NAMES from its metrics: 0 a traversal, 1-4 the crash kinds
    and the stall, ``none`` (5 or -1) where nothing ended."""
    return jnp.where(m["traversals"] > 0, 0, jnp.where(m["crash/quad_ground"] > 0, 1, jnp.where(
        m["crash/payload_ground"] > 0, 2, jnp.where(m["crash"] > 0, 3, jnp.where(m["stalled"] > 0, 4, none)))))


def rollout(sp, env, num_envs, steps, mean, key):
    nets = networks.make_networks(sp.policy.network)
    params = sp.policy.params

    def one(c, k):
        st, pend_z, pend_first, pend_vz = c
        s0 = st.pipeline_state
        act = policy_action(nets, params, st.obs, mean, k)
        out = jax.vmap(env.step)(st, act)
        m = out.metrics
        trav, done = m["traversals"] > 0, out.done > 0
        code = outcome(m, 5)
        ended = jnp.isfinite(pend_z) & (trav | done)
        rec = jnp.stack([jnp.where(ended, pend_z, jnp.nan), jnp.where(ended, code, -1.0), pend_first, pend_vz], -1)
        inv = m["inverted_traversals"] > 0
        new_z = jnp.where(inv & ~done, s0.wp_pos[:, 0, 2], jnp.nan)  # a done step opens no record
        pend_z = jnp.where(ended | done, jnp.nan, pend_z)
        pend_z = jnp.where(inv & ~done, new_z, pend_z)
        pend_first = jnp.where(inv, (s0.n_traversed == 0).astype(jnp.float32), pend_first)
        pend_vz = jnp.where(inv, s0.sys.v_q[:, 2], pend_vz)
        passed_inv = jnp.where(inv, s0.wp_pos[:, 0, 2], jnp.nan)
        return (out, pend_z, pend_first, pend_vz), (rec, passed_inv)

    k0, k1 = jax.random.split(key)
    st = jax.vmap(env.reset)(jax.random.split(k0, num_envs))
    c = (st, jnp.full(num_envs, jnp.nan), jnp.zeros(num_envs), jnp.zeros(num_envs))
    _, (rec, passed) = jax.jit(lambda c, ks: jax.lax.scan(one, c, ks))(c, jax.random.split(k1, steps))
    rec = np.asarray(rec).reshape(-1, 4)
    passed = np.asarray(passed).ravel()
    return rec[np.isfinite(rec[:, 0])], passed[np.isfinite(passed)]


def paths(sp, env, num_envs, steps, mean, key):
    """Per-step streams (T, N) of the rollout for ``--paths``."""
    nets = networks.make_networks(sp.policy.network)
    params = sp.policy.params

    def one(st, k):
        s0 = st.pipeline_state
        act = policy_action(nets, params, st.obs, mean, k)
        out = jax.vmap(env.step)(st, act)
        m = out.metrics
        s1 = out.pipeline_state
        done = out.done > 0
        # a step that ends the episode returns the next episode's start: no heights from it
        zq = jnp.where(done, jnp.nan, s1.sys.x_q[:, 2])
        zl = jnp.where(done, jnp.nan, s1.sys.x_l[:, 2])
        r22 = jax.vmap(lambda q: so3.quat_to_rot(q)[2, 2])(s1.sys.quat)
        rec = dict(inv=m["inverted_traversals"] > 0, trav=m["traversals"] > 0, done=done,
                   h=s0.wp_pos[:, 0, 2], zq=zq, zl=zl, r22=jnp.where(done, jnp.nan, r22), a0=act[:, 0],
                   vz=jnp.where(done, jnp.nan, s1.sys.v_q[:, 2]), vz0=s0.sys.v_q[:, 2])
        return out, rec

    k0, k1 = jax.random.split(key)
    st = jax.vmap(env.reset)(jax.random.split(k0, num_envs))
    _, rec = jax.jit(lambda c, ks: jax.lax.scan(one, c, ks))(st, jax.random.split(k1, steps))
    return {k: np.asarray(v) for k, v in rec.items()}


def path_rows(r, window=60):
    """One row per inverted pass followed by an outcome: (height, next gate passed, v_z at the
    gate, s until upright, lowest z_q, lowest z_l, thrust 0-0.15 s, thrust 0.15-0.3 s, v_z at 0.3 s)."""
    N = r["inv"].shape[1]
    rows = []
    for n in range(N):
        for t0 in np.flatnonzero(r["inv"][:, n] & ~r["done"][:, n]):
            ends = np.flatnonzero(r["trav"][t0 + 1:, n] | r["done"][t0 + 1:, n])
            if not len(ends):
                continue
            t1 = t0 + 1 + ends[0]
            ok = bool(r["trav"][t1, n])
            w = slice(t0 + 1, min(t1 + 1, t0 + 1 + window))
            up = np.flatnonzero(r["r22"][w, n] > 0.0)
            a = r["a0"][t0 + 1:t1 + 1, n]
            vz = r["vz"][t0 + 1:t1 + 1, n]
            rows.append((r["h"][t0, n], ok, r["vz0"][t0, n], (up[0] + 1) * 0.01 if len(up) else np.nan,
                         np.nanmin(r["zq"][t0 + 1:t1 + 1, n], initial=np.inf), np.nanmin(r["zl"][t0 + 1:t1 + 1, n], initial=np.inf),
                         np.mean(a[:15]) if len(a) else np.nan, np.mean(a[15:30]) if len(a) > 15 else np.nan,
                         vz[29] if len(vz) > 29 else np.nan))
    return np.array(rows, dtype=float).reshape(-1, 9)


def print_paths(rows):
    print("  after the inverted pass (medians): | gate height | next gate | n | v_z at gate | s to upright "
          "| lowest z_q | lowest z_l | thrust 0-0.15 s | thrust 0.15-0.3 s | v_z at 0.3 s |")
    for lo, hi in zip(BINS[:-1], BINS[1:]):
        for ok, label in ((1.0, "passed"), (0.0, "missed")):
            b = rows[(rows[:, 0] >= lo) & (rows[:, 0] < hi) & (rows[:, 1] == ok)]
            if len(b):
                med = [np.nanmedian(b[:, j]) if np.any(np.isfinite(b[:, j])) else np.nan for j in range(2, 9)]
                up = np.mean(np.isfinite(b[:, 3])) * 100
                print(f"    | {lo:.1f}-{min(hi, 3.0):.1f} m | {label} | {len(b)} | {med[0]:+.2f} | {med[1]:.2f} ({up:.0f} % get upright) "
                      f"| {med[2]:.2f} | {med[3]:.2f} | {med[4]:+.2f} | {med[5]:+.2f} | {med[6]:+.2f} |")


def main(argv) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policy")
    ap.add_argument("--mean", action="store_true")
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--envs", type=int, default=512)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--arm", default=None, help="a screen.py arm whose env to fly in")
    ap.add_argument("--paths", action="store_true", help="also how the flight goes on after each inverted pass")
    a = ap.parse_args(argv)
    sp = rundir.open_policy(a.policy)
    if a.arm:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from screen import ARMS
        env = ARMS[a.arm][1](sp.env_config)
    else:
        env = AsterEnv(sp.env_config)
    rec, passed = rollout(sp, env, a.envs, a.steps, a.mean, jax.random.PRNGKey(a.seed))
    print(f"{a.policy}{' in ' + a.arm if a.arm else ''}: {'mean' if a.mean else 'stochastic'} actions, {a.envs} envs x {a.steps} steps, "
          f"{len(passed)} inverted gates passed, {len(rec)} with an outcome after them")
    hist = np.histogram(passed, BINS)[0]
    width = np.diff(BINS)
    print("  inverted gates passed by height: " + ", ".join(
        f"{lo:.1f}-{hi:.1f} m {n / len(passed) * 100:.0f} % (protocol {w / 2.5 * 100:.0f} %)"
        for lo, hi, n, w in zip(BINS[:-1], BINS[1:], hist, width)))
    print("| gate height | after it: " + " | ".join(NAMES) + " | n |")
    print("|---|" + "---|" * (len(NAMES) + 1))
    for lo, hi in zip(BINS[:-1], BINS[1:]):
        b = rec[(rec[:, 0] >= lo) & (rec[:, 0] < hi)]
        if len(b):
            print(f"| {lo:.1f}-{min(hi, 3.0):.1f} m | " + " | ".join(f"{np.mean(b[:, 1] == k) * 100:.0f} %"
                                                        for k in range(len(NAMES))) + f" | {len(b)} |")
    print("  vertical speed at the inverted gate [m/s], p10/p50/p90, next gate passed / missed:")
    for lo, hi in zip(BINS[:-1], BINS[1:]):
        b = rec[(rec[:, 0] >= lo) & (rec[:, 0] < hi)]
        ok, bad = b[b[:, 1] == 0, 3], b[b[:, 1] != 0, 3]
        q = lambda x: "/".join(f"{v:+.2f}" for v in np.percentile(x, [10, 50, 90])) if len(x) else "-"  # noqa: E731
        print(f"    {lo:.1f}-{min(hi, 3.0):.1f} m: {q(ok)} ({len(ok)}) / {q(bad)} ({len(bad)})")
    for first, label in ((1.0, "seeded first gate"), (0.0, "a later gate")):
        b = rec[rec[:, 2] == first]
        if len(b):
            print(f"  after {label}: {len(b)}, next gate passed {np.mean(b[:, 1] == 0) * 100:.0f} %")
    if a.paths:
        print_paths(path_rows(paths(sp, env, a.envs, a.steps, a.mean, jax.random.PRNGKey(a.seed))))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
