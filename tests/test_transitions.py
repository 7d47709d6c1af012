"""Trajectory-optimised transition seeds (aster_jax.transitions) and the env's bank resets.

The shipped bank (results/transitions/bank.npz, made by benchmarks/build_transition_bank.py)
is checked against the environment itself: its stored states follow from its actions in
``dynamics.step``, and flying those actions in ``AsterEnv`` (track mode, a one-gate track at
the banked inverted gate) traverses the gate by the env's own test at the banked step,
without leaving the workspace. A fresh two-problem solve checks ``solve``/``check`` end to end.
"""

import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from aster_jax import dynamics as dyn
from aster_jax import hdss, so3, transitions
from aster_jax import tracks as tr
from aster_jax.env import AsterEnv, EnvConfig

BANK = Path(__file__).resolve().parents[1] / "results" / "transitions" / "bank.npz"
P = dyn.DynamicsParams.nominal()


@pytest.fixture(scope="module")
def bank():
    return transitions.load_bank(BANK)


def test_bank_states_follow_from_its_actions(bank):
    step = jax.jit(jax.vmap(lambda s, a: dyn.step(P, s, a)))
    n = min(bank.size, 16)
    for k in (0, 20, 40):
        idx = np.nonzero(np.asarray(bank.t_pass[:n]) > k + 1)[0]
        s = jax.tree_util.tree_map(lambda x: x[idx, k], bank.states)
        s1 = step(s, bank.actions[idx, k])
        want = jax.tree_util.tree_map(lambda x: x[idx, k + 1], bank.states)
        np.testing.assert_allclose(s1.x_q, want.x_q, atol=1e-5)
        np.testing.assert_allclose(s1.quat, want.quat, atol=1e-5)
        np.testing.assert_allclose(s1.x_l, want.x_l, atol=1e-5)


def test_bank_transitions_traverse_their_inverted_gate_in_the_env(bank):
    """Each banked transition starts upright at an upright gate and, flown open loop by the
    env in track mode, passes the inverted gate (env's traversal test) at step t_pass."""
    n = min(bank.size, 32)
    cfg = EnvConfig(randomize={}, hdss=hdss.HDSSConfig(hdss_fraction=0.0))
    s0 = jax.tree_util.tree_map(lambda x: x[:n, 0], bank.states)
    tilt = np.degrees(np.arccos(np.asarray(jax.vmap(so3.quat_to_rot)(s0.quat))[:, 2, 2]))
    assert tilt.max() <= 20.01  # starts upright (ProblemConfig.tilt_max_deg)
    tracks = [tr.Track(name=f"bank-{i}", pos=np.asarray(bank.gate_pos[i])[None], rot=np.asarray(bank.gate_rot[i])[None],
                       start_pos=np.asarray(s0.x_q[i]), start_yaw=0.0, time_limit_s=5.0) for i in range(n)]
    assert all(bool(t.inverted[0]) for t in tracks)
    env = AsterEnv(cfg, track=tracks[0])
    st = jax.jit(jax.vmap(env.reset_with_track))(jax.random.split(jax.random.PRNGKey(0), n), tr.stack_tracks(tracks))
    st = st.replace(pipeline_state=st.pipeline_state.replace(sys=s0))
    step = jax.jit(jax.vmap(env.step))
    t_pass = np.asarray(bank.t_pass[:n])
    trav, crash = [], []
    for k in range(int(t_pass.max()) + 1):
        st = step(st, bank.actions[:n, k])
        trav.append(np.asarray(st.metrics["inverted_traversals"]))
        crash.append(np.asarray(st.metrics["crash"]))
    trav, crash = np.stack(trav), np.stack(crash)
    for i in range(n):
        assert not crash[: t_pass[i] + 1, i].any(), i
        assert trav[t_pass[i], i] == 1.0 and not trav[: t_pass[i], i].any(), i


