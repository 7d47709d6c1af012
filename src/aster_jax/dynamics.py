"""Hybrid taut/slack dynamics of a quadrotor carrying a cable-suspended payload.

Owns the physics of ONE system (quadrotor + massless inextensible cable + point-mass
payload) as pure functions on typed pytrees. Callers ``jax.vmap`` it (the environment does,
once). It must not know about rewards, waypoints or policies.

Public API
----------
``DynamicsParams``            physical constants (paper Table I names, SI units) + model choices
``DynamicsParams.nominal()``  the paper's vehicle
``randomize(key, params, spread)``  per-environment domain randomisation (jit-safe)
``SystemState``               state pytree (positions, velocities, attitude, rates, thrust, phase)
``make_state(params, ...)``   consistent state from positions/velocities (cable phase derived)
``hover_state(params, x_q)``  upright, at rest, payload straight below, hover thrust
``action_to_command(params, a)``  normalised action [-1,1]^4 -> (T_cmd [N], omega_cmd [rad/s])
``step(params, state, action)``   one 0.01 s control step through the rate loop (SPEC §5)
``step_force(params, state, thrust, moment)``  one control step from thrust [N] and body
                                  moment [N m] held over the step (no rate loop, no motor lag)
``tension(state)``, ``cable_phase(state)``, ``constraint_error(params, state)``,
``rotation(state)``, ``payload_in_body(state)``, ``hover_thrust(params)``,
``mechanical_energy(params, state)``  diagnostics for rewards, logging and tests

Model
-----
Bodies are integrated in maximal coordinates (both positions and velocities), with the cable
as a unilateral distance constraint ``|x_l - x_q| <= l`` (SPEC §3):

* taut: the tension that keeps ``|x_l - x_q| = l`` at the acceleration level is
  ``tau = mu (rho . (a_l_free - a_q_free) + |w_perp|^2 / l)`` with ``mu = m_q m_l / (m_q + m_l)``,
  ``w`` the relative velocity and ``a_*_free`` the accelerations without the cable. Without
  drag this is exactly the paper's ``tau = m_l/(m_q+m_l) (m_q l |rho_dot|^2 - rho . f)`` with
  ``f`` along ``-rho`` positive (the paper's sign: tension pulls the payload toward the
  quadrotor). The cable goes slack when ``tau <= 0``.
* slack: both bodies fly freely (payload ballistic).
* re-tautening: when ``|x_l - x_q| >= l`` while separating, an impulse along ``rho`` removes
  (restitution ``e = 0``) or reverses by ``e`` the separating relative velocity; total linear
  momentum is conserved exactly because the impulse acts equally and oppositely.
* integration is RATTLE (velocity Verlet with the unilateral constraint): a drift that would
  stretch the cable is projected back (SHAKE, mass-weighted so the centre of mass does not
  move) and a separating radial relative velocity at full length is removed by the same
  momentum-conserving impulse. The cable is taut in a substep iff this constraint acted, so
  ``tension = 0`` exactly when slack, and the acceleration-level tension formula above is
  what the impulses reproduce to O(h^2) (used in the tests as an independent check).

Integration: ``n_substeps`` RATTLE substeps per 0.01 s control step (free accelerations held
over a substep, so ballistic flight is exact; symplectic while taut, so no energy drift); attitude as a unit quaternion advanced by the exact exponential of the body rate, so
``R`` is orthonormal to rounding at all times.

Flight stack (modelled, constants chosen here, not given by the paper): collective thrust
with a first-order motor lag ``tau_thrust``; a body-rate loop that commands the moment
``M = I (omega_cmd - omega) / tau_rate + omega x I omega`` (a first-order rate response with
time constant ``tau_rate``), saturated at ``moment_max``; linear drag on the quadrotor.

Switching is data (``jnp.where``), never Python control flow on traced values.
"""

from __future__ import annotations

from typing import Mapping

import jax
import jax.numpy as jnp
from flax import struct

from aster_jax import so3, vehicle
from aster_jax.vehicle import GRAVITY  # noqa: F401 (dynamics.GRAVITY)

_EPS = 1e-9


