"""Evaluation (aster_jax.evaluate, report, plots): metrics of scripted flights worked out by
hand, the gate kinds of ``summarize`` counted by hand, batch == one by one, determinism, the
random tracks == the training sampler, the eval CLI on an untrained policy, and one-line
errors for bad input.

Scripted flights: no drag, no domain randomisation, hover thrust, upright, payload hanging
straight below, both bodies moving at the same velocity -> the system moves at exactly that
constant velocity (thrust (m_q + m_l) g balances gravity, tension m_l g holds the payload).
"""

import dataclasses
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from aster_jax import cli
from aster_jax import config as C
from aster_jax import dynamics as dyn
from aster_jax import evaluate as ev
from aster_jax import hdss, networks, rundir
from aster_jax import report as rp
from aster_jax import tracks as tr
from aster_jax.config import EnvConfig
from aster_jax.env import AsterEnv
from aster_jax.networks import NetworkConfig, make_networks
from aster_jax.sampler import SamplerConfig

HOVER_ACTION = np.array([2.0 / 3.5 - 1.0, 0.0, 0.0, 0.0], np.float32)  # T_cmd = T_max / 3.5 = (m_q + m_l) g
CFG = EnvConfig(randomize={}, dynamics={"drag_q": 0.0}, hdss=hdss.HDSSConfig(hdss_fraction=0.0))


def hover_policy(obs):
    return jnp.asarray(HOVER_ACTION)


def line_track(xs, z=1.5, start=(0.0, 0.0, 1.5), time_limit=3.0, name="line"):
    pos = np.array([[x, 0.0, z] for x in xs], float)
    rot = np.stack([np.eye(3)] * len(xs))  # upright, x_T = +x_W
    return tr.Track(name=name, pos=pos, rot=rot, start_pos=np.array(start, float), start_yaw=0.0,
                    time_limit_s=time_limit)


def fly_scripted(track, x0, v0, n_steps=400):
    """Fly ``track`` from the state (x_q = x0, v_q = v_l = v0, payload below) with hover commands."""
    env = AsterEnv(CFG, track=track)
    p = CFG.dynamics_params()

    def run():
        state0 = jax.vmap(env.reset_with_track)(jax.random.split(jax.random.PRNGKey(0), 1),
                                                tr.stack_tracks([track]))
        x_q = jnp.asarray(x0, jnp.float32)
        sys = dyn.make_state(p, x_q, x_l=x_q - jnp.array([0.0, 0.0, 0.4]), v_q=jnp.asarray(v0, jnp.float32),
                             v_l=jnp.asarray(v0, jnp.float32))
        sys = jax.tree_util.tree_map(lambda a: a[None], sys)
        ps = state0.pipeline_state.replace(sys=sys)
        return ev.rollout(hover_policy, env, state0.replace(pipeline_state=ps), n_steps, record=True)

    stats, rec = jax.jit(run)()
    return jax.tree_util.tree_map(lambda a: np.asarray(a)[..., 0] if a.ndim == 1 else np.asarray(a)[0], stats), rec


def test_constant_velocity_flight_through_three_gates_by_hand():
    # x(t) = 2 t m; gates at x = 1.01, 2.01, 3.01: the plane crossing (x - x_wp <= 0 before,
    # > 0 after) happens on step k with 0.02 (k - 1) <= x_wp < 0.02 k, i.e. k = 51, 101, 151.
    track = line_track([1.01, 2.01, 3.01])
    stats, rec = fly_scripted(track, (0.0, 0.0, 1.5), (2.0, 0.0, 0.0))
    assert int(stats.passed) == 3 and bool(stats.completed) and not bool(stats.crashed)
    assert int(stats.steps) == 151
    assert float(stats.completion_time) == pytest.approx(1.51, abs=1e-6)
    np.testing.assert_allclose(stats.gate_time, [0.51, 1.01, 1.51], atol=1e-6)
    np.testing.assert_allclose(stats.gate_att, 0.0, atol=0.05)  # deg, upright == gate frame
    # closest approach: 0.01 m (the pre-step state is 0.01 m before each gate)
    np.testing.assert_allclose(stats.gate_min_dist, 0.01, atol=1e-4)
    np.testing.assert_allclose(stats.gate_closest_att, 0.0, atol=0.05)
    assert float(stats.speed_sum) / int(stats.steps) == pytest.approx(2.0, abs=1e-4)
    assert float(stats.speed_max) == pytest.approx(2.0, abs=1e-4)
    assert float(stats.above_time) == 0.0 and float(stats.slack_time) == 0.0
    # the recording holds the 151 states before each step, x = 0.02 t
    valid = np.asarray(rec.valid)[:, 0]
    assert valid.sum() == 151 and valid[:151].all()
    np.testing.assert_allclose(np.asarray(rec.x_q)[:151, 0, 0], 0.02 * np.arange(151), atol=1e-4)


