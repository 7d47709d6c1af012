"""Hybrid-dynamics-informed state seeding (HDSS) and the composite reset distribution.

Owns the analytic back-propagation of a goal state at a waypoint (paper II-C, SPEC §6), the
hover reset (paper II-D) and their mixture. Pure JAX on ONE system (callers vmap); every draw
runs inside jit, with no Python branching on traced values. It must not know about rewards,
observations or policies, and the seeding never steps the simulator (only ``replay.py`` does,
for tests and notebooks). ``cfg.dt`` must equal ``params.dt`` (both 0.01 s).

Public API
----------
``HDSSConfig``   frozen dataclass of sampling ranges (K = 60, dt = 0.01, 90 % HDSS mix)
``SeedResult``   ``state: SystemState``, ``action: (4,)`` normalised action implied at the seed
                 (the env's "previous action"), ``feasible: bool``, ``is_hdss: bool``
``seed_state(key, params, wp_pos, wp_rot, cfg, workspace_lo=None, workspace_hi=None)``
                 an HDSS seed before a goal state at the waypoint; up to ``cfg.n_candidates``
                 draws (``cfg.n_first`` always, the rest only if those fail), the first
                 feasible one is kept
``hover_seed(key, params, workspace_lo, workspace_hi)``  upright, at rest, payload below
``composite_seed(key, params, wp_pos, wp_rot, cfg, workspace_lo, workspace_hi)``
                 HDSS with probability ``cfg.hdss_fraction`` (0.0 = the paper's "w/o HDSS"
                 baseline), else hover; an HDSS draw without a feasible candidate falls back
                 to hover (``is_hdss`` False)
``seed_trajectory(key, params, wp_pos, wp_rot, cfg, workspace_lo=None, workspace_hi=None)``
                 the ``Trajectory`` that ``seed_state`` (same key) seeds from: K+1 states,
                 K implied commands, index ``start`` the seed, index K the goal
``candidate_trajectory(...)``  one draw without rejection (feasible-fraction measurements)
``state_at(traj, i)``  the system state at index ``i`` of a trajectory (``replay.py`` flies
                 the implied commands open loop from the seed, for tests and notebooks)

Method (time index t = 0..K, goal at t = K)
-------------------------------------------
Goal (SPEC §6): quadrotor at the waypoint; velocity of random speed in a cone about ``+x_T``;
thrust ``f`` with its axis uniform in a cone of ``tilt_max_deg`` (< eps_theta) about ``z_T``
and a random magnitude; cable direction ``rho`` in a cone about ``-z_B`` (payload below the
rotor plane) with a random swing rate ``rho_dot``. The taut dynamics (SPEC §3) then fix the
tension and both accelerations; random tension rates fix the payload jerk and snap. So the
payload's ``xi_l = [x, v, a, j]`` and snap are consistent with the sampled thrust (the flat
map below returns it). For an inverted gate this makes the system accelerate downward faster
than g, as the paper requires.

One step back, t -> t-1:

* taut: ``xi_l`` by the paper's A, B with a random snap (``B`` here is the exact constant-snap
  Taylor step; the paper's B is its negative, i.e. its snap has the other sign, immaterial
  for a symmetric random snap). The snap is a first-order random process
  (``s <- s + (s_target - s) dt / snap_tau``, one random target per draw): independent
  per-step snaps make the thrust axis jitter at 100 Hz, far beyond omega_max. The snap of a
  step is the mean of its end values, so the quadrotor acceleration at a step boundary is the
  mean of its one-sided limits.
  CHANGED from the paper: the quadrotor is NOT propagated with D, F. Its F term
  ``a_l + l s / |a_l - g|`` drops the terms of ``rho''`` in the jerk and the norm, so the
  integrated ``x_q`` leaves the sphere ``|x_l - x_q| = l`` (median 0.19 m over 60 steps
  along the same payload trajectories, see tests). The constraint is kept exact instead (the payload is a flat output): with the
  cable force ``N = -(m_l (a_l - g) + drag_l v_l)``, ``rho = N / |N|``, ``x_q = x_l - l rho``,
  ``v_q = v_l - l rho'``, ``a_q = a_l - l rho''``, derivatives in closed form from j and s.
* slack: payload ballistic (paper's slack A, C); quadrotor ``[x, v, a]`` by the paper's D, E
  with a random jerk (the same kind of random process, ``jerk_tau``).
* thrust: taut ``f = m_q (a_q - g) + m_l (a_l - g) + drag_q v_q + drag_l v_l``, slack
  ``f = m_q (a_q - g) + drag_q v_q`` (SPEC §6 plus the dynamics' linear drag).

Phase transitions (back in time): start taut. Taut -> slack when the cable acceleration
``|N| / m_l`` falls below ``slack_accel`` (the paper: "a_l - g vanishes"; exactly zero never
happens with a continuous snap). Forward in time that instant is a re-tautening, an inelastic
impact in the dynamics (SPEC §3). CHANGED: we invert the impact, drawing the separating
radial speed before it in ``impact_speed`` and applying the opposite momentum-conserving
impulse; the quadrotor acceleration before it keeps the thrust continuous. (Without this the
slack arc would start tangent to the sphere and leave it at once going back.)
Slack -> taut (back in time) when the distance reaches l. CHANGED: the paper continues taut,
but a taut history before a slack arc needs zero radial relative speed at that instant, while
a backward slack arc reaches ``|d| = l`` with a non-zero (closing) radial speed almost surely;
continuing taut would need a cable that pushes. So the back-propagation stops there and the
seed is the last slack state (cable shorter than l, closing): ``start`` > 0, the seed lies
``K - start`` steps before the goal. Likewise, given a workspace, the back-propagation stops
where the history would come from outside it. Draws with fewer than ``min_steps`` steps left
are rejected.

Orientation: ``z_B = f / |f|``; the goal attitude is ``rot_from_z_and_heading(z_B, x_T)``
(target yaw). CHANGED: going back, each attitude is the next one turned by the minimal
rotation taking its thrust axis to the new one (zero body yaw rate), instead of re-aligning
the yaw with T at every step: projecting ``x_T`` is singular when the thrust axis passes
through ``x_T`` (a pitch-over into an inverted gate) and the yaw-rate limit is only 3 rad/s.
Body rates are the exact rates of the seeded attitude sequence,
``omega_bar_t = log(R_t^T R_{t+1}) / dt`` (mean over step t); the state's rate is the mean of
its neighbouring steps (extrapolated at the seed). Thrust is ``|f|``.

Feasibility, by rejection without leaving jit: goal tension > 0; thrust in [0, T_max] and
``|omega_bar| <= omega_max`` at every step; no stretched cable; at least ``min_steps`` steps;
goal inside the workspace. The least infeasible candidate is returned when none passes
(``feasible = False``).

Implied commands (replay, and the seed's "previous action"): the flight stack has a
first-order motor lag and rate loop (``dynamics.step``), so the commands lead the references,
``T_cmd = mean(T over the step) + tau_thrust dT/dt``, ``omega_cmd = omega_bar +
tau_rate d omega/dt`` (``lead = False``: plain references); for ``step_force`` the implied
thrust and moment ``I d omega/dt + omega x I omega``.

Measured (tests and notebook; CPU, float32, nominal vehicle, gates at 0.5-3 m): per-candidate
feasible fraction ~0.68 (upright) / ~0.78 (inverted, workspace-truncated); seeds with 8
candidates feasible > 99.9 %; taut constraint error < 3e-7 m; open-loop replay through the
rate loop reaches the waypoint within ~5 mm (median) and traverses the gate in > 99.9 %.
"""

