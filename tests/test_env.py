"""Acceptance tests for aster_jax.env: rewards, traversal, observation, resets, brax PPO.

Numbers are worked out by hand in the comments. Most tests use a hover-only config
(``hdss_fraction = 0``: no HDSS in the program, fast to compile) with no domain
randomisation, so scripted states stay exactly as written; the reset, NaN and PPO tests use
the default composite (HDSS) resets.
"""

import dataclasses
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from aster_jax import config
from aster_jax import dynamics as dyn
from aster_jax import env as E
from aster_jax import hdss, so3
from aster_jax import observation as ob
from aster_jax import sampler as smp
from aster_jax import tracks as tr
from aster_jax.config import ConfigError, EnvConfig, EpisodeConfig, RewardConfig, TraversalConfig
from aster_jax.env import (
    AsterEnv, observe, reward_crash, reward_safe, reward_smooth, reward_target, traversal, wrap_for_brax_training,
)

CFG = EnvConfig()
HOVER_CFG = EnvConfig(randomize={}, hdss=hdss.HDSSConfig(hdss_fraction=0.0))
HOVER_ENV = AsterEnv(HOVER_CFG)
P = HOVER_CFG.dynamics_params()
HOVER_ACTION = np.array([2.0 / 3.5 - 1.0, 0.0, 0.0, 0.0], np.float32)  # T = (m_q + m_l) g = T_max / 3.5

# a gate frame whose x_T points straight up (rot_y(-90 deg)): no heading
X_T_UP = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]], np.float32)

reset_1 = jax.jit(HOVER_ENV.reset)
step_1 = jax.jit(HOVER_ENV.step)


def with_(cfg, **leaves):
    """``cfg`` with leaves set by path, ``group__field=value`` (``episode__length_s=0.05``)."""
    for name, value in leaves.items():
        cfg = config.override(cfg, name.replace("__", "."), value)
    return cfg


def scripted(state, x_q, v_q, rot_B, wp_pos, wp_rot, next_pos=None, next_rot=None, prev_action=HOVER_ACTION):
    """Replace a reset state's system and waypoints by scripted values."""
    sys = dyn.make_state(P, x_q, v_q=v_q, quat=so3.rot_to_quat(jnp.asarray(rot_B, jnp.float32)))
    wp = jnp.stack([jnp.asarray(wp_pos, jnp.float32), jnp.asarray(next_pos if next_pos is not None else wp_pos, jnp.float32)])
    wr = jnp.stack([jnp.asarray(wp_rot, jnp.float32), jnp.asarray(next_rot if next_rot is not None else wp_rot, jnp.float32)])
    ps = state.pipeline_state.replace(sys=sys, wp_pos=wp, wp_rot=wr, prev_action=jnp.asarray(prev_action, jnp.float32))
    return state.replace(pipeline_state=ps)


# ----------------------------------------------------------------------------- config


def test_config_defaults_are_paper_table_1():
    c = CFG
    assert (c.obs.k_q, c.obs.k_v, c.obs.k_l) == ((4.0, 4.0, 3.0), (5.0, 5.0, 5.0), (0.5, 0.5, 0.5))
    r, t = c.reward, c.traversal
    assert (r.sigma_p, r.sigma_theta, t.eps_theta, t.L, r.C) == (3.0, 2.0, 25.0, 0.75, 5.0)
    assert (r.lambda_1, r.lambda_2, r.lambda_3, r.r_exceed, r.r_bound) == (10.0, 10.0, 1e-4, 3.0, 10.0)
    assert (c.episode.workspace_lo, c.episode.workspace_hi) == ((-8.0, -8.0, 0.1), (8.0, 8.0, 8.0))
    assert dict(c.randomize) == {"m_l": 0.2, "l": 0.2}
    assert c.episode_steps == 1000 and c.hdss.hdss_fraction == 0.9
    assert c.observation_size == 37 and c.obs.frame == "world" and not c.obs.height
    assert r.progress == 0.0 and c.episode.waypoint_timeout_s is None  # the options beyond the paper: off
    assert r.r_stall is None and r.stall_penalty == 10.0 and c.roll_seed.share == 0.0 and c.obs.reveal_distance is None


@pytest.mark.parametrize("path, value", [
    ("traversal.L", -1.0), ("traversal.eps_theta", 0.0), ("reward.sigma_p", -0.1), ("reward.r_bound", -1.0),
    ("obs.k_q", (4.0, 0.0, 3.0)), ("sampler.p_inverted", 1.5), ("episode.length_s", 0.0),
    ("episode.workspace_hi", (8.0, 8.0, 0.0)), ("sampler.height", (0.5, 9.0)), ("sampler.region_xy", 9.0),
    ("randomize", {"m_l": 1.2}), ("randomize", {"nope": 0.1}), ("dynamics", {"m_x": 1.0}),
    ("dynamics", {"inertia": 4e-4}), ("dynamics", {"m_l": [0.1, 0.2, 0.3]}), ("dynamics", {"l": float("nan")}),
    ("dynamics", {"m_l": True}), ("dynamics", {"n_substeps": 0}), ("dynamics", {"dt": -0.01}),
    ("dynamics", {"omega_max": [10.0, "x", 3.0]}), ("randomize", {"dt": 0.1}),
    ("reward.r_stall", -1.0), ("obs.reveal_distance", 0.0), ("obs.reveal_distance", float("inf")),
    ("roll_seed.share", 1.5), ("roll_seed.speed", (4.0, 1.5)), ("roll_seed.pre_steps", (-1, 4)), ("roll_seed.pre_steps", (0.5, 4)),
    ("roll_seed.min_lead", 0), ("roll_seed.pitch_rate", 2.0),
])
def test_config_refuses_invalid_values_naming_the_field(path, value):
    with pytest.raises(ConfigError) as e:
        config.override(CFG, path, value)
    assert str(e.value).startswith(path + ": "), str(e.value)
    assert e.value.field == path
    # in a run's config the same value is refused under env.
    with pytest.raises(ConfigError) as e:
        config.override(config.TrainConfig(), "env." + path, value)
    assert str(e.value).startswith("env." + path + ": "), str(e.value)


