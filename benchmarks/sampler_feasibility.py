"""How many of the training sampler's inverted-after-upright gates can be flown at all?

    .venv/bin/python benchmarks/sampler_feasibility.py --problems 256 \\
        --out results/transitions/sampler_feasibility

The problems are those of ``aster_jax.transitions.build_bank`` (same seed, same keys: an
upright gate from the sampler, the inverted gate after it, the system at the upright gate
moving 1-4 m/s along its x_T). Each is attacked in two stages and counted as feasible when a
replay passes the env's own traversal test and stays in the workspace 0.5 s after the gate
(``transitions.check``):

1. the bank's optimiser: hover start, target steps 45 / 60 / 75, 600 Adam iterations;
2. for the problems stage 1 misses, a multi-start: three initial action sequences (hover; a
   0.25 s body-rate push that tips the thrust axis toward the inverted gate; one that tips it
   away, the start of a loop), target steps 45 / 60 / 75 / 90 (1.8 s horizon), 1000
   iterations each.

The optimiser is local, so the shares are lower bounds on what is feasible. Writes
``<out>.json`` and ``<out>.md`` (the shares binned by the inverted gate's height and by its
height above the upright gate, stage 1 and stage 1 + 2) and prints progress.
"""

from __future__ import annotations

import argparse
import json
import platform
import shlex
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from aster_jax import transitions as T, tracks as tr
from aster_jax.dynamics import DynamicsParams
from aster_jax.env import EnvConfig
from aster_jax.train import enable_compilation_cache

STAGE2 = dict(n_steps=180, t_gate=(45, 60, 75, 90), iterations=1000)


def problems(seed: int, n: int, batch: int, params, sp, cfg):
    """The first ``n`` problems ``build_bank(PRNGKey(seed), ..., batch)`` would draw."""
    key = jax.random.PRNGKey(seed)
    out = []
    for b in range(-(-n // batch)):
        keys = jax.random.split(jax.random.fold_in(key, b), batch)
        out.append(jax.vmap(lambda k: T.sample_problem(k, params, sp, cfg))(keys))
    return jax.tree_util.tree_map(lambda *xs: jnp.concatenate(xs)[:n], *out)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--problems", type=int, default=256)
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--chunk", type=int, default=16, help="problems per compiled stage-2 call")
    p.add_argument("--out", default="results/transitions/sampler_feasibility")
    args = p.parse_args(argv)
    enable_compilation_cache()
    params = DynamicsParams.nominal()
    sp = tr.SamplerParams.from_config(EnvConfig())
    cfg1 = T.ProblemConfig()
    cfg2 = T.ProblemConfig(**STAGE2)
    pbs = problems(args.seed, args.problems, args.batch, params, sp, cfg1)
    t0 = time.perf_counter()

    def attempt(cfg, pb, t, u0):
        p_ = pb.replace(t_gate=t)
        u, _ = T.solve(params, p_, cfg, u0)
        return T.check(params, p_, u, cfg)[0]

    @jax.jit
    def stage1(pb):
        return jnp.any(jax.vmap(lambda t: attempt(cfg1, pb, t, None))(jnp.asarray(cfg1.t_gate, jnp.float32)))

    @jax.jit
    def stage2(pb):
        inits = T.initial_actions(pb, cfg2.n_steps)
        ts = jnp.asarray(cfg2.t_gate, jnp.float32)
        ok = jax.vmap(lambda u0: jax.vmap(lambda t: attempt(cfg2, pb, t, u0))(ts))(inits)  # (3, n_t)
        return jnp.any(ok), jnp.any(ok, axis=1)

    n = args.problems
    ok1 = np.zeros(n, bool)
    for a in range(0, n, args.chunk):
        sl = slice(a, min(n, a + args.chunk))
        ok1[sl] = np.asarray(jax.vmap(stage1)(jax.tree_util.tree_map(lambda x: x[sl], pbs)))
        print(f"stage 1: {min(n, a + args.chunk)}/{n}, feasible {ok1[:sl.stop].sum()} "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)
    t1 = time.perf_counter() - t0
    miss = np.flatnonzero(~ok1)
    ok2 = np.zeros(n, bool)
    by_init = np.zeros((n, 3), bool)
    for a in range(0, len(miss), args.chunk):
        idx = miss[a:a + args.chunk]
        got, per = jax.vmap(stage2)(jax.tree_util.tree_map(lambda x: x[idx], pbs))
        ok2[idx], by_init[idx] = np.asarray(got), np.asarray(per)
        print(f"stage 2: {min(len(miss), a + args.chunk)}/{len(miss)}, newly feasible {ok2.sum()} "
              f"({time.perf_counter() - t0:.0f} s)", flush=True)
    seconds = time.perf_counter() - t0
    gp, pp = np.asarray(pbs.gate_pos), np.asarray(pbs.prev_pos)
    both = ok1 | ok2

    def bins(x, edges, label):
        rows = []
        for lo, hi in zip(edges[:-1], edges[1:]):
            m = (x >= lo) & (x < hi)
            rows.append({"bin": f"{label} in [{lo:g}, {hi:g})", "problems": int(m.sum()),
                         "stage1": int(ok1[m].sum()), "stage1+2": int(both[m].sum())})
        return rows

    table = (bins(gp[:, 2], [0.5, 1.0, 1.5, 2.0, 2.5, 3.01], "inverted gate height (m)")
             + bins(gp[:, 2] - pp[:, 2], [-2.6, -1.0, -0.5, 0.0, 0.5, 1.0, 2.6], "height above the upright gate (m)"))
    summary = {
        "command": " ".join(shlex.quote(a) for a in [sys.executable.split("/")[-1], *sys.argv]),
        "machine": f"{platform.machine()}, jax {jax.__version__} on {jax.default_backend()}",
        "problems": n, "feasible_stage1": int(ok1.sum()), "feasible_stage1_or_2": int(both.sum()),
        "stage2_by_init": {"hover": int(by_init[:, 0].sum()), "toward": int(by_init[:, 1].sum()),
                           "away": int(by_init[:, 2].sum())},
        "seconds_stage1": round(t1, 1), "seconds": round(seconds, 1),
        "stage1": dict(vars(cfg1)), "stage2": dict(vars(cfg2)), "bins": table,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(summary, indent=2))
    lines = [f"# Feasibility of the sampler's inverted-after-upright gates ({n} problems, seed {args.seed})", "",
             f"`{summary['command']}` ({summary['machine']}, {seconds:.0f} s)", "",
             f"Feasible (a replay passes the env's traversal test and stays in the workspace 0.5 s): "
             f"stage 1 {ok1.sum()}/{n} ({ok1.mean():.0%}), stage 1 + 2 {both.sum()}/{n} ({both.mean():.0%}). "
             f"Stage 2 (multi-start) found {ok2.sum()} more: hover start {by_init[:, 0].sum()}, "
             f"tipped toward the gate {by_init[:, 1].sum()}, away from it {by_init[:, 2].sum()}. "
             "Lower bounds: the optimiser is local.", "",
             "| bin | problems | stage 1 | stage 1 + 2 |", "|---|---:|---:|---:|"]
    for r in table:
        share = f" ({r['stage1+2'] / r['problems']:.0%})" if r["problems"] else ""
        lines.append(f"| {r['bin']} | {r['problems']} | {r['stage1']} | {r['stage1+2']}{share} |")
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
