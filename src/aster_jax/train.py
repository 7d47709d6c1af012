"""Training runs: typed config with presets and overrides, run directories, checkpoints,
progress reporting, resume, and ``load_policy``. Called by the ``aster-jax train`` CLI and
by notebooks.

Owns the host side of training. The algorithm is ``ppo.py`` (one compiled program per chunk
of iterations); the host only reports progress and writes checkpoints between chunks.
It must not change the environment or the dynamics.

Run directory layout::

    RUN_DIR/config.json      resolved TrainConfig (every field), written before training
    RUN_DIR/metrics.csv      one row per PPO iteration
    RUN_DIR/tb/              TensorBoard events (tensorboardX)
    RUN_DIR/checkpoints/N/   orbax: ``state`` (whole TrainState), ``policy`` (PolicyParams),
                             ``meta`` (JSON: iteration, env steps, network and full config)
    RUN_DIR/policy/          the final policy: ``params`` (orbax) + ``network.json``

Each checkpoint and policy folder also holds ``files.sha256`` (every file's SHA-256). Loading
checks it first, so a damaged folder gives a one-line error naming the file, and orbax never
reads it; folders without the file (written before it existed) load unchecked.

Tasks: ``aster`` (``aster_jax.env.AsterEnv``, the default) and ``point_mass`` (a 2-D point
mass reaching a goal; a seconds-scale task for tests and debugging).

Presets: ``default`` (the paper's network, rewards and 90 % HDSS mix; 8,192 envs on a GPU,
512 envs and 5e7 steps on a CPU), ``smoke`` (32 envs, 6 iterations: CI), ``point_mass``.
Overrides: ``name=value`` strings, typed by the field (``ppo.num_envs=256``, ``env.L=0.5``,
``hidden_sizes=64,64``, ``env.dynamics={"m_l": 0.04}``); a unique leaf name may drop its section.

Reported per iteration (metrics.csv, TensorBoard, progress line): ``episode/*`` are means over
the episodes that ended in the iteration (return, length, and the per-episode sums of the env's
``state.metrics``: ``episode/traversals`` is traversals per episode); ``episode/success`` is
the share of episodes that ended without a crash (time limit or finished track); ``loss/*``
are means over epochs and minibatches.

Timing: the training program is compiled ahead of time on a thread while the env reset
compiles and runs; ``compile_s`` is reported apart from ``train_s``. The JAX persistent
compilation cache is on (``$ASTER_JAX_CACHE`` or ``~/.cache/aster_jax/xla``).

Interrupts: Ctrl-C or SIGTERM checkpoint the last completed chunk and exit (130); kill -9
loses the work since the last checkpoint (orbax commits a checkpoint atomically, an
unfinished one is ignored). ``--resume`` restores the whole TrainState (params, optimiser,
envs, keys), so a resumed run equals an uninterrupted one; metrics.csv rows after the
checkpoint are dropped (the old file is kept as ``metrics.csv.before-resume-*``).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import csv
import dataclasses
import json
import math
import os
import shutil
import signal
import sys
import time
import typing
from pathlib import Path
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
from aster_jax import _quiet_imports  # noqa: F401,I001 (before brax: keeps stdout clean)
from brax.envs.base import Env, State

from aster_jax import ppo
from aster_jax.networks import NetworkConfig, PolicyParams, make_networks


class TrainError(Exception):
    """A user-facing problem (bad override, unusable checkpoint); printed as one line."""


# ============================================================================ point-mass task
@dataclasses.dataclass(frozen=True)
class PointMassConfig:
    """A 2-D point mass pushed toward a random goal (test task)."""

    episode_length: int = 50  # steps; then truncation
    dt: float = 0.1  # s
    max_accel: float = 2.0  # m/s^2 at |action| = 1
    bound: float = 3.0  # m; leaving |x|_inf <= bound terminates with reward -crash_penalty
    crash_penalty: float = 5.0
    action_cost: float = 0.05
    goal_scale: float = 0.3  # m


class PointMassEnv(Env):
    """Unbatched brax env following docs/CONTRACTS.md (auto-reset, truncation, final_obs).

    obs (4,): goal - position (2,) m, velocity (2,) m/s. action (2,) in [-1, 1].
    reward: ``exp(-|goal - x| / goal_scale) - action_cost |a|^2``; ``-crash_penalty`` on leaving
    the box (terminates). A good policy scores about ``episode_length``.
    """

    def __init__(self, config: PointMassConfig = PointMassConfig()):
        self.config = config

    @property
    def observation_size(self) -> int:
        return 4

    @property
    def action_size(self) -> int:
        return 2

    @property
    def backend(self) -> str:
        return "jax"

    def _fresh(self, key):
        key_pos, key_goal = jax.random.split(key)
        x = jax.random.uniform(key_pos, (2,), minval=-1.0, maxval=1.0)
        goal = jax.random.uniform(key_goal, (2,), minval=-1.0, maxval=1.0)
        return x, jnp.zeros(2), goal

    def reset(self, rng: jax.Array) -> State:
        key, key_fresh = jax.random.split(rng)
        x, v, goal = self._fresh(key_fresh)
        obs = jnp.concatenate([goal - x, v])
        info = {"rng": key, "x": x, "v": v, "goal": goal, "t": jnp.zeros((), jnp.int32),
                "truncation": jnp.zeros(()), "time_out": jnp.zeros(()), "final_obs": obs}
        return State(None, obs, jnp.zeros(()), jnp.zeros(()), {"reached": jnp.zeros(())}, info)

    def step(self, state: State, action: jax.Array) -> State:
        c, info = self.config, state.info
        a = jnp.clip(action, -1.0, 1.0)
        v = info["v"] + c.dt * c.max_accel * a
        x = info["x"] + c.dt * v
        t = info["t"] + 1
        dist = jnp.linalg.norm(info["goal"] - x)
        crashed = jnp.max(jnp.abs(x)) > c.bound
        reward = jnp.exp(-dist / c.goal_scale) - c.action_cost * jnp.sum(a * a) - c.crash_penalty * crashed
        truncated = jnp.logical_and(t >= c.episode_length, ~crashed)
        done = jnp.logical_or(crashed, truncated)
        final_obs = jnp.concatenate([info["goal"] - x, v])
        key, key_fresh = jax.random.split(info["rng"])
        x0, v0, g0 = self._fresh(key_fresh)
        pick = lambda new, old: jnp.where(done, new, old)  # noqa: E731
        x, v, goal, t = pick(x0, x), pick(v0, v), pick(g0, info["goal"]), pick(0, t)
        obs = jnp.concatenate([goal - x, v])
        new_info = {"rng": key, "x": x, "v": v, "goal": goal, "t": t,
                    "truncation": truncated.astype(jnp.float32), "time_out": truncated.astype(jnp.float32),
                    "final_obs": final_obs}
        metrics = {"reached": (dist < 0.1).astype(jnp.float32)}
        return state.replace(obs=obs, reward=reward, done=done.astype(jnp.float32), metrics=metrics,
                             info=new_info)


def _aster_task():
    try:
        from aster_jax.env import AsterEnv, EnvConfig
    except ImportError as e:  # env.py is written separately
        raise TrainError(f"task 'aster' needs aster_jax.env ({e})") from None
    return AsterEnv, EnvConfig


TASKS: dict[str, Callable[[], tuple[type, type]]] = {
    "aster": _aster_task,
    "point_mass": lambda: (PointMassEnv, PointMassConfig),
}


# ============================================================================ config
@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One training run. Every field can be overridden: ``--set section.field=value``."""

    task: str = "aster"  # "aster" (default) or "point_mass"
    seed: int = 0
    iterations_per_call: int = 10  # PPO iterations per compiled call (host reports in between)
    checkpoint_every: int = 5  # calls between checkpoints (also one at the end)
    keep_checkpoints: int = 3
    init_policy: str = ""  # a saved policy (load_policy's paths) whose weights a new run starts from ("": fresh)
    expert_policy: str = ""  # the frozen expert of ppo.expert_coef (load_policy's paths)
    ppo: ppo.PPOConfig = ppo.PPOConfig()
    env: Any = None  # the task's config dataclass (EnvConfig / PointMassConfig); None: its defaults

    def resolved(self) -> "TrainConfig":
        if self.task not in TASKS:
            raise TrainError(f"unknown task {self.task!r} (choose from {', '.join(TASKS)})")
        env_cls, cfg_cls = TASKS[self.task]()
        env = self.env if isinstance(self.env, cfg_cls) else _from_dict(cfg_cls, self.env or {}, "env")
        for name in ("iterations_per_call", "checkpoint_every", "keep_checkpoints"):
            if getattr(self, name) <= 0:
                raise TrainError(f"{name} must be positive, got {getattr(self, name)}")
        return dataclasses.replace(self, env=env)

    def make_env(self) -> Env:
        env_cls, _ = TASKS[self.task]()
        return env_cls(self.env)


