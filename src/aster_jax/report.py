"""A saved policy's evaluation, written to files: what ``aster-jax eval`` runs.

``evaluate_policy(policy, track_specs, ...)`` loads a saved policy with its run's env config
(``rundir.open_policy``), flies the tracks (``evaluate.evaluate_tracks``) and writes
``report.md``, ``metrics.csv``, ``metrics.json`` and the 3D figures (``plots.py``) into
``RUN/eval`` or ``out``; the formatting helpers (``summary_line``, ``track_report``,
``write_csv``, ``markdown_table``) serve ``benchmarks/reproduce_paper.py`` too.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import shlex
import sys
from pathlib import Path
from typing import Any, Optional, Sequence

from aster_jax import rundir
from aster_jax import tracks as tr
from aster_jax.evaluate import EvalError, EvalResult, eval_env_config, evaluate_tracks, resolve_tracks, summarize

_COLUMNS = ("track", "n_waypoints", "n_inverted", "waypoints_passed", "success", "crash_cause", "timed_out",
            "completion_time_s", "flight_time_s", "avg_speed_mps", "max_speed_mps", "payload_above_rotor_s",
            "cable_slack_s", "return")
_GATE_COLUMNS = ("gate_time_s", "gate_att_err_deg", "gate_min_dist_m", "gate_closest_att_err_deg")


def _fmt(v, nd=2) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return f"{v:.{nd}f}"
    return str(v)


def result_line(m: dict) -> str:
    if m["success"]:
        return "completed"
    if m["crashed"]:
        return f"crash ({m['crash_cause']})"
    return "timed out" if m["timed_out"] else "not finished"


def write_csv(path: str | os.PathLike, metrics: Sequence[dict], extra: Optional[dict] = None) -> None:
    extra = extra or {}
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(list(extra) + list(_COLUMNS) + list(_GATE_COLUMNS))
        for m in metrics:
            w.writerow(list(extra.values()) + [m[c] for c in _COLUMNS]
                       + [" ".join(_fmt(v, 3) for v in m[k]) for k in _GATE_COLUMNS])


def markdown_table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    out += ["| " + " | ".join(_fmt(v) for v in r) + " |" for r in rows]
    return "\n".join(out)


def track_report(metrics: Sequence[dict]) -> str:
    """Markdown: one row per track, then the per-gate details."""
    rows = [[m["track"], f"{m['waypoints_passed']}/{m['n_waypoints']}", result_line(m), m["completion_time_s"],
             m["avg_speed_mps"], m["max_speed_mps"], m["payload_above_rotor_s"], m["flight_time_s"]]
            for m in metrics]
    text = markdown_table(["track", "passed", "result", "time s", "avg m/s", "max m/s", "payload above rotor s",
                           "flown s"], rows)
    if len(metrics) <= 12:
        for m in metrics:
            gates = [[i, "inv" if inv else "up", m["gate_time_s"][i], m["gate_att_err_deg"][i],
                      m["gate_min_dist_m"][i], m["gate_closest_att_err_deg"][i]] for i, inv in enumerate(m["gate_inverted"])]
            text += f"\n\n{m['track']} gates:\n\n" + markdown_table(
                ["gate", "type", "passed at s", "attitude error at traversal deg", "closest approach m",
                 "attitude error there deg"], gates)
    return text


def summary_line(s: dict) -> str:
    causes = ", ".join(f"{k} {v}" for k, v in sorted(s["crash_causes"].items())) or "none"
    return (f"success {100 * s['success_rate']:.1f} % ({s['successes']}/{s['tracks']}), mean completion time "
            f"{_fmt(s['mean_completion_time_s'])} s (successful tracks), mean waypoints passed "
            f"{s['mean_waypoints_passed']:.2f}, crashes {s['crashes']} ({causes}), timeouts {s['timeouts']}, "
            f"inverted gates from flight {s['inverted_from_flight']['passed']}/{s['inverted_from_flight']['reached']}")


def limits_line(tracks: list[tr.Track], override: Optional[float] = None) -> str:
    """The tracks' time limits in words: one figure for ``--time-limit``, else per kind of track."""
    if override is not None:
        return f"{override:g} s for every track (--time-limit)"
    kinds: dict[str, float] = {}
    for t in tracks:
        kinds.setdefault("random tracks" if t.name.startswith("random-") else t.name, t.time_limit_s)
    return ", ".join(f"{k} {v:g} s" for k, v in kinds.items())


def command_line() -> str:
    return " ".join(shlex.quote(a) for a in [os.path.basename(sys.argv[0]) if sys.argv else "aster-jax"] + sys.argv[1:])


# ============================================================================ a saved policy
@dataclasses.dataclass
class Report:
    """What ``evaluate_policy`` flew and wrote."""

    result: EvalResult
    summary: dict  # over every track flown
    random_summary: Optional[dict]  # over the random tracks, if any
    out: Path
    files: list  # written: report.md, metrics.csv, metrics.json, figures
    notes: list  # one line each, e.g. an animation that could not be written


