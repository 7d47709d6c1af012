"""Evaluation: fly tracks deterministically with a policy and measure each flight (paper III, IV).

Owns the evaluation protocol (the deterministic action ``tanh(mean)``, nominal physical
parameters unless a variation is asked for, the paper's random 10-waypoint tracks) and the
per-track metrics; ``report.evaluate_policy`` writes them for ``aster-jax eval``.
It must not change the environment, the dynamics or the learner: it flies ``env.AsterEnv``
in evaluation mode (``reset_with_track``) and reads the env's per-step ``metrics``.
Figures are drawn by ``plots.py``.

Public API
----------
``evaluate_tracks(policy_fn, tracks, env_config, ...) -> EvalResult``   the library entry
``report.evaluate_policy(policy, tracks, ...)``   a saved policy: fly, write report.md,
                                 metrics.csv/json and figures (``aster-jax eval``; report.py)
``eval_env_config(base, payload_mass_scale, cable_length_scale, tracks)``  the eval env
``random_tracks(count, n_waypoints, config, seed)``   random tracks (the protocol's by default)
``protocol_config(config)``      ``config`` with the protocol's sampler and time limit
``resolve_tracks(spec, ...)``    ``NAME`` | ``FILE`` | ``random`` -> list of ``tracks.Track``
``rollout(policy_fn, env, state0, n_steps, record)``   the compiled flight (below)
``summarize(metrics)``           success rate, mean completion time, crash causes, gate kinds
``Validation(network, env_config, count, seed)``   a fixed set of the protocol's random tracks
                                 flown by given weights (training's periodic evaluation)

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

By gate kind (``summarize``, over all tracks): ``inverted_from_flight`` counts the inverted
gates whose gate before was an upright one that the policy passed itself (``reached``) and
how many of them it passed (``passed``): the entry into inverted flight from flight, the
heart of the task; ``inverted_first`` counts inverted first gates (flown from the hover start).
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from typing import Callable, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from aster_jax import so3
from aster_jax import sampler as smp
from aster_jax import tracks as tr
from aster_jax.catalog import unknown_track
from aster_jax.config import EnvConfig, EpisodeConfig
from aster_jax.env import AsterEnv, attitude_error

CRASH_CAUSES = ("quad_ground", "quad_wall", "payload_ground", "payload_wall", "nonfinite")
TABLE2_TRACKS = ("ribbon", "croissant", "multi_heading")
LOOP_TRACKS = ("single_loop", "double_loops")

PolicyFn = Callable[[jax.Array], jax.Array]  # observation (37,) or (38,) -> action (4,) in [-1, 1]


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
        return dataclasses.replace(base, randomize={}, dynamics=dyn, hdss=hdss_cfg)
    except ValueError as e:
        raise EvalError(str(e)) from None


# ============================================================================ tracks
def random_tracks(count: int, n_waypoints: int = 10, config: Optional[EnvConfig] = None,
                  seed: int = 0) -> list[tr.Track]:
    """``count`` random tracks of ``n_waypoints`` from ``config``'s sampler (default: the
    protocol's, ``EnvConfig()``), time limit ``config.episode.length_s``.

    Track ``i`` equals ``tracks.random_track(jax.random.fold_in(PRNGKey(seed), i),
    n_waypoints, config.sampler, ...)`` (tested); drawn in one vmapped program. Hover start 1 m
    behind the first waypoint (the env raises it where the payload would hang less than 0.2 m
    above the floor, ``env.hover_start``).
    """
    if count <= 0 or n_waypoints <= 0:
        raise EvalError(f"--num-tracks and --num-waypoints must be positive, got {count}, {n_waypoints}")
    config = config if config is not None else EnvConfig()
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(seed), i))(jnp.arange(count))
    pos, rot = jax.jit(jax.vmap(lambda k: smp.sample_waypoints(k, n_waypoints, config.sampler)))(keys)
    pos, rot = np.asarray(pos, float), np.asarray(rot, float)
    ep = config.episode
    return [tr.sampled_track(pos[i], rot[i], ep.length_s, f"random-s{seed}-{i:03d}", ep.workspace_lo, ep.workspace_hi)
            for i in range(count)]


def protocol_config(config: EnvConfig) -> EnvConfig:
    """``config`` with the evaluation protocol's random-track sampler and time limit (the
    defaults of ``SamplerConfig`` and ``EpisodeConfig.length_s``), so that random evaluation
    tracks are the same whatever a policy was trained on."""
    episode = dataclasses.replace(config.episode, length_s=EpisodeConfig().length_s)
    return dataclasses.replace(config, sampler=smp.SamplerConfig(), episode=episode)


def resolve_tracks(spec: str, num_tracks: int = 200, num_waypoints: int = 10, seed: int = 0,
                   config: Optional[EnvConfig] = None, run_sampler: bool = False) -> list[tr.Track]:
    """``random`` -> ``num_tracks`` random tracks (the paper's sampler, or with
    ``run_sampler`` the run's own options as in ``config``); a named track; or a JSON track file."""
    config = config if config is not None else EnvConfig()
    if spec == "random":
        return random_tracks(num_tracks, num_waypoints, config if run_sampler else protocol_config(config), seed)
    key = spec.lower().replace("-", "_").replace(" ", "_")
    if key in tr.NAMED_TRACKS:
        return [tr.named_track(key)]
    if os.path.isfile(spec):
        try:
            return [tr.load_track(spec, config.episode.workspace_lo, config.episode.workspace_hi)]
        except tr.TrackFileError as e:
            raise EvalError(str(e)) from None
        except (OSError, UnicodeDecodeError) as e:
            raise EvalError(f"{spec}: cannot read the track file ({type(e).__name__}: {e})") from None
    if os.path.exists(spec):
        raise EvalError(f"--track {spec!r}: not a file")
    raise EvalError(unknown_track(spec))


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
    """Fly every track once with ``policy_fn`` (observation (env_config.observation_size,) ->
    action (4,), e.g. a ``rundir.Policy``) in ``env_config`` (default: ``eval_env_config()``; used as given).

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
        t.check_workspace(cfg.episode.workspace_lo, cfg.episode.workspace_hi)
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
    """Success rate, mean completion time of the successful tracks, crash causes, and the
    pass counts by gate kind (``gate_kinds``)."""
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
        **gate_kinds(metrics),
    }


def gate_kinds(metrics: Sequence[dict]) -> dict:
    """Gates reached and passed, by kind: ``inverted_from_flight`` (an inverted gate whose gate
    before was an upright one the policy passed), ``upright_from_flight``, ``after_inverted``
    (any gate after a passed inverted one) and ``inverted_first`` (an inverted first gate,
    flown from the hover start). A gate is reached when the one before it was passed."""
    out = {k: {"reached": 0, "passed": 0} for k in ("inverted_from_flight", "upright_from_flight",
                                                    "after_inverted", "inverted_first")}
    for m in metrics:
        inv, passed = m["gate_inverted"], [t is not None for t in m["gate_time_s"]]
        for i, (gate_inv, ok) in enumerate(zip(inv, passed)):
            if i == 0:
                kind = "inverted_first" if gate_inv else None
            elif not passed[i - 1]:
                kind = None
            elif inv[i - 1]:
                kind = "after_inverted"
            else:
                kind = "inverted_from_flight" if gate_inv else "upright_from_flight"
            if kind is not None:
                out[kind]["reached"] += 1
                out[kind]["passed"] += int(ok)
    return out


# ============================================================================ validation during training
class Validation:
    """``count`` of the protocol's random tracks (``protocol_config``, ``seed``), flown by the
    deterministic policy of given weights: one compiled program ``params -> FlightStats``, so
    that a training run can score its current policy every few iterations (``train.py``,
    ``TrainConfig.validation``) as ``aster-jax eval --track random`` would, on fewer tracks."""

    def __init__(self, network, env_config: EnvConfig, count: int, seed: int):
        from aster_jax.networks import make_networks

        cfg = protocol_config(env_config)
        self.tracks = random_tracks(count, 10, cfg, seed)
        self.env_config = eval_env_config(cfg, tracks=self.tracks)
        nets = make_networks(network)
        env = AsterEnv(self.env_config, track=self.tracks[0])
        arrays = tr.stack_tracks(self.tracks)
        keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(seed), i))(jnp.arange(count))
        n_steps = max(1, int(round(cfg.episode.length_s / self.env_config.dt)))

        def run(params):
            state0 = jax.vmap(env.reset_with_track)(keys, arrays)
            stats, _ = rollout(lambda obs: nets.deterministic_action(params, obs), env, state0, n_steps)
            return stats

        self.run = jax.jit(run)

    KEYS = ("eval/success", "eval/waypoints", "eval/completion_time_s", "eval/crashes",
            "eval/inverted_from_flight_passed", "eval/inverted_from_flight_reached", "eval/inverted_first_passed")

    def __call__(self, params) -> dict:
        """``KEYS``: the figures of the weights ``params`` (host arrays or device arrays)."""
        stats = jax.tree_util.tree_map(np.asarray, jax.device_get(self.run(jax.device_get(params))))
        stats = {f.name: getattr(stats, f.name) for f in dataclasses.fields(stats)}
        metrics = [_metrics_of(i, t, stats, self.env_config.dt) for i, t in enumerate(self.tracks)]
        s = summarize(metrics)
        inv = s["inverted_from_flight"]
        values = (s["success_rate"], s["mean_waypoints_passed"], s["mean_completion_time_s"], s["crashes"],
                  inv["passed"], inv["reached"], s["inverted_first"]["passed"])
        return {k: float(v) for k, v in zip(self.KEYS, values)}