def _on_gpu() -> bool:
    return jax.default_backend() in ("gpu", "cuda", "rocm", "tpu")


# Discount of the ASTER presets (the paper gives none): at 1.2e8 env-steps on this CPU, 0.995
# gave return 26.2 and 2.30 traversals per episode against 17.7 and 1.82 with 0.99 (one seed
# each; results/policy/TRAINING.md).
ASTER_GAMMA = 0.995


def preset(name: str) -> TrainConfig:
    """``default``: the paper's settings, sized for this machine; ``smoke``: about a minute
    on a CPU (CI); ``point_mass``: the test task."""
    if name == "default":
        if _on_gpu():
            p = ppo.PPOConfig(num_envs=8192, unroll_length=32, num_minibatches=16, num_epochs=4, gamma=ASTER_GAMMA)
            return TrainConfig(ppo=p, iterations_per_call=10)
        # The recipe of the policy shipped on 2026-12-14 (results/policy/TRAINING.md): 1.2e8
        # env-steps, ~20 min on a quiet 2-core CPU; 2 epochs (the update is ~95 % of the
        # FLOPs). The shipped one is staged: benchmarks/train_expert_chain.sh.
        p = ppo.PPOConfig(num_envs=512, unroll_length=32, num_minibatches=8, num_epochs=2,
                          total_env_steps=120_000_000, gamma=ASTER_GAMMA)
        return TrainConfig(ppo=p, iterations_per_call=10)
    if name == "smoke":
        p = ppo.PPOConfig(num_envs=32, unroll_length=16, num_minibatches=4, num_epochs=2,
                          total_env_steps=32 * 16 * 6)
        return TrainConfig(ppo=p, iterations_per_call=2, checkpoint_every=1)
    if name == "point_mass":
        p = ppo.PPOConfig(num_envs=64, unroll_length=16, num_minibatches=4, num_epochs=4,
                          total_env_steps=64 * 16 * 60, learning_rate=3e-3, gamma=0.95, entropy_coef=0.0,
                          network=NetworkConfig(hidden_sizes=(64, 64)))
        return TrainConfig(task="point_mass", ppo=p, iterations_per_call=10, checkpoint_every=1)
    raise TrainError(f"unknown preset {name!r} (choose from default, smoke, point_mass)")