from __future__ import annotations


import jax
import jax.numpy as jnp
from flax import struct

from aster_jax import dynamics, so3, sparse
from aster_jax.config import HDSSConfig
from aster_jax.dynamics import DynamicsParams, SystemState

_EPS = 1e-9


# HDSSConfig lives in the jax-free config tree (config.py); ``hdss.HDSSConfig`` is it.


@struct.dataclass
class SeedResult:
    """One reset draw."""

    state: SystemState  # the seeded system state
    action: jax.Array  # (4,) normalised action implied at the seed, in [-1, 1]
    feasible: jax.Array  # () bool, the seed passed every feasibility check
    is_hdss: jax.Array  # () bool, True for an HDSS seed, False for a hover seed


@struct.dataclass
class Trajectory:
    """A seeded trajectory, chronological: index 0 is the seed, index K the goal."""

    x_q: jax.Array  # (K+1, 3) m
    v_q: jax.Array  # (K+1, 3) m/s
    a_q: jax.Array  # (K+1, 3) m/s^2
    x_l: jax.Array  # (K+1, 3) m
    v_l: jax.Array  # (K+1, 3) m/s
    a_l: jax.Array  # (K+1, 3) m/s^2
    j_l: jax.Array  # (K+1, 3) m/s^3
    rot: jax.Array  # (K+1, 3, 3) R_B^W
    thrust: jax.Array  # (K+1,) N, |f|
    tension: jax.Array  # (K+1,) N, 0 when slack
    taut: jax.Array  # (K+1,) bool
    omega: jax.Array  # (K+1, 3) rad/s, body, instantaneous (mean of neighbouring steps)
    omega_bar: jax.Array  # (K, 3) rad/s, body, mean rate over step t -> t+1
    thrust_cmd: jax.Array  # (K,) N, implied (lead-compensated) thrust command of step t
    omega_cmd: jax.Array  # (K, 3) rad/s, implied rate command of step t
    moment: jax.Array  # (K, 3) N m, implied body moment of step t (for step_force replay)
    feasible: jax.Array  # () bool
    violation: jax.Array  # () >= 0, 0 iff feasible (for choosing the least bad candidate)
    stretched: jax.Array  # () bool, a slack arc would need a stretched cable
    goal_tension_ok: jax.Array  # () bool
    start: jax.Array  # () int, index of the seed: 0, or > 0 when a slack arc was truncated


