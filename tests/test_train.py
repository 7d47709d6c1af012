"""Run-level checks (aster_jax.train, aster_jax.config, aster_jax.rundir, ``aster-jax train``):
typed overrides, the config.json of either layout, checkpoint and policy round-trip, resume
equivalence (also after kill -9), one-line errors, init_policy, the smoke preset.

The trainer is exercised on the point-mass test task (tests/point_mass.py, passed as
``train.train(..., env=PointMassEnv())``); the smoke-preset test runs the ASTER env itself.
"""

import csv
import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from aster_jax import cli, rundir
from aster_jax import config as C
from aster_jax import train as T
from aster_jax.networks import NetworkConfig, make_networks, widen_observation
from aster_jax.observation import ObservationConfig
from point_mass import PointMassEnv
from point_mass import config as point_mass_config

# 8 chunks of 2 iterations of the point-mass task; seconds on a CPU.
SMALL = ["num_envs=32", "unroll_length=8", "num_minibatches=2", "num_epochs=2", "total_env_steps=4096",
         "iterations_per_call=2", "checkpoint_every=1", "hidden_sizes=32,32"]

ROOT = Path(__file__).resolve().parents[1]
TESTS = Path(__file__).resolve().parent
CACHE = os.environ.get("ASTER_JAX_CACHE", str(ROOT / ".jax_cache"))
# results/policy/config.json as it was written (the flat layout before 2026-12-22)
FLAT_CONFIG = TESTS / "data" / "flat_config_r1t15.json"


def _cli(*args, timeout=240, **popen):
    env = dict(os.environ, JAX_PLATFORMS="cpu", ASTER_JAX_CACHE=CACHE)  # the cache conftest uses
    return subprocess.run([sys.executable, "-m", "aster_jax.cli", "train", *args], env=env, capture_output=True,
                          text=True, timeout=timeout, **popen)


@pytest.fixture
def cli_point_mass(monkeypatch, capsys):
    """``aster-jax train ARGS`` in this process, with the point mass in place of the ASTER env:
    returns ``(exit code, stdout, stderr)``."""
    import aster_jax.env

    monkeypatch.setattr(aster_jax.env, "AsterEnv", lambda config, *a, **kw: PointMassEnv())
    monkeypatch.setenv("ASTER_JAX_CACHE", CACHE)

    def main(*args):
        capsys.readouterr()
        code = cli.main(["train", *args])
        out, err = capsys.readouterr()
        return code, out, err

    return main


def _rows(run_dir):
    with open(Path(run_dir) / "metrics.csv", newline="") as f:
        return list(csv.DictReader(f))


def _train(config, out, overrides=(), **kw):
    return T.train(config, out, overrides=list(overrides), progress=False, tensorboard=False, cache_dir=CACHE,
                   env=PointMassEnv(), **kw)


def _run(out, **kw):
    return _train(point_mass_config(), out, SMALL, **kw)


def _resume(run, **kw):
    return T.train(None, resume=run, progress=False, tensorboard=False, cache_dir=CACHE, env=PointMassEnv(), **kw)


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """A finished 16-iteration point-mass run (read only)."""
    run = tmp_path_factory.mktemp("finished") / "run"
    result = _run(run)
    assert result.iterations == 16 and not result.interrupted
    return run


