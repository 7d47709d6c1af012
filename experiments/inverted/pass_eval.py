"""Does a policy recover from H10's pass seeds, the starts it practised on? (issue 35): every
environment starts on a feasible pass seed of ``plugins.PassSeedEnv`` (a level roll's state
0-2 steps after its inverted gate, the flight moved so that the gate's height is uniform in
0.5-3 m, the queue the next two training waypoints, the next one upright or inverted as the
sampler draws it) and flies the policy for ``--steps`` steps (default 300, 3 s), deterministic
(tanh of the mean, as deployed) or with ``--stochastic`` the training's sampled actions.

    .venv/bin/python experiments/inverted/pass_eval.py RUN_OR_POLICY [...] [--envs 2048] [--steps 300] [--stochastic]

Printed by the gate's height (the quadrotor's height at the start, within 0.1 m of the gate's)
and by the kind of the next gate: the share whose next gate is passed, how the others end
(``after_gate.NAMES``), and the share that ``recoverable.py``'s simple controller survives
from the same start (a lower bound of what can be saved).
"""
import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import plugins  # noqa: E402
from after_gate import BINS, NAMES, outcome, policy_action  # noqa: E402
from recoverable import MARGIN, best_clearance  # noqa: E402

from aster_jax import networks, rundir  # noqa: E402


class PassOnlyEnv(plugins.PassSeedEnv):
    """Every reset a pass seed; ``is_hdss`` marks the feasible ones (the rest are not counted)."""

    def _training_start(self, params, k_seed, k_wp):
        _, passed, feasible, _ = self._roll_and_pass(params, k_seed)
        return passed + (feasible,)


def measure(policy, envs=2048, steps=300, stochastic=False, seed=0):
    sp = rundir.open_policy(policy)
    env = PassOnlyEnv(sp.env_config)
    nets = networks.make_networks(sp.policy.network)
    params = sp.policy.params
    st = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(seed), envs))
    s0 = st.pipeline_state
    floor = float(sp.env_config.episode.workspace_lo[2])

    def one(c, k):
        st, code = c
        out = jax.vmap(env.step)(st, policy_action(nets, params, st.obs, not stochastic, k))
        m = out.metrics
        now = outcome(m, -1)
        open_ = code < 0
        code = jnp.where(open_ & ((now >= 0) | (out.done > 0)), jnp.where(now >= 0, now, 5), code)
        return (out, code), None

    keys = jax.random.split(jax.random.PRNGKey(seed + 1), steps)
    (_, code), _ = jax.jit(lambda c, ks: jax.lax.scan(one, c, ks))((st, -jnp.ones(envs, jnp.int32)), keys)
    code = np.where(np.asarray(code) < 0, 5, np.asarray(code))  # steps ran out: the time limit's row
    clear = np.asarray(jax.jit(jax.vmap(lambda p, s: best_clearance(p, s, floor)))(s0.params, s0.sys))
    ok = np.asarray(s0.is_hdss)
    h = np.asarray(s0.sys.x_q[:, 2])
    next_inv = np.asarray(s0.wp_rot[:, 0, 2, 2]) < 0  # z_T down: an inverted gate
    return ok, h, code, clear > MARGIN, next_inv


def report(name, ok, h, code, rec, next_inv, stochastic):
    print(f"\n{name}: {ok.sum()} feasible pass seeds, {'stochastic' if stochastic else 'deterministic'} actions, "
          f"next gate passed {np.mean(code[ok] == 0) * 100:.0f} %, simple controller survives {np.mean(rec[ok]) * 100:.0f} %")
    print("| next gate | gate height | n | next gate passed | simple controller survives | "
          + " | ".join(NAMES[1:]) + " |")
    print("|---|---|---|---|---|" + "---|" * (len(NAMES) - 1))
    for kind, sel in (("upright", ~next_inv), ("inverted", next_inv)):
        for lo, hi in zip(BINS[:-1], BINS[1:]):
            b = ok & sel & (h >= lo) & (h < hi)
            if b.sum():
                rest = " | ".join(f"{np.mean(code[b] == c) * 100:.0f} %" for c in range(1, len(NAMES)))
                print(f"| {kind} | {lo:.1f}-{min(hi, 3.0):.1f} m | {b.sum()} | **{np.mean(code[b] == 0) * 100:.0f} %** "
                      f"| {np.mean(rec[b]) * 100:.0f} % | {rest} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policy", nargs="+")
    ap.add_argument("--envs", type=int, default=2048)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--stochastic", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    for p in a.policy:
        report(p, *measure(p, a.envs, a.steps, a.stochastic, a.seed), a.stochastic)
    return 0


if __name__ == "__main__":
    sys.exit(main())
