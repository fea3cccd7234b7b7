"""The live viewer: a swarm's view channels served to Foxglove over its WebSocket protocol.

``flockz live`` subscribes to the sim's scene and metrics (``flockz/<swarm>/view/*``) and serves
them, under the recordings' topic names, through the Foxglove SDK's WebSocket server (default
127.0.0.1:8765). The Zenoh callback only puts the sample in a bounded queue; when the queue is
full the frame is dropped and counted, so a slow or absent viewer never holds up the swarm. One
thread checks each frame (the scene against the SDK's schema) and hands it to the server.
docs/architecture.md, "The view".
"""

from __future__ import annotations

import argparse
import queue
import threading
import time
import warnings
from dataclasses import asdict, dataclass
from typing import Any, Final, NamedTuple

import zenoh

from flockz.bus import keys, transport, wire
from flockz.exitcodes import EXIT_OK
from flockz.model import scene
from flockz.runtime.process import (
    Process,
    UsageError,
    check_swarm,
    cpu_seconds,
    max_rss_kb,
    write_stats,
)

DEFAULT_LISTEN: Final = "127.0.0.1:8765"
#: Frames that may wait for the server; a full queue drops the newest frame.
DEFAULT_MAX_QUEUE: Final = 256


class _Frame(NamedTuple):
    kind: str
    data: bytes


@dataclass
class LiveStats:
    """What a live viewer relayed: frames served, dropped (queue full) and rejected (malformed)."""

    served: int = 0
    dropped: int = 0
    rejected: int = 0
    scenes: int = 0
    metrics: int = 0


def parse_listen(text: str) -> tuple[str, int]:
    """``HOST:PORT`` to ``(host, port)``; :class:`ValueError` naming what is wrong."""
    host, sep, port_text = text.rpartition(":")
    if not sep or not host:
        raise ValueError(f"{text!r} is not HOST:PORT (e.g. {DEFAULT_LISTEN})")
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"{text!r}: port {port_text!r} is not a number") from None
    if not 0 <= port <= 65535:
        raise ValueError(f"{text!r}: port {port} is out of range: allowed 0-65535 (0: any free port)")
    return host.strip("[]"), port


class LiveServer:
    """The Foxglove WebSocket server of the view's channels, fed through :meth:`offer`.

    ``offer`` never blocks: a frame that finds the queue full is dropped and counted. The
    server's own per-client backlog (``message_backlog_size``) drops the oldest frames of a client
    that does not read. :class:`OSError` if the address cannot be bound (a port in use).
    """

    def __init__(self, host: str = "127.0.0.1", port: int = 8765, *, max_queue: int = DEFAULT_MAX_QUEUE,
                 name: str = "flockz", backlog: int = 64) -> None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            import foxglove
        self.stats = LiveStats()
        self._context = foxglove.Context()
        try:
            self._server = foxglove.start_server(name=name, host=host, port=port, context=self._context,
                                                 message_backlog_size=backlog)
        except RuntimeError as exc:  # the SDK's FoxgloveError
            raise OSError(f"cannot serve on {host}:{port}: {exc}") from None
        self.host = host
        self.port = int(self._server.port)
        schema_name, encoding, data = scene.scene_schema()
        scene_schema = foxglove.Schema(name=schema_name, encoding=encoding, data=data)
        self._channels: dict[str, Any] = {
            keys.SCENE: foxglove.Channel(keys.VIEW_TOPICS[keys.SCENE], message_encoding=encoding,
                                         schema=scene_schema, context=self._context),
            keys.METRICS: foxglove.Channel(keys.VIEW_TOPICS[keys.METRICS], message_encoding="json",
                                           schema=foxglove.Schema(name=wire.schema_name("Metrics"),
                                                                  encoding="jsonschema",
                                                                  data=wire.schema_bytes("Metrics")),
                                           context=self._context),
        }
        self._queue: queue.Queue[_Frame | None] = queue.Queue(maxsize=max_queue)
        self._lock = threading.Lock()
        self._worker = threading.Thread(target=self._serve, name="live-serve", daemon=True)
        self._worker.start()

    @property
    def url(self) -> str:
        """The address Foxglove connects to."""
        return f"ws://{self.host}:{self.port}"

    def offer(self, kind: str, data: bytes) -> bool:
        """Queue a frame of ``kind`` (:data:`keys.SCENE` or :data:`keys.METRICS`); False if dropped."""
        try:
            self._queue.put_nowait(_Frame(kind, data))
            return True
        except queue.Full:
            with self._lock:
                self.stats.dropped += 1
            return False

    def reject(self) -> None:
        """Count a frame refused before the queue (not a view key)."""
        with self._lock:
            self.stats.rejected += 1

    def _serve(self) -> None:
        while True:
            frame = self._queue.get()
            if frame is None:
                return
            try:
                if frame.kind == keys.SCENE:
                    if len(frame.data) > wire.MAX_PAYLOAD:
                        raise ValueError("too large")
                    scene.check_scene(frame.data)
                else:
                    wire.decode("Metrics", frame.data)
            except ValueError:  # WireError is one too
                with self._lock:
                    self.stats.rejected += 1
                continue
            self._channels[frame.kind].log(frame.data, log_time=time.time_ns())
            with self._lock:
                self.stats.served += 1
                if frame.kind == keys.SCENE:
                    self.stats.scenes += 1
                else:
                    self.stats.metrics += 1

    def close(self) -> LiveStats:
        """Serve what is queued, stop the server; the figures."""
        self._queue.put(None)
        self._worker.join(timeout=10.0)
        self._server.stop()
        return self.stats


