"""Evaluation (aster_jax.evaluate, plots): metrics of scripted flights worked out by hand,
batch == one by one, determinism, the random tracks == the training sampler, the eval CLI
on an untrained policy, and one-line errors for bad input.

Scripted flights: no drag, no domain randomisation, hover thrust, upright, payload hanging
straight below, both bodies moving at the same velocity -> the system moves at exactly that
constant velocity (thrust (m_q + m_l) g balances gravity, tension m_l g holds the payload).
"""

import argparse
import dataclasses
import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from aster_jax import dynamics as dyn
from aster_jax import evaluate as ev
from aster_jax import hdss, so3
from aster_jax import tracks as tr
from aster_jax.env import AsterEnv, EnvConfig
from aster_jax.networks import NetworkConfig, make_networks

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


def test_random_tracks_equal_the_training_sampler():
    cfg = EnvConfig()
    batch = ev.random_tracks(6, 10, cfg, seed=3)
    for i in (0, 5):
        ref = tr.random_track(jax.random.fold_in(jax.random.PRNGKey(3), i), 10, cfg)
        np.testing.assert_array_equal(batch[i].pos, ref.pos)
        np.testing.assert_array_equal(batch[i].rot, ref.rot)
        np.testing.assert_array_equal(batch[i].resolved_start()[0], ref.resolved_start()[0])
        assert batch[i].time_limit_s == ref.time_limit_s == cfg.episode_length_s


def test_random_eval_tracks_are_the_papers_whatever_the_run_trained_on():
    """Sampler options that are not in the paper (training aids), and the run's own values of
    the protocol's options, leave ``--track random`` alone unless ``run_sampler`` asks for them."""
    aided = EnvConfig(wp_min_separation=1.0, wp_height_inverted_lo=1.5, wp_inverted_max_drop=0.0)
    paper = ev.resolve_tracks("random", 4, 10, 3, EnvConfig())
    for a, b in zip(ev.resolve_tracks("random", 4, 10, 3, aided), paper):
        np.testing.assert_array_equal(a.pos, b.pos)
    for a, b in zip(ev.resolve_tracks("random", 4, 10, 3, EnvConfig(wp_tilt_share=0.5)), paper):
        np.testing.assert_array_equal(a.rot, b.rot)  # no tilted gates either
    tilted = ev.resolve_tracks("random", 4, 10, 3, EnvConfig(wp_tilt_share=0.5), run_sampler=True)
    assert not np.allclose(np.stack([t.rot for t in tilted]), np.stack([t.rot for t in paper]))
    for a, b in zip(ev.resolve_tracks("random", 4, 10, 3, EnvConfig(wp_ahead_share=1.0)), paper):
        np.testing.assert_array_equal(a.pos, b.pos)  # no forced forward legs either
    ahead = ev.resolve_tracks("random", 4, 10, 3, EnvConfig(wp_ahead_share=1.0), run_sampler=True)
    assert not np.allclose(np.stack([t.pos for t in ahead]), np.stack([t.pos for t in paper]))
    # nor does the rest of the protocol: the inverted share, offsets, heights, region, heading
    # noise and the 10 s limit stay EnvConfig's defaults (a run trained on other values)
    other = EnvConfig(p_inverted=0.9, wp_offset_xy=1.0, wp_height=(1.0, 2.0), wp_region_xy=3.0,
                      heading_noise_deg=0.0, episode_length_s=4.0)
    for a, b in zip(ev.resolve_tracks("random", 4, 10, 3, other), paper):
        np.testing.assert_array_equal(a.pos, b.pos)
        np.testing.assert_array_equal(a.rot, b.rot)
        assert a.time_limit_s == b.time_limit_s == 10.0
    mine = ev.resolve_tracks("random", 4, 10, 3, other, run_sampler=True)
    assert np.concatenate([t.inverted for t in mine]).mean() > 0.6 and mine[0].time_limit_s == 4.0
    own = ev.resolve_tracks("random", 4, 10, 3, aided, run_sampler=True)
    inv = np.concatenate([t.inverted for t in own]).astype(bool)
    assert np.concatenate([t.pos[:, 2] for t in own])[inv].min() >= 1.5
    assert not np.allclose(np.stack([t.pos for t in own]), np.stack([t.pos for t in paper]))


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
    from aster_jax import train

    run = tmp_path_factory.mktemp("run")
    net = NetworkConfig()
    train.save_policy(run / "policy", net, make_networks(net).init(jax.random.PRNGKey(0)))
    # a run directory's config.json: eval reads the env config the policy was trained with
    (run / "config.json").write_text(json.dumps({"task": "aster", "env": EnvConfig(episode_length_s=4.0).to_dict()}))
    return run


def _eval(argv):
    p = argparse.ArgumentParser()
    ev.add_eval_arguments(p)
    return ev.run_eval(p.parse_args(argv))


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
    assert ev.random_tracks(1, 3, ev.load_eval_policy(untrained_policy)[1])[0].time_limit_s == 4.0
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
    assert ev.limits_line(ev.random_tracks(2, 3) + [tr.named_track("ribbon")]) == (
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


def test_a_height_observation_policy_flies_as_the_37_value_one_it_was_widened_from(tmp_path):
    """``env.obs_height``: P42 (the policy shipped before Q7hs, 37 inputs) widened to 38 inputs (zero weights on the height,
    ``train.widen_observation``), saved with an ``obs_height`` run config, is loaded by
    ``load_eval_policy`` with that config and flies the ribbon exactly as P42
    (same waypoints, time, speeds); without the config it is refused as a 38 -> 4 policy."""
    from aster_jax import train

    shipped, cfg37, _ = ev.load_eval_policy(Path(__file__).resolve().parents[1] / "results" / "policy" / "stages" / "P42")
    assert shipped.network.observation_size == 37 and not cfg37.obs_height
    run = tmp_path / "run"
    train.save_policy(run / "policy", dataclasses.replace(shipped.network, observation_size=38),
                      train.widen_observation(shipped.params, 38))
    (run / "config.json").write_text(json.dumps({"task": "aster", "env": cfg37.replace(obs_height=True).to_dict()}))
    wide, cfg38, _ = ev.load_eval_policy(run)
    assert cfg38.obs_height and wide.network.observation_size == 38
    ribbon = [tr.named_track("ribbon")]
    a = ev.evaluate_tracks(shipped, ribbon, ev.eval_env_config(cfg37, tracks=ribbon)).metrics[0]
    b = ev.evaluate_tracks(wide, ribbon, ev.eval_env_config(cfg38, tracks=ribbon)).metrics[0]
    assert a["success"] and a["waypoints_passed"] == 3
    for k in ("waypoints_passed", "success", "completion_time_s", "avg_speed_mps", "max_speed_mps"):
        assert a[k] == pytest.approx(b[k], abs=1e-4), k
    (run / "config.json").write_text(json.dumps({"task": "aster", "env": cfg37.to_dict()}))
    with pytest.raises(ev.EvalError, match="maps 38 -> 4 values, not the ASTER task's 37 -> 4"):
        ev.load_eval_policy(run)