# ----------------------------------------------------------------------------- helpers


def _g_vec(params):
    return jnp.array([0.0, 0.0, -1.0]) * params.g


def _normalize(v):
    return v / jnp.sqrt(jnp.sum(v * v) + _EPS * _EPS)


def _cone(key, axis_frame, half_angle):
    """Unit vector uniform in a cone of ``half_angle`` about column 2 of ``axis_frame``."""
    k_c, k_a = jax.random.split(key)
    cos_t = jax.random.uniform(k_c, minval=jnp.cos(half_angle), maxval=1.0)
    sin_t = jnp.sqrt(jnp.maximum(1.0 - cos_t**2, 0.0))
    phi = jax.random.uniform(k_a, minval=0.0, maxval=2.0 * jnp.pi)
    return axis_frame @ jnp.array([sin_t * jnp.cos(phi), sin_t * jnp.sin(phi), cos_t])


def _min_rotation_matrix(a, b):
    """Minimal rotation taking unit ``a`` to unit ``b`` (``R a = b``): ``(R, phi)``, the matrix
    and its rotation vector. Rodrigues without sin/cos,
    ``R = I + [v]x + [v]x^2 / (1 + c)`` with ``v = a x b``, ``c = a . b`` (one atan2 for the
    angle); equal to ``so3.quat_to_rot(so3.quat_exp(phi))``, at a fraction of the cost. Valid for
    rotations short of 180 deg (the per-step rotations here are a few degrees)."""
    v = jnp.cross(a, b)
    c = jnp.dot(a, b)
    vx = so3.hat(v)
    R = jnp.eye(3, dtype=a.dtype) + vx + (vx @ vx) / jnp.maximum(1.0 + c, 1e-6)
    s = jnp.sqrt(jnp.sum(v * v) + 1e-20)
    return R, v * (jnp.arctan2(s, c) / s)


def _cable_force(params, v_l, a_l):
    """Cable force on the quadrotor ``N = tau rho`` implied by the payload motion."""
    return -(params.m_l * (a_l - _g_vec(params)) + params.drag_l * v_l)


def _flat_taut(params, x_l, v_l, a_l, j_l, s_l):
    """Exact quadrotor state of a taut cable from the payload's derivatives.

    ``x_q = x_l - l rho`` with ``rho = N / |N|``, ``N = -(m_l (a_l - g) + drag_l v_l)`` the
    cable force on the quadrotor; ``rho'`` and ``rho''`` in closed form from ``N'``, ``N''``
    (the tests check them against forward-mode autodiff). Returns ``x_q, v_q, a_q, |N|``.
    """
    N = _cable_force(params, v_l, a_l)
    N1 = -(params.m_l * j_l + params.drag_l * a_l)
    N2 = -(params.m_l * s_l + params.drag_l * j_l)
    n = jnp.sqrt(jnp.sum(N * N) + _EPS * _EPS)
    rho = N / n
    n1 = jnp.dot(rho, N1)
    rho1 = (N1 - rho * n1) / n
    n2 = jnp.dot(rho1, N1) + jnp.dot(rho, N2)
    rho2 = (N2 - rho * n2 - 2.0 * rho1 * n1) / n
    l = params.l
    return x_l - l * rho, v_l - l * rho1, a_l - l * rho2, n


def _thrust_force(params, taut, v_q, a_q, v_l, a_l):
    g = _g_vec(params)
    f_slack = params.m_q * (a_q - g) + params.drag_q * v_q
    f_taut = f_slack + params.m_l * (a_l - g) + params.drag_l * v_l
    return jnp.where(taut, f_taut, f_slack)


