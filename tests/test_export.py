"""Deployment export: torch / TorchScript parity with the JAX policy, the sidecar, the errors,
and the C++ (LibTorch) check. Parity is asserted to 1e-5 on 10,000 observations. The sidecar
is enough to port the observation: a NumPy flight computer that reads only policy.json
rebuilds the observations of a recorded flight of the shipped policy (tests/data,
``record_flight``) to 1e-5."""

import dataclasses
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch

from aster_jax import cli, export, rundir
from aster_jax.config import ConfigError, EnvConfig, EpisodeConfig, TrainConfig, TraversalConfig, to_dict
from aster_jax.dynamics import DynamicsParams
from aster_jax.networks import NetworkConfig, make_networks, widen_observation
from aster_jax.observation import ObservationConfig

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "results" / "policy"
FLIGHT = Path(__file__).resolve().parent / "data" / "shipped_policy_flight.npz"
TOL = 1e-5
pytestmark = pytest.mark.filterwarnings("ignore:`torch.jit:DeprecationWarning")


@pytest.fixture(scope="module")
def demo():
    """(network, params, jitted deterministic action) of a widened random policy."""
    net, params = export.demo_policy(seed=3)
    act = jax.jit(make_networks(net).deterministic_action)
    return net, params, lambda obs: np.asarray(act(params, jnp.asarray(obs, jnp.float32)))


@pytest.fixture(scope="module")
def exported(tmp_path_factory, demo):
    """A demo policy saved like a finished run (RUN/policy) and exported with the CLI
    (``aster-jax export RUN --out DIR``)."""
    run = tmp_path_factory.mktemp("run")
    rundir.save_policy(run / "policy", demo[0], demo[1])
    out = tmp_path_factory.mktemp("export")
    assert cli.main(["export", str(run), "--out", str(out)]) == 0
    return run, out


@pytest.fixture(scope="module")
def shipped(tmp_path_factory):
    """The shipped policy (results/policy: 38 observations, heading frame) exported, and its
    sidecar as parsed from the TEXT of policy.json."""
    out = tmp_path_factory.mktemp("shipped")
    result = export.export_policy(SHIPPED, out, check_samples=256)
    return result, json.loads((out / "policy.json").read_text())


@pytest.fixture(scope="module")
def rollout(demo):
    """5,000 observations of AsterEnv rollouts (50 envs x 100 steps, the demo policy plus
    noise, auto-resets from fresh HDSS/hover seeds; one round of two HDSS candidates, which
    compiles in two thirds of the default's time) and the last step's state."""
    from aster_jax.config import EnvConfig
    from aster_jax.env import AsterEnv
    from aster_jax.hdss import HDSSConfig

    net, params, _ = demo
    nets, env = make_networks(net), AsterEnv(EnvConfig(hdss=HDSSConfig(n_candidates=2)))

    def run(params, key):  # params as an argument: the compiled program is cached across runs
        key_reset, key_noise = jax.random.split(key)
        state = jax.vmap(env.reset)(jax.random.split(key_reset, 50))

        def body(state, key_step):
            a = nets.deterministic_action(params, state.obs)
            a = jnp.clip(a + 0.3 * jax.random.normal(key_step, a.shape), -1.0, 1.0)
            return jax.vmap(env.step)(state, a), state.obs

        last, obs = jax.lax.scan(body, state, jax.random.split(key_noise, 100))
        return obs.reshape(-1, obs.shape[-1]), last

    obs, last = jax.jit(run)(params, jax.random.PRNGKey(7))
    return np.asarray(obs), jax.device_get(last)


def _float64_reference(net, params, obs):
    """The deterministic action in float64 NumPy, straight from the flax parameters: an
    independent check of both the JAX and the torch side (normalise, tanh MLP, tanh(mean))."""
    x = np.asarray(obs, np.float64)
    if net.normalize_observations:
        x = (x - np.asarray(params.obs_stats.mean, np.float64)) / np.asarray(params.obs_stats.std, np.float64)
    layers = params.policy["params"]
    for i in range(len(net.hidden_sizes)):
        x = np.tanh(x @ np.asarray(layers[f"hidden_{i}"]["kernel"], np.float64)
                    + np.asarray(layers[f"hidden_{i}"]["bias"], np.float64))
    out = x @ np.asarray(layers["out"]["kernel"], np.float64) + np.asarray(layers["out"]["bias"], np.float64)
    return np.tanh(out[:, :net.action_size])


def _torch(module, inputs):
    with torch.no_grad():
        return module(torch.from_numpy(np.asarray(inputs, np.float32))).numpy()


# ----------------------------------------------------------------------------- parity
def test_torch_and_torchscript_match_jax_to_1e5_on_10000_sampled_observations(demo, tmp_path):
    net, params, jax_act = demo
    obs = export.sample_observations(10_000, seed=11)
    expected = jax_act(obs)
    assert expected.std() > 0.3 and np.mean(np.abs(expected) > 0.99) > 0.01  # a non-trivial policy
    # Each side against float64 first, so that a failure says which one drifted.
    reference = _float64_reference(net, params, obs)
    np.testing.assert_allclose(expected, reference, rtol=0, atol=TOL, err_msg="JAX vs float64")
    module = export.torch_policy(net, params, obs_scale=np.ones(37, np.float32))  # env-scaled input
    np.testing.assert_allclose(_torch(module, obs), reference, rtol=0, atol=TOL, err_msg="torch vs float64")
    np.testing.assert_allclose(_torch(module, obs), expected, rtol=0, atol=TOL)
    scripted = torch.jit.script(module)
    scripted.save(str(tmp_path / "p.ts"))
    np.testing.assert_allclose(_torch(torch.jit.load(str(tmp_path / "p.ts")), obs), expected, rtol=0, atol=TOL)
    # One observation at a time (the control loop) gives the same actions.
    single = np.stack([_torch(scripted, o) for o in obs[:200]])
    np.testing.assert_allclose(single, expected[:200], rtol=0, atol=TOL)


