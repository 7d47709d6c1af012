"""MuJoCo as the referee of ``dynamics.step_force`` (SPEC §3: "a real engine is the referee").

The same manoeuvres are flown for 1.2 s (120 control steps of 0.01 s) by our physics (float32,
``n_substeps`` RATTLE substeps per control step, exactly as the environment uses it) and by an
independent MuJoCo model of the same system (``aster_jax.mujoco_model``: two free bodies, the
cable a one-sided tendon limit, float64, semi-implicit Euler at 1e-4 s). Drag is 0 in both.
States are compared at the end of every control step.

Error budget shared by the tolerances below (all measured, see the comments at each one):
* MuJoCo's own discretisation: semi-implicit Euler overshoots a constant acceleration ``a`` by
  ``a h t / 2`` in position and ``~a h`` in velocity; with ``h = 1e-4 s``, ``a = g``, ``t = 1.2 s``
  that is 0.6 mm and 1e-3 m/s (the free-falling dumbbell shows exactly this 0.6 mm).
* MuJoCo's soft cable: it stretches ~0.2 mm during a 2.4 m/s re-tautening (time constant
  2e-4 s) and < 0.04 mm while swinging taut; its overdamped constraint (damping ratio 10) rebounds
  with ~0.2 % of the impact speed (e ~ 0.002 instead of 0), i.e. ~5e-3 m/s.
* Ours: RATTLE is exact in ballistic flight and second order while taut (refining to 16 or 64
  substeps changes the translation by < 0.1 mm); the attitude update is second order (see (d)).
* float32 over 480 substeps at ~1 m: ~1e-5 m. Negligible.

Each manoeuvre also runs our model with a wrong physical constant (payload mass, quadrotor
mass or inertia) and checks that the referee then FAILS it, so the tolerances are tight enough
to catch a modelling error of the size of the training randomisation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from aster_jax import dynamics as dyn
from aster_jax import mujoco_model as mm

N_STEPS = 120  # 1.2 s of 0.01 s control steps (one length for all tests: one compilation)
P = dyn.DynamicsParams.nominal(drag_q=0.0, drag_l=0.0)
M_Q, M_L, L, G = float(P.m_q), float(P.m_l), float(P.l), float(P.g)
HOVER = float(dyn.hover_thrust(P))

# Tolerances for translation-only manoeuvres (a)-(c).
# Positions: MuJoCo Euler bias 0.6 mm + soft-cable stretch 0.2 mm + ours < 0.1 mm, with
# margin for impact timing (our impacts land on 2.5 ms substep boundaries): 2 mm.
TOL_POS = 2.0e-3  # m
# Velocities: MuJoCo Euler bias 1e-3 m/s + its ~5e-3 m/s rebound after an impact: 0.01 m/s.
TOL_VEL = 1.0e-2  # m/s
# Tension (taut swings): both sides report the mean cable force over each control step
# (impulse / 0.01 s). Measured 0.5 mN (pendulum) and 1.8 mN (dumbbell: MuJoCo's soft
# constraint needs a few of its 1e-4 s steps to build the force up from the initial state,
# so its first step's mean is ~1 % low): 5 mN, against 0.2-0.53 N.
TOL_TENSION = 5e-3  # N


@jax.jit
def _ours(params, s0, thrust, moment):
    def body(s, u):
        s = dyn.step_force(params, s, u[0], u[1])
        return s, s

    return jax.lax.scan(body, s0, (thrust, moment))[1]


def _fly(params, s0, thrust, moment):
    tr = _ours(params, s0, jnp.asarray(thrust, jnp.float32), jnp.asarray(moment, jnp.float32))
    return jax.tree.map(np.asarray, tr)


def _referee(s0, thrust, moment):
    return mm.simulate(mm.build_model(P), s0, thrust, moment)


def _attitude_angle(qa, qb):
    """Angle (rad) of the rotation between two (sequences of) quaternions, sign-invariant.

    ``2 atan2(|vec(qa* qb)|, |w(qa* qb)|)`` in float64: accurate at small angles, unlike
    ``2 arccos(|qa . qb|)`` whose float32 rounding alone reads ~5e-4 rad.
    """
    qa = np.asarray(qa, np.float64)
    qb = np.asarray(qb, np.float64)
    qa = qa / np.linalg.norm(qa, axis=-1, keepdims=True)
    qb = qb / np.linalg.norm(qb, axis=-1, keepdims=True)
    aw, av = qa[..., 0], qa[..., 1:]
    bw, bv = qb[..., 0], qb[..., 1:]
    w = aw * bw + np.sum(av * bv, axis=-1)  # real part of conj(qa) * qb
    v = aw[..., None] * bv - bw[..., None] * av - np.cross(av, bv)
    return 2.0 * np.arctan2(np.linalg.norm(v, axis=-1), np.abs(w))


def _errors(ours, ref) -> dict[str, float]:
    """Max over the trajectory of each state error (m, m/s, rad/s, rad)."""
    err = {k: float(np.max(np.linalg.norm(getattr(ours, k) - ref[k], axis=-1))) for k in ("x_q", "x_l", "v_q", "v_l", "omega")}
    err["pos"] = max(err["x_q"], err["x_l"])
    err["vel"] = max(err["v_q"], err["v_l"])
    err["att"] = float(np.max(_attitude_angle(ours.quat, ref["quat"])))
    err["tension"] = float(np.max(np.abs(ours.tension - ref["tension"])))
    return err


def _within(err, tol) -> bool:
    return all(err[k] <= v for k, v in tol.items())


def _report(name, err, tol):
    return f"{name}: " + ", ".join(f"{k} {err[k]:.2e} (tol {v:.1e})" for k, v in tol.items())


ZERO_M = np.zeros((N_STEPS, 3))

# ----------------------------------------------------------------------------- (a) taut

TAUT_CASES = {
    # Pendulum: payload 45 deg off the vertical with a sideways push, hover thrust: a 3-D
    # swing of both bodies (the quadrotor is pulled around by the cable).
    "pendulum": (
        dict(x_q=[0.0, 0.0, 1.0], x_l=[L * np.sin(np.pi / 4), 0.0, 1.0 - L * np.cos(np.pi / 4)], v_l=[0.0, 0.8, 0.0]),
        np.full(N_STEPS, HOVER),
    ),
    # Spinning dumbbell in free fall (no thrust): the tension is purely centripetal
    # (mu |w|^2 / l = 0.2 N at ~4 rad/s); gravity alone must not load the cable.
    "dumbbell": (
        dict(x_q=[0.0, 0.0, 1.0], x_l=[L, 0.0, 1.0], v_l=[0.0, 1.5, 0.5]),
        np.zeros(N_STEPS),
    ),
}


@pytest.mark.parametrize("case", sorted(TAUT_CASES))
def test_taut_swing_matches_mujoco(case):
    kw, thrust = TAUT_CASES[case]
    s0 = dyn.make_state(P, **kw)
    ours = _fly(P, s0, thrust, ZERO_M)
    ref = _referee(s0, thrust, ZERO_M)
    # Both stay taut: ours by its phase flag, MuJoCo by its tendon length (its soft
    # constraint lets it exceed l by < 0.1 mm, never fall short by more than 0.1 mm).
    assert ours.taut.all()
    assert np.all(np.abs(ref["cable_length"] - L) < 1e-4), np.abs(ref["cable_length"] - L).max()
    tol = dict(pos=TOL_POS, vel=TOL_VEL, tension=TOL_TENSION)
    err = _errors(ours, ref)
    assert _within(err, tol), _report(case, err, tol)
    # Sensitivity: a payload 20 % too heavy (the training randomisation) is caught.
    wrong = _errors(_fly(P.replace(m_l=P.m_l * 1.2), s0, thrust, ZERO_M), ref)
    assert not _within(wrong, tol), _report(case + " with m_l * 1.2", wrong, tol)
    # ... and by the tension alone (then off by 0.037 N (dumbbell) and 0.094 N (pendulum)).
    assert wrong["tension"] > 3 * TOL_TENSION, wrong["tension"]


# ----------------------------------------------------------------------------- (b) slack


def test_slack_flight_matches_mujoco():
    """Payload tossed up under a quadrotor that thrusts at 0.1 g while tilting: the cable is
    slack for the whole 1.2 s (the payload rises from 0.15 m below the rotor plane to just
    above it and falls back; distance 0.09-0.29 m), so the payload is ballistic and the
    quadrotor flies freely with a time-varying attitude."""
    c = 0.1 * G  # quadrotor thrust acceleration; relative acceleration of the payload is -c z_B
    s0 = dyn.make_state(P, x_q=[0.0, 0.0, 1.0], x_l=[0.05, 0.0, 0.85], v_q=[0.2, 0.0, 0.0], v_l=[0.3, 0.1, 0.6 * c])
    thrust = np.full(N_STEPS, c * M_Q)
    moment = np.tile([2e-4, -1e-4, 0.0], (N_STEPS, 1))  # slow tumble: (0.6, -0.3, 0) rad/s after 1.2 s
    ours = _fly(P, s0, thrust, moment)
    ref = _referee(s0, thrust, moment)
    assert not ours.taut.any()
    assert np.all(ref["cable_length"] < L - 0.05)
    # Translation tolerance as above (here only MuJoCo's Euler bias acts: ~0.6 mm). Attitude:
    # our second-order (midpoint) rate and mean-rate quaternion update errs by O(h^2): measured
    # 0.03 mrad (a first-order update gave 0.81 mrad): tolerance 0.5 mrad. The rates are
    # exact up to the small gyroscopic term (constant moment, measured 2e-6 rad/s): 3e-4.
    tol = dict(pos=TOL_POS, vel=TOL_VEL, att=5e-4, omega=3e-4)
    err = _errors(ours, ref)
    assert _within(err, tol), _report("slack", err, tol)
    # Sensitivity: the payload's mass plays no role in slack flight, the quadrotor's does:
    # 5 % too heavy changes its thrust acceleration by 0.05 m/s^2, i.e. ~3.5 cm in 1.2 s.
    wrong = _errors(_fly(P.replace(m_q=P.m_q * 1.05), s0, thrust, moment), ref)
    assert not _within(wrong, tol), _report("slack with m_q * 1.05", wrong, tol)


# ----------------------------------------------------------------------------- (c) re-tautening


def _momentum(m_q, m_l, v_q, v_l):
    return m_q * v_q + m_l * v_l


def test_retautening_impact_matches_mujoco():
    """Payload tossed up and sideways under a quadrotor thrusting m_q g: it flies slack for
    ~0.29 s, the cable snaps taut at ~2.2 m/s separating speed, and the system then swings
    taut. Compares the whole 1.2 s, the impact step, the post-impact velocities, the total
    momentum and the energy the impact dissipates (inelastic: 1/2 mu w_r^2, e = 0)."""
    s0 = dyn.make_state(P, x_q=[0.0, 0.0, 1.0], x_l=[0.1, 0.0, 0.95], v_l=[0.5, 0.0, 0.5])
    thrust = np.full(N_STEPS, M_Q * G)
    ours = _fly(P, s0, thrust, ZERO_M)
    ref = _referee(s0, thrust, ZERO_M)

    # Analytic impact: before it both bodies are ballistic (the thrust m_q g cancels the
    # quadrotor's weight), so the payload's relative position is rel0 + w0 t - g t^2 / 2 e_z;
    # the impact time t* is the first root of |rel(t)|^2 = l^2 (a quartic), and an inelastic
    # snap dissipates 1/2 mu w_r^2 with w_r the separating radial speed at t*.
    rel0 = np.asarray(s0.x_l - s0.x_q, float)
    w0 = np.asarray(s0.v_l - s0.v_q, float)
    acc = np.array([0.0, 0.0, -G])
    # |rel0 + w0 t + acc t^2/2|^2 - l^2 as a polynomial in t (highest power first).
    c4, c3 = 0.25 * acc @ acc, w0 @ acc
    c2, c1, c0 = w0 @ w0 + rel0 @ acc, 2 * rel0 @ w0, rel0 @ rel0 - L**2
    roots = np.roots([c4, c3, c2, c1, c0])
    t_star = min(r.real for r in roots if abs(r.imag) < 1e-9 and r.real > 0)
    rel_star = rel0 + w0 * t_star + 0.5 * acc * t_star**2
    w_r = float((w0 + acc * t_star) @ rel_star / L)
    assert w_r > 1.5, w_r  # a real snap, not a graze
    k_star = int(t_star / 0.01)  # index of the control step that contains the impact

    # Impact step: the first control step that ends taut (MuJoCo: tendon at length l).
    k_ours = int(np.argmax(ours.taut))
    k_ref = int(np.argmax(ref["cable_length"] > L - 1e-4))
    assert not ours.taut[:k_ours].any()
    assert k_ours == k_ref == k_star, (k_ours, k_ref, t_star)

    err = _errors(ours, ref)
    tol = dict(pos=TOL_POS, vel=TOL_VEL)
    assert _within(err, tol), _report("re-tautening", err, tol)
    # Post-impact velocities (end of the impact step) within TOL_VEL.
    k = k_ours
    for name in ("v_q", "v_l"):
        np.testing.assert_allclose(getattr(ours, name)[k], ref[name][k], atol=TOL_VEL)

    # The snap as an impulse: both report the mean cable force over each control step, so
    # tension[k] * dt is the impact impulse mu w_r (0.068 N s) plus the ordinary tension
    # (< 0.5 N) over the rest of that step after t* (here 0.5 ms: < 2.5e-4 N s); plus a
    # 2.5e-4 N s margin (0.4 % of the impulse). Measured: 1.6e-4 N s from mu w_r.
    dt = 0.01
    j_ours, j_ref, j_exact = ours.tension[k] * dt, ref["tension"][k] * dt, M_Q * M_L / (M_Q + M_L) * w_r
    assert abs(j_ours - j_exact) < 2.5e-4 + 0.5 * ((k + 1) * dt - t_star), (j_ours, j_exact)
    assert abs(j_ours - j_ref) < 2e-4, (j_ours, j_ref)  # measured 6e-5 N s
    # Elsewhere the mean tensions agree as in (a) (measured 1.4 mN).
    others = np.arange(N_STEPS) != k
    assert np.max(np.abs(ours.tension - ref["tension"])[others]) < TOL_TENSION

    # Linear momentum: the cable impulse is internal, so both must agree with the analytic
    # p0 + (thrust + weight) t (the thrust stays vertical: no moment, no rate).
    t = 0.01 * np.arange(1, N_STEPS + 1)[:, None]
    p0 = _momentum(M_Q, M_L, np.asarray(s0.v_q), np.asarray(s0.v_l))
    p_exact = p0 + t * np.array([0.0, 0.0, M_Q * G - (M_Q + M_L) * G])
    # Ours: impulses equal and opposite, float32 rounding only (~1e-6 kg m/s). MuJoCo: its
    # Euler velocity bias (m_l g h ~ 4e-5 kg m/s) plus the soft impact's spread: 1e-4.
    np.testing.assert_allclose(_momentum(M_Q, M_L, ours.v_q, ours.v_l), p_exact, atol=1e-5)
    np.testing.assert_allclose(_momentum(M_Q, M_L, ref["v_q"], ref["v_l"]), p_exact, atol=1e-4)

    # Energy. With the vertical thrust m_q g doing the work that cancels the quadrotor's
    # weight, E = kinetic + m_l g z_l is conserved except at the impact.
    def energy(x):
        return 0.5 * M_Q * np.sum(x["v_q"] ** 2, -1) + 0.5 * M_L * np.sum(x["v_l"] ** 2, -1) + M_L * G * x["x_l"][..., 2]

    e_ours = energy(dict(v_q=ours.v_q, v_l=ours.v_l, x_l=ours.x_l))
    e_ref = energy(ref)
    mu = M_Q * M_L / (M_Q + M_L)
    loss_analytic = 0.5 * mu * w_r**2
    loss_ours, loss_ref = e_ours[k - 1] - e_ours[k], e_ref[k - 1] - e_ref[k]
    # Measured: analytic 0.07327 J, ours and MuJoCo within 6e-6 J of it. Tolerance 1e-4 J
    # (0.14 % of the loss): ours conserves E to ~3e-6 J away from the impact, MuJoCo drifts
    # ~2e-6 J per control step and its 0.2 % rebound keeps ~(0.002)^2 of the loss.
    assert abs(loss_ours - loss_analytic) < 1e-4, (loss_ours, loss_analytic)
    assert abs(loss_ref - loss_analytic) < 1e-4, (loss_ref, loss_analytic)
    # Away from the impact: ours exact while slack (free accelerations held over a substep)
    # and symplectic while taut (measured 1.5e-7 J and 2.4e-6 J); MuJoCo's Euler drifts
    # ~5e-5 J over the run. Both far below the 0.073 J the impact takes.
    assert np.ptp(e_ours[:k]) < 2e-5 and np.ptp(e_ours[k:]) < 2e-5, (np.ptp(e_ours[:k]), np.ptp(e_ours[k:]))
    assert np.ptp(e_ref[:k]) < 2e-4 and np.ptp(e_ref[k:]) < 2e-4

    # Sensitivity: with a payload 20 % too heavy the impact moves the quadrotor differently.
    wrong = _errors(_fly(P.replace(m_l=P.m_l * 1.2), s0, thrust, ZERO_M), ref)
    assert not _within(wrong, tol), _report("re-tautening with m_l * 1.2", wrong, tol)


# ----------------------------------------------------------------------------- (d) attitude


def test_attitude_manoeuvre_matches_mujoco():
    """Hover thrust with the payload hanging, an initial body rate (1, -0.5, 2) rad/s and
    time-varying body moments up to 2e-3 N m (5 rad/s^2): the quadrotor turns through
    2.75 rad (tilting up to 72 deg, rates up to 2.8 rad/s) while the rotating thrust drags the taut payload around. Checks Euler's
    equations (gyroscopic coupling, I_z != I_x), the quaternion integration and the
    thrust-direction coupling into translation."""
    s0 = dyn.make_state(P, x_q=[0.0, 0.0, 1.0], omega=[1.0, -0.5, 2.0])
    k = np.arange(N_STEPS)
    moment = np.stack([2e-3 * np.sin(0.05 * k), 1e-3 * np.cos(0.07 * k), 3e-4 * np.ones(N_STEPS)], axis=1)
    thrust = np.full(N_STEPS, HOVER)
    ours = _fly(P, s0, thrust, moment)
    ref = _referee(s0, thrust, moment)
    assert ours.taut.all()
    # Our rate update is the midpoint rule, the quaternion is advanced with the mean rate of
    # the substep and the second half-kick uses the end-of-substep thrust axis: second order.
    # Measured: attitude 0.18 mrad, rates 5.6e-4 rad/s, positions 0.46 mm, velocities 1.2e-3
    # m/s (a first-order update gave 4.4 mrad, 0.013 rad/s, 2.6 mm). Tolerances ~3-5x those,
    # positions at the shared MuJoCo budget (2 mm).
    tol = dict(att=1e-3, omega=3e-3, pos=TOL_POS, vel=5e-3)
    err = _errors(ours, ref)
    assert _within(err, tol), _report("attitude", err, tol)
    # Sensitivity: a roll/pitch inertia 10 % too large is caught.
    wrong_inertia = P.inertia * jnp.array([1.1, 1.1, 1.0])
    wrong = _errors(_fly(P.replace(inertia=wrong_inertia), s0, thrust, moment), ref)
    assert not _within(wrong, tol), _report("attitude with I_xy * 1.1", wrong, tol)


# ----------------------------------------------------------------------------- the referee itself


def test_referee_model_is_the_same_system():
    """The MuJoCo model carries our constants, its cable is one-sided, and it hangs still at
    hover thrust (a check of the referee, independent of dynamics.py)."""
    model = mm.build_model(P)
    assert mm.steps_per_control(model) == 100
    np.testing.assert_allclose(model.body_mass[1:], [M_Q, M_L], rtol=1e-6)
    np.testing.assert_allclose(model.body_inertia[1], np.asarray(P.inertia), rtol=1e-6)
    np.testing.assert_allclose(model.tendon_range[0], [0.0, L], rtol=1e-6)
    s0 = dyn.hover_state(P, [0.0, 0.0, 1.0])
    ref = mm.simulate(model, s0, np.full(50, HOVER), np.zeros((50, 3)))
    np.testing.assert_allclose(ref["x_q"][-1], [0.0, 0.0, 1.0], atol=1e-6)
    np.testing.assert_allclose(ref["x_l"][-1], [0.0, 0.0, 1.0 - L], atol=1e-4)  # stretch < 0.1 mm
    # Thrust at m_q g only: the payload's weight is unbalanced, the pair falls at m_l g / m.
    ref = mm.simulate(model, s0, np.full(50, M_Q * G), np.zeros((50, 3)))
    a = -M_L * G / (M_Q + M_L)
    np.testing.assert_allclose(ref["v_q"][-1, 2], a * 0.5, rtol=1e-3)


def test_referee_frames_match_our_conventions():
    """MuJoCo's free-joint rate is body-frame and its site actuators act in the body frame,
    as ``SystemState.omega`` and ``step_force`` assume (checked against so3, not dynamics)."""
    from aster_jax import so3

    model = mm.build_model(P)
    q0 = np.array([np.cos(0.4), np.sin(0.4), 0.0, 0.0])  # 0.8 rad about x
    s0 = dyn.make_state(P, x_q=[0.0, 0.0, 1.0], x_l=[0.0, 0.0, 0.8], quat=q0, omega=[0.0, 0.0, 3.0])
    # Torque-free spin about the body z (a principal axis, I_x = I_y): q(t) = q0 * exp(w t).
    ref = mm.simulate(model, s0, np.zeros(10), np.zeros((10, 3)))
    expect = np.asarray(so3.quat_mul(jnp.asarray(q0, jnp.float32), so3.quat_exp(jnp.array([0.0, 0.0, 0.3]))))
    assert _attitude_angle(ref["quat"][-1], expect) < 1e-5
    # Thrust T and a body-x moment: linear acceleration T R e_z / m_q - g, angular M / I_x
    # (the payload is slack at 0.2 m, so the cable does not act).
    data = mujoco.MjData(model)
    mm.set_state(model, data, s0.replace(omega=jnp.zeros(3)))
    data.ctrl[:] = [2.0, 1e-3, 0.0, 0.0]
    mujoco.mj_forward(model, data)
    R = np.asarray(so3.quat_to_rot(jnp.asarray(q0, jnp.float32)))
    np.testing.assert_allclose(data.qacc[0:3], 2.0 * R[:, 2] / M_Q - [0.0, 0.0, G], atol=1e-5)
    np.testing.assert_allclose(data.qacc[3:6], [1e-3 / float(P.inertia[0]), 0.0, 0.0], rtol=1e-5, atol=1e-6)
