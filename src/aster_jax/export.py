"""Deployment: convert a trained policy to torch for the flight computer (paper: LibTorch, 100 Hz).

Owns the converter (flax ``Dense`` -> ``torch.nn.Linear``, ``weight = kernel.T``), the torch
module ``TorchPolicy`` and the exported files (``export_policy``, what ``aster-jax export``
runs). It must not train, step the environment or change a checkpoint. torch is imported lazily: the package imports without it
(``pip install 'aster-jax[export]'``).

``export_policy(POLICY, DIR)`` writes::

    DIR/policy.pt                 torch state_dict of TorchPolicy (rebuild: load_exported(DIR))
    DIR/policy.ts                 TorchScript module for ``torch::jit::load`` (LibTorch); the
                                  sidecar is embedded as the extra file ``aster_policy.json``,
                                  the same as policy.json less ``sha256.torchscript`` (its own)
    DIR/policy.json               sidecar: observation layout, scaling, action mapping, control
                                  rate, source checkpoint versions and sha256, parity figures
    DIR/check_observations.f32    N x 37 (38) float32 (little-endian, row-major): module inputs
    DIR/check_actions.f32         N x 4 float32: the JAX policy's actions for them
    DIR/policy.onnx               only with ``onnx=True`` (needs the ``onnx`` package)

The sidecar is meant to be enough to port the observation without reading this package:
besides the layout it holds ``conventions`` (world frame z up and gravity, body frame FLU
and thrust axis, both measured on the dynamics at export; R_B^W and the quaternion order),
``waypoints`` (R_T^W from a gate's yaw and inverted flag with worked examples, the current
and next gate, the traversal test with the run's L and eps_theta, the queue after the last
gate), ``observation.heading_frame`` / ``height`` (floor z) / ``a_prev`` (the first one, the
hover action), ``workspace``, ``dynamics`` (the trained vehicle and flight-stack model),
``control.step_order`` and ``source.iteration`` / ``env_steps`` (from the checkpoint meta, a
RUN/policy's last checkpoint or metrics.csv row; null with the reason in ``iteration_from``).
A test rebuilds the observations of a recorded flight of the shipped policy from the
sidecar's text alone (tests/test_export.py).

``TorchPolicy.forward(obs)``: ``obs (..., 37)`` in the units of the sidecar (by default the
physical units: metres, m/s, rotation entries, normalised previous action) -> the deterministic
normalised action ``tanh(mean) (..., 4)`` in ``[-1, 1]``. The observation scaling
(k_q, k_v, k_l) and the policy's running mean/std are folded into one affine input map
``x = (obs - obs_offset) / obs_scale``. ``command(action)`` maps an action to
``[T_cmd (N), omega_cmd (3, rad/s, body)]``. A wrong-size observation raises ``ValueError``
(``torch.jit.Error`` from the TorchScript file, ``torch::jit::JITException`` in C++).

The sidecar's observation layout is ``observation.layout`` of the run's ``env.obs``, the
same blocks the env builds its observation from (a test rebuilds the env's observation from
the sidecar). Scaling and action limits come from the run's recorded env config, else from
the paper's values (``ObservationConfig()``, ``DynamicsParams.nominal()``).
Errors: ``ExportError`` and its kinds ``NotAPolicyError``, ``IncompatibleCheckpointError``,
``MissingDependencyError``; the CLI prints them as one line and exits 2.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import platform
import time
import warnings
from pathlib import Path
from typing import Optional

import numpy as np

from aster_jax import observation as ob
from aster_jax import rundir
from aster_jax.config import EnvConfig
from aster_jax.observation import ObservationConfig

FORMAT_VERSION = 1  # of the exported files
CHECKPOINT_FORMATS = (1,)  # checkpoint formats this version reads (``versions.json: format``)
PARITY_TOLERANCE = 1e-5  # max |torch - jax| accepted by the export's own check
OBSERVATION_SIZE, ACTION_SIZE = 37, 4
EMBEDDED_NAME = "aster_policy.json"  # the sidecar's name inside policy.ts (TorchScript extra file)
K_Q, K_V, K_L = ObservationConfig().k_q, ObservationConfig().k_v, ObservationConfig().k_l  # paper Table I


def observation_layout(obs: ObservationConfig = ObservationConfig()) -> tuple:
    """The sidecar's layout of ``obs``: ``(name, size, frame, unit, scale key, definition)``
    per block, in order (``observation.layout``; world blocks in ``H`` with the heading frame)."""
    return tuple((b.name, b.size, d.frame, b.unit, b.scale, d.definition)
                 for b, d in ((b, b.described(obs.frame)) for b in ob.layout(obs)))


def observation_scale(input_units: str = "physical", obs: ObservationConfig = ObservationConfig()) -> np.ndarray:
    """``(size,)`` divisor from the module input to the env's observation: the block's ``k``
    (1 for rotations and ``a_prev``) with ``physical`` inputs, all ones with ``scaled`` ones."""
    if input_units not in ("physical", "scaled"):
        raise ExportError(f"input_units must be 'physical' or 'scaled', got {input_units!r}")
    scale = ob.scales(obs)
    return scale if input_units == "physical" else np.ones_like(scale)


def _obs_config_of_size(size: int) -> Optional[ObservationConfig]:
    """The default observation with ``size`` values (37, or 38 with the height), if any."""
    for cfg in (ObservationConfig(), ObservationConfig(height=True)):
        if cfg.size == size:
            return cfg
    return None


class ExportError(Exception):
    """A user-facing export problem; the CLI prints it as one line."""


class NotAPolicyError(ExportError):
    """The path is not a policy checkpoint (or not an ASTER flight policy)."""


class IncompatibleCheckpointError(ExportError):
    """The checkpoint was written in a format this version cannot read."""


class MissingDependencyError(ExportError):
    """torch (or onnx for the ONNX option) is not installed."""


# ============================================================================ the torch module
def _import_torch():
    try:
        import torch
    except ImportError:
        raise MissingDependencyError(
            "export needs torch: pip install 'aster-jax[export]' (torch==2.13.0)") from None
    return torch


@functools.cache
def _torch_policy_class():
    torch = _import_torch()
    nn = torch.nn
    activations = {"tanh": nn.Tanh, "elu": nn.ELU, "relu": nn.ReLU, "swish": nn.SiLU}

    class TorchPolicy(nn.Module):
        """obs ``(..., observation_size)`` -> deterministic normalised action ``tanh(mean)``.

        Layers mirror the flax MLP: ``hidden.i`` <- ``hidden_i``, ``out`` <- the mean half of
        flax's ``out`` (rows ``0..action_size-1``). Buffers: ``obs_offset``, ``obs_scale``
        (input map), ``t_max`` (N) and ``omega_max`` (rad/s) for ``command``.
        """

        def __init__(self, observation_size: int = 37, action_size: int = ACTION_SIZE,
                     hidden_sizes=(128, 128), activation: str = "tanh"):
            super().__init__()
            if activation not in activations:
                raise ValueError(f"activation must be one of {sorted(activations)}, got {activation!r}")
            self.observation_size = int(observation_size)
            self.action_size = int(action_size)
            sizes = [self.observation_size] + [int(h) for h in hidden_sizes]
            self.hidden = nn.ModuleList([nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:])])
            self.act = activations[activation]()
            self.out = nn.Linear(sizes[-1], self.action_size)
            self.register_buffer("obs_offset", torch.zeros(self.observation_size))
            self.register_buffer("obs_scale", torch.ones(self.observation_size))
            self.register_buffer("t_max", torch.ones(1))
            self.register_buffer("omega_max", torch.ones(self.action_size - 1))

        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            if obs.dim() < 1 or obs.size(-1) != self.observation_size:
                raise ValueError("aster policy: observation must have {} values (last dimension), got shape {}"
                                 .format(self.observation_size, list(obs.shape)))
            x = (obs.to(torch.float32) - self.obs_offset) / self.obs_scale
            for layer in self.hidden:
                x = self.act(layer(x))
            return torch.tanh(self.out(x))

        @torch.jit.export
        def command(self, action: torch.Tensor) -> torch.Tensor:
            """``action (..., 4)`` -> ``[T_cmd (N), omega_cmd (rad/s, body) x 3]`` (clipped)."""
            a = torch.clamp(action.to(torch.float32), -1.0, 1.0)
            thrust = 0.5 * (a[..., :1] + 1.0) * self.t_max
            return torch.cat([thrust, a[..., 1:] * self.omega_max], dim=-1)

    return TorchPolicy


def __getattr__(name: str):  # ``export.TorchPolicy`` without importing torch at package import
    if name == "TorchPolicy":
        return _torch_policy_class()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def torch_policy(network, params, *, obs_scale=None, t_max: float | None = None, omega_max=None):
    """Build a ``TorchPolicy`` from a ``NetworkConfig`` and ``PolicyParams`` (flax).

    ``obs_scale (obs_size,)``: module input = ``obs_scale *`` the env's observation (default:
    ``observation_scale("physical")`` of the paper's scaling for 37 or 38 observations, else
    ones). ``t_max`` (N) and ``omega_max`` (rad/s) for ``command``: default
    ``DynamicsParams.nominal()``."""
    torch = _import_torch()
    from aster_jax.dynamics import DynamicsParams

    nominal = DynamicsParams.nominal()
    t_max = float(nominal.T_max) if t_max is None else float(t_max)
    omega_max = np.asarray(nominal.omega_max if omega_max is None else omega_max, np.float32)
    layers = params.policy["params"]
    module = _torch_policy_class()(network.observation_size, network.action_size, network.hidden_sizes,
                                   network.activation)
    if obs_scale is None:  # the layout is known from the size (37 or 38)
        known = _obs_config_of_size(network.observation_size)
        obs_scale = observation_scale("physical", known) if known else np.ones(network.observation_size, np.float32)
    k = np.asarray(obs_scale, np.float32)
    if network.normalize_observations:
        mean = np.asarray(params.obs_stats.mean, np.float32)
        std = np.asarray(params.obs_stats.std, np.float32)
    else:
        mean = np.zeros(network.observation_size, np.float32)
        std = np.ones(network.observation_size, np.float32)
    t = lambda a: torch.from_numpy(np.array(a, np.float32))  # noqa: E731  (a writable copy)
    with torch.no_grad():
        for i, linear in enumerate(module.hidden):
            linear.weight.copy_(t(np.asarray(layers[f"hidden_{i}"]["kernel"]).T))
            linear.bias.copy_(t(layers[f"hidden_{i}"]["bias"]))
        a = network.action_size  # mean half of [mean, scale]
        module.out.weight.copy_(t(np.asarray(layers["out"]["kernel"])[:, :a].T))
        module.out.bias.copy_(t(np.asarray(layers["out"]["bias"])[:a]))
        module.obs_offset.copy_(t(k * mean))
        module.obs_scale.copy_(t(k * std))
        module.t_max.fill_(t_max)
        module.omega_max.copy_(t(omega_max[: a - 1]))
    return module.eval()


def load_exported(out_dir, scripted: bool = False):
    """An exported folder -> its ``TorchPolicy`` (from ``policy.pt``) or, with ``scripted``,
    the TorchScript module (``policy.ts``)."""
    out_dir = Path(out_dir)
    sidecar = json.loads((out_dir / "policy.json").read_text())
    if scripted:
        return _load_script(out_dir / sidecar["files"]["torchscript"])
    return _load_state_dict(out_dir / sidecar["files"]["state_dict"], sidecar["network"])


def _load_script(path: Path):
    torch = _import_torch()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        return torch.jit.load(str(path))


def _load_state_dict(path: Path, net: dict):
    torch = _import_torch()
    module = _torch_policy_class()(net["observation_size"], net["action_size"], net["hidden_sizes"],
                                   net["activation"])
    module.load_state_dict(torch.load(path, weights_only=True))
    return module.eval()


# ============================================================================ source checkpoints
def _check_versions(path: Path, versions: Optional[dict]) -> None:
    if versions is None:
        return
    fmt = versions.get("format")
    if fmt is not None and fmt not in CHECKPOINT_FORMATS:
        from aster_jax import __version__

        raise IncompatibleCheckpointError(
            f"{path}: checkpoint format {fmt} (written by aster-jax {versions.get('aster_jax', '?')}) "
            f"is not readable by aster-jax {__version__} (reads format {', '.join(map(str, CHECKPOINT_FORMATS))})")


def load_checkpoint(path) -> rundir.SavedPolicy:
    """A run directory, its ``policy/`` folder or ``RUN/checkpoints/N`` -> ``rundir.SavedPolicy``.
    Raises ``NotAPolicyError`` / ``IncompatibleCheckpointError``."""
    try:
        folder, _ = rundir.locate(path)
        _check_versions(folder, rundir.open_versions(folder))
        return rundir.open_policy(folder)
    except rundir.NotAPolicyError as e:
        raise NotAPolicyError(str(e)) from None
    except rundir.RunError as e:
        raise IncompatibleCheckpointError(f"{e} (corrupt, or written by another aster-jax version)") from None


def task_constants(env: Optional[EnvConfig]) -> dict:
    """Observation scaling, action limits and control rate the policy was trained with: the
    run's env config where the run recorded one, else the paper's values."""
    recorded = env is not None
    env = env if recorded else EnvConfig()
    params = env.dynamics_params()
    return {"env": env, "params": params,
            "obs": env.obs, "k_q": env.obs.k_q, "k_z": (env.obs.k_q[2],), "k_v": env.obs.k_v, "k_l": env.obs.k_l,
            "T_max": float(params.T_max), "omega_max": [float(v) for v in params.omega_max],
            "rate_hz": 1.0 / float(params.dt), "obs_frame": env.obs.frame, "obs_height": env.obs.height,
            "from": "the run's config (env.obs.k_q, k_v, k_l, env.dynamics over DynamicsParams.nominal())"
                    if recorded else "defaults: paper Table I, DynamicsParams.nominal() (the run recorded no env config)"}


# ============================================================================ porting sections
# What a flight-computer engineer needs besides the layout: frames, the gate frame, the waypoint
# switching rule, the first a_prev, the workspace, the dynamics the policy was trained in. Every
# number comes from the run's EnvConfig / DynamicsParams or from the code (measured or computed
# at export time), never from a copy here.
EXAMPLE_YAW_RAD = 0.3  # the worked examples of the gate frame (upright and inverted)
EXAMPLE_QUAT_WXYZ = (0.8, 0.2, -0.4, 0.4)  # a unit quaternion (w, x, y, z) for the worked example


def _f32(v) -> float:
    """A float32 value as the shortest decimal that reads back as it (0.315, not 0.3149999976)."""
    return float(str(np.float32(v)))


def _rows(m) -> list:
    """A float32 3x3 matrix as a list of rows (``R[i][j]`` = row i, column j)."""
    return [[_f32(v) for v in row] for row in np.asarray(m, np.float32)]


def _axis(v, decimals: int = 3) -> list:
    """A measured direction, normalised and rounded (``-0.0`` -> ``0.0``)."""
    v = np.asarray(v, np.float64)
    return [float(x) + 0.0 for x in np.round(v / np.linalg.norm(v), decimals)]


def _measured_axes(params) -> tuple[list, list]:
    """``(gravity direction in W, thrust axis in B)``, measured on the dynamics at export time:
    one control step of ``dynamics.step_force`` (drag off, no rate loop) in free fall gives
    the centre of mass's acceleration, i.e. gravity; one with thrust at a tilted attitude gives
    ``R_B^W e_thrust T / m + g``, from which the body axis of the thrust follows."""
    import jax.numpy as jnp

    from aster_jax import dynamics as dyn
    from aster_jax import so3

    p = params.replace(drag_q=jnp.zeros_like(params.drag_q), drag_l=jnp.zeros_like(params.drag_l))
    m = p.m_q + p.m_l
    cm_acc = lambda s: np.asarray((p.m_q * s.v_q + p.m_l * s.v_l) / m / p.dt, np.float64)  # noqa: E731  (from rest)
    x0 = jnp.array([0.0, 0.0, 5.0])
    g = cm_acc(dyn.step_force(p, dyn.make_state(p, x0), 0.0, jnp.zeros(3)))
    quat = so3.quat_exp(jnp.array([0.3, -0.5, 0.2]))
    thrust = 2.0 * dyn.hover_thrust(p)
    acc = cm_acc(dyn.step_force(p, dyn.make_state(p, x0, quat=quat), thrust, jnp.zeros(3)))
    R = np.asarray(so3.quat_to_rot(quat), np.float64)
    return _axis(g), _axis(R.T @ (acc - g) * float(m) / float(thrust))


def _conventions(params) -> dict:
    """World and body frames, attitude matrix and quaternion conventions."""
    from aster_jax import so3

    down, thrust_b = _measured_axes(params)
    g = _f32(params.g)
    body = {"FLU": [0.0, 0.0, 1.0], "FRD": [0.0, 0.0, -1.0]}
    name = next((k for k, v in body.items() if v == thrust_b), "neither FLU nor FRD")
    q = np.asarray(EXAMPLE_QUAT_WXYZ, np.float64)
    q /= np.linalg.norm(q)
    return {
        "world": {"name": "W", "up_axis": [-v + 0.0 for v in down], "gravity_m_s2": [g * v + 0.0 for v in down],
                  "g_m_s2": g, "axes": "right-handed, z up; x and y are the horizontal axes the track's "
                                       "gate positions and yaws are given in",
                  "from": "gravity direction measured on dynamics.step_force at export (free fall); g is "
                          "DynamicsParams.g of the run's env"},
        "body": {"name": "B", "convention": name, "thrust_axis_B": thrust_b,
                 "axes": "x_B forward, y_B left, z_B up along the thrust (right-handed): FLU" if name == "FLU"
                 else f"thrust along {thrust_b} in B",
                 "origin": "the quadrotor's centre of mass, position x_q",
                 "forward": "a track's hover start faces its first gate with x_B along the gate's heading "
                            "(env.hover_start: R_B^W = rot_z(yaw))",
                 "body_rates": "omega = (wx, wy, wz) in B, rad/s, right-handed about x_B, y_B, z_B",
                 "from_FRD_NED": "an estimator in NED with an FRD body gives R_B^W = F R_FRD^NED F, "
                                 "v_W = F v_NED, x_W = F x_NED, with F = diag(1, -1, -1) (W = north-west-up, "
                                 "B = FLU); send omega_FRD = F omega_cmd and the thrust T_cmd along -z_FRD"},
        "attitude": {"matrix": "R_B^W: body to world, v_W = R_B^W v_B; its columns are x_B, y_B, z_B in W",
                     "quaternion": {"used_by": "the simulator's state (dynamics.SystemState.quat); the "
                                               "observation itself uses only rotation matrices",
                                    "order": ["w", "x", "y", "z"], "convention": "Hamilton, unit, same rotation "
                                    "as R_B^W: v_W = q v_B q^-1",
                                    "to_matrix": "[[1-2(y^2+z^2), 2(xy-wz), 2(xz+wy)], [2(xy+wz), 1-2(x^2+z^2), "
                                                 "2(yz-wx)], [2(xz-wy), 2(yz+wx), 1-2(x^2+y^2)]]",
                                    "example": {"quat_wxyz": [float(v) for v in q],
                                                "R_B^W": _rows(so3.quat_to_rot(q.astype(np.float32)))},
                                    "from": "so3.quat_to_rot, evaluated at export"}},
        "matrices": ob.VEC_ORDER + "; rot_z(a) = [[cos a, -sin a, 0], [sin a, cos a, 0], [0, 0, 1]], "
                                   "rot_x(a) = [[1, 0, 0], [0, cos a, -sin a], [0, sin a, cos a]]",
    }


def _gate_frame() -> dict:
    """How R_T^W follows from a gate's yaw and inverted flag, with worked examples."""
    import jax.numpy as jnp

    from aster_jax import sampler

    yaw = EXAMPLE_YAW_RAD
    example = lambda inv: {"yaw_rad": yaw, "inverted": inv,  # noqa: E731
                           "R_T^W": _rows(sampler.waypoint_rot(jnp.float32(yaw), jnp.asarray(inv)))}
    return {
        "R_T^W": "upright: rot_z(yaw); inverted: rot_z(yaw) @ rot_x(pi) = [[cos yaw, sin yaw, 0], "
                 "[sin yaw, -cos yaw, 0], [0, 0, -1]] (rot_z, rot_x: conventions.matrices)",
        "columns": "R_T^W = [x_T | y_T | z_T], each column a gate axis in W: x_T (column 0) the direction of "
                   "passage, horizontal at heading yaw; z_T (column 2) the required thrust axis, +z_W upright "
                   "and -z_W inverted; y_T = z_T x x_T",
        "yaw": "rad, about +z_W from +x_W to x_T (a track file's yaw_deg in degrees)",
        "inverse": "yaw = atan2(R_T^W[1][0], R_T^W[0][0]); inverted = R_T^W[2][2] < 0",
        "general": "a gate given as a full rotation (a track file's 'rot', rows) is R_T^W as written",
        "examples": [example(False), example(True)],
        "from": "sampler.waypoint_rot (tracks.py, sampler.py), evaluated at export",
    }


