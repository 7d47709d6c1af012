"""Environment throughput: env-steps/s with random actions, auto-resets included.

For each batch size, one program is compiled: ``jax.jit`` of a ``lax.scan`` over
``jax.vmap(env.step)`` with uniform random actions in [-1, 1]^4 (drawn inside the program).
Compile time is measured apart (``lower().compile()``); the timed run starts from the state
the warm-up run left, so the reset rate is that of random-action episodes in steady state.

XLA runs one such program on ONE core. To use the whole machine, the env batch is also split
over ``--devices`` XLA host devices (default: one per CPU core, via
``--xla_force_host_platform_device_count``) with ``jax.shard_map``: every device steps its
own slice of the environments, nothing is exchanged between them. Each size is timed both
ways in the same process, one device and all of them, alternating, best of ``--repeats``.

    .venv/bin/python benchmarks/env_throughput.py                  # default env (90 % HDSS)
    .venv/bin/python benchmarks/env_throughput.py --hover          # hover-only resets
    .venv/bin/python benchmarks/env_throughput.py --first 8        # all 8 HDSS candidates in one round
    .venv/bin/python benchmarks/env_throughput.py --devices 1      # one core only
    .venv/bin/python benchmarks/env_throughput.py --sizes 1 64 4096 --steps 200 --markdown
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import platform
import sys
import time


def _requested_devices(argv) -> int:
    """``--devices N`` from the command line (default: the CPU count), read before JAX starts."""
    for i, a in enumerate(argv):
        if a == "--devices" and i + 1 < len(argv):
            return max(1, int(argv[i + 1]))
        if a.startswith("--devices="):
            return max(1, int(a.split("=", 1)[1]))
    return os.cpu_count() or 1


if __name__ == "__main__" and "XLA_FLAGS" not in os.environ:
    # Must be set before the first JAX computation creates the CPU backend.
    os.environ["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={_requested_devices(sys.argv[1:])}"
    os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402
import numpy as np  # noqa: E402
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P  # noqa: E402

from aster_jax import hdss  # noqa: E402
from aster_jax.config import EnvConfig  # noqa: E402
from aster_jax.env import AsterEnv  # noqa: E402


AXIS = "envs"


def make_run(env: AsterEnv, n_steps: int, mesh: Mesh):
    """The jitted scan of ``n_steps`` vmapped env steps, the env batch split over ``mesh``.

    Inside ``shard_map`` each device sees only its slice of the batch (every op of the env
    step is per environment), and draws its own actions (key folded with its index)."""

    def local(state, key):
        key = jax.random.fold_in(key, jax.lax.axis_index(AXIS))
        n_local = state.obs.shape[0]

        def body(s, k):
            a = jax.random.uniform(k, (n_local, 4), minval=-1.0, maxval=1.0)
            s = jax.vmap(env.step)(s, a)
            return s, s.done.sum()

        state, dones = jax.lax.scan(body, state, jax.random.split(key, n_steps))
        return state, jax.lax.psum(dones.sum(), AXIS)

    run = jax.shard_map(local, mesh=mesh, in_specs=(P(AXIS), P()), out_specs=(P(AXIS), P()),
                        check_vma=False)
    return jax.jit(run, donate_argnums=0)


def check_sharding(env: AsterEnv, n_dev: int, n_env: int = 64, n_steps: int = 60) -> float:
    """The sharded program computes the same environments: ``n_steps`` steps of ``n_env``
    envs (random actions, resets included) split over ``n_dev`` devices against one vmapped
    batch on one device, from the same state with the same actions. Returns the largest
    observation difference; raises if any observation, reward or done differs beyond 1e-5."""
    keys = jax.random.split(jax.random.PRNGKey(5), n_env)
    actions = jax.random.uniform(jax.random.PRNGKey(6), (n_steps, n_env, 4), minval=-1.0, maxval=1.0)

    def scan(state, actions):
        def body(s, a):
            s = jax.vmap(env.step)(s, a)
            return s, (s.obs, s.reward, s.done)

        return jax.lax.scan(body, state, actions)[1]

    one = jax.jit(scan)(jax.jit(jax.vmap(env.reset))(keys), actions)
    mesh = Mesh(jax.devices()[:n_dev], (AXIS,))
    state = jax.jit(jax.vmap(env.reset), out_shardings=NamedSharding(mesh, P(AXIS)))(keys)
    split = jax.jit(jax.shard_map(scan, mesh=mesh, in_specs=(P(AXIS), P(None, AXIS)),
                                  out_specs=P(None, AXIS), check_vma=False))(state, actions)
    worst = 0.0
    for name, a, b in zip(("obs", "reward", "done"), one, split):
        a, b = np.asarray(a), np.asarray(b)
        worst = max(worst, float(np.abs(a - b).max()))
        if not np.allclose(a, b, rtol=0, atol=1e-5):
            raise SystemExit(f"sharded env differs from the single-device env in {name}: "
                             f"max |diff| {np.abs(a - b).max():.3g}")
    if float(np.asarray(one[2]).sum()) == 0:
        raise SystemExit("sharding check saw no reset; lengthen it")
    return worst


class Case:
    """One (batch size, device count) program, compiled once, timed repeatedly."""

    def __init__(self, env: AsterEnv, n_env: int, n_steps: int, n_dev: int, seed: int = 0):
        self.n_env, self.n_steps, self.n_dev = n_env, n_steps, n_dev
        mesh = Mesh(jax.devices()[:n_dev], (AXIS,))
        keys = jax.random.split(jax.random.PRNGKey(seed), n_env)
        self.state = jax.jit(jax.vmap(env.reset), out_shardings=NamedSharding(mesh, P(AXIS)))(keys)
        jax.block_until_ready(self.state)
        run = make_run(env, n_steps, mesh)
        t0 = time.perf_counter()
        self.compiled = run.lower(self.state, jax.random.PRNGKey(1)).compile()
        self.compile_s = time.perf_counter() - t0
        self.state, _ = self.compiled(self.state, jax.random.PRNGKey(2))  # warm-up, reach steady state
        jax.block_until_ready(self.state)
        self.best_s, self.dones, self.calls = float("inf"), 0, 0

    def time_once(self) -> None:
        self.calls += 1
        t0 = time.perf_counter()
        self.state, dones = self.compiled(self.state, jax.random.PRNGKey(2 + self.calls))
        jax.block_until_ready(self.state)
        self.best_s = min(self.best_s, time.perf_counter() - t0)
        self.dones += int(dones)

    def row(self) -> dict:
        steps = self.n_env * self.n_steps
        return dict(n_env=self.n_env, n_dev=self.n_dev, n_steps=self.n_steps, compile_s=self.compile_s,
                    run_s=self.best_s, steps_per_s=steps / self.best_s,
                    resets_per_1k_steps=1000.0 * self.dones / (steps * self.calls))


def measure(env: AsterEnv, n_env: int, n_steps: int, device_counts, repeats: int = 3) -> list[dict]:
    """Time each device count at this batch size, alternating, best of ``repeats``."""
    cases = [Case(env, n_env, n_steps, d) for d in device_counts]
    for _ in range(repeats):
        for c in cases:
            c.time_once()
    return [c.row() for c in cases]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 16, 256, 4096, 65536])
    ap.add_argument("--steps", type=int, default=0, help="scan length (0: ~2e6 env-steps per size, 100..2000)")
    ap.add_argument("--hover", action="store_true", help="hover-only resets (hdss_fraction = 0)")
    ap.add_argument("--candidates", type=int, default=None, help="override HDSSConfig.n_candidates")
    ap.add_argument("--first", type=int, default=None,
                    help="override HDSSConfig.n_first (candidates drawn for every seed; == candidates: one round)")
    ap.add_argument("--devices", type=int, default=os.cpu_count() or 1,
                    help="XLA host devices to split the env batch over (default: one per CPU core)")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per case (best is reported)")
    ap.add_argument("--markdown", action="store_true", help="print a markdown table")
    args = ap.parse_args(argv)
    n_dev = min(args.devices, jax.device_count())
    if n_dev < args.devices:
        print(f"# only {jax.device_count()} device(s) visible (XLA_FLAGS={os.environ.get('XLA_FLAGS')!r}); "
              f"using {n_dev}", file=sys.stderr)

    h = hdss.HDSSConfig()
    if args.hover:
        h = hdss.HDSSConfig(hdss_fraction=0.0)
    if args.candidates is not None or args.first is not None:
        n = args.candidates if args.candidates is not None else h.n_candidates
        h = dataclasses.replace(h, n_candidates=n, n_first=min(n, args.first if args.first is not None else h.n_first))
    env = AsterEnv(EnvConfig(hdss=h))
    print(f"# jax {jax.__version__}, backend {jax.default_backend()}, {os.cpu_count()} CPUs, "
          f"{jax.device_count()} devices, {platform.processor() or platform.machine()}")
    print(f"# resets: hdss_fraction={h.hdss_fraction}, n_candidates={h.n_candidates}, n_first={h.n_first}; "
          f"load: {os.getloadavg()}")
    if n_dev > 1:
        worst = check_sharding(env, n_dev)
        print(f"# sharding check: 64 envs x 60 steps over {n_dev} devices == one device (max |obs diff| {worst:.1e})")
    rows = []
    for n in args.sizes:
        n_steps = args.steps or int(min(2000, max(100, 2_000_000 // n)))
        counts = [1] + ([n_dev] if n_dev > 1 and n % n_dev == 0 else [])
        pair = measure(env, n, n_steps, counts, args.repeats)
        rows += pair
        for r in pair:
            ratio = f"  x{r['steps_per_s'] / pair[0]['steps_per_s']:.2f} vs 1 device" if r is not pair[0] else ""
            print(f"n_env={n:6d}  devices={r['n_dev']}  steps={n_steps:5d}  {r['steps_per_s']:12,.0f} env-steps/s  "
                  f"compile {r['compile_s']:6.1f} s  run {r['run_s']:6.2f} s  resets/1k steps "
                  f"{r['resets_per_1k_steps']:.1f}  load {os.getloadavg()[0]:.1f}{ratio}", flush=True)
    if args.markdown:
        print("\n| envs | devices | scan steps | env-steps/s | vs 1 device | compile (s) | best run (s) | resets per 1000 env-steps |")
        print("|---:|---:|---:|---:|---:|---:|---:|---:|")
        base = {}
        for r in rows:
            base.setdefault(r["n_env"], r["steps_per_s"])
            print(f"| {r['n_env']} | {r['n_dev']} | {r['n_steps']} | {r['steps_per_s']:,.0f} | "
                  f"{r['steps_per_s'] / base[r['n_env']]:.2f}x | {r['compile_s']:.1f} | {r['run_s']:.2f} | "
                  f"{r['resets_per_1k_steps']:.1f} |")


if __name__ == "__main__":
    main()
