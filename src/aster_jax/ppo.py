"""PPO in the Brax/PureJaxRL style: the whole training iteration is one compiled program.

Owns the PPO algorithm: rollout (``lax.scan`` over the vmapped env), GAE with truncation
bootstrapping, the clipped-surrogate loss, and epochs x minibatches of optax updates. It must
not know about the ASTER task, files, the CLI or progress reporting (see ``train.py``).

Usage::

    train = make_train(config, env)                      # pure: key -> (TrainState, metrics)
    state, metrics = jax.jit(jax.vmap(train))(keys)      # several seeds at once

    trainer = Trainer(config, env, mesh=data_mesh())     # host-driven, data-parallel
    state = trainer.init(key)
    state, metrics = trainer.run(state, n)               # n iterations per compiled call

A minibatch of more than ``GRAD_BLOCK_ROWS`` rows (the recipe's 32,768) has its gradient
summed over row blocks (``row_blocks``, ``ppo_loss_grad``): the same loss, another float
summation order; on its own such a gradient runs ~1.6x faster on a 2-core CPU whose caches the
whole minibatch's activations overflow (in the whole update 1.0-1.1x, ``benchmarks/RESULTS.md``).
The default preset's 2,048-row minibatches are not blocked.

Optional in-program DAgger: with ``PPOConfig.expert_coef > 0`` and ``Trainer(..., expert=params,
expert_mask=fn)``, every minibatch adds ``expert_coef * expert_loss``: on the minibatch's own
rollout observations where ``expert_mask(obs)`` holds, the squared distance between the
student's deterministic action and the expert's (a frozen policy of the same network
config). The labels are computed inside the compiled program on the states the student
itself reaches, so the student is told what to do where it actually goes wrong (DAgger,
Ross et al. 2011).

Optional adaptive learning rate: with ``PPOConfig.desired_kl > 0`` the learning rate lives in
the optimiser state (``optax.inject_hyperparams``) and follows rsl_rl's ``"adaptive"``
schedule, the one of the Genesis drone examples whose 2 x 128 tanh MLP the paper's policy
matches: before each minibatch step the rate is divided by 1.5 if that minibatch's KL
estimate ``mean((r - 1) - log r)`` exceeds ``2 desired_kl`` and multiplied by 1.5 if it is
below ``desired_kl / 2`` (``adapt_learning_rate``), within [1e-5, 1e-2]. rsl_rl uses the
Gaussians' analytic KL; this is the sample estimate of the same KL. ``desired_kl = 0`` (the
default) keeps plain ``optax.adam`` at ``learning_rate``, with the same state as before.

Env contract (docs/CONTRACTS.md): unbatched brax ``Env``; ``step`` auto-resets; on the step
where an episode ends ``done == 1``, ``info["truncation"] == 1`` iff it ended by the time
limit, ``info["final_obs"]`` is the observation reached before the reset. GAE bootstraps
from ``V(final_obs)`` on truncated steps and from 0 on terminated ones.

Data parallelism: the env batch (axis 0 of every env-state leaf, axis 1 of rollout data)
is sharded over the mesh axis ``"data"``; parameters are replicated. The code is written for
the global batch, so XLA inserts the gradient all-reduce (the mean over a sharded
minibatch) itself; the same program runs on one CPU, on several GPUs, or on several hosts
after ``jax.distributed.initialize()``. Random draws use the partitionable threefry, so the
result does not depend on the number of devices (up to float summation order).

Shapes: ``T = unroll_length``, ``B = num_envs``, ``N = T * B``, ``M = num_minibatches``.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import optax
from aster_jax import _quiet_imports  # noqa: F401,I001 (before brax: keeps stdout clean)
from brax.envs.base import Env
from flax import struct
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from aster_jax.config import PPOConfig
from aster_jax.networks import Networks, PolicyParams, gaussian_entropy, make_networks

DATA_AXIS = "data"


# PPOConfig lives in the jax-free config tree (config.py); ``ppo.PPOConfig`` is it.


# ----------------------------------------------------------------------------- data
@struct.dataclass
class Transition:
    """One rollout, time-major."""

    obs: jax.Array  # (T, B, obs_size) observation the action was taken in
    raw_action: jax.Array  # (T, B, act_size) pre-tanh sample u; the env got tanh(u)
    log_prob: jax.Array  # (T, B) log pi(u | obs) at collection time
    reward: jax.Array  # (T, B)
    done: jax.Array  # (T, B) 1 where the episode ended at this step
    truncation: jax.Array  # (T, B) 1 where it ended by the time limit
    final_obs: jax.Array  # (T, B, obs_size) observation reached before any reset


@struct.dataclass
class Batch:
    """Training samples (any leading shape)."""

    obs: jax.Array  # (..., obs_size)
    raw_action: jax.Array  # (..., act_size)
    log_prob: jax.Array  # (...)
    advantage: jax.Array  # (...)
    target: jax.Array  # (...) value target (advantage + value)


@struct.dataclass
class EpisodeStats:
    """Running per-environment sums over the current episode."""

    ret: jax.Array  # (B,) undiscounted return so far
    length: jax.Array  # (B,) steps so far
    metrics: dict[str, jax.Array]  # each (B,): sum of the env's state.metrics[k] so far


@struct.dataclass
class TrainState:
    """Everything a run needs to continue; saved whole in checkpoints."""

    params: PolicyParams
    opt_state: Any
    env_state: Any  # brax State, every leaf (B, ...)
    episodes: EpisodeStats
    key: jax.Array  # (2,) uint32
    iteration: jax.Array  # () int32, completed iterations


# ----------------------------------------------------------------------------- GAE and loss
def compute_gae(reward: jax.Array, value: jax.Array, next_value: jax.Array, done: jax.Array,
                truncation: jax.Array, gamma: float, gae_lambda: float) -> tuple[jax.Array, jax.Array]:
    """Generalised advantage estimation over a time-major rollout.

    Args (all ``(T, B)``): ``reward[t]`` of the transition taken at ``t``; ``value[t] = V(obs_t)``;
    ``next_value[t] = V(final_obs_t)`` (the state reached, before any reset); ``done[t]``,
    ``truncation[t]`` as in the env contract.
    Bootstraps ``next_value`` unless the step terminated (done and not truncated); never
    carries the advantage across an episode boundary (done).
    Returns ``(advantage, target)``, both ``(T, B)``, ``target = advantage + value``.
    """
    terminated = done * (1.0 - truncation)
    delta = reward + gamma * next_value * (1.0 - terminated) - value

    def backward(adv_next, x):
        delta_t, done_t = x
        adv = delta_t + gamma * gae_lambda * (1.0 - done_t) * adv_next
        return adv, adv

    _, advantage = jax.lax.scan(backward, jnp.zeros_like(value[0]), (delta, done), reverse=True)
    return advantage, advantage + value


def bootstrap_values(value_fn, obs: jax.Array, final_obs: jax.Array, done: jax.Array,
                     capacity_fraction: float = 1.0 / 16.0) -> tuple[jax.Array, jax.Array]:
    """``(value, next_value)``, both ``(T, B)``: ``value[t] = V(obs_t)``, ``next_value[t] =
    V(final_obs_t)``, for ``value_fn`` mapping ``(..., obs_size)`` to ``(...)`` row by row.

    The env contract gives ``final_obs_t == obs_{t+1}`` where no episode ended at ``t``, so
    ``value_fn`` runs on the ``T * B`` observations and the last step's ``B`` final ones, and
    then only on the final observations of the steps where an episode ended, compacted into
    ``ceil(capacity_fraction * (T - 1) * B)`` rows (on all of them, the old way, when more
    ended). The same values as ``value_fn(final_obs)`` up to float rounding (XLA's dot rows
    can depend on how many rows a dot has); about half the value net's work of the direct form
    when episodes are long. Under ``vmap`` (``make_train`` over seeds) the ``cond`` becomes a
    select that runs both branches: ~7 % more rows than the direct form.
    """
    T, B = done.shape
    v = value_fn(jnp.concatenate([obs, final_obs[-1:]], axis=0))  # (T + 1, B)
    value, shifted = v[:-1], v[1:]
    n = (T - 1) * B
    if n == 0:
        return value, shifted
    ended = done[:-1].reshape(n) > 0
    fo = final_obs[:-1].reshape((n,) + final_obs.shape[2:])
    inner = shifted[:-1].reshape(n)
    cap = min(n, max(1, math.ceil(capacity_fraction * n)))

    def compact():
        idx = jnp.nonzero(ended, size=cap, fill_value=n)[0]
        return inner.at[idx].set(value_fn(jnp.take(fo, idx, axis=0, mode="clip")), mode="drop")

    def direct():
        return jnp.where(ended, value_fn(fo), inner)

    inner = jax.lax.cond(jnp.sum(ended.astype(jnp.int32)) <= cap, compact, direct)
    return value, jnp.concatenate([inner.reshape(T - 1, B), shifted[-1:]], axis=0)


def stable_argsort_u32(keys: jax.Array) -> jax.Array:
    """``jnp.argsort(keys, stable=True)`` for ``keys (n,) uint32``, by an LSD radix sort whose
    passes are single-operand sorts (XLA:CPU sorts one uint32 array ~5x faster than a
    key-value pair): each pass sorts ``digit << b | position`` (``b`` bits hold a position
    in ``[0, n)``, the digit the next ``32 - b`` bits of the key), which is unique, so the
    order of equal digits is the previous pass's. Two passes up to n = 2^16, three up to 2^21."""
    n = keys.shape[0]
    pos_bits = max(1, (n - 1).bit_length())
    if pos_bits > 31:
        raise ValueError(f"stable_argsort_u32: {n} keys are more than 2^31")
    digit_bits = 32 - pos_bits
    position = jnp.arange(n, dtype=jnp.uint32)
    order = None
    for shift in range(0, 32, digit_bits):
        digit = (keys >> shift) & jnp.uint32((1 << min(digit_bits, 32 - shift)) - 1)
        if order is not None:
            digit = digit[order]
        ranked = (jax.lax.sort((digit << pos_bits) | position) & jnp.uint32((1 << pos_bits) - 1)).astype(jnp.int32)
        order = ranked if order is None else order[ranked]
    return order


