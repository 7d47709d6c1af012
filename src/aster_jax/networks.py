"""Policy and value networks of the ASTER policy (paper II-F): flax.linen MLPs.

Owns the network definitions, the action distribution and the observation normaliser hook.
It must not know about environments, rollouts or optimisers.

* Policy: observation (37,) -> MLP(128, 128) -> 2 x action_size distribution parameters
  (pre-tanh mean and pre-softplus scale), brax's ``NormalTanhDistribution``: an action is
  ``tanh(u)`` with ``u ~ N(mean, softplus(scale) + 0.001)``. The deterministic action is
  ``tanh(mean)``, a normalised action in ``[-1, 1]^4``.
* Value: a separate MLP(128, 128) -> 1.
* The observation is used as the env emits it (already scaled by k_q, k_v, k_l and
  augmented with the previous action, SPEC §5). Optional running mean/std normalisation
  (brax's ``running_statistics``) is applied first when ``normalize_observations`` is on;
  its statistics then belong to the policy and are saved with it.

Layer names are stable (``hidden_0``, ``hidden_1``, ``out``) so that the torch converter
can map each ``Dense`` to a ``torch.nn.Linear`` (``weight = kernel.T``).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
from aster_jax import _quiet_imports  # noqa: F401,I001 (before brax: keeps stdout clean)
from brax.training import distribution
from brax.training.acme import running_statistics
from flax import struct

from aster_jax.config import ACTIVATION_NAMES, NetworkConfig

ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {
    "tanh": jnp.tanh,
    "elu": jax.nn.elu,
    "relu": jax.nn.relu,
    "swish": jax.nn.swish,
}
assert sorted(ACTIVATIONS) == sorted(ACTIVATION_NAMES)  # the names NetworkConfig accepts


class MLP(nn.Module):
    """Fully connected network; hidden layers ``hidden_i``, output layer ``out`` (linear)."""

    hidden_sizes: Sequence[int]
    out_size: int
    activation: str = "tanh"
    out_scale: float = 1.0  # scale of the output layer's initial weights (small: near-zero start)

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        act = ACTIVATIONS[self.activation]
        for i, size in enumerate(self.hidden_sizes):
            x = act(nn.Dense(size, kernel_init=nn.initializers.orthogonal(jnp.sqrt(2.0)),
                             name=f"hidden_{i}")(x))
        return nn.Dense(self.out_size, kernel_init=nn.initializers.orthogonal(self.out_scale),
                        name="out")(x)


# NetworkConfig lives in the jax-free config tree (config.py); ``networks.NetworkConfig`` is it.


@struct.dataclass
class PolicyParams:
    """Parameters of the policy and value networks plus the observation statistics."""

    policy: Any  # flax params of the policy MLP
    value: Any  # flax params of the value MLP
    obs_stats: running_statistics.RunningStatisticsState  # mean/std (identity when disabled)


@dataclasses.dataclass(frozen=True)
class Networks:
    """The policy/value pair built from a ``NetworkConfig`` (pure functions of params)."""

    config: NetworkConfig
    policy_module: MLP
    value_module: MLP
    dist: distribution.NormalTanhDistribution

    def init(self, key: jax.Array) -> PolicyParams:
        key_policy, key_value = jax.random.split(key)
        dummy = jnp.zeros((1, self.config.observation_size))
        policy = self.policy_module.init(key_policy, dummy)
        # The scale half of the output bias starts at softplus^-1(init_std - min_std).
        bias = policy["params"]["out"]["bias"]
        s = self.config.init_std - 0.001
        bias = bias.at[self.config.action_size:].set(jnp.log(jnp.expm1(s)))
        policy = {"params": {**policy["params"], "out": {**policy["params"]["out"], "bias": bias}}}
        value = self.value_module.init(key_value, dummy)
        stats = running_statistics.init_state(
            jax.ShapeDtypeStruct((self.config.observation_size,), jnp.float32))
        return PolicyParams(policy=policy, value=value, obs_stats=stats)

    def preprocess(self, params: PolicyParams, obs: jax.Array) -> jax.Array:
        if self.config.normalize_observations:
            return running_statistics.normalize(obs, params.obs_stats)
        return obs

    def dist_params(self, params: PolicyParams, obs: jax.Array) -> jax.Array:
        """``obs (..., obs_size)`` -> distribution parameters ``(..., 2 * action_size)``."""
        return self.policy_module.apply(params.policy, self.preprocess(params, obs))

    def value(self, params: PolicyParams, obs: jax.Array) -> jax.Array:
        """``obs (..., obs_size)`` -> value ``(...)``."""
        return self.value_module.apply(params.value, self.preprocess(params, obs))[..., 0]

    def deterministic_action(self, params: PolicyParams, obs: jax.Array) -> jax.Array:
        """The deployed policy: ``tanh`` of the Gaussian mean, in ``[-1, 1]^action_size``."""
        return self.dist.mode(self.dist_params(params, obs))

    def update_obs_stats(self, params: PolicyParams, obs: jax.Array) -> PolicyParams:
        if not self.config.normalize_observations:
            return params
        return params.replace(obs_stats=running_statistics.update(params.obs_stats, obs))


def make_networks(config: NetworkConfig) -> Networks:
    return Networks(
        config=config,
        policy_module=MLP(config.hidden_sizes, 2 * config.action_size, config.activation, out_scale=0.01),
        value_module=MLP(config.hidden_sizes, 1, config.activation, out_scale=1.0),
        dist=distribution.NormalTanhDistribution(event_size=config.action_size),
    )


def gaussian_entropy(dist: distribution.NormalTanhDistribution, dist_params: jax.Array) -> jax.Array:
    """Entropy of the pre-tanh Gaussian, summed over action dimensions (deterministic; the
    tanh correction brax estimates by sampling is left out)."""
    return jnp.sum(dist.create_dist(dist_params).entropy(), axis=-1)


def widen_observation(params: PolicyParams, size: int) -> PolicyParams:
    """``params`` of a policy for ``n`` observations, as one for ``size >= n`` whose first
    ``n`` inputs are the old ones: the policy and value MLPs get zero first-layer weights on
    the new inputs, so both compute what they did, whatever the new inputs hold, until
    training moves those weights (``init_policy`` from a 37-value policy into a run with
    ``env.obs.height``); the observation statistics get mean 0 and std 1 there."""
    def widen(module):
        kernel = jnp.asarray(module["params"]["hidden_0"]["kernel"])
        pad = jnp.zeros((size - kernel.shape[0], kernel.shape[1]), kernel.dtype)
        first = {**module["params"]["hidden_0"], "kernel": jnp.concatenate([kernel, pad], axis=0)}
        return {**module, "params": {**module["params"], "hidden_0": first}}

    stats = params.obs_stats
    n = int(stats.mean.shape[-1])
    if n > size:
        raise ValueError(f"a policy for {n} observations cannot start one for {size}")
    grow = lambda x, v: jnp.concatenate([jnp.asarray(x), jnp.full((size - n,), v, jnp.asarray(x).dtype)])  # noqa: E731
    stats = stats.replace(mean=grow(stats.mean, 0.0), std=grow(stats.std, 1.0),
                          summed_variance=grow(stats.summed_variance, 0.0))
    return PolicyParams(policy=widen(params.policy), value=widen(params.value), obs_stats=stats)