def test_crash_into_the_ground_is_detected_with_its_cause_and_time():
    # payload 0.4 m below the quadrotor, z_l(t) = 0.605 - 2 t: below z = 0.1 first after step
    # k = 26 (z_l = 0.085); the quadrotor (z = 0.485) is still inside.
    track = line_track([3.0], z=1.5)
    stats, _ = fly_scripted(track, (0.0, 0.0, 1.005), (0.0, 0.0, -2.0))
    assert bool(stats.crashed) and not bool(stats.completed)
    assert int(stats.steps) == 26
    names = [c for c, f in zip(ev.CRASH_CAUSES, stats.cause) if f > 0.5]
    assert names == ["payload_ground"]
    assert int(stats.passed) == 0 and np.isnan(stats.gate_time).all()


def test_metrics_and_summary_of_an_evaluation():
    # through evaluate_tracks: the hover start at rest under hover commands stays put ->
    # time-out after the track's 0.5 s, nothing passed, speed 0, success 0.
    track = line_track([1.5], time_limit=0.5)
    res = ev.evaluate_tracks(hover_policy, [track], CFG, record=True)
    m = res.metrics[0]
    assert m["timed_out"] and not m["crashed"] and not m["success"] and m["waypoints_passed"] == 0
    assert m["flight_time_s"] == pytest.approx(0.5)
    assert m["max_speed_mps"] < 1e-3 and m["completion_time_s"] is None
    assert m["gate_min_dist_m"][0] == pytest.approx(1.5, abs=1e-3)  # hover start 1.5 m before the gate
    assert m["gate_closest_att_err_deg"][0] == pytest.approx(0.0, abs=0.05)  # upright, yaw 0, like the gate
    assert res.flights[0].x_q.shape == (50, 3)
    ok = dict(m, success=True, timed_out=False, completion_time_s=6.0, avg_speed_mps=3.0, max_speed_mps=5.0)
    crash = dict(m, timed_out=False, crashed=True, crash_cause="quad_wall+payload_wall")
    s = ev.summarize([ok, dict(ok, completion_time_s=7.0), crash, m])
    assert s["success_rate"] == 0.5 and s["mean_completion_time_s"] == pytest.approx(6.5)
    assert s["crashes"] == 1 and s["timeouts"] == 1 and s["tracks"] == 4
    assert s["crash_causes"] == {"quad_wall": 1, "payload_wall": 1}


def _gates(inverted, times):
    """A synthetic metrics dict: gates of kind ``inverted`` passed at ``times`` (None: not)."""
    passed = sum(t is not None for t in times)
    done = passed == len(times)
    return {"track": "t", "n_waypoints": len(times), "gate_inverted": list(inverted), "gate_time_s": list(times),
            "waypoints_passed": passed, "success": done, "crashed": not done, "crash_cause": "" if done else "quad_ground",
            "timed_out": False, "completion_time_s": times[-1] if done else None, "avg_speed_mps": 2.0,
            "max_speed_mps": 4.0, "payload_above_rotor_s": 0.0}


