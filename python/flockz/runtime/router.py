"""The router process: a standalone Zenoh router, for multi-host swarms and the namespace recipe.

``zenohd`` is not part of the Python wheel; this runs the same router inside zenoh-python: a
session in ``router`` mode, configured from a JSON5 file (deploy/zenoh/, or one that
:mod:`flockz.fleet.secure` writes), from ``--listen``/``--connect`` endpoints, or from a
certificate directory (``--certs``: mutual TLS and the swarm's access rules, built on the fly).
It serves until SIGINT or SIGTERM and says on stderr when it listens (:data:`READY_PREFIX`), so
that scripts and service managers can wait for it.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Final

import zenoh

from flockz.bus import transport
from flockz.exitcodes import EXIT_OK
from flockz.fleet import secure
from flockz.runtime.process import Process, UsageError

#: What the router prints on stderr once it listens (scripts wait for this prefix).
READY_PREFIX = "flockz router: listening on"


def router_config(
    *,
    config_file: str | Path | None = None,
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
) -> zenoh.Config:
    """The router's ``zenoh.Config``: the file if given, with ``listen``/``connect`` overriding it.

    Without a file and without ``listen``, the router listens on ``tcp/0.0.0.0:7447`` (Zenoh's
    usual port); multicast scouting stays off unless a file turns it on, so that a router never
    joins another swarm's network by accident.
    """
    if config_file is None and not listen:
        listen = ("tcp/0.0.0.0:7447",)
    config = transport.make_config("router", connect, listen, config_file)
    if connect and config_file is None:
        # A router dialling its peer router keeps retrying: the pair heals when the peer returns.
        config.insert_json5("connect/timeout_ms", "-1")
        config.insert_json5("connect/exit_on_failure", "false")
    return config


def listen_endpoints(config: zenoh.Config) -> list[str]:
    """The listen endpoints a config names (for the ready line)."""
    try:
        value = json.loads(config.get_json("listen/endpoints"))
    except (zenoh.ZError, ValueError):
        return []
    if isinstance(value, dict):
        value = value.get("router", [])
    return [str(v) for v in value] if isinstance(value, list) else []


HELP: Final = "run a standalone Zenoh router (for agents on several machines)"
DESCRIPTION: Final = ("A Zenoh router inside zenoh-python, configured from a JSON5 file, from endpoints, "
                      "or from a certificate directory (mutual TLS and the swarm's access rules).")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``flockz router``."""
    parser.add_argument(
        "--zenoh-config",
        default=None,
        metavar="FILE",
        help="Zenoh JSON5 config file (e.g. from deploy/zenoh/)",
    )
    parser.add_argument(
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to listen on, e.g. tcp/0.0.0.0:7447 or tls/0.0.0.0:7447 (repeatable)",
    )
    parser.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="another router to connect to, for a redundant pair (repeatable)",
    )
    secure_group = parser.add_argument_group(
        "secure (mutual TLS and access rules from a certificate directory)"
    )
    secure_group.add_argument(
        "--certs", default=None, metavar="DIR", help="certificate directory (flockz certs)"
    )
    secure_group.add_argument("--swarm", default=None, help="swarm name (default: the CA's)")
    secure_group.add_argument("--agents", type=int, default=None, help="swarm size: agent ids 0..N-1")
    secure_group.add_argument(
        "--name", default="router", help="this router's certificate name (router or router-<k>)"
    )


def config_from_args(args: argparse.Namespace) -> zenoh.Config:
    """The ``zenoh.Config`` the parsed options describe; :class:`UsageError` for a bad combination."""
    if args.certs is not None:
        if args.zenoh_config is not None:
            raise UsageError("give --certs or --zenoh-config, not both")
        if args.agents is None:
            raise UsageError("--certs needs --agents (the swarm size)")
        from flockz.fleet import certs

        swarm = args.swarm or certs.ca_swarm(args.certs)
        path = secure.secure_router_config(
            args.certs,
            swarm,
            args.agents,
            listen=args.listen or secure.DEFAULT_LISTEN,
            connect=args.connect,
            name=args.name,
        )
        return transport.make_config(config_file=path)
    return router_config(config_file=args.zenoh_config, listen=args.listen, connect=args.connect)


class RouterProcess(Process):
    """``flockz router``: open the router, announce its endpoints, serve until stopped."""

    role = "router"

    def check(self) -> None:
        try:
            self.config = config_from_args(self.args)
        except zenoh.ZError as exc:
            raise UsageError(f"bad router configuration: {exc}") from None

    def open_session(self) -> zenoh.Session:
        return zenoh.open(self.config)

    def serve(self, session: zenoh.Session, stop: threading.Event) -> int:
        endpoints = ", ".join(listen_endpoints(self.config)) or "(no endpoint)"
        print(f"{READY_PREFIX} {endpoints}", file=sys.stderr, flush=True)
        stop.wait()
        print("flockz router: stopped", file=sys.stderr, flush=True)
        return EXIT_OK


def main(args: argparse.Namespace) -> int:
    """``flockz router``."""
    return RouterProcess(args).main()
