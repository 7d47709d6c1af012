"""Plug-in envs of the issue-35 screens: each changes one thing of ``env.AsterEnv`` for
training, leaving the package alone (evaluation flies the protocol's tracks with the
standard env, as for every run).
"""

import dataclasses
import math

import jax
import jax.numpy as jnp

from aster_jax import dynamics as dyn
from aster_jax import rollseed, so3
from aster_jax.config import EnvConfig, RollSeedConfig
from aster_jax.env import AsterEnv, observe, plane_crossed, track_start
from aster_jax.sampler import is_inverted, waypoint_rot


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
    starts lie on the policy's own states).

    ``through``: the gates after the start that close the attempt; 1 (as screened in
    retry90) the inverted gate, 2 the gate after it too, so that a crash after the
    inverted pass (the from-scratch policies' dive, ``protocol_passes.py``) is retried."""

    def __init__(self, config=None, track=None, p_retry: float = 0.5, max_uses: int = 4, through: int = 1):
        super().__init__(config, track)
        self.p_retry, self.max_uses, self.through = float(p_retry), int(max_uses), int(through)
        if self.through < 1:
            raise ValueError(f"through must be >= 1, got {through}")

    def reset(self, rng):
        state = super().reset(rng)
        info = dict(state.info)
        info.update(kept=state.pipeline_state, kept_open=jnp.zeros((), bool),
                    kept_uses=jnp.zeros((), jnp.int32), retried=jnp.zeros((), jnp.float32),
                    attempt_start=jnp.zeros((), bool))
        if self.through > 1:
            info.update(kept_since=jnp.zeros((), jnp.int32))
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
        # the attempt is open from its start until the inverted gate (through > 1: the gates after it) is passed
        if self.through == 1:
            open_ = jnp.where(start, True, state.info["kept_open"] & ~(passed & (s0.wp_rot[0][2, 2] < 0.0)))
        else:
            since = jnp.where(start, 0, state.info["kept_since"] + passed.astype(jnp.int32))
            open_ = jnp.where(start, True, state.info["kept_open"] & (since < self.through))
        fresh = out.pipeline_state
        draw = jax.random.uniform(jax.random.fold_in(fresh.rng, 0x7E7))
        retry = done & open_ & (uses < self.max_uses) & (draw < self.p_retry)
        restored = kept.replace(t=jnp.zeros_like(kept.t), t_wp=jnp.zeros_like(kept.t_wp), rng=fresh.rng,
                                t_limit=fresh.t_limit, is_hdss=jnp.zeros((), bool))
        ps = _tree_where(retry, restored, fresh)
        obs = jnp.where(retry, observe(self.cfg, restored), out.obs)
        info.update(kept=kept, kept_open=open_ & ~(done & ~retry), kept_uses=uses + retry.astype(jnp.int32),
                    retried=retry.astype(jnp.float32), attempt_start=start)
        if self.through > 1:  # a retry starts the attempt again from its start
            info.update(kept_since=jnp.where(retry | done, 0, since))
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
    ``r_bound / gamma^T`` instead (``env.reward.r_stall``, in the package since the ``aster``
    preset), so that waiting until the stall limit is worth what an immediate crash is."""

    def __init__(self, config=None, track=None, gamma: float = 0.995, **kw):
        cfg = config if config is not None else EnvConfig()
        cfg = dataclasses.replace(cfg, reward=dataclasses.replace(cfg.reward, r_stall=stall_price(cfg, gamma)))
        super().__init__(cfg, track, **kw)  # **kw: a base after it in a combined class


def stall_price(cfg, gamma: float = 0.995) -> float:
    """``r_bound / gamma^T``, T the stall limit in steps: a stall worth an immediate crash."""
    return float(cfg.reward.r_bound * gamma ** -int(round(cfg.episode.waypoint_timeout_s / cfg.dt)))


class RollSeedEnv(AsterEnv):
    """Hypothesis 2 by a directed generator: the package's roll seeds (``rollseed.py``,
    ``env.roll_seed``; they entered the package with the ``aster`` preset) with the settings of
    a screen, and the screens' variants of the flight before the roll. ``share``, ``speed``,
    ``vz``, ``n_pre``, ``n_post``, ``thrust``, ``pitch``, ``min_lead`` are ``RollSeedConfig``'s
    ``share``, ``speed``, ``climb``, ``pre_steps``, ``post_steps``, ``thrust``, ``pitch_rate``,
    ``min_lead``; the same draws as the package's for the level start.

    The "wide" variant: the flight before the roll as flight has it, not level and still:
    initial tilt up to ``tilt0_deg``, the cable up to ``cable0_deg`` from the vertical swinging
    at up to ``swing0`` rad/s, and during the ``n_pre`` steps a random constant rate command
    (normalised, up to ``pre_rate`` per axis) and thrust (hover +- ``pre_thrust``); zeros give
    the level start. ``pre_context`` / ``pre_action``: a subclass's flight before the roll."""

    N = rollseed.N_STEPS  # steps flown per candidate

    def __init__(self, config=None, track=None, share: float = 0.3, speed=(1.5, 4.0), vz=(-0.5, 2.0),
                 n_pre=(0, 40), n_post=(0, 12), thrust=(-0.2, 0.9), pitch=0.3, min_lead: int = 8,
                 tilt0_deg: float = 0.0, cable0_deg: float = 0.0, swing0: float = 0.0, pre_rate: float = 0.0,
                 pre_thrust: float = 0.0):
        cfg = config if config is not None else EnvConfig()
        cfg = dataclasses.replace(cfg, roll_seed=RollSeedConfig(
            share=share, speed=speed, climb=vz, pre_steps=n_pre, post_steps=n_post, thrust=thrust, pitch_rate=pitch,
            min_lead=min_lead))
        super().__init__(cfg, track)
        self.tilt0, self.cable0 = math.radians(tilt0_deg), math.radians(cable0_deg)
        self.swing0, self.pre_rate, self.pre_thrust = float(swing0), float(pre_rate), float(pre_thrust)

    def _wide_start(self, key, ks, params):
        u = lambda k, lo, hi: jax.random.uniform(k, (), minval=lo, maxval=hi)  # noqa: E731
        psi, x0, v0 = rollseed.start_draws(ks, self.cfg.roll_seed, self.cfg.sampler.region_xy)
        kw = jax.random.split(jax.random.fold_in(key, 0x3A1D), 6)
        tilt_axis = jax.random.uniform(kw[0], (), minval=-jnp.pi, maxval=jnp.pi)
        phi = u(kw[1], 0.0, self.tilt0) * jnp.array([jnp.cos(tilt_axis), jnp.sin(tilt_axis), 0.0])
        quat = so3.rot_to_quat(so3.rot_z(psi) @ so3.quat_to_rot(so3.quat_exp(phi)))
        c_ang, c_az = u(kw[2], 0.0, self.cable0), u(kw[3], -jnp.pi, jnp.pi)
        rho = jnp.array([jnp.sin(c_ang) * jnp.cos(c_az), jnp.sin(c_ang) * jnp.sin(c_az), -jnp.cos(c_ang)])
        w = jax.random.uniform(kw[4], (3,), minval=-self.swing0, maxval=self.swing0)
        return dyn.make_state(params, x0, x_l=x0 + params.l * rho, v_q=v0, v_l=v0 + params.l * jnp.cross(w, rho),
                              quat=quat)

    def _pre(self, key, params, sys, hover):
        if self.pre_rate > 0.0 or self.pre_thrust > 0.0:  # static
            k5 = jax.random.split(jax.random.fold_in(key, 0x3A1D), 6)[5]
            hover = hover + jnp.concatenate([
                jax.random.uniform(k5, (1,), minval=-self.pre_thrust, maxval=self.pre_thrust),
                jax.random.uniform(jax.random.fold_in(k5, 1), (3,), minval=-self.pre_rate, maxval=self.pre_rate)])
        return self.pre_action(params, sys, hover, self.pre_context(jax.random.fold_in(key, 0x7A11)))

    def _variant(self) -> dict:
        wide = self.tilt0 > 0.0 or self.cable0 > 0.0
        return dict(start=self._wide_start if wide else None, pre_action=self._pre, n_steps=self.N)

    def roll_flight(self, key, params):
        """One candidate (``rollseed.roll_flight``)."""
        return rollseed.roll_flight(key, params, self.cfg.roll_seed, self._lo, self._hi, self.cfg.sampler.region_xy,
                                    **self._variant())

    def roll_seed(self, key, params):
        return rollseed.roll_seed(key, params, self.cfg.roll_seed, self._lo, self._hi, self.cfg.sampler.region_xy,
                                  **self._variant())

    def pre_context(self, key):
        """Random parameters of the flight before the roll (none: it holds ``hover``)."""
        return None

    def pre_action(self, params, sys, hover, ctx):
        """The action of a step before the roll: the (possibly perturbed) hover command."""
        return hover


