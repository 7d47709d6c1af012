"""The host loop of a training run: ``train(config, out_dir)`` and ``train(resume=RUN)``.

From the command line to the compiled program and back::

    aster-jax train --preset default --set env.reward.r_bound=50      (cli.py parses)
      -> config.preset("default"), config.apply_overrides(...)       (a typed TrainConfig)
      -> train.train(config, out_dir)                                 (this module)
           env = env.AsterEnv(config.env)
           trainer = ppo.Trainer(config.ppo, env)                     (the compiled PPO program)
           state = trainer.init(key) | rundir.Checkpoints.restore     (fresh or resumed)
           loop: state, metrics = trainer.compiled_run(n)(state)      (n iterations per call)
                 metrics.csv, TensorBoard, progress line; a checkpoint every few calls
      -> RUN/config.json, metrics.csv, tb/, checkpoints/N/, policy/   (rundir.py)

The algorithm is ``ppo.py``; this module only reports progress and writes files between
compiled calls. It must not change the environment or the dynamics.

Reported per iteration (metrics.csv, TensorBoard, progress line): ``episode/*`` are means over
the episodes that ended in the iteration (return, length, and the per-episode sums of the env's
``state.metrics``: ``episode/traversals`` is traversals per episode); ``episode/success`` is
the share of episodes that ended without a crash; ``loss/*`` are means over epochs and
minibatches.

Timing: the training program is compiled ahead of time on a thread while the env reset
compiles and runs; ``compile_s`` is reported apart from ``train_s``. The JAX persistent
compilation cache is on (``$ASTER_JAX_CACHE`` or ``~/.cache/aster_jax/xla``).

Interrupts: Ctrl-C or SIGTERM checkpoint the last completed chunk and stop (the CLI exits
130); kill -9 loses the work since the last checkpoint (orbax commits a checkpoint
atomically). ``resume`` restores the whole TrainState (params, optimiser, envs, keys), so a
resumed run equals an uninterrupted one; metrics.csv rows after the checkpoint are dropped
(the old file is kept as ``metrics.csv.before-resume-*``).
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import csv
import dataclasses
import math
import os
import shutil
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any, Optional

import jax
import jax.numpy as jnp
import numpy as np
from aster_jax import _quiet_imports  # noqa: F401,I001 (before brax: keeps stdout clean)
from brax.envs.base import Env

from aster_jax import config as C
from aster_jax import ppo, rundir
from aster_jax.networks import NetworkConfig, PolicyParams, widen_observation

# fields of a run that --resume may change
RESUMABLE = {"ppo.total_env_steps", "checkpoint_every", "keep_checkpoints"}


class TrainError(Exception):
    """A user-facing problem (bad override, unusable checkpoint); printed as one line."""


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
    eval_s: float = 0.0  # time in the periodic evaluations (TrainConfig.validation), their compile included


def enable_compilation_cache(cache_dir: str | None = None) -> str:
    """Turn on JAX's persistent compilation cache (default ``$ASTER_JAX_CACHE`` or
    ``~/.cache/aster_jax/xla``)."""
    cache_dir = cache_dir or os.environ.get("ASTER_JAX_CACHE") or str(Path.home() / ".cache" / "aster_jax" / "xla")
    jax.config.update("jax_compilation_cache_dir", os.path.abspath(cache_dir))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return cache_dir


# ============================================================================ the run
def train(config: C.TrainConfig | None = None, out_dir: str | os.PathLike | None = None, *,
          resume: str | os.PathLike | None = None, overrides=(), progress: bool = True,
          max_calls: int | None = None, cache_dir: str | None = None, tensorboard: bool = True,
          env: Env | None = None) -> RunResult:
    """Train a new run into ``out_dir`` (default ``runs/aster-DATE-TIME``), or with ``resume``
    continue the run there; returns a ``RunResult``.

    ``config`` defaults to the ``default`` preset; ``overrides`` are ``name=value`` strings
    (on resume only the fields in ``RESUMABLE``). ``max_calls`` stops after that many
    compiled calls (tests, time-boxed jobs). ``env`` replaces ``AsterEnv(config.env)`` (a
    plug-in env of an experiment, or a test task). Raises ``TrainError``.
    """
    enable_compilation_cache(cache_dir)
    try:
        config, run_dir = _run_config(config, out_dir, resume, list(overrides))
    except (C.ConfigError, rundir.RunError) as e:
        raise TrainError(str(e)) from None
    if env is None:
        from aster_jax.env import AsterEnv

        env = AsterEnv(config.env)
    expert, mask = _expert(config, env)
    trainer = ppo.Trainer(config.ppo, env, mesh=ppo.data_mesh(), expert=expert, expert_mask=mask)
    config = dataclasses.replace(config, ppo=trainer.config)  # network sizes follow the env
    initial = _initial_policy(config) if resume is None else None  # read before anything is written
    primary = jax.process_index() == 0  # with jax.distributed, one process writes files
    run_dir.mkdir(parents=True, exist_ok=True)
    store = rundir.Checkpoints(run_dir / "checkpoints", config.keep_checkpoints, write_digests=primary)
    try:
        run = _Run(config, run_dir, trainer, store, primary, progress, tensorboard)
        run.validation = _validation(config, env)
        return run.go(resume, initial, max_calls)
    finally:
        store.close()


def _run_config(config, out_dir, resume, overrides) -> tuple[C.TrainConfig, Path]:
    """The run's config and directory: a new one, or the saved one of ``resume``."""
    if resume is not None:
        run_dir = Path(resume).absolute()
        saved = rundir.read_config(run_dir)
        config = C.apply_overrides(saved, overrides)
        changed = sorted(p for p in C.leaf_paths(config) if C.get(config, p) != C.get(saved, p))
        if set(changed) - RESUMABLE:
            raise TrainError(f"--resume: cannot change {', '.join(sorted(set(changed) - RESUMABLE))} of an "
                             f"existing run (only {', '.join(sorted(RESUMABLE))})")
        return config, run_dir
    config = C.apply_overrides(config if config is not None else C.preset("default"), overrides)
    run_dir = Path(out_dir or f"runs/aster-{time.strftime('%Y%m%d-%H%M%S')}").absolute()
    if (run_dir / "config.json").exists() or rundir.checkpoint_steps(run_dir / "checkpoints"):
        raise TrainError(f"{run_dir} already holds a run; use --resume {run_dir} or another --out")
    if run_dir.exists() and not run_dir.is_dir():
        raise TrainError(f"--out {run_dir} is a file")
    return config, run_dir


