"""Where one PPO iteration's time goes: each part of ``ppo.Trainer.iteration_step`` compiled
and timed on its own, at the default preset's settings and at the recipe's.

    .venv/bin/python benchmarks/iteration_profile.py                       # both settings
    .venv/bin/python benchmarks/iteration_profile.py --settings default --repeats 5
    .venv/bin/python benchmarks/iteration_profile.py --num-envs 32 --unroll 8 --settings custom   # a quick try

Parts (each a jitted function of a state reached by real training, timed after its compile,
best of ``--repeats``; the input is not donated, as in training):

- ``env step``: ``unroll_length`` vmapped ``AsterEnv.step`` calls with actions drawn from a
  uniform law (resets and HDSS included), no policy;
- ``policy in the rollout``: the policy's forward pass, sample and log-prob on a rollout's
  observations, step by step, no env;
- ``rollout``: ``Trainer.rollout`` (the two above together, with the episode bookkeeping);
- ``GAE``: the value network on ``obs`` and ``final_obs`` (``ppo.bootstrap_values``) and ``compute_gae``;
- ``shuffles``: ``num_epochs`` permutations (``ppo.permutation``) and gathers of the batch into
  minibatches (``ppo.shuffled_minibatches``);
- ``forward/backward``: ``num_epochs x num_minibatches`` gradients of the PPO loss on fixed
  minibatches (``ppo.ppo_loss_grad``, over ``ppo.row_blocks`` row blocks as in training; no
  optimiser step);
- ``optimiser``: as many optax updates (clip + adam) on fixed gradients;
- ``update``: ``Trainer.update`` (GAE, shuffles, gradients and optimiser together);
- ``iteration``: ``Trainer.iteration_step`` (rollout + update + observation statistics);
- ``chunk / iterations``: one compiled call of ``iterations_per_call`` iterations (what
  training runs), per iteration: the difference to ``iteration`` is the host sync and the
  scan's bookkeeping.

The parts overlap (``rollout`` holds ``env step`` and ``policy``; ``update`` holds the four
after it), so each share is against ``iteration``; "rest" lines show what the parts do not
explain. Also printed: compile time of each program, and the FLOPs per part (from the
jaxpr, ``train_throughput.count_flops``) against the CPU's FP32 peak.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import optax  # noqa: E402

from train_throughput import count_flops, cpu_peak_flops  # noqa: E402

from aster_jax import config as C  # noqa: E402
from aster_jax import ppo  # noqa: E402
from aster_jax.env import AsterEnv  # noqa: E402

SETTINGS = {
    "default": dict(num_envs=512, unroll_length=32, num_minibatches=8, num_epochs=2),
    "recipe": dict(num_envs=4096, unroll_length=32, num_minibatches=4, num_epochs=5),
}


def _timed(fn, args, repeats):
    """(compile s, best run s, FLOPs) of ``jax.jit(fn)(*args)``."""
    t0 = time.perf_counter()
    compiled = jax.jit(lambda *a: fn(*a)).lower(*args).compile()  # a new function: traced and compiled here
    compile_s = time.perf_counter() - t0
    jax.block_until_ready(compiled(*args))  # first run
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        best = min(best, time.perf_counter() - t)
    flops = count_flops(jax.make_jaxpr(fn)(*args).jaxpr)[1]
    return compile_s, best, flops


def profile(pcfg: ppo.PPOConfig, repeats: int, iterations_per_call: int, warm_iterations: int) -> dict:
    cfg = C.preset("default")
    env = AsterEnv(cfg.env)
    trainer = ppo.Trainer(pcfg, env, mesh=None)
    nets, T, B = trainer.networks, pcfg.unroll_length, pcfg.num_envs
    n, M, E = pcfg.steps_per_iteration, pcfg.num_minibatches, pcfg.num_epochs
    state = jax.jit(trainer.init)(jax.random.PRNGKey(0))
    warm = jax.jit(lambda s: trainer.run_pure(s, warm_iterations))  # a state reached by training
    state = jax.block_until_ready(warm(state)[0])
    key = jax.random.PRNGKey(1)
    _, _, data, _ = jax.jit(trainer.rollout)(state.params, state.env_state, state.episodes, key)

    def env_only(env_state, key):
        def body(s, k):
            a = jax.random.uniform(k, (B, env.action_size), minval=-1.0, maxval=1.0)
            s = trainer._step(s, a)
            return s, s.reward
        return jax.lax.scan(body, env_state, jax.random.split(key, T))

    def policy_only(params, obs, key):  # obs (T, B, n): each step its own (XLA would hoist a constant one)
        def body(acc, xs):
            o, k = xs
            dp = nets.dist_params(params, o)
            raw = nets.dist.sample_no_postprocessing(dp, k)
            return acc + nets.dist.log_prob(dp, raw).sum(), raw
        return jax.lax.scan(body, jnp.zeros(()), (obs, jax.random.split(key, T)))

    def gae(params, data):  # as ppo.Trainer.update (one device)
        value, next_value = ppo.bootstrap_values(lambda o: nets.value(params, o), data.obs, data.final_obs,
                                                 data.done)
        return ppo.compute_gae(data.reward * pcfg.reward_scaling, value, next_value, data.done, data.truncation,
                               pcfg.gamma, pcfg.gae_lambda)

    adv, target = jax.jit(gae)(state.params, data)
    batch = ppo.Batch(obs=data.obs, raw_action=data.raw_action, log_prob=data.log_prob, advantage=adv,
                      target=target)
    batch = jax.tree_util.tree_map(lambda x: x.reshape((n,) + x.shape[2:]), batch)

    def shuffles(batch, key):
        def body(acc, k):
            mb = ppo.shuffled_minibatches(batch, ppo.permutation(k, n), M)  # as ppo.Trainer.update
            return acc + sum(jnp.sum(x[:, 0]) for x in jax.tree_util.tree_leaves(mb)), None
        return jax.lax.scan(body, jnp.zeros(()), jax.random.split(key, E))[0]

    minibatches = jax.tree_util.tree_map(lambda x: x.reshape((M, n // M) + x.shape[1:]), batch)
    weights = ppo._weights(state.params)

    blocks = ppo.row_blocks(n // M)  # as ppo.Trainer.update (one device)

    def grads_only(weights, minibatches):
        def body(acc, mb):
            g, _ = ppo.ppo_loss_grad(nets, ppo._with_weights(state.params, weights), mb, pcfg, blocks)
            return jax.tree_util.tree_map(jnp.add, acc, g), None

        def epoch(acc, _):
            return jax.lax.scan(body, acc, minibatches)[0], None
        zeros = jax.tree_util.tree_map(jnp.zeros_like, weights)
        return jax.lax.scan(epoch, zeros, None, length=E)[0]

    grads = jax.jit(grads_only)(weights, minibatches)

    def optimiser_only(weights, opt_state, grads):
        def body(carry, _):
            w, o = carry
            updates, o = trainer.optimizer.update(grads, o, w)
            return (optax.apply_updates(w, updates), o), None
        return jax.lax.scan(body, (weights, opt_state), None, length=E * M)[0]

    parts = {
        "env step": (env_only, (state.env_state, key)),
        "policy in the rollout": (policy_only, (state.params, data.obs, key)),
        "rollout": (lambda p, s, e, k: trainer.rollout(p, s, e, k)[:3],
                    (state.params, state.env_state, state.episodes, key)),
        "GAE": (gae, (state.params, data)),
        "shuffles": (shuffles, (batch, key)),
        "forward/backward": (grads_only, (weights, minibatches)),
        "optimiser": (optimiser_only, (weights, state.opt_state, grads)),
        "update": (trainer.update, (state.params, state.opt_state, data, key)),
        "iteration": (trainer.iteration_step, (state,)),
    }
    rows = {}
    for name, (fn, args) in parts.items():
        c, s, f = _timed(fn, args, repeats)
        rows[name] = {"compile_s": c, "ms": 1e3 * s, "gflop": f / 1e9}
        print(f"  {name:<24} {1e3 * s:9.2f} ms   compile {c:6.1f} s   {f / 1e9:8.3f} GFLOP", flush=True)
    c, s, f = _timed(lambda st: trainer.run_pure(st, iterations_per_call), (state,), repeats)
    rows["chunk / iterations"] = {"compile_s": c, "ms": 1e3 * s / iterations_per_call,
                                  "gflop": f / 1e9 / iterations_per_call}
    print(f"  {'chunk / iterations':<24} {1e3 * s / iterations_per_call:9.2f} ms   compile {c:6.1f} s", flush=True)
    return {"config": dataclasses.asdict(pcfg), "steps_per_iteration": n, "iterations_per_call": iterations_per_call,
            "parts": rows}


def markdown(name: str, res: dict, peak: float) -> str:
    p = res["parts"]
    it = p["iteration"]["ms"]
    c = res["config"]
    lines = [f"**{name}**: {c['num_envs']} envs x {c['unroll_length']} steps = {res['steps_per_iteration']:,} "
             f"env-steps per iteration, {c['num_minibatches']} minibatches x {c['num_epochs']} epochs; one iteration "
             f"{it:.1f} ms = {res['steps_per_iteration'] / it * 1e3:,.0f} env-steps/s; in training's chunks of "
             f"{res['iterations_per_call']}: {p['chunk / iterations']['ms']:.1f} ms per iteration "
             f"({res['steps_per_iteration'] / p['chunk / iterations']['ms'] * 1e3:,.0f} env-steps/s)", "",
             "| part | ms per iteration | share of the iteration | GFLOP | % of FP32 peak | compile s |",
             "|---|---|---|---|---|---|"]

    def row(label, ms, gflop=None, comp=None):
        pct = f"{100 * gflop * 1e9 / (ms * 1e-3) / peak:.1f}" if gflop else "-"
        lines.append(f"| {label} | {ms:.2f} | {100 * ms / it:.0f} % | {f'{gflop:.3f}' if gflop else '-'} | {pct} | "
                     f"{f'{comp:.1f}' if comp is not None else '-'} |")

    for k in ("env step", "policy in the rollout", "rollout"):
        row(k, p[k]["ms"], p[k]["gflop"], p[k]["compile_s"])
    row("  rollout - env step - policy (bookkeeping, overlap)", p["rollout"]["ms"] - p["env step"]["ms"]
        - p["policy in the rollout"]["ms"])
    for k in ("GAE", "shuffles", "forward/backward", "optimiser", "update"):
        row(k, p[k]["ms"], p[k]["gflop"], p[k]["compile_s"])
    row("  update - its four parts", p["update"]["ms"] - sum(p[k]["ms"] for k in ("GAE", "shuffles",
                                                                                   "forward/backward", "optimiser")))
    row("iteration", it, p["iteration"]["gflop"], p["iteration"]["compile_s"])
    row("  iteration - rollout - update", it - p["rollout"]["ms"] - p["update"]["ms"])
    row(f"chunk of {res['iterations_per_call']}, per iteration", p["chunk / iterations"]["ms"],
        p["chunk / iterations"]["gflop"], p["chunk / iterations"]["compile_s"])
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--settings", choices=["default", "recipe", "both", "custom"], default="both")
    ap.add_argument("--num-envs", type=int, default=512)
    ap.add_argument("--unroll", type=int, default=32)
    ap.add_argument("--minibatches", type=int, default=8)
    ap.add_argument("--epochs", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--iterations-per-call", type=int, default=10)
    ap.add_argument("--warm-iterations", type=int, default=5, help="iterations trained before timing")
    ap.add_argument("--json", help="write the figures here")
    a = ap.parse_args(argv)
    names = ["default", "recipe"] if a.settings == "both" else [a.settings]
    peak, peak_text = cpu_peak_flops()
    print(f"jax {jax.__version__}, {jax.default_backend()}, {len(jax.devices())} device(s); peak {peak_text}")
    out = {}
    for name in names:
        s = SETTINGS.get(name, dict(num_envs=a.num_envs, unroll_length=a.unroll, num_minibatches=a.minibatches,
                                    num_epochs=a.epochs))
        pcfg = dataclasses.replace(C.preset("default").ppo, **s)
        print(f"{name}: {s}", flush=True)
        out[name] = profile(pcfg, a.repeats, a.iterations_per_call, a.warm_iterations)
        print(markdown(name, out[name], peak), flush=True)
    if a.json:
        Path(a.json).write_text(json.dumps({"peak_flops": peak, "peak": peak_text, **out}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
