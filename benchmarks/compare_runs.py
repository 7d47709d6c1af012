"""Training curves of several runs side by side, against env-steps: a figure, a Markdown
table of each run at chosen env-steps, and (optionally) a slim copy of each run's metrics.

Runs of different batch sizes log at different env-step intervals (one row per PPO
iteration), so every figure and table value is the mean over the rows whose env-steps lie
in a window of ``--window`` env-steps ending at that point, not a fixed number of rows.

    .venv/bin/python benchmarks/compare_runs.py shipped=results/policy/metrics.csv \\
        A=/work/exp/A/metrics.csv --out results/trials/2026-12-17b/curves \\
        --save-csv results/trials/2026-12-17b

A label may also name a slim CSV written by ``--save-csv`` (same columns).
"""

from __future__ import annotations

import argparse
import csv
import os
import sys

import numpy as np

COLUMNS = ("env_steps", "wall_s", "episode/return", "episode/length", "episode/traversals",
           "episode/inverted_traversals", "episode/crash", "episode/truncated", "loss/entropy",
           "loss/learning_rate")
PANELS = (("episode/return", "episode return"), ("episode/traversals", "traversals per episode"),
          ("episode/inverted_traversals", "inverted traversals per episode"),
          ("episode/crash", "share of episodes ending in a crash"))


def load(path: str) -> dict[str, np.ndarray]:
    """The columns of ``COLUMNS`` a metrics.csv has, as float arrays (missing: absent)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise SystemExit(f"{path}: no rows")
    out = {}
    for k in COLUMNS:
        if k in rows[0]:
            out[k] = np.array([float(r[k]) if r[k] not in ("", None) else np.nan for r in rows])
    if "env_steps" not in out:
        raise SystemExit(f"{path}: no env_steps column")
    return out


def window_mean(run: dict[str, np.ndarray], key: str, step: float, window: float) -> float:
    """Mean of ``key`` over the rows with env-steps in ``(last - window, last]``, ``last`` the
    last logged step at or before ``step``; NaN past the run's end or without the column."""
    s = run["env_steps"]
    if key not in run or step > s[-1] * 1.02 or step < s[0]:
        return float("nan")
    last = s[s <= step][-1]
    sel = (s > last - window) & (s <= last)
    return float(np.nanmean(run[key][sel]))


def smooth(run: dict[str, np.ndarray], key: str, window: float) -> tuple[np.ndarray, np.ndarray]:
    s = run["env_steps"]
    grid = np.linspace(s[0], s[-1], 200)
    return grid, np.array([window_mean(run, key, g, window) for g in grid])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("runs", nargs="+", metavar="LABEL=METRICS_CSV")
    ap.add_argument("--out", required=True, help="output prefix: writes PREFIX.png and PREFIX.md")
    ap.add_argument("--steps", default="1e7,2e7,3e7,4.5e7,6e7,9e7,1.2e8",
                    help="comma-separated env-steps of the table")
    ap.add_argument("--window", type=float, default=2.5e6, help="env-steps averaged per value")
    ap.add_argument("--reach", default="", help="comma-separated returns: the first env-steps at which "
                    "each run's windowed return reaches each")
    ap.add_argument("--save-csv", metavar="DIR", help="also write each run's COLUMNS to DIR/LABEL.csv")
    args = ap.parse_args(argv)
    runs = {}
    for spec in args.runs:
        label, sep, path = spec.partition("=")
        if not sep or not label or not os.path.exists(path):
            raise SystemExit(f"expected LABEL=PATH to an existing metrics.csv, got {spec!r}")
        runs[label] = load(path)
    steps = [float(x) for x in args.steps.split(",")]

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(PANELS), figsize=(4.4 * len(PANELS), 3.5))
    for ax, (key, title) in zip(axes, PANELS):
        for label, run in runs.items():
            if key in run:
                ax.plot(*smooth(run, key, args.window), label=label)
        ax.set_xlabel("env-steps")
        ax.set_ylabel(title)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"means over windows of {args.window:.3g} env-steps", fontsize=9)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    fig.savefig(args.out + ".png", dpi=120, bbox_inches="tight")

    lines = [f"Command: `.venv/bin/python benchmarks/compare_runs.py {' '.join(sys.argv[1:] if argv is None else argv)}`",
             "", f"Each cell: return / traversals / inverted traversals per episode / crash share, "
             f"the mean over the {args.window:.3g} env-steps up to that point (training metrics, "
             "with the run's own resets; not an evaluation).", "",
             "| env-steps | " + " | ".join(runs) + " |", "|---:|" + "---|" * len(runs)]
    for step in steps:
        cells = []
        for run in runs.values():
            vals = [window_mean(run, k, step, args.window) for k, _ in PANELS]
            cells.append("-" if np.isnan(vals[0]) else " / ".join(f"{v:.2f}" for v in vals))
        lines.append(f"| {step:.2g} | " + " | ".join(cells) + " |")
    targets = [float(x) for x in args.reach.split(",") if x]
    if targets:
        lines += ["", "First env-steps at which the windowed return reaches a value (- : never):", "",
                  "| return | " + " | ".join(runs) + " |", "|---:|" + "---:|" * len(runs)]
    for target in targets:
        cells = []
        for run in runs.values():
            hit = [x for x in run["env_steps"] if window_mean(run, "episode/return", x, args.window) >= target]
            cells.append(f"{hit[0]:.3g}" if hit else "-")
        lines.append(f"| {target:g} | " + " | ".join(cells) + " |")
    with open(args.out + ".md", "w") as f:
        f.write("\n".join(lines) + "\n")
    print("\n".join(lines))
    print(f"wrote {args.out}.png, {args.out}.md")

    if args.save_csv:
        os.makedirs(args.save_csv, exist_ok=True)
        for label, run in runs.items():
            cols = [k for k in COLUMNS if k in run]
            path = os.path.join(args.save_csv, f"{label}.csv")
            if os.path.abspath(path) in {os.path.abspath(p.partition("=")[2]) for p in args.runs}:
                continue  # already a slim copy
            with open(path, "w", newline="") as f:
                w = csv.writer(f)
                w.writerow(cols)
                for i in range(len(run["env_steps"])):
                    w.writerow([f"{run[k][i]:.6g}" for k in cols])
            print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