def test_env_resets_from_the_bank_on_its_transitions(bank):
    # hover-only composite (no HDSS in the program: quick to compile); 30 % bank resets
    cfg = EnvConfig(hdss=hdss.HDSSConfig(hdss_fraction=0.0), transition_bank=str(BANK), p_transition=0.3)
    env = AsterEnv(cfg)
    st = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(3), 512))
    ps = st.pipeline_state
    gates = np.asarray(bank.gate_pos)
    near = np.min(np.linalg.norm(np.asarray(ps.wp_pos[:, 0])[:, None] - gates[None], axis=2), axis=1)
    from_bank = np.nonzero(near < 1e-6)[0]
    assert 0.22 < from_bank.size / 512 < 0.38, from_bank.size  # binomial(512, 0.3): sd 0.02
    hover_a = np.array([2.0 / 3.5 - 1.0, 0.0, 0.0, 0.0])
    for j in from_bank[:64]:
        i = int(np.argmin(np.linalg.norm(gates - np.asarray(ps.wp_pos[j, 0]), axis=1)))
        np.testing.assert_allclose(ps.wp_rot[j, 0], bank.gate_rot[i], atol=1e-6)
        # the state is one of transition i's states before its traversal
        d = np.linalg.norm(np.asarray(bank.states.x_q[i, : int(bank.t_pass[i])]) - np.asarray(ps.sys.x_q[j]), axis=1)
        k = int(np.argmin(d))
        assert d[k] < 1e-6
        np.testing.assert_allclose(ps.sys.v_q[j], bank.states.v_q[i, k], atol=1e-6)
        np.testing.assert_allclose(ps.sys.quat[j], bank.states.quat[i, k], atol=1e-6)
        # previous action: the one that led to state k (hover thrust, zero rates at k = 0)
        want_a = bank.actions[i, k - 1] if k > 0 else hover_a
        np.testing.assert_allclose(ps.prev_action[j], want_a, atol=1e-5)
        assert float(ps.params.l[j]) == pytest.approx(float(P.l))  # nominal vehicle
        # the next waypoint is drawn after the banked gate by the training sampler
        step = np.asarray(ps.wp_pos[j, 1]) - gates[i]
        assert np.all(np.abs(step[:2]) <= 2.0 + 1e-5) and 0.5 <= float(ps.wp_pos[j, 1, 2]) <= 3.0
    # the others are the composite's hover starts, with the randomised vehicle
    others = np.setdiff1d(np.arange(512), from_bank)
    assert np.std(np.asarray(ps.params.l)[others]) > 0.01


def test_bank_config_errors(tmp_path):
    with pytest.raises(ValueError, match="p_transition"):
        EnvConfig(p_transition=0.2)
    with pytest.raises(ValueError, match="p_transition"):
        EnvConfig(transition_bank=str(BANK), p_transition=1.5)
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a bank")
    with pytest.raises(ValueError, match="transition bank"):
        AsterEnv(EnvConfig(transition_bank=str(bad), p_transition=0.5))
    with pytest.raises(ValueError, match="transition bank"):
        AsterEnv(EnvConfig(transition_bank=str(tmp_path / "missing.npz"), p_transition=0.5))


def test_solve_and_check_find_a_transition_and_check_agrees_with_a_replay():
    cfg = transitions.ProblemConfig(iterations=300, n_steps=100)  # a short solve (the bank's: 600, 150)
    sp = tr.SamplerParams()
    pb = transitions.sample_problem(jax.random.PRNGKey(3), P, sp, cfg).replace(t_gate=jnp.float32(45.0))
    u, loss = jax.jit(lambda p: transitions.solve(P, p, cfg))(pb)
    passed, t_pass, states = jax.jit(lambda p, uu: transitions.check(P, p, uu, cfg))(pb, u)
    assert np.isfinite(float(loss))
    # check's states are the replay of tanh(u) from the problem's state
    s = pb.state
    step = jax.jit(lambda s, a: dyn.step(P, s, jnp.tanh(a)))
    for k in range(int(t_pass) + 1):
        np.testing.assert_allclose(states.x_q[k], s.x_q, atol=1e-5)
        s = step(s, u[k])
    assert bool(passed)  # this problem (key 3) is solved; about 40 % of random ones are
    d = np.asarray(s.x_q) - np.asarray(pb.gate_pos)
    assert np.linalg.norm(d) < 0.75 and np.dot(d, np.asarray(pb.gate_rot[:, 0])) > 0.0
    theta = float(so3.rotation_angle(pb.gate_rot.T @ so3.quat_to_rot(s.quat)))
    assert theta < math.radians(25.0)