class _Run:
    """One call of ``train``: restore or start, then the loop of compiled calls."""

    def __init__(self, config, run_dir, trainer, store, primary, progress, tensorboard):
        self.config, self.run_dir, self.trainer, self.store = config, run_dir, trainer, store
        self.primary, self.progress, self.tensorboard = primary, progress, tensorboard
        self.spi, self.total = trainer.config.steps_per_iteration, trainer.config.num_iterations
        self.interrupts = _Interrupts()
        self.compiled: dict[int, Any] = {}
        self.compile_s = self.eval_s = 0.0
        self.validation = None  # evaluate.Validation when TrainConfig.validation.every > 0
        self.last_eval: dict = {}  # its latest figures (the progress line shows them until the next)

    def go(self, resume, initial, max_calls) -> RunResult:
        key = jax.random.PRNGKey(self.config.seed)
        shapes = jax.eval_shape(self.trainer.init, key)
        self.abstract = jax.tree_util.tree_map(lambda x, sh: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sh),
                                               shapes, self.trainer.state_shardings(shapes))
        latest = self.store.latest() if resume is not None else None
        if latest is not None and latest >= self.total and (self.run_dir / "policy").is_dir():
            return self._finished(latest)
        state = self._restore() if latest is not None else None
        self._say(f"run: {self.run_dir}")
        self._say(_summary(self.config, self.trainer.config, None if state is None else int(state.iteration)))
        with _Ticker(self._say if self._talks else None):
            state = self._compile_and_init(key, state, initial)
        self._say(f"compiled in {self.compile_s:.0f} s")
        start_it = int(state.iteration)
        if self.primary:  # written only once the checkpoint (if any) has been read
            rundir.write_config(self.run_dir, self.config)
        log = _MetricsLog(self.run_dir, start_it, self.spi, self.tensorboard) if self.primary else None
        bar = _Progress(self.total, self.spi, self._talks)
        try:
            state, last, train_s, interrupted = self._loop(state, log, bar, max_calls)
        finally:
            if log is not None:
                log.close()
        it = int(state.iteration)
        return RunResult(run_dir=self.run_dir, iterations=it, env_steps=it * self.spi, compile_s=self.compile_s,
                         train_s=train_s, steps_this_run=(it - start_it) * self.spi, interrupted=interrupted,
                         last_metrics=last, eval_s=self.eval_s)

    @property
    def _talks(self) -> bool:
        """Start-up lines and the progress line: with ``progress``, in process 0 only."""
        return self.progress and self.primary

    def _say(self, line: str) -> None:
        """A start-up line on stderr."""
        if self._talks:
            print(line, file=sys.stderr, flush=True)

    def _finished(self, latest: int) -> RunResult:
        """``--resume`` of a run that has already trained its budget: nothing to compile."""
        self._say(f"{self.run_dir} is finished: {latest} iterations, {latest * self.spi:,} env-steps (its policy is "
                  f"in {self.run_dir / 'policy'}); to train longer, add --set ppo.total_env_steps=N with a larger N")
        return RunResult(run_dir=self.run_dir, iterations=latest, env_steps=latest * self.spi, compile_s=0.0,
                         train_s=0.0, steps_this_run=0, interrupted=False, last_metrics={})

    def _restore(self):
        """The newest intact checkpoint's TrainState. A damaged newer one is moved to
        ``RUN/damaged_checkpoints/N`` (kept for inspection) and the next older one is used,
        with a warning; ``TrainError`` when none can be read."""
        errors = []
        for step in sorted(self.store.steps(), reverse=True):
            try:
                state = self.store.restore(step, self.abstract)
            except rundir.RunError as e:
                errors.append(str(e))
                continue
            if errors:
                moved = self.store.set_aside([s for s in self.store.steps() if s > step],
                                             self.run_dir / "damaged_checkpoints")
                print(f"warning: {errors[0]}; resuming from the newest intact checkpoint, {step} "
                      f"(moved aside: {', '.join(str(m) for m in moved)})", file=sys.stderr)
            return state
        raise TrainError(errors[0] if len(errors) == 1 else
                         f"no checkpoint of {self.run_dir} can be read: " + "; ".join(errors))

    def _compile_and_init(self, key, state, initial):
        """Compile the chunk program on a thread while ``init`` compiles and runs."""
        t0 = time.perf_counter()
        n0 = self.config.iterations_per_call
        with concurrent.futures.ThreadPoolExecutor(1) as pool:
            future = pool.submit(lambda: self.trainer.compiled_run(n0).lower(self.abstract).compile())
            if state is None:
                state = self.trainer.init_sharded(key)
                if initial is not None:
                    state = _with_initial_policy(state, initial)
                jax.block_until_ready(state)
            self.compiled[n0] = future.result()
        self.compile_s = time.perf_counter() - t0  # includes running init (resetting the envs): small
        return state

    def _program(self, n):
        """The compiled program for a chunk of ``n`` iterations (a shorter last chunk needs its own)."""
        if n not in self.compiled:
            t = time.perf_counter()
            self.compiled[n] = self.trainer.compiled_run(n).lower(self.abstract).compile()
            self.compile_s += time.perf_counter() - t
        return self.compiled[n]

    def _loop(self, state, log, bar, max_calls):
        train_s, calls, interrupted, last = 0.0, 0, False, {}
        self.interrupts.install()
        wall0 = time.perf_counter()
        try:
            while int(state.iteration) < self.total and (max_calls is None or calls < max_calls):
                n = min(self.config.iterations_per_call, self.total - int(state.iteration))
                fn = self._program(n)
                t = time.perf_counter()
                new_state, metrics = fn(state)
                metrics = jax.device_get(metrics)
                dt = time.perf_counter() - t
                state, calls, train_s = new_state, calls + 1, train_s + dt
                it0 = int(state.iteration) - n
                rows = [_to_row(it0 + i + 1, self.spi, metrics, i, time.perf_counter() - wall0) for i in range(n)]
                self._validate(state, it0, rows)
                if log is not None:
                    log.write(rows)
                last = {**rows[-1], **_episode_means(rows), **self.last_eval}
                bar.update(int(state.iteration), n * self.spi / dt, last, train_s, self.compile_s)
                if calls % self.config.checkpoint_every == 0:
                    self._save(state)
        except KeyboardInterrupt:
            interrupted = True
        finally:
            with self.interrupts.held(raise_pending=False):  # a second signal must not cut the final save
                bar.close()
                self._save(state)  # the last completed chunk; an in-flight chunk is lost
                if int(state.iteration) >= self.total and self.primary:
                    rundir.save_policy(self.run_dir / "policy", self.trainer.config.network,
                                       jax.device_get(state.params))
            self.interrupts.restore()
        # a signal during the final save of a finished run changes nothing: the run is complete
        interrupted = interrupted or (self.interrupts.pending and int(state.iteration) < self.total)
        return state, last, train_s, interrupted

    def _validate(self, state, it0: int, rows: list) -> None:
        """The periodic evaluation (``TrainConfig.validation``): when the chunk that ended at
        ``state.iteration`` crossed a multiple of ``every`` (or ended the run), its last row
        gets the ``eval/*`` figures; every row has the columns (NaN where not evaluated)."""
        if self.validation is None:
            return
        for r in rows:
            r.update({k: float("nan") for k in self.validation.KEYS})
        it, every = int(state.iteration), self.config.validation.every
        if it // every > it0 // every or it >= self.total:
            t = time.perf_counter()
            self.last_eval = self.validation(state.params)
            rows[-1].update(self.last_eval)
            self.eval_s += time.perf_counter() - t

    def _save(self, state) -> None:
        it = int(state.iteration)
        if self.store.latest() == it:
            return
        meta = {"iteration": it, "env_steps": it * self.spi, "network": C.to_dict(self.trainer.config.network),
                "config": C.to_dict(self.config)}
        with self.interrupts.held():  # a signal now would leave a half-written checkpoint
            self.store.save(it, state, state.params, meta)


