"""Rotations: unit quaternions (w, x, y, z) and rotation matrices.

Owns the small, NaN-safe geometric helpers shared by the dynamics, the seeding and
the environment. Everything here works on ONE quaternion / matrix / vector; callers vmap.

Conventions (SPEC §2): ``R = R_B^W`` maps body vectors to world vectors; a quaternion
``q`` represents the same rotation, ``rotate(q, v_B) = R(q) @ v_B``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

_EPS = 1e-12


def hat(w: jax.Array) -> jax.Array:
    """Skew-symmetric matrix with ``hat(w) @ v = cross(w, v)``; (3,) -> (3, 3)."""
    wx, wy, wz = w[0], w[1], w[2]
    z = jnp.zeros_like(wx)
    return jnp.array([[z, -wz, wy], [wz, z, -wx], [-wy, wx, z]])


def quat_mul(p: jax.Array, q: jax.Array) -> jax.Array:
    """Hamilton product ``p * q`` of two (4,) quaternions."""
    pw, px, py, pz = p[0], p[1], p[2], p[3]
    qw, qx, qy, qz = q[0], q[1], q[2], q[3]
    return jnp.array(
        [
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ]
    )


def quat_exp(phi: jax.Array) -> jax.Array:
    """Quaternion of the rotation by the rotation vector ``phi`` (3,), NaN-safe at 0."""
    angle_sq = jnp.sum(phi * phi)
    angle = jnp.sqrt(angle_sq + _EPS * _EPS)
    half = 0.5 * angle
    # sin(half)/angle with its Taylor series near zero (no 0/0).
    small = angle_sq < 1e-8
    k = jnp.where(small, 0.5 - angle_sq / 48.0, jnp.sin(half) / angle)
    w = jnp.where(small, 1.0 - angle_sq / 8.0, jnp.cos(half))
    return jnp.concatenate([w[None], k * phi])


def quat_normalize(q: jax.Array) -> jax.Array:
    return q / jnp.sqrt(jnp.sum(q * q) + _EPS)


def quat_to_rot(q: jax.Array) -> jax.Array:
    """Rotation matrix (3, 3) of a unit quaternion (4,)."""
    w, x, y, z = q[0], q[1], q[2], q[3]
    return jnp.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def rot_to_quat(R: jax.Array) -> jax.Array:
    """Unit quaternion (w >= 0) of a rotation matrix, branch-free (Shepperd's method).

    All four candidate quaternions are computed and the best-conditioned one is
    selected with ``jnp.where``, so the function is jit- and vmap-safe.
    """
    m00, m11, m22 = R[0, 0], R[1, 1], R[2, 2]
    tr = m00 + m11 + m22
    cands = jnp.array(
        [
            [1 + tr, R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]],
            [R[2, 1] - R[1, 2], 1 + m00 - m11 - m22, R[0, 1] + R[1, 0], R[0, 2] + R[2, 0]],
            [R[0, 2] - R[2, 0], R[0, 1] + R[1, 0], 1 - m00 + m11 - m22, R[1, 2] + R[2, 1]],
            [R[1, 0] - R[0, 1], R[0, 2] + R[2, 0], R[1, 2] + R[2, 1], 1 - m00 - m11 + m22],
        ]
    )
    diag = jnp.array([tr, m00, m11, m22])
    i = jnp.argmax(diag)
    q = cands[i]
    q = q / jnp.sqrt(jnp.maximum(q[i], _EPS)) * 0.5
    q = jnp.where(q[0] < 0, -q, q)
    return quat_normalize(q)


def rotation_angle(R_rel: jax.Array) -> jax.Array:
    """Angle (rad) of a relative rotation, ``arccos((tr R - 1) / 2)``, argument clipped.

    Not differentiated anywhere (SPEC §2); clipping keeps it finite for any input.
    """
    c = 0.5 * (jnp.trace(R_rel) - 1.0)
    return jnp.arccos(jnp.clip(c, -1.0, 1.0))


def rot_z(yaw: jax.Array) -> jax.Array:
    """Rotation about world z by ``yaw`` (rad)."""
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    return jnp.array([[c, -s, z], [s, c, z], [z, z, o]])


def rot_x(angle: jax.Array) -> jax.Array:
    """Rotation about x by ``angle`` (rad)."""
    c, s = jnp.cos(angle), jnp.sin(angle)
    o, z = jnp.ones_like(c), jnp.zeros_like(c)
    return jnp.array([[o, z, z], [z, c, -s], [z, s, c]])


def rot_from_z_and_heading(z_axis: jax.Array, heading: jax.Array) -> jax.Array:
    """Rotation whose third column is ``z_axis`` and whose first column lies in the plane
    spanned by ``z_axis`` and the horizontal ``heading`` direction (a (3,) world vector).

    This is the usual "thrust direction + yaw" construction of a flat-output quadrotor
    controller: ``x_B`` is the heading projected onto the plane orthogonal to ``z_B``.
    A degenerate heading (parallel to ``z_axis``) falls back to world x, then world y.
    """
    z = z_axis / jnp.sqrt(jnp.sum(z_axis * z_axis) + _EPS)

    def project(h):
        x = h - jnp.dot(h, z) * z
        return x, jnp.sum(x * x)

    x1, n1 = project(heading)
    x2, n2 = project(jnp.array([1.0, 0.0, 0.0]))
    x3, _ = project(jnp.array([0.0, 1.0, 0.0]))
    x = jnp.where(n1 > 1e-6, x1, jnp.where(n2 > 1e-6, x2, x3))
    x = x / jnp.sqrt(jnp.sum(x * x) + _EPS)
    y = jnp.cross(z, x)
    return jnp.stack([x, y, z], axis=1)