def test_demonstrations_are_the_banked_steps_as_the_env_observes_them(bank):
    """One row per banked step before the traversal; the action is the plan's; the
    observation equals the one a bank reset of the env gives in that state (all but the
    freshly drawn waypoint after the gate, [3:6])."""
    cfg = EnvConfig(hdss=hdss.HDSSConfig(hdss_fraction=0.0), transition_bank=str(BANK), p_transition=1.0)
    env = AsterEnv(cfg)
    obs, action = env.demonstrations(jax.random.PRNGKey(0))
    t_pass = np.asarray(bank.t_pass)
    assert obs.shape == (int(t_pass.sum()), 37) and action.shape == (int(t_pass.sum()), 4)
    offset = np.concatenate([[0], np.cumsum(t_pass)[:-1]])
    np.testing.assert_array_equal(action[offset[1] + 2], bank.actions[1, 2])
    st = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(4), 64))
    ps, reset_obs = st.pipeline_state, np.asarray(st.obs)
    gates = np.asarray(bank.gate_pos)
    cols = np.r_[0:3, 6:37]
    for j in range(64):
        i = int(np.argmin(np.linalg.norm(gates - np.asarray(ps.wp_pos[j, 0]), axis=1)))
        k = int(np.argmin(np.linalg.norm(np.asarray(bank.states.x_q[i, : t_pass[i]]) - np.asarray(ps.sys.x_q[j]), axis=1)))
        np.testing.assert_allclose(obs[offset[i] + k, cols], reset_obs[j, cols], atol=1e-5)
        np.testing.assert_array_equal(action[offset[i] + k], bank.actions[i, k])
    # the waypoint after the gate is the training sampler's: within 2 m horizontally, 0.5-3 m high
    k_q = np.asarray(cfg.k_q)
    after = obs[:, 3:6] * k_q - obs[:, 0:3] * k_q  # wp2 - wp1
    assert np.all(np.abs(after[:, :2]) <= 2.0 + 1e-4)
    with pytest.raises(ValueError, match="transition_bank"):
        AsterEnv(EnvConfig()).demonstrations(jax.random.PRNGKey(0))


def test_hover_problems_start_as_an_evaluation_track_does():
    """``ProblemConfig(start="hover")``: an inverted gate from the training sampler and the
    system hovering 1 m behind it along its horizontal x_T, facing it, at rest: what
    ``tracks.Track.resolved_start`` gives a one-gate track there, raised as ``env.hover_start``
    raises it where the payload would hang less than 0.2 m above the floor."""
    cfg = transitions.ProblemConfig(start="hover")
    pbs = jax.vmap(lambda k: transitions.sample_problem(k, P, tr.SamplerParams(), cfg))(
        jax.random.split(jax.random.PRNGKey(2), 8))
    for i in range(8):
        gate, rot = np.asarray(pbs.gate_pos[i], np.float64), np.asarray(pbs.gate_rot[i], np.float64)
        assert rot[2, 2] < -0.99  # inverted: z_T points down
        track = tr.Track(name="one", pos=gate[None], rot=rot[None])
        start, yaw = track.resolved_start()
        start[2] = max(start[2], 0.1 + float(P.l) + 0.2)
        np.testing.assert_allclose(pbs.state.x_q[i], start, atol=1e-5)
        np.testing.assert_allclose(so3.quat_to_rot(pbs.state.quat[i]), so3.rot_z(yaw), atol=1e-5)
        assert float(jnp.linalg.norm(pbs.state.v_q[i])) == 0.0
        assert float(pbs.t_gate[i]) in cfg.t_gate
    with pytest.raises(ValueError, match="start"):
        transitions.ProblemConfig(start="air")


