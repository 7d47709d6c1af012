"""Open-loop replay of an HDSS trajectory's implied commands, and its scoring (tests, notebooks).

``replay(params, traj, mode)`` flies ``hdss.seed_trajectory``'s implied commands from the seed
through ``dynamics.step`` (rate commands) or ``dynamics.step_force`` (thrust and moment);
``traversal_check`` scores the flight with the env's traversal rule, step by step.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from aster_jax import dynamics, so3
from aster_jax.dynamics import DynamicsParams, SystemState
from aster_jax.hdss import Trajectory, state_at

def replay(params: DynamicsParams, traj: Trajectory, mode: str = "rate", n_extra: int = 0):
    """Fly the trajectory's implied commands open loop from its seed.

    ``mode="rate"``: normalised actions through ``dynamics.step`` (motor lag, rate loop);
    ``mode="force"``: implied thrust and moment through ``dynamics.step_force``.
    After the K steps the last command is held for ``n_extra`` steps.
    Returns the stacked states (K + n_extra + 1 entries, index 0 the seed, which is index
    ``traj.start`` of the trajectory; the goal is reached at replay index ``K - traj.start``).
    """
    K = traj.thrust_cmd.shape[0]
    idx = jnp.minimum(traj.start + jnp.arange(K + n_extra), K - 1)
    s0 = state_at(traj, traj.start)
    if mode == "rate":
        acts = jax.vmap(lambda i: dynamics.command_to_action(params, traj.thrust_cmd[i], traj.omega_cmd[i]))(idx)

        def body(s, a):
            s = dynamics.step(params, s, a)
            return s, s
        xs = acts
    elif mode == "force":
        T_mean = 0.5 * (traj.thrust[1:] + traj.thrust[:-1])
        xs = (T_mean[idx], traj.moment[idx])

        def body(s, x):
            s = dynamics.step_force(params, s, x[0], x[1])
            return s, s
    else:
        raise ValueError(f"mode must be 'rate' or 'force', got {mode!r}")
    _, states = jax.lax.scan(body, s0, xs)
    return jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a[None], b], 0), s0, states)


def attitude_error(rot_B, wp_rot):
    """theta_err (rad): rotation angle of ``R_T^T R_B`` (SPEC §2)."""
    return so3.rotation_angle(wp_rot.T @ rot_B)


def traversal_check(params: DynamicsParams, states: SystemState, wp_pos, wp_rot, K,
                    radius: float = 0.75, eps_theta_deg: float = 25.0):
    """Distance and attitude error at replay step K (may be traced), and whether the gate is
    traversed (SPEC §2): at some step ``(x_q - wp) . x_T`` turns from <= 0 to > 0 with
    distance < radius and theta_err < eps_theta at that step (the env's rule, step by step).
    ``dist_cross``/``att_err_cross`` are taken at the traversing crossing, else the first one.
    ``states`` stacked, index 0 the seed."""
    rots = jax.vmap(so3.quat_to_rot)(states.quat)
    err = jax.vmap(lambda R: attitude_error(R, wp_rot))(rots)
    dist = jnp.sqrt(jnp.sum((states.x_q - wp_pos) ** 2, -1))
    along = (states.x_q - wp_pos) @ wp_rot[:, 0]
    cross = (along[:-1] <= 0.0) & (along[1:] > 0.0)
    good = cross & (dist[1:] < radius) & (err[1:] < jnp.deg2rad(eps_theta_deg))
    ok = jnp.any(good)
    i = jnp.where(ok, jnp.argmax(good), jnp.argmax(cross)) + 1
    return dict(dist_goal=dist[K], att_err_goal=err[K], crossed=jnp.any(cross), cross_index=i,
                dist_cross=dist[i], att_err_cross=err[i], traversed=ok)
