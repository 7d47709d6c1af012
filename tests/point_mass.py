"""The 2-D point-mass test task (moved out of the package on 2026-12-22; it was
``aster_jax.train.PointMassEnv`` and the ``point_mass`` preset at c38de29).

A tiny env that PPO solves in seconds on a CPU, so that the trainer, checkpoints and PPO
itself can be tested without the ASTER dynamics. ``train.train(config(), out,
env=PointMassEnv())`` trains it (``train.train(None, resume=out, env=PointMassEnv())``
resumes); the run's config.json still holds an ``EnvConfig``, which the point mass ignores.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from aster_jax import _quiet_imports  # noqa: F401,I001 (before brax: keeps stdout clean)
from brax.envs.base import Env, State

from aster_jax.config import TrainConfig
from aster_jax.networks import NetworkConfig
from aster_jax.ppo import PPOConfig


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


def ppo_config() -> PPOConfig:
    """The PPO settings of the old ``point_mass`` preset (60 iterations of 64 x 16 steps)."""
    return PPOConfig(num_envs=64, unroll_length=16, num_minibatches=4, num_epochs=4, total_env_steps=64 * 16 * 60,
                     learning_rate=3e-3, gamma=0.95, entropy_coef=0.0, network=NetworkConfig(hidden_sizes=(64, 64)))


def config() -> TrainConfig:
    """The old ``point_mass`` preset: a ``TrainConfig`` for ``train.train(..., env=PointMassEnv())``."""
    return TrainConfig(ppo=ppo_config(), iterations_per_call=10, checkpoint_every=1)
