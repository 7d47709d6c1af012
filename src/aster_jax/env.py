"""The ASTER environment: a brax ``Env`` for ONE quadrotor-cable-payload system.

Owns the task (paper II-B, II-E, SPEC §5, §7): the observation, the action mapping, the four
reward terms, the traversal test, workspace termination, the waypoint queue, per-episode
domain randomisation, the auto-reset with a fresh composite (HDSS / hover) seed, and the
evaluation mode that flies a fixed track. It must not integrate physics (``dynamics``), seed
states (``hdss``) or know about the learner (``ppo``). Written unbatched; ``jax.vmap`` it.

Public API
----------
``EnvConfig``         frozen configuration (paper Table I defaults, documented choices);
                      ``EnvConfig().replace(**overrides)`` refuses unknown or invalid values
``AsterEnv(config, track=None)``  brax ``Env``: ``reset(rng)``, ``step(state, action)``,
                      ``observation_size == 37``, ``action_size == 4``; with ``track`` (a
                      ``tracks.Track``) it flies that track (evaluation mode)
``AsterEnv.reset_with_track(rng, track_arrays)``  evaluation mode with a per-env track
``AsterState``        the env's own state (``brax State.pipeline_state``)
``observation(cfg, state)``, ``traversal(...)``, ``reward_target``, ``reward_safe``,
``reward_crash``, ``reward_smooth``, ``outside_workspace``   the pieces, for tests
``inverted_flight(obs)`` (``AsterEnv.expert_mask``)   where ``ppo.expert_coef`` applies
``wrap_for_brax_training(env, ...)``  ``wrap_env_fn`` for ``brax.training.agents.ppo.train``:
                      vmap + episode bookkeeping, WITHOUT brax's AutoResetWrapper

Observation (37,), in this order (SPEC §5; rotation matrices flattened row-major, i.e.
``R.reshape(9)``)::

    [0:3]   dx_q1 / k_q      quadrotor -> current waypoint, world
    [3:6]   dx_q2 / k_q      quadrotor -> next waypoint, world
    [6:9]   v_q / k_v
    [9:18]  vec(R_B^T)       R_B^T = (R_T^W)^T R_B^W of the current waypoint
    [18:21] x_l^B / k_l      payload in the body frame
    [21:24] v_l / k_v
    [24:33] vec(R_T^W)       current waypoint frame
    [33:37] a_prev           the previous (clipped) action, in [-1, 1]
    [37]    (z_q - z_lo) / k_q[2]   only with ``EnvConfig.obs_height`` (not in the paper)
    [+9]    vec(R_T2^W)      next waypoint frame, last, only with ``EnvConfig.obs_next_rot`` (not in the paper)

Episode semantics (docs/CONTRACTS.md): on the step where an episode ends ``done == 1``,
``reward`` is the reward of that final transition, ``info["truncation"] == 1`` (and
``info["time_out"]``, brax's name) iff it ended by the time limit without terminating,
``info["final_obs"]`` is the observation reached before the reset (``== obs`` when not
done) and ``obs`` is already the first observation of a new episode, drawn from a FRESH
composite seed (new waypoints, new randomised parameters, new seed) with the env's own key
chain. ``info["steps"]`` counts the steps of the current episode (on a done step: the length
of the finished one), as brax's EpisodeWrapper does.

Performance: the reset (an HDSS seed: 2 candidates x 60 back-propagated steps, 6 more for
the ~10 % whose first two fail; as much as some 50-150 env steps on a CPU) and the waypoint
resampling run through ``sparse.sparse_cond``, whose vmap rule evaluates them only for the
environments that need them
(indices compacted with ``jnp.nonzero``, served in chunks of ``EnvConfig.reset_chunk`` of
the batch by a batch-level ``lax.while_loop``, skipped by a ``lax.cond`` when no env needs
them), instead of for every environment on every step as a ``jnp.where`` auto-reset would. The result equals ``jnp.where(done, reset(key), stepped)``
per environment (tested); unbatched it is a ``lax.cond``.

Design choices (not given by the paper): episode time limit 10 s (1000 steps at 100 Hz; the
paper's 10-waypoint random tracks take ~6 s); inverted-waypoint probability 0.3; ``x_T`` of a
sampled waypoint is the horizontal direction of travel from the previous waypoint turned by
``U(-45, 45)`` deg (the first waypoint of a queue: uniform yaw); waypoints are kept within
``|x|, |y| <= 5`` m by mirroring the offset (3 m from the walls, room for a 0.6 s seed); the
training episode never ends on its own after a traversal; parameters are re-randomised at
every reset (``m_l``, ``l`` +-20 %). Completing the last waypoint of a track is a
termination (not a truncation).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Mapping, Optional

import jax
import jax.numpy as jnp
import numpy as np
from aster_jax import _quiet_imports  # noqa: F401,I001 (before brax: keeps stdout clean)
from brax.envs import base as brax_base
from brax.envs.wrappers import training as brax_training
from flax import struct

from aster_jax import dynamics as dyn
from aster_jax import hdss, so3
from aster_jax import tracks as tr
from aster_jax import transitions
from aster_jax.sparse import sparse_cond
from aster_jax.dynamics import DynamicsParams, SystemState

OBS_SIZE = 37
OBS_FRAMES = ("world", "heading")  # EnvConfig.obs_frame
ACTION_SIZE = 4

# ----------------------------------------------------------------------------- configuration


def _freeze(mapping) -> tuple:
    """dict -> sorted tuple of (name, value) pairs (hashable, frozen); lists -> tuples."""
    if isinstance(mapping, tuple) and all(isinstance(p, tuple) and len(p) == 2 for p in mapping):
        items = mapping
    elif isinstance(mapping, Mapping):
        items = tuple(mapping.items())
    else:
        raise TypeError(f"expected a mapping, got {type(mapping).__name__}")
    fix = lambda v: tuple(v) if isinstance(v, (list, tuple, np.ndarray)) else v  # noqa: E731
    return tuple(sorted((str(k), fix(v)) for k, v in items))


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Environment configuration. Defaults: paper Table I, and this project's documented
    choices where the paper is silent. Change with ``EnvConfig().replace(field=value)``."""

    k_q: tuple = (4.0, 4.0, 3.0)
    """m, per-axis scale of the waypoint offsets dx_q1, dx_q2 in the observation (Table I)."""
    k_v: tuple = (5.0, 5.0, 5.0)
    """m/s, per-axis scale of v_q and v_l in the observation (Table I)."""
    k_l: tuple = (0.5, 0.5, 0.5)
    """m, per-axis scale of x_l^B in the observation (Table I)."""
    obs_frame: str = "world"
    """frame of the observation's world vectors (dx_q1, dx_q2, v_q, v_l) and of R_T^W:
    ``"world"`` (the paper's) or ``"heading"`` (not in the paper): the world frame turned
    about z_W to the current waypoint's heading, ``H = rot_z(psi)`` with psi the heading of
    x_T's horizontal part, so vectors enter as ``H^T v`` and R_T^W as ``H^T R_T^W``. Gravity
    is along z_W and the task is the same at every heading, so this observation is the same
    for two situations that differ by a turn about z_W (``observation``); the policy need
    not learn each manoeuvre once per gate heading. Still 37 values."""
    obs_height: bool = False
    """append the quadrotor's height above the workspace floor to the observation (not in the
    paper; False: the paper's 37 values): value 37 is ``(z_q - workspace_lo[2]) / k_q[2]``,
    so the observation has 38 values. The paper's observation holds only vectors relative to
    the quadrotor, so a policy cannot tell a gate 0.5 m above the floor, where the payload
    hanging ``l`` below it clears the floor by 0.1 m, from one at 3 m; most crashes of the
    shipped policy are the payload hitting the floor near gates below 1 m
    (``results/trials/2026-12-18-height``). ``init_policy`` from a 37-value policy starts
    with zero weights on this input (``train.widen_observation``)."""
    obs_next_rot: bool = False
    """append the NEXT waypoint's frame R_T2^W (9 values, row-major, in the frame of
    ``obs_frame`` like R_T^W) to the observation, after the height (not in the paper; False:
    the paper's observation, which has only the next waypoint's position). A policy that
    passes a gate does not know whether the one after it is inverted, or which way it faces,
    until it has passed; most of the shipped policy's go-arounds are into a gate just ahead of
    the one passed, above all an inverted one (``results/trials/2026-12-18-speed``).
    ``init_policy`` from a policy without it starts with zero weights on these inputs."""
    obs_rates: bool = False
    """append the quadrotor's body rates ``omega / omega_max`` (3 values, body frame: what a
    flight computer's gyro measures) to the observation, last (not in the paper; False: the
    paper's observation). The rate loop lags the commanded rates (``tau_rate``, moment
    saturation), so with the previous action alone the actual rates are hidden from the
    policy. ``init_policy`` from a policy without it starts with zero weights on them.
    (Not yet supported by ``aster-jax export``, which refuses such a run.)"""
    sigma_p: float = 3.0
    """1/m, decay of the traversal position reward lambda_1 exp(-sigma_p |dx_q1|) (Table I)."""
    sigma_theta: float = 2.0
    """1/rad, decay of the traversal attitude reward lambda_2 exp(-sigma_theta theta_err)."""
    eps_theta: float = 25.0
    """deg, attitude tolerance of a traversal: theta_err < eps_theta (Table I)."""
    L: float = 0.75
    """m, proximity of a traversal: |x_q - x_wp| < L at the plane crossing (Table I)."""
    C: float = 5.0
    """constant traversal bonus (Table I)."""
    lambda_1: float = 10.0
    """weight of the traversal position term (Table I)."""
    lambda_2: float = 10.0
    """weight of the traversal attitude term (Table I)."""
    lambda_3: float = 1e-4
    """weight of the smoothness penalty -lambda_3 |a_t - a_{t-1}| (Table I)."""
    r_exceed: float = 3.0
    """penalty per step while the payload is above the rotor plane, z_l^B > 0 (Table I)."""
    r_bound: float = 10.0
    """penalty when the quadrotor or the payload leaves the workspace; terminates (Table I)."""
    workspace_lo: tuple = (-8.0, -8.0, 0.1)
    """m, lower corner of the workspace W (Table I: [-8, 8]^2 x [0.1, 8])."""
    workspace_hi: tuple = (8.0, 8.0, 8.0)
    """m, upper corner of the workspace W."""
    episode_length_s: float = 10.0
    """s, time limit of a training episode (chosen: 1000 steps at 100 Hz; truncation)."""
    p_inverted: float = 0.3
    """probability that a sampled training waypoint is inverted (chosen)."""
    waypoint_timeout_s: Optional[float] = None
    """s, opt-in stall limit of TRAINING episodes (not in the paper; None: off): an episode
    whose current waypoint has not been traversed within this time (since the episode began
    or the last traversal) ends as a failure, terminated with ``-r_bound`` like a crash and
    logged as ``stalled``. Without it a policy that cannot yet pass a gate learns to hover
    in front of it (0 reward until the time limit) rather than attempt it (-r_bound when it
    fails). Evaluation tracks never use it."""
    miss_penalty: Optional[float] = None
    """opt-in miss termination of TRAINING episodes (not in the paper; None: off): a step
    that crosses the current gate's plane forwards (as a traversal does) within
    ``miss_radius`` of its centre but fails the traversal test (too far out or at the wrong
    attitude) ends the episode as a failure with ``-miss_penalty``, logged as ``missed``.
    Without it a missed gate costs only the time of the go-around. Evaluation tracks never
    use it."""
    miss_radius: float = 1.5
    """m, how close to the gate's centre a forward plane crossing counts as a miss (with
    ``miss_penalty``; larger than L, so that a crossing far outside the gate is not one)."""
    wp_offset_xy: float = 2.0
    """m, next waypoint offset U([-w, w]^2) horizontally from the previous one (SPEC §7)."""
    wp_height: tuple = (0.5, 3.0)
    """m, absolute height range of sampled waypoints (SPEC §7)."""
    wp_region_xy: float = 5.0
    """m, sampled waypoints stay within |x|, |y| <= this (offsets mirrored; chosen)."""
    heading_noise_deg: float = 45.0
    """deg, x_T = direction of travel from the previous waypoint turned by U(-x, x) (chosen)."""
    wp_min_separation: float = 0.0
    """m, horizontal offsets to the next sampled waypoint shorter than this are pushed out to it
    (0: the paper's U([-2, 2]^2) as is)."""
    wp_height_inverted_lo: Optional[float] = None
    """m, inverted sampled waypoints at heights U(this, wp_height[1]) (None: wp_height[0])."""
    wp_inverted_max_drop: Optional[float] = None
    """m, an inverted sampled waypoint lies at most this far below the waypoint before it: its
    height is U(max(lo, z_prev - this), wp_height[1]) (None: no limit, the paper's ranges).
    Not in the paper: of 19 inverted gates more than 1 m below an upright one, the transition
    optimiser flew none (results/transitions/sampler_feasibility.md)."""
    wp_tilt_share: float = 0.0
    """share of sampled training waypoints that are TILTED (not in the paper; 0: off): rolled
    about ``x_T`` by ``U(-180, 180)`` deg, so their thrust axis lies anywhere between upright
    and inverted. The rest: inverted with ``p_inverted``, else upright. Meant as a continuum
    of gates between the two kinds, from which the roll into an inverted gate can be learnt
    step by step (``tracks._maybe_tilted``)."""
    wp_ahead_share: float = 0.0
    """share of sampled training waypoints forced AHEAD of the waypoint before them (not in the
    paper; 0: off): an offset that points behind the previous gate's ``x_T`` is mirrored
    across the gate plane with this probability (``tracks._ahead``), so legs that leave no
    room to turn before the next gate (the shipped policy's slowest: it overshoots and comes
    back) are flown more often in training. Applies where the previous waypoint's frame is
    known: the queue resampled after a traversal, the waypoint after an HDSS seed, after a
    banked transition, and random evaluation tracks drawn with the run's sampler. Tried
    at 0.5 for two stages from the shipped policy: worse on every kind of leg
    (``results/trials/2026-12-18-speed``)."""
    p_inverted_after_seed: Optional[float] = None
    """probability that the waypoint after an HDSS-seeded one is inverted, so that entering an
    inverted gate from flight is practised right after the seeded traversal (None: p_inverted;
    later waypoints always use p_inverted)."""
    shaping_attitude: float = 0.0
    """lambda of an opt-in potential-based attitude shaping (not in the paper; 0: off):
    ``Phi = lambda (1 - theta_err / pi) exp(-|dx_q1| / shaping_sigma)`` for the current
    waypoint, reward ``+= Phi(s') - Phi(s)`` (``Phi = 0`` after a termination, so a crash
    near the gate also loses ``Phi``), logged as ``reward/shaping``. It rewards turning
    toward the gate's attitude while approaching it; over an episode it sums to
    ``Phi(last) - Phi(first)``, so it does not change which policy is optimal."""
    shaping_sigma: float = 1.0
    """m, distance scale of the attitude shaping."""
    shaping_progress: float = 0.0
    """per metre, an opt-in progress reward (not in the paper; 0: off), as in drone-racing RL:
    ``reward += shaping_progress * (|x_q - p_wp| - |x_q' - p_wp|)`` for the waypoint that is
    current before the step, i.e. the distance gained toward it; added to ``reward/shaping``.
    Over one approach it sums to ``shaping_progress`` times the distance closed, so it pays
    for getting to the gate, and more per second for getting there faster."""
    shaping_floor: float = 0.0
    """per step, an opt-in penalty for the payload near the workspace floor (not in the paper;
    0: off): ``reward -= shaping_floor * clip((floor_margin - (z_l' - workspace_lo[2])) /
    floor_margin, 0, 1)``, i.e. 0 while the payload is ``floor_margin`` or more above the
    floor, growing linearly to ``shaping_floor`` at it (where ``r_bound`` ends the episode);
    added to ``reward/shaping``. Most crashes of the shipped policy are the payload hitting
    the floor near low gates (``results/trials/2026-12-18-height``); this warns before it."""
    floor_margin: float = 0.3
    """m, the height above the floor below which ``shaping_floor`` starts to cost."""
    eps_inverted_start: Optional[float] = None
    """deg, opt-in curriculum on the attitude tolerance of INVERTED training waypoints (not in
    the paper; None: off): it starts at this value and shrinks linearly to ``eps_theta`` over
    ``eps_curriculum_steps`` steps of each environment (its ``AsterState.clock``, which
    counts every step since the environment's first reset, across episodes). A traversal of
    an inverted gate near the start of training then needs only a partial turn toward
    ``z_T``; the reward's ``lambda_2 exp(-sigma_theta theta_err)`` term still pays for a
    closer turn. Upright waypoints and evaluation (track mode) always use ``eps_theta``."""
    eps_curriculum_steps: int = 0
    """steps PER ENVIRONMENT of the curriculum (the run's env-steps / num_envs); > 0 when
    ``eps_inverted_start`` is set."""
    p_track_start: float = 0.0
    """share of training resets that start as an evaluation track does (``tracks.Track``'s
    default start): hovering 1 m behind the first waypoint along its x_T, at its height,
    facing x_T, at rest (not in the paper, whose hover resets are at random positions; 0: off)."""
    transition_bank: Optional[str] = None
    """path of a ``.npz`` bank of trajectory-optimised transitions from an upright gate into an
    inverted one (``transitions.save_bank``; not in the paper; None: none)."""
    p_transition: float = 0.0
    """share of training resets that start from a state drawn uniformly along a banked
    transition before its traversal (the inverted gate as the current waypoint, nominal
    vehicle); the rest are composite seeds. Needs ``transition_bank``."""
    dynamics: Any = ()
    """overrides of ``DynamicsParams.nominal`` as a mapping, e.g. ``{"m_l": 0.042}``."""
    randomize: Any = (("l", 0.2), ("m_l", 0.2))
    """per-episode domain randomisation: field -> relative half-width (paper: m_l, l +-20 %);
    ``{}`` disables it."""
    hdss: Any = None
    """``hdss.HDSSConfig`` of the composite reset (None: its defaults; 90 % HDSS)."""
    reset_chunk: float = 1.0 / 128.0
    """performance only: under vmap, resets are computed for the ending environments only,
    in chunks of this fraction of the batch (``sparse.sparse_cond``)."""

    def __post_init__(self):
        set_ = lambda k, v: object.__setattr__(self, k, v)  # noqa: E731
        for name in ("dynamics", "randomize"):
            try:
                set_(name, _freeze(getattr(self, name)))
            except TypeError as e:
                raise ValueError(f"EnvConfig.{name}: {e}") from None
        for name in ("k_q", "k_v", "k_l", "workspace_lo", "workspace_hi", "wp_height"):
            v = getattr(self, name)
            if isinstance(v, (list, np.ndarray)):
                set_(name, tuple(float(x) for x in v))
        if self.hdss is None:
            set_("hdss", hdss.HDSSConfig())
        elif isinstance(self.hdss, Mapping):  # e.g. from JSON (to_dict)
            try:
                h = {k: tuple(v) if isinstance(v, list) else v for k, v in self.hdss.items()}
                set_("hdss", hdss.HDSSConfig(**h))
            except (TypeError, ValueError) as e:
                raise ValueError(f"EnvConfig.hdss: {e}") from None
        _validate(self)

    def replace(self, **overrides) -> "EnvConfig":
        """A copy with ``overrides``; unknown fields and invalid values raise ValueError."""
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(overrides) - names)
        if unknown:
            raise ValueError(f"EnvConfig has no field(s) {unknown}; fields: {sorted(names)}")
        return dataclasses.replace(self, **overrides)

    @classmethod
    def from_dict(cls, data: Mapping) -> "EnvConfig":
        """Inverse of ``to_dict`` (lists become tuples); unknown keys raise ValueError."""
        return cls().replace(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})

    def dynamics_params(self) -> DynamicsParams:
        """Nominal dynamics parameters with ``dynamics`` overrides applied."""
        return DynamicsParams.nominal(**dict(self.dynamics))

    @property
    def dt(self) -> float:
        return float(dict(self.dynamics).get("dt", 0.01))

    @property
    def episode_steps(self) -> int:
        return max(1, int(round(self.episode_length_s / self.dt)))

    @property
    def observation_size(self) -> int:
        """37, +1 with ``obs_height``, +9 with ``obs_next_rot``, +3 with ``obs_rates``."""
        return OBS_SIZE + int(self.obs_height) + 9 * int(self.obs_next_rot) + 3 * int(self.obs_rates)

    @property
    def observation_prefixes(self) -> tuple:
        """The sizes at which this observation's blocks end: 37, then +1 with ``obs_height``,
        +9 with ``obs_next_rot``, +3 with ``obs_rates``. A policy for one of them sees the
        first values of this observation as its own (``train.widen_observation``)."""
        sizes = [OBS_SIZE]
        for on, n in ((self.obs_height, 1), (self.obs_next_rot, 9), (self.obs_rates, 3)):
            if on:
                sizes.append(sizes[-1] + n)
        return tuple(sizes)

    def to_dict(self) -> dict:
        """Plain-Python view (for JSON next to checkpoints)."""
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name in ("dynamics", "randomize"):
                v = dict(v)
            elif f.name == "hdss":
                v = dataclasses.asdict(v)
            out[f.name] = v
        return out


