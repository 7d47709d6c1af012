"""The ``aster-jax`` command line: it parses arguments and calls the library, nothing more.

Every subcommand has an ``_add_<name>(parser)`` and a ``_run_<name>(args) -> exit code``;
the library functions they call take typed arguments (``config.TrainConfig``,
``evaluate.evaluate_policy``, ``export.export_policy``, ``expert.train_expert``,
``recipe.run_recipe``) and are what the notebooks call too. Heavy modules are imported
inside the ``_run_*`` functions, so ``--help`` is fast and torch stays optional.
A user-facing error is one line on stderr and exit code 2; an interruption exits 130.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from pathlib import Path


def _error(message) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


class OutputPathError(ValueError):
    """An output path that cannot be written (checked before any work is done)."""


def _check_output(path, what: str, folder: bool = True) -> None:
    """Fail fast, in one line, where ``path`` (a folder to create or fill, or a file) cannot be
    written: a file in the way, a file among its parents, or no write permission."""
    p = Path(path).expanduser().absolute()
    if p.exists():
        if folder and not p.is_dir():
            raise OutputPathError(f"{what} {path}: is a file, not a folder")
        if not folder and p.is_dir():
            raise OutputPathError(f"{what} {path}: is a folder, not a file")
        target = p if folder else p.parent
    else:
        target = p.parent
        while not target.exists():
            target = target.parent
        if not target.is_dir():
            raise OutputPathError(f"{what} {path}: {target} is a file, not a folder")
    if not os.access(target, os.W_OK | os.X_OK):
        raise OutputPathError(f"{what} {path}: no permission to write in {target}")


# ----------------------------------------------------------------------------- simulate
def _add_simulate(p: argparse.ArgumentParser) -> None:
    p.add_argument("--manoeuvre", choices=["hover", "swing", "toss"], default="swing",
                   help="scripted manoeuvre: hover, a payload swing under hover thrust, or a "
                        "toss that slackens and re-tautens the cable (default: swing)")
    p.add_argument("--seconds", type=float, default=3.0, help="simulated time (s)")
    p.add_argument("--out", default="runs/simulate.png", help="figure path (PNG)")


def _run_simulate(args: argparse.Namespace) -> int:
    from aster_jax import scripted

    if not 0 < args.seconds <= 600:
        return _error(f"--seconds must be in (0, 600], got {args.seconds}")
    _check_output(args.out, "--out", folder=False)
    summary = scripted.run_and_plot(args.manoeuvre, args.seconds, args.out)
    for k, v in summary.items():
        print(f"{k}: {v}")
    return 0


# ----------------------------------------------------------------------------- train
def _add_train(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", default="default",
                   help="starting config: default (the paper's settings, sized for this machine), aster (the "
                        "from-scratch recipe that learns inverted flight here: the gate revealed at 1.5 m, roll "
                        "seeds, a stall priced as a crash; results/screening.md) or smoke "
                        "(3,072 env-steps: 1.5 minutes on a 2-core CPU with a cold compilation cache, mostly compiling; "
                        "tens of seconds with a warm one, which skips XLA but still traces the program)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="NAME=VALUE",
                   help="override a config field, e.g. --set ppo.num_envs=256 --set env.traversal.L=0.5 (a unique "
                        "field name may drop its groups: --set r_bound=50); repeatable; with --recipe, applied to "
                        "every training stage")
    p.add_argument("--out", default=None, help="run directory (default: runs/aster-DATE-TIME)")
    p.add_argument("--resume", default=None, metavar="RUN_DIR", help="continue the run in RUN_DIR from its last checkpoint")
    p.add_argument("--recipe", default=None, metavar="NAME|FILE",
                   help="train a recipe's stages into --out (e.g. 'lineage', the shipped policy's; see "
                        "src/aster_jax/recipes/); the same command resumes an interrupted recipe")
    p.add_argument("--until", default="", metavar="STAGE", help="with --recipe: stop after this stage")
    p.add_argument("--max-calls", type=int, default=None,
                   help="stop after this many compiled calls (resume later with --resume)")
    p.add_argument("--no-progress", action="store_true", help="no progress line")
    p.add_argument("--cache-dir", default=None,
                   help="JAX persistent compilation cache (default $ASTER_JAX_CACHE or ~/.cache/aster_jax/xla)")
    p.add_argument("--print-config", action="store_true", help="print the resolved config as JSON and exit")
    g = p.add_argument_group("several processes or hosts (jax.distributed; README, 'Several processes')")
    g.add_argument("--distributed", action="store_true",
                   help="join a multi-process run: the env batch splits over the devices of all processes, "
                        "process 0 writes the run directory (which must be on a shared file system)")
    g.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help="process 0's address (default: $JAX_COORDINATOR_ADDRESS or the cluster's, e.g. SLURM)")
    g.add_argument("--num-processes", type=int, default=None, help="processes in all (default: the cluster's)")
    g.add_argument("--process-id", type=int, default=None, help="this process's index, 0 .. N-1")


def _run_train(args: argparse.Namespace) -> int:
    if (args.coordinator or args.num_processes is not None or args.process_id is not None) and not args.distributed:
        return _error("--coordinator, --num-processes and --process-id go with --distributed")
    if args.distributed:  # before anything touches a device (importing config does)
        from aster_jax import distributed

        try:
            distributed.init(args.coordinator, args.num_processes, args.process_id)
        except (ValueError, RuntimeError) as e:
            return _error(f"--distributed: {str(e).strip().splitlines()[0]}")
    from aster_jax import config as C  # no jax: the config and every --set are checked first
    from aster_jax import rundir

    try:
        if args.recipe:
            return _run_recipe(args)
        if args.print_config:
            print(C.dumps(C.apply_overrides(C.preset(args.preset), args.overrides)))
            return 0
        if args.resume:
            C.apply_overrides(rundir.read_config(args.resume), args.overrides)
            config, overrides = None, args.overrides  # train checks which fields a resume may change
        else:
            config, overrides = C.apply_overrides(C.preset(args.preset), args.overrides), []
        if args.out and not args.resume:
            _check_output(args.out, "--out")
    except (C.ConfigError, rundir.RunError) as e:
        return _error(e)
    from aster_jax import train

    try:
        result = train.train(config, args.out, resume=args.resume, overrides=overrides,
                             progress=not args.no_progress, max_calls=args.max_calls, cache_dir=args.cache_dir)
    except train.TrainError as e:
        return _error(e)
    print(f"run: {result.run_dir}")
    print(f"iterations: {result.iterations}  env_steps: {result.env_steps}")
    if result.steps_this_run > 0:
        print(f"compile_s: {result.compile_s:.1f}  train_s: {result.train_s:.1f}  "
              f"env_steps_per_s: {result.steps_this_run / result.train_s:,.0f}"
              + (f"  eval_s: {result.eval_s:.1f}" if result.eval_s else ""))
    elif not result.interrupted:
        print("nothing to train: the run had already reached ppo.total_env_steps")
    for k in ("episode/return", "episode/length", "episode/traversals", "episode/success", "eval/success",
              "eval/inverted_from_flight_passed", "eval/inverted_from_flight_reached"):
        if k in result.last_metrics and result.last_metrics[k] == result.last_metrics[k]:  # not NaN
            print(f"{k}: {result.last_metrics[k]:.3f}")
    if result.interrupted:
        print(f"interrupted; continue with: aster-jax train --resume {result.run_dir}", file=sys.stderr)
        return 130
    return 0


def _run_recipe(args: argparse.Namespace) -> int:
    from aster_jax import recipe

    if not args.out:
        return _error("--recipe needs --out DIR (one folder per stage goes there)")
    if args.resume:
        return _error("--recipe resumes by itself: run the same command again")
    _check_output(args.out, "--out")
    try:
        r = recipe.load_recipe(args.recipe)
        ran = recipe.run_recipe(r, args.out, extra=args.overrides, until=args.until, progress=not args.no_progress)
    except recipe.RecipeError as e:
        return _error(e)
    except KeyboardInterrupt:
        print(f"interrupted; continue with the same command (aster-jax train --recipe {args.recipe} "
              f"--out {args.out})", file=sys.stderr)
        return 130
    print(f"recipe {r.name}: {len(ran)} stage(s) run, {args.out}/{(args.until or r.stages[-1].name)} is the last")
    return 0


# ----------------------------------------------------------------------------- expert
def _add_expert(p: argparse.ArgumentParser) -> None:
    from aster_jax.expert_config import ExpertConfig

    p.add_argument("policy", help="the starting policy: a run directory, its policy/ folder or a checkpoint")
    p.add_argument("--out", required=True, help="folder of the expert (policy/, config.json, expert.json)")
    for f in dataclasses.fields(ExpertConfig):
        p.add_argument("--" + f.name.replace("_", "-"), type=type(f.default), default=f.default,
                       help=f"(default {f.default})")
    p.add_argument("--no-progress", action="store_true", help="no report lines")


def _run_expert(args: argparse.Namespace) -> int:
    from aster_jax import expert, rundir, train

    try:
        cfg = expert.ExpertConfig(**{f.name: getattr(args, f.name) for f in dataclasses.fields(expert.ExpertConfig)})
    except ValueError as e:
        return _error(e)
    _check_output(args.out, "--out")
    train.enable_compilation_cache()
    try:
        last = expert.train_expert(args.policy, args.out, cfg, progress=not args.no_progress)
    except rundir.RunError as e:
        return _error(e)
    except KeyboardInterrupt:
        print(f"interrupted; the expert so far is in {args.out}", file=sys.stderr)
        return 130
    print(f"expert: {Path(args.out) / 'policy'} (iteration {last['iteration']})  passed: gate cases "
          f"{last['pass_gate']:.1%}, hover cases {last['pass_hover']:.1%}")
    return 0


# ----------------------------------------------------------------------------- eval
def _add_eval(p: argparse.ArgumentParser) -> None:
    from aster_jax.catalog import NAMED_TRACKS

    p.add_argument("policy", metavar="POLICY", help="run directory, its policy/ folder, or a checkpoint folder")
    p.add_argument("--track", action="append", default=None, metavar="NAME|FILE|random",
                   help=f"track to fly: a named track ({', '.join(NAMED_TRACKS)}), a JSON track file, or "
                        "'random' (--num-tracks random tracks of the evaluation protocol, SPEC §7); "
                        "repeatable (default: ribbon)")
    p.add_argument("--run-sampler", action="store_true",
                   help="draw random tracks with the run's own sampler and time limit (env.sampler, "
                        "env.episode.length_s) instead of the evaluation protocol's")
    p.add_argument("--num-tracks", type=int, default=200, help="random tracks to fly (default 200, the paper's)")
    p.add_argument("--num-waypoints", type=int, default=10, help="waypoints per random track (default 10)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random tracks (default 0)")
    p.add_argument("--payload-mass-scale", type=float, default=1.0,
                   help="payload mass as a multiple of the nominal one (Table III: 0.6 .. 1.4)")
    p.add_argument("--cable-length-scale", type=float, default=1.0,
                   help="cable length as a multiple of the nominal one (Table III: 0.6 .. 1.4)")
    p.add_argument("--time-limit", type=float, default=None, metavar="S",
                   help="seconds each track may take, for every track flown (default: the track's own; "
                        "random tracks: 10 s, the protocol's; with --run-sampler the run's own)")
    p.add_argument("--out", default=None, help="output folder (default: RUN_DIR/eval)")
    p.add_argument("--no-figure", action="store_true", help="write no figures")
    p.add_argument("--plot-tracks", type=int, default=1, help="random tracks to draw (default: the first)")
    p.add_argument("--animate", action="store_true", help="also write a GIF of each drawn flight (needs pillow)")
    p.add_argument("--keyframe-dt", type=float, default=0.25, help="seconds between keyframes in the figure")


def _run_eval(args: argparse.Namespace) -> int:
    if args.out:
        _check_output(args.out, "--out")
    from aster_jax import rundir

    from aster_jax.catalog import unknown_track

    try:
        rundir.locate(args.policy)  # a bad path or track is answered before jax is imported
    except rundir.RunError as e:
        return _error(e)
    for spec in args.track or []:
        if unknown_track(spec):
            return _error(unknown_track(spec))
    from aster_jax import evaluate, report as ev

    try:
        rep = ev.evaluate_policy(args.policy, args.track or ["ribbon"], num_tracks=args.num_tracks,
                                 num_waypoints=args.num_waypoints, seed=args.seed, run_sampler=args.run_sampler,
                                 payload_mass_scale=args.payload_mass_scale,
                                 cable_length_scale=args.cable_length_scale, time_limit=args.time_limit,
                                 out=args.out, figures=not args.no_figure, plot_tracks=args.plot_tracks,
                                 animate=args.animate, keyframe_dt=args.keyframe_dt)
    except evaluate.EvalError as e:
        return _error(e)
    limit = f"   time limit {args.time_limit:g} s" if args.time_limit is not None else ""
    metrics = rep.result.metrics
    print(f"policy: {args.policy}   payload mass x{args.payload_mass_scale:g}, cable length "
          f"x{args.cable_length_scale:g}{limit}   ({len(metrics)} track(s), {rep.result.wall_s:.1f} s)")
    named = [m for m in metrics if not m["track"].startswith("random-")]
    randoms = [m for m in metrics if m["track"].startswith("random-")]
    print(f"{'track':<18}{'passed':>8}  {'result':<24}{'time s':>8}{'avg m/s':>9}{'max m/s':>9}{'above s':>9}")
    for m in named + randoms[:5]:
        print(f"{m['track']:<18}{m['waypoints_passed']:>4}/{m['n_waypoints']:<3}  {ev.result_line(m):<24}"
              f"{ev._fmt(m['completion_time_s']):>8}{ev._fmt(m['avg_speed_mps']):>9}{ev._fmt(m['max_speed_mps']):>9}"
              f"{ev._fmt(m['payload_above_rotor_s']):>9}")
    if len(randoms) > 5:
        print(f"... ({len(randoms) - 5} more random tracks in metrics.csv)")
    if rep.random_summary:
        print(f"random ({len(randoms)} tracks, {args.num_waypoints} waypoints, seed {args.seed}): "
              f"{ev.summary_line(rep.random_summary)}")
    for note in rep.notes:
        print(note)
    figures = len(rep.files) - 3
    print(f"wrote {', '.join(str(f) for f in rep.files[:3])}" + (f", {figures} figure(s)" if figures else ""))
    return 0


# ----------------------------------------------------------------------------- export
def _add_export(p: argparse.ArgumentParser) -> None:
    p.add_argument("policy", metavar="POLICY", help="run directory, its policy/ folder, or RUN/checkpoints/N")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (created)")
    p.add_argument("--input-units", choices=["physical", "scaled"], default="physical",
                   help="module input: physical units (m, m/s; the k_q/k_v/k_l scaling is folded in, "
                        "default) or the env's scaled observation")
    p.add_argument("--check-samples", type=int, default=2000,
                   help="observations for the parity check and the C++ check files (default 2000)")
    p.add_argument("--onnx", action="store_true", help="also write policy.onnx (needs the onnx package)")
    p.add_argument("--write-demo-policy", action="store_true",
                   help="first write export.demo_policy() (random widened weights) to POLICY, then export it "
                        "(deploy/build_and_check.sh)")


def _run_export(args: argparse.Namespace) -> int:
    _check_output(args.out, "--out")
    if args.write_demo_policy:
        _check_output(args.policy, "POLICY")
    else:
        from aster_jax import rundir

        try:
            rundir.locate(args.policy)  # a bad path is answered before torch and jax are imported
        except rundir.RunError as e:
            return _error(e)
    from aster_jax import export

    try:
        if args.write_demo_policy:
            from aster_jax import rundir

            rundir.save_policy(Path(args.policy), *export.demo_policy())
        result = export.export_policy(args.policy, args.out, onnx=args.onnx, check_samples=args.check_samples,
                                      input_units=args.input_units)
    except export.ExportError as e:
        return _error(e)
    src = result.sidecar["source"]
    print(f"exported {src['path']} (sha256 {src['sha256'][:12]}) -> {result.out_dir}")
    for role, name in result.files.items():
        print(f"  {role}: {name}")
    print("parity max |torch - jax|: " + ", ".join(f"{k} {v:.2e}" for k, v in result.max_abs_err.items()))
    return 0


_SUBCOMMANDS = {
    "simulate": ("simulate a scripted manoeuvre of the hybrid dynamics and plot it", _add_simulate, _run_simulate),
    "train": ("train the ASTER policy with PPO (run directory with config, metrics, checkpoints, policy), "
              "or a recipe's stages", _add_train, _run_train),
    "expert": ("train a closed-loop expert for the inverted gates by gradient through the dynamics "
               "(for ppo.expert_coef)", _add_expert, _run_expert),
    "eval": ("fly tracks deterministically with a policy: per-track report and 3D figures", _add_eval, _run_eval),
    "export": ("export a policy to a torch state_dict, TorchScript and a JSON sidecar for the flight computer",
               _add_export, _run_export),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="aster-jax",
        description="Train and fly attitude-aware policies for a quadrotor with a cable-suspended payload.")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (help_text, add_args, _) in _SUBCOMMANDS.items():
        add_args(sub.add_parser(name, help=help_text, description=help_text))
    return parser


def main(argv: list[str] | None = None) -> int:
    # XLA's C++ warnings (e.g. "Assume version compatibility" on every persistent-cache hit)
    # are noise to a user; its errors still show. Set TF_CPP_MIN_LOG_LEVEL=0 to see them all.
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    _, _, run = _SUBCOMMANDS[args.command]
    try:
        return run(args)
    except OutputPathError as e:
        return _error(e)
    except OSError as e:  # an output that became unwritable while the command ran
        where = f"{e.filename}: " if getattr(e, "filename", None) else ""
        return _error(f"{where}{e.strerror or type(e).__name__}")
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
