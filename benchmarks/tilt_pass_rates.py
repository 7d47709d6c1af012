"""How far a policy gets toward inverted gates: the paper's random tracks with every inverted
gate replaced by a TILTED one, rolled about its ``x_T`` by +-theta (sign drawn per gate), for
several theta. theta = 180 deg gives the paper's tracks back; theta = 0 makes those gates
upright. Counts, per theta, the tilted gates reached after an upright gate (``T<-U``) or
first (``T<-start``) and how many were passed, and the upright gates after a tilted one
(``U<-T``), as ``benchmarks/gate_pass_rates.py`` does for the paper's tracks.

    .venv/bin/python benchmarks/tilt_pass_rates.py RUN [--angles 0,45,90,135,180]
        [--num-tracks 200] [--out PREFIX]      # PREFIX.md and PREFIX.csv

Meant for runs trained with ``env.wp_tilt_share`` > 0, whose tilted training gates span
0-180 deg: it shows up to which tilt the policy has learnt to roll into a gate.
"""

from __future__ import annotations

import argparse
import collections
import csv
import dataclasses
import math
import sys

import jax.numpy as jnp
import numpy as np

from aster_jax import evaluate, so3
from aster_jax import tracks as tr


def tilted_tracks(tracks: list[tr.Track], angle_deg: float, seed: int = 0) -> list[tr.Track]:
    """``tracks`` with each inverted gate ``rot_z(psi) rot_x(pi)`` replaced by
    ``rot_z(psi) rot_x(+-angle)`` (the sign drawn per gate with ``seed``; the same signs for
    every angle)."""
    rng = np.random.default_rng(seed)
    out = []
    for t in tracks:
        rot = np.array(t.rot, float)
        inv = np.asarray(tr.is_inverted(t.rot))
        signs = np.where(rng.random(len(rot)) < 0.5, -1.0, 1.0)
        for i in np.flatnonzero(inv):
            psi = math.atan2(rot[i, 1, 0], rot[i, 0, 0])
            rot[i] = np.asarray(so3.rot_z(jnp.float32(psi)) @ so3.rot_x(jnp.float32(signs[i] * math.radians(angle_deg))))
        out.append(dataclasses.replace(t, rot=rot))
    return out


def pass_counts(tracks: list[tr.Track], metrics: list[dict], tilted_mask: list[np.ndarray]) -> dict:
    """``{kind: (passed, reached)}`` for kinds ``T<-U``, ``T<-start``, ``U<-T``, ``U<-U``."""
    passed, reached = collections.Counter(), collections.Counter()
    for t, m, mask in zip(tracks, metrics, tilted_mask):
        k = int(m["waypoints_passed"])
        for i in range(min(k + 1, t.n_waypoints)):
            before = "start" if i == 0 else ("T" if mask[i - 1] else "U")
            kind = ("T" if mask[i] else "U") + "<-" + before
            reached[kind] += 1
            passed[kind] += int(i < k)
    return {kind: (passed[kind], reached[kind]) for kind in ("T<-U", "T<-start", "U<-T", "U<-U")}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("policy")
    p.add_argument("--angles", default="0,45,90,135,180", help="tilts in degrees, comma-separated")
    p.add_argument("--num-tracks", type=int, default=200)
    p.add_argument("--out", default=None, help="write PREFIX.md and PREFIX.csv")
    args = p.parse_args(argv)
    angles = [float(a) for a in args.angles.split(",")]
    policy, base_cfg, _ = evaluate.load_eval_policy(args.policy)
    paper = evaluate.random_tracks(args.num_tracks, 10, evaluate.paper_sampler(base_cfg), seed=0)
    masks = [np.asarray(tr.is_inverted(t.rot)) for t in paper]
    cfg = evaluate.eval_env_config(base_cfg, tracks=paper)
    rows = []
    for a in angles:
        tracks = tilted_tracks(paper, a)
        res = evaluate.evaluate_tracks(policy, tracks, cfg, seed=0)
        c = pass_counts(tracks, res.metrics, masks)
        wp = float(np.mean([m["waypoints_passed"] for m in res.metrics]))
        succ = float(np.mean([bool(m["success"]) for m in res.metrics]))
        rows.append(dict(angle_deg=a, waypoints_passed=round(wp, 3), success=round(succ, 3),
                         **{f"{k} passed": c[k][0] for k in c}, **{f"{k} reached": c[k][1] for k in c}))
        print(f"tilt {a:5.1f} deg: waypoints {wp:.2f}, success {succ:.1%}, "
              + ", ".join(f"{k} {c[k][0]}/{c[k][1]}" for k in c) + f"  ({res.wall_s:.0f} s)", flush=True)
    if args.out:
        keys = list(rows[0])
        with open(args.out + ".csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=keys)
            w.writeheader()
            w.writerows(rows)
        lines = [f"Tilted-gate pass rates of `{args.policy}` (`benchmarks/tilt_pass_rates.py`; the paper's "
                 f"{args.num_tracks} random tracks, seed 0, inverted gates rolled by +-tilt about x_T)", "",
                 "| tilt (deg) | waypoints passed | success | tilted after upright | tilted first | upright after tilted | upright after upright |",
                 "|---:|---:|---:|---:|---:|---:|---:|"]
        for r in rows:
            cell = lambda k: f"{r[k + ' passed']}/{r[k + ' reached']}"  # noqa: E731
            lines.append(f"| {r['angle_deg']:g} | {r['waypoints_passed']:.2f} | {r['success']:.1%} | {cell('T<-U')} | "
                         f"{cell('T<-start')} | {cell('U<-T')} | {cell('U<-U')} |")
        open(args.out + ".md", "w").write("\n".join(lines) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
