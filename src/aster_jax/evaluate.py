"""Evaluation: fly tracks deterministically with a policy and measure each flight (paper III, IV).

Owns the evaluation protocol (the deterministic action ``tanh(mean)``, nominal physical
parameters unless a variation is asked for, the paper's random 10-waypoint tracks) and the
per-track metrics; the ``aster-jax eval`` command (``add_eval_arguments``, ``run_eval``).
It must not change the environment, the dynamics or the learner: it flies ``env.AsterEnv``
in evaluation mode (``reset_with_track``) and reads the env's per-step ``metrics``.
Figures are drawn by ``plots.py``.

Public API
----------
``evaluate_tracks(policy_fn, tracks, env_config, ...) -> EvalResult``   the library entry
``eval_env_config(base, payload_mass_scale, cable_length_scale, tracks)``  the eval env
``random_tracks(count, n_waypoints, config, seed)``   the paper's random tracks
``resolve_tracks(spec, ...)``    ``NAME`` | ``FILE`` | ``random`` -> list of ``tracks.Track``
``load_eval_policy(path)``       policy + the env config it was trained with
``rollout(policy_fn, env, state0, n_steps, record)``   the compiled flight (below)
``summarize(metrics)``           success rate, mean completion time, crash causes
``add_eval_arguments(parser)``, ``run_eval(args) -> int``   the CLI

The compiled flight: ONE jitted ``lax.while_loop`` over ``jax.vmap(env.step)`` flies a
batch of tracks (one per env, hundreds at once) and accumulates the metrics in its carry
(``FlightStats``); it stops when every env's episode has ended (crash, last waypoint, or the
track's time limit), so the loop is a ``lax.scan`` with an early exit. The env resets
itself when an episode ends; a per-env ``active`` mask freezes the statistics from then on.
With ``record=True`` the loop also writes each env's state before every step (positions,
attitude, speed) into preallocated buffers, for the figures.

Metric definitions (per track; ``dt = 0.01`` s, statistics over the steps of the episode):

* ``completion_time_s``: time of the step that traversed the last waypoint (NaN if not).
* ``success``: every waypoint passed, no crash (the paper's success rate).
* ``avg_speed_mps`` / ``max_speed_mps``: mean / max of ``|v_q|`` after each step of the flight.
* ``waypoints_passed``; per gate: ``gate_time_s`` and ``gate_att_err_deg`` (theta_err at
  its traversal), ``gate_min_dist_m`` (closest approach while it was the current gate) and
  ``gate_closest_att_err_deg`` (theta_err there: why a missed gate was missed).
* ``payload_above_rotor_s``: time with ``z_l^B > 0``; ``cable_slack_s``: time slack.
* ``crashed`` and ``crash_cause`` (``quad_ground``, ``quad_wall`` (walls or ceiling),
  ``payload_ground``, ``payload_wall``, ``nonfinite``); ``timed_out``.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import os
import shlex
import sys
import time
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from aster_jax import so3
from aster_jax import tracks as tr
from aster_jax.env import AsterEnv, EnvConfig, attitude_error

CRASH_CAUSES = ("quad_ground", "quad_wall", "payload_ground", "payload_wall", "nonfinite")
TABLE2_TRACKS = ("ribbon", "croissant", "multi_heading")
LOOP_TRACKS = ("single_loop", "double_loops")

PolicyFn = Callable[[jax.Array], jax.Array]  # observation (37,) -> action (4,) in [-1, 1]


class EvalError(Exception):
    """A user-facing problem (bad track, not a policy, bad option); printed as one line."""


# ============================================================================ configuration
def eval_env_config(base: Optional[EnvConfig] = None, payload_mass_scale: float = 1.0,
                    cable_length_scale: float = 1.0, tracks: Sequence[tr.Track] = ()) -> EnvConfig:
    """The env of an evaluation: ``base`` (the training env) with domain randomisation off,
    the payload mass and cable length scaled from ``base``'s nominal values, and the HDSS
    code left out of the program unless a track starts from an HDSS seed."""
    base = base if base is not None else EnvConfig()
    for name, s in (("payload_mass_scale", payload_mass_scale), ("cable_length_scale", cable_length_scale)):
        if not (isinstance(s, (int, float)) and math.isfinite(s) and s > 0):
            raise EvalError(f"--{name.replace('_', '-')} must be a positive number, got {s!r}")
    nominal = base.dynamics_params()
    dyn = dict(base.dynamics)
    if payload_mass_scale != 1.0:
        dyn["m_l"] = float(nominal.m_l) * float(payload_mass_scale)
    if cable_length_scale != 1.0:
        dyn["l"] = float(nominal.l) * float(cable_length_scale)
    needs_hdss = any(t.start_type == "hdss" for t in tracks)
    hdss_cfg = base.hdss if needs_hdss else dataclasses.replace(base.hdss, hdss_fraction=0.0)
    try:
        return base.replace(randomize={}, dynamics=dyn, hdss=hdss_cfg)
    except ValueError as e:
        raise EvalError(str(e)) from None


# ============================================================================ tracks
def random_tracks(count: int, n_waypoints: int = 10, config: Optional[EnvConfig] = None,
                  seed: int = 0) -> list[tr.Track]:
    """``count`` random tracks of ``n_waypoints`` from the training sampler (SPEC §7).

    Track ``i`` equals ``tracks.random_track(jax.random.fold_in(PRNGKey(seed), i),
    n_waypoints, config)`` (tested); drawn in one vmapped program instead of ``count``
    eager calls. Hover start 1 m behind the first waypoint (the env raises it where the
    payload would hang less than 0.2 m above the floor, ``env.hover_start``), time limit
    ``config.episode_length_s``.
    """
    if count <= 0 or n_waypoints <= 0:
        raise EvalError(f"--num-tracks and --num-waypoints must be positive, got {count}, {n_waypoints}")
    config = config if config is not None else EnvConfig()
    sp = tr.SamplerParams.from_config(config)
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(seed), i))(jnp.arange(count))
    pos, rot = jax.jit(jax.vmap(lambda k: tr.random_track_arrays(k, n_waypoints, sp)))(keys)
    pos, rot = np.asarray(pos, float), np.asarray(rot, float)
    return [tr.sampled_track(pos[i], rot[i], config, f"random-s{seed}-{i:03d}") for i in range(count)]


# Sampler options that are not in the paper (training aids); the paper's random tracks leave them off.
_TRAINING_ONLY_SAMPLER = {"wp_min_separation": 0.0, "wp_height_inverted_lo": None, "wp_inverted_max_drop": None,
                          "wp_tilt_share": 0.0, "wp_ahead_share": 0.0}
# The rest of the random-track protocol: SPEC §7's offsets and heights, and this project's
# choices where the paper gives none (inverted share, region, heading noise, the 10 s limit).
# Fixed at EnvConfig's defaults, so that a run trained on other values is still evaluated on
# the same tracks as every other policy.
_PROTOCOL_FIELDS = ("wp_offset_xy", "wp_height", "wp_region_xy", "p_inverted", "heading_noise_deg",
                    "episode_length_s")


def paper_sampler(config: EnvConfig) -> EnvConfig:
    """``config`` with the random-track sampler and time limit of the evaluation protocol: the
    options that are not in the paper off, the others at ``EnvConfig``'s defaults, so that
    random evaluation tracks are the same whatever a policy was trained on."""
    protocol = EnvConfig()
    return dataclasses.replace(config, **_TRAINING_ONLY_SAMPLER,
                               **{k: getattr(protocol, k) for k in _PROTOCOL_FIELDS})


def resolve_tracks(spec: str, num_tracks: int = 200, num_waypoints: int = 10, seed: int = 0,
                   config: Optional[EnvConfig] = None, run_sampler: bool = False) -> list[tr.Track]:
    """``random`` -> ``num_tracks`` random tracks (the paper's sampler, or with
    ``run_sampler`` the run's own options as in ``config``); a named track; or a JSON track file."""
    config = config if config is not None else EnvConfig()
    if spec == "random":
        return random_tracks(num_tracks, num_waypoints, config if run_sampler else paper_sampler(config), seed)
    key = spec.lower().replace("-", "_").replace(" ", "_")
    if key in tr.NAMED_TRACKS:
        return [tr.named_track(key)]
    if os.path.isfile(spec):
        try:
            return [tr.load_track(spec, config.workspace_lo, config.workspace_hi)]
        except tr.TrackFileError as e:
            raise EvalError(str(e)) from None
        except (OSError, UnicodeDecodeError) as e:
            raise EvalError(f"{spec}: cannot read the track file ({type(e).__name__}: {e})") from None
    if os.path.exists(spec):
        raise EvalError(f"--track {spec!r}: not a file")
    raise EvalError(f"--track {spec!r}: not a named track ({', '.join(tr.NAMED_TRACKS)}), not an existing "
                    f"JSON file, and not 'random'")


# ============================================================================ the compiled flight
@struct.dataclass
class FlightStats:
    """Per-env statistics accumulated while its episode runs (every field has a leading
    batch axis B; N = waypoints of the track)."""

    active: jax.Array  # (B,) bool, the episode has not ended yet
    steps: jax.Array  # (B,) int32, steps of the episode
    passed: jax.Array  # (B,) int32, waypoints traversed
    completed: jax.Array  # (B,) bool, the last waypoint was traversed
    crashed: jax.Array  # (B,) bool, left the workspace or became non-finite
    timed_out: jax.Array  # (B,) bool, ended by the time limit
    cause: jax.Array  # (B, 5) float, CRASH_CAUSES flags on the crash step
    completion_time: jax.Array  # (B,) s, NaN unless completed
    speed_sum: jax.Array  # (B,) m/s, sum of |v_q| after each step
    speed_max: jax.Array  # (B,) m/s
    above_time: jax.Array  # (B,) s, payload above the rotor plane (z_l^B > 0)
    slack_time: jax.Array  # (B,) s, cable slack
    ret: jax.Array  # (B,) undiscounted return
    gate_time: jax.Array  # (B, N) s, time of each gate's traversal (NaN: not passed)
    gate_att: jax.Array  # (B, N) deg, theta_err at the traversal (NaN: not passed)
    gate_min_dist: jax.Array  # (B, N) m, closest approach while the gate was current
    gate_closest_att: jax.Array  # (B, N) deg, theta_err at that closest approach


@struct.dataclass
class Recording:
    """States before each step, time-major ``(T + 1, B, ...)``; ``valid`` marks the steps of
    the episode (index ``t`` is the state at time ``t * dt``)."""

    x_q: jax.Array  # (T+1, B, 3) m
    x_l: jax.Array  # (T+1, B, 3) m
    rot: jax.Array  # (T+1, B, 3, 3) R_B^W
    speed: jax.Array  # (T+1, B) m/s, |v_q|
    taut: jax.Array  # (T+1, B) bool
    valid: jax.Array  # (T+1, B) bool


def _init_stats(batch: int, n_wp: int) -> FlightStats:
    f = lambda *s: jnp.zeros(s, jnp.float32)  # noqa: E731
    nan = lambda *s: jnp.full(s, jnp.nan, jnp.float32)  # noqa: E731
    return FlightStats(
        active=jnp.ones((batch,), bool), steps=jnp.zeros((batch,), jnp.int32),
        passed=jnp.zeros((batch,), jnp.int32), completed=jnp.zeros((batch,), bool),
        crashed=jnp.zeros((batch,), bool), timed_out=jnp.zeros((batch,), bool), cause=f(batch, 5),
        completion_time=nan(batch), speed_sum=f(batch), speed_max=f(batch), above_time=f(batch),
        slack_time=f(batch), ret=f(batch), gate_time=nan(batch, n_wp), gate_att=nan(batch, n_wp),
        gate_min_dist=jnp.full((batch, n_wp), jnp.inf, jnp.float32), gate_closest_att=nan(batch, n_wp),
    )


def _update_stats(stats: FlightStats, s_prev, st1, t: jax.Array, dt: float) -> FlightStats:
    """Fold one step of the batch (``s_prev``: AsterState before it, ``st1``: brax State
    after it) into the statistics of the envs still active."""
    m = st1.metrics
    act = stats.active
    on = lambda k: (m[k] > 0.5) & act  # noqa: E731
    n_wp = stats.gate_time.shape[1]
    gate = (jnp.arange(n_wp)[None, :] == s_prev.n_traversed[:, None])  # (B, N) current gate
    trav = on("traversals")
    hit = gate & trav[:, None]
    d_pre = jnp.linalg.norm(s_prev.sys.x_q - s_prev.wp_pos[:, 0], axis=-1)
    d_now = jnp.where(trav, m["traversal_dist"], jnp.inf)
    att_pre = jnp.rad2deg(jax.vmap(attitude_error)(jax.vmap(so3.quat_to_rot)(s_prev.sys.quat), s_prev.wp_rot[:, 0]))
    use_now = d_now < d_pre
    near = jnp.where(use_now, d_now, d_pre)[:, None]
    near_att = jnp.where(use_now, m["traversal_att_err_deg"], att_pre)[:, None]
    closer = gate & act[:, None] & (near < stats.gate_min_dist)
    crashed = on("crash")
    completed = on("track_completed")
    speed = m["speed_per_step"]
    actf = act.astype(jnp.float32)
    cause = jnp.stack([m[f"crash/{c}"] for c in CRASH_CAUSES], axis=-1)
    return FlightStats(
        active=act & ~(st1.done > 0.5),
        steps=stats.steps + act.astype(jnp.int32),
        passed=stats.passed + trav.astype(jnp.int32),
        completed=stats.completed | completed,
        crashed=stats.crashed | crashed,
        timed_out=stats.timed_out | on("truncated"),
        cause=jnp.where(crashed[:, None], cause, stats.cause),
        completion_time=jnp.where(completed, m["completion_time"], stats.completion_time),
        speed_sum=stats.speed_sum + actf * speed,
        speed_max=jnp.where(act, jnp.maximum(stats.speed_max, speed), stats.speed_max),
        above_time=stats.above_time + actf * m["payload_above_rotor_time"],
        slack_time=stats.slack_time + actf * m["cable_slack_time"],
        ret=stats.ret + actf * st1.reward,
        gate_time=jnp.where(hit, (t + 1).astype(jnp.float32) * dt, stats.gate_time),
        gate_att=jnp.where(hit, m["traversal_att_err_deg"][:, None], stats.gate_att),
        gate_min_dist=jnp.where(closer, near, stats.gate_min_dist),
        gate_closest_att=jnp.where(closer, near_att, stats.gate_closest_att),
    )


def rollout(policy_fn: PolicyFn, env: AsterEnv, state0, n_steps: int, record: bool = False):
    """Fly a batch (``state0``: a vmapped brax State of ``env`` in evaluation mode) for at
    most ``n_steps`` steps with ``action = policy_fn(obs)``; pure and jittable.

    Returns ``(FlightStats, Recording | None)``. Stops early once every episode has ended.
    """
    batch = state0.obs.shape[0]
    n_wp = state0.pipeline_state.track.pos.shape[1]
    step = jax.vmap(env.step)
    act = jax.vmap(policy_fn)
    dt = float(env.dt)

    def snapshot(ps):
        return (ps.sys.x_q, ps.sys.x_l, jax.vmap(so3.quat_to_rot)(ps.sys.quat),
                jnp.linalg.norm(ps.sys.v_q, axis=-1), ps.sys.taut)

    if record:
        z = lambda *s, d=jnp.float32: jnp.zeros((n_steps + 1, batch) + s, d)  # noqa: E731
        rec = Recording(x_q=z(3), x_l=z(3), rot=z(3, 3), speed=z(), taut=z(d=bool), valid=z(d=bool))
    else:
        rec = None

    def write(rec, t, ps, valid):
        if rec is None:
            return None
        x_q, x_l, rot, speed, taut = snapshot(ps)
        return Recording(x_q=rec.x_q.at[t].set(x_q), x_l=rec.x_l.at[t].set(x_l), rot=rec.rot.at[t].set(rot),
                         speed=rec.speed.at[t].set(speed), taut=rec.taut.at[t].set(taut),
                         valid=rec.valid.at[t].set(valid))

    def cond(carry):
        t, _, stats, _ = carry
        return (t < n_steps) & jnp.any(stats.active)

    def body(carry):
        t, st, stats, rec = carry
        rec = write(rec, t, st.pipeline_state, stats.active)
        a = act(st.obs)
        st1 = step(st, a)
        stats = _update_stats(stats, st.pipeline_state, st1, t, dt)
        return t + 1, st1, stats, rec

    carry = (jnp.zeros((), jnp.int32), state0, _init_stats(batch, n_wp), rec)
    _, _, stats, rec = jax.lax.while_loop(cond, body, carry)
    stats = stats.replace(gate_min_dist=jnp.where(jnp.isinf(stats.gate_min_dist), jnp.nan, stats.gate_min_dist))
    return stats, rec


_RUNNERS: dict = {}


def _runner(policy_fn: PolicyFn, env_config: EnvConfig, template: tr.Track, n_steps: int, record: bool):
    """The jitted ``keys, TrackArrays -> (FlightStats, Recording)`` (cached per policy,
    config, waypoint count, horizon and record flag)."""
    key = (id(policy_fn), env_config, template.n_waypoints, n_steps, record)
    if key not in _RUNNERS:
        env = AsterEnv(env_config, track=template)

        def run(keys, track_arrays):
            state0 = jax.vmap(env.reset_with_track)(keys, track_arrays)
            return rollout(policy_fn, env, state0, n_steps, record)

        if len(_RUNNERS) > 32:
            _RUNNERS.clear()
        _RUNNERS[key] = (policy_fn, jax.jit(run))  # keeps policy_fn alive: its id stays unique
    return _RUNNERS[key][1]


# ============================================================================ results
@dataclasses.dataclass
class Flight:
    """One track's recorded flight (host, numpy), ``n`` states at ``t = 0, dt, ...``."""

    t: np.ndarray  # (n,) s
    x_q: np.ndarray  # (n, 3) m
    x_l: np.ndarray  # (n, 3) m
    rot: np.ndarray  # (n, 3, 3) R_B^W
    speed: np.ndarray  # (n,) m/s
    taut: np.ndarray  # (n,) bool


@dataclasses.dataclass
class EvalResult:
    """Per-track metrics (``metrics[i]`` is a dict for ``tracks[i]``, see the module
    docstring), the env config flown, and the recorded flights when asked for."""

    tracks: list
    metrics: list
    config: EnvConfig
    flights: Optional[list] = None  # list[Flight] (record=True)
    wall_s: float = 0.0

    def summary(self) -> dict:
        return summarize(self.metrics)


def _metrics_of(i: int, track: tr.Track, stats: dict, dt: float) -> dict:
    steps = int(stats["steps"][i])
    cause = [c for c, f in zip(CRASH_CAUSES, stats["cause"][i]) if f > 0.5]
    completed, crashed = bool(stats["completed"][i]), bool(stats["crashed"][i])
    fl = lambda x: None if not np.isfinite(x) else round(float(x), 4)  # noqa: E731
    return {
        "track": track.name,
        "n_waypoints": track.n_waypoints,
        "n_inverted": int(np.sum(track.inverted)),
        "waypoints_passed": int(stats["passed"][i]),
        "completed": completed,
        "success": completed and not crashed,
        "crashed": crashed,
        "crash_cause": "+".join(cause) if crashed else "",
        "timed_out": bool(stats["timed_out"][i]),
        "completion_time_s": fl(stats["completion_time"][i]),
        "flight_time_s": round(steps * dt, 4),
        "avg_speed_mps": fl(stats["speed_sum"][i] / max(steps, 1)),
        "max_speed_mps": fl(stats["speed_max"][i]),
        "payload_above_rotor_s": fl(stats["above_time"][i]),
        "cable_slack_s": fl(stats["slack_time"][i]),
        "return": fl(stats["ret"][i]),
        "gate_inverted": [bool(x) for x in track.inverted],
        "gate_time_s": [fl(v) for v in stats["gate_time"][i]],
        "gate_att_err_deg": [fl(v) for v in stats["gate_att"][i]],
        "gate_min_dist_m": [fl(v) for v in stats["gate_min_dist"][i]],
        "gate_closest_att_err_deg": [fl(v) for v in stats["gate_closest_att"][i]],
    }


def evaluate_tracks(policy_fn: PolicyFn, tracks: Sequence[tr.Track], env_config: Optional[EnvConfig] = None,
                    *, seed: int = 0, keys: Optional[jax.Array] = None, record: bool = False) -> EvalResult:
    """Fly every track once with ``policy_fn`` (observation (37,) -> action (4,), e.g. a
    ``train.Policy``) in ``env_config`` (default: ``eval_env_config()``; used as given).

    Tracks with the same number of waypoints fly together in one batch (one compiled
    program per waypoint count). Env ``i`` is reset with ``keys[i]`` (default
    ``fold_in(PRNGKey(seed), i)``; the key only matters for HDSS starts). Deterministic.
    """
    tracks = list(tracks)
    if not tracks:
        raise EvalError("no tracks to evaluate")
    cfg = env_config if env_config is not None else eval_env_config(tracks=tracks)
    if keys is None:
        keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(seed), i))(jnp.arange(len(tracks)))
    keys = jnp.asarray(keys)
    t0 = time.perf_counter()
    metrics: list = [None] * len(tracks)
    flights: list = [None] * len(tracks)
    dt = cfg.dt
    groups: dict[int, list[int]] = {}
    for i, t in enumerate(tracks):
        t.check_workspace(cfg.workspace_lo, cfg.workspace_hi)
        groups.setdefault(t.n_waypoints, []).append(i)
    for idx in groups.values():
        group = [tracks[i] for i in idx]
        n_steps = max(max(1, int(round(t.time_limit_s / dt))) for t in group)
        run = _runner(policy_fn, cfg, group[0], n_steps, record)
        stats, rec = run(keys[np.asarray(idx)], tr.stack_tracks(group))
        stats = jax.tree_util.tree_map(np.asarray, jax.device_get(stats))
        stats = {f.name: getattr(stats, f.name) for f in dataclasses.fields(stats)}
        rec = jax.device_get(rec) if rec is not None else None
        for j, i in enumerate(idx):
            metrics[i] = _metrics_of(j, tracks[i], stats, dt)
            if rec is not None:
                n = max(int(stats["steps"][j]), 1)
                flights[i] = Flight(t=np.arange(n) * dt, x_q=np.asarray(rec.x_q[:n, j]), x_l=np.asarray(rec.x_l[:n, j]),
                                    rot=np.asarray(rec.rot[:n, j]), speed=np.asarray(rec.speed[:n, j]),
                                    taut=np.asarray(rec.taut[:n, j]))
    return EvalResult(tracks=tracks, metrics=metrics, config=cfg, flights=flights if record else None,
                      wall_s=time.perf_counter() - t0)


