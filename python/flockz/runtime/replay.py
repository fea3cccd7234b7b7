"""The replay process: every message of an MCAP log republished on its key.

Messages go out in the order they were recorded, byte for byte, with the original spacing of
their receive times divided by ``rate`` (0 or infinity: as fast as possible), so that analysis
tools and agents under test can be fed a past run as if it were live. The recorder's own
``events`` topic is not a bus topic and is skipped unless asked for.
"""

from __future__ import annotations

import argparse
import math
import threading
import time
from collections.abc import Collection, Sequence
from pathlib import Path
from typing import Final

import zenoh

from flockz.bus import keys, transport
from flockz.exitcodes import EXIT_OK
from flockz.logs import mcap as mcaplog
from flockz.logs.reader import LogError, open_log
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
) -> int:
    """Republish the messages of the log at ``path``; returns how many were published.

    Uses ``session`` if given (left open), else opens one from the other session arguments and
    closes it at the end. ``topics`` restricts the replay to those keys. ``wait_matching`` > 0
    waits up to that many seconds, before the first message, for a subscriber to match it (a
    fresh session learns of remote subscribers asynchronously). ``stop_event`` ends the replay
    early. A truncated log is replayed up to its last readable message.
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
                publisher = transport.declare_publisher(session, raw.topic)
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
            published += 1
    finally:
        for publisher in publishers.values():
            publisher.undeclare()
        if own_session:
            session.close()
    return published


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

    def serve(self, session: zenoh.Session, stop: threading.Event) -> int:
        a = self.args
        count = replay(a.log, a.rate, session=session, topics=a.topics, include_events=a.include_events,
                       wait_matching=a.wait_matching, stop_event=stop)
        self.log(f"{count} messages published from {a.log}")
        return EXIT_OK


def main(args: argparse.Namespace) -> int:
    """``flockz replay``."""
    return ReplayProcess(args).main()