@struct.dataclass
class DynamicsParams:
    """Physical constants of one system. All SI units. Field names follow the paper."""

    m_q: jax.Array  # ()  kg     quadrotor mass (paper: 315 g)
    m_l: jax.Array  # ()  kg     payload mass (paper: 35 g)
    l: jax.Array  # ()  m      cable length (paper: 0.4 m)
    T_max: jax.Array  # ()  N      maximal collective thrust (3.5 x weight of quadrotor + payload)
    omega_max: jax.Array  # (3,) rad/s  body-rate command limits (paper: [10, 10, 3])
    inertia: jax.Array  # (3,) kg m^2 diagonal inertia of the quadrotor (chosen)
    tau_rate: jax.Array  # (3,) s   rate-loop time constant per axis (chosen)
    moment_max: jax.Array  # (3,) N m  moment saturation of the rate loop (chosen)
    tau_thrust: jax.Array  # ()  s      motor/thrust first-order lag (chosen)
    drag_q: jax.Array  # ()  N s/m  linear drag on the quadrotor (chosen)
    drag_l: jax.Array  # ()  N s/m  linear drag on the payload (chosen; 0 = ballistic)
    restitution: jax.Array  # ()  -  cable re-tautening restitution e (0 = inelastic)
    g: jax.Array  # ()  m/s^2  gravity magnitude
    dt: float = struct.field(pytree_node=False, default=0.01)  # s, control step (100 Hz)
    n_substeps: int = struct.field(pytree_node=False, default=4)  # integration substeps

    @classmethod
    def nominal(cls, **overrides) -> "DynamicsParams":
        """The paper's vehicle (Table I) with this project's documented model choices
        (``vehicle.NOMINAL``, where they are explained), with ``overrides`` (checked by
        ``vehicle.check_overrides``: a ``ValueError`` names a bad field)."""
        values = {**vehicle.NOMINAL, **vehicle.STATIC, **vehicle.check_overrides(overrides)}
        static = {k: values.pop(k) for k in vehicle.STATIC}
        return cls(**{k: jnp.asarray(v, dtype=jnp.float32) for k, v in values.items()}, **static)

    @property
    def dt_sub(self) -> float:
        return self.dt / self.n_substeps


# Fields that may be randomised, with the default relative half-widths (training: +-20 %).
DEFAULT_SPREAD: Mapping[str, float] = {"m_l": 0.2, "l": 0.2}


def randomize(key: jax.Array, params: DynamicsParams, spread: Mapping[str, float] = DEFAULT_SPREAD) -> DynamicsParams:
    """Draw one system's parameters: each named field scaled by ``U(1 - s, 1 + s)``.

    ``spread`` maps field names to relative half-widths (e.g. ``{"m_l": 0.2, "l": 0.2}``);
    it is static (a Python mapping), the draw itself runs inside jit/vmap.
    """
    fields = sorted(spread)
    for name in fields:
        if not hasattr(params, name) or name in ("dt", "n_substeps"):
            raise ValueError(f"cannot randomise unknown or static field {name!r}")
        if not 0.0 <= spread[name] < 1.0:
            raise ValueError(f"spread for {name!r} must be in [0, 1), got {spread[name]}")
    keys = jax.random.split(key, max(len(fields), 1))
    updates = {}
    for k, name in zip(keys, fields):
        nominal = getattr(params, name)
        s = spread[name]
        scale = jax.random.uniform(k, jnp.shape(nominal), minval=1.0 - s, maxval=1.0 + s)
        updates[name] = nominal * scale
    return params.replace(**updates)


@struct.dataclass
class SystemState:
    """State of one quadrotor-cable-payload system. World frame W is z-up."""

    x_q: jax.Array  # (3,) m      quadrotor position, world
    v_q: jax.Array  # (3,) m/s    quadrotor velocity, world
    quat: jax.Array  # (4,) -     attitude R_B^W as unit quaternion (w, x, y, z)
    omega: jax.Array  # (3,) rad/s body rates, body frame
    thrust: jax.Array  # ()  N     actual collective thrust (motor state)
    x_l: jax.Array  # (3,) m      payload position, world
    v_l: jax.Array  # (3,) m/s    payload velocity, world
    taut: jax.Array  # ()  bool   cable phase: True = taut, False = slack
    tension: jax.Array  # () N    mean cable tension over the last control step (impulse / dt)


# ----------------------------------------------------------------------------- constructors