# ============================================================================ config
def test_overrides_are_typed_and_checked():
    cfg = C.apply_overrides(point_mass_config(),
                            ["ppo.num_envs=256", "gamma=0.9", 'env.dynamics={"dt": 0.005}',
                             "normalize_observations=true", "hidden_sizes=[64,32]", "r_bound=50", "env.traversal.L=0.5",
                             "env.obs.frame=heading"])
    assert cfg.ppo.num_envs == 256 and isinstance(cfg.ppo.num_envs, int)
    assert cfg.ppo.gamma == 0.9 and cfg.env.dt == 0.005 and cfg.env.episode_steps == 2000
    assert cfg.ppo.network.normalize_observations is True and cfg.ppo.network.hidden_sizes == (64, 32)
    assert cfg.env.reward.r_bound == 50.0 and isinstance(cfg.env.reward.r_bound, float)
    assert cfg.env.traversal.L == 0.5 and cfg.env.obs.frame == "heading"
    assert cfg.ppo.learning_rate == 3e-3  # untouched fields keep the starting config's values
    # a ConfigError (a ValueError) whose one-line message starts with the field's full path
    for bad, path, message in (
            ("num_envs=abc", "ppo.num_envs", "cannot read 'abc' as int"),
            ("nope=1", "nope", "unknown config field"),
            ("num_envs=0", "ppo.num_envs", "num_envs must be positive"),
            ("num_envs", "num_envs", "an override must look like name=value"),
            ("task=point_mass", "task", "unknown config field (removed"),
            ("wp_tilt_share=0.1", "wp_tilt_share", "unknown config field (removed"),
            ("obs_height=true", "obs_height", "unknown config field (now env.obs.height)"),
            ("shaping_progress=3", "shaping_progress", "unknown config field (now env.reward.progress)"),
            ("height=true", "height", "ambiguous: env.obs.height, env.sampler.height"),
            ("r_bound=-1", "env.reward.r_bound", "must be a finite number >= 0"),
            ("env.traversal.L=0", "env.traversal.L", "must be a finite number > 0"),
            ("activation=sigmoid", "ppo.network.activation", "activation must be one of"),
            ("normalize_observations=maybe", "ppo.network.normalize_observations", "cannot read 'maybe' as bool"),
            ("iterations_per_call=0", "iterations_per_call", "must be a positive integer"),
            ("env.sampler.height=[0.05,3]", "env.sampler.height", "must lie inside the workspace height"),
            ('env.dynamics={"nope": 1}', "env.dynamics", "nope")):
        with pytest.raises(C.ConfigError) as e:
            C.apply_overrides(point_mass_config(), [bad])
        assert isinstance(e.value, ValueError)
        text = str(e.value)
        assert text.startswith(f"{path}: ") and message in text and "\n" not in text, (bad, text)
    # groups built directly name their own field
    with pytest.raises(C.ConfigError, match=r"^L: must be a finite number > 0, got -1"):
        C.TraversalConfig(L=-1)
    # the resolved config survives JSON
    assert C.from_dict(C.TrainConfig, json.loads(C.dumps(cfg))) == cfg
    assert C.train_config_from_dict(json.loads(json.dumps(C.to_dict(cfg)))) == cfg
    # Optional fields: a value or none
    aster = C.apply_overrides(C.preset("smoke"), ["env.episode.waypoint_timeout_s=1.5"])
    assert aster.env.episode.waypoint_timeout_s == 1.5
    assert C.apply_overrides(aster, ["waypoint_timeout_s=none"]).env.episode.waypoint_timeout_s is None
    assert C.train_config_from_dict(json.loads(C.dumps(aster))) == aster
    # the same override on an EnvConfig, without the env. group
    assert C.apply_overrides(C.EnvConfig(), ["reward.r_bound=50"]).reward.r_bound == 50.0
    assert C.override(C.EnvConfig(), "r_bound", 50) == dataclasses.replace(
        C.EnvConfig(), reward=dataclasses.replace(C.RewardConfig(), r_bound=50.0))


def _flat():
    data = json.loads(FLAT_CONFIG.read_text())
    assert "obs_frame" in data["env"] and "task" in data  # really the earlier layout
    return data


# The renaming of the refactor (COMMON.md), written out here rather than read from config.py.
_RENAMED = {"k_q": "obs.k_q", "k_v": "obs.k_v", "k_l": "obs.k_l", "obs_frame": "obs.frame", "obs_height": "obs.height",
            "sigma_p": "reward.sigma_p", "sigma_theta": "reward.sigma_theta", "C": "reward.C",
            "lambda_1": "reward.lambda_1", "lambda_2": "reward.lambda_2", "lambda_3": "reward.lambda_3",
            "r_exceed": "reward.r_exceed", "r_bound": "reward.r_bound", "shaping_progress": "reward.progress",
            "L": "traversal.L", "eps_theta": "traversal.eps_theta", "episode_length_s": "episode.length_s",
            "waypoint_timeout_s": "episode.waypoint_timeout_s", "workspace_lo": "episode.workspace_lo",
            "workspace_hi": "episode.workspace_hi", "p_inverted": "sampler.p_inverted",
            "wp_offset_xy": "sampler.offset_xy", "wp_height": "sampler.height", "wp_region_xy": "sampler.region_xy",
            "heading_noise_deg": "sampler.heading_noise_deg", "reset_chunk": "reset_chunk"}
_GONE = {"wp_min_separation", "wp_height_inverted_lo", "wp_inverted_max_drop", "wp_tilt_share",
         "p_inverted_after_seed", "shaping_attitude", "shaping_sigma", "shaping_floor", "floor_margin",
         "eps_inverted_start", "eps_curriculum_steps", "p_track_start", "transition_bank", "p_transition"}


def _value(v):
    return tuple(v) if isinstance(v, list) else v