def _taylor_back(x, v, a, j, s, dt):
    """Paper's A(dt) xi + B(dt) s for [x, v, a, j] with constant snap s over [t-dt, t].

    (Exact Taylor step back in time; the paper's B is the negative of this one, i.e. its
    snap has the opposite sign, which is immaterial for a symmetric random snap.)
    """
    x1 = x - v * dt + a * dt**2 / 2 - j * dt**3 / 6 + s * dt**4 / 24
    v1 = v - a * dt + j * dt**2 / 2 - s * dt**3 / 6
    a1 = a - j * dt + s * dt**2 / 2
    j1 = j - s * dt
    return x1, v1, a1, j1


# ----------------------------------------------------------------------------- goal


def _sample_goal(key, params, wp_pos, wp_rot, cfg):
    """Goal state at the waypoint: returns a dict of the payload flat state and more."""
    k_speed, k_dir, k_tilt, k_thr, k_rho, k_sw, k_swm, k_td, k_tdd = jax.random.split(key, 9)
    g = _g_vec(params)
    m_q, m_l, l = params.m_q, params.m_l, params.l
    x_T = wp_rot[:, 0]

    speed = jax.random.uniform(k_speed, minval=cfg.speed[0], maxval=cfg.speed[1])
    frame_x = wp_rot[:, jnp.array([1, 2, 0])]  # column 2 = x_T
    v_q = speed * _cone(k_dir, frame_x, jnp.deg2rad(cfg.approach_cone_deg))

    z_B = _cone(k_tilt, wp_rot, jnp.deg2rad(cfg.tilt_max_deg))
    weight = (m_q + m_l) * params.g
    T = weight * jax.random.uniform(k_thr, minval=cfg.thrust[0], maxval=cfg.thrust[1])
    f = T * z_B

    # Cable direction in a cone about -z_B (payload below the rotor plane).
    frame_down = so3.rot_from_z_and_heading(-z_B, x_T)
    rho = _cone(k_rho, frame_down, jnp.deg2rad(cfg.cable_cone_deg))
    u = jax.random.normal(k_sw, (3,))
    u = _normalize(u - jnp.dot(u, rho) * rho)
    rho_dot = u * jax.random.uniform(k_swm, minval=0.0, maxval=cfg.swing_rate_max)

    x_q = wp_pos
    x_l = x_q + l * rho
    v_l = v_q + l * rho_dot

    # Taut dynamics (SPEC §3, with the dynamics' drag): tension and accelerations.
    a_q_free = g + (f - params.drag_q * v_q) / m_q
    a_l_free = g - (params.drag_l / m_l) * v_l
    mu = m_q * m_l / (m_q + m_l)
    ten = mu * (jnp.dot(rho, a_l_free - a_q_free) + l * jnp.sum(rho_dot**2))
    a_l = a_l_free - (ten / m_l) * rho
    a_q = a_q_free + (ten / m_q) * rho
    rho_ddot = (a_l - a_q) / l

    # Cable force N = ten * rho and its derivatives -> payload jerk and snap.
    ten_d = ten * jax.random.uniform(k_td, minval=-cfg.tension_rate, maxval=cfg.tension_rate)
    ten_dd = ten * jax.random.uniform(k_tdd, minval=-cfg.tension_accel, maxval=cfg.tension_accel)
    N_d = ten_d * rho + ten * rho_dot
    N_dd = ten_dd * rho + 2.0 * ten_d * rho_dot + ten * rho_ddot
    j_l = -(N_d + params.drag_l * a_l) / m_l
    s_l = -(N_dd + params.drag_l * j_l) / m_l
    return dict(x_l=x_l, v_l=v_l, a_l=a_l, j_l=j_l, s_l=s_l, x_q=x_q, v_q=v_q, a_q=a_q,
                f=f, tension=ten, rho=rho)


# ----------------------------------------------------------------------------- back-propagation


