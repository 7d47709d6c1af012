"""Recipes (aster_jax.recipe, ``aster-jax train --recipe``): the shipped lineage parses and its
last stage is the shipped policy's config; ``run_recipe``'s orchestration (skip finished
stages, resume interrupted ones, pass earlier stages' folders, ``until``, interruption)
with fake trainers; one-line errors of bad recipes."""

import dataclasses
import json
from pathlib import Path
from types import SimpleNamespace

import pytest

from aster_jax import cli, recipe
from aster_jax import config as C
from aster_jax.expert import ExpertConfig

ROOT = Path(__file__).resolve().parents[1]


# ============================================================================ the shipped lineage
def test_the_shipped_lineage_parses():
    r = recipe.load_recipe("lineage")
    assert r.name == "lineage" and r.preset == "default" and r.description
    names = [s.name for s in r.stages]
    assert len(names) == 33 and len(set(names)) == 33
    assert names[0] == "S2" and names[-1] == "R1t15"
    assert [s.name for s in r.stages if s.is_expert] == ["E3", "E7", "E8"]
    assert r.stage("E3").expert == {"from": "S2", "iterations": 2000}
    assert recipe.expert_config(r.stage("E3")) == ExpertConfig(iterations=2000)
    assert recipe.expert_config(r.stage("E7")) == ExpertConfig(iterations=2000, w_next=0.05, keep="best")
    assert r.stage("P3").init == "S2" and r.stage("P3").expert_policy == "E3"
    assert not r.stage("S2").init and r.stage("R1t15").init == "Q9hs"
    # every training stage's config builds; its init and expert are earlier stages' folders
    out = Path("/lineage/out")
    for i, s in enumerate(r.stages):
        if s.is_expert:
            assert s.expert["from"] in names[:i]
            continue
        cfg = recipe.stage_config(r, s, out)
        for ref, path in ((s.init, cfg.init_policy), (s.expert_policy, cfg.expert_policy)):
            assert (ref in names[:i] and path == str(out / ref)) if ref else path == ""
        assert (cfg.ppo.expert_coef > 0) == bool(s.expert_policy), s.name
        assert cfg.env.obs.frame == "heading" and cfg.ppo.num_envs == 4096  # the recipe's base


@pytest.mark.parametrize("shipped", ["results/policy/config.json", "tests/data/flat_config_r1t15.json"])
def test_the_last_stage_is_the_shipped_policys_config(tmp_path, shipped):
    """R1t15's stage config is the shipped policy's config.json (the file now, and as written
    in the earlier flat layout), except where the run lives: init_policy is OUT/Q9hs, and the
    trainer sets the network's observation size from the env (38 with the height)."""
    r = recipe.load_recipe("lineage")
    got = recipe.stage_config(r, r.stage("R1t15"), tmp_path)
    want = C.train_config_from_dict(json.loads((ROOT / shipped).read_text()))
    assert got.init_policy == str(tmp_path / "Q9hs") and Path(want.init_policy).name == "Q9hs"
    assert want.ppo.network.observation_size == 38 == got.env.observation_size
    assert got.ppo.network.observation_size == C.TrainConfig().ppo.network.observation_size  # not yet set
    fixed = dataclasses.replace(got, init_policy=want.init_policy, ppo=dataclasses.replace(
        got.ppo, network=dataclasses.replace(got.ppo.network, observation_size=38)))
    for path in C.leaf_paths(want):  # names the first field that differs
        assert C.get(fixed, path) == C.get(want, path), path
    assert fixed == want


# ============================================================================ orchestration
SMALL_RECIPE = {
    "description": "a test lineage",
    "preset": "smoke",
    "base": {"ppo.gamma": 0.9, "env.obs.frame": "heading"},
    "stages": [
        {"name": "A", "note": "from scratch", "set": {"seed": 1}},
        {"name": "X", "expert": {"from": "A", "iterations": 3, "keep": "best"}},
        {"name": "B", "init": "A", "expert_policy": "X", "set": {"ppo.expert_coef": 2.0}},
        {"name": "C", "init": "B", "set": {"ppo.total_env_steps": 4096}},
    ],
}