PRESETS = ("default", "smoke", "point_mass")


def _field_types(cls) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    return {f.name: hints.get(f.name, Any) for f in dataclasses.fields(cls)}


def _coerce(value: Any, typ: Any, default: Any, where: str) -> Any:
    """Convert a JSON value or a command-line string to a field's type."""
    if typ is Any and (isinstance(value, (dict, list)) or (isinstance(value, str) and value[:1] in "[{")):
        try:  # free-form fields (e.g. EnvConfig.dynamics): JSON, checked by the config itself
            return json.loads(value) if isinstance(value, str) else value
        except json.JSONDecodeError:
            raise TrainError(f"{where}: cannot read {value!r} as JSON") from None
    target = typ if typ is not Any else type(default)
    origin = typing.get_origin(target)
    args = typing.get_args(target)
    if origin is typing.Union and type(None) in args:  # Optional[X]: "none"/null or an X
        if value is None or (isinstance(value, str) and value.strip().lower() in ("none", "null")):
            return None
        inner = next(a for a in args if a is not type(None))
        return _coerce(value, inner, inner(), where)
    try:
        if target is bool or isinstance(default, bool):
            if isinstance(value, str):
                if value.lower() in ("1", "true", "yes", "on"):
                    return True
                if value.lower() in ("0", "false", "no", "off"):
                    return False
                raise ValueError(value)
            return bool(value)
        if target is int or (isinstance(default, int) and not isinstance(default, bool)):
            if isinstance(value, str):
                f = float(value)
                if not f.is_integer():
                    raise ValueError(value)
                return int(f)
            if isinstance(value, float) and not value.is_integer():
                raise ValueError(value)
            return int(value)
        if target is float or isinstance(default, float):
            return float(value)
        if origin is tuple or isinstance(default, tuple):
            if isinstance(value, str):
                value = json.loads(value) if value.strip().startswith("[") else value.split(",")
            items = list(value)
            elem = type(default[0]) if default else float
            return tuple(elem(float(v)) if elem is int else elem(v) for v in items)
        if target is str or isinstance(default, str):
            return str(value)
    except (ValueError, TypeError, json.JSONDecodeError):
        raise TrainError(f"{where}: cannot read {value!r} as {getattr(target, '__name__', target)}") from None
    return value


def _from_dict(cls, data: dict, where: str):
    """Build a (nested) config dataclass from a dict, refusing unknown fields."""
    if not isinstance(data, dict):
        raise TrainError(f"{where}: expected a mapping, got {data!r}")
    types, base = _field_types(cls), cls()
    unknown = sorted(set(data) - set(types))
    if unknown:
        raise TrainError(f"{where}: unknown field(s) {', '.join(unknown)} (known: {', '.join(types)})")
    kwargs = {}
    for name, value in data.items():
        default = getattr(base, name)
        if dataclasses.is_dataclass(default):
            kwargs[name] = _from_dict(type(default), value, f"{where}.{name}")
        else:
            kwargs[name] = _coerce(value, types[name], default, f"{where}.{name}")
    try:
        if callable(getattr(base, "replace", None)):  # EnvConfig.replace validates its fields
            return base.replace(**kwargs)
        return dataclasses.replace(base, **kwargs)
    except (ValueError, TypeError) as e:
        raise TrainError(f"{where}: {e}") from None


def config_to_dict(config: TrainConfig) -> dict:
    def conv(x):
        if callable(getattr(x, "to_dict", None)):  # EnvConfig's own plain view
            return conv(x.to_dict())
        if isinstance(x, dict):
            return {str(k): conv(v) for k, v in x.items()}
        if dataclasses.is_dataclass(x):
            return {f.name: conv(getattr(x, f.name)) for f in dataclasses.fields(x)}
        if isinstance(x, tuple):
            return [conv(v) for v in x]
        if isinstance(x, (np.generic, jax.Array)):
            return np.asarray(x).tolist()
        return x

    return conv(config)


def config_from_dict(data: dict) -> TrainConfig:
    data = dict(data)
    env = data.pop("env", None)
    cfg = _from_dict(TrainConfig, data, "config")
    return dataclasses.replace(cfg, env=env).resolved()


def _leaf_paths(config: TrainConfig) -> list[str]:
    out = []

    def walk(obj, prefix):
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            if dataclasses.is_dataclass(v):
                walk(v, f"{prefix}{f.name}.")
            else:
                out.append(prefix + f.name)

    walk(config, "")
    return out


def apply_overrides(config: TrainConfig, overrides: list[str]) -> TrainConfig:
    """Apply ``path=value`` overrides (``ppo.num_envs=256``, ``env.L=0.5``; a leaf name that is
    unique, like ``num_envs``, may drop its section). Returns a resolved config."""
    pairs = []
    for item in overrides:
        if "=" not in item:
            raise TrainError(f"override {item!r} must look like name=value")
        pairs.append(tuple(s.strip() for s in item.split("=", 1)))
    for name, value in pairs:  # a new task comes with its own env defaults
        if name == "task" and value != config.task:
            config = dataclasses.replace(config, task=value, env=None)
    config = config.resolved()
    data = config_to_dict(config)
    paths = _leaf_paths(config)
    for name, value in pairs:
        if name == "task":
            continue
        if name not in paths:
            matches = [p for p in paths if p.split(".")[-1] == name]
            if len(matches) != 1:
                hint = f" (ambiguous: {', '.join(matches)})" if matches else ""
                raise TrainError(f"unknown config field {name!r}{hint}")
            name = matches[0]
        node = data
        *parents, leaf = name.split(".")
        for p in parents:
            node = node[p]
        node[leaf] = value
    try:
        return config_from_dict(data)
    except ValueError as e:
        raise TrainError(str(e)) from None


