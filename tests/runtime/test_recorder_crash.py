"""Recorder crash: ``kill -9`` mid-run leaves a log readable up to its last flushed chunk.

docs/architecture.md: the recorder "flushes chunks often enough that a crash loses at most about a
second". Here a real recorder process records a steady publisher (a clock and two vehicles'
telemetry, 20 ticks a second) until it is killed with SIGKILL; no summary, no footer is written.
The file must then summarise without error as *truncated*, hold every message up to its last
flushed chunk in order (no gap), and miss no more than about a second before the kill.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import zenoh

import flockz.runtime.recorder
from flockz.bus import keys, transport, wire
from flockz.logs import mcap as mcaplog
from harness import detached_env as child_env
from harness import wait_for as harness_wait_for

#: Every test here starts processes (or a router) of its own.
pytestmark = pytest.mark.slow

SWARM = "crashtest"
TICK_HZ = 20.0
TIMEOUT = 60.0
# What "about a second" allows: the recorder's flush interval (0.5 s), its 0.1 s idle poll, the
# fsync, and a scheduler that may starve a process for a moment on a busy 2-core machine.
MAX_LOSS_S = 1.0


def wait_for(condition: Callable[[], bool], timeout: float = TIMEOUT) -> bool:
    return harness_wait_for(condition, timeout)




@dataclass
class Crash:
    path: Path
    sent: list[tuple[int, int]]  # (tick, wall ns when put), clock messages only
    kill_ns: int
    stderr: str


def tick_messages(tick: int) -> list[tuple[str, bytes]]:
    t = tick / TICK_HZ
    clock = {**wire.example("Clock"), "tick": tick, "t": t, "mode": "realtime", "dt_c": 1 / TICK_HZ}
    out = [(keys.clock_key(SWARM), wire.encode("Clock", clock))]
    for ident in range(2):
        tel = {
            **wire.example("Telemetry"),
            "id": ident,
            "tick": tick,
            "t": t,
            "pos": [0.5 * t + 3.0 * ident, 0.1 * t, 10.0],
            "vel": [0.5, 0.1, 0.0],
        }
        out.append((keys.telemetry_key(SWARM, ident), wire.encode("Telemetry", tel)))
    return out


@pytest.fixture(scope="module")
def router() -> Iterator[transport.EmbeddedRouter]:
    with transport.EmbeddedRouter() as r:
        yield r


def crash_recorder(router: transport.EmbeddedRouter, tmp_path: Path, run_for: float) -> Crash:
    """Record a steady publisher for ``run_for`` seconds after the first message, then SIGKILL."""
    out = tmp_path / "crash.mcap"
    stderr_path = tmp_path / "recorder.stderr"
    with open(stderr_path, "wb") as stderr:
        proc = subprocess.Popen(
            [sys.executable, "-m", "flockz.runtime", "record", str(out), "--swarm", SWARM]
            + ["--connect", router.endpoint, "--n-agents", "2"],
            env=child_env(),
            stdout=subprocess.DEVNULL,
            stderr=stderr,
        )
    session = transport.open_session("client", connect=[router.endpoint])
    sent: list[tuple[int, int]] = []
    stop = threading.Event()
    try:
        alive: list[zenoh.SampleKind] = []
        transport.declare_liveliness_subscriber(
            session, keys.alive_recorder_key(SWARM), lambda s: alive.append(s.kind)
        )
        assert wait_for(lambda: bool(alive) or proc.poll() is not None), "recorder never came up"
        assert proc.poll() is None, stderr_path.read_text()
        publishers = {key: transport.declare_publisher(session, key) for key, _ in tick_messages(0)}
        for publisher in publishers.values():
            assert transport.wait_matching(publisher, TIMEOUT)

        def publish() -> None:
            start = time.monotonic()
            tick = 0
            while not stop.is_set():
                for key, data in tick_messages(tick):
                    publishers[key].put(data)
                sent.append((tick, time.time_ns()))
                tick += 1
                stop.wait(max(0.0, start + tick / TICK_HZ - time.monotonic()))

        publisher_thread = threading.Thread(target=publish, daemon=True)
        publisher_thread.start()
        # Count the run from the first message on disk, so that start-up time does not matter.
        assert wait_for(lambda: out.exists() and mcaplog.summarize_log(out).message_count > 0)
        time.sleep(run_for)
        kill_ns = time.time_ns()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(TIMEOUT)
        stop.set()
        publisher_thread.join(TIMEOUT)
    finally:
        stop.set()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        session.close()
    assert proc.returncode == -signal.SIGKILL
    return Crash(out, sent, kill_ns, stderr_path.read_text())


@pytest.fixture(scope="module", params=[1.5, 2.2], ids=["at-1.5s", "at-2.2s"])
def crash(
    request: pytest.FixtureRequest, router: transport.EmbeddedRouter, tmp_path_factory: pytest.TempPathFactory
) -> Crash:
    # Two kill moments, so that the kill lands at different points of the flush cycle.
    return crash_recorder(router, tmp_path_factory.mktemp("crash"), request.param)


def test_killed_recording_summarises_as_truncated(crash: Crash) -> None:
    summary = mcaplog.summarize_log(crash.path)
    assert summary.truncated
    assert summary.message_count > 0
    # What the recorder writes at the start is there; what it writes when it stops is not.
    assert summary.metadata["flockz.run"]["swarm"] == SWARM
    assert flockz.runtime.recorder.RECORDER_METADATA not in summary.metadata
    with pytest.raises(mcaplog.TruncatedLogError):
        for _ in mcaplog.iter_raw(crash.path, strict=True):
            pass


def test_killed_recording_holds_every_message_up_to_its_last_chunk_in_order(crash: Crash) -> None:
    ticks: dict[str, list[int]] = {}
    for topic, _log_ns, _pub_ns, msg in mcaplog.read_log(crash.path, strict=False):
        if topic != keys.events_key(SWARM):  # the recorder's own presence events carry no tick
            ticks.setdefault(topic, []).append(msg["tick"])
    clock = ticks[keys.clock_key(SWARM)]
    # A prefix of what was sent: nothing before the last flushed chunk is missing.
    assert clock == list(range(len(clock)))
    for ident in range(2):
        vehicle = ticks[keys.telemetry_key(SWARM, ident)]
        assert vehicle == list(range(len(vehicle)))
        assert abs(len(vehicle) - len(clock)) <= 1


def test_killed_recording_loses_at_most_about_a_second(crash: Crash) -> None:
    summary = mcaplog.summarize_log(crash.path)
    assert summary.end_ns is not None
    lost_s = (crash.kill_ns - summary.end_ns) / 1e9
    assert lost_s <= MAX_LOSS_S, f"last recorded message {lost_s:.2f} s before the kill"
    sent_before_kill = sum(1 for _, sent_ns in crash.sent if sent_ns < crash.kill_ns)
    recorded = summary.topics[keys.clock_key(SWARM)]
    assert sent_before_kill - recorded <= MAX_LOSS_S * TICK_HZ + 2, (sent_before_kill, recorded)


def test_flockz_analyze_says_the_log_was_truncated(crash: Crash) -> None:
    result = subprocess.run(
        [sys.executable, "-m", "flockz", "analyze", str(crash.path)],
        env=child_env(),
        capture_output=True,
        text=True,
        timeout=TIMEOUT,
        check=False,
    )
    assert "truncated" in (result.stdout + result.stderr).lower(), result.stdout + result.stderr