def test_the_nominal_vehicle_table_is_the_one_the_dynamics_build():
    """vehicle.NOMINAL (plain numbers, checked without jax) and DynamicsParams.nominal agree,
    Table I's values included: T_max = 3.5 g (0.315 + 0.035) = 12.017 N."""
    from aster_jax import vehicle
    from aster_jax.dynamics import DynamicsParams

    p = DynamicsParams.nominal()
    for name, value in vehicle.NOMINAL.items():
        np.testing.assert_allclose(np.asarray(getattr(p, name)), np.asarray(value, np.float32), rtol=1e-7)
    assert (p.dt, p.n_substeps) == (0.01, 4) and float(p.T_max) == pytest.approx(3.5 * 9.81 * 0.35)
    q = DynamicsParams.nominal(m_l=0.05, inertia=(1e-3, 1e-3, 2e-3), n_substeps=8)
    assert float(q.m_l) == pytest.approx(0.05) and q.n_substeps == 8 and np.asarray(q.inertia).shape == (3,)
    with pytest.raises(ValueError, match="inertia must be 3 finite numbers"):
        DynamicsParams.nominal(inertia=1e-3)


def test_config_groups_refuse_invalid_values_when_built_directly():
    with pytest.raises(ConfigError) as e:
        TraversalConfig(L=-1)
    assert str(e.value) == "L: must be a finite number > 0, got -1"
    for build, field in ((lambda: RewardConfig(r_bound=-1.0), "r_bound"),
                         (lambda: EpisodeConfig(length_s=0.0), "length_s"),
                         (lambda: smp.SamplerConfig(height=(3.0, 0.5)), "height"),
                         (lambda: ob.ObservationConfig(k_v=(5.0, -5.0, 5.0)), "k_v")):
        with pytest.raises(ConfigError) as e:
            build()
        assert str(e.value).startswith(field + ": "), str(e.value)
    assert issubclass(ConfigError, ValueError)


def test_config_refuses_unknown_field_and_accepts_overrides():
    with pytest.raises(ConfigError, match="^lambda_9: unknown config field"):
        config.override(CFG, "lambda_9", 1.0)
    with pytest.raises(ConfigError, match="^lambda_9: unknown config field"):
        config.apply_overrides(CFG, ["lambda_9=1"])
    with pytest.raises(ConfigError, match=r"^obs_height: unknown config field \(now env\.obs\.height\)"):
        config.apply_overrides(CFG, ["obs_height=true"])
    with pytest.raises(ConfigError, match="unknown field"):
        config.from_dict(EnvConfig, {"reward": {"lambda_9": 1.0}})
    c = config.apply_overrides(CFG, ["L=0.5", 'dynamics={"m_l": 0.05}', "randomize={}"])  # L: a unique leaf name
    assert c.traversal.L == 0.5 and float(c.dynamics_params().m_l) == pytest.approx(0.05) and c.randomize == ()
    assert c == dataclasses.replace(CFG, traversal=TraversalConfig(L=0.5), dynamics={"m_l": 0.05}, randomize={})
    assert hash(c) == hash(config.override(config.override(with_(CFG, traversal__L=0.5), "dynamics", {"m_l": 0.05}),
                                           "randomize", {}))


def test_config_json_round_trip():
    c = dataclasses.replace(with_(CFG, traversal__L=0.6, obs__frame="heading", reward__progress=0.5,
                                  episode__waypoint_timeout_s=2.0, sampler__height=(0.6, 2.5)),
                            dynamics={"omega_max": [8.0, 8.0, 3.0]}, hdss=hdss.HDSSConfig(n_candidates=2))
    back = config.from_dict(EnvConfig, json.loads(json.dumps(config.to_dict(c))))
    assert back == c and back != CFG


# ----------------------------------------------------------------------------- reward terms


def test_reward_target_hand_value():
    # 10 exp(-3 * 0.2) + 10 exp(-2 * 0.1) + 5 = 5.488116 + 8.187308 + 5 = 18.675424
    r = reward_target(CFG, jnp.array(True), jnp.float32(0.2), jnp.float32(0.1))
    assert float(r) == pytest.approx(18.675424, abs=1e-4)
    assert float(reward_target(CFG, jnp.array(False), jnp.float32(0.2), jnp.float32(0.1))) == 0.0


def test_reward_safe_crash_smooth_hand_values():
    assert float(reward_safe(CFG, jnp.float32(0.01))) == -3.0
    assert float(reward_safe(CFG, jnp.float32(-0.01))) == 0.0
    assert float(reward_crash(CFG, jnp.array(True))) == -10.0
    assert float(reward_crash(CFG, jnp.array(False))) == 0.0
    # |[0.3, 0.4, 0, 0]| = 0.5 -> -1e-4 * 0.5
    r = reward_smooth(CFG, jnp.array([0.3, 0.4, 0.0, 0.0]), jnp.zeros(4))
    assert float(r) == pytest.approx(-5e-5, rel=1e-5)