class LevelRollEnv(RollSeedEnv):
    """Roll seeds that pass their gate level (``after_gate.py``: the from-scratch policies dive
    through inverted gates, -2.4 m/s median at the low gates they then crash after, the shipped
    policy passes them at -0.04 m/s; ``RollSeedEnv``'s seeds, the preset's, pass theirs at
    -5.1 ... -3.0 m/s because a half-roll at constant thrust turns the thrust from up to down
    and so loses ~3 m/s). Here the thrust follows the tilt: ``first`` (normalised, drawn per
    candidate) until the body passes 90 deg, then ``second`` through the rest of the roll and
    the coast (0-4 steps, not 0-12), so the first half climbs what the second half falls; the
    flight before the roll climbs at 0-2 m/s. ``z0``: the start's height
    range (the package's 1.0-2.5 m; a level pass ends near the height it started at, so low
    gates need low starts)."""

    def __init__(self, config=None, track=None, first=(0.7, 1.0), second=(-0.7, 0.0), z0=(0.55, 2.0), **kw):
        kw.setdefault("vz", (0.0, 2.0))  # the climb before the roll
        kw.setdefault("n_post", (0, 4))  # a shorter coast (inverted, thrust down) before the gate
        super().__init__(config, track, **kw)
        self.first, self.second = tuple(first), tuple(second)
        self.z0 = None if z0 is None else tuple(z0)

    def _level_start(self, key, ks, params):
        del key
        psi, x0, v0 = rollseed.start_draws(ks, self.cfg.roll_seed, self.cfg.sampler.region_xy)
        x0 = x0.at[2].set(jax.random.uniform(jax.random.fold_in(ks[2], 7), (), minval=self.z0[0], maxval=self.z0[1]))
        return dyn.make_state(params, x0, v_q=v0, quat=so3.rot_to_quat(so3.rot_z(psi)))

    def _roll_action(self, key, params, sys, a, rolled):
        del params, rolled
        k1, k2 = jax.random.split(jax.random.fold_in(key, 0x1E7E1))
        hi = jax.random.uniform(k1, (), minval=self.first[0], maxval=self.first[1])
        lo = jax.random.uniform(k2, (), minval=self.second[0], maxval=self.second[1])
        upright = so3.quat_to_rot(sys.quat)[2, 2] > 0.0
        return a.at[0].set(jnp.where(upright, hi, lo))

    def _variant(self) -> dict:
        out = dict(super()._variant(), roll_action=self._roll_action)
        if self.z0 is not None:
            out["start"] = self._level_start
        return out