def permutation(key: jax.Array, n: int) -> jax.Array:
    """The permutation ``jax.random.permutation(key, n)`` draws, element for element (its
    rounds of 32-bit random sort keys, ``jax._src.random._shuffle``), with each round's stable
    key-value sort done by ``stable_argsort_u32``: 3.5x faster for n = 16,384 on XLA:CPU."""
    rounds = int(math.ceil(3 * math.log(max(1, n)) / math.log(2 ** 32 - 1)))
    x = jnp.arange(n)
    for _ in range(rounds):
        key, subkey = jax.random.split(key)
        x = x[stable_argsort_u32(jax.random.bits(subkey, (n,), jnp.uint32))]
    return x


def shuffled_minibatches(tree, perm: jax.Array, num_minibatches: int):
    """Every leaf ``(n, ...)`` of ``tree`` reordered by ``perm (n,)`` and split into
    ``(num_minibatches, n // num_minibatches, ...)``. The float32 leaves are gathered as one
    packed ``(n, columns)`` matrix (one gather instead of one per leaf; the same numbers)."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    n = perm.shape[0]
    split = lambda x: x.reshape((num_minibatches, n // num_minibatches) + x.shape[1:])  # noqa: E731
    packed = [i for i, x in enumerate(leaves) if x.dtype == jnp.float32]
    out = [None] * len(leaves)
    if packed:
        cols = [math.prod(leaves[i].shape[1:]) for i in packed]
        flat = jnp.take(jnp.concatenate([leaves[i].reshape(n, -1) for i in packed], axis=1), perm, axis=0)
        start = 0
        for i, c in zip(packed, cols):
            out[i] = split(flat[:, start:start + c].reshape((n,) + leaves[i].shape[1:]))
            start += c
    for i, x in enumerate(leaves):
        if out[i] is None:
            out[i] = split(jnp.take(x, perm, axis=0))
    return jax.tree_util.tree_unflatten(treedef, out)


def _loss_terms(networks: Networks, params: PolicyParams, batch: Batch, config: PPOConfig) -> dict[str, jax.Array]:
    """The PPO loss's terms per row of ``batch`` ``(n,)``, its advantages already normalised."""
    dist_params = networks.dist_params(params, batch.obs)
    log_prob = networks.dist.log_prob(dist_params, batch.raw_action)
    log_ratio = log_prob - batch.log_prob
    ratio = jnp.exp(log_ratio)
    adv = batch.advantage
    surrogate = jnp.minimum(ratio * adv, jnp.clip(ratio, 1.0 - config.clip_eps, 1.0 + config.clip_eps) * adv)
    value = networks.value(params, batch.obs)
    return {"policy": -surrogate, "value": 0.5 * jnp.square(value - batch.target),
            "entropy": gaussian_entropy(networks.dist, dist_params), "approx_kl": (ratio - 1.0) - log_ratio,
            "clip_fraction": (jnp.abs(ratio - 1.0) > config.clip_eps).astype(jnp.float32)}


