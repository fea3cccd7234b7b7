"""Zenoh transport on loopback: embedded router, client sessions, liveliness, config."""

from __future__ import annotations

import json
import socket
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import zenoh

from flockz.bus import keys, transport, wire
from harness import wait_for as harness_wait_for

TIMEOUT = 30.0  # generous: CI machines are small and busy


def wait_for(condition: Callable[[], bool], timeout: float = TIMEOUT) -> bool:
    """The harness's poller, bounded by this file's timeout unless told otherwise."""
    return harness_wait_for(condition, timeout)


@pytest.fixture
def two_clients(router: transport.EmbeddedRouter) -> Iterator[tuple[zenoh.Session, zenoh.Session]]:
    a = transport.open_session("client", connect=[router.endpoint])
    try:
        b = transport.open_session("client", connect=[router.endpoint])
        try:
            yield a, b
        finally:
            b.close()
    finally:
        a.close()


def test_free_port_can_be_bound() -> None:
    port = transport.free_port()
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", port))


def test_embedded_router_listens_on_a_loopback_port_chosen_at_run_time(
    router: transport.EmbeddedRouter,
) -> None:
    assert router.endpoint == f"tcp/127.0.0.1:{router.port}"
    assert router.session is not None and not router.session.is_closed()


def test_two_clients_exchange_messages_through_the_embedded_router(
    two_clients: tuple[zenoh.Session, zenoh.Session],
) -> None:
    sender, receiver = two_clients
    received: list[tuple[str, bytes, int | None]] = []
    lock = threading.Lock()

    def on_sample(sample: zenoh.Sample) -> None:
        with lock:
            received.append(
                (str(sample.key_expr), transport.payload_bytes(sample), transport.sample_time_ns(sample))
            )

    sub = transport.declare_subscriber(receiver, keys.all_keys("t1"), on_sample)
    pub = transport.declare_publisher(sender, keys.state_key("t1", 4))
    assert transport.wait_matching(pub, TIMEOUT)
    sent = []
    for seq in range(50):
        msg = wire.example("State")
        msg.update(id=4, seq=seq, tick=seq, t=seq * 0.5)
        data = wire.encode("State", msg)
        pub.put(data)
        sent.append(data)
    assert wait_for(lambda: len(received) >= len(sent))
    sub.undeclare()
    pub.undeclare()
    assert [data for _, data, _ in received] == sent  # all of them, in order
    assert {key for key, _, _ in received} == {"flockz/t1/agent/4/state"}
    # Timestamping is on at the sender: every sample carries its stamp.
    assert all(stamp is not None and stamp > 0 for _, _, stamp in received)


def test_liveliness_token_appears_and_disappears_when_its_session_closes(
    router: transport.EmbeddedRouter,
) -> None:
    watcher = transport.open_session("client", connect=[router.endpoint])
    try:
        changes: list[tuple[str, zenoh.SampleKind]] = []

        def on_change(sample: zenoh.Sample) -> None:
            changes.append((str(sample.key_expr), sample.kind))

        early = transport.open_session("client", connect=[router.endpoint])
        try:
            # Keep the token referenced: dropping the Python object undeclares it.
            sim_token = transport.declare_token(early, keys.alive_sim_key("t2"))
            # history=True: a token alive before the subscription is reported too.
            transport.declare_liveliness_subscriber(watcher, keys.alive_keys("t2"), on_change)
            assert wait_for(lambda: ("flockz/t2/alive/sim", zenoh.SampleKind.PUT) in changes)

            agent = transport.open_session("client", connect=[router.endpoint])
            try:
                agent_token = transport.declare_token(agent, keys.alive_agent_key("t2", 3))
                assert wait_for(lambda: ("flockz/t2/alive/agent/3", zenoh.SampleKind.PUT) in changes)
            finally:
                agent.close()  # closing the session, not undeclaring, takes the token away
            del agent_token
            assert wait_for(lambda: ("flockz/t2/alive/agent/3", zenoh.SampleKind.DELETE) in changes)
        finally:
            early.close()
        del sim_token
        assert wait_for(lambda: ("flockz/t2/alive/sim", zenoh.SampleKind.DELETE) in changes)
    finally:
        watcher.close()


def test_undeclared_token_is_reported_lost(router: transport.EmbeddedRouter) -> None:
    a = transport.open_session("client", connect=[router.endpoint])
    try:
        b = transport.open_session("client", connect=[router.endpoint])
        try:
            kinds: list[zenoh.SampleKind] = []
            transport.declare_liveliness_subscriber(
                b, keys.alive_recorder_key("t3"), lambda s: kinds.append(s.kind)
            )
            token = transport.declare_token(a, keys.alive_recorder_key("t3"))
            assert wait_for(lambda: zenoh.SampleKind.PUT in kinds)
            token.undeclare()
            assert wait_for(lambda: zenoh.SampleKind.DELETE in kinds)
        finally:
            b.close()
    finally:
        a.close()


def test_multicast_scouting_is_off_by_default_and_timestamping_on() -> None:
    config = transport.make_config("client", connect=["tcp/127.0.0.1:1"])
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("mode")) == "client"
    assert json.loads(config.get_json("connect/endpoints")) == ["tcp/127.0.0.1:1"]
    assert json.loads(config.get_json("timestamping/enabled")) is True
    assert json.loads(config.get_json("transport/shared_memory/enabled")) is False


def test_a_client_with_nothing_to_connect_to_fails_instead_of_scouting() -> None:
    with pytest.raises(zenoh.ZError):
        transport.open_session("client")


def test_unknown_mode_is_refused() -> None:
    with pytest.raises(ValueError):
        transport.make_config("server")  # type: ignore[arg-type]


def test_session_from_a_config_file_connects_to_the_router(
    router: transport.EmbeddedRouter, tmp_path: Path
) -> None:
    path = tmp_path / "client.json5"
    path.write_text(
        "// a deploy/-style client config\n"
        f'{{ mode: "client", connect: {{ endpoints: ["{router.endpoint}"] }},\n'
        "  scouting: { multicast: { enabled: false } } }\n"
    )
    config = transport.make_config(config_file=path)
    assert json.loads(config.get_json("mode")) == "client"
    assert json.loads(config.get_json("transport/shared_memory/enabled")) is False
    session = transport.open_session(config_file=path)
    try:
        assert wait_for(lambda: len(session.info.routers_zid()) == 1)
    finally:
        session.close()


def test_sessions_behind_different_routers_do_not_meet(tmp_path: Path) -> None:
    with transport.EmbeddedRouter() as r1, transport.EmbeddedRouter() as r2:
        a = transport.open_session("client", connect=[r1.endpoint])
        try:
            b = transport.open_session("client", connect=[r2.endpoint])
            try:
                transport.declare_subscriber(b, "flockz/t4/**", lambda s: None)
                pub = transport.declare_publisher(a, keys.clock_key("t4"))
                assert not transport.wait_matching(pub, 1.0)
            finally:
                b.close()
        finally:
            a.close()