# ============================================================================ policy files
@dataclasses.dataclass(frozen=True)
class Policy:
    """Maps an observation ``(..., obs_size)`` to the deterministic action ``(..., act_size)``."""

    network: NetworkConfig
    params: PolicyParams

    def __post_init__(self):
        nets = make_networks(self.network)
        object.__setattr__(self, "_apply", jax.jit(nets.deterministic_action))

    def __call__(self, obs) -> jax.Array:
        return self._apply(self.params, jnp.asarray(obs, jnp.float32))


def _network_from_json(data: dict) -> NetworkConfig:
    return _from_dict(NetworkConfig, data, "network")


def _abstract_params(network: NetworkConfig):
    return jax.eval_shape(make_networks(network).init, jax.ShapeDtypeStruct((2,), jnp.uint32))


POLICY_FORMAT = 1  # bump when the saved policy layout changes (export.CHECKPOINT_FORMATS reads it)


def writer_versions() -> dict:
    """What wrote a policy: the format number and the package versions (``versions.json``)."""
    from importlib import metadata

    def version(name):
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return None

    return {"format": POLICY_FORMAT, "aster_jax": version("aster-jax"), "jax": jax.__version__,
            "flax": version("flax"), "orbax": version("orbax-checkpoint"), "brax": version("brax")}


