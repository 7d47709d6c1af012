"""Physics acceptance tests for aster_jax.dynamics, each checked against a hand calculation."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from aster_jax import dynamics as dyn
from aster_jax import so3

P = dyn.DynamicsParams.nominal()
P_NODRAG = dyn.DynamicsParams.nominal(drag_q=0.0, drag_l=0.0)
G = np.array([0.0, 0.0, -9.81])


def rollout_actions(params, state, actions):
    """Scan dynamics.step over actions (T, 4); returns the stacked states (T, ...)."""

    def body(s, a):
        s = dyn.step(params, s, a)
        return s, s

    return jax.lax.scan(body, state, actions)[1]


def rollout_force(params, state, thrust, moment, n):
    def body(s, _):
        s = dyn.step_force(params, s, thrust, moment)
        return s, s

    return jax.lax.scan(body, state, None, length=n)[1]


rollout_actions = jax.jit(rollout_actions)
rollout_force = jax.jit(rollout_force, static_argnums=4)


def test_action_mapping_matches_paper_formula():
    T, w = dyn.action_to_command(P, jnp.array([0.0, 0.5, -1.0, 1.0]))
    assert float(T) == pytest.approx(0.5 * 3.5 * 9.81 * 0.35, rel=1e-6)
    np.testing.assert_allclose(w, [5.0, -10.0, 3.0], rtol=1e-6)
    # out-of-range and NaN actions are clipped / zeroed, never propagated
    T, w = dyn.action_to_command(P, jnp.array([3.0, jnp.nan, -7.0, 0.0]))
    assert float(T) == pytest.approx(float(P.T_max))
    np.testing.assert_allclose(w, [0.0, -10.0, 0.0])
    a = dyn.command_to_action(P, jnp.float32(4.0), jnp.array([1.0, 2.0, 3.0]))
    T2, w2 = dyn.action_to_command(P, a)
    assert float(T2) == pytest.approx(4.0, rel=1e-6)
    np.testing.assert_allclose(w2, [1.0, 2.0, 3.0], rtol=1e-6)


def test_hover_stays_put_and_tension_is_payload_weight():
    s0 = dyn.hover_state(P, [1.0, -2.0, 3.0])
    a_hover = dyn.command_to_action(P, dyn.hover_thrust(P), jnp.zeros(3))
    traj = rollout_actions(P, s0, jnp.tile(a_hover, (500, 1)))  # 5 s
    drift = np.max(np.linalg.norm(np.asarray(traj.x_q) - np.asarray(s0.x_q), axis=1))
    assert drift < 1e-3
    np.testing.assert_allclose(traj.tension[-1], 0.035 * 9.81, rtol=1e-5)
    assert bool(jnp.all(traj.taut))


def test_taut_constraint_holds_under_aggressive_random_commands():
    key_thrust, key_rates, key_cut = jax.random.split(jax.random.PRNGKey(0), 3)
    n = 1000  # 10 s
    a_hover = float(dyn.command_to_action(P, dyn.hover_thrust(P), jnp.zeros(3))[0])
    thrust = jnp.clip(a_hover + 0.35 * jax.random.normal(key_thrust, (n, 1)), -1, 1)
    # one command in four cuts the motors: free fall, then the cable snaps taut again
    thrust = jnp.where(jax.random.uniform(key_cut, (n, 1)) < 0.25, -1.0, thrust)
    rates = jax.random.uniform(key_rates, (n, 3), minval=-1.0, maxval=1.0)
    # hold each random command for 0.1 s so that rates build up (aggressive swings)
    actions = jnp.repeat(jnp.concatenate([thrust, rates], 1)[::10], 10, axis=0)
    traj = rollout_actions(P, dyn.hover_state(P, [0.0, 0.0, 3.0]), actions)
    err = np.asarray(jax.vmap(lambda s: dyn.constraint_error(P, s))(traj))
    taut = np.asarray(traj.taut)
    assert taut.mean() > 0.3 and (~taut).mean() > 0.001, "test must exercise both phases"
    assert np.max(np.abs(err[taut])) < 1e-4
    assert np.max(err) < 1e-4  # never stretched, in any phase
    assert np.all(np.isfinite(np.asarray(traj.x_q)))


def test_zero_thrust_from_rest_both_bodies_fall_together():
    s0 = dyn.hover_state(P_NODRAG, [0.0, 0.0, 5.0])
    traj = rollout_force(P_NODRAG, s0, 0.0, jnp.zeros(3), 60)  # 0.6 s
    t = 0.01 * np.arange(1, 61)
    expect_q = np.asarray(s0.x_q) + 0.5 * np.outer(t**2, G)
    # float32: positions near 5 m carry ulp 4.8e-7 m; 240 substeps of rounding stay < 1e-4 m
    np.testing.assert_allclose(traj.x_q, expect_q, atol=1e-4)
    np.testing.assert_allclose(traj.x_l - traj.x_q, np.tile(s0.x_l - s0.x_q, (60, 1)), atol=1e-4)
    np.testing.assert_allclose(traj.tension, 0.0, atol=1e-6)


def test_quadrotor_driven_toward_payload_goes_slack_and_payload_is_ballistic():
    # Quadrotor upside down (thrust axis = -z_W) pushes itself down onto its payload.
    inverted = so3.rot_to_quat(so3.rot_x(jnp.pi))
    v_l0 = np.array([0.3, -0.2, 0.5])
    s0 = dyn.make_state(P_NODRAG, [0.0, 0.0, 5.0], quat=inverted, v_q=[0.3, -0.2, 0.5], v_l=v_l0)
    traj = rollout_force(P_NODRAG, s0, 3.0, jnp.zeros(3), 40)  # 0.4 s
    assert not np.any(np.asarray(traj.taut)[1:]), "cable must be slack"
    t = 0.01 * np.arange(1, 41)
    expect_l = np.asarray(s0.x_l) + np.outer(t, v_l0) + 0.5 * np.outer(t**2, G)
    np.testing.assert_allclose(traj.x_l, expect_l, atol=2e-5)
    np.testing.assert_allclose(traj.v_l, v_l0 + np.outer(t, G), atol=2e-5)
    # the quadrotor accelerates at g + T/m_q downward: also a parabola
    a_q = G + np.array([0, 0, -3.0 / 0.315])
    expect_q = np.asarray(s0.x_q) + np.outer(t, s0.v_q) + 0.5 * np.outer(t**2, a_q)
    np.testing.assert_allclose(traj.x_q, expect_q, atol=5e-5)


def _snap_state(params):
    """Slack state: payload 1 cm inside the sphere, flying apart at 2 m/s along the cable."""
    d = np.array([0.3, 0.1, -0.25])
    d = d / np.linalg.norm(d) * (float(params.l) - 0.01)
    return dyn.make_state(params, [0.0, 0.0, 4.0], x_l=np.array([0.0, 0.0, 4.0]) + d,
                          v_q=[0.5, 0.0, 1.0], v_l=np.array([0.5, 0.0, 1.0]) + 2.0 * d / np.linalg.norm(d)), d


def test_retautening_conserves_momentum_and_kills_separating_velocity():
    s0, d = _snap_state(P_NODRAG)
    assert not bool(s0.taut)
    s1 = jax.jit(dyn.step_force)(P_NODRAG, s0, 0.0, jnp.zeros(3))
    m_q, m_l = 0.315, 0.035
    p0 = m_q * np.asarray(s0.v_q) + m_l * np.asarray(s0.v_l)
    p1 = m_q * np.asarray(s1.v_q) + m_l * np.asarray(s1.v_l)
    p1_expected = p0 + (m_q + m_l) * G * 0.01  # only gravity acts from outside
    assert np.linalg.norm(p1 - p1_expected) / np.linalg.norm(p0) < 1e-6
    rho = np.asarray(s1.x_l - s1.x_q) / float(P.l)
    assert abs(np.dot(np.asarray(s1.v_l - s1.v_q), rho)) < 1e-5
    assert bool(s1.taut)
    assert abs(float(dyn.constraint_error(P_NODRAG, s1))) < 1e-5
    # the impact is inelastic: the mechanical energy lost is that of the radial relative
    # motion, 0.5 mu w_r^2 with w_r = 2 m/s (gravity alone does work, through the potential)
    mu = m_q * m_l / (m_q + m_l)
    lost = float(dyn.mechanical_energy(P_NODRAG, s0) - dyn.mechanical_energy(P_NODRAG, s1))
    assert lost == pytest.approx(0.5 * mu * 2.0**2, rel=1e-3)


def test_retautening_with_restitution_reverses_radial_velocity():
    params = dyn.DynamicsParams.nominal(drag_q=0.0, drag_l=0.0, restitution=0.5, n_substeps=40)
    s0, _ = _snap_state(params)
    # 1 cm gap at 2 m/s closes within the first 0.25 ms substep; step once (0.01 s)
    s1 = jax.jit(dyn.step_force)(params, s0, 0.0, jnp.zeros(3))
    rho = np.asarray(s1.x_l - s1.x_q)
    rho = rho / np.linalg.norm(rho)
    w_r = float(np.dot(np.asarray(s1.v_l - s1.v_q), rho))
    assert w_r == pytest.approx(-1.0, abs=0.05)  # -e * 2 m/s, bouncing back in
    assert not bool(s1.taut)


def test_taut_pendulum_conserves_energy_and_has_the_pendulum_period():
    # A very heavy quadrotor holding hover thrust is a fixed pivot: a true pendulum.
    params = dyn.DynamicsParams.nominal(m_q=1.0e3, drag_q=0.0, drag_l=0.0)
    theta0 = 0.3
    pivot = np.array([0.0, 0.0, 5.0])
    x_l = pivot + 0.4 * np.array([np.sin(theta0), 0.0, -np.cos(theta0)])
    s0 = dyn.make_state(params, pivot, x_l=x_l)
    traj = rollout_force(params, s0, dyn.hover_thrust(params), jnp.zeros(3), 500)  # 5 s
    m_l, g = 0.035, 9.81
    energy = 0.5 * m_l * np.sum(np.asarray(traj.v_l) ** 2, 1) + m_l * g * np.asarray(traj.x_l[:, 2])
    e0 = m_l * g * x_l[2]
    swing = m_l * g * 0.4 * (1 - np.cos(theta0))  # energy of the swing itself
    assert np.max(np.abs(energy - e0)) < 0.005 * swing
    # period from zero crossings of the horizontal payload offset
    x = np.asarray(traj.x_l[:, 0])
    crossings = np.where(np.diff(np.sign(x)) != 0)[0]
    period = 2 * 0.01 * np.mean(np.diff(crossings))
    expected = 2 * np.pi * math.sqrt(0.4 / g) * (1 + theta0**2 / 16)
    assert period == pytest.approx(expected, rel=0.01)


def test_swinging_dumbbell_in_free_fall_conserves_energy():
    # No thrust: total mechanical energy of the two bodies is conserved (tension does no net work).
    s0 = dyn.make_state(P_NODRAG, [0.0, 0.0, 50.0], x_l=[0.4, 0.0, 50.0], v_q=[0.0, -0.1, 0.0], v_l=[0.0, 2.5, 0.0])
    traj = rollout_force(P_NODRAG, s0, 0.0, jnp.zeros(3), 500)
    m_q, m_l = 0.315, 0.035
    mu = m_q * m_l / (m_q + m_l)
    w = np.asarray(traj.v_l - traj.v_q)
    rel_ke = 0.5 * mu * np.sum(w**2, 1)  # CoM motion is exactly ballistic; swing energy:
    assert np.max(np.abs(rel_ke - rel_ke[0])) < 0.005 * rel_ke[0]
    assert np.all(np.asarray(traj.taut)) and np.all(np.asarray(traj.tension) > 0)
    # tension of a rotating dumbbell: mu |w|^2 / l
    np.testing.assert_allclose(traj.tension, mu * np.sum(w**2, 1) / 0.4, rtol=2e-2)


def test_rate_loop_is_a_first_order_response():
    s0 = dyn.hover_state(P, [0.0, 0.0, 3.0])
    a = dyn.command_to_action(P, dyn.hover_thrust(P), jnp.array([2.0, 0.0, 0.0]))
    traj = rollout_actions(P, s0, jnp.tile(a, (10, 1)))
    # after 0.025 s = tau_rate (step index 2 ends at t=0.03): omega = 2 (1 - exp(-t/tau))
    t = 0.03
    assert float(traj.omega[2, 0]) == pytest.approx(2.0 * (1 - math.exp(-t / 0.025)), rel=0.06)


def test_attitude_stays_orthonormal_at_maximal_rates():
    s0 = dyn.hover_state(P, [0.0, 0.0, 3.0])
    traj = rollout_actions(P, s0, jnp.tile(jnp.array([0.0, 1.0, 1.0, 1.0]), (10_000, 1)))
    R = jax.vmap(so3.quat_to_rot)(traj.quat)
    err = jnp.max(jnp.abs(jnp.einsum("tji,tjk->tik", R, R) - jnp.eye(3)))
    assert float(err) < 1e-5
    np.testing.assert_allclose(traj.omega[-1], [10.0, 10.0, 3.0], rtol=1e-3)


def test_million_random_steps_stay_finite():
    n_env, n_steps = 4096, 245  # 1.0e6 env-steps
    states = jax.vmap(lambda x: dyn.hover_state(P, x))(jnp.zeros((n_env, 3)) + jnp.array([0.0, 0.0, 3.0]))

    @jax.jit
    def run(states, key):
        def body(s, k):
            a = jax.random.uniform(k, (n_env, 4), minval=-1.5, maxval=1.5)
            s = jax.vmap(dyn.step, (None, 0, 0))(P, s, a)
            return s, jnp.all(jnp.isfinite(s.x_q)) & jnp.all(jnp.isfinite(s.x_l)) & jnp.all(jnp.isfinite(s.quat))

        return jax.lax.scan(body, states, jax.random.split(key, n_steps))

    final, ok = run(states, jax.random.PRNGKey(3))
    assert bool(jnp.all(ok))
    assert n_env * n_steps >= 1_000_000


def test_randomize_draws_within_the_spread_per_environment():
    keys = jax.random.split(jax.random.PRNGKey(0), 4000)
    ps = jax.jit(jax.vmap(lambda k: dyn.randomize(k, P)))(keys)
    for name, nominal in (("m_l", 0.035), ("l", 0.4)):
        v = np.asarray(getattr(ps, name))
        assert v.min() >= 0.8 * nominal - 1e-7 and v.max() <= 1.2 * nominal + 1e-7
        assert v.mean() == pytest.approx(nominal, rel=0.01)
        assert v.std() == pytest.approx(0.4 * nominal / math.sqrt(12), rel=0.05)
    np.testing.assert_allclose(ps.m_q, 0.315)  # untouched fields stay nominal
    with pytest.raises(ValueError, match="nope"):
        dyn.randomize(keys[0], P, {"nope": 0.1})
    with pytest.raises(ValueError, match="m_l"):
        dyn.randomize(keys[0], P, {"m_l": 1.5})


def test_make_state_derives_phase_and_projects_onto_cable():
    s = dyn.make_state(P, [0.0, 0.0, 1.0], x_l=[0.0, 0.0, 0.5])  # 0.5 m > l: projected
    assert bool(s.taut)
    assert abs(float(dyn.constraint_error(P, s))) < 1e-6
    s = dyn.make_state(P, [0.0, 0.0, 1.0], x_l=[0.1, 0.0, 0.9])
    assert not bool(s.taut)
    with pytest.raises(ValueError, match="bogus"):
        dyn.DynamicsParams.nominal(bogus=1.0)
