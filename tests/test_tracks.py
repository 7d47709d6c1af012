"""Tests for aster_jax.tracks (files, random tracks), aster_jax.sampler and the env's track-flying
evaluation mode."""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from aster_jax import dynamics as dyn
from aster_jax import hdss, so3
from aster_jax import sampler as smp
from aster_jax import tracks as tr
from aster_jax.config import EnvConfig
from aster_jax.env import AsterEnv

# name -> (waypoint count, indices of the inverted waypoints)
EXPECTED = {
    "ribbon": (3, [1]),
    "croissant": (11, [4, 5, 6]),
    "multi_heading": (9, [1, 4, 7]),
    "single_loop": (3, [1]),
    "double_loops": (5, [1, 3]),
}


@pytest.mark.parametrize("name", tr.NAMED_TRACKS)
def test_named_tracks_load_with_stated_counts_and_inverted_waypoints(name):
    t = tr.named_track(name)
    n, inv = EXPECTED[name]
    assert t.n_waypoints == n
    assert list(np.flatnonzero(t.inverted)) == inv
    # Every frame is a rotation; inverted frames have z_T = -z_W, x_T horizontal.
    for R in t.rot:
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-5)
        assert abs(R[2, 0]) < 1e-6 and abs(abs(R[2, 2]) - 1.0) < 1e-6
    t.check_workspace(margin=0.5)  # well inside [-8, 8]^2 x [0.1, 8]


def test_named_track_descriptions_match_paper():
    # Croissant: consecutive inverted waypoints; multi-heading: inverted with different yaw.
    c = tr.named_track("croissant")
    assert np.any(np.diff(np.flatnonzero(c.inverted)) == 1)
    m = tr.named_track("multi_heading")
    yaws = {round(math.degrees(math.atan2(R[1, 0], R[0, 0]))) % 360 for R in m.rot[m.inverted]}
    assert yaws == {0, 120, 240}
    # Ribbon: path start -> 3 waypoints ~ 1.61 s x 2.77 m/s = 4.46 m (polyline, within 10 %).
    assert tr.named_track("ribbon").path_length() == pytest.approx(1.61 * 2.77, rel=0.1)
    assert tr.named_track("croissant").path_length() == pytest.approx(6.12 * 3.05, rel=0.1)
    assert tr.named_track("multi_heading").path_length() == pytest.approx(5.47 * 3.44, rel=0.1)
    # Loops: the top waypoint is inverted and passed moving backward (x_T = -x_W).
    for name in ("single_loop", "double_loops"):
        t = tr.named_track(name)
        for R in t.rot[t.inverted]:
            np.testing.assert_allclose(R[:, 0], [-1.0, 0.0, 0.0], atol=1e-6)


def write(tmp_path, data, name="bad.json"):
    p = tmp_path / name
    p.write_text(json.dumps(data) if not isinstance(data, str) else data)
    return str(p)


GOOD = {"waypoints": [{"pos": [1, 0, 1.5]}, {"pos": [2, 0, 2.0], "inverted": True, "yaw_deg": 90}]}


@pytest.mark.parametrize("mutate, waypoint, field", [
    (lambda d: d["waypoints"][1].update(pos=[2, 0]), "waypoint 1", "pos"),
    (lambda d: d["waypoints"][1].update(pos=[2, 0, "high"]), "waypoint 1", "pos"),
    (lambda d: d["waypoints"][0].update(inverted="yes"), "waypoint 0", "inverted"),
    (lambda d: d["waypoints"][1].update(yaw_deg=None), "waypoint 1", "yaw_deg"),
    (lambda d: d["waypoints"][1].pop("pos"), "waypoint 1", "pos"),
    (lambda d: d["waypoints"][0].update(rot=[[1, 0, 0], [0, 1, 0], [0, 0, 2]]), "waypoint 0", "rot"),
    (lambda d: d["waypoints"][0].update(invertd=True), "waypoint 0", "invertd"),
    (lambda d: d["waypoints"][1].update(pos=[20, 0, 2]), "waypoint 1", "pos"),  # outside W
])
def test_malformed_track_file_names_file_waypoint_and_field(tmp_path, mutate, waypoint, field):
    data = json.loads(json.dumps(GOOD))
    mutate(data)
    path = write(tmp_path, data)
    with pytest.raises(tr.TrackFileError) as e:
        tr.load_track(path)
    msg = str(e.value)
    assert path in msg and waypoint in msg and field in msg, msg