def save_policy(path: Path, network: NetworkConfig, params: PolicyParams) -> None:
    import orbax.checkpoint as ocp

    path = Path(path).absolute()
    tmp = path.with_name(path.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    (tmp / "network.json").write_text(json.dumps(config_to_dict(network), indent=2))
    (tmp / "versions.json").write_text(json.dumps(writer_versions(), indent=2))
    with ocp.StandardCheckpointer() as ckpt:
        ckpt.save(tmp / "params", jax.device_get(params))
    write_digest(tmp)
    shutil.rmtree(path, ignore_errors=True)
    tmp.rename(path)


def load_policy(path) -> Policy:
    """The one way back in: a run directory, its ``policy/`` folder, or one checkpoint folder
    (``RUN_DIR/checkpoints/N``) -> a ``Policy`` (observation -> deterministic action)."""
    import orbax.checkpoint as ocp

    path = Path(path).absolute()
    try:
        if (path / "policy" / "network.json").exists():
            path = path / "policy"
        elif (path / "checkpoints").is_dir() and not (path / "network.json").exists():
            steps = _checkpoint_steps(path / "checkpoints")
            if not steps:
                raise TrainError(f"{path}: no policy and no checkpoint")
            path = path / "checkpoints" / str(steps[-1])
        verify_digest(path)
        if (path / "network.json").exists():
            network = _network_from_json(json.loads((path / "network.json").read_text()))
            params_dir = path / "params"
        elif (path / "meta").is_dir():
            meta = ocp.Checkpointer(ocp.JsonCheckpointHandler()).restore(path / "meta")
            network = _network_from_json(meta["network"])
            params_dir = path / "policy"
        else:
            raise TrainError(f"{path}: not a run directory, policy folder or checkpoint")
        with ocp.StandardCheckpointer() as ckpt:
            params = ckpt.restore(params_dir, _abstract_params(network))
    except TrainError:
        raise
    except Exception as e:  # noqa: BLE001 - orbax raises many kinds
        raise TrainError(f"cannot load a policy from {path}: {type(e).__name__}: {_one_line(e)}") from None
    return Policy(network, params)


def _one_line(e: Exception) -> str:
    text = " ".join(str(e).split())
    return text[:300] + ("..." if len(text) > 300 else "")


def _checkpoint_steps(ckpt_dir: Path) -> list[int]:
    if not ckpt_dir.is_dir():
        return []
    return sorted(int(p.name) for p in ckpt_dir.iterdir() if p.name.isdigit() and p.is_dir())


DIGEST = "files.sha256"  # one "sha256  relative/path" line per file of a checkpoint or policy folder


def write_digest(folder: Path) -> None:
    """Record every file's SHA-256 so that a later load can tell a damaged folder before orbax
    reads it (orbax's readers fail on garbage, but leave background reads that print at exit)."""
    import hashlib

    folder = Path(folder)
    lines = [f"{hashlib.sha256(f.read_bytes()).hexdigest()}  {f.relative_to(folder).as_posix()}"
             for f in sorted(folder.rglob("*")) if f.is_file() and f.name != DIGEST]
    tmp = folder / (DIGEST + ".tmp")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.rename(folder / DIGEST)


def verify_digest(folder: Path) -> None:
    """Raise ``TrainError`` naming the first file that differs from ``folder/files.sha256`` or
    is missing. Folders written before digests existed (no file) pass unchecked."""
    import hashlib

    folder = Path(folder)
    digest = folder / DIGEST
    if not digest.is_file():
        return
    for line in digest.read_text().splitlines():
        want, _, rel = line.partition("  ")
        f = folder / rel
        if not rel or not f.is_file():
            raise TrainError(f"{folder}: file {rel or line!r} listed in {DIGEST} is missing")
        if hashlib.sha256(f.read_bytes()).hexdigest() != want:
            raise TrainError(f"{folder}: file {rel} differs from its SHA-256 in {DIGEST} (damaged)")


# ============================================================================ the run
def enable_compilation_cache(cache_dir: str | None = None) -> str:
    """Turn on JAX's persistent compilation cache (default ``$ASTER_JAX_CACHE`` or
    ``~/.cache/aster_jax/xla``)."""
    cache_dir = cache_dir or os.environ.get("ASTER_JAX_CACHE") or str(Path.home() / ".cache" / "aster_jax" / "xla")
    jax.config.update("jax_compilation_cache_dir", os.path.abspath(cache_dir))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return cache_dir


class _MetricsLog:
    """metrics.csv (one row per iteration) and TensorBoard, both appendable on resume."""

    def __init__(self, run_dir: Path, start_iteration: int, steps_per_iteration: int, tensorboard: bool):
        self.path = run_dir / "metrics.csv"
        self.fields: list[str] | None = None
        rows: list[dict] = []
        if self.path.exists():
            with open(self.path, newline="") as f:
                reader = csv.DictReader(f)
                self.fields = reader.fieldnames
                rows = list(reader)
            kept = [r for r in rows if int(r["iteration"]) <= start_iteration]
            if len(kept) != len(rows):  # keep what was written; the rows are redone from the checkpoint
                shutil.copy(self.path, run_dir / f"metrics.csv.before-resume-{int(time.time())}")
                with open(self.path, "w", newline="") as f:
                    w = csv.DictWriter(f, self.fields)
                    w.writeheader()
                    w.writerows(kept)
        self.tb = None
        if tensorboard:
            from tensorboardX import SummaryWriter

            self.tb = SummaryWriter(str(run_dir / "tb"), purge_step=start_iteration * steps_per_iteration or None)

    def write(self, rows: list[dict]) -> None:
        if not rows:
            return
        new = self.fields is None
        if new:
            self.fields = list(rows[0])
        with open(self.path, "a", newline="") as f:
            w = csv.DictWriter(f, self.fields, extrasaction="ignore")
            if new:
                w.writeheader()
            w.writerows(rows)
        if self.tb is not None:
            for r in rows:
                for k, v in r.items():
                    if k not in ("iteration", "env_steps") and isinstance(v, float) and math.isfinite(v):
                        self.tb.add_scalar(k, v, r["env_steps"])
            self.tb.flush()

    def close(self):
        if self.tb is not None:
            self.tb.close()


class _Progress:
    """One status line: progress, env-steps/s, return, length, traversals, success."""

    def __init__(self, total_iterations: int, steps_per_iteration: int, enabled: bool, stream=sys.stderr):
        self.total, self.spi, self.enabled, self.stream = total_iterations, steps_per_iteration, enabled, stream
        self.tty = enabled and stream.isatty()

    def update(self, it: int, sps: float, m: dict, elapsed: float) -> None:
        if not self.enabled:
            return
        frac = it / self.total
        bar = "#" * int(20 * frac) + "-" * (20 - int(20 * frac))
        eta = (self.total - it) * self.spi / max(sps, 1e-9)
        parts = [f"[{bar}] {it}/{self.total} it", f"{it * self.spi / 1e6:.2f}M steps", f"{sps:,.0f} steps/s",
                 f"return {m.get('episode/return', float('nan')):.2f}",
                 f"len {m.get('episode/length', float('nan')):.1f}"]
        for key, label in (("episode/traversals", "trav"), ("episode/success", "success")):
            if key in m:
                parts.append(f"{label} {m[key]:.2f}")
        parts.append(f"{elapsed:.0f}s<{eta:.0f}s")
        line = " | ".join(parts)
        self.stream.write(("\r" + line + "\x1b[K") if self.tty else line + "\n")
        self.stream.flush()

    def close(self):
        if self.tty:
            self.stream.write("\n")


@dataclasses.dataclass
class RunResult:
    run_dir: Path
    iterations: int  # completed iterations
    env_steps: int
    compile_s: float  # compile time of this process (persistent cache hits are fast)
    train_s: float  # time in compiled training calls, compile excluded
    steps_this_run: int  # env steps trained by this call of train() (less than env_steps on resume)
    interrupted: bool
    last_metrics: dict


def _to_row(iteration: int, spi: int, metrics: dict, i: int, wall: float) -> dict:
    row = {"iteration": iteration, "env_steps": iteration * spi, "wall_s": round(wall, 3)}
    for k in sorted(metrics):
        row[k] = float(metrics[k][i])
    if "episode/crash" in row:  # success: the episode ended without a crash (time limit or track done)
        row["episode/success"] = 1.0 - row["episode/crash"] if row.get("episode/count", 0.0) > 0 else 0.0
    return row


def _episode_means(rows: list[dict]) -> dict:
    """Average the per-iteration episode metrics of a chunk, weighting by episode counts."""
    out = {}
    counts = np.array([r.get("episode/count", 0.0) for r in rows])
    for k in rows[-1]:
        if k.startswith("episode/") and k != "episode/count":
            vals = np.array([r[k] for r in rows])
            out[k] = float(np.sum(vals * counts) / counts.sum()) if counts.sum() > 0 else float("nan")
    return out


def train(config: TrainConfig | None = None, out_dir: str | os.PathLike | None = None, *,
          resume: str | os.PathLike | None = None, overrides: list[str] = (), progress: bool = True,
          max_calls: int | None = None, cache_dir: str | None = None, tensorboard: bool = True) -> RunResult:
    """Train (or, with ``resume``, continue) a run; returns a ``RunResult``.

    ``config`` defaults to the ``default`` preset; ``overrides`` are ``name=value`` strings.
    ``max_calls`` stops after that many compiled calls (for tests and time-boxed jobs); the
    run can be continued with ``resume``. Raises ``TrainError`` for user-facing problems.
    """
    import orbax.checkpoint as ocp

    enable_compilation_cache(cache_dir)
    if resume is not None:
        run_dir = Path(resume).absolute()
        if not (run_dir / "config.json").exists():
            raise TrainError(f"--resume {run_dir}: no config.json there")
        try:
            saved = config_from_dict(json.loads((run_dir / "config.json").read_text()))
        except (json.JSONDecodeError, TrainError) as e:
            raise TrainError(f"--resume {run_dir}: unreadable config.json ({_one_line(e)})") from None
        config = apply_overrides(saved, list(overrides))
        changed = {p for p in _leaf_paths(config)
                   if _get(config, p) != _get(saved, p)} - {"ppo.total_env_steps", "checkpoint_every",
                                                            "keep_checkpoints"}
        if changed or config.task != saved.task:
            raise TrainError(f"--resume: cannot change {', '.join(sorted(changed)) or 'task'} of an existing run")
    else:
        config = apply_overrides(config or preset("default"), list(overrides))
        run_dir = Path(out_dir or f"runs/{config.task}-{time.strftime('%Y%m%d-%H%M%S')}").absolute()
        if (run_dir / "config.json").exists() or _checkpoint_steps(run_dir / "checkpoints"):
            raise TrainError(f"{run_dir} already holds a run; use --resume {run_dir} or another --out")
    env = config.make_env()
    expert, expert_mask = _expert(config, env)
    trainer = ppo.Trainer(config.ppo, env, mesh=ppo.data_mesh(), demos=_demonstrations(config, env),
                          expert=expert, expert_mask=expert_mask)
    cfg = trainer.config
    prefixes = getattr(getattr(env, "cfg", None), "observation_prefixes", None)
    initial = (_policy_params(config.init_policy, cfg.network, "init_policy", prefixes)
               if config.init_policy and resume is None else None)  # read before anything is written
    spi, total_it = cfg.steps_per_iteration, cfg.num_iterations

    ckpt_dir = run_dir / "checkpoints"
    primary = jax.process_index() == 0  # with jax.distributed, one process writes files
    run_dir.mkdir(parents=True, exist_ok=True)
    # Network sizes follow the env; the stored config is the one actually trained.
    config = dataclasses.replace(config, ppo=cfg)

    manager = ocp.CheckpointManager(
        ckpt_dir, options=ocp.CheckpointManagerOptions(max_to_keep=config.keep_checkpoints, create=True,
                                                       enable_async_checkpointing=False),
        item_names=("state", "policy", "meta"))
    key = jax.random.PRNGKey(config.seed)
    shapes = jax.eval_shape(trainer.init, key)
    abstract = jax.tree_util.tree_map(lambda x, sh: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sh),
                                      shapes, trainer.state_shardings(shapes))
    state = None
    if resume is not None and manager.latest_step() is not None:
        step = manager.latest_step()
        try:
            verify_digest(ckpt_dir / str(step))
            restored = manager.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract)))
        except Exception as e:  # noqa: BLE001
            manager.close()
            why = _one_line(e) if isinstance(e, TrainError) else f"{type(e).__name__}: {_one_line(e)}"
            raise TrainError(f"checkpoint {ckpt_dir / str(step)} is corrupt or does not match this config: "
                             f"{why}") from None
        state = restored["state"]
    # Ahead-of-time compile of the training program, on a thread while init compiles and runs.
    compiled: dict[int, Any] = {}
    t0 = time.perf_counter()
    with concurrent.futures.ThreadPoolExecutor(1) as pool:
        n0 = config.iterations_per_call
        future = pool.submit(lambda: trainer.compiled_run(n0).lower(abstract).compile())
        if state is None:
            state = trainer.init_sharded(key)
            if initial is not None:
                state = _with_initial_policy(state, initial)
            jax.block_until_ready(state)
        compiled[n0] = future.result()
    compile_s = time.perf_counter() - t0  # includes running init (resetting the envs): small
    start_it = int(state.iteration)
    if primary:  # written only once the checkpoint (if any) has been read
        (run_dir / "config.json").write_text(json.dumps(config_to_dict(config), indent=2))
    log = _MetricsLog(run_dir, start_it, spi, tensorboard) if primary else None
    bar = _Progress(total_it, spi, progress and primary)

    interrupts = _Interrupts()

    def save(st):
        it = int(st.iteration)
        if manager.latest_step() == it:
            return
        meta = {"iteration": it, "env_steps": it * spi, "network": config_to_dict(cfg.network),
                "config": config_to_dict(config)}
        with interrupts.held():  # a signal now would leave a half-written checkpoint
            manager.save(it, args=ocp.args.Composite(
                state=ocp.args.StandardSave(st), policy=ocp.args.StandardSave(st.params),
                meta=ocp.args.JsonSave(meta)))
            manager.wait_until_finished()
            if primary:
                write_digest(ckpt_dir / str(it))

    def get_compiled(n):  # a shorter last chunk needs its own program
        nonlocal compile_s
        if n not in compiled:
            t = time.perf_counter()
            compiled[n] = trainer.compiled_run(n).lower(abstract).compile()
            compile_s += time.perf_counter() - t
        return compiled[n]

    train_s, calls, interrupted, last = 0.0, 0, False, {}
    interrupts.install()
    wall0 = time.perf_counter()
    try:
        while int(state.iteration) < total_it and (max_calls is None or calls < max_calls):
            n = min(config.iterations_per_call, total_it - int(state.iteration))
            fn = get_compiled(n)
            t = time.perf_counter()
            new_state, metrics = fn(state)
            metrics = jax.device_get(metrics)
            dt = time.perf_counter() - t
            state, calls, train_s = new_state, calls + 1, train_s + dt
            it0 = int(state.iteration) - n
            rows = [_to_row(it0 + i + 1, spi, metrics, i, time.perf_counter() - wall0) for i in range(n)]
            if log is not None:
                log.write(rows)
            last = {**rows[-1], **_episode_means(rows)}
            bar.update(int(state.iteration), n * spi / dt, last, train_s)
            if calls % config.checkpoint_every == 0:
                save(state)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        with interrupts.held(raise_pending=False):  # a second signal must not cut the final save
            bar.close()
            save(state)  # the last completed chunk; an in-flight chunk is lost
            if int(state.iteration) >= total_it and primary:
                save_policy(run_dir / "policy", cfg.network, jax.device_get(state.params))
            manager.close()
            if log is not None:
                log.close()
        interrupts.restore()
    it = int(state.iteration)
    # a signal during the final save of a finished run changes nothing: the run is complete
    interrupted = interrupted or (interrupts.pending and it < total_it)
    return RunResult(run_dir=run_dir, iterations=it, env_steps=it * spi, compile_s=compile_s, train_s=train_s,
                     steps_this_run=(it - start_it) * spi, interrupted=interrupted, last_metrics=last)


