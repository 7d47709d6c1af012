"""Analysis scripts under benchmarks/ on flights built by hand (no policy, no JAX program)."""

import importlib.util
import types
from pathlib import Path

import numpy as np
import pytest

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


_SPATH = Path(__file__).resolve().parents[1] / "benchmarks" / "ship_policy.py"
_sspec = importlib.util.spec_from_file_location("ship_policy", _SPATH)
ship_policy = importlib.util.module_from_spec(_sspec)
_sspec.loader.exec_module(ship_policy)


def test_ship_policy_keeps_training_md_history():
    B, E, merge = ship_policy.BEGIN, ship_policy.END, ship_policy.merge_training_md
    # no file yet: the block alone, wrapped in the markers
    assert merge(None, "# Shipped policy\n\nnew\n") == f"{B}\n# Shipped policy\n\nnew\n{E}\n"
    # a file without markers: new block on top, the old text kept whole below it
    old = "# Shipped policy\n\nold run\n\n## How it was trained\n\nby hand\n"
    assert merge(old, "NEW") == f"{B}\nNEW\n{E}\n\n" + old
    # a file with markers: only the text between them changes, the rest is byte for byte the same
    first = "intro\n" + merge(old, "NEW")
    again = merge(first, "NEWER\n")
    assert again == "intro\n" + f"{B}\nNEWER\n{E}\n\n" + old
    assert merge(again, "NEWER\n") == again  # idempotent
    # broken markers are refused rather than guessed at
    for bad in (f"{B}\nx\n", f"{E}\nx\n{B}\n", f"{B}\n{B}\n{E}\n"):
        try:
            merge(bad, "NEW")
        except ValueError as e:
            assert "markers are broken" in str(e)
        else:
            raise AssertionError(f"accepted {bad!r}")


