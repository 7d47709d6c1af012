"""The run directory: the one reader and writer of what a run leaves on disk.

``train --resume``, ``eval``, ``export``, ``expert`` and ``init_policy`` / ``expert_policy``
all read a run through ``open_policy`` (or ``read_config``); ``train`` writes it through
``save_policy``, ``write_config`` and ``Checkpoints``. Layout::

    RUN/config.json        the resolved TrainConfig (config.to_dict), written before training
    RUN/metrics.csv        one row per PPO iteration (train.py)
    RUN/tb/                TensorBoard events
    RUN/checkpoints/N/     orbax: state (whole TrainState), policy (PolicyParams), meta (JSON:
                           iteration, env_steps, network, config)
    RUN/policy/            the final policy: params (orbax), network.json, versions.json

A policy path is a run directory (its ``policy/``, else its latest checkpoint), a
``policy/`` folder, or one ``checkpoints/N`` folder. Each checkpoint and policy folder holds
``files.sha256`` (every file's SHA-256); loading checks it first, so a damaged folder gives a
one-line ``RunError`` naming the file and orbax never reads it (folders without it load
unchecked).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
import time
from pathlib import Path
from typing import Any, Optional

from aster_jax import config as C
from aster_jax.config import NetworkConfig

# jax, orbax and the networks are imported where a policy is built, saved or loaded, so that the
# command line finds a bad path (``locate``) or run config (``read_config``) without them.

DIGEST = "files.sha256"  # one "sha256  relative/path" line per file of a checkpoint or policy folder
POLICY_FORMAT = 1  # bump when the saved policy layout changes (export.CHECKPOINT_FORMATS reads it)
HINT = "expected a run directory, its policy/ folder or RUN/checkpoints/N"


class RunError(Exception):
    """A run directory or policy that cannot be used; the message is one line."""


class NotAPolicyError(RunError):
    """The path holds no policy."""


class IncompatibleError(RunError):
    """The files are there but cannot be read (damaged, or another format)."""


def one_line(e: BaseException, limit: int = 300) -> str:
    text = " ".join(str(e).split())
    return text[:limit] + ("..." if len(text) > limit else "")


# ============================================================================ digests
def write_digest(folder: Path) -> None:
    """Record every file's SHA-256, so that a later load can tell a damaged folder before
    orbax reads it."""
    folder = Path(folder)
    lines = [f"{file_sha256(f)}  {f.relative_to(folder).as_posix()}"
             for f in sorted(folder.rglob("*")) if f.is_file() and f.name != DIGEST]
    tmp = folder / (DIGEST + ".tmp")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.rename(folder / DIGEST)


def verify_digest(folder: Path) -> None:
    """``IncompatibleError`` naming the first file that differs from ``files.sha256`` or is
    missing; a folder without the file passes unchecked."""
    folder = Path(folder)
    digest = folder / DIGEST
    if not digest.is_file():
        return
    for line in digest.read_text().splitlines():
        want, _, rel = line.partition("  ")
        f = folder / rel
        if not rel or not f.is_file():
            raise IncompatibleError(f"{folder}: file {rel or line!r} listed in {DIGEST} is missing")
        if file_sha256(f) != want:
            raise IncompatibleError(f"{folder}: file {rel} differs from its SHA-256 in {DIGEST} (damaged)")


def file_sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def tree_sha256(folder) -> str:
    """sha256 of a folder, reproducible in a shell as
    ``cd DIR && find . -type f -printf '%P\\n' | LC_ALL=C sort | xargs sha256sum | sha256sum``."""
    folder = Path(folder)
    names = sorted((p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file()),
                   key=lambda name: name.encode())  # byte order, as LC_ALL=C sort
    manifest = "".join(f"{file_sha256(folder / name)}  {name}\n" for name in names)
    return hashlib.sha256(manifest.encode()).hexdigest()


# ============================================================================ config
def write_config(run_dir: Path, cfg: C.TrainConfig) -> None:
    (Path(run_dir) / "config.json").write_text(C.dumps(cfg))


def read_config(run_dir: Path) -> C.TrainConfig:
    """The ``TrainConfig`` of ``RUN/config.json`` (either layout); ``RunError`` if unreadable."""
    path = Path(run_dir) / "config.json"
    if not path.is_file():
        raise RunError(f"{run_dir}: no config.json there")
    try:
        return C.train_config_from_dict(json.loads(path.read_text()))
    except (json.JSONDecodeError, UnicodeDecodeError, C.ConfigError) as e:
        raise RunError(f"{path}: unreadable run config ({one_line(e)})") from None


def checkpoint_steps(ckpt_dir: Path) -> list[int]:
    ckpt_dir = Path(ckpt_dir)
    if not ckpt_dir.is_dir():
        return []
    return sorted(int(p.name) for p in ckpt_dir.iterdir() if p.name.isdigit() and p.is_dir())


# ============================================================================ policies
@dataclasses.dataclass(frozen=True)
class Policy:
    """Maps an observation ``(..., obs_size)`` to the deterministic action ``(..., act_size)``."""

    network: NetworkConfig
    params: Any  # networks.PolicyParams

    def __post_init__(self):
        import jax

        from aster_jax.networks import make_networks

        object.__setattr__(self, "_apply", jax.jit(make_networks(self.network).deterministic_action))

    def __call__(self, obs):
        import jax.numpy as jnp

        return self._apply(self.params, jnp.asarray(obs, jnp.float32))


@dataclasses.dataclass(frozen=True)
class SavedPolicy:
    """A policy as found on disk, with the run it belongs to."""

    policy: Policy
    folder: Path  # the folder holding it: RUN/policy, a policy folder, or RUN/checkpoints/N
    kind: str  # "policy" (network.json + params) or "checkpoint" (orbax meta + policy)
    run_dir: Path  # the run directory (where config.json is, if any)
    config: Optional[C.TrainConfig]  # the run's config (checkpoint meta, else config.json), if found
    meta: Optional[dict]  # a checkpoint's meta (iteration, env_steps), else None
    versions: Optional[dict]  # what wrote it (versions.json or the meta), if recorded

    @property
    def env_config(self) -> C.EnvConfig:
        """The env the policy was trained in (the defaults when the run recorded none)."""
        return self.config.env if self.config is not None else C.EnvConfig()

    def sha256(self) -> str:
        return tree_sha256(self.folder)


def writer_versions() -> dict:
    """What wrote a policy: the format number and the package versions (``versions.json``)."""
    from importlib import metadata

    import jax

    def version(name):
        try:
            return metadata.version(name)
        except metadata.PackageNotFoundError:
            return None

    return {"format": POLICY_FORMAT, "aster_jax": version("aster-jax"), "jax": jax.__version__,
            "flax": version("flax"), "orbax": version("orbax-checkpoint"), "brax": version("brax")}


def save_policy(path: Path, network: NetworkConfig, params) -> None:
    """Write a policy folder (atomically: a ``.tmp`` sibling, renamed when complete);
    ``params``: ``networks.PolicyParams``."""
    import jax
    import orbax.checkpoint as ocp

    path = Path(path).absolute()
    tmp = path.with_name(path.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    (tmp / "network.json").write_text(json.dumps(C.to_dict(network), indent=2))
    (tmp / "versions.json").write_text(json.dumps(writer_versions(), indent=2))
    with ocp.StandardCheckpointer() as ckpt:
        ckpt.save(tmp / "params", jax.device_get(params))
    write_digest(tmp)
    shutil.rmtree(path, ignore_errors=True)
    tmp.rename(path)


def locate(path) -> tuple[Path, str]:
    """``(folder, kind)`` of the policy at ``path`` (see the module docstring)."""
    path = Path(path).absolute()
    if not path.exists():
        raise NotAPolicyError(f"{path}: no such policy ({HINT})")
    if not path.is_dir():
        raise NotAPolicyError(f"{path} is a file, not a policy ({HINT})")
    if (path / "policy" / "network.json").exists():
        path = path / "policy"
    elif (path / "checkpoints").is_dir() and not (path / "network.json").exists():
        steps = checkpoint_steps(path / "checkpoints")
        if not steps:
            raise NotAPolicyError(f"{path}: a run directory without a policy or a checkpoint")
        path = path / "checkpoints" / str(steps[-1])
    if (path / "network.json").exists() and (path / "params").is_dir():
        return path, "policy"
    if (path / "meta").is_dir() and (path / "policy").is_dir():
        return path, "checkpoint"
    raise NotAPolicyError(f"{path} is not a policy ({HINT})")


def _read_json(path: Path) -> Optional[dict]:
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        raise IncompatibleError(f"{path}: unreadable JSON") from None
    return data if isinstance(data, dict) else None


def checkpoint_meta(folder: Path) -> Optional[dict]:
    """A checkpoint folder's meta (iteration, env_steps, network, config); None if it has none
    (``IncompatibleError`` if it is not JSON)."""
    folder = Path(folder)
    return _read_json(folder / "meta" / "metadata") if (folder / "meta").is_dir() else None


def open_versions(folder: Path) -> Optional[dict]:
    """What wrote the policy folder or checkpoint ``folder`` (``versions.json``, else the
    ``versions`` of its meta or config), without loading it; None if not recorded."""
    folder = Path(folder)
    versions = _read_json(folder / "versions.json")
    meta = checkpoint_meta(folder)
    for record in (meta, (meta or {}).get("config")):
        if versions is None and isinstance((record or {}).get("versions"), dict):
            versions = record["versions"]
    return versions


def open_policy(path) -> SavedPolicy:
    """The one way back in: a run directory, its ``policy/`` folder or one checkpoint folder
    -> ``SavedPolicy`` (the policy, its run's config, meta and versions)."""
    import jax
    import jax.numpy as jnp
    import orbax.checkpoint as ocp

    from aster_jax.networks import make_networks

    folder, kind = locate(path)
    run_dir = folder.parents[1] if kind == "checkpoint" else folder.parent
    verify_digest(folder)
    meta = checkpoint_meta(folder) if kind == "checkpoint" else None
    try:
        if kind == "policy":
            network = C.from_dict(NetworkConfig, json.loads((folder / "network.json").read_text()), "network")
        else:
            network = C.from_dict(NetworkConfig, (meta or {})["network"], "network")
        with ocp.StandardCheckpointer() as ckpt:
            abstract = jax.eval_shape(make_networks(network).init, jax.ShapeDtypeStruct((2,), jnp.uint32))
            params = ckpt.restore(folder / ("params" if kind == "policy" else "policy"), abstract)
    except Exception as e:  # noqa: BLE001 - orbax raises many kinds
        raise IncompatibleError(f"cannot load a policy from {folder}: {type(e).__name__}: {one_line(e)}") from None
    raw = (meta or {}).get("config")
    try:
        cfg = C.train_config_from_dict(raw) if raw else (read_config(run_dir) if (run_dir / "config.json").is_file()
                                                         else None)
    except C.ConfigError as e:
        raise RunError(f"{folder}: the run's config cannot be read ({one_line(e)})") from None
    return SavedPolicy(Policy(network, params), folder, kind, run_dir, cfg, meta, open_versions(folder))


def load_policy(path) -> Policy:
    """``open_policy(path).policy``."""
    return open_policy(path).policy


# ============================================================================ checkpoints
class Checkpoints:
    """The orbax checkpoints of a run (``RUN/checkpoints/N``), each with its digest."""

    def __init__(self, ckpt_dir: Path, keep: int, write_digests: bool = True):
        import orbax.checkpoint as ocp

        self.ocp, self.dir, self.write_digests = ocp, Path(ckpt_dir), write_digests
        self.manager = ocp.CheckpointManager(
            self.dir, options=ocp.CheckpointManagerOptions(max_to_keep=keep, create=True,
                                                           enable_async_checkpointing=False),
            item_names=("state", "policy", "meta"))

    def latest(self) -> Optional[int]:
        return self.manager.latest_step()

    def steps(self) -> list[int]:
        return sorted(self.manager.all_steps())

    def set_aside(self, steps, where: Path) -> list[Path]:
        """Move checkpoints ``steps`` out of the run's checkpoints (to ``where/N``); the paths."""
        moved = []
        for step in steps:
            dst = Path(where) / str(step)
            if dst.exists():
                dst = Path(where) / f"{step}-{time.strftime('%Y%m%d-%H%M%S')}"
            dst.parent.mkdir(parents=True, exist_ok=True)
            shutil.move(str(self.dir / str(step)), str(dst))
            moved.append(dst)
        self.manager.reload()
        return moved

    def restore(self, step: int, abstract: Any):
        """The TrainState of checkpoint ``step`` (``RunError`` when damaged or of another config)."""
        folder = self.dir / str(step)
        try:
            verify_digest(folder)
            restored = self.manager.restore(step, args=self.ocp.args.Composite(
                state=self.ocp.args.StandardRestore(abstract)))
        except Exception as e:  # noqa: BLE001
            why = one_line(e) if isinstance(e, RunError) else f"{type(e).__name__}: {one_line(e)}"
            raise RunError(f"checkpoint {folder} is corrupt or does not match this config: {why}") from None
        return restored["state"]

    def save(self, step: int, state: Any, params: Any, meta: dict) -> None:
        args = self.ocp.args
        self.manager.save(step, args=args.Composite(state=args.StandardSave(state), policy=args.StandardSave(params),
                                                    meta=args.JsonSave(meta)))
        self.manager.wait_until_finished()
        if self.write_digests:
            write_digest(self.dir / str(step))

    def close(self) -> None:
        self.manager.close()
