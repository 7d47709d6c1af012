"""Hypothesis 4's policy head (issue 35): rsl_rl's action distribution instead of brax's
tanh-squashed one, as a plug-in (the package is not changed).

rsl_rl (the Genesis drone examples the paper's policy matches) samples ``u ~ N(mean(obs),
std)`` with ONE std per action dimension, independent of the observation (a parameter,
``exp(log_std)``, starting at ``init_std``), and the env clips the action to [-1, 1]; the
deployed action is the mean, clipped. This project's default: ``tanh(u)``, ``u ~ N(mean(obs),
softplus(scale(obs)) + 0.001)`` with a state-dependent std, deployed as ``tanh(mean)``.

``install()`` replaces ``networks.make_networks`` (and ppo's copy of it) for this process:

- the policy MLP keeps its layers and parameter names (``hidden_0``, ``hidden_1``, ``out``,
  8 outputs), so checkpoints and policies save and load as usual; its last 4 outputs are the
  ``out`` layer's bias alone (``out(0)``): a state-independent log-std, trained by PPO;
- the distribution (``ClippedGaussian``): the PPO log-probability and entropy of ``u`` are the
  Gaussian's (the tanh Jacobian of the default cancels in PPO's ratio anyway), the deployed
  action ``clip(mean, -1, 1)``.

The PPO rollout passes ``tanh(u)`` to the env; ``ClipEnv`` turns it back into ``clip(u, -1,
1)`` (``arctanh`` is exact to float32 rounding for ``|u| < 1``, and every larger ``|u|`` clips
to 1). So training flies rsl_rl's clipped actions and evaluation (``Validation``, and ``eval``
below) rsl_rl's deployed action.

    .venv/bin/python experiments/inverted/screen.py rslhead --seed 0 --out runs/screen/rslhead-s0
    .venv/bin/python experiments/inverted/rslhead.py eval RUN --track random --seed 2 --num-tracks 1000 \
        --no-figure --out RUN/eval      # aster-jax eval with this head (plain aster-jax eval would
                                        # fly tanh(mean), not this policy)
"""

from __future__ import annotations

import sys

import flax.linen as nn
import jax
import jax.numpy as jnp
from brax.training import distribution

from aster_jax import networks, ppo
from aster_jax.env import AsterEnv


class ClippedGaussian:
    """``u ~ N(mean, exp(log_std))``; parameters ``(..., 2 n)`` = ``[mean, log_std]``."""

    def __init__(self, event_size: int):
        self.event_size = event_size

    def _split(self, p):
        return p[..., :self.event_size], p[..., self.event_size:]

    def create_dist(self, p):
        mean, log_std = self._split(p)
        return distribution.NormalDistribution(self.event_size).create_dist((mean, jnp.exp(log_std)))

    def sample_no_postprocessing(self, p, key):
        mean, log_std = self._split(p)
        return mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape, mean.dtype)

    def log_prob(self, p, u):
        return jnp.sum(self.create_dist(p).log_prob(u), axis=-1)

    def mode(self, p):
        return jnp.clip(self._split(p)[0], -1.0, 1.0)


class StateFreeStdMLP(networks.MLP):
    """``networks.MLP`` (same layers and names) whose second half of outputs is the ``out``
    layer's bias alone: ``[out(h)[:n], out(0)[n:]]``."""

    @nn.compact
    def __call__(self, x):
        act = networks.ACTIVATIONS[self.activation]
        for i, size in enumerate(self.hidden_sizes):
            x = act(nn.Dense(size, kernel_init=nn.initializers.orthogonal(jnp.sqrt(2.0)), name=f"hidden_{i}")(x))
        out = nn.Dense(self.out_size, kernel_init=nn.initializers.orthogonal(self.out_scale), name="out")
        y, bias = out(x), out(jnp.zeros_like(x[..., :1, :] if x.ndim > 1 else x))
        n = self.out_size // 2
        return jnp.concatenate([y[..., :n], jnp.broadcast_to(bias[..., n:], y[..., n:].shape)], axis=-1)


class RslNetworks(networks.Networks):
    def init(self, key):
        params = super().init(key)  # the log-std bias starts at log(init_std), not softplus^-1
        policy = params.policy
        bias = policy["params"]["out"]["bias"].at[self.config.action_size:].set(jnp.log(self.config.init_std))
        policy = {"params": {**policy["params"], "out": {**policy["params"]["out"], "bias": bias}}}
        return params.replace(policy=policy)


def make_networks(config: networks.NetworkConfig) -> RslNetworks:
    return RslNetworks(
        config=config,
        policy_module=StateFreeStdMLP(config.hidden_sizes, 2 * config.action_size, config.activation, out_scale=0.01),
        value_module=networks.MLP(config.hidden_sizes, 1, config.activation, out_scale=1.0),
        dist=ClippedGaussian(config.action_size),
    )


def install() -> None:
    """Every network built in this process from now on is an ``RslNetworks``."""
    networks.make_networks = make_networks
    ppo.make_networks = make_networks


class ClipEnv(AsterEnv):
    """The env of a run with this head: the rollout's ``tanh(u)`` -> ``clip(u, -1, 1)``."""

    def step(self, state, action):
        u = jnp.arctanh(jnp.clip(action, -1.0 + 1e-6, 1.0 - 1e-6))
        return super().step(state, jnp.clip(u, -1.0, 1.0))


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] != "eval":
        print("usage: rslhead.py eval RUN [aster-jax eval options]", file=sys.stderr)
        return 2
    install()
    from aster_jax import cli

    return cli.main(argv)


if __name__ == "__main__":
    sys.exit(main())
