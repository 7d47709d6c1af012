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


def _coasting_two_gate_problem():
    """Upright and level at 2 m/s along x, 0.99 m before an upright gate at x = 1 m; the
    inverted gate 1.5 m further on. At hover thrust the system coasts level (slowed only by
    drag) through the upright gate about 0.5 s later."""
    cfg = transitions.ProblemConfig(t_via=50, n_steps=120, tilt_max_deg=0.0, speed=(2.0, 2.0))
    via_pos, via_rot = jnp.array([1.0, 0.0, 1.5]), tr.waypoint_rot(0.0, False)
    gate_pos, gate_rot = jnp.array([2.5, 0.0, 2.0]), tr.waypoint_rot(0.0, True)
    x0 = via_pos - jnp.array([0.99, 0.0, 0.0])
    v = jnp.array([2.0, 0.0, 0.0])
    state = dyn.make_state(P, x0, x_l=x0 - jnp.array([0.0, 0.0, float(P.l)]), v_q=v, v_l=v)
    pb = transitions.Problem(state=state, gate_pos=gate_pos, gate_rot=gate_rot, prev_pos=via_pos,
                             t_gate=jnp.float32(45.0), prev_rot=via_rot, t_via=jnp.float32(50.0))
    return pb, cfg


def test_two_gate_replay_passes_the_upright_gate_first():
    pb, cfg = _coasting_two_gate_problem()
    hover = jnp.zeros((cfg.n_steps, 4)).at[:, 0].set(math.atanh(2.0 / 3.5 - 1.0))
    passed, t_pass, states, t_via = jax.jit(lambda p, u: transitions.replay(P, p, u, cfg))(pb, hover)
    x = np.asarray(states.x_q[:, 0])
    k = int(np.flatnonzero((x[:-1] < 1.0) & (x[1:] >= 1.0))[0])  # the step that crosses x = 1 m
    assert 49 <= k <= 52  # 0.99 m at 2 m/s, slowed a little by drag
    assert int(t_via) == k
    assert not bool(passed)  # upright all the way: the inverted gate's attitude test fails
    one_gate = pb.replace(t_via=jnp.float32(0.0))  # the start is at the upright gate: no step for it
    assert int(jax.jit(lambda p, u: transitions.replay(P, p, u, cfg))(one_gate, hover)[3]) == -1


def test_env_two_gate_bank_resets_keep_the_upright_gate_until_it_is_passed(tmp_path):
    pb, cfg = _coasting_two_gate_problem()
    hover = jnp.zeros((cfg.n_steps, 4)).at[:, 0].set(math.atanh(2.0 / 3.5 - 1.0))
    _, _, states, t_via = transitions.replay(P, pb, hover, cfg)
    t_via = int(t_via)
    m = 80  # a made-up traversal step: the reset only reads the states before it
    bank = transitions.TransitionBank(
        states=jax.tree_util.tree_map(lambda x: x[None, :m], states), actions=jnp.tanh(hover)[None, :m],
        t_pass=jnp.array([m - 1], jnp.int32), gate_pos=pb.gate_pos[None], gate_rot=pb.gate_rot[None],
        via_pos=pb.prev_pos[None], via_rot=pb.prev_rot[None], t_via_pass=jnp.array([t_via], jnp.int32))
    path = tmp_path / "two.npz"
    transitions.save_bank(path, bank)
    assert int(transitions.load_bank(path).t_via_pass[0]) == t_via
    assert int(transitions.load_bank(BANK).t_via_pass.max()) == -1  # one-gate banks read as before
    env = AsterEnv(EnvConfig(hdss=hdss.HDSSConfig(hdss_fraction=0.0), transition_bank=str(path), p_transition=1.0))
    ps = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), 256)).pipeline_state
    k = np.argmin(np.linalg.norm(np.asarray(states.x_q[:m])[None] - np.asarray(ps.sys.x_q)[:, None], axis=2), axis=1)
    before = k <= t_via
    assert abs(before.mean() - (t_via + 1) / (m - 1)) < 0.1  # k uniform in [0, m - 1); sd 0.03
    np.testing.assert_allclose(ps.wp_pos[before, 0], np.broadcast_to(pb.prev_pos, (before.sum(), 3)), atol=1e-6)
    np.testing.assert_allclose(ps.wp_pos[before, 1], np.broadcast_to(pb.gate_pos, (before.sum(), 3)), atol=1e-6)
    np.testing.assert_allclose(ps.wp_rot[before, 0], np.broadcast_to(pb.prev_rot, (before.sum(), 3, 3)), atol=1e-6)
    np.testing.assert_allclose(ps.wp_pos[~before, 0], np.broadcast_to(pb.gate_pos, ((~before).sum(), 3)), atol=1e-6)
