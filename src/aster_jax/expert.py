"""A closed-loop expert for the inverted gates, trained by gradient through the dynamics.

Not in the paper. PPO policies trained here learn upright flight but, from upright flight,
did not pass inverted gates (results/policy/TRAINING.md, sessions 1-9). The dynamics are
pure JAX and differentiable, so a policy can be improved directly on the manoeuvre by
back-propagation through time (an analytic policy gradient, as brax's ``apg`` agent):

* a *case* is one of ``transitions.sample_problem``'s problems (the system at an upright
  gate, moving, with an inverted gate after it; or, with ``hover_share``, hovering where an
  evaluation track starts, 1 m behind an inverted first gate), with the training sampler's
  next waypoint after the inverted gate, at randomised parameters (``dynamics.randomize``);
* the policy (the ASTER MLP, the env's own 37-value observation in the run's ``obs_frame``,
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
  ``w_time > 0`` adds ``w_time`` times the time since the start (s, at the end of the step)
  to each step's ``gate_cost`` inside the soft minimum: of two equally good passes the
  earlier is cheaper, so the expert learns to reach the gate sooner (0: off, as E3);
* Adam on the MLP weights (global-norm clipping), a fresh batch of cases per step.

``pass_rate`` applies the environment's own traversal test (``env.traversal``: plane
crossing, ``|dx| < L``, ``theta_err < eps_theta``) and requires both bodies to stay in the
workspace for ``after_steps`` after the pass. The trained expert is a saved policy (same
network and observation as the run it started from): ``ppo.expert_coef`` and
``TrainConfig.expert_policy`` clone it, inside the PPO program, on the student's own states
(``AsterEnv.expert_mask``).

Public API
----------
``ExpertConfig``                        settings (defaults: the run recorded in TRAINING.md)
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
from aster_jax import so3
from aster_jax import tracks as tr
from aster_jax import transitions
from aster_jax.dynamics import DynamicsParams


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    """Settings of ``train_expert`` (chosen here; none is in the paper)."""

    iterations: int = 2000  # Adam steps
    batch: int = 128  # cases per step
    horizon_steps: int = 140  # control steps flown per case in training (1.4 s)
    hover_share: float = 0.25  # share of cases starting as an evaluation track (hover, inverted first gate)
    learning_rate: float = 3e-4
    max_grad_norm: float = 1.0
    noise: float = 0.05  # std of the Gaussian added to the pre-tanh mean in training
    w_vz: float = 0.5  # (s/m)^2, weight of the downward speed in gate_cost
    w_floor: float = 100.0  # 1/m^2, quadrotor below 0.35 m, payload below 0.25 m
    w_above: float = 10.0  # 1/m^2, payload above the rotor plane
    w_smooth: float = 0.1  # squared action change
    w_exit: float = 0.0  # the floor and above penalties of the first step out of the workspace, counted again for each step left
    w_next: float = 0.0  # weight of the soft minimum of gate_cost toward the NEXT waypoint over the steps after the pass (0: off)
    w_time: float = 0.0  # 1/s, added to gate_cost times the time since the case's start: an earlier pass is cheaper (0: off)
    eval_cases: int = 512  # held-out cases of pass_rate (fixed key)
    eval_steps: int = 200  # control steps flown per case in pass_rate
    after_steps: int = 60  # steps both bodies must stay in the workspace after the pass
    eval_every: int = 200  # iterations between pass_rate reports and saves
    keep: str = "last"  # which policy policy/ holds: "last" (as the recorded E3) or "best" (highest held-out pass share)
    seed: int = 0

    def __post_init__(self):
        for name in ("iterations", "batch", "horizon_steps", "eval_cases", "eval_steps", "after_steps", "eval_every"):
            if int(getattr(self, name)) <= 0:
                raise ValueError(f"ExpertConfig.{name} must be positive, got {getattr(self, name)}")
        if not 0.0 <= self.hover_share <= 1.0:
            raise ValueError(f"ExpertConfig.hover_share must lie in [0, 1], got {self.hover_share}")
        if self.after_steps >= self.eval_steps:
            raise ValueError("ExpertConfig.after_steps must be shorter than eval_steps")
        if self.keep not in ("last", "best"):
            raise ValueError(f"ExpertConfig.keep must be 'last' or 'best', got {self.keep!r}")


@struct.dataclass
class Case:
    params: DynamicsParams  # this case's randomised vehicle
    problem: transitions.Problem  # start state, the inverted gate (gate_pos, gate_rot)
    next_pos: jax.Array  # (3,) the waypoint after the gate (the observation's dx_q2)
    next_rot: jax.Array  # (3, 3)
    hover: jax.Array  # () bool: an evaluation track's start (else: at an upright gate, moving)


_GATE = transitions.ProblemConfig()
_HOVER = transitions.ProblemConfig(start="hover")


def sample_case(key: jax.Array, nominal: DynamicsParams, sp: tr.SamplerParams, cfg: ExpertConfig) -> Case:
    k_pb, k_next, k_kind, k_par = jax.random.split(key, 4)
    params = dyn.randomize(k_par, nominal)
    gate, hover = transitions.sample_problem(k_pb, params, sp, _GATE), transitions.sample_problem(k_pb, params, sp, _HOVER)
    is_hover = jax.random.uniform(k_kind) < cfg.hover_share
    pb = jax.tree_util.tree_map(lambda g, h: jnp.where(is_hover, h, g), gate, hover)
    next_pos, next_rot = tr.sample_next_waypoint(k_next, pb.gate_pos, sp)
    return Case(params=params, problem=pb, next_pos=next_pos, next_rot=next_rot, hover=is_hover)


def gate_cost(x_q, v_q, R, gate_pos, gate_rot, w_vz: float) -> jax.Array:
    """``|x_q - x_wp|^2 / (0.2 m)^2 + (1 - cos theta_err) / (1 - cos 0.3) + relu(1 - v.x_T)^2
    + w_vz relu(-v_z)^2`` (theta_err the rotation angle of ``R_T^T R``, SPEC §2)."""
    d = x_q - gate_pos
    cos_th = (jnp.trace(gate_rot.T @ R) - 1.0) / 2.0
    return (jnp.sum(d * d) / 0.2**2 + (1.0 - cos_th) / (1.0 - math.cos(0.3))
            + jax.nn.relu(1.0 - v_q @ gate_rot[:, 0]) ** 2 + w_vz * jax.nn.relu(-v_q[2]) ** 2)


def _observe(env_cfg: E.EnvConfig, sys, params, wp_pos, wp_rot, a_prev) -> jax.Array:
    zero = jnp.zeros((), jnp.int32)
    s = E.AsterState(sys=sys, params=params, wp_pos=wp_pos, wp_rot=wp_rot, n_traversed=zero, prev_action=a_prev,
                     t=zero, t_limit=zero, t_wp=zero, rng=jnp.zeros((2,), jnp.uint32),
                     is_hdss=jnp.zeros((), bool), clock=zero)
    return E.observation(env_cfg, s)


def case_loss(nets, env_cfg: E.EnvConfig, theta, case: Case, key: jax.Array, noise: float, n_steps: int,
              cfg: ExpertConfig) -> tuple[jax.Array, jax.Array]:
    """Fly ``case`` for ``n_steps`` with the policy weights ``theta`` (flax params of
    ``nets.policy_module``). Returns ``(loss, passed)``: the module docstring's loss and
    whether the env's traversal test held and both bodies stayed in the workspace for
    ``after_steps`` after it. After the pass the observation moves on to the next waypoint."""
    pb = case.problem
    before = (jnp.stack([pb.gate_pos, case.next_pos]), jnp.stack([pb.gate_rot, case.next_rot]))
    after = (jnp.stack([case.next_pos, case.next_pos]), jnp.stack([case.next_rot, case.next_rot]))
    lo, hi = jnp.asarray(env_cfg.workspace_lo), jnp.asarray(env_cfg.workspace_hi)

    def step(carry, k):
        s, a_prev, passed = carry
        wp_pos = jnp.where(passed, after[0], before[0])
        wp_rot = jnp.where(passed, after[1], before[1])
        obs = _observe(env_cfg, s, case.params, wp_pos, wp_rot, a_prev)
        mean = nets.policy_module.apply(theta, obs)[: a_prev.shape[0]]
        a = jnp.tanh(mean + noise * jax.random.normal(k, mean.shape))
        s1 = dyn.step(case.params, s, a)
        R = so3.quat_to_rot(s1.quat)
        trav, _, _ = E.traversal(env_cfg, s.x_q, s1.x_q, R, pb.gate_pos, pb.gate_rot)
        trav = jax.lax.stop_gradient(trav & ~passed)
        cost = gate_cost(s1.x_q, s1.v_q, R, pb.gate_pos, pb.gate_rot, cfg.w_vz)
        cost_next = gate_cost(s1.x_q, s1.v_q, R, case.next_pos, case.next_rot, cfg.w_vz)
        floor = jax.nn.relu(0.35 - s1.x_q[2]) ** 2 + jax.nn.relu(0.25 - s1.x_l[2]) ** 2
        above = jax.nn.relu(R[:, 2] @ (s1.x_l - s1.x_q)) ** 2
        smooth = jnp.sum((a - a_prev) ** 2)
        out = (E.outside_workspace(s1.x_q, lo, hi) | E.outside_workspace(s1.x_l, lo, hi)
               | ~jnp.all(jnp.isfinite(s1.x_q)))
        return (s1, a, passed | trav), (cost, floor, above, smooth, trav, out, cost_next, passed)

    carry0 = (pb.state, dyn.hover_action(case.params), jnp.zeros((), bool))
    _, (cost, floor, above, smooth, trav, out, cost_next, post) = jax.lax.scan(step, carry0,
                                                                              jax.random.split(key, n_steps))
    alive = jax.lax.stop_gradient((jnp.cumsum(out) - out) == 0)  # up to and including the first exit
    cost = jnp.where(alive, jnp.nan_to_num(cost, nan=1e3, posinf=1e3), 1e3)
    if cfg.w_time:  # s since the start at the end of each step
        cost = cost + cfg.w_time * env_cfg.dt * jnp.arange(1, n_steps + 1, dtype=cost.dtype)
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


def _batch(nets, env_cfg, nominal, sp, cfg, theta, keys, noise, n_steps):
    def one(k):
        case = sample_case(k, nominal, sp, cfg)
        loss, passed = case_loss(nets, env_cfg, theta, case, jax.random.fold_in(k, 7), noise, n_steps, cfg)
        return jnp.minimum(loss, 1e4), passed, case.hover

    return jax.vmap(one)(keys)


def pass_rate(nets, env_cfg: E.EnvConfig, theta, keys: jax.Array, cfg: ExpertConfig) -> dict:
    """Deterministic flights of the cases drawn from ``keys``: the passed share of the gate
    cases and of the hover cases (``case_loss``'s test, ``eval_steps`` long)."""
    nominal = env_cfg.dynamics_params()
    sp = tr.SamplerParams.from_config(env_cfg)
    _, passed, hover = jax.device_get(_batch(nets, env_cfg, nominal, sp, cfg, theta, keys, 0.0, cfg.eval_steps))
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
    the policy only when its report beats every earlier one (``held_out_share``; the start,
    iteration 0, counts; ties keep the earlier), and ``expert.json`` names it as
    ``best_iteration``. Returns the report of the saved policy (the last one, or the best)."""
    from aster_jax import evaluate, train
    from aster_jax.networks import make_networks

    loaded, env_cfg, run_dir = evaluate.load_eval_policy(policy)
    nets = make_networks(loaded.network)
    nominal = env_cfg.dynamics_params()
    sp = tr.SamplerParams.from_config(env_cfg)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cfg_file = evaluate._find_run_config(Path(policy).absolute())
    if cfg_file is not None:
        shutil.copyfile(cfg_file, out / "config.json")
    opt = optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(cfg.learning_rate))

    def loss_fn(theta, keys):
        loss, passed, _ = _batch(nets, env_cfg, nominal, sp, cfg, theta, keys, cfg.noise, cfg.horizon_steps)
        return jnp.mean(loss), jnp.mean(passed)

    @jax.jit
    def update(theta, opt_state, keys):
        (loss, passed), g = jax.value_and_grad(loss_fn, has_aux=True)(theta, keys)
        g = jax.tree_util.tree_map(jnp.nan_to_num, g)
        updates, opt_state = opt.update(g, opt_state, theta)
        return optax.apply_updates(theta, updates), opt_state, loss, passed

    eval_keys = jax.random.split(jax.random.PRNGKey(12345), cfg.eval_cases)
    evaluate_jit = jax.jit(lambda th: _batch(nets, env_cfg, nominal, sp, cfg, th, eval_keys, 0.0, cfg.eval_steps))

    def report(theta, it, seconds):
        _, passed, hover = jax.device_get(evaluate_jit(theta))
        r = {"iteration": it, "seconds": round(seconds, 1), **_shares(passed, hover)}
        if progress:
            print(f"expert: iteration {it}/{cfg.iterations}  passed: gate cases {r['pass_gate']:.1%}, "
                  f"hover cases {r['pass_hover']:.1%}  ({seconds:.0f} s)", flush=True)
        return r

    saved = {"report": None}  # the report of the policy in out/policy

    interrupts = train._Interrupts()  # SIGTERM, SIGINT -> KeyboardInterrupt, held while saving, as in train

    def save(theta, reports):
        with interrupts.held():
            _save(theta, reports)

    def _save(theta, reports):
        r = reports[-1]
        if cfg.keep == "last" or (not r.get("interrupted") and (
                saved["report"] is None or held_out_share(r) > held_out_share(saved["report"]))):
            train.save_policy(out / "policy", loaded.network, loaded.params.replace(policy=theta))
            if not r.get("interrupted"):
                saved["report"] = r
        meta = {"start_policy": str(policy), "config": dataclasses.asdict(cfg), "reports": reports}
        if cfg.keep == "best":
            meta["best_iteration"] = saved["report"]["iteration"]
        (out / "expert.json").write_text(json.dumps(meta, indent=2))

    def held_out_share(r):  # passed share of all held-out cases, gate and hover together
        return (np.nan_to_num(r["pass_gate"]) * r["gate_cases"] + np.nan_to_num(r["pass_hover"]) * r["hover_cases"]) / cfg.eval_cases

    interrupts.install()
    theta = loaded.params.policy
    opt_state = opt.init(theta)
    key = jax.random.PRNGKey(cfg.seed)
    t0 = time.perf_counter()
    reports = [report(theta, 0, 0.0)]
    if cfg.keep == "best":
        save(theta, reports)  # the start is the best so far
    it = 0
    try:
        while it < cfg.iterations:
            theta, opt_state, loss, _ = update(theta, opt_state, jax.random.split(jax.random.fold_in(key, it), cfg.batch))
            it += 1
            if it % cfg.eval_every == 0 or it == cfg.iterations:
                reports.append(report(theta, it, time.perf_counter() - t0))
                save(theta, reports)
    except KeyboardInterrupt:
        with interrupts.held(raise_pending=False):  # a second signal must not cut this save
            save(theta, reports + [{"iteration": it, "interrupted": True}])
        raise
    finally:
        interrupts.restore()
    if not np.isfinite(float(loss)):
        raise FloatingPointError("expert training diverged (non-finite loss)")
    return saved["report"]


# ============================================================================ command line
def add_expert_arguments(p) -> None:
    p.add_argument("policy", help="the starting policy: a run directory, its policy/ folder or a checkpoint")
    p.add_argument("--out", required=True, help="folder of the expert (policy/, config.json, expert.json)")
    for f in dataclasses.fields(ExpertConfig):
        p.add_argument("--" + f.name.replace("_", "-"), type=type(f.default), default=f.default,
                       help=f"(default {f.default})")
    p.add_argument("--no-progress", action="store_true", help="no report lines")


def run_expert(args) -> int:
    import sys

    from aster_jax import evaluate, train

    try:
        cfg = ExpertConfig(**{f.name: getattr(args, f.name) for f in dataclasses.fields(ExpertConfig)})
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    train.enable_compilation_cache()
    try:
        last = train_expert(args.policy, args.out, cfg, progress=not args.no_progress)
    except evaluate.EvalError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"interrupted; the expert so far is in {args.out}", file=sys.stderr)
        return 130
    print(f"expert: {Path(args.out) / 'policy'} (iteration {last['iteration']})  passed: gate cases {last['pass_gate']:.1%}, "
          f"hover cases {last['pass_hover']:.1%}")
    return 0
