"""The configuration tree of a training run, its presets, overrides and JSON form.

One tree of frozen dataclasses with the paper's names::

    TrainConfig                 seed, chunking, checkpoints, init_policy, expert_policy
    ├── ppo: PPOConfig          PPO (num_envs, gamma, ...), with network: NetworkConfig
    └── env: EnvConfig
        ├── obs:       observation.ObservationConfig   k_q, k_v, k_l, frame, height, reveal_distance
        ├── reward:    RewardConfig                    lambda_1..3, sigma_p, sigma_theta, C, r_exceed, r_bound, r_stall, progress
        ├── traversal: TraversalConfig                 L, eps_theta
        ├── episode:   EpisodeConfig                   length_s, waypoint_timeout_s, workspace_lo/hi
        ├── sampler:   SamplerConfig                   p_inverted, offset_xy, height, region_xy, heading_noise_deg
        ├── hdss:      HDSSConfig                      K, dt, hdss_fraction, sampling ranges
        ├── roll_seed: RollSeedConfig                  share of roll seeds and their ranges (not in the paper)
        ├── dynamics   overrides of the nominal vehicle (vehicle.NOMINAL), e.g. {"m_l": 0.042}
        ├── randomize  per-episode domain randomisation, field -> relative half-width
        └── reset_chunk  performance only

Every group checks its own fields when it is built (``ConfigError`` naming the field).
``override(config, "env.reward.r_bound", "50")`` sets one leaf from a string, typed by the
field (a leaf name that is unique in the tree may drop its groups: ``r_bound=50``);
``apply_overrides`` takes ``name=value`` strings, ``preset(name)`` the named starting points
(data: ``PRESETS``), ``to_dict`` / ``from_dict`` the JSON form of ``config.json``. A
``config.json`` of the earlier flat layout (before 2026-12-22) is read too (``_migrate``).

No jax: the tree, its presets and every override are checked before the numerical stack is
imported (``aster-jax train --set ...`` answers a bad value at once).
"""

from __future__ import annotations

import dataclasses
import json
import typing
from typing import Any, Mapping, Optional

import math
import sys

import numpy as np

from aster_jax import vehicle
from aster_jax.observation import ObservationConfig
from aster_jax.validate import ConfigError, check, finite_number, floats, vector

ACTIVATION_NAMES = ("elu", "relu", "swish", "tanh")  # networks.ACTIVATIONS


# ============================================================================ groups of other modules
# The config groups of the sampler, HDSS, the networks and PPO live here, not beside the code
# that uses them, so that the whole tree (and every --set) is checked without importing jax;
# ``sampler.SamplerConfig``, ``hdss.HDSSConfig``, ``networks.NetworkConfig`` and
# ``ppo.PPOConfig`` are these classes.
@dataclasses.dataclass(frozen=True)
class SamplerConfig:
    """Ranges of the random waypoint sampler (SPEC §7; this project's choices where the paper
    is silent). The defaults are the evaluation protocol's random tracks."""

    p_inverted: float = 0.3
    """probability that a sampled waypoint is inverted (chosen; the paper gives none)."""
    offset_xy: float = 2.0
    """m, the next waypoint lies ``U([-offset_xy, offset_xy]^2)`` from the previous one (SPEC §7)."""
    height: tuple = (0.5, 3.0)
    """m, absolute height range ``(lo, hi)`` of sampled waypoints (SPEC §7)."""
    region_xy: float = 5.0
    """m, sampled waypoints stay within ``|x|, |y| <= region_xy`` (offsets mirrored; chosen)."""
    heading_noise_deg: float = 45.0
    """deg, ``x_T`` = the direction of travel turned by ``U(-x, x)`` (chosen)."""

    def __post_init__(self):
        if isinstance(self.height, list):
            object.__setattr__(self, "height", tuple(self.height))
        check(finite_number(self.p_inverted) and 0.0 <= self.p_inverted <= 1.0,
              "p_inverted", "must be a probability in [0, 1]", self.p_inverted)
        for name in ("offset_xy", "region_xy"):
            check(finite_number(getattr(self, name)) and getattr(self, name) >= 0.0, name,
                  "must be a finite number >= 0", getattr(self, name))
        check(finite_number(self.heading_noise_deg) and 0.0 <= self.heading_noise_deg <= 180.0,
              "heading_noise_deg", "must be in [0, 180] degrees", self.heading_noise_deg)
        check(vector(self.height, 2) and self.height[0] <= self.height[1], "height",
              "must be two heights (lo, hi) with lo <= hi", self.height)


