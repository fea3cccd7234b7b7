"""Recorder and replay as real processes on loopback: nothing sent is lost, nothing invalid kept."""

from __future__ import annotations

import contextlib
import json
import math
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import zenoh
from mcap.reader import make_reader

import flockz.runtime.recorder
from flockz.bus import keys, transport, wire
from flockz.logs import mcap as mcaplog
from flockz.logs.runlog import batch_to_mcap
from flockz.model.scenario import Scenario
from flockz.runtime import replay
from harness import RouterProcess, detached_env, needs_processes
from harness import wait_for as harness_wait_for

#: Every test here starts processes (or a router) of its own.
pytestmark = pytest.mark.slow

SWARM = "rectest"
N_AGENTS = 3
TIMEOUT = 60.0  # generous: the recorder is a fresh interpreter on a small, busy machine


def wait_for(condition: Callable[[], bool], timeout: float = TIMEOUT) -> bool:
    """The harness's poller, bounded by this file's timeout unless told otherwise."""
    return harness_wait_for(condition, timeout)


@dataclass
class Recording:
    path: Path
    sent: list[tuple[str, bytes]]  # valid messages, in sending order
    returncode: int
    stderr: str


def known_messages() -> list[tuple[str, bytes]]:
    """Valid messages of every bus type, as (key, payload)."""
    out: list[tuple[str, bytes]] = []
    for tick in range(20):
        t = tick * 0.5
        out.append(
            (keys.clock_key(SWARM), wire.encode("Clock", {**wire.example("Clock"), "tick": tick, "t": t}))
        )
        for ident in range(N_AGENTS):
            tel = {
                **wire.example("Telemetry"),
                "id": ident,
                "tick": tick,
                "t": t,
                "pos": [ident / 3, tick * 0.1, 10.0],
            }
            out.append((keys.telemetry_key(SWARM, ident), wire.encode("Telemetry", tel)))
            state = {**wire.example("State"), "id": ident, "seq": tick, "tick": tick, "t": t}
            out.append((keys.state_key(SWARM, ident), wire.encode("State", state)))
            cmd = {**wire.example("Command"), "id": ident, "tick": tick, "t": t}
            out.append((keys.cmd_key(SWARM, ident), wire.encode("Command", cmd)))
        diag = {
            **wire.example("Diag"),
            "id": 1,
            "tick": tick,
            "t": t,
            "neighbours": [0, 2],
            "links": {"0": {"delivered": tick, "dropped": 0, "late": 0}},
        }
        out.append((keys.diag_key(SWARM, 1), wire.encode("Diag", diag)))
        out.append(
            (
                keys.intruder_key(SWARM, 0),
                wire.encode("Intruder", {**wire.example("Intruder"), "tick": tick, "t": t}),
            )
        )
        status = {**wire.example("SimStatus"), "tick": tick, "t": t, "alive": [0, 1, 2]}
        out.append((keys.sim_status_key(SWARM), wire.encode("SimStatus", status)))
    out.append((keys.params_key(SWARM), wire.encode("Params", wire.example("Params"))))
    return out


def invalid_messages() -> list[tuple[str, bytes, str, str]]:
    """(key, payload, kind counted under, reason) of messages the recorder must drop."""
    state0 = {**wire.example("State"), "id": 0, "seq": 5}
    nan_clock = json.dumps({**wire.example("Clock"), "dt_c": "x"}).replace('"x"', "NaN")
    return [
        (keys.state_key(SWARM, 0), b"not json", "state", "json"),
        (keys.state_key(SWARM, 1), wire.encode("State", state0), "state", "id_mismatch"),
        (keys.state_key(SWARM, 0), wire.encode("State", state0), "state", "replayed_seq"),
        (
            keys.telemetry_key(SWARM, 7),
            wire.encode("Telemetry", {**wire.example("Telemetry"), "id": 7}),
            "telemetry",
            "range",
        ),
        (keys.clock_key(SWARM), nan_clock.encode(), "clock", "non_finite"),
        (keys.cmd_key(SWARM, 2), b'{"v":1}', "cmd", "missing_field"),
        (f"flockz/{SWARM}/nonsense/topic", b"{}", "unknown", "bad_key"),
        (
            keys.events_key(SWARM),
            wire.encode("Event", {**wire.example("Event"), "id": 1}),
            "events",
            "reserved",
        ),
    ]