def test_each_reward_term_logged_and_summed_in_step():
    s = reset_1(jax.random.PRNGKey(0))
    # Payload above the rotors (inverted quad at rest, payload hanging below in world = above
    # in the body frame) and a 0.5 action jump: r = -3 - 1e-4 * 0.5.
    flip = so3.rot_x(jnp.float32(math.pi))
    s = scripted(s, [0, 0, 2.0], [0, 0, 0], flip, [3.0, 0, 2.0], so3.rot_z(jnp.float32(0.0)),
                 prev_action=HOVER_ACTION - np.array([0.0, 0.3, 0.4, 0.0], np.float32))
    out = step_1(s, jnp.asarray(HOVER_ACTION))
    m = out.metrics
    assert float(m["reward/safe"]) == -3.0 and float(m["reward/crash"]) == 0.0 and float(m["reward/target"]) == 0.0
    assert float(m["reward/smooth"]) == pytest.approx(-5e-5, rel=1e-4)
    assert float(out.reward) == pytest.approx(-3.00005, abs=1e-6)
    assert float(m["payload_above_rotor_time"]) == pytest.approx(0.01)


# ----------------------------------------------------------------------------- traversal


def crossing(offset_y=0.0, roll_deg=0.0, backwards=False, inverted_gate=False, yaw_deg=30.0, step=step_1,
             reset=reset_1):
    """One step across a gate at (1, 2, 2) with heading yaw_deg: start 1 cm before the plane
    moving 2 m/s along x_T (or 1 cm after it moving -x_T), offset_y along y_T, body rolled
    about x_T by roll_deg relative to the gate frame. Returns the stepped state."""
    yaw = jnp.float32(math.radians(yaw_deg))
    gate = so3.rot_z(yaw) @ (so3.rot_x(jnp.float32(math.pi)) if inverted_gate else jnp.eye(3))
    x_t, y_t = np.asarray(gate[:, 0]), np.asarray(gate[:, 1])
    wp = np.array([1.0, 2.0, 2.0])
    sign = -1.0 if backwards else 1.0
    x_q = wp - sign * 0.01 * x_t + offset_y * y_t
    rot_B = so3.rot_z(yaw) @ so3.rot_x(jnp.float32(math.radians(roll_deg)))
    s = scripted(reset(jax.random.PRNGKey(1)), x_q, sign * 2.0 * x_t, rot_B, wp, gate,
                 next_pos=wp + 2.0 * x_t, next_rot=gate)
    return step(s, jnp.asarray(HOVER_ACTION)), s


@pytest.mark.parametrize("offset, expected", [(0.0, 1.0), (0.7, 1.0), (0.8, 0.0)])
def test_traversal_proximity_07_counts_08_does_not(offset, expected):
    out, _ = crossing(offset_y=offset)
    assert float(out.metrics["traversals"]) == expected


@pytest.mark.parametrize("roll, expected", [(0.0, 1.0), (20.0, 1.0), (30.0, 0.0)])
def test_traversal_attitude_20deg_counts_30deg_does_not(roll, expected):
    out, _ = crossing(roll_deg=roll)
    assert float(out.metrics["traversals"]) == expected


def test_traversal_backwards_or_wrong_attitude_does_not_count():
    out, _ = crossing(backwards=True)
    assert float(out.metrics["traversals"]) == 0.0
    out, _ = crossing(inverted_gate=True)  # upright quad through an inverted gate: 180 deg error
    assert float(out.metrics["traversals"]) == 0.0
    out, _ = crossing(inverted_gate=True, roll_deg=180.0 - 10.0)  # inverted quad, 10 deg off
    assert float(out.metrics["traversals"]) == 1.0 and float(out.metrics["inverted_traversals"]) == 1.0


def test_traversal_reward_and_queue_advance():
    out, before = crossing(offset_y=0.7, roll_deg=20.0)
    x = out.pipeline_state.sys.x_q if not bool(out.done) else None
    assert x is not None
    # After the step the quad is ~1 cm past the plane, 0.7 m to the side: |dx| = sqrt(0.7^2 +
    # 0.01^2) = 0.70007; theta = 20 deg = 0.349066 rad (the rate loop holds zero rates).
    # r = 10 e^{-3 * 0.70007} + 10 e^{-2 * 0.349066} + 5 = 1.22436 + 4.97538 + 5 = 11.1997
    assert float(out.metrics["reward/target"]) == pytest.approx(11.1997, abs=2e-3)
    assert float(out.metrics["traversal_dist"]) == pytest.approx(0.70007, abs=1e-3)
    assert float(out.metrics["traversal_att_err_deg"]) == pytest.approx(20.0, abs=0.1)
    # Queue advanced: the old "next" is now current; a new "next" was drawn 0..2.83 m away.
    ps = out.pipeline_state
    np.testing.assert_allclose(ps.wp_pos[0], before.pipeline_state.wp_pos[1], atol=1e-6)
    d = np.linalg.norm(np.asarray(ps.wp_pos[1] - ps.wp_pos[0])[:2])
    assert d <= 2.0 * math.sqrt(2.0) + 1e-5 and 0.5 <= float(ps.wp_pos[1][2]) <= 3.0
    assert int(ps.n_traversed) == 1


def test_traversal_function_sign_convention():
    gate = jnp.eye(3)
    wp = jnp.zeros(3)
    ok, dist, th = traversal(CFG, jnp.array([-0.01, 0, 0]), jnp.array([0.01, 0, 0]), jnp.eye(3), wp, gate)
    assert bool(ok) and float(dist) == pytest.approx(0.01) and float(th) == pytest.approx(0.0, abs=1e-3)
    ok, *_ = traversal(CFG, jnp.array([0.01, 0, 0]), jnp.array([-0.01, 0, 0]), jnp.eye(3), wp, gate)
    assert not bool(ok)


