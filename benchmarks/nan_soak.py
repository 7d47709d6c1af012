"""NaN soak: random actions through the training env at its widest randomisation, counting
non-finite values and measuring the cable constraint, the quaternion norm and which regimes
(inverted, slack, impacts) the flights visited.

    .venv/bin/python benchmarks/nan_soak.py [--steps 1e8] [--envs 2048] [--out benchmarks/nan_soak]

The env is ``AsterEnv`` in training mode (90 % HDSS seeds, inverted gates included, so that
inverted and slack states are seeded, not only reached by chance), with the payload mass and
the cable length randomised +-40 % (the test envelope of Table III; training uses +-20 %).
Half the environments draw a fresh uniform action in [-1, 1]^4 every step, half hold each
uniform draw for 10 steps (full-authority manoeuvres: flips, slack throws, re-tautening
impacts). After every step of every environment, before the env's own reset:

- non-finite: any NaN/inf in the post-step state (the env counts it in ``crash/nonfinite``
  and resets); also checked in the observation the policy would get;
- cable constraint error ``| |x_l - x_q| - l |`` while taut and ``max(0, |x_l - x_q| - l)``
  while slack (m); quaternion norm error ``| |q| - 1 |``;
- regimes: steps with the quadrotor inverted (z_B . z_W < 0), steps slack, impacts
  (slack -> taut transitions).

Writes ``OUT.json`` (the counts and the error quantiles) and ``OUT.png`` (histograms).
"""

import argparse
import json
import math
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from aster_jax import config as C
from aster_jax import so3
from aster_jax.env import AsterEnv

BINS = np.logspace(-12, 0, 49)  # m (or -), log-spaced bins of the error histograms; beyond: the last


class SoakEnv(AsterEnv):
    """``AsterEnv`` whose ``step`` also returns the post-step physical state from before the
    auto-reset (what the dynamics produced, including the states that end an episode)."""

    def step_and_physics(self, state, action):
        seen = {}
        auto_reset = self._auto_reset

        def spy(done, fresh_operand, current):
            seen["sys"] = current[0].sys
            return auto_reset(done, fresh_operand, current)

        self._auto_reset = spy
        try:
            out = self.step(state, action)
        finally:
            self._auto_reset = auto_reset
        return out, seen["sys"]


def soak_env() -> SoakEnv:
    return SoakEnv(C.override(C.EnvConfig(), "randomize", {"l": 0.4, "m_l": 0.4}))


def make_chunk(env: AsterEnv, envs: int, steps: int, hold: int = 10):
    """A compiled function: ``(state, key) -> (state, key, counts)`` for ``steps`` steps."""
    edges = jnp.asarray(BINS, jnp.float32)
    sticky = jnp.arange(envs) >= envs // 2

    def hist(x):
        i = jnp.clip(jnp.searchsorted(edges, x), 0, len(BINS))
        return jnp.zeros(len(BINS) + 1, jnp.int32).at[i].add(1)

    def one(carry, _):
        state, key, a_held, t, c = carry
        key, k = jax.random.split(key)
        fresh = jax.random.uniform(k, (envs, 4), minval=-1.0, maxval=1.0)
        a = jnp.where(sticky[:, None] & (t % hold != 0), a_held, fresh)
        before = state.pipeline_state.sys
        ps = state.pipeline_state
        nxt, sys1 = env_step(state, a)
        leaves = jax.tree_util.tree_leaves(sys1)
        finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(jnp.reshape(x, (envs, -1))), axis=1) for x in leaves
                                    if jnp.issubdtype(x.dtype, jnp.floating)]), axis=0)
        d = jnp.linalg.norm(sys1.x_l - sys1.x_q, axis=-1)
        cerr = jnp.where(sys1.taut, jnp.abs(d - ps.params.l), jnp.maximum(d - ps.params.l, 0.0))
        qerr = jnp.abs(jnp.linalg.norm(sys1.quat, axis=-1) - 1.0)
        zb = jax.vmap(lambda q: so3.quat_to_rot(q)[2, 2])(sys1.quat)
        ok = finite
        c = {
            "steps": c["steps"] + envs,
            "nonfinite_state": c["nonfinite_state"] + jnp.sum(~finite),
            "nonfinite_obs": c["nonfinite_obs"] + jnp.sum(~jnp.all(jnp.isfinite(nxt.obs), axis=-1)),
            "inverted": c["inverted"] + jnp.sum(ok & (zb < 0.0)),
            "slack": c["slack"] + jnp.sum(ok & ~sys1.taut),
            "impacts": c["impacts"] + jnp.sum(ok & ~before.taut & sys1.taut),
            "episodes": c["episodes"] + jnp.sum(nxt.done),
            "cable_hist": c["cable_hist"] + hist(jnp.where(ok, cerr, 0.0)),
            "quat_hist": c["quat_hist"] + hist(jnp.where(ok, qerr, 0.0)),
            "cable_max": jnp.maximum(c["cable_max"], jnp.max(jnp.where(ok, cerr, 0.0))),
            "quat_max": jnp.maximum(c["quat_max"], jnp.max(jnp.where(ok, qerr, 0.0))),
        }
        return (nxt, key, a, t + 1, c), None

    env_step = jax.vmap(env.step_and_physics)

    @jax.jit
    def chunk(state, key, a_held, t):
        c = zero_counts()
        (state, key, a_held, t, c), _ = jax.lax.scan(one, (state, key, a_held, t, c), None, length=steps)
        return state, key, a_held, t, c

    return chunk