def test_gate_kinds_of_a_summary_counted_by_hand():
    """``gate_kinds``: a gate is reached when the gate before it was passed; its kind is
    ``inverted_first`` (gate 0, inverted), ``after_inverted`` (the gate before was inverted),
    else ``inverted_from_flight`` / ``upright_from_flight``; an upright first gate counts for none."""
    U, I, x = False, True, None
    metrics = [
        # up0 (none) passed; inv1 from flight passed; up2 after inverted passed; inv3 from flight
        # missed; inv4 after a missed gate: not reached
        _gates([U, I, U, I, I], [0.5, 1.0, 1.5, x, x]),
        # inv0 first passed; up1 after inverted passed; up2 upright from flight missed; inv3 not reached
        _gates([I, U, U, I], [0.7, 1.2, x, x]),
        # inv0 first missed; gate 1 after it is not reached, even if it were marked passed
        _gates([I, I], [x, 0.9]),
        # up1 upright from flight passed; inv2 from flight missed
        _gates([U, U, I], [0.4, 0.8, x]),
        # every gate passed: up0 (none), up1 upright from flight, inv2 from flight, inv3 after inverted
        _gates([U, U, I, I], [0.3, 0.6, 0.9, 1.2]),
    ]
    want = {"inverted_from_flight": {"reached": 4, "passed": 2}, "upright_from_flight": {"reached": 3, "passed": 2},
            "after_inverted": {"reached": 3, "passed": 3}, "inverted_first": {"reached": 2, "passed": 1}}
    assert ev.gate_kinds(metrics) == want
    s = ev.summarize(metrics)
    assert {k: s[k] for k in want} == want
    assert s["tracks"] == 5 and s["successes"] == 1 and s["crashes"] == 4
    assert rp.summary_line(s).endswith("inverted gates from flight 2/4")
    assert ev.gate_kinds([]) == {k: {"reached": 0, "passed": 0} for k in want}
    # a first gate is reached from the hover start: an inverted one counts (inverted_first)
    # even when missed, an upright one for no kind
    assert ev.gate_kinds([_gates([U], [x])]) == {k: {"reached": 0, "passed": 0} for k in want}
    assert ev.gate_kinds([_gates([I], [x])])["inverted_first"] == {"reached": 1, "passed": 0}


def test_random_tracks_equal_the_training_sampler():
    cfg = EnvConfig()
    batch = ev.random_tracks(6, 10, cfg, seed=3)
    for i in (0, 5):
        ref = tr.random_track(jax.random.fold_in(jax.random.PRNGKey(3), i), 10, cfg.sampler, cfg.episode.length_s)
        np.testing.assert_array_equal(batch[i].pos, ref.pos)
        np.testing.assert_array_equal(batch[i].rot, ref.rot)
        np.testing.assert_array_equal(batch[i].resolved_start()[0], ref.resolved_start()[0])
        assert batch[i].time_limit_s == ref.time_limit_s == cfg.episode.length_s


def test_random_eval_tracks_are_the_papers_whatever_the_run_trained_on():
    """The run's own values of the protocol's sampler options and time limit leave ``--track
    random`` alone (``protocol_config``) unless ``run_sampler`` asks for them."""
    paper = ev.resolve_tracks("random", 4, 10, 3, EnvConfig())
    # the inverted share, offsets, heights, region, heading noise and the 10 s limit stay the
    # protocol's (SamplerConfig's and EpisodeConfig's defaults) for a run trained on other values
    other = dataclasses.replace(
        EnvConfig(), sampler=SamplerConfig(p_inverted=0.9, offset_xy=1.0, height=(1.0, 2.0), region_xy=3.0,
                                           heading_noise_deg=0.0),
        episode=dataclasses.replace(EnvConfig().episode, length_s=4.0))
    proto = ev.protocol_config(other)
    assert proto.sampler == SamplerConfig() and proto.episode.length_s == 10.0
    assert proto.episode.workspace_lo == other.episode.workspace_lo and proto.obs == other.obs
    for a, b in zip(ev.resolve_tracks("random", 4, 10, 3, other), paper):
        np.testing.assert_array_equal(a.pos, b.pos)
        np.testing.assert_array_equal(a.rot, b.rot)
        assert a.time_limit_s == b.time_limit_s == 10.0
    mine = ev.resolve_tracks("random", 4, 10, 3, other, run_sampler=True)
    assert np.concatenate([t.inverted for t in mine]).mean() > 0.6 and mine[0].time_limit_s == 4.0
    pos = np.concatenate([t.pos for t in mine])
    assert pos[:, 2].min() >= 1.0 and pos[:, 2].max() <= 2.0 and np.abs(pos[:, :2]).max() <= 3.0
    assert not np.allclose(np.stack([t.pos for t in mine]), np.stack([t.pos for t in paper]))
    # the paper's heights and region: its random walk leaves the run's narrower ones
    paper_pos = np.concatenate([t.pos for t in paper])
    assert paper_pos[:, 2].min() < 1.0 or paper_pos[:, 2].max() > 2.0 or np.abs(paper_pos[:, :2]).max() > 3.0


