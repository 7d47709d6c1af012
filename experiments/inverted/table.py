"""The screening table and curves of issue 35 from the runs' files (results/screening.md).

    .venv/bin/python experiments/inverted/table.py runs/screen/*-s*      # prints table rows, writes the figure
    .venv/bin/python experiments/inverted/table.py --out results/screening_curves_2.png \
        --keep results/screening_runs runs/screen/long2e8-s*               # another figure; keep the curves

``--keep DIR`` writes each run's periodic evaluations (and its last row) as DIR/RUN.csv, which
this script reads back in place of a run directory (a run's folder is not kept in git).

Per run: the last periodic evaluation (100 validation tracks, seed 2) and, where the run has
``eval/`` (``aster-jax eval RUN --track random --seed 2 --num-tracks 1000 --no-figure --out RUN/eval``),
the 1000-track figures: success, inverted gates passed from flight / reached, waypoints,
mean completion time; and the wall time of the run.
"""

import csv
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


KEEP = ("iteration", "env_steps", "wall_s", "episode/return", "loss/entropy", "eval/success", "eval/waypoints",
        "eval/completion_time_s", "eval/crashes", "eval/inverted_from_flight_passed",
        "eval/inverted_from_flight_reached", "eval/inverted_first_passed")


def name(run: Path) -> str:
    return run.stem if run.suffix == ".csv" else run.name


def rows(run: Path) -> list[dict]:
    with open(run if run.suffix == ".csv" else run / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


def keep(run: Path, folder: Path) -> None:
    rs = rows(run)
    kept = evaluated(rs) + ([rs[-1]] if rs[-1] not in evaluated(rs) else [])
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / f"{name(run)}.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=[k for k in KEEP if k in rs[0]], extrasaction="ignore")
        w.writeheader()
        w.writerows(kept)
    full = run / "eval" / "metrics.json"
    if full.is_file():
        (folder / f"{name(run)}.eval.json").write_text(json.dumps(
            {"random_summary": json.loads(full.read_text())["random_summary"]}, indent=1))


def evaluated(rs):
    return [r for r in rs if r.get("eval/success") not in (None, "", "nan")]


def summary(run: Path) -> str:
    rs = rows(run)
    ev = evaluated(rs)[-1]
    wall = float(rs[-1]["wall_s"]) / 60
    full = run.with_suffix(".eval.json") if run.suffix == ".csv" else run / "eval" / "metrics.json"
    if full.is_file():
        s = json.loads(full.read_text())["random_summary"]
        inv = s["inverted_from_flight"]
        big = (f"{s['successes']}/{s['tracks']} | {inv['passed']}/{inv['reached']} | {s['mean_waypoints_passed']:.2f} | "
               f"{s['mean_completion_time_s']:.2f}")
    else:
        big = "- | - | - | -"
    return (f"| {name(run)} | {int(rs[-1]['env_steps']):.2e} | {float(ev['eval/success']):.2f} | "
            f"{float(ev['eval/inverted_from_flight_passed']):.0f}/{float(ev['eval/inverted_from_flight_reached']):.0f} | "
            f"{float(ev['eval/waypoints']):.2f} | {big} | {wall:.0f} |")


def figure(runs, path: Path) -> None:
    """One colour per arm (the baseline black), an arm's first seed solid, its others dashed
    (seeds 0 and 1 for the screens, 2 and 3 for the preset runs); the legend names arms."""
    fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
    arms = sorted({name(run).rsplit("-s", 1)[0] for run in runs}, key=lambda a: (a != "baseline", a))
    colours = {a: ("black" if a == "baseline" else plt.cm.tab10(i % 10)) for i, a in enumerate(arms)}
    first = {}
    for run in runs:
        arm, _, seed = name(run).rpartition("-s")
        first[arm] = min(first.get(arm, seed), seed, key=int)
    for run in runs:
        arm, _, seed = name(run).rpartition("-s")
        seed = "0" if seed == first[arm] else "1"
        ev = evaluated(rows(run))
        x = [float(r["env_steps"]) for r in ev]
        kw = dict(color=colours[arm], ls="-" if seed == "0" else "--", lw=1.3,
                  label=arm if seed == "0" else None)
        axes[0].plot(x, [float(r["eval/success"]) for r in ev], **kw)
        axes[1].plot(x, [float(r["eval/waypoints"]) for r in ev], **kw)
        axes[2].plot(x, [float(r["eval/inverted_from_flight_passed"]) for r in ev], **kw)
    for ax, t in zip(axes, ("success (100 validation tracks)", "waypoints passed (of 10)",
                            "inverted gates passed from flight (of the 100 tracks; 40-150 reached)")):
        ax.set_title(t, fontsize=10)
        ax.set_xlabel("env-steps")
        ax.grid(alpha=0.3)
    fig.legend(*axes[0].get_legend_handles_labels(), loc="lower center", ncol=len(arms), fontsize=8,
               frameon=False, title="arm (first seed solid, second dashed)", title_fontsize=8)
    fig.tight_layout(rect=(0, 0.12, 1, 1))
    fig.savefig(path, dpi=110)



if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="run directories or kept CSVs (--keep)")
    ap.add_argument("--out", default="results/screening_curves.png", help="the figure")
    ap.add_argument("--keep", help="also write each run's evaluations to this folder")
    a = ap.parse_args()
    runs = [Path(p) for p in a.runs if (Path(p) / "metrics.csv").is_file() or Path(p).suffix == ".csv"]
    if a.keep:
        for run in runs:
            if run.suffix != ".csv":
                keep(run, Path(a.keep))
    print("| run | env-steps | val. success | val. inverted from flight | val. waypoints | 1000 tracks: success | inverted from flight | waypoints | completion s | wall min |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for run in runs:
        print(summary(run))
    figure(runs, Path(a.out))
