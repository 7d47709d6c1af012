"""Run-level checks (aster_jax.train, ``aster-jax train``): typed overrides, checkpoint and
policy round-trip, resume equivalence (also after kill -9), one-line errors, the smoke preset."""

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from aster_jax import train as T
from aster_jax.networks import make_networks

# 8 chunks of 2 iterations of the point-mass task; seconds on a CPU.
SMALL = ["task=point_mass", "num_envs=32", "unroll_length=8", "num_minibatches=2", "num_epochs=2",
         "total_env_steps=4096", "iterations_per_call=2", "checkpoint_every=1", "hidden_sizes=32,32"]


CACHE = os.environ.get("ASTER_JAX_CACHE", str(Path(__file__).resolve().parents[1] / ".jax_cache"))


def _cli(*args, timeout=240, **popen):
    env = dict(os.environ, JAX_PLATFORMS="cpu", ASTER_JAX_CACHE=CACHE)  # the cache conftest uses
    return subprocess.run([sys.executable, "-m", "aster_jax.cli", "train", *args], env=env, capture_output=True,
                          text=True, timeout=timeout, **popen)


def _rows(run_dir):
    with open(Path(run_dir) / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


def _run(out, **kw):
    return T.train(T.preset("point_mass"), out, overrides=SMALL, progress=False, tensorboard=False,
                   cache_dir=CACHE, **kw)


def test_overrides_are_typed_and_checked():
    cfg = T.apply_overrides(T.preset("point_mass"),
                            ["ppo.num_envs=256", "gamma=0.9", "env.dt=0.05", "normalize_observations=true",
                             "hidden_sizes=[64,32]"])
    assert cfg.ppo.num_envs == 256 and isinstance(cfg.ppo.num_envs, int)
    assert cfg.ppo.gamma == 0.9 and cfg.env.dt == 0.05
    assert cfg.ppo.network.normalize_observations is True and cfg.ppo.network.hidden_sizes == (64, 32)
    for bad, message in (["num_envs=abc", "cannot read 'abc' as int"], ["nope=1", "unknown config field 'nope'"],
                         ["num_envs=0", "num_envs must be positive"], ["num_envs", "must look like name=value"],
                         ["task=mars", "unknown task 'mars'"]):
        with pytest.raises(T.TrainError, match=message):
            T.apply_overrides(T.preset("point_mass"), [bad])
    # the resolved config survives JSON
    assert T.config_from_dict(json.loads(json.dumps(T.config_to_dict(cfg)))) == cfg
    # Optional fields: a value or none
    aster = T.apply_overrides(T.preset("smoke"), ["env.wp_height_inverted_lo=1.5"])
    assert aster.env.wp_height_inverted_lo == 1.5
    assert T.apply_overrides(aster, ["wp_height_inverted_lo=none"]).env.wp_height_inverted_lo is None
    assert T.config_from_dict(json.loads(json.dumps(T.config_to_dict(aster)))) == aster


def test_checkpoint_and_policy_round_trip(tmp_path):
    result = _run(tmp_path / "run")
    assert result.iterations == 16 and not result.interrupted
    cfg = T.config_from_dict(json.loads((tmp_path / "run" / "config.json").read_text()))
    assert cfg.ppo.num_envs == 32 and cfg.task == "point_mass"
    obs = np.random.default_rng(0).normal(size=(5, 4)).astype(np.float32)
    from_run = T.load_policy(tmp_path / "run")
    from_ckpt = T.load_policy(tmp_path / "run" / "checkpoints" / "16")
    np.testing.assert_array_equal(from_run(obs), from_ckpt(obs))
    # rebuilt by hand from the checkpointed TrainState: the same deterministic action tanh(mean)
    nets = make_networks(from_run.network)
    mean = np.asarray(nets.dist_params(from_run.params, obs))[:, :2]
    np.testing.assert_allclose(from_run(obs), np.tanh(mean), rtol=1e-6)
    assert np.all(np.abs(from_run(obs)) <= 1.0)
    assert len(_rows(tmp_path / "run")) == 16
    assert any((tmp_path / "run" / "checkpoints").iterdir())


def test_resume_gives_the_same_result_as_an_uninterrupted_run(tmp_path):
    full = _run(tmp_path / "full")
    part = _run(tmp_path / "part", max_calls=3)
    assert part.iterations == 6
    resumed = T.train(None, resume=tmp_path / "part", progress=False, tensorboard=False, cache_dir=CACHE)
    assert resumed.iterations == full.iterations == 16
    a, b = _rows(tmp_path / "full"), _rows(tmp_path / "part")
    assert [r["iteration"] for r in a] == [r["iteration"] for r in b]
    for ra, rb in zip(a, b):
        for k in ra:
            if k != "wall_s":
                assert float(ra[k]) == pytest.approx(float(rb[k]), rel=1e-5, abs=1e-6), k
    obs = np.random.default_rng(1).normal(size=(7, 4)).astype(np.float32)
    np.testing.assert_allclose(T.load_policy(tmp_path / "part")(obs), T.load_policy(tmp_path / "full")(obs),
                               rtol=1e-5, atol=1e-6)


def test_kill_9_loses_at_most_the_last_chunk_and_resume_matches(tmp_path):
    run = tmp_path / "killed"
    args = ["--preset", "point_mass", "--no-progress", "--out", str(run)]
    for s in SMALL + ["total_env_steps=40960"]:  # 80 chunks, so the kill lands mid-run
        args += ["--set", s]
    proc = subprocess.Popen([sys.executable, "-m", "aster_jax.cli", "train", *args],
                            env=dict(os.environ, JAX_PLATFORMS="cpu", ASTER_JAX_CACHE=CACHE), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    deadline = time.time() + 120
    while time.time() < deadline and len(T._checkpoint_steps(run / "checkpoints")) < 2:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    steps = T._checkpoint_steps(run / "checkpoints")
    assert steps and steps[-1] < 160, "the run finished before it could be killed"
    done = _cli("--resume", str(run), "--no-progress", "--set", "total_env_steps=4096")
    assert done.returncode == 0, done.stderr[-2000:]
    reference = _run(tmp_path / "reference")
    assert reference.iterations == 16
    rows, ref = _rows(run), _rows(tmp_path / "reference")
    assert [r["iteration"] for r in rows] == [r["iteration"] for r in ref]
    assert float(rows[-1]["loss/value"]) == pytest.approx(float(ref[-1]["loss/value"]), rel=1e-5)


def test_a_signal_while_a_checkpoint_is_written_waits_for_it():
    it = T._Interrupts()
    old = signal.signal(signal.SIGTERM, it.handler)
    try:
        with pytest.raises(KeyboardInterrupt):  # outside a checkpoint: at once
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(1)
        finished = []
        with pytest.raises(KeyboardInterrupt):  # inside: once the block is done
            with it.held():
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(0.05)
                finished.append(True)
        assert finished == [True] and not it.pending
        with it.held():  # no signal: nothing raised
            pass
    finally:
        signal.signal(signal.SIGTERM, old)


def test_a_signal_inside_nested_held_blocks_waits_for_the_outermost():
    it = T._Interrupts()
    old = signal.signal(signal.SIGTERM, it.handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            with it.held():
                with it.held():  # a checkpoint inside a held final stretch
                    os.kill(os.getpid(), signal.SIGTERM)
                    time.sleep(0.05)
                assert it.pending  # not raised at the inner block's end
        with it.held(raise_pending=False):  # the final save: remembered only
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.05)
        assert it.pending
    finally:
        signal.signal(signal.SIGTERM, old)


def test_sigterm_during_the_final_save_still_writes_the_policy(tmp_path, monkeypatch):
    # SIGTERM arrives while the finished run writes policy/: the policy and the last
    # checkpoint are completed and the run counts as finished. (Before, train restored the
    # caller's handlers before its final save, so the signal cut that save off; here the
    # caller's handler raises, as Python's default SIGINT handler does.)
    real = T.save_policy

    def sigterm_then_save(*a, **kw):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.05)
        return real(*a, **kw)

    def caller(signum, frame):
        raise RuntimeError("the caller's handler ran inside train")

    monkeypatch.setattr(T, "save_policy", sigterm_then_save)
    old = signal.signal(signal.SIGTERM, caller)
    try:
        done = _run(tmp_path / "run")
        assert signal.getsignal(signal.SIGTERM) is caller  # the caller's handler is back
    finally:
        signal.signal(signal.SIGTERM, old)
    assert done.iterations == 16 and not done.interrupted
    T.verify_digest(tmp_path / "run" / "checkpoints" / "16")
    obs = np.random.default_rng(0).normal(size=(5, 4)).astype(np.float32)
    np.testing.assert_array_equal(T.load_policy(tmp_path / "run")(obs),
                                  T.load_policy(tmp_path / "run" / "checkpoints" / "16")(obs))


def test_sigterm_during_a_checkpoint_still_leaves_a_resumable_run(tmp_path, monkeypatch):
    # SIGTERM arrives while the first checkpoint's digest is being written: the digest is
    # finished, the run stops there as interrupted, and it resumes to the end. (Before the
    # signal was held, the interrupt cut the digest off, and a signal inside orbax's save left
    # a half-written step folder that the final save then collided with.)
    real = T.write_digest
    calls = []

    def digest_then_sigterm(path):
        calls.append(path)
        if len(calls) == 1:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.05)
        return real(path)

    monkeypatch.setattr(T, "write_digest", digest_then_sigterm)
    part = _run(tmp_path / "part")
    assert part.interrupted and part.iterations == 2
    monkeypatch.setattr(T, "write_digest", real)
    assert (tmp_path / "part" / "checkpoints" / "2" / T.DIGEST).is_file()
    T.verify_digest(tmp_path / "part" / "checkpoints" / "2")
    resumed = T.train(None, resume=tmp_path / "part", progress=False, tensorboard=False, cache_dir=CACHE)
    assert resumed.iterations == 16 and not resumed.interrupted


