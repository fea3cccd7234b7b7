"""Zenoh sessions for the distributed runtime (zenoh-python 1.x), configured one way everywhere.

Opening sessions from modes, endpoints or a config file; the embedded router of ``flockz up``;
thin helpers to declare publishers, subscribers and liveliness tokens; and the command-line
options every process takes for its session. Multicast scouting is off unless asked for (test
sessions never find each other, or a real swarm, by accident) and timestamping is on (every
sample carries its sender's clock). The Zenoh facts these helpers rely on, and the realtime
tuning (one runtime thread, a frozen start-up heap), are in docs/architecture.md, "Transport
settings and the realtime latency design".
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import json
import os
import socket
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import zenoh

Mode = Literal["peer", "client", "router"]
SampleCallback = Callable[[zenoh.Sample], Any]

_MODES: frozenset[str] = frozenset({"peer", "client", "router"})


#: Zenoh's async runtime with every pool handed to one worker thread (RON, read by zenoh-runtime
#: from ``ZENOH_RUNTIME`` when the first session opens).
ONE_THREAD_RUNTIME = (
    "(rx: (handover: app), tx: (handover: app), net: (handover: app), acc: (handover: app), "
    "app: (worker_threads: 1))"
)


def use_one_runtime_thread() -> bool:
    """Run this process's Zenoh on one runtime thread (unless ``ZENOH_RUNTIME`` is already set).

    By default Zenoh keeps five runtime pools (rx with two workers), and a sample read on one
    thread wakes others; on a machine shared by dozens of processes, each wake-up is a context
    switch that delays everyone. In a probe of one publisher and 49 subscriber processes on this
    project's 2-core machine (``perf stat`` on one subscriber over 600 samples), one thread made
    1343 context switches where the default made 2737, and the latency's tail shrank with them.
    Call it before the first session opens; True if it took effect.
    """
    if "ZENOH_RUNTIME" in os.environ:
        return False
    os.environ["ZENOH_RUNTIME"] = ONE_THREAD_RUNTIME
    return True


def freeze_heap() -> None:
    """Exempt every object alive now (modules, Zenoh, numpy, the run's setup) from garbage
    collection, just before a process's steady work begins.

    CPython's full collections walk every tracked object, about 28 000 once numpy, zenoh and
    flockz are imported: 6 ms each on this machine, holding the GIL, and more when the process is
    preempted midway, as it is among fifty others on two cores. A process that allocates a few
    dicts per message reaches full collections over and over, and each one stalls every callback
    of the process: part of the tail of the delivery latency (a sampling profile of an agent found
    its main thread inside the collector). Frozen objects are never walked again; the messages of
    the flight are still collected as usual.
    """
    gc.collect()
    gc.freeze()


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port on ``host`` that was free a moment ago (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        port: int = sock.getsockname()[1]
        return port


def make_config(
    mode: Mode | None = None,
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    config_file: str | Path | None = None,
    *,
    multicast_scouting: bool | None = None,
    timestamping: bool = True,
) -> zenoh.Config:
    """Build a ``zenoh.Config``.

    With ``config_file``, the file is the base and only the arguments given explicitly override
    it (its mode and scouting are kept unless ``mode`` / ``multicast_scouting`` are passed).
    Without it, the mode defaults to ``"peer"`` and multicast scouting to off.
    """
    if config_file is not None:
        config = zenoh.Config.from_file(str(config_file))
    else:
        config = zenoh.Config()
        mode = mode or "peer"
        if multicast_scouting is None:
            multicast_scouting = False
    if mode is not None:
        if mode not in _MODES:
            raise ValueError(f"mode must be one of {sorted(_MODES)}, not {mode!r}")
        config.insert_json5("mode", json.dumps(mode))
    if connect:
        config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if listen:
        config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if multicast_scouting is not None:
        config.insert_json5("scouting/multicast/enabled", json.dumps(multicast_scouting))
    if timestamping:
        config.insert_json5("timestamping/enabled", "true")
    # No shared memory, also under a config file: Zenoh would pass every payload over 3 KiB (the
    # view's scenes) between processes of one host as a reference into the sender's pool, which
    # stops being readable soon after the sender exits; a recorder still reading then lost the
    # sim's last scenes. Inline, a payload is the receiver's own once sent.
    config.insert_json5("transport/shared_memory/enabled", "false")
    return config


def open_session(
    mode: Mode | None = None,
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    config_file: str | Path | None = None,
    *,
    multicast_scouting: bool | None = None,
    timestamping: bool = True,
) -> zenoh.Session:
    """Open a Zenoh session (see :func:`make_config`); the caller closes it (or uses ``with``).

    A client with nothing to connect to and scouting off fails here, rather than waiting.
    """
    return zenoh.open(
        make_config(
            mode,
            connect,
            listen,
            config_file,
            multicast_scouting=multicast_scouting,
            timestamping=timestamping,
        )
    )


class EmbeddedRouter:
    """A router-mode session on ``tcp/<host>:<port>``, for a swarm on one machine.

    The port is chosen when the router starts (a free one unless given), so that concurrent runs
    and tests never collide. Use as a context manager; ``endpoint`` is what clients connect to.
    """

    def __init__(self, host: str = "127.0.0.1", port: int | None = None, attempts: int = 5) -> None:
        self.host = host
        self.port: int | None = port
        self.session: zenoh.Session | None = None
        self._attempts = attempts if port is None else 1

    @property
    def endpoint(self) -> str:
        """The locator clients pass to ``connect``, e.g. ``tcp/127.0.0.1:40123``."""
        if self.port is None:
            raise RuntimeError("router not started")
        return f"tcp/{self.host}:{self.port}"

    def start(self) -> EmbeddedRouter:
        """Open the router session; retried on another port if the chosen one was taken."""
        last_error: Exception | None = None
        for _ in range(self._attempts):
            port = self.port if self.port is not None and self._attempts == 1 else free_port(self.host)
            try:
                self.session = open_session(
                    "router", listen=[f"tcp/{self.host}:{port}"], multicast_scouting=False
                )
            except zenoh.ZError as exc:
                # Another process may grab the port between free_port() and the bind.
                last_error = exc
                time.sleep(0.05)
                continue
            self.port = port
            return self
        raise RuntimeError(f"could not start an embedded router: {last_error}")

    def close(self) -> None:
        """Close the router session (idempotent)."""
        if self.session is not None:
            self.session.close()
            self.session = None

    def __enter__(self) -> EmbeddedRouter:
        return self.start()

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


def declare_publisher(
    session: zenoh.Session, key: str, *, block: bool = True, express: bool = False
) -> zenoh.Publisher:
    """A reliable publisher on ``key``.

    ``block=True`` (congestion control BLOCK, not Zenoh's default DROP): in this system the link
    model decides which messages are lost, so the transport must not drop any under load.
    """
    return session.declare_publisher(
        key,
        congestion_control=zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP,
        reliability=zenoh.Reliability.RELIABLE,
        express=express,
    )


def declare_subscriber(
    session: zenoh.Session,
    key: str,
    callback: SampleCallback,
    *,
    remote_only: bool = False,
    direct: bool = False,
) -> zenoh.Subscriber[None]:
    """A subscriber calling ``callback(sample)`` from Zenoh's threads for each sample.

    A session also receives what it publishes itself on matching keys; ``remote_only`` leaves
    those out (an agent has no use for its own broadcast).

    By default zenoh-python hands each sample to a Python thread of the subscriber's own: one
    thread switch per sample. ``direct`` runs ``callback`` on Zenoh's network thread instead
    (``zenoh.handlers.Callback(..., indirect=False)``), as soon as the sample is read. Such a
    callback holds up the network while it runs, so it must be short and must never wait for
    anything that needs the network to move: no put (a full queue waits for the network), no
    query, no lock that another thread holds across such a call.
    """
    handler: Any = zenoh.handlers.Callback(callback, indirect=False) if direct else callback
    if remote_only:
        return session.declare_subscriber(key, handler, allowed_origin=zenoh.Locality.REMOTE)
    return session.declare_subscriber(key, handler)


def declare_token(session: zenoh.Session, key: str) -> zenoh.LivelinessToken:
    """Declare a liveliness token; it lives until undeclared, dropped, or its session closes.

    Keep the returned object referenced: garbage-collecting it undeclares the token.
    """
    return session.liveliness().declare_token(key)


def declare_liveliness_subscriber(
    session: zenoh.Session, key: str, callback: SampleCallback, *, history: bool = True
) -> zenoh.Subscriber[None]:
    """Watch liveliness tokens matching ``key``: PUT when one appears, DELETE when it goes.

    ``history=True`` reports the tokens already alive at declaration.
    """
    return session.liveliness().declare_subscriber(key, callback, history=history)


#: The key of :func:`flush`'s query. No flockz queryable answers on it (the sim's is
#: ``flockz/<swarm>/sim/config``), so the router alone ends the query.
FLUSH_KEY = "flockz/flush"

#: How long :func:`flush` waits at most (s): far longer than a loaded machine's stall.
FLUSH_TIMEOUT = 20.0


def flush(session: zenoh.Session, timeout: float = FLUSH_TIMEOUT) -> None:
    """Wait, at most ``timeout`` s, until the router has taken everything ``session`` has
    published so far. Call it before closing a session whose last messages matter.

    Closing a session drains what it still holds for a quarter of the lease only (2.5 s by
    default); what is left then is dropped, and the connection is reset as the process exits.
    A router that reads slowly at that moment (a loaded machine, or a reader downstream holding
    it back) thus loses a process's last messages without a word. A query goes out behind the
    session's puts, in the same queue (the same priority, congestion control BLOCK), and the
    router answers it once it has read and routed them; so its end means they are through.
    Without a router (peer mode, or the link gone) it ends at once and proves nothing
    (docs/architecture.md, section 12).
    """
    # A session already closed has nothing left to send.
    with contextlib.suppress(zenoh.ZError):
        for _ in session.get(FLUSH_KEY, timeout=timeout, priority=zenoh.Priority.DATA,
                             congestion_control=zenoh.CongestionControl.BLOCK, express=False):
            pass


def close_after_flush(session: zenoh.Session) -> None:
    """Close a session whose last messages matter: :func:`flush` first, so that they reach the
    router before the close drops what it has not sent."""
    flush(session)
    session.close()


def wait_matching(publisher: zenoh.Publisher, timeout: float) -> bool:
    """Wait up to ``timeout`` s until some subscriber matches ``publisher``; True if one does.

    A fresh session learns of remote subscribers asynchronously; publishing before that may
    reach nobody.
    """
    deadline = time.monotonic() + timeout
    # zenoh's stub types matching_status as bool; it is a MatchingStatus.
    while not publisher.matching_status.matching:  # type: ignore[attr-defined]
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.01)
    return True


def is_connected(session: zenoh.Session) -> bool:
    """Whether the session has a link to any router or peer right now.

    When it has none (its router restarted, say), every remote liveliness token looks gone at
    once; a process that knows it is cut off can wait for the link instead of declaring everyone
    lost.
    """
    info = session.info
    return bool(list(info.routers_zid())) or bool(list(info.peers_zid()))


def listen_endpoints(config_file: str | Path) -> list[str]:
    """The endpoints a Zenoh config file makes a router listen on (``listen/endpoints``)."""
    endpoints = json.loads(zenoh.Config.from_file(str(config_file)).get_json("listen/endpoints"))
    if isinstance(endpoints, dict):  # per-mode form: {"router": [...], "peer": [...]}
        endpoints = endpoints.get("router", [])
    return [str(e) for e in endpoints]


def payload_bytes(sample: zenoh.Sample) -> bytes:
    """The sample's payload as ``bytes``."""
    return sample.payload.to_bytes()


def sample_time_ns(sample: zenoh.Sample) -> int | None:
    """The sample's Zenoh timestamp in ns since the Unix epoch (the sender's, see module doc)."""
    stamp = sample.timestamp
    if stamp is None:
        return None
    return int(stamp.get_time_as_ntp64().as_nanos())


def add_session_args(parser: argparse.ArgumentParser, *, listen: bool = True) -> None:
    """Add ``--mode``, ``--connect``, ``--listen``, ``--zenoh-config`` to a command line (without
    ``--listen`` if not ``listen``: a process whose own ``--listen`` means something else)."""
    group = parser.add_argument_group("zenoh")
    group.add_argument(
        "--mode",
        choices=sorted(_MODES),
        default=None,
        help="session mode (default: client if --connect is given, else peer)",
    )
    group.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    if listen:
        group.add_argument(
            "--listen", action="append", default=[], metavar="ENDPOINT",
            help="endpoint to listen on (repeatable)"
        )
    group.add_argument(
        "--zenoh-config",
        default=None,
        metavar="FILE",
        help="Zenoh JSON5 config file (the options above override it)",
    )


def session_kwargs(args: argparse.Namespace) -> dict[str, Any]:
    """Keyword arguments for :func:`open_session` from :func:`add_session_args` options."""
    mode = args.mode
    if mode is None and args.zenoh_config is None:
        mode = "client" if args.connect else "peer"
    return {
        "mode": mode,
        "connect": list(args.connect),
        "listen": list(args.listen) if isinstance(getattr(args, "listen", None), list) else [],
        "config_file": args.zenoh_config,
    }
