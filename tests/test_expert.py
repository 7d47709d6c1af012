"""The gradient-trained expert (aster_jax.expert): its cost by hand, its cases, and a short
training run end to end (files, reload, the CLI's errors)."""

import dataclasses
import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from aster_jax import cli
from aster_jax import expert as X
from aster_jax import rundir, so3
from aster_jax import tracks as tr
from aster_jax.config import EnvConfig
from aster_jax.networks import NetworkConfig, make_networks

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = str(ROOT / "results" / "policy")  # the shipped policy: 38 observations (env.obs.height), heading frame
ASTER_JAX = str(Path(sys.executable).with_name("aster-jax"))  # the console script of this venv


def _fresh_networks():
    """``(nets, params)`` of a freshly initialised 37-observation policy."""
    net = NetworkConfig()
    nets = make_networks(net)
    return nets, nets.init(jax.random.PRNGKey(0))


def test_gate_cost_by_hand():
    gate_pos = jnp.array([1.0, 2.0, 1.5])
    gate_rot = tr.waypoint_rot(jnp.float32(0.0), jnp.asarray(True))  # inverted, x_T = +x_W
    v = jnp.array([2.0, 0.0, 0.0])
    assert float(X.gate_cost(gate_pos, v, gate_rot, gate_pos, gate_rot, 0.5)) == pytest.approx(0.0, abs=1e-6)
    # 0.1 m off, body yawed 90 deg from the gate frame, moving 0.5 m/s along x_T and 2 m/s down
    R = gate_rot @ so3.rot_z(jnp.float32(math.pi / 2))
    got = X.gate_cost(gate_pos + jnp.array([0.0, 0.1, 0.0]), jnp.array([0.5, 0.0, -2.0]), R, gate_pos, gate_rot, 0.5)
    want = 0.1**2 / 0.2**2 + (1.0 - 0.0) / (1.0 - math.cos(0.3)) + 0.5**2 + 0.5 * 2.0**2
    assert float(got) == pytest.approx(want, rel=1e-5)


def test_cases_start_at_an_upright_gate_or_hovering_before_an_inverted_one():
    cfg = X.ExpertConfig(hover_share=0.3)
    env_cfg = EnvConfig()
    cases = jax.vmap(lambda k: X.sample_case(k, env_cfg.dynamics_params(), env_cfg, cfg))(
        jax.random.split(jax.random.PRNGKey(0), 400))
    hover = np.asarray(cases.hover)
    assert 0.24 < hover.mean() < 0.36
    np.testing.assert_allclose(np.asarray(cases.gate_rot[:, 2, 2]), -1.0, atol=1e-6)  # all inverted
    v = np.linalg.norm(np.asarray(cases.state.v_q), axis=1)
    assert np.all(v[hover] == 0.0) and np.all((v[~hover] >= 1.0 - 1e-5) & (v[~hover] <= 4.0 + 1e-5))
    # hover cases start 1 m behind the gate (horizontally), gate cases at the upright gate
    d = np.asarray(cases.gate_pos - cases.state.x_q)
    np.testing.assert_allclose(np.linalg.norm(d[hover][:, :2], axis=1), 1.0, atol=1e-4)
    np.testing.assert_allclose(np.asarray(cases.prev_pos)[~hover], np.asarray(cases.state.x_q)[~hover],
                               atol=1e-6)
    ls = np.asarray(cases.params.l)
    assert ls.min() >= 0.4 * 0.8 - 1e-6 and ls.max() <= 0.4 * 1.2 + 1e-6 and ls.std() > 0.02


def test_config_errors():
    with pytest.raises(ValueError, match="hover_share"):
        X.ExpertConfig(hover_share=1.5)
    with pytest.raises(ValueError, match="after_steps"):
        X.ExpertConfig(eval_steps=50, after_steps=60)
    with pytest.raises(ValueError, match="batch"):
        X.ExpertConfig(batch=0)


# The sizes of the two expert runs below: the same compiled programs (the shipped run's
# 38-value heading-frame observation), so the second run's compile is a cache hit.
SMALL = dict(batch=4, horizon_steps=30, eval_cases=16, eval_steps=120, after_steps=10, eval_every=1,
             learning_rate=1e-2, hover_share=0.5)


def test_train_expert_end_to_end(tmp_path):
    """Two Adam steps from a freshly initialised policy of the shipped run's observation (38
    values, heading frame): the expert folder holds a policy that loads, the run's config.json
    and expert.json with a report per eval."""
    run = tmp_path / "fresh"
    net = rundir.load_policy(SHIPPED).network
    rundir.save_policy(run / "policy", net, make_networks(net).init(jax.random.PRNGKey(0)))
    shutil.copyfile(Path(SHIPPED) / "config.json", run / "config.json")
    last = X.train_expert(run, tmp_path / "e", X.ExpertConfig(iterations=2, **SMALL), progress=False)
    meta = json.loads((tmp_path / "e" / "expert.json").read_text())
    assert [r["iteration"] for r in meta["reports"]] == [0, 1, 2] and meta["config"]["batch"] == 4
    assert (tmp_path / "e" / "config.json").read_text() == (run / "config.json").read_text()
    expert = rundir.load_policy(tmp_path / "e")
    start = rundir.load_policy(run)
    assert expert.network == start.network
    obs = np.random.default_rng(0).normal(size=(3, 38)).astype(np.float32)
    delta = np.abs(np.asarray(expert(obs)) - np.asarray(start(obs))).max()
    assert 0.0 < delta < 0.5  # two steps away from the start
    assert 0.0 <= last["pass_gate"] <= 1.0