def _validate(cfg: EnvConfig) -> None:
    def fail(name, msg):
        raise ValueError(f"EnvConfig.{name}: {msg}, got {getattr(cfg, name)!r}")

    def number(x):
        return isinstance(x, (int, float, np.floating, np.integer)) and not isinstance(x, bool) and math.isfinite(x)

    def vec(name, n, positive=False):
        v = getattr(cfg, name)
        if not (isinstance(v, tuple) and len(v) == n and all(number(x) for x in v)):
            fail(name, f"expected {n} finite numbers")
        if positive and not all(x > 0 for x in v):
            fail(name, "every entry must be > 0")

    for name in ("k_q", "k_v", "k_l"):
        vec(name, 3, positive=True)
    for name in ("sigma_p", "sigma_theta", "C", "lambda_1", "lambda_2", "lambda_3", "r_exceed", "r_bound",
                 "wp_offset_xy", "wp_region_xy", "heading_noise_deg"):
        if not number(getattr(cfg, name)) or getattr(cfg, name) < 0:
            fail(name, "must be a finite number >= 0")
    if cfg.waypoint_timeout_s is not None and (not number(cfg.waypoint_timeout_s) or cfg.waypoint_timeout_s <= 0):
        fail("waypoint_timeout_s", "must be None or a positive number of seconds")
    if cfg.miss_penalty is not None and (not number(cfg.miss_penalty) or cfg.miss_penalty < 0):
        fail("miss_penalty", "must be None or a finite number >= 0")
    if not number(cfg.miss_radius) or cfg.miss_radius <= 0:
        fail("miss_radius", "must be a positive number of metres")
    if cfg.miss_penalty is not None and cfg.miss_radius <= cfg.L:
        fail("miss_radius", f"must exceed L ({cfg.L}) with miss_penalty, or no crossing could be a miss")
    if cfg.obs_frame not in OBS_FRAMES:
        fail("obs_frame", f"must be one of {OBS_FRAMES}")
    if not isinstance(cfg.obs_height, (bool, np.bool_)):
        fail("obs_height", "must be true or false")
    if not isinstance(cfg.obs_next_rot, (bool, np.bool_)):
        fail("obs_next_rot", "must be true or false")
    if not isinstance(cfg.obs_rates, (bool, np.bool_)):
        fail("obs_rates", "must be true or false")
    if not number(cfg.floor_margin) or cfg.floor_margin <= 0:
        fail("floor_margin", "must be a positive number of metres")
    for name in ("shaping_attitude", "shaping_progress", "shaping_floor"):
        if not number(getattr(cfg, name)) or getattr(cfg, name) < 0:
            fail(name, "must be a finite number >= 0")
    for name in ("L", "episode_length_s", "shaping_sigma"):
        if not number(getattr(cfg, name)) or getattr(cfg, name) <= 0:
            fail(name, "must be a finite number > 0")
    if not number(cfg.eps_theta) or not 0 < cfg.eps_theta <= 180:
        fail("eps_theta", "must be in (0, 180] degrees")
    if cfg.eps_inverted_start is not None:
        if not number(cfg.eps_inverted_start) or not cfg.eps_theta <= cfg.eps_inverted_start <= 180:
            fail("eps_inverted_start", "must be None or in [eps_theta, 180] degrees")
        if not isinstance(cfg.eps_curriculum_steps, (int, np.integer)) or isinstance(cfg.eps_curriculum_steps, bool) \
                or not 0 < cfg.eps_curriculum_steps < 2 ** 31:
            fail("eps_curriculum_steps", "must be an integer number of steps per environment > 0")
    if not number(cfg.p_track_start) or not 0.0 <= cfg.p_track_start <= 1.0:
        fail("p_track_start", "must be a probability in [0, 1]")
    if not number(cfg.p_transition) or not 0.0 <= cfg.p_transition <= 1.0:
        fail("p_transition", "must be a probability in [0, 1]")
    if cfg.p_transition > 0.0 and cfg.transition_bank is None:
        fail("p_transition", "needs transition_bank (a .npz from transitions.save_bank)")
    if cfg.transition_bank is not None and not isinstance(cfg.transition_bank, str):
        fail("transition_bank", "must be None or the path of a .npz file")
    if not number(cfg.p_inverted) or not 0 <= cfg.p_inverted <= 1:
        fail("p_inverted", "must be a probability in [0, 1]")
    if cfg.heading_noise_deg > 180:
        fail("heading_noise_deg", "must be <= 180")
    vec("workspace_lo", 3)
    vec("workspace_hi", 3)
    lo, hi = np.asarray(cfg.workspace_lo), np.asarray(cfg.workspace_hi)
    if not np.all(lo < hi):
        fail("workspace_hi", f"must exceed workspace_lo {cfg.workspace_lo} on every axis")
    vec("wp_height", 2)
    if not lo[2] < cfg.wp_height[0] <= cfg.wp_height[1] < hi[2]:
        fail("wp_height", f"must be (lo, hi) with lo <= hi inside the workspace height ({lo[2]}, {hi[2]})")
    if not number(cfg.wp_min_separation) or not 0.0 <= cfg.wp_min_separation <= cfg.wp_offset_xy:
        fail("wp_min_separation", "must be a number in [0, wp_offset_xy]")
    if not number(cfg.wp_tilt_share) or not 0.0 <= cfg.wp_tilt_share <= 1.0 - cfg.p_inverted:
        fail("wp_tilt_share", "must be a share in [0, 1 - p_inverted]")
    if not number(cfg.wp_ahead_share) or not 0.0 <= cfg.wp_ahead_share <= 1.0:
        fail("wp_ahead_share", "must be a share in [0, 1]")
    if cfg.p_inverted_after_seed is not None and not (number(cfg.p_inverted_after_seed)
                                                       and 0.0 <= cfg.p_inverted_after_seed <= 1.0):
        fail("p_inverted_after_seed", "must be None or a probability in [0, 1]")
    if cfg.wp_inverted_max_drop is not None and not (number(cfg.wp_inverted_max_drop)
                                                       and cfg.wp_inverted_max_drop >= 0.0):
        fail("wp_inverted_max_drop", "must be None or a non-negative number of metres")
    if cfg.wp_height_inverted_lo is not None and not (
            number(cfg.wp_height_inverted_lo) and cfg.wp_height[0] <= cfg.wp_height_inverted_lo <= cfg.wp_height[1]):
        fail("wp_height_inverted_lo", "must be None or a height inside wp_height")
    if not (-cfg.wp_region_xy > max(lo[0], lo[1]) and cfg.wp_region_xy < min(hi[0], hi[1])):
        fail("wp_region_xy", "the waypoint region |x|, |y| <= wp_region_xy must lie inside the workspace")
    if not number(cfg.reset_chunk) or not 0 < cfg.reset_chunk <= 1:
        fail("reset_chunk", "must be a fraction in (0, 1]")
    if not isinstance(cfg.hdss, hdss.HDSSConfig):
        fail("hdss", "expected an hdss.HDSSConfig")
    try:
        params = cfg.dynamics_params()
    except (ValueError, TypeError) as e:
        raise ValueError(f"EnvConfig.dynamics: {e}") from None
    for name, s in cfg.randomize:
        if not hasattr(params, name) or name in ("dt", "n_substeps"):
            fail("randomize", f"unknown or static dynamics field {name!r}")
        if not number(s) or not 0 <= s < 1:
            fail("randomize", f"spread of {name!r} must be in [0, 1)")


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
    clock: jax.Array  # () int32, steps of this environment since its first reset (kept across episodes)
    track: Optional[tr.TrackArrays] = None  # evaluation mode: the track being flown


