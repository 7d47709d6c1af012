"""Trajectory-optimised transition seeds: from an upright gate into an inverted one.

Not in the paper. HDSS back-propagates only K dt = 0.6 s from a gate; for an inverted gate
its seeds start already inverted (~150 deg from upright) on a fast ballistic arc, so a policy
never practises the rotation from upright flight into an inverted gate that every track
demands (results/policy/TRAINING.md). This module finds such rotations by optimisation and
stores them as a bank of reset states.

A *problem* is an upright gate, the inverted gate after it (the training sampler, SPEC §7)
and the system at the upright gate (moving 1-4 m/s along its ``x_T``, payload hanging
below). ``solve`` optimises the open-loop actions of the next ``N`` control steps by
gradient descent through ``dynamics.step`` (single shooting, Adam on pre-tanh actions) on a
smooth cost: near the step ``t_gate`` the quadrotor should be at the inverted gate, with its
thrust axis along ``z_T`` and moving along ``+x_T``; until 0.5 s after it, both bodies keep
above the floor and the payload below the rotor plane. ``check`` then replays the actions in
the real dynamics and applies the environment's own traversal test (SPEC §2: plane crossing,
``|dx| < L``, ``theta_err < eps_theta``) and requires the system to stay in the workspace for
0.5 s after the gate. Only problems that pass are banked.

``TransitionBank`` holds, for each banked transition, the states before every step up to the
traversal, the actions, the step of the traversal and the gate. ``env.AsterEnv`` with
``EnvConfig.transition_bank`` (a ``.npz`` written by ``save_bank``) and ``p_transition > 0``
starts that share of training episodes from a state drawn uniformly along a banked
transition before its traversal, with the inverted gate as the current waypoint: a reverse
curriculum over the whole manoeuvre, from the upright gate to the inverted one. Banked states
are at the nominal vehicle (no domain randomisation on those episodes).

Measured (2-core CPU, results/transitions/bank.json, results/policy/TRAINING.md): 151 of 384
random problems solved (39 %) in 453 s (1.2 s per problem, three target steps each); the
solved transitions pass the gate 0.46 / 0.61 / 0.76 s (p10 / p50 / p90) after the upright
one, turning forward over the top into it (thrust axis along +x_T when horizontal in 149
of 151). From the states of a trained policy's own failed
inverted-after-upright gates, 43 of 117 were solved (37 %; 21 % at gates below 1 m, 62 %
at 2.5-3 m). The optimiser is local: these are lower bounds on what is feasible.

Public API
----------
``ProblemConfig``                      sampling and optimiser settings
``sample_problem(key, params, sp, cfg)``  one problem (jit/vmap-safe)
``solve(params, problem, cfg)``        optimised pre-tanh actions (N, 4) and the final cost
``check(params, problem, actions, cfg)``  replay: ``(passed, t_pass, states)``
``build_bank(key, n_batches, ...)``    batches of problems -> ``TransitionBank`` + statistics
                                       (``checkpoint=``: saved per batch, resumable)
``save_bank(path, bank)``, ``load_bank(path)``
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import os
import time
from pathlib import Path
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from aster_jax import dynamics as dyn
from aster_jax import so3
from aster_jax import tracks as tr
from aster_jax.dynamics import DynamicsParams, SystemState


@dataclasses.dataclass(frozen=True)
class ProblemConfig:
    """Settings of the transition problems and of the optimiser (chosen here)."""

    n_steps: int = 150  # control steps optimised (1.5 s)
    t_gate: tuple = (45, 60, 75)  # target traversal steps tried for each problem (build_bank)
    speed: tuple = (1.0, 4.0)  # m/s at the upright gate, along its x_T
    tilt_max_deg: float = 20.0  # random tilt of the body at the upright gate
    iterations: int = 600  # Adam steps
    learning_rate: float = 0.05
    after_s: float = 0.5  # s the system must stay in the workspace after the gate
    L: float = 0.75  # m, traversal proximity (EnvConfig.L)
    eps_theta: float = 25.0  # deg, traversal attitude tolerance (EnvConfig.eps_theta)
    workspace_lo: tuple = (-8.0, -8.0, 0.1)
    workspace_hi: tuple = (8.0, 8.0, 8.0)
    start: str = "gate"  # "gate": at an upright gate, moving; "hover": an evaluation track's start
    multi_start: bool = False  # build_bank: also try the two body-rate pushes of ``initial_actions``

    def __post_init__(self):
        if self.start not in ("gate", "hover"):
            raise ValueError(f"ProblemConfig.start must be 'gate' or 'hover', got {self.start!r}")


@struct.dataclass
class Problem:
    state: SystemState  # the system at the upright gate
    gate_pos: jax.Array  # (3,) the inverted gate
    gate_rot: jax.Array  # (3, 3) its R_T^W
    prev_pos: jax.Array  # (3,) the upright gate
    t_gate: jax.Array  # () float32, target traversal step


@struct.dataclass
class TransitionBank:
    states: SystemState  # leaves (n, M, ...): the state before step k, k < M
    actions: jax.Array  # (n, M, 4) actions in [-1, 1]
    t_pass: jax.Array  # (n,) int32: step t_pass (from states[t_pass]) traverses the gate
    gate_pos: jax.Array  # (n, 3)
    gate_rot: jax.Array  # (n, 3, 3)

    @property
    def size(self) -> int:
        return int(self.t_pass.shape[0])


def sample_problem(key: jax.Array, params: DynamicsParams, sp: tr.SamplerParams, cfg: ProblemConfig) -> Problem:
    """``cfg.start == "gate"``: an upright gate from the training sampler, the inverted gate
    after it, and the system at the upright gate (speed ``cfg.speed`` along its x_T, tilted up
    to ``tilt_max_deg``, payload hanging below, moving with it). ``"hover"``: an inverted
    first waypoint from the training sampler and the system hovering where an evaluation
    track starts (``env.track_start``: 1 m behind it along its horizontal x_T, facing it)."""
    k1, k2, k3, k4, k5 = jax.random.split(key, 5)
    if cfg.start == "hover":  # static
        from aster_jax.env import track_start  # env imports this module

        p2, r2 = tr.sample_first_waypoint(k2, sp.replace(p_inverted=1.0))
        state, _ = track_start(params, p2, r2, jnp.asarray(cfg.workspace_lo), jnp.asarray(cfg.workspace_hi))
        t_gate = jnp.asarray(cfg.t_gate, jnp.float32)[jax.random.randint(k5, (), 0, len(cfg.t_gate))]
        return Problem(state=state, gate_pos=p2, gate_rot=r2, prev_pos=state.x_q, t_gate=t_gate)
    p1, r1 = tr.sample_first_waypoint(k1, sp.replace(p_inverted=0.0))
    p2, r2 = tr.sample_next_waypoint(k2, p1, sp.replace(p_inverted=1.0))
    speed = jax.random.uniform(k3, minval=cfg.speed[0], maxval=cfg.speed[1])
    axis = jax.random.normal(k4, (3,))
    axis = axis / jnp.linalg.norm(axis)
    tilt = so3.quat_to_rot(so3.quat_exp(axis * jnp.deg2rad(cfg.tilt_max_deg) * jax.random.uniform(k5)))
    R = tilt @ r1
    v = speed * r1[:, 0]
    x_l = p1 - params.l * R[:, 2]
    state = dyn.make_state(params, p1, x_l=x_l, v_q=v, v_l=v, quat=so3.rot_to_quat(R))
    t_gate = jnp.asarray(cfg.t_gate, jnp.float32)[jax.random.randint(jax.random.fold_in(k5, 1), (), 0, len(cfg.t_gate))]
    return Problem(state=state, gate_pos=p2, gate_rot=r2, prev_pos=p1, t_gate=t_gate)


def _rollout(params, state, u):
    def body(s, a):
        s1 = dyn.step(params, s, jnp.tanh(a))
        return s1, s1

    return jax.lax.scan(body, state, u)[1]


def _cost(u, params, pb: Problem, cfg: ProblemConfig):
    traj = _rollout(params, pb.state, u)
    idx = jnp.arange(cfg.n_steps, dtype=jnp.float32)
    w = jax.nn.softmax(-(((idx + 1.0) - pb.t_gate) / 2.0) ** 2)  # around the target step
    R = jax.vmap(so3.quat_to_rot)(traj.quat)
    d = traj.x_q - pb.gate_pos
    pos = jnp.sum(w * jnp.sum(d * d, -1)) / 0.2**2
    cos_err = jnp.einsum("ti,i->t", R[:, :, 2], pb.gate_rot[:, 2])  # thrust axis . z_T
    att = jnp.sum(w * (1.0 - cos_err)) / (1.0 - math.cos(0.3))
    vel = jnp.sum(w * jax.nn.relu(1.0 - traj.v_q @ pb.gate_rot[:, 0]) ** 2)
    alive = (idx + 1.0) <= pb.t_gate + cfg.after_s / params.dt
    floor = jnp.sum(alive * (jax.nn.relu(0.35 - traj.x_q[:, 2]) ** 2 + jax.nn.relu(0.25 - traj.x_l[:, 2]) ** 2))
    z_lB = jnp.einsum("ti,ti->t", R[:, :, 2], traj.x_l - traj.x_q)
    above = jnp.sum(alive * jax.nn.relu(z_lB) ** 2)
    return pos + att + vel + 100.0 * floor + 10.0 * above


_HOVER_U = math.atanh(2.0 / 3.5 - 1.0)  # pre-tanh collective of the hover thrust, nominal vehicle


def initial_actions(pb: Problem, n_steps: int, push_steps: int = 25, rate: float = 0.5) -> jax.Array:
    """``(3, n_steps, 4)`` pre-tanh starts for ``solve``: hover; and a push of the thrust
    axis toward / away from the inverted gate's horizontal direction for ``push_steps`` at
    ``rate`` of omega_max (the multi-start of benchmarks/sampler_feasibility.py)."""
    hover = jnp.zeros((n_steps, 4)).at[:, 0].set(_HOVER_U)
    R = so3.quat_to_rot(pb.state.quat)
    d = pb.gate_pos - pb.state.x_q
    d = d.at[2].set(0.0)
    d = d / jnp.maximum(jnp.linalg.norm(d), 1e-6)
    axis_w = jnp.cross(R[:, 2], d)  # rotating z_B about this tips it toward d
    axis_b = R.T @ axis_w
    axis_b = axis_b / jnp.maximum(jnp.linalg.norm(axis_b), 1e-6)
    push = jnp.arctanh(jnp.clip(rate * axis_b, -0.99, 0.99))
    steps = (jnp.arange(n_steps) < push_steps)[:, None]
    toward = hover.at[:, 1:].set(jnp.where(steps, push, 0.0))
    away = hover.at[:, 1:].set(jnp.where(steps, -push, 0.0))
    return jnp.stack([hover, toward, away])


def solve(params: DynamicsParams, pb: Problem, cfg: ProblemConfig = ProblemConfig(), u0=None):
    """Optimised pre-tanh actions ``(n_steps, 4)`` from ``u0`` (default: hover thrust, zero
    rates) and the final cost. Pure; vmap it over problems."""
    if u0 is None:
        u0 = jnp.zeros((cfg.n_steps, 4), jnp.float32).at[:, 0].set(_HOVER_U)
    opt = optax.adam(cfg.learning_rate)

    def it(c, _):
        u, st = c
        loss, g = jax.value_and_grad(_cost)(u, params, pb, cfg)
        up, st = opt.update(jnp.nan_to_num(g), st, u)
        return (u + up, st), loss

    (u, _), losses = jax.lax.scan(it, (u0, opt.init(u0)), None, length=cfg.iterations)
    return u, losses[-1]


def check(params: DynamicsParams, pb: Problem, u: jax.Array, cfg: ProblemConfig = ProblemConfig()):
    """Replay the actions ``tanh(u)``: ``(passed, t_pass, states)`` where ``passed`` means the
    env's traversal test held at step ``t_pass`` (the first) and both bodies stayed in the
    workspace until ``after_s`` after it; ``states`` (leaves (n_steps, ...)) are the states
    before each step."""
    from aster_jax.env import EnvConfig, outside_workspace, traversal  # env imports this module

    env_cfg = EnvConfig(L=cfg.L, eps_theta=cfg.eps_theta, workspace_lo=cfg.workspace_lo,
                        workspace_hi=cfg.workspace_hi)
    lo, hi = jnp.asarray(cfg.workspace_lo), jnp.asarray(cfg.workspace_hi)

    def body(s, a):
        s1 = dyn.step(params, s, jnp.tanh(a))
        trav, _, _ = traversal(env_cfg, s.x_q, s1.x_q, so3.quat_to_rot(s1.quat), pb.gate_pos, pb.gate_rot)
        out = outside_workspace(s1.x_q, lo, hi) | outside_workspace(s1.x_l, lo, hi) | ~jnp.all(jnp.isfinite(s1.x_q))
        return s1, (s, trav, out)

    _, (states, trav, out) = jax.lax.scan(body, pb.state, u)
    t_pass = jnp.argmax(trav)
    steps = jnp.arange(cfg.n_steps)
    early_out = jnp.any(out & (steps <= t_pass + int(round(cfg.after_s / params.dt))))
    passed = jnp.any(trav) & ~early_out & (t_pass + cfg.after_s / params.dt < cfg.n_steps)
    return passed, t_pass.astype(jnp.int32), states


@functools.lru_cache(maxsize=8)
def _batch_solver(sp: tr.SamplerParams, cfg: ProblemConfig):
    """``build_bank``'s compiled batch program ``(params, keys) -> (problems, actions, loss,
    passed, t_pass, states)``, kept per (sampler, config) so that repeated builds in one
    process compile it once."""

    @jax.jit
    def run(params, keys):
        """Every problem is solved once per target step in ``cfg.t_gate`` (and, with
        ``cfg.multi_start``, per initial sequence of ``initial_actions``); the first that
        passes is kept."""
        pbs = jax.vmap(lambda k: sample_problem(k, params, sp, cfg))(keys)
        tg = jnp.asarray(cfg.t_gate, jnp.float32)

        def one(pb):
            u0s = initial_actions(pb, cfg.n_steps)[: 3 if cfg.multi_start else 1]

            def per_t(t, u0):
                p = pb.replace(t_gate=t)
                u, loss = solve(params, p, cfg, u0)
                passed, t_pass, states = check(params, p, u, cfg)
                return jnp.tanh(u), loss, passed, t_pass, states

            # every (initial sequence, target step) pair, flattened
            ts, us = jnp.repeat(tg, u0s.shape[0]), jnp.tile(u0s, (tg.shape[0], 1, 1))
            a, loss, passed, t_pass, states = jax.vmap(per_t)(ts, us)
            j = jnp.argmax(passed)
            pick = lambda x: x[j]  # noqa: E731
            return (pick(a), pick(loss), jnp.any(passed), pick(t_pass),
                    jax.tree_util.tree_map(pick, states))

        a, loss, passed, t_pass, states = jax.vmap(one)(pbs)
        return pbs, a, loss, passed, t_pass, states

    return run


def build_bank(key: jax.Array, n_batches: int, batch: int = 128, params: Optional[DynamicsParams] = None,
               sp: Optional[tr.SamplerParams] = None, cfg: ProblemConfig = ProblemConfig(), progress: bool = True,
               checkpoint: Optional[str | os.PathLike] = None):
    """Solve ``n_batches * batch`` problems (vmapped per batch) and keep those that pass
    ``check``. Returns ``(TransitionBank, stats)``; ``stats``: problems, banked, seconds
    (all batches, resumed ones included) and ``resumed_batches``.

    Batch ``b`` draws its problems from ``fold_in(key, b)``. With ``checkpoint`` (a ``.npz``
    path) the bank so far is written there after every batch, with ``<checkpoint>.json``
    saying how many batches it holds; a later call with the same key, batch size,
    parameters, sampler and ``cfg`` starts after them (and may ask for more batches), so an
    interrupted build loses at most the batch in flight. A checkpoint made with other
    settings raises ValueError."""
    from aster_jax.env import EnvConfig  # the training sampler's defaults

    params = params if params is not None else DynamicsParams.nominal()
    sp = sp if sp is not None else tr.SamplerParams.from_config(EnvConfig())

    settings = _build_settings(key, batch, params, sp, cfg)
    kept, done, seconds_before = [], 0, 0.0
    if checkpoint is not None:
        done, seconds_before, previous = _load_build_checkpoint(checkpoint, settings)
        if previous is not None:
            kept.append(previous)
    t0 = time.perf_counter()
    for b in range(done, n_batches):
        pbs, a, loss, passed, t_pass, states = jax.device_get(_batch_solver(sp, cfg)(params, jax.random.split(jax.random.fold_in(key, b), batch)))
        ok = np.asarray(passed)
        kept.append(TransitionBank(states=jax.tree_util.tree_map(lambda x: x[ok], states), actions=a[ok],
                                   t_pass=t_pass[ok], gate_pos=pbs.gate_pos[ok], gate_rot=pbs.gate_rot[ok]))
        seconds = seconds_before + time.perf_counter() - t0
        if checkpoint is not None:
            _save_build_checkpoint(checkpoint, settings, b + 1, seconds, _assemble(kept))
        if progress:
            print(f"transition bank: batch {b + 1}/{n_batches}, {sum(k.size for k in kept)}/{(b + 1) * batch} banked "
                  f"({seconds:.0f} s)", flush=True)
    bank = _assemble(kept)
    n_batches_done = max(done, n_batches)
    stats = {"problems": n_batches_done * batch, "banked": bank.size,
             "seconds": seconds_before + time.perf_counter() - t0, "resumed_batches": done}
    return bank, stats


def _assemble(kept: list[TransitionBank]) -> TransitionBank:
    """One bank from the per-batch banks (``merge_banks``), its stored steps cut after the
    latest traversal."""
    bank = merge_banks(*kept)
    m = int(np.max(bank.t_pass)) + 1 if bank.size else 1
    return bank.replace(states=jax.tree_util.tree_map(lambda x: x[:, :m], bank.states), actions=bank.actions[:, :m])


def _build_settings(key, batch, params, sp, cfg) -> dict:
    """What must match for a checkpointed build to be resumed (JSON-comparable)."""
    leaves = lambda tree: [np.asarray(x).tolist() for x in jax.tree_util.tree_leaves(tree)]  # noqa: E731
    key_data = jax.random.key_data(key) if jnp.issubdtype(key.dtype, jax.dtypes.prng_key) else key
    fields = lambda obj: {f.name: np.asarray(getattr(obj, f.name)).tolist() for f in dataclasses.fields(obj)}  # noqa: E731
    settings = {"key": np.asarray(key_data).tolist(), "batch": batch, "params": leaves(params), "sampler": fields(sp),
                "config": dataclasses.asdict(cfg)}
    return json.loads(json.dumps(settings))  # as a checkpoint's .json reads back (tuples as lists)


def _load_build_checkpoint(path, settings):
    """``(batches done, seconds spent, bank or None)`` of a checkpoint at ``path``; nothing
    there gives ``(0, 0.0, None)``. The .json is the commit point: rows that the bank file
    holds beyond its count (a write interrupted between the two files) are dropped, and
    their batch is solved again."""
    meta = Path(path).with_suffix(".json")
    if not meta.exists():
        return 0, 0.0, None
    try:
        info = json.loads(meta.read_text())
        done, seconds, banked, saved = int(info["batches_done"]), float(info["seconds"]), int(info["banked"]), info["settings"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"transition bank checkpoint {meta}: cannot read it ({type(e).__name__}: {e})") from None
    if saved != settings:
        differ = sorted(k for k in settings if saved.get(k) != settings[k])
        raise ValueError(f"transition bank checkpoint {meta} was made with other settings ({', '.join(differ)}); "
                         "remove it or pass another checkpoint path")
    bank = load_bank(path) if banked else None
    if bank is not None and bank.size < banked:
        raise ValueError(f"transition bank checkpoint {path}: {bank.size} transitions, its .json says {banked}")
    if bank is not None and bank.size > banked:
        bank = jax.tree_util.tree_map(lambda x: x[:banked], bank)
    return done, seconds, bank


def _save_build_checkpoint(path, settings, done, seconds, bank: TransitionBank) -> None:
    """The bank (if not empty), then the .json that counts it, each written to a temporary
    file and renamed, so that an interruption leaves a checkpoint that loads (see
    ``_load_build_checkpoint``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if bank.size:
        tmp = path.with_name(path.stem + ".tmp.npz")
        save_bank(tmp, bank)
        os.replace(tmp, path)
    info = {"batches_done": done, "banked": bank.size, "seconds": round(seconds, 3), "settings": settings}
    tmp = path.with_name(path.stem + ".tmp.json")
    tmp.write_text(json.dumps(info))
    os.replace(tmp, path.with_suffix(".json"))


def merge_banks(*banks: TransitionBank) -> TransitionBank:
    """One bank holding every transition of ``banks``; shorter ones are padded at the end
    (past their ``t_pass``, where nothing reads them) by repeating their last stored step."""
    m = max(int(b.actions.shape[1]) for b in banks)

    def pad(x):
        x = np.asarray(x)
        return np.concatenate([x, np.repeat(x[:, -1:], m - x.shape[1], axis=1)], axis=1)

    states = jax.tree_util.tree_map(lambda *xs: np.concatenate([pad(x) for x in xs]), *[b.states for b in banks])
    cat = lambda f: np.concatenate([np.asarray(getattr(b, f)) for b in banks])  # noqa: E731
    return TransitionBank(states=states, actions=np.concatenate([pad(b.actions) for b in banks]),
                          t_pass=cat("t_pass"), gate_pos=cat("gate_pos"), gate_rot=cat("gate_rot"))


_STATE_FIELDS = ("x_q", "v_q", "quat", "omega", "thrust", "x_l", "v_l", "taut", "tension")


def save_bank(path: str | os.PathLike, bank: TransitionBank) -> None:
    arrays = {f"state_{f}": np.asarray(getattr(bank.states, f)) for f in _STATE_FIELDS}
    np.savez_compressed(path, actions=np.asarray(bank.actions), t_pass=np.asarray(bank.t_pass),
                        gate_pos=np.asarray(bank.gate_pos), gate_rot=np.asarray(bank.gate_rot), **arrays)


def load_bank(path: str | os.PathLike) -> TransitionBank:
    """Read a bank written by ``save_bank``; a missing or malformed file raises ValueError."""
    try:
        with np.load(path) as z:
            states = SystemState(**{f: jnp.asarray(z[f"state_{f}"]) for f in _STATE_FIELDS})
            bank = TransitionBank(states=states, actions=jnp.asarray(z["actions"], jnp.float32),
                                  t_pass=jnp.asarray(z["t_pass"], jnp.int32),
                                  gate_pos=jnp.asarray(z["gate_pos"], jnp.float32),
                                  gate_rot=jnp.asarray(z["gate_rot"], jnp.float32))
    except (OSError, KeyError, ValueError, TypeError) as e:
        raise ValueError(f"transition bank {path}: cannot read it ({type(e).__name__}: {e})") from None
    n, m = bank.actions.shape[:2]
    if bank.size == 0 or bank.states.x_q.shape[:2] != (n, m) or bank.gate_rot.shape != (n, 3, 3):
        raise ValueError(f"transition bank {path}: inconsistent or empty arrays")
    if int(jnp.max(bank.t_pass)) >= m or int(jnp.min(bank.t_pass)) < 1:
        raise ValueError(f"transition bank {path}: t_pass outside the stored steps")
    return bank