# ----------------------------------------------------------------------------- observation


def test_observation_layout_and_scaling():
    s = reset_1(jax.random.PRNGKey(2))
    ang = math.radians(20.0)
    gate = so3.rot_z(jnp.float32(math.pi / 2))  # x_T = +y_W
    rot_B = gate @ so3.rot_x(jnp.float32(ang))
    x_q = np.array([1.0, 2.0, 3.0])
    zl = math.sqrt(0.4**2 - 0.3**2)  # 0.264575: payload on the cable sphere, body (0.3, 0, -0.2646)
    x_l = x_q + np.asarray(rot_B) @ np.array([0.3, 0.0, -zl])
    sys = dyn.make_state(P, x_q, x_l=x_l, v_q=[0.5, -1.0, 2.0], quat=so3.rot_to_quat(rot_B))
    ps = s.pipeline_state.replace(
        sys=sys, wp_pos=jnp.array([[5.0, 2.0, 3.0], [1.0, 6.0, 6.0]]), wp_rot=jnp.stack([gate, jnp.eye(3)]),
        prev_action=jnp.array([0.1, 0.2, 0.3, 0.4]))
    o = np.asarray(observe(HOVER_CFG, ps))
    assert o.shape == (HOVER_CFG.observation_size,) == (HOVER_ENV.observation_size,) == (37,)
    np.testing.assert_allclose(o[0:3], [4.0 / 4, 0.0, 0.0], atol=1e-6)  # (4, 0, 0) / k_q
    np.testing.assert_allclose(o[3:6], [0.0, 4.0 / 4, 3.0 / 3], atol=1e-6)  # (0, 4, 3) / k_q
    np.testing.assert_allclose(o[6:9], [0.1, -0.2, 0.4], atol=1e-6)  # v_q / 5
    c, sn = math.cos(ang), math.sin(ang)
    np.testing.assert_allclose(o[9:18], [1, 0, 0, 0, c, -sn, 0, sn, c], atol=1e-5)  # R_B^T = rot_x(20)
    np.testing.assert_allclose(o[18:21], [0.6, 0.0, -zl / 0.5], atol=1e-5)  # x_l^B / k_l
    np.testing.assert_allclose(o[21:24], [0.1, -0.2, 0.4], atol=1e-5)  # v_l / k_v (rigid)
    np.testing.assert_allclose(o[24:33], [0, -1, 0, 1, 0, 0, 0, 0, 1], atol=1e-6)  # R_T^W row-major
    np.testing.assert_allclose(o[33:37], [0.1, 0.2, 0.3, 0.4], atol=1e-7)


def test_heading_frame_observation():
    """``obs.frame = "heading"``: the layout test's state (gate heading +y_W, psi = 90 deg) by
    hand: world vectors turned by rot_z(-90 deg), (x, y, z) -> (y, -x, z), R_T^W -> identity,
    R_B^T and x_l^B as in the world frame. Then the same scene turned about z_W by 37 deg
    (positions, velocities, attitudes, gates) gives the same observation, and the world
    frame's does not."""
    s = reset_1(jax.random.PRNGKey(2))
    gate = so3.rot_z(jnp.float32(math.pi / 2))
    rot_B = gate @ so3.rot_x(jnp.float32(math.radians(20.0)))
    x_q = np.array([1.0, 2.0, 3.0])
    x_l = x_q + np.asarray(rot_B) @ np.array([0.3, 0.0, -math.sqrt(0.4**2 - 0.3**2)])
    wp_pos = np.array([[5.0, 2.0, 3.0], [1.0, 6.0, 6.0]])
    wp_rot = np.stack([np.asarray(gate), np.eye(3)])

    def scene(turn):
        Rz = np.asarray(so3.rot_z(jnp.float32(turn)))
        sys = dyn.make_state(P, Rz @ x_q, x_l=Rz @ x_l, v_q=Rz @ np.array([0.5, -1.0, 2.0]),
                             quat=so3.rot_to_quat(jnp.asarray(Rz @ np.asarray(rot_B), jnp.float32)))
        return s.pipeline_state.replace(sys=sys, wp_pos=jnp.asarray(wp_pos @ Rz.T, jnp.float32),
                                        wp_rot=jnp.asarray(Rz[None] @ wp_rot, jnp.float32),
                                        prev_action=jnp.array([0.1, 0.2, 0.3, 0.4]))

    cfg_h = with_(HOVER_CFG, obs__frame="heading")
    world, head = np.asarray(observe(HOVER_CFG, scene(0.0))), np.asarray(observe(cfg_h, scene(0.0)))
    np.testing.assert_allclose(head[0:3], [0.0, -1.0, 0.0], atol=1e-6)  # (4, 0, 0) -> (0, -4, 0), / k_q
    np.testing.assert_allclose(head[3:6], [1.0, 0.0, 1.0], atol=1e-6)  # (0, 4, 3) -> (4, 0, 3)
    np.testing.assert_allclose(head[6:9], [-0.2, -0.1, 0.4], atol=1e-6)  # v_q (0.5, -1, 2) -> (-1, -0.5, 2), / 5
    np.testing.assert_allclose(head[9:21], world[9:21], atol=1e-6)  # R_B^T, x_l^B: frame-free
    np.testing.assert_allclose(head[21:24], [-0.2, -0.1, 0.4], atol=1e-5)  # v_l (rigid, = v_q)
    np.testing.assert_allclose(head[24:33], np.eye(3).reshape(9), atol=1e-6)
    np.testing.assert_allclose(head[33:37], world[33:37])
    turned = np.asarray(observe(cfg_h, scene(math.radians(37.0))))
    np.testing.assert_allclose(turned, head, atol=2e-5)
    assert np.abs(np.asarray(observe(HOVER_CFG, scene(math.radians(37.0)))) - world).max() > 0.1
    # observation.heading_frame: rot_z of the gate's heading, psi = 90 deg here; 0 for a vertical x_T
    np.testing.assert_allclose(ob.heading_frame(gate), so3.rot_z(jnp.float32(math.pi / 2)), atol=1e-6)
    np.testing.assert_allclose(ob.heading_frame(jnp.asarray(X_T_UP)), np.eye(3), atol=1e-6)
    with pytest.raises(ConfigError, match="^frame: "):
        ob.ObservationConfig(frame="body")
    with pytest.raises(ConfigError, match="^obs.frame: "):
        with_(HOVER_CFG, obs__frame="body")