def _demonstrations(config: TrainConfig, env: Env) -> ppo.Demos | None:
    """The env's behaviour-cloning pairs when ``ppo.demo_coef > 0`` (drawn from the run's
    seed, so a resumed run gets the same ones); None otherwise."""
    if config.ppo.demo_coef <= 0.0:
        return None
    if not hasattr(env, "demonstrations"):
        raise TrainError(f"ppo.demo_coef > 0: task {config.task!r} has no demonstrations")
    try:
        obs, action = env.demonstrations(jax.random.fold_in(jax.random.PRNGKey(config.seed), 0xDE30))
    except ValueError as e:
        raise TrainError(f"ppo.demo_coef > 0: {_one_line(e)}") from None
    return ppo.Demos(obs=jnp.asarray(obs, jnp.float32), action=jnp.asarray(action, jnp.float32))


def _policy_params(path: str, network: NetworkConfig, what: str, prefixes=None) -> PolicyParams:
    """The parameters of the saved policy at ``path`` (``load_policy``), which must have
    ``network``'s sizes; TrainError otherwise. ``init_policy`` may come from a policy with
    narrower hidden layers, as many (widened, ``widen_hidden``), and from one for
    fewer observations (widened, ``widen_observation``) whose size is one of ``prefixes``
    (``EnvConfig.observation_prefixes``: where the new observation's first values are the
    old one's; None: any smaller size)."""
    if not Path(path).exists():
        raise TrainError(f"{what}: {path}: no such policy (a run directory, its policy/ folder or a checkpoint)")
    try:
        policy = load_policy(path)
    except TrainError as e:
        raise TrainError(f"{what}: {e}") from None
    old, new = tuple(policy.network.hidden_sizes), tuple(network.hidden_sizes)
    if what == "init_policy" and old != new:  # wider hidden layers: widened (widen_hidden)
        if len(old) != len(new) or any(n < o for o, n in zip(old, new)):
            raise TrainError(f"{what}: {path} has hidden layers {list(old)}, which cannot start this run's {list(new)} "
                             f"(only as many layers, each as wide or wider)")
        policy = dataclasses.replace(policy, network=dataclasses.replace(policy.network, hidden_sizes=new),
                                     params=widen_hidden(policy.params, new, jax.random.PRNGKey(0)))
    mine, theirs = dataclasses.asdict(network), dataclasses.asdict(policy.network)
    diff = sorted(k for k in mine if k != "init_std" and mine[k] != theirs.get(k))
    if what == "init_policy" and diff == ["observation_size"] and theirs["observation_size"] < mine["observation_size"] \
            and not policy.network.normalize_observations:
        if prefixes is not None and theirs["observation_size"] not in prefixes:
            raise TrainError(f"{what}: {path} is a policy for {theirs['observation_size']} observations, which are "
                             f"not the first values of this run's {mine['observation_size']} (env.obs_height, "
                             f"env.obs_next_rot; only a policy for {' or '.join(map(str, prefixes))} observations can start it)")
        return widen_observation(policy.params, mine["observation_size"])  # e.g. 37 -> 38 (env.obs_height)
    if diff:
        raise TrainError(f"{what}: {path} has other networks ({', '.join(f'{k}={theirs.get(k)}' for k in diff)}) "
                         f"than this run ({', '.join(f'{k}={mine[k]}' for k in diff)})")
    return policy.params


