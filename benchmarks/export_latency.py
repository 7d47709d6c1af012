"""Inference latency of ONE observation for the exported policy (the control loop runs at
100 Hz: a 10 ms budget per step), from Python and from C++ (LibTorch).

Rows, each timed call by call (``time.perf_counter_ns`` / ``std::chrono::steady_clock``) after
a warm-up, on one thread (``torch.set_num_threads(1)``, ``at::set_num_threads(1)``):
* torch eager ``TorchPolicy.forward`` on a ready (37,) float32 tensor (38 for a policy with
  ``env.obs.height``), under ``inference_mode``;
* the TorchScript file (``torch.jit.load``) from Python, the same way;
* the TorchScript file from numpy to numpy (``from_numpy`` + forward + ``.numpy()``);
* the jitted JAX policy (``rundir.Policy``, one observation, ``block_until_ready``) for reference;
* C++: ``deploy/aster_policy_check`` (built by ``deploy/build_and_check.sh``, build time listed).

Usage (from the repository root)::

    .venv/bin/python benchmarks/export_latency.py                 # demo policy, writes results_export.md
    .venv/bin/python benchmarks/export_latency.py --policy RUN    # a trained run instead
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from aster_jax import export, rundir  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _stats(ns: list[int]) -> dict:
    us = np.asarray(ns, np.float64) / 1e3
    return {"runs": len(us), "median": float(np.median(us)), "p99": float(np.percentile(us, 99)),
            "max": float(us.max()), "mean": float(us.mean())}


def _time(fn, runs: int, warmup: int = 200) -> dict:
    for _ in range(warmup):
        fn()
    ns = []
    for _ in range(runs):
        t0 = time.perf_counter_ns()
        fn()
        ns.append(time.perf_counter_ns() - t0)
    return _stats(ns)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default=None, help="run directory / policy folder (default: export.demo_policy())")
    ap.add_argument("--runs", type=int, default=5000, help="timed calls per row (default 5000)")
    ap.add_argument("--skip-cpp", action="store_true", help="no C++ row")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results_export.md"))
    args = ap.parse_args()
    uptime_before = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()
    torch.set_num_threads(1)

    work = Path(tempfile.mkdtemp(prefix="aster_export_bench_"))
    policy_path = args.policy
    if policy_path is None:
        policy_path = work / "demo_run"
        rundir.save_policy(policy_path / "policy", *export.demo_policy())
    out = work / "export"
    t0 = time.perf_counter()
    result = export.export_policy(policy_path, out)
    export_s = time.perf_counter() - t0

    # The module's inputs (physical units) and the env's scaled observations, per the sidecar.
    n_obs = result.sidecar["observation"]["size"]
    obs_in = np.fromfile(out / "check_observations.f32", "<f4").reshape(-1, n_obs)[:1].copy()
    env_obs = obs_in / np.asarray(result.sidecar["observation"]["env_to_input"], np.float32)
    x = torch.from_numpy(obs_in[0].copy())
    eager = export.load_exported(out)
    scripted = export.load_exported(out, scripted=True)
    policy = export.load_checkpoint(policy_path).policy
    jax_one = np.asarray(env_obs[0], np.float32)
    policy(jax_one).block_until_ready()

    rows = {}
    with torch.inference_mode():
        rows["torch eager forward (Python)"] = _time(lambda: eager(x), args.runs)
        rows["TorchScript forward (Python)"] = _time(lambda: scripted(x), args.runs)
        rows["TorchScript numpy -> numpy (Python)"] = _time(
            lambda: scripted(torch.from_numpy(obs_in[0])).numpy(), args.runs)
    rows["JAX jit policy, reference (Python)"] = _time(lambda: policy(jax_one).block_until_ready(), args.runs)

    cpp = None
    if not args.skip_cpp:
        t0 = time.perf_counter()
        proc = subprocess.run([str(ROOT / "deploy" / "build_and_check.sh"), str(out)], capture_output=True,
                              text=True, env={**os.environ, "PYTHON": sys.executable,
                                              "BUILD_DIR": str(work / "build"), "BENCH": str(args.runs)})
        if proc.returncode != 0:
            print(proc.stderr[-3000:], file=sys.stderr)
            return 1
        cpp = json.loads(proc.stdout.strip().splitlines()[-1])
        cpp["build_and_check_s"] = time.perf_counter() - t0
        cpp["build_line"] = next((ln for ln in proc.stderr.splitlines() if ln.startswith("built ")), "")
        rows["TorchScript forward (C++ LibTorch)"] = cpp["latency_us"]
    uptime_after = subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()

    lines = [
        "# Exported policy: inference latency of one observation (CPU)", "",
        "Command: `.venv/bin/python benchmarks/export_latency.py` (from the repository root)"
        + (f" with `--policy {args.policy}`" if args.policy else ", demo policy: `export.demo_policy()`, "
           "MLP 37-128-128-4, tanh, observation normalisation on") + ".", "",
        f"Machine: `nproc` = {os.cpu_count()}, CPU `{_cpu()}`, shared with other agents; Python "
        f"{platform.python_version()}, torch {torch.__version__}, one thread for every row.",
        f"Load: before `{uptime_before}`; after `{uptime_after}`.", "",
        "The control loop runs at 100 Hz: **10 ms = 10,000 us per step**.", "",
        "| path | runs | median [us] | p99 [us] | max [us] | mean [us] |", "|---|---:|---:|---:|---:|---:|"]
    for name, s in rows.items():
        lines.append(f"| {name} | {s['runs']} | {s['median']:.1f} | {s['p99']:.1f} | {s['max']:.1f} "
                     f"| {s['mean']:.1f} |")
    lines += ["", f"Export (`export_policy`, incl. loading the checkpoint, JAX compile and the 2,000-sample "
              f"parity check): {export_s:.1f} s; parity max |torch - jax| = "
              + ", ".join(f"{k} {v:.2e}" for k, v in result.max_abs_err.items()) + "."]
    if cpp:
        lines += [f"C++: `deploy/build_and_check.sh` (fresh build directory) {cpp['build_line'] or 'built'}; "
                  f"build + check {cpp['build_and_check_s']:.1f} s in all. Its check on the 2,000 recorded "
                  f"observations: max |error| one at a time {cpp['max_abs_err_single']:.2e}, batch "
                  f"{cpp['max_abs_err_batch']:.2e}; wrong-size observation refused: {cpp['wrong_size_refused']}."]
    lines += ["", "Max values are single outliers of a shared machine (other jobs preempting the thread); "
              "median and p99 are the figures to compare with the 10 ms period.", ""]
    Path(args.out).write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


if __name__ == "__main__":
    sys.exit(main())