def _random_linear_policy():
    """A fixed random feedback policy (its flights differ from track to track)."""
    w = 0.6 * jax.random.normal(jax.random.PRNGKey(7), (4, 37)) / math.sqrt(37)
    b = jnp.asarray(HOVER_ACTION)
    return lambda obs: jnp.tanh(jnp.arctanh(b * 0.999) + w @ obs)


def test_vmapped_batch_equals_tracks_one_by_one_and_is_deterministic():
    policy = _random_linear_policy()
    cfg = ev.eval_env_config()
    tracks = ev.random_tracks(3, 4, cfg, seed=1)
    keys = jax.random.split(jax.random.PRNGKey(5), 3)
    batch = ev.evaluate_tracks(policy, tracks, cfg, keys=keys, record=True)
    assert len({m["flight_time_s"] for m in batch.metrics}) > 1  # the flights differ
    for i, t in enumerate(tracks):
        one = ev.evaluate_tracks(policy, [t], cfg, keys=keys[i:i + 1], record=True)
        for k, v in one.metrics[0].items():
            if isinstance(v, float):
                assert v == pytest.approx(batch.metrics[i][k], rel=1e-4, abs=1e-4), k
            elif isinstance(v, list):
                np.testing.assert_allclose(np.array(v, float), np.array(batch.metrics[i][k], float), rtol=1e-4, atol=1e-4)
            else:
                assert v == batch.metrics[i][k], k
        np.testing.assert_allclose(one.flights[0].x_q, batch.flights[i].x_q, atol=1e-4)
    ev._RUNNERS.clear()  # recompile: the same numbers again
    again = ev.evaluate_tracks(policy, tracks, cfg, keys=keys, record=True)
    assert again.metrics == batch.metrics
    np.testing.assert_array_equal(again.flights[2].x_q, batch.flights[2].x_q)


def test_eval_env_config_scales_payload_mass_and_cable_length():
    cfg = ev.eval_env_config(EnvConfig(), payload_mass_scale=1.4, cable_length_scale=0.6)
    p = cfg.dynamics_params()
    assert float(p.m_l) == pytest.approx(0.035 * 1.4) and float(p.l) == pytest.approx(0.4 * 0.6)
    assert dict(cfg.randomize) == {} and cfg.hdss.hdss_fraction == 0.0
    assert float(p.T_max) == pytest.approx(3.5 * 9.81 * 0.35, rel=1e-6)  # a vehicle property: unchanged
    with pytest.raises(ev.EvalError):
        ev.eval_env_config(EnvConfig(), payload_mass_scale=0.0)


# ----------------------------------------------------------------------------- CLI


@pytest.fixture(scope="module")
def untrained_policy(tmp_path_factory):
    run = tmp_path_factory.mktemp("run")
    net = NetworkConfig()
    rundir.save_policy(run / "policy", net, make_networks(net).init(jax.random.PRNGKey(0)))
    # a run directory's config.json: eval reads the env config the policy was trained with
    rundir.write_config(run, C.override(C.TrainConfig(), "env.episode.length_s", 4.0))
    return run


def _eval(argv):
    return cli.main(["eval", *argv])