def test_keep_best_saves_the_policy_of_the_best_report(tmp_path):
    """``keep="best"``: policy/ holds the weights of the report with the highest held-out
    share (ties: the earlier). Here three large Adam steps from the shipped policy (38
    observations) lose the start's passes (measured: 14 of the 16 held-out cases at iteration
    0, none after), so the best is the start itself, not what ``keep="last"`` saves."""
    kw = dict(iterations=3, **SMALL)
    best = X.train_expert(SHIPPED, tmp_path / "b", X.ExpertConfig(keep="best", **kw), progress=False)
    last = X.train_expert(SHIPPED, tmp_path / "l", X.ExpertConfig(**kw), progress=False)
    meta = json.loads((tmp_path / "b" / "expert.json").read_text())
    reports = meta["reports"]
    assert [r["gate_cases"] + r["hover_cases"] for r in reports] == [16] * 4
    share = [(r["pass_gate"] * r["gate_cases"] + r["pass_hover"] * r["hover_cases"]) / 16 for r in reports]
    assert share[0] > 0.5 and max(share[1:]) < share[0]  # the situation this test is about
    assert meta["best_iteration"] == best["iteration"] == 0 and last["iteration"] == 3
    untimed = lambda rs: [{k: v for k, v in r.items() if k != "seconds"} for r in rs]  # noqa: E731
    assert untimed(reports) == untimed(json.loads((tmp_path / "l" / "expert.json").read_text())["reports"])
    obs = np.random.default_rng(1).normal(size=(5, 38)).astype(np.float32)
    act = lambda p: np.asarray(rundir.load_policy(p)(obs))  # noqa: E731
    np.testing.assert_array_equal(act(tmp_path / "b"), act(SHIPPED))
    assert np.abs(act(tmp_path / "l") - act(SHIPPED)).max() > 1e-3
    with pytest.raises(ValueError, match="keep"):
        X.ExpertConfig(keep="first")


def test_cli_refuses_a_missing_policy_in_one_line(tmp_path, capsys):
    rc = cli.main(["expert", str(tmp_path / "none"), "--out", str(tmp_path / "e")])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert last.startswith("error: ") and "no such policy" in last
    assert not (tmp_path / "e").exists()


