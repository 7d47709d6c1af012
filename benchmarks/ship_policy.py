"""Copy a finished training run's policy into the repository with its curves and provenance.

    .venv/bin/python benchmarks/ship_policy.py RUN_DIR [--out results/policy] [--log RUN.log ...]
        [--earlier STAGE_RUN_DIR ...]

Writes ``OUT/policy/`` (the policy as ``aster-jax train`` saved it: ``network.json``,
``versions.json``, orbax ``params``), ``OUT/config.json`` (the resolved training config),
``OUT/metrics.csv`` (every 10th iteration of the run's metrics), ``OUT/training_curves.png``
and ``OUT/TRAINING.md`` (command, seed, env-steps, wall time, final metrics).
An existing ``TRAINING.md`` keeps its history: only the block between the
``<!-- ship_policy: begin -->`` and ``<!-- ship_policy: end -->`` markers is replaced; a file
without the markers gets the new block on top and its old text, unchanged, below
(``merge_training_md``).
``--earlier`` names earlier PPO stages whose weights RUN_DIR started from
(``init_policy``): the curves then show them first, RUN_DIR's env-steps offset by theirs,
with a dashed line where each stage ends (``metrics.csv`` stays RUN_DIR's own).
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import shlex
import shutil
import sys
from pathlib import Path

import numpy as np

BEGIN, END = "<!-- ship_policy: begin -->", "<!-- ship_policy: end -->"

CURVES = (("episode/return", "episode return"), ("episode/length", "episode length [steps]"),
          ("episode/traversals", "traversals per episode"), ("episode/crash", "crash fraction of episodes"))


def merge_training_md(old: str | None, block: str) -> str:
    """``TRAINING.md`` with the generated ``block`` in place of the previous one.

    ``old`` is the current file's text (None: no file). The block is wrapped in the
    ``BEGIN``/``END`` markers; an old file with exactly one pair of markers has the text
    between them replaced, one without markers is kept whole below the new block, and one
    with broken markers (one of them missing, repeated or out of order) is refused."""
    wrapped = f"{BEGIN}\n{block.rstrip()}\n{END}\n"
    if old is None or not old.strip():
        return wrapped
    nb, ne = old.count(BEGIN), old.count(END)
    if nb == ne == 0:
        return wrapped + "\n" + old
    if nb != 1 or ne != 1 or old.index(BEGIN) > old.index(END):
        raise ValueError(f"TRAINING.md's ship_policy markers are broken ({nb} begin, {ne} end, or out of "
                         "order); mend them by hand before shipping")
    head, rest = old.split(BEGIN, 1)
    tail = rest.split(END, 1)[1].lstrip("\n")
    return head + wrapped + ("\n" + tail if tail else "")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", type=Path)
    ap.add_argument("--out", type=Path, default=Path("results/policy"))
    ap.add_argument("--log", type=Path, nargs="*", default=[], help="training logs (for compile/train time)")
    ap.add_argument("--command", default="", help="the training command(s), for TRAINING.md")
    ap.add_argument("--earlier", type=Path, nargs="*", default=[],
                    help="earlier PPO stages (run directories), in order, plotted before RUN")
    args = ap.parse_args()

    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    shutil.rmtree(out / "policy", ignore_errors=True)
    shutil.copytree(args.run / "policy", out / "policy")
    shutil.copy(args.run / "config.json", out / "config.json")
    rows = list(csv.DictReader(open(args.run / "metrics.csv")))
    keep = rows[::10] + ([rows[-1]] if (len(rows) - 1) % 10 else [])
    with open(out / "metrics.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(keep)

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    stages, offset = [], 0.0
    for run in args.earlier:
        earlier = list(csv.DictReader(open(run / "metrics.csv")))
        stages.append((offset, earlier))
        offset += float(earlier[-1]["env_steps"])
    stages.append((offset, rows))
    plot_rows = [r for _, rs in stages for r in rs]
    steps = np.concatenate([off + np.array([float(r["env_steps"]) for r in rs]) for off, rs in stages])
    fig, axes = plt.subplots(1, len(CURVES), figsize=(4.4 * len(CURVES), 3.4))
    for ax, (key, label) in zip(axes, CURVES):
        y = np.array([float(r[key]) if r.get(key) not in (None, "", "nan") else np.nan for r in plot_rows])
        k = max(len(y) // 100, 1)  # moving average over ~1 % of the run, within each stage
        ax.plot(steps, y, color="0.8", lw=0.6)
        start = 0
        for _, rs in stages:
            seg = slice(start, start + len(rs))
            start += len(rs)
            if len(rs) >= k:
                smooth = np.convolve(np.nan_to_num(y[seg]), np.ones(k) / k, mode="valid")
                ax.plot(steps[seg][k - 1:], smooth, color="C0")
        for off, _ in stages[1:]:
            ax.axvline(off, color="0.4", ls="--", lw=0.8)
        ax.set(xlabel="env steps", title=label)
    names = [r.name for r in args.earlier] + [args.run.name]
    fig.suptitle("training curves: " + " -> ".join(names) + (" (dashed: next stage)" if args.earlier else ""))
    fig.tight_layout()
    fig.savefig(out / "training_curves.png", dpi=110)
    plt.close(fig)

    times = {}
    for log in args.log:
        for m in re.finditer(r"compile_s: ([\d.]+)\s+train_s: ([\d.]+)", log.read_text(errors="ignore")):
            times.setdefault("compile_s", []).append(float(m.group(1)))
            times.setdefault("train_s", []).append(float(m.group(2)))
    cfg = json.loads((args.run / "config.json").read_text())
    last = rows[-50:]
    lines = [
        "# Shipped policy",
        "",
        f"Training command(s): `{args.command}`" if args.command else "",
        "Shipped with: `.venv/bin/python " + " ".join(shlex.quote(a) for a in sys.argv) + "`",
        "",
        f"- seed {cfg.get('seed')}, {cfg['ppo']['num_envs']} envs x {cfg['ppo']['unroll_length']} steps, "
        f"{cfg['ppo']['num_minibatches']} minibatches, {cfg['ppo']['num_epochs']} epochs, "
        f"lr {cfg['ppo']['learning_rate']}"
        + (f" (adaptive, desired_kl {cfg['ppo']['desired_kl']})" if cfg['ppo'].get('desired_kl', 0) else ""),
        f"- env-steps: {int(float(rows[-1]['env_steps'])):,} in {len(rows)} iterations",
    ]
    if times:
        lines.append(f"- wall time: compile {sum(times['compile_s']):.0f} s + training {sum(times['train_s']):.0f} s "
                     f"= {(sum(times['compile_s']) + sum(times['train_s'])) / 60:.1f} min "
                     f"({len(times['train_s'])} invocation(s); 2-core CPU)")
    lines += ["", "Mean of the last 50 iterations:", "", "| metric | value |", "|---|---|"]
    for key in ("episode/return", "episode/length", "episode/traversals", "episode/inverted_traversals",
                "episode/crash", "episode/success"):
        lines.append(f"| {key} | {np.mean([float(r[key]) for r in last]):.3f} |")
    lines += ["", "![training curves](training_curves.png)", ""]
    md = out / "TRAINING.md"
    block = "\n".join(x for x in lines if x is not None) + "\n"
    md.write_text(merge_training_md(md.read_text() if md.exists() else None, block))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
