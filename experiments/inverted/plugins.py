"""Plug-in envs of the issue-35 screens: each changes one thing of ``env.AsterEnv`` for
training, leaving the package alone (evaluation flies the protocol's tracks with the
standard env, as for every run).
"""

import jax
import jax.numpy as jnp

from aster_jax import so3
import math

from aster_jax.env import AsterEnv, observe, plane_crossed
from aster_jax.sampler import is_inverted


class LoopTopEnv(AsterEnv):
    """Hypothesis 1: the sampler's inverted gates face the direction of travel (x_T from the
    previous gate, +-45 deg), so from nose-forward flight only a half-roll matches the gate's
    frame, and the roll leaves the payload hanging on the rotor side with the thrust pointing
    at the floor. At the top of a loop the centripetal acceleration keeps the cable taut with
    the payload outward. Here a ``share`` of the inverted training gates is turned by 180 deg
    about z_W (x_T reversed: the gate is passed moving back toward the previous one, as at a
    loop's top)."""

    def __init__(self, config=None, track=None, share: float = 0.5):
        super().__init__(config, track)
        self.share = float(share)

    def _turn(self, key, rot):
        flip = is_inverted(rot) & (jax.random.uniform(jax.random.fold_in(key, 0x100B)) < self.share)
        return jnp.where(flip, so3.rot_z(jnp.float32(jnp.pi)) @ rot, rot)

    def sample_first_waypoint(self, key):
        p, r = super().sample_first_waypoint(key)
        return p, self._turn(key, r)

    def sample_next_waypoint(self, key, prev_pos):
        p, r = super().sample_next_waypoint(key, prev_pos)
        return p, self._turn(key, r)


class ThrustAxisLoopTopEnv(LoopTopEnv):
    """Hypothesis 1 in full: loop-top frames for a ``share`` of the inverted training gates
    (``LoopTopEnv``) AND the attitude test and the reward's attitude term on the thrust axis
    alone: ``theta_err`` = the angle between z_B and z_T (yaw free), so that a pitch flip
    counts as well as a half-roll. Evaluation keeps the protocol's full-rotation test."""

    def traversal_test(self, x_prev, x_new, rot_B_new, wp_pos, wp_rot):
        dist = jnp.sqrt(jnp.sum((x_new - wp_pos) ** 2))
        theta = jnp.arccos(jnp.clip(jnp.dot(rot_B_new[:, 2], wp_rot[:, 2]), -1.0, 1.0))
        ok = plane_crossed(x_prev, x_new, wp_pos, wp_rot) & (dist < self.cfg.traversal.L) \
            & (theta < math.radians(self.cfg.traversal.eps_theta))
        return ok, dist, theta


def _tree_where(c, a, b):
    return jax.tree.map(lambda x, y: jnp.where(c, x, y), a, b)


