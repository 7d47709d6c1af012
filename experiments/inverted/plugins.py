"""Plug-in envs of the issue-35 screens: each changes one thing of ``env.AsterEnv`` for
training, leaving the package alone (evaluation flies the protocol's tracks with the
standard env, as for every run).
"""

import jax
import jax.numpy as jnp

from aster_jax import so3
import math

from aster_jax.env import AsterEnv, plane_crossed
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
