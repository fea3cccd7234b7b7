#!/usr/bin/env python3
"""Connectivity probe for a flockz deployment: does a message cross from here to there, and how fast?

    probe.py sub --connect tcp/198.18.1.1:7447 --key flockz/demo/agent/2/state --duration 10
    probe.py pub --connect tcp/198.18.2.1:7447 --key flockz/demo/agent/2/state --rate 20 --duration 10

Both take ``--connect`` (repeatable: a client moves to the next router when its router goes away)
or ``--zenoh-config FILE`` (a secure session config from ``flockz certs configs``). The publisher
sends ``{"seq": n, "sent_ns": t}`` at a steady rate; the subscriber prints one JSON line per
message with the receive time, so that one host's clock (the namespace recipe) gives the latency.
Each prints ``ready`` on stderr once its session is open and its entity declared. It is a probe:
payloads are not flockz wire messages, so use a key no recorder or agent is listening to, or a
swarm of its own.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from types import FrameType

import zenoh

from flockz.bus import transport


def _session(args: argparse.Namespace) -> zenoh.Session:
    if args.zenoh_config:
        return transport.open_session(config_file=args.zenoh_config)
    return transport.open_session("client", connect=args.connect)


def run_sub(args: argparse.Namespace, stop: threading.Event) -> int:
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        recv_ns = time.time_ns()
        try:
            msg = json.loads(transport.payload_bytes(sample))
        except ValueError:
            return
        with lock:
            print(
                json.dumps({"seq": msg.get("seq"), "sent_ns": msg.get("sent_ns"), "recv_ns": recv_ns}),
                flush=True,
            )

    session = _session(args)
    try:
        transport.declare_subscriber(session, args.key, on_sample)
        print("ready", file=sys.stderr, flush=True)
        stop.wait(args.duration)
    finally:
        session.close()
    return 0


def run_pub(args: argparse.Namespace, stop: threading.Event) -> int:
    session = _session(args)
    try:
        publisher = transport.declare_publisher(session, args.key)
        if not transport.wait_matching(publisher, args.wait_matching):
            print("no subscriber matched", file=sys.stderr, flush=True)
            return 1
        print("ready", file=sys.stderr, flush=True)
        period = 1.0 / args.rate
        start = time.monotonic()
        seq = 0
        while not stop.is_set() and time.monotonic() - start < args.duration:
            publisher.put(json.dumps({"seq": seq, "sent_ns": time.time_ns()}).encode())
            seq += 1
            # Sleep to the next slot of the schedule, so the rate does not drift with put times.
            stop.wait(max(0.0, start + seq * period - time.monotonic()))
        print(f"sent {seq}", file=sys.stderr, flush=True)
    finally:
        session.close()
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("role", choices=["pub", "sub"])
    parser.add_argument("--connect", action="append", default=[], metavar="ENDPOINT")
    parser.add_argument("--zenoh-config", default=None, metavar="FILE")
    parser.add_argument("--key", required=True)
    parser.add_argument("--rate", type=float, default=20.0, help="pub: messages per second")
    parser.add_argument("--duration", type=float, default=10.0, help="seconds to run")
    parser.add_argument(
        "--wait-matching", type=float, default=30.0, help="pub: seconds to wait for a subscriber"
    )
    args = parser.parse_args()
    if not args.connect and not args.zenoh_config:
        parser.error("give --connect or --zenoh-config")
    stop = threading.Event()

    def on_signal(signum: int, _frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    return run_sub(args, stop) if args.role == "sub" else run_pub(args, stop)


if __name__ == "__main__":
    sys.exit(main())
