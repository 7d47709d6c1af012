"""Build the bank of trajectory-optimised upright -> inverted transitions (aster_jax.transitions).

    .venv/bin/python benchmarks/build_transition_bank.py --batches 3 --batch 128 \\
        --out results/transitions/bank.npz

Writes the bank (.npz, for ``--set env.transition_bank=... --set env.p_transition=...``) and
``<out>.json`` with the command, the counts, the time and the distribution of the traversal
step, and prints progress per batch. The bank so far is kept in ``<out>.partial.npz`` (+
``.json``) after every batch; rerunning the same command after an interruption resumes from
it (and removes it when done).

Inverted first gates from an evaluation track's hover start (``ProblemConfig(start="hover")``,
the multi-start optimiser of benchmarks/first_gate_feasibility.py), merged with the bank
above into one file::

    .venv/bin/python benchmarks/build_transition_bank.py --start hover --multi-start \
        --n-steps 180 --t-gate 45 60 75 90 --iterations 1000 --batches 4 --batch 32 \
        --out results/transitions/bank_hover.npz --merge-with results/transitions/bank.npz
"""

from __future__ import annotations

import argparse
import json
import platform
import shlex
import sys
from pathlib import Path

import jax
import numpy as np

from aster_jax import so3, transitions
from aster_jax.train import enable_compilation_cache


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--batches", type=int, default=3)
    p.add_argument("--batch", type=int, default=128)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--iterations", type=int, default=transitions.ProblemConfig.iterations)
    p.add_argument("--start", choices=("gate", "hover"), default="gate",
                   help="problems at an upright gate (default) or from an evaluation track's hover start")
    p.add_argument("--multi-start", action="store_true", help="also try two body-rate pushes as initial actions")
    p.add_argument("--n-steps", type=int, default=transitions.ProblemConfig.n_steps)
    p.add_argument("--t-gate", type=int, nargs="+", default=list(transitions.ProblemConfig.t_gate))
    p.add_argument("--out", default="results/transitions/bank.npz")
    p.add_argument("--merge-with", help="also write <out>_merged.npz: this bank followed by the new one")
    args = p.parse_args(argv)
    enable_compilation_cache()
    cfg = transitions.ProblemConfig(iterations=args.iterations, start=args.start, multi_start=args.multi_start,
                                    n_steps=args.n_steps, t_gate=tuple(args.t_gate))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    partial = out.with_name(out.stem + ".partial.npz")  # saved per batch; a rerun resumes from it
    bank, stats = transitions.build_bank(jax.random.PRNGKey(args.seed), args.batches, args.batch, cfg=cfg,
                                         checkpoint=partial)
    if stats["resumed_batches"]:
        print(f"resumed after {stats['resumed_batches']} batches from {partial}", flush=True)
    transitions.save_bank(out, bank)
    partial.unlink(missing_ok=True)
    partial.with_suffix(".json").unlink(missing_ok=True)
    command = " ".join(shlex.quote(a) for a in [sys.executable.split("/")[-1], *sys.argv])
    summary = summarize(bank, stats, cfg, command)
    if args.merge_with:
        merged = transitions.merge_banks(transitions.load_bank(args.merge_with), bank)
        path = out.with_name(out.stem + "_merged.npz")
        transitions.save_bank(path, merged)
        summary["merged"] = {"path": str(path), "with": args.merge_with, "transitions": merged.size}
    out.with_suffix(".json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2))


def summarize(bank, stats: dict, cfg, command: str) -> dict:
    t_pass = np.asarray(bank.t_pass)
    R0 = np.asarray(jax.vmap(so3.quat_to_rot)(bank.states.quat[:, 0]))
    v0 = np.linalg.norm(np.asarray(bank.states.v_q[:, 0]), axis=1)
    pct = lambda x: [round(float(v), 2) for v in np.percentile(x, [10, 50, 90])]  # noqa: E731
    return {
        "command": command,
        "machine": f"{platform.machine()}, jax {jax.__version__} on {jax.default_backend()}",
        "problems": stats["problems"], "banked": stats["banked"],
        "banked_fraction": round(stats["banked"] / stats["problems"], 3), "seconds": round(stats["seconds"], 1),
        "t_pass_s_p10_p50_p90": pct((t_pass + 1) * 0.01),
        "start_speed_mps_p10_p50_p90": pct(v0),
        "start_tilt_deg_max": round(float(np.degrees(np.arccos(np.clip(R0[:, 2, 2], -1, 1))).max()), 2),
        "gate_height_m_p10_p50_p90": pct(np.asarray(bank.gate_pos)[:, 2]),
        "config": dict(vars(cfg)),
    }


if __name__ == "__main__":
    main()