def test_height_observation_appends_the_height_above_the_floor():
    """``obs.height``: the layout test's state at z_q = 3 m gives the same 37 values and a
    38th, (3 - 0.1) / 3 = 0.9667 (workspace floor 0.1 m, k_q[2] = 3 m); at z_q = 0.4 m,
    0.1; the env reports 38 observations; a non-boolean value is refused."""
    s = reset_1(jax.random.PRNGKey(2)).pipeline_state
    cfg_z = with_(HOVER_CFG, obs__height=True)
    for z, want in ((3.0, 2.9 / 3.0), (0.4, 0.1)):
        sys = dyn.make_state(P, np.array([1.0, 2.0, z]), v_q=[0.5, -1.0, 2.0])
        ps = s.replace(sys=sys)
        base, o = np.asarray(observe(HOVER_CFG, ps)), np.asarray(observe(cfg_z, ps))
        assert o.shape == (38,)
        np.testing.assert_array_equal(o[:37], base)
        assert o[37] == pytest.approx(want, abs=1e-6)
    assert AsterEnv(cfg_z).observation_size == 38 and HOVER_ENV.observation_size == 37
    assert cfg_z.observation_size == cfg_z.obs.size == 38 and cfg_z.obs.prefixes == (37, 38)
    with pytest.raises(ConfigError, match="^height: "):
        ob.ObservationConfig(height="yes")
    with pytest.raises(ConfigError, match="^obs.height: "):
        with_(HOVER_CFG, obs__height="maybe")


def test_expert_mask_is_inverted_gate_or_upside_down_body():
    """``env.inverted_flight(cfg)`` (``AsterEnv.expert_mask``): True when the current waypoint
    (not the next) is inverted or the body's thrust axis points below the horizontal, in both
    observation frames (with and without the height), for a gate heading 130 deg and bodies
    tilted 0, 80, 100 and 180 deg about a horizontal axis."""
    s = reset_1(jax.random.PRNGKey(2)).pipeline_state
    up = tr.waypoint_rot(jnp.float32(math.radians(130.0)), jnp.asarray(False))
    inv = tr.waypoint_rot(jnp.float32(math.radians(130.0)), jnp.asarray(True))
    axis = np.array([0.6, 0.8, 0.0])
    for frame in ("world", "heading"):
        for height in (False, True):
            cfg = with_(HOVER_CFG, obs__frame=frame, obs__height=height)
            mask, env_mask = E.inverted_flight(cfg), AsterEnv(cfg).expert_mask
            for tilt_deg, down in ((0.0, False), (80.0, False), (100.0, True), (180.0, True)):
                quat = so3.quat_exp(jnp.asarray(axis * math.radians(tilt_deg), jnp.float32))
                body = s.replace(sys=s.sys.replace(quat=quat))
                obs = [observe(cfg, body.replace(wp_rot=jnp.stack([a, b])))
                       for a, b in ((up, up), (up, inv), (inv, up), (inv, inv))]
                assert [bool(mask(o)) for o in obs] == [down, down, True, True], (frame, height, tilt_deg)
                assert [bool(env_mask(o)) for o in obs] == [down, down, True, True], (frame, height, tilt_deg)
    mask = HOVER_ENV.expert_mask
    obs = jnp.stack([observe(HOVER_CFG, s.replace(wp_rot=jnp.stack([r, up]))) for r in (up, inv, up)])
    np.testing.assert_array_equal(np.asarray(mask(obs)), [False, True, False])


# ----------------------------------------------------------------------------- episodes