def _loss_from_means(means: dict[str, jax.Array], config: PPOConfig) -> tuple[jax.Array, dict[str, jax.Array]]:
    """``(loss, metrics)`` from the means over a minibatch of ``_loss_terms``."""
    loss = means["policy"] + config.value_coef * means["value"] - config.entropy_coef * means["entropy"]
    return loss, {"loss/total": loss, **{f"loss/{k}": v for k, v in means.items()}}


def _normalized(batch: Batch, config: PPOConfig) -> Batch:
    if not config.normalize_advantage:
        return batch
    adv = batch.advantage
    return batch.replace(advantage=(adv - adv.mean()) / (adv.std() + 1e-8))


def ppo_loss(networks: Networks, params: PolicyParams, batch: Batch, config: PPOConfig
             ) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Clipped-surrogate PPO loss on a minibatch ``(n,)``. Returns ``(loss, metrics)``."""
    terms = _loss_terms(networks, params, _normalized(batch, config), config)
    return _loss_from_means({k: v.mean() for k, v in terms.items()}, config)


GRAD_BLOCK_ROWS = 4096
"""Rows per block of a minibatch's gradient (``row_blocks``): XLA:CPU runs the 2 x 128 MLPs'
gradient at ~72 % of FP32 peak on 2,048-4,096 rows and at ~44 % on 32,768, whose activations
leave the cache (``benchmarks/grad_blocks.py``)."""


def row_blocks(rows: int, block_rows: int = GRAD_BLOCK_ROWS) -> int:
    """The number of equal row blocks a minibatch's gradient is summed over: 1 up to
    ``block_rows`` rows, else the fewest blocks of at most ``block_rows`` rows that divide
    ``rows`` (1 when those would be smaller than a quarter of ``block_rows``)."""
    if rows <= block_rows:
        return 1
    for k in range(-(-rows // block_rows), rows + 1):
        if rows % k == 0:
            return k if rows // k >= block_rows // 4 else 1
    return 1


def ppo_loss_grad(networks: Networks, params: PolicyParams, batch: Batch, config: PPOConfig, blocks: int = 1):
    """``(gradient of ppo_loss w.r.t. the weights, metrics)`` on a minibatch ``(n,)``. With
    ``blocks > 1`` the rows are cut into that many blocks (a ``lax.scan``) and the block
    gradients of the mean's share are summed: the same function (the advantages normalised over
    the whole minibatch first), other float summation order."""
    weights = _weights(params)
    if blocks == 1:
        return jax.grad(lambda w: ppo_loss(networks, _with_weights(params, w), batch, config), has_aux=True)(weights)
    n = batch.obs.shape[0]
    batch = _normalized(batch, config)

    def block_loss(w, b):
        sums = {k: v.sum() for k, v in _loss_terms(networks, _with_weights(params, w), b, config).items()}
        return _loss_from_means({k: v / n for k, v in sums.items()}, config)[0], sums

    def body(acc, b):
        grads, sums = jax.grad(block_loss, has_aux=True)(weights, b)
        return jax.tree_util.tree_map(jnp.add, acc, (grads, sums)), None

    split = jax.tree_util.tree_map(lambda x: x.reshape((blocks, n // blocks) + x.shape[1:]), batch)
    first = jax.tree_util.tree_map(lambda x: x[0], split)
    zero = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype),  # the shapes of (grads, sums)
                                  jax.eval_shape(lambda w, b: jax.grad(block_loss, has_aux=True)(w, b), weights, first))
    grads, sums = jax.lax.scan(body, zero, split)[0]
    return grads, _loss_from_means({k: v / n for k, v in sums.items()}, config)[1]


def make_optimizer(config: PPOConfig) -> optax.GradientTransformation:
    """Global-norm clipping, then Adam. With ``desired_kl > 0`` the learning rate lives in
    Adam's state (``optax.inject_hyperparams``): read it with ``learning_rate_of`` and set it
    with ``with_learning_rate``, which know this chain's layout."""
    adam = (optax.inject_hyperparams(optax.adam)(learning_rate=config.learning_rate, eps=1e-5)
            if config.desired_kl > 0.0 else optax.adam(config.learning_rate, eps=1e-5))
    return optax.chain(optax.clip_by_global_norm(config.max_grad_norm), adam)


