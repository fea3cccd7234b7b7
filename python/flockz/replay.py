"""Replay of a recorded run: every message of an MCAP log republished on its key.

Messages go out in the order they were recorded, byte for byte as recorded, with the original
spacing of their receive times divided by ``rate`` (``rate`` 0 or infinity: as fast as possible).
Analysis tools and agents under test can then be fed a past run as if it were live. The
recorder's own ``events`` topic is not a bus topic and is skipped unless asked for.

Run as ``python -m flockz.replay run.mcap --rate 2 --connect tcp/127.0.0.1:7447``.
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from collections.abc import Collection, Sequence
from pathlib import Path

import zenoh

from flockz import keys, mcaplog, transport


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


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: replay a log, print the number of messages published."""
    parser = argparse.ArgumentParser(prog="python -m flockz.replay", description=__doc__.split("\n\n")[0])
    parser.add_argument("log", help="MCAP file recorded by flockz")
    parser.add_argument(
        "--rate", type=float, default=1.0, help="speed-up factor; 0 or inf = as fast as possible (default 1)"
    )
    parser.add_argument(
        "--topic", action="append", default=None, dest="topics", help="replay only this key (repeatable)"
    )
    parser.add_argument(
        "--include-events", action="store_true", help="also republish the recorder's events topic"
    )
    parser.add_argument(
        "--wait-matching",
        type=float,
        default=2.0,
        help="seconds to wait for a subscriber before the first message",
    )
    transport.add_session_args(parser)
    args = parser.parse_args(argv)
    count = replay(
        args.log,
        args.rate,
        **transport.session_kwargs(args),
        topics=args.topics,
        include_events=args.include_events,
        wait_matching=args.wait_matching,
    )
    print(f"flockz.replay: {count} messages published", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