def test_sigterm_saves_the_expert_so_far(tmp_path):
    """``aster-jax expert`` from the shipped policy (38 observations: the run config's
    ``env.obs.height``), stopped by SIGTERM mid-training, exits 130 and leaves a loadable
    38-observation policy and an expert.json that records the interruption."""
    import signal

    out = tmp_path / "e"
    env = dict(os.environ, PATH=os.path.dirname(sys.executable) + os.pathsep + os.environ.get("PATH", ""))
    proc = subprocess.Popen([ASTER_JAX, "expert", SHIPPED, "--out", str(out),
                             "--iterations", "100000", "--eval-every", "1", "--batch", "4",
                             "--horizon-steps", "20", "--eval-cases", "8", "--eval-steps", "40", "--after-steps", "10"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    for want in (0, 1):  # reports 0 and 1: both programs compiled, training under way
        line = proc.stdout.readline()
        assert line.startswith(f"expert: iteration {want}/100000"), line
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err[-2000:]
    meta = json.loads((out / "expert.json").read_text())
    assert meta["reports"][-1]["interrupted"] is True and meta["reports"][-1]["iteration"] >= 1
    assert rundir.load_policy(out).network.observation_size == rundir.load_policy(SHIPPED).network.observation_size == 38


def test_w_exit_charges_the_first_exit_once_per_step_left():
    """A policy that cuts the thrust (constant action tanh(-10)) falls out of the workspace
    from a hover at 1 m. The loss with ``w_exit`` exceeds the one without by exactly w_exit x
    (steps left after the first exit) x (floor and above penalties there), recomputed here
    from a plain rollout of ``dynamics.step`` with the same action."""
    from aster_jax import dynamics as dyn
    from aster_jax import env as E

    env_cfg = EnvConfig()
    nets, params = _fresh_networks()
    theta = jax.tree_util.tree_map(lambda x: x, params.policy)
    out_layer = theta["params"]["out"]
    theta["params"]["out"] = {"kernel": jnp.zeros_like(out_layer["kernel"]), "bias": jnp.full_like(out_layer["bias"], -10.0)}
    cfg = X.ExpertConfig(hover_share=1.0, horizon_steps=120)
    case = X.sample_case(jax.random.PRNGKey(3), env_cfg.dynamics_params(), env_cfg, cfg)
    x0 = case.state.x_q.at[2].set(1.0)
    case = case.replace(state=dyn.hover_state(case.params, x0))
    key = jax.random.PRNGKey(0)
    loss = {w: float(X.case_loss(nets, env_cfg, theta, case, key, 0.0, 120, dataclasses.replace(cfg, w_exit=w))[0])
            for w in (0.0, 1.0, 2.5)}

    step = jax.jit(dyn.step)
    a = jnp.tanh(jnp.full((4,), -10.0))
    lo, hi = jnp.asarray(env_cfg.episode.workspace_lo), jnp.asarray(env_cfg.episode.workspace_hi)
    s = case.state
    for t in range(120):
        s = step(case.params, s, a)
        if bool(E.outside_workspace(s.x_q, lo, hi) | E.outside_workspace(s.x_l, lo, hi)):
            break
    else:
        pytest.fail("the falling vehicle never left the workspace")
    z_q, z_l = float(s.x_q[2]), float(s.x_l[2])
    up = np.asarray(so3.quat_to_rot(s.quat))[:, 2]
    penalty = (cfg.w_floor * (max(0.35 - z_q, 0.0) ** 2 + max(0.25 - z_l, 0.0) ** 2)
               + cfg.w_above * max(float(up @ np.asarray(s.x_l - s.x_q)), 0.0) ** 2)
    assert 10 < t < 60 and penalty > 1.0  # a fall from 1 m: the payload is at the floor within ~0.4 s
    assert loss[1.0] - loss[0.0] == pytest.approx((120 - 1 - t) * penalty, rel=1e-3)
    assert loss[2.5] - loss[0.0] == pytest.approx(2.5 * (120 - 1 - t) * penalty, rel=1e-3)


def _coasting(cfg=X.ExpertConfig(hover_share=1.0)):
    """A 37-observation network with its output fixed at the hover command, and a case whose
    vehicle starts level at (0, 0, 2) m moving 2 m/s along x: ``(env_cfg, nets, theta, case, a_hover, s0)``."""
    from aster_jax import dynamics as dyn

    env_cfg = EnvConfig()
    nets, params = _fresh_networks()
    case = X.sample_case(jax.random.PRNGKey(3), env_cfg.dynamics_params(), env_cfg, cfg)
    a_hover = dyn.hover_action(case.params)
    theta = jax.tree_util.tree_map(lambda x: x, params.policy)
    out_layer = theta["params"]["out"]
    theta["params"]["out"] = {"kernel": jnp.zeros_like(out_layer["kernel"]),
                              "bias": jnp.asarray(out_layer["bias"]).at[:4].set(jnp.arctanh(a_hover))}
    s0 = dyn.hover_state(case.params, jnp.array([0.0, 0.0, 2.0]))
    v0 = jnp.array([2.0, 0.0, 0.0])
    return env_cfg, nets, theta, case, a_hover, s0.replace(v_q=v0, v_l=v0)


def test_w_next_adds_the_soft_minimum_toward_the_next_gate_after_the_pass():
    """A constant hover command carries a vehicle moving at 2 m/s along x through an upright
    gate 0.5 m ahead. The loss with ``w_next`` exceeds the one without by w_next x the soft
    minimum of ``gate_cost`` toward the next waypoint over the steps after the crossing,
    recomputed from a plain rollout of ``dynamics.step`` (pass step found by the plane
    crossing x = 0.5 m); without a pass the term is 0."""
    from aster_jax import dynamics as dyn

    cfg = X.ExpertConfig(hover_share=1.0)
    env_cfg, nets, theta, case, a_hover, s0 = _coasting(cfg)
    next_pos, eye = jnp.array([2.5, 0.0, 2.5]), jnp.eye(3)
    n = 60

    def loss(gate_x, w):
        c = case.replace(state=s0, gate_pos=jnp.array([gate_x, 0.0, 2.0]), gate_rot=eye, next_pos=next_pos, next_rot=eye)
        return float(X.case_loss(nets, env_cfg, theta, c, jax.random.PRNGKey(0), 0.0, n,
                                 dataclasses.replace(cfg, w_next=w))[0])

    step = jax.jit(dyn.step)
    s, costs, t_pass = s0, [], None
    for t in range(n):
        s1 = step(case.params, s, a_hover)
        R = so3.quat_to_rot(s1.quat)
        if t_pass is None and float(s.x_q[0]) < 0.5 <= float(s1.x_q[0]):
            t_pass = t
            assert abs(float(s1.x_q[2]) - 2.0) < 0.1 and float(jnp.trace(R)) > 2.9  # |dx| < L, level
        elif t_pass is not None:
            costs.append(float(X.gate_cost(s1.x_q, s1.v_q, R, next_pos, eye, cfg.w_vz)))
        s = s1
    assert t_pass is not None and 15 < t_pass < 35 and len(costs) > 20
    softmin = -float(jax.nn.logsumexp(-jnp.asarray(costs)))
    assert softmin > 1.0 and loss(0.5, 1.5) - loss(0.5, 0.0) == pytest.approx(1.5 * softmin, rel=1e-3)
    assert loss(5.0, 1.5) == loss(5.0, 0.0)  # gate out of reach within 0.6 s: no pass, no term