def test_waypoint_timeout_ends_a_stalled_episode_as_a_failure():
    """``episode.waypoint_timeout_s = 0.05``: hovering without a traversal, the episode ends at its
    5th step, terminated (not truncated) with -r_bound and ``stalled`` = 1; the default has no
    such limit. A traversal restarts the count (the timer is the step of the last traversal)."""
    a = jnp.asarray(HOVER_ACTION)
    env = AsterEnv(with_(HOVER_CFG, episode__waypoint_timeout_s=0.05))
    step = jax.jit(env.step)
    s = jax.jit(env.reset)(jax.random.PRNGKey(3))
    for _ in range(4):
        s = step(s, a)
        assert float(s.done) == 0.0 and float(s.metrics["stalled"]) == 0.0
    s = step(s, a)
    assert float(s.done) == 1.0 and float(s.metrics["stalled"]) == 1.0 and float(s.info["truncation"]) == 0.0
    assert float(s.metrics["terminated"]) == 1.0 and float(s.metrics["crash"]) == 0.0
    assert float(s.metrics["reward/crash"]) == -HOVER_CFG.reward.r_bound
    assert float(s.reward) == pytest.approx(-HOVER_CFG.reward.r_bound + float(s.metrics["reward/smooth"]) + float(s.metrics["reward/safe"]))
    # a stall priced apart (env.reward.r_stall): the same stall costs r_stall, a crash still r_bound
    priced = with_(HOVER_CFG, episode__waypoint_timeout_s=0.05, reward__r_stall=27.25)
    step_p = jax.jit(AsterEnv(priced).step)
    s = jax.jit(AsterEnv(priced).reset)(jax.random.PRNGKey(3))
    for _ in range(5):
        s = step_p(s, a)
    assert float(s.metrics["stalled"]) == 1.0 and float(s.metrics["reward/crash"]) == -27.25
    assert float(reward_crash(priced, jnp.array(True), jnp.array(False))) == -10.0
    base = jax.jit(AsterEnv(HOVER_CFG).step)
    s = jax.jit(AsterEnv(HOVER_CFG).reset)(jax.random.PRNGKey(3))
    for _ in range(5):
        s = base(s, a)
    assert float(s.done) == 0.0 and float(s.metrics["stalled"]) == 0.0
    ps = s.pipeline_state
    assert int(ps.t_wp) == 0 and int(ps.t) == 5
    # just behind an upright gate, moving through it at 1 m/s: the traversal sets t_wp = t
    x_q = np.asarray(ps.wp_pos[0]) - np.array([0.005, 0.0, 0.0])
    through = ps.replace(sys=dyn.make_state(P, x_q, v_q=[1.0, 0.0, 0.0]), wp_rot=ps.wp_rot.at[0].set(jnp.eye(3)))
    s = base(s.replace(pipeline_state=through), a)
    assert float(s.metrics["traversals"]) == 1.0 and int(s.pipeline_state.t_wp) == int(s.pipeline_state.t) == 6
    with pytest.raises(ConfigError, match="^waypoint_timeout_s: "):
        EpisodeConfig(waypoint_timeout_s=0.0)
    with pytest.raises(ConfigError, match="^episode.waypoint_timeout_s: "):
        with_(HOVER_CFG, episode__waypoint_timeout_s=-1.0)


def test_truncation_reports_final_obs_and_fresh_start():
    env = AsterEnv(with_(HOVER_CFG, episode__length_s=0.05))  # 5 steps
    step = jax.jit(env.step)
    s = jax.jit(env.reset)(jax.random.PRNGKey(3))
    first = np.asarray(s.obs)
    a = jnp.asarray(HOVER_ACTION)
    for k in range(4):
        s = step(s, a)
        assert float(s.done) == 0.0 and float(s.info["steps"]) == k + 1
        np.testing.assert_array_equal(s.obs, s.info["final_obs"])
    pre = s
    s = step(s, a)
    assert float(s.done) == 1.0 and float(s.info["truncation"]) == 1.0 and float(s.info["time_out"]) == 1.0
    assert float(s.info["steps"]) == 5 and float(s.metrics["truncated"]) == 1.0
    # final_obs: the hovering state reached (moved < 1 mm), obs: a new episode elsewhere.
    np.testing.assert_allclose(s.info["final_obs"][:9], pre.obs[:9], atol=2e-3)
    assert np.abs(np.asarray(s.obs) - first).max() > 1e-2
    assert int(s.pipeline_state.t) == 0
    s = step(s, a)
    assert float(s.info["steps"]) == 1 and float(s.done) == 0.0


def test_crash_terminates_without_truncation():
    s = reset_1(jax.random.PRNGKey(4))
    # Quad 1 cm above the floor (z_min 0.1), payload hanging below it already outside:
    s = scripted(s, [0, 0, 0.45], [0, 0, -3.0], jnp.eye(3), [3.0, 0, 2.0], jnp.eye(3))
    out = step_1(s, jnp.asarray(HOVER_ACTION))
    assert float(out.done) == 1.0 and float(out.info["truncation"]) == 0.0
    assert float(out.metrics["reward/crash"]) == -10.0 and float(out.metrics["crash/payload_ground"]) == 1.0
    assert float(out.metrics["crash/quad_ground"]) == 0.0


def test_successive_resets_of_one_env_differ_with_hdss():
    # 2 steps: reset every other step; one round of 2 HDSS candidates (a shorter compile)
    env = AsterEnv(dataclasses.replace(with_(CFG, episode__length_s=0.02), hdss=hdss.HDSSConfig(n_candidates=2)))
    step = jax.jit(env.step)
    s = jax.jit(env.reset)(jax.random.PRNGKey(5))
    starts, hdss_flags = [np.asarray(s.obs)], [bool(s.pipeline_state.is_hdss)]
    for _ in range(12):
        s = step(s, jnp.zeros(4))
        if float(s.done):
            starts.append(np.asarray(s.obs))
            hdss_flags.append(bool(s.pipeline_state.is_hdss))
    assert len(starts) >= 7
    for i in range(len(starts)):
        for j in range(i):
            assert np.abs(starts[i] - starts[j]).max() > 1e-2, (i, j)
    assert any(hdss_flags)  # 90 % HDSS: 7 hover starts in a row would have p = 1e-7


def test_vmapped_sparse_reset_equals_per_env_reset():
    env = AsterEnv(with_(HOVER_CFG, episode__length_s=0.03, sampler__p_inverted=0.5))
    n, T = 8, 10
    keys = jax.random.split(jax.random.PRNGKey(6), n)
    acts = jax.random.uniform(jax.random.PRNGKey(7), (T, n, 4), minval=-1, maxval=1)

    def rollout(key, actions):  # one env, unbatched: the lax.cond reset path
        def body(s, a):
            s = env.step(s, a)
            return s, (s.obs, s.reward, s.done)
        return jax.lax.scan(body, env.reset(key), actions)[1]

    one = jax.jit(rollout)
    batched = jax.jit(jax.vmap(rollout, in_axes=(0, 1), out_axes=1))(keys, acts)  # sparse path
    for i in range(n):
        o, r, d = one(keys[i], acts[:, i])
        np.testing.assert_allclose(batched[0][:, i], o, atol=1e-5)
        np.testing.assert_allclose(batched[1][:, i], r, atol=1e-5)
        np.testing.assert_array_equal(batched[2][:, i], d)
    assert float(batched[2].sum()) >= n * 3  # every env reset at least 3 times


