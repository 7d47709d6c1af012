"""Training across processes with ``jax.distributed`` (issue 36): two processes on this
machine, one CPU device each, joined through a coordinator on 127.0.0.1, train the point-mass
task with the library's host loop; the result must equal ONE process with two local host
devices (same seed, same global batch), and the two-process checkpoint must resume in a
single process as the single-process one does."""

import csv
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

CACHE = os.path.abspath(os.environ.get("ASTER_JAX_CACHE", str(Path(__file__).resolve().parents[1] / ".jax_cache")))

WORKER = Path(__file__).resolve().parent / "distributed_worker.py"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env(devices: int) -> dict:
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    flags = [f for f in env.get("XLA_FLAGS", "").split() if "force_host_platform_device_count" not in f]
    env["XLA_FLAGS"] = " ".join(flags + [f"--xla_force_host_platform_device_count={devices}"])
    return env


def _worker(out, *args, devices=1):
    return subprocess.Popen([sys.executable, str(WORKER), str(out), "--cache", CACHE, *args], env=_env(devices),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _result(proc, timeout=400) -> dict:
    out, err = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, err[-3000:]
    line = [ln for ln in out.splitlines() if ln.startswith("RESULT ")]
    assert line, out[-2000:] + err[-2000:]
    return json.loads(line[-1][len("RESULT "):])


def _metrics(run: Path) -> np.ndarray:
    with open(run / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    keys = [k for k in rows[0] if k != "wall_s"]
    return np.array([[float(r[k]) for k in keys] for r in rows])


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("distributed")
    port = _free_port()
    two = [_worker(root / "two", "--processes", "2", "--id", str(i), "--port", str(port)) for i in range(2)]
    one = _worker(root / "one", devices=2)
    results = [_result(p) for p in two] + [_result(one)]
    return root, results


def test_two_processes_equal_one_process_with_two_devices(runs):
    root, (p0, p1, single) = runs
    assert (p0["process"], p1["process"]) == (0, 1) and p0["processes"] == p1["processes"] == 2
    assert p0["devices"] == p1["devices"] == single["devices"] == 2  # the global batch splits the same way
    assert p0["iterations"] == p1["iterations"] == single["iterations"] == 20
    assert p0["loss"] == p1["loss"]  # the processes run one program
    a, b = _metrics(root / "two"), _metrics(root / "one")
    assert a.shape == b.shape == (20, a.shape[1])
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    # one process wrote the run directory; the checkpoints hold both processes' shards
    assert sorted(p.name for p in (root / "two" / "checkpoints").iterdir()) == ["10", "20"]
    assert (root / "two" / "checkpoints" / "20" / "files.sha256").is_file()


def test_the_two_process_checkpoint_resumes_in_a_single_process(runs):
    root, _ = runs
    resumed = [_result(_worker(root / name, "--resume", "--calls", "1", devices=1)) for name in ("two", "one")]
    assert [r["iterations"] for r in resumed] == [30, 30] and all(r["devices"] == 1 for r in resumed)
    a, b = _metrics(root / "two"), _metrics(root / "one")
    assert a.shape[0] == b.shape[0] == 30
    np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6)
    assert np.all(np.isfinite(a[20:, 1]))


def test_the_cli_flags_of_a_multi_process_run_are_checked_before_anything_starts(capsys):
    from aster_jax import cli

    assert cli.main(["train", "--coordinator", "127.0.0.1:1", "--num-processes", "2"]) == 2
    assert capsys.readouterr().err.strip() == \
        "error: --coordinator, --num-processes and --process-id go with --distributed"
