"""``flockz up`` and the processes of a swarm: ``agent``, ``sim-node``, ``record``, ``replay``, ``router``.

Each process command is its runtime module's own options and ``main`` (:data:`flockz.runtime.PROCESSES`),
so that ``flockz agent ...`` and ``python -m flockz.runtime agent ...`` are the same program.
"""

from __future__ import annotations

import argparse
import importlib


def cmd_up(args: argparse.Namespace) -> int:
    from flockz.runtime import launcher

    return launcher.main(args)


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``up`` and the process commands to the ``flockz`` command line."""
    from flockz.runtime import PROCESSES, launcher

    p = sub.add_parser(
        "up", help="launch a local swarm: embedded router, sim, N agent processes, recorder",
        description="Launch a whole swarm on this machine: an embedded Zenoh router, the sim node, "
        "N agent processes and (with --record) the recorder; show a live status line; print the "
        "run summary and write the figures at the end. Ctrl-C or any child's failure stops every "
        "process.")
    launcher.add_arguments(p)
    p.set_defaults(func=cmd_up)
    for role, name in PROCESSES.items():
        module = importlib.import_module(name)
        p = sub.add_parser(role, help=module.HELP, description=module.DESCRIPTION)
        module.add_arguments(p)
        p.set_defaults(func=module.main)
