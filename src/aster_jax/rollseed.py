"""Roll seeds (not in the paper; ``RollSeedConfig``): training starts that contain the rotation
from upright into inverted flight.

HDSS back-propagates from a gate with a smooth random snap, so its inverted seeds start
already nearly inverted: no setting of its ranges starts more than 8 % of them below 90 deg
of tilt (``experiments/inverted/seed_stats.py``). A roll seed is flown FORWARD with the real
dynamics (``dynamics.step``, the episode's randomised vehicle) instead: upright flight at
``speed`` along a random heading, climbing at ``climb``, hover thrust for ``pre_steps``, then
a half-roll about the body's x axis at full roll rate (either sign) with a random thrust and
pitch-rate command until the tilt passes 160 deg, then ``post_steps`` of zero rates. The
inverted gate is placed where that flight is then (half a step before, so that its plane is
crossed), framed as the sampler's inverted gates (``x_T`` along the body's heading), so the
open-loop commands pass it; the episode starts at a uniform step of the flight from its start
up to ``min_lead`` steps before the gate, mostly upright (the roll's initiation is what is to
be learned). A draw is infeasible (and the env falls back to its composite reset) when the
flight does not turn over, is not inverted within 20 deg at the gate, leaves the workspace,
puts the gate outside 0.5-3.2 m of height or the sampler's region, or does not move along
``x_T``.

Public API: ``roll_flight(key, params, cfg, ...)`` one candidate flight; ``roll_seed(key, ...)``
a seed on it. Pure functions of ONE system; ``env.AsterEnv`` calls them in its training reset.
"""

from __future__ import annotations

import math
from typing import Callable, Optional

import jax
import jax.numpy as jnp

from aster_jax import dynamics as dyn
from aster_jax import so3
from aster_jax.config import RollSeedConfig
from aster_jax.dynamics import DynamicsParams, SystemState
from aster_jax.sampler import waypoint_rot

N_STEPS = 90  # steps flown per candidate (0.9 s: the roll and its lead)
TURNED_DEG = 160.0  # the roll ends when the tilt passes this
GATE_TOL_DEG = 20.0  # the flight must be this close to the gate's frame at the gate
GATE_HEIGHT = (0.5, 3.2)  # m, the gate's height range

# (key, the 9 keys of the candidate, params) -> the state before the roll's lead
StartFn = Callable[[jax.Array, jax.Array, DynamicsParams], SystemState]
# (key of the candidate, params, state, hover action) -> the action of a step before the roll
PreActionFn = Callable[[jax.Array, DynamicsParams, SystemState, jax.Array], jax.Array]
# (key of the candidate, params, state, the roll's (or coast's) action, rolled) -> the action flown
RollActionFn = Callable[[jax.Array, DynamicsParams, SystemState, jax.Array, jax.Array], jax.Array]


def start_draws(ks: jax.Array, cfg: RollSeedConfig, region_xy: float):
    """``(psi, x0 (3,), v0 (3,))`` of a candidate (its keys ``ks[0:5]``): a heading, a position
    at 1-2.5 m inside ``region_xy - 1``, a velocity of ``cfg.speed`` along the heading climbing
    at ``cfg.climb``."""
    u = lambda k, lo, hi: jax.random.uniform(k, (), minval=lo, maxval=hi)  # noqa: E731
    r = region_xy - 1.0
    psi = u(ks[0], -jnp.pi, jnp.pi)
    x0 = jnp.array([u(ks[1], -r, r), u(jax.random.fold_in(ks[1], 1), -r, r), u(ks[2], 1.0, 2.5)])
    heading = jnp.array([jnp.cos(psi), jnp.sin(psi), 0.0])
    v0 = u(ks[3], *cfg.speed) * heading + jnp.array([0.0, 0.0, u(ks[4], *cfg.climb)])
    return psi, x0, v0


def level_start(key: jax.Array, ks: jax.Array, params: DynamicsParams, cfg: RollSeedConfig,
                region_xy: float) -> SystemState:
    """Upright, level, the payload hanging, at ``start_draws``' place and velocity."""
    del key
    psi, x0, v0 = start_draws(ks, cfg, region_xy)
    return dyn.make_state(params, x0, v_q=v0, quat=so3.rot_to_quat(so3.rot_z(psi)))