def _write(tmp_path, data, name="small.json"):
    path = tmp_path / name
    path.write_text(json.dumps(data) if not isinstance(data, str) else data)
    return path


class Fakes:
    """``train_fn`` and ``expert_fn`` that record their calls and leave the folders the real
    ones would: a finished training stage has OUT/NAME/policy/network.json, an interrupted
    one only OUT/NAME/checkpoints; an expert OUT/NAME/expert.json."""

    def __init__(self, interrupt=()):
        self.calls, self.interrupt = [], set(interrupt)

    def train(self, config, out_dir=None, *, resume=None, progress=True, **kw):
        folder = Path(resume if resume is not None else out_dir)
        self.calls.append(("train", folder.name, config, resume, progress))
        (folder / "checkpoints" / "2").mkdir(parents=True, exist_ok=True)
        if folder.name in self.interrupt:
            return SimpleNamespace(interrupted=True, iterations=2)
        (folder / "policy").mkdir(exist_ok=True)
        (folder / "policy" / "network.json").write_text("{}")
        return SimpleNamespace(interrupted=False, iterations=6)

    def expert(self, policy, out, cfg, progress=True):
        out = Path(out)
        self.calls.append(("expert", out.name, cfg, Path(policy), progress))
        out.mkdir(parents=True, exist_ok=True)
        reports = [{"iteration": 0}, {"iteration": cfg.iterations, "pass_gate": 1.0}]
        if out.name in self.interrupt:
            reports[-1] = {"iteration": 1, "interrupted": True}
        (out / "expert.json").write_text(json.dumps({"start_policy": str(policy),
                                                     "config": dataclasses.asdict(cfg), "reports": reports}))
        if out.name in self.interrupt:
            raise KeyboardInterrupt
        return reports[-1]

    def run(self, r, out, **kw):
        logs = []
        ran = recipe.run_recipe(r, out, train_fn=self.train, expert_fn=self.expert, log=logs.append, **kw)
        return ran, logs


def test_run_recipe_trains_the_stages_in_order_from_the_earlier_ones(tmp_path):
    r = recipe.load_recipe(str(_write(tmp_path, SMALL_RECIPE)))
    assert r.name == "small" and [s.name for s in r.stages] == ["A", "X", "B", "C"]
    out = tmp_path / "out"
    fakes = Fakes()
    ran, logs = fakes.run(r, out, extra=["ppo.num_envs=64"], progress=False)
    assert ran == ["A", "X", "B", "C"]
    assert [(c[0], c[1]) for c in fakes.calls] == [("train", "A"), ("expert", "X"), ("train", "B"), ("train", "C")]
    assert logs == ["A: training from scratch", "X: expert from A", "B: training from A", "C: training from B"]
    assert all(c[4] is False for c in fakes.calls)  # progress passed on
    (_, _, a, resume_a, _), (_, _, x_cfg, x_from, _), (_, _, b, _, _), (_, _, c, _, _) = fakes.calls
    # preset, then base, then the stage's set, then extra (every training stage)
    base = ["ppo.gamma=0.9", "env.obs.frame=heading"]
    assert resume_a is None
    assert a == C.apply_overrides(C.preset("smoke"), base + ["seed=1", "ppo.num_envs=64"])
    assert x_cfg == ExpertConfig(iterations=3, keep="best") and x_from == out / "A"
    assert b == C.apply_overrides(C.preset("smoke"), base + ["ppo.expert_coef=2.0", f"init_policy={out / 'A'}",
                                                             f"expert_policy={out / 'X'}", "ppo.num_envs=64"])
    assert b.init_policy == str(out / "A") and b.expert_policy == str(out / "X") and b.seed == 0
    assert c.init_policy == str(out / "B") and c.expert_policy == "" and c.ppo.total_env_steps == 4096
    assert c.ppo.expert_coef == 0.0 and c.ppo.num_envs == 64
    assert b == recipe.stage_config(r, r.stage("B"), out, ["ppo.num_envs=64"])
    # the same command again: everything is done, nothing runs
    again = Fakes()
    assert again.run(r, out) == ([], ["A: done", "X: done", "B: done", "C: done"]) and again.calls == []