@dataclasses.dataclass(frozen=True)
class HDSSConfig:
    """Sampling ranges of the seeding (chosen here; the paper gives only K and dt)."""

    K: int = 60  # back-propagation steps (paper Table I)
    dt: float = 0.01  # s, step (paper)
    hdss_fraction: float = 0.9  # share of HDSS seeds in composite resets (paper: 90 %)
    n_candidates: int = 8  # candidates per seed at most; the first feasible one is kept
    n_first: int = 2  # drawn for every seed (vmap); the other n_candidates - n_first only for
    #                  the seeds whose first draws all failed (~10 % of them)
    retry_fraction: float = 0.25  # under vmap, the second round serves at most this share of the
    #                  batch (sparse.sparse_cond_bounded); failures beyond it keep their first round
    speed: tuple = (1.0, 4.0)  # m/s, goal speed
    approach_cone_deg: float = 30.0  # deg, goal velocity direction within this cone about +x_T
    tilt_max_deg: float = 20.0  # deg, goal thrust axis within this cone about z_T (< eps_theta)
    thrust: tuple = (0.2, 2.5)  # goal thrust / ((m_q + m_l) g)
    cable_cone_deg: float = 30.0  # deg, goal cable direction within this cone about -z_B
    swing_rate_max: float = 2.0  # rad/s, goal |rho_dot|
    tension_rate: float = 2.0  # 1/s, goal d|N|/dt / |N| in [-x, x]
    tension_accel: float = 10.0  # 1/s^2, goal d2|N|/dt2 / |N| in [-x, x]
    snap_max: float = 40.0  # m/s^4, per-axis half-width of the random snap target
    snap_tau: float = 0.1  # s, time constant of the snap random process
    jerk_max: float = 20.0  # m/s^3, per-axis half-width of the random quadrotor jerk (slack)
    jerk_tau: float = 0.1  # s, time constant of the jerk random process
    slack_accel: float = 3.0  # m/s^2, taut -> slack (back in time) below this |N| / m_l
    impact_speed: tuple = (0.2, 1.0)  # m/s, separating speed before a re-tautening impact
    eps_theta_deg: float = 25.0  # deg, attitude tolerance at the gate (paper Table I)
    min_steps: int = 20  # a truncated seed must lie at least this many steps before the goal
    lead: bool = True  # lead-compensate the implied commands for motor lag and rate loop

    def __post_init__(self):
        if not 0.0 <= self.hdss_fraction <= 1.0:
            raise ValueError(f"hdss_fraction must be in [0, 1], got {self.hdss_fraction}")
        if self.K < 3 or self.n_candidates < 1:
            raise ValueError("K must be >= 3 and n_candidates >= 1")
        if not 1 <= self.n_first <= self.n_candidates:
            raise ValueError(f"n_first must be in [1, n_candidates], got {self.n_first}")
        if not 0.0 < self.retry_fraction <= 1.0:
            raise ValueError(f"retry_fraction must be in (0, 1], got {self.retry_fraction}")
        if not 2 <= self.min_steps <= self.K:
            raise ValueError(f"min_steps must be in [2, K], got {self.min_steps}")
        if not 0.0 < self.tilt_max_deg < self.eps_theta_deg:
            raise ValueError("tilt_max_deg must be in (0, eps_theta_deg)")


@dataclasses.dataclass(frozen=True)
class RollSeedConfig:
    """Roll seeds (not in the paper; ``rollseed.py``): a ``share`` of the training resets
    starts on a half-roll into an inverted gate, flown forward with the real dynamics from
    upright flight, the gate placed where the roll ends. HDSS back-propagates from the gate
    with a smooth random snap and so almost never seeds the rotation from upright flight
    itself (``results/screening.md``); these seeds contain it. 0 (the default): off."""

    share: float = 0.0
    """probability that a training reset is a roll seed (an infeasible draw, 12 % of them at
    the defaults, falls back to the composite reset; 75 % of the seeds start upright)."""
    speed: tuple = (1.5, 4.0)
    """m/s, horizontal speed of the upright flight before the roll."""
    climb: tuple = (-0.5, 2.0)
    """m/s, its vertical speed."""
    pre_steps: tuple = (0, 40)
    """steps of hover thrust before the roll begins (inclusive range)."""
    post_steps: tuple = (0, 12)
    """steps of zero rates after the tilt passes 160 deg, before the gate (inclusive range)."""
    thrust: tuple = (-0.2, 0.9)
    """normalised thrust command during the roll (the action's first entry)."""
    pitch_rate: float = 0.3
    """normalised pitch-rate command during the roll, ``U(-x, x)``."""
    min_lead: int = 8
    """the episode starts at a uniform step of the flight up to this many steps before the gate."""

    def __post_init__(self):
        for name in ("speed", "climb", "pre_steps", "post_steps", "thrust"):
            v = getattr(self, name)
            if isinstance(v, list):
                object.__setattr__(self, name, tuple(v))
            check(vector(getattr(self, name), 2) and getattr(self, name)[0] <= getattr(self, name)[1], name,
                  "must be a range (lo, hi) with lo <= hi", v)
        check(finite_number(self.share) and 0.0 <= self.share <= 1.0, "share", "must be a probability in [0, 1]",
              self.share)
        for name in ("pre_steps", "post_steps"):
            lo, hi = getattr(self, name)
            check(lo == int(lo) and lo >= 0 and hi == int(hi), name, "must be whole numbers of steps >= 0",
                  getattr(self, name))
            object.__setattr__(self, name, (int(lo), int(hi)))
        check(finite_number(self.pitch_rate) and 0.0 <= self.pitch_rate <= 1.0, "pitch_rate",
              "must be in [0, 1] (a normalised rate)", self.pitch_rate)
        check(isinstance(self.min_lead, int) and not isinstance(self.min_lead, bool) and self.min_lead >= 1,
              "min_lead", "must be a positive integer", self.min_lead)


