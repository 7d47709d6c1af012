"""The approach inside the roll seeds' flights (issue 35): does any seed family contain the
shipped policy's pull-up (``protocol_passes.py --approach``: a climb of +1.4 to +2.2 m/s 0.2 s
before the inverted gate, the roll in the last 0.2 s)? For the feasible roll flights of a
``screen.py`` arm's env (``rollseed.roll_flight`` or a plug-in's), the height above the gate,
v_z and the tilt 0.4 ... 0 s before the gate (the flights reach it ~0.5 s after their start) and at
the flight's start (height above the gate / v_z), medians, in the table layout of
``protocol_passes.py --approach`` (all gates together).

    .venv/bin/python experiments/inverted/roll_profile.py [ARM ...] [--n 2000]
"""
import argparse
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from screen import ARMS, arm_config  # noqa: E402

from aster_jax import rollseed, so3  # noqa: E402

OFFSETS = (-0.4, -0.3, -0.2, -0.1, 0.0)  # the flights reach their gate ~0.5 s after their start


def profile(arm, n=2000, seed=0):
    cfg = arm_config(arm)
    env = ARMS[arm][1](cfg.env)
    params = cfg.env.dynamics_params()
    ep = cfg.env.episode
    fly = getattr(env, "roll_flight", None) or (lambda k, p: rollseed.roll_flight(  # the package's roll seeds
        k, p, cfg.env.roll_seed, ep.workspace_lo, ep.workspace_hi, cfg.env.sampler.region_xy))
    dt = cfg.env.dt
    idx = jnp.array([int(round(o / dt)) for o in OFFSETS])

    def one(k):
        f = fly(k, params)
        i = jnp.clip(f["t_end"] + idx, 1, f["states"].x_q.shape[0] - 2)
        x = f["states"].x_q
        vz = (x[i + 1, 2] - x[i - 1, 2]) / (2 * dt)
        r22 = jax.vmap(so3.quat_to_rot)(f["states"].quat[i])[:, 2, 2]
        tilt = jnp.degrees(jnp.arccos(jnp.clip(r22, -1, 1)))
        start = (x[0, 2] - f["gate_pos"][2], f["states"].v_q[0, 2])
        return x[i, 2] - f["gate_pos"][2], vz, tilt, f["feasible"], f["t_end"] * dt, start

    dz, vz, tilt, ok, t_end, (dz0, vz0) = jax.jit(jax.vmap(one))(jax.random.split(jax.random.PRNGKey(seed), n))
    ok = np.asarray(ok)
    med = lambda a: np.median(np.asarray(a)[ok], axis=0)  # noqa: E731
    cells = " | ".join(f"{d:+.2f} / {v:+.1f} / {a:.0f}" for d, v, a in zip(med(dz), med(vz), med(tilt)))
    print(f"| {arm} | {ok.sum()} of {n} | {np.median(np.asarray(t_end)[ok]):.2f} | {med(dz0):+.2f} / {med(vz0):+.1f} "
          f"| {cells} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("arms", nargs="*", default=["aster", "aster-height-levelroll"])
    ap.add_argument("--n", type=int, default=2000)
    a = ap.parse_args(argv)
    print("| roll seeds of | feasible | gate at [s into the flight] | the flight's start | "
          + " | ".join(f"{o:+.1f} s" for o in OFFSETS) + " |")
    print("|---|---|---|---|" + "---|" * len(OFFSETS))
    for arm in a.arms:
        profile(arm, a.n)
    return 0


if __name__ == "__main__":
    sys.exit(main())
