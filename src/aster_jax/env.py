"""The ASTER environment: a brax ``Env`` for ONE quadrotor-cable-payload system.

Owns the task (paper II-B, II-E, SPEC §5, §7): the action mapping, the four reward terms,
the traversal test, workspace termination, the waypoint queue, per-episode domain
randomisation, the auto-reset with a fresh composite (HDSS / hover) seed or, for
``env.roll_seed.share`` of the training resets, a roll seed (``rollseed.py``), and the
evaluation mode that flies a fixed track. The observation's layout is ``observation.py``'s, the
configuration ``config.EnvConfig``'s, the random waypoints ``sampler.py``'s. It must not
integrate physics (``dynamics``), seed states (``hdss``, ``rollseed``) or know about the learner (``ppo``).
Written unbatched; ``jax.vmap`` it.

Public API
----------
``AsterEnv(config, track=None)``  brax ``Env``: ``reset(rng)``, ``step(state, action)``,
                      ``observation_size`` (37, 38 with ``env.obs.height``), ``action_size == 4``;
                      with ``track`` (a ``tracks.Track``) it flies that track (evaluation)
``AsterEnv.reset_with_track(rng, track_arrays)``  evaluation mode with a per-env track
``AsterState``        the env's own state (``brax State.pipeline_state``)
``observe(cfg, state)``, ``observe_system``, ``traversal``, ``reward_target``, ``reward_safe``, ``reward_crash``,
``reward_smooth``, ``outside_workspace``   the pieces, for tests and the expert
``inverted_flight(cfg)``  the states where ``ppo.expert_coef`` applies (``AsterEnv.expert_mask``)
``wrap_for_brax_training(env, ...)``  ``wrap_env_fn`` for ``brax.training.agents.ppo.train``

Episode semantics (docs/CONTRACTS.md): on the step where an episode ends ``done == 1``,
``reward`` is the reward of that final transition, ``info["truncation"] == 1`` (and
``info["time_out"]``, brax's name) iff it ended by the time limit without terminating,
``info["final_obs"]`` is the observation reached before the reset (``== obs`` when not done)
and ``obs`` is already the first observation of a new episode, drawn from a FRESH composite
seed (new waypoints, new randomised parameters) with the env's own key chain.
``info["steps"]`` counts the steps of the current episode (on a done step: the length of
the finished one), as brax's EpisodeWrapper does.

Performance: the reset (an HDSS seed: 2 candidates x 60 back-propagated steps, 6 more for
the ~10 % whose first two fail) and the waypoint resampling run through
``sparse.sparse_cond``, whose vmap rule evaluates them only for the environments that need
them (in chunks of ``EnvConfig.reset_chunk`` of the batch), instead of for every
environment on every step as a ``jnp.where`` auto-reset would; the result equals
``jnp.where(done, reset(key), stepped)`` per environment (tested).

Design choices (not given by the paper): episode time limit 10 s; inverted-waypoint
probability 0.3; the sampler's heading noise and region (``sampler.py``); the training
episode never ends on its own after a traversal; parameters are re-randomised at every
reset (``m_l``, ``l`` +-20 %). Completing the last waypoint of a track is a termination.
"""

from __future__ import annotations

import math
from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np
from aster_jax import _quiet_imports  # noqa: F401,I001 (before brax: keeps stdout clean)
from brax.envs import base as brax_base
from brax.envs.wrappers import training as brax_training
from flax import struct

from aster_jax import dynamics as dyn
from aster_jax import hdss, rollseed, so3
from aster_jax import observation as ob
from aster_jax import sampler as smp
from aster_jax import tracks as tr
from aster_jax.config import EnvConfig
from aster_jax.dynamics import DynamicsParams, SystemState
from aster_jax.sparse import sparse_cond

ACTION_SIZE = 4