@dataclasses.dataclass(frozen=True)
class NetworkConfig:
    """What is needed to rebuild the networks (saved next to every checkpoint)."""

    observation_size: int = 37
    action_size: int = 4
    hidden_sizes: tuple[int, ...] = (128, 128)  # paper: two hidden layers of 128
    activation: str = "tanh"  # not given by the paper
    normalize_observations: bool = False  # running mean/std before the MLPs (brax's Welford)
    init_std: float = 0.6  # initial std of the pre-tanh Gaussian

    def __post_init__(self):
        if self.activation not in ACTIVATION_NAMES:
            raise ValueError(f"activation must be one of {sorted(ACTIVATION_NAMES)}, got {self.activation!r}")
        object.__setattr__(self, "hidden_sizes", tuple(int(h) for h in self.hidden_sizes))


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """PPO hyper-parameters (defaults: the paper's scale on a GPU; see train.py presets)."""

    num_envs: int = 8192  # B, parallel environments (paper: 8,192)
    unroll_length: int = 32  # T, env steps per environment per iteration
    num_minibatches: int = 16  # M, minibatches per epoch (N / M samples each)
    num_epochs: int = 4  # passes over the rollout per iteration
    total_env_steps: int = 410_000_000  # paper: 4.1e8
    learning_rate: float = 3e-4  # adam
    max_grad_norm: float = 1.0  # optax.clip_by_global_norm
    gamma: float = 0.99  # discount
    gae_lambda: float = 0.95
    clip_eps: float = 0.2  # surrogate clipping
    value_coef: float = 0.5
    entropy_coef: float = 1e-3  # entropy of the pre-tanh Gaussian
    reward_scaling: float = 1.0  # rewards are multiplied by this in GAE
    normalize_advantage: bool = True  # per minibatch
    desired_kl: float = 0.0  # > 0: rsl_rl's adaptive learning rate toward this KL per minibatch (0: fixed)
    expert_coef: float = 0.0  # weight of the DAgger term toward ``Trainer(expert=...)`` (0: off)
    network: NetworkConfig = NetworkConfig()

    def __post_init__(self):
        for name in ("num_envs", "unroll_length", "num_minibatches", "num_epochs", "total_env_steps"):
            if int(getattr(self, name)) <= 0:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if (self.num_envs * self.unroll_length) % self.num_minibatches:
            raise ValueError(f"num_envs * unroll_length = {self.num_envs * self.unroll_length} must be "
                             f"divisible by num_minibatches = {self.num_minibatches}")
        if not 0.0 <= self.gamma <= 1.0 or not 0.0 <= self.gae_lambda <= 1.0:
            raise ValueError("gamma and gae_lambda must lie in [0, 1]")
        if not self.desired_kl >= 0.0:
            raise ValueError(f"desired_kl must be >= 0 (0: a fixed learning rate), got {self.desired_kl}")
        if not self.expert_coef >= 0.0:
            raise ValueError(f"expert_coef must be >= 0 (0: off), got {self.expert_coef}")

    @property
    def steps_per_iteration(self) -> int:
        return self.num_envs * self.unroll_length

    @property
    def num_iterations(self) -> int:
        return max(1, math.ceil(self.total_env_steps / self.steps_per_iteration))