def test_malformed_track_file_top_level_errors(tmp_path):
    for data, field in [("{not json", "JSON"), ({"waypoints": []}, "waypoints"),
                        ({"waypoints": GOOD["waypoints"], "start": {"type": "jump"}}, "type"),
                        ({"waypoints": GOOD["waypoints"], "time_limit_s": -1}, "time_limit_s")]:
        path = write(tmp_path, data)
        with pytest.raises(tr.TrackFileError, match=field) as e:
            tr.load_track(path)
        assert path in str(e.value)


def test_track_defaults_and_round_trip(tmp_path):
    t = tr.track_from_dict(GOOD)
    # Waypoint 0 without yaw: heading of travel from the (default) start, i.e. yaw 0; waypoint 1
    # inverted with yaw 90: x_T = +y, z_T = -z.
    np.testing.assert_allclose(t.rot[1][:, 0], [0, 1, 0], atol=1e-6)
    np.testing.assert_allclose(t.rot[1][:, 2], [0, 0, -1], atol=1e-6)
    start, yaw = t.resolved_start()
    np.testing.assert_allclose(start, [0.0, 0.0, 1.5], atol=1e-6)  # 1 m behind waypoint 0
    path = str(tmp_path / "copy.json")
    tr.save_track(tr.named_track("croissant"), path)
    back = tr.load_track(path)
    np.testing.assert_allclose(back.pos, tr.named_track("croissant").pos, atol=1e-4)
    np.testing.assert_allclose(back.rot, tr.named_track("croissant").rot, atol=1e-4)


def test_sampler_ranges_and_inverted_probability():
    sp = smp.SamplerConfig(p_inverted=0.3)
    assert sp == smp.SamplerConfig() == EnvConfig().sampler  # the evaluation protocol's defaults
    prev = jnp.array([4.5, -4.5, 2.0])  # near the region's corner: offsets get mirrored
    keys = jax.random.split(jax.random.PRNGKey(0), 4000)
    pos, rot = jax.vmap(lambda k: smp.sample_next_waypoint(k, prev, sp))(keys)
    pos, rot = np.asarray(pos), np.asarray(rot)
    assert np.all(np.abs(pos[:, :2] - np.asarray(prev[:2])) <= 2.0 + 1e-5)
    assert np.all(np.abs(pos[:, :2]) <= 5.0 + 1e-5)
    assert pos[:, 2].min() >= 0.5 and pos[:, 2].max() <= 3.0
    assert np.all(np.abs(rot[:, 2, 0]) < 1e-6)  # x_T horizontal
    frac = np.mean(rot[:, 2, 2] < 0)
    assert abs(frac - 0.3) < 0.03  # 4000 draws: std 0.007
    # x_T within 45 deg of the direction of travel
    step = pos[:, :2] - np.asarray(prev[:2])
    cosang = np.sum(step * rot[:, :2, 0], 1) / np.linalg.norm(step, axis=1)
    assert np.all(cosang >= math.cos(math.radians(45.0)) - 1e-4)
    np.testing.assert_array_equal(np.asarray(smp.is_inverted(jnp.asarray(rot))), rot[:, 2, 2] < 0)
    # The first waypoint of a queue: anywhere in the region |x|, |y| <= 5 m, same heights and share.
    pos, rot = map(np.asarray, jax.vmap(lambda k: smp.sample_first_waypoint(k, sp))(keys))
    assert np.all(np.abs(pos[:, :2]) <= 5.0 + 1e-5) and np.abs(pos[:, :2]).max() > 4.5
    assert pos[:, 2].min() >= 0.5 and pos[:, 2].max() <= 3.0
    assert np.all(np.abs(rot[:, 2, 0]) < 1e-6) and abs(np.mean(rot[:, 2, 2] < 0) - 0.3) < 0.03


