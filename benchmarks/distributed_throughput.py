"""Training throughput of the ASTER env across processes (``jax.distributed``, gloo on the CPU)
against one process, side by side on this machine:

- 1 process, 1 device; 1 process, 2 host devices (``--xla_force_host_platform_device_count``);
- 2 processes, 1 device each, joined through a coordinator on 127.0.0.1 (what N hosts do).

    .venv/bin/python benchmarks/distributed_throughput.py [--num-envs 512] [--calls 3]

Each setting trains the default preset's PPO settings at ``--num-envs`` (the global batch) from
scratch into a fresh run directory for one warm-up call and ``--calls`` timed calls of 5
iterations; env-steps/s = timed env-steps / time in the timed calls (``RunResult.train_s``
minus the warm-up's), compile excluded. The figure is what the collectives cost here, not a
multi-host speed-up: on one 2-core machine the processes share the same cores.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def child(out: str, processes: int, pid: int, port: int, num_envs: int, calls: int) -> dict:
    from aster_jax import distributed

    if processes > 1:
        distributed.init(f"127.0.0.1:{port}", processes, pid)
    import jax

    from aster_jax import config as C
    from aster_jax import train

    cfg = C.apply_overrides(C.preset("default"), [f"ppo.num_envs={num_envs}", "iterations_per_call=5",
                                                   "checkpoint_every=1000"])
    warm = train.train(cfg, out + "/a", progress=False, tensorboard=False, max_calls=1)
    timed = train.train(None, resume=out + "/a", progress=False, tensorboard=False, max_calls=calls)
    return {"processes": jax.process_count(), "devices": jax.device_count(), "num_envs": num_envs,
            "compile_s": round(warm.compile_s, 1), "env_steps_per_s": round(timed.steps_this_run / timed.train_s),
            "timed_env_steps": timed.steps_this_run}


def _run(args, devices, processes, num_envs, calls, tmp):
    env = dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS=f"--xla_force_host_platform_device_count={devices}")
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tempfile.mkdtemp(dir=tmp)
    procs = [subprocess.Popen([sys.executable, __file__, "--child", str(i), "--processes", str(processes),
                               "--port", str(port), "--out", out, "--num-envs", str(num_envs), "--calls", str(calls)],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(processes)]
    rows = []
    for p in procs:
        o, e = p.communicate()
        if p.returncode != 0:
            raise SystemExit(f"child failed: {e.strip().splitlines()[-1] if e.strip() else p.returncode}")
        rows.append(json.loads(o.strip().splitlines()[-1]))
    return rows[0]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--num-envs", type=int, default=512)
    ap.add_argument("--calls", type=int, default=3)
    ap.add_argument("--child", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--processes", type=int, default=1, help=argparse.SUPPRESS)
    ap.add_argument("--port", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--out", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.child is not None:
        print(json.dumps(child(a.out, a.processes, a.child, a.port, a.num_envs, a.calls)))
        return 0
    tmp = tempfile.mkdtemp(prefix="aster-dist-")
    t0 = time.time()
    for devices, processes in ((1, 1), (2, 1), (1, 2)):
        row = _run(a, devices, processes, a.num_envs, a.calls, tmp)
        print(json.dumps(row), flush=True)
    print(f"wall {time.time() - t0:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