# ----------------------------------------------------------------------------- task pieces


def outside_workspace(x: jax.Array, lo: jax.Array, hi: jax.Array) -> jax.Array:
    """True when the point x (3,) is outside the box [lo, hi]."""
    return jnp.any(x < lo) | jnp.any(x > hi)


def attitude_error(rot_B: jax.Array, wp_rot: jax.Array) -> jax.Array:
    """theta_err (rad): rotation angle of R_B^T = (R_T^W)^T R_B^W (SPEC §2), NaN-safe."""
    return so3.rotation_angle(wp_rot.T @ rot_B)


def eps_for_waypoint(cfg: EnvConfig, wp_rot, clock) -> jax.Array:
    """Attitude tolerance (deg) of a training waypoint at the environment's step ``clock``:
    ``eps_theta``, or for an inverted gate under the curriculum ``EnvConfig.eps_inverted_start``
    shrinking linearly to ``eps_theta`` over ``eps_curriculum_steps``."""
    if cfg.eps_inverted_start is None:
        return jnp.asarray(cfg.eps_theta, jnp.float32)
    frac = jnp.clip(1.0 - clock.astype(jnp.float32) / cfg.eps_curriculum_steps, 0.0, 1.0)
    eps_inv = cfg.eps_theta + (cfg.eps_inverted_start - cfg.eps_theta) * frac
    return jnp.where(wp_rot[2, 2] < 0.0, eps_inv, cfg.eps_theta)