# ============================================================================ env groups
@dataclasses.dataclass(frozen=True)
class RewardConfig:
    """The reward terms (paper II-E, Table I) and one shaping term that the paper does not have.
    Each term is logged per step as ``reward/target``, ``reward/safe``, ``reward/crash``,
    ``reward/smooth`` and ``reward/shaping`` (``env.METRICS``)."""

    sigma_p: float = 3.0  # Table I
    """1/m, decay of the traversal position reward lambda_1 exp(-sigma_p |dx_q1|) (Table I)."""
    sigma_theta: float = 2.0
    """1/rad, decay of the traversal attitude reward lambda_2 exp(-sigma_theta theta_err)."""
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
    """penalty when the quadrotor or the payload leaves the workspace (terminates; Table I),
    also charged for a stall (``EpisodeConfig.waypoint_timeout_s``) unless ``r_stall`` is set."""
    r_stall: Optional[float] = None
    """penalty of a stall (not in the paper; None: ``r_bound``). A stall comes ``T`` steps
    after the last traversal, so at discount gamma it weighs ``gamma^T`` of a crash now
    (0.37 at 0.995 and 2 s), and a policy that cannot yet pass learns to wait in front of the
    gate; ``r_bound / gamma^T`` (27.3 there) makes waiting worth what an immediate crash is."""
    progress: float = 0.0
    """per metre, a progress reward (not in the paper; 0: off), as in drone-racing RL:
    ``+progress * (|x_q - p_wp| - |x_q' - p_wp|)`` toward the waypoint current before the
    step, logged as ``reward/shaping``."""

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.name == "r_stall" and v is None:
                continue
            check(finite_number(v) and v >= 0, f.name, "must be a finite number >= 0" + (
                " or None (r_bound)" if f.name == "r_stall" else ""), v)

    @property
    def stall_penalty(self) -> float:
        return self.r_bound if self.r_stall is None else self.r_stall


@dataclasses.dataclass(frozen=True)
class TraversalConfig:
    """The traversal test of a waypoint (SPEC §2, Table I): a plane crossing with
    ``|x_q - x_wp| < L`` and ``theta_err < eps_theta``."""

    L: float = 0.75
    """m, proximity of a traversal at the plane crossing (Table I)."""
    eps_theta: float = 25.0
    """deg, attitude tolerance: the rotation angle of (R_T^W)^T R_B^W (Table I)."""

    def __post_init__(self):
        check(finite_number(self.L) and self.L > 0, "L", "must be a finite number > 0", self.L)
        check(finite_number(self.eps_theta) and 0 < self.eps_theta <= 180, "eps_theta",
              "must be in (0, 180] degrees", self.eps_theta)


@dataclasses.dataclass(frozen=True)
class EpisodeConfig:
    """How a training episode ends (the workspace also bounds evaluation flights)."""

    length_s: float = 10.0
    """s, time limit of a training episode (chosen: 1000 steps at 100 Hz; truncation). Also the
    evaluation protocol's limit for random tracks."""
    waypoint_timeout_s: Optional[float] = None
    """s, stall limit of TRAINING episodes (not in the paper; None: off): an episode whose
    current waypoint is not traversed within this time (since the start or the last
    traversal) ends as a failure with ``-r_bound``, logged as ``stalled``. Without it a policy
    that cannot yet pass a gate learns to hover in front of it. Evaluation never uses it."""
    workspace_lo: tuple = (-8.0, -8.0, 0.1)
    """m, lower corner of the workspace W (Table I: [-8, 8]^2 x [0.1, 8]); leaving it terminates."""
    workspace_hi: tuple = (8.0, 8.0, 8.0)
    """m, upper corner of the workspace W."""

    def __post_init__(self):
        for name in ("workspace_lo", "workspace_hi"):
            object.__setattr__(self, name, floats(getattr(self, name)))
            check(vector(getattr(self, name), 3), name, "expected 3 finite numbers", getattr(self, name))
        check(all(a < b for a, b in zip(self.workspace_lo, self.workspace_hi)), "workspace_hi",
              f"must exceed workspace_lo {self.workspace_lo} on every axis", self.workspace_hi)
        check(finite_number(self.length_s) and self.length_s > 0, "length_s", "must be a finite number > 0",
              self.length_s)
        t = self.waypoint_timeout_s
        check(t is None or (finite_number(t) and t > 0), "waypoint_timeout_s",
              "must be None or a positive number of seconds", t)