def test_random_track_fits_workspace():
    t = tr.random_track(jax.random.PRNGKey(3), 10)
    assert t.n_waypoints == 10
    t.check_workspace()
    steps = np.linalg.norm(np.diff(t.pos[:, :2], axis=0), axis=1)
    assert steps.max() <= 2.0 * math.sqrt(2.0) + 1e-5
    assert t.time_limit_s == 10.0 and t.start_type == "hover"
    # hover start 1 m behind the first waypoint, against its x_T, at its height (no clip: |x|, |y| <= 6 m)
    np.testing.assert_allclose(t.start_pos, t.pos[0] - np.array([t.rot[0][0, 0], t.rot[0][1, 0], 0.0]), atol=1e-6)
    # With a sampler configuration of its own: offsets within +-1 m, heights in [1, 2] m, all inverted.
    sp = smp.SamplerConfig(p_inverted=1.0, offset_xy=1.0, height=(1.0, 2.0))
    t = tr.random_track(jax.random.PRNGKey(3), 12, sp, time_limit_s=7.0, name="mine")
    assert (t.n_waypoints, t.name, t.time_limit_s) == (12, "mine", 7.0)
    assert np.all(np.abs(np.diff(t.pos[:, :2], axis=0)) <= 1.0 + 1e-5)
    assert t.pos[:, 2].min() >= 1.0 and t.pos[:, 2].max() <= 2.0 and t.inverted.all()
    # the same draws as sampler.sample_waypoints
    pos, rot = smp.sample_waypoints(jax.random.PRNGKey(3), 12, sp)
    np.testing.assert_allclose(t.pos, pos, atol=1e-6)
    np.testing.assert_allclose(t.rot, rot, atol=1e-6)


# ----------------------------------------------------------------------------- evaluation mode


HOVER_CFG = EnvConfig(randomize={}, hdss=hdss.HDSSConfig(hdss_fraction=0.0))


def test_track_mode_flies_fixed_sequence_and_ends_after_last_waypoint():
    track = tr.named_track("ribbon")
    env = AsterEnv(HOVER_CFG, track=track)
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    s = reset(jax.random.PRNGKey(0))
    # Hover start at the file's start position, first observation points at waypoint 0.
    start = np.array([0.0, 0.0, 1.5])
    np.testing.assert_allclose(s.pipeline_state.sys.x_q, start, atol=1e-6)
    np.testing.assert_allclose(s.obs[0:3], (track.pos[0] - start) / np.array([4.0, 4.0, 3.0]), atol=1e-5)
    np.testing.assert_allclose(s.obs[3:6], (track.pos[1] - start) / np.array([4.0, 4.0, 3.0]), atol=1e-5)
    assert int(s.pipeline_state.t_limit) == 500  # the file's time_limit_s = 5 s
    P = HOVER_CFG.dynamics_params()
    hover_a = jnp.array([2.0 / 3.5 - 1.0, 0.0, 0.0, 0.0])
    # Teleport through each gate in turn: 1 cm before it, 2 m/s along x_T, matching attitude.
    for i in range(track.n_waypoints):
        R = jnp.asarray(track.rot[i], jnp.float32)
        x_t = np.asarray(track.rot[i][:, 0])
        x_l = track.pos[i] - 0.01 * x_t - 0.4 * np.asarray(R[:, 2])  # payload below the rotors
        sys = dyn.make_state(P, track.pos[i] - 0.01 * x_t, x_l=x_l, v_q=2.0 * x_t, quat=so3.rot_to_quat(R))
        s = s.replace(pipeline_state=s.pipeline_state.replace(sys=sys))
        s = step(s, hover_a)
        assert float(s.metrics["traversals"]) == 1.0, i
        assert float(s.metrics["inverted_traversals"]) == float(track.inverted[i])
        if i < track.n_waypoints - 1:
            assert float(s.done) == 0.0
            j = min(i + 2, track.n_waypoints - 1)
            np.testing.assert_allclose(s.pipeline_state.wp_pos[0], track.pos[i + 1], atol=1e-6)
            np.testing.assert_allclose(s.pipeline_state.wp_pos[1], track.pos[j], atol=1e-6)
    assert float(s.done) == 1.0 and float(s.metrics["track_completed"]) == 1.0
    assert float(s.info["truncation"]) == 0.0  # completion is a termination
    assert float(s.metrics["completion_time"]) == pytest.approx(0.03)
    # Auto-reset flies the same track again from its start.
    np.testing.assert_allclose(s.pipeline_state.sys.x_q, start, atol=1e-6)
    assert int(s.pipeline_state.n_traversed) == 0