def test_run_recipe_resumes_interrupted_stages_and_skips_finished_ones(tmp_path):
    r = recipe.load_recipe(str(_write(tmp_path, SMALL_RECIPE)))
    out = tmp_path / "out"
    # A finished; X's expert.json complete; B interrupted (checkpoints, no policy); C not started
    Fakes().train(None, out / "A")
    Fakes().expert(out / "A", out / "X", ExpertConfig(iterations=3, keep="best"))
    Fakes(interrupt=["B"]).train(None, out / "B")
    fakes = Fakes()
    ran, logs = fakes.run(r, out)
    assert ran == ["B", "C"] and logs == ["A: done", "X: done", "B: resuming", "C: training from B"]
    (kind, name, config, resume, progress), c_call = fakes.calls
    assert (kind, name, config, resume, progress) == ("train", "B", None, out / "B", True)  # train_fn(None, resume=)
    assert c_call[1] == "C" and c_call[3] is None and c_call[2].init_policy == str(out / "B")
    # an expert is done only when its last report is its config's final iteration, not interrupted
    for reports, iterations in (([{"iteration": 0}, {"iteration": 1, "interrupted": True}], 3),
                                ([{"iteration": 0}, {"iteration": 2}], 3),  # an earlier recipe's 2 iterations
                                ([{"iteration": 0}, {"iteration": 3, "interrupted": True}], 3),
                                ([{"iteration": 0}, {"iteration": 3}], 4),  # the recipe now asks for 4
                                ([], 3)):
        (out / "X" / "expert.json").write_text(json.dumps({"config": {"iterations": iterations},
                                                           "reports": reports}))
        fakes = Fakes()
        assert fakes.run(r, out, until="X")[0] == ["X"], reports
        assert [(c[0], c[1]) for c in fakes.calls] == [("expert", "X")]
    (out / "X" / "expert.json").write_text("not json")
    assert Fakes().run(r, out, until="X")[0] == ["X"]


def test_until_stops_after_that_stage(tmp_path):
    r = recipe.load_recipe(str(_write(tmp_path, SMALL_RECIPE)))
    out = tmp_path / "out"
    fakes = Fakes()
    assert fakes.run(r, out, until="X")[0] == ["A", "X"]
    assert not (out / "B").exists() and not (out / "C").exists()
    assert fakes.run(r, out, until="B") == (["B"], ["A: done", "X: done", "B: training from A"])
    with pytest.raises(recipe.RecipeError, match=r"^recipe small: no stage 'Z'$"):
        fakes.run(r, out, until="Z")
    assert not (out / "C").exists()


def test_an_interrupted_stage_stops_the_recipe(tmp_path):
    r = recipe.load_recipe(str(_write(tmp_path, SMALL_RECIPE)))
    out = tmp_path / "out"
    fakes = Fakes(interrupt=["B"])
    with pytest.raises(KeyboardInterrupt):
        fakes.run(r, out)
    assert [c[1] for c in fakes.calls] == ["A", "X", "B"]  # C is not started
    assert not (out / "C").exists()
    fakes = Fakes(interrupt=["X"])  # an interrupted expert stops it too (the real one re-raises)
    with pytest.raises(KeyboardInterrupt):
        fakes.run(r, tmp_path / "other")
    assert [c[1] for c in fakes.calls] == ["A", "X"]
    # the same command continues: B resumed, then C
    fakes = Fakes()
    ran, logs = fakes.run(r, out)
    assert ran == ["B", "C"] and logs[2] == "B: resuming" and fakes.calls[0][3] == out / "B"