def hover_thrust(params: DynamicsParams) -> jax.Array:
    """Collective thrust (N) that holds the system at rest: (m_q + m_l) g."""
    return (params.m_q + params.m_l) * params.g


def make_state(
    params: DynamicsParams,
    x_q,
    x_l=None,
    v_q=None,
    v_l=None,
    quat=None,
    omega=None,
    thrust=None,
) -> SystemState:
    """Build a consistent state from positions and velocities (jit-safe).

    Defaults: payload hanging ``l`` below the quadrotor, at rest, upright, zero rates, hover
    thrust. The cable phase is derived: taut when ``|x_l - x_q| >= l`` (within 1e-6 m) and
    the bodies are not closing in (a payload thrown toward the quadrotor starts slack); a
    payload placed beyond the cable length is projected onto the sphere of radius ``l``, and
    a separating radial relative velocity at full length is removed (momentum-conserving),
    so the returned state satisfies the constraint.
    """
    f32 = lambda v: jnp.asarray(v, dtype=jnp.float32)  # noqa: E731
    x_q = f32(x_q)
    zero3 = jnp.zeros(3, jnp.float32)
    x_l = x_q - jnp.array([0.0, 0.0, 1.0]) * params.l if x_l is None else f32(x_l)
    v_q = zero3 if v_q is None else f32(v_q)
    v_l = v_q if v_l is None else f32(v_l)
    quat = jnp.array([1.0, 0.0, 0.0, 0.0]) if quat is None else so3.quat_normalize(f32(quat))
    omega = zero3 if omega is None else f32(omega)
    thrust = hover_thrust(params) if thrust is None else f32(thrust)
    d = x_l - x_q
    dist = jnp.sqrt(jnp.sum(d * d) + _EPS * _EPS)
    rho = d / dist
    at_length = dist >= params.l - 1e-6
    x_q, x_l = _project_positions(params, x_q, x_l, rho, dist, at_length)
    w_r = jnp.dot(v_l - v_q, rho)
    taut = at_length & (w_r > -1e-3)
    v_q, v_l = _radial_impulse(params, v_q, v_l, rho, jnp.where(at_length & (w_r > 0.0), w_r, 0.0))
    return SystemState(
        x_q=x_q, v_q=v_q, quat=quat, omega=omega, thrust=thrust, x_l=x_l, v_l=v_l,
        taut=taut, tension=jnp.zeros((), jnp.float32),
    )


def hover_action(params: DynamicsParams) -> jax.Array:
    """(4,) the action that commands the hover thrust and zero body rates."""
    return command_to_action(params, hover_thrust(params), jnp.zeros(3))


def hover_state(params: DynamicsParams, x_q) -> SystemState:
    """Upright, at rest, payload straight below at distance ``l``, hover thrust."""
    return make_state(params, x_q)


# ----------------------------------------------------------------------------- diagnostics


def rotation(state: SystemState) -> jax.Array:
    """R_B^W (3, 3)."""
    return so3.quat_to_rot(state.quat)


def tension(state: SystemState) -> jax.Array:
    """Mean cable tension (N) over the last control step (constraint impulse / dt, so a
    re-tautening shows as a spike); 0 when slack throughout."""
    return state.tension


def cable_phase(state: SystemState) -> jax.Array:
    """True when the cable is taut."""
    return state.taut


def constraint_error(params: DynamicsParams, state: SystemState) -> jax.Array:
    """``|x_l - x_q| - l`` (m): 0 while taut, negative while slack, never > 0 by design."""
    d = state.x_l - state.x_q
    return jnp.sqrt(jnp.sum(d * d)) - params.l


def payload_in_body(state: SystemState) -> jax.Array:
    """``x_l^B = R^T (x_l - x_q)`` (3,) m; its z > 0 means the payload is above the rotors."""
    return rotation(state).T @ (state.x_l - state.x_q)


def mechanical_energy(params: DynamicsParams, state: SystemState) -> jax.Array:
    """Translational kinetic + rotational kinetic + gravitational potential energy (J)."""
    kin = 0.5 * params.m_q * jnp.sum(state.v_q**2) + 0.5 * params.m_l * jnp.sum(state.v_l**2)
    rot = 0.5 * jnp.sum(params.inertia * state.omega**2)
    pot = params.g * (params.m_q * state.x_q[2] + params.m_l * state.x_l[2])
    return kin + rot + pot