def _freeze(mapping) -> tuple:
    """A mapping (or pairs) -> sorted tuple of (name, value) pairs: hashable, frozen."""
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
    """The ASTER task (``env.AsterEnv``). Defaults: paper Table I, and this project's
    documented choices where the paper is silent. Hashable (a static value under jit)."""

    obs: ObservationConfig = ObservationConfig()
    reward: RewardConfig = RewardConfig()
    traversal: TraversalConfig = TraversalConfig()
    episode: EpisodeConfig = EpisodeConfig()
    sampler: SamplerConfig = SamplerConfig()
    hdss: HDSSConfig = HDSSConfig()
    roll_seed: RollSeedConfig = RollSeedConfig()
    dynamics: Mapping = ()
    """overrides of ``DynamicsParams.nominal`` as a mapping, e.g. ``{"m_l": 0.042}``."""
    randomize: Mapping = (("l", 0.2), ("m_l", 0.2))
    """per-episode domain randomisation: field -> relative half-width (paper: m_l, l +-20 %);
    ``{}`` disables it."""
    reset_chunk: float = 1.0 / 128.0
    """performance only: under vmap, resets are computed for the ending environments only,
    in chunks of this fraction of the batch (``sparse.sparse_cond``)."""

    def __post_init__(self):
        for name in ("dynamics", "randomize"):
            try:
                object.__setattr__(self, name, _freeze(getattr(self, name)))
            except TypeError as e:
                raise ConfigError(name, str(e)) from None
        try:
            vehicle.check_overrides(dict(self.dynamics))
        except ValueError as e:
            raise ConfigError("dynamics", str(e)) from None
        for name, s in self.randomize:
            check(name in vehicle.NOMINAL, "randomize",
                  f"unknown or static dynamics field {name!r}", dict(self.randomize))
            check(finite_number(s) and 0 <= s < 1, "randomize", f"spread of {name!r} must be in [0, 1)",
                  dict(self.randomize))
        lo, hi = self.episode.workspace_lo, self.episode.workspace_hi
        z_lo, z_hi = self.sampler.height
        check(lo[2] < z_lo and z_hi < hi[2], "sampler.height",
              f"must lie inside the workspace height ({lo[2]}, {hi[2]})", self.sampler.height)
        r = self.sampler.region_xy
        check(-r > max(lo[0], lo[1]) and r < min(hi[0], hi[1]), "sampler.region_xy",
              "the waypoint region |x|, |y| <= region_xy must lie inside the workspace", r)
        check(finite_number(self.reset_chunk) and 0 < self.reset_chunk <= 1, "reset_chunk",
              "must be a fraction in (0, 1]", self.reset_chunk)

    def dynamics_params(self):
        """Nominal dynamics parameters with the ``dynamics`` overrides applied
        (``dynamics.DynamicsParams``; imports jax)."""
        from aster_jax.dynamics import DynamicsParams

        return DynamicsParams.nominal(**dict(self.dynamics))

    @property
    def dt(self) -> float:
        return float(dict(self.dynamics).get("dt", 0.01))

    @property
    def episode_steps(self) -> int:
        return max(1, int(round(self.episode.length_s / self.dt)))

    @property
    def observation_size(self) -> int:
        return self.obs.size


# ============================================================================ the run
@dataclasses.dataclass(frozen=True)
class ValidationConfig:
    """The periodic evaluation of a training run: every ``every`` iterations (and at the end)
    the current deterministic policy flies ``tracks`` of the protocol's random 10-waypoint
    tracks drawn with ``seed`` (``evaluate.Validation``); the figures go to metrics.csv
    (``eval/*``), TensorBoard and the progress line."""

    every: int = 0
    """iterations between evaluations (0: off); rounded to whole compiled calls."""
    tracks: int = 100
    """random tracks flown each time."""
    seed: int = 2
    """seed of the tracks (2: the project's validation tracks, `aster-jax eval --seed 2`)."""

    def __post_init__(self):
        for name in ("every", "tracks", "seed"):
            v = getattr(self, name)
            check(isinstance(v, int) and not isinstance(v, bool) and v >= (1 if name == "tracks" else 0), name,
                  "must be a non-negative integer" if name != "tracks" else "must be a positive integer", v)


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One training run (``train.train``); every leaf can be set with ``--set path=value``."""

    seed: int = 0
    """the run's PRNG seed: initial weights, environments, exploration, minibatches."""
    iterations_per_call: int = 10
    """PPO iterations per compiled call (the host reports and checkpoints in between)."""
    checkpoint_every: int = 5
    """calls between checkpoints (also one at the end)."""
    keep_checkpoints: int = 3
    init_policy: str = ""
    """a saved policy whose weights a new run starts from ("": fresh; see ``rundir.load_policy``)."""
    expert_policy: str = ""
    """the frozen expert of ``ppo.expert_coef`` (a saved policy)."""
    validation: ValidationConfig = ValidationConfig()
    ppo: PPOConfig = PPOConfig()
    env: EnvConfig = EnvConfig()

    def __post_init__(self):
        for name in ("iterations_per_call", "checkpoint_every", "keep_checkpoints"):
            v = getattr(self, name)
            check(isinstance(v, int) and not isinstance(v, bool) and v > 0, name, "must be a positive integer", v)