def test_initial_actions_push_the_thrust_axis_toward_and_away_from_the_gate():
    cfg = transitions.ProblemConfig(start="hover")
    pb = transitions.sample_problem(jax.random.PRNGKey(0), P, tr.SamplerParams(), cfg)
    u0 = transitions.initial_actions(pb, 30)
    assert u0.shape == (3, 30, 4)
    np.testing.assert_allclose(np.tanh(u0[:, :, 0]), 2.0 / 3.5 - 1.0, atol=1e-6)  # hover collective
    np.testing.assert_array_equal(u0[0, :, 1:], 0.0)
    np.testing.assert_allclose(u0[1, :25, 1:], -u0[2, :25, 1:])
    np.testing.assert_array_equal(u0[1:, 25:, 1:], 0.0)
    # a body rate along the pushed axis tips z_B toward the gate: d z_B / dt = R (w x e_z)
    R = np.asarray(so3.quat_to_rot(pb.state.quat))
    w = np.tanh(np.asarray(u0[1, 0, 1:]))
    dz = R @ np.cross(w, [0.0, 0.0, 1.0])
    d = np.asarray(pb.gate_pos - pb.state.x_q)
    assert dz[:2] @ d[:2] > 0.0


def test_merge_banks_keeps_every_transition_and_its_steps(bank):
    short = transitions.TransitionBank(
        states=jax.tree_util.tree_map(lambda x: x[:3, :40], bank.states), actions=bank.actions[:3, :40],
        t_pass=jnp.minimum(bank.t_pass[:3], 39), gate_pos=bank.gate_pos[:3], gate_rot=bank.gate_rot[:3])
    merged = transitions.merge_banks(bank, short)
    n, m = bank.actions.shape[:2]
    assert merged.size == n + 3 and merged.actions.shape == (n + 3, m, 4)
    np.testing.assert_array_equal(merged.actions[:n], bank.actions)
    np.testing.assert_array_equal(merged.actions[n:, :40], short.actions)
    np.testing.assert_array_equal(merged.actions[n:, 40:], np.repeat(np.asarray(short.actions[:, -1:]), m - 40, 1))
    np.testing.assert_array_equal(merged.states.x_q[n:, :40], short.states.x_q)
    np.testing.assert_array_equal(merged.t_pass[n:], short.t_pass)
    np.testing.assert_array_equal(merged.gate_rot[n:], short.gate_rot)


def test_build_bank_checkpoint_resumes_an_interrupted_build_to_the_same_bank(tmp_path):
    """A build stopped after its first batch and run again with the same checkpoint solves
    only the second batch and ends with the bank of an uninterrupted build; other settings
    or a damaged checkpoint give a ValueError."""
    cfg = transitions.ProblemConfig(iterations=150, n_steps=100, t_gate=(45,))  # short solves
    key, ckpt = jax.random.PRNGKey(4), tmp_path / "bank.partial.npz"  # key 4: batch 0 banks 1 of 2
    whole, stats = transitions.build_bank(key, 2, batch=2, cfg=cfg, progress=False)
    part, stats1 = transitions.build_bank(key, 1, batch=2, cfg=cfg, progress=False, checkpoint=ckpt)
    assert stats1["resumed_batches"] == 0 and ckpt.with_suffix(".json").exists()
    resumed, stats2 = transitions.build_bank(key, 2, batch=2, cfg=cfg, progress=False, checkpoint=ckpt)
    assert stats2["resumed_batches"] == 1 and stats2["problems"] == stats["problems"] == 4
    assert 0 < part.size <= resumed.size == whole.size == stats2["banked"]
    np.testing.assert_array_equal(resumed.t_pass, whole.t_pass)
    np.testing.assert_allclose(resumed.gate_pos, whole.gate_pos)
    for i, t in enumerate(np.asarray(whole.t_pass)):  # each transition up to its traversal
        np.testing.assert_allclose(resumed.actions[i, : t + 1], whole.actions[i, : t + 1], atol=1e-6)
        np.testing.assert_allclose(resumed.states.x_q[i, : t + 1], whole.states.x_q[i, : t + 1], atol=1e-6)
    assert transitions.load_bank(ckpt).size == whole.size  # the checkpoint holds both batches now
    with pytest.raises(ValueError, match="other settings.*batch"):
        transitions.build_bank(key, 3, batch=4, cfg=cfg, progress=False, checkpoint=ckpt)
    ckpt.with_suffix(".json").write_text("{not json")
    with pytest.raises(ValueError, match="checkpoint.*cannot read"):
        transitions.build_bank(key, 2, batch=2, cfg=cfg, progress=False, checkpoint=ckpt)