def test_nested_vmap_equals_flat_vmap():
    env = AsterEnv(with_(HOVER_CFG, episode__length_s=0.02))
    keys = jax.random.split(jax.random.PRNGKey(9), 6)
    acts = jax.random.uniform(jax.random.PRNGKey(10), (3, 6, 4), minval=-1, maxval=1)

    def run(step, reset, k, a):
        def body(s, a_t):
            s = step(s, a_t)
            return s, s.done
        s, dones = jax.lax.scan(body, reset(k), a)
        return s.obs, dones.sum(0)

    flat = jax.jit(lambda k, a: run(jax.vmap(env.step), jax.vmap(env.reset), k, a))(keys, acts)
    nested = jax.jit(lambda k, a: run(jax.vmap(jax.vmap(env.step)), jax.vmap(jax.vmap(env.reset)), k, a))(
        keys.reshape(2, 3, -1), acts.reshape(3, 2, 3, 4))
    np.testing.assert_allclose(nested[0].reshape(6, -1), flat[0], atol=1e-5)
    np.testing.assert_array_equal(nested[1].reshape(6), flat[1])
    assert float(flat[1].sum()) == 6.0  # every env ended once (time limit at step 2)


@pytest.mark.slow
def test_no_nan_over_a_million_random_steps():
    env = AsterEnv(CFG)
    n_env, T = 4096, 250

    @jax.jit
    def run(key):
        k_reset, k_act = jax.random.split(key)
        s = jax.vmap(env.reset)(jax.random.split(k_reset, n_env))

        def body(s, k):
            a = jax.random.uniform(k, (n_env, 4), minval=-1.0, maxval=1.0)
            s = jax.vmap(env.step)(s, a)
            bad = ~jnp.isfinite(s.obs).all() | ~jnp.isfinite(s.reward).all() | ~jnp.isfinite(s.info["final_obs"]).all()
            return s, (bad, s.done.sum(), s.metrics["crash/nonfinite"].sum())

        return jax.lax.scan(body, s, jax.random.split(k_act, T))[1]

    bad, dones, nonfinite = run(jax.random.PRNGKey(8))
    assert not bool(bad.any())
    assert float(nonfinite.sum()) == 0.0
    assert float(dones.sum()) > 1000  # resets really happened (random actions crash)


# ----------------------------------------------------------------------------- brax PPO


@pytest.mark.slow
def test_brax_ppo_train_runs_on_the_env():
    from brax.training.agents.ppo import train as brax_ppo

    # Hover-only resets keep the compile short (the same PPO run with the default HDSS resets
    # passes too, but compiles HDSS into four programs: ~4 min on a loaded 2-core machine).
    env = AsterEnv(with_(HOVER_CFG, episode__length_s=1.0))
    progress = []
    make_policy, params, metrics = brax_ppo.train(
        environment=env, num_timesteps=4096, episode_length=100, wrap_env_fn=wrap_for_brax_training,
        num_envs=32, batch_size=32, num_minibatches=4, unroll_length=16, num_updates_per_batch=1,
        num_evals=2, num_eval_envs=32, learning_rate=3e-4, entropy_cost=1e-3, discounting=0.99, seed=0,
        normalize_observations=True, progress_fn=lambda step, m: progress.append((step, m)),
    )
    assert progress and progress[-1][0] >= 4096
    final = progress[-1][1]
    assert np.isfinite(final["eval/episode_reward"])
    assert "eval/episode_reward/target" in final and "eval/episode_traversals" in final
    policy = make_policy(params, deterministic=True)
    s = env.reset(jax.random.PRNGKey(0))
    a, _ = policy(s.obs[None], jax.random.PRNGKey(1))
    assert a.shape == (1, 4) and np.all(np.abs(np.asarray(a)) <= 1.0)


def test_progress_shaping_pays_the_distance_closed_toward_the_current_gate():
    """``reward.progress``: lambda times the distance to the waypoint that was current before
    the step, minus the distance after it; by hand for a 1 m/s approach along x."""
    cfg = with_(HOVER_CFG, reward__progress=2.0)
    env_on, env_off = AsterEnv(cfg), HOVER_ENV
    s_on = jax.jit(env_on.reset)(jax.random.PRNGKey(4))
    s_off = jax.jit(env_off.reset)(jax.random.PRNGKey(4))
    ps = s_on.pipeline_state
    gate = ps.wp_pos[0]
    # 3 m from the gate along -x, flying toward it at 1 m/s with the payload alongside
    x_q = gate - jnp.array([3.0, 0.0, 0.0])
    sys = dyn.make_state(ps.params, x_q, v_q=jnp.array([1.0, 0.0, 0.0]))
    s_on = s_on.replace(pipeline_state=ps.replace(sys=sys))
    s_off = s_off.replace(pipeline_state=s_off.pipeline_state.replace(sys=sys))
    a = jnp.array([2.0 / 3.5 - 1.0, 0.0, 0.0, 0.0])  # about hover thrust
    n_on, n_off = jax.jit(env_on.step)(s_on, a), jax.jit(env_off.step)(s_off, a)
    x1 = n_on.pipeline_state.sys.x_q
    expected = 2.0 * (3.0 - float(jnp.linalg.norm(x1 - gate)))
    assert float(n_on.metrics["reward/shaping"]) == pytest.approx(expected, abs=1e-5)
    assert expected == pytest.approx(2.0 * 0.01, abs=2e-4)  # 1 m/s for 10 ms, closing head-on
    assert float(n_off.metrics["reward/shaping"]) == 0.0
    assert float(n_on.reward - n_off.reward) == pytest.approx(expected, abs=1e-5)
    with pytest.raises(ConfigError, match="^reward.progress: "):
        with_(HOVER_CFG, reward__progress=-1.0)