def traversal(cfg: EnvConfig, x_prev, x_new, rot_B_new, wp_pos, wp_rot, eps_deg=None):
    """Traversal of a waypoint during one step (SPEC §2).

    Plane crossing: ``(x_q - x_wp) . x_T`` goes from <= 0 (before the step) to > 0 (after),
    with ``|x_q - x_wp| < L`` and ``theta_err < eps_theta`` (or ``eps_deg``) after the step.
    Returns ``(traversed, distance, theta_err)`` (bool, m, rad).
    """
    dist = jnp.sqrt(jnp.sum((x_new - wp_pos) ** 2))
    theta = attitude_error(rot_B_new, wp_rot)
    eps = math.radians(cfg.eps_theta) if eps_deg is None else jnp.deg2rad(eps_deg)
    ok = plane_crossed(x_prev, x_new, wp_pos, wp_rot) & (dist < cfg.L) & (theta < eps)
    return ok, dist, theta


def plane_crossed(x_prev, x_new, wp_pos, wp_rot) -> jax.Array:
    """``(x_q - x_wp) . x_T`` went from <= 0 before the step to > 0 after it (bool)."""
    x_t = wp_rot[:, 0]
    return (jnp.dot(x_prev - wp_pos, x_t) <= 0.0) & (jnp.dot(x_new - wp_pos, x_t) > 0.0)


