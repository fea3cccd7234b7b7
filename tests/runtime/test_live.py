"""``flockz live`` during a real ``flockz up``, seen by a real WebSocket client speaking Foxglove's
published protocol (the v1 messages: serverInfo, advertise, subscribe, binary message data; the
installed SDK negotiates it as ``foxglove.sdk.v1``, the later name of
``foxglove.websocket.v1``); a client that stops reading changes nothing in a lockstep run; a port
in use is said."""

from __future__ import annotations

import base64
import contextlib
import json
import socket
import struct
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from websockets.sync.client import ClientConnection, connect

from flockz.bus import transport
from flockz.runtime.launcher import Swarm
from harness import (
    RUN_TIMEOUT,
    assert_bit_identical,
    batch_of,
    cli,
    needs_processes,
    scenario,
    spec,
    wait_for,
)

pytestmark = [needs_processes, pytest.mark.slow]

#: What the client offers: the SDK's name of the protocol first, then its original name.
PROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


@contextlib.contextmanager
def _connect(port: int) -> Iterator[tuple[ClientConnection, dict[str, Any], dict[str, dict[str, Any]]]]:
    """A Foxglove client connected to ``port``, once it has the server's info and both channels;
    closed on leaving."""
    with connect(f"ws://127.0.0.1:{port}", subprotocols=PROTOCOLS, open_timeout=30,  # type: ignore[arg-type]
                 max_size=None) as ws:
        assert ws.subprotocol in PROTOCOLS
        info = json.loads(ws.recv(timeout=30))
        assert info["op"] == "serverInfo"
        channels: dict[str, dict[str, Any]] = {}
        while len(channels) < 2:
            msg = json.loads(ws.recv(timeout=30))
            if msg["op"] == "advertise":
                channels.update({c["topic"]: c for c in msg["channels"]})
        yield ws, info, channels


def _scene_class(channel: dict[str, Any]) -> Any:
    assert (channel["encoding"], channel["schemaName"], channel["schemaEncoding"]) == (
        "protobuf", "foxglove.SceneUpdate", "protobuf")
    pool = descriptor_pool.DescriptorPool()
    for proto in descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"])).file:
        pool.Add(proto)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName("foxglove.SceneUpdate"))


def _scenes(ws: ClientConnection, sub_id: int, cls: Any, count: int) -> list[Any]:
    out = []
    deadline = time.monotonic() + 60
    while len(out) < count and time.monotonic() < deadline:
        data = ws.recv(timeout=60)
        if isinstance(data, str):
            continue
        op, sub, _stamp = struct.unpack_from("<BIQ", data)
        if op == 1 and sub == sub_id:
            out.append(cls.FromString(data[13:]))
    return out


def _live_port(swarm: Swarm) -> int:
    log = swarm.children["live"].log_path
    assert wait_for(lambda: "serving" in log.read_text(errors="replace"), 60.0)
    return int(log.read_text().split("ws://127.0.0.1:")[1].split()[0])


def test_a_foxglove_client_sees_the_flying_swarm_leaves_and_comes_back(tmp_path: Path) -> None:
    sc = scenario(duration=40.0, agents=6)
    seen: list[tuple[float, dict[int, tuple[float, float, float]]]] = []
    with Swarm(spec(tmp_path, sc, seed=2, clock="realtime", rate=2.0, live="127.0.0.1:0")) as swarm:
        swarm.start()
        port = _live_port(swarm)
        for attempt in range(2):  # connect, watch, disconnect; then again
            with _connect(port) as (ws, _info, channels):
                assert set(channels) == {"/flockz/scene", "/flockz/metrics"}
                assert channels["/flockz/metrics"]["encoding"] == "json"
                cls = _scene_class(channels["/flockz/scene"])
                scene_id = channels["/flockz/scene"]["id"]
                subscription = {"id": 7 + attempt, "channelId": scene_id}
                ws.send(json.dumps({"op": "subscribe", "subscriptions": [subscription]}))
                for msg in _scenes(ws, 7 + attempt, cls, 4):
                    drones = {int(e.id.split("/")[1]): e for e in msg.entities if e.id.startswith("drone/")}
                    assert sorted(drones) == list(range(6))
                    stamp = drones[0].timestamp
                    seen.append((stamp.seconds + stamp.nanos * 1e-9,
                                 {i: (e.arrows[0].pose.position.x, e.arrows[0].pose.position.y,
                                      e.arrows[0].pose.position.z) for i, e in drones.items()}))
        outcome = swarm.wait()
    assert outcome.code == 0, outcome.reason
    assert len(seen) == 8
    # The drones are where the sim had them (paper-sim: the telemetry is the truth).
    result = outcome.result
    assert result is not None
    for t, positions in seen:
        row = int(np.argmin(np.abs(result.t - t)))
        assert result.t[row] == pytest.approx(t, abs=1e-6)
        for i, p in positions.items():
            assert p == tuple(result.pos[row, i])
    assert "live" in outcome.exit_codes


