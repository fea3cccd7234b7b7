"""The replay process: every message of an MCAP log republished on its key.

Messages go out in the order they were recorded, byte for byte, with the original spacing of
their receive times divided by ``rate`` (0 or infinity: as fast as possible), so that analysis
tools and agents under test can be fed a past run as if it were live. The recorder's own
``events`` topic is not a bus topic and is skipped unless asked for; the view's channels, recorded
under fixed names, go out on the recording swarm's view keys. With ``--live`` the view is also
served to Foxglove (:mod:`flockz.runtime.live`), so a recording can be watched at any rate.
"""

from __future__ import annotations

import argparse
import math
import threading
import time
from collections.abc import Callable, Collection, Sequence
from pathlib import Path
from typing import Final

import zenoh

from flockz.bus import keys, transport
from flockz.exitcodes import EXIT_OK
from flockz.logs import mcap as mcaplog
from flockz.logs.reader import LogError, open_log
from flockz.runtime import live
from flockz.runtime.process import Process, UsageError


def replay(
    path: str | Path,
    rate: float = 1.0,
    *,
    session: zenoh.Session | None = None,
    mode: transport.Mode | None = None,
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    config_file: str | Path | None = None,
    topics: Collection[str] | None = None,
    include_events: bool = False,
    wait_matching: float = 0.0,
    stop_event: threading.Event | None = None,
    on_message: Callable[[mcaplog.RawMessage], None] | None = None,
) -> int:
    """Republish the messages of the log at ``path``; returns how many were published.

    Uses ``session`` if given (left open), else opens one from the other session arguments and
    closes it at the end. ``topics`` restricts the replay to those keys. ``wait_matching`` > 0
    waits up to that many seconds, before the first message, for a subscriber to match it (a
    fresh session learns of remote subscribers asynchronously). ``stop_event`` ends the replay
    early. ``on_message`` is called with every message as it goes out. A truncated log is
    replayed up to its last readable message.
    """
    if math.isnan(rate) or rate < 0:
        raise ValueError(f"rate must be >= 0 (0 or inf: as fast as possible), not {rate}")
    paced = 0 < rate < math.inf
    own_session = session is None
    if session is None:
        if mode is None and config_file is None:
            mode = "client" if connect else "peer"
        session = transport.open_session(mode, connect, listen, config_file)
    publishers: dict[str, zenoh.Publisher] = {}
    published = 0
    swarm: str | None = None
    first_log: int | None = None
    start = 0.0
    try:
        for raw in mcaplog.iter_raw(path, strict=False):
            if stop_event is not None and stop_event.is_set():
                break
            if topics is not None and raw.topic not in topics:
                continue
            if not include_events and _is_events_topic(raw.topic):
                continue
            publisher = publishers.get(raw.topic)
            if publisher is None:
                key = raw.topic
                if keys.view_kind(raw.topic) is not None:
                    if swarm is None:
                        swarm = _recorded_swarm(path)
                    key = keys.key_of_topic(raw.topic, swarm)
                publisher = transport.declare_publisher(session, key)
                publishers[raw.topic] = publisher
                if len(publishers) == 1 and wait_matching > 0:
                    transport.wait_matching(publisher, wait_matching)
            if first_log is None:
                first_log = raw.log_time
                start = time.monotonic()
            if paced:
                due = start + (raw.log_time - first_log) / 1e9 / rate
                delay = due - time.monotonic()
                if delay > 0:
                    if stop_event is not None:
                        if stop_event.wait(delay):
                            break
                    else:
                        time.sleep(delay)
            publisher.put(raw.data)
            if on_message is not None:
                on_message(raw)
            published += 1
    finally:
        for publisher in publishers.values():
            publisher.undeclare()
        if own_session:
            transport.close_after_flush(session)
    return published


def _recorded_swarm(path: str | Path) -> str:
    """The swarm a log was recorded from (its run metadata; ``replay`` if it says none)."""
    swarm = open_log(path).metadata.get(mcaplog.RUN_METADATA, {}).get("swarm", "")
    try:
        return keys.check_swarm(swarm)
    except keys.KeyExprError:
        return "replay"


def _is_events_topic(topic: str) -> bool:
    try:
        return keys.parse_key(topic).kind == keys.EVENTS
    except keys.KeyExprError:
        return False


HELP: Final = "republish a recorded run on Zenoh with its original timing"
DESCRIPTION: Final = ("Republish every message of an MCAP log on its key, in order, with the "
                      "original spacing of the receive times divided by --rate.")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``flockz replay``."""
    p.add_argument("log", help="MCAP file recorded by flockz")
    p.add_argument("--rate", type=float, default=1.0,
                   help="speed-up factor; 0 or inf = as fast as possible (default 1)")
    p.add_argument("--topic", action="append", dest="topics", help="replay only this key (repeatable)")
    p.add_argument("--include-events", action="store_true", help="also republish the events topic")
    p.add_argument("--wait-matching", type=float, default=2.0,
                   help="seconds to wait for a subscriber before the first message (default 2)")
    p.add_argument("--live", nargs="?", const=live.DEFAULT_LISTEN, metavar="HOST:PORT",
                   help="also serve the recording's 3D scene and metrics to Foxglove over WebSocket as "
                        f"they are replayed (default {live.DEFAULT_LISTEN})")
    transport.add_session_args(p)


class ReplayProcess(Process):
    """``flockz replay``: republish a log, then say how many messages went out."""

    role = "replay"

    def check(self) -> None:
        rate = self.args.rate
        if math.isnan(rate) or rate < 0:
            raise UsageError(f"--rate {rate}: allowed 0 (as fast as possible) or a positive factor")
        try:
            log = open_log(self.args.log)
        except LogError as exc:
            raise UsageError(str(exc)) from None
        if log.truncated:
            self.log(f"{self.args.log} is truncated (the writer did not finish): replaying up to the cut")
        self.server = live.open_server(self.args.live) if self.args.live is not None else None

    def serve(self, session: zenoh.Session, stop: threading.Event) -> int:
        a = self.args
        server = self.server
        on_message = None
        if server is not None:
            self.log(f"serving the recording's view to Foxglove on {server.url}")

            def on_message(raw: mcaplog.RawMessage) -> None:
                kind = keys.view_kind(raw.topic)
                if kind is not None:
                    server.offer(kind, raw.data)

        try:
            count = replay(a.log, a.rate, session=session, topics=a.topics, include_events=a.include_events,
                           wait_matching=a.wait_matching, stop_event=stop, on_message=on_message)
        finally:
            if server is not None:
                stats = server.close()
                self.log(f"{stats.served} view frames served to Foxglove, {stats.dropped} dropped")
        self.log(f"{count} messages published from {a.log}")
        return EXIT_OK


def main(args: argparse.Namespace) -> int:
    """``flockz replay``."""
    return ReplayProcess(args).main()
