"""Can the flight survive an inverted gate at all? (issue 35): for states AT inverted gates,
whether a simple recovery controller keeps the quadrotor and the payload above the floor.

    .venv/bin/python experiments/inverted/recoverable.py [--n N] [--policy RUN ...] [--steps T]

The states: HDSS's inverted goals (the state each inverted HDSS seed's history ends in, at the
gate), the roll seeds' gates (``rollseed.roll_flight``'s state at its gate); with
``--hdss-thrust LO HI`` also HDSS's goals with another goal thrust range, with ``--roll-arm ARM``
the gates of a ``screen.py`` arm's roll seeds, and with ``--policy`` the states in which a
policy, flown stochastically in the package's env of its run's config (512 envs x T steps; with
``--arm ARM`` in a ``screen.py`` arm's plug-in env instead), has just passed an inverted gate.
From each, the recovery is flown with the real dynamics (``dynamics.step``, the episode's vehicle) for 1.5 s by a family of simple
controllers: full body rate (proportional within 1 rad) turning z_B toward +z_W the shortest
way (about the body's x axis when exactly inverted, no yaw rate), minimum thrust until
cos(tilt) exceeds a threshold, then full thrust; thresholds -0.5, -0.25, 0, 0.25, 0.5. A state
is *recoverable* if one of them keeps both bodies at least 0.05 m above the workspace's floor
(the crash limit, 0.1 m) for the 1.5 s. A lower bound of what a policy could do: a better
controller may save some of the others. Printed by the gate's height: the share recoverable,
the median best clearance, and at the gate the vertical speed and the thrust / weight.
"""
import argparse
import dataclasses
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from aster_jax import dynamics as dyn
from aster_jax import hdss, networks, rollseed, rundir, so3
from aster_jax.config import EnvConfig
from aster_jax.env import AsterEnv
from aster_jax.sampler import sample_first_waypoint

sys.path.insert(0, str(Path(__file__).resolve().parent))
from after_gate import policy_action  # noqa: E402

BINS = (0.5, 1.0, 1.5, 2.0, 3.01)
THRESHOLDS = (-0.5, -0.25, 0.0, 0.25, 0.5)
HORIZON = 150  # steps, 1.5 s
MARGIN = 0.05  # m above the floor's crash limit


def controller_action(state, threshold):
    """Full rate turning z_B toward +z_W, thrust off until cos(tilt) > threshold."""
    R = so3.quat_to_rot(state.quat)
    zb_w = R[:, 2]
    axis_b = R.T @ jnp.cross(zb_w, jnp.array([0.0, 0.0, 1.0]))  # body axis, |.| = sin(angle)
    c = jnp.clip(zb_w[2], -1.0, 1.0)
    angle = jnp.arccos(c)
    s = jnp.linalg.norm(axis_b)
    axis = jnp.where(s > 1e-3, axis_b / jnp.maximum(s, 1e-9), jnp.array([1.0, 0.0, 0.0]))
    axis = axis.at[2].set(0.0)
    axis = axis / jnp.maximum(jnp.linalg.norm(axis), 1e-9)
    rate = jnp.minimum(angle, 1.0) * axis  # full rate beyond 1 rad of tilt, proportional within
    thrust = jnp.where(c > threshold, 1.0, -1.0)
    return jnp.concatenate([thrust[None], rate])  # normalised: rates scaled by omega_max


def clearance(params, state, floor, threshold):
    """Lowest height of either body above ``floor`` over the horizon, under one controller."""
    def body(s, _):
        s1 = dyn.step(params, s, controller_action(s, threshold))
        return s1, jnp.minimum(s1.x_q[2], s1.x_l[2]) - floor

    _, z = jax.lax.scan(body, state, None, length=HORIZON)
    return jnp.min(jnp.nan_to_num(z, nan=-1.0))


def best_clearance(params, state, floor):
    return jnp.max(jnp.stack([clearance(params, state, floor, t) for t in THRESHOLDS]))


def feasible_only(state, h, ok, params):
    """``(states, params broadcast to them, gate heights)`` of the feasible draws."""
    ok = np.asarray(ok)
    params_b = jax.tree.map(lambda a: jnp.broadcast_to(a, (int(ok.sum()),) + jnp.shape(a)), params)
    return jax.tree.map(lambda a: a[ok], state), params_b, np.asarray(h)[ok]


def hdss_goals(n, key, thrust=None):
    """HDSS's inverted goals (``thrust``: another goal thrust range, in weights)."""
    env = EnvConfig()
    params = env.dynamics_params()
    lo, hi = jnp.asarray(env.episode.workspace_lo), jnp.asarray(env.episode.workspace_hi)
    sp = dataclasses.replace(env.sampler, p_inverted=1.0)
    cfg = env.hdss if thrust is None else dataclasses.replace(env.hdss, thrust=tuple(thrust))

    def one(k):
        k_wp, k_seed = jax.random.split(k)
        p, r = sample_first_waypoint(k_wp, sp)
        traj = hdss.seed_trajectory(k_seed, params, p, r, cfg, lo, hi)
        return hdss.state_at(traj, cfg.K), p[2], traj.feasible

    return feasible_only(*jax.jit(jax.vmap(one))(jax.random.split(key, n)), params)