@pytest.fixture(scope="module")
def router() -> Iterator[transport.EmbeddedRouter]:
    with transport.EmbeddedRouter() as r:
        yield r


@pytest.fixture(scope="module")
def recording(
    router: transport.EmbeddedRouter, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[Recording]:
    tmp = tmp_path_factory.mktemp("recorder")
    out = tmp / "run.mcap"
    scenario = tmp / "demo.toml"
    scenario.write_text('name = "demo"\n[swarm]\nn = 3\n')
    stderr_path = tmp / "recorder.stderr"
    valid = known_messages()
    with open(stderr_path, "wb") as stderr:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "flockz.runtime",
                "record",
                str(out),
                "--swarm",
                SWARM,
                "--connect",
                router.endpoint,
                "--n-agents",
                str(N_AGENTS),
                "--seed",
                "42",
                "--scenario",
                str(scenario),
            ],
            env=detached_env(),
            stdout=subprocess.DEVNULL,
            stderr=stderr,
        )
    try:
        session = transport.open_session("client", connect=[router.endpoint])
        try:
            recorder_alive: list[zenoh.SampleKind] = []
            transport.declare_liveliness_subscriber(
                session, keys.alive_recorder_key(SWARM), lambda s: recorder_alive.append(s.kind)
            )
            assert wait_for(lambda: bool(recorder_alive) or proc.poll() is not None), "recorder never came up"
            assert proc.poll() is None, stderr_path.read_text()

            publishers: dict[str, zenoh.Publisher] = {}

            def put(key: str, data: bytes) -> None:
                if key not in publishers:
                    publishers[key] = transport.declare_publisher(session, key)
                    assert transport.wait_matching(publishers[key], TIMEOUT)
                publishers[key].put(data)

            for key, data in valid:
                put(key, data)
            for key, data, _, _ in invalid_messages():
                put(key, data)
            token = transport.declare_token(session, keys.alive_agent_key(SWARM, 2))
            # The token must be seen alive before it goes, for the recorder to log both.
            seen_alive: list[zenoh.SampleKind] = []
            transport.declare_liveliness_subscriber(
                session, keys.alive_agent_key(SWARM, 2), lambda s: seen_alive.append(s.kind)
            )
            assert wait_for(lambda: zenoh.SampleKind.PUT in seen_alive)
            token.undeclare()
            assert wait_for(lambda: zenoh.SampleKind.DELETE in seen_alive)

            # Everything is on disk once the recorder's timed flush has run: watch the file.
            expected_count = len(valid) + 3  # + events: recorder alive, agent 2 alive and lost

            def all_on_disk() -> bool:
                return out.exists() and mcaplog.summarize_log(out).message_count >= expected_count

            assert wait_for(all_on_disk), mcaplog.summarize_log(out)
            for publisher in publishers.values():
                publisher.undeclare()
        finally:
            session.close()
        proc.send_signal(signal.SIGINT)
        returncode = proc.wait(TIMEOUT)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    yield Recording(out, valid, returncode, stderr_path.read_text())


@needs_processes
def test_recorder_stops_cleanly_on_sigint(recording: Recording) -> None:
    assert recording.returncode == 0, recording.stderr
    summary = mcaplog.summarize_log(recording.path)
    assert not summary.truncated and summary.error is None


@needs_processes
def test_recorded_file_holds_exactly_what_was_sent(recording: Recording) -> None:
    with open(recording.path, "rb") as stream:
        data_messages = [
            (channel.topic, bytes(message.data), message.log_time, message.publish_time)
            for _, channel, message in make_reader(stream).iter_messages(log_time_order=False)
            if channel.topic != keys.events_key(SWARM)
        ]
    assert [(topic, data) for topic, data, _, _ in data_messages] == recording.sent
    assert all(log_time > 0 and publish_time > 0 for _, _, log_time, publish_time in data_messages)