def missed_crossing(cfg: EnvConfig, x_prev, x_new, wp_pos, wp_rot, traversed, dist) -> jax.Array:
    """A forward crossing of the gate plane (``plane_crossed``) ``dist`` < ``miss_radius``
    from the gate's centre after the step (``traversal``'s distance) that is not a
    traversal (bool)."""
    return plane_crossed(x_prev, x_new, wp_pos, wp_rot) & (dist < cfg.miss_radius) & ~traversed


def reward_target(cfg: EnvConfig, traversed, dist, theta_err) -> jax.Array:
    """lambda_1 exp(-sigma_p |dx_q1|) + lambda_2 exp(-sigma_theta theta_err) + C on a
    traversal, else 0."""
    r = cfg.lambda_1 * jnp.exp(-cfg.sigma_p * dist) + cfg.lambda_2 * jnp.exp(-cfg.sigma_theta * theta_err) + cfg.C
    return jnp.where(traversed, r, 0.0)


def reward_safe(cfg: EnvConfig, z_l_body) -> jax.Array:
    """-r_exceed while the payload is above the rotor plane (z_l^B > 0), else 0."""
    return jnp.where(z_l_body > 0.0, -cfg.r_exceed, 0.0)


def reward_crash(cfg: EnvConfig, crashed) -> jax.Array:
    """-r_bound when the quadrotor or the payload left the workspace, else 0."""
    return jnp.where(crashed, -cfg.r_bound, 0.0)


def reward_smooth(cfg: EnvConfig, action, prev_action) -> jax.Array:
    """-lambda_3 |a_t - a_{t-1}| (Euclidean norm)."""
    d = action - prev_action
    return -cfg.lambda_3 * jnp.sqrt(jnp.sum(d * d))


def heading_frame(wp_rot: jax.Array) -> jax.Array:
    """``rot_z(psi)`` (3, 3), psi the heading of the waypoint's ``x_T`` projected on the
    horizontal plane (``EnvConfig.obs_frame = "heading"``); psi = 0 if ``x_T`` is vertical."""
    x_t = wp_rot[:, 0]
    return so3.rot_z(jnp.arctan2(x_t[1], x_t[0]))


def observation(cfg: EnvConfig, s: AsterState) -> jax.Array:
    """The 37 scaled values of the module docstring (38 with ``cfg.obs_height``, 9 more with
    ``cfg.obs_next_rot``, 3 more with ``cfg.obs_rates``), for the state ``s``."""
    sys = s.sys
    R = so3.quat_to_rot(sys.quat)
    rot_T = s.wp_rot[0]
    k_q = jnp.asarray(cfg.k_q, jnp.float32)
    k_v = jnp.asarray(cfg.k_v, jnp.float32)
    k_l = jnp.asarray(cfg.k_l, jnp.float32)
    if cfg.obs_frame == "heading":  # static: world vectors enter as H^T v (see EnvConfig.obs_frame)
        H_T = heading_frame(rot_T).T
        frame = lambda v: H_T @ v  # noqa: E731
    else:  # the paper's world frame
        frame = lambda v: v  # noqa: E731
    obs = jnp.concatenate([
        frame(s.wp_pos[0] - sys.x_q) / k_q,
        frame(s.wp_pos[1] - sys.x_q) / k_q,
        frame(sys.v_q) / k_v,
        (rot_T.T @ R).reshape(9),
        (R.T @ (sys.x_l - sys.x_q)) / k_l,
        frame(sys.v_l) / k_v,
        frame(rot_T).reshape(9),
        s.prev_action,
    ] + ([(sys.x_q[2:3] - cfg.workspace_lo[2]) / k_q[2]] if cfg.obs_height else [])
      + ([frame(s.wp_rot[1]).reshape(9)] if cfg.obs_next_rot else [])
      + ([sys.omega / s.params.omega_max] if cfg.obs_rates else []))
    return jnp.nan_to_num(obs, nan=0.0, posinf=1e3, neginf=-1e3)


