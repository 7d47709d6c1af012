"""What the roll seeds of ``plugins.RollSeedEnv`` are (issue 35, hypothesis 2): feasible share,
where seeds start (tilt), how far before the gate, the payload at the gate, and whether the
recorded open-loop commands, flown from the seed through the env's own step, pass the gate.

    .venv/bin/python experiments/inverted/roll_stats.py [N] [--wide] [--late] [--turn] [--level]

``--wide``: the variant whose flight before the roll is not level and still (``WIDE``);
``--late``: the roll ends at the gate (``LATE``); ``--turn``: ``plugins.TurnRollSeedEnv``
(a banked turn before the roll); ``--level``: ``plugins.LevelRollEnv`` (the thrust cut where
the body passes 90 deg, so that the gate is passed level).
"""

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import plugins  # noqa: E402

from aster_jax import dynamics as dyn, so3  # noqa: E402
from aster_jax.config import EnvConfig  # noqa: E402
from aster_jax.env import traversal  # noqa: E402


WIDE = dict(tilt0_deg=30.0, cable0_deg=30.0, swing0=2.0, pre_rate=0.3, pre_thrust=0.3)
LATE = dict(n_post=(0, 2), thrust=(0.3, 0.9))  # screen.py's rolllate60


def main(n: int, wide: bool = False, late: bool = False, turn: bool = False, level: bool = False):
    cfg = EnvConfig()
    kind = plugins.TurnRollSeedEnv if turn else plugins.LevelRollEnv if level else plugins.RollSeedEnv
    env = kind(cfg, **(WIDE if wide else {}), **(LATE if late else {}))

    def one(k):
        k_p, k_f, k_i = jax.random.split(k, 3)
        params = env._params(k_p)
        f = env.roll_flight(k_f, params)
        i = jax.random.randint(k_i, (), 0, jnp.maximum(f["t_end"] - env.cfg.roll_seed.min_lead, 0) + 1)
        tilt = jnp.degrees(jnp.arccos(jnp.clip(jax.vmap(so3.quat_to_rot)(f["states"].quat)[:, 2, 2], -1, 1)))
        s_end = jax.tree.map(lambda a: a[f["t_end"]], f["states"])
        zlB = jnp.dot(so3.quat_to_rot(s_end.quat)[:, 2], s_end.x_l - s_end.x_q)

        # replay: the recorded commands from seed i, through dyn.step, until a traversal
        s_i = jax.tree.map(lambda a: a[i], f["states"])
        def body2(c, t):
            sys, passed = c
            a = f["actions"][t]
            sys1 = dyn.step(params, sys, a)
            ok, _, _ = traversal(cfg, sys.x_q, sys1.x_q, so3.quat_to_rot(sys1.quat), f["gate_pos"], f["gate_rot"])
            keep = t >= i
            sys1 = jax.tree.map(lambda x, y: jnp.where(keep, x, y), sys1, sys)
            return (sys1, passed | (ok & keep)), None
        (_, passed), _ = jax.lax.scan(body2, (s_i, jnp.zeros((), bool)), jnp.arange(env.N))
        i90 = jnp.argmax(tilt > 90.0)  # the flight's first step past 90 deg of tilt
        turn_dist = jnp.linalg.norm(f["states"].x_q[i90, :2] - f["gate_pos"][:2])
        dxy = f["gate_pos"][:2] - s_i.x_q[:2]
        vxy = s_i.v_q[:2]
        cosb = jnp.dot(dxy, vxy) / jnp.maximum(jnp.linalg.norm(dxy) * jnp.linalg.norm(vxy), 1e-6)
        return dict(turn_dist=turn_dist, seed_dist=jnp.linalg.norm(dxy), bearing=jnp.degrees(jnp.arccos(jnp.clip(cosb, -1, 1))), feasible=f["feasible"], tilt_seed=tilt[i], lead=f["t_end"] - i, zlB=zlB,
                    speed=jnp.linalg.norm(s_end.v_q), gate_z=f["gate_pos"][2], roll_steps=f["rolled_at"] - f["n_pre"],
                    taut=s_end.taut, passed=passed, vz=s_end.v_q[2])

    out = {k: np.asarray(v) for k, v in jax.jit(jax.vmap(one))(jax.random.split(jax.random.PRNGKey(0), n)).items()}
    f = out["feasible"]
    p = lambda k: "/".join(f"{v:.0f}" for v in np.percentile(out[k][f], [10, 50, 90]))  # noqa: E731
    print(f"roll seeds{' (wide)' if wide else ''}{' (late)' if late else ''}{' (turn)' if turn else ''}{' (level)' if level else ''}, {n} candidates: feasible {f.mean():.2f}; of the feasible: seed tilt p10/p50/p90 {p('tilt_seed')} deg, "
          f"share < 90 deg {np.mean(out['tilt_seed'][f] < 90):.2f}; steps before the gate {p('lead')}; "
          f"roll steps {p('roll_steps')}; at the seed: horizontal distance to the gate "
          f"{np.percentile(out['seed_dist'][f], [10, 50, 90]).round(2)} m, gate bearing from the velocity {p('bearing')} deg; "
          f"turn-over (90 deg) {np.percentile(out['turn_dist'][f], [10, 50, 90]).round(2)} m "
          f"before the gate (horizontal); gate speed {np.percentile(out['speed'][f], [10, 50, 90]).round(1)} m/s; "
          f"gate height {np.percentile(out['gate_z'][f], [10, 50, 90]).round(2)} m; payload below the rotor plane at the gate "
          f"{np.mean(out['zlB'][f] < 0):.2f}, cable taut {np.mean(out['taut'][f]):.2f}; open-loop replay passes {np.mean(out['passed'][f]):.3f}")
    # the vertical speed at the gate by the gate's height (after_gate.py: what a policy's pass looks like)
    cells = []
    for lo, hi in ((0.5, 1.0), (1.0, 1.5), (1.5, 2.0), (2.0, 3.2)):
        b = f & (out["gate_z"] >= lo) & (out["gate_z"] < hi)
        if b.sum():
            cells.append(f"{lo}-{hi} m ({b.sum() / f.sum() * 100:.0f} %): "
                         + "/".join(f"{v:+.1f}" for v in np.percentile(out["vz"][b], [10, 50, 90])))
    print("  v_z at the gate [m/s] p10/p50/p90 by gate height: " + "; ".join(cells))


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    main(int(args[0]) if args else 2000, "--wide" in sys.argv, "--late" in sys.argv, "--turn" in sys.argv,
         "--level" in sys.argv)
