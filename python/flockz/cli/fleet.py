"""``flockz certs``: the swarm CA, node certificates and their Zenoh configurations.

``flockz certs init DIR --swarm S`` makes the swarm CA; ``flockz certs issue DIR ROLE [ID]`` one
node's key and certificate (``flockz certs issue DIR swarm --agents N`` all of them at once);
``flockz certs configs DIR ...`` the Zenoh configs (mutual TLS, access rules) of the router and
every member; ``flockz certs show FILE`` what a certificate says. ``flockz router`` runs a Zenoh
router (see :mod:`flockz.runtime.router`). deploy/README.md walks through them.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable

from flockz.exitcodes import EXIT_FAILED, EXIT_OK, EXIT_USAGE
from flockz.fleet import certs, secure


def cmd_certs_init(args: argparse.Namespace) -> int:
    path = certs.init(args.dir, args.swarm, days=args.days, force=args.force)
    print(f"CA of swarm {args.swarm}: {path} (keep {path.with_name(certs.CA_KEY)} secret, off the drones)")
    return EXIT_OK


def cmd_certs_issue(args: argparse.Namespace) -> int:
    if args.role == "swarm":
        if args.agents is None:
            print("flockz certs issue DIR swarm needs --agents N", file=sys.stderr)
            return EXIT_USAGE
        issued = certs.issue_swarm(
            args.dir, args.agents, routers=args.routers, router_hosts=args.host, force=args.force
        )
    else:
        issued = [
            certs.issue(args.dir, args.role, args.id, hosts=args.host, days=args.days, force=args.force)
        ]
    for files in issued:
        print(f"{files.common_name}: {files.cert} {files.key}")
    return EXIT_OK


def cmd_certs_configs(args: argparse.Namespace) -> int:
    swarm = args.swarm or certs.ca_swarm(args.dir)
    paths = secure.write_swarm_configs(
        args.dir,
        swarm,
        args.agents,
        args.connect,
        router_listen=args.listen or secure.DEFAULT_LISTEN,
        router_name=args.router_name,
        router_connect=args.peer,
        out_dir=args.out,
        check_files=not args.no_check,
    )
    for path in paths:
        print(path)
    return EXIT_OK


def cmd_certs_show(args: argparse.Namespace) -> int:
    print(json.dumps(certs.describe(args.file), indent=2))
    return EXIT_OK


Command = Callable[[argparse.Namespace], int]


def _clear_cert_errors(func: Command) -> Command:
    # Certificate problems are the operator's to fix: one line, not a traceback.
    def wrapped(args: argparse.Namespace) -> int:
        try:
            return func(args)
        except certs.CertError as exc:
            print(f"flockz certs: {exc}", file=sys.stderr)
            return EXIT_FAILED

    return wrapped


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``certs`` to the ``flockz`` command line."""
    p = sub.add_parser("certs", help="the swarm CA and node certificates, and their Zenoh configs")
    csub = p.add_subparsers(
        dest="certs_command", metavar="ACTION", required=True, help="init, issue, configs or show"
    )

    q = csub.add_parser("init", help="create the swarm CA (ca.pem, ca.key)")
    q.add_argument("dir", help="certificate directory (created if missing)")
    q.add_argument("--swarm", required=True, help="swarm name")
    q.add_argument("--days", type=int, default=certs.CA_DAYS, help="validity, days")
    q.add_argument("--force", action="store_true", help="replace an existing CA")
    q.set_defaults(func=_clear_cert_errors(cmd_certs_init))

    q = csub.add_parser("issue", help="create a node's key and certificate (<cn>.key, <cn>.pem)")
    q.add_argument("dir", help="certificate directory made by `flockz certs init`")
    q.add_argument("role", choices=[*certs.ROLES, "swarm"], help="node role, or `swarm` for every node")
    q.add_argument("id", type=int, nargs="?", default=None, help="agent id (or router index)")
    q.add_argument(
        "--host",
        action="append",
        default=[],
        metavar="NAME_OR_IP",
        help="extra DNS name or IP in the certificate (a router's address as clients dial it)",
    )
    q.add_argument("--agents", type=int, default=None, help="with `swarm`: agent ids 0..N-1")
    q.add_argument("--routers", type=int, default=1, help="with `swarm`: number of routers")
    q.add_argument("--days", type=int, default=certs.NODE_DAYS, help="validity, days")
    q.add_argument("--force", action="store_true", help="replace existing files")
    q.set_defaults(func=_clear_cert_errors(cmd_certs_issue))

    q = csub.add_parser("configs", help="write the router's and members' Zenoh configs (mTLS + ACL)")
    q.add_argument("dir", help="certificate directory")
    q.add_argument("--agents", type=int, required=True, help="swarm size: agent ids 0..N-1")
    q.add_argument("--swarm", default=None, help="swarm name (default: the CA's)")
    q.add_argument(
        "--connect",
        action="append",
        required=True,
        metavar="ENDPOINT",
        help="router endpoint members dial, e.g. tls/flockz-router:7447 (repeatable: failover order)",
    )
    q.add_argument("--listen", action="append", default=[], metavar="ENDPOINT", help="router listen endpoint")
    q.add_argument("--router-name", default="router", help="the router's certificate name")
    q.add_argument("--peer", action="append", default=[], metavar="ENDPOINT", help="peer router to dial")
    q.add_argument("--out", default=None, help="output directory (default: DIR/zenoh)")
    q.add_argument(
        "--no-check",
        action="store_true",
        help="do not require the certificate files (paths for another host)",
    )
    q.set_defaults(func=_clear_cert_errors(cmd_certs_configs))

    q = csub.add_parser("show", help="print a certificate's subject, names and validity")
    q.add_argument("file", help="a certificate (.pem)")
    q.set_defaults(func=_clear_cert_errors(cmd_certs_show))
