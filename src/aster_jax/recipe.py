"""Recipes: a training lineage as data, run by one command (``aster-jax train --recipe``).

A recipe is a JSON file (the shipped ones are ``src/aster_jax/recipes/*.json``)::

    {"description": "...",
     "preset": "default",                          # the starting point of every training stage
     "base": {"env.obs.frame": "heading", ...},     # overrides of every training stage
     "stages": [
       {"name": "S2", "set": {"ppo.total_env_steps": 39321600}},          # PPO from scratch
       {"name": "E3", "expert": {"from": "S2", "iterations": 2000}},     # aster-jax expert
       {"name": "P3", "init": "S2", "expert_policy": "E3", "set": {"ppo.expert_coef": 2.0}},
       ...]}

A training stage trains ``OUT/NAME`` with ``preset``, then ``base``, then its own ``set``
(``init`` and ``expert_policy`` name earlier stages, whose folders become ``init_policy`` and
``expert_policy``); an expert stage runs ``expert.train_expert`` from an earlier stage with
its ``ExpertConfig`` fields. ``run_recipe`` skips finished stages (a training stage with its
``policy/``, an expert whose last report is its final iteration) and resumes an interrupted
training stage, so the same command continues a lineage after any interruption.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Callable, Optional

from aster_jax import config as C

RECIPE_DIR = Path(__file__).resolve().parent / "recipes"
_STAGE_KEYS = {"name", "set", "init", "expert_policy", "expert", "note"}


class RecipeError(Exception):
    """A recipe that cannot be run; the message is one line naming the file and stage."""


@dataclasses.dataclass(frozen=True)
class Stage:
    name: str
    overrides: tuple = ()  # "path=value" strings of a training stage (the stage's own "set")
    init: str = ""  # earlier stage whose policy starts this one
    expert_policy: str = ""  # earlier stage used as the DAgger expert
    expert: Optional[dict] = None  # an expert stage: {"from": STAGE, ExpertConfig fields...}

    @property
    def is_expert(self) -> bool:
        return self.expert is not None


@dataclasses.dataclass(frozen=True)
class Recipe:
    name: str
    description: str
    preset: str
    base: tuple  # "path=value" strings of every training stage
    stages: tuple

    def stage(self, name: str) -> Stage:
        for s in self.stages:
            if s.name == name:
                return s
        raise RecipeError(f"recipe {self.name}: no stage {name!r}")


def _pairs(mapping, where: str) -> tuple:
    if not isinstance(mapping, dict):
        raise RecipeError(f"{where}: expected an object of path: value pairs, got {mapping!r}")
    return tuple(f"{k}={C._text(v)}" for k, v in mapping.items())


def load_recipe(spec: str) -> Recipe:
    """A shipped recipe by name (``lineage``) or a recipe file; checks its structure."""
    path = RECIPE_DIR / f"{spec}.json" if (RECIPE_DIR / f"{spec}.json").is_file() else Path(spec)
    if not path.is_file():
        shipped = ", ".join(sorted(p.stem for p in RECIPE_DIR.glob("*.json")))
        raise RecipeError(f"--recipe {spec}: not a shipped recipe ({shipped}) and not a file")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise RecipeError(f"{path}: not valid JSON ({e})") from None
    stages, seen = [], set()
    for i, s in enumerate(data.get("stages", [])):
        where = f"{path}: stage {i}"
        if not isinstance(s, dict) or not isinstance(s.get("name"), str) or not s["name"]:
            raise RecipeError(f"{where}: expected an object with a 'name'")
        if s["name"] in seen:
            raise RecipeError(f"{where} ({s['name']}): duplicate stage name")
        if set(s) - _STAGE_KEYS:
            raise RecipeError(f"{where} ({s['name']}): unknown field(s) {sorted(set(s) - _STAGE_KEYS)}")
        for ref in ("init", "expert_policy") + (("from",) if "expert" in s else ()):
            target = (s["expert"] if ref == "from" else s).get(ref, "")
            if target and target not in seen:
                raise RecipeError(f"{where} ({s['name']}): {ref} {target!r} is not an earlier stage")
        if "expert" in s and (not isinstance(s["expert"], dict) or "from" not in s["expert"]):
            raise RecipeError(f"{where} ({s['name']}): 'expert' needs an object with 'from'")
        stages.append(Stage(s["name"], _pairs(s.get("set", {}), where), s.get("init", ""), s.get("expert_policy", ""),
                            s.get("expert")))
        seen.add(s["name"])
    if not stages:
        raise RecipeError(f"{path}: no stages")
    return Recipe(path.stem, str(data.get("description", "")), str(data.get("preset", "default")),
                  _pairs(data.get("base", {}), f"{path}: base"), tuple(stages))


def stage_config(recipe: Recipe, stage: Stage, out_dir: Path, extra=()) -> C.TrainConfig:
    """The ``TrainConfig`` of a training stage (``extra``: more overrides, last)."""
    refs = [f"init_policy={out_dir / stage.init}"] if stage.init else []
    refs += [f"expert_policy={out_dir / stage.expert_policy}"] if stage.expert_policy else []
    try:
        return C.apply_overrides(C.preset(recipe.preset), list(recipe.base) + list(stage.overrides) + refs + list(extra))
    except C.ConfigError as e:
        raise RecipeError(f"recipe {recipe.name}, stage {stage.name}: {e}") from None


def expert_config(stage: Stage):
    from aster_jax.expert import ExpertConfig

    fields = {k: v for k, v in stage.expert.items() if k != "from"}
    try:
        return ExpertConfig(**fields)
    except (TypeError, ValueError) as e:
        raise RecipeError(f"stage {stage.name}: {e}") from None


def _expert_finished(folder: Path, iterations: int) -> bool:
    try:
        meta = json.loads((folder / "expert.json").read_text())
        last = meta["reports"][-1]
        return meta["config"]["iterations"] == iterations and last.get("iteration") == iterations \
            and not last.get("interrupted", False)
    except (OSError, ValueError, KeyError, IndexError, TypeError):
        return False


def _finished(result) -> None:
    """An interrupted training stage stops the recipe (the same command resumes it)."""
    if getattr(result, "interrupted", False):
        raise KeyboardInterrupt


def run_recipe(recipe: Recipe, out_dir, *, extra=(), until: str = "", progress: bool = True,
               train_fn: Optional[Callable] = None, expert_fn: Optional[Callable] = None,
               log: Callable[[str], None] = print) -> list[str]:
    """Run ``recipe``'s stages into ``out_dir/NAME`` in order, up to and including ``until``
    (all by default); returns the names of the stages run (not skipped). ``train_fn`` and
    ``expert_fn`` default to ``train.train`` and ``expert.train_expert``."""
    out_dir = Path(out_dir).absolute()
    if until:
        recipe.stage(until)
    if train_fn is None:
        from aster_jax.train import train as train_fn
    if expert_fn is None:
        from aster_jax.expert import train_expert as expert_fn
    for stage in recipe.stages:  # every stage's settings are checked before anything trains
        expert_config(stage) if stage.is_expert else stage_config(recipe, stage, out_dir, extra)
    out_dir.mkdir(parents=True, exist_ok=True)
    ran = []
    for stage in recipe.stages:
        folder = out_dir / stage.name
        if stage.is_expert:
            cfg = expert_config(stage)
            if _expert_finished(folder, cfg.iterations):
                log(f"{stage.name}: done")
            else:
                log(f"{stage.name}: expert from {stage.expert['from']}")
                expert_fn(out_dir / stage.expert["from"], folder, cfg, progress=progress)
                ran.append(stage.name)
        elif (folder / "policy" / "network.json").exists():
            log(f"{stage.name}: done")
        elif (folder / "checkpoints").is_dir():
            log(f"{stage.name}: resuming")
            _finished(train_fn(None, resume=folder, progress=progress))
            ran.append(stage.name)
        else:
            log(f"{stage.name}: training" + (f" from {stage.init}" if stage.init else " from scratch"))
            _finished(train_fn(stage_config(recipe, stage, out_dir, extra), folder, progress=progress))
            ran.append(stage.name)
        if stage.name == until:
            break
    return ran