def test_physical_input_folds_k_scaling_into_the_module(demo):
    net, params, jax_act = demo
    obs = export.sample_observations(2000, seed=5)
    k = export.observation_scale("physical")
    np.testing.assert_array_equal(k[:9], [4, 4, 3, 4, 4, 3, 5, 5, 5])
    np.testing.assert_array_equal(k[18:24], [0.5, 0.5, 0.5, 5, 5, 5])
    np.testing.assert_array_equal(np.r_[k[9:18], k[24:]], np.ones(22))
    cfg = EnvConfig()
    assert (export.K_Q, export.K_V, export.K_L) == (cfg.obs.k_q, cfg.obs.k_v, cfg.obs.k_l)  # in sync with the env
    consts = export.task_constants(None)
    assert consts["T_max"] == pytest.approx(float(cfg.dynamics_params().T_max)) and consts["rate_hz"] == 100.0
    module = export.torch_policy(net, params)  # default: physical units (m, m/s)
    np.testing.assert_allclose(_torch(module, obs * k), jax_act(obs), rtol=0, atol=TOL)


@pytest.mark.slow
def test_parity_on_10000_observations_half_from_env_rollouts(demo, rollout, exported):
    """~35 s with a warm compilation cache (the env's rollout compiles; ~2.5 min cold)."""
    _, _, jax_act = demo
    env_obs = np.concatenate([rollout[0], export.sample_observations(5000, seed=2)])
    assert env_obs.shape == (10_000, 37) and np.isfinite(env_obs).all()
    expected = jax_act(env_obs)
    inputs = env_obs * export.observation_scale("physical")
    err_pt = np.abs(_torch(export.load_exported(exported[1]), inputs) - expected).max()
    err_ts = np.abs(_torch(export.load_exported(exported[1], scripted=True), inputs) - expected).max()
    assert err_pt <= TOL and err_ts <= TOL, (err_pt, err_ts)


@pytest.mark.slow
def test_sidecar_layout_reproduces_the_env_observation(exported, rollout):
    """Rebuild the env's observation from its physical state with the sidecar's layout (indices,
    row-major vec, scaling) and compare with what the env emitted (the rollout's last
    observations) and with ``env.observe`` of the same states."""
    from aster_jax import so3
    from aster_jax.env import observe

    side = json.loads((exported[1] / "policy.json").read_text())
    last = rollout[1]
    ps = last.pipeline_state
    quat = np.asarray(ps.sys.quat)
    R = np.asarray(jax.vmap(so3.quat_to_rot)(jnp.asarray(quat)))
    x_q, v_q, x_l, v_l = (np.asarray(getattr(ps.sys, f)) for f in ("x_q", "v_q", "x_l", "v_l"))
    physical = _physical_blocks(R, x_q, v_q, x_l, v_l, np.asarray(ps.wp_pos), np.asarray(ps.wp_rot),
                                np.asarray(ps.prev_action))  # the paper's 37 values: no height
    built = np.zeros((x_q.shape[0], 37))
    for block in side["observation"]["layout"]:
        lo, hi = block["index"]
        built[:, lo:hi] = physical[block["name"]].reshape(-1, hi - lo)  # C order: row-major
    env_obs = np.asarray(last.obs)
    np.testing.assert_allclose(built / side["observation"]["env_to_input"], env_obs, rtol=1e-5, atol=1e-5)
    observed = np.asarray(jax.vmap(lambda s: observe(EnvConfig(), s))(ps))
    np.testing.assert_allclose(built / side["observation"]["env_to_input"], observed, rtol=1e-5, atol=1e-5)
    # Column-major would not match: the rotation blocks are not symmetric.
    assert np.abs(np.einsum("nij->nji", physical["R_T^W"]).reshape(-1, 9) - env_obs[:, 24:33]).max() > 0.1


def _physical_blocks(R, x_q, v_q, x_l, v_l, wp_pos, wp_rot, a_prev, z_lo=None):
    """Every observation block by its export name, unscaled, each in its own frame (world
    vectors in W; rotations as (n, 3, 3) matrices): R (n, 3, 3) body to world, wp_pos (n, 2, 3)
    and wp_rot (n, 2, 3, 3) the next two gates, z_lo the workspace floor (m; None: no height
    block). Written from the paper's definitions, not from ``observation.py``."""
    R_T = wp_rot[:, 0]
    blocks = {
        "dx_q1": wp_pos[:, 0] - x_q, "dx_q2": wp_pos[:, 1] - x_q, "v_q": v_q, "v_l": v_l,
        "R_B^T": np.einsum("nji,njk->nik", R_T, R), "x_l^B": np.einsum("nji,nj->ni", R, x_l - x_q),
        "R_T^W": R_T, "a_prev": a_prev}
    if z_lo is not None:
        blocks["h_q"] = (x_q[:, 2] - z_lo)[:, None]
    return blocks