def _back_propagate(key, params, wp_pos, wp_rot, cfg, workspace_lo, workspace_hi, with_records):
    """Goal sample and K steps back. Returns ``(final carry, goal carry, records, goal)``;
    the final carry is the seed (the carry freezes when the back-propagation stops) and holds
    running feasibility statistics; ``records`` (per-step, back in time) only if asked."""
    k_goal, k_snap, k_jerk, k_imp = jax.random.split(key, 4)
    dt, K = cfg.dt, cfg.K
    m_q, m_l, l = params.m_q, params.m_l, params.l
    m_tot = m_q + m_l
    g = _g_vec(params)
    goal = _sample_goal(k_goal, params, wp_pos, wp_rot, cfg)
    if workspace_lo is not None:
        lo, hi = jnp.asarray(workspace_lo, jnp.float32), jnp.asarray(workspace_hi, jnp.float32)
    s_target = jax.random.uniform(k_snap, (3,), minval=-cfg.snap_max, maxval=cfg.snap_max)
    j_target = jax.random.uniform(k_jerk, (3,), minval=-cfg.jerk_max, maxval=cfg.jerk_max)
    delta = jax.random.uniform(k_imp, minval=cfg.impact_speed[0], maxval=cfg.impact_speed[1])

    # Goal state through the flat map (reproduces the sampled thrust).
    x_q, v_q, a_q, ten = _flat_taut(params, goal["x_l"], goal["v_l"], goal["a_l"], goal["j_l"], goal["s_l"])
    taut = jnp.array(True)
    f = _thrust_force(params, taut, v_q, a_q, goal["v_l"], goal["a_l"])
    T = jnp.sqrt(jnp.sum(f * f))
    R = so3.rot_from_z_and_heading(f, wp_rot[:, 0])
    zero3 = jnp.zeros(3, jnp.float32)
    carry0 = dict(
        taut=taut, frozen=jnp.array(False),
        x_l=goal["x_l"], v_l=goal["v_l"], a_l=goal["a_l"], j_l=goal["j_l"], s_l=goal["s_l"],
        x_q=x_q, v_q=v_q, a_q=a_q, j_q=zero3, R=R, T=T, ten=ten,
        # seed-side neighbours (for the seed's rate and command) and running statistics
        ob1=zero3, ob2=zero3, T1=T, T_hi=T, T_lo=T, w_hi=zero3,
        n_steps=jnp.array(0, jnp.int32), stretched=jnp.array(False),
    )

    def back_step(c, n):
        # --- taut candidate
        s_new = c["s_l"] + (s_target - c["s_l"]) * (dt / cfg.snap_tau)  # snap at t-1
        s_int = 0.5 * (c["s_l"] + s_new)  # constant snap over [t-1, t]
        xl_t, vl_t, al_t, jl_t = _taylor_back(c["x_l"], c["v_l"], c["a_l"], c["j_l"], s_int, dt)
        xq_t, vq_t, aq_t, ten_t = _flat_taut(params, xl_t, vl_t, al_t, jl_t, s_new)
        # --- switch to slack here (going back) when the cable force would vanish
        switch = c["taut"] & (ten_t / m_l < cfg.slack_accel)
        # inverse of the inelastic re-tautening impact at t (SPEC §3, dynamics._radial_impulse)
        rho_t = _normalize(c["x_l"] - c["x_q"])
        dv = jnp.where(switch, delta, 0.0)
        vq_pre = c["v_q"] - (m_l / m_tot) * dv * rho_t
        vl_pre = c["v_l"] + (m_q / m_tot) * dv * rho_t
        # thrust continuous across the impact: m_q (a_q^- - g) + drag v_q^- = f^+
        f_post = _thrust_force(params, True, c["v_q"], c["a_q"], c["v_l"], c["a_l"])
        aq_pre = jnp.where(switch, g + (f_post - params.drag_q * vq_pre) / m_q, c["a_q"])
        # --- slack candidate (paper's slack A, C and D, E)
        j_new = c["j_q"] + (j_target - c["j_q"]) * (dt / cfg.jerk_tau)
        xl_s = c["x_l"] - vl_pre * dt + g * dt**2 / 2
        vl_s = vl_pre - g * dt
        xq_s = c["x_q"] - vq_pre * dt + aq_pre * dt**2 / 2 - j_new * dt**3 / 6
        vq_s = vq_pre - aq_pre * dt + j_new * dt**2 / 2
        aq_s = aq_pre - j_new * dt
        # --- choose
        taut = c["taut"] & ~switch
        pick = lambda a, b: jnp.where(taut, a, b)  # noqa: E731
        x_l, v_l, a_l = pick(xl_t, xl_s), pick(vl_t, vl_s), pick(al_t, g)
        j_l = pick(jl_t, zero3)
        x_q, v_q, a_q = pick(xq_t, xq_s), pick(vq_t, vq_s), pick(aq_t, aq_s)
        # jerk of the quadrotor: finite difference while taut (seeds the slack process)
        j_q = pick((c["a_q"] - aq_t) / dt, j_new)
        dist = jnp.sqrt(jnp.sum((x_l - x_q) ** 2))
        # slack -> taut going back: the history would need a pushing cable; stop here.
        # Likewise where the history would come from outside the workspace.
        frozen = c["frozen"] | (~taut & (dist >= l))
        if workspace_lo is not None:
            pos = jnp.stack([x_q, x_l])
            frozen = frozen | jnp.any(pos < lo) | jnp.any(pos > hi)
        f = _thrust_force(params, taut, v_q, a_q, v_l, a_l)
        T = jnp.sqrt(jnp.sum(f * f))
        z_new = f / jnp.maximum(T, _EPS)
        R_min, phi = _min_rotation_matrix(c["R"][:, 2], z_new)
        R = R_min @ c["R"]
        # mean body rate over [t-1, t]: log(R_{t-1}^T R_t) / dt, where
        # R_{t-1}^T R_t = R_t^T Exp(-phi) R_t = Exp(-R_t^T phi) (R_{t-1} = Exp(phi) R_t)
        omega_bar = -(c["R"].T @ phi) / dt
        new = dict(
            taut=taut, frozen=frozen, x_l=x_l, v_l=v_l, a_l=a_l, j_l=j_l, s_l=pick(s_new, c["s_l"]),
            x_q=x_q, v_q=v_q, a_q=a_q, j_q=j_q, R=R, T=T, ten=pick(ten_t, 0.0),
            ob1=omega_bar, ob2=c["ob1"], T1=c["T"], T_hi=jnp.maximum(c["T_hi"], T),
            T_lo=jnp.minimum(c["T_lo"], T), w_hi=jnp.maximum(c["w_hi"], jnp.abs(omega_bar)),
            n_steps=c["n_steps"] + 1, stretched=c["stretched"] | (~taut & (dist > l + 1e-5)),
        )
        new = jax.tree_util.tree_map(lambda a, b: jnp.where(frozen, a, b), c, new)
        new["frozen"] = frozen
        rec = (_record(new), jnp.where(frozen, 0.0, omega_bar), frozen) if with_records else None
        return new, rec

    final, recs = jax.lax.scan(back_step, carry0, jnp.arange(K, dtype=jnp.float32))
    return final, carry0, recs, goal


