"""The ``aster-jax`` command line. Thin: it parses arguments and calls library functions.

Subcommands are registered in ``_SUBCOMMANDS``; each has an ``add_arguments(parser)`` and a
``run(args) -> int``. Library code never imports this module.
"""

from __future__ import annotations

import argparse
import sys


def _add_simulate(p: argparse.ArgumentParser) -> None:
    p.add_argument("--manoeuvre", choices=["hover", "swing", "toss"], default="swing",
                   help="scripted manoeuvre: hover, a payload swing under hover thrust, or a "
                        "toss that slackens and re-tautens the cable (default: swing)")
    p.add_argument("--seconds", type=float, default=3.0, help="simulated time (s)")
    p.add_argument("--out", default="runs/simulate.png", help="figure path (PNG)")


def _run_simulate(args: argparse.Namespace) -> int:
    from aster_jax import scripted

    if args.seconds <= 0 or args.seconds > 600:
        print(f"error: --seconds must be in (0, 600], got {args.seconds}", file=sys.stderr)
        return 2
    summary = scripted.run_and_plot(args.manoeuvre, args.seconds, args.out)
    for k, v in summary.items():
        print(f"{k}: {v}")
    return 0


def _add_train(p: argparse.ArgumentParser) -> None:
    p.add_argument("--preset", default="default",
                   help="starting config: default (the paper's settings, sized for this machine), "
                        "smoke (about a minute on a CPU) or point_mass (test task)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="NAME=VALUE",
                   help="override a config field, e.g. --set ppo.num_envs=256 --set env.L=0.5 "
                        "(a unique field name may drop its section: --set num_envs=256); repeatable")
    p.add_argument("--out", default=None, help="run directory (default: runs/TASK-DATE-TIME)")
    p.add_argument("--resume", default=None, metavar="RUN_DIR",
                   help="continue the run in RUN_DIR from its last checkpoint")
    p.add_argument("--max-calls", type=int, default=None,
                   help="stop after this many compiled calls (resume later with --resume)")
    p.add_argument("--no-progress", action="store_true", help="no progress line")
    p.add_argument("--cache-dir", default=None,
                   help="JAX persistent compilation cache (default $ASTER_JAX_CACHE or ~/.cache/aster_jax/xla)")
    p.add_argument("--print-config", action="store_true", help="print the resolved config as JSON and exit")


def _run_train(args: argparse.Namespace) -> int:
    import json

    from aster_jax import train

    try:
        if args.print_config:
            cfg = train.apply_overrides(train.preset(args.preset), args.overrides)
            print(json.dumps(train.config_to_dict(cfg), indent=2))
            return 0
        config = None if args.resume else train.preset(args.preset)
        result = train.train(config, args.out, resume=args.resume, overrides=args.overrides,
                             progress=not args.no_progress, max_calls=args.max_calls, cache_dir=args.cache_dir)
    except train.TrainError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    sps = result.steps_this_run / result.train_s if result.train_s > 0 else float("nan")
    print(f"run: {result.run_dir}")
    print(f"iterations: {result.iterations}  env_steps: {result.env_steps}")
    print(f"compile_s: {result.compile_s:.1f}  train_s: {result.train_s:.1f}  env_steps_per_s: {sps:,.0f}")
    for k in ("episode/return", "episode/length", "episode/traversals", "episode/success"):
        if k in result.last_metrics:
            print(f"{k}: {result.last_metrics[k]:.3f}")
    if result.interrupted:
        print(f"interrupted; continue with: aster-jax train --resume {result.run_dir}", file=sys.stderr)
        return 130
    return 0


def _lazy(module: str, func: str):
    """A function that imports ``aster_jax.<module>`` only when called (fast --help, and the
    package works without the optional extras such as torch)."""

    def call(*args):
        import importlib

        return getattr(importlib.import_module(f"aster_jax.{module}"), func)(*args)

    return call


_SUBCOMMANDS = {
    "simulate": ("simulate a scripted manoeuvre of the hybrid dynamics and plot it",
                 _add_simulate, _run_simulate),
    "train": ("train the ASTER policy with PPO (run directory with config, metrics, checkpoints, policy)",
              _add_train, _run_train),
    "expert": ("train a closed-loop expert for the inverted gates by gradient through the dynamics "
               "(for ppo.expert_coef)", _lazy("expert", "add_expert_arguments"), _lazy("expert", "run_expert")),
    "eval": ("fly tracks deterministically with a policy: per-track report and 3D figures",
             _lazy("evaluate", "add_eval_arguments"), _lazy("evaluate", "run_eval")),
    "export": ("export a policy to a torch state_dict, TorchScript and a JSON sidecar for the flight computer",
               _lazy("export", "add_export_arguments"), _lazy("export", "run_export")),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="aster-jax",
        description="Train and fly attitude-aware policies for a quadrotor with a cable-suspended payload.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (help_text, add_args, _) in _SUBCOMMANDS.items():
        add_args(sub.add_parser(name, help=help_text, description=help_text))
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 0
    _, _, run = _SUBCOMMANDS[args.command]
    try:
        return run(args)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
