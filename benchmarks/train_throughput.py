"""End-to-end PPO training throughput: aster_jax.ppo against brax's ``ppo.train``.

Both trainers train on the same env (AsterEnv, the default preset's) with the same number of
environments, unroll length, minibatches and epochs, the same 2 x 128 tanh networks and a
tanh-normal policy, in ONE subprocess with the persistent compilation cache off (cold
compile). aster_jax compiles first; then brax's ``ppo.train`` runs and, between its epochs
(from its ``progress_fn``), one timed call of aster_jax runs, so that both are timed under
the same load of this shared machine. Peak memory: max RSS of the process after aster_jax's
warm-up (aster_jax alone) and at the end (both trainers together, an upper bound for brax).

Reported per trainer: env-steps/s of training (collection + update, compile excluded), cold
compile time, peak RSS; for aster_jax also the FLOPs per env-step (counted from the jaxpr of
one PPO iteration: dot_general 2MNK, elementwise 1 per output element, scans times their
length) against the CPU's FP32 peak.

    .venv/bin/python benchmarks/train_throughput.py                     # default CPU settings
    .venv/bin/python benchmarks/train_throughput.py --num-envs 128 --calls 2 --no-write
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


# ----------------------------------------------------------------------------- FLOP counting
_ARITH = {
    "add", "sub", "mul", "div", "max", "min", "neg", "exp", "exp2", "log", "log1p", "expm1", "tanh",
    "logistic", "sqrt", "rsqrt", "cbrt", "pow", "integer_pow", "sin", "cos", "tan", "atan2", "asin", "acos",
    "atan", "abs", "sign", "erf", "erf_inv", "square", "rem", "floor", "ceil", "round", "select_n", "clamp",
    "cumsum", "cumprod", "cummax", "nextafter", "erfc", "lgamma", "digamma",
}
_REDUCE = {"reduce_sum", "reduce_max", "reduce_min", "reduce_prod", "argmax", "argmin", "reduce_and", "reduce_or"}


def _size(aval) -> int:
    return int(math.prod(getattr(aval, "shape", ()) or (1,)))


def count_flops(jaxpr) -> tuple[float, float]:
    """(low, high) FLOPs of a closed jaxpr; ``cond`` contributes its cheapest / dearest branch."""
    lo = hi = 0.0
    for eqn in jaxpr.eqns:
        name, p = eqn.primitive.name, eqn.params
        if name == "dot_general":
            (lc, _), _ = p["dimension_numbers"]
            k = math.prod(eqn.invars[0].aval.shape[d] for d in lc) if lc else 1
            f = 2.0 * _size(eqn.outvars[0].aval) * k
            lo, hi = lo + f, hi + f
        elif name == "scan":
            a, b = count_flops(p["jaxpr"].jaxpr)
            lo, hi = lo + p["length"] * a, hi + p["length"] * b
        elif name == "while":
            a, b = count_flops(p["body_jaxpr"].jaxpr)
            lo, hi = lo + a, hi + b
        elif name == "cond":
            costs = [count_flops(br.jaxpr) for br in p["branches"]]
            lo, hi = lo + min(c[0] for c in costs), hi + max(c[1] for c in costs)
        elif name in _ARITH:
            f = float(sum(_size(v.aval) for v in eqn.outvars))
            lo, hi = lo + f, hi + f
        elif name in _REDUCE:
            f = float(_size(eqn.invars[0].aval))
            lo, hi = lo + f, hi + f
        else:
            sub = p.get("jaxpr") or p.get("call_jaxpr") or p.get("fun_jaxpr")
            if sub is not None:
                a, b = count_flops(getattr(sub, "jaxpr", sub))
                lo, hi = lo + a, hi + b
    return lo, hi


def cpu_peak_flops() -> tuple[float, str]:
    """FP32 peak of the CPUs this process may use: cores x GHz x FLOP/cycle (AVX-512: 2 FMA
    units x 16 lanes x 2 = 64; AVX2: 32)."""
    cores = len(os.sched_getaffinity(0))
    mhz, flags = 0.0, ""
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("cpu MHz") and not mhz:
                mhz = float(line.split(":")[1])
            if line.startswith("flags") and not flags:
                flags = line
    except OSError:
        pass
    per_cycle = 64 if "avx512f" in flags else 32 if "avx2" in flags else 16
    ghz = (mhz or 2000.0) / 1000.0
    return cores * ghz * 1e9 * per_cycle, f"{cores} cores x {ghz:.2f} GHz x {per_cycle} FLOP/cycle (FP32)"


def _max_rss_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # KiB on Linux


# ----------------------------------------------------------------------------- children
def _make_env(task: str):
    """The ``default`` preset's ``TrainConfig`` and its env (``task`` is always "aster", the
    package's only task since 2026-12-22; ``--task`` checks it)."""
    from aster_jax import config as C
    from aster_jax.env import AsterEnv

    cfg = C.preset("default")
    return cfg, AsterEnv(cfg.env)