def _random_rotations(rng, n):
    """``(quat (n, 4) as (w, x, y, z), R (n, 3, 3))``: uniform random rotations, R from the
    quaternion by the textbook formula (NumPy, independent of ``so3``)."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return q, np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], 1)


@pytest.mark.parametrize("obs_frame,obs_height,reveal", [
    ("world", False, None), ("world", True, None), ("heading", False, None), ("heading", True, None),
    ("heading", False, 1.5), ("world", True, 1.5)])
def test_every_layout_rebuilds_the_env_observation(obs_frame, obs_height, reveal):
    """For the observation variants (world/heading frame, with or without the height: 37, 38
    values, with or without the late reveal of inverted gates), rebuild the env's observation
    (``env.observe`` of random physical states, and ``observation.observe`` of the same
    quantities) with nothing but the export layout: its names, sizes and order, its frame
    labels read as written (``H``/``H<-.`` = turned by H^T, H = rot_z(psi) of x_T's horizontal
    part, computed here in NumPy), row-major rotations and ``observation_scale``'s divisors,
    and the sidecar's reveal rule (an inverted current gate farther than its distance, the
    body upright: R_T^W rot_x(pi) in its place). The layout is observation.py's; this is where
    the sidecar's description of it must agree with what the env computes."""
    from aster_jax import observation as ob
    from aster_jax.dynamics import SystemState
    from aster_jax.env import AsterState, observe

    cfg = EnvConfig(obs=ObservationConfig(frame=obs_frame, height=obs_height, reveal_distance=reveal))
    n, rng = 64, np.random.default_rng(5)
    quat, R = _random_rotations(rng, n)
    _, wp_rot = _random_rotations(rng, 2 * n)
    wp_rot = wp_rot.reshape(n, 2, 3, 3)
    x_q = rng.uniform(-3, 3, (n, 3)) + [0, 0, 4.0]
    x_l, v_q, v_l = x_q + rng.uniform(-0.5, 0.5, (n, 3)), rng.normal(size=(n, 3)) * 3, rng.normal(size=(n, 3)) * 3
    wp_pos, a_prev = rng.uniform(-4, 4, (n, 2, 3)), rng.uniform(-1, 1, (n, 4))
    wp_pos[:16, 0] = x_q[:16] + rng.uniform(-0.8, 0.8, (16, 3))  # some current gates within 1.5 m
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    sys = SystemState(x_q=f32(x_q), v_q=f32(v_q), quat=f32(quat), omega=f32(np.zeros((n, 3))),
                      thrust=f32(np.zeros(n)), x_l=f32(x_l), v_l=f32(v_l), taut=jnp.ones(n, bool),
                      tension=f32(np.zeros(n)))
    state = AsterState(sys=sys, params=None, wp_pos=f32(wp_pos), wp_rot=f32(wp_rot), n_traversed=None,
                       prev_action=f32(a_prev), t=None, t_limit=None, t_wp=None, rng=None, is_hdss=None)
    env_obs = np.asarray(jax.vmap(lambda s: observe(cfg, s))(state))
    assert env_obs.shape == (n, cfg.observation_size)
    z_lo = cfg.episode.workspace_lo[2]
    # observation.observe of the same quantities, R_B from the textbook formula (not so3)
    obs_direct = np.asarray(jax.vmap(lambda *q: ob.observe(cfg.obs, ob.Quantities(*q, z_floor=z_lo)))(
        *map(f32, (x_q, v_q, R, x_l, v_l, wp_pos, wp_rot, a_prev))))

    rule = export._reveal(cfg.obs)
    assert rule["used"] == (reveal is not None)
    shown = wp_rot.copy()
    if rule["used"]:  # the sidecar's rule, in NumPy
        hide = (wp_rot[:, 0, 2, 2] < 0) & (R[:, 2, 2] > 0) & (np.linalg.norm(wp_pos[:, 0] - x_q, axis=1)
                                                                > rule["distance_m"])
        shown[hide, 0] = wp_rot[hide, 0] @ np.diag([1.0, -1.0, -1.0])
        assert 8 <= hide.sum() <= n - 8  # the check can fail: both cases occur
    physical = _physical_blocks(R, x_q, v_q, x_l, v_l, wp_pos, shown, a_prev, z_lo=z_lo)
    R_T = physical["R_T^W"]
    psi = np.arctan2(R_T[:, 1, 0], R_T[:, 0, 0])
    c, s = np.cos(psi), np.sin(psi)
    H = np.zeros((n, 3, 3))
    H[:, 0, 0], H[:, 0, 1], H[:, 1, 0], H[:, 1, 1], H[:, 2, 2] = c, -s, s, c, 1.0
    layout = export.observation_layout(cfg.obs)
    assert sum(size for _, size, *_ in layout) == cfg.observation_size
    built, lo = np.zeros((n, cfg.observation_size)), 0
    for name, size, frame, *_ in layout:
        value = physical[name]
        if frame.startswith("H"):
            value = np.einsum("nji,nj...->ni...", H, value)
        built[:, lo:lo + size] = value.reshape(n, size)  # C order: row-major
        lo += size
    scale = export.observation_scale("physical", cfg.obs)
    np.testing.assert_allclose(built / scale, env_obs, rtol=1e-5, atol=2e-5)
    np.testing.assert_allclose(built / scale, obs_direct, rtol=1e-5, atol=2e-5)
    if obs_frame == "heading":  # the check can fail: the world-frame vectors differ
        assert np.abs(physical["dx_q1"] / export.K_Q - env_obs[:, :3]).max() > 0.1
    if rule["used"]:  # ... and without the reveal the hidden rows, and only they, differ
        plain = dataclasses.replace(cfg, obs=dataclasses.replace(cfg.obs, reveal_distance=None))
        plain_obs = np.asarray(jax.vmap(lambda s: observe(plain, s))(state))
        assert np.abs(plain_obs[hide] - env_obs[hide]).max(axis=1).min() > 0.1
        np.testing.assert_array_equal(plain_obs[~hide], env_obs[~hide])


# ----------------------------------------------------------------------------- porting from the sidecar alone
def record_flight(path=FLIGHT, n_steps: int = 190) -> None:
    """Write the recorded flight of tests/data: the shipped policy flying the named track
    single_loop (upright, inverted, upright gate) from its hover start in the evaluation env
    (``evaluate.eval_env_config`` of the run's env: nominal parameters), one row per control
    step t: the raw state at t, the env's queue and observation at t, the policy's action at t;
    and the track's gates as the track file gives them (position, yaw_deg, inverted).
    Regenerate with ``python tests/test_export.py --record-flight``."""
    from aster_jax import evaluate, tracks
    from aster_jax.env import AsterEnv

    saved = rundir.open_policy(SHIPPED)
    track_file = tracks.TRACK_DIR / "single_loop.json"
    track = tracks.load_track(track_file)
    env = AsterEnv(evaluate.eval_env_config(saved.env_config, tracks=[track]), track=track)
    step, st = jax.jit(env.step), jax.jit(env.reset)(jax.random.PRNGKey(0))
    rec = {k: [] for k in ("x_q", "v_q", "quat", "x_l", "v_l", "prev_action", "n_traversed", "wp_pos", "wp_rot",
                           "obs", "action")}
    for _ in range(n_steps):
        ps, a = st.pipeline_state, saved.policy(st.obs)
        for k in ("x_q", "v_q", "quat", "x_l", "v_l"):
            rec[k].append(np.asarray(getattr(ps.sys, k)))
        for k in ("prev_action", "n_traversed", "wp_pos", "wp_rot"):
            rec[k].append(np.asarray(getattr(ps, k)))
        rec["obs"].append(np.asarray(st.obs))
        rec["action"].append(np.asarray(a))
        st = step(st, a)
        if bool(st.done):
            break
    gates = json.loads(track_file.read_text())["waypoints"]
    about = {"what": "the shipped policy (results/policy) flying single_loop from its hover start; row t: the state "
                     "at t, the env's observation at t, the policy's action at t",
             "written_by": "tests/test_export.py: record_flight", "steps": len(rec["obs"])}
    np.savez_compressed(path, **{k: np.stack(v) for k, v in rec.items()},
                        gate_pos=np.array([g["pos"] for g in gates], float),
                        gate_yaw_deg=np.array([g["yaw_deg"] for g in gates], float),
                        gate_inverted=np.array([g["inverted"] for g in gates], bool), about=np.array(json.dumps(about)))


