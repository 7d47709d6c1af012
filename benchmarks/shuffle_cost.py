"""What the minibatch shuffle of one PPO update costs at the default preset's batch (16,384
samples, 2 epochs, 8 minibatches): jax.random.permutation alone, the gathers per leaf (as
``ppo.Trainer.update``), one gather of the leaves packed into one matrix, and a one-round
argsort of random bits (a different permutation: other numbers than jax's), and what
``ppo.Trainer.update`` does now: ``ppo.permutation`` (jax's permutation, element for element,
by single-operand radix passes) and ``ppo.shuffled_minibatches`` (the packed gather).

    .venv/bin/python benchmarks/shuffle_cost.py
"""
import time, jax, jax.numpy as jnp
from aster_jax import ppo
n, E, M = 16384, 2, 8
key = jax.random.PRNGKey(0)
ks = jax.random.split(key, 6)
batch = dict(obs=jax.random.normal(ks[0], (n, 37)), raw=jax.random.normal(ks[1], (n, 4)),
             lp=jax.random.normal(ks[2], (n,)), adv=jax.random.normal(ks[3], (n,)), tgt=jax.random.normal(ks[4], (n,)))
def perm_only(key):
    return jax.lax.scan(lambda a, k: (a + jax.random.permutation(k, n)[0], None), 0, jax.random.split(key, E))[0]
def gathers(batch, key):
    def body(a, k):
        perm = jax.random.permutation(k, n)
        mb = jax.tree_util.tree_map(lambda x: x[perm].reshape((M, n // M) + x.shape[1:]), batch)
        return a + sum(jnp.sum(x[:, 0]) for x in jax.tree_util.tree_leaves(mb)), None
    return jax.lax.scan(body, 0.0, jax.random.split(key, E))[0]
def packed(batch, key):
    leaves, tree = jax.tree_util.tree_flatten(batch)
    flat = jnp.concatenate([x.reshape(n, -1) for x in leaves], axis=1)
    def body(a, k):
        perm = jax.random.permutation(k, n)
        p = flat[perm].reshape(M, n // M, -1)
        return a + jnp.sum(p[:, 0]), None
    return jax.lax.scan(body, 0.0, jax.random.split(key, E))[0]
def argsort_perm(batch, key):  # a permutation by one argsort of uniform bits (not jax's, other numbers)
    leaves, tree = jax.tree_util.tree_flatten(batch)
    flat = jnp.concatenate([x.reshape(n, -1) for x in leaves], axis=1)
    def body(a, k):
        perm = jnp.argsort(jax.random.bits(k, (n,)))
        p = jnp.take(flat, perm, axis=0).reshape(M, n // M, -1)
        return a + jnp.sum(p[:, 0]), None
    return jax.lax.scan(body, 0.0, jax.random.split(key, E))[0]
def radix_packed(batch, key):  # ppo.Trainer.update's shuffle (the same permutation as jax's)
    def body(a, k):
        mb = ppo.shuffled_minibatches(batch, ppo.permutation(k, n), M)
        return a + sum(jnp.sum(x[:, 0]) for x in jax.tree_util.tree_leaves(mb)), None
    return jax.lax.scan(body, 0.0, jax.random.split(key, E))[0]
for name, f, args in (("permutation only", perm_only, (key,)), ("gathers per leaf", gathers, (batch, key)),
                      ("one packed gather", packed, (batch, key)), ("argsort + packed", argsort_perm, (batch, key)),
                      ("radix perm + packed", radix_packed, (batch, key))):
    c = jax.jit(f).lower(*args).compile(); jax.block_until_ready(c(*args))
    best = min((lambda t: (jax.block_until_ready(c(*args)), time.perf_counter() - t)[1])(time.perf_counter()) for _ in range(5))
    print(f"{name:<20} {1e3*best:7.2f} ms for {E} epochs")