def test_bad_recipes_give_one_line_errors(tmp_path):
    def error(data, name="bad.json"):
        with pytest.raises(recipe.RecipeError) as e:
            recipe.load_recipe(str(_write(tmp_path, data, name)))
        text = str(e.value)
        assert "\n" not in text, text
        return text

    def stages(*s):
        return {**SMALL_RECIPE, "stages": list(s)}

    text = error(stages({"name": "A", "sett": {"seed": 1}}))
    assert "bad.json: stage 0 (A): unknown field(s) ['sett']" in text
    text = error(stages({"name": "A"}, {"name": "B", "init": "C"}, {"name": "C"}))
    assert "stage 1 (B): init 'C' is not an earlier stage" in text
    text = error(stages({"name": "A", "expert_policy": "A"}))
    assert "stage 0 (A): expert_policy 'A' is not an earlier stage" in text
    text = error(stages({"name": "X", "expert": {"from": "A", "iterations": 3}}, {"name": "A"}))
    assert "stage 0 (X): from 'A' is not an earlier stage" in text
    assert "'expert' needs an object with 'from'" in error(stages({"name": "A"}, {"name": "X", "expert": {}}))
    assert "expected an object with a 'name'" in error(stages({"set": {}}))
    assert "expected an object of path: value pairs" in error(stages({"name": "A", "set": ["seed=1"]}))
    assert "no stages" in error(stages())
    assert "not valid JSON" in error("{not json")
    missing = tmp_path / "nowhere.json"
    with pytest.raises(recipe.RecipeError) as e:
        recipe.load_recipe(str(missing))
    assert str(e.value) == f"--recipe {missing}: not a shipped recipe (lineage) and not a file"
    # a stage whose overrides or expert settings are invalid: named with its stage
    r = recipe.load_recipe(str(_write(tmp_path, stages({"name": "A", "set": {"ppo.nope": 1}},
                                                       {"name": "X", "expert": {"from": "A", "w_time": 1.0}}))))
    with pytest.raises(recipe.RecipeError, match=r"^recipe small, stage A: ppo\.nope: unknown config field"):
        recipe.stage_config(r, r.stage("A"), tmp_path)
    with pytest.raises(recipe.RecipeError, match="^stage X: .*w_time"):
        recipe.expert_config(r.stage("X"))


# ============================================================================ the CLI
def test_the_cli_recipe_needs_out_and_runs_the_stages(tmp_path, monkeypatch, capsys):
    import aster_jax.expert
    import aster_jax.train

    path = _write(tmp_path, SMALL_RECIPE)
    assert cli.main(["train", "--recipe", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.strip() == "error: --recipe needs --out DIR (one folder per stage goes there)"
    assert cli.main(["train", "--recipe", str(tmp_path / "nowhere.json"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --recipe ") and "not a shipped recipe" in err and len(err.splitlines()) == 1
    # through the command, with the fake trainers in place of train.train and expert.train_expert
    fakes = Fakes(interrupt=["B"])
    monkeypatch.setattr(aster_jax.train, "train", fakes.train)
    monkeypatch.setattr(aster_jax.expert, "train_expert", fakes.expert)
    out = tmp_path / "out"
    args = ["train", "--recipe", str(path), "--out", str(out), "--no-progress", "--set", "ppo.num_envs=64"]
    assert cli.main(args + ["--until", "X"]) == 0
    assert f"recipe small: 2 stage(s) run, {out}/X is the last" in capsys.readouterr().out
    assert cli.main(args) == 130  # B interrupted
    assert "continue with the same command" in capsys.readouterr().err
    fakes.interrupt.clear()
    assert cli.main(args) == 0
    assert f"recipe small: 2 stage(s) run, {out}/C is the last" in capsys.readouterr().out
    assert [(c[1], c[3] is not None) for c in fakes.calls if c[0] == "train"] == [
        ("A", False), ("B", False), ("B", True), ("C", False)]
    assert all(c[2].ppo.num_envs == 64 for c in fakes.calls if c[0] == "train" and c[2] is not None)
    assert all(c[4] is False for c in fakes.calls)