def _port_rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _port_gate_rot(side, yaw, inverted):
    """R_T^W as the sidecar's waypoints.gate_frame writes it: rot_z(yaw), @ rot_x(pi) inverted."""
    frame = side["waypoints"]["gate_frame"]
    assert frame["R_T^W"].startswith("upright: rot_z(yaw); inverted: rot_z(yaw) @ rot_x(pi)")
    return _port_rot_z(yaw) @ (np.diag([1.0, -1.0, -1.0]) if inverted else np.eye(3))


def _port_quat_to_rot(side, q):
    """R_B^W of a quaternion in the sidecar's order (Hamilton, body to world), textbook formula."""
    order = side["conventions"]["attitude"]["quaternion"]["order"]
    w, x, y, z = (q[..., order.index(c)] for c in "wxyz")
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def _port_observation(side, x_q, v_q, R_B, x_l, v_l, wp1, R_T1, wp2, a_prev):
    """One module input (physical units) built from the sidecar as a flight computer would:
    block values by the layout's names and definitions, turned into the heading frame where the
    block says ``heading_turn``, flattened row-major, the height above the sidecar's floor."""
    obs = side["observation"]
    assert obs["vec_order"].startswith("row-major") and obs["input_units"] == "physical"
    psi = np.arctan2(R_T1[1, 0], R_T1[0, 0])  # observation.heading_frame.H
    H = _port_rot_z(psi)
    values = {"dx_q1": wp1 - x_q, "dx_q2": wp2 - x_q, "v_q": v_q, "R_B^T": R_T1.T @ R_B, "x_l^B": R_B.T @ (x_l - x_q),
              "v_l": v_l, "R_T^W": R_T1, "a_prev": a_prev, "h_q": np.array([x_q[2] - obs["height"]["floor_z_m"]])}
    out = np.zeros(obs["size"])
    for block in obs["layout"]:
        v = values[block["name"]]
        if block["heading_turn"]:
            v = H.T @ v
        lo, hi = block["index"]
        out[lo:hi] = v.reshape(-1)  # C order = row-major
    return out


def _port_traversed(side, x_prev, x_new, R_B, p_wp, R_T):
    """The sidecar's traversal test of one step (waypoints.traversal)."""
    t = side["waypoints"]["traversal"]
    x_t = R_T[:, 0]
    crossed = np.dot(x_prev - p_wp, x_t) <= 0.0 and np.dot(x_new - p_wp, x_t) > 0.0
    theta = np.arccos(np.clip((np.trace(R_T.T @ R_B) - 1.0) / 2.0, -1.0, 1.0))
    return bool(crossed and np.linalg.norm(x_new - p_wp) < t["L_m"] and theta < t["eps_theta_rad"])


def _port_flight(side, f, inverted):
    """Fly the recorded states through the sidecar's rules: ``(module inputs (n, size), gate
    index (n,))``. Gates from the track's positions, yaws and ``inverted`` flags; the gate
    switches by the traversal test; a_prev the documented first one, then the clipped action."""
    gates = [(p, _port_gate_rot(side, np.radians(y), inv)) for p, y, inv in zip(f["gate_pos"], f["gate_yaw_deg"],
                                                                                  inverted)]
    R_B = _port_quat_to_rot(side, f["quat"])
    a_prev, i, built, queue = np.asarray(side["observation"]["a_prev"]["first"]), 0, [], []
    for t in range(f["obs"].shape[0]):
        if t > 0:
            i += _port_traversed(side, f["x_q"][t - 1], f["x_q"][t], R_B[t], *gates[i])
            a_prev = np.clip(f["action"][t - 1], -1.0, 1.0)
        (p1, R1), (p2, _) = gates[i], gates[min(i + 1, len(gates) - 1)]  # waypoints.next: the last one repeats
        built.append(_port_observation(side, f["x_q"][t], f["v_q"][t], R_B[t], f["x_l"][t], f["v_l"][t],
                                       p1, R1, p2, a_prev))
        queue.append(i)
    return np.stack(built), np.asarray(queue)


