"""Where the random-track flights fail: by cause (floor crash of the payload, other crashes,
time-out), by the kind of the gate being approached (U upright / I inverted) and by its
height (below 1 m or not).

    .venv/bin/python results/trials/2026-12-18-height/failures_by_gate_height.py \
        --seed 2 --num-tracks 1000 --out results/trials/2026-12-18-height/failures_by_gate_height.md \
        P42=EV_P42/metrics.csv Q2h=EV_Q2h/metrics.csv ...

Each metrics.csv is ``aster-jax eval RUN --track random --seed S --num-tracks N --out EV``'s;
the tracks are redrawn here with the same seed (``evaluate.random_tracks``, the paper
sampler), so that the gate where a flight ended (``waypoints_passed``) can be looked up.
"""
import argparse
import csv
import sys

import numpy as np

from aster_jax import evaluate as ev
from aster_jax import tracks as tr
from aster_jax.env import EnvConfig

CAUSES = ("payload_ground", "other crash", "timeout")


def classify(rows, pos, inv):
    """``{(cause, kind, low): count}`` over the failed flights."""
    out = {}
    for i, r in enumerate(rows):
        k = int(r["waypoints_passed"])
        if r["success"] == "True" or k >= pos.shape[1]:
            continue
        cause = r["crash_cause"] or "timeout"
        cause = cause if cause in ("payload_ground", "timeout") else "other crash"
        key = (cause, "I" if inv[i, k] else "U", bool(pos[i, k, 2] < 1.0))
        out[key] = out.get(key, 0) + 1
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("runs", nargs="+", metavar="LABEL=METRICS_CSV")
    p.add_argument("--seed", type=int, default=2)
    p.add_argument("--num-tracks", type=int, default=1000)
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    tracks = ev.random_tracks(a.num_tracks, 10, ev.paper_sampler(EnvConfig()), a.seed)
    pos = np.stack([t.pos for t in tracks])
    inv = np.asarray(tr.is_inverted(np.stack([t.rot for t in tracks])))
    low = pos[:, :, 2] < 1.0
    cols = [(c, k, lo) for c in CAUSES for k in "UI" for lo in (True, False)]
    head = " | ".join(f"{c} {k} {'<1 m' if lo else '>=1 m'}" for c, k, lo in cols)
    lines = [f"Command: `{' '.join(['.venv/bin/python', sys.argv[0]] + (argv or sys.argv[1:]))}`", "",
             f"{a.num_tracks} random tracks (seed {a.seed}), failed flights by cause, by the gate being approached "
             f"(U upright, I inverted) and its height. Of all gates, {100 * low.mean():.1f} % are below 1 m "
             f"and {100 * inv.mean():.1f} % inverted; of the inverted ones {100 * low[inv].mean():.1f} % are below 1 m.",
             "", f"| run | failures | {head} |", "|---|---:|" + "---:|" * len(cols)]
    for spec in a.runs:
        label, path = spec.split("=", 1)
        rows = list(csv.DictReader(open(path)))
        if len(rows) != a.num_tracks:
            p.error(f"{path}: {len(rows)} tracks, not --num-tracks {a.num_tracks}")
        c = classify(rows, pos, inv)
        lines.append(f"| {label} | {sum(c.values())} | " + " | ".join(str(c.get(k, 0)) for k in cols) + " |")
    text = "\n".join(lines) + "\n"
    open(a.out, "w").write(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