class PassSeedEnv(LevelRollEnv):
    """Practice after the pass (H10): the recovery after a low inverted gate is not learned
    from scratch (after_inverted.py: the upright gate after an inverted one below 1 m reached
    on 0-8 % of the protocol's tracks at 2e8-4.1e8, though 41-61 % of those passes can be
    survived by a simple controller, recoverable.py), and training meets the state after a
    pass only where the policy has passed an inverted gate itself. Here a ``pass_share`` of
    the roll-seed resets (LevelRollEnv's, 97 % of whose gates are survivable) starts AT the
    gate instead: the flight's state ``0..extra`` steps after it crossed the gate's plane,
    the gate counted as passed, the whole flight moved up or down so that the gate's height is
    uniform in the sampler's range (as the protocol's inverted gates are; the level rolls' own
    gates lie mostly above 1.25 m), the queue the two training waypoints after it (drawn as
    the env draws the waypoint after a traversal). The other roll seeds and the composite
    resets are as in LevelRollEnv."""

    def __init__(self, config=None, track=None, pass_share: float = 1.0 / 3.0, extra: int = 2, **kw):
        super().__init__(config, track, **kw)
        self.pass_share, self.extra = float(pass_share), int(extra)

    def _roll_and_pass(self, params, k_seed):
        """(the roll seed, the pass seed, feasible, whether the pass seed is drawn): the seeds as
        ``(sys, a_prev, wp_pos, wp_rot)``, both from one level-roll flight."""
        cfg = self.cfg.roll_seed
        _, k_roll, k_next = jax.random.split(jax.random.fold_in(k_seed, 0x5011), 3)
        k_f, k_i = jax.random.split(k_roll)  # rollseed.roll_seed's draws: the same seeds as LevelRollEnv's
        f = self.roll_flight(k_f, params)
        i = jax.random.randint(k_i, (), 0, jnp.maximum(f["t_end"] - cfg.min_lead, 0) + 1)
        seed_sys = jax.tree.map(lambda a: a[i], f["states"])
        seed_a = jnp.where(i > 0, f["actions"][jnp.maximum(i - 1, 0)], dyn.hover_action(params))
        p1, r1 = f["gate_pos"], f["gate_rot"]
        p2, r2 = self.sample_next_waypoint(k_next, p1)
        k_pass, k_j, k_p3, k_h = jax.random.split(jax.random.fold_in(k_seed, 0x9A55), 4)
        j = jnp.minimum(f["t_end"] + jax.random.randint(k_j, (), 0, self.extra + 1), self.N)
        pass_sys = jax.tree.map(lambda a: a[j], f["states"])
        pass_a = f["actions"][j - 1]
        # the passed gate moved (with the flight, a translation) to a height uniform in the
        # sampler's range, as the protocol's inverted gates are: the level rolls' own gates lie
        # mostly above 1.25 m, where the recovery is already learned
        z_lo, z_hi = self.cfg.sampler.height
        dz = jnp.array([0.0, 0.0, jax.random.uniform(k_h, (), minval=z_lo, maxval=z_hi) - p1[2]])
        pass_sys = pass_sys.replace(x_q=pass_sys.x_q + dz, x_l=pass_sys.x_l + dz)
        p2_pass, r2_pass = self.sample_next_waypoint(k_next, p1 + dz)
        p3, r3 = self.sample_next_waypoint(k_p3, p2_pass)
        after = jax.random.uniform(k_pass) < self.pass_share
        seed = (seed_sys, seed_a, jnp.stack([p1, p2]), jnp.stack([r1, r2]))
        passed = (pass_sys, pass_a, jnp.stack([p2_pass, p3]), jnp.stack([r2_pass, r3]))
        return seed, passed, f["feasible"], after

    def _training_start(self, params, k_seed, k_wp):
        base = self._composite_start(params, k_seed, k_wp)
        seed, passed, feasible, after = self._roll_and_pass(params, k_seed)
        k_use = jax.random.split(jax.random.fold_in(k_seed, 0x5011), 3)[0]
        use = (jax.random.uniform(k_use) < self.cfg.roll_seed.share) & feasible
        roll = jax.tree.map(lambda a, b: jnp.where(after, a, b), passed, seed) + (jnp.ones((), bool),)
        return jax.tree.map(lambda a, b: jnp.where(use, a, b), roll, base)