def build_ours(a):
    """Compile aster_jax's PPO; returns (timed_call, result dict)."""
    import dataclasses

    import jax

    from aster_jax import ppo

    cfg, env = _make_env(a.task)
    pcfg = dataclasses.replace(cfg.ppo, num_envs=a.num_envs, unroll_length=a.unroll, num_minibatches=a.minibatches,
                               num_epochs=a.epochs)
    trainer = ppo.Trainer(pcfg, env, mesh=ppo.data_mesh())
    t0 = time.perf_counter()
    state = trainer.init_sharded(jax.random.PRNGKey(0))
    jax.block_until_ready(state)
    init_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    run = trainer.compiled_run(a.iters_per_call).lower(state).compile()
    compile_s = time.perf_counter() - t0
    holder = {"state": run(state)[0]}  # first execution (warm-up)
    jax.block_until_ready(holder["state"])
    # FLOPs of one iteration, and of the collection alone
    st = holder["state"]
    lo, hi = count_flops(jax.make_jaxpr(lambda s: trainer.run_pure(s, 1))(st).jaxpr)
    ro_lo, ro_hi = count_flops(jax.make_jaxpr(
        lambda s: trainer.rollout(s.params, s.env_state, s.episodes, s.key))(st).jaxpr)
    spi = pcfg.steps_per_iteration
    steps = a.iters_per_call * spi

    def timed_call() -> float:
        t = time.perf_counter()
        holder["state"], m = run(holder["state"])
        jax.block_until_ready(m)
        return steps / (time.perf_counter() - t)

    result = {"compile_s": compile_s + init_s, "compile_run_s": compile_s, "init_s": init_s,
              "flops_per_step": [lo / spi, hi / spi], "rollout_flops_per_step": [ro_lo / spi, ro_hi / spi],
              "max_rss_gib": _max_rss_gib(), "devices": len(jax.devices()), "backend": jax.default_backend()}
    return timed_call, result


def child_both(a) -> dict:
    """Compile ours, then run brax's ppo.train; between brax's epochs (its progress_fn) run one
    timed call of ours, so both are timed under the same machine load."""
    import jax
    from brax.training.agents.ppo import networks as ppo_networks
    from brax.training.agents.ppo import train as brax_ppo

    from aster_jax.env import wrap_for_brax_training as wrap

    timed_call, ours = build_ours(a)
    cfg, env = _make_env(a.task)
    p = cfg.ppo
    # brax "epochs" of iters_per_call training steps; the first two compile (the second call
    # recompiles for the donated, committed state), the rest are timed
    epochs = a.calls + 2
    steps_per_iter = a.num_envs * a.unroll
    records, ours_sps = [], []
    t_start = time.perf_counter()

    def progress(step, metrics):
        records.append((time.perf_counter(), step, float(metrics.get("training/sps", float("nan")))))
        if len(records) >= 2 and len(ours_sps) < a.calls:
            ours_sps.append(timed_call())

    net = functools.partial(ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=(128, 128),
                            value_hidden_layer_sizes=(128, 128), activation=jax.numpy.tanh)
    brax_ppo.train(
        environment=env, num_timesteps=epochs * a.iters_per_call * steps_per_iter, wrap_env_fn=wrap,
        episode_length=1000, num_envs=a.num_envs, unroll_length=a.unroll, batch_size=a.num_envs // a.minibatches,
        num_minibatches=a.minibatches, num_updates_per_batch=a.epochs, learning_rate=p.learning_rate,
        entropy_cost=p.entropy_coef, discounting=p.gamma, gae_lambda=p.gae_lambda, clipping_epsilon=p.clip_eps,
        max_grad_norm=p.max_grad_norm, normalize_observations=False, bootstrap_on_timeout=True,
        network_factory=net, num_evals=epochs + 1, run_evals=False, seed=0, progress_fn=progress)
    sps = [r[2] for r in records[2:]]
    brax_compile = (records[1][0] - t_start) - 2 * a.iters_per_call * steps_per_iter / (sum(sps) / len(sps))
    brax = {"sps": sum(sps) / len(sps), "sps_calls": sps, "sps_all_epochs": [r[2] for r in records],
            "compile_s": brax_compile, "max_rss_gib": _max_rss_gib(), "devices": len(jax.devices()),
            "backend": jax.default_backend()}
    ours.update(sps=sum(ours_sps) / len(ours_sps), sps_calls=ours_sps)
    return {"ours": ours, "brax": brax}


