"""The inverted gate revealed late (issue 35): an observation transform, not a new task.

From-scratch policies roll 0.22-0.63 s after an upright gate whose successor is inverted, with
that gate still 72-115 deg off their velocity, and fall (``attempt_tilt.py``); the shipped
policy turns toward it first and rolls 0.6-0.8 m before it. The policies learn to follow the
current waypoint's attitude as soon as they see it. Here the policy (and the value) sees an
inverted waypoint as the upright waypoint of the same heading while it is farther than
``d`` m away AND the body is still upright (z_B . z_W > 0); within ``d``, or once the body has
turned over, it sees the real frame. The traversal test and the reward are unchanged (the
gate must still be passed inverted). Upright, the shown frame is ``R_T' = R_T rot_x(pi)``, so
the observation's blocks become ``R_B^T' = rot_x(pi) R_B^T`` (rows 1, 2 negated) and
``R_T'^W = R_T^W rot_x(pi)`` (columns 1, 2 negated; in the heading frame as well, since H
multiplies from the left). The transform is a pure function of the observation, so it runs
inside the networks (``install``): training, the periodic validation and ``aster-jax eval``
all fly it, and an exported policy would need it as its first layer.

    .venv/bin/python experiments/inverted/reveal.py eval RUN [--reveal-d 1.5] [--reveal-cone DEG] [aster-jax eval options]
    .venv/bin/python experiments/inverted/reveal.py check   # the transform against a hand calculation
"""

import json
import math
import sys
from pathlib import Path

import jax.numpy as jnp

from aster_jax import networks, ppo
from aster_jax import observation as ob
from aster_jax.config import ObservationConfig

DEFAULT_D = 1.5  # m


def reveal_fn(obs_cfg: ObservationConfig, d: float = DEFAULT_D, cone_deg=None):
    """``obs (..., n) -> obs``: an inverted current waypoint shown upright while farther than
    ``d`` (3-D distance) and the body upright; with ``cone_deg``, also while the waypoint lies
    more than ``cone_deg`` (horizontally) off the quadrotor's horizontal velocity."""
    i_dx, i_rbt, i_rt = ob.index(obs_cfg, "dx_q1"), ob.index(obs_cfg, "R_B^T"), ob.index(obs_cfg, "R_T^W")
    i_v = ob.index(obs_cfg, "v_q")
    k_q, k_v = jnp.asarray(obs_cfg.k_q, jnp.float32), jnp.asarray(obs_cfg.k_v, jnp.float32)
    rows = jnp.array([1.0, 1.0, 1.0, -1.0, -1.0, -1.0, -1.0, -1.0, -1.0], jnp.float32)  # rot_x(pi) @ R
    cols = jnp.array([1.0, -1.0, -1.0] * 3, jnp.float32)  # R @ rot_x(pi)

    def f(obs):
        dist = jnp.linalg.norm(obs[..., i_dx:i_dx + 3] * k_q, axis=-1)
        rbt, rt = obs[..., i_rbt:i_rbt + 9], obs[..., i_rt:i_rt + 9]
        inverted = rt[..., 8] < 0.0
        # z_B . z_W = [R_T^W R_B^T]_22 = R_T^W[2, :] . R_B^T[:, 2] (turning about z_W leaves it)
        upright_body = jnp.sum(rt[..., 6:9] * rbt[..., 2:9:3], axis=-1) > 0.0
        far = dist > d
        if cone_deg is not None:  # the heading frame turns both vectors about z_W alike
            dxy, vxy = obs[..., i_dx:i_dx + 2] * k_q[:2], obs[..., i_v:i_v + 2] * k_v[:2]
            cosb = jnp.sum(dxy * vxy, -1) / jnp.maximum(jnp.linalg.norm(dxy, axis=-1) * jnp.linalg.norm(vxy, axis=-1), 1e-6)
            far = far | (cosb < math.cos(math.radians(cone_deg)))
        hide = (inverted & upright_body & far)[..., None]
        obs = obs.at[..., i_rbt:i_rbt + 9].set(jnp.where(hide, rbt * rows, rbt))
        return obs.at[..., i_rt:i_rt + 9].set(jnp.where(hide, rt * cols, rt))

    return f


class RevealNetworks(networks.Networks):
    """``networks.Networks`` whose inputs pass through ``reveal_fn`` first (the observation
    statistics too)."""

    transform = None  # set by install

    def preprocess(self, params, obs):
        return super().preprocess(params, type(self).transform(obs))

    def update_obs_stats(self, params, obs):
        return super().update_obs_stats(params, type(self).transform(obs))


def make_networks(config: networks.NetworkConfig) -> RevealNetworks:
    n = _make_base(config)
    return RevealNetworks(config=n.config, policy_module=n.policy_module, value_module=n.value_module, dist=n.dist)


_make_base = networks.make_networks


def install(obs_cfg: ObservationConfig, d: float = DEFAULT_D, cone_deg=None) -> None:
    """Every network built in this process from now on sees the revealed observation."""
    RevealNetworks.transform = staticmethod(reveal_fn(obs_cfg, d, cone_deg))
    networks.make_networks = make_networks
    ppo.make_networks = make_networks


def check() -> float:
    """The largest difference between the transform of an observation with an inverted
    waypoint and the observation computed with the upright waypoint of the same heading
    (hidden cases) or the observation itself (shown cases), over both observation frames."""
    from aster_jax import dynamics as dyn, env as E, so3
    from aster_jax.config import EnvConfig
    from aster_jax.sampler import waypoint_rot

    worst = 0.0
    for frame in ("world", "heading"):
        cfg = EnvConfig(obs=ObservationConfig(frame=frame))
        p, f = cfg.dynamics_params(), reveal_fn(ObservationConfig(frame=frame), 1.5)
        for yaw, tilt, far in [(0.7, 0.3, True), (-2.0, 0.2, True), (0.7, 2.8, True), (0.7, 0.3, False)]:
            s = dyn.make_state(p, jnp.array([0.0, 0.0, 2.0]), quat=so3.rot_to_quat(so3.rot_z(0.3) @ so3.rot_x(tilt)))
            wp = jnp.array([[2.0, 1.0, 2.5] if far else [0.8, 0.3, 2.5], [3.0, 3.0, 2.0]])
            nxt = waypoint_rot(0.0, False)
            o_inv = E.observe_system(cfg, s, wp, jnp.stack([waypoint_rot(yaw, True), nxt]), jnp.zeros(4))
            o_up = E.observe_system(cfg, s, wp, jnp.stack([waypoint_rot(yaw, False), nxt]), jnp.zeros(4))
            want = o_up if far and tilt < 1.5 else o_inv
            worst = max(worst, float(jnp.max(jnp.abs(f(o_inv) - want))))
    return worst


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["check"]:
        worst = check()
        print(f"reveal_fn against the upright waypoint's observation: largest difference {worst:.2e}")
        return 0 if worst < 1e-5 else 1
    if len(argv) < 2 or argv[0] != "eval":
        print("usage: reveal.py eval RUN [aster-jax eval options]", file=sys.stderr)
        return 2
    opts = {"--reveal-d": DEFAULT_D, "--reveal-cone": None}
    for name in opts:
        if name in argv:
            i = argv.index(name)
            opts[name] = float(argv[i + 1])
            del argv[i:i + 2]
    obs = json.loads((Path(argv[1]) / "config.json").read_text())["env"]["obs"]
    install(ObservationConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in obs.items()}),
            opts["--reveal-d"], opts["--reveal-cone"])
    from aster_jax import cli

    return cli.main(argv)


if __name__ == "__main__":
    sys.exit(main())
