"""The shipped policy (results/policy): flown by `aster-jax eval`, it reproduces the recorded
Table II / Table IV numbers and its pre-refactor per-track metrics on the evaluation protocol
(200 random tracks, seed 0, and the five named tracks: tests/data/shipped_policy_eval.csv);
exported by `aster-jax export`, it gives the recorded files (tests/data/shipped_policy_export.json).

Deterministic evaluation, run as a user runs it: `aster-jax eval` in its own process at XLA's
default optimisation level (the rest of the suite compiles at level 0, `conftest.py`, whose
other rounding moves a track's completion time by a step). The recorded numbers are
bit-identical on the machine that wrote them; on another CPU (AVX-512 vs AVX2) float rounding
may move a marginal random track, so the random tracks are compared with a small allowance
(the named ones exactly).
"""

import csv
import hashlib
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from aster_jax import export, rundir

ROOT = Path(__file__).resolve().parents[1]
POLICY = ROOT / "results" / "policy"
DATA = Path(__file__).resolve().parent / "data"
NAMED = ("ribbon", "croissant", "multi_heading", "single_loop", "double_loops")
TIME_TOL = 0.011  # s: the recorded times are multiples of the 0.01 s control step

# The random tracks: how far another CPU's rounding may move them (see the module docstring).
RECORDED_RANDOM_SUCCESSES = 166
SUCCESS_SLACK = 2  # successes within 2 of the recorded 166
MIN_SAME_PASSED = 196  # per-track waypoints_passed equal on at least 196 of the 200 tracks


def _rows(path: Path) -> dict:
    with open(path) as f:
        return {row["track"]: row for row in csv.DictReader(f)}


def _gate_times(row: dict) -> list:
    return [float(t) for t in row["gate_time_s"].split()]