def test_a_viewer_that_stops_reading_changes_no_bit_of_a_lockstep_run(tmp_path: Path) -> None:
    sc = scenario(duration=120.0, agents=6)
    with Swarm(spec(tmp_path, sc, seed=5, live="127.0.0.1:0", timeout=RUN_TIMEOUT)) as swarm:
        swarm.start()
        with _connect(_live_port(swarm)) as (ws, _info, channels):
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [
                {"id": 1, "channelId": channels["/flockz/scene"]["id"]},
                {"id": 2, "channelId": channels["/flockz/metrics"]["id"]}]}))
            outcome = swarm.wait()  # the client never reads again
    assert outcome.code == 0, outcome.reason
    assert outcome.result is not None
    assert_bit_identical(batch_of(outcome, 5), outcome.result)
    live_stats = json.loads((tmp_path / "swarm" / "stats" / "live.json").read_text())
    assert live_stats["served"] + live_stats["dropped"] > 0


def test_a_port_in_use_is_said_clearly(tmp_path: Path) -> None:
    host = "127.0.0.1"
    with socket.socket() as taken:
        taken.bind((host, transport.free_port(host)))
        taken.listen()
        port = taken.getsockname()[1]
        proc = cli(["live", "--listen", f"{host}:{port}", "--swarm", "nobody"], cwd=tmp_path)
        up = cli(["up", "demo", "--agents", "2", "--duration", "5", "--out", str(tmp_path / "up"),
                  "--live", f"{host}:{port}", "--no-status", "--no-figures"], cwd=tmp_path)
    assert proc.returncode == 2
    assert f"--listen {host}:{port}" in proc.stderr and "Address already in use" in proc.stderr
    assert "Traceback" not in proc.stderr
    assert up.returncode != 0 and "the live viewer did not start" in up.stderr
    assert "Address already in use" in up.stderr and "Traceback" not in up.stderr
    bad = cli(["live", "--listen", "localhost", "--swarm", "nobody"], cwd=tmp_path)
    assert bad.returncode == 2 and "is not HOST:PORT" in bad.stderr


def test_replay_serves_a_recording_s_view_to_a_foxglove_client(tmp_path: Path) -> None:
    import subprocess
    import sys

    import flockz
    from flockz.logs.runlog import batch_to_mcap
    from flockz.runtime.launcher import child_env

    sc = scenario(duration=20.0, agents=4)
    batch = flockz.simulate(sc, 1, messages=True)
    log = batch_to_mcap(batch, tmp_path / "run.mcap")
    port = transport.free_port("127.0.0.1")
    argv = [sys.executable, "-m", "flockz", "replay", str(log), "--rate", "2", "--wait-matching", "0",
            "--live", f"127.0.0.1:{port}"]
    proc = subprocess.Popen(argv, env=child_env(), stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        def serving() -> bool:
            assert proc.poll() is None, "the replay ended before it served"
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1.0).close()
            except OSError:
                return False
            return True

        assert wait_for(serving, 60.0), "the replay never served"
        with _connect(port) as (ws, _info, channels):
            cls = _scene_class(channels["/flockz/scene"])
            subscription = {"id": 3, "channelId": channels["/flockz/scene"]["id"]}
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [subscription]}))
            got = _scenes(ws, 3, cls, 5)
        _out, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert len(got) == 5 and "view frames served to Foxglove" in err
    for msg in got:
        drones = {int(e.id.split("/")[1]): e.arrows[0].pose.position
                  for e in msg.entities if e.id.startswith("drone/")}
        t = msg.entities[0].timestamp.seconds + msg.entities[0].timestamp.nanos * 1e-9
        row = int(np.argmin(np.abs(batch.t - t)))
        assert {i: (p.x, p.y, p.z) for i, p in drones.items()} == {
            i: tuple(batch.series["telemetry"][row, i, :3]) for i in range(4)}