# ----------------------------------------------------------------------------- physics


def _project_positions(params, x_q, x_l, rho, dist, active):
    """Move both bodies along rho (centre of mass fixed) so that |x_l - x_q| = l where active."""
    m_tot = params.m_q + params.m_l
    excess = jnp.where(active, dist - params.l, 0.0)
    x_q = x_q + (params.m_l / m_tot) * excess * rho
    x_l = x_l - (params.m_q / m_tot) * excess * rho
    return x_q, x_l


def _radial_impulse(params, v_q, v_l, rho, dv):
    """Equal and opposite impulse along rho that lowers the radial relative speed by dv."""
    m_tot = params.m_q + params.m_l
    v_q = v_q + (params.m_l / m_tot) * dv * rho
    v_l = v_l - (params.m_q / m_tot) * dv * rho
    return v_q, v_l


def _substep(params: DynamicsParams, state: SystemState, thrust: jax.Array, moment: jax.Array) -> SystemState:
    """Advance one substep of length ``params.dt_sub`` with thrust (N) and body moment (N m).

    Translation is RATTLE (velocity Verlet with the cable as a unilateral distance
    constraint): kick, drift, project positions if the drift would stretch the cable (SHAKE,
    along the old cable direction), kick, then remove a separating radial relative velocity
    at full length. Symplectic while taut (no energy drift), exact in ballistic flight.
    """
    h = params.dt_sub
    m_q, m_l = params.m_q, params.m_l
    m_tot = m_q + m_l
    mu = m_q * m_l / m_tot
    g_vec = jnp.array([0.0, 0.0, -1.0]) * params.g
    R = so3.quat_to_rot(state.quat)
    f = R[:, 2] * thrust  # thrust force, world

    # Accelerations without the cable (held over the substep).
    a_q = g_vec + (f - params.drag_q * state.v_q) / m_q
    a_l = g_vec - (params.drag_l / m_l) * state.v_l

    # Kick + drift without the cable.
    v_q = state.v_q + (0.5 * h) * a_q
    v_l = state.v_l + (0.5 * h) * a_l
    x_q = state.x_q + h * v_q
    x_l = state.x_l + h * v_l

    # Position constraint: if the drift stretched the cable, shorten it along the old cable
    # direction rho0 (SHAKE: solve |u - s rho0| = l for the smaller root s >= 0), moving both
    # bodies so that the centre of mass is unchanged; the same impulse enters the velocities.
    # The drift is taken in relative coordinates from the old separation clamped to l, so that
    # float rounding of the absolute positions (ulp ~5e-7 m at 5 m) is corrected in position
    # only (by the exact projection below) and never turns into a velocity impulse s / h.
    d0 = state.x_l - state.x_q
    n0 = jnp.sqrt(jnp.sum(d0 * d0) + _EPS * _EPS)
    rho0 = d0 / n0
    u = d0 * jnp.minimum(1.0, params.l / n0) + h * (v_l - v_q)
    uu = jnp.sum(u * u)
    u_norm = jnp.sqrt(uu + _EPS * _EPS)
    over = uu > params.l * params.l
    uc = jnp.dot(u, rho0)
    disc = uc * uc - (uu - params.l * params.l)
    solvable = disc >= 0.0
    direction = jnp.where(solvable, rho0, u / u_norm)
    s = jnp.where(solvable, uc - jnp.sqrt(jnp.maximum(disc, 0.0)), u_norm - params.l)
    s = jnp.where(over, s, 0.0)
    x_q = x_q + (m_l / m_tot) * s * direction
    x_l = x_l - (m_q / m_tot) * s * direction
    v_q = v_q + (m_l / m_tot) * (s / h) * direction
    v_l = v_l - (m_q / m_tot) * (s / h) * direction

    # Attitude (second order): midpoint rule for Euler's equation, then the exact exponential
    # map of the mean rate over the substep.
    I = params.inertia
    omega_dot = lambda w: (moment - jnp.cross(w, I * w)) / I  # noqa: E731
    omega = state.omega + h * omega_dot(state.omega + (0.5 * h) * omega_dot(state.omega))
    quat = so3.quat_normalize(so3.quat_mul(state.quat, so3.quat_exp((0.5 * h) * (state.omega + omega))))

    # Second kick, with the thrust along the end-of-substep body z (second order in h).
    a_q = a_q + (so3.quat_to_rot(quat)[:, 2] - R[:, 2]) * (thrust / m_q)
    v_q = v_q + (0.5 * h) * a_q
    v_l = v_l + (0.5 * h) * a_l

    # Velocity constraint at full length: remove a separating radial relative velocity.
    # Re-tautening (slack before this substep) is an impact with restitution e.
    d = x_l - x_q
    dist = jnp.sqrt(jnp.sum(d * d) + _EPS * _EPS)
    rho = d / dist
    w_r = jnp.dot(v_l - v_q, rho)
    impact = over & ~state.taut
    e = jnp.where(impact, params.restitution, 0.0)
    dv = jnp.where(over & (w_r > 0.0), (1.0 + e) * w_r, 0.0)
    v_q, v_l = _radial_impulse(params, v_q, v_l, rho, dv)
    # Phase: taut when at full length and not closing in (a straight cable at zero tension, as
    # in free fall together, counts as taut; after a bouncy impact it is slack).
    taut = (over | (dist >= params.l - 1e-5)) & (w_r - dv > -1e-3)
    # Exact length while taut (removes float rounding of the positions).
    x_q, x_l = _project_positions(params, x_q, x_l, rho, dist, taut | over)
    # Mean tension over the substep: the payload's constraint impulse along rho0/rho, / h.
    ten = mu * (s / h + dv) / h

    return SystemState(
        x_q=x_q, v_q=v_q, quat=quat, omega=omega, thrust=thrust, x_l=x_l, v_l=v_l,
        taut=taut, tension=ten,
    )