def test_eval_cli_on_an_untrained_policy_writes_figure_animation_and_report(untrained_policy, tmp_path, capsys):
    out = tmp_path / "eval"
    own = tr.named_track("ribbon").to_dict()
    own["name"] = "my_ribbon"
    (tmp_path / "mine.json").write_text(json.dumps(own))
    rc = _eval([str(untrained_policy / "policy"), "--track", "ribbon", "--track", "random", "--num-tracks", "3",
                "--num-waypoints", "3", "--track", str(tmp_path / "mine.json"), "--out", str(out), "--animate"])
    text = capsys.readouterr().out
    assert rc == 0
    assert "ribbon" in text and "random (3 tracks" in text and "success" in text
    assert (out / "ribbon_3d.png").stat().st_size > 10_000
    assert (out / "ribbon.gif").stat().st_size > 10_000
    assert (out / "random-s0-000_3d.png").exists() and not (out / "random-s0-001_3d.png").exists()
    report = (out / "report.md").read_text()
    assert "Command:" in report and "ribbon" in report and "attitude error at traversal" in report
    data = json.loads((out / "metrics.json").read_text())
    assert len(data["tracks"]) == 5 and data["random_summary"]["tracks"] == 3
    assert data["tracks"][4]["track"] == "my_ribbon" and (out / "my_ribbon_3d.png").exists()
    assert data["tracks"][4]["flight_time_s"] == data["tracks"][0]["flight_time_s"]  # the same track, flown the same
    # the untrained policy (action ~ 0: thrust T_max / 2 = 1.75 g) climbs into the ceiling
    assert data["tracks"][0]["crash_cause"] == "quad_wall" and data["tracks"][0]["waypoints_passed"] == 0
    # random tracks take the run's episode length (4 s) as their time limit
    assert ev.random_tracks(1, 3, rp.load_policy(untrained_policy).env_config)[0].time_limit_s == 4.0
    lines = (out / "metrics.csv").read_text().splitlines()
    assert len(lines) == 6 and lines[0].startswith("track,")


def test_eval_cli_time_limit_overrides_every_tracks_limit(untrained_policy, tmp_path, capsys):
    # the untrained policy climbs for ~1.4 s before it hits the ceiling (8 m): a 0.5 s limit ends
    # both flights first, at 50 control steps, as time-outs
    out = tmp_path / "eval"
    rc = _eval([str(untrained_policy), "--track", "ribbon", "--track", "random", "--num-tracks", "1",
                "--num-waypoints", "3", "--time-limit", "0.5", "--no-figure", "--out", str(out)])
    assert rc == 0 and "time limit 0.5 s" in capsys.readouterr().out
    data = json.loads((out / "metrics.json").read_text())
    assert [m["timed_out"] for m in data["tracks"]] == [True, True]
    assert [m["flight_time_s"] for m in data["tracks"]] == pytest.approx([0.5, 0.5])
    assert "Time limit: 0.5 s for every track (--time-limit)." in (out / "report.md").read_text()
    assert rp.limits_line(ev.random_tracks(2, 3) + [tr.named_track("ribbon")]) == (
        f"random tracks 10 s, ribbon {tr.named_track('ribbon').time_limit_s:g} s")


@pytest.mark.parametrize("case", ["unknown_track", "bad_file", "not_policy", "missing_policy", "bad_scale",
                                  "bad_time_limit"])
