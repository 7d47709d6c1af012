"""The random waypoint sampler (SPEC §7): its configuration and its jit-side draws.

Owns how random waypoints are drawn: the training queue that ``env.py`` extends after every
traversal and at every reset, and the evaluation protocol's random tracks
(``tracks.random_track``). It must not know about rewards, policies or the dynamics.

The next waypoint is the previous one plus a horizontal offset ``U([-offset_xy,
offset_xy]^2)`` m, at an absolute height ``U(height)``; an offset that would leave the waypoint
region ``|x|, |y| <= region_xy`` is mirrored (then clipped), so the random walk stays away
from the walls. ``x_T`` is horizontal and points along the direction of travel (previous ->
new waypoint) turned by ``U(-heading_noise_deg, heading_noise_deg)``; the waypoint is
inverted with probability ``p_inverted``. The first waypoint of a queue lies anywhere in
the region, at a uniform heading.

Waypoint frame (docs/CONTRACTS.md): ``rot[:, 2]`` (``z_T``) is the required thrust axis
(``+z_W`` upright, ``-z_W`` inverted), ``rot[:, 0]`` (``x_T``) the direction of passage.
Upright with yaw psi: ``rot_z(psi)``; inverted: ``rot_z(psi) @ rot_x(pi)``.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from aster_jax import so3
from aster_jax.config import SamplerConfig  # noqa: F401 (sampler.SamplerConfig)


# SamplerConfig lives in the jax-free config tree (config.py); ``sampler.SamplerConfig`` is it.


def waypoint_rot(yaw: jax.Array, inverted: jax.Array) -> jax.Array:
    """``R_T^W`` (3, 3) of a waypoint with heading ``yaw`` (rad), upright or inverted."""
    upright = so3.rot_z(yaw)
    flipped = upright @ so3.rot_x(jnp.asarray(math.pi, jnp.float32))
    return jnp.where(inverted, flipped, upright)


def is_inverted(rot: jax.Array) -> jax.Array:
    """True where the waypoint's thrust axis points downward (``z_T . z_W < 0``)."""
    return rot[..., 2, 2] < 0.0


def _height(cfg: SamplerConfig, u: jax.Array) -> jax.Array:
    lo, hi = cfg.height
    return lo + (hi - lo) * u


def sample_next_waypoint(key: jax.Array, prev_pos: jax.Array, cfg: SamplerConfig) -> tuple[jax.Array, jax.Array]:
    """The waypoint after ``prev_pos`` (3,): ``(pos (3,), rot (3, 3))``; one
    ``uniform(key, (5,))`` draw, jit- and vmap-safe."""
    u = jax.random.uniform(key, (5,))
    d = cfg.offset_xy * (2.0 * u[:2] - 1.0)
    lim = cfg.region_xy
    cand = prev_pos[:2] + d
    mirrored = prev_pos[:2] - d
    xy = jnp.clip(jnp.where(jnp.abs(cand) > lim, mirrored, cand), -lim, lim)
    inverted = u[4] < cfg.p_inverted
    pos = jnp.concatenate([xy, _height(cfg, u[2])[None]])
    step = xy - prev_pos[:2]
    yaw = jnp.arctan2(step[1], step[0]) + math.radians(cfg.heading_noise_deg) * (2.0 * u[3] - 1.0)
    return pos, waypoint_rot(yaw, inverted)


def sample_first_waypoint(key: jax.Array, cfg: SamplerConfig) -> tuple[jax.Array, jax.Array]:
    """A waypoint anywhere in the waypoint region, at a uniform heading (a queue's start)."""
    u = jax.random.uniform(key, (5,))
    xy = cfg.region_xy * (2.0 * u[:2] - 1.0)
    inverted = u[4] < cfg.p_inverted
    yaw = math.pi * (2.0 * u[3] - 1.0)
    return jnp.concatenate([xy, _height(cfg, u[2])[None]]), waypoint_rot(yaw, inverted)


def sample_waypoints(key: jax.Array, n_waypoints: int, cfg: SamplerConfig) -> tuple[jax.Array, jax.Array]:
    """``(pos (n, 3), rot (n, 3, 3))``: the first waypoint, then a scan of
    ``sample_next_waypoint``; jit/vmap-able (the evaluation draws hundreds at once)."""
    k_first, k_rest = jax.random.split(key)
    p0, r0 = sample_first_waypoint(k_first, cfg)

    def body(prev, k):
        p, r = sample_next_waypoint(k, prev, cfg)
        return p, (p, r)

    _, (ps, rs) = jax.lax.scan(body, p0, jax.random.split(k_rest, max(n_waypoints - 1, 1)))
    pos = jnp.concatenate([p0[None], ps], axis=0)[:n_waypoints]
    rot = jnp.concatenate([r0[None], rs], axis=0)[:n_waypoints]
    return pos, rot