def zero_counts():
    z = lambda dt=jnp.int32: jnp.zeros((), dt)  # noqa: E731
    return {"steps": z(jnp.float32), "nonfinite_state": z(), "nonfinite_obs": z(), "inverted": z(jnp.float32),
            "slack": z(jnp.float32), "impacts": z(jnp.float32), "episodes": z(jnp.float32),
            "cable_hist": jnp.zeros(len(BINS) + 1, jnp.int32), "quat_hist": jnp.zeros(len(BINS) + 1, jnp.int32),
            "cable_max": z(jnp.float32), "quat_max": z(jnp.float32)}


def quantiles(hist: np.ndarray, qs=(0.5, 0.99, 0.9999)) -> dict:
    """Upper bin edges of the quantiles of a histogram over ``BINS``."""
    cdf = np.cumsum(hist) / max(hist.sum(), 1)
    upper = np.append(BINS, np.inf)
    return {f"p{q * 100:g}": float(upper[np.searchsorted(cdf, q)]) for q in qs}


def plot(result: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6), constrained_layout=True)
    for ax, key, label in ((axes[0], "cable_hist", "cable constraint error [m]"),
                           (axes[1], "quat_hist", "quaternion norm error [-]")):
        h = np.asarray(result[key], float)
        centers = np.append(BINS, BINS[-1] * 10)
        ax.bar(np.log10(centers), h / h.sum(), width=0.22, color="#3b6fb6")
        ax.set_yscale("log")
        ax.set_xlabel(f"log10 {label}, bin upper edge")
        ax.set_ylabel("share of steps (first bar: <= 1e-12)")
    fig.suptitle(f"NaN soak: {result['steps']:.3g} random-action env-steps, non-finite states "
                 f"{result['nonfinite_state']}, inverted {result['share_inverted']:.1%}, slack "
                 f"{result['share_slack']:.1%}, impacts {result['impacts']:.3g}", fontsize=9)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _machine() -> str:
    import os
    import platform

    model = next((ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name")),
                 platform.processor()) if Path("/proc/cpuinfo").exists() else platform.processor()
    return f"{model}, {os.cpu_count()} cores"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=float, default=1e8, help="env-steps in all (default 1e8)")
    ap.add_argument("--envs", type=int, default=2048)
    ap.add_argument("--chunk", type=int, default=500, help="steps per compiled call (progress in between)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="benchmarks/nan_soak", help="OUT.json and OUT.png are written")
    a = ap.parse_args(argv)
    env = soak_env()
    chunk = make_chunk(env, a.envs, a.chunk)
    key = jax.random.PRNGKey(a.seed)
    k0, key = jax.random.split(key)
    state = jax.jit(jax.vmap(env.reset))(jax.random.split(k0, a.envs))
    a_held, t = jnp.zeros((a.envs, 4)), jnp.zeros((), jnp.int32)
    calls = max(1, math.ceil(a.steps / (a.envs * a.chunk)))
    total = None
    t0 = time.perf_counter()
    print(f"compiling; then {calls} calls of {a.envs} envs x {a.chunk} steps", file=sys.stderr, flush=True)
    for i in range(calls):
        state, key, a_held, t, c = chunk(state, key, a_held, t)
        c = jax.device_get(c)
        total = c if total is None else {k: (np.maximum(total[k], v) if k.endswith("_max") else total[k] + v)
                                          for k, v in c.items()}
        if i == 0:
            t_first = time.perf_counter() - t0
            t1 = time.perf_counter()
        done = (i + 1) * a.envs * a.chunk
        rate = (done - a.envs * a.chunk) / max(time.perf_counter() - t1, 1e-9) if i else float("nan")
        print(f"{done:.3g} steps, non-finite {int(total['nonfinite_state'])}, cable max "
              f"{float(total['cable_max']):.2e} m, {rate:,.0f} steps/s", file=sys.stderr, flush=True)
    wall = time.perf_counter() - t0
    steps = float(total["steps"])
    result = {
        "command": "benchmarks/nan_soak.py " + " ".join(argv if argv is not None else sys.argv[1:]),
        "machine": _machine(),
        "jax": jax.__version__, "envs": a.envs, "steps": steps,
        "nonfinite_state": int(total["nonfinite_state"]), "nonfinite_obs": int(total["nonfinite_obs"]),
        "episodes": float(total["episodes"]), "impacts": float(total["impacts"]),
        "share_inverted": float(total["inverted"]) / steps, "share_slack": float(total["slack"]) / steps,
        "cable_error_max_m": float(total["cable_max"]), "quat_error_max": float(total["quat_max"]),
        "cable_error_quantiles_m": quantiles(np.asarray(total["cable_hist"])),
        "quat_error_quantiles": quantiles(np.asarray(total["quat_hist"])),
        "cable_hist": np.asarray(total["cable_hist"]).tolist(), "quat_hist": np.asarray(total["quat_hist"]).tolist(),
        "bins": BINS.tolist(), "first_call_s (compile included)": round(t_first, 1), "wall_s": round(wall, 1),
    }
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(result, indent=1) + "\n")
    plot(result, out.with_suffix(".png"))
    print(json.dumps({k: v for k, v in result.items() if not k.endswith("hist") and k != "bins"}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