# ============================================================================ starting weights
def _policy_params(path: str, network: NetworkConfig, what: str, prefixes=None) -> PolicyParams:
    """The parameters of the saved policy at ``path``, which must have ``network``'s sizes.
    ``init_policy`` may come from a policy for fewer observations whose size is one of
    ``prefixes`` (``ObservationConfig.prefixes``: its values are the first of this run's;
    widened with zero weights, ``networks.widen_observation``)."""
    try:
        policy = rundir.load_policy(path)
    except rundir.RunError as e:
        raise TrainError(f"{what}: {e}") from None
    mine, theirs = dataclasses.asdict(network), dataclasses.asdict(policy.network)
    diff = sorted(k for k in mine if k != "init_std" and mine[k] != theirs.get(k))
    if what == "init_policy" and diff == ["observation_size"] and theirs["observation_size"] < mine["observation_size"] \
            and not policy.network.normalize_observations:
        if prefixes is not None and theirs["observation_size"] not in prefixes:
            raise TrainError(f"{what}: {path} is a policy for {theirs['observation_size']} observations, which are "
                             f"not the first values of this run's {mine['observation_size']} (only a policy for "
                             f"{' or '.join(map(str, prefixes))} observations can start it)")
        return widen_observation(policy.params, mine["observation_size"])  # e.g. 37 -> 38 (env.obs.height)
    if diff:
        raise TrainError(f"{what}: {path} has other networks ({', '.join(f'{k}={theirs.get(k)}' for k in diff)}) "
                         f"than this run ({', '.join(f'{k}={mine[k]}' for k in diff)})")
    return policy.params


