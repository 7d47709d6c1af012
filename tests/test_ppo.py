"""PPO checks (aster_jax.ppo): GAE against a plain loop, the loss against a hand calculation,
learning on the point-mass task (tests/point_mass.py), purity under vmap, determinism,
1-vs-2-device equality, the DAgger expert term and the adaptive learning rate."""

import dataclasses
import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from aster_jax import ppo
from aster_jax.networks import NetworkConfig, make_networks
from point_mass import PointMassEnv, ppo_config


def gae_python_loop(reward, value, next_value, done, truncation, gamma, lam):
    """CleanRL-style reference, one environment and one step at a time."""
    T, B = reward.shape
    adv = np.zeros((T, B))
    for b in range(B):
        last = 0.0
        for t in reversed(range(T)):
            terminated = done[t, b] and not truncation[t, b]
            bootstrap = 0.0 if terminated else next_value[t, b]
            delta = reward[t, b] + gamma * bootstrap - value[t, b]
            last = delta + gamma * lam * (0.0 if done[t, b] else last)
            adv[t, b] = last
    return adv, adv + value


def test_gae_equals_python_loop_with_truncation_and_termination():
    rng = np.random.default_rng(0)
    T, B = 9, 4
    reward, value, next_value = (rng.normal(size=(T, B)) for _ in range(3))
    done = np.zeros((T, B))
    trunc = np.zeros((T, B))
    done[2, 0] = 1.0  # terminated
    done[5, 0] = trunc[5, 0] = 1.0  # truncated
    done[3, 1] = trunc[3, 1] = 1.0
    done[8, 2] = 1.0  # terminated at the last step
    done[8, 3] = trunc[8, 3] = 1.0  # truncated at the last step
    adv, target = ppo.compute_gae(*(jnp.asarray(x, jnp.float32) for x in (reward, value, next_value, done, trunc)),
                                  gamma=0.97, gae_lambda=0.9)
    adv_ref, target_ref = gae_python_loop(reward, value, next_value, done, trunc, 0.97, 0.9)
    np.testing.assert_allclose(adv, adv_ref, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(target, target_ref, rtol=1e-5, atol=1e-5)
    # by hand: a terminated last step has advantage r - V; a truncated one r + gamma V(final) - V
    assert adv[8, 2] == pytest.approx(reward[8, 2] - value[8, 2], abs=1e-5)
    assert adv[8, 3] == pytest.approx(reward[8, 3] + 0.97 * next_value[8, 3] - value[8, 3], abs=1e-5)


def _rollout_with_ends(T, B, obs_size, ends, seed=0):
    """obs (T, B, n), final_obs and done as the env contract gives them: final_obs_t ==
    obs_{t+1} except at the (t, b) in ``ends``, where an episode ended (another observation)."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(T + 1, B, obs_size)).astype(np.float32)
    final = obs[1:].copy()
    done = np.zeros((T, B), np.float32)
    for t, b in ends:
        done[t, b] = 1.0
        final[t, b] = rng.normal(size=obs_size)
    return jnp.asarray(obs[:-1]), jnp.asarray(final), jnp.asarray(done)


@pytest.mark.parametrize("n_ends", [0, 3, 40])  # none, compacted (cap = ceil(7 * 6 / 16) = 3), too many: direct
def test_bootstrap_values_equal_the_value_of_every_final_observation(n_ends):
    T, B, n = 8, 6, 5
    cells = [(t, b) for t in range(T) for b in range(B)]
    ends = [cells[i] for i in np.random.default_rng(1).permutation(len(cells))[:n_ends]]
    obs, final, done = _rollout_with_ends(T, B, n, ends)
    w = jnp.arange(1.0, n + 1.0)
    value_fn = lambda o: jnp.tanh(o) @ w  # noqa: E731 (row by row)
    value, next_value = jax.jit(lambda o, f, d: ppo.bootstrap_values(value_fn, o, f, d))(obs, final, done)
    np.testing.assert_allclose(value, np.tanh(np.asarray(obs)) @ np.arange(1.0, n + 1.0), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(next_value, np.tanh(np.asarray(final)) @ np.arange(1.0, n + 1.0), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("n", [1, 2, 3, 1000, 16384, 70001])  # 70,001: three radix passes
def test_permutation_is_jax_random_permutation(n):
    for seed in range(3):
        key = jax.random.PRNGKey(seed)
        np.testing.assert_array_equal(jax.jit(ppo.permutation, static_argnums=1)(key, n),
                                      jax.random.permutation(key, n))


def test_stable_argsort_u32_equals_numpy_stable_argsort_with_ties():
    rng = np.random.default_rng(2)
    for keys in (rng.integers(0, 50, 5000), rng.integers(0, 2 ** 32, 5000), np.full(7, 2 ** 32 - 1),
                 rng.integers(0, 3, 70001) << 30):
        keys = keys.astype(np.uint32)
        np.testing.assert_array_equal(ppo.stable_argsort_u32(jnp.asarray(keys)), np.argsort(keys, kind="stable"))


def test_shuffled_minibatches_equal_a_gather_per_leaf():
    rng = np.random.default_rng(3)
    n, m = 48, 4
    tree = ({"obs": rng.normal(size=(n, 3, 2)).astype(np.float32), "lp": rng.normal(size=n).astype(np.float32),
             "mask": rng.random(n) < 0.5, "step": np.arange(n, dtype=np.int32)}, None)
    perm = rng.permutation(n)
    got = ppo.shuffled_minibatches(jax.tree_util.tree_map(jnp.asarray, tree), jnp.asarray(perm), m)
    want = jax.tree_util.tree_map(lambda x: x[perm].reshape((m, n // m) + x.shape[1:]), tree)
    assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(want)
    for g, w in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
        assert g.dtype == w.dtype
        np.testing.assert_array_equal(g, w)


def test_ppo_loss_equals_hand_computation():
    cfg = ppo.PPOConfig(num_envs=4, unroll_length=1, num_minibatches=1, clip_eps=0.2, value_coef=0.5,
                        entropy_coef=0.01, normalize_advantage=False,
                        network=NetworkConfig(observation_size=3, action_size=2, hidden_sizes=(8,)))
    nets = make_networks(cfg.network)
    params = nets.init(jax.random.PRNGKey(1))
    obs = jnp.asarray(np.random.default_rng(1).normal(size=(4, 3)), jnp.float32)
    u = jnp.asarray([[0.3, -0.2], [1.0, 0.1], [-0.5, 0.4], [0.0, 0.0]], jnp.float32)

    # independent log-density of tanh(u): Gaussian in u minus log|d tanh/du| = log(1 - tanh^2)
    dist_params = np.asarray(nets.dist_params(params, obs), np.float64)
    mean, pre_scale = dist_params[:, :2], dist_params[:, 2:]
    sigma = np.log1p(np.exp(pre_scale)) + 0.001
    un = np.asarray(u, np.float64)
    logp = np.sum(-0.5 * ((un - mean) / sigma) ** 2 - np.log(sigma) - 0.5 * np.log(2 * np.pi)
                  - np.log(1 - np.tanh(un) ** 2), axis=1)
    ratio = np.array([0.5, 1.0, 1.5, 0.7])
    adv = np.array([1.0, -1.0, 2.0, -2.0])
    value = np.asarray(nets.value(params, obs), np.float64)
    batch = ppo.Batch(obs=obs, raw_action=u, log_prob=jnp.asarray(logp - np.log(ratio), jnp.float32),
                      advantage=jnp.asarray(adv, jnp.float32),
                      target=jnp.asarray(value + np.array([1.0, 2.0, 0.0, -1.0]), jnp.float32))
    loss, m = ppo.ppo_loss(nets, params, batch, cfg)

    # surrogate min(r A, clip(r, 0.8, 1.2) A): 0.5, -1.0, 2.4 (clipped), -1.6 (clipped)
    policy_loss = -(0.5 - 1.0 + 2.4 - 1.6) / 4
    value_loss = 0.5 * (1 + 4 + 0 + 1) / 4
    entropy = np.mean(np.sum(0.5 + 0.5 * np.log(2 * np.pi) + np.log(sigma), axis=1))
    assert float(m["loss/policy"]) == pytest.approx(policy_loss, abs=1e-5)
    assert float(m["loss/value"]) == pytest.approx(value_loss, abs=1e-5)
    assert float(m["loss/entropy"]) == pytest.approx(entropy, abs=1e-5)
    assert float(loss) == pytest.approx(policy_loss + 0.5 * value_loss - 0.01 * entropy, abs=1e-5)
    assert float(m["loss/clip_fraction"]) == pytest.approx(0.75)  # 0.5, 1.5, 0.7 lie outside [0.8, 1.2]


def test_row_blocks_cut_large_minibatches_into_equal_blocks_of_at_most_the_block_rows():
    assert ppo.row_blocks(2048) == 1 and ppo.row_blocks(4096) == 1  # the default preset: unblocked
    assert ppo.row_blocks(32768) == 8 and ppo.row_blocks(8192) == 2  # the recipe's: 8 x 4096
    assert ppo.row_blocks(12288) == 3 and ppo.row_blocks(6000, 4096) == 2  # 3 x 4096, 2 x 3000
    assert ppo.row_blocks(4099, 4096) == 1  # 4099 = 4099 x 1: blocks would be tiny, so none


@pytest.mark.parametrize("normalize", [True, False])
def test_blocked_minibatch_gradient_equals_the_gradient_of_ppo_loss(normalize):
    cfg = ppo.PPOConfig(num_envs=4, unroll_length=1, num_minibatches=1, value_coef=0.5, entropy_coef=0.01,
                        normalize_advantage=normalize,
                        network=NetworkConfig(observation_size=3, action_size=2, hidden_sizes=(8,)))
    nets = make_networks(cfg.network)
    params = nets.init(jax.random.PRNGKey(2))
    rng = np.random.default_rng(4)
    n = 96
    f = lambda *shape: jnp.asarray(rng.normal(size=shape), jnp.float32)  # noqa: E731
    batch = ppo.Batch(obs=f(n, 3), raw_action=f(n, 2), log_prob=f(n) - 2.0, advantage=3.0 * f(n) + 1.0, target=f(n))
    want_g, want_m = jax.grad(lambda w: ppo.ppo_loss(nets, ppo._with_weights(params, w), batch, cfg),
                              has_aux=True)(ppo._weights(params))
    one_g, one_m = ppo.ppo_loss_grad(nets, params, batch, cfg, blocks=1)
    got_g, got_m = jax.jit(lambda p, b: ppo.ppo_loss_grad(nets, p, b, cfg, blocks=4))(params, batch)
    for a, b, c in zip(jax.tree_util.tree_leaves(got_g), jax.tree_util.tree_leaves(want_g),
                       jax.tree_util.tree_leaves(one_g)):
        np.testing.assert_array_equal(c, b)  # one block is ppo_loss's gradient itself
        np.testing.assert_allclose(a, b, rtol=2e-5, atol=1e-7)  # four: another summation order
    assert set(got_m) == set(want_m)
    for k in want_m:
        assert float(got_m[k]) == pytest.approx(float(want_m[k]), rel=1e-5, abs=1e-7), k
        assert float(one_m[k]) == float(want_m[k]), k


def _point_mass(**ppo_overrides):
    """The point-mass test task (tests/point_mass.py) and its PPO settings with ``ppo_overrides``."""
    return dataclasses.replace(ppo_config(), **ppo_overrides), PointMassEnv()


def test_training_improves_point_mass_return_by_a_clear_margin():
    cfg, env = _point_mass(learning_rate=1e-3, total_env_steps=64 * 16 * 50)
    _, metrics = jax.jit(ppo.make_train(cfg, env))(jax.random.PRNGKey(0))
    ret, count = np.asarray(metrics["episode/return"]), np.asarray(metrics["episode/count"])
    first = np.sum(ret[:8] * count[:8]) / count[:8].sum()
    last = np.sum(ret[-8:] * count[-8:]) / count[-8:].sum()
    # a still point mass scores about 50 exp(-|d|/0.3) ~ 3; reaching the goal quickly ~ 35+
    assert first < 10.0
    assert last > 25.0 and last > first + 20.0


def test_make_train_is_pure_vmappable_and_deterministic():
    cfg, env = _point_mass(total_env_steps=64 * 16 * 3)
    train = ppo.make_train(cfg, env)
    keys = jax.random.split(jax.random.PRNGKey(3), 2)
    _, m_vmap = jax.jit(jax.vmap(train))(keys)
    train_jit = jax.jit(train)
    _, m0 = train_jit(keys[0])
    _, m0_again = train_jit(keys[0])
    for k in m0:
        np.testing.assert_array_equal(m0[k], m0_again[k])  # same seed, same metrics
        np.testing.assert_allclose(m_vmap[k][0], m0[k], rtol=1e-4, atol=1e-5)
    assert not np.allclose(m_vmap["loss/value"][0], m_vmap["loss/value"][1])  # seeds differ


_TWO_DEVICE_SCRIPT = textwrap.dedent("""
    import dataclasses, json, sys, jax, numpy as np
    sys.path.insert(0, TESTS_DIR)
    from aster_jax import ppo, train as train_lib
    from point_mass import PointMassEnv, ppo_config
    train_lib.enable_compilation_cache()  # $ASTER_JAX_CACHE: the cache conftest uses
    assert jax.device_count() == 2, jax.devices()
    pcfg = dataclasses.replace(ppo_config(), num_envs=32)
    env = PointMassEnv()
    out = {}
    for n in (1, 2):
        tr = ppo.Trainer(pcfg, env, mesh=ppo.data_mesh(jax.devices()[:n]))
        state = tr.init_sharded(jax.random.PRNGKey(7))
        out[f"shards{n}"] = len(state.env_state.obs.sharding.device_set)
        state, m = tr.run(state, 3)
        state, m2 = tr.run(state, 3)
        out[n] = {"metrics": {k: np.asarray(v).tolist() for k, v in m2.items()},
                  "params": [np.asarray(x).ravel()[:50].tolist() for x in jax.tree_util.tree_leaves(state.params)],
                  "obs": np.asarray(state.env_state.obs).ravel()[:64].tolist()}
    print("RESULT" + json.dumps(out))
""")


def test_two_devices_give_the_same_result_as_one():
    cache = os.environ.get("ASTER_JAX_CACHE", os.path.join(os.path.dirname(__file__), "..", ".jax_cache"))
    env = dict(os.environ, XLA_FLAGS=(os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2").strip(),
               JAX_PLATFORMS="cpu",
               ASTER_JAX_CACHE=os.path.abspath(cache))
    script = _TWO_DEVICE_SCRIPT.replace("TESTS_DIR", repr(os.path.dirname(os.path.abspath(__file__))))
    proc = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = json.loads(proc.stdout.split("RESULT", 1)[1])
    assert out["shards1"] == 1 and out["shards2"] == 2  # the env batch really is split
    one, two = out["1"], out["2"]
    for k in one["metrics"]:
        np.testing.assert_allclose(two["metrics"][k], one["metrics"][k], rtol=2e-3, atol=2e-4, err_msg=k)
    for a, b in zip(one["params"], two["params"]):
        np.testing.assert_allclose(b, a, rtol=1e-3, atol=1e-4)
    np.testing.assert_allclose(two["obs"], one["obs"], rtol=1e-3, atol=1e-4)


def test_expert_loss_equals_hand_computation():
    nets = make_networks(NetworkConfig(observation_size=5, action_size=2, hidden_sizes=(8,)))
    student, expert = nets.init(jax.random.PRNGKey(0)), nets.init(jax.random.PRNGKey(3))
    obs = 3.0 * jax.random.normal(jax.random.PRNGKey(1), (7, 5))
    mask = np.array([True, False, True, True, False, False, True])
    a_s = np.tanh(np.asarray(nets.dist_params(student, obs))[:, :2])
    a_e = np.tanh(np.asarray(nets.dist_params(expert, obs))[:, :2])
    want = np.sum(((a_s - a_e) ** 2).sum(axis=1)[mask]) / mask.sum()
    got, share = ppo.expert_loss(nets, student, expert, obs, jnp.asarray(mask))
    assert float(got) == pytest.approx(want, rel=1e-5) and float(share) == pytest.approx(4 / 7)
    none, share0 = ppo.expert_loss(nets, student, expert, obs, jnp.zeros(7, bool))
    assert float(none) == 0.0 and float(share0) == 0.0


def _constant_expert(nets, target):
    """Policy parameters whose deterministic action is ``target`` everywhere (zero kernel,
    output bias atanh(target))."""
    params = nets.init(jax.random.PRNGKey(11))
    out = params.policy["params"]["out"]
    n = target.shape[0]
    out = {"kernel": jnp.zeros_like(out["kernel"]), "bias": out["bias"].at[:n].set(jnp.arctanh(target))}
    return params.replace(policy={"params": {**params.policy["params"], "out": out}})


def test_expert_term_pulls_the_masked_states_to_the_expert():
    """DAgger on the student's own rollout states: where the mask holds (goal to the right,
    ``obs[0] > 0``) the deterministic action goes to the expert's constant action; elsewhere
    PPO alone decides and it does not go there."""
    iterations = 12
    cfg, env = _point_mass(expert_coef=5.0, total_env_steps=64 * 16 * iterations)
    cfg = dataclasses.replace(cfg, network=dataclasses.replace(cfg.network, observation_size=env.observation_size,
                                                               action_size=env.action_size))
    nets = make_networks(cfg.network)
    target = jnp.array([0.6, -0.7])
    expert = _constant_expert(nets, target)
    assert float(jnp.max(jnp.abs(nets.deterministic_action(expert, jnp.ones((3, 4))) - target))) < 1e-6
    mask = lambda obs: obs[..., 0] > 0.0  # noqa: E731
    trainer = ppo.Trainer(cfg, env, expert=expert, expert_mask=mask)
    state, metrics = jax.jit(lambda k: trainer.run_pure(trainer.init(k), iterations))(jax.random.PRNGKey(5))
    obs = jax.random.uniform(jax.random.PRNGKey(9), (512, env.observation_size), minval=-1.0, maxval=1.0)
    err = jnp.linalg.norm(trainer.networks.deterministic_action(state.params, obs) - target, axis=1)
    m = np.asarray(mask(obs))
    assert float(jnp.mean(err[m])) < 0.15 < 0.5 < float(jnp.mean(err[~m]))
    dg = metrics["loss/expert"]
    assert float(dg[-1]) < float(dg[0]) / 4
    share = np.asarray(metrics["loss/expert_share"])  # goal - x > 0: about half at the start
    assert 0.3 < share[0] < 0.7 and np.all((share > 0.0) & (share < 1.0))


def test_expert_config_errors():
    cfg, env = _point_mass(expert_coef=1.0)
    cfg = dataclasses.replace(cfg, network=dataclasses.replace(cfg.network, observation_size=env.observation_size,
                                                               action_size=env.action_size))
    with pytest.raises(ValueError, match="needs an expert"):
        ppo.Trainer(cfg, env)
    other = make_networks(NetworkConfig(observation_size=4, action_size=2, hidden_sizes=(8,))).init(
        jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="do not match"):
        ppo.Trainer(cfg, env, expert=other, expert_mask=lambda o: o[..., 0] > 0)
    with pytest.raises(ValueError, match="expert_coef"):
        _point_mass(expert_coef=-1.0)


def test_adapt_learning_rate_follows_the_rsl_rl_rule():
    """rsl_rl's adaptive schedule by hand: KL above 2 x desired divides by 1.5, below half of
    it (and positive) multiplies by 1.5, in between (or KL <= 0) keeps, within [1e-5, 1e-2]."""
    lr = lambda v, kl: float(ppo.adapt_learning_rate(jnp.float32(v), jnp.float32(kl), 0.01))  # noqa: E731
    assert lr(3e-4, 0.03) == pytest.approx(2e-4)
    assert lr(3e-4, 0.004) == pytest.approx(4.5e-4)
    assert lr(3e-4, 0.01) == pytest.approx(3e-4) and lr(3e-4, 0.019) == pytest.approx(3e-4)
    assert lr(3e-4, 0.0) == pytest.approx(3e-4) and lr(3e-4, -1e-4) == pytest.approx(3e-4)
    assert lr(1.2e-5, 0.5) == pytest.approx(1e-5) and lr(8e-3, 1e-4) == pytest.approx(1e-2)


def _adaptive_update(desired_kl, lr0, epochs, minibatches):
    cfg, env = _point_mass(desired_kl=desired_kl, learning_rate=lr0, num_epochs=epochs,
                           num_minibatches=minibatches)
    trainer = ppo.Trainer(cfg, env)
    state = trainer.init(jax.random.PRNGKey(3))
    _, _, data, _ = jax.jit(trainer.rollout)(state.params, state.env_state, state.episodes, jax.random.PRNGKey(4))
    _, opt_state, metrics = jax.jit(trainer.update)(state.params, state.opt_state, data, jax.random.PRNGKey(5))
    return float(ppo.learning_rate_of(opt_state)), metrics


def test_update_adapts_the_learning_rate_once_per_minibatch():
    """With ``desired_kl`` the optimiser state carries the learning rate and each minibatch
    step applies the rule once. A huge target always raises it: x1.5 per minibatch (the first
    minibatch's KL is zero up to rounding, since the policy has not moved yet); a tiny one
    lowers it to the floor; the rate the steps used is reported."""
    lr, metrics = _adaptive_update(1e6, 1e-4, epochs=1, minibatches=4)
    assert min(abs(lr / (1e-4 * 1.5 ** k) - 1.0) for k in (3, 4)) < 1e-5, lr
    assert float(metrics["loss/learning_rate"]) > 1e-4
    assert _adaptive_update(1e6, 1e-3, epochs=2, minibatches=8)[0] == pytest.approx(1e-2)
    assert _adaptive_update(1e-12, 1e-4, epochs=2, minibatches=8)[0] == pytest.approx(1e-5)
    cfg, env = _point_mass()
    assert not hasattr(ppo.Trainer(cfg, env).init(jax.random.PRNGKey(0)).opt_state[1], "hyperparams")
    with pytest.raises(ValueError, match="desired_kl"):
        _point_mass(desired_kl=-0.01)