# ----------------------------------------------------------------------------- state
@struct.dataclass
class AsterState:
    """The env's own state of ONE system (``brax State.pipeline_state``)."""

    sys: SystemState  # physical state (dynamics.SystemState)
    params: DynamicsParams  # this episode's (randomised) physical parameters
    wp_pos: jax.Array  # (2, 3) m, world: current and next waypoint positions
    wp_rot: jax.Array  # (2, 3, 3) R_T^W of the current and next waypoint
    n_traversed: jax.Array  # () int32, waypoints traversed in this episode (track index)
    prev_action: jax.Array  # (4,) the previous (clipped) action in [-1, 1]
    t: jax.Array  # () int32, steps taken in this episode
    t_limit: jax.Array  # () int32, time limit of this episode in steps
    t_wp: jax.Array  # () int32, episode step of the last traversal (0 before the first)
    rng: jax.Array  # (2,) uint32 PRNG key, this environment's key chain
    is_hdss: jax.Array  # () bool, this episode started from an HDSS seed
    track: Optional[tr.TrackArrays] = None  # evaluation mode: the track being flown


# ----------------------------------------------------------------------------- task pieces
def outside_workspace(x: jax.Array, lo: jax.Array, hi: jax.Array) -> jax.Array:
    """True when the point x (3,) is outside the box [lo, hi]."""
    return jnp.any(x < lo) | jnp.any(x > hi)


def attitude_error(rot_B: jax.Array, wp_rot: jax.Array) -> jax.Array:
    """theta_err (rad): rotation angle of R_B^T = (R_T^W)^T R_B^W (SPEC §2), NaN-safe."""
    return so3.rotation_angle(wp_rot.T @ rot_B)


def plane_crossed(x_prev, x_new, wp_pos, wp_rot) -> jax.Array:
    """``(x_q - x_wp) . x_T`` went from <= 0 before the step to > 0 after it (bool)."""
    x_t = wp_rot[:, 0]
    return (jnp.dot(x_prev - wp_pos, x_t) <= 0.0) & (jnp.dot(x_new - wp_pos, x_t) > 0.0)


def traversal(cfg: EnvConfig, x_prev, x_new, rot_B_new, wp_pos, wp_rot):
    """Traversal of a waypoint during one step (SPEC §2): the plane crossing, with
    ``|x_q - x_wp| < L`` and ``theta_err < eps_theta`` after the step.
    Returns ``(traversed, distance, theta_err)`` (bool, m, rad)."""
    dist = jnp.sqrt(jnp.sum((x_new - wp_pos) ** 2))
    theta = attitude_error(rot_B_new, wp_rot)
    eps = math.radians(cfg.traversal.eps_theta)
    ok = plane_crossed(x_prev, x_new, wp_pos, wp_rot) & (dist < cfg.traversal.L) & (theta < eps)
    return ok, dist, theta


def reward_target(cfg: EnvConfig, traversed, dist, theta_err) -> jax.Array:
    """lambda_1 exp(-sigma_p |dx_q1|) + lambda_2 exp(-sigma_theta theta_err) + C on a
    traversal, else 0."""
    r = cfg.reward
    value = r.lambda_1 * jnp.exp(-r.sigma_p * dist) + r.lambda_2 * jnp.exp(-r.sigma_theta * theta_err) + r.C
    return jnp.where(traversed, value, 0.0)


def reward_safe(cfg: EnvConfig, z_l_body) -> jax.Array:
    """-r_exceed while the payload is above the rotor plane (z_l^B > 0), else 0."""
    return jnp.where(z_l_body > 0.0, -cfg.reward.r_exceed, 0.0)


def reward_crash(cfg: EnvConfig, crashed, stalled=False) -> jax.Array:
    """-r_bound when the quadrotor or the payload left the workspace, -r_stall (r_bound unless
    set) when the episode stalled, else 0."""
    return jnp.where(crashed, -cfg.reward.r_bound, jnp.where(stalled, -cfg.reward.stall_penalty, 0.0))


def reward_smooth(cfg: EnvConfig, action, prev_action) -> jax.Array:
    """-lambda_3 |a_t - a_{t-1}| (Euclidean norm)."""
    d = action - prev_action
    return -cfg.reward.lambda_3 * jnp.sqrt(jnp.sum(d * d))


def observe_system(cfg: EnvConfig, sys: SystemState, wp_pos, wp_rot, a_prev) -> jax.Array:
    """The policy's observation (``observation.layout(cfg.obs)``) of the system ``sys`` flying
    toward ``wp_pos (2, 3)``, ``wp_rot (2, 3, 3)`` after the action ``a_prev``."""
    q = ob.Quantities(x_q=sys.x_q, v_q=sys.v_q, R_B=so3.quat_to_rot(sys.quat), x_l=sys.x_l, v_l=sys.v_l,
                      wp_pos=wp_pos, wp_rot=wp_rot, a_prev=a_prev, z_floor=cfg.episode.workspace_lo[2])
    return ob.observe(cfg.obs, q)


