"""What a policy does after it passes an inverted gate (the main failure of the shipped one).

    .venv/bin/python benchmarks/after_inverted.py POLICY [--tracks N] [--out FILE.md]

Flies the paper's random 10-waypoint tracks (``evaluate.random_tracks``, seed 0, N = 200)
deterministically with recording. For every inverted gate that was passed it takes the
recorded state at the pass (``gate_time_s``) and the ``AFTER`` = 0.6 s after it, and reports,
by the gate's height and by the quadrotor's vertical speed at the pass:

* passes, and the share after which the next gate was passed (or the track completed);
* the share after which both bodies stayed in the workspace for 0.6 s;
* the mean horizontal and vertical speed at the pass (m/s, central difference of ``x_q``);
* the mean drop of the quadrotor in the 0.6 s (m, or to the end of the flight);
* the share of those steps with the payload above the rotor plane (``z_l^B > 0``, the
  paper's ``r_safe`` condition, -r_exceed per step);
* the share of passes after which the thrust axis points up again (``z_B . z_W > 0.5``)
  within 0.6 s.

Writes the tables as Markdown (stdout, and FILE.md with the command when ``--out`` is given).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from aster_jax import evaluate as E

AFTER = 60  # control steps (0.6 s at dt = 0.01 s)


def passes(tracks, metrics, flights, dt: float = 0.01) -> list[dict]:
    """One dict per passed inverted gate (see the module docstring for the fields)."""
    out = []
    for t, m, f in zip(tracks, metrics, flights):
        k = int(m["waypoints_passed"])
        rel = np.einsum("nji,nj->ni", f.rot, f.x_l - f.x_q)  # x_l^B = R^T (x_l - x_q)
        n_steps = len(f.t)
        for i in range(k):
            if not m["gate_inverted"][i]:
                continue
            n = min(int(round(m["gate_time_s"][i] / dt)), n_steps - 1)
            a, b = max(n - 1, 0), min(n + 1, n_steps - 1)  # central difference where the flight allows
            v = (f.x_q[b] - f.x_q[a]) / (dt * (b - a))
            w = slice(n, min(n + AFTER, n_steps))
            up = f.rot[w, 2, 2] > 0.5
            out.append({
                "z": float(t.pos[i][2]),
                "after": "start" if i == 0 else ("I" if m["gate_inverted"][i - 1] else "U"),
                "v_xy": float(np.linalg.norm(v[:2])), "v_z": float(v[2]),
                "next_passed": bool(k > i + 1 or m["success"]),
                "stayed": not (m["crashed"] and n_steps - n <= AFTER),  # no crash within 0.6 s
                "drop": float(f.x_q[n, 2] - f.x_q[w, 2].min()),
                "above": float(np.mean(rel[w, 2] > 0)),
                "upright": bool(up.any()),
            })
    return out


def table(rows: list[dict], key, bins, label: str, names=None) -> str:
    head = (f"| {label} | passes | next gate passed | 0.6 s in the workspace | v_xy m/s | v_z m/s | drop m "
            f"| payload above | upright again |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|\n")
    lines = []
    for j, (lo, hi) in enumerate(bins):
        sel = [r for r in rows if lo <= key(r) < hi]
        if not sel:
            continue
        mean = lambda f: float(np.mean([r[f] for r in sel]))  # noqa: E731
        name = names[j] if names else f"[{lo:g}, {hi:g})"
        lines.append(f"| {name} | {len(sel)} | {mean('next_passed'):.0%} | {mean('stayed'):.0%} "
                     f"| {mean('v_xy'):.2f} | {mean('v_z'):.2f} | {mean('drop'):.2f} | {mean('above'):.1%} "
                     f"| {mean('upright'):.0%} |")
    return head + "\n".join(lines) + "\n"


def report(rows: list[dict]) -> str:
    inf = float("inf")
    return (table(rows, lambda r: r["z"], [(0.5, 1.0), (1.0, 1.5), (1.5, 2.0), (2.0, 2.5), (2.5, 3.01)],
                  "gate height m") + "\n"
            + table(rows, lambda r: r["v_z"], [(-inf, -1.5), (-1.5, -0.5), (-0.5, 0.5), (0.5, inf)], "v_z at the pass m/s")
            + "\n" + table(rows, lambda r: 0.0, [(-1.0, 1.0)], "inverted gates", ["all"]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("policy")
    p.add_argument("--tracks", type=int, default=200)
    p.add_argument("--out", default=None, help="also write the tables to this Markdown file")
    args = p.parse_args(sys.argv[1:] if argv is None else argv)
    policy, cfg, _ = E.load_eval_policy(args.policy)
    tracks = E.random_tracks(args.tracks, 10, seed=0)
    res = E.evaluate_tracks(policy, tracks, E.eval_env_config(cfg, 1.0, 1.0, tracks), record=True)
    rows = passes(tracks, res.metrics, res.flights, res.config.dt)
    text = (f"# After the inverted gates: {args.policy}, {args.tracks} random tracks (seed 0)\n\n"
            f"`python benchmarks/after_inverted.py {' '.join(sys.argv[1:] if argv is None else argv)}`\n\n"
            f"Success {res.summary()['success_rate']:.1%}; {len(rows)} inverted gates passed.\n\n" + report(rows))
    print(text)
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
