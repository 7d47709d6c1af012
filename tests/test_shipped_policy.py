"""The shipped policy (results/policy), flown by `aster-jax eval`, reproduces the recorded
Table II / Table IV numbers (deterministic evaluation; a small subset of the tracks)."""

import csv
from pathlib import Path

import pytest

from aster_jax import cli

ROOT = Path(__file__).resolve().parents[1]
POLICY = ROOT / "results" / "policy"


def _recorded(table: str) -> dict:
    with open(ROOT / "results" / table) as f:
        return {row["track"]: row for row in csv.DictReader(f)}


@pytest.mark.parametrize("track, table", [("ribbon", "table2_tracks.csv"), ("single_loop", "table4_loops.csv")])
def test_shipped_policy_reproduces_the_recorded_track_numbers(tmp_path, track, table):
    rec = _recorded(table)[track]
    assert cli.main(["eval", str(POLICY), "--track", track, "--out", str(tmp_path), "--no-figure"]) == 0
    with open(tmp_path / "metrics.csv") as f:
        row = next(csv.DictReader(f))
    assert int(row["waypoints_passed"]) == int(rec["passed"])
    assert float(row["max_speed_mps"]) == pytest.approx(float(rec["max m/s"]), rel=1e-3)
    if "avg m/s" in rec:
        assert float(row["avg_speed_mps"]) == pytest.approx(float(rec["avg m/s"]), rel=1e-3)
    if rec["time s"]:
        assert float(row["completion_time_s"]) == pytest.approx(float(rec["time s"]), abs=0.011)