def open_server(listen: str, max_queue: int = DEFAULT_MAX_QUEUE) -> LiveServer:
    """A :class:`LiveServer` on ``listen`` (``HOST:PORT``); :class:`UsageError` naming the address
    when it is malformed or cannot be bound."""
    try:
        host, port = parse_listen(listen)
    except ValueError as exc:
        raise UsageError(f"--listen {exc}") from None
    try:
        return LiveServer(host, port, max_queue=max_queue)
    except OSError as exc:
        raise UsageError(f"--listen {listen}: {exc} (is another viewer or program using the port? "
                         "choose another with --listen HOST:PORT)") from None


HELP: Final = "serve a swarm's 3D scene and metrics to Foxglove, live (WebSocket)"
DESCRIPTION: Final = (
    "Subscribe to the sim's view channels (flockz/<swarm>/view/*) and serve them to Foxglove "
    "through the Foxglove SDK's WebSocket server (open Foxglove, 'Open connection', "
    f"ws://{DEFAULT_LISTEN}). Frames a slow viewer cannot take are dropped and counted; the swarm "
    "never waits for the viewer. Stops on SIGINT / SIGTERM.")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``flockz live``."""
    p.add_argument("--listen", dest="ws_listen", default=DEFAULT_LISTEN, metavar="HOST:PORT",
                   help=f"where the WebSocket server listens (default {DEFAULT_LISTEN}, Foxglove's "
                        "default connection; port 0: any free port)")
    p.add_argument("--max-queue", type=int, default=DEFAULT_MAX_QUEUE,
                   help=f"frames that may wait for the server before new ones are dropped "
                        f"(default {DEFAULT_MAX_QUEUE})")
    p.add_argument("--swarm", default="demo", help="swarm name: keys flockz/<swarm>/** (default demo)")
    p.add_argument("--stats", metavar="JSON", help="write the frames served, dropped, rejected here at exit")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    transport.add_session_args(p, listen=False)


class LiveProcess(Process):
    """``flockz live``: relay the view until SIGINT / SIGTERM or the launcher goes."""

    role = "live"

    def check(self) -> None:
        check_swarm(self.args.swarm)
        if self.args.max_queue < 1:
            raise UsageError(f"--max-queue must be at least 1, not {self.args.max_queue}")
        # Bound before the session opens, so that a port in use is said at once.
        self.server = open_server(self.args.ws_listen, self.args.max_queue)

    def serve(self, session: zenoh.Session, stop: threading.Event) -> int:
        a = self.args
        server = self.server

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                kind = keys.parse_key(str(sample.key_expr)).kind
            except keys.KeyExprError:
                kind = ""
            if kind in keys.VIEW_TOPICS:
                server.offer(kind, transport.payload_bytes(sample))
            else:
                server.reject()

        sub = transport.declare_subscriber(session, keys.view_keys(a.swarm), on_sample)
        if not a.quiet:
            self.log(f"serving {keys.view_keys(a.swarm)} to Foxglove on {server.url}")
        try:
            stop.wait()
        finally:
            sub.undeclare()
            stats = server.close()
        write_stats(a.stats, {"role": "live", **asdict(stats), "url": server.url,
                              "max_rss_kb": max_rss_kb(), "cpu_s": cpu_seconds()})
        if not a.quiet:
            self.log(f"{stats.served} frames served, {stats.dropped} dropped (queue full), "
                     f"{stats.rejected} rejected")
        return EXIT_OK


def main(args: argparse.Namespace) -> int:
    """``flockz live``."""
    return LiveProcess(args).main()
