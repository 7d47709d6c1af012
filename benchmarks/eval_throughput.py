"""Batched evaluation throughput: random 10-waypoint tracks flown per second (vmapped).

    .venv/bin/python benchmarks/eval_throughput.py POLICY [--sizes 1 50 200 800]

For each batch size the tracks are flown twice with ``evaluate.evaluate_tracks``; the first
call includes the compile, the second is timed as the throughput (tracks/s and env-steps/s).
"""

from __future__ import annotations

import argparse
import os
import time

import jax

from aster_jax import evaluate, report


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("policy", help="run directory, its policy/ folder or a checkpoint")
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 50, 200, 800])
    args = ap.parse_args()
    try:
        saved = report.load_policy(args.policy)  # the policy and its run's env config
    except evaluate.EvalError as e:
        ap.error(str(e))
    policy, env_config = saved.policy, saved.env_config
    print(f"machine: {os.cpu_count()} CPUs, backend {jax.default_backend()}; load {os.getloadavg()[0]:.1f}")
    print("| tracks | first call (compile + run) [s] | run [s] | tracks/s | env-steps/s |")
    print("|---:|---:|---:|---:|---:|")
    for n in args.sizes:
        tracks = evaluate.random_tracks(n, 10, env_config, seed=0)
        cfg = evaluate.eval_env_config(env_config, tracks=tracks)
        t0 = time.perf_counter()
        evaluate.evaluate_tracks(policy, tracks, cfg)
        first = time.perf_counter() - t0
        res = evaluate.evaluate_tracks(policy, tracks, cfg)
        steps = sum(max(m["flight_time_s"], 0.0) for m in res.metrics) / cfg.dt
        print(f"| {n} | {first:.1f} | {res.wall_s:.2f} | {n / res.wall_s:,.1f} | {steps / res.wall_s:,.0f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