def observe(cfg: EnvConfig, s: AsterState) -> jax.Array:
    """The policy's observation of the env state ``s``."""
    return observe_system(cfg, s.sys, s.wp_pos, s.wp_rot, s.prev_action)


def inverted_flight(cfg: EnvConfig):
    """``obs (..., n) -> bool (...)``, where ``ppo.expert_coef`` clones the expert: the current
    waypoint is inverted (``z_T . z_W < 0``, vec(R_T^W)[8]) or the thrust axis points below
    the horizontal (``z_B . z_W = [R_T^W R_B^T]_22 < 0``); a turn about z_W leaves both
    unchanged, so they read the same in either observation frame."""
    i_rt, i_rbt = ob.index(cfg.obs, "R_T^W"), ob.index(cfg.obs, "R_B^T")

    def mask(obs: jax.Array) -> jax.Array:
        gate_inverted = obs[..., i_rt + 8] < 0.0
        row = obs[..., i_rt + 6:i_rt + 9]  # R_T^W[2, :]
        col = obs[..., i_rbt + 2:i_rbt + 9:3]  # R_B^T[:, 2]
        return gate_inverted | (jnp.sum(row * col, axis=-1) < 0.0)

    return mask


# m, the least height of a hover start's payload above the workspace floor.
HOVER_START_CLEARANCE = 0.2


def hover_start(params: DynamicsParams, pos, yaw, lo) -> SystemState:
    """A track's hover start at ``pos`` facing ``yaw``: upright, at rest, payload ``l`` below,
    raised if need be so that the payload hangs ``HOVER_START_CLEARANCE`` above the floor
    ``lo[2]`` (the cable length is this system's, so longer cables start higher)."""
    pos = jnp.asarray(pos, jnp.float32)
    pos = pos.at[2].set(jnp.maximum(pos[2], lo[2] + params.l + HOVER_START_CLEARANCE))
    return dyn.make_state(params, pos, quat=so3.rot_to_quat(so3.rot_z(yaw)))


def track_start(params: DynamicsParams, wp_pos, wp_rot, lo, hi):
    """Hover 1 m behind the waypoint along its horizontal x_T, facing it (``Track.resolved_start``
    and ``tracks.sampled_track``'s workspace clip, in JAX, then ``hover_start``):
    ``(sys, prev_action)``."""
    heading = wp_rot[:, 0].at[2].set(0.0)
    n = jnp.linalg.norm(heading)
    heading = jnp.where(n > 1e-6, heading / jnp.maximum(n, 1e-6), jnp.array([1.0, 0.0, 0.0]))
    start = jnp.clip(wp_pos - heading, lo + 0.2, hi - 0.2)
    return hover_start(params, start, jnp.arctan2(heading[1], heading[0]), lo), dyn.hover_action(params)


def _finite(sys: SystemState) -> jax.Array:
    leaves = (sys.x_q, sys.v_q, sys.quat, sys.omega, sys.x_l, sys.v_l, sys.thrust)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))


def _select(use, a, b):
    """Pytree ``a`` where ``use`` (a scalar bool) else ``b``, leaf by leaf."""
    return jax.tree_util.tree_map(lambda x, y: jnp.where(use, x, y), a, b)


METRICS = (
    "reward/target", "reward/safe", "reward/crash", "reward/smooth", "reward/shaping", "traversals",
    "inverted_traversals", "traversal_dist", "traversal_att_err_deg", "payload_above_rotor_time",
    "cable_slack_time", "speed_per_step", "crash", "crash/quad_ground", "crash/quad_wall", "crash/payload_ground",
    "crash/payload_wall", "crash/nonfinite", "stalled", "terminated", "truncated", "track_completed",
    "completion_time",
)