def _waypoints(env: EnvConfig) -> dict:
    """The current/next waypoint, the traversal test and the queue after a traversal."""
    import math

    t = env.traversal
    return {
        "current": "wp1 (dx_q1, R_T^W, R_B^T, the heading frame): the first gate of the track not yet "
                   "traversed; index i = 0 at the start",
        "next": "wp2 (dx_q2): the gate after it, index min(i + 1, N - 1) of the N gates: while the last gate is "
                "current (and on a one-gate track) wp2 = wp1, the last waypoint repeats",
        "gate_frame": _gate_frame(),
        "traversal": {
            "L_m": float(t.L), "eps_theta_deg": float(t.eps_theta), "eps_theta_rad": math.radians(t.eps_theta),
            "when": "once per control step, for the current waypoint only (at most one gate per step), between "
                    "the state of the previous step (x_q_prev) and this step's (x_q, R_B^W), before the "
                    "observation of this step is built",
            "rule": "traversed = plane_crossed and distance < L_m and theta < eps_theta_rad",
            "plane_crossed": "(x_q_prev - p_wp) . x_T <= 0 and (x_q - p_wp) . x_T > 0, with p_wp the gate "
                             "position and x_T = column 0 of its R_T^W",
            "distance": "|x_q - p_wp| (m), after the step",
            "theta": "rotation angle of (R_T^W)^T R_B^W, R_B^W after the step: theta = arccos(clip((trace("
                     "(R_T^W)^T R_B^W) - 1) / 2, -1, 1)) (rad)",
            "position": "x_q is the quadrotor's position; the payload plays no part in the test",
            "from": "the run's env.traversal (config.TraversalConfig), env.traversal",
        },
        "after_traversal": "i = i + 1: wp1 becomes the old wp2, wp2 the gate after it (min(i + 1, N - 1)); "
                           "after the last gate (i == N) the track is complete and the env ends the flight",
        "training": "in training the queue never ends: after a traversal wp2 becomes wp1 and a fresh "
                    "sampled gate becomes wp2 (env._advance)",
    }