# ----------------------------------------------------------------------------- parent
def _spawn(a) -> dict:
    env = dict(os.environ)
    env.setdefault("JAX_PLATFORMS", "cpu")
    args = [sys.executable, __file__, "--child", "--task", a.task, "--num-envs", str(a.num_envs),
            "--unroll", str(a.unroll), "--minibatches", str(a.minibatches), "--epochs", str(a.epochs),
            "--calls", str(a.calls), "--iters-per-call", str(a.iters_per_call)]
    proc = subprocess.run(args, env=env, capture_output=True, text=True, timeout=3000)
    if proc.returncode != 0:
        raise SystemExit(f"benchmark child failed:\n{proc.stderr[-4000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def _cpu_model() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _uptime() -> str:
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return "n/a"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--task", default="aster", choices=["aster"],
                    help="the env (only 'aster' since 2026-12-22; kept for the recorded commands)")
    ap.add_argument("--num-envs", type=int, default=512)
    ap.add_argument("--unroll", type=int, default=32)
    ap.add_argument("--minibatches", type=int, default=8)
    ap.add_argument("--epochs", type=int, default=4)
    ap.add_argument("--iters-per-call", type=int, default=5)
    ap.add_argument("--calls", type=int, default=3, help="timed calls (brax: timed epochs) after the compile")
    ap.add_argument("--no-write", action="store_true")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results_train.md"))
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        os.environ["JAX_ENABLE_COMPILATION_CACHE"] = "false"
        import jax

        jax.config.update("jax_enable_compilation_cache", False)
        print(json.dumps(child_both(a)))
        return 0

    load_before = _uptime()
    both = _spawn(a)
    ours, brax = both["ours"], both["brax"]
    load_after = _uptime()
    peak, peak_desc = cpu_peak_flops()
    fl_lo, fl_hi = ours["flops_per_step"]
    ro_lo, ro_hi = ours["rollout_flops_per_step"]
    frac = ours["sps"] * fl_lo / peak
    cmd = "JAX_PLATFORMS=cpu .venv/bin/python benchmarks/train_throughput.py " + " ".join(
        f"--{k.replace('_', '-')} {v}" for k, v in (("task", a.task), ("num_envs", a.num_envs), ("unroll", a.unroll),
                                                    ("minibatches", a.minibatches), ("epochs", a.epochs),
                                                    ("iters_per_call", a.iters_per_call), ("calls", a.calls)))
    rows = [("aster_jax.ppo", ours)] + ([("brax ppo.train", brax)] if brax else [])
    lines = [
        "# Training throughput (PPO, end to end)", "",
        f"Command: `{cmd}`", "",
        f"Machine: {_cpu_model()}, {os.cpu_count()} CPUs visible, "
        f"{ours['backend']} backend, {ours['devices']} device(s); python {platform.python_version()}.",
        f"Load before: `{load_before}`", f"Load after: `{load_after}`",
        "(shared machine: other agents' jobs ran at the same time; the side-by-side ratio is the figure to trust)", "",
        f"Settings: task `{a.task}`, {a.num_envs} envs x {a.unroll} steps per iteration, {a.minibatches} minibatches, "
        f"{a.epochs} epochs, 2 x 128 tanh policy and value networks, tanh-normal policy; "
        f"{a.iters_per_call} iterations per timed call, {a.calls} timed calls after a warm-up call "
        "(brax: epochs of the same number of training steps; its first two epochs, which compile, are not timed).", "",
        "| trainer | env-steps/s (train, compile excluded) | per call | cold compile s | peak RSS GiB (brax: both) |",
        "|---|---|---|---|---|",
    ]
    for name, r in rows:
        per = ", ".join(f"{x:,.0f}" for x in r["sps_calls"])
        lines.append(f"| {name} | {r['sps']:,.0f} | {per} | {r['compile_s']:.1f} | {r['max_rss_gib']:.2f} |")
    if brax:
        lines += ["", "brax per-epoch env-steps/s including the compiling ones: "
                  + ", ".join(f"{x:,.0f}" for x in brax["sps_all_epochs"]) + "."]
        lines += ["", f"Ratio aster_jax / brax: **{ours['sps'] / brax['sps']:.2f}x** env-steps/s."]
    lines += [
        "", f"aster_jax compile: {ours['init_s']:.1f} s for init (env reset), {ours['compile_run_s']:.1f} s for the "
        "training program (ahead-of-time lower + compile).", "",
        f"FLOPs per env-step (counted from the jaxpr: dot_general 2MNK, elementwise ops 1 per element, scans times "
        f"their length, `while` bodies once, i.e. one chunk of the env's chunked auto-reset per step; `cond` at "
        f"its cheapest..dearest branch): "
        f"{fl_lo / 1e6:.2f}..{fl_hi / 1e6:.2f} MFLOP in total, of which collection "
        f"{ro_lo / 1e6:.2f}..{ro_hi / 1e6:.2f} MFLOP (env step + policy), the rest GAE and "
        f"{a.epochs} epochs of updates.",
        f"CPU peak {peak / 1e9:.0f} GFLOP/s ({peak_desc}); achieved {ours['sps'] * fl_lo / 1e9:.2f} GFLOP/s = "
        f"**{100 * frac:.1f} %** of peak (lower bound of the count).", "",
        "Targets: >= 100,000 env-steps/s at the default CPU settings, ahead of brax's trainer, cold compile < 60 s, "
        "peak memory < 4 GiB.",
    ]
    text = "\n".join(lines) + "\n"
    print(text)
    if not a.no_write:
        Path(a.out).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