def roll_gates(n, key, arm=None):
    """Roll-seed gates of the package's roll seeds, or of a ``screen.py`` arm's roll-seed env."""
    env = EnvConfig()
    params = env.dynamics_params()
    lo, hi = env.episode.workspace_lo, env.episode.workspace_hi
    cfg = dataclasses.replace(env.roll_seed, share=0.6)
    fly = lambda k: rollseed.roll_flight(k, params, cfg, lo, hi, env.sampler.region_xy)  # noqa: E731
    if arm is not None:
        from screen import ARMS, arm_config
        plug = ARMS[arm][1](arm_config(arm).env)
        fly = lambda k: plug.roll_flight(k, params)  # noqa: E731

    def one(k):
        f = fly(k)
        return jax.tree.map(lambda a: a[f["t_end"]], f["states"]), f["gate_pos"][2], f["feasible"]

    return feasible_only(*jax.jit(jax.vmap(one))(jax.random.split(key, n)), params)


def policy_passes(run, num_envs, steps, key, arm=None):
    """The states right after each inverted traversal of a policy in the package's env of its
    run's config, or with ``arm`` in that ``screen.py`` arm's (plug-in) env."""
    sp = rundir.open_policy(run)
    if arm is None:
        env = AsterEnv(sp.env_config)
    else:
        from screen import ARMS
        env = ARMS[arm][1](sp.env_config)
    nets = networks.make_networks(sp.policy.network)
    pol = sp.policy.params

    def one(st, k):
        s0 = st.pipeline_state
        act = policy_action(nets, pol, st.obs, False, k)
        out = jax.vmap(env.step)(st, act)
        keep = (out.metrics["inverted_traversals"] > 0) & (out.done <= 0)
        return out, (keep, out.pipeline_state.sys, out.pipeline_state.params, s0.wp_pos[:, 0, 2])

    k0, k1 = jax.random.split(key)
    st = jax.vmap(env.reset)(jax.random.split(k0, num_envs))
    _, (keep, state, params, h) = jax.jit(lambda c, ks: jax.lax.scan(one, c, ks))(st, jax.random.split(k1, steps))
    keep = np.asarray(keep).reshape(-1)
    flat = lambda a: np.asarray(a).reshape((-1,) + a.shape[2:])[keep]  # noqa: E731
    return jax.tree.map(flat, state), jax.tree.map(flat, params), flat(h), float(sp.env_config.episode.workspace_lo[2])


def table(name, state, params, h, floor):
    clear = np.asarray(jax.jit(jax.vmap(lambda p, s: best_clearance(p, s, floor)))(params, state))
    vz = np.asarray(state.v_q[:, 2])
    w = np.asarray((params.m_q + params.m_l) * 9.81)
    thr = np.asarray(state.thrust) / w
    ok = clear > MARGIN
    print(f"\n{name}: {len(h)} states at inverted gates, {ok.mean() * 100:.0f} % recoverable")
    print("| gate height | n | recoverable | best clearance p50 [m] | v_z at the gate p10/p50/p90 [m/s] | thrust / weight p50 |")
    print("|---|---|---|---|---|---|")
    for lo, hi in zip(BINS[:-1], BINS[1:]):
        b = (h >= lo) & (h < hi)
        if b.sum():
            q = np.percentile(vz[b], [10, 50, 90])
            print(f"| {lo:.1f}-{min(hi, 3.0):.1f} m | {b.sum()} | {ok[b].mean() * 100:.0f} % | {np.median(clear[b]):+.2f} "
                  f"| {q[0]:+.1f} / {q[1]:+.1f} / {q[2]:+.1f} | {np.median(thr[b]):.2f} |")
    return ok


def main(argv) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000, help="HDSS goals and roll-seed gates drawn")
    ap.add_argument("--policy", nargs="*", default=[], help="runs or policies whose inverted passes to test")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--envs", type=int, default=512)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--hdss-thrust", type=float, nargs=2, default=None, metavar=("LO", "HI"),
                    help="also HDSS's inverted goals with this goal thrust range (weights)")
    ap.add_argument("--roll-arm", default=None, help="also the roll-seed gates of this screen.py arm's env")
    ap.add_argument("--arm", default=None, help="fly the --policy runs in this screen.py arm's env (default: "
                    "the package's env of each run's config, which for a plug-in arm is not its training env)")
    a = ap.parse_args(argv)
    key = jax.random.PRNGKey(a.seed)
    floor = float(EnvConfig().episode.workspace_lo[2])
    if a.n:
        table("HDSS inverted goals", *hdss_goals(a.n, key), floor)
        if a.hdss_thrust:
            table(f"HDSS inverted goals, goal thrust {a.hdss_thrust}", *hdss_goals(a.n, key, a.hdss_thrust), floor)
        table("roll-seed gates", *roll_gates(a.n, jax.random.fold_in(key, 1)), floor)
        if a.roll_arm:
            table(f"roll-seed gates of {a.roll_arm}", *roll_gates(a.n, jax.random.fold_in(key, 1), a.roll_arm), floor)
    for run in a.policy:
        where = f"the env of arm {a.arm}" if a.arm else "the package's env of its config"
        table(f"{run}: passes in {where}", *policy_passes(run, a.envs, a.steps, jax.random.fold_in(key, 2), a.arm))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