# ----------------------------------------------------------------------------- environment
class AsterEnv(brax_base.Env):
    """Quadrotor with a cable-suspended payload flying through attitude-constrained waypoints.

    ``AsterEnv(config)``: training mode, endless random waypoints (SPEC §7), composite
    resets. ``AsterEnv(config, track)``: evaluation mode, flies ``track`` (a ``tracks.Track``
    or ``tracks.TrackArrays``): fixed waypoint sequence, the episode ends after the last
    waypoint (termination, ``metrics["track_completed"] == 1``), a crash or the track's time
    limit; start as the track says (hover before the first waypoint, or an HDSS seed).
    """

    def __init__(self, config: Optional[EnvConfig] = None, track: Any = None):
        self.cfg = config if config is not None else EnvConfig()
        self.nominal = self.cfg.dynamics_params()
        self._spread = dict(self.cfg.randomize)
        self._lo = np.asarray(self.cfg.episode.workspace_lo, np.float32)
        self._hi = np.asarray(self.cfg.episode.workspace_hi, np.float32)
        if isinstance(track, tr.Track):
            track.check_workspace(self.cfg.episode.workspace_lo, self.cfg.episode.workspace_hi)
            track = track.arrays()
        self.track: Optional[tr.TrackArrays] = track
        self.track_mode = track is not None
        self.expert_mask = inverted_flight(self.cfg)
        self._auto_reset = sparse_cond(self._fresh_operand, self.cfg.reset_chunk)
        self._resample = sparse_cond(self._resample_queue, self.cfg.reset_chunk)

    # -- brax Env interface -------------------------------------------------
    @property
    def observation_size(self) -> int:
        return self.cfg.observation_size

    @property
    def action_size(self) -> int:
        return ACTION_SIZE

    @property
    def backend(self) -> str:
        return "aster_jax"

    @property
    def dt(self) -> float:
        return self.nominal.dt

    @property
    def episode_steps(self) -> int:
        """Time limit of a training episode, in steps."""
        return self.cfg.episode_steps

    @staticmethod
    def metric_names() -> tuple:
        return METRICS

    def reset(self, rng: jax.Array) -> brax_base.State:
        """A new episode from a fresh composite seed (training) or the track start."""
        return self._initial_state(*self._fresh(rng, self.track))

    def reset_with_track(self, rng: jax.Array, track: tr.TrackArrays) -> brax_base.State:
        """Evaluation mode: a new episode on ``track`` (one env's ``TrackArrays``; vmap this
        with a batch of tracks from ``tracks.stack_tracks`` to fly one track per env)."""
        if not self.track_mode:
            raise ValueError("reset_with_track needs an AsterEnv built with a track (evaluation mode)")
        return self._initial_state(*self._fresh(rng, track))

    def step(self, state: brax_base.State, action: jax.Array) -> brax_base.State:
        cfg = self.cfg
        s: AsterState = state.pipeline_state
        a = jnp.clip(jnp.nan_to_num(jnp.asarray(action, jnp.float32)), -1.0, 1.0)
        sys1 = dyn.step(s.params, s.sys, a)
        R = so3.quat_to_rot(sys1.quat)

        trav, dist, theta = self.traversal_test(s.sys.x_q, sys1.x_q, R, s.wp_pos[0], s.wp_rot[0])
        z_lB = jnp.dot(R[:, 2], sys1.x_l - sys1.x_q)
        finite = _finite(sys1)
        crashed = outside_workspace(sys1.x_q, self._lo, self._hi) | outside_workspace(sys1.x_l, self._lo, self._hi) \
            | ~finite
        stalled = self._stalled(s, trav, crashed)
        terms = {
            "reward/target": reward_target(cfg, trav, dist, theta),
            "reward/safe": reward_safe(cfg, z_lB),
            "reward/crash": reward_crash(cfg, crashed, stalled),
            "reward/smooth": reward_smooth(cfg, a, s.prev_action),
        }
        if cfg.reward.progress > 0.0:  # static; ``dist`` is already |x_q' - p_wp| for this waypoint
            terms["reward/shaping"] = cfg.reward.progress * (jnp.linalg.norm(s.sys.x_q - s.wp_pos[0]) - dist)
        else:
            terms["reward/shaping"] = jnp.zeros((), jnp.float32)
        reward = (terms["reward/target"] + terms["reward/safe"] + terms["reward/crash"] + terms["reward/smooth"]
                  + terms["reward/shaping"])

        wp_pos, wp_rot, n1, completed = self._advance(s, trav)

        # Episode end.
        t1 = s.t + 1
        terminated = crashed | completed | stalled
        truncated = (t1 >= s.t_limit) & ~terminated
        done = terminated | truncated
        s1 = s.replace(sys=sys1, wp_pos=wp_pos, wp_rot=wp_rot, n_traversed=n1, prev_action=a, t=t1,
                       t_wp=jnp.where(trav, t1, s.t_wp))
        obs1 = observe(cfg, s1)
        s_out, obs_out = self._auto_reset(done, (s.rng, s.track), (s1, obs1))

        f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
        metrics = {k: f32(v) for k, v in terms.items()}
        metrics.update(self._crash_causes(sys1, crashed, finite))
        metrics.update({
            "traversals": f32(trav),
            "inverted_traversals": f32(trav & (s.wp_rot[0][2, 2] < 0.0)),
            "traversal_dist": jnp.where(trav, dist, 0.0),
            "traversal_att_err_deg": jnp.where(trav, jnp.rad2deg(theta), 0.0),
            "payload_above_rotor_time": f32(z_lB > 0.0) * self.dt,
            "cable_slack_time": f32(~sys1.taut) * self.dt,
            "speed_per_step": jnp.sqrt(jnp.sum(sys1.v_q ** 2)),
            "stalled": f32(stalled), "terminated": f32(terminated), "truncated": f32(truncated),
            "track_completed": f32(completed),
            "completion_time": jnp.where(completed, f32(t1) * self.dt, 0.0),
        })
        info = dict(state.info)
        info.update(truncation=f32(truncated), time_out=f32(truncated), final_obs=obs1, steps=f32(t1))
        return state.replace(pipeline_state=s_out, obs=obs_out, reward=f32(reward), done=f32(done),
                             metrics=metrics, info=info)

    # -- internals ------------------------------------------------------------
    def _advance(self, s: AsterState, trav):
        """The waypoint queue after a step: ``(wp_pos, wp_rot, n_traversed, completed)``; the
        track's next waypoints (track mode) or a fresh sampled one after a traversal."""
        n1 = s.n_traversed + trav.astype(jnp.int32)
        if self.track_mode:
            n_wp = s.track.pos.shape[0]
            i, j = jnp.minimum(n1, n_wp - 1), jnp.minimum(n1 + 1, n_wp - 1)
            wp_pos = jnp.stack([s.track.pos[i], s.track.pos[j]])
            wp_rot = jnp.stack([s.track.rot[i], s.track.rot[j]])
            return wp_pos, wp_rot, n1, trav & (n1 >= n_wp)
        wp_pos, wp_rot = self._resample(trav, (s.rng, s.n_traversed, s.wp_pos, s.wp_rot), (s.wp_pos, s.wp_rot))
        return wp_pos, wp_rot, n1, jnp.zeros((), bool)

    def _crash_causes(self, sys1: SystemState, crashed, finite) -> dict:
        """``crash`` and its five causes (float32 flags) after a step."""
        f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
        lo, hi = self._lo, self._hi
        return {
            "crash": f32(crashed),
            "crash/quad_ground": f32(sys1.x_q[2] < lo[2]),
            "crash/quad_wall": f32(jnp.any(sys1.x_q[:2] < lo[:2]) | jnp.any(sys1.x_q > hi)),
            "crash/payload_ground": f32(sys1.x_l[2] < lo[2]),
            "crash/payload_wall": f32(jnp.any(sys1.x_l[:2] < lo[:2]) | jnp.any(sys1.x_l > hi)),
            "crash/nonfinite": f32(~finite),
        }

    def _stalled(self, s: AsterState, trav, crashed) -> jax.Array:
        """The training stall limit (``EpisodeConfig.waypoint_timeout_s``): no traversal for
        that long (never in evaluation mode)."""
        limit = self.cfg.episode.waypoint_timeout_s
        if limit is None or self.track_mode:  # static
            return jnp.zeros((), bool)
        return ~trav & (s.t + 1 - s.t_wp >= int(round(limit / self.dt))) & ~crashed

    def _initial_state(self, s: AsterState, obs: jax.Array) -> brax_base.State:
        zero = jnp.zeros((), jnp.float32)
        metrics = {k: zero for k in METRICS}
        info = {"truncation": zero, "time_out": zero, "final_obs": obs, "steps": zero}
        return brax_base.State(pipeline_state=s, obs=obs, reward=zero, done=zero, metrics=metrics, info=info)

    def _fresh_operand(self, operand):
        rng, track = operand
        return self._fresh(rng, track)

    def _params(self, key) -> DynamicsParams:
        return dyn.randomize(key, self.nominal, self._spread) if self._spread else self.nominal

    def _fresh(self, rng: jax.Array, track: Optional[tr.TrackArrays]):
        """(AsterState, obs) of a new episode; consumes this env's key ``rng``."""
        k_next, k_par, k_seed, k_wp = jax.random.split(rng, 4)
        params = self._params(k_par)
        if track is not None:
            sys, a_prev, wp_pos, wp_rot, is_hdss, t_limit = self._track_start(params, k_seed, track)
        else:
            sys, a_prev, wp_pos, wp_rot, is_hdss = self._training_start(params, k_seed, k_wp)
            t_limit = jnp.asarray(self.episode_steps, jnp.int32)
        s = AsterState(
            sys=sys, params=params, wp_pos=wp_pos.astype(jnp.float32), wp_rot=wp_rot.astype(jnp.float32),
            n_traversed=jnp.zeros((), jnp.int32), prev_action=jnp.clip(a_prev, -1.0, 1.0).astype(jnp.float32),
            t=jnp.zeros((), jnp.int32), t_limit=t_limit, t_wp=jnp.zeros((), jnp.int32), rng=k_next,
            is_hdss=is_hdss, track=track)
        return s, observe(self.cfg, s)

    def _track_start(self, params, k_seed, track: tr.TrackArrays):
        """An evaluation track's start: hover as the file says, or an HDSS seed."""
        lo, hi = jnp.asarray(self._lo), jnp.asarray(self._hi)
        n_wp = track.pos.shape[0]
        j = min(1, n_wp - 1)
        wp_pos = jnp.stack([track.pos[0], track.pos[j]])
        wp_rot = jnp.stack([track.rot[0], track.rot[j]])
        hover = hover_start(params, track.start_pos, track.start_yaw, lo)
        hover_a = dyn.hover_action(params)
        if self.cfg.hdss.hdss_fraction > 0.0:
            seed = hdss.seed_state(k_seed, params, wp_pos[0], wp_rot[0], self.cfg.hdss, lo, hi)
            use = jnp.asarray(track.start_hdss, bool)
            sys, a_prev = _select(use, seed.state, hover), jnp.where(use, seed.action, hover_a)
        else:  # a config without HDSS (hdss_fraction == 0) always starts from hover
            use, sys, a_prev = jnp.zeros((), bool), hover, hover_a
        t_limit = jnp.maximum(jnp.round(track.time_limit / self.dt), 1).astype(jnp.int32)
        return sys, a_prev, wp_pos, wp_rot, use, t_limit

    def _training_start(self, params, k_seed, k_wp):
        """A training start and its waypoint queue: a roll seed (``env.roll_seed.share`` of the
        resets, where feasible) or the composite seed."""
        base = self._composite_start(params, k_seed, k_wp)
        if self.cfg.roll_seed.share <= 0.0:  # static
            return base
        k_use, k_roll, k_next = jax.random.split(jax.random.fold_in(k_seed, 0x5011), 3)
        sys, a_prev, p1, r1, ok, _ = self.roll_seed(k_roll, params)
        p2, r2 = self.sample_next_waypoint(k_next, p1)
        use = (jax.random.uniform(k_use) < self.cfg.roll_seed.share) & ok
        roll = (sys, a_prev, jnp.stack([p1, p2]), jnp.stack([r1, r2]), jnp.ones((), bool))
        return _select(use, roll, base)

    def _composite_start(self, params, k_seed, k_wp):
        """A composite seed (HDSS before a fresh waypoint, or hover) and its waypoint queue."""
        lo, hi = jnp.asarray(self._lo), jnp.asarray(self._hi)
        k1, k2, k3, k4 = jax.random.split(k_wp, 4)
        p1, r1 = self.sample_first_waypoint(k1)
        p2, r2 = self.sample_next_waypoint(k2, p1)
        seed = hdss.composite_seed(k_seed, params, p1, r1, self.cfg.hdss, lo, hi)
        # A hover seed: the queue is drawn relative to the hover position instead.
        h1, hr1 = self.sample_next_waypoint(k3, seed.state.x_q)
        h2, hr2 = self.sample_next_waypoint(k4, h1)
        use = seed.is_hdss
        wp_pos = jnp.where(use, jnp.stack([p1, p2]), jnp.stack([h1, h2]))
        wp_rot = jnp.where(use, jnp.stack([r1, r2]), jnp.stack([hr1, hr2]))
        return seed.state, seed.action, wp_pos, wp_rot, jnp.asarray(use, bool)

    def _resample_queue(self, operand):
        """Training queue after a traversal: [next, a fresh waypoint after next]."""
        rng, n, wp_pos, wp_rot = operand
        key = jax.random.fold_in(jax.random.fold_in(rng, 0x5EED), n)
        p, r = self.sample_next_waypoint(key, wp_pos[1])
        return jnp.stack([wp_pos[1], p]), jnp.stack([wp_rot[1], r])

    # -- hooks an experiment's env may override (experiments/README.md, "Plug-ins") --------
    def traversal_test(self, x_prev, x_new, rot_B_new, wp_pos, wp_rot):
        """``(traversed, distance, theta_err)`` of a step (``traversal``); ``theta_err`` also
        enters ``reward_target``."""
        return traversal(self.cfg, x_prev, x_new, rot_B_new, wp_pos, wp_rot)

    def roll_seed(self, key: jax.Array, params: DynamicsParams):
        """A roll seed (``rollseed.roll_seed``): ``(sys, prev_action, gate_pos, gate_rot,
        feasible, index)``."""
        return rollseed.roll_seed(key, params, self.cfg.roll_seed, self._lo, self._hi, self.cfg.sampler.region_xy)

    def sample_first_waypoint(self, key: jax.Array):
        """The first waypoint of a training queue: ``(pos (3,), rot (3, 3))``."""
        return smp.sample_first_waypoint(key, self.cfg.sampler)

    def sample_next_waypoint(self, key: jax.Array, prev_pos: jax.Array):
        """The training waypoint after one at ``prev_pos``: ``(pos (3,), rot (3, 3))``."""
        return smp.sample_next_waypoint(key, prev_pos, self.cfg.sampler)


