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

import dataclasses
import math

import jax
import jax.numpy as jnp

from aster_jax import so3
from aster_jax.validate import check, finite_number, vector


@dataclasses.dataclass(frozen=True)
class SamplerConfig:
    """Ranges of the random waypoint sampler (SPEC §7; this project's choices where the paper
    is silent). The defaults are the evaluation protocol's random tracks."""

    p_inverted: float = 0.3
    """probability that a sampled waypoint is inverted (chosen; the paper gives none)."""
    offset_xy: float = 2.0
    """m, the next waypoint lies ``U([-offset_xy, offset_xy]^2)`` from the previous one (SPEC §7)."""
    height: tuple = (0.5, 3.0)
    """m, absolute height range ``(lo, hi)`` of sampled waypoints (SPEC §7)."""
    region_xy: float = 5.0
    """m, sampled waypoints stay within ``|x|, |y| <= region_xy`` (offsets mirrored; chosen)."""
    heading_noise_deg: float = 45.0
    """deg, ``x_T`` = the direction of travel turned by ``U(-x, x)`` (chosen)."""

    def __post_init__(self):
        if isinstance(self.height, list):
            object.__setattr__(self, "height", tuple(self.height))
        check(finite_number(self.p_inverted) and 0.0 <= self.p_inverted <= 1.0,
              "p_inverted", "must be a probability in [0, 1]", self.p_inverted)
        for name in ("offset_xy", "region_xy"):
            check(finite_number(getattr(self, name)) and getattr(self, name) >= 0.0, name,
                  "must be a finite number >= 0", getattr(self, name))
        check(finite_number(self.heading_noise_deg) and 0.0 <= self.heading_noise_deg <= 180.0,
              "heading_noise_deg", "must be in [0, 180] degrees", self.heading_noise_deg)
        check(vector(self.height, 2) and self.height[0] <= self.height[1], "height",
              "must be two heights (lo, hi) with lo <= hi", self.height)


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