def roll_flight(key: jax.Array, params: DynamicsParams, cfg: RollSeedConfig, lo, hi, region_xy: float,
                start: Optional[StartFn] = None, pre_action: Optional[PreActionFn] = None,
                n_steps: int = N_STEPS, roll_action: Optional[RollActionFn] = None) -> dict:
    """One candidate: ``dict(states (N+1,) SystemState, actions (N, 4), t_end, gate_pos (3,),
    gate_rot (3, 3), feasible, rolled_at, n_pre)``, N = ``n_steps``. ``start``, ``pre_action``
    and ``roll_action`` replace the level start, the hover command before the roll and the
    roll's and coast's constant commands (an experiment's variants)."""
    ks = jax.random.split(key, 9)
    u = lambda k, lo_, hi_: jax.random.uniform(k, (), minval=lo_, maxval=hi_)  # noqa: E731
    sys0 = level_start(key, ks, params, cfg, region_xy) if start is None else start(key, ks, params)
    sign = jnp.where(jax.random.bernoulli(ks[5]), 1.0, -1.0)
    thr = u(ks[6], *cfg.thrust)
    pitch = u(jax.random.fold_in(ks[6], 1), -cfg.pitch_rate, cfg.pitch_rate)
    n_pre = jax.random.randint(ks[7], (), cfg.pre_steps[0], cfg.pre_steps[1] + 1)
    n_post = jax.random.randint(ks[8], (), cfg.post_steps[0], cfg.post_steps[1] + 1)
    hover = dyn.hover_action(params)
    pre = (lambda k, p, s, h: h) if pre_action is None else pre_action
    roll_a = jnp.array([thr, sign, pitch, 0.0])
    coast_a = jnp.array([thr, 0.0, 0.0, 0.0])
    cos_turned = math.cos(math.radians(TURNED_DEG))

    def body(carry, t):
        sys, rolled_at = carry
        rolled = rolled_at >= 0
        a_roll = jnp.where(rolled, coast_a, roll_a)
        if roll_action is not None:
            a_roll = roll_action(key, params, sys, a_roll, rolled)
        a = jnp.where(t < n_pre, pre(key, params, sys, hover), a_roll)
        sys1 = dyn.step(params, sys, a)
        now = (t >= n_pre) & ~rolled & (so3.quat_to_rot(sys1.quat)[2, 2] < cos_turned)
        return (sys1, jnp.where(now, t + 1, rolled_at)), (sys1, a)

    (_, rolled_at), (traj, acts) = jax.lax.scan(body, (sys0, jnp.int32(-1)), jnp.arange(n_steps))
    states = jax.tree.map(lambda a0, a: jnp.concatenate([a0[None], a]), sys0, traj)
    t_end = jnp.clip(rolled_at + n_post, 1, n_steps)
    end = jax.tree.map(lambda a: a[t_end], states)
    R = so3.quat_to_rot(end.quat)
    xb = R[:, 0].at[2].set(0.0)
    gate_rot = waypoint_rot(jnp.arctan2(xb[1], xb[0]), True)
    gate_pos = end.x_q - 0.5 * (end.x_q - states.x_q[t_end - 1])
    lo, hi = jnp.asarray(lo), jnp.asarray(hi)
    upto = jnp.arange(n_steps + 1) <= t_end
    inside = jnp.all(jnp.where(upto[:, None], (states.x_q > lo + 0.05) & (states.x_q < hi - 0.05)
                               & (states.x_l > lo + 0.05) & (states.x_l < hi - 0.05), True))
    err = so3.rotation_angle(gate_rot.T @ R)
    feasible = (rolled_at >= 0) & (jnp.degrees(err) < GATE_TOL_DEG) & inside \
        & (gate_pos[2] > GATE_HEIGHT[0]) & (gate_pos[2] < GATE_HEIGHT[1]) & jnp.all(jnp.abs(gate_pos[:2]) < region_xy) \
        & (jnp.dot(end.v_q, gate_rot[:, 0]) > 0.5) & (t_end - cfg.min_lead >= 0) & jnp.all(jnp.isfinite(states.x_q))
    return dict(states=states, actions=acts, t_end=t_end, gate_pos=gate_pos, gate_rot=gate_rot,
                feasible=feasible, rolled_at=rolled_at, n_pre=n_pre)


def roll_seed(key: jax.Array, params: DynamicsParams, cfg: RollSeedConfig, lo, hi, region_xy: float, **variant):
    """``(sys, prev_action, gate_pos, gate_rot, feasible, index)``: a seed at a uniform step
    ``index`` of a candidate flight, from its start to ``min_lead`` steps before the gate
    (``variant``: ``roll_flight``'s ``start``, ``pre_action``, ``n_steps``, ``roll_action``)."""
    k_f, k_i = jax.random.split(key)
    f = roll_flight(k_f, params, cfg, lo, hi, region_xy, **variant)
    i = jax.random.randint(k_i, (), 0, jnp.maximum(f["t_end"] - cfg.min_lead, 0) + 1)
    sys = jax.tree.map(lambda a: a[i], f["states"])
    a_prev = jnp.where(i > 0, f["actions"][jnp.maximum(i - 1, 0)], dyn.hover_action(params))
    return sys, a_prev, f["gate_pos"], f["gate_rot"], f["feasible"], i