def learning_rate_of(opt_state) -> jax.Array:
    """The learning rate in a ``make_optimizer`` state built with ``desired_kl > 0``."""
    return opt_state[1].hyperparams["learning_rate"]


def with_learning_rate(opt_state, lr: jax.Array):
    """``opt_state`` (``make_optimizer``'s, ``desired_kl > 0``) with its learning rate set to ``lr``."""
    clip_state, adam_state = opt_state
    return (clip_state, adam_state._replace(hyperparams={**adam_state.hyperparams, "learning_rate": lr}))


def adapt_learning_rate(lr: jax.Array, kl: jax.Array, desired_kl: float, factor: float = 1.5,
                        lr_min: float = 1e-5, lr_max: float = 1e-2) -> jax.Array:
    """rsl_rl's adaptive schedule (``schedule="adaptive"``), one minibatch: divide the learning
    rate by ``factor`` when the minibatch's KL exceeds twice ``desired_kl``, multiply it when
    the KL is below half of it (and positive), within ``[lr_min, lr_max]``."""
    lr = jnp.where(kl > 2.0 * desired_kl, jnp.maximum(lr_min, lr / factor), lr)
    return jnp.where((kl < 0.5 * desired_kl) & (kl > 0.0), jnp.minimum(lr_max, lr * factor), lr)


