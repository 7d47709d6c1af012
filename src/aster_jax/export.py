"""Deployment: convert a trained policy to torch for the flight computer (paper: LibTorch, 100 Hz).

Owns the converter (flax ``Dense`` -> ``torch.nn.Linear``, ``weight = kernel.T``), the torch
module ``TorchPolicy`` and the exported files (``export_policy``, what ``aster-jax export``
runs). It must not train, step the environment or change a checkpoint. torch is imported lazily: the package imports without it
(``pip install 'aster-jax[export]'``).

``export_policy(POLICY, DIR)`` writes::

    DIR/policy.pt                 torch state_dict of TorchPolicy (rebuild: load_exported(DIR))
    DIR/policy.ts                 TorchScript module for ``torch::jit::load`` (LibTorch); the
                                  sidecar is embedded as the extra file ``aster_policy.json``
    DIR/policy.json               sidecar: observation layout, scaling, action mapping, control
                                  rate, source checkpoint versions and sha256, parity figures
    DIR/check_observations.f32    N x 37 float32 (little-endian, row-major): module inputs
    DIR/check_actions.f32         N x 4 float32: the JAX policy's actions for them
    DIR/policy.onnx               only with ``onnx=True`` (needs the ``onnx`` package)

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
    return {"obs": env.obs, "k_q": env.obs.k_q, "k_z": (env.obs.k_q[2],), "k_v": env.obs.k_v, "k_l": env.obs.k_l,
            "T_max": float(params.T_max), "omega_max": [float(v) for v in params.omega_max],
            "rate_hz": 1.0 / float(params.dt), "obs_frame": env.obs.frame, "obs_height": env.obs.height,
            "from": "the run's config (env.obs.k_q, k_v, k_l, env.dynamics over DynamicsParams.nominal())"
                    if recorded else "defaults: paper Table I, DynamicsParams.nominal() (the run recorded no env config)"}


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
    layout, start = [], 0
    entries = observation_layout(consts["obs"])
    for name, size, frame, unit, key, definition in entries:
        k = consts.get(key) if key else None
        layout.append({"name": name, "index": [start, start + size], "size": size, "frame": frame,
                       "unit": unit if input_units == "physical" or k is None else f"{unit} / {key}",
                       "env_scale": {"key": key, "value": list(k)} if k else None, "definition": definition})
        start += size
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
        },
        "action": {
            "size": net.action_size, "range": [-1.0, 1.0],
            "layout": ["a_0: collective thrust", "a_1..a_3: body rates x, y, z (frame B)"],
            "T_cmd_N": "(clip(a_0, -1, 1) + 1) / 2 * T_max", "omega_cmd_rad_s": "clip(a_1:4, -1, 1) * omega_max",
            "T_max_N": float(module.t_max[0]), "omega_max_rad_s": [float(v) for v in module.omega_max],
            "constants_from": consts["from"],
            "previous_action": "feed this step's action as a_prev of the next observation",
        },
        "control": {"rate_hz": consts["rate_hz"], "dt_s": 1.0 / consts["rate_hz"],
                    "loop": "each step: build obs from the state estimate and the previous action, "
                            "action = forward(obs), send command(action) to the rate controller"},
        "source": {"path": str(source.folder), "kind": source.kind, "sha256": source.sha256(),
                   "iteration": (source.meta or {}).get("iteration"), "env_steps": (source.meta or {}).get("env_steps"),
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
        scripted.save(str(out_dir / files["torchscript"]), _extra_files={"aster_policy.json": json.dumps(sidecar)})

    errs = _parity(source, module, sidecar, out_dir, files, scale, check_samples, seed, consts["obs_height"])
    sidecar["parity"] = {"samples": check_samples, "tolerance": PARITY_TOLERANCE,
                         "max_abs_err": errs, "check_files": "float32 little-endian row-major, "
                         f"[{check_samples}, {n_obs}] module inputs and [{check_samples}, 4] JAX actions"}
    sidecar["sha256"] = {role: rundir.file_sha256(out_dir / name) for role, name in files.items()
                         if name and role != "sidecar"}
    (out_dir / files["sidecar"]).write_text(json.dumps(sidecar, indent=2) + "\n")
    bad = {k: v for k, v in errs.items() if not v <= PARITY_TOLERANCE}
    if bad:
        raise ExportError(f"parity check failed: max |action - jax action| {bad} > {PARITY_TOLERANCE} "
                          f"(files left in {out_dir} for inspection)")
    return ExportResult(out_dir, {k: v for k, v in files.items() if v}, sidecar, errs)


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