def summarize(metrics: Sequence[dict]) -> dict:
    """Success rate, mean completion time of the successful tracks, crash causes."""
    n = len(metrics)
    ok = [m for m in metrics if m["success"]]
    causes: dict[str, int] = {}
    for m in metrics:
        if m["crashed"]:
            for c in m["crash_cause"].split("+"):
                causes[c] = causes.get(c, 0) + 1
    mean = lambda xs: float(np.mean(xs)) if xs else float("nan")  # noqa: E731
    return {
        "tracks": n,
        "successes": len(ok),
        "success_rate": len(ok) / n if n else float("nan"),
        "mean_completion_time_s": mean([m["completion_time_s"] for m in ok]),
        "mean_avg_speed_mps": mean([m["avg_speed_mps"] for m in ok]),
        "mean_max_speed_mps": mean([m["max_speed_mps"] for m in ok]),
        "mean_waypoints_passed": mean([m["waypoints_passed"] for m in metrics]),
        "crashes": sum(m["crashed"] for m in metrics),
        "timeouts": sum(m["timed_out"] for m in metrics),
        "crash_causes": causes,
        "mean_payload_above_rotor_s": mean([m["payload_above_rotor_s"] or 0.0 for m in metrics]),
    }


# ============================================================================ policies
def _find_run_config(path: Path) -> Optional[Path]:
    for p in (path, path.parent, path.parent.parent):
        if (p / "config.json").is_file():
            return p / "config.json"
    return None