@needs_processes
def test_invalid_messages_are_counted_not_recorded(recording: Recording) -> None:
    meta = mcaplog.summarize_log(recording.path).metadata["flockz.recorder"]
    expected: dict[str, dict[str, int]] = {}
    for _, _, kind, reason in invalid_messages():
        per_kind = expected.setdefault(kind, {})
        per_kind[reason] = per_kind.get(reason, 0) + 1
    assert json.loads(meta["rejections"]) == expected
    assert int(meta["rejected"]) == len(invalid_messages())
    topics = json.loads(meta["topics"])
    assert sum(n for t, n in topics.items() if t != keys.events_key(SWARM)) == len(recording.sent)


@needs_processes
def test_presence_changes_are_recorded_as_events(recording: Recording) -> None:
    events = [m for t, _, _, m in mcaplog.read_log(recording.path) if t == keys.events_key(SWARM)]
    seen = [(e["kind"], e["role"], e["id"]) for e in events]
    assert ("alive", "recorder", None) in seen
    assert seen.index(("alive", "agent", 2)) < seen.index(("lost", "agent", 2))
    meta = mcaplog.summarize_log(recording.path).metadata["flockz.recorder"]
    assert json.loads(meta["lost_agents"]) == [2]
    assert any("agent 2 lost" in note for note in json.loads(meta["notes"]))


@needs_processes
def test_run_metadata_and_scenario_attachment(recording: Recording) -> None:
    summary = mcaplog.summarize_log(recording.path)
    run = summary.metadata["flockz.run"]
    assert (run["swarm"], run["scenario"], run["seed"]) == (SWARM, "demo", "42")
    assert mcaplog.read_attachment(recording.path, "scenario.toml") == (b'name = "demo"\n[swarm]\nn = 3\n')


@contextlib.contextmanager
def collector(router: transport.EmbeddedRouter) -> Iterator[list[tuple[str, bytes]]]:
    """A list that fills with the (key, payload) of every sample on the swarm's keys."""
    received: list[tuple[str, bytes]] = []
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            received.append((str(sample.key_expr), transport.payload_bytes(sample)))

    session = transport.open_session("client", connect=[router.endpoint])
    try:
        transport.declare_subscriber(session, keys.all_keys(SWARM), on_sample)
        yield received
    finally:
        session.close()


@needs_processes
@pytest.mark.parametrize("rate", [0.0, math.inf, 50.0])
def test_replay_republishes_every_message_in_order(
    recording: Recording, router: transport.EmbeddedRouter, rate: float
) -> None:
    expected = recording.sent
    with collector(router) as received:
        count = replay.replay(
            recording.path, rate, mode="client", connect=[router.endpoint], wait_matching=TIMEOUT
        )
        assert wait_for(lambda: len(received) >= len(expected))
    assert count == len(expected)
    assert received == expected


@needs_processes
def test_replay_can_include_the_events_topic(recording: Recording, router: transport.EmbeddedRouter) -> None:
    with collector(router) as received:
        count = replay.replay(
            recording.path,
            0,
            mode="client",
            connect=[router.endpoint],
            wait_matching=TIMEOUT,
            include_events=True,
            topics={keys.events_key(SWARM)},
        )
        assert wait_for(lambda: len(received) >= count)
    assert count >= 3
    assert {key for key, _ in received} == {keys.events_key(SWARM)}


def test_replay_refuses_a_negative_rate(tmp_path: Path) -> None:
    with pytest.raises(ValueError):
        replay.replay(tmp_path / "never-opened.mcap", -1.0)


@needs_processes
def test_replay_runs_as_a_module(recording: Recording, router: transport.EmbeddedRouter) -> None:
    expected = recording.sent
    with collector(router) as received:
        result = subprocess.run(
            [
                sys.executable,
                "-m",
                "flockz.runtime",
                "replay",
                str(recording.path),
                "--rate",
                "0",
                "--connect",
                router.endpoint,
                "--wait-matching",
                str(TIMEOUT),
            ],
            env=detached_env(),
            capture_output=True,
            text=True,
            timeout=TIMEOUT * 2,
            check=False,
        )
        assert result.returncode == 0, result.stderr
        # On a failure, say which messages never came and what the replay said on its way out.
        assert wait_for(lambda: len(received) >= len(expected)), (
            f"{len(received)} of {len(expected)} received; missing by key: "
            f"{dict(Counter(k for k, _ in expected) - Counter(k for k, _ in list(received)))}; "
            f"stderr: {result.stderr[-2000:]}")
    assert received == expected