class RollSeedStallCostEnv(StallCostEnv, RollSeedEnv):
    """``RollSeedEnv`` with ``StallCostEnv``'s price of a stall (what an immediate crash costs)."""


class TurnRollSeedEnv(RollSeedEnv):
    """Roll seeds with the transition's geometry. A from-scratch policy turns over 0.26-0.5 s
    after the upright gate (median), with the inverted gate 72-115 deg off its velocity, and
    falls; the shipped policy first turns until the gate lies 18 deg off its velocity and rolls
    0.75 s after the upright gate (``attempt_tilt.py``). ``RollSeedEnv``'s gate always lies
    straight ahead of a level start. Here the flight before the roll is a banked turn: for
    ``n_pre`` steps a simple attitude controller (thrust vector to a horizontal acceleration
    ``turn_g`` g to the left or right of the velocity plus holding a climb rate ``vz_turn``, the
    body's x axis along the velocity, the turn rate as feed-forward) turns the flight, then the
    half-roll and the gate as in ``RollSeedEnv``; the seeds drawn early in the turn see the gate
    to the side or behind, as after an upright gate."""

    N = 170

    def __init__(self, config=None, track=None, share: float = 0.8, n_pre=(20, 100), turn_g=(0.8, 2.0),
                 vz_turn=(-0.5, 1.5), **kw):
        super().__init__(config, track, share=share, n_pre=n_pre, **kw)
        self.turn_g, self.vz_turn = tuple(turn_g), tuple(vz_turn)

    def pre_context(self, key):
        k1, k2, k3 = jax.random.split(key, 3)
        side = jnp.where(jax.random.bernoulli(k1), 1.0, -1.0)
        return dict(side=side, a_c=jax.random.uniform(k2, (), minval=self.turn_g[0], maxval=self.turn_g[1]),
                    vz=jax.random.uniform(k3, (), minval=self.vz_turn[0], maxval=self.vz_turn[1]))

    def pre_action(self, params, sys, hover, ctx):
        return turn_action(params, sys, ctx["side"], ctx["a_c"] * params.g, ctx["vz"])