def load_eval_policy(path: str | os.PathLike):
    """``(policy, env_config, run_dir)``: ``train.load_policy(path)`` and the env config of
    the run it belongs to (its ``config.json``; ``EnvConfig()`` when there is none)."""
    from aster_jax import train

    path = Path(path)
    if not path.exists():
        raise EvalError(f"{path}: no such policy (expected a run directory, its policy/ folder or a checkpoint)")
    try:
        policy = train.load_policy(path)
    except train.TrainError as e:
        raise EvalError(str(e)) from None
    net = policy.network
    cfg_file = _find_run_config(path.absolute())
    env_config = EnvConfig()
    run_dir = cfg_file.parent if cfg_file is not None else path
    if cfg_file is not None:
        try:
            data = json.loads(cfg_file.read_text())
            if data.get("task", "aster") != "aster":
                raise EvalError(f"{path}: trained on task {data.get('task')!r}, not 'aster'")
            if data.get("env"):
                env_config = EnvConfig.from_dict(data["env"])
        except (json.JSONDecodeError, ValueError, TypeError) as e:
            if isinstance(e, EvalError):
                raise
            raise EvalError(f"{cfg_file}: cannot read the run's env config ({e})") from None
    n_obs = env_config.observation_size
    if (net.observation_size, net.action_size) != (n_obs, 4):
        raise EvalError(f"{path}: the policy maps {net.observation_size} -> {net.action_size} values, not the "
                        f"ASTER task's {n_obs} -> 4 of its run's env config (trained on another task?)")
    return policy, env_config, run_dir