def test_the_old_flat_config_json_reads_into_the_same_values():
    """results/policy/config.json as written before the refactor (flat env section, removed
    options at their "off" values) reads into the new tree with every value in its new place;
    the shipped file (whichever layout it has now) is the same config."""
    flat = _flat()
    cfg = C.train_config_from_dict(flat)
    env = cfg.env
    assert env.obs.frame == "heading" and env.obs.height is True and env.observation_size == 38
    assert env.reward.r_bound == 50 and env.reward.progress == 3
    assert env.episode.waypoint_timeout_s == 1.5 and cfg.ppo.desired_kl == 0.01 and cfg.seed == 1
    # every value of the old file, in its new place
    assert set(flat["env"]) == set(_RENAMED) | _GONE | {"dynamics", "randomize", "hdss"}
    for old, new in _RENAMED.items():
        assert C.get(env, new) == _value(flat["env"][old]), old
    assert dict(env.dynamics) == {} and dict(env.randomize) == flat["env"]["randomize"]
    hdss = {k: v for k, v in flat["env"]["hdss"].items() if k not in ("flip", "flip_accel")}
    assert {k: _value(v) for k, v in hdss.items()} == {k: getattr(env.hdss, k) for k in hdss}
    ppo = {k: v for k, v in flat["ppo"].items() if k not in ("demo_coef", "demo_batch", "noise_corr", "network")}
    assert ppo == {k: getattr(cfg.ppo, k) for k in ppo}
    assert {k: _value(v) for k, v in flat["ppo"]["network"].items()} == dataclasses.asdict(cfg.ppo.network)
    top = {k: v for k, v in flat.items() if k not in ("task", "ppo", "env")}
    assert top == {k: getattr(cfg, k) for k in top}
    for obj, known in ((cfg, flat), (cfg.ppo, flat["ppo"])):  # fields the old file lacks keep their defaults
        for f in dataclasses.fields(obj):
            if f.name not in known:
                assert getattr(obj, f.name) == getattr(type(obj)(), f.name), f.name
    # the shipped file reads to the same config (its starting policy is named as the recipe's stage)
    shipped = rundir.read_config(ROOT / "results" / "policy")
    assert Path(shipped.init_policy).name == "Q9hs"
    assert dataclasses.replace(shipped, init_policy=cfg.init_policy) == cfg
    # and the new layout round-trips
    assert C.train_config_from_dict(json.loads(C.dumps(cfg))) == cfg


def test_a_removed_option_in_a_flat_config_is_a_config_error_naming_it(tmp_path):
    """A removed option at its "off" value is dropped silently (the previous test); at any
    other value the run used it, and reading it is a one-line ConfigError naming it (through
    rundir.read_config a RunError, through train --resume a TrainError)."""
    for where, key, value in (("env", "wp_tilt_share", 0.2), ("env", "transition_bank", "bank.npz"),
                              ("env", "obs_next_rot", True), ("env", "shaping_attitude", 1.0),
                              ("env.hdss", "flip", 0.5), ("ppo", "demo_coef", 1.0), ("ppo", "noise_corr", 0.5),
                              ("", "task", "point_mass")):
        data = _flat()
        section = data
        for part in filter(None, where.split(".")):
            section = section[part]
        section[key] = value
        path = f"{where}.{key}" if where else key
        with pytest.raises(C.ConfigError) as e:
            C.train_config_from_dict(data)
        text = str(e.value)
        assert text.startswith(f"{path}: this option was removed") and repr(value) in text and "\n" not in text
    data = _flat()
    data["env"]["nope"] = 1
    with pytest.raises(C.ConfigError, match=r"^env\.nope: unknown field of the earlier config layout"):
        C.train_config_from_dict(data)
    run = tmp_path / "old"
    run.mkdir()
    data = _flat()
    data["env"]["wp_tilt_share"] = 0.2
    (run / "config.json").write_text(json.dumps(data))
    with pytest.raises(rundir.RunError, match=r"unreadable run config \(env\.wp_tilt_share: this option was removed"):
        rundir.read_config(run)
    with pytest.raises(T.TrainError, match=r"env\.wp_tilt_share: this option was removed") as e:
        _resume(run)
    assert "\n" not in str(e.value)


def test_resume_refuses_to_change_a_field_outside_resumable(finished_run, cli_point_mass):
    before = (finished_run / "config.json").read_text()
    assert T.RESUMABLE == {"ppo.total_env_steps", "checkpoint_every", "keep_checkpoints"}
    only = "(only checkpoint_every, keep_checkpoints, ppo.total_env_steps)"
    with pytest.raises(T.TrainError) as e:
        _resume(finished_run, overrides=["seed=5"])
    assert str(e.value) == f"--resume: cannot change seed of an existing run {only}"
    with pytest.raises(T.TrainError) as e:
        _resume(finished_run, overrides=["ppo.gamma=0.9", "r_bound=50", "keep_checkpoints=4"])
    assert str(e.value) == f"--resume: cannot change env.reward.r_bound, ppo.gamma of an existing run {only}"
    code, out, err = cli_point_mass("--resume", str(finished_run), "--set", "num_envs=64")
    assert code == 2 and err.strip() == f"error: --resume: cannot change ppo.num_envs of an existing run {only}"
    assert (finished_run / "config.json").read_text() == before