def _record(c):
    return dict(x_q=c["x_q"], v_q=c["v_q"], a_q=c["a_q"], x_l=c["x_l"], v_l=c["v_l"],
                a_l=c["a_l"], j_l=c["j_l"], rot=c["R"], thrust=c["T"],
                tension=jnp.where(c["taut"], c["ten"], 0.0), taut=c["taut"])


def _violation(params, cfg, final, goal, workspace_lo, workspace_hi):
    """>= 0, 0 iff the draw is feasible (thrust, rates, cable, length, goal tension/workspace)."""
    viol = jnp.maximum(final["T_hi"] - params.T_max, 0.0) / params.T_max + jnp.maximum(-final["T_lo"], 0.0)
    viol = viol + jnp.sum(jnp.maximum(final["w_hi"] - params.omega_max, 0.0) / params.omega_max)
    viol = viol + final["stretched"].astype(jnp.float32) + (goal["tension"] <= 0.0).astype(jnp.float32)
    viol = viol + jnp.maximum(cfg.min_steps - final["n_steps"], 0) / cfg.K
    if workspace_lo is not None:
        lo, hi = jnp.asarray(workspace_lo, jnp.float32), jnp.asarray(workspace_hi, jnp.float32)
        pos = jnp.stack([goal["x_q"], goal["x_l"]])
        viol = viol + jnp.sum(jnp.maximum(lo - pos, 0.0)) + jnp.sum(jnp.maximum(pos - hi, 0.0))
    return jnp.where(jnp.isfinite(viol), viol, 1e6)


def _seed_from_carry(params, cfg, final):
    """Seed state and implied action from the frozen final carry (no per-step arrays)."""
    omega = 1.5 * final["ob1"] - 0.5 * final["ob2"]
    state = SystemState(
        x_q=final["x_q"], v_q=final["v_q"], quat=so3.rot_to_quat(final["R"]), omega=omega,
        thrust=final["T"], x_l=final["x_l"], v_l=final["v_l"], taut=final["taut"],
        tension=jnp.where(final["taut"], final["ten"], 0.0),
    )
    lead = 1.0 if cfg.lead else 0.0
    T0, T1 = final["T"], final["T1"]
    T_cmd = 0.5 * (T0 + T1) + lead * params.tau_thrust * (T1 - T0) / cfg.dt
    w_cmd = final["ob1"] + lead * params.tau_rate * (final["ob2"] - final["ob1"]) / cfg.dt
    action = jnp.clip(dynamics.command_to_action(params, T_cmd, w_cmd), -1.0, 1.0)
    return state, action