_ACCELERATOR_PLUGINS = ("jax_cuda12_plugin", "jax_cuda13_plugin", "jax_rocm60_plugin", "jax_rocm7_plugin", "libtpu",
                        "jax_plugins")


def on_accelerator() -> bool:
    """Whether jax computes on a GPU or TPU. Without an accelerator plugin installed (and jax
    not yet imported) the answer is no without importing jax: jax's backend is then the CPU."""
    import importlib.util

    if "jax" not in sys.modules and not any(importlib.util.find_spec(m) for m in _ACCELERATOR_PLUGINS):
        return False
    import jax

    return jax.default_backend() in ("gpu", "cuda", "rocm", "tpu")


# Presets: named starting points, as overrides of TrainConfig(). "default" is sized for the
# machine: the paper's scale on a GPU, a CPU-sized batch otherwise (results/README.md).
PRESETS: dict[str, dict[str, Any]] = {
    "default": {"ppo.num_envs": 512, "ppo.unroll_length": 32, "ppo.num_minibatches": 8, "ppo.num_epochs": 2,
                "ppo.total_env_steps": 120_000_000, "ppo.gamma": 0.995},
    "default-gpu": {"ppo.num_envs": 8192, "ppo.unroll_length": 32, "ppo.num_minibatches": 16, "ppo.num_epochs": 4,
                    "ppo.gamma": 0.995},
    # the from-scratch recipe of issue 35 (results/screening.md, arm aster-height-rslbatch):
    # the heading-frame observation with the height above the floor, the inverted gate revealed
    # at 1.5 m, 60 % roll seeds, a stall priced as an immediate crash (r_bound / 0.995^200), and
    # rsl_rl's batch geometry (4096 envs x 32 steps, 4 minibatches x 5 epochs, the learning rate
    # adapted at KL 0.01, initial std 1.0), validated as it trains
    "aster": {"ppo.num_envs": 4096, "ppo.unroll_length": 32, "ppo.num_minibatches": 4, "ppo.num_epochs": 5,
              "ppo.desired_kl": 0.01, "ppo.network.init_std": 1.0,
              "ppo.total_env_steps": 410_000_000, "ppo.gamma": 0.995, "env.obs.frame": "heading",
              "env.obs.height": True, "env.obs.reveal_distance": 1.5, "env.episode.waypoint_timeout_s": 2.0,
              "env.roll_seed.share": 0.6, "env.reward.r_stall": 27.251088, "validation.every": 25,
              "validation.tracks": 100, "validation.seed": 2},
    "smoke": {"ppo.num_envs": 32, "ppo.unroll_length": 16, "ppo.num_minibatches": 4, "ppo.num_epochs": 2,
              "ppo.total_env_steps": 32 * 16 * 6, "iterations_per_call": 2, "checkpoint_every": 1},
}


def preset(name: str) -> TrainConfig:
    """``default`` (the paper's settings, sized for this machine: ``default-gpu`` on an
    accelerator), ``aster`` (the from-scratch recipe that learns inverted flight here) or
    ``smoke`` (a minute on a CPU; CI)."""
    if name == "default" and on_accelerator():
        name = "default-gpu"
    if name not in PRESETS:
        raise ConfigError("preset", f"unknown preset {name!r} (choose from {', '.join(n for n in PRESETS if n != 'default-gpu')})")
    return apply_overrides(TrainConfig(), [f"{k}={_text(v)}" for k, v in PRESETS[name].items()])


def _text(v) -> str:
    return json.dumps(v) if isinstance(v, (dict, list, tuple, bool)) or v is None else str(v)


# ============================================================================ overrides
def leaf_paths(cfg) -> list[str]:
    """Every leaf of the tree, as dotted paths (``env.reward.r_bound``)."""
    out = []
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        out += [f"{f.name}.{p}" for p in leaf_paths(v)] if dataclasses.is_dataclass(v) else [f.name]
    return out


def get(cfg, path: str):
    for p in path.split("."):
        cfg = getattr(cfg, p)
    return cfg


def resolve(cfg, name: str) -> str:
    """The full path of ``name``: itself, or the one leaf that ends with it."""
    paths = leaf_paths(cfg)
    if name in paths:
        return name
    matches = [p for p in paths if p.endswith("." + name)]
    if len(matches) == 1:
        return matches[0]
    hint = f" (ambiguous: {', '.join(matches)})" if matches else _renamed_hint(name)
    raise ConfigError(name, f"unknown config field{hint}")


