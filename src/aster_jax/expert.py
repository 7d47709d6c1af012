"""A closed-loop expert for the inverted gates, trained by gradient through the dynamics.

Not in the paper. PPO policies trained here learn upright flight but, from upright flight,
did not pass inverted gates (experiments/HISTORY.md, sessions 1-9). The dynamics are
pure JAX and differentiable, so a policy can be improved directly on the manoeuvre by
back-propagation through time (an analytic policy gradient, as brax's ``apg`` agent):

* a *case* (``sample_case``) is the system at an upright gate, moving, with an inverted gate
  after it; or, with ``hover_share``, hovering where an evaluation track starts, 1 m behind
  an inverted first gate; with the training sampler's next waypoint after the inverted
  gate, at randomised parameters (``dynamics.randomize``);
* the policy (the ASTER MLP, the env's own observation of the run's ``env.obs``,
  deterministic action ``tanh(mean)`` plus small Gaussian noise) flies the case for
  ``horizon_steps`` control steps through ``dynamics.step``;
* ``case_loss``: the soft minimum over the steps of ``gate_cost`` (distance to the gate,
  rotation angle to ``R_T^W`` (yaw included, as the traversal test), speed along ``x_T``
  below 1 m/s and, weighted by ``w_vz``, downward speed: a pass near the top of the arc is
  one the vehicle can pull out of), plus penalties on the floor, on the payload above the
  rotor plane and on action changes; every term stops at the first step out of the
  workspace. Stopping there makes an early exit cheap (a dive to the ground ends the floor
  penalty); ``w_exit > 0`` charges the exit step's floor and above penalties once more for
  each step left in the horizon, times ``w_exit`` (0: off, as the recorded E3); ``w_next > 0``
  adds ``w_next`` times the soft minimum of ``gate_cost`` toward the waypoint after the gate
  over the steps after the pass (up to the first exit; nothing when the gate is not
  passed): flying on toward the next gate, not only surviving the pass (0: off, as E3);
* Adam on the MLP weights (global-norm clipping), a fresh batch of cases per step.

``pass_rate`` applies the environment's own traversal test (``env.traversal``: plane
crossing, ``|dx| < L``, ``theta_err < eps_theta``) and requires both bodies to stay in the
workspace for ``after_steps`` after the pass. The trained expert is a saved policy (same
network and observation as the run it started from): ``ppo.expert_coef`` and
``TrainConfig.expert_policy`` clone it, inside the PPO program, on the student's own states
(``AsterEnv.expert_mask``).

Public API
----------
``ExpertConfig``                        settings (defaults: the recorded E3, experiments/HISTORY.md)
``Case``, ``sample_case(key, nominal, sp, cfg)``   one case (jit/vmap-safe)
``gate_cost(x_q, v_q, R, gate_pos, gate_rot, w_vz)``   the per-step cost toward a gate
``case_loss(nets, env_cfg, theta, case, key, noise, n_steps, cfg)``  ``(loss, passed)``
``pass_rate(nets, env_cfg, theta, keys, cfg)``  passed shares of gate and hover cases
``train_expert(policy, out, cfg, progress)``  train from a saved policy, save to ``out``
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from aster_jax import dynamics as dyn
from aster_jax import env as E
from aster_jax import rundir, so3
from aster_jax import sampler as smp
from aster_jax.config import EnvConfig
from aster_jax.dynamics import DynamicsParams, SystemState
from aster_jax.expert_config import ExpertConfig  # noqa: F401 (light module: the CLI reads its fields)


@struct.dataclass
class Case:
    params: DynamicsParams  # this case's randomised vehicle
    state: SystemState  # the start: at an upright gate, moving, or hovering (an evaluation track's start)
    gate_pos: jax.Array  # (3,) the inverted gate
    gate_rot: jax.Array  # (3, 3) its R_T^W
    prev_pos: jax.Array  # (3,) the upright gate (the start position for a hover case)
    next_pos: jax.Array  # (3,) the waypoint after the gate (the observation's dx_q2)
    next_rot: jax.Array  # (3, 3)
    hover: jax.Array  # () bool: an evaluation track's start (else: at an upright gate, moving)


START_SPEED = (1.0, 4.0)  # m/s at the upright gate, along its x_T
START_TILT_DEG = 20.0  # random tilt of the body at the upright gate


def _gate_start(key, params: DynamicsParams, sp: smp.SamplerConfig):
    """An upright gate from the sampler, the inverted gate after it, and the system at the
    upright gate (speed ``START_SPEED`` along its x_T, tilted up to ``START_TILT_DEG``,
    payload hanging below, moving with it)."""
    k1, k2, k3, k4, k5 = jax.random.split(key, 5)
    p1, r1 = smp.sample_first_waypoint(k1, dataclasses.replace(sp, p_inverted=0.0))
    p2, r2 = smp.sample_next_waypoint(k2, p1, dataclasses.replace(sp, p_inverted=1.0))
    speed = jax.random.uniform(k3, minval=START_SPEED[0], maxval=START_SPEED[1])
    axis = jax.random.normal(k4, (3,))
    axis = axis / jnp.linalg.norm(axis)
    tilt = so3.quat_to_rot(so3.quat_exp(axis * jnp.deg2rad(START_TILT_DEG) * jax.random.uniform(k5)))
    R = tilt @ r1
    v = speed * r1[:, 0]
    state = dyn.make_state(params, p1, x_l=p1 - params.l * R[:, 2], v_q=v, v_l=v, quat=so3.rot_to_quat(R))
    return state, p2, r2, p1


def _hover_start(key, params: DynamicsParams, sp: smp.SamplerConfig, lo, hi):
    """An inverted first waypoint from the sampler and the system hovering where an
    evaluation track starts (``env.track_start``: 1 m behind it, facing it)."""
    p2, r2 = smp.sample_first_waypoint(jax.random.split(key, 5)[1], dataclasses.replace(sp, p_inverted=1.0))
    state, _ = E.track_start(params, p2, r2, lo, hi)
    return state, p2, r2, state.x_q


def sample_case(key: jax.Array, nominal: DynamicsParams, env_cfg: EnvConfig, cfg: ExpertConfig) -> Case:
    k_pb, k_next, k_kind, k_par = jax.random.split(key, 4)
    params = dyn.randomize(k_par, nominal)
    sp = env_cfg.sampler
    lo, hi = jnp.asarray(env_cfg.episode.workspace_lo), jnp.asarray(env_cfg.episode.workspace_hi)
    gate, hover = _gate_start(k_pb, params, sp), _hover_start(k_pb, params, sp, lo, hi)
    is_hover = jax.random.uniform(k_kind) < cfg.hover_share
    state, gate_pos, gate_rot, prev_pos = jax.tree_util.tree_map(lambda g, h: jnp.where(is_hover, h, g), gate, hover)
    next_pos, next_rot = smp.sample_next_waypoint(k_next, gate_pos, sp)
    return Case(params=params, state=state, gate_pos=gate_pos, gate_rot=gate_rot, prev_pos=prev_pos,
                next_pos=next_pos, next_rot=next_rot, hover=is_hover)


def gate_cost(x_q, v_q, R, gate_pos, gate_rot, w_vz: float) -> jax.Array:
    """``|x_q - x_wp|^2 / (0.2 m)^2 + (1 - cos theta_err) / (1 - cos 0.3) + relu(1 - v.x_T)^2
    + w_vz relu(-v_z)^2`` (theta_err the rotation angle of ``R_T^T R``, SPEC §2)."""
    d = x_q - gate_pos
    cos_th = (jnp.trace(gate_rot.T @ R) - 1.0) / 2.0
    return (jnp.sum(d * d) / 0.2**2 + (1.0 - cos_th) / (1.0 - math.cos(0.3))
            + jax.nn.relu(1.0 - v_q @ gate_rot[:, 0]) ** 2 + w_vz * jax.nn.relu(-v_q[2]) ** 2)


def case_loss(nets, env_cfg: EnvConfig, theta, case: Case, key: jax.Array, noise: float, n_steps: int,
              cfg: ExpertConfig) -> tuple[jax.Array, jax.Array]:
    """Fly ``case`` for ``n_steps`` with the policy weights ``theta`` (flax params of
    ``nets.policy_module``). Returns ``(loss, passed)``: the module docstring's loss and
    whether the env's traversal test held and both bodies stayed in the workspace for
    ``after_steps`` after it. After the pass the observation moves on to the next waypoint."""
    before = (jnp.stack([case.gate_pos, case.next_pos]), jnp.stack([case.gate_rot, case.next_rot]))
    after = (jnp.stack([case.next_pos, case.next_pos]), jnp.stack([case.next_rot, case.next_rot]))
    lo, hi = jnp.asarray(env_cfg.episode.workspace_lo), jnp.asarray(env_cfg.episode.workspace_hi)

    def step(carry, k):
        s, a_prev, passed = carry
        wp_pos = jnp.where(passed, after[0], before[0])
        wp_rot = jnp.where(passed, after[1], before[1])
        obs = E.observe_system(env_cfg, s, wp_pos, wp_rot, a_prev)
        mean = nets.policy_module.apply(theta, obs)[: a_prev.shape[0]]
        a = jnp.tanh(mean + noise * jax.random.normal(k, mean.shape))
        s1 = dyn.step(case.params, s, a)
        R = so3.quat_to_rot(s1.quat)
        trav, _, _ = E.traversal(env_cfg, s.x_q, s1.x_q, R, case.gate_pos, case.gate_rot)
        trav = jax.lax.stop_gradient(trav & ~passed)
        cost = gate_cost(s1.x_q, s1.v_q, R, case.gate_pos, case.gate_rot, cfg.w_vz)
        cost_next = gate_cost(s1.x_q, s1.v_q, R, case.next_pos, case.next_rot, cfg.w_vz)
        floor = jax.nn.relu(0.35 - s1.x_q[2]) ** 2 + jax.nn.relu(0.25 - s1.x_l[2]) ** 2
        above = jax.nn.relu(R[:, 2] @ (s1.x_l - s1.x_q)) ** 2
        smooth = jnp.sum((a - a_prev) ** 2)
        out = (E.outside_workspace(s1.x_q, lo, hi) | E.outside_workspace(s1.x_l, lo, hi)
               | ~jnp.all(jnp.isfinite(s1.x_q)))
        return (s1, a, passed | trav), (cost, floor, above, smooth, trav, out, cost_next, passed)

    carry0 = (case.state, dyn.hover_action(case.params), jnp.zeros((), bool))
    _, (cost, floor, above, smooth, trav, out, cost_next, post) = jax.lax.scan(step, carry0,
                                                                              jax.random.split(key, n_steps))
    alive = jax.lax.stop_gradient((jnp.cumsum(out) - out) == 0)  # up to and including the first exit
    cost = jnp.where(alive, jnp.nan_to_num(cost, nan=1e3, posinf=1e3), 1e3)
    loss = (-jax.nn.logsumexp(-cost) + jnp.sum(alive * (cfg.w_floor * floor + cfg.w_above * above
                                                         + cfg.w_smooth * smooth)))
    if cfg.w_exit:  # the first exit step's penalties, once more per step left
        exit_penalty = jnp.nan_to_num(cfg.w_floor * floor + cfg.w_above * above, nan=1e3, posinf=1e3)
        steps_left = (n_steps - 1 - jnp.arange(n_steps)).astype(exit_penalty.dtype)
        loss = loss + cfg.w_exit * jnp.sum(jnp.where(alive & out, steps_left * exit_penalty, 0.0))
    if cfg.w_next:  # steps strictly after the pass step, up to and including the first exit
        after = alive & post
        c = jnp.where(after, jnp.nan_to_num(cost_next, nan=1e3, posinf=1e3), 1e3)
        loss = loss + cfg.w_next * jnp.where(jnp.any(after), -jax.nn.logsumexp(-c), 0.0)
    t_pass = jnp.argmax(trav)
    early_out = jnp.any(out & (jnp.arange(n_steps) <= t_pass + cfg.after_steps))
    passed = jnp.any(trav) & ~early_out & (t_pass + cfg.after_steps < n_steps)
    return jnp.nan_to_num(loss, nan=1e4, posinf=1e4), passed


def _batch(nets, env_cfg, nominal, cfg, theta, keys, noise, n_steps):
    def one(k):
        case = sample_case(k, nominal, env_cfg, cfg)
        loss, passed = case_loss(nets, env_cfg, theta, case, jax.random.fold_in(k, 7), noise, n_steps, cfg)
        return jnp.minimum(loss, 1e4), passed, case.hover

    return jax.vmap(one)(keys)


def pass_rate(nets, env_cfg: EnvConfig, theta, keys: jax.Array, cfg: ExpertConfig) -> dict:
    """Deterministic flights of the cases drawn from ``keys``: the passed share of the gate
    cases and of the hover cases (``case_loss``'s test, ``eval_steps`` long)."""
    nominal = env_cfg.dynamics_params()
    _, passed, hover = jax.device_get(_batch(nets, env_cfg, nominal, cfg, theta, keys, 0.0, cfg.eval_steps))
    return _shares(passed, hover)


def _shares(passed: np.ndarray, hover: np.ndarray) -> dict:
    """Passed shares of the gate and the hover cases (NaN for a kind with no case), and their counts."""
    share = lambda m: float(passed[m].mean()) if m.any() else float("nan")  # noqa: E731
    return {"pass_gate": share(~hover), "pass_hover": share(hover), "gate_cases": int((~hover).sum()),
            "hover_cases": int(hover.sum())}


def train_expert(policy: str | Path, out: str | Path, cfg: ExpertConfig = ExpertConfig(), progress: bool = True) -> dict:
    """Train an expert from the saved policy ``policy`` (its run's env config: observation
    frame, sampler, vehicle) and save it to ``out`` (a policy folder plus the run's
    ``config.json``, so ``aster-jax eval out`` and ``expert_policy=out`` work), with
    ``expert.json`` (settings and the pass rates every ``eval_every`` iterations). Saved
    every ``eval_every`` iterations and on interruption (Ctrl-C or SIGTERM: ``expert.json``
    then ends with ``{"iteration": N, "interrupted": true}``). ``cfg.keep = "best"`` saves
    the policy only when its report beats every earlier one (``_ExpertRun.held_out_share``;
    the start, iteration 0, counts; ties keep the earlier), and ``expert.json`` names it as
    ``best_iteration``. Returns the report of the saved policy (the last one, or the best)."""
    return _ExpertRun(policy, Path(out), cfg, progress).go()


class _ExpertRun:
    """One call of ``train_expert``: the compiled update and evaluation, the reports, saves."""

    def __init__(self, policy, out: Path, cfg: ExpertConfig, progress: bool):
        from aster_jax.networks import make_networks
        from aster_jax.train import _Interrupts

        saved = rundir.open_policy(policy)
        self.policy, self.out, self.cfg, self.progress = str(policy), out, cfg, progress
        self.loaded, env_cfg = saved.policy, saved.env_config
        nets, nominal = make_networks(self.loaded.network), env_cfg.dynamics_params()
        out.mkdir(parents=True, exist_ok=True)
        if (saved.run_dir / "config.json").is_file():
            shutil.copyfile(saved.run_dir / "config.json", out / "config.json")
        self.opt = optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(cfg.learning_rate))

        def loss_fn(theta, keys):
            loss, passed, _ = _batch(nets, env_cfg, nominal, cfg, theta, keys, cfg.noise, cfg.horizon_steps)
            return jnp.mean(loss), jnp.mean(passed)

        def update(theta, opt_state, keys):
            (loss, passed), g = jax.value_and_grad(loss_fn, has_aux=True)(theta, keys)
            g = jax.tree_util.tree_map(jnp.nan_to_num, g)
            updates, opt_state = self.opt.update(g, opt_state, theta)
            return optax.apply_updates(theta, updates), opt_state, loss, passed

        eval_keys = jax.random.split(jax.random.PRNGKey(12345), cfg.eval_cases)
        self.update = jax.jit(update)
        self.evaluate = jax.jit(lambda th: _batch(nets, env_cfg, nominal, cfg, th, eval_keys, 0.0, cfg.eval_steps))
        self.saved_report = None  # the report of the policy in out/policy
        self.interrupts = _Interrupts()  # SIGTERM, SIGINT -> KeyboardInterrupt, held while saving, as in train

    def report(self, theta, it: int, seconds: float) -> dict:
        _, passed, hover = jax.device_get(self.evaluate(theta))
        r = {"iteration": it, "seconds": round(seconds, 1), **_shares(passed, hover)}
        if self.progress:
            print(f"expert: iteration {it}/{self.cfg.iterations}  passed: gate cases {r['pass_gate']:.1%}, "
                  f"hover cases {r['pass_hover']:.1%}  ({seconds:.0f} s)", flush=True)
        return r

    def held_out_share(self, r: dict) -> float:
        """The passed share of all held-out cases, gate and hover together."""
        return (np.nan_to_num(r["pass_gate"]) * r["gate_cases"]
                + np.nan_to_num(r["pass_hover"]) * r["hover_cases"]) / self.cfg.eval_cases

    def save(self, theta, reports: list, raise_pending: bool = True) -> None:
        with self.interrupts.held(raise_pending=raise_pending):
            r, best = reports[-1], self.saved_report
            if self.cfg.keep == "last" or (not r.get("interrupted") and (
                    best is None or self.held_out_share(r) > self.held_out_share(best))):
                rundir.save_policy(self.out / "policy", self.loaded.network, self.loaded.params.replace(policy=theta))
                if not r.get("interrupted"):
                    self.saved_report = r
            meta = {"start_policy": self.policy, "config": dataclasses.asdict(self.cfg), "reports": reports}
            if self.cfg.keep == "best":
                meta["best_iteration"] = self.saved_report["iteration"]
            (self.out / "expert.json").write_text(json.dumps(meta, indent=2))

    def go(self) -> dict:
        cfg = self.cfg
        self.interrupts.install()
        theta = self.loaded.params.policy
        opt_state = self.opt.init(theta)
        key = jax.random.PRNGKey(cfg.seed)
        t0 = time.perf_counter()
        reports = [self.report(theta, 0, 0.0)]
        if cfg.keep == "best":
            self.save(theta, reports)  # the start is the best so far
        it, loss = 0, 0.0
        try:
            while it < cfg.iterations:
                keys = jax.random.split(jax.random.fold_in(key, it), cfg.batch)
                theta, opt_state, loss, _ = self.update(theta, opt_state, keys)
                it += 1
                if it % cfg.eval_every == 0 or it == cfg.iterations:
                    reports.append(self.report(theta, it, time.perf_counter() - t0))
                    self.save(theta, reports)
        except KeyboardInterrupt:  # a second signal must not cut this save
            self.save(theta, reports + [{"iteration": it, "interrupted": True}], raise_pending=False)
            raise
        finally:
            self.interrupts.restore()
        if not np.isfinite(float(loss)):
            raise FloatingPointError("expert training diverged (non-finite loss)")
        return self.saved_report