def _candidate(key, params, wp_pos, wp_rot, cfg, workspace_lo=None, workspace_hi=None) -> Trajectory:
    """One back-propagated candidate as a chronological ``Trajectory`` with its feasibility."""
    dt, K = cfg.dt, cfg.K
    final, carry0, (recs, omega_bar, frozen), goal = _back_propagate(
        key, params, wp_pos, wp_rot, cfg, workspace_lo, workspace_hi, with_records=True)
    # chronological: reverse the back-propagated steps and append the goal
    recs = jax.tree_util.tree_map(lambda ys, y0: jnp.concatenate([ys[::-1], y0[None]], 0), recs, _record(carry0))
    omega_bar = omega_bar[::-1]  # (K, 3), step t -> t+1
    start = jnp.sum(frozen.astype(jnp.int32))  # index of the seed (0 unless truncated)

    # instantaneous rates: mean of neighbouring steps, linear extrapolation at the ends
    t_idx = jnp.arange(K + 1)
    ob_next = omega_bar[jnp.minimum(t_idx, K - 1)]
    ob_next2 = omega_bar[jnp.minimum(t_idx + 1, K - 1)]
    ob_prev = omega_bar[jnp.maximum(t_idx - 1, 0)]
    ob_prev2 = omega_bar[jnp.maximum(t_idx - 2, 0)]
    omega = jnp.where((t_idx == start)[:, None], 1.5 * ob_next - 0.5 * ob_next2, 0.5 * (ob_prev + ob_next))
    omega = omega.at[K].set(1.5 * ob_prev[K] - 0.5 * ob_prev2[K])

    # implied commands (lead-compensated for the first-order motor lag and rate loop)
    T_all = recs["thrust"]
    T_mean = 0.5 * (T_all[1:] + T_all[:-1])
    T_rate = (T_all[1:] - T_all[:-1]) / dt
    omega_rate = (omega[1:] - omega[:-1]) / dt  # (K, 3), rate change over each step
    lead = 1.0 if cfg.lead else 0.0
    thrust_cmd = T_mean + lead * params.tau_thrust * T_rate
    omega_cmd = omega_bar + lead * params.tau_rate * omega_rate
    I = params.inertia
    moment = I * omega_rate + jnp.cross(omega_bar, I * omega_bar)

    viol = _violation(params, cfg, final, goal, workspace_lo, workspace_hi)
    return Trajectory(
        x_q=recs["x_q"], v_q=recs["v_q"], a_q=recs["a_q"], x_l=recs["x_l"], v_l=recs["v_l"],
        a_l=recs["a_l"], j_l=recs["j_l"], rot=recs["rot"], thrust=T_all, tension=recs["tension"],
        taut=recs["taut"], omega=omega, omega_bar=omega_bar, thrust_cmd=thrust_cmd,
        omega_cmd=omega_cmd, moment=moment, feasible=viol <= 0.0, violation=viol,
        stretched=final["stretched"], goal_tension_ok=goal["tension"] > 0.0, start=start,
    )


def state_at(traj: Trajectory, i: int) -> SystemState:
    """The seeded SystemState at index i (the phase is the seeded one, not re-derived)."""
    return SystemState(
        x_q=traj.x_q[i], v_q=traj.v_q[i], quat=so3.rot_to_quat(traj.rot[i]), omega=traj.omega[i],
        thrust=traj.thrust[i], x_l=traj.x_l[i], v_l=traj.v_l[i], taut=traj.taut[i],
        tension=traj.tension[i],
    )


# ----------------------------------------------------------------------------- public API


def seed_trajectory(key, params: DynamicsParams, wp_pos, wp_rot, cfg: HDSSConfig = HDSSConfig(),
                    workspace_lo=None, workspace_hi=None) -> Trajectory:
    """Best of ``cfg.n_candidates`` back-propagated trajectories (the one ``seed_state``
    with the same key seeds from): chronological, index 0 the seed, K the goal."""
    wp_pos = jnp.asarray(wp_pos, jnp.float32)
    wp_rot = jnp.asarray(wp_rot, jnp.float32)
    keys = jax.random.split(key, cfg.n_candidates)
    trajs = jax.vmap(lambda k: _candidate(k, params, wp_pos, wp_rot, cfg, workspace_lo, workspace_hi))(keys)
    idx = jnp.where(jnp.any(trajs.feasible), jnp.argmax(trajs.feasible), jnp.argmin(trajs.violation))
    return jax.tree_util.tree_map(lambda x: x[idx], trajs)


def candidate_trajectory(key, params: DynamicsParams, wp_pos, wp_rot, cfg: HDSSConfig = HDSSConfig(),
                         workspace_lo=None, workspace_hi=None) -> Trajectory:
    """A single back-propagated draw, without rejection (for measuring feasible fractions)."""
    return _candidate(key, params, jnp.asarray(wp_pos, jnp.float32), jnp.asarray(wp_rot, jnp.float32),
                      cfg, workspace_lo, workspace_hi)