def _initial_policy(config: C.TrainConfig) -> Optional[PolicyParams]:
    """The weights of ``init_policy`` (None without one)."""
    if not config.init_policy:
        return None
    return _policy_params(config.init_policy, config.ppo.network, "init_policy", config.env.obs.prefixes)


def _with_initial_policy(state: ppo.TrainState, params: PolicyParams) -> ppo.TrainState:
    """``state`` with the policy and value weights (and observation statistics) ``params``,
    placed like the fresh ones."""
    params = jax.tree_util.tree_map(lambda new, old: jax.device_put(jnp.asarray(new, old.dtype), old.sharding),
                                    params, state.params)
    return state.replace(params=params)


def _validation(config: C.TrainConfig, env: Env):
    """The run's ``evaluate.Validation`` (None when ``validation.every`` is 0)."""
    if config.validation.every <= 0:
        return None
    if not isinstance(getattr(env, "cfg", None), C.EnvConfig):
        raise TrainError(f"validation.every > 0: the env {type(env).__name__} is not an ASTER env (no EnvConfig)")
    from aster_jax.evaluate import Validation

    v = config.validation
    return Validation(config.ppo.network, env.cfg, v.tracks, v.seed)


def _expert(config: C.TrainConfig, env: Env):
    """``(expert params, mask)`` for ``ppo.expert_coef > 0``; ``(None, None)`` otherwise."""
    if config.ppo.expert_coef <= 0.0:
        return None, None
    if not config.expert_policy:
        raise TrainError("ppo.expert_coef > 0 needs expert_policy=PATH (a saved policy)")
    if not hasattr(env, "expert_mask"):
        raise TrainError(f"ppo.expert_coef > 0: the env {type(env).__name__} has no expert_mask")
    network = dataclasses.replace(config.ppo.network, observation_size=int(env.observation_size),
                                  action_size=int(env.action_size))
    return _policy_params(config.expert_policy, network, "expert_policy"), env.expert_mask