def load_policy(path) -> rundir.SavedPolicy:
    """A saved ASTER policy and its run (``rundir.open_policy``); ``EvalError`` otherwise."""
    try:
        saved = rundir.open_policy(path)
    except rundir.RunError as e:
        raise EvalError(str(e)) from None
    net, n_obs = saved.policy.network, saved.env_config.observation_size
    if (net.observation_size, net.action_size) != (n_obs, 4):
        raise EvalError(f"{path}: the policy maps {net.observation_size} -> {net.action_size} values, not the "
                        f"ASTER task's {n_obs} -> 4 of its run's env config (trained on another task?)")
    return saved


def evaluate_policy(policy, track_specs: Sequence[str] = ("ribbon",), *, num_tracks: int = 200,
                    num_waypoints: int = 10, seed: int = 0, run_sampler: bool = False,
                    payload_mass_scale: float = 1.0, cable_length_scale: float = 1.0,
                    time_limit: Optional[float] = None, out=None, figures: bool = True, plot_tracks: int = 1,
                    animate: bool = False, keyframe_dt: float = 0.25) -> Report:
    """Fly a saved policy on ``track_specs`` (``resolve_tracks``; random tracks: the protocol's
    unless ``run_sampler``) and write ``report.md``, ``metrics.csv``, ``metrics.json`` and the
    figures into ``out`` (default ``RUN/eval``)."""
    if num_tracks <= 0 or num_waypoints <= 0:
        raise EvalError("--num-tracks and --num-waypoints must be positive")
    if not keyframe_dt > 0:
        raise EvalError("--keyframe-dt must be positive")
    if time_limit is not None and not (0 < time_limit < float("inf")):
        raise EvalError(f"--time-limit must be a positive number of seconds, got {time_limit}")
    saved = load_policy(policy)
    tracks: list[tr.Track] = []
    for spec in track_specs:
        tracks += resolve_tracks(spec, num_tracks, num_waypoints, seed, saved.env_config, run_sampler)
    if time_limit is not None:
        tracks = [dataclasses.replace(t, time_limit_s=float(time_limit)) for t in tracks]
    cfg = eval_env_config(saved.env_config, payload_mass_scale, cable_length_scale, tracks)
    out = Path(out) if out else saved.run_dir / "eval"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise EvalError(f"--out {out}: cannot create the folder ({e})") from None
    result = evaluate_tracks(saved.policy, tracks, cfg, seed=seed, record=figures)
    randoms = [m for m in result.metrics if m["track"].startswith("random-")]
    report = Report(result, summarize(result.metrics), summarize(randoms) if randoms else None, out, [], [])
    if figures:
        named = [i for i, t in enumerate(tracks) if not t.name.startswith("random-")]
        drawn = named + [i for i, t in enumerate(tracks) if t.name.startswith("random-")][:max(plot_tracks, 0)]
        _draw(report, drawn, keyframe_dt, animate)
    _write(report, str(policy), seed, payload_mass_scale, cable_length_scale, num_waypoints, time_limit)
    return report


def _draw(report: Report, drawn: list, keyframe_dt: float, animate: bool) -> None:
    from aster_jax import plots

    result = report.result
    for i in drawn:
        track = result.tracks[i]
        f = report.out / f"{track.name}_3d.png"
        plots.plot_flight_3d(result.flights[i], track, path=f, keyframe_dt=keyframe_dt,
                             title=f"{track.name}: {result_line(result.metrics[i])}")
        report.files.append(f)
        if animate:
            g = report.out / f"{track.name}.gif"
            msg = plots.animate_flight(result.flights[i], track, g)
            if msg:
                report.notes.append(msg)
            else:
                report.files.append(g)


def _write(report: Report, policy: str, seed: int, mass: float, cable: float, num_waypoints: int,
           time_limit: Optional[float]) -> None:
    """report.md, metrics.csv and metrics.json of ``report``."""
    result, out, cfg = report.result, report.out, report.result.config
    figures = list(report.files)
    write_csv(out / "metrics.csv", result.metrics)
    with open(out / "metrics.json", "w") as fh:
        json.dump({"policy": policy, "payload_mass_scale": mass, "cable_length_scale": cable, "seed": seed,
                   "summary": report.summary, "random_summary": report.random_summary, "tracks": result.metrics},
                  fh, indent=2)
    params = cfg.dynamics_params()
    md = [f"# Evaluation of `{policy}`", "", f"Command: `{command_line()}`", "",
          f"Payload mass x{mass:g} ({float(params.m_l) * 1e3:.1f} g), cable length x{cable:g} "
          f"({float(params.l):.3f} m); deterministic action; domain randomisation off.", "",
          f"Time limit: {limits_line(result.tracks, time_limit)}.", ""]
    if report.random_summary:
        md += [f"Random tracks ({report.random_summary['tracks']}, {num_waypoints} waypoints, seed {seed}): "
               f"{summary_line(report.random_summary)}", ""]
    named = [m for m in result.metrics if not m["track"].startswith("random-")]
    md += [track_report(named or result.metrics[:20])]
    md += ["", "Figures: " + (", ".join(f"`{f.name}`" for f in figures) or "none")]
    (out / "report.md").write_text("\n".join(md) + "\n")
    report.files = [out / "report.md", out / "metrics.csv", out / "metrics.json"] + figures