def _first_action(params) -> list:
    from aster_jax import dynamics as dyn

    return [_f32(v) for v in np.clip(np.asarray(dyn.hover_action(params), np.float32), -1.0, 1.0)]


def _dynamics(env: EnvConfig, params) -> dict:
    """The vehicle model and flight stack the policy was trained with (nominal values)."""
    from aster_jax import dynamics as dyn

    values = {}
    for f in dataclasses.fields(params):
        v = getattr(params, f.name)
        if isinstance(v, int):  # static fields (n_substeps)
            values[f.name] = v
        else:
            v = np.asarray(v, np.float32)
            values[f.name] = _f32(v) if v.ndim == 0 else [_f32(x) for x in v]
    return {
        "nominal": values,
        "randomized": {k: float(v) for k, v in env.randomize},
        "hover_thrust_N": _f32(dyn.hover_thrust(params)),
        "units": "SI: kg, m, N, s, rad/s, kg m^2, N m, N s/m",
        "flight_stack": "the policy was trained behind a modelled stack: collective thrust with a first-order "
                        "lag tau_thrust, a first-order body-rate loop (tau_rate per axis, moment saturated at "
                        "moment_max), linear drag drag_q; the commands are held for dt (zero-order hold)",
        "randomized_note": "training drew each episode's fields named in 'randomized' as nominal * U(1 - s, "
                           "1 + s); evaluation flies the nominal values",
        "from": "the run's env.dynamics over DynamicsParams.nominal() and env.randomize",
    }