@needs_processes
def test_a_replay_whose_router_stalls_as_it_ends_delivers_its_last_messages(tmp_path: Path) -> None:
    """The router stops reading (SIGSTOP) for 4 s as soon as the first message of a full-speed
    replay is through: the replay has by then put the rest of the log (a 60-s flight of ten
    drones, some 5 000 messages) in the transport and is closing its session. Closing drains for
    2.5 s only and then drops what is left: without the wait for the router (``transport.flush``),
    334 of the 5 293 came through. With it, every one does, in order."""
    sc = Scenario.builtin("demo").replace(agents=10, duration=60.0)
    log = batch_to_mcap(flockz.simulate(sc, 3, messages=True), tmp_path / "run.mcap")
    # What the replay publishes: every message but the presence events, the view's on their keys.
    expected = [(keys.key_of_topic(r.topic, "batch"), r.data) for r in mcaplog.iter_raw(log)
                if keys.view_kind(r.topic) or keys.parse_key(r.topic).kind != keys.EVENTS]
    assert len(expected) > 4000 and all(k.startswith("flockz/batch/") for k, _ in expected)
    endpoint = f"tcp/127.0.0.1:{transport.free_port()}"
    router = RouterProcess("--listen", endpoint)
    received: list[tuple[str, bytes]] = []
    session = transport.open_session("client", connect=[endpoint])
    try:
        transport.declare_subscriber(session, "flockz/batch/**",
                                     lambda s: received.append((str(s.key_expr), transport.payload_bytes(s))))
        replaying = subprocess.Popen(
            [sys.executable, "-m", "flockz.runtime", "replay", str(log), "--rate", "0",
             "--connect", endpoint, "--wait-matching", str(TIMEOUT)],
            env=detached_env(), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE, text=True)
        try:
            assert wait_for(lambda: len(received) > 0 or replaying.poll() is not None)
            router.proc.send_signal(signal.SIGSTOP)
            time.sleep(4.0)
            router.proc.send_signal(signal.SIGCONT)
            _, err = replaying.communicate(timeout=TIMEOUT * 2)
        finally:
            if replaying.poll() is None:
                replaying.kill()
                replaying.wait()
        assert replaying.returncode == 0, err
        assert wait_for(lambda: len(received) >= len(expected)), (len(received), len(expected), err)
        assert received == expected
    finally:
        session.close()
        router.stop()


@needs_processes
def test_a_recorder_told_to_stop_while_suspended_keeps_what_waited_for_it(
    router: transport.EmbeddedRouter, tmp_path: Path
) -> None:
    """The recorder is suspended (SIGSTOP), 200 messages are sent to it, and it is told to stop
    (SIGTERM) before it resumes: it reads what waited in the transport before it stops. Its
    linger (1 s of quiet before it stops) counts from the stop, not from the last message it had
    read before the pause (then long past: it stopped at once, and kept 25 and 63 of the 220 in
    two runs of three)."""
    swarm, out = "pausetest", tmp_path / "pause.mcap"
    key = keys.telemetry_key(swarm, 0)
    proc = subprocess.Popen(
        [sys.executable, "-m", "flockz.runtime", "record", str(out), "--swarm", swarm,
         "--connect", router.endpoint, "--linger", "1.0"],
        env=detached_env(), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE, text=True)
    session = transport.open_session("client", connect=[router.endpoint])
    try:
        pub = transport.declare_publisher(session, key)
        assert transport.wait_matching(pub, TIMEOUT)
        example = wire.example("Telemetry")

        def send(ticks: range) -> None:
            for tick in ticks:
                pub.put(wire.encode("Telemetry", {**example, "id": 0, "tick": tick, "t": 0.5 * tick}))

        send(range(0, 20))
        time.sleep(1.0)  # the recorder has read them
        proc.send_signal(signal.SIGSTOP)
        send(range(20, 220))
        proc.send_signal(signal.SIGTERM)
        time.sleep(1.5)  # longer than the linger
        proc.send_signal(signal.SIGCONT)
        _, err = proc.communicate(timeout=TIMEOUT)
    finally:
        session.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert mcaplog.summarize_log(out).topics.get(key, 0) == 220, err


