"""Roll seeds (``rollseed.py``, ``env.roll_seed``): flights forward through a half-roll into an
inverted gate placed where the roll ends, and the training resets that start on them.

Checked against the env's own traversal test and hand-read geometry: the gate is inverted
(z_T = -z_W) with x_T horizontal along the body's heading, the flight crosses its plane on the
step at which the gate was placed and passes the test there, and the seeds start mostly upright
(the roll is still to come). A hover-only config (``hdss_fraction = 0``) keeps the compile small.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from aster_jax import hdss, rollseed, so3
from aster_jax.config import EnvConfig, RollSeedConfig
from aster_jax.env import AsterEnv, traversal

CFG = EnvConfig(randomize={}, hdss=hdss.HDSSConfig(hdss_fraction=0.0), roll_seed=RollSeedConfig(share=1.0))
P = CFG.dynamics_params()
LO, HI = np.asarray(CFG.episode.workspace_lo, np.float32), np.asarray(CFG.episode.workspace_hi, np.float32)
N = 64


@pytest.fixture(scope="module")
def flights():
    keys = jax.random.split(jax.random.PRNGKey(11), N)
    fly = jax.jit(jax.vmap(lambda k: rollseed.roll_flight(k, P, CFG.roll_seed, LO, HI, CFG.sampler.region_xy)))
    return jax.tree.map(np.asarray, fly(keys))


def test_feasible_roll_flights_pass_their_inverted_gate_on_the_step_it_was_placed(flights):
    ok = flights["feasible"]
    assert 0.3 <= ok.mean() <= 0.95, ok.mean()  # most draws are usable, and the filter does filter
    passed = 0
    for n in np.flatnonzero(ok):
        t = int(flights["t_end"][n])
        R_T, p_T = flights["gate_rot"][n], flights["gate_pos"][n]
        assert R_T[2, 2] == pytest.approx(-1.0, abs=1e-6) and abs(R_T[2, 0]) < 1e-6  # inverted, x_T horizontal
        x = flights["states"].x_q[n]
        np.testing.assert_allclose(p_T, 0.5 * (x[t - 1] + x[t]), atol=1e-5)  # half a step before the roll's end
        R_B = np.asarray(so3.quat_to_rot(jnp.asarray(flights["states"].quat[n, t])))
        trav, dist, theta = traversal(CFG, x[t - 1], x[t], R_B, p_T, R_T)
        passed += bool(trav)
        assert float(dist) < 0.1 and np.degrees(float(theta)) < rollseed.GATE_TOL_DEG
        assert 0.5 < p_T[2] < 3.2 and np.all(np.abs(p_T[:2]) < CFG.sampler.region_xy)
    assert passed == ok.sum()
    # the roll: upright at the start, past 160 deg when it ends
    z0 = np.asarray(jax.vmap(so3.quat_to_rot)(jnp.asarray(flights["states"].quat[:, 0])))[:, 2, 2]
    assert np.all(z0 > 0.99)
    ends = flights["rolled_at"][ok]
    z_end = np.asarray(jax.vmap(so3.quat_to_rot)(jnp.asarray(flights["states"].quat[np.flatnonzero(ok), ends])))[:, 2, 2]
    assert np.all(z_end < np.cos(np.radians(rollseed.TURNED_DEG)))


def test_training_resets_start_on_roll_seeds_where_feasible_and_only_with_a_share():
    keys = jax.random.split(jax.random.PRNGKey(5), N)
    reset = lambda cfg: jax.jit(jax.vmap(AsterEnv(cfg).reset))(keys).pipeline_state  # noqa: E731
    s = reset(CFG)
    inverted = np.asarray(s.wp_rot[:, 0, 2, 2]) < 0
    roll = np.asarray(s.is_hdss)  # a roll seed counts as a seeded start; the fallback here is hover
    assert 0.3 <= roll.mean() <= 0.95 and np.all(inverted[roll])
    tilt = np.degrees(np.arccos(np.clip(np.asarray(jax.vmap(so3.quat_to_rot)(s.sys.quat))[:, 2, 2], -1, 1)))
    assert np.mean(tilt[roll] < 90.0) >= 0.6  # mostly before the roll: its initiation is what is learned
    d = np.linalg.norm(np.asarray(s.wp_pos[:, 0] - s.sys.x_q), axis=1)
    assert np.all(d[roll] < rollseed.N_STEPS * 0.01 * 6.0)  # within the flight's reach of the gate
    off = reset(dataclasses.replace(CFG, roll_seed=RollSeedConfig(share=0.0)))
    assert not np.any(np.asarray(off.is_hdss))  # hover-only without the share
    np.testing.assert_array_equal(np.asarray(off.sys.x_q[~roll]), np.asarray(s.sys.x_q[~roll]))  # the same fallback


def test_roll_action_hook_replaces_the_roll_and_coast_commands_and_none_changes_nothing(flights):
    keys = jax.random.split(jax.random.PRNGKey(11), N)[:16]
    fly = lambda hook: jax.tree.map(np.asarray, jax.jit(jax.vmap(  # noqa: E731
        lambda k: rollseed.roll_flight(k, P, CFG.roll_seed, LO, HI, CFG.sampler.region_xy, roll_action=hook)))(keys))
    same = fly(lambda key, params, sys, a, rolled: a)
    np.testing.assert_array_equal(same["states"].x_q, flights["states"].x_q[:16])
    np.testing.assert_array_equal(same["actions"], flights["actions"][:16])
    # no rate command after the hover steps: nothing rolls, so no draw is feasible
    still = fly(lambda key, params, sys, a, rolled: a.at[1:].set(0.0))
    assert np.all(still["rolled_at"] == -1) and not np.any(still["feasible"])
    assert np.all(still["actions"][:, :, 1:] == 0.0)