# ============================================================================ reports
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
            f"{s['mean_waypoints_passed']:.2f}, crashes {s['crashes']} ({causes}), timeouts {s['timeouts']}")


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


# ============================================================================ CLI
def add_eval_arguments(p: argparse.ArgumentParser) -> None:
    """Arguments of ``aster-jax eval``."""
    p.add_argument("policy", metavar="POLICY", help="run directory, its policy/ folder, or a checkpoint folder")
    p.add_argument("--track", action="append", default=None, metavar="NAME|FILE|random",
                   help=f"track to fly: a named track ({', '.join(tr.NAMED_TRACKS)}), a JSON track file, or "
                        "'random' (--num-tracks random tracks from the paper's sampler, SPEC §7); "
                        "repeatable (default: ribbon)")
    p.add_argument("--run-sampler", action="store_true",
                   help="draw random tracks with the run's own sampler options and time limit (env.p_inverted, "
                        "wp_*, heading_noise_deg, episode_length_s) instead of the evaluation protocol's")
    p.add_argument("--num-tracks", type=int, default=200, help="random tracks to fly (default 200, the paper's)")
    p.add_argument("--num-waypoints", type=int, default=10, help="waypoints per random track (default 10)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random tracks (default 0)")
    p.add_argument("--payload-mass-scale", type=float, default=1.0,
                   help="payload mass as a multiple of the nominal one (Table III: 0.6 .. 1.4)")
    p.add_argument("--cable-length-scale", type=float, default=1.0,
                   help="cable length as a multiple of the nominal one (Table III: 0.6 .. 1.4)")
    p.add_argument("--time-limit", type=float, default=None, metavar="S",
                   help="seconds each track may take, for every track flown (default: the track's own; "
                        "random tracks: 10 s, EnvConfig's episode_length_s; with --run-sampler the run's own)")
    p.add_argument("--out", default=None, help="output folder (default: RUN_DIR/eval)")
    p.add_argument("--no-figure", action="store_true", help="write no figures")
    p.add_argument("--plot-tracks", type=int, default=1, help="random tracks to draw (default: the first)")
    p.add_argument("--animate", action="store_true", help="also write a GIF of each drawn flight (needs pillow)")
    p.add_argument("--keyframe-dt", type=float, default=0.25, help="seconds between keyframes in the figure")