def override(cfg, path: str, value: Any):
    """``cfg`` with the leaf ``path`` (full or unique) set to ``value`` (a command-line string
    or a JSON value), typed by the field; every group on the way is rebuilt (and checked)."""
    path = resolve(cfg, path)
    head, _, rest = path.partition(".")
    if rest:
        try:
            new = override(getattr(cfg, head), rest, value)
        except ConfigError as e:
            raise e.within(head) from None
    else:
        new = coerce(value, typing.get_type_hints(type(cfg))[head], getattr(cfg, head), head)
    try:
        return dataclasses.replace(cfg, **{head: new})
    except ConfigError:
        raise
    except (ValueError, TypeError) as e:
        raise ConfigError(head, str(e)) from None


def apply_overrides(cfg, overrides) -> Any:
    """Apply ``name=value`` strings in order (``ppo.num_envs=256``, ``env.traversal.L=0.5``,
    ``r_bound=50``)."""
    for item in overrides:
        if "=" not in item:
            raise ConfigError(str(item), "an override must look like name=value")
        name, value = (s.strip() for s in item.split("=", 1))
        cfg = override(cfg, name, value)
    return cfg


def _whole(v) -> int:
    """``v`` as an int if it is a whole number (``4``, ``"4"``, ``4.0``), else ValueError."""
    f = float(v)
    if not f.is_integer():
        raise ValueError(v)
    return int(f)


def coerce(value: Any, typ: Any, default: Any, where: str) -> Any:
    """A command-line string or JSON value as a field's type (``typ``, ``default``'s type)."""
    origin, args = typing.get_origin(typ), typing.get_args(typ)
    if origin is typing.Union and type(None) in args:  # Optional[X]
        if value is None or (isinstance(value, str) and value.strip().lower() in ("none", "null")):
            return None
        inner = next(a for a in args if a is not type(None))
        return coerce(value, inner, inner(), where)
    try:
        if typ is Mapping or origin is Mapping or (typ is Any and isinstance(value, (str, dict))):
            return json.loads(value) if isinstance(value, str) else dict(value)
        if typ is bool or isinstance(default, bool):
            if isinstance(value, str):
                if value.lower() in ("1", "true", "yes", "on"):
                    return True
                if value.lower() in ("0", "false", "no", "off"):
                    return False
                raise ValueError(value)
            if not isinstance(value, (bool, int)):
                raise ValueError(value)
            return bool(value)
        if typ is int or (isinstance(default, int) and not isinstance(default, bool)):
            return _whole(value)
        if typ is float or isinstance(default, float):
            if isinstance(value, bool):
                raise ValueError(value)
            return float(value)
        if typ is tuple or origin is tuple or isinstance(default, tuple):
            if isinstance(value, str):
                value = json.loads(value) if value.strip().startswith("[") else value.split(",")
            elem = int if (args and args[0] is int) or (default and isinstance(default[0], int)) else float
            return tuple(_whole(v) if elem is int else float(v) for v in value)
        if typ is str or isinstance(default, str):
            return str(value)
    except (ValueError, TypeError, json.JSONDecodeError):
        name = getattr(typ, "__name__", str(typ))
        raise ConfigError(where, f"cannot read {value!r} as {name}") from None
    return value


# ============================================================================ JSON
def to_dict(cfg) -> dict:
    """The JSON form: groups as objects, tuples as lists, mappings as objects."""
    def conv(x):
        if dataclasses.is_dataclass(x):
            out = {}
            for f in dataclasses.fields(x):
                v = getattr(x, f.name)
                out[f.name] = dict(conv(v)) if f.name in ("dynamics", "randomize") else conv(v)
            return out
        if isinstance(x, tuple):
            return [conv(v) for v in x]
        if isinstance(x, np.generic) or hasattr(x, "__array__"):  # numpy or jax values
            return np.asarray(x).tolist()
        return x

    return conv(cfg)


def from_dict(cls, data: Mapping, where: str = ""):
    """Build the dataclass ``cls`` from its JSON form, refusing unknown fields (missing ones
    keep their defaults)."""
    if not isinstance(data, Mapping):
        raise ConfigError(where or cls.__name__, f"expected a mapping, got {data!r}")
    base, hints = cls(), typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise ConfigError(where or cls.__name__, f"unknown field(s) {', '.join(unknown)} (known: {', '.join(names)})")
    kwargs = {}
    for name, value in data.items():
        path = f"{where}.{name}" if where else name
        default = getattr(base, name)
        if dataclasses.is_dataclass(default):
            kwargs[name] = from_dict(type(default), value, path)
        elif name in ("dynamics", "randomize"):
            kwargs[name] = value
        else:
            kwargs[name] = coerce(value, hints[name], default, path)
    try:
        return cls(**kwargs)
    except ConfigError as e:
        raise e.within(where) from None
    except (ValueError, TypeError) as e:
        raise ConfigError(where or cls.__name__, str(e)) from None


