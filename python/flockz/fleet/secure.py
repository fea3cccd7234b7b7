"""Zenoh configurations of a secure swarm: mutual TLS on every link, access rules on every router.

flockz configures what Zenoh provides rather than a protocol of its own: routers listen on TLS
only and require a certificate signed by the swarm CA; on the routers, access rules matched by
certificate common name let agent ``i`` publish only as agent ``i``, only the sim publish the
sim's keys and answer ``sim/config``, and the recorder and the viewer (``flockz live``) only
subscribe. The tables
:data:`PUBLISH`, :data:`TOKENS` and :data:`SERVE` say who may say what; the builders return plain
dicts and the writers put them in ``.json5`` files. docs/architecture.md, "Security", and
deploy/README.md explain the rules and how to use them.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, Final

import zenoh

from flockz.bus import keys, transport
from flockz.fleet import certs

#: Key patterns (below ``flockz/<swarm>/``) each role may publish; ``{id}`` is the agent's id.
PUBLISH: Final[dict[str, tuple[str, ...]]] = {
    "agent": ("agent/{id}/cmd", "agent/{id}/state", "agent/{id}/diag"),
    "sim": ("vehicle/*/telemetry", "intruder/*/state", "params", "clock", "sim/status", "view/scene",
            "view/metrics"),
    "recorder": (),
    "viewer": (),
}
#: The liveliness token (below ``flockz/<swarm>/``) each role may declare (the viewer declares none).
TOKENS: Final[dict[str, str]] = {
    "agent": "alive/agent/{id}",
    "sim": "alive/sim",
    "recorder": "alive/recorder",
}
#: Keys (below ``flockz/<swarm>/``) on which each role may answer queries (declare a queryable
#: and reply): the sim serves the run's setup that agents fetch when they start.
SERVE: Final[dict[str, tuple[str, ...]]] = {"agent": (), "sim": ("sim/config",), "recorder": (),
                                            "viewer": ()}
#: Where a router listens by default (every interface, Zenoh's usual port).
DEFAULT_LISTEN: Final = ("tls/0.0.0.0:7447",)
CONFIG_SUFFIX: Final = ".json5"

# Message kinds of Zenoh 1.x access control.
_ALL_MESSAGES: Final = (
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
)


def _agent_ids(agents: int | Iterable[int]) -> list[int]:
    ids = list(range(agents)) if isinstance(agents, int) else sorted(set(agents))
    for ident in ids:
        if type(ident) is not int or ident < 0:
            raise ValueError(f"invalid agent id {ident!r}")
    return ids


def _tls_paths(certs_dir: str | Path, name: str, check_files: bool = True) -> certs.NodeFiles:
    # Absolute paths: a service's working directory is not the operator's.
    files = certs.node_files(Path(certs_dir).absolute(), name)
    missing = [str(p) for p in (files.ca, files.cert, files.key) if not p.exists()]
    if missing and check_files:
        raise certs.CertError(
            f"missing {', '.join(missing)}: run `flockz certs init` and `flockz certs issue` first"
        )
    return files


def acl_config(
    swarm: str,
    agents: int | Iterable[int],
    *,
    routers: Sequence[str] = ("router",),
) -> dict[str, Any]:
    """The ``access_control`` section of a swarm's routers.

    ``agents``: the swarm size (ids ``0..n-1``) or the ids. ``routers``: common names of the
    routers that may connect to this one and forward anything of the swarm.
    """
    base = f"{keys.PREFIX}/{keys.check_swarm(swarm)}"
    ids = _agent_ids(agents)
    member_names = [certs.common_name("agent", i) for i in ids] + ["sim", "recorder", "viewer"]
    served = sorted({f"{base}/{pattern}" for patterns in SERVE.values() for pattern in patterns})
    rules: list[dict[str, Any]] = [
        {
            # What every member may ask for and be given: subscriptions, presence, deliveries.
            "id": "members-listen",
            "permission": "allow",
            "flows": ["ingress"],
            "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
            "key_exprs": [f"{base}/**"],
        },
        {
            "id": "members-receive",
            "permission": "allow",
            "flows": ["egress"],
            # declare_subscriber/queryable on egress: a member learns that someone listens or
            # answers (publisher matching, queries routed); reply: answers to its queries.
            "messages": ["put", "declare_subscriber", "declare_queryable", "liveliness_token", "reply"],
            "key_exprs": [f"{base}/**"],
        },
        {
            "id": "routers-forward",
            "permission": "allow",
            "flows": ["ingress", "egress"],
            "messages": list(_ALL_MESSAGES),
            "key_exprs": [f"{base}/**"],
        },
    ]
    subjects: list[dict[str, Any]] = [
        {"id": "members", "cert_common_names": member_names},
        {"id": "routers", "cert_common_names": [certs.check_common_name(r) for r in routers]},
    ]
    member_rules = ["members-listen", "members-receive"]
    if served:
        # Only what a role serves can be asked: a query elsewhere would find no queryable anyway.
        rules.append(
            {
                "id": "members-ask",
                "permission": "allow",
                "flows": ["ingress"],
                "messages": ["query"],
                "key_exprs": served,
            }
        )
        member_rules.append("members-ask")
    policies: list[dict[str, Any]] = [
        {"id": "members", "rules": member_rules, "subjects": ["members"]},
        {"id": "routers", "rules": ["routers-forward"], "subjects": ["routers"]},
    ]

    def speaker(role: str, name: str, ident: int | None) -> None:
        fill = {"id": ident}
        put_keys = [f"{base}/{pattern.format(**fill)}" for pattern in PUBLISH[role]]
        rule_ids: list[str] = []
        if put_keys:
            rules.append(
                {
                    "id": f"{name}-publish",
                    "permission": "allow",
                    "flows": ["ingress"],
                    "messages": ["put"],
                    "key_exprs": put_keys,
                }
            )
            rule_ids.append(f"{name}-publish")
        if role in TOKENS:
            rules.append(
                {
                    "id": f"{name}-token",
                    "permission": "allow",
                    "flows": ["ingress"],
                    "messages": ["liveliness_token"],
                    "key_exprs": [f"{base}/{TOKENS[role].format(**fill)}"],
                }
            )
            rule_ids.append(f"{name}-token")
        serve_keys = [f"{base}/{pattern.format(**fill)}" for pattern in SERVE[role]]
        if serve_keys:
            rules.append(
                {
                    "id": f"{name}-serve",
                    "permission": "allow",
                    "flows": ["ingress"],
                    "messages": ["declare_queryable", "reply"],
                    "key_exprs": serve_keys,
                }
            )
            # The router hands the members' queries on to the one who serves them.
            rules.append(
                {
                    "id": f"{name}-asked",
                    "permission": "allow",
                    "flows": ["egress"],
                    "messages": ["query"],
                    "key_exprs": serve_keys,
                }
            )
            rule_ids += [f"{name}-serve", f"{name}-asked"]
        if rule_ids:  # a role that may only listen (the viewer) has the members' rules alone
            subjects.append({"id": name, "cert_common_names": [name]})
            policies.append({"id": name, "rules": rule_ids, "subjects": [name]})

    for ident in ids:
        speaker("agent", certs.common_name("agent", ident), ident)
    speaker("sim", "sim", None)
    speaker("recorder", "recorder", None)
    speaker("viewer", "viewer", None)
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def tls_section(files: certs.NodeFiles, *, listen: bool, verify_name: bool = True) -> dict[str, Any]:
    """``transport/link/tls`` for a node holding ``files``; ``listen`` adds the server side."""
    section: dict[str, Any] = {
        "root_ca_certificate": str(files.ca),
        # Needed on the connecting side as well: without it Zenoh sends no client certificate.
        "enable_mtls": True,
        "connect_private_key": str(files.key),
        "connect_certificate": str(files.cert),
        "verify_name_on_connect": verify_name,
    }
    if listen:
        section["listen_private_key"] = str(files.key)
        section["listen_certificate"] = str(files.cert)
    return section


def router_config(
    certs_dir: str | Path,
    swarm: str,
    agents: int | Iterable[int],
    *,
    listen: Sequence[str] = DEFAULT_LISTEN,
    connect: Sequence[str] = (),
    name: str = "router",
    routers: Sequence[str] | None = None,
    verify_name: bool = True,
    check_files: bool = True,
) -> dict[str, Any]:
    """The configuration of one of the swarm's routers (mutual TLS and the access rules).

    ``name``: this router's common name (its files ``<name>.pem``/``.key`` in ``certs_dir``).
    ``connect``: other routers' ``tls/`` endpoints, for a redundant pair. ``routers``: the
    routers it trusts to forward swarm traffic (default: ``name``, and ``router-0..`` or
    ``router`` style names present in ``certs_dir``). ``check_files=False`` skips checking that
    the certificate files exist (for configs written on one machine and used on another).
    """
    files = _tls_paths(certs_dir, name, check_files)
    for endpoint in (*listen, *connect):
        if not endpoint.startswith("tls/"):
            raise ValueError(f"a secure router uses tls/ endpoints only, not {endpoint!r}")
    if routers is None:
        routers = sorted({name, *_router_names(certs_dir)})
    config: dict[str, Any] = {
        "mode": "router",
        "listen": {"endpoints": list(listen)},
        # Gossip would announce locators to clients; routers are configured, never discovered.
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {
            "link": {"protocols": ["tls"], "tls": tls_section(files, listen=True, verify_name=verify_name)}
        },
        "access_control": acl_config(swarm, agents, routers=routers),
    }
    if connect:
        # A peer router that is down is retried forever: the pair heals when it comes back.
        config["connect"] = {"endpoints": list(connect), "timeout_ms": -1, "exit_on_failure": False}
    return config


def _router_names(certs_dir: str | Path) -> list[str]:
    names = []
    for path in Path(certs_dir).glob("router*.pem"):
        try:
            names.append(certs.check_common_name(path.stem))
        except certs.CertError:
            continue
    return names


def session_config(
    role: str,
    ident: int | None,
    certs_dir: str | Path,
    connect: Sequence[str],
    *,
    verify_name: bool = True,
    check_files: bool = True,
) -> dict[str, Any]:
    """The configuration of an agent, sim or recorder session: a client of the swarm's routers.

    ``connect``: one or more routers' ``tls/HOST:PORT`` endpoints; a client holds one link at a
    time and moves to another listed router when its router goes away.
    """
    if role == "router":
        raise ValueError("use router_config() for a router")
    if not connect:
        raise ValueError("a secure session needs the routers' tls/ endpoints to connect to")
    for endpoint in connect:
        if not endpoint.startswith("tls/"):
            raise ValueError(f"a secure session connects to tls/ endpoints only, not {endpoint!r}")
    files = _tls_paths(certs_dir, certs.common_name(role, ident), check_files)
    return {
        "mode": "client",
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "link": {"protocols": ["tls"], "tls": tls_section(files, listen=False, verify_name=verify_name)}
        },
    }


def render(config: Mapping[str, Any], comment: str = "") -> str:
    """``config`` as JSON5 text (plain JSON, which is JSON5, under ``//`` comment lines)."""
    header = "".join(f"// {line}\n" for line in comment.splitlines()) if comment else ""
    return header + json.dumps(config, indent=2) + "\n"


def write_config(config: Mapping[str, Any], path: str | Path, comment: str = "") -> Path:
    """Write ``config`` to ``path`` (a ``.json5`` file, which Zenoh requires) and return it."""
    out = Path(path)
    if out.suffix != CONFIG_SUFFIX:
        raise ValueError(f"Zenoh config files must end in {CONFIG_SUFFIX}: {out}")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(render(config, comment))
    return out


def _out_dir(certs_dir: str | Path, out_dir: str | Path | None) -> Path:
    return Path(out_dir) if out_dir is not None else Path(certs_dir) / "zenoh"


def secure_session_config(
    role: str,
    ident: int | None,
    certs_dir: str | Path,
    connect: Sequence[str],
    *,
    out_dir: str | Path | None = None,
    verify_name: bool = True,
) -> Path:
    """Write the session config of node ``(role, ident)`` and return its path.

    The file (``<out_dir>/<cn>.json5``, ``out_dir`` defaulting to ``<certs_dir>/zenoh``) is what
    :func:`flockz.bus.transport.open_session` takes as ``config_file`` (mode, endpoints and TLS are
    in it; pass no ``mode`` or ``connect`` so that they are kept).
    """
    name = certs.common_name(role, ident)
    config = session_config(role, ident, certs_dir, connect, verify_name=verify_name)
    path = _out_dir(certs_dir, out_dir) / f"{name}{CONFIG_SUFFIX}"
    return write_config(
        config, path, f"flockz {role} session {name}: mutual TLS (generated by flockz certs)"
    )


def secure_router_config(
    certs_dir: str | Path,
    swarm: str,
    agents: int | Iterable[int],
    *,
    name: str = "router",
    out_dir: str | Path | None = None,
    **options: Any,
) -> Path:
    """Write the config of router ``name`` (:func:`router_config` with ``options``: ``listen``,
    ``connect``, ``routers``, ``verify_name``) to ``<name>.json5`` and return its path."""
    config = router_config(certs_dir, swarm, agents, name=name, **options)
    path = _out_dir(certs_dir, out_dir) / f"{name}{CONFIG_SUFFIX}"
    comment = (
        f"flockz router {name} of swarm {swarm}: mutual TLS and access rules (generated by flockz certs)"
    )
    return write_config(config, path, comment)


def write_swarm_configs(
    certs_dir: str | Path,
    swarm: str,
    agents: int | Iterable[int],
    connect: Sequence[str],
    *,
    router_listen: Sequence[str] = DEFAULT_LISTEN,
    router_name: str = "router",
    router_connect: Sequence[str] = (),
    routers: Sequence[str] | None = None,
    out_dir: str | Path | None = None,
    check_files: bool = True,
) -> list[Path]:
    """Write the router's config and every member's session config; return the paths.

    Members (each agent, the sim, the recorder) connect to ``connect``; the router listens on
    ``router_listen`` and dials ``router_connect`` (its peer routers). For a redundant pair, call
    again with the other router's ``router_name`` (``out_dir`` files of members are the same).
    ``routers``: the router names trusted to forward (see :func:`router_config`).
    """
    out = _out_dir(certs_dir, out_dir)
    ids = _agent_ids(agents)
    router = router_config(
        certs_dir,
        swarm,
        ids,
        listen=router_listen,
        connect=router_connect,
        name=router_name,
        routers=routers,
        check_files=check_files,
    )
    paths = [
        write_config(
            router,
            out / f"{router_name}{CONFIG_SUFFIX}",
            f"flockz router {router_name!r} of swarm {swarm}: mutual TLS and access rules\n"
            "(generated by flockz certs; `flockz certs configs` writes it for your swarm)",
        )
    ]
    members: list[tuple[str, int | None]] = [("agent", i) for i in ids] + [("sim", None), ("recorder", None),
                                                                          ("viewer", None)]
    for role, ident in members:
        name = certs.common_name(role, ident)
        config = session_config(role, ident, certs_dir, connect, check_files=check_files)
        comment = f"flockz {role} session {name} of swarm {swarm}: mutual TLS (generated by flockz certs)"
        paths.append(write_config(config, out / f"{name}{CONFIG_SUFFIX}", comment))
    return paths


#: Parameters of the example configs shipped in deploy/zenoh/mtls/ (see deploy/README.md).
DEPLOY_CERTS_DIR: Final = "/etc/flockz/certs"
DEPLOY_SWARM: Final = "demo"
DEPLOY_AGENTS: Final = 4
DEPLOY_CONNECT: Final = ("tls/flockz-router:7447",)


def write_deploy_examples(out_dir: str | Path) -> list[Path]:
    """Write deploy/zenoh/mtls/: the configs of swarm ``demo`` (4 agents) for /etc/flockz/certs.

    The shipped files are exactly this function's output (a test checks it), so they never
    drift from what ``flockz certs configs`` writes.
    """
    return write_swarm_configs(
        DEPLOY_CERTS_DIR,
        DEPLOY_SWARM,
        DEPLOY_AGENTS,
        DEPLOY_CONNECT,
        routers=("router",),
        out_dir=out_dir,
        check_files=False,
    )


class SecureLocalSwarm:
    """Certificates, configs and the router of a swarm on one machine with mutual TLS and ACL.

    What ``flockz up --secure`` needs: ``start()`` makes the CA and every node certificate in
    ``directory`` (unless they are there already), picks a free port, writes the router config
    and opens the router (a router-mode session in this process), then writes one session
    config per member. Children get ``config_for(role, ident)`` as their ``--zenoh-config``.
    Use as a context manager, or call :meth:`close`.
    """

    def __init__(
        self,
        directory: str | Path,
        swarm: str,
        n_agents: int,
        *,
        host: str = "127.0.0.1",
        port: int | None = None,
        attempts: int = 5,
    ) -> None:
        self.directory = Path(directory)
        self.swarm = keys.check_swarm(swarm)
        self.n_agents = n_agents
        self.host = host
        self.port = port
        self._attempts = attempts if port is None else 1
        self.router_config: Path | None = None
        self.session: zenoh.Session | None = None

    @property
    def certs_dir(self) -> Path:
        """Where the CA and node files are."""
        return self.directory / "certs"

    @property
    def endpoint(self) -> str:
        """The router's ``tls/HOST:PORT``."""
        if self.port is None:
            raise RuntimeError("secure swarm not started")
        return f"tls/{self.host}:{self.port}"

    def _ensure_certs(self) -> None:
        ca = self.certs_dir / certs.CA_CERT
        if ca.exists():
            made_for = certs.ca_swarm(self.certs_dir)
            if made_for != self.swarm:
                raise certs.CertError(
                    f"{self.certs_dir} holds the CA of swarm {made_for!r}, not {self.swarm!r}"
                )
        else:
            certs.init(self.certs_dir, self.swarm)
        for role, ident in [("agent", i) for i in range(self.n_agents)] + [
            ("sim", None),
            ("recorder", None),
            ("viewer", None),
            ("router", None),
        ]:
            files = certs.node_files(self.certs_dir, certs.common_name(role, ident))
            if not files.cert.exists():
                certs.issue(self.certs_dir, role, ident)

    def start(self) -> SecureLocalSwarm:
        """Make what is missing and open the router; retried on another port if one was taken."""
        self._ensure_certs()
        last_error: Exception | None = None
        for _ in range(self._attempts):
            port = (
                self.port if self._attempts == 1 and self.port is not None else transport.free_port(self.host)
            )
            path = secure_router_config(
                self.certs_dir, self.swarm, self.n_agents, listen=[f"tls/{self.host}:{port}"]
            )
            try:
                self.session = zenoh.open(zenoh.Config.from_file(str(path)))
            except zenoh.ZError as exc:
                last_error = exc  # the port went to another process between the pick and the bind
                continue
            self.port = port
            self.router_config = path
            break
        else:
            raise RuntimeError(f"could not start the secure router: {last_error}")
        write_swarm_configs(
            self.certs_dir, self.swarm, self.n_agents, [self.endpoint], router_listen=[self.endpoint]
        )
        return self

    def config_for(self, role: str, ident: int | None = None) -> Path:
        """The session config file of a member (``agent`` with its id, ``sim``, ``recorder``)."""
        if self.port is None:
            raise RuntimeError("secure swarm not started")
        return _out_dir(self.certs_dir, None) / f"{certs.common_name(role, ident)}{CONFIG_SUFFIX}"

    def close(self) -> None:
        """Close the router session (idempotent); the files stay, for a later run or a look."""
        if self.session is not None:
            self.session.close()
            self.session = None

    def __enter__(self) -> SecureLocalSwarm:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.close()