def test_sidecar_text_alone_rebuilds_the_observations_of_a_recorded_flight(shipped):
    """The shipped policy's recorded flight of single_loop (tests/data, 190 steps, three gates:
    upright, inverted, upright): from the parsed policy.json and the raw state only (positions,
    velocities, quaternion, the track's gate positions, yaws and inverted flags, the actions
    sent), a NumPy flight computer builds R_B^W and R_T^W, switches gates by the documented
    traversal test, starts a_prev at the documented hover action and rebuilds every observation
    to 1e-5 of the env's; the exported module then gives the recorded actions."""
    import copy

    from aster_jax.dynamics import SystemState
    from aster_jax.env import AsterState, observe

    result, side = shipped
    raw = dict(np.load(FLIGHT))
    n = raw["obs"].shape[0]
    f = {k: np.asarray(v, np.float64) for k, v in raw.items() if k not in ("about", "gate_inverted")}
    # The data file is still what the env computes (else regenerate it: record_flight).
    cfg = rundir.read_config(SHIPPED).env
    z = lambda *shape: np.zeros((n,) + shape, np.float32)  # noqa: E731
    sys_state = SystemState(x_q=raw["x_q"], v_q=raw["v_q"], quat=raw["quat"], omega=z(3), thrust=z(), x_l=raw["x_l"],
                            v_l=raw["v_l"], taut=np.ones(n, bool), tension=z())
    state = AsterState(sys=sys_state, params=None, wp_pos=raw["wp_pos"], wp_rot=raw["wp_rot"], n_traversed=None,
                       prev_action=raw["prev_action"], t=None, t_limit=None, t_wp=None, rng=None, is_hdss=None)
    np.testing.assert_allclose(np.asarray(jax.jit(jax.vmap(lambda s: observe(cfg, s)))(state)), raw["obs"], atol=2e-6)
    assert np.array_equal(np.unique(raw["n_traversed"]), [0, 1, 2])  # two gates passed, the last one current

    # The conventions, checked on their own worked examples.
    att = side["conventions"]["attitude"]["quaternion"]["example"]
    np.testing.assert_allclose(_port_quat_to_rot(side, np.asarray(att["quat_wxyz"])), att["R_B^W"], atol=1e-6)
    for ex in side["waypoints"]["gate_frame"]["examples"]:
        np.testing.assert_allclose(_port_gate_rot(side, ex["yaw_rad"], ex["inverted"]), ex["R_T^W"], atol=1e-6)

    built, queue = _port_flight(side, f, raw["gate_inverted"])
    np.testing.assert_array_equal(queue, raw["n_traversed"])  # the same gate switches as the env's
    np.testing.assert_allclose(built, f["obs"] * side["observation"]["env_to_input"], rtol=0, atol=TOL)
    k = np.concatenate([b["env_scale"]["value"] if b["env_scale"] else [1.0] * b["size"]
                        for b in side["observation"]["layout"]])
    np.testing.assert_allclose(built / k, f["obs"], rtol=0, atol=TOL)  # the env's scaled observation
    np.testing.assert_array_equal(built[queue == 2, 3:6], built[queue == 2, 0:3])  # last gate: dx_q2 = dx_q1

    # Each documented rule matters: got wrong, the observation differs.
    def error(side_variant, inverted=raw["gate_inverted"]):
        return np.abs(_port_flight(side_variant, f, inverted)[0] - built).max()

    variants = {"no heading turn": lambda s: [b.update(heading_turn=False) for b in s["observation"]["layout"]],
                "floor at 0": lambda s: s["observation"]["height"].update(floor_z_m=0.0),
                "a_prev starts at 0": lambda s: s["observation"]["a_prev"].update(first=[0.0] * 4)}
    for name, change in variants.items():
        other = copy.deepcopy(side)
        change(other)
        assert error(other) > 0.09, name
    assert error(side, np.zeros(3, bool)) > 0.5  # the inverted gate flown as upright
    # The exported module, fed these inputs, commands the recorded actions.
    with torch.no_grad():
        got = export.load_exported(result.out_dir)(torch.from_numpy(built.astype(np.float32))).numpy()
    np.testing.assert_allclose(got, raw["action"], rtol=0, atol=TOL)


def test_sidecar_states_frames_gates_switching_and_first_action_of_the_shipped_policy(shipped):
    """The porting sections of the shipped policy's sidecar against hand values: z-up world with
    g = 9.81, FLU body with the thrust along +z_B, the gate frame at yaw 0.3 (upright and
    inverted, by hand), the run's traversal numbers (L 0.75 m, eps 25 deg), floor 0.1 m, the
    hover action 2/3.5 - 1 and the run's 298 iterations of 4096 x 32 steps (metrics.csv)."""
    _, side = shipped
    conv = side["conventions"]
    assert conv["world"]["up_axis"] == [0.0, 0.0, 1.0] and conv["world"]["gravity_m_s2"] == [0.0, 0.0, -9.81]
    assert conv["world"]["g_m_s2"] == 9.81
    assert conv["body"]["convention"] == "FLU" and conv["body"]["thrust_axis_B"] == [0.0, 0.0, 1.0]
    assert conv["attitude"]["quaternion"]["order"] == ["w", "x", "y", "z"]
    c, s = np.cos(0.3), np.sin(0.3)
    upright, inverted = side["waypoints"]["gate_frame"]["examples"]
    assert (upright["yaw_rad"], upright["inverted"], inverted["inverted"]) == (0.3, False, True)
    np.testing.assert_allclose(upright["R_T^W"], [[c, -s, 0], [s, c, 0], [0, 0, 1]], atol=1e-6)
    np.testing.assert_allclose(inverted["R_T^W"], [[c, s, 0], [s, -c, 0], [0, 0, -1]], atol=1e-6)
    trav = side["waypoints"]["traversal"]
    assert (trav["L_m"], trav["eps_theta_deg"]) == (0.75, 25.0) and trav["eps_theta_rad"] == pytest.approx(0.436332313)
    obs = side["observation"]
    assert obs["height"] == {**obs["height"], "used": True, "floor_z_m": 0.1}
    assert obs["heading_frame"]["used"] and obs["heading_frame"]["turned_blocks"] == ["dx_q1", "dx_q2", "v_q", "v_l",
                                                                                      "R_T^W"]
    assert [b["name"] for b in obs["layout"] if b["heading_turn"]] == obs["heading_frame"]["turned_blocks"]
    np.testing.assert_allclose(obs["a_prev"]["first"], [2 / 3.5 - 1, 0, 0, 0], rtol=0, atol=1e-7)
    assert side["action"]["hover_action"] == obs["a_prev"]["first"]
    assert side["workspace"]["lo_m"] == [-8.0, -8.0, 0.1] and side["workspace"]["hi_m"] == [8.0, 8.0, 8.0]
    dyn = side["dynamics"]
    assert dyn["nominal"]["m_q"] == 0.315 and dyn["nominal"]["l"] == 0.4 and dyn["nominal"]["n_substeps"] == 4
    assert dyn["hover_thrust_N"] == pytest.approx(0.35 * 9.81) and dyn["randomized"] == {"l": 0.2, "m_l": 0.2}
    src = side["source"]
    assert (src["iteration"], src["env_steps"]) == (298, 298 * 4096 * 32) and "metrics.csv" in src["iteration_from"]
    assert "'Q9hs'" in src["iteration_scope"]


def test_sidecar_numbers_follow_the_runs_config(tmp_path, demo):
    """A run with other gravity, payload, traversal tolerances and floor: the sidecar's numbers
    are that run's (none is a copy of the defaults): gravity [0, 0, -9.7], the hover action
    2 (0.315 + 0.05) 9.7 / T_max - 1 with the nominal T_max = 3.5 * 9.81 * 0.35 N, L 0.5 m,
    eps 30 deg, floor 0.2 m."""
    run = tmp_path / "run"
    rundir.save_policy(run / "policy", demo[0], demo[1])
    env = EnvConfig(dynamics={"g": 9.7, "m_l": 0.05}, traversal=TraversalConfig(L=0.5, eps_theta=30.0),
                    episode=EpisodeConfig(workspace_lo=(-8.0, -8.0, 0.2)))
    rundir.write_config(run, TrainConfig(env=env))
    side = export.export_policy(run, tmp_path / "out", check_samples=16).sidecar
    assert side["conventions"]["world"]["gravity_m_s2"] == [0.0, 0.0, -9.7]
    t_max = 3.5 * 9.81 * 0.35
    np.testing.assert_allclose(side["observation"]["a_prev"]["first"], [2 * 0.365 * 9.7 / t_max - 1, 0, 0, 0],
                               rtol=0, atol=1e-6)
    assert side["waypoints"]["traversal"]["L_m"] == 0.5 and side["waypoints"]["traversal"]["eps_theta_deg"] == 30.0
    assert side["observation"]["height"]["floor_z_m"] == 0.2 == side["workspace"]["floor_z_m"]
    assert side["dynamics"]["nominal"]["m_l"] == 0.05 and not side["observation"]["heading_frame"]["used"]