def test_hover_start_keeps_the_payload_clear_of_the_floor():
    """A hover start 1 m behind a 0.5 m waypoint would hang the 0.4 m cable's payload at
    0.1 m, on the crash boundary (workspace floor 0.1 m): it is raised to 0.1 + l + 0.2 m,
    with this system's cable length; a start high enough is left where it is."""
    from aster_jax import evaluate as ev

    rot = np.eye(3)[None]
    low = tr.Track(name="low", pos=np.array([[1.0, 0.0, 0.5]]), rot=rot)
    high = tr.Track(name="high", pos=np.array([[1.0, 0.0, 1.5]]), rot=rot)
    np.testing.assert_allclose(low.resolved_start()[0], [0.0, 0.0, 0.5])  # the start asked for
    for scale, z_low in ((1.0, 0.7), (1.4, 0.1 + 0.56 + 0.2)):
        cfg = ev.eval_env_config(HOVER_CFG, cable_length_scale=scale)
        env = AsterEnv(cfg, track=low)
        s = jax.jit(jax.vmap(env.reset_with_track))(jax.random.split(jax.random.PRNGKey(0), 2),
                                                    tr.stack_tracks([low, high]))
        ps = s.pipeline_state
        np.testing.assert_allclose(ps.sys.x_q[0], [0.0, 0.0, z_low], atol=1e-5)
        np.testing.assert_allclose(ps.sys.x_q[1], [0.0, 0.0, 1.5], atol=1e-6)
        np.testing.assert_allclose(ps.sys.x_l[:, 2], ps.sys.x_q[:, 2] - 0.4 * scale, atol=1e-5)
        np.testing.assert_allclose(ps.sys.v_q, 0.0)
        # held at the hover command for 0.5 s, the raised start does not touch the floor
        step = jax.jit(jax.vmap(env.step))
        a = jnp.broadcast_to(dyn.hover_action(cfg.dynamics_params()), (2, 4))
        for _ in range(50):
            s = step(s, a)
            assert not np.any(np.asarray(s.metrics["crash"]))


def test_track_mode_per_env_tracks_via_reset_with_track():
    tracks = [tr.random_track(jax.random.PRNGKey(k), 10) for k in range(3)]
    env = AsterEnv(HOVER_CFG, track=tracks[0])
    batch = tr.stack_tracks(tracks)
    s = jax.jit(jax.vmap(env.reset_with_track))(jax.random.split(jax.random.PRNGKey(0), 3), batch)
    for k in range(3):
        np.testing.assert_allclose(s.pipeline_state.wp_pos[k, 0], tracks[k].pos[0], atol=1e-6)
        np.testing.assert_allclose(s.pipeline_state.sys.x_q[k], tracks[k].resolved_start()[0], atol=1e-5)