def expert_loss(networks: Networks, params: PolicyParams, expert: PolicyParams, obs: jax.Array,
                mask: jax.Array) -> tuple[jax.Array, jax.Array]:
    """DAgger: the mean over the rows of ``obs (n, obs_size)`` where ``mask (n,)`` holds of
    ``|tanh(mean(obs)) - tanh(mean_expert(obs))|^2`` (0 when no row does), and the share of
    rows that hold. The expert's actions are constants (no gradient)."""
    return _masked_imitation(networks, params, obs, networks.deterministic_action(expert, obs), mask)


def _masked_imitation(networks: Networks, params: PolicyParams, obs: jax.Array, target: jax.Array,
                      mask: jax.Array) -> tuple[jax.Array, jax.Array]:
    """``expert_loss`` with the expert's actions ``target (n, act_size)`` given."""
    d = networks.deterministic_action(params, obs) - jax.lax.stop_gradient(target)
    m = mask.astype(jnp.float32)
    return jnp.sum(m * jnp.sum(d * d, axis=-1)) / jnp.maximum(jnp.sum(m), 1.0), jnp.mean(m)


# ----------------------------------------------------------------------------- trainer
def _weights(params: PolicyParams) -> dict:
    """The trained part of the parameters (the observation statistics are not)."""
    return {"policy": params.policy, "value": params.value}


def _with_weights(params: PolicyParams, weights: dict) -> PolicyParams:
    return params.replace(policy=weights["policy"], value=weights["value"])


def data_mesh(devices=None) -> Mesh:
    """A 1-D mesh over all (global) devices; the env batch is split along it."""
    devices = jax.devices() if devices is None else devices
    return Mesh(list(devices), (DATA_AXIS,))