def current_gate_inverted(obs: jax.Array) -> jax.Array:
    """``obs (..., 37)`` -> bool ``(...)``: the current waypoint is inverted (``z_T . z_W < 0``,
    read from vec(R_T^W)[8], which the heading frame leaves unchanged)."""
    return obs[..., 24 + 8] < 0.0


def body_upside_down(obs: jax.Array) -> jax.Array:
    """``obs (..., 37)`` -> bool ``(...)``: the thrust axis points below the horizontal
    (``z_B . z_W = [R_T^W R_B^T]_22 < 0``, from vec(R_T^W) and vec(R_B^T); a turn about z_W
    leaves it unchanged, so it holds in both observation frames)."""
    row = obs[..., 24 + 6:24 + 9]  # R_T^W[2, :]
    col = obs[..., 9 + 2:18:3]  # R_B^T[:, 2]
    return jnp.sum(row * col, axis=-1) < 0.0


def inverted_flight(obs: jax.Array) -> jax.Array:
    """``AsterEnv.expert_mask``, the states on which ``ppo.expert_coef`` clones the expert:
    flying toward an inverted waypoint (``current_gate_inverted``) or upside down
    (``body_upside_down``, e.g. recovering after one)."""
    return current_gate_inverted(obs) | body_upside_down(obs)


def attitude_potential(cfg: EnvConfig, x_q, rot_B, wp_pos, wp_rot) -> jax.Array:
    """The shaping potential (in [0, lambda]) of ``EnvConfig.shaping_attitude``."""
    dist = jnp.sqrt(jnp.sum((x_q - wp_pos) ** 2))
    theta = attitude_error(rot_B, wp_rot)
    return cfg.shaping_attitude * (1.0 - theta / math.pi) * jnp.exp(-dist / cfg.shaping_sigma)


# m, the least height of a hover start's payload above the workspace floor.
HOVER_START_CLEARANCE = 0.2


def hover_start(params: DynamicsParams, pos, yaw, lo) -> SystemState:
    """A track's hover start at ``pos`` facing ``yaw``: upright, at rest, payload ``l`` below,
    raised if need be so that the payload hangs ``HOVER_START_CLEARANCE`` above the floor
    ``lo[2]`` (a start 1 m behind a 0.5 m waypoint would otherwise hang the payload on the
    crash boundary; the cable length is this system's, so Table III's longer cables start
    higher)."""
    pos = jnp.asarray(pos, jnp.float32)
    pos = pos.at[2].set(jnp.maximum(pos[2], lo[2] + params.l + HOVER_START_CLEARANCE))
    return dyn.make_state(params, pos, quat=so3.rot_to_quat(so3.rot_z(yaw)))


def track_start(params: DynamicsParams, wp_pos, wp_rot, lo, hi):
    """Hover 1 m behind the waypoint along its horizontal x_T, facing it (``Track.resolved_start``
    and the workspace clip of ``tracks.random_track``, in JAX, then ``hover_start``):
    ``(sys, prev_action)``."""
    heading = wp_rot[:, 0].at[2].set(0.0)
    n = jnp.linalg.norm(heading)
    heading = jnp.where(n > 1e-6, heading / jnp.maximum(n, 1e-6), jnp.array([1.0, 0.0, 0.0]))
    start = jnp.clip(wp_pos - heading, lo + 0.2, hi - 0.2)
    return hover_start(params, start, jnp.arctan2(heading[1], heading[0]), lo), dyn.hover_action(params)