class TurnRollSeedStallCostEnv(StallCostEnv, TurnRollSeedEnv):
    """``TurnRollSeedEnv`` with ``StallCostEnv``'s price of a stall (what an immediate crash costs)."""


def turn_action(params, sys, side, a_c, vz_des, k_z=2.0, k_att=8.0, k_yaw=4.0):
    """The action of a banked turn: horizontal acceleration ``a_c`` (m/s^2) to the left
    (``side`` +1) or right (-1) of the horizontal velocity, the climb rate held at ``vz_des``
    (gain ``k_z``, 1/s), the thrust axis steered to it (``k_att``, 1/s), the body's x axis to
    the velocity (``k_yaw``) with the turn rate as feed-forward; rates clipped to omega_max."""
    R = so3.quat_to_rot(sys.quat)
    vh = sys.v_q.at[2].set(0.0)
    speed = jnp.maximum(jnp.linalg.norm(vh), 0.3)
    h = vh / speed
    ez = jnp.array([0.0, 0.0, 1.0])
    n = side * jnp.cross(ez, h)
    a_des = a_c * n + ez * (k_z * (vz_des - sys.v_q[2]) + params.g)
    f_des = (params.m_q + params.m_l) * a_des
    z_des = f_des / jnp.linalg.norm(f_des)
    w_world = k_att * jnp.cross(R[:, 2], z_des) + ez * (side * a_c / speed)
    w = R.T @ w_world
    hb = R.T @ h
    w = w.at[2].add(k_yaw * jnp.arctan2(hb[1], hb[0]))
    thrust = jnp.clip(jnp.dot(f_des, R[:, 2]), 0.0, params.T_max)
    return dyn.command_to_action(params, thrust, jnp.clip(w, -params.omega_max, params.omega_max))


class StraightTransitionEnv(AsterEnv):
    """The transition's geometry: in the sampler, an inverted gate after an upright one lies
    U(-2, 2)^2 m from it (median 1.6 m) in any direction, so the median transition turns 97 deg
    from the upright gate's x_T, and 54 % of the inverted gates lie behind it (bearing > 90
    deg), all before a half-roll that itself takes 0.3 s. Here such an inverted training gate is
    placed ``dist`` m (horizontally) AHEAD of the upright gate, within ``cone_deg`` of its x_T
    (clipped to the sampler's region), its x_T the direction of travel with the sampler's
    heading noise, its height the sampler's; every other gate as sampled."""

    def __init__(self, config=None, track=None, dist=(2.0, 4.0), cone_deg: float = 30.0):
        super().__init__(config, track)
        self.dist, self.cone = tuple(dist), math.radians(cone_deg)

    def _straighten(self, key, prev_pos, prev_rot, pos, rot):
        k1, k2, k3 = jax.random.split(key, 3)
        ang = jnp.arctan2(prev_rot[1, 0], prev_rot[0, 0]) + jax.random.uniform(k1, (), minval=-self.cone, maxval=self.cone)
        d = jax.random.uniform(k2, (), minval=self.dist[0], maxval=self.dist[1])
        r = self.cfg.sampler.region_xy
        xy = jnp.clip(prev_pos[:2] + d * jnp.array([jnp.cos(ang), jnp.sin(ang)]), -r, r)
        new_pos = jnp.concatenate([xy, pos[2:]])
        dxy = xy - prev_pos[:2]
        noise = math.radians(self.cfg.sampler.heading_noise_deg)
        yaw = jnp.arctan2(dxy[1], dxy[0]) + jax.random.uniform(k3, (), minval=-noise, maxval=noise)
        use = is_inverted(rot) & ~is_inverted(prev_rot)
        return jnp.where(use, new_pos, pos), jnp.where(use, waypoint_rot(yaw, True), rot)

    def _resample_queue(self, operand):
        rng, n, wp_pos, wp_rot = operand
        q_pos, q_rot = super()._resample_queue(operand)
        key = jax.random.fold_in(jax.random.fold_in(rng, 0x57A1), n)
        p, r = self._straighten(key, q_pos[0], q_rot[0], q_pos[1], q_rot[1])
        return jnp.stack([q_pos[0], p]), jnp.stack([q_rot[0], r])

    def _training_start(self, params, k_seed, k_wp):
        sys, a_prev, wp_pos, wp_rot, use = super()._training_start(params, k_seed, k_wp)
        p, r = self._straighten(jax.random.fold_in(k_wp, 0x57A2), wp_pos[0], wp_rot[0], wp_pos[1], wp_rot[1])
        return sys, a_prev, jnp.stack([wp_pos[0], p]), jnp.stack([wp_rot[0], r]), use


