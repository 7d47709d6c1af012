"""The configuration tree of a training run, its presets, overrides and JSON form.

One tree of frozen dataclasses with the paper's names::

    TrainConfig                 seed, chunking, checkpoints, init_policy, expert_policy
    ├── ppo: ppo.PPOConfig      PPO (num_envs, gamma, ...), with network: NetworkConfig
    └── env: EnvConfig
        ├── obs:       observation.ObservationConfig   k_q, k_v, k_l, frame, height
        ├── reward:    RewardConfig                    lambda_1..3, sigma_p, sigma_theta, C, r_exceed, r_bound, progress
        ├── traversal: TraversalConfig                 L, eps_theta
        ├── episode:   EpisodeConfig                   length_s, waypoint_timeout_s, workspace_lo/hi
        ├── sampler:   sampler.SamplerConfig           p_inverted, offset_xy, height, region_xy, heading_noise_deg
        ├── hdss:      hdss.HDSSConfig                 K, dt, hdss_fraction, sampling ranges
        ├── dynamics   overrides of dynamics.DynamicsParams.nominal, e.g. {"m_l": 0.042}
        ├── randomize  per-episode domain randomisation, field -> relative half-width
        └── reset_chunk  performance only

Every group checks its own fields when it is built (``ConfigError`` naming the field).
``override(config, "env.reward.r_bound", "50")`` sets one leaf from a string, typed by the
field (a leaf name that is unique in the tree may drop its groups: ``r_bound=50``);
``apply_overrides`` takes ``name=value`` strings, ``preset(name)`` the named starting points
(data: ``PRESETS``), ``to_dict`` / ``from_dict`` the JSON form of ``config.json``. A
``config.json`` of the earlier flat layout (before 2026-12-22) is read too (``_migrate``).
"""

from __future__ import annotations

import dataclasses
import json
import typing
from typing import Any, Mapping, Optional

import jax
import numpy as np

from aster_jax.dynamics import DynamicsParams
from aster_jax.hdss import HDSSConfig
from aster_jax.observation import ObservationConfig
from aster_jax.ppo import PPOConfig
from aster_jax.sampler import SamplerConfig
from aster_jax.validate import ConfigError, check, finite_number, floats, vector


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
    also charged for a stall (``EpisodeConfig.waypoint_timeout_s``)."""
    progress: float = 0.0
    """per metre, a progress reward (not in the paper; 0: off), as in drone-racing RL:
    ``+progress * (|x_q - p_wp| - |x_q' - p_wp|)`` toward the waypoint current before the
    step, logged as ``reward/shaping``."""

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            check(finite_number(v) and v >= 0, f.name, "must be a finite number >= 0", v)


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
            params = self.dynamics_params()
        except (ValueError, TypeError) as e:
            raise ConfigError("dynamics", str(e)) from None
        for name, s in self.randomize:
            check(hasattr(params, name) and name not in ("dt", "n_substeps"), "randomize",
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

    def dynamics_params(self) -> DynamicsParams:
        """Nominal dynamics parameters with the ``dynamics`` overrides applied."""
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


def on_accelerator() -> bool:
    return jax.default_backend() in ("gpu", "cuda", "rocm", "tpu")


# Presets: named starting points, as overrides of TrainConfig(). "default" is sized for the
# machine: the paper's scale on a GPU, a CPU-sized batch otherwise (results/README.md).
PRESETS: dict[str, dict[str, Any]] = {
    "default": {"ppo.num_envs": 512, "ppo.unroll_length": 32, "ppo.num_minibatches": 8, "ppo.num_epochs": 2,
                "ppo.total_env_steps": 120_000_000, "ppo.gamma": 0.995},
    "default-gpu": {"ppo.num_envs": 8192, "ppo.unroll_length": 32, "ppo.num_minibatches": 16, "ppo.num_epochs": 4,
                    "ppo.gamma": 0.995},
    "smoke": {"ppo.num_envs": 32, "ppo.unroll_length": 16, "ppo.num_minibatches": 4, "ppo.num_epochs": 2,
              "ppo.total_env_steps": 32 * 16 * 6, "iterations_per_call": 2, "checkpoint_every": 1},
}


def preset(name: str) -> TrainConfig:
    """``default`` (the paper's settings, sized for this machine: ``default-gpu`` on an
    accelerator) or ``smoke`` (a minute on a CPU; CI)."""
    if name == "default" and on_accelerator():
        name = "default-gpu"
    if name not in PRESETS:
        raise ConfigError("preset", f"unknown preset {name!r} (choose from default, smoke)")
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
            f = float(value)
            if not f.is_integer():
                raise ValueError(value)
            return int(f)
        if typ is float or isinstance(default, float):
            if isinstance(value, bool):
                raise ValueError(value)
            return float(value)
        if typ is tuple or origin is tuple or isinstance(default, tuple):
            if isinstance(value, str):
                value = json.loads(value) if value.strip().startswith("[") else value.split(",")
            elem = int if (args and args[0] is int) or (default and isinstance(default[0], int)) else float
            return tuple(int(float(v)) if elem is int else float(v) for v in value)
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
        if isinstance(x, (np.generic, jax.Array)):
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