# ----------------------------------------------------------------------------- brax training
class EpisodeStatsWrapper(brax_base.Wrapper):
    """Batched episode bookkeeping that brax's PPO reads (``info["episode_metrics"]``,
    ``info["episode_done"]``), like brax's EpisodeWrapper but WITHOUT its time limit and
    without AutoResetWrapper: the AsterEnv ends and resets episodes itself."""

    def reset(self, rng: jax.Array) -> brax_base.State:
        state = self.env.reset(rng)
        zeros = jnp.zeros_like(state.reward)
        ep = {"sum_reward": zeros, "length": zeros}
        ep.update({k: zeros for k in state.metrics})
        state.info["episode_metrics"] = ep
        state.info["episode_done"] = zeros
        return state

    def step(self, state: brax_base.State, action: jax.Array) -> brax_base.State:
        prev_done = state.info["episode_done"]
        ep_prev = state.info["episode_metrics"]
        nstate = self.env.step(state, action)
        keep = 1.0 - prev_done
        ep = {"sum_reward": ep_prev["sum_reward"] * keep + nstate.reward, "length": ep_prev["length"] * keep + 1.0}
        for k, v in nstate.metrics.items():
            ep[k] = ep_prev[k] * keep + v
        info = dict(nstate.info)
        info.update(episode_metrics=ep, episode_done=nstate.done)
        return nstate.replace(info=info)


def wrap_for_brax_training(env: AsterEnv, episode_length: int = 1000, action_repeat: int = 1,
                           randomization_fn=None) -> brax_base.Wrapper:
    """``wrap_env_fn`` for ``brax.training.agents.ppo.train``: vmap + episode statistics.

    ``episode_length`` is brax's evaluation horizon only; the env's own time limit
    (``EpisodeConfig.length_s``) ends training episodes. Domain randomisation is built into
    the env, so ``randomization_fn`` must be None; ``action_repeat`` must be 1.
    """
    del episode_length
    if action_repeat != 1:
        raise ValueError("AsterEnv runs at the 100 Hz control rate: action_repeat must be 1")
    if randomization_fn is not None:
        raise ValueError("AsterEnv randomises m_l and l itself (EnvConfig.randomize); pass randomization_fn=None")
    return EpisodeStatsWrapper(brax_training.VmapWrapper(env))