def test_track_start_hovers_one_metre_behind_the_waypoint_facing_it():
    """``env.track_start`` (the expert's cases start with it) starts as an evaluation track does
    (``Track.resolved_start``): hovering at rest 1 m behind the waypoint along its horizontal
    x_T, facing it, with the hover action; raised where the payload would hang less than 0.2 m
    above the floor (this system's cable length), and kept 0.2 m inside the workspace."""
    n = 256
    k_wp, k_par = jax.random.split(jax.random.PRNGKey(4))
    wp, rot = jax.vmap(lambda k: smp.sample_first_waypoint(k, CFG.sampler))(jax.random.split(k_wp, n))
    params = jax.vmap(lambda k: dyn.randomize(k, CFG.dynamics_params(), dict(CFG.randomize)))(
        jax.random.split(k_par, n))
    lo, hi = jnp.asarray(CFG.episode.workspace_lo), jnp.asarray(CFG.episode.workspace_hi)
    start_fn = jax.jit(jax.vmap(E.track_start, in_axes=(0, 0, 0, None, None)))
    sys, a_prev = start_fn(params, wp, rot, lo, hi)
    wp, rot, l_cable = np.asarray(wp), np.asarray(rot), np.asarray(params.l)
    np.testing.assert_allclose(a_prev, jax.vmap(dyn.hover_action)(params), atol=1e-7)
    raised = 0
    for j in range(n):
        track = tr.Track(name="t", pos=wp[j][None].astype(float), rot=rot[j][None].astype(float))
        start, yaw = track.resolved_start()
        assert np.linalg.norm((start - wp[j])[:2]) == pytest.approx(1.0, abs=1e-5)
        floor = 0.1 + float(l_cable[j]) + E.HOVER_START_CLEARANCE
        raised += start[2] < floor
        np.testing.assert_allclose(sys.x_q[j], [start[0], start[1], max(start[2], floor)], atol=1e-5)
        R = np.asarray(so3.quat_to_rot(sys.quat[j]))
        np.testing.assert_allclose(R, np.asarray(so3.rot_z(jnp.float32(yaw))), atol=1e-5)
        np.testing.assert_allclose(sys.v_q[j], 0.0, atol=1e-7)
        np.testing.assert_allclose(sys.x_l[j], np.asarray(sys.x_q[j]) - [0, 0, float(l_cable[j])], atol=1e-5)
    assert 5 < raised < 45  # first waypoints below 0.7 m (+-0.08): about 8 % of U(0.5, 3)
    assert 0.2 < np.mean(rot[:, 2, 2] < 0) < 0.4  # inverted first waypoints among them (p = 0.3)
    # By hand: a vertical x_T falls back to +x_W (start 1 m behind along -x_W, yaw 0); a
    # waypoint near the wall is clipped to 0.2 m inside it (x = -7.5 - 1 -> -7.8).
    nominal = CFG.dynamics_params()
    for pos, R, want in (([0.0, 1.0, 2.0], X_T_UP, [-1.0, 1.0, 2.0]),
                         ([-7.5, 0.0, 2.0], jnp.eye(3), [-7.8, 0.0, 2.0])):
        one, a = E.track_start(nominal, jnp.asarray(pos, jnp.float32), jnp.asarray(R, jnp.float32), lo, hi)
        np.testing.assert_allclose(one.x_q, want, atol=1e-5)
        np.testing.assert_allclose(so3.quat_to_rot(one.quat), np.eye(3), atol=1e-5)


def test_plug_in_hooks_replace_the_traversal_test_and_the_sampler():
    """An experiment's env overrides ``traversal_test`` and ``sample_next_waypoint``
    (experiments/README.md, "Plug-ins"): ``step`` uses both, and the reward follows the
    hook's ``theta_err``."""
    fixed = jnp.array([1.0, 2.0, 1.5])

    class Always(AsterEnv):
        def traversal_test(self, x_prev, x_new, rot_B_new, wp_pos, wp_rot):
            return jnp.asarray(True), jnp.float32(0.0), jnp.float32(0.0)

        def sample_next_waypoint(self, key, prev_pos):
            return fixed, smp.waypoint_rot(jnp.float32(0.0), jnp.asarray(False))

    env = Always(HOVER_CFG)
    s0 = env.reset(jax.random.PRNGKey(3))
    s1 = jax.jit(env.step)(s0, jnp.zeros(4))
    r = HOVER_CFG.reward
    assert float(s1.metrics["traversals"]) == 1.0
    assert float(s1.metrics["reward/target"]) == pytest.approx(r.lambda_1 + r.lambda_2 + r.C)  # d = 0, theta = 0
    np.testing.assert_array_equal(np.asarray(s1.pipeline_state.wp_pos[0]), np.asarray(s0.pipeline_state.wp_pos[1]))
    np.testing.assert_array_equal(np.asarray(s1.pipeline_state.wp_pos[1]), np.asarray(fixed))  # the hook's waypoint
