"""The screening table and curves of issue 35 from the runs' files (results/screening.md).

    .venv/bin/python experiments/inverted/table.py runs/screen/*-s*      # prints table rows, writes the figure

Per run: the last periodic evaluation (100 validation tracks, seed 2) and, where the run has
``eval/`` (``aster-jax eval RUN --track random --seed 2 --num-tracks 1000 --no-figure --out RUN/eval``),
the 1000-track figures: success, inverted gates passed from flight / reached, waypoints,
mean completion time; and the wall time of the run.
"""

import csv
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def rows(run: Path) -> list[dict]:
    with open(run / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


def evaluated(rs):
    return [r for r in rs if r.get("eval/success") not in (None, "", "nan")]


def summary(run: Path) -> str:
    rs = rows(run)
    ev = evaluated(rs)[-1]
    wall = float(rs[-1]["wall_s"]) / 60
    full = run / "eval" / "metrics.json"
    if full.is_file():
        s = json.loads(full.read_text())["random_summary"]
        inv = s["inverted_from_flight"]
        big = (f"{s['successes']}/{s['tracks']} | {inv['passed']}/{inv['reached']} | {s['mean_waypoints_passed']:.2f} | "
               f"{s['mean_completion_time_s']:.2f}")
    else:
        big = "- | - | - | -"
    return (f"| {run.name} | {int(rs[-1]['env_steps']):.2e} | {float(ev['eval/success']):.2f} | "
            f"{float(ev['eval/inverted_from_flight_passed']):.0f}/{float(ev['eval/inverted_from_flight_reached']):.0f} | "
            f"{float(ev['eval/waypoints']):.2f} | {big} | {wall:.0f} |")


def figure(runs, path: Path) -> None:
    """One colour per arm (the baseline black), seed 0 solid, seed 1 dashed; the legend names arms."""
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
    arms = sorted({run.name.rsplit("-s", 1)[0] for run in runs}, key=lambda a: (a != "baseline", a))
    colours = {a: ("black" if a == "baseline" else plt.cm.tab10(i % 10)) for i, a in enumerate(arms)}
    for run in runs:
        arm, _, seed = run.name.rpartition("-s")
        ev = evaluated(rows(run))
        x = [float(r["env_steps"]) for r in ev]
        kw = dict(color=colours[arm], ls="-" if seed == "0" else "--", lw=1.3,
                  label=arm if seed == "0" else None)
        axes[0].plot(x, [float(r["eval/success"]) for r in ev], **kw)
        axes[1].plot(x, [float(r["eval/waypoints"]) for r in ev], **kw)
        axes[2].plot(x, [float(r["eval/inverted_from_flight_passed"]) for r in ev], **kw)
    for ax, t in zip(axes, ("success (100 validation tracks)", "waypoints passed (of 10)",
                            "inverted gates passed from flight (of ~40-65 reached)")):
        ax.set_title(t, fontsize=10)
        ax.set_xlabel("env-steps")
        ax.grid(alpha=0.3)
    fig.legend(*axes[0].get_legend_handles_labels(), loc="lower center", ncol=len(arms), fontsize=8,
               frameon=False, title="arm (seed 0 solid, seed 1 dashed)", title_fontsize=8)
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    fig.savefig(path, dpi=110)



if __name__ == "__main__":
    runs = [Path(p) for p in sys.argv[1:] if (Path(p) / "metrics.csv").is_file()]
    print("| run | env-steps | val. success | val. inverted from flight | val. waypoints | 1000 tracks: success | inverted from flight | waypoints | completion s | wall min |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for run in runs:
        print(summary(run))
    figure(runs, Path("results/screening_curves.png"))
