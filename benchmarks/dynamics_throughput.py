"""Throughput of the dynamics: jitted + vmapped ``dynamics.step`` vs batched MuJoCo.

An env-step is one 0.01 s control step of one system (``dynamics.step``: rate loop, motor lag
and ``n_substeps`` physics substeps). Ours: a ``lax.scan`` of ``--steps`` env-steps of the
vmapped ``dynamics.step`` with uniform random actions (drawn beforehand, outside the timing) and
per-environment randomised parameters (m_l, l +-20 %, as in training), inside one ``jax.jit``;
compile time is measured separately; the best of ``--repeats`` timed runs is reported.

MuJoCo: the same system (``aster_jax.mujoco_model``) batched with ``mujoco.rollout`` on
``--mj-threads`` threads (one ``MjData`` per thread; PGS solver, the fastest here, same result
as Newton), open-loop random controls (thrust, body moments) held over each env-step, at three
timesteps:
* 1e-4 s: the referee (stiff cable, 100 MuJoCo steps per env-step),
* 2.5e-4 s: the coarsest that still matches ours within the referee's tolerances (40 steps),
* 2.5e-3 s: the same 4 steps per env-step as ours (the cable is then soft: constraint time
  constant 5 ms; a throughput-only comparison at equal step count, not equally accurate).
Both MuJoCo steps/s and env-steps/s are printed, with the ratio ours / MuJoCo at equal batch
(ours re-timed right beside each MuJoCo row). Besides wall-clock rates, work per second of
process CPU time (all threads) is reported: on a shared machine it is much steadier, and it
shows how much of the machine each side used (XLA runs this vmapped loop on one core).

Usage::

    .venv/bin/python benchmarks/dynamics_throughput.py            # full table, writes results
    .venv/bin/python benchmarks/dynamics_throughput.py --quick    # short run (no file unless --out)
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from mujoco import rollout as mj_rollout  # noqa: E402

from aster_jax import dynamics as dyn  # noqa: E402
from aster_jax import mujoco_model as mm  # noqa: E402

HERE = os.path.dirname(os.path.abspath(__file__))

# MuJoCo timesteps benchmarked, with the env-steps per timed call (200 MuJoCo steps each).
MJ_TIMESTEPS = ((1e-4, 2), (2.5e-4, 5), (2.5e-3, 50))

NOTES = """\
- Wall-clock rates depend on what else runs on the machine; the per-CPU-second rates (work / process
  CPU time, all threads) do not, as long as the process is not memory-bandwidth starved. XLA runs
  this vmapped scan on ONE thread (CPU time ~= wall time when the machine is idle), so on an idle
  2-core machine ours would run at about its per-CPU-second rate, while MuJoCo's 2-thread rollout
  would run at up to twice its per-CPU-second rate: the idle-machine wall-clock ratio is about
  half the per-CPU-second ratio, unless ours is also split over both cores (e.g. two XLA host
  devices, `--xla_force_host_platform_device_count=2`, with the batch sharded).
- MuJoCo timesteps: 1e-4 s is the referee of tests/test_mujoco_referee.py (stiff cable, < 0.1 mm
  stretch at a snap). 2.5e-4 s (40 steps per env-step) is the coarsest one measured whose
  trajectories stay within the referee's tolerances of ours (2 mm, 0.01 m/s over 1.2 s) in the
  pendulum, spinning-dumbbell and re-tautening manoeuvres (max 1.7 mm, 0.003 m/s); 5e-4 s
  misses (3.8 mm, dumbbell); 2.5e-3 s takes as many steps as ours but its soft cable (time
  constant 5 ms) errs by 32 mm and, after a snap, 1.9 m/s: that row is a throughput-only lower
  bound, not an equally accurate model. The fair "same accuracy" ratio is the 2.5e-4 s row.
