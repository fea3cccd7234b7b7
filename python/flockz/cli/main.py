"""The ``flockz`` command line.

Each command group is a module of this package: a module in :data:`COMMAND_MODULES`
exposes ``register(subparsers)``, which adds its parser and sets ``func`` (a callable taking the
parsed arguments and returning the exit code). This file only assembles them.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from flockz.exitcodes import EXIT_INTERRUPTED

#: Modules that contribute subcommands, in the order ``flockz --help`` lists them.
COMMAND_MODULES: tuple[str, ...] = (
    "flockz.cli.run",
    "flockz.cli.experiments",
    "flockz.cli.swarm",
    "flockz.cli.logs",
    "flockz.cli.bench",
    "flockz.cli.fleet",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="flockz",
        description="The bio-inspired 3D flocking model of Verdoucq et al.: batch runs and sweeps, "
        "benchmarks, and a distributed swarm of agent processes over Zenoh with MCAP logs.",
    )
    from flockz import __version__

    parser.add_argument("--version", action="version", version=f"flockz {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