def step_force(params: DynamicsParams, state: SystemState, thrust, moment) -> SystemState:
    """One control step (``params.dt``) with collective thrust (N, along body z) and body
    moment (N m, body frame) held constant; no rate loop, no motor lag, no saturation."""
    thrust = jnp.asarray(thrust, jnp.float32)
    moment = jnp.asarray(moment, jnp.float32)

    def body(s, _):
        s = _substep(params, s, thrust, moment)
        return s, s.tension

    state, ten = jax.lax.scan(body, state, None, length=params.n_substeps)
    return state.replace(tension=jnp.mean(ten))


def action_to_command(params: DynamicsParams, action: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Normalised action in [-1, 1]^4 (clipped) -> (T_cmd [N], omega_cmd [rad/s], body)."""
    a = jnp.clip(jnp.nan_to_num(action), -1.0, 1.0)
    return 0.5 * (a[0] + 1.0) * params.T_max, a[1:] * params.omega_max


def command_to_action(params: DynamicsParams, thrust_cmd, omega_cmd) -> jax.Array:
    """Inverse of ``action_to_command`` (not clipped)."""
    return jnp.concatenate([jnp.atleast_1d(2.0 * thrust_cmd / params.T_max - 1.0), omega_cmd / params.omega_max])


def rate_loop_moment(params: DynamicsParams, omega: jax.Array, omega_cmd: jax.Array) -> jax.Array:
    """Body moment (N m) of the modelled rate loop: first-order rate response, saturated."""
    I = params.inertia
    m = I * (omega_cmd - omega) / params.tau_rate + jnp.cross(omega, I * omega)
    return jnp.clip(m, -params.moment_max, params.moment_max)


def step(params: DynamicsParams, state: SystemState, action: jax.Array) -> SystemState:
    """One 0.01 s control step from a normalised action (SPEC §5) through the flight stack.

    Each substep: motor lag on the thrust, rate-loop moment, then the same ``_substep``
    physics that ``step_force`` uses.
    """
    thrust_cmd, omega_cmd = action_to_command(params, action)
    alpha = 1.0 - jnp.exp(-params.dt_sub / params.tau_thrust)

    def body(s, _):
        thrust = s.thrust + alpha * (thrust_cmd - s.thrust)
        moment = rate_loop_moment(params, s.omega, omega_cmd)
        s = _substep(params, s, thrust, moment)
        return s, s.tension

    state, ten = jax.lax.scan(body, state, None, length=params.n_substeps)
    return state.replace(tension=jnp.mean(ten))