def test_train_expert_chain_skips_finished_stages(tmp_path):
    """The chain script with a stand-in for ``aster-jax`` that only records its arguments: finished
    stages are skipped, an expert run for fewer iterations or interrupted is trained again, an
    interrupted training stage is resumed, and an unknown option is refused."""
    import json
    import os
    import subprocess

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "train_expert_chain.sh"
    calls = tmp_path / "calls.txt"
    fake = tmp_path / "fake-aster-jax"
    fake.write_text(f'#!/usr/bin/env bash\necho "$@" >> {calls}\n')
    fake.chmod(0o755)
    out = tmp_path / "out"

    def expert(name, iterations, last, interrupted=False):
        (out / name).mkdir(parents=True)
        (out / name / "expert.json").write_text(json.dumps(
            {"config": {"iterations": iterations}, "reports": [{"iteration": 0}, {"iteration": last, **(
                {"interrupted": True} if interrupted else {})}]}))

    for name in ("S2", "P3", "P9"):
        (out / name / "policy").mkdir(parents=True)
        (out / name / "policy" / "network.json").write_text("{}")
    expert("E3", 2000, 2000)          # finished
    expert("E7", 2000, 2000)          # finished
    expert("E8", 1000, 1000)          # finished, but for another iteration count: trained again
    (out / "P10" / "checkpoints").mkdir(parents=True)  # interrupted training stage: resumed
    env = {**os.environ, "ASTER_JAX": str(fake)}
    r = subprocess.run(["bash", str(script), str(out)], env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    lines = calls.read_text().splitlines()
    assert len(lines) == 28, lines
    assert lines[0].startswith(f"expert {out}/P9 --out {out}/E8 --iterations 2000 --w-next 0.05 --keep best")
    assert lines[1] == f"train --resume {out}/P10"
    assert lines[2].startswith(f"train --out {out}/P15 ") and "ppo.gamma=0.99" in lines[2]
    assert f"init_policy={out}/P10" in lines[2] and f"expert_policy={out}/E8" in lines[2]
    crash, progress, crash5, no_entropy = "env.r_bound=30", "env.shaping_progress=3.0", "env.r_bound=50", "ppo.entropy_coef=0.0"
    height, stall = "env.obs_height=true", "env.waypoint_timeout_s=1.5"
    for line, (name, start, steps, kl, extra) in zip(lines[3:], (
            ("P23", "P15", 13107200, None, ()), ("P24", "P23", 26214400, None, ()),
            ("P25", "P24", 39321600, None, ()), ("P26", "P25", 39321600, None, ()),
            ("P28", "P26", 39321600, "0.005", ()), ("P29", "P28", 39321600, "0.0025", ()),
            ("P33", "P29", 39321600, None, (crash,)), ("P34", "P33", 39321600, None, (crash, progress)),
            ("P35", "P34", 39321600, None, (crash, progress)), ("P36", "P35", 39321600, None, (crash, progress)),
            ("P37", "P36", 39321600, None, (crash, progress)), ("P38", "P37", 39321600, None, (crash, progress)),
            ("P39", "P38", 39321600, None, (crash, progress)), ("P40", "P39", 39000000, None, (crash, progress)),
            ("P41e", "P40", 39000000, None, (crash, progress, no_entropy)),
            ("P42", "P41e", 39000000, None, (crash5, progress, no_entropy)),
            ("Q2h", "P42", 39000000, None, (crash5, progress, no_entropy, height)),
            ("Q3h", "Q2h", 39000000, None, (crash5, progress, no_entropy, height)),
            ("Q4h", "Q3h", 39000000, None, (crash5, progress, no_entropy, height)),
            ("Q5h", "Q4h", 39000000, None, (crash5, progress, no_entropy, height)),
            ("Q6hs", "Q5h", 39000000, None, (crash5, progress, no_entropy, height, "seed=1")),
            ("Q7hs", "Q6hs", 39000000, None, (crash5, progress, no_entropy, height, "seed=1")),
            ("Q8hs", "Q7hs", 39000000, None, (crash5, progress, no_entropy, height, "seed=1")),
            ("Q9hs", "Q8hs", 39000000, None, (crash5, progress, no_entropy, height, "seed=1")),
            ("R1t15", "Q9hs", 39000000, None, (crash5, progress, no_entropy, height, "seed=1", stall)))):
        assert line.startswith(f"train --out {out}/{name} ") and "ppo.gamma=0.99" in line
        assert f"init_policy={out}/{start}" in line and "ppo.expert_coef=0.0" in line and "expert_policy" not in line
        assert f"ppo.total_env_steps={steps}" in line
        kls = [a for a in line.split() if a.startswith("ppo.desired_kl=")]
        # the recipe's 0.01, then (P28, P29) the lower target, which wins as the later --set
        assert kls == ["ppo.desired_kl=0.01"] + ([f"ppo.desired_kl={kl}"] if kl else []), line
        env_sets = [a for a in line.split() if a.startswith(("env.r_bound=", "env.shaping_progress=", "ppo.entropy_coef=",
                                                             "env.obs_height=", "seed=", "env.waypoint_timeout_s="))]
        # the recipe's 2 s stall limit; P33-P42's crash penalty, progress reward, no entropy bonus;
        # Q2h-R1t15's height observation, Q6hs-R1t15's seed, R1t15's 1.5 s stall limit (the later --set wins)
        assert env_sets == ["env.waypoint_timeout_s=2.0"] + list(extra), line
    for done in ("S2: done", "E3: done", "P3: done", "E7: done", "P9: done"):
        assert done in r.stdout
    expert("E9", 2000, 1400, interrupted=True)  # an interrupted expert is trained again
    r = subprocess.run(["bash", str(script), str(out), "--extra-round"], env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    again = calls.read_text().splitlines()[28:]
    assert [a.split()[:3] for a in again] == [["expert", f"{out}/P9", "--out"], ["train", "--resume", f"{out}/P10"],
                                              ["expert", f"{out}/P10", "--out"], ["train", "--out", f"{out}/P11"],
                                              ["train", "--out", f"{out}/P15"], ["train", "--out", f"{out}/P23"],
                                              ["train", "--out", f"{out}/P24"], ["train", "--out", f"{out}/P25"],
                                              ["train", "--out", f"{out}/P26"], ["train", "--out", f"{out}/P28"],
                                              ["train", "--out", f"{out}/P29"], ["train", "--out", f"{out}/P33"],
                                              ["train", "--out", f"{out}/P34"], ["train", "--out", f"{out}/P35"],
                                              ["train", "--out", f"{out}/P36"], ["train", "--out", f"{out}/P37"],
                                              ["train", "--out", f"{out}/P38"], ["train", "--out", f"{out}/P39"],
                                              ["train", "--out", f"{out}/P40"], ["train", "--out", f"{out}/P41e"],
                                              ["train", "--out", f"{out}/P42"], ["train", "--out", f"{out}/Q2h"],
                                              ["train", "--out", f"{out}/Q3h"], ["train", "--out", f"{out}/Q4h"],
                                              ["train", "--out", f"{out}/Q5h"], ["train", "--out", f"{out}/Q6hs"],
                                              ["train", "--out", f"{out}/Q7hs"], ["train", "--out", f"{out}/Q8hs"],
                                              ["train", "--out", f"{out}/Q9hs"], ["train", "--out", f"{out}/R1t15"]]
    assert again[2].startswith(f"expert {out}/P10 --out {out}/E9 --iterations 2000")
    bad = subprocess.run(["bash", str(script), str(out), "--third-round"], env=env, capture_output=True, text=True)
    assert bad.returncode == 2 and "unknown option --third-round" in bad.stderr


_GPATH = Path(__file__).resolve().parents[1] / "benchmarks" / "gate_pass_rates.py"
_gspec = importlib.util.spec_from_file_location("gate_pass_rates", _GPATH)
gate_pass_rates = importlib.util.module_from_spec(_gspec)
_gspec.loader.exec_module(gate_pass_rates)


def test_gate_pass_rates_reads_the_seed_and_counts_by_hand():
    """Rows of ``aster-jax eval --seed 1``: the seed comes from the track names. Three
    tracks of 4 waypoints, passing 0, 2 and 4: gates reached 1 + 3 + 4 = 8, failed 2 (the
    first and the third gate of the first two tracks); the first gates' kinds are those of
    the seed-1 tracks (``evaluate.random_tracks``)."""
    from aster_jax import evaluate
    from aster_jax import tracks as tr

    rows = [{"track": f"random-s1-{i:03d}", "n_waypoints": "4", "waypoints_passed": str(k)}
            for i, k in enumerate((0, 2, 4))]
    assert gate_pass_rates.track_seed(rows) == 1
    by_kind, _ = gate_pass_rates.gate_pass_rates(rows, 4, seed=1)
    main_kinds = {k: v for k, v in by_kind.items() if " " not in k}  # without the I<-U split
    assert sum(n for _, n in main_kinds.values()) == 8
    assert sum(f for f, _ in main_kinds.values()) == 2
    first_inv = sum(bool(tr.is_inverted(t.rot[0])) for t in evaluate.random_tracks(3, 4, seed=1))
    assert by_kind.get("I<-start", (0, 0))[1] == first_inv
    assert by_kind.get("U<-start", (0, 0))[1] == 3 - first_inv
    with pytest.raises(ValueError, match="several seeds"):
        gate_pass_rates.track_seed([{"track": "random-s0-000"}, {"track": "random-s1-001"}])
    with pytest.raises(ValueError, match="not random-s<seed>-001"):
        gate_pass_rates.track_seed([{"track": "random-s0-000"}, {"track": "random-s0-002"}])


def test_gate_pass_rates_refuses_an_eval_without_random_tracks(tmp_path):
    f = tmp_path / "metrics.csv"
    f.write_text("track,n_waypoints,waypoints_passed\nribbon,3,3\n")
    with pytest.raises(SystemExit, match="no random-track rows"):
        gate_pass_rates.main([str(f)])
