"""Can the evaluation tracks' inverted first gates be flown from their hover start?

    .venv/bin/python benchmarks/first_gate_feasibility.py \\
        --out results/transitions/first_gate_feasibility

A random evaluation track (``evaluate.random_tracks``: 200, seed 0, the paper's sampler)
starts hovering 1 m behind its first waypoint, facing it (``Track.resolved_start``). When
that waypoint is inverted, every trained policy so far has failed it (0 of 54). For each such
track this runs the multi-start optimiser of ``benchmarks/sampler_feasibility.py`` (stage 2:
hover start, a body-rate push toward the gate, one away; target steps 45 / 60 / 75 / 90; 1000
Adam iterations) from that hover state, nominal vehicle, and counts the gate feasible when a
replay passes the env's own traversal test and stays in the workspace 0.5 s after it
(``transitions.check``). A lower bound: the optimiser is local. Writes ``<out>.json``.
"""

from __future__ import annotations

import argparse
import json
import platform
import shlex
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from sampler_feasibility import STAGE2  # noqa: E402

from aster_jax import dynamics as dyn  # noqa: E402
from aster_jax import evaluate, so3  # noqa: E402
from aster_jax import transitions as T  # noqa: E402
from aster_jax.train import enable_compilation_cache  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--num-tracks", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--chunk", type=int, default=9)
    p.add_argument("--out", default="results/transitions/first_gate_feasibility")
    args = p.parse_args(argv)
    enable_compilation_cache()
    params = dyn.DynamicsParams.nominal()
    cfg = T.ProblemConfig(**STAGE2)
    tracks = [t for t in evaluate.random_tracks(args.num_tracks, 10, seed=args.seed) if bool(t.inverted[0])]
    starts = [t.resolved_start() for t in tracks]
    x0 = jnp.asarray(np.stack([s[0] for s in starts]), jnp.float32)
    yaw = jnp.asarray([s[1] for s in starts], jnp.float32)
    gates = jnp.asarray(np.stack([t.pos[0] for t in tracks]), jnp.float32)
    rots = jnp.asarray(np.stack([t.rot[0] for t in tracks]), jnp.float32)

    @jax.jit
    def feasible(x, yw, g, r):
        state = dyn.make_state(params, x, quat=so3.rot_to_quat(so3.rot_z(yw)))  # as the env's track start
        pb = T.Problem(state=state, gate_pos=g, gate_rot=r, prev_pos=x, t_gate=jnp.float32(60.0))

        def attempt(u0, t):
            p_ = pb.replace(t_gate=t)
            u, _ = T.solve(params, p_, cfg, u0)
            return T.check(params, p_, u, cfg)[0]

        ts = jnp.asarray(cfg.t_gate, jnp.float32)
        return jnp.any(jax.vmap(lambda u0: jax.vmap(lambda t: attempt(u0, t))(ts))(T.initial_actions(pb, cfg.n_steps)))

    t0, ok = time.perf_counter(), []
    for a in range(0, len(tracks), args.chunk):
        sl = slice(a, a + args.chunk)
        ok += [bool(v) for v in np.asarray(jax.vmap(feasible)(x0[sl], yaw[sl], gates[sl], rots[sl]))]
        print(f"{len(ok)}/{len(tracks)} inverted first gates, feasible {sum(ok)} ({time.perf_counter() - t0:.0f} s)",
              flush=True)
    summary = {
        "command": " ".join(shlex.quote(a) for a in [sys.executable.split("/")[-1], *sys.argv]),
        "machine": f"{platform.machine()}, jax {jax.__version__} on {jax.default_backend()}",
        "tracks": args.num_tracks, "inverted_first_gates": len(tracks), "feasible": sum(ok),
        "feasible_tracks": [t.name for t, v in zip(tracks, ok) if v],
        "seconds": round(time.perf_counter() - t0, 1), "optimiser": dict(vars(cfg)),
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(summary, indent=2))
    print(f"feasible: {sum(ok)} of {len(tracks)} inverted first gates ({summary['seconds']} s)")


if __name__ == "__main__":
    main()