class Trainer:
    """Builds the compiled PPO program for one config and env (see module docstring)."""

    grad_block_rows: int = GRAD_BLOCK_ROWS  # a minibatch's gradient in row blocks of at most this (row_blocks)

    def __init__(self, config: PPOConfig, env: Env, mesh: Mesh | None = None,
                 expert: PolicyParams | None = None, expert_mask: Any = None):
        if env.observation_size != config.network.observation_size or env.action_size != config.network.action_size:
            config = dataclasses.replace(config, network=dataclasses.replace(
                config.network, observation_size=int(env.observation_size), action_size=int(env.action_size)))
        if mesh is not None and config.num_envs % mesh.size:
            raise ValueError(f"num_envs = {config.num_envs} must be divisible by the {mesh.size} devices")
        if mesh is not None and (config.steps_per_iteration // config.num_minibatches) % mesh.size:
            raise ValueError("the minibatch size must be divisible by the number of devices")
        if config.expert_coef > 0.0:
            if expert is None or expert_mask is None:
                raise ValueError("ppo.expert_coef > 0 needs an expert and its mask (Trainer(..., expert=params, "
                                 "expert_mask=fn))")
            want = jax.eval_shape(make_networks(config.network).init, jax.ShapeDtypeStruct((2,), jnp.uint32))
            if jax.tree_util.tree_structure(want) != jax.tree_util.tree_structure(expert) or any(
                    jnp.shape(a) != jnp.shape(b) for a, b in zip(jax.tree_util.tree_leaves(want),
                                                       jax.tree_util.tree_leaves(expert))):
                raise ValueError("the expert's networks do not match ppo.network (same sizes needed)")
        self.config = config
        self.env = env
        self.mesh = mesh
        self.expert = expert if config.expert_coef > 0.0 else None
        self.expert_mask = expert_mask
        self.networks = make_networks(config.network)
        self.optimizer = make_optimizer(config)
        self._reset = jax.vmap(env.reset)
        self._step = jax.vmap(env.step)
        self._run_jit: dict[int, Any] = {}

    # -- sharding helpers (no-ops without a mesh, e.g. under vmap over seeds)
    def _constrain(self, tree, batch_axis: int):
        if self.mesh is None:
            return tree

        def f(x):
            if x.ndim <= batch_axis:
                return x
            spec = P(*([None] * batch_axis + [DATA_AXIS]))
            return jax.lax.with_sharding_constraint(x, NamedSharding(self.mesh, spec))

        return jax.tree_util.tree_map(f, tree)

    def state_shardings(self, state_shape: TrainState):
        rep = NamedSharding(self.mesh, P())
        batch = NamedSharding(self.mesh, P(DATA_AXIS))
        return TrainState(
            params=jax.tree_util.tree_map(lambda _: rep, state_shape.params),
            opt_state=jax.tree_util.tree_map(lambda _: rep, state_shape.opt_state),
            env_state=jax.tree_util.tree_map(lambda x: batch if x.ndim else rep, state_shape.env_state),
            episodes=jax.tree_util.tree_map(lambda _: batch, state_shape.episodes),
            key=rep, iteration=rep)

    # -- pure pieces
    def init(self, key: jax.Array) -> TrainState:
        """Fresh networks, optimiser and environments from one key (pure)."""
        key_net, key_env, key_run = jax.random.split(key, 3)
        params = self.networks.init(key_net)
        env_state = self._constrain(self._reset(jax.random.split(key_env, self.config.num_envs)), 0)
        zeros = jnp.zeros((self.config.num_envs,), jnp.float32)
        episodes = EpisodeStats(ret=zeros, length=zeros,
                                metrics={k: zeros for k in env_state.metrics})
        return TrainState(params=params, opt_state=self.optimizer.init(_weights(params)), env_state=env_state,
                          episodes=self._constrain(episodes, 0), key=key_run,
                          iteration=jnp.zeros((), jnp.int32))

    def rollout(self, params: PolicyParams, env_state, episodes: EpisodeStats, key: jax.Array):
        """``unroll_length`` steps of the vmapped env. Returns (env_state, episodes, Transition,
        episode metrics summed over the episodes that ended, episode count)."""
        nets = self.networks

        def env_step(carry, key_step):
            env_state, episodes, finished = carry
            obs = env_state.obs
            dist_params = nets.dist_params(params, obs)
            raw_action = nets.dist.sample_no_postprocessing(dist_params, key_step)
            log_prob = nets.dist.log_prob(dist_params, raw_action)
            next_state = self._constrain(self._step(env_state, jnp.tanh(raw_action)), 0)
            done = next_state.done.astype(jnp.float32)
            info = next_state.info
            step_metrics = {k: next_state.metrics[k].astype(jnp.float32) for k in episodes.metrics}
            running = EpisodeStats(ret=episodes.ret + next_state.reward, length=episodes.length + 1.0,
                                   metrics={k: episodes.metrics[k] + v for k, v in step_metrics.items()})
            finished = jax.tree_util.tree_map(lambda f, x: f + jnp.sum(x * done), finished,
                                              (running.ret, running.length, running.metrics, done))
            episodes = jax.tree_util.tree_map(lambda x: x * (1.0 - done), running)
            transition = Transition(obs=obs, raw_action=raw_action, log_prob=log_prob,
                                    reward=next_state.reward.astype(jnp.float32), done=done,
                                    truncation=info["truncation"].astype(jnp.float32),
                                    final_obs=info["final_obs"])
            return (next_state, episodes, finished), transition

        zero = jnp.zeros((), jnp.float32)
        finished0 = (zero, zero, {k: zero for k in episodes.metrics}, zero)
        keys = jax.random.split(key, self.config.unroll_length)
        (env_state, episodes, finished), data = jax.lax.scan(env_step, (env_state, episodes, finished0), keys)
        return env_state, episodes, data, finished

    def update(self, params: PolicyParams, opt_state, data: Transition, key: jax.Array):
        """GAE, then ``num_epochs`` x ``num_minibatches`` optax steps. Returns (params,
        opt_state, mean loss metrics)."""
        cfg, nets = self.config, self.networks
        if self.mesh is None or self.mesh.size == 1:
            value, next_value = bootstrap_values(lambda o: nets.value(params, o), data.obs, data.final_obs,
                                                 data.done)
        else:  # the compaction would gather across devices: the direct form
            value, next_value = nets.value(params, data.obs), nets.value(params, data.final_obs)
        advantage, target = compute_gae(data.reward * cfg.reward_scaling, value, next_value, data.done,
                                        data.truncation, cfg.gamma, cfg.gae_lambda)
        batch = Batch(obs=data.obs, raw_action=data.raw_action, log_prob=data.log_prob,
                      advantage=advantage, target=target)
        n = cfg.steps_per_iteration
        batch = jax.tree_util.tree_map(lambda x: x.reshape((n,) + x.shape[2:]), batch)
        expert = self.expert
        # The expert's labels and the mask depend only on the rollout: once per iteration,
        # shuffled into the minibatches with the batch (None without an expert).
        labels = ((nets.deterministic_action(expert, batch.obs), self.expert_mask(batch.obs))
                  if expert is not None else None)

        def loss_fn(w, b):
            b, labels = b
            p = _with_weights(params, w)
            loss, metrics = ppo_loss(nets, p, b, cfg)
            dg, share = _masked_imitation(nets, p, b.obs, *labels)
            loss = loss + cfg.expert_coef * dg
            metrics.update({"loss/expert": dg, "loss/expert_share": share, "loss/total": loss})
            return loss, metrics

        mb_rows = n // cfg.num_minibatches
        blocks = row_blocks(mb_rows, self.grad_block_rows) if self.mesh is None or self.mesh.size == 1 else 1
        if expert is not None:  # static: no expert code in the default program
            grad_fn = jax.grad(loss_fn, has_aux=True)
        else:
            grad_fn = lambda w, b: ppo_loss_grad(nets, _with_weights(params, w), b[0], cfg, blocks)  # noqa: E731

        def minibatch_step(carry, minibatch):
            weights, opt_state = carry
            grads, metrics = grad_fn(weights, minibatch)
            metrics["loss/grad_norm"] = optax.tree.norm(grads)
            if cfg.desired_kl > 0.0:  # rsl_rl: adapt on this minibatch's KL before its step
                lr = adapt_learning_rate(learning_rate_of(opt_state), metrics["loss/approx_kl"], cfg.desired_kl)
                opt_state = with_learning_rate(opt_state, lr)
                metrics["loss/learning_rate"] = lr
            updates, opt_state = self.optimizer.update(grads, opt_state, weights)
            return (optax.apply_updates(weights, updates), opt_state), metrics

        def epoch_step(carry, key_epoch):
            perm = permutation(key_epoch, n)
            minibatches = shuffled_minibatches((batch, labels), perm, cfg.num_minibatches)
            minibatches = self._constrain(minibatches, 1)
            return jax.lax.scan(minibatch_step, carry, minibatches)

        (weights, opt_state), metrics = jax.lax.scan(epoch_step, (_weights(params), opt_state),
                                                     jax.random.split(key, cfg.num_epochs))
        return _with_weights(params, weights), opt_state, jax.tree_util.tree_map(jnp.mean, metrics)

    def iteration_step(self, state: TrainState, _=None) -> tuple[TrainState, dict[str, jax.Array]]:
        """One PPO iteration: rollout, GAE, update. Pure."""
        key, key_rollout, key_update = jax.random.split(state.key, 3)
        env_state, episodes, data, finished = self.rollout(state.params, state.env_state, state.episodes,
                                                           key_rollout)
        params, opt_state, metrics = self.update(state.params, state.opt_state, data, key_update)
        params = self.networks.update_obs_stats(params, data.obs.reshape((-1, data.obs.shape[-1])))
        ret_sum, len_sum, metric_sums, count = finished
        safe = jnp.maximum(count, 1.0)
        metrics.update({
            "episode/count": count,
            "episode/return": ret_sum / safe,
            "episode/length": len_sum / safe,
            **{f"episode/{k}": v / safe for k, v in metric_sums.items()},
            "rollout/reward": data.reward.mean(),
            "episode/truncated": data.truncation.sum() / safe,  # fraction ended by the time limit
        })
        new_state = TrainState(params=params, opt_state=opt_state, env_state=env_state, episodes=episodes,
                               key=key, iteration=state.iteration + 1)
        return new_state, metrics

    def run_pure(self, state: TrainState, num_iterations: int) -> tuple[TrainState, dict[str, jax.Array]]:
        """``num_iterations`` iterations in one ``lax.scan``; metrics stacked ``(num_iterations,)``."""
        return jax.lax.scan(self.iteration_step, state, None, length=num_iterations)

    # -- host-facing compiled calls
    def init_sharded(self, key: jax.Array) -> TrainState:
        """``init`` compiled with the env batch placed across the mesh."""
        if self.mesh is None:
            return jax.jit(self.init)(key)
        shardings = self.state_shardings(jax.eval_shape(self.init, key))
        return jax.jit(self.init, out_shardings=shardings)(key)

    def compiled_run(self, num_iterations: int):
        """The jitted ``run_pure`` for a fixed chunk length (cached). The input state is not
        donated, so it stays valid (and can be checkpointed) if the call is interrupted."""
        if num_iterations not in self._run_jit:
            fn = lambda s: self.run_pure(s, num_iterations)  # noqa: E731
            if self.mesh is None:
                self._run_jit[num_iterations] = jax.jit(fn)
            else:
                key = jax.ShapeDtypeStruct((2,), jnp.uint32)
                shardings = self.state_shardings(jax.eval_shape(self.init, key))
                self._run_jit[num_iterations] = jax.jit(fn, in_shardings=(shardings,),
                                                        out_shardings=(shardings, None))
        return self._run_jit[num_iterations]

    def run(self, state: TrainState, num_iterations: int) -> tuple[TrainState, dict[str, jax.Array]]:
        return self.compiled_run(num_iterations)(state)


def make_train(config: PPOConfig, env: Env):
    """Return a pure ``train(key) -> (TrainState, metrics)`` running ``config.num_iterations``
    iterations; ``metrics[k]`` has shape ``(num_iterations,)``. Vmappable over keys."""
    trainer = Trainer(config, env, mesh=None)

    def train(key: jax.Array):
        return trainer.run_pure(trainer.init(key), config.num_iterations)

    return train