def test_sidecar_iteration_comes_from_the_checkpoint_the_runs_last_checkpoint_or_metrics(tmp_path, demo):
    """RUN/policy: iteration and env_steps from the run's last checkpoint meta, else the last row
    of metrics.csv, else null with the reason; a checkpoint's own meta is tested with orbax
    (test_export_of_an_orbax_checkpoint_records_its_versions_and_iteration)."""
    run = tmp_path / "run"
    rundir.save_policy(run / "policy", demo[0], demo[1])
    progress = lambda: export._training_progress(rundir.open_policy(run))  # noqa: E731
    unknown = progress()
    assert unknown["iteration"] is None and unknown["env_steps"] is None and unknown["from"].startswith("unknown")
    (run / "metrics.csv").write_text("iteration,env_steps,wall_s\n1,512,1.0\n7,3584,7.5\n")
    assert progress() == {**progress(), "iteration": 7, "env_steps": 3584}
    for step in (3, 12):  # checkpoint 12 is the last one (numerically, not by name)
        (run / "checkpoints" / str(step) / "meta").mkdir(parents=True)
        (run / "checkpoints" / str(step) / "meta" / "metadata").write_text(
            json.dumps({"iteration": step, "env_steps": step * 512}))
    got = progress()
    assert (got["iteration"], got["env_steps"]) == (12, 6144) and "checkpoints/12/meta" in got["from"]


# ----------------------------------------------------------------------------- files and sidecar
def test_export_writes_state_dict_torchscript_sidecar_and_check_files(exported, demo):
    run, out = exported
    side = json.loads((out / "policy.json").read_text())
    for name in ("policy.pt", "policy.ts", "policy.json", "check_observations.f32", "check_actions.f32"):
        assert (out / name).is_file(), name
    layout = side["observation"]["layout"]
    assert [b["name"] for b in layout] == ["dx_q1", "dx_q2", "v_q", "R_B^T", "x_l^B", "v_l", "R_T^W", "a_prev"]
    assert [b["index"] for b in layout] == [[0, 3], [3, 6], [6, 9], [9, 18], [18, 21], [21, 24], [24, 33], [33, 37]]
    assert side["observation"]["scaling"]["k_q_m"] == [4.0, 4.0, 3.0]
    assert side["action"]["T_max_N"] == pytest.approx(3.5 * 9.81 * 0.35, rel=1e-6)
    assert side["action"]["omega_max_rad_s"] == [10.0, 10.0, 3.0]
    assert side["control"]["rate_hz"] == 100.0
    assert side["exporter"]["torch"] == torch.__version__
    # sha256 of the source folder, reproducible with the documented shell pipeline.
    policy_dir = run / "policy"
    shell = subprocess.run("find . -type f -printf '%P\\n' | LC_ALL=C sort | xargs sha256sum | sha256sum",
                           shell=True, cwd=policy_dir, capture_output=True, text=True, check=True)
    assert side["source"]["sha256"] == shell.stdout.split()[0] == rundir.tree_sha256(policy_dir)
    # The check files hold the JAX actions of the recorded inputs.
    n = side["parity"]["samples"]
    inputs = np.fromfile(out / "check_observations.f32", "<f4").reshape(n, 37)
    actions = np.fromfile(out / "check_actions.f32", "<f4").reshape(n, 4)
    np.testing.assert_allclose(demo[2](inputs / export.observation_scale()), actions, rtol=0, atol=TOL)
    assert max(side["parity"]["max_abs_err"].values()) <= TOL
    # The state_dict keys map flax's named layers; the TorchScript file carries the sidecar.
    sd = torch.load(out / "policy.pt", weights_only=True)
    assert sorted(sd) == sorted(["hidden.0.weight", "hidden.0.bias", "hidden.1.weight", "hidden.1.bias",
                                 "out.weight", "out.bias", "obs_offset", "obs_scale", "t_max", "omega_max"])
    np.testing.assert_array_equal(sd["hidden.0.weight"].numpy(),
                                  np.asarray(demo[1].policy["params"]["hidden_0"]["kernel"]).T)
    extra = {"aster_policy.json": ""}
    torch.jit.load(str(out / "policy.ts"), _extra_files=extra)
    assert json.loads(extra["aster_policy.json"])["observation"]["layout"] == layout
    # ... all of it, parity included, less the sha256 of policy.ts itself (which policy.json has).
    embedded = json.loads(extra["aster_policy.json"])
    assert side["sha256"]["torchscript"] == rundir.file_sha256(out / "policy.ts")
    assert sorted(side["sha256"]) == ["check_actions", "check_observations", "state_dict", "torchscript"]
    del side["sha256"]["torchscript"]
    assert embedded == side and embedded["parity"]["max_abs_err"] and side["embedded"]["extra_file"] in extra
    src = side["source"]  # a bare RUN/policy: no checkpoint, no metrics.csv
    assert src["iteration"] is None and src["env_steps"] is None and src["iteration_from"].startswith("unknown")


