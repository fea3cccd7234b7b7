"""``flockz router``: a standalone Zenoh router, for multi-host swarms and the namespace recipe.

Agents on separate machines reach each other through Zenoh routers (ARCHITECTURE.md, "Where it
goes past one machine"). ``zenohd`` is not part of the Python wheel; this command runs the same
router inside zenoh-python: a session in ``router`` mode, configured from a JSON5 file (the ones
in deploy/zenoh/, or those :mod:`flockz.secure` writes), from ``--listen``/``--connect``
endpoints, or from a certificate directory (``--certs``: mutual TLS and the swarm's access rules,
built on the fly).

It runs until SIGINT or SIGTERM, and says on stderr when it listens, so that scripts and service
managers can wait for it. Run as ``flockz router ...`` or ``python -m flockz.router ...``.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path
from types import FrameType

import zenoh

from flockz import secure, transport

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


def run_router(
    config: zenoh.Config, stop_event: threading.Event, ready_event: threading.Event | None = None
) -> None:
    """Open the router, set ``ready_event``, and serve until ``stop_event`` is set."""
    session = zenoh.open(config)
    try:
        if ready_event is not None:
            ready_event.set()
        stop_event.wait()
    finally:
        session.close()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The router's options, shared by ``flockz router`` and ``python -m flockz.router``."""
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
    """The ``zenoh.Config`` the parsed options describe."""
    if args.certs is not None:
        if args.zenoh_config is not None:
            raise SystemExit("flockz router: give --certs or --zenoh-config, not both")
        if args.agents is None:
            raise SystemExit("flockz router: --certs needs --agents (the swarm size)")
        from flockz import certs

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


def run_from_args(args: argparse.Namespace) -> int:
    """Run the router the options describe until SIGINT/SIGTERM; the exit code."""
    config = config_from_args(args)
    stop = threading.Event()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    ready = threading.Event()

    def announce() -> None:
        if ready.wait():
            endpoints = ", ".join(listen_endpoints(config)) or "(no endpoint)"
            print(f"{READY_PREFIX} {endpoints}", file=sys.stderr, flush=True)

    threading.Thread(target=announce, daemon=True).start()
    try:
        run_router(config, stop, ready)
    except zenoh.ZError as exc:
        print(f"flockz router: {exc}", file=sys.stderr)
        return 1
    print("flockz router: stopped", file=sys.stderr)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m flockz.router", description=__doc__.split("\n\n")[0])
    add_arguments(parser)
    return run_from_args(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
