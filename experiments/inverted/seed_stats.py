"""Where HDSS seeds of inverted gates start (issue 35, hypothesis 2): the seed's tilt (angle of
z_B from +z_W), height and vertical speed relative to the gate, and how much of the rotation
into inverted flight the seeded history contains, for the default HDSSConfig and variants.

    .venv/bin/python experiments/inverted/seed_stats.py [N]
"""

import dataclasses
import sys

import jax
import jax.numpy as jnp
import numpy as np

from aster_jax import hdss, so3
from aster_jax.config import EnvConfig
from aster_jax.sampler import sample_first_waypoint


def _unit(v):
    return v / jnp.maximum(jnp.linalg.norm(v), 1e-9)


def stats(cfg: hdss.HDSSConfig, n: int, inverted: bool, seed: int = 0):
    env = EnvConfig()
    params = env.dynamics_params()
    lo, hi = jnp.asarray(env.episode.workspace_lo), jnp.asarray(env.episode.workspace_hi)
    sp = dataclasses.replace(env.sampler, p_inverted=1.0 if inverted else 0.0)

    def one(k):
        k_wp, k_seed = jax.random.split(k)
        p, r = sample_first_waypoint(k_wp, sp)
        traj = hdss.seed_trajectory(k_seed, params, p, r, cfg, lo, hi)
        i = traj.start
        tilt = jnp.degrees(jnp.arccos(jnp.clip(traj.rot[:, 2, 2], -1, 1)))  # angle of z_B from +z_W per step
        return dict(tilt_seed=tilt[i], tilt_goal=tilt[-1], tilt_min=jnp.min(jnp.where(jnp.arange(tilt.shape[0]) >= i, tilt, 999.0)),
                    dz=traj.x_q[i, 2] - p[2], vz=traj.v_q[i, 2], speed=jnp.linalg.norm(traj.v_q[i]),
                    steps=cfg.K - i, feasible=traj.feasible, z_gate=p[2],
                    swing=jnp.degrees(jnp.arccos(jnp.clip(jnp.dot(_unit(traj.x_l[i] - traj.x_q[i]),
                                                                  _unit(traj.x_l[-1] - traj.x_q[-1])), -1, 1))))

    out = jax.jit(jax.vmap(one))(jax.random.split(jax.random.PRNGKey(seed), n))
    return {k: np.asarray(v) for k, v in out.items()}


def row(name, s):
    f = s["feasible"]
    q = lambda k: np.percentile(s[k][f], [10, 50, 90])  # noqa: E731
    t = q("tilt_seed")
    return (f"| {name} | {f.mean():.2f} | {t[0]:.0f} / {t[1]:.0f} / {t[2]:.0f} | {np.mean(s['tilt_seed'][f] < 90):.2f} "
            f"| {np.median(s['tilt_goal'][f]):.0f} | {np.median(s['dz'][f]):+.2f} | {np.median(s['vz'][f]):+.1f} "
            f"| {np.median(s['speed'][f]):.1f} | {np.median(s['steps'][f]):.0f} | {np.median(s['swing'][f]):.0f} |")


if __name__ == "__main__":
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 2000
    base = hdss.HDSSConfig()
    variants = {
        "default (K 60)": base,
        "K 150": dataclasses.replace(base, K=150),
        "thrust 0.2-1.0": dataclasses.replace(base, thrust=(0.2, 1.0)),
        "snap 120, tau 0.05": dataclasses.replace(base, snap_max=120.0, snap_tau=0.05),
        "K 150, snap 120, tau 0.05": dataclasses.replace(base, K=150, snap_max=120.0, snap_tau=0.05),
        # the goal's cable direction: SPEC section 6 asks only "below the rotor plane" (a hemisphere
        # about -z_B), the paper "a spherical surface of radius l"; HDSSConfig's 30 deg cone is ours
        "cable cone 60": dataclasses.replace(base, cable_cone_deg=60.0),
        "cable cone 90 (hemisphere)": dataclasses.replace(base, cable_cone_deg=90.0),
        "cable cone 90, swing 8 rad/s": dataclasses.replace(base, cable_cone_deg=90.0, swing_rate_max=8.0),
        "cable cone 90, swing 8, snap 400, tau 0.05": dataclasses.replace(
            base, cable_cone_deg=90.0, swing_rate_max=8.0, snap_max=400.0, snap_tau=0.05),
        "cable cone 180 (sphere), swing 8": dataclasses.replace(base, cable_cone_deg=180.0, swing_rate_max=8.0),
    }
    print("| HDSS, inverted gates | feasible | seed tilt p10 / p50 / p90 [deg] | share < 90 deg | goal tilt | seed dz [m] | seed v_z [m/s] | seed speed | steps | cable turn seed -> goal [deg] |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name, cfg in variants.items():
        print(row(name, stats(cfg, n, True)))
    print(row("upright gates, default", stats(base, n, False)))