- Ours slows down per env above ~4096 envs: the batch no longer fits in cache and every substep
  streams it several times."""


def _machine() -> dict[str, str]:
    model = "unknown"
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    model = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    try:
        load = open("/proc/loadavg").read().split()[:3]
    except OSError:
        load = ["?"] * 3
    uptime = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    return dict(
        nproc=str(os.cpu_count()),
        cpu=model,
        load=" ".join(load),
        uptime=uptime,
        python=platform.python_version(),
        jax=jax.__version__,
        mujoco=mujoco.__version__,
        backend=jax.default_backend(),
    )


def _best(run, repeats: int) -> tuple[float, float]:
    """Best wall time and best process CPU time (s, all threads) of ``repeats`` calls of ``run``.

    CPU time is what this process actually got: on a shared machine it is far less noisy than
    wall time, and ``work / CPU time`` compares ours with MuJoCo per core-second.
    """
    best_wall = best_cpu = float("inf")
    for _ in range(repeats):
        c0, t0 = time.process_time(), time.perf_counter()
        run()
        best_wall = min(best_wall, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return best_wall, best_cpu


# ----------------------------------------------------------------------------- ours


def _make_batch(n_env: int, key):
    """Per-env randomised params and hover states at random positions."""
    k_p, k_x = jax.random.split(key)
    nominal = dyn.DynamicsParams.nominal()
    params = jax.vmap(lambda k: dyn.randomize(k, nominal))(jax.random.split(k_p, n_env))
    x_q = jax.random.uniform(k_x, (n_env, 3), minval=jnp.array([-8.0, -8.0, 1.0]), maxval=jnp.array([8.0, 8.0, 8.0]))
    states = jax.vmap(dyn.hover_state)(params, x_q)
    return params, states


def _rollout_fn():
    step = jax.vmap(dyn.step)

    def rollout(params, states, actions):
        def body(s, a):
            return step(params, s, a), None

        s, _ = jax.lax.scan(body, states, actions)
        return s

    return jax.jit(rollout)


def bench_ours(n_env: int, steps: int, repeats: int, seed: int = 0) -> dict:
    key = jax.random.PRNGKey(seed)
    k_b, k_a = jax.random.split(key)
    params, states = _make_batch(n_env, k_b)
    actions = jax.random.uniform(k_a, (steps, n_env, 4), minval=-1.0, maxval=1.0)
    jax.block_until_ready((params, states, actions))
    fn = _rollout_fn()
    t0 = time.perf_counter()
    compiled = fn.lower(params, states, actions).compile()
    t_compile = time.perf_counter() - t0
    out = compiled(params, states, actions)  # warm-up run
    jax.block_until_ready(out)

    def timer(n_repeats: int = repeats) -> tuple[float, float]:
        """(best wall s, best CPU s) of ``n_repeats`` runs of the compiled rollout."""
        return _best(lambda: jax.block_until_ready(compiled(params, states, actions)), n_repeats)

    best, best_cpu = timer()
    finite = bool(jnp.all(jnp.isfinite(out.x_q)) & jnp.all(jnp.isfinite(out.quat)))
    res = dict(
        n_env=n_env, steps=steps, compile_s=t_compile, best_s=best, cpu_s=best_cpu,
        env_steps_per_s=n_env * steps / best, env_steps_per_cpu_s=n_env * steps / best_cpu, finite=finite,
    )
    return res, timer


# ----------------------------------------------------------------------------- MuJoCo


def bench_mujoco(n_env: int, timestep: float, env_steps: int, repeats: int, nthread: int, solver: str = "PGS", seed: int = 0) -> dict:
    params = dyn.DynamicsParams.nominal(drag_q=0.0, drag_l=0.0)
    model = mm.build_model(params, timestep, solver)
    n_sub = mm.steps_per_control(model)
    nstep = env_steps * n_sub
    data = mujoco.MjData(model)
    rng = np.random.default_rng(seed)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    nstate = mujoco.mj_stateSize(model, spec)
    # Hover states at random positions. FULLPHYSICS = [time, qpos (14), qvel (12)]: the
    # quadrotor position is qpos[0:3] -> [1:4], the payload's qpos[7:10] -> [8:11].
    assert nstate == 1 + model.nq + model.nv, nstate
    mm.set_state(model, data, dyn.hover_state(params, [0.0, 0.0, 0.0]))
    base = np.empty(nstate)
    mujoco.mj_getState(model, data, base, spec)
    offset = rng.uniform([-8.0, -8.0, 1.0], [8.0, 8.0, 8.0], (n_env, 3))
    init = np.tile(base, (n_env, 1))
    init[:, 1:4] += offset
    init[:, 8:11] += offset
    # Random actions mapped as dynamics.action_to_command would (thrust in [0, T_max],
    # moments within the rate loop's saturation), held over each env-step.
    t_max = float(params.T_max)
    m_max = np.asarray(params.moment_max, float)
    u = rng.uniform(-1.0, 1.0, (n_env, env_steps, 4))
    ctrl = np.concatenate([0.5 * (u[..., :1] + 1.0) * t_max, u[..., 1:] * m_max], axis=-1)
    ctrl = np.ascontiguousarray(np.repeat(ctrl, n_sub, axis=1))
    state = np.empty((n_env, nstep, nstate))
    sensordata = np.empty((n_env, nstep, 0))
    datas = [mujoco.MjData(model) for _ in range(max(nthread, 1))]
    with mj_rollout.Rollout(nthread=nthread if nthread > 1 else 0) as ro:
        def run():
            ro.rollout(model, datas, init, ctrl, state=state, sensordata=sensordata)

        run()  # warm-up
        best, best_cpu = _best(run, repeats)
    mj_steps = n_env * nstep / best
    return dict(
        n_env=n_env, timestep=timestep, n_sub=n_sub, env_steps=env_steps, best_s=best, cpu_s=best_cpu,
        mj_steps_per_s=mj_steps, env_steps_per_s=mj_steps / n_sub,
        env_steps_per_cpu_s=n_env * env_steps / best_cpu, finite=bool(np.isfinite(state[:, -1]).all()),
    )


# ----------------------------------------------------------------------------- main


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="short run: fewer sizes, steps and repeats")
    ap.add_argument("--envs", type=int, nargs="*", default=None, help="batch sizes for ours")
    ap.add_argument("--steps", type=int, default=None, help="env-steps per timed scan (ours)")
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--mj-envs", type=int, nargs="*", default=None, help="batch sizes for MuJoCo")
    ap.add_argument("--mj-threads", type=int, default=2)
    ap.add_argument("--mj-solver", default="PGS", help="MuJoCo constraint solver (PGS: fastest here, same result as Newton)")
    ap.add_argument("--out", default=None, help="markdown results file (default: benchmarks/results_dynamics.md for a full run, none for --quick)")
    args = ap.parse_args(argv)

    quick = args.quick
    envs = args.envs or ([1, 256, 4096] if quick else [1, 16, 256, 4096, 16384, 65536])
    steps = args.steps or (20 if quick else 100)
    repeats = args.repeats or (2 if quick else 5)
    mj_envs = args.mj_envs or ([16, 256] if quick else [16, 256, 4096])
    out_path = args.out if args.out is not None else (None if quick else os.path.join(HERE, "results_dynamics.md"))

    info = _machine()
    print(f"machine: {info['nproc']} cores, {info['cpu']}, load {info['load']}; jax {info['jax']} ({info['backend']}), mujoco {info['mujoco']}")

    ours, timers = [], {}
    print(f"\nours: jit(scan({steps} x vmap(dynamics.step))), n_substeps={dyn.DynamicsParams.nominal().n_substeps}, best of {repeats}")
    print(f"{'envs':>7} {'compile s':>10} {'best s':>9} {'env-steps/s':>14} {'env-steps/CPU-s':>16}")
    for n in envs:
        r, timer = bench_ours(n, steps, repeats)
        ours.append(r)
        if n in mj_envs:
            timers[n] = timer  # kept (compiled, with its data) for the side-by-side runs
        print(f"{n:>7} {r['compile_s']:>10.2f} {r['best_s']:>9.4f} {r['env_steps_per_s']:>14,.0f} {r['env_steps_per_cpu_s']:>16,.0f}" + ("" if r["finite"] else "  NON-FINITE"), flush=True)

    # Side by side: at each MuJoCo batch size ours is re-timed right before and right after
    # the MuJoCo run (best of the two), so that the ratio sees the same machine load.
    mj = []
    print(f"\nMuJoCo rollout, nthread={args.mj_threads}, solver {args.mj_solver}, best of {repeats}; ours re-timed beside each row")
    print(f"{'envs':>7} {'timestep':>9} {'steps/env':>9} {'MuJoCo steps/s':>15} {'env-steps/s':>12} {'ours env-steps/s':>17} {'ratio':>8} {'ratio/CPU-s':>11}")
    for ts, budget in MJ_TIMESTEPS:
        for n in mj_envs:
            # Keep each timed call at ~1e5-1e6 MuJoCo steps and the output array small.
            env_steps = budget if n >= 256 else budget * 8
            if n not in timers:
                _, timers[n] = bench_ours(n, steps, 1)
            w0, c0 = timers[n]()
            r = bench_mujoco(n, ts, env_steps, repeats, args.mj_threads, args.mj_solver)
            w1, c1 = timers[n]()
            r["ours_env_steps_per_s"] = n * steps / min(w0, w1)
            r["ours_env_steps_per_cpu_s"] = n * steps / min(c0, c1)
            r["ratio"] = r["ours_env_steps_per_s"] / r["env_steps_per_s"]
            r["ratio_cpu"] = r["ours_env_steps_per_cpu_s"] / r["env_steps_per_cpu_s"]
            mj.append(r)
            print(
                f"{n:>7} {ts:>9.1e} {r['n_sub']:>9} {r['mj_steps_per_s']:>15,.0f} {r['env_steps_per_s']:>12,.0f} "
                f"{r['ours_env_steps_per_s']:>17,.0f} {r['ratio']:>7.1f}x {r['ratio_cpu']:>10.1f}x",
                flush=True,
            )

    summary = []
    best_ours = max(ours, key=lambda r: r["env_steps_per_s"])
    for ts, _ in MJ_TIMESTEPS:
        best_mj = max((r for r in mj if r["timestep"] == ts), key=lambda r: r["env_steps_per_s"])
        summary.append(
            f"best vs best (MuJoCo timestep {ts:g} s): ours {best_ours['env_steps_per_s']:,.0f} env-steps/s ({best_ours['n_env']} envs) / "
            f"MuJoCo {best_mj['env_steps_per_s']:,.0f} ({best_mj['n_env']} envs) = {best_ours['env_steps_per_s'] / best_mj['env_steps_per_s']:.1f}x"
        )
    big = [r for r in ours if r["n_env"] >= 4096]
    if big:
        lo = min(big, key=lambda r: r["env_steps_per_s"])
        lo_cpu = min(big, key=lambda r: r["env_steps_per_cpu_s"])
        summary.append(
            f"target >= 2,000,000 env-steps/s at 4096+ envs: min wall-clock rate {lo['env_steps_per_s']:,.0f} ({lo['n_env']} envs): "
            f"{'met' if lo['env_steps_per_s'] >= 2e6 else 'NOT met'}; min per CPU-second {lo_cpu['env_steps_per_cpu_s']:,.0f} ({lo_cpu['n_env']} envs): "
            f"{'met' if lo_cpu['env_steps_per_cpu_s'] >= 2e6 else 'NOT met'} (ours runs on one core, so this is also its rate on an idle core)"
        )
    for ts, _ in MJ_TIMESTEPS:
        rows = [r for r in mj if r["timestep"] == ts and r["n_env"] >= 256]
        if rows:
            worst = min(rows, key=lambda r: r["ratio"])
            worst_cpu = min(rows, key=lambda r: r["ratio_cpu"])
            summary.append(
                f"target >= 50x MuJoCo (timestep {ts:g} s, side by side, 256+ envs): min wall-clock ratio {worst['ratio']:.1f}x ({worst['n_env']} envs), "
                f"min per-CPU-second ratio {worst_cpu['ratio_cpu']:.1f}x ({worst_cpu['n_env']} envs): {'met' if min(worst['ratio'], worst_cpu['ratio_cpu']) >= 50 else 'NOT met'}"
            )
    info.update(_machine())  # load at the end of the run
    shared = float(info["load"].split()[0]) > float(info["nproc"]) * 0.75
    summary.append(
        f"machine load at the end: {info['load']} on {info['nproc']} cores: "
        + ("SHARED (other processes were running), absolute numbers are noisy; the side-by-side ratios matter most" if shared else "quiet")
    )
    print()
    for line in summary:
        print(line)

    if out_path:
        _write(out_path, info, ours, mj, steps, repeats, args, argv, summary)
        print(f"\nwrote {out_path}")
    return 0


def _write(path, info, ours, mj, steps, repeats, args, argv, summary):
    cmd = " ".join([".venv/bin/python", "benchmarks/dynamics_throughput.py"] + list(argv if argv is not None else sys.argv[1:]))
    lines = [
        "# Dynamics throughput (CPU)",
        "",
        f"Command: `{cmd}` (from the repository root).",
        "",
        f"Machine: `nproc` = {info['nproc']}, CPU `{info['cpu']}`; Python {info['python']}, jax {info['jax']} "
        f"(backend {info['backend']}), mujoco {info['mujoco']}.",
        f"Load at the end of the run: `{info['uptime']}`.",
        "",
        f"## Ours: `jit(lax.scan({steps} x vmap(dynamics.step)))`",
        "",
        f"Random actions in [-1, 1]^4, per-env randomised m_l and l, {dyn.DynamicsParams.nominal().n_substeps} substeps per env-step, "
        f"best of {repeats} runs, compile excluded (listed).",
        "",
        "| envs | compile [s] | best run [s] | env-steps/s (wall) | env-steps per CPU-s |",
        "|---:|---:|---:|---:|---:|",
    ]
    for r in ours:
        lines.append(f"| {r['n_env']} | {r['compile_s']:.2f} | {r['best_s']:.4f} | {r['env_steps_per_s']:,.0f} | {r['env_steps_per_cpu_s']:,.0f} |")
    lines += [
        "",
        f"## MuJoCo: `mujoco.rollout`, nthread = {args.mj_threads}, solver {args.mj_solver}",
        "",
        "Same system (`aster_jax.mujoco_model`), random thrust / moments held over each 0.01 s env-step, "
        "best of the same number of runs. Timestep 1e-4 s is the referee (stiff cable); 2.5e-4 s the coarsest "
        "that matches ours within the referee's tolerances; 2.5e-3 s uses the same 4 steps per env-step as ours "
        "(soft cable, throughput comparison only). The PGS solver gives the "
        "same trajectories as MuJoCo's default Newton here (one constraint; 1e-14 apart) and is ~1.3x faster. "
        "Ratio = ours / MuJoCo env-steps/s at the same batch size, ours re-timed right before and after "
        "each MuJoCo row (best of both) so that both see the same machine load. The per-CPU-second ratio "
        "divides each side's work by the process CPU time it got (all threads), which is robust to other "
        "processes on a shared machine.",
        "",
        "| envs | timestep [s] | MuJoCo steps / env-step | MuJoCo steps/s | MuJoCo env-steps/s | ours env-steps/s (side by side) | ours / MuJoCo (wall) | ours / MuJoCo (per CPU-s) |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in mj:
        lines.append(f"| {r['n_env']} | {r['timestep']:g} | {r['n_sub']} | {r['mj_steps_per_s']:,.0f} | {r['env_steps_per_s']:,.0f} | {r['ours_env_steps_per_s']:,.0f} | {r['ratio']:.1f}x | {r['ratio_cpu']:.1f}x |")
    lines += ["", "## Summary", ""] + [f"- {line}" for line in summary]
    lines += ["", "## How to read this", "", NOTES]
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    sys.exit(main())