def _workspace(env: EnvConfig) -> dict:
    ep = env.episode
    return {"lo_m": list(ep.workspace_lo), "hi_m": list(ep.workspace_hi), "floor_z_m": float(ep.workspace_lo[2]),
            "frame": "W", "leaving": "the quadrotor or the payload outside the box [lo_m, hi_m] ends a training or "
                                     "evaluation flight as a crash (the policy never saw states outside it)",
            "from": "the run's env.episode.workspace_lo / workspace_hi"}


def _heading(obs: ObservationConfig) -> dict:
    turned = [b.name for b in ob.layout(obs) if b.turns]
    used = obs.frame == "heading"
    return {"used": used, "turned_blocks": turned if used else [],
            "H": "rot_z(psi), psi = atan2(R_T^W[1][0], R_T^W[0][0]) of the current waypoint wp1 (the heading of its "
                 "x_T's horizontal part; psi = 0 when x_T is vertical)",
            "rule": "each turned block enters as H^T v (vectors dx_q1, dx_q2, v_q, v_l) and H^T R_T^W (the gate "
                    "rotation, then vec row-major); R_B^T, x_l^B, a_prev and h_q are not turned" if used
                    else "not used: every W block enters in W",
            "from": "the run's env.obs.frame, observation.heading_frame"}