# ============================================================================ reporting
class _MetricsLog:
    """metrics.csv (one row per iteration) and TensorBoard, both appendable on resume."""

    def __init__(self, run_dir: Path, start_iteration: int, steps_per_iteration: int, tensorboard: bool):
        self.path = run_dir / "metrics.csv"
        self.fields: list[str] | None = None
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


def _summary(config: C.TrainConfig, ppo_config, resumed_at: Optional[int]) -> str:
    """The start-up line naming what will be trained (``resumed_at``: None for a new run)."""
    p = ppo_config
    if resumed_at is not None:
        what = f"resuming at iteration {resumed_at}"
    else:
        what = f"from {config.init_policy}" if config.init_policy else "from scratch"
    return (f"training {p.num_iterations} iterations x {p.steps_per_iteration:,} env-steps "
            f"({p.num_envs} envs x {p.unroll_length} steps; {p.num_iterations * p.steps_per_iteration:,} env-steps), "
            f"seed {config.seed}, {what}; observations {config.env.observation_size}")


def _status(stream, tty: bool, line: str) -> None:
    """A status line: rewritten in place on a terminal, one line each time in a log."""
    stream.write(("\r" + line + "\x1b[K") if tty else line + "\n")
    stream.flush()


class _Ticker:
    """While the training program compiles: a line at once, then the elapsed time (every 2 s
    on a terminal, every 30 s in a log), so that a cold compile (minutes on a 2-core CPU) is
    not silent. ``say=None``: quiet."""

    def __init__(self, say, stream=sys.stderr):
        self.say, self.stream, self.stop = say, stream, threading.Event()
        self.tty = bool(say) and stream.isatty()

    def __enter__(self):
        if self.say:
            self.say("compiling the training program (minutes on a small CPU with a cold cache; a warm one, "
                     f"{jax.config.jax_compilation_cache_dir}, skips XLA's part)")
            self.t0 = time.perf_counter()
            self.thread = threading.Thread(target=self._tick, daemon=True)
            self.thread.start()
        return self

    def _tick(self):
        period = 2.0 if self.tty else 30.0
        while not self.stop.wait(period):
            _status(self.stream, self.tty, f"compiling ... {time.perf_counter() - self.t0:.0f} s")

    def __exit__(self, *exc):
        if self.say:
            self.stop.set()
            self.thread.join()
            if self.tty:
                self.stream.write("\r\x1b[K")
        return False


def _steps_text(n: float) -> str:
    """Env-steps with enough digits at every size: 1,536 / 98.3k / 1.23M."""
    return f"{n:,.0f}" if n < 1e4 else f"{n / 1e3:.1f}k" if n < 1e6 else f"{n / 1e6:.2f}M"


def _seconds_text(t: float) -> str:
    return f"{t:.1f}s" if t < 10 else f"{t:.0f}s" if t < 600 else f"{t / 60:.0f}min"


class _Progress:
    """One status line: progress, env-steps/s, return, length, traversals, success."""

    def __init__(self, total_iterations: int, steps_per_iteration: int, enabled: bool, stream=sys.stderr):
        self.total, self.spi, self.enabled, self.stream = total_iterations, steps_per_iteration, enabled, stream
        self.tty = enabled and stream.isatty()

    def update(self, it: int, sps: float, m: dict, elapsed: float, compile_s: float = 0.0) -> None:
        if not self.enabled:
            return
        frac = it / self.total
        bar = "#" * int(20 * frac) + "-" * (20 - int(20 * frac))
        eta = (self.total - it) * self.spi / max(sps, 1e-9)
        parts = [f"[{bar}] {it}/{self.total} it", f"{_steps_text(it * self.spi)} steps", f"{sps:,.0f} steps/s",
                 f"return {m.get('episode/return', float('nan')):.2f}",
                 f"len {m.get('episode/length', float('nan')):.1f}"]
        for key, label in (("episode/traversals", "trav"), ("episode/success", "success")):
            if key in m:
                parts.append(f"{label} {m[key]:.2f}")
        if math.isfinite(m.get("eval/success", float("nan"))):
            parts.append(f"eval {m['eval/success']:.2f} inv {m['eval/inverted_from_flight_passed']:.0f}/"
                         f"{m['eval/inverted_from_flight_reached']:.0f}")
        parts.append(f"train {_seconds_text(elapsed)} (compile {_seconds_text(compile_s)}), left {_seconds_text(eta)}")
        _status(self.stream, self.tty, " | ".join(parts))

    def close(self):
        if self.tty:
            self.stream.write("\n")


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
        if threading.current_thread() is threading.main_thread():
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