class RetryEnv(AsterEnv):
    """Hypotheses 3 and 6 together: seed the upright-to-inverted transition from the
    policy's OWN states. When an environment passes an upright gate whose successor is
    inverted (the start of a transition, as flight reaches it), its state is kept; when
    that episode then ends without passing the inverted gate, the next episode restarts
    from the kept state with probability ``p_retry`` (each kept state at most
    ``max_uses`` times; time, stall clock and key chain are fresh). The practice on the
    failing part of the task rises from the ~0.2 transitions per episode that flight
    reaches by itself, and the starts move with the policy (a reverse curriculum whose
    starts lie on the policy's own states)."""

    def __init__(self, config=None, track=None, p_retry: float = 0.5, max_uses: int = 4):
        super().__init__(config, track)
        self.p_retry, self.max_uses = float(p_retry), int(max_uses)

    def reset(self, rng):
        state = super().reset(rng)
        info = dict(state.info)
        info.update(kept=state.pipeline_state, kept_open=jnp.zeros((), bool),
                    kept_uses=jnp.zeros((), jnp.int32), retried=jnp.zeros((), jnp.float32),
                    attempt_start=jnp.zeros((), bool))
        return state.replace(info=info)

    def step(self, state, action):
        s0 = state.pipeline_state
        out = super().step(state, action)
        info = dict(out.info)
        passed = out.metrics["traversals"] > 0
        done = out.done > 0
        start = passed & (s0.wp_rot[0][2, 2] > 0.0) & (s0.wp_rot[1][2, 2] < 0.0) & ~done
        kept = _tree_where(start, out.pipeline_state, state.info["kept"])
        uses = jnp.where(start, 0, state.info["kept_uses"])
        # the attempt is open from its start until the inverted gate is passed
        open_ = jnp.where(start, True, state.info["kept_open"] & ~(passed & (s0.wp_rot[0][2, 2] < 0.0)))
        fresh = out.pipeline_state
        draw = jax.random.uniform(jax.random.fold_in(fresh.rng, 0x7E7))
        retry = done & open_ & (uses < self.max_uses) & (draw < self.p_retry)
        restored = kept.replace(t=jnp.zeros_like(kept.t), t_wp=jnp.zeros_like(kept.t_wp), rng=fresh.rng,
                                t_limit=fresh.t_limit, is_hdss=jnp.zeros((), bool))
        ps = _tree_where(retry, restored, fresh)
        obs = jnp.where(retry, observe(self.cfg, restored), out.obs)
        info.update(kept=kept, kept_open=open_ & ~(done & ~retry), kept_uses=uses + retry.astype(jnp.int32),
                    retried=retry.astype(jnp.float32), attempt_start=start)
        return out.replace(pipeline_state=ps, obs=obs, info=info)


class HighInvertedEnv(AsterEnv):
    """Hypothesis 5's sampler part: the protocol's inverted gates may lie 0.5 m above the
    floor and up to 2.5 m below the gate before them, where the pull-up into an inverted pass
    (a climb, then the flip near the apex) has no room. Here the training sampler's inverted
    gates lie at least ``lo`` high and at most ``max_drop`` below the previous waypoint
    (heights redrawn uniformly in that range; upright gates and evaluation unchanged)."""

    def __init__(self, config=None, track=None, lo: float = 1.5, max_drop: float = 0.5):
        super().__init__(config, track)
        self.lo, self.max_drop = float(lo), float(max_drop)

    def _lift(self, key, p, r, floor):
        hi = self.cfg.sampler.height[1]
        lo = jnp.minimum(jnp.maximum(self.lo, floor), hi)
        z = jax.random.uniform(jax.random.fold_in(key, 0x41), (), minval=lo, maxval=hi)
        return jnp.where(is_inverted(r), p.at[2].set(z), p), r

    def sample_first_waypoint(self, key):
        p, r = super().sample_first_waypoint(key)
        return self._lift(key, p, r, self.lo)

    def sample_next_waypoint(self, key, prev_pos):
        p, r = super().sample_next_waypoint(key, prev_pos)
        return self._lift(key, p, r, prev_pos[2] - self.max_drop)


class StallCostEnv(AsterEnv):
    """Hypothesis 5, the discount: a stall (``episode.waypoint_timeout_s``) costs ``-r_bound``
    like a crash, but ``T`` steps later, so its present value is ``gamma^T`` of a crash's
    (0.37 at gamma 0.995 and 2 s), and a policy that cannot yet pass learns to wait in front
    of the gate (``results/screening.md``, "What an attempt is worth"). Here a stall costs
    ``r_bound / gamma^T`` instead, so that waiting until the stall limit is worth what an
    immediate crash is; everything else unchanged."""

    def __init__(self, config=None, track=None, gamma: float = 0.995):
        super().__init__(config, track)
        steps = int(round(self.cfg.episode.waypoint_timeout_s / self.dt))
        self.extra = float(self.cfg.reward.r_bound * (gamma ** -steps - 1.0))

    def step(self, state, action):
        out = super().step(state, action)
        return out.replace(reward=out.reward - self.extra * out.metrics["stalled"])
