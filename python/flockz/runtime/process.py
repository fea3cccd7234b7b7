"""The process core every process of a run shares: agent, sim, recorder, router and replay.

A process is a :class:`Process` subclass: it checks its options (:meth:`Process.check`, raising
:class:`UsageError`), then :meth:`Process.main` installs the stop signals and the parent watch,
opens the Zenoh session from the options and hands both to :meth:`Process.serve`, which returns
the exit code (:mod:`flockz.exitcodes`). Also here: the run-config fetch, counting publishers,
the end-of-run stats file, and the resource figures every process reports.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import signal
import stat
import sys
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Final

import zenoh

from flockz.bus import keys, transport, wire
from flockz.bus.runconfig import RunConfig
from flockz.exitcodes import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_USAGE

#: Seconds a process waits for the others after its own link to the router came back.
RECONNECT_GRACE: Final = 10.0

#: Set by the launcher for its children: their stdin is a pipe whose other end the launcher holds.
PARENT_PIPE_ENV: Final = "FLOCKZ_PARENT_PIPE"


class UsageError(Exception):
    """An option a process cannot run with; the message names it and its value."""


class Process(ABC):
    """One OS process of a run, started from its parsed options by :meth:`main`."""

    #: The name in log lines (``flockz.<role>: ...``).
    role: str = "process"
    #: Zenoh on one runtime thread (the agents: half the context switches per sample).
    one_runtime_thread: bool = False

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args

    def check(self) -> None:  # noqa: B027 (a hook: most processes have nothing to check)
        """Validate the options before anything opens; raise :class:`UsageError`."""

    def open_session(self) -> zenoh.Session:
        """The process's Zenoh session, from the ``--connect/--listen/--zenoh-config`` options."""
        return transport.open_session(**transport.session_kwargs(self.args))

    @abstractmethod
    def serve(self, session: zenoh.Session, stop: threading.Event) -> int:
        """Do the process's work until it ends or ``stop`` is set; the exit code."""

    def log(self, text: str) -> None:
        log_line(self.role, text)

    def main(self) -> int:
        """Check, start up, serve, shut down; the exit code. Never raises on bad input."""
        try:
            self.check()
        except UsageError as exc:
            self.log(str(exc))
            return EXIT_USAGE
        if self.one_runtime_thread:
            transport.use_one_runtime_thread()
        stop = threading.Event()
        install_stop_signals(stop)
        watch_parent(stop)
        try:
            session = self.open_session()
        except zenoh.ZError as exc:
            self.log(f"cannot open a Zenoh session: {exc}")
            return EXIT_FAILED
        try:
            return self.serve(session, stop)
        finally:
            transport.close_after_flush(session)


def add_member_arguments(p: argparse.ArgumentParser, stats: str) -> None:
    """The options every member of a swarm takes: ``--swarm``, ``--stats`` (``stats`` says what
    goes in the file), ``--quiet`` and the Zenoh session's."""
    p.add_argument("--swarm", default="demo", help="swarm name: keys flockz/<swarm>/** (default demo)")
    p.add_argument("--stats", metavar="JSON", help=f"write {stats} here at exit")
    p.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    transport.add_session_args(p)


def check_swarm(swarm: str) -> None:
    """:class:`UsageError` unless ``swarm`` is a valid swarm name."""
    try:
        keys.check_swarm(swarm)
    except keys.KeyExprError as exc:
        raise UsageError(str(exc)) from None


def fetch_config(
    session: zenoh.Session, swarm: str, timeout: float, stop: threading.Event | None = None
) -> RunConfig | None:
    """Ask the sim for the run's config, retrying until ``timeout``; None if it never answered."""
    deadline = time.monotonic() + timeout
    key = keys.config_key(swarm)
    while time.monotonic() < deadline and not (stop is not None and stop.is_set()):
        for reply in session.get(key, timeout=min(2.0, max(0.1, deadline - time.monotonic()))):
            if reply.ok is None:
                continue
            try:
                return RunConfig.from_bytes(reply.ok.payload.to_bytes())
            except wire.WireError:
                continue
        if stop is not None:
            stop.wait(0.2)
        else:
            time.sleep(0.2)
    return None


class CountingPublisher:
    """A Zenoh publisher that counts what it sends (the "published vs recorded" check)."""

    __slots__ = ("key", "count", "_pub")

    def __init__(self, session: zenoh.Session, key: str, *, express: bool = False) -> None:
        self.key = key
        self.count = 0
        self._pub = transport.declare_publisher(session, key, express=express)

    def put(self, data: bytes) -> None:
        self._pub.put(data)
        self.count += 1

    def undeclare(self) -> None:
        self._pub.undeclare()


def published_counts(publishers: Sequence[CountingPublisher]) -> dict[str, int]:
    """``{key: messages sent}`` over the publishers that sent anything."""
    return {p.key: p.count for p in publishers if p.count}


def install_stop_signals(stop: threading.Event) -> None:
    """SIGINT and SIGTERM set ``stop`` (the process then ends its run in order)."""

    def on_signal(_signum: int, _frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)


def watch_parent(stop: threading.Event, grace: float = 15.0) -> None:
    """When started by ``flockz up``, stop once the launcher is gone, however it went.

    The launcher keeps the write end of this process's stdin; the kernel closes it when the
    launcher dies, even by SIGKILL, so reading stdin to its end is a death notice that needs
    neither polling nor Linux-only ``prctl``. The process then gets ``grace`` seconds to end its
    run in order before it exits anyway: no orphan outlives its launcher for long.
    """
    if os.environ.get(PARENT_PIPE_ENV) != "1":
        return
    try:
        if not stat.S_ISFIFO(os.fstat(0).st_mode):
            return  # stdin is not the launcher's pipe (a terminal, /dev/null): nothing to watch
    except OSError:
        return

    def watch() -> None:
        # The raw descriptor, not sys.stdin: a daemon thread blocked in a buffered read holds the
        # buffer's lock, which the interpreter's shutdown would then wait for in vain.
        try:
            while os.read(0, 4096):
                pass
        except OSError:
            pass
        stop.set()
        time.sleep(grace)
        os._exit(EXIT_INTERRUPTED)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()


def max_rss_kb() -> int:
    """Peak resident memory of this process, kB.

    From ``VmHWM`` on Linux: ``getrusage``'s maximum survives ``exec``, so a child forked from a
    big parent would report the parent's size.
    """
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except (OSError, ValueError, IndexError):
        pass
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)


def cpu_seconds() -> float:
    """CPU time (user + system) this process has used, s."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return float(usage.ru_utime + usage.ru_stime)


def write_stats(path: str | Path | None, stats: Mapping[str, Any]) -> None:
    """Write a process's end-of-run figures as JSON (atomically: a reader never sees half)."""
    if path is None:
        return
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(stats, indent=1, sort_keys=True, default=str) + "\n")
    os.replace(tmp, path)


def log_line(role: str, text: str) -> None:
    print(f"flockz.{role}: {text}", file=sys.stderr, flush=True)
