"""Analysis scripts under benchmarks/ on flights built by hand (no policy, no JAX program)."""

import importlib.util
import types
from pathlib import Path

import numpy as np

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "after_inverted.py"
_spec = importlib.util.spec_from_file_location("after_inverted", _PATH)
after_inverted = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(after_inverted)


def _flight(n, v, z0, flip_at, above_steps):
    """Straight flight at constant velocity ``v`` from height ``z0``: inverted (R = diag(1, -1,
    -1)) until step ``flip_at``, upright after; the payload 0.4 m along -z_B, except at
    ``above_steps`` where it sits 0.4 m along +z_B (above the rotor plane)."""
    t = np.arange(n) * 0.01
    x_q = np.array([0.0, 0.0, z0]) + t[:, None] * np.asarray(v)
    rot = np.stack([np.diag([1.0, -1.0, -1.0]) if i < flip_at else np.eye(3) for i in range(n)])
    side = np.where(np.isin(np.arange(n), above_steps), 1.0, -1.0)
    x_l = x_q + side[:, None] * 0.4 * rot[:, :, 2]  # +-l z_B in the world frame
    return types.SimpleNamespace(t=t, x_q=x_q, x_l=x_l, rot=rot)


def test_after_inverted_passes_by_hand():
    # track 0: inverted gate 0 passed at step 10, then a crash 30 steps later (next gate not passed)
    # track 1: upright gate 0, inverted gate 1 passed at step 20, next gate passed, 200-step flight
    tracks = [types.SimpleNamespace(pos=np.array([[1.0, 0, 2.2], [2, 0, 2]])),
              types.SimpleNamespace(pos=np.array([[1.0, 0, 1.0], [2, 0, 2.7], [3, 0, 2]]))]
    metrics = [dict(waypoints_passed=1, gate_inverted=[True, False], gate_time_s=[0.10, None], success=False,
                    crashed=True),
               dict(waypoints_passed=3, gate_inverted=[False, True, False], gate_time_s=[0.05, 0.20, 1.0],
                    success=True, crashed=False)]
    flights = [_flight(40, [3.0, 4.0, -1.0], 2.3, flip_at=25, above_steps=[12, 13, 14]),
               _flight(200, [2.0, 0.0, 0.5], 2.6, flip_at=1000, above_steps=[])]
    rows = after_inverted.passes(tracks, metrics, flights)
    assert len(rows) == 2
    a, b = rows
    assert a["after"] == "start" and b["after"] == "U" and a["z"] == 2.2 and b["z"] == 2.7
    np.testing.assert_allclose([a["v_xy"], a["v_z"], b["v_xy"], b["v_z"]], [5.0, -1.0, 2.0, 0.5], atol=1e-9)
    assert not a["next_passed"] and not a["stayed"] and b["next_passed"] and b["stayed"]
    # track 0: steps 10..39 (30 states): drop 29 steps x 0.01 m; 3 of 30 with the payload above
    np.testing.assert_allclose([a["drop"], a["above"]], [0.29, 0.1], atol=1e-9)
    assert a["upright"] and not b["upright"]  # flipped at step 25 / never
    assert b["drop"] == 0.0 and b["above"] == 0.0  # climbing, payload below throughout
    text = after_inverted.report(rows)
    assert "| [2, 2.5) | 1 | 0% | 0% | 5.00 | -1.00 | 0.29 | 10.0% | 100% |" in text
    assert "| all | 2 | 50% | 50% |" in text