@pytest.fixture(scope="module")
def flown(tmp_path_factory) -> dict:
    """``aster-jax eval results/policy`` on the protocol's 200 random tracks (seed 0) and the
    five named tracks, in ONE evaluation (the recorded command): metrics.csv by track name."""
    out = tmp_path_factory.mktemp("eval")
    tracks = [a for t in ("random",) + NAMED for a in ("--track", t)]
    flags = re.sub(r"--xla_backend_optimization_level=\d+", "", os.environ.get("XLA_FLAGS", "")).strip()
    env = dict(os.environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu")
    proc = subprocess.run([sys.executable, "-m", "aster_jax.cli", "eval", str(POLICY), *tracks, "--seed", "0",
                           "--out", str(out), "--no-figure"], env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return _rows(out / "metrics.csv")


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """``export.export_policy(results/policy)`` with the default check observations."""
    return export.export_policy(POLICY, tmp_path_factory.mktemp("export"))


# ----------------------------------------------------------------------------- evaluation
def _recorded(table: str) -> dict:
    return _rows(ROOT / "results" / table)


@pytest.mark.parametrize("track, table", [("ribbon", "table2_tracks.csv"), ("croissant", "table2_tracks.csv"),
                                          ("multi_heading", "table2_tracks.csv"),
                                          ("single_loop", "table4_loops.csv"), ("double_loops", "table4_loops.csv")])
def test_shipped_policy_reproduces_the_recorded_track_numbers(flown, track, table):
    rec, row = _recorded(table)[track], flown[track]
    assert int(row["waypoints_passed"]) == int(rec["passed"])
    assert float(row["max_speed_mps"]) == pytest.approx(float(rec["max m/s"]), rel=1e-3)
    if "avg m/s" in rec:
        assert float(row["avg_speed_mps"]) == pytest.approx(float(rec["avg m/s"]), rel=1e-3)
    if rec["time s"]:
        assert float(row["completion_time_s"]) == pytest.approx(float(rec["time s"]), abs=TIME_TOL)


def test_shipped_policy_reproduces_its_recorded_protocol_evaluation(flown):
    """Per track against tests/data/shipped_policy_eval.csv: the named tracks exactly (passed,
    success, crash cause, time-out; completion and gate times to 0.011 s); the 200 random
    tracks within the allowance of the module docstring."""
    rec = _rows(DATA / "shipped_policy_eval.csv")
    assert sorted(flown) == sorted(rec)
    randoms = [f"random-s0-{i:03d}" for i in range(200)]
    assert sorted(randoms + list(NAMED)) == sorted(rec)

    for name in NAMED:
        got, want = flown[name], rec[name]
        for col in ("waypoints_passed", "success", "crash_cause", "timed_out"):
            assert got[col] == want[col], (name, col, got[col], want[col])
        assert float(got["completion_time_s"]) == pytest.approx(float(want["completion_time_s"]), abs=TIME_TOL), name
        assert len(_gate_times(got)) == len(_gate_times(want)), name
        np.testing.assert_allclose(_gate_times(got), _gate_times(want), rtol=0, atol=TIME_TOL, err_msg=name)

    assert sum(rec[t]["success"] == "True" for t in randoms) == RECORDED_RANDOM_SUCCESSES  # the data file
    successes = sum(flown[t]["success"] == "True" for t in randoms)
    assert abs(successes - RECORDED_RANDOM_SUCCESSES) <= SUCCESS_SLACK, successes
    same = [t for t in randoms if flown[t]["waypoints_passed"] == rec[t]["waypoints_passed"]]
    assert len(same) >= MIN_SAME_PASSED, sorted(set(randoms) - set(same))
    both = [t for t in randoms if flown[t]["success"] == rec[t]["success"] == "True"]
    assert len(both) >= RECORDED_RANDOM_SUCCESSES - SUCCESS_SLACK
    late = {t: (flown[t]["completion_time_s"], rec[t]["completion_time_s"]) for t in both
            if abs(float(flown[t]["completion_time_s"]) - float(rec[t]["completion_time_s"])) > TIME_TOL}
    assert not late, late


# ----------------------------------------------------------------------------- export
def test_shipped_policy_exports_its_recorded_files(exported):
    """Against tests/data/shipped_policy_export.json: the state_dict tensors, the check
    observations and the source folder by sha256; the sidecar's layout, input map, action
    constants and control rate. The check actions depend on the CPU's float rounding: they
    are compared with the JAX policy's actions instead (within the export's tolerance), and
    so are the exported torch and TorchScript modules' actions."""
    import torch

    rec = json.loads((DATA / "shipped_policy_export.json").read_text())
    out, side = exported.out_dir, exported.sidecar

    sd = torch.load(out / "policy.pt", weights_only=True)
    assert sorted(sd) == sorted(rec["state_dict_sha256"])
    got = {k: hashlib.sha256(np.ascontiguousarray(v.numpy()).tobytes()).hexdigest() for k, v in sd.items()}
    assert got == rec["state_dict_sha256"]

    want_obs = rec["check_files_sha256"]["check_observations.f32"]
    assert rundir.file_sha256(out / "check_observations.f32") == side["sha256"]["check_observations"] == want_obs
    assert side["source"]["sha256"] == rundir.tree_sha256(POLICY / "policy") == rec["source_sha256"]

    obs = side["observation"]
    keys = ("name", "index", "size", "frame", "unit", "env_scale")
    assert [{k: b[k] for k in keys} for b in obs["layout"]] == rec["layout"]
    for k in ("obs_offset", "obs_scale", "env_to_input"):
        assert obs[k] == rec[k], k
    assert side["action"]["T_max_N"] == rec["action"]["T_max_N"]
    assert side["action"]["omega_max_rad_s"] == rec["action"]["omega_max_rad_s"]
    assert side["action"]["range"] == rec["action"]["range"]
    assert side["control"]["rate_hz"] == rec["control"]

    # The check files: the export's inputs of sample_observations, and the JAX policy's actions.
    n, size = side["parity"]["samples"], obs["size"]
    assert (n, size) == (2000, 38)
    env_obs = export.sample_observations(n, seed=0, obs_height=True)
    inputs = np.fromfile(out / "check_observations.f32", "<f4").reshape(n, size)
    np.testing.assert_array_equal(inputs, (env_obs * np.asarray(obs["env_to_input"], np.float32)).astype(np.float32))
    expected = np.asarray(rundir.load_policy(POLICY)(env_obs), np.float64)
    assert expected.std() > 0.1  # a policy that does something with these inputs
    actions = np.fromfile(out / "check_actions.f32", "<f4").reshape(n, 4)
    tol = export.PARITY_TOLERANCE
    np.testing.assert_allclose(actions, expected, rtol=0, atol=tol)
    with torch.no_grad():
        x = torch.from_numpy(inputs)
        for module in (export.load_exported(out), export.load_exported(out, scripted=True)):
            np.testing.assert_allclose(module(x).numpy(), expected, rtol=0, atol=tol)
    assert max(exported.max_abs_err.values()) <= tol