def _reveal(obs: ObservationConfig) -> dict:
    used = obs.reveal_distance is not None
    return {"used": used, "distance_m": float(obs.reveal_distance) if used else None,
            "rule": ob.REVEAL_RULE if used else "not used: the current waypoint's frame is always its real R_T^W",
            "from": "the run's env.obs.reveal_distance, observation.shown_frames"}


def _training_progress(source: rundir.SavedPolicy) -> dict:
    """``iteration``, ``env_steps`` of the policy and where they come from: the checkpoint's meta,
    else (a RUN/policy folder) its run's last checkpoint meta or last metrics.csv row."""
    import csv

    meta = source.meta or {}
    if meta.get("iteration") is not None:
        return {"iteration": meta.get("iteration"), "env_steps": meta.get("env_steps"),
                "from": f"the checkpoint's meta ({source.folder}/meta)"}
    run = source.run_dir
    steps = rundir.checkpoint_steps(run / "checkpoints") if source.kind == "policy" else []
    if steps:
        path = run / "checkpoints" / str(steps[-1]) / "meta" / "metadata"
        try:
            last = rundir.checkpoint_meta(path.parents[1]) or {}
        except rundir.RunError:
            last = {}
        if last.get("iteration") is not None:
            return {"iteration": last["iteration"], "env_steps": last.get("env_steps"),
                    "from": f"the run's last checkpoint meta ({path}; the final policy is saved with it)"}
    path = run / "metrics.csv"
    if source.kind == "policy" and path.is_file():
        try:
            with open(path, newline="") as f:
                rows = list(csv.DictReader(f))
            if rows:
                return {"iteration": int(float(rows[-1]["iteration"])), "env_steps": int(float(rows[-1]["env_steps"])),
                        "from": f"the last row of the run's metrics.csv ({path})"}
        except (OSError, ValueError, KeyError, csv.Error):
            pass
    return {"iteration": None, "env_steps": None,
            "from": f"unknown: {source.folder} is not a checkpoint and its folder {run} holds no checkpoints/N/meta "
                    "and no readable metrics.csv"}


# ============================================================================ check observations
def _random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=1).reshape(n, 3, 3)


def _small_rotations(rng: np.random.Generator, n: int, max_angle: float) -> np.ndarray:
    """Rotations by random axes and angles in [0, max_angle] rad (Rodrigues)."""
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = rng.uniform(0.0, max_angle, n)[:, None, None]
    x, y, z = axis.T
    zero = np.zeros(n)
    hat = np.stack([zero, -z, y, z, zero, -x, -y, x, zero], axis=1).reshape(n, 3, 3)
    return np.eye(3) + np.sin(angle) * hat + (1.0 - np.cos(angle)) * hat @ hat


