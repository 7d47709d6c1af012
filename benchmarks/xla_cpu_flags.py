"""What XLA's CPU backend offers for PPO training: the training chunk's throughput and cold
compile under sets of ``XLA_FLAGS``, each in its own process, taken in turns (round-robin,
``--rounds``) so that the machine's load falls on all of them alike.

    .venv/bin/python benchmarks/xla_cpu_flags.py                        # the default preset's batch
    .venv/bin/python benchmarks/xla_cpu_flags.py --num-envs 4096 --minibatches 4 --epochs 5
    .venv/bin/python benchmarks/xla_cpu_flags.py --num-envs 32 --unroll 8 --calls 1 --rounds 1   # a quick try

Each child builds ``ppo.Trainer`` on the default env with the persistent compilation cache off,
compiles one chunk of ``--iters-per-call`` iterations (the compile time is reported), runs it
once, then times ``--calls`` chunks; it also returns a digest of the parameters after its
chunks, so a flag set that changes the arithmetic shows (the same digest: the same numbers).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

FLAG_SETS = {
    "defaults": "",
    "xnn dot": "--xla_cpu_experimental_xnn_fusion_type=dot",
    "xnn dot+eltwise": "--xla_cpu_experimental_xnn_fusion_type=dot,eltwise",
    "ynn dot": "--xla_cpu_experimental_ynn_fusion_type=dot",
    "onednn dot": "--xla_cpu_use_onednn=true --xla_cpu_experimental_onednn_fusion_type=dot",
    "concurrency scheduler": "--xla_cpu_enable_concurrency_optimized_scheduler=true",
    "eigen single-thread": "--xla_cpu_multi_thread_eigen=false",
}


def child(a) -> dict:
    import dataclasses
    import hashlib

    import jax
    import numpy as np

    from aster_jax import config as C
    from aster_jax import ppo
    from aster_jax.env import AsterEnv

    cfg = C.preset("default")
    pcfg = dataclasses.replace(cfg.ppo, num_envs=a.num_envs, unroll_length=a.unroll, num_minibatches=a.minibatches,
                               num_epochs=a.epochs)
    trainer = ppo.Trainer(pcfg, AsterEnv(cfg.env), mesh=None)
    t0 = time.perf_counter()
    state = jax.block_until_ready(jax.jit(trainer.init)(jax.random.PRNGKey(0)))
    run = jax.jit(lambda s: trainer.run_pure(s, a.iters_per_call)).lower(state).compile()
    compile_s = time.perf_counter() - t0
    state = jax.block_until_ready(run(state)[0])
    sps = []
    for _ in range(a.calls):
        t = time.perf_counter()
        state, m = run(state)
        jax.block_until_ready(m)
        sps.append(a.iters_per_call * pcfg.steps_per_iteration / (time.perf_counter() - t))
    leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(state.params)]
    digest = hashlib.sha256(b"".join(x.tobytes() for x in leaves)).hexdigest()[:12]
    return {"compile_s": compile_s, "sps": sps, "digest": digest}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--num-envs", type=int, default=512)
    ap.add_argument("--unroll", type=int, default=32)
    ap.add_argument("--minibatches", type=int, default=8)
    ap.add_argument("--epochs", type=int, default=2)
    ap.add_argument("--iters-per-call", type=int, default=10)
    ap.add_argument("--calls", type=int, default=3)
    ap.add_argument("--rounds", type=int, default=2, help="turns through the flag sets")
    ap.add_argument("--only", action="append", help="a flag set's name (repeatable; default: all)")
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child:
        print("RESULT " + json.dumps(child(a)), flush=True)
        return 0
    names = a.only or list(FLAG_SETS)
    args = [f"--num-envs={a.num_envs}", f"--unroll={a.unroll}", f"--minibatches={a.minibatches}",
            f"--epochs={a.epochs}", f"--iters-per-call={a.iters_per_call}", f"--calls={a.calls}"]
    results = {n: {"compile_s": [], "sps": [], "digest": set()} for n in names}
    for r in range(a.rounds):
        for name in names:
            env = {**os.environ, "XLA_FLAGS": (os.environ.get("XLA_FLAGS", "") + " " + FLAG_SETS[name]).strip(),
                   "JAX_PLATFORMS": "cpu", "JAX_ENABLE_COMPILATION_CACHE": "false", "TF_CPP_MIN_LOG_LEVEL": "2"}
            proc = subprocess.run([sys.executable, __file__, "--child", *args], env=env, capture_output=True,
                                  text=True)
            line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")), None)
            if line is None:
                print(f"round {r + 1} {name}: failed: {proc.stderr.strip().splitlines()[-1:]}", flush=True)
                continue
            res = json.loads(line[7:])
            results[name]["compile_s"].append(res["compile_s"])
            results[name]["sps"] += res["sps"]
            results[name]["digest"].add(res["digest"])
            print(f"round {r + 1} {name:<24} compile {res['compile_s']:6.1f} s   "
                  f"{max(res['sps']):>10,.0f} env-steps/s (best of {a.calls})   params {res['digest']}", flush=True)
    base = max(results["defaults"]["sps"]) if results.get("defaults", {}).get("sps") else None
    print(f"\n| XLA_FLAGS | env-steps/s (best) | vs defaults | cold compile s (mean) | parameters after training |")
    print("|---|---|---|---|---|")
    ref = next(iter(results.get("defaults", {}).get("digest", [])), None)
    for name in names:
        r = results[name]
        if not r["sps"]:
            print(f"| {name} | failed | | | |")
            continue
        best = max(r["sps"])
        same = ("same as defaults" if ref and r["digest"] == {ref} else
                "differ" if ref else ", ".join(sorted(r["digest"])))
        print(f"| `{FLAG_SETS[name] or '(none)'}` | {best:,.0f} | {best / base:.2f}x | "
              f"{sum(r['compile_s']) / len(r['compile_s']):.1f} | {same} |" if base else
              f"| `{FLAG_SETS[name]}` | {best:,.0f} | - | - | {same} |")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({n: {**r, "digest": sorted(r["digest"])} for n, r in results.items()}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