class HoverStartEnv(AsterEnv):
    """The protocol's start as a training reset. 31 % of the protocol's random tracks (311 of
    the 1000 of seed 2) begin with an inverted gate flown from a hover 1 m behind it, facing it
    (``tracks.sampled_track``), and no from-scratch policy has passed one: the combination at
    2e8 ends 288 and 311 of its 1000 tracks there (``results/screening.md``). Training meets
    that situation only by chance: a hover reset (10 %) at a random position with its first
    waypoint up to 2.8 m away in any direction. Here a ``share`` of the composite resets is
    the protocol's start instead: a fresh first waypoint (inverted with probability
    ``p_inverted``, else the sampler's), the hover 1 m behind it along its x_T, facing it
    (``env.track_start``: the evaluation's own start). Roll seeds, where configured, are drawn
    on top as before."""

    def __init__(self, config=None, track=None, share: float = 0.2, p_inverted: float = 1.0, **kw):
        super().__init__(config, track, **kw)
        self.hover_share, self.p_inv = float(share), float(p_inverted)

    def _composite_start(self, params, k_seed, k_wp):
        base = super()._composite_start(params, k_seed, k_wp)
        k_use, k1, k_inv, k2 = jax.random.split(jax.random.fold_in(k_seed, 0x7A57), 4)
        p1, r1 = self.sample_first_waypoint(k1)
        inv = jax.random.uniform(k_inv) < self.p_inv
        r1 = jnp.where(inv & ~is_inverted(r1), r1 @ jnp.diag(jnp.array([1.0, -1.0, -1.0])), r1)
        p2, r2 = self.sample_next_waypoint(k2, p1)
        sys, a_prev = track_start(params, p1, r1, jnp.asarray(self._lo), jnp.asarray(self._hi))
        use = jax.random.uniform(k_use) < self.hover_share
        start = (sys, a_prev, jnp.stack([p1, p2]), jnp.stack([r1, r2]), jnp.zeros((), bool))
        return jax.tree.map(lambda a, b: jnp.where(use, a, b), start, base)


class PullUpRollEnv(LevelRollEnv):
    """Level roll seeds entered from above, as the protocol's low inverted gates are
    (``protocol_passes.py --approach``: the policies arrive 0.4-0.85 m above them, descending;
    the shipped policy then climbs into the gate, +1.4 to +2.2 m/s 0.2 s before it, and rolls in
    the last 0.2 s; ``roll_profile.py``: ``LevelRollEnv``'s rolls climb into their gate from
    0.6 m below it). The flight before the roll starts descending at ``vz`` and pulls up: for its
    ``n_pre`` steps the thrust command is the hover command plus ``boost`` (normalised, drawn per
    candidate), then ``LevelRollEnv``'s roll with the thrust nearly off in its second half
    (``second``; the shipped policy passes with 0.03-0.05 weights). ``roll_profile.py
    aster-height-pullup``: the flights start at the gate's height (-0.12 m) descending at
    1.0 m/s, climb at +1.7 m/s 0.2 s before the gate and pass it at -0.4 m/s (the shipped
    policy: -1.3 m/s 0.6 s before, +1.4 at 0.2 s, -0.2 at the gate). Screened as H12 (arm
    ``aster-height-pullup``): within H9's spread at 2e8, its policies still dive; closed."""

    def __init__(self, config=None, track=None, vz=(-1.5, -0.5), n_pre=(20, 40), boost=(0.1, 0.3), z0=(0.8, 2.8),
                 second=(-1.0, -0.8), **kw):
        super().__init__(config, track, vz=vz, n_pre=n_pre, z0=z0, second=second, **kw)
        self.boost = tuple(boost)

    def pre_action(self, params, sys, hover, ctx):
        return hover.at[0].set(jnp.minimum(hover[0] + ctx, 1.0))

    def pre_context(self, key):
        return jax.random.uniform(key, (), minval=self.boost[0], maxval=self.boost[1])