def train_config_from_dict(data: Mapping) -> TrainConfig:
    """``TrainConfig`` from a ``config.json`` (the current layout or the earlier flat one)."""
    return from_dict(TrainConfig, _migrate(dict(data)))


def dumps(cfg) -> str:
    return json.dumps(to_dict(cfg), indent=2)


# ============================================================================ the earlier layout
# config.json files written before 2026-12-22 have a flat env section; these are its names.
_FLAT_ENV = {
    "k_q": "obs.k_q", "k_v": "obs.k_v", "k_l": "obs.k_l", "obs_frame": "obs.frame", "obs_height": "obs.height",
    "sigma_p": "reward.sigma_p", "sigma_theta": "reward.sigma_theta", "C": "reward.C",
    "lambda_1": "reward.lambda_1", "lambda_2": "reward.lambda_2", "lambda_3": "reward.lambda_3",
    "r_exceed": "reward.r_exceed", "r_bound": "reward.r_bound", "shaping_progress": "reward.progress",
    "L": "traversal.L", "eps_theta": "traversal.eps_theta",
    "episode_length_s": "episode.length_s", "waypoint_timeout_s": "episode.waypoint_timeout_s",
    "workspace_lo": "episode.workspace_lo", "workspace_hi": "episode.workspace_hi",
    "p_inverted": "sampler.p_inverted", "wp_offset_xy": "sampler.offset_xy", "wp_height": "sampler.height",
    "wp_region_xy": "sampler.region_xy", "heading_noise_deg": "sampler.heading_noise_deg",
    "dynamics": "dynamics", "randomize": "randomize", "hdss": "hdss", "reset_chunk": "reset_chunk",
}
# Options removed on 2026-12-22 (experiments/README.md; code at c38de29), with their "off" values.
_REMOVED = {
    "env": {"obs_next_rot": False, "obs_rates": False, "miss_penalty": None, "miss_radius": 1.5,
            "wp_min_separation": 0.0, "wp_height_inverted_lo": None, "wp_inverted_max_drop": None,
            "wp_tilt_share": 0.0, "wp_ahead_share": 0.0, "p_inverted_after_seed": None, "shaping_attitude": 0.0,
            "shaping_sigma": 1.0, "shaping_floor": 0.0, "floor_margin": 0.3, "eps_inverted_start": None,
            "eps_curriculum_steps": 0, "p_track_start": 0.0, "transition_bank": None, "p_transition": 0.0},
    "env.hdss": {"flip": 0.0, "flip_accel": [1.0, 2.0]},
    "ppo": {"demo_coef": 0.0, "demo_batch": 256, "noise_corr": 0.0},
    "": {"task": "aster"},
}


def _drop_removed(section: dict, where: str) -> dict:
    out = {}
    for k, v in section.items():
        if k in _REMOVED.get(where, {}):
            if v != _REMOVED[where][k]:
                raise ConfigError(f"{where}.{k}" if where else k,
                                  f"this option was removed (experiments/README.md; its code is at commit c38de29), "
                                  f"and this run uses it ({v!r})")
            continue
        out[k] = v
    return out


def _migrate(data: dict) -> dict:
    """A ``config.json`` of either layout -> the current one."""
    data = _drop_removed(data, "")
    if isinstance(data.get("ppo"), dict):
        data["ppo"] = _drop_removed(data["ppo"], "ppo")
    env = data.get("env")
    if isinstance(env, dict) and any(k in _FLAT_ENV and "." in _FLAT_ENV[k] for k in env):
        env = _drop_removed(env, "env")
        grouped: dict = {}
        for k, v in env.items():
            if k not in _FLAT_ENV:
                raise ConfigError(f"env.{k}", "unknown field of the earlier config layout")
            group, _, leaf = _FLAT_ENV[k].rpartition(".")
            (grouped.setdefault(group, {}) if group else grouped)[leaf] = v
        if isinstance(grouped.get("hdss"), dict):
            grouped["hdss"] = _drop_removed(grouped["hdss"], "env.hdss")
        data["env"] = grouped
    elif env is None:
        data.pop("env", None)
    return data


def _renamed_hint(name: str) -> str:
    leaf = name.split(".")[-1]
    if leaf in _FLAT_ENV and "." in _FLAT_ENV[leaf]:
        return f" (now env.{_FLAT_ENV[leaf]})"
    if any(leaf in fields for fields in _REMOVED.values()):
        return " (removed; see experiments/README.md)"
    return ""