def test_print_config_stdout_is_pure_json():
    """Nothing else on stdout (mujoco.mjx prints "Failed to import warp" there on a CPU
    machine unless aster_jax._quiet_imports routes it to stderr): exactly ``config.dumps``."""
    out = subprocess.run([sys.executable, "-m", "aster_jax.cli", "train", "--print-config", "--set", "gamma=0.98"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["ppo"]["gamma"] == 0.98
    want = C.apply_overrides(C.preset("default"), ["gamma=0.98"])
    assert out.stdout == C.dumps(want) + "\n"
    assert C.train_config_from_dict(json.loads(out.stdout)) == want


def test_aster_preset_is_the_screened_recipe():
    """``--preset aster`` is the screening arm aster-height-rslbatch of results/screening.md:
    the screening baseline (the default preset, heading frame, 2 s stall limit, 100 of the
    seed-2 tracks for validation), the changes of its best arm (the reveal, the roll seeds,
    the stall price, the height input) and rsl_rl's batch geometry, at the paper's budget; the
    stall price is r_bound / 0.995^200 (by hand: 10 * 2.72511 = 27.2511)."""
    got, default = C.preset("aster"), C.preset("default")
    want = C.apply_overrides(default, [
        "env.obs.frame=heading", "env.episode.waypoint_timeout_s=2.0", "validation.every=100",
        "validation.tracks=100", "validation.seed=2", "ppo.total_env_steps=40000000",
        # screen.py's ASTER, the height input and RSLBATCH, in its order
        "env.obs.reveal_distance=1.5", "env.roll_seed.share=0.6", "env.reward.r_stall=27.251088",
        "env.obs.height=true", "ppo.num_envs=4096", "ppo.num_minibatches=4", "ppo.num_epochs=5",
        "ppo.desired_kl=0.01", "ppo.network.init_std=1.0", "validation.every=25",
        "ppo.total_env_steps=410000000"])
    assert got == want and got.ppo.num_envs == 4096 and got.ppo.unroll_length == 32 and got.ppo.gamma == 0.995
    assert got.env.reward.r_stall == pytest.approx(10.0 / 0.995 ** 200, rel=1e-6)
    assert got.env.observation_size == 38  # the paper's 37 and the height; the reveal changes values, not the layout
    with pytest.raises(C.ConfigError, match="choose from default, aster, smoke"):
        C.preset("astre")


# ============================================================================ runs
def test_checkpoint_and_policy_round_trip(finished_run):
    run = finished_run
    cfg = rundir.read_config(run)
    assert cfg.ppo.num_envs == 32 and cfg.ppo.network.hidden_sizes == (32, 32)
    # the saved config is the run's, with the network sized by the env (4 observations, 2 actions)
    want = C.apply_overrides(point_mass_config(), SMALL)
    want = dataclasses.replace(want, ppo=dataclasses.replace(want.ppo, network=dataclasses.replace(
        want.ppo.network, observation_size=4, action_size=2)))
    assert cfg == want
    obs = np.random.default_rng(0).normal(size=(5, 4)).astype(np.float32)
    from_run = rundir.load_policy(run)
    from_ckpt = rundir.load_policy(run / "checkpoints" / "16")
    np.testing.assert_array_equal(from_run(obs), from_ckpt(obs))
    # rebuilt by hand from the checkpointed TrainState: the same deterministic action tanh(mean)
    nets = make_networks(from_run.network)
    mean = np.asarray(nets.dist_params(from_run.params, obs))[:, :2]
    np.testing.assert_allclose(from_run(obs), np.tanh(mean), rtol=1e-6)
    assert np.all(np.abs(from_run(obs)) <= 1.0)
    assert len(_rows(run)) == 16
    assert rundir.checkpoint_steps(run / "checkpoints")[-1] == 16
    # what open_policy finds at each kind of path
    saved = rundir.open_policy(run)
    assert rundir.locate(run) == (run / "policy", "policy") == (saved.folder, saved.kind)
    assert saved.run_dir == run and saved.config == cfg and saved.meta is None
    assert saved.versions["format"] == rundir.POLICY_FORMAT
    assert rundir.open_policy(run / "policy").folder == run / "policy"
    ck = rundir.open_policy(run / "checkpoints" / "16")
    assert ck.kind == "checkpoint" and ck.run_dir == run and ck.config == cfg
    assert ck.meta["iteration"] == 16 and ck.meta["env_steps"] == 16 * 32 * 8
    for folder in (run / "policy", run / "checkpoints" / "16"):
        assert (folder / rundir.DIGEST).is_file()
        rundir.verify_digest(folder)
    assert saved.sha256() == rundir.tree_sha256(run / "policy")


def test_resume_gives_the_same_result_as_an_uninterrupted_run(tmp_path, finished_run):
    part = _run(tmp_path / "part", max_calls=3)
    assert part.iterations == 6 and rundir.checkpoint_steps(tmp_path / "part" / "checkpoints")[-1] == 6
    assert not (tmp_path / "part" / "policy").exists()
    resumed = _resume(tmp_path / "part", overrides=["keep_checkpoints=4"])  # a field --resume may change
    assert resumed.iterations == 16 and not resumed.interrupted
    assert rundir.read_config(tmp_path / "part").keep_checkpoints == 4
    a, b = _rows(finished_run), _rows(tmp_path / "part")
    assert [r["iteration"] for r in a] == [r["iteration"] for r in b]
    for ra, rb in zip(a, b):
        for k in ra:
            if k != "wall_s":
                assert float(ra[k]) == pytest.approx(float(rb[k]), rel=1e-5, abs=1e-6), k
    obs = np.random.default_rng(1).normal(size=(7, 4)).astype(np.float32)
    np.testing.assert_allclose(rundir.load_policy(tmp_path / "part")(obs), rundir.load_policy(finished_run)(obs),
                               rtol=1e-5, atol=1e-6)


_TRAIN_SCRIPT = """
import sys
sys.path.insert(0, sys.argv[1])
from aster_jax import train
from point_mass import PointMassEnv, config
train.train(config(), sys.argv[2], overrides=sys.argv[3:], progress=False, tensorboard=False, env=PointMassEnv())
"""


def test_kill_9_loses_at_most_the_last_chunk_and_resume_matches(tmp_path, finished_run):
    run = tmp_path / "killed"
    args = [str(TESTS), str(run), *SMALL, "total_env_steps=40960"]  # 80 chunks, so the kill lands mid-run
    proc = subprocess.Popen([sys.executable, "-c", _TRAIN_SCRIPT, *args],
                            env=dict(os.environ, JAX_PLATFORMS="cpu", ASTER_JAX_CACHE=CACHE), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE)
    deadline = time.time() + 120
    while time.time() < deadline and len(rundir.checkpoint_steps(run / "checkpoints")) < 2:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    steps = rundir.checkpoint_steps(run / "checkpoints")
    assert steps and steps[-1] < 160, "the run finished before it could be killed"
    done = _resume(run, overrides=["total_env_steps=4096"])
    assert done.iterations == 16 and not done.interrupted
    rows, ref = _rows(run), _rows(finished_run)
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
    real = rundir.save_policy

    def sigterm_then_save(*a, **kw):
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.05)
        return real(*a, **kw)

    def caller(signum, frame):
        raise RuntimeError("the caller's handler ran inside train")

    monkeypatch.setattr(rundir, "save_policy", sigterm_then_save)
    old = signal.signal(signal.SIGTERM, caller)
    try:
        done = _run(tmp_path / "run")
        assert signal.getsignal(signal.SIGTERM) is caller  # the caller's handler is back
    finally:
        signal.signal(signal.SIGTERM, old)
    assert done.iterations == 16 and not done.interrupted
    rundir.verify_digest(tmp_path / "run" / "checkpoints" / "16")
    rundir.verify_digest(tmp_path / "run" / "policy")
    obs = np.random.default_rng(0).normal(size=(5, 4)).astype(np.float32)
    np.testing.assert_array_equal(rundir.load_policy(tmp_path / "run")(obs),
                                  rundir.load_policy(tmp_path / "run" / "checkpoints" / "16")(obs))


def test_sigterm_during_a_checkpoint_still_leaves_a_resumable_run(tmp_path, monkeypatch):
    # SIGTERM arrives while the first checkpoint's digest is being written: the digest is
    # finished, the run stops there as interrupted, and it resumes to the end. (Before the
    # signal was held, the interrupt cut the digest off, and a signal inside orbax's save left
    # a half-written step folder that the final save then collided with.)
    real = rundir.write_digest
    calls = []

    def digest_then_sigterm(path):
        calls.append(path)
        if len(calls) == 1:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.05)
        return real(path)

    monkeypatch.setattr(rundir, "write_digest", digest_then_sigterm)
    part = _run(tmp_path / "part")
    assert part.interrupted and part.iterations == 2
    monkeypatch.setattr(rundir, "write_digest", real)
    assert (tmp_path / "part" / "checkpoints" / "2" / rundir.DIGEST).is_file()
    rundir.verify_digest(tmp_path / "part" / "checkpoints" / "2")
    resumed = _resume(tmp_path / "part")
    assert resumed.iterations == 16 and not resumed.interrupted