def sample_observations(n: int, seed: int = 0, obs_height: bool = False) -> np.ndarray:
    """``(n, 37)`` env-scaled observations for parity checks: half uniform random (scaled
    vectors in [-2, 2], random rotations, actions in [-1, 1]), half structured (hover below
    and in front of upright and inverted gates, payload on the cable sphere, saturated actions,
    large values). ``(n, 38)`` with ``obs_height``: the 37 and a height in [0, 8] m / k_z
    (the same 37 as without it)."""
    if obs_height:
        h = np.random.default_rng([seed, 38]).uniform(0.0, 8.0, (n, 1)) / K_Q[2]
        return np.concatenate([sample_observations(n, seed), h.astype(np.float32)], axis=1)
    rng = np.random.default_rng(seed)
    n_rand = n // 2
    n_struct = n - n_rand
    obs = np.empty((n, 37), np.float32)
    u = lambda m, k, a=2.0: rng.uniform(-a, a, size=(m, k))  # noqa: E731
    obs[:n_rand] = np.concatenate([u(n_rand, 3), u(n_rand, 3), u(n_rand, 3),
                                   _random_rotations(rng, n_rand).reshape(n_rand, 9), u(n_rand, 3), u(n_rand, 3),
                                   _random_rotations(rng, n_rand).reshape(n_rand, 9), u(n_rand, 4, 1.0)], axis=1)
    m = n_struct
    k_q, k_v, k_l = (np.asarray(k) for k in (K_Q, K_V, K_L))
    yaw = rng.uniform(-np.pi, np.pi, m)
    inverted = rng.random(m) < 0.5
    c, s = np.cos(yaw), np.sin(yaw)
    r_t = np.zeros((m, 3, 3))
    r_t[:, 0, 0], r_t[:, 0, 1], r_t[:, 1, 0], r_t[:, 1, 1], r_t[:, 2, 2] = c, -s, s, c, 1.0
    flip = np.diag([1.0, -1.0, -1.0])  # rot_x(pi)
    r_t[inverted] = r_t[inverted] @ flip
    near = np.einsum("nij,njk->nik", r_t, _small_rotations(rng, m, 0.5))  # body near the gate attitude
    r_b = np.where((rng.random(m) < 0.7)[:, None, None], near, _random_rotations(rng, m))
    r_bt = np.einsum("nji,njk->nik", r_t, r_b)
    d1 = rng.uniform(-2.0, 2.0, (m, 3)) * [1, 1, 0.5]
    d2 = d1 + rng.uniform(-2.0, 2.0, (m, 3)) * [1, 1, 0.5]
    v_q = rng.normal(0.0, 2.5, (m, 3))
    length = 0.4 * rng.uniform(0.8, 1.2, m)
    hang = np.where((rng.random(m) < 0.6)[:, None], [[0.0, 0.0, -1.0]], rng.normal(size=(m, 3)))
    x_lb = length[:, None] * hang / np.linalg.norm(hang, axis=1, keepdims=True)
    v_l = v_q + rng.normal(0.0, 1.0, (m, 3))
    a_prev = np.clip(rng.normal(0.0, 0.7, (m, 4)), -1.0, 1.0)
    struct = np.concatenate([d1 / k_q, d2 / k_q, v_q / k_v, r_bt.reshape(m, 9), x_lb / k_l, v_l / k_v,
                             r_t.reshape(m, 9), a_prev], axis=1)
    struct[: min(m, 8)] = 0.0  # all zeros
    struct[8: min(m, 16), :] = rng.choice([-10.0, 10.0], size=(min(m, 16) - min(m, 8), 37))
    obs[n_rand:] = struct
    return obs


def demo_policy(seed: int = 0, normalize_observations: bool = True):
    """``(NetworkConfig, PolicyParams)`` of an untrained ASTER-sized policy whose weights are
    widened so that its actions span ``(-1, 1)`` (saturating too) and whose observation
    statistics are not the identity: a non-trivial subject for parity checks and benchmarks."""
    import jax
    import jax.numpy as jnp

    from aster_jax.networks import NetworkConfig, make_networks

    net = NetworkConfig(normalize_observations=normalize_observations)
    key_init, key_out, key_mean, key_std = jax.random.split(jax.random.PRNGKey(seed), 4)
    params = make_networks(net).init(key_init)
    layers = dict(params.policy["params"])
    out = dict(layers["out"])
    out["kernel"] = 0.3 * jax.random.normal(key_out, out["kernel"].shape)  # ~N(0, 0.3^2 * 128) pre-tanh
    layers["out"] = out
    stats = params.obs_stats.replace(
        mean=0.3 * jax.random.normal(key_mean, (net.observation_size,)),
        std=jnp.exp(0.5 * jax.random.normal(key_std, (net.observation_size,))))
    return net, params.replace(policy={"params": layers}, obs_stats=stats)


# ============================================================================ the export
@dataclasses.dataclass(frozen=True)
class ExportResult:
    out_dir: Path
    files: dict[str, str]  # role -> file name in out_dir
    sidecar: dict
    max_abs_err: dict[str, float]  # "torch", "torchscript" (and "onnx") vs the JAX policy


def _versions() -> dict:
    import flax
    import jax

    from aster_jax import __version__

    out = {"aster_jax": __version__, "jax": jax.__version__, "flax": flax.__version__,
           "python": platform.python_version()}
    try:
        import torch

        out["torch"] = torch.__version__
    except ImportError:  # pragma: no cover - export needs torch anyway
        pass
    return out