def test_export_of_an_orbax_checkpoint_records_its_versions_and_iteration(tmp_path, demo):
    """RUN/checkpoints/N (orbax items ``policy`` and ``meta``, as train.py writes them)."""
    import orbax.checkpoint as ocp

    net, params, _ = demo
    run_cfg = TrainConfig(env=EnvConfig(obs=ObservationConfig(k_q=(4, 4, 3)), dynamics={"m_q": 0.315}))
    meta = {"iteration": 12, "env_steps": 12 * 512, "network": to_dict(net), "config": to_dict(run_cfg),
            "versions": {"format": 1, "aster_jax": "0.1.0", "jax": jax.__version__}}
    with ocp.CheckpointManager(tmp_path / "run" / "checkpoints", item_names=("policy", "meta"),
                               options=ocp.CheckpointManagerOptions(create=True,
                                                                    enable_async_checkpointing=False)) as m:
        m.save(12, args=ocp.args.Composite(policy=ocp.args.StandardSave(params), meta=ocp.args.JsonSave(meta)))
        m.wait_until_finished()
    result = export.export_policy(tmp_path / "run", tmp_path / "out", check_samples=500)
    src = result.sidecar["source"]
    assert src["kind"] == "checkpoint" and src["iteration"] == 12 and src["env_steps"] == 6144
    assert src["versions"] == meta["versions"]
    assert src["path"].endswith("checkpoints/12")
    assert "run's config" in result.sidecar["action"]["constants_from"]
    assert max(result.max_abs_err.values()) <= TOL


def test_command_maps_actions_to_thrust_in_newtons_and_body_rates(exported):
    module = export.load_exported(exported[1], scripted=True)
    t_max = float(DynamicsParams.nominal().T_max)
    a = torch.tensor([[-1.0, 0.0, 0.0, 0.0], [1.0, 1.0, -1.0, 0.5], [0.0, 2.0, -3.0, 0.0]])
    expected = np.array([[0.0, 0, 0, 0], [t_max, 10.0, -10.0, 1.5], [t_max / 2, 10.0, -10.0, 0.0]])
    np.testing.assert_allclose(module.command(a).numpy(), expected, rtol=1e-6, atol=1e-6)


# ----------------------------------------------------------------------------- errors
def test_forward_refuses_an_observation_of_the_wrong_size(exported):
    eager = export.load_exported(exported[1])
    scripted = export.load_exported(exported[1], scripted=True)
    for bad in (torch.zeros(36), torch.zeros(5, 38), torch.zeros(())):
        with pytest.raises(ValueError, match="observation must have 37 values"):
            eager(bad)
        with pytest.raises(torch.jit.Error, match="observation must have 37 values"):
            scripted(bad)
    assert scripted(torch.zeros(37)).shape == (4,) and scripted(torch.zeros(3, 37)).shape == (3, 4)


def _cli(args, capsys):
    """``aster-jax export ARGS`` -> (exit code, stderr)."""
    capsys.readouterr()
    rc = cli.main(["export", *(str(a) for a in args)])
    err = capsys.readouterr().err
    return rc, err