def _finite(sys: SystemState) -> jax.Array:
    leaves = (sys.x_q, sys.v_q, sys.quat, sys.omega, sys.x_l, sys.v_l, sys.thrust)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in leaves]))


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
        self.sampler = tr.SamplerParams.from_config(self.cfg)
        p_next = self.cfg.p_inverted_after_seed
        self._sampler_after_seed = self.sampler if p_next is None else self.sampler.replace(p_inverted=float(p_next))
        self._spread = dict(self.cfg.randomize)
        self._lo = np.asarray(self.cfg.workspace_lo, np.float32)
        self._hi = np.asarray(self.cfg.workspace_hi, np.float32)
        if isinstance(track, tr.Track):
            track.check_workspace(self.cfg.workspace_lo, self.cfg.workspace_hi)
            track = track.arrays()
        self.track: Optional[tr.TrackArrays] = track
        self.track_mode = track is not None
        self._bank = None
        if self.cfg.transition_bank is not None and self.cfg.p_transition > 0.0 and not self.track_mode:
            self._bank = transitions.load_bank(self.cfg.transition_bank)
        self._auto_reset = sparse_cond(self._fresh_operand, self.cfg.reset_chunk)
        self._resample = sparse_cond(self._resample_queue, self.cfg.reset_chunk)

    # -- brax Env interface -------------------------------------------------

    @property
    def observation_size(self) -> int:
        return self.cfg.observation_size

    expert_mask = staticmethod(inverted_flight)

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

        # Task.
        curriculum = cfg.eps_inverted_start is not None and not self.track_mode  # static
        eps = eps_for_waypoint(cfg, s.wp_rot[0], s.clock) if curriculum else None
        trav, dist, theta = traversal(cfg, s.sys.x_q, sys1.x_q, R, s.wp_pos[0], s.wp_rot[0], eps)
        z_lB = jnp.dot(R[:, 2], sys1.x_l - sys1.x_q)
        finite = _finite(sys1)
        q_out = outside_workspace(sys1.x_q, self._lo, self._hi)
        l_out = outside_workspace(sys1.x_l, self._lo, self._hi)
        crashed = q_out | l_out | ~finite
        if cfg.waypoint_timeout_s is not None and not self.track_mode:  # static: off by default
            stalled = ~trav & (s.t + 1 - s.t_wp >= int(round(cfg.waypoint_timeout_s / self.dt))) & ~crashed
        else:
            stalled = jnp.zeros((), bool)
        if cfg.miss_penalty is not None and not self.track_mode:  # static: off by default
            missed = missed_crossing(cfg, s.sys.x_q, sys1.x_q, s.wp_pos[0], s.wp_rot[0], trav, dist) & ~crashed & ~stalled
        else:
            missed = jnp.zeros((), bool)
        terms = {
            "reward/target": reward_target(cfg, trav, dist, theta),
            "reward/safe": reward_safe(cfg, z_lB),
            "reward/crash": reward_crash(cfg, crashed | stalled)
            - (cfg.miss_penalty or 0.0) * missed.astype(jnp.float32),
            "reward/smooth": reward_smooth(cfg, a, s.prev_action),
        }
        reward = terms["reward/target"] + terms["reward/safe"] + terms["reward/crash"] + terms["reward/smooth"]

        # Waypoint queue.
        n1 = s.n_traversed + trav.astype(jnp.int32)
        if self.track_mode:
            n_wp = s.track.pos.shape[0]
            i, j = jnp.minimum(n1, n_wp - 1), jnp.minimum(n1 + 1, n_wp - 1)
            wp_pos = jnp.stack([s.track.pos[i], s.track.pos[j]])
            wp_rot = jnp.stack([s.track.rot[i], s.track.rot[j]])
            completed = trav & (n1 >= n_wp)
        else:
            wp_pos, wp_rot = self._resample(trav, (s.rng, s.n_traversed, s.wp_pos, s.wp_rot), (s.wp_pos, s.wp_rot))
            completed = jnp.zeros((), bool)

        # Episode end.
        t1 = s.t + 1
        terminated = crashed | completed | stalled | missed
        truncated = (t1 >= s.t_limit) & ~terminated
        done = terminated | truncated
        shaping = jnp.zeros((), jnp.float32)
        if cfg.shaping_attitude > 0.0:  # static: no shaping code in the default program
            phi0 = attitude_potential(cfg, s.sys.x_q, so3.quat_to_rot(s.sys.quat), s.wp_pos[0], s.wp_rot[0])
            phi1 = attitude_potential(cfg, sys1.x_q, R, wp_pos[0], wp_rot[0])
            shaping = shaping + jnp.where(terminated, 0.0, phi1) - phi0
        if cfg.shaping_progress > 0.0:  # static; ``dist`` is already |x_q' - p_wp| for this waypoint
            shaping = shaping + cfg.shaping_progress * (jnp.linalg.norm(s.sys.x_q - s.wp_pos[0]) - dist)
        if cfg.shaping_floor > 0.0:  # static
            depth = (cfg.floor_margin - (sys1.x_l[2] - cfg.workspace_lo[2])) / cfg.floor_margin
            shaping = shaping - cfg.shaping_floor * jnp.clip(depth, 0.0, 1.0)
        terms["reward/shaping"] = shaping
        reward = reward + shaping
        s1 = s.replace(sys=sys1, wp_pos=wp_pos, wp_rot=wp_rot, n_traversed=n1, prev_action=a, t=t1,
                       t_wp=jnp.where(trav, t1, s.t_wp),
                       clock=s.clock + 1)
        obs1 = observation(cfg, s1)
        s_out, obs_out = self._auto_reset(done, (s.rng, s.track), (s1, obs1))
        s_out = s_out.replace(clock=s1.clock)  # the clock runs on across episodes

        inv = s.wp_rot[0][2, 2] < 0.0
        f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
        lo, hi = self._lo, self._hi
        metrics = {k: f32(v) for k, v in terms.items()}
        metrics.update({
            "traversals": f32(trav),
            "inverted_traversals": f32(trav & inv),
            "inverted_traversals_strict": f32(trav & inv & (theta < math.radians(cfg.eps_theta))),
            "traversal_dist": jnp.where(trav, dist, 0.0),
            "traversal_att_err_deg": jnp.where(trav, jnp.rad2deg(theta), 0.0),
            "payload_above_rotor_time": f32(z_lB > 0.0) * self.dt,
            "cable_slack_time": f32(~sys1.taut) * self.dt,
            "speed_per_step": jnp.sqrt(jnp.sum(sys1.v_q ** 2)),
            "crash": f32(crashed),
            "crash/quad_ground": f32(sys1.x_q[2] < lo[2]),
            "crash/quad_wall": f32(jnp.any(sys1.x_q[:2] < lo[:2]) | jnp.any(sys1.x_q > hi)),
            "crash/payload_ground": f32(sys1.x_l[2] < lo[2]),
            "crash/payload_wall": f32(jnp.any(sys1.x_l[:2] < lo[:2]) | jnp.any(sys1.x_l > hi)),
            "crash/nonfinite": f32(~finite),
            "stalled": f32(stalled),
            "missed": f32(missed),
            "terminated": f32(terminated),
            "truncated": f32(truncated),
            "track_completed": f32(completed),
            "completion_time": jnp.where(completed, f32(t1) * self.dt, 0.0),
        })
        info = dict(state.info)
        info.update(
            truncation=f32(truncated), time_out=f32(truncated), final_obs=obs1, steps=f32(t1),
        )
        return state.replace(pipeline_state=s_out, obs=obs_out, reward=f32(reward), done=f32(done),
                             metrics=metrics, info=info)

    # -- internals ------------------------------------------------------------

    def _initial_state(self, s: AsterState, obs: jax.Array) -> brax_base.State:
        zero = jnp.zeros((), jnp.float32)
        metrics = {k: zero for k in self.metric_names()}
        info = {"truncation": zero, "time_out": zero, "final_obs": obs, "steps": zero}
        return brax_base.State(pipeline_state=s, obs=obs, reward=zero, done=zero, metrics=metrics, info=info)

    @staticmethod
    def metric_names() -> tuple:
        return (
            "reward/target", "reward/safe", "reward/crash", "reward/smooth", "reward/shaping", "traversals",
            "inverted_traversals", "inverted_traversals_strict", "traversal_dist", "traversal_att_err_deg",
            "payload_above_rotor_time", "cable_slack_time", "speed_per_step", "crash", "crash/quad_ground", "crash/quad_wall",
            "crash/payload_ground", "crash/payload_wall", "crash/nonfinite", "stalled", "missed", "terminated", "truncated",
            "track_completed", "completion_time",
        )

    def _fresh_operand(self, operand):
        rng, track = operand
        return self._fresh(rng, track)

    def _params(self, key) -> DynamicsParams:
        return dyn.randomize(key, self.nominal, self._spread) if self._spread else self.nominal

    def _fresh(self, rng: jax.Array, track: Optional[tr.TrackArrays]):
        """(AsterState, obs) of a new episode; consumes this env's key ``rng``."""
        k_next, k_par, k_seed, k_wp = jax.random.split(rng, 4)
        params = self._params(k_par)
        lo, hi = jnp.asarray(self._lo), jnp.asarray(self._hi)
        if track is not None:
            n_wp = track.pos.shape[0]
            j = min(1, n_wp - 1)
            wp_pos = jnp.stack([track.pos[0], track.pos[j]])
            wp_rot = jnp.stack([track.rot[0], track.rot[j]])
            hover = hover_start(params, track.start_pos, track.start_yaw, lo)
            hover_a = dyn.hover_action(params)
            if self.cfg.hdss.hdss_fraction > 0.0:
                seed = hdss.seed_state(k_seed, params, wp_pos[0], wp_rot[0], self.cfg.hdss, lo, hi)
                use = jnp.asarray(track.start_hdss, bool)
                sys = _select(use, seed.state, hover)
                a_prev = jnp.where(use, seed.action, hover_a)
            else:  # a config without HDSS (hdss_fraction == 0) always starts from hover
                use, sys, a_prev = jnp.zeros((), bool), hover, hover_a
            is_hdss = use
            t_limit = jnp.maximum(jnp.round(track.time_limit / self.dt), 1).astype(jnp.int32)
        else:
            k1, k2, k3, k4 = jax.random.split(k_wp, 4)
            sp = self.sampler
            p1, r1 = tr.sample_first_waypoint(k1, sp)
            p2, r2 = tr.sample_next_waypoint(k2, p1, self._sampler_after_seed, r1)
            seed = hdss.composite_seed(k_seed, params, p1, r1, self.cfg.hdss, lo, hi)
            # A hover seed: the queue is drawn relative to the hover position instead.
            h1, hr1 = tr.sample_next_waypoint(k3, seed.state.x_q, sp)
            h2, hr2 = tr.sample_next_waypoint(k4, h1, sp, hr1)
            use = seed.is_hdss
            wp_pos = jnp.where(use, jnp.stack([p1, p2]), jnp.stack([h1, h2]))
            wp_rot = jnp.where(use, jnp.stack([r1, r2]), jnp.stack([hr1, hr2]))
            sys = seed.state
            a_prev = seed.action
            is_hdss = jnp.asarray(use, bool)
            t_limit = jnp.asarray(self.episode_steps, jnp.int32)
            if self.cfg.p_track_start > 0.0:  # static: an evaluation track's start, before p1
                use_t = jax.random.uniform(jax.random.fold_in(k_seed, 0x57A7)) < self.cfg.p_track_start
                t_sys, t_a = track_start(params, p1, r1, lo, hi)
                sys, a_prev = _select(use_t, t_sys, sys), _select(use_t, t_a, a_prev)
                wp_pos = _select(use_t, jnp.stack([p1, p2]), wp_pos)
                wp_rot = _select(use_t, jnp.stack([r1, r2]), wp_rot)
                is_hdss = is_hdss & ~use_t
            if self._bank is not None:  # static: no bank code without one
                use_b, b_sys, b_a, b_pos, b_rot = self._bank_start(jax.random.fold_in(k_seed, 0xBA4C))
                sys, a_prev, params = _select(use_b, b_sys, sys), _select(use_b, b_a, a_prev), \
                    _select(use_b, self.nominal, params)
                wp_pos, wp_rot = _select(use_b, b_pos, wp_pos), _select(use_b, b_rot, wp_rot)
                is_hdss = is_hdss & ~use_b
        s = AsterState(
            sys=sys, params=params, wp_pos=wp_pos.astype(jnp.float32), wp_rot=wp_rot.astype(jnp.float32),
            n_traversed=jnp.zeros((), jnp.int32), prev_action=jnp.clip(a_prev, -1.0, 1.0).astype(jnp.float32),
            t=jnp.zeros((), jnp.int32), t_limit=t_limit, t_wp=jnp.zeros((), jnp.int32), rng=k_next, is_hdss=is_hdss,
            clock=jnp.zeros((), jnp.int32), track=track,
        )
        return s, observation(self.cfg, s)

    def _bank_start(self, key):
        """A state drawn uniformly along a banked transition before its traversal:
        ``(use, sys, prev_action, wp_pos (2, 3), wp_rot (2, 3, 3))``."""
        bank = self._bank
        k_use, k_i, k_k, k_wp = jax.random.split(key, 4)
        use = jax.random.uniform(k_use) < self.cfg.p_transition
        i = jax.random.randint(k_i, (), 0, bank.size)
        k = jax.random.randint(k_k, (), 0, bank.t_pass[i])
        return (use, *self._bank_entry(bank, i, k, k_wp))

    def _bank_entry(self, bank, i, k, key):
        """Banked transition ``i`` at step ``k``: ``(sys, prev_action, wp_pos, wp_rot)`` with
        the inverted gate current and a waypoint after it drawn with ``key``."""
        sys = jax.tree_util.tree_map(lambda x: x[i, k], bank.states)
        a_prev = jnp.where(k > 0, bank.actions[i, jnp.maximum(k - 1, 0)], dyn.hover_action(self.nominal))  # k = 0: not the plan's first
        p2, r2 = tr.sample_next_waypoint(key, bank.gate_pos[i], self.sampler, bank.gate_rot[i])
        return sys, a_prev, jnp.stack([bank.gate_pos[i], p2]), jnp.stack([bank.gate_rot[i], r2])

    def demonstrations(self, key: jax.Array) -> tuple[np.ndarray, np.ndarray]:
        """Behaviour-cloning pairs from ``EnvConfig.transition_bank``: for every banked
        transition and every step before its traversal, the observation the env would give
        in that state (``_bank_start``'s: the inverted gate current, a freshly sampled
        waypoint after it, the plan's previous action or hover at step 0) and the plan's
        action there. Returns ``(obs (D, 37), action (D, 4))`` as numpy, ``D = sum(t_pass)``."""
        if self.cfg.transition_bank is None:
            raise ValueError("demonstrations need EnvConfig.transition_bank (a .npz from transitions.save_bank)")
        bank = self._bank if self._bank is not None else transitions.load_bank(self.cfg.transition_bank)
        n, m = bank.actions.shape[:2]
        keys = jax.random.split(key, n * m).reshape(n, m, -1)

        def one(i, k, key_k):
            sys, a_prev, wp_pos, wp_rot = self._bank_entry(bank, i, k, key_k)
            s = AsterState(sys=sys, params=self.nominal, wp_pos=wp_pos, wp_rot=wp_rot,
                           n_traversed=jnp.zeros((), jnp.int32), prev_action=jnp.clip(a_prev, -1.0, 1.0),
                           t=jnp.zeros((), jnp.int32), t_limit=jnp.asarray(self.episode_steps, jnp.int32),
                           t_wp=jnp.zeros((), jnp.int32),
                           rng=key_k, is_hdss=jnp.zeros((), bool), clock=jnp.zeros((), jnp.int32))
            return observation(self.cfg, s)

        per_step = jax.vmap(one, in_axes=(None, 0, 0))
        obs = jax.jit(jax.vmap(per_step, in_axes=(0, None, 0)))(jnp.arange(n), jnp.arange(m), keys)
        keep = np.arange(m)[None, :] < np.asarray(bank.t_pass)[:, None]
        return np.asarray(obs)[keep], np.asarray(bank.actions)[keep]

    def _resample_queue(self, operand):
        """Training queue after a traversal: [next, a fresh waypoint after next]."""
        rng, n, wp_pos, wp_rot = operand
        key = jax.random.fold_in(jax.random.fold_in(rng, 0x5EED), n)
        p, r = tr.sample_next_waypoint(key, wp_pos[1], self.sampler, wp_rot[1])
        return jnp.stack([wp_pos[1], p]), jnp.stack([wp_rot[1], r])


def _select(use, a, b):
    """Pytree ``a`` where ``use`` (a scalar bool) else ``b``, leaf by leaf."""
    return jax.tree_util.tree_map(lambda x, y: jnp.where(use, x, y), a, b)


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
    (``EnvConfig.episode_length_s``) ends training episodes. Domain randomisation is built
    into the env, so ``randomization_fn`` must be None; ``action_repeat`` must be 1.
    """
    del episode_length
    if action_repeat != 1:
        raise ValueError("AsterEnv runs at the 100 Hz control rate: action_repeat must be 1")
    if randomization_fn is not None:
        raise ValueError("AsterEnv randomises m_l and l itself (EnvConfig.randomize); pass randomization_fn=None")
    return EpisodeStatsWrapper(brax_training.VmapWrapper(env))