def _sidecar(source: rundir.SavedPolicy, input_units: str, consts: dict, module, files: dict) -> dict:
    net = source.policy.network
    scale = observation_scale(input_units, consts["obs"])
    env, params, obs = consts["env"], consts["params"], consts["obs"]
    heading = _heading(obs)
    layout, start = [], 0
    entries = observation_layout(obs)
    for name, size, frame, unit, key, definition in entries:
        k = consts.get(key) if key else None
        layout.append({"name": name, "index": [start, start + size], "size": size, "frame": frame,
                       "unit": unit if input_units == "physical" or k is None else f"{unit} / {key}",
                       "env_scale": {"key": key, "value": list(k)} if k else None, "definition": definition,
                       "heading_turn": name in heading["turned_blocks"]})
        start += size
    progress = _training_progress(source)
    init = source.config.init_policy if source.config is not None else ""
    first_a = _first_action(params)
    conventions = _conventions(params)
    body = conventions["body"]["convention"]
    return {
        "format": "aster-jax-policy-export", "format_version": FORMAT_VERSION,
        "files": files,
        "module": {
            "torch_class": "aster_jax.export.TorchPolicy", "rebuild": "aster_jax.export.load_exported(DIR)",
            "torchscript": f"torch::jit::load(policy.ts); forward(obs float32 [B, {net.observation_size}] or "
                           f"[{net.observation_size}]) -> action [B, 4]; "
                           "method command(action) -> [T_N, wx, wy, wz]",
            "forward": "action = tanh(out(act(hidden.1(act(hidden.0((obs - obs_offset) / obs_scale))))))",
            "layer_map": {f"hidden_{i}": f"hidden.{i}" for i in range(len(net.hidden_sizes))} |
                         {"out": f"out (mean rows 0..{net.action_size - 1} of flax out)"},
        },
        "network": {"observation_size": net.observation_size, "action_size": net.action_size,
                    "hidden_sizes": list(net.hidden_sizes), "activation": net.activation,
                    "normalize_observations": net.normalize_observations},
        "observation": {
            "size": net.observation_size, "dtype": "float32", "input_units": input_units,
            "layout": layout, "vec_order": ob.VEC_ORDER,
            "scaling": {"k_q_m": list(consts["k_q"]), "k_v_m_s": list(consts["k_v"]),
                        "k_l_m": list(consts["k_l"]), "from": consts["from"],
                        "env_observation": "dx_q/k_q, v/k_v, x_l^B/k_l (rotations and a_prev unscaled)"
                                           + (", h_q/k_q[2]" if consts["obs_height"] else "")},
            "input_map": "x = (obs - obs_offset) / obs_scale, obs_offset = k * mean, obs_scale = k * std "
                         "(k: the scaling above for physical inputs, else 1; mean/std: the policy's running "
                         "statistics, 0/1 when not normalised)",
            "obs_offset": [float(v) for v in module.obs_offset], "obs_scale": [float(v) for v in module.obs_scale],
            "env_to_input": [float(v) for v in scale],
            "non_finite": "the env replaces NaN by 0 and +-inf by +-1e3 in its scaled observation; the module "
                          "does not check: feed finite values",
            "frame_labels": {"W": "world (conventions.world)", "H": "heading frame (heading_frame)",
                             "B": "body (conventions.body)", "T<-B": "rotation taking B coordinates to T (R_B^T)",
                             "W<-T": "rotation taking gate T coordinates to W (R_T^W)",
                             "H<-T": "rotation taking T coordinates to H (H^T R_T^W)", "-": "no frame"},
            "state": "x_q, v_q: quadrotor position (m) and velocity (m/s) in W; R_B^W its attitude "
                     "(conventions.attitude); x_l, v_l: payload position and velocity in W; wp1, wp2: the current "
                     "and next gate (waypoints); a_prev: below",
            "heading_frame": heading,
            "reveal": _reveal(obs),
            "height": {"used": bool(obs.height), "floor_z_m": float(env.episode.workspace_lo[2]),
                       "h_q": "z_q - floor_z_m (m): the quadrotor's height above the workspace floor, "
                              "env input h_q / k_z with k_z = k_q[2]" + ("" if obs.height else " (not in this "
                                                                        "policy's observation)"),
                       "from": "the run's env.episode.workspace_lo[2] (observation.HEIGHT_BLOCK)"},
            "a_prev": {"definition": "the action of the previous control step as the env applied it: "
                                     "clip(action, -1, 1) (NaN -> 0 first), the policy's output tanh(mean) itself",
                       "first": first_a,
                       "first_definition": "before the first action: dynamics.hover_action of the run's nominal "
                                           "DynamicsParams, [2 (m_q + m_l) g / T_max - 1, 0, 0, 0] (hover thrust, "
                                           "zero body rates); the env starts a hover start with it (for that "
                                           "episode's m_l; evaluation flies the nominal one), an HDSS seed with "
                                           "the seed's own action"},
        },
        "action": {
            "size": net.action_size, "range": [-1.0, 1.0],
            "layout": ["a_0: collective thrust", "a_1..a_3: body rates x, y, z (frame B)"],
            "T_cmd_N": "(clip(a_0, -1, 1) + 1) / 2 * T_max", "omega_cmd_rad_s": "clip(a_1:4, -1, 1) * omega_max",
            "T_max_N": float(module.t_max[0]), "omega_max_rad_s": [float(v) for v in module.omega_max],
            "constants_from": consts["from"],
            "previous_action": "feed this step's action as a_prev of the next observation",
            "frame": f"body rates about the body axes ({body}, conventions.body), rad/s",
            "thrust": "T_cmd is the total collective thrust of all rotors along +z_B (N), not normalised by the mass",
            "hover_action": first_a,
        },
        "control": {"rate_hz": consts["rate_hz"], "dt_s": 1.0 / consts["rate_hz"],
                    "loop": "each step: build obs from the state estimate and the previous action, "
                            "action = forward(obs), send command(action) to the rate controller",
                    "step_order": ["read the state (x_q, v_q, R_B^W, x_l, v_l)",
                                   "traversal test of the current gate between the previous step's x_q and this "
                                   "one (waypoints.traversal); if passed, advance the queue",
                                   "build obs (observation.layout) from the state, wp1, wp2 and a_prev",
                                   "action = forward(obs); a_prev = clip(action, -1, 1) for the next step",
                                   "send command(action), held for dt_s"]},
        "conventions": conventions,
        "waypoints": _waypoints(env),
        "workspace": _workspace(env),
        "dynamics": _dynamics(env, params),
        "source": {"path": str(source.folder), "kind": source.kind, "sha256": source.sha256(),
                   "iteration": progress["iteration"], "env_steps": progress["env_steps"],
                   "iteration_from": progress["from"],
                   "iteration_scope": "this run's own PPO iterations and env steps" + (
                       f"; its training started from init_policy {init!r}, whose steps are not counted" if init
                       else ""),
                   "sha256_method": "cd DIR && find . -type f -printf '%P\\n' | LC_ALL=C sort | xargs sha256sum "
                                    "| sha256sum",
                   "versions": source.versions if source.versions is not None else "not recorded by the checkpoint"},
        "exporter": _versions() | {"date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())},
    }


def _one_line(e: Exception) -> str:
    return " ".join(str(e).split())[:300]


def _max_err(a, b) -> float:
    return float(np.max(np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64))))


