"""Training's periodic evaluation (``evaluate.Validation``) scores weights exactly as
``aster-jax eval`` would on the same tracks (an independent path: ``evaluate_tracks`` with a
policy closure, its own compiled program)."""

import jax
import numpy as np
import pytest

from aster_jax import evaluate as ev
from aster_jax.config import EnvConfig
from aster_jax.export import demo_policy
from aster_jax.rundir import Policy


def test_validation_equals_an_evaluation_of_the_same_tracks():
    # 8 tracks of seed 2: the validation program of the smoke CLI test (test_train), shared
    # through the compilation cache
    net, params = demo_policy(seed=4, normalize_observations=False)
    val = ev.Validation(net, EnvConfig(), count=8, seed=2)
    got = val(params)
    tracks = ev.random_tracks(8, 10, ev.protocol_config(EnvConfig()), seed=2)
    assert [t.name for t in tracks] == [t.name for t in val.tracks]
    result = ev.evaluate_tracks(Policy(net, params), tracks, ev.eval_env_config(EnvConfig(), tracks=tracks), seed=2)
    s = ev.summarize(result.metrics)
    assert got["eval/success"] == s["success_rate"]
    assert got["eval/waypoints"] == pytest.approx(s["mean_waypoints_passed"])
    assert got["eval/crashes"] == s["crashes"]
    assert got["eval/inverted_from_flight_reached"] == s["inverted_from_flight"]["reached"]
    assert got["eval/inverted_from_flight_passed"] == s["inverted_from_flight"]["passed"]
    # the figures follow the weights: a policy that dives to the floor crashes on every track
    dive = jax.tree_util.tree_map(np.asarray, params)
    out = dict(dive.policy["params"]["out"])
    out["kernel"] = np.zeros_like(out["kernel"])
    out["bias"] = np.full_like(out["bias"], -5.0)  # thrust -1: free fall
    dive = dive.replace(policy={"params": {**dive.policy["params"], "out": out}})
    fall = val(dive)
    assert fall["eval/crashes"] == 8 and fall["eval/success"] == 0.0 and fall["eval/waypoints"] == 0.0
