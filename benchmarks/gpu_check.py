"""Training throughput of aster_jax.ppo at several batch sizes on the default JAX device (a GPU
where there is one): env-steps/s (compile excluded), cold compile time, peak device memory.

    python benchmarks/gpu_check.py --num-envs 2048 8192 32768 --out OUT/throughput.json
    python benchmarks/gpu_check.py --num-envs 64 128 --unroll 8 --calls 1     # tiny, on a CPU

Each size runs in its own subprocess with the persistent compilation cache off, so that the
compile time is a cold one and peak memory is that size's alone. The PPO settings other than
``num_envs`` are the ``default-gpu`` preset's (unroll 32, 16 minibatches, 4 epochs) unless
given. Peak memory: ``device.memory_stats()["peak_bytes_in_use"]`` (GPU), else the process's
max RSS (CPU).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path


def child(num_envs: int, unroll: int, minibatches: int, epochs: int, iters: int, calls: int) -> dict:
    import jax

    from aster_jax import config as C
    from aster_jax import ppo
    from aster_jax.env import AsterEnv

    cfg = C.apply_overrides(C.TrainConfig(), [
        f"ppo.num_envs={num_envs}", f"ppo.unroll_length={unroll}", f"ppo.num_minibatches={minibatches}",
        f"ppo.num_epochs={epochs}", "ppo.gamma=0.995"])
    env = AsterEnv(cfg.env)
    trainer = ppo.Trainer(cfg.ppo, env, mesh=ppo.data_mesh())
    key = jax.random.PRNGKey(0)
    t0 = time.perf_counter()
    state = trainer.init_sharded(key)
    jax.block_until_ready(state)
    init_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    abstract = jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=x.sharding), state)
    fn = trainer.compiled_run(iters).lower(abstract).compile()
    compile_s = time.perf_counter() - t0
    state, m = fn(state)  # warm-up call (first-call allocations)
    jax.block_until_ready(m)
    t0 = time.perf_counter()
    for _ in range(calls):
        state, m = fn(state)
    jax.block_until_ready(m)
    run_s = time.perf_counter() - t0
    steps = calls * iters * trainer.config.steps_per_iteration
    dev = jax.devices()[0]
    stats = dev.memory_stats() if hasattr(dev, "memory_stats") else None
    peak = (stats or {}).get("peak_bytes_in_use")
    return {"num_envs": num_envs, "unroll": unroll, "minibatches": minibatches, "epochs": epochs,
            "device": f"{dev.platform}: {dev.device_kind}", "devices": jax.device_count(),
            "init_s (env reset compile + run)": round(init_s, 1), "compile_s (cold)": round(compile_s, 1),
            "env_steps_per_s": round(steps / run_s), "timed_env_steps": steps,
            "peak_device_bytes": peak,
            "peak_rss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--num-envs", type=int, nargs="+", default=[2048, 8192, 32768])
    ap.add_argument("--unroll", type=int, default=32)
    ap.add_argument("--minibatches", type=int, default=16)
    ap.add_argument("--epochs", type=int, default=4)
    ap.add_argument("--iters-per-call", type=int, default=5)
    ap.add_argument("--calls", type=int, default=3)
    ap.add_argument("--out", default=None, help="write the rows as JSON here")
    ap.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child is not None:
        print(json.dumps(child(a.child, a.unroll, a.minibatches, a.epochs, a.iters_per_call, a.calls)))
        return 0
    rows = []
    for n in a.num_envs:
        env = dict(os.environ, JAX_ENABLE_COMPILATION_CACHE="false")
        cmd = [sys.executable, __file__, "--child", str(n), "--unroll", str(a.unroll), "--minibatches",
               str(a.minibatches), "--epochs", str(a.epochs), "--iters-per-call", str(a.iters_per_call),
               "--calls", str(a.calls)]
        proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
        if proc.returncode != 0:
            row = {"num_envs": n, "error": proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else "failed"}
        else:
            row = json.loads(proc.stdout.strip().splitlines()[-1])
        rows.append(row)
        print(json.dumps(row), flush=True)
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps({"machine": platform.node(), "rows": rows}, indent=1) + "\n")
    return 0 if all("error" not in r for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