def run_eval(args: argparse.Namespace) -> int:
    """``aster-jax eval``: fly, print a summary, write report.md, metrics.csv/json, figures."""
    try:
        return _run_eval(args)
    except EvalError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


def _run_eval(args: argparse.Namespace) -> int:
    from aster_jax import plots

    if args.num_tracks <= 0 or args.num_waypoints <= 0:
        raise EvalError("--num-tracks and --num-waypoints must be positive")
    if not (args.keyframe_dt > 0):
        raise EvalError("--keyframe-dt must be positive")
    if args.time_limit is not None and not (0 < args.time_limit < float("inf")):
        raise EvalError(f"--time-limit must be a positive number of seconds, got {args.time_limit}")
    specs = args.track or ["ribbon"]
    policy, base_cfg, run_dir = load_eval_policy(args.policy)
    tracks: list[tr.Track] = []
    for spec in specs:
        tracks += resolve_tracks(spec, args.num_tracks, args.num_waypoints, args.seed, base_cfg, args.run_sampler)
    if args.time_limit is not None:
        tracks = [dataclasses.replace(t, time_limit_s=float(args.time_limit)) for t in tracks]
    cfg = eval_env_config(base_cfg, args.payload_mass_scale, args.cable_length_scale, tracks)
    out = Path(args.out) if args.out else Path(run_dir) / "eval"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise EvalError(f"--out {out}: cannot create the folder ({e})") from None
    n_random = sum(1 for t in tracks if t.name.startswith("random-"))
    drawn = [i for i, t in enumerate(tracks) if not t.name.startswith("random-")]
    drawn += [i for i, t in enumerate(tracks) if t.name.startswith("random-")][:max(args.plot_tracks, 0)]
    want_fig = not args.no_figure
    result = evaluate_tracks(policy, tracks, cfg, seed=args.seed, record=want_fig)

    limit = f"   time limit {args.time_limit:g} s" if args.time_limit is not None else ""
    print(f"policy: {args.policy}   payload mass x{args.payload_mass_scale:g}, cable length x{args.cable_length_scale:g}"
          f"{limit}   ({len(tracks)} track(s), {result.wall_s:.1f} s)")
    shown = [m for m in result.metrics if not m["track"].startswith("random-")]
    if n_random:
        shown += [m for m in result.metrics if m["track"].startswith("random-")][:5]
    print(f"{'track':<18}{'passed':>8}  {'result':<24}{'time s':>8}{'avg m/s':>9}{'max m/s':>9}{'above s':>9}")
    for m in shown:
        print(f"{m['track']:<18}{m['waypoints_passed']:>4}/{m['n_waypoints']:<3}  {result_line(m):<24}"
              f"{_fmt(m['completion_time_s']):>8}{_fmt(m['avg_speed_mps']):>9}{_fmt(m['max_speed_mps']):>9}"
              f"{_fmt(m['payload_above_rotor_s']):>9}")
    if n_random > 5:
        print(f"... ({n_random - 5} more random tracks in metrics.csv)")
    summary = summarize(result.metrics)
    if n_random:
        summary_r = summarize([m for m in result.metrics if m["track"].startswith("random-")])
        print(f"random ({n_random} tracks, {args.num_waypoints} waypoints, seed {args.seed}): {summary_line(summary_r)}")
    else:
        summary_r = None

    figures = []
    if want_fig:
        for i in drawn:
            f = out / f"{tracks[i].name}_3d.png"
            plots.plot_flight_3d(result.flights[i], tracks[i], path=f, keyframe_dt=args.keyframe_dt,
                                 title=f"{tracks[i].name}: {result_line(result.metrics[i])}")
            figures.append(f)
            if args.animate:
                g = out / f"{tracks[i].name}.gif"
                msg = plots.animate_flight(result.flights[i], tracks[i], g)
                if msg:
                    print(msg)
                else:
                    figures.append(g)

    clean = result.metrics
    write_csv(out / "metrics.csv", clean)
    with open(out / "metrics.json", "w") as fh:
        json.dump({"policy": str(args.policy), "payload_mass_scale": args.payload_mass_scale,
                   "cable_length_scale": args.cable_length_scale, "seed": args.seed, "summary": summary,
                   "random_summary": summary_r, "tracks": clean}, fh, indent=2)
    md = [f"# Evaluation of `{args.policy}`", "", f"Command: `{command_line()}`", "",
          f"Payload mass x{args.payload_mass_scale:g} ({float(cfg.dynamics_params().m_l) * 1e3:.1f} g), cable length "
          f"x{args.cable_length_scale:g} ({float(cfg.dynamics_params().l):.3f} m); deterministic action; "
          f"domain randomisation off.", "", f"Time limit: {limits_line(tracks, args.time_limit)}.", ""]
    if summary_r:
        md += [f"Random tracks ({n_random}, {args.num_waypoints} waypoints, seed {args.seed}): {summary_line(summary_r)}", ""]
    md += [track_report([m for m in result.metrics if not m["track"].startswith("random-")] or result.metrics[:20])]
    md += ["", "Figures: " + (", ".join(f"`{f.name}`" for f in figures) or "none")]
    (out / "report.md").write_text("\n".join(md) + "\n")
    print(f"wrote {out / 'report.md'}, {out / 'metrics.csv'}, {out / 'metrics.json'}"
          + (f", {len(figures)} figure(s)" if figures else ""))
    return 0
