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


_SUBCOMMANDS = {
    "simulate": ("simulate a scripted manoeuvre of the hybrid dynamics and plot it",
                 _add_simulate, _run_simulate),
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
