"""Reproduce the paper's simulation results as tables (Markdown + CSV) and figures (PNG).

Subcommands (outputs in ``--out``, default ``results/``; ``--quick`` writes small versions
to ``results/quick/`` for CI and notebooks)::

    table2 POLICY   Table II + Fig. 4: the named tracks ribbon, croissant, multi_heading:
                    completion time, average and maximum speed, beside the paper's
    table3 POLICY   Table III: 200 random 10-waypoint tracks per point, payload mass and cable
                    length each varied by -40, -20, 0, +20, +40 % (one at a time): success
                    rate and mean completion time, beside the paper's
    table4 POLICY   Table IV (sim column): single loop and double loops: completion time and
                    maximum speed, beside the paper's
    fig5            Fig. 5: the HDSS ablation: PPO with (hdss_fraction 0.9) and without (0.0)
                    HDSS, --seeds seeds each trained together with jax.vmap over
                    ppo.make_train, same budget; mean and min..max spread of return,
                    episode length and traversals
    all POLICY      all of the above

POLICY is a run directory (``aster-jax train --out RUN``), its ``policy/`` folder or a
checkpoint. Every Markdown file starts with the exact command that wrote it.

    .venv/bin/python benchmarks/reproduce_paper.py all runs/aster-default
    .venv/bin/python benchmarks/reproduce_paper.py fig5 --total-env-steps 600000
    .venv/bin/python benchmarks/reproduce_paper.py table3 runs/x --quick
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import math
import os
import platform
import shlex
import sys
import time
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "src") not in sys.path:
    sys.path.insert(0, str(ROOT / "src"))

import jax  # noqa: E402

from aster_jax import evaluate as ev  # noqa: E402
from aster_jax import plots  # noqa: E402
from aster_jax import report as rp  # noqa: E402
from aster_jax import tracks as tr  # noqa: E402

# ----------------------------------------------------------------------------- the paper's numbers
PAPER_TABLE2 = {  # track: (waypoints, time s, avg m/s, max m/s)
    "ribbon": (3, 1.61, 2.77, 5.03),
    "croissant": (11, 6.12, 3.05, 5.36),
    "multi_heading": (9, 5.47, 3.44, 5.32),
}
VARIATIONS = (-40, -20, 0, 20, 40)  # %
PAPER_TABLE3 = {  # parameter: [(success rate, mean completion time s)] per variation
    "m_l": [(0.875, 5.91), (0.93, 6.00), (0.975, 6.15), (0.915, 6.28), (0.82, 6.47)],
    "l": [(0.965, 5.97), (0.97, 6.03), (0.985, 6.15), (0.825, 6.22), (0.56, 6.31)],
}
PAPER_TABLE4 = {"single_loop": (0.98, 3.83), "double_loops": (2.87, 7.05)}  # (time s, max m/s), sim
PAPER_FIG5 = ("without HDSS (hover resets at random origins) reward and episode length stay near zero; "
              "with HDSS they rise fast and end an order of magnitude higher")


def _command() -> str:
    return " ".join(shlex.quote(a) for a in [".venv/bin/python", "benchmarks/reproduce_paper.py"] + sys.argv[1:])


def _machine() -> str:
    dev = jax.devices()[0]
    return (f"{platform.machine()}, {os.cpu_count()} CPUs visible, jax {jax.__version__} on "
            f"{jax.default_backend()} ({getattr(dev, 'device_kind', dev.platform)})")


def _git() -> str:
    """The commit, with ``-dirty`` when tracked files outside ``results/`` differ from it
    (the tables and figures this script writes there do not count)."""
    import subprocess

    try:
        run = lambda *a: subprocess.run(["git", *a], cwd=ROOT, capture_output=True, text=True,  # noqa: E731
                                        timeout=10).stdout.strip()
        commit = run("rev-parse", "--short", "HEAD")
        if not commit:
            return "unknown"
        dirty = run("status", "--porcelain", "--untracked-files=no", "--", ".", ":(exclude)results")
        return commit + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def _header(title: str, args, policy: str | None) -> list[str]:
    lines = [f"# {title}", "", f"Command: `{_command()}`", "",
             f"Written {time.strftime('%Y-%m-%d %H:%M:%S %Z')}; code: git {_git()}; machine: {_machine()}."]
    if policy:
        lines.append(f"Policy: `{policy}` (deterministic action tanh(mean); nominal parameters, no domain "
                     f"randomisation unless varied).")
    if args.quick:
        lines += ["", "**QUICK MODE** (`--quick`): tiny sizes for CI; these numbers are not the paper protocol."]
    return lines + [""]


def _f(v, nd=2) -> str:
    return rp._fmt(v, nd)


def _out(args) -> Path:
    out = Path(args.out) if args.out else ROOT / ("results/quick" if args.quick else "results")
    out.mkdir(parents=True, exist_ok=True)
    return out


def _write_csv(path: Path, header, rows) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)


def _load(args):
    """``(policy, env_config)``: the saved policy and the env config of its run
    (``report.load_policy``: ``EvalError`` if it is not an ASTER policy)."""
    saved = rp.load_policy(args.policy)
    return saved.policy, saved.env_config


# ----------------------------------------------------------------------------- Table II + Fig. 4
def _fly_named(args, names):
    """Fly the named tracks with the policy (recorded): ``(tracks, EvalResult)``."""
    policy, base = _load(args)
    tracks = [tr.named_track(n) for n in names]
    return tracks, ev.evaluate_tracks(policy, tracks, ev.eval_env_config(base, tracks=tracks), seed=args.seed,
                                      record=True)


def table2(args) -> list[Path]:
    names = list(PAPER_TABLE2)
    tracks, res = _fly_named(args, names)
    out = _out(args)
    header = ["track", "WPs", "passed", "result", "time s", "paper time s", "avg m/s", "paper avg m/s", "max m/s",
              "paper max m/s", "payload above rotor s", "mean gate attitude error deg"]
    rows = []
    for n, m in zip(names, res.metrics):
        wp, t, avg, mx = PAPER_TABLE2[n]
        att = [a for a in m["gate_att_err_deg"] if a is not None]
        rows.append([n, wp, m["waypoints_passed"], rp.result_line(m), m["completion_time_s"], t, m["avg_speed_mps"],
                     avg, m["max_speed_mps"], mx, m["payload_above_rotor_s"], float(np.mean(att)) if att else None])
    _write_csv(out / "table2_tracks.csv", header, rows)
    titles = [f"({chr(97 + i)}) {n}: {rp.result_line(m)}" for i, (n, m) in enumerate(zip(names, res.metrics))]
    plots.plot_flights_3d(res.flights, tracks, titles, path=out / "fig4_tracks.png", show_upright=False)
    for n, f, t, m in zip(names, res.flights, tracks, res.metrics):
        plots.plot_flight_3d(f, t, path=out / f"fig4_{n}.png", title=f"{n}: {rp.result_line(m)}")
    md = _header("Table II: performance on the named tracks (and Fig. 4)", args, args.policy)
    md += [rp.markdown_table(header, rows), "",
           "Time: completion time (last waypoint traversed); speeds: mean and maximum quadrotor speed over the "
           "flight (the paper's velocity statistics refer to the quadrotor). A track that is not completed has no "
           "time. The tracks were designed here to match the paper's descriptions and waypoint counts "
           "(`src/aster_jax/tracks/*.json`); the paper gives no coordinates.", "",
           "Figures: `fig4_tracks.png` (paper style: inverted waypoints only), "
           + ", ".join(f"`fig4_{n}.png`" for n in names) + ".", "", "Per-gate details:", "",
           rp.track_report(res.metrics)]
    (out / "table2_tracks.md").write_text("\n".join(md) + "\n")
    print(rp.markdown_table(header, rows))
    return [out / "table2_tracks.md"]


# ----------------------------------------------------------------------------- Table III
def table3(args) -> list[Path]:
    policy, base = _load(args)
    out = _out(args)
    n = args.num_tracks if args.num_tracks else (8 if args.quick else 200)
    # The evaluation protocol's sampler and time limit (SPEC §7), whatever the policy was trained with.
    tracks = ev.random_tracks(n, 10, ev.protocol_config(base), seed=args.seed)
    results: dict[tuple[str, int], dict] = {}
    t0 = time.perf_counter()
    for param in ("m_l", "l"):
        for v in VARIATIONS:
            if v == 0 and ("m_l", 0) in results:
                results[(param, 0)] = results[("m_l", 0)]
                continue
            s = 1.0 + v / 100.0
            cfg = ev.eval_env_config(base, payload_mass_scale=s if param == "m_l" else 1.0,
                                     cable_length_scale=s if param == "l" else 1.0, tracks=tracks)
            r = ev.evaluate_tracks(policy, tracks, cfg, seed=args.seed)
            results[(param, v)] = r.summary()
            print(f"{param} {v:+d} %: {rp.summary_line(results[(param, v)])}  ({r.wall_s:.1f} s)", flush=True)
    wall = time.perf_counter() - t0
    csv_rows = []
    for param in ("m_l", "l"):
        for k, v in enumerate(VARIATIONS):
            s = results[(param, v)]
            psr, pt = PAPER_TABLE3[param][k]
            csv_rows.append([param, v, round(1 + v / 100, 3), s["tracks"], s["successes"], round(s["success_rate"], 4),
                             _f(s["mean_completion_time_s"], 3), psr, pt, s["crashes"], s["timeouts"],
                             round(s["mean_waypoints_passed"], 3)])
    _write_csv(out / "table3_robustness.csv",
               ["parameter", "variation_pct", "scale", "tracks", "successes", "success_rate", "mean_completion_time_s",
                "paper_success_rate", "paper_mean_completion_time_s", "crashes", "timeouts", "mean_waypoints_passed"],
               csv_rows)

    def cell(s):
        return f"{100 * s['success_rate']:.1f} % / {_f(s['mean_completion_time_s'])} s"

    rows = []
    for k, v in enumerate(VARIATIONS):
        label = f"{v:+d} %" if v else "0 % (nom.)"
        pm, pl = PAPER_TABLE3["m_l"][k], PAPER_TABLE3["l"][k]
        rows.append([label, cell(results[("m_l", v)]), f"{100 * pm[0]:g} % / {pm[1]:.2f} s",
                     cell(results[("l", v)]), f"{100 * pl[0]:g} % / {pl[1]:.2f} s"])
    ours = {p: {"sr": [results[(p, v)]["success_rate"] for v in VARIATIONS],
                "t": [results[(p, v)]["mean_completion_time_s"] for v in VARIATIONS]} for p in ("m_l", "l")}
    paper = {p: {"sr": [x[0] for x in PAPER_TABLE3[p]], "t": [x[1] for x in PAPER_TABLE3[p]]} for p in PAPER_TABLE3}
    plots.plot_robustness(VARIATIONS, ours, paper, path=out / "table3_robustness.png",
                          title=f"robustness: {n} random 10-waypoint tracks per point (grey: training DR range)")
    md = _header("Table III: robustness to payload mass and cable length (SR / T)", args, args.policy)
    md += [f"{n} random tracks of 10 waypoints (the evaluation protocol's sampler, `sampler.SamplerConfig()`, "
           f"seed {args.seed}; track i = `tracks.random_track(fold_in(PRNGKey({args.seed}), i), 10)`), the same "
           "tracks at every point; one parameter varied at a time from its nominal value (m_l = 35 g, l = 0.4 m); "
           f"training randomised both +-20 %. SR: all 10 waypoints passed without a crash within the time limit "
           f"of {tracks[0].time_limit_s:g} s (the evaluation protocol's, `EpisodeConfig().length_s`; the paper "
           "gives none); T: mean completion time of the successful tracks.",
           "", rp.markdown_table(["variation", "m_l (ours)", "m_l (paper)", "l (ours)", "l (paper)"], rows), "",
           f"Evaluation wall time: {wall:.1f} s. Details (crashes, time-outs, waypoints passed): "
           "`table3_robustness.csv`; figure: `table3_robustness.png`."]
    (out / "table3_robustness.md").write_text("\n".join(md) + "\n")
    return [out / "table3_robustness.md"]


# ----------------------------------------------------------------------------- Table IV
def table4(args) -> list[Path]:
    names = list(PAPER_TABLE4)
    tracks, res = _fly_named(args, names)
    out = _out(args)
    header = ["track", "WPs", "passed", "result", "time s", "paper time s (sim)", "max m/s", "paper max m/s (sim)",
              "payload above rotor s"]
    rows = [[n, m["n_waypoints"], m["waypoints_passed"], rp.result_line(m), m["completion_time_s"], PAPER_TABLE4[n][0],
             m["max_speed_mps"], PAPER_TABLE4[n][1], m["payload_above_rotor_s"]] for n, m in zip(names, res.metrics)]
    _write_csv(out / "table4_loops.csv", header, rows)
    titles = [f"{n}: {rp.result_line(m)}" for n, m in zip(names, res.metrics)]
    plots.plot_flights_3d(res.flights, tracks, titles, path=out / "table4_loops.png")
    md = _header("Table IV (simulation column): loops", args, args.policy)
    md += [rp.markdown_table(header, rows), "",
           "The paper's real-world column (1.34 s / 4.01 m/s; 3.14 s / 6.63 m/s) needs the vehicle. The loop "
           "tracks' waypoints were chosen here (`single_loop.json`, `double_loops.json`); the paper gives none.",
           "", "Figure: `table4_loops.png`.", "", rp.track_report(res.metrics)]
    (out / "table4_loops.md").write_text("\n".join(md) + "\n")
    print(rp.markdown_table(header, rows))
    return [out / "table4_loops.md"]


# ----------------------------------------------------------------------------- Fig. 5
def fig5(args) -> list[Path]:
    from aster_jax import ppo
    from aster_jax.config import EnvConfig
    from aster_jax.env import AsterEnv

    out = _out(args)
    if args.quick:
        pcfg = ppo.PPOConfig(num_envs=16, unroll_length=8, num_minibatches=2, num_epochs=1,
                             total_env_steps=args.total_env_steps or 16 * 8 * 3)
    else:
        pcfg = ppo.PPOConfig(num_envs=args.num_envs, unroll_length=args.unroll_length,
                             num_minibatches=args.num_minibatches, num_epochs=args.num_epochs,
                             total_env_steps=args.total_env_steps or 600_000)
    base = EnvConfig()
    keys = jax.random.split(jax.random.PRNGKey(args.seed), args.seeds)
    variants = {"with HDSS": 0.9, "w/o HDSS": 0.0}
    curves, timing = {}, {}
    for name, frac in variants.items():
        env = AsterEnv(dataclasses.replace(base, hdss=dataclasses.replace(base.hdss, hdss_fraction=frac)))
        fn = jax.jit(jax.vmap(ppo.make_train(pcfg, env)))
        t0 = time.perf_counter()
        compiled = fn.lower(keys).compile()
        t1 = time.perf_counter()
        _, metrics = compiled(keys)
        metrics = {k: np.asarray(v, float) for k, v in jax.device_get(metrics).items()}
        t2 = time.perf_counter()
        count = metrics["episode/count"]
        for k in ("episode/return", "episode/length", "episode/traversals"):
            metrics[k] = np.where(count > 0, metrics[k], np.nan)  # no episode ended in that iteration
        curves[name] = metrics
        timing[name] = (t1 - t0, t2 - t1)
        print(f"{name}: compile {t1 - t0:.1f} s, train {t2 - t1:.1f} s", flush=True)
    it = pcfg.num_iterations
    steps = (np.arange(it) + 1) * pcfg.steps_per_iteration
    keys_m = ("episode/return", "episode/length", "episode/traversals")
    rows = []
    for name, m in curves.items():
        for s in range(args.seeds):
            for i in range(it):
                rows.append([name, s, i + 1, int(steps[i])] + [_f(m[k][s, i], 4) for k in keys_m]
                            + [int(m["episode/count"][s, i])])
    _write_csv(out / "fig5_ablation.csv", ["variant", "seed", "iteration", "env_steps_per_seed", "return", "length",
                                           "traversals", "episodes_ended"], rows)
    plots.plot_training_curves(steps, curves, path=out / "fig5_ablation.png",
                               title=f"HDSS ablation: {args.seeds} seeds each, {pcfg.total_env_steps:,} env steps per seed "
                                     f"({pcfg.num_envs} envs)")
    tail = max(1, it // 10)
    warnings.filterwarnings("ignore", message="(Mean of empty slice|Degrees of freedom)", category=RuntimeWarning)
    summary = []
    final = {}
    for name, m in curves.items():
        vals = []
        for k in keys_m:
            per_seed = np.nanmean(m[k][:, -tail:], axis=1)
            vals.append(per_seed)
        final[name] = vals
        summary.append([name] + [f"{np.nanmean(v):.3f} +- {np.nanstd(v):.3f}" for v in vals])
    diff, ratio = [], []
    for j, k in enumerate(keys_m):
        a, b = np.nanmean(final["with HDSS"][j]), np.nanmean(final["w/o HDSS"][j])
        diff.append(f"{a - b:+.3f}" if math.isfinite(a - b) else "-")
        # a ratio only means something for positive quantities (returns are negative early on)
        ratio.append(f"{a / b:.2f}" if a > 0 and b > 1e-3 and math.isfinite(a / b) else ("inf" if a > 0 and b >= 0 else "-"))
    md = _header("Fig. 5: HDSS ablation (training curves)", args, None)
    md += [f"PPO (`ppo.make_train`, `jax.vmap` over {args.seeds} seeds, trained together), the same budget for "
           f"both variants: {pcfg.total_env_steps:,} env steps per seed = {it} iterations x {pcfg.num_envs} envs x "
           f"{pcfg.unroll_length} steps, {pcfg.num_minibatches} minibatches, {pcfg.num_epochs} epochs; env: "
           f"`EnvConfig()` with `env.hdss.hdss_fraction` 0.9 (with HDSS: 90 % HDSS seeds, 10 % hover) or 0.0 (w/o "
           f"HDSS: hover at random workspace positions). Seeds: PRNGKey({args.seed}) split {args.seeds} ways, the "
           f"same for both. Episode metrics are averaged over the episodes that ended in an iteration.",
           "", f"Final values (mean over the last {tail} iteration(s) per seed; mean +- std over seeds):", "",
           rp.markdown_table(["variant", "return", "episode length [steps]", "traversals"], summary
                             + [["difference (with - w/o)"] + diff, ["ratio (with / w/o, if both > 0)"] + ratio]), "",
           f"Paper: {PAPER_FIG5} (4.1e8 env steps, 8,192 envs, one RTX 5090, 25 min).", "",
           "Wall time: " + "; ".join(f"{n}: compile {a:.1f} s, train {b:.1f} s" for n, (a, b) in timing.items()) + ".",
           "", "Curves: `fig5_ablation.png` (mean line, min..max band over seeds); data: `fig5_ablation.csv`."]
    (out / "fig5_ablation.md").write_text("\n".join(md) + "\n")
    print("\n".join(md[-8:]))
    return [out / "fig5_ablation.md"]


# ----------------------------------------------------------------------------- CLI
def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    sub = p.add_subparsers(dest="what", required=True)
    for name in ("table2", "table3", "table4", "fig5", "all"):
        s = sub.add_parser(name)
        if name != "fig5":
            s.add_argument("policy", metavar="POLICY", help="run directory, policy folder or checkpoint")
        s.add_argument("--out", default=None, help="output folder (default results/, with --quick results/quick/)")
        s.add_argument("--quick", action="store_true", help="tiny sizes (CI, notebooks)")
        s.add_argument("--seed", type=int, default=0, help="seed of the random tracks / training keys")
        if name in ("table3", "all"):
            s.add_argument("--num-tracks", type=int, default=None, help="random tracks per point (200; quick: 8)")
        if name in ("fig5", "all"):
            s.add_argument("--seeds", type=int, default=3, help="seeds per variant (default 3)")
            s.add_argument("--total-env-steps", type=int, default=None,
                           help="env steps per seed (default 600,000: about 8 min for both variants on 2 CPU "
                                "cores; the paper: 4.1e8)")
            s.add_argument("--num-envs", type=int, default=128)
            s.add_argument("--unroll-length", type=int, default=32)
            s.add_argument("--num-minibatches", type=int, default=4)
            s.add_argument("--num-epochs", type=int, default=4)
    args = p.parse_args(argv)
    from aster_jax import train

    train.enable_compilation_cache()
    try:
        if getattr(args, "seeds", 3) < 1 or (getattr(args, "num_tracks", None) or 1) < 1:
            raise ev.EvalError("--seeds and --num-tracks must be positive")
        todo = {"table2": [table2], "table3": [table3], "table4": [table4], "fig5": [fig5],
                "all": [table2, table4, table3, fig5]}[args.what]
        written = []
        for fn in todo:
            written += fn(args)
    except ev.EvalError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print("wrote " + ", ".join(str(w) for w in written))
    return 0


if __name__ == "__main__":
    sys.exit(main())
