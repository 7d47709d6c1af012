"""HDSS: goal consistency, exact cable constraint, feasibility, composite mix and open-loop replay.

Independent checks: the SPEC §3 taut equations (not the flat map) recompute the seeded
accelerations from positions, velocities and thrust; finite differences of the seeded
positions/velocities against the stated velocities/accelerations; forward-mode autodiff
against the closed-form cable derivatives; the simulator (``dynamics.step``) for the replay.
The measured numbers these bounds come from are in the comments (CPU, float32).
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from aster_jax import dynamics, hdss, replay, so3

P = dynamics.DynamicsParams.nominal()
CFG = hdss.HDSSConfig()
WP = jnp.array([1.0, -2.0, 2.0])
ROTS = {"upright": so3.rot_z(0.3), "inverted": so3.rot_z(0.3) @ so3.rot_x(jnp.pi)}
LO = jnp.array([-8.0, -8.0, 0.1])
HI = jnp.array([8.0, 8.0, 8.0])
N_CAND = 600
N_SEED = 200


def _np(tree):
    return jax.tree_util.tree_map(np.asarray, tree)


@jax.jit
def _candidates(keys, wp_rot):
    return jax.vmap(lambda k: hdss.candidate_trajectory(k, P, WP, wp_rot, CFG))(keys)


def _replayed(key, wp_rot):
    traj = hdss.seed_trajectory(key, P, WP, wp_rot, CFG)
    out = {}
    for mode in ("rate", "force"):
        states = replay.replay(P, traj, mode, n_extra=20)
        out[mode] = replay.traversal_check(P, states, WP, wp_rot, CFG.K - traj.start)
    out["feasible"] = traj.feasible
    out["slack"] = jnp.any(~traj.taut)
    return out


_replay_batch = jax.jit(jax.vmap(_replayed, in_axes=(0, None)))


@pytest.fixture(scope="module", params=sorted(ROTS))
def cands(request):
    keys = jax.random.split(jax.random.PRNGKey(7), N_CAND)
    return request.param, _np(_candidates(keys, ROTS[request.param]))


@pytest.fixture(scope="module", params=sorted(ROTS))
def replays(request):
    keys = jax.random.split(jax.random.PRNGKey(11), N_SEED)
    return request.param, _np(_replay_batch(keys, ROTS[request.param]))


_exp_batch = jax.jit(jax.vmap(lambda phi: so3.quat_to_rot(so3.quat_exp(phi))))


def _valid_steps(tr, i):
    """Indices t of draw i that lie on the seeded trajectory (not in a truncated prefix)."""
    return np.arange(int(tr.start[i]), CFG.K + 1)


# ----------------------------------------------------------------------------- flat map


def test_closed_form_cable_derivatives_match_autodiff():
    key = jax.random.PRNGKey(0)
    x, v, a, j, s = jax.random.normal(key, (5, 3)) * jnp.array([1.0, 2.0, 8.0, 30.0, 100.0])[:, None]
    params = P.replace(drag_l=jnp.float32(0.01))  # exercise the drag terms too

    def rho_of(tau):
        vt = v + a * tau + 0.5 * j * tau**2 + s * tau**3 / 6
        at = a + j * tau + 0.5 * s * tau**2
        N = hdss._cable_force(params, vt, at)
        return N / jnp.linalg.norm(N)

    d1 = jax.jacfwd(rho_of)(0.0)
    d2 = jax.jacfwd(jax.jacfwd(rho_of))(0.0)
    x_q, v_q, a_q, ten = hdss._flat_taut(params, x, v, a, j, s)
    np.testing.assert_allclose(x_q, x - params.l * rho_of(0.0), atol=1e-6)
    np.testing.assert_allclose(v_q, v - params.l * d1, atol=1e-5)
    np.testing.assert_allclose(a_q, a - params.l * d2, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(ten, jnp.linalg.norm(hdss._cable_force(params, v, a)), rtol=1e-6)


# ----------------------------------------------------------------------------- goal state


def test_goal_state_is_consistent_with_the_waypoint(cands):
    kind, tr = cands
    R_T = np.asarray(ROTS[kind])
    K = CFG.K
    np.testing.assert_allclose(tr.x_q[:, K], np.broadcast_to(WP, (N_CAND, 3)), atol=1e-5)
    err = np.degrees([so3.rotation_angle(R_T.T @ R) for R in tr.rot[:, K]])
    assert err.max() < 25.0  # thrust axis within tilt_max (20 deg) of z_T, yaw = target yaw
    assert err.max() > 15.0  # the cone is sampled, not collapsed to z_T
    v_along = tr.v_q[:, K] @ R_T[:, 0]  # through the gate along +x_T, within the approach cone
    speed = np.linalg.norm(tr.v_q[:, K], axis=-1)
    assert (v_along >= speed * np.cos(np.radians(CFG.approach_cone_deg)) - 1e-4).all()
    assert speed.min() >= CFG.speed[0] - 1e-4 and speed.max() <= CFG.speed[1] + 1e-4
    d = tr.x_l[:, K] - tr.x_q[:, K]
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), float(P.l), atol=1e-5)
    z_lB = np.einsum("nij,ni->nj", tr.rot[:, K], d)[:, 2]
    assert z_lB.max() < 0.0  # payload below the rotor plane
    assert tr.taut[:, K].all() and (tr.tension[:, K] > 0).all()


def test_inverted_goal_accelerates_down_faster_than_g(cands):
    kind, tr = cands
    K = CFG.K
    if kind == "inverted":
        assert tr.a_q[:, K, 2].max() < -float(P.g)
        assert tr.a_l[:, K, 2].max() < -float(P.g)
    else:  # upright goals: thrust up, payload pulled up relative to free fall
        assert tr.a_l[:, K, 2].min() > -float(P.g)


# ----------------------------------------------------------------------------- physics of every step


def test_taut_steps_obey_the_spec_equations_of_motion(cands):
    """Recompute a_q, a_l from (x, v, thrust, attitude) with SPEC §3 and compare."""
    _, tr = cands
    g = np.array([0.0, 0.0, -float(P.g)])
    m_q, m_l, l = float(P.m_q), float(P.m_l), float(P.l)
    mu = m_q * m_l / (m_q + m_l)
    worst = 0.0
    for i in range(0, N_CAND, 7):
        for t in _valid_steps(tr, i):
            if not tr.taut[i, t]:
                continue
            f = tr.rot[i, t][:, 2] * tr.thrust[i, t]
            d = tr.x_l[i, t] - tr.x_q[i, t]
            rho = d / np.linalg.norm(d)
            w = tr.v_l[i, t] - tr.v_q[i, t]
            a_qf = g + (f - float(P.drag_q) * tr.v_q[i, t]) / m_q
            a_lf = g - float(P.drag_l) * tr.v_l[i, t] / m_l
            w_perp2 = w @ w - (w @ rho) ** 2
            tau = mu * (rho @ (a_lf - a_qf) + w_perp2 / l)
            a_l = a_lf - tau / m_l * rho
            a_q = a_qf + tau / m_q * rho
            scale = 1.0 + np.linalg.norm(a_q)
            worst = max(worst, np.abs(a_l - tr.a_l[i, t]).max() / scale, np.abs(a_q - tr.a_q[i, t]).max() / scale)
            assert tau > 0.0
    assert worst < 2e-3  # measured ~1e-5 (float32)


def test_finite_differences_match_stated_velocities_and_accelerations(cands):
    _, tr = cands
    dt = CFG.dt
    worst = {"v_q": 0.0, "a_q": 0.0, "v_l": 0.0, "a_l": 0.0}
    n = 0
    for i in range(N_CAND):
        t = _valid_steps(tr, i)[1:-1]
        # skip steps next to a phase change (the impact makes velocities jump there)
        t = t[(tr.taut[i, t - 1] == tr.taut[i, t]) & (tr.taut[i, t + 1] == tr.taut[i, t])]
        if not tr.feasible[i] or len(t) == 0:
            continue
        n += 1
        for x, v, name in ((tr.x_q, tr.v_q, "v_q"), (tr.v_q, tr.a_q, "a_q"), (tr.x_l, tr.v_l, "v_l"), (tr.v_l, tr.a_l, "a_l")):
            fd = (x[i, t + 1] - x[i, t - 1]) / (2 * dt)
            worst[name] = max(worst[name], np.abs(fd - v[i, t]).max() / (1.0 + np.abs(v[i, t]).max()))
    assert n > N_CAND // 2
    # measured: v ~2e-4, a_q ~2e-3 (a_q follows the per-step snap), v_l/a_l ~1e-4
    assert worst["v_q"] < 5e-3 and worst["v_l"] < 5e-3
    assert worst["a_q"] < 3e-2 and worst["a_l"] < 5e-3


def test_cable_length_exact_when_taut_and_not_exceeded_when_slack(cands):
    _, tr = cands
    dist = np.linalg.norm(tr.x_l - tr.x_q, axis=-1) - float(P.l)
    assert np.abs(dist[tr.taut]).max() < 1e-4  # measured ~2e-7
    slack = ~tr.taut
    assert slack.any(-1).mean() > 0.03  # the hybrid phase does occur (measured ~0.13)
    assert dist[slack].max() <= 1e-6
    # a slack seed (truncated back-propagation) is still at least min_steps before the goal
    trunc = tr.start > 0
    assert trunc.any() and (CFG.K - tr.start[trunc & tr.feasible]).min() >= CFG.min_steps


def test_attitude_follows_thrust_with_target_yaw_and_rates_reproduce_it(cands):
    _, tr = cands
    worst_axis, worst_rot, worst_yaw = 0.0, 0.0, 0.0
    for i in range(0, N_CAND, 5):
        if not tr.feasible[i]:
            continue
        t = _valid_steps(tr, i)
        z = tr.rot[i, t][:, :, 2]
        f_dir = z  # thrust force direction recomputed from the stated accelerations:
        g = np.array([0.0, 0.0, -float(P.g)])
        f = float(P.m_q) * (tr.a_q[i, t] - g) + float(P.drag_q) * tr.v_q[i, t]
        f = f + np.where(tr.taut[i, t][:, None], float(P.m_l) * (tr.a_l[i, t] - g), 0.0)
        f_dir = f / np.linalg.norm(f, axis=-1, keepdims=True)
        worst_axis = max(worst_axis, np.abs(np.einsum("ni,ni->n", z, f_dir) - 1).max())
        np.testing.assert_allclose(np.linalg.norm(f, axis=-1), tr.thrust[i, t], rtol=1e-4, atol=1e-4)
        steps = _exp_batch(tr.omega_bar[i, t[:-1]] * CFG.dt)
        R_next = np.einsum("nij,njk->nik", tr.rot[i, t[:-1]], steps)
        worst_rot = max(worst_rot, np.abs(R_next - tr.rot[i, t[1:]]).max())
        worst_yaw = max(worst_yaw, np.abs(tr.omega_bar[i, t[:-1], 2]).max())
    assert worst_axis < 1e-5
    assert worst_rot < 1e-4
    assert worst_yaw < 1e-3  # zero body yaw rate by construction (yaw limit is 3 rad/s)


# ----------------------------------------------------------------------------- feasibility


def test_feasible_fraction_and_limits_of_accepted_draws(cands):
    kind, tr = cands
    frac = tr.feasible.mean()
    assert frac > 0.55, frac  # measured 0.67 upright, 0.70 inverted (per candidate)
    ok = tr.feasible
    for i in np.nonzero(ok)[0]:
        t = _valid_steps(tr, i)
        assert tr.thrust[i, t].max() <= float(P.T_max) + 1e-4 and tr.thrust[i, t].min() >= 0.0
        assert (np.abs(tr.omega_bar[i, t[:-1]]) <= np.asarray(P.omega_max) + 1e-4).all()
    # rejected draws do violate something
    bad = ~ok
    assert bad.any()
    for i in np.nonzero(bad)[0][:50]:
        t = _valid_steps(tr, i)
        over_T = tr.thrust[i, t].max() > float(P.T_max)
        over_w = (np.abs(tr.omega_bar[i, t[:-1]]) > np.asarray(P.omega_max)).any()
        short = CFG.K - tr.start[i] < CFG.min_steps
        assert over_T or over_w or short


def test_seed_state_is_feasible_jit_vmap_safe_and_matches_its_trajectory():
    keys = jax.random.split(jax.random.PRNGKey(3), 64)
    rots = jnp.stack([ROTS["upright"], ROTS["inverted"]] * 32)
    wps = jax.random.uniform(jax.random.PRNGKey(4), (64, 3), minval=jnp.array([-3.0, -3.0, 2.0]), maxval=3.0)
    seeds = jax.jit(jax.vmap(lambda k, p, r: hdss.seed_state(k, P, p, r, CFG, LO, HI)))(keys, wps, rots)
    trajs = jax.jit(jax.vmap(lambda k, p, r: hdss.seed_trajectory(k, P, p, r, CFG, LO, HI)))(keys, wps, rots)
    seeds, trajs = _np(seeds), _np(trajs)
    assert seeds.feasible.mean() >= 0.95  # per-candidate ~0.68, 8 candidates: (0.32)^8 ~ 1e-4 fail
    assert np.all(np.isfinite(seeds.state.x_q)) and np.all(np.abs(seeds.action) <= 1.0)
    for i in range(64):
        s = int(trajs.start[i])
        np.testing.assert_allclose(seeds.state.x_q[i], trajs.x_q[i, s], rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(seeds.state.v_l[i], trajs.v_l[i, s], rtol=1e-5, atol=1e-5)
        a = np.clip(dynamics.command_to_action(P, trajs.thrust_cmd[i, s], trajs.omega_cmd[i, s]), -1, 1)
        np.testing.assert_allclose(seeds.action[i], a, atol=1e-5)  # float32: two code paths (records vs final carry)
        pos = np.concatenate([trajs.x_q[i, s:], trajs.x_l[i, s:]])
        if seeds.feasible[i]:
            assert (pos >= np.asarray(LO) - 1e-5).all() and (pos <= np.asarray(HI) + 1e-5).all()


# ----------------------------------------------------------------------------- composite initialisation


def test_composite_mix_fraction_and_hover_seeds():
    keys = jax.random.split(jax.random.PRNGKey(5), 4000)
    f = jax.jit(jax.vmap(lambda k: hdss.composite_seed(k, P, WP, ROTS["inverted"], CFG, LO, HI)))
    r = _np(f(keys))
    frac = r.is_hdss.mean()
    assert abs(frac - 0.9) < 0.02, frac  # binomial sd 0.005
    hov = ~r.is_hdss
    st = r.state
    np.testing.assert_allclose(st.v_q[hov], 0.0, atol=1e-7)
    np.testing.assert_allclose(st.quat[hov], np.broadcast_to([1.0, 0, 0, 0], (hov.sum(), 4)), atol=1e-7)
    np.testing.assert_allclose(st.x_l[hov] - st.x_q[hov], np.broadcast_to([0, 0, -float(P.l)], (hov.sum(), 3)), atol=1e-6)
    assert (st.x_l[hov] >= np.asarray(LO)).all() and (st.x_q[hov] <= np.asarray(HI)).all()
    # hover positions spread over the workspace (uniform: std of U(-8, 8) is 4.6)
    assert 3.5 < st.x_q[hov, 0].std() < 5.5
    np.testing.assert_allclose(r.action[hov][:, 0], 2 * dynamics.hover_thrust(P) / P.T_max - 1, atol=1e-6)
    assert r.feasible.all()


def test_zero_hdss_fraction_is_the_hover_baseline():
    cfg0 = dataclasses.replace(CFG, hdss_fraction=0.0)
    keys = jax.random.split(jax.random.PRNGKey(6), 500)
    r = _np(jax.jit(jax.vmap(lambda k: hdss.composite_seed(k, P, WP, ROTS["upright"], cfg0, LO, HI)))(keys))
    assert not r.is_hdss.any()
    np.testing.assert_allclose(r.state.omega, 0.0, atol=0)


def test_config_rejects_invalid_values():
    with pytest.raises(ValueError, match="hdss_fraction"):
        hdss.HDSSConfig(hdss_fraction=1.5)
    with pytest.raises(ValueError, match="tilt_max_deg"):
        hdss.HDSSConfig(tilt_max_deg=30.0)
    with pytest.raises(ValueError, match="min_steps"):
        hdss.HDSSConfig(min_steps=61)


# ----------------------------------------------------------------------------- replay


def test_replay_of_implied_commands_reaches_the_waypoint(replays):
    kind, r = replays
    ok = r["feasible"]
    assert ok.mean() > 0.99
    for mode in ("rate", "force"):
        m = {k: v[ok] for k, v in r[mode].items()}
        # measured (rate loop + motor lag, lead-compensated): median ~6 mm, p90 ~1 cm
        assert np.median(m["dist_goal"]) < 0.02, (kind, mode)
        assert np.percentile(m["dist_goal"], 90) < 0.05, (kind, mode)
        # attitude error at the goal = the sampled tilt (< 20 deg) plus replay error
        assert np.degrees(np.percentile(m["att_err_goal"], 90)) < 22.0
        assert m["traversed"].mean() > 0.95, (kind, mode, m["traversed"].mean())  # measured ~0.997
        assert np.all(m["crossed"])


def test_replay_without_lead_compensation_is_worse():
    """The lead term is what makes the open-loop replay through the rate loop accurate:
    the same seeds replayed with the plain references (mean thrust, mean rate) as commands."""
    keys = jax.random.split(jax.random.PRNGKey(12), 64)
    R = ROTS["inverted"]
    trajs = jax.jit(jax.vmap(lambda k: hdss.seed_trajectory(k, P, WP, R, CFG)))(keys)
    plain = trajs.replace(thrust_cmd=0.5 * (trajs.thrust[:, 1:] + trajs.thrust[:, :-1]), omega_cmd=trajs.omega_bar)

    @jax.jit
    @jax.vmap
    def dist(traj):
        states = replay.replay(P, traj, "rate")
        return replay.traversal_check(P, states, WP, R, CFG.K - traj.start)["dist_goal"]

    d_lead, d_plain = np.asarray(dist(trajs)), np.asarray(dist(plain))
    assert np.median(d_plain) > 3 * np.median(d_lead)  # measured: ~10x


# ----------------------------------------------------------------------------- paper comparison, randomised systems


def test_paper_F_recursion_drifts_off_the_cable_sphere_while_the_exact_map_does_not(cands):
    """Why the quadrotor is not propagated with the paper's D, F: along the same payload
    trajectory, ``a_q = a_l + l s / |a_l - g|`` (the paper's F, most favourable snap sign)
    integrated back with D leaves the sphere |x_l - x_q| = l."""
    _, tr = cands
    dt, K, l = CFG.dt, CFG.K, float(P.l)
    g = np.array([0.0, 0.0, -float(P.g)])
    drifts = []
    for i in np.nonzero(tr.feasible & tr.taut.all(-1))[0][:40]:
        x, v = tr.x_q[i, K].copy(), tr.v_q[i, K].copy()
        worst = 0.0
        for t in range(K, 0, -1):
            j_l = tr.j_l[i, t - 1]
            s = (tr.j_l[i, t] - j_l) / dt  # snap of step t-1 -> t
            a = tr.a_l[i, t - 1] + l * s / np.linalg.norm(tr.a_l[i, t - 1] - g)
            a_t = tr.a_l[i, t] + l * s / np.linalg.norm(tr.a_l[i, t] - g)
            x = x - v * dt + 0.5 * a_t * dt**2
            v = v - a_t * dt
            worst = max(worst, abs(np.linalg.norm(tr.x_l[i, t - 1] - x) - l))
        drifts.append(worst)
    exact = np.abs(np.linalg.norm(tr.x_l - tr.x_q, axis=-1)[tr.taut] - l).max()
    assert np.median(drifts) > 0.02  # measured: median drift of several cm over 60 steps
    assert exact < 1e-4


def test_seeds_for_randomised_payload_and_cable_respect_their_own_cable_length():
    keys = jax.random.split(jax.random.PRNGKey(21), 128)
    k_par, k_seed = keys[:64], keys[64:]
    params = jax.vmap(lambda k: dynamics.randomize(k, P))(k_par)
    rots = jnp.stack([ROTS["upright"], ROTS["inverted"]] * 32)
    f = jax.jit(jax.vmap(lambda k, p, r: hdss.seed_trajectory(k, p, WP, r, CFG, LO, HI)))
    tr = _np(f(k_seed, params, rots))
    ls = np.asarray(params.l)
    assert ls.min() < 0.36 and ls.max() > 0.44  # the +-20 % spread is exercised
    dist = np.linalg.norm(tr.x_l - tr.x_q, axis=-1) - ls[:, None]
    assert np.abs(dist[tr.taut]).max() < 1e-4
    assert (dist[~tr.taut] <= 1e-6).all()
    assert tr.feasible.mean() > 0.9
    T_max = np.asarray(params.T_max)
    assert (tr.thrust[tr.feasible].max(-1) <= T_max[tr.feasible] + 1e-4).all()


def test_min_rotation_matrix_matches_the_quaternion_exponential():
    """The trig-free Rodrigues form used in the back-propagation equals Exp(phi) computed
    through the unit quaternion, takes a to b, and phi has the angle arccos(a . b)."""
    key = jax.random.PRNGKey(7)
    a = jax.random.normal(key, (200, 3))
    b = a + 0.3 * jax.random.normal(jax.random.PRNGKey(8), (200, 3))  # up to ~40 deg apart
    a = a / jnp.linalg.norm(a, axis=-1, keepdims=True)
    b = b / jnp.linalg.norm(b, axis=-1, keepdims=True)
    R, phi = jax.vmap(hdss._min_rotation_matrix)(a, b)
    R_ref = jax.vmap(lambda p: so3.quat_to_rot(so3.quat_exp(p)))(phi)
    np.testing.assert_allclose(R, R_ref, atol=2e-6)
    np.testing.assert_allclose(jnp.einsum("nij,nj->ni", R, a), b, atol=2e-6)
    angle = np.arccos(np.clip(np.sum(np.asarray(a) * np.asarray(b), -1), -1, 1))
    np.testing.assert_allclose(np.linalg.norm(phi, axis=-1), angle, atol=1e-3)
    np.testing.assert_allclose(np.einsum("ni,ni->n", phi, a), 0.0, atol=1e-6)  # axis normal to a


def test_two_round_seed_equals_drawing_all_candidates_at_once():
    """seed_state draws n_first candidates, then the rest only for the failures (sparse under
    vmap); the kept seed must be the one a single round of all n_candidates keeps, and the
    same unbatched (lax.cond) as batched (sparse rule), for upright and inverted gates."""
    params = dynamics.DynamicsParams.nominal()
    one_round = dataclasses.replace(hdss.HDSSConfig(), n_first=8)
    two_round = hdss.HDSSConfig()  # n_first = 2 of 8
    assert two_round.n_first < two_round.n_candidates
    keys = jax.random.split(jax.random.PRNGKey(11), 256)
    wp = jnp.array([0.0, 0.0, 2.5])
    # One compiled program per config, the gate rotation an argument (4 compiles in all).
    batched = {name: jax.jit(jax.vmap(lambda k, r, cfg=cfg: hdss.seed_state(k, params, wp, r, cfg), in_axes=(0, None)))
               for name, cfg in (("one", one_round), ("two", two_round),
                                 ("first", dataclasses.replace(two_round, n_candidates=2)))}
    single = jax.jit(lambda k, r: hdss.seed_state(k, params, wp, r, two_round))
    for wp_rot in (jnp.eye(3), jnp.diag(jnp.array([1.0, -1.0, -1.0]))):
        a, b, first = (batched[n](keys, wp_rot) for n in ("one", "two", "first"))
        # the second round actually ran for some seeds, and it rescued most of them
        assert 0.02 < float(1.0 - first.feasible.mean()) < 0.6
        assert float(b.feasible.mean()) > float(first.feasible.mean())
        np.testing.assert_array_equal(np.asarray(a.feasible), np.asarray(b.feasible))
        for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):  # same draws;
            np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-4, atol=1e-4)  # float32 fusion
        # unbatched path (lax.cond) on a few keys, including failures of the first round
        idx = np.concatenate([np.nonzero(~np.asarray(first.feasible))[0][:3], [0, 1]])
        for i in idx:
            c = single(keys[i], wp_rot)
            np.testing.assert_allclose(np.asarray(c.state.x_q), np.asarray(a.state.x_q[i]), atol=1e-6)
            assert bool(c.feasible) == bool(a.feasible[i])


def test_n_first_is_validated():
    with pytest.raises(ValueError, match="n_first"):
        hdss.HDSSConfig(n_first=9)
    with pytest.raises(ValueError, match="retry_fraction"):
        hdss.HDSSConfig(retry_fraction=0.0)