def seed_state(key, params: DynamicsParams, wp_pos, wp_rot, cfg: HDSSConfig = HDSSConfig(),
               workspace_lo=None, workspace_hi=None) -> SeedResult:
    """An HDSS seed before a goal state at the waypoint (jit/vmap-safe).

    Same draw as ``seed_trajectory`` with the same key, computed without per-step arrays
    (only the frozen final carry of each candidate), which is what a reset needs. The
    candidates are drawn in two rounds: ``cfg.n_first`` for every seed, the rest only where
    those all failed (``sparse.sparse_cond_bounded``: under vmap it runs for those seeds only,
    at most ``cfg.retry_fraction`` of the batch). The result is the first feasible candidate
    of all ``cfg.n_candidates``, else the least infeasible one, as if all were drawn at once
    (except for failures beyond the retry budget, which keep their first-round pick). One
    candidate is feasible for ~70-80 % of the draws, so a seed costs about ``n_first``
    candidates."""
    wp_pos = jnp.asarray(wp_pos, jnp.float32)
    wp_rot = jnp.asarray(wp_rot, jnp.float32)

    lo = None if workspace_lo is None else jnp.asarray(workspace_lo, jnp.float32)
    hi = None if workspace_hi is None else jnp.asarray(workspace_hi, jnp.float32)

    def best(operand):  # everything per-seed goes through the operand (sparse_cond's contract)
        keys, params, wp_pos, wp_rot, lo, hi = operand

        def one(k):
            final, _, _, goal = _back_propagate(k, params, wp_pos, wp_rot, cfg, lo, hi, with_records=False)
            state, action = _seed_from_carry(params, cfg, final)
            return state, action, _violation(params, cfg, final, goal, lo, hi)

        states, actions, viols = jax.vmap(one)(keys)
        feasible = viols <= 0.0
        idx = jnp.where(jnp.any(feasible), jnp.argmax(feasible), jnp.argmin(viols))
        return jax.tree_util.tree_map(lambda x: x[idx], (states, actions, viols))

    keys = jax.random.split(key, cfg.n_candidates)
    state, action, viol = best((keys[:cfg.n_first], params, wp_pos, wp_rot, lo, hi))
    if cfg.n_first < cfg.n_candidates:
        retry = sparse.sparse_cond_bounded(best, cfg.retry_fraction)
        state2, action2, viol2 = retry(viol > 0.0, (keys[cfg.n_first:], params, wp_pos, wp_rot, lo, hi),
                                       (state, action, viol))
        # first round feasible -> keep it; else the second round's pick unless it is worse
        use2 = (viol > 0.0) & ((viol2 <= 0.0) | (viol2 < viol))
        state, action, viol = jax.tree_util.tree_map(lambda b, a: jnp.where(use2, b, a),
                                                     (state2, action2, viol2), (state, action, viol))
    return SeedResult(state=state, action=action, feasible=viol <= 0.0, is_hdss=jnp.array(True))


def hover_seed(key, params: DynamicsParams, workspace_lo, workspace_hi) -> SeedResult:
    """Hover at a uniformly random workspace position: upright, at rest, payload ``l`` below
    (the quadrotor's height is drawn in ``[lo_z + l, hi_z]`` so the payload is inside too)."""
    lo = jnp.asarray(workspace_lo, jnp.float32)
    hi = jnp.asarray(workspace_hi, jnp.float32)
    lo = lo.at[2].add(params.l)
    x_q = jax.random.uniform(key, (3,), minval=lo, maxval=hi)
    state = dynamics.hover_state(params, x_q)
    action = dynamics.hover_action(params)
    return SeedResult(state=state, action=action, feasible=jnp.array(True), is_hdss=jnp.array(False))


def composite_seed(key, params: DynamicsParams, wp_pos, wp_rot, cfg: HDSSConfig, workspace_lo, workspace_hi) -> SeedResult:
    """HDSS seed with probability ``cfg.hdss_fraction``, else hover at a random workspace
    position; an HDSS draw with no feasible candidate falls back to hover. One draw, jit-safe."""
    k_mix, k_hdss, k_hover = jax.random.split(key, 3)
    hover = hover_seed(k_hover, params, workspace_lo, workspace_hi)
    if cfg.hdss_fraction <= 0.0:  # static config: the "w/o HDSS" baseline skips the seeding
        return hover
    hd = seed_state(k_hdss, params, wp_pos, wp_rot, cfg, workspace_lo, workspace_hi)
    use = (jax.random.uniform(k_mix) < cfg.hdss_fraction) & hd.feasible
    out = jax.tree_util.tree_map(lambda a, b: jnp.where(use, a, b), hd, hover)
    return out.replace(is_hdss=use, feasible=jnp.where(use, hd.feasible, True))