def widen_hidden(params: PolicyParams, hidden_sizes, key: jax.Array) -> PolicyParams:
    """``params`` of policy and value MLPs with hidden layers as wide as ``hidden_sizes`` or
    narrower (as many layers), as MLPs of ``hidden_sizes`` that compute the same: each new
    unit gets random incoming weights (normal, std ``1/sqrt(fan_in)`` over the layer's old
    inputs; zero bias) and zero weights into every OLD unit of the next layer and into the
    output, so the old units and the outputs are unchanged whatever the new units hold, and
    training moves the new weights from the first step (not in the paper; ``init_policy``
    from a narrower policy of the same depth)."""
    def widen(module, key):
        p = dict(module["params"])
        names = [f"hidden_{i}" for i in range(len(hidden_sizes))] + ["out"]
        rows = jnp.asarray(p[names[0]]["kernel"]).shape[0]  # the observation: not widened here
        for i, (name, k) in enumerate(zip(names, jax.random.split(key, len(names)))):
            kernel, bias = jnp.asarray(p[name]["kernel"]), jnp.asarray(p[name]["bias"])
            n_in, n_out = kernel.shape
            cols = n_out if name == "out" else hidden_sizes[i]
            fresh = jax.random.normal(k, (n_in, cols - n_out), kernel.dtype) / jnp.sqrt(float(n_in))
            kernel = jnp.concatenate([kernel, fresh], axis=1)  # new units read the old inputs
            kernel = jnp.concatenate([kernel, jnp.zeros((rows - n_in, cols), kernel.dtype)], axis=0)  # zero from new inputs
            p[name] = {**p[name], "kernel": kernel, "bias": jnp.concatenate([bias, jnp.zeros(cols - n_out, bias.dtype)])}
            rows = cols
        return {**module, "params": p}

    k_policy, k_value = jax.random.split(key)
    return params.replace(policy=widen(params.policy, k_policy), value=widen(params.value, k_value))