@needs_processes
def test_recorder_writes_its_summary_on_sigterm_too(router: transport.EmbeddedRouter, tmp_path: Path) -> None:
    out = tmp_path / "term.mcap"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "flockz.runtime",
            "record",
            str(out),
            "--swarm",
            "termtest",
            "--connect",
            router.endpoint,
        ],
        env=detached_env(),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    try:
        session = transport.open_session("client", connect=[router.endpoint])
        try:
            alive: list[zenoh.SampleKind] = []
            transport.declare_liveliness_subscriber(
                session, keys.alive_recorder_key("termtest"), lambda s: alive.append(s.kind)
            )
            assert wait_for(lambda: bool(alive) or proc.poll() is not None)
        finally:
            session.close()
        proc.send_signal(signal.SIGTERM)
        _, stderr = proc.communicate(timeout=TIMEOUT)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, stderr
    summary = mcaplog.summarize_log(out)
    assert not summary.truncated
    assert "flockz.recorder" in summary.metadata


@contextlib.contextmanager
def recorder_thread(
    router: transport.EmbeddedRouter, out: Path, swarm: str, key: str, **options: Any
) -> Iterator[tuple[zenoh.Publisher, list[flockz.runtime.recorder.RecorderStats]]]:
    """``run_recorder`` on a thread of this process and a publisher on ``key`` it hears: yields
    both once the recorder is ready; on leaving, stops the recorder and checks it returned its
    figures (in the list, for after the block) without raising."""
    stop = threading.Event()
    ready = threading.Event()
    results: list[flockz.runtime.recorder.RecorderStats] = []
    errors: list[BaseException] = []

    def target() -> None:
        try:
            results.append(flockz.runtime.recorder.run_recorder(
                out, swarm, connect=[router.endpoint], stop_event=stop, ready_event=ready, **options))
        except BaseException as exc:  # surfaced by the assertion below
            errors.append(exc)

    thread = threading.Thread(target=target)
    thread.start()
    try:
        assert ready.wait(TIMEOUT)
        session = transport.open_session("client", connect=[router.endpoint])
        try:
            pub = transport.declare_publisher(session, key)
            assert transport.wait_matching(pub, TIMEOUT)
            yield pub, results
        finally:
            session.close()
    finally:
        stop.set()
        thread.join(TIMEOUT)
    assert not errors and not thread.is_alive() and results


def test_run_recorder_in_a_thread_stops_on_its_event(
    router: transport.EmbeddedRouter, tmp_path: Path
) -> None:
    out = tmp_path / "thread.mcap"
    key = keys.state_key("threadtest", 1)
    with recorder_thread(router, out, "threadtest", key, n_agents=2) as (pub, results):
        for seq in (1, 2, 2, 3):  # the second 2 is a replay
            pub.put(wire.encode("State", {**wire.example("State"), "id": 1, "seq": seq}))
        assert wait_for(lambda: mcaplog.summarize_log(out).topics.get(key, 0) >= 3)
    stats = results[0]
    assert stats.topics[key] == 3
    assert stats.rejections == {"state": {"replayed_seq": 1}}


def test_a_recorder_far_behind_makes_zenoh_wait_and_loses_nothing(
    router: transport.EmbeddedRouter, tmp_path: Path
) -> None:
    """A queue of one sample: a burst of thousands must stall Zenoh's thread, never drop."""
    out = tmp_path / "tiny-queue.mcap"
    sent = 3000
    with recorder_thread(router, out, "stalltest", keys.telemetry_key("stalltest", 0), max_queue=1,
                         linger=1.0) as (pub, results):
        example = wire.example("Telemetry")
        for tick in range(sent):
            pub.put(wire.encode("Telemetry", {**example, "id": 0, "tick": tick, "t": 0.05 * tick}))
    stats = results[0]
    assert stats.topics[keys.telemetry_key("stalltest", 0)] == sent
    assert stats.queue_stalls > 0
    record = mcaplog.summarize_log(out).metadata["flockz.recorder"]
    assert int(record["queue_stalls"]) == stats.queue_stalls
    assert mcaplog.summarize_log(out).topics[keys.telemetry_key("stalltest", 0)] == sent