def export_policy(policy_path, out_dir, *, onnx: bool = False, check_samples: int = 2000,
                  input_units: str = "physical", seed: int = 0) -> ExportResult:
    """Write the files listed in the module docstring; refuse (``ExportError``) when the
    torch or TorchScript outputs differ from the JAX policy's by more than 1e-5."""
    torch = _import_torch()
    _check_options(onnx, check_samples, input_units)
    source = load_checkpoint(policy_path)
    consts = task_constants(source.config.env if source.config is not None else None)
    net = source.policy.network
    n_obs = consts["obs"].size
    if (net.observation_size, net.action_size) != (n_obs, ACTION_SIZE):
        raise NotAPolicyError(f"{source.folder}: a policy for {net.observation_size} observations and "
                              f"{net.action_size} actions, not the ASTER flight policy ({n_obs} -> 4) "
                              f"of its run's env config")
    out_dir = _out_folder(out_dir)
    scale = observation_scale(input_units, consts["obs"])
    module = torch_policy(net, source.policy.params, obs_scale=scale, t_max=consts["T_max"],
                          omega_max=consts["omega_max"])

    files = {"state_dict": "policy.pt", "torchscript": "policy.ts", "sidecar": "policy.json",
             "check_observations": "check_observations.f32", "check_actions": "check_actions.f32",
             "onnx": "policy.onnx" if onnx else None}
    sidecar = _sidecar(source, input_units, consts, module, files)
    torch.save(module.state_dict(), out_dir / files["state_dict"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        scripted = torch.jit.script(module)
    _save_script(scripted, out_dir / files["torchscript"], sidecar)  # parity checks this file first

    errs = _parity(source, module, sidecar, out_dir, files, scale, check_samples, seed, consts["obs_height"])
    sidecar["parity"] = {"samples": check_samples, "tolerance": PARITY_TOLERANCE,
                         "max_abs_err": errs, "check_files": "float32 little-endian row-major, "
                         f"[{check_samples}, {n_obs}] module inputs and [{check_samples}, 4] JAX actions"}
    sidecar["sha256"] = {role: rundir.file_sha256(out_dir / name) for role, name in files.items()
                         if name and role not in ("sidecar", "torchscript")}
    sidecar["embedded"] = {
        "file": files["torchscript"], "extra_file": EMBEDDED_NAME,
        "content": "this sidecar, identical except sha256.torchscript (policy.ts cannot hold its own sha256; "
                   "policy.json has no sha256 of itself either)",
        "read": f"C++: torch::jit::ExtraFilesMap extra{{{{\"{EMBEDDED_NAME}\", \"\"}}}}; torch::jit::load(path, "
                f"device, extra); Python: extra = {{\"{EMBEDDED_NAME}\": \"\"}}; torch.jit.load(path, "
                "_extra_files=extra)"}
    # The final policy.ts carries the final sidecar (less its own sha256); it is re-checked.
    _save_script(scripted, out_dir / files["torchscript"], sidecar)
    final_ts = _torchscript_err(out_dir / files["torchscript"], out_dir, files, n_obs)
    if not np.isclose(final_ts, errs["torchscript"], rtol=0.0, atol=0.0, equal_nan=True):
        raise ExportError(f"the re-saved {files['torchscript']} gives other actions than the checked one "
                          f"({final_ts} vs {errs['torchscript']}; files left in {out_dir})")
    sidecar["sha256"]["torchscript"] = rundir.file_sha256(out_dir / files["torchscript"])
    (out_dir / files["sidecar"]).write_text(json.dumps(sidecar, indent=2) + "\n")
    bad = {k: v for k, v in errs.items() if not v <= PARITY_TOLERANCE}
    if bad:
        raise ExportError(f"parity check failed: max |action - jax action| {bad} > {PARITY_TOLERANCE} "
                          f"(files left in {out_dir} for inspection)")
    return ExportResult(out_dir, {k: v for k, v in files.items() if v}, sidecar, errs)


def _save_script(scripted, path: Path, sidecar: dict) -> None:
    scripted.save(str(path), _extra_files={EMBEDDED_NAME: json.dumps(sidecar, indent=2) + "\n"})


def _torchscript_err(path: Path, out_dir: Path, files: dict, n_obs: int) -> float:
    """Max |action - JAX action| of the TorchScript file on the written check files."""
    torch = _import_torch()
    inputs = np.fromfile(out_dir / files["check_observations"], "<f4").reshape(-1, n_obs)
    actions = np.fromfile(out_dir / files["check_actions"], "<f4").reshape(-1, ACTION_SIZE)
    with torch.no_grad():
        return _max_err(_load_script(path)(torch.from_numpy(inputs)), actions)


def _check_options(onnx: bool, check_samples: int, input_units: str) -> None:
    if onnx:
        import importlib.util

        if importlib.util.find_spec("onnx") is None:
            raise MissingDependencyError("--onnx needs the 'onnx' package (pip install onnx); "
                                         "the torch and TorchScript files do not")
    if check_samples < 1:
        raise ExportError(f"check_samples must be positive, got {check_samples}")
    observation_scale(input_units)  # validates


def _out_folder(out_dir) -> Path:
    """``out_dir`` created, or a one-line ``ExportError`` (a file there, no permission, ...)."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ExportError(f"--out {out_dir} is a file")
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ExportError(f"--out {out_dir}: cannot create the folder ({e.strerror or e})") from None
    return out_dir


def _parity(source, module, sidecar, out_dir: Path, files: dict, scale, n: int, seed: int, obs_height: bool) -> dict:
    """Max |action - JAX action| of the files as written (reloaded) on ``n`` check
    observations, which are written with the JAX actions as the check files."""
    torch = _import_torch()
    env_obs = sample_observations(n, seed, obs_height)
    inputs = (env_obs * scale).astype(np.float32)
    jax_actions = np.asarray(source.policy(env_obs), np.float32)
    with torch.no_grad():
        x = torch.from_numpy(inputs)
        errs = {"torch": _max_err(_load_state_dict(out_dir / files["state_dict"], sidecar["network"])(x),
                                  jax_actions),
                "torchscript": _max_err(_load_script(out_dir / files["torchscript"])(x), jax_actions)}
    if files.get("onnx"):
        errs["onnx"] = _export_onnx(module, out_dir / files["onnx"], inputs, jax_actions)
    inputs.astype("<f4").tofile(out_dir / files["check_observations"])
    jax_actions.astype("<f4").tofile(out_dir / files["check_actions"])
    return errs


def _export_onnx(module, path: Path, inputs: np.ndarray, jax_actions: np.ndarray) -> float:
    torch = _import_torch()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            # The TorchScript-based exporter needs only ``onnx`` (the default one also onnxscript).
            torch.onnx.export(module, (torch.zeros(1, module.observation_size),), str(path), input_names=["obs"],
                              output_names=["action"], dynamic_axes={"obs": {0: "batch"}, "action": {0: "batch"}},
                              dynamo=False)
    except (ImportError, torch.onnx.OnnxExporterError) as e:
        raise MissingDependencyError(f"ONNX export failed: {_one_line(e)}") from None
    try:
        import onnxruntime
    except ImportError:
        return float("nan")  # written, not checked (no onnxruntime)
    sess = onnxruntime.InferenceSession(str(path))
    return _max_err(sess.run(None, {"obs": inputs})[0], jax_actions)