def test_corrupt_checkpoint_and_bad_override_give_one_line_errors(tmp_path, cli_point_mass):
    _run(tmp_path / "run", max_calls=2)
    config_before = (tmp_path / "run" / "config.json").read_text()
    code, _, err = cli_point_mass("--preset", "smoke", "--set", "num_envs=many", "--out", str(tmp_path / "other"))
    assert code == 2 and "Traceback" not in err
    assert err.strip() == "error: ppo.num_envs: cannot read 'many' as int"
    assert not (tmp_path / "other").exists()
    code, _, err = cli_point_mass("--resume", str(tmp_path / "run"), "--set", "num_envs=64")
    assert code == 2 and "cannot change ppo.num_envs" in err and len(err.strip().splitlines()) == 1
    code, _, err = cli_point_mass("--preset", "smoke", "--out", str(tmp_path / "run"))
    assert code == 2 and "already holds a run" in err and len(err.strip().splitlines()) == 1
    def damage(step):  # garble a checkpoint's arrays
        for f in (tmp_path / "run" / "checkpoints" / str(step) / "state").rglob("*"):
            if f.is_file() and f.name not in ("_METADATA", "commit_success.txt"):
                f.write_bytes(b"garbage")

    # a damaged latest checkpoint: the run goes on from the newest intact one, saying so
    damage(4)
    code, _, err = cli_point_mass("--resume", str(tmp_path / "run"), "--no-progress", "--max-calls", "1")
    assert code == 0 and "Traceback" not in err, err[-2000:]
    lines = err.strip().splitlines()
    assert len(lines) == 1, lines
    assert lines[0].startswith("warning: checkpoint") and "corrupt or does not match" in lines[0]
    assert "state/" in lines[0] and "damaged" in lines[0]  # caught by the digest, before orbax reads garbage
    assert "resuming from the newest intact checkpoint, 2" in lines[0] and "damaged_checkpoints/4" in lines[0]
    assert (tmp_path / "run" / "damaged_checkpoints" / "4" / "state").is_dir()  # kept for inspection
    assert [int(r["iteration"]) for r in _rows(tmp_path / "run")] == [1, 2, 3, 4]  # 3 and 4 redone from 2
    assert rundir.checkpoint_steps(tmp_path / "run" / "checkpoints") == [2, 4]
    with pytest.raises(rundir.NotAPolicyError, match="nowhere: no such policy"):
        rundir.load_policy(tmp_path / "nowhere")
    # one flipped byte in a parameter blob, which orbax itself may read without complaint
    step2 = tmp_path / "run" / "checkpoints" / "2"
    assert rundir.load_policy(step2).network.hidden_sizes == (32, 32)
    blob = max((f for f in (step2 / "policy").rglob("*") if f.is_file()), key=lambda f: f.stat().st_size)
    data = bytearray(blob.read_bytes())
    data[len(data) // 2] ^= 0x01
    blob.write_bytes(bytes(data))
    with pytest.raises(rundir.IncompatibleError, match=f"{blob.relative_to(step2)} differs from its SHA-256") as e:
        rundir.load_policy(step2)
    assert "\n" not in str(e.value)
    # every checkpoint damaged: one line, nothing lost
    damage(2), damage(4)
    code, _, err = cli_point_mass("--resume", str(tmp_path / "run"), "--no-progress")
    assert code == 2 and "Traceback" not in err, err[-2000:]
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: no checkpoint of"), lines
    assert (tmp_path / "run" / "config.json").read_text() == config_before
    assert len(_rows(tmp_path / "run")) == 4


def test_resuming_a_finished_run_says_so_and_compiles_nothing(finished_run, cli_point_mass):
    before = sorted(p.name for p in (finished_run / "checkpoints").iterdir())
    code, out, err = cli_point_mass("--resume", str(finished_run))
    assert code == 0, err
    assert f"{finished_run} is finished: 16 iterations" in err and "ppo.total_env_steps" in err
    assert "compiling" not in err and "nan" not in out
    assert "nothing to train" in out and "iterations: 16" in out
    assert sorted(p.name for p in (finished_run / "checkpoints").iterdir()) == before


def test_output_paths_that_cannot_be_written_fail_at_once_in_one_line(tmp_path, capsys):
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    cases = [(["export", "results/policy", "--out", str(blocker)], f"--out {blocker}: is a file, not a folder"),
             (["export", "results/policy", "--out", str(blocker / "sub")], f"{blocker} is a file, not a folder"),
             (["eval", "results/policy", "--out", str(blocker / "ev")], f"{blocker} is a file, not a folder"),
             (["train", "--preset", "smoke", "--out", str(blocker / "r")], f"{blocker} is a file, not a folder"),
             (["train", "--recipe", "lineage", "--out", str(blocker)], "is a file, not a folder"),
             (["expert", "results/policy", "--out", str(blocker / "e")], f"{blocker} is a file, not a folder"),
             (["simulate", "--out", str(tmp_path)], "is a folder, not a file")]
    for argv, want in cases:
        capsys.readouterr()
        assert cli.main(argv) == 2, argv
        err = capsys.readouterr().err.strip()
        assert err.startswith("error: ") and want in err and "\n" not in err, (argv, err)


def test_help_and_the_parser_do_not_import_the_numerical_stack():
    code = ("import sys; from aster_jax import cli; cli.build_parser().format_help(); "
            "print(sorted(m for m in ('jax', 'brax', 'torch', 'mujoco') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "[]", out.stdout + out.stderr


def test_bad_input_is_answered_before_the_numerical_stack_is_imported(tmp_path):
    """A bad --set value, an unknown field, a bad vehicle override, a missing run, policy or
    track: each is one line and exit 2, and jax (brax, torch) is never imported for it."""
    code = ("import sys; from aster_jax import cli\n"
            f"tmp, shipped = {str(tmp_path)!r}, {str(Path(__file__).parents[1] / 'results' / 'policy')!r}\n"
            "for argv in (['train', '--set', 'ppo.num_envs=abc'], ['train', '--set', 'no_such_field=1'],\n"
            "             ['train', '--set', 'env.dynamics={\"inertia\": 1}'], ['train', '--resume', tmp + '/none'],\n"
            "             ['eval', tmp + '/none', '--no-figure'], ['eval', shipped, '--track', 'nosuch', '--no-figure'],\n"
            "             ['export', tmp + '/none', '--out', tmp + '/x']):\n"
            "    print('RC', cli.main(argv))\n"
            "print(sorted(m for m in ('jax', 'brax', 'torch', 'mujoco', 'orbax') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().splitlines()
    assert lines[:-1] == ["RC 2"] * 7 and lines[-1] == "[]", out.stdout + out.stderr
    errors = out.stderr.strip().splitlines()
    assert len(errors) == 7 and all(e.startswith("error: ") for e in errors), out.stderr
    assert errors[0] == "error: ppo.num_envs: cannot read 'abc' as int"
    assert errors[1].startswith("error: no_such_field: unknown config field")
    assert errors[2] == "error: env.dynamics: inertia must be 3 finite numbers, got 1"
    assert "no config.json" in errors[3] and "no such policy" in errors[4] and "no such policy" in errors[6]
    assert errors[5].startswith("error: --track 'nosuch': not a named track (ribbon, ")


def test_progress_figures_keep_their_digits_on_small_runs():
    assert [T._steps_text(n) for n in (0, 1536, 98_304, 1_234_567)] == ["0", "1,536", "98.3k", "1.23M"]
    assert [T._seconds_text(t) for t in (0.04, 12.4, 3600)] == ["0.0s", "12s", "60min"]


def test_smoke_preset_end_to_end_through_the_cli(tmp_path):
    # A generous limit: it catches a compile that blows up, not a busy machine (this
    # takes ~80 s alone on a 2-core CPU, mostly compiling, and longer beside another worker).
    # With the periodic evaluation on (every 4 iterations and at the end, 8 validation tracks).
    val = ["--set", "validation.every=4", "--set", "validation.tracks=8"]
    proc = _cli("--preset", "smoke", "--out", str(tmp_path / "smoke"), *val, timeout=400)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "compile_s:" in proc.stdout and "env_steps_per_s:" in proc.stdout and "eval_s:" in proc.stdout
    run = tmp_path / "smoke"
    cfg = json.loads((run / "config.json").read_text())
    assert "task" not in cfg and cfg["env"]["obs"] and cfg["env"]["reward"]
    want = C.apply_overrides(C.preset("smoke"), ["validation.every=4", "validation.tracks=8"])
    assert rundir.read_config(run) == want  # the ASTER env's 37 observations, 4 actions
    rows = _rows(run)
    assert len(rows) == C.preset("smoke").ppo.num_iterations == 6
    assert all(np.isfinite(float(r["loss/total"])) for r in rows)
    # evaluated after the chunks that crossed iteration 4 and at the end (6): rows 4 and 6
    evaluated = [int(r["iteration"]) for r in rows if r["eval/success"] not in ("", "nan")]
    assert evaluated == [4, 6], evaluated
    for r in rows:
        if int(r["iteration"]) in evaluated:
            assert 0.0 <= float(r["eval/success"]) <= 1.0 and 0.0 <= float(r["eval/crashes"]) <= 8.0
            assert float(r["eval/inverted_from_flight_passed"]) <= float(r["eval/inverted_from_flight_reached"])
    assert any((run / "tb").iterdir())
    policy = rundir.load_policy(run)
    action = np.asarray(policy(np.zeros((3, C.EnvConfig().observation_size), np.float32)))
    assert action.shape == (3, 4) and np.all(np.abs(action) <= 1.0)


# ============================================================================ starting weights
def test_init_policy_starts_a_new_run_from_saved_weights(tmp_path, finished_run):
    """``init_policy``: the new run's state at iteration 0 holds the saved policy's weights;
    a policy of other networks (hidden sizes, activation) is a one-line error."""
    saved = rundir.load_policy(finished_run)
    fresh = _train(point_mass_config(), tmp_path / "b", SMALL + ["seed=3"], max_calls=0)
    started = _train(point_mass_config(), tmp_path / "c", SMALL + ["seed=3", f"init_policy={finished_run}"],
                     max_calls=0)
    assert fresh.iterations == started.iterations == 0
    obs = np.random.default_rng(0).normal(size=(5, 4)).astype(np.float32)
    np.testing.assert_array_equal(rundir.load_policy(tmp_path / "c" / "checkpoints" / "0")(obs), saved(obs))
    assert not np.allclose(rundir.load_policy(tmp_path / "b" / "checkpoints" / "0")(obs), saved(obs))
    for hidden in ("16,16", "32,32,32", "64,64"):  # narrower, deeper, wider: all refused
        with pytest.raises(T.TrainError, match=r"init_policy: .* has other networks \(hidden_sizes=\(32, 32\)\) "
                                               r"than this run \(hidden_sizes=") as e:
            _train(point_mass_config(), tmp_path / "d",
                   SMALL + [f"hidden_sizes={hidden}", f"init_policy={finished_run}"], max_calls=0)
        assert "\n" not in str(e.value)
    with pytest.raises(T.TrainError, match=r"init_policy: .* other networks \(activation=tanh\) .*activation=elu"):
        _train(point_mass_config(), tmp_path / "d", SMALL + ["activation=elu", f"init_policy={finished_run}"],
               max_calls=0)
    with pytest.raises(T.TrainError, match="init_policy: .*nothing: no such policy"):
        _train(point_mass_config(), tmp_path / "e", SMALL + [f"init_policy={tmp_path / 'nothing'}"], max_calls=0)
    assert not (tmp_path / "d").exists() and not (tmp_path / "e").exists()  # refused before anything was written


def test_init_policy_widens_only_a_prefix_of_the_observation(tmp_path):
    """``ObservationConfig.prefixes``: (37,) for the paper's observation, (37, 38) with the
    height. A 37-value policy starts a 38-value run (widened); a policy whose size is not one
    of the run's prefixes is refused, and so is a wider one, or one that normalises its
    observations (its statistics cannot be widened)."""
    import jax

    assert ObservationConfig().prefixes == (37,) and ObservationConfig(height=True).prefixes == (37, 38)
    assert C.EnvConfig().observation_size == 37
    height = C.override(C.EnvConfig(), "obs.height", True)
    assert height.observation_size == 38 and height.obs.prefixes == (37, 38)
    net = lambda n, norm=False: NetworkConfig(observation_size=n, normalize_observations=norm)  # noqa: E731
    for n in (37, 38):
        rundir.save_policy(tmp_path / f"p{n}", net(n), make_networks(net(n)).init(jax.random.PRNGKey(0)))
    rundir.save_policy(tmp_path / "n37", net(37, True), make_networks(net(37, True)).init(jax.random.PRNGKey(0)))
    wide = T._policy_params(str(tmp_path / "p37"), net(38), "init_policy", height.obs.prefixes)
    assert wide.policy["params"]["hidden_0"]["kernel"].shape[0] == 38 and wide.obs_stats.mean.shape == (38,)
    same = T._policy_params(str(tmp_path / "p38"), net(38), "init_policy", height.obs.prefixes)
    assert same.policy["params"]["hidden_0"]["kernel"].shape[0] == 38
    with pytest.raises(T.TrainError, match="38 observations, which are not the first values of this run's 40 "
                                           r"\(only a policy for 37 observations can start it\)"):
        T._policy_params(str(tmp_path / "p38"), net(40), "init_policy", (37,))
    with pytest.raises(T.TrainError,
                       match=r"other networks \(observation_size=38\) than this run \(observation_size=37\)"):
        T._policy_params(str(tmp_path / "p38"), net(37), "init_policy", C.EnvConfig().obs.prefixes)
    with pytest.raises(T.TrainError, match=r"other networks \(observation_size=37\)"):
        T._policy_params(str(tmp_path / "n37"), net(38, True), "init_policy", height.obs.prefixes)
    with pytest.raises(T.TrainError, match=r"expert_policy: .* other networks \(observation_size=37\)"):
        T._policy_params(str(tmp_path / "p37"), net(38), "expert_policy")  # an expert is never widened


def test_widen_observation_keeps_the_policy_and_value_whatever_the_new_input():
    """``networks.widen_observation`` (``init_policy`` of a 37-value policy for
    ``env.obs.height``'s 38): on 64 random observations, with the 38th value random in
    [-3, 3], the widened networks give the old ones' actions and values exactly; a nonzero
    weight on the new input would change them (the check can fail); narrowing is refused."""
    import jax

    old_net = make_networks(NetworkConfig(observation_size=37))
    new_net = make_networks(NetworkConfig(observation_size=38))
    params = old_net.init(jax.random.PRNGKey(0))
    wide = widen_observation(params, 38)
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
    with pytest.raises(ValueError, match="37 observations cannot start one for 36"):
        widen_observation(params, 36)


def test_expert_coef_needs_an_expert_policy_and_a_mask(tmp_path, finished_run):
    with pytest.raises(T.TrainError, match="needs expert_policy"):
        _train(point_mass_config(), tmp_path / "a", SMALL + ["ppo.expert_coef=1.0"])
    with pytest.raises(T.TrainError, match="the env PointMassEnv has no expert_mask"):
        _train(point_mass_config(), tmp_path / "b", SMALL + ["ppo.expert_coef=1.0", f"expert_policy={finished_run}"])
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