def test_the_recorder_refuses_an_empty_queue(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="max_queue must be at least 1, not 0"):
        flockz.runtime.recorder.run_recorder(tmp_path / "x.mcap", "q", stop_event=threading.Event(),
                                             max_queue=0)


def test_a_split_recording_is_complete_files_that_read_as_one(
    router: transport.EmbeddedRouter, tmp_path: Path
) -> None:
    """split_after: several complete MCAP files, each readable alone by the plain reader, that
    flockz's readers (given the first) read as one recording, nothing lost or doubled."""
    out = tmp_path / "split.mcap"
    sent = 0
    with recorder_thread(router, out, "splittest", keys.telemetry_key("splittest", 0), split_after=0.4,
                         linger=0.5) as (pub, results):
        example = wire.example("Telemetry")
        # Published until the recorder has opened its third file: the split happened twice.
        deadline = time.monotonic() + TIMEOUT
        while not mcaplog.part_path(out, 2).exists() and time.monotonic() < deadline:
            pub.put(wire.encode("Telemetry", {**example, "id": 0, "tick": sent, "t": 0.05 * sent}))
            sent += 1
            time.sleep(0.005)
    parts = mcaplog.log_parts(out)
    assert parts[:3] == [out, mcaplog.part_path(out, 1), mcaplog.part_path(out, 2)]
    ticks: list[int] = []
    for index, part in enumerate(parts):
        with open(part, "rb") as stream:
            reader = make_reader(stream)
            summary = reader.get_summary()
            assert summary is not None  # a complete file: summary and footer
            meta = {m.name: m.metadata for m in reader.iter_metadata()}
            ticks += [json.loads(m.data)["tick"] for _, _, m in reader.iter_messages(
                topics=[keys.telemetry_key("splittest", 0)])]
        assert meta["flockz.run"]["part"] == str(index)
        assert meta["flockz.recorder"]["part"] == str(index)
        if index + 1 < len(parts):
            assert meta["flockz.recorder"]["next"] == parts[index + 1].name
    assert ticks == list(range(sent))  # every message once, in order, across the files
    whole = mcaplog.summarize_log(out)
    assert not whole.truncated and whole.parts == [str(p) for p in parts]
    assert whole.topics[keys.telemetry_key("splittest", 0)] == sent == results[0].topics[
        keys.telemetry_key("splittest", 0)]
    # The last record speaks for the whole recording.
    assert json.loads(whole.metadata["flockz.recorder"]["topics"])[keys.telemetry_key("splittest", 0)] == sent
    assert [t for t, *_ in mcaplog.read_log(out) if t.endswith("telemetry")] == (
        [keys.telemetry_key("splittest", 0)] * sent)


def test_a_stale_file_of_another_recording_is_not_taken_for_a_part(tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    for part, recording in ((0, "aaaa"), (1, "bbbb")):
        meta = {"swarm": SWARM, "recording": recording, "part": str(part)}
        with mcaplog.McapLogger(mcaplog.part_path(out, part), meta) as log:
            log.log(keys.telemetry_key(SWARM, 0), {**wire.example("Telemetry"), "id": 0}, 1, 1)
    assert mcaplog.log_parts(out) == [out]
    assert mcaplog.summarize_log(out).topics == {keys.telemetry_key(SWARM, 0): 1}


@pytest.mark.parametrize(("option", "value", "says"), [
    ("--split-minutes", "0", "--split-minutes must be a positive number of minutes, not 0.0"),
    ("--split-minutes", "-2", "--split-minutes must be a positive number of minutes, not -2.0"),
    ("--max-queue", "0", "--max-queue must be at least 1, not 0"),
])
def test_record_names_a_bad_option_and_its_value(tmp_path: Path, option: str, value: str, says: str) -> None:
    proc = subprocess.run([sys.executable, "-m", "flockz", "record", str(tmp_path / "x.mcap"), option, value],
                          env=detached_env(), capture_output=True, text=True, timeout=TIMEOUT)
    assert proc.returncode == 2
    assert says in proc.stderr
    assert not (tmp_path / "x.mcap").exists()
