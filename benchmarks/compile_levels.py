"""Compile time against run time of one env program at XLA's backend optimisation levels.

The program: the default env's vmapped reset and a scanned 200-step rollout with random
actions (256 envs, HDSS resets inside). Each level runs in its own subprocess (XLA reads
XLA_FLAGS once, when the backend starts), with the persistent compilation cache off, and
the levels alternate over the repeats so that the machine's load hits them alike.

    .venv/bin/python benchmarks/compile_levels.py [--levels default 1 0] [--repeats 2]

("default" sets no XLA_FLAGS at all.)

Prints a Markdown table: trace + lower, compile, and the second call's run time.
"""

import argparse
import json
import os
import subprocess
import sys

_CHILD = r"""
import json, time, jax
from aster_jax.config import EnvConfig
from aster_jax.env import AsterEnv
env = AsterEnv(EnvConfig())
N, T = 256, 200
def run(key):
    s = jax.vmap(env.reset)(jax.random.split(key, N))
    def body(s, k):
        a = jax.random.uniform(k, (N, 4), minval=-1.0, maxval=1.0)
        s = jax.vmap(env.step)(s, a)
        return s, s.reward.sum()
    return jax.lax.scan(body, s, jax.random.split(key, T))[1]
t0 = time.perf_counter(); lowered = jax.jit(run).lower(jax.random.PRNGKey(0))
t1 = time.perf_counter(); compiled = lowered.compile(); t2 = time.perf_counter()
compiled(jax.random.PRNGKey(1)).block_until_ready()
t3 = time.perf_counter(); compiled(jax.random.PRNGKey(2)).block_until_ready(); t4 = time.perf_counter()
print("RESULT" + json.dumps({"lower_s": t1 - t0, "compile_s": t2 - t1, "run_s": t4 - t3, "steps": N * T}))
"""


def measure(level: str) -> dict:
    env = dict(os.environ, JAX_PLATFORMS="cpu", JAX_ENABLE_COMPILATION_CACHE="false")
    env.pop("XLA_FLAGS", None)
    if level != "default":
        env["XLA_FLAGS"] = f"--xla_backend_optimization_level={int(level)}"
    proc = subprocess.run([sys.executable, "-c", _CHILD], env=env, capture_output=True, text=True, timeout=900)
    if proc.returncode != 0:
        raise SystemExit(proc.stderr[-3000:])
    return json.loads(proc.stdout.split("RESULT", 1)[1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--levels", nargs="+", default=["default", "1", "0"])
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    rows = {lv: [] for lv in args.levels}
    for r in range(args.repeats):
        for lv in args.levels:
            rows[lv].append(measure(lv))
            m = rows[lv][-1]
            print(f"repeat {r} level {lv}: lower {m['lower_s']:.1f} s, compile {m['compile_s']:.1f} s, "
                  f"run {m['run_s']:.2f} s", file=sys.stderr, flush=True)
    print("| XLA backend level | trace + lower (s) | compile (s) | run, 51,200 env-steps (s) | env-steps/s |")
    print("|---:|---:|---:|---:|---:|")
    for lv, ms in rows.items():
        mean = {k: sum(m[k] for m in ms) / len(ms) for k in ("lower_s", "compile_s", "run_s")}
        print(f"| {lv} | {mean['lower_s']:.1f} | {mean['compile_s']:.1f} | "
              f"{mean['run_s']:.2f} | {ms[0]['steps'] / mean['run_s']:,.0f} |")


if __name__ == "__main__":
    main()