def test_bad_input_gives_a_one_line_error_and_exit_2(case, untrained_policy, tmp_path, capsys):
    pol = str(untrained_policy)
    bad = tmp_path / "bad.json"
    bad.write_text('{"waypoints": [{"pos": [1, 2]}]}')
    argv = {
        "unknown_track": [pol, "--track", "no_such_track"],
        "bad_file": [pol, "--track", str(bad)],
        "not_policy": [str(tmp_path), "--track", "ribbon"],
        "missing_policy": [str(tmp_path / "nope"), "--track", "ribbon"],
        "bad_scale": [pol, "--payload-mass-scale", "-1"],
        "bad_time_limit": [pol, "--time-limit", "0"],
    }[case]
    rc = _eval(argv + ["--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert err.startswith("error: ") and "\n" not in err
    if case == "bad_file":
        assert "waypoint 0" in err and "pos" in err
    if case == "unknown_track":
        assert "no_such_track" in err and "ribbon" in err


@pytest.mark.slow
def test_reproduce_paper_table4_quick_writes_markdown_csv_and_figure(untrained_policy, tmp_path):
    import importlib.util
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "reproduce_paper.py"
    spec = importlib.util.spec_from_file_location("reproduce_paper", script)
    rp = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(rp)
    assert rp.main(["table4", str(untrained_policy), "--quick", "--out", str(tmp_path)]) == 0
    md = (tmp_path / "table4_loops.md").read_text()
    assert "Command: `" in md and "table4" in md and "QUICK MODE" in md
    assert "| single_loop |" in md and "0.98" in md and "7.05" in md  # beside the paper's numbers
    rows = (tmp_path / "table4_loops.csv").read_text().splitlines()
    assert len(rows) == 3 and rows[1].startswith("single_loop,3,0,crash (quad_wall)")
    assert (tmp_path / "table4_loops.png").stat().st_size > 10_000
    assert rp.main(["table2", str(tmp_path / "nope"), "--quick", "--out", str(tmp_path)]) == 2


def _without_height(params):
    """The shipped policy's params without its last input (the height): a 37-value policy."""
    def narrow(module):
        first = module["params"]["hidden_0"]
        return {**module, "params": {**module["params"], "hidden_0": {**first, "kernel": first["kernel"][:37]}}}

    st = params.obs_stats
    st = st.replace(mean=st.mean[:37], std=st.std[:37], summed_variance=st.summed_variance[:37])
    return networks.PolicyParams(policy=narrow(params.policy), value=narrow(params.value), obs_stats=st)


def test_a_height_observation_policy_flies_as_the_37_value_one_it_was_widened_from(tmp_path):
    """``env.obs.height``: a 37-input policy (the shipped one, heading frame, with its height
    input cut off; it still flies the ribbon) widened to 38 inputs (zero weights on the height,
    ``networks.widen_observation``), saved with an ``obs.height`` run config, is loaded by
    ``rp.load_policy`` with that config and flies the ribbon exactly as the 37-input one
    (same waypoints, time, speeds); with a 37-value run config it is refused as a 38 -> 4 policy."""
    shipped = rp.load_policy(Path(__file__).resolve().parents[1] / "results" / "policy")
    assert shipped.policy.network.observation_size == 38 and shipped.env_config.obs.height
    cfg37 = C.override(shipped.env_config, "obs.height", False)
    assert cfg37.observation_size == 37 and cfg37.obs.frame == "heading"
    net37 = dataclasses.replace(shipped.policy.network, observation_size=37)
    narrow = tmp_path / "narrow"
    rundir.save_policy(narrow / "policy", net37, _without_height(shipped.policy.params))
    rundir.write_config(narrow, dataclasses.replace(shipped.config, env=cfg37))
    saved37 = rp.load_policy(narrow)
    assert saved37.policy.network.observation_size == 37 and not saved37.env_config.obs.height
    run = tmp_path / "run"
    rundir.save_policy(run / "policy", dataclasses.replace(net37, observation_size=38),
                       networks.widen_observation(saved37.policy.params, 38))
    rundir.write_config(run, C.override(saved37.config, "env.obs.height", True))
    wide = rp.load_policy(run)
    assert wide.env_config.obs.height and wide.policy.network.observation_size == 38
    ribbon = [tr.named_track("ribbon")]
    a = ev.evaluate_tracks(saved37.policy, ribbon, ev.eval_env_config(saved37.env_config, tracks=ribbon)).metrics[0]
    b = ev.evaluate_tracks(wide.policy, ribbon, ev.eval_env_config(wide.env_config, tracks=ribbon)).metrics[0]
    assert a["success"] and a["waypoints_passed"] == 3
    for k in ("waypoints_passed", "success", "completion_time_s", "avg_speed_mps", "max_speed_mps"):
        assert a[k] == pytest.approx(b[k], abs=1e-4), k
    rundir.write_config(run, saved37.config)
    with pytest.raises(ev.EvalError, match="maps 38 -> 4 values, not the ASTER task's 37 -> 4"):
        rp.load_policy(run)