def widen_observation(params: PolicyParams, size: int) -> PolicyParams:
    """``params`` of a policy for ``n`` observations, as one for ``size >= n`` whose first
    ``n`` inputs are the old ones: the policy and value MLPs get zero first-layer weights on
    the new inputs, so both compute what they did, whatever the new inputs hold, until
    training moves those weights (``EnvConfig.obs_height``); the observation statistics get
    mean 0 and std 1 there (``init_policy`` widens only policies that do not normalise)."""
    def widen(module):
        kernel = jnp.asarray(module["params"]["hidden_0"]["kernel"])
        pad = jnp.zeros((size - kernel.shape[0], kernel.shape[1]), kernel.dtype)
        first = {**module["params"]["hidden_0"], "kernel": jnp.concatenate([kernel, pad], axis=0)}
        return {**module, "params": {**module["params"], "hidden_0": first}}

    stats = params.obs_stats
    n = int(stats.mean.shape[-1])
    if n > size:
        raise TrainError(f"init_policy: a policy for {n} observations cannot start one for {size}")
    grow = lambda x, v: jnp.concatenate([jnp.asarray(x), jnp.full((size - n,), v, jnp.asarray(x).dtype)])  # noqa: E731
    stats = stats.replace(mean=grow(stats.mean, 0.0), std=grow(stats.std, 1.0),
                          summed_variance=grow(stats.summed_variance, 0.0))
    return PolicyParams(policy=widen(params.policy), value=widen(params.value), obs_stats=stats)


def _with_initial_policy(state: ppo.TrainState, params: PolicyParams) -> ppo.TrainState:
    """``state`` with the policy and value weights (and observation statistics) ``params`` of
    ``TrainConfig.init_policy``, placed like the fresh ones."""
    params = jax.tree_util.tree_map(lambda new, old: jax.device_put(jnp.asarray(new, old.dtype), old.sharding),
                                    params, state.params)
    return state.replace(params=params)


def _expert(config: TrainConfig, env: Env):
    """``(expert params, mask)`` for ``ppo.expert_coef > 0`` (``TrainConfig.expert_policy`` and
    the env's ``expert_mask``); ``(None, None)`` otherwise."""
    if config.ppo.expert_coef <= 0.0:
        return None, None
    if not config.expert_policy:
        raise TrainError("ppo.expert_coef > 0 needs expert_policy=PATH (a saved policy)")
    if not hasattr(env, "expert_mask"):
        raise TrainError(f"ppo.expert_coef > 0: task {config.task!r} has no expert_mask")
    network = dataclasses.replace(config.ppo.network, observation_size=int(env.observation_size),
                                  action_size=int(env.action_size))
    return _policy_params(config.expert_policy, network, "expert_policy"), env.expert_mask


def _get(config, path: str):
    obj = config
    for p in path.split("."):
        obj = getattr(obj, p)
    return obj


class _Interrupts:
    """SIGTERM and SIGINT as ``KeyboardInterrupt`` (the training loop then saves its last
    chunk and stops), except while a checkpoint is being written: a signal inside
    ``held()`` is remembered and raised once the outermost held block has finished, so that
    a checkpoint is never left half-written or without its digest. ``held(raise_pending=False)``
    (the final save, after which the run stops anyway) only remembers it in ``pending``."""

    def __init__(self):
        self.depth = 0  # nesting of held() blocks
        self.pending = False
        self.previous = {}  # the handlers install() replaced

    def install(self):
        """Take SIGTERM and SIGINT (on the main thread only: elsewhere Python cannot)."""
        if _main_thread():
            self.previous = {sig: signal.signal(sig, self.handler) for sig in (signal.SIGTERM, signal.SIGINT)}

    def restore(self):
        """Put back the handlers ``install`` replaced."""
        for sig, old in self.previous.items():
            signal.signal(sig, old)
        self.previous = {}

    def handler(self, signum, frame):
        if self.depth:
            self.pending = True
            return
        raise KeyboardInterrupt

    @contextlib.contextmanager
    def held(self, raise_pending: bool = True):
        self.depth += 1
        try:
            yield
        finally:
            self.depth -= 1
        if self.depth == 0 and self.pending and raise_pending:
            self.pending = False
            raise KeyboardInterrupt


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()
