"""Sparse conditional evaluation under ``vmap``: run an expensive function only for the
batch elements that need it.

``sparse_cond(fn, chunk_fraction)`` returns ``g(pred, operand, default)``, which equals
``fn(operand) if pred else default`` for ONE element (a ``lax.cond``). Under ``vmap`` a
``jnp.where`` would evaluate ``fn`` for every element; this rule compacts the indices of the
selected elements and serves them in chunks, so the work is proportional to how many need
``fn``. Used by ``env`` (auto-reset, waypoint resampling) and ``hdss`` (the second round of
candidates for the seeds whose first draws were all infeasible). Rules nest: a ``sparse_cond``
inside ``fn`` of another one is again sparse over the outer chunk.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from jax.custom_batching import custom_vmap


def _with_rule(fn, batched_impl):
    """A ``custom_vmap`` function ``g(pred, operand, default)``: ``lax.cond`` for one element;
    under vmap ``batched_impl(axis_size, pred, operand, default)`` on the full batch (unbatched
    arguments broadcast first)."""

    @custom_vmap
    def g(pred, operand, default):
        return jax.lax.cond(pred, lambda: fn(operand), lambda: default)

    @g.def_vmap
    def rule(axis_size, in_batched, pred, operand, default):
        pred_b, op_b, def_b = in_batched

        def bcast(x, b):
            return x if b else jnp.broadcast_to(x, (axis_size,) + jnp.shape(x))

        pred = bcast(pred, pred_b)
        operand = jax.tree_util.tree_map(bcast, operand, op_b)
        default = jax.tree_util.tree_map(bcast, default, def_b)
        out = batched_impl(axis_size, pred, operand, default)
        return out, jax.tree_util.tree_map(lambda _: True, out)

    return g


def _serve(fn, operand, out, idx):
    """``out`` with ``fn`` applied (vmapped) to the elements ``idx`` (out-of-range: padding)."""
    sub = jax.tree_util.tree_map(lambda x: jnp.take(x, idx, axis=0, mode="clip"), operand)
    new = jax.vmap(fn)(sub)
    return jax.tree_util.tree_map(lambda d, v: d.at[idx].set(v.astype(d.dtype), mode="drop"), out, new)


def sparse_cond(fn, chunk_fraction: float):
    """``g(pred, operand, default) == (fn(operand) if pred else default)`` for one env.

    Unbatched it is a ``lax.cond``. Under ``vmap`` (custom rule) the indices of the
    environments with ``pred`` are compacted (``jnp.nonzero``) and ``fn`` runs on chunks of
    ``ceil(chunk_fraction * batch)`` of them in a ``lax.while_loop`` until all are served, so
    the work is proportional to the number of environments that need ``fn`` (nothing runs
    when none does) and ``fn`` appears once in the compiled program. Everything that differs
    per element must come in ``operand`` (``fn`` may close over constants only).
    """

    def batched(axis_size, pred, operand, default):
        chunk = min(axis_size, max(1, int(math.ceil(chunk_fraction * axis_size))))
        n = jnp.sum(pred.astype(jnp.int32))
        # Indices of the selected envs first, padded with an out-of-range index.
        idx_all = jnp.nonzero(pred, size=axis_size + chunk, fill_value=axis_size)[0]

        def body(carry):
            c, out = carry
            idx = jax.lax.dynamic_slice(idx_all, (c * chunk,), (chunk,))
            return c + 1, _serve(fn, operand, out, idx)

        def serve():
            return jax.lax.while_loop(lambda carry: carry[0] * chunk < n, body, (jnp.zeros((), jnp.int32), default))[1]

        # The cond skips the loop entirely when no env needs fn: on XLA:CPU merely entering a
        # while loop with a large body costs ~0.5 ms, a skipped cond branch almost nothing.
        return jax.lax.cond(n > 0, serve, lambda: default)

    return _with_rule(fn, batched)


def sparse_cond_bounded(fn, max_fraction: float):
    """Like ``sparse_cond`` but with a fixed budget and no loop: under ``vmap`` ``fn`` runs
    once, on ``ceil(max_fraction * batch)`` slots filled with the first elements that have
    ``pred``; selected elements beyond the budget get ``default``. Unbatched it is a
    ``lax.cond`` (no budget). For rare events inside an already sparse computation, where a
    nested ``while_loop`` would cost more than the work itself on XLA:CPU."""

    def batched(axis_size, pred, operand, default):
        k = min(axis_size, max(1, int(math.ceil(max_fraction * axis_size))))
        idx = jnp.nonzero(pred, size=k, fill_value=axis_size)[0]
        return jax.lax.cond(jnp.any(pred), lambda: _serve(fn, operand, default, idx), lambda: default)

    return _with_rule(fn, batched)