def test_export_refuses_what_is_not_a_policy_checkpoint_in_one_line(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    (tmp_path / "file.txt").write_text("hello")
    for target in (tmp_path / "missing", tmp_path / "empty", tmp_path / "file.txt"):
        with pytest.raises(export.NotAPolicyError):
            export.load_checkpoint(target)
        rc, err = _cli([target, "--out", tmp_path / "out"], capsys)
        assert rc == 2 and err.startswith("error: ") and err.count("\n") == 1 and "Traceback" not in err
    small = NetworkConfig(observation_size=4, action_size=2, hidden_sizes=(8,))
    rundir.save_policy(tmp_path / "pm" / "policy", small, make_networks(small).init(jax.random.PRNGKey(0)))
    rc, err = _cli([tmp_path / "pm", "--out", tmp_path / "out"], capsys)
    assert rc == 2 and "not the ASTER flight policy" in err and err.count("\n") == 1


def test_export_refuses_a_checkpoint_of_an_incompatible_version(tmp_path, demo, capsys):
    net, params, _ = demo
    newer = tmp_path / "newer" / "policy"
    rundir.save_policy(newer, net, params)
    (newer / "versions.json").write_text(json.dumps({"format": 99, "aster_jax": "9.0.0"}))
    with pytest.raises(export.IncompatibleCheckpointError, match="format 99"):
        export.load_checkpoint(newer)
    rc, err = _cli([newer, "--out", tmp_path / "out"], capsys)
    assert rc == 2 and "format 99" in err and "9.0.0" in err and err.count("\n") == 1
    # A network description with a field this version does not know (written by another version).
    future = tmp_path / "future" / "policy"
    rundir.save_policy(future, net, params)
    data = json.loads((future / "network.json").read_text())
    (future / "network.json").write_text(json.dumps(data | {"layer_norm": True}))
    rundir.write_digest(future)  # that version's own digest: the folder is whole, just newer
    with pytest.raises(export.IncompatibleCheckpointError, match="layer_norm"):
        export.load_checkpoint(future)
    rc, err = _cli([future, "--out", tmp_path / "out"], capsys)
    assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err


def test_onnx_option_needs_the_onnx_package_and_says_so(exported, tmp_path, capsys):
    import importlib.util

    assert importlib.util.find_spec("onnx") is None  # not part of the default or dev install
    rc, err = _cli([exported[0], "--out", tmp_path / "o", "--onnx"], capsys)
    assert rc == 2 and "needs the 'onnx' package" in err and err.count("\n") == 1
    assert not (tmp_path / "o").exists()


def test_package_imports_without_torch_and_export_says_what_to_install():
    code = ("import sys; sys.modules['torch'] = None\n"
            "import aster_jax, aster_jax.export as e\n"
            "try:\n    e.TorchPolicy\nexcept e.MissingDependencyError as x:\n    print('MSG', x)\n"
            "from aster_jax import cli\n"
            f"rc = cli.main(['export', {str(SHIPPED)!r}, '--out', '/nonexistent/x', '--check-samples', '10'])\n"
            "print('RC', rc)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "JAX_PLATFORMS": "cpu"})
    assert out.returncode == 0, out.stderr
    assert "MSG export needs torch: pip install 'aster-jax[export]'" in out.stdout
    assert "RC 2" in out.stdout and out.stderr.strip().splitlines()[-1].startswith("error: export needs torch")


# ----------------------------------------------------------------------------- C++ (LibTorch)
@pytest.mark.slow
def test_cpp_libtorch_check_builds_and_matches_jax(exported, tmp_path, demo):
    """Builds deploy/ against the torch wheel's libtorch and runs it: ~35 s compile plus a few
    seconds on this 2-core machine (fresh build directory)."""
    t0 = time.perf_counter()
    proc = subprocess.run([str(ROOT / "deploy" / "build_and_check.sh"), str(exported[1])],
                          env={**os.environ, "PYTHON": sys.executable, "BUILD_DIR": str(tmp_path / "build"),
                               "BENCH": "500"}, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:] + proc.stdout[-2000:]
    report = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report["ok"] and report["samples"] == 2000
    assert report["max_abs_err_single"] <= TOL and report["max_abs_err_batch"] <= TOL
    assert report["wrong_size_refused"] and "observation must have 37 values" in report["refusal"]
    t_max = float(DynamicsParams.nominal().T_max)
    np.testing.assert_allclose(report["command_at_zero_action"], [t_max / 2, 0, 0, 0], rtol=1e-6)
    assert report["latency_us"]["median"] < 10_000  # inside the 10 ms control period
    assert report["observation_size"] == 37
    # the same binary on a 38-value policy (env.obs.height): sizes from the check files
    _height_run(tmp_path / "run38", demo)
    export.export_policy(tmp_path / "run38", tmp_path / "out38", check_samples=200)
    proc = subprocess.run([str(tmp_path / "build" / "aster_policy_check"), *(str(tmp_path / "out38" / f) for f in
                           ("policy.ts", "check_observations.f32", "check_actions.f32")), "--bench", "50"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:] + proc.stdout[-2000:]
    report38 = json.loads(proc.stdout.strip().splitlines()[-1])
    assert report38["ok"] and report38["samples"] == 200 and report38["observation_size"] == 38
    assert report38["max_abs_err_single"] <= TOL and "observation must have 38 values" in report38["refusal"]
    print(f"C++ build and check: {time.perf_counter() - t0:.1f} s")


def test_heading_frame_run_exports_its_observation_layout():
    """A run trained with ``env.obs.frame = "heading"`` gets a sidecar layout whose world
    vectors and R_T^W are marked as heading-frame ones; sizes and order do not change."""
    assert export.task_constants(None)["obs_frame"] == "world"
    assert export.task_constants(EnvConfig(obs=ObservationConfig(frame="heading")))["obs_frame"] == "heading"
    world = export.observation_layout(ObservationConfig())
    assert export.observation_layout() == world
    assert [(n, s, k) for n, s, _, _, k, _ in world] == [
        ("dx_q1", 3, "k_q"), ("dx_q2", 3, "k_q"), ("v_q", 3, "k_v"), ("R_B^T", 9, None), ("x_l^B", 3, "k_l"),
        ("v_l", 3, "k_v"), ("R_T^W", 9, None), ("a_prev", 4, None)]
    assert {n: f for n, _, f, *_ in world} == {"dx_q1": "W", "dx_q2": "W", "v_q": "W", "R_B^T": "T<-B", "x_l^B": "B",
                                                "v_l": "W", "R_T^W": "W<-T", "a_prev": "-"}
    head = export.observation_layout(ObservationConfig(frame="heading"))
    assert [(n, s, k) for n, s, _, _, k, _ in head] == [(n, s, k) for n, s, _, _, k, _ in world]
    assert {n: f for n, _, f, *_ in head} == {"dx_q1": "H", "dx_q2": "H", "v_q": "H", "R_B^T": "T<-B", "x_l^B": "B",
                                               "v_l": "H", "R_T^W": "H<-T", "a_prev": "-"}
    extra = {n: f for n, _, f, *_ in export.observation_layout(ObservationConfig(frame="heading", height=True))[-1:]}
    assert extra == {"h_q": "W"}  # a height is the same in W and H
    with pytest.raises(ConfigError, match="frame"):
        ObservationConfig(frame="body")


def _height_run(run: Path, demo):
    """The demo policy widened to 38 inputs (``env.obs.height``) with weight 2 on the height,
    saved as a finished run RUN/policy with an ``obs.height`` config; ``(network, params)``."""
    net38 = NetworkConfig(observation_size=38, normalize_observations=demo[0].normalize_observations)
    wide = widen_observation(demo[1], 38)
    layers = dict(wide.policy["params"])
    layers["hidden_0"] = {**layers["hidden_0"], "kernel": layers["hidden_0"]["kernel"].at[37].set(2.0)}
    wide = wide.replace(policy={"params": layers})
    rundir.save_policy(run / "policy", net38, wide)
    rundir.write_config(run, TrainConfig(env=EnvConfig(obs=ObservationConfig(height=True))))
    return net38, wide


def test_height_observation_run_exports_38_inputs(tmp_path, demo):
    """A run with ``env.obs.height`` (38 observations): the demo policy widened to 38 inputs
    with weight on the height, saved with such a config, exports with the height appended
    to the layout (index 37, physical metres, k_z = k_q[2] = 3 m); torch and TorchScript match
    JAX on the check observations, whose height column changes the actions (the check can
    fail); without the config the same policy is refused as not the 37-value one."""
    run = tmp_path / "run"
    net38, wide = _height_run(run, demo)
    result = export.export_policy(run, tmp_path / "out", check_samples=256)
    side = result.sidecar
    assert side["network"]["observation_size"] == side["observation"]["size"] == 38
    last = side["observation"]["layout"][-1]
    assert last["name"] == "h_q" and last["index"] == [37, 38] and last["env_scale"]["value"] == [3.0]
    assert max(result.max_abs_err.values()) <= TOL
    obs = export.sample_observations(256, 0, obs_height=True)
    assert obs.shape == (256, 38)
    np.testing.assert_array_equal(obs[:, :37], export.sample_observations(256, 0))
    act = jax.jit(make_networks(net38).deterministic_action)
    module = export.load_exported(tmp_path / "out")
    with torch.no_grad():
        got = module(torch.from_numpy(obs * export.observation_scale("physical",
                                                                     ObservationConfig(height=True)))).numpy()
    np.testing.assert_allclose(got, np.asarray(act(wide, obs)), rtol=0, atol=TOL)
    moved = obs.copy()
    moved[:, 37] += 0.5
    assert np.abs(np.asarray(act(wide, moved)) - np.asarray(act(wide, obs))).max() > 1e-2
    rundir.write_config(run, TrainConfig())
    with pytest.raises(export.NotAPolicyError, match="38 observations .* \\(37 -> 4\\)"):
        export.export_policy(run, tmp_path / "out2", check_samples=16)


if __name__ == "__main__":  # python tests/test_export.py --record-flight
    if sys.argv[1:] == ["--record-flight"]:
        record_flight()
        print(f"wrote {FLIGHT}")