def test_corrupt_checkpoint_and_bad_override_give_one_line_errors(tmp_path):
    _run(tmp_path / "run", max_calls=2)
    config_before = (tmp_path / "run" / "config.json").read_text()
    bad = _cli("--preset", "point_mass", "--set", "num_envs=many", "--out", str(tmp_path / "other"))
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
    assert bad.stderr.strip().splitlines()[-1].startswith("error: ") and "num_envs" in bad.stderr
    assert not (tmp_path / "other").exists()
    clash = _cli("--resume", str(tmp_path / "run"), "--set", "num_envs=64")
    assert clash.returncode == 2 and "cannot change ppo.num_envs" in clash.stderr
    exists = _cli("--preset", "point_mass", "--out", str(tmp_path / "run"))
    assert exists.returncode == 2 and "already holds a run" in exists.stderr
    # corrupt the latest checkpoint's arrays
    latest = tmp_path / "run" / "checkpoints" / "4" / "state"
    for f in latest.rglob("*"):
        if f.is_file() and f.name not in ("_METADATA", "commit_success.txt"):
            f.write_bytes(b"garbage")
    corrupt = _cli("--resume", str(tmp_path / "run"), "--no-progress")
    assert corrupt.returncode == 2 and "Traceback" not in corrupt.stderr, corrupt.stderr[-2000:]
    last = corrupt.stderr.strip().splitlines()[-1]
    assert last.startswith("error: checkpoint") and "corrupt or does not match" in last
    assert "state/" in last and "damaged" in last  # caught by the digest, before orbax reads garbage
    assert (tmp_path / "run" / "config.json").read_text() == config_before  # nothing lost
    assert len(_rows(tmp_path / "run")) == 4
    with pytest.raises(T.TrainError, match="not a run directory"):
        T.load_policy(tmp_path / "nowhere")
    # one flipped byte in a parameter blob, which orbax itself may read without complaint
    step2 = tmp_path / "run" / "checkpoints" / "2"
    assert T.load_policy(step2).network.hidden_sizes == (32, 32)
    blob = max((f for f in (step2 / "policy").rglob("*") if f.is_file()), key=lambda f: f.stat().st_size)
    data = bytearray(blob.read_bytes())
    data[len(data) // 2] ^= 0x01
    blob.write_bytes(bytes(data))
    with pytest.raises(T.TrainError, match=f"{blob.relative_to(step2)} differs from its SHA-256"):
        T.load_policy(step2)


def test_smoke_preset_end_to_end_through_the_cli(tmp_path):
    pytest.importorskip("aster_jax.env")
    # A generous limit: it catches a compile that blows up, not a busy machine (this
    # takes ~80 s alone on a 2-core CPU, mostly compiling, and longer beside another worker).
    proc = _cli("--preset", "smoke", "--out", str(tmp_path / "smoke"), timeout=400)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "compile_s:" in proc.stdout and "env_steps_per_s:" in proc.stdout
    run = tmp_path / "smoke"
    cfg = json.loads((run / "config.json").read_text())
    assert cfg["task"] == "aster" and cfg["env"]
    rows = _rows(run)
    assert len(rows) == T.preset("smoke").ppo.num_iterations
    assert all(np.isfinite(float(r["loss/total"])) for r in rows)
    assert any((run / "tb").iterdir())
    policy = T.load_policy(run)
    action = np.asarray(policy(np.zeros((3, 37), np.float32)))
    assert action.shape == (3, 4) and np.all(np.abs(action) <= 1.0)


def test_print_config_stdout_is_pure_json():
    """Nothing else on stdout (mujoco.mjx prints "Failed to import warp" there on a CPU
    machine unless aster_jax._quiet_imports routes it to stderr)."""
    out = subprocess.run([sys.executable, "-m", "aster_jax.cli", "train", "--print-config", "--set", "gamma=0.98"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["ppo"]["gamma"] == 0.98


def test_demo_coef_without_a_bank_is_a_one_line_error(tmp_path):
    with pytest.raises(T.TrainError, match="demo_coef > 0.*transition_bank"):
        T.train(T.preset("smoke"), tmp_path / "run", overrides=["ppo.demo_coef=1.0"], progress=False,
                tensorboard=False, cache_dir=CACHE)


def test_init_policy_starts_a_new_run_from_saved_weights(tmp_path):
    """``init_policy``: the new run's state at iteration 0 holds the saved policy's weights;
    a policy of other sizes is a one-line error."""
    _run(tmp_path / "a")
    saved = T.load_policy(tmp_path / "a")
    fresh = T.train(T.preset("point_mass"), tmp_path / "b", overrides=SMALL + ["seed=3"], progress=False,
                    tensorboard=False, cache_dir=CACHE, max_calls=0)
    started = T.train(T.preset("point_mass"), tmp_path / "c", overrides=SMALL + ["seed=3", f"init_policy={tmp_path / 'a'}"],
                      progress=False, tensorboard=False, cache_dir=CACHE, max_calls=0)
    assert fresh.iterations == started.iterations == 0
    obs = np.random.default_rng(0).normal(size=(5, 4)).astype(np.float32)
    np.testing.assert_array_equal(T.load_policy(tmp_path / "c" / "checkpoints" / "0")(obs), saved(obs))
    assert not np.allclose(T.load_policy(tmp_path / "b" / "checkpoints" / "0")(obs), saved(obs))
    for hidden in ("16,16", "32,32,32"):  # narrower, deeper: refused (wider: widen_hidden)
        with pytest.raises(T.TrainError, match=r"init_policy: .* has hidden layers \[32, 32\], which cannot start"):
            T.train(T.preset("point_mass"), tmp_path / "d", overrides=SMALL + [f"hidden_sizes={hidden}",
                                                                                f"init_policy={tmp_path / 'a'}"],
                    progress=False, tensorboard=False, cache_dir=CACHE, max_calls=0)
    with pytest.raises(T.TrainError, match="init_policy: .* other networks .*activation"):
        T.train(T.preset("point_mass"), tmp_path / "d", overrides=SMALL + ["activation=elu", f"init_policy={tmp_path / 'a'}"],
                progress=False, tensorboard=False, cache_dir=CACHE, max_calls=0)
    with pytest.raises(T.TrainError, match="init_policy: .*nothing: no such policy"):
        T.train(T.preset("point_mass"), tmp_path / "e", overrides=SMALL + [f"init_policy={tmp_path / 'nothing'}"],
                progress=False, tensorboard=False, cache_dir=CACHE, max_calls=0)
    assert not (tmp_path / "e").exists()  # refused before anything was written


def test_init_policy_widens_only_a_prefix_of_the_observation(tmp_path):
    """``EnvConfig.observation_prefixes``: (37, 38, 47) with the height and the next gate's
    frame, (37, 46) with the frame alone. A 38-value policy (the height) starts a 47-value run
    (widened) but is refused for a 46-value one, whose value 37 is R_T2^W's first, not the
    height; a 37-value one starts both."""
    from aster_jax.env import EnvConfig
    from aster_jax.networks import NetworkConfig

    import jax

    both = EnvConfig().replace(obs_height=True, obs_next_rot=True)
    rot_only = EnvConfig().replace(obs_next_rot=True)
    assert both.observation_prefixes == (37, 38, 47) and rot_only.observation_prefixes == (37, 46)
    assert EnvConfig().observation_prefixes == (37,)
    net = lambda n: NetworkConfig(observation_size=n, normalize_observations=False)  # noqa: E731
    for n in (37, 38):
        T.save_policy(tmp_path / f"p{n}", net(n), make_networks(net(n)).init(jax.random.PRNGKey(0)))
    wide = T._policy_params(str(tmp_path / "p38"), net(47), "init_policy", both.observation_prefixes)
    assert wide.policy["params"]["hidden_0"]["kernel"].shape[0] == 47
    with pytest.raises(T.TrainError, match="38 observations, which are not the first values of this run's 46"):
        T._policy_params(str(tmp_path / "p38"), net(46), "init_policy", rot_only.observation_prefixes)
    for prefixes, n in ((both.observation_prefixes, 47), (rot_only.observation_prefixes, 46)):
        assert T._policy_params(str(tmp_path / "p37"), net(n), "init_policy", prefixes).obs_stats.mean.shape == (n,)


def test_widen_observation_keeps_the_policy_and_value_whatever_the_new_input():
    """``widen_observation`` (``init_policy`` of a 37-value policy for ``env.obs_height``'s
    38): on 64 random observations, with the 38th value random in [-3, 3], the widened
    networks give the old ones' actions and values exactly; a nonzero weight on the new input
    would change them (the check can fail); narrowing is refused."""
    from aster_jax.networks import NetworkConfig

    import jax

    old_net = make_networks(NetworkConfig(observation_size=37))
    new_net = make_networks(NetworkConfig(observation_size=38))
    params = old_net.init(jax.random.PRNGKey(0))
    wide = T.widen_observation(params, 38)
    rng = np.random.default_rng(1)
    obs = rng.normal(size=(64, 37)).astype(np.float32)
    obs38 = np.concatenate([obs, rng.uniform(-3, 3, size=(64, 1)).astype(np.float32)], axis=1)
    np.testing.assert_array_equal(new_net.deterministic_action(wide, obs38), old_net.deterministic_action(params, obs))
    np.testing.assert_array_equal(new_net.value(wide, obs38), old_net.value(params, obs))
    k = wide.policy["params"]["hidden_0"]["kernel"]
    poked = wide.replace(policy={"params": {**wide.policy["params"],
                                            "hidden_0": {**wide.policy["params"]["hidden_0"], "kernel": k.at[37].set(1.0)}}})
    assert np.abs(np.asarray(new_net.dist_params(poked, obs38)) - np.asarray(new_net.dist_params(wide, obs38))).max() > 1e-3
    assert wide.obs_stats.mean.shape == (38,) and float(wide.obs_stats.std[37]) == 1.0
    with pytest.raises(T.TrainError, match="37 observations cannot start one for 36"):
        T.widen_observation(params, 36)


def test_widen_hidden_keeps_the_policy_and_value_and_trains_the_new_units(tmp_path):
    """``widen_hidden`` (``init_policy`` of a 128x128 policy for a wider run): on 64 random
    observations the (160, 192) networks give the old ones' actions and values (float
    rounding only: the new units add exact zeros); the new units read the inputs (they vary
    across observations) and the loss gradient reaches the output weights of the new
    last-layer units (training moves them); ``_policy_params`` widens a saved 37-value
    128x128 policy for a 38-value (256, 256) run in one go."""
    from aster_jax.networks import NetworkConfig

    import jax
    import jax.numpy as jnp

    old_net = make_networks(NetworkConfig(observation_size=37))
    new_net = make_networks(NetworkConfig(observation_size=37, hidden_sizes=(160, 192)))
    params = old_net.init(jax.random.PRNGKey(0))
    wide = T.widen_hidden(params, (160, 192), jax.random.PRNGKey(1))
    shapes = {k: v["kernel"].shape for k, v in wide.policy["params"].items()}
    assert shapes == {"hidden_0": (37, 160), "hidden_1": (160, 192), "out": (192, 8)}
    obs = np.random.default_rng(1).normal(size=(64, 37)).astype(np.float32)
    np.testing.assert_allclose(new_net.dist_params(wide, obs), old_net.dist_params(params, obs), atol=1e-6)
    np.testing.assert_allclose(new_net.value(wide, obs), old_net.value(params, obs), atol=1e-5)
    p = wide.policy["params"]
    h0 = np.tanh(obs @ np.asarray(p["hidden_0"]["kernel"]) + np.asarray(p["hidden_0"]["bias"]))
    h1 = np.tanh(h0 @ np.asarray(p["hidden_1"]["kernel"]) + np.asarray(p["hidden_1"]["bias"]))
    assert h0[:, 128:].std(axis=0).min() > 0.05 and h1[:, 128:].std(axis=0).min() > 0.05
    grad = jax.grad(lambda th: jnp.sum(new_net.policy_module.apply(th, obs) ** 2))(wide.policy)
    assert np.abs(np.asarray(grad["params"]["out"]["kernel"][128:])).max() > 1e-3
    T.save_policy(tmp_path / "p37", NetworkConfig(observation_size=37), params)
    net = NetworkConfig(observation_size=38, hidden_sizes=(256, 256))
    both = T._policy_params(str(tmp_path / "p37"), net, "init_policy", (37, 38))
    obs38 = np.concatenate([obs, np.ones((64, 1), np.float32)], axis=1)
    np.testing.assert_allclose(make_networks(net).dist_params(both, obs38), old_net.dist_params(params, obs), atol=1e-6)


def test_expert_coef_needs_an_expert_policy_and_a_mask(tmp_path):
    with pytest.raises(T.TrainError, match="needs expert_policy"):
        T.train(T.preset("point_mass"), tmp_path / "a", overrides=SMALL + ["ppo.expert_coef=1.0"], progress=False,
                tensorboard=False, cache_dir=CACHE)
    _run(tmp_path / "p")
    with pytest.raises(T.TrainError, match="point_mass.*no expert_mask"):
        T.train(T.preset("point_mass"), tmp_path / "b", overrides=SMALL + ["ppo.expert_coef=1.0",
                f"expert_policy={tmp_path / 'p'}"], progress=False, tensorboard=False, cache_dir=CACHE)
