"""MCAP logs: what flockz writes, any MCAP reader decodes; cut-short files stay readable."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from flockz.bus import keys, wire
from flockz.logs import mcap as mcaplog

SWARM = "logtest"
SCENARIO = b'name = "paper-sim"\nseed = 7\n[swarm]\nn = 3\n'


def plain_mcap_read(path: Path) -> dict[str, Any]:
    """Decode a log with the `mcap` package and `json` only: what a third party would do."""
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        messages = []
        schemas = {}
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            assert channel.message_encoding == "json"
            assert schema is not None and schema.encoding == "jsonschema"
            schemas[channel.topic] = (schema.name, json.loads(schema.data))
            messages.append((channel.topic, message.log_time, message.publish_time, json.loads(message.data)))
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        attachments = {a.name: (a.media_type, bytes(a.data)) for a in reader.iter_attachments()}
        summary = reader.get_summary()
    return {
        "messages": messages,
        "schemas": schemas,
        "metadata": metadata,
        "attachments": attachments,
        "summary": summary,
    }


def sample_run() -> list[tuple[str, str, dict[str, Any]]]:
    """(topic, type, message) of a small run covering every type."""
    out: list[tuple[str, str, dict[str, Any]]] = []
    for tick in range(4):
        t = tick * 0.5
        out.append((keys.clock_key(SWARM), "Clock", {**wire.example("Clock"), "tick": tick, "t": t}))
        for ident in range(3):
            tel = {
                **wire.example("Telemetry"),
                "id": ident,
                "tick": tick,
                "t": t,
                "pos": [ident + 0.1 * tick, 1 / 3, 10.0 + 1e-12 * tick],
            }
            out.append((keys.telemetry_key(SWARM, ident), "Telemetry", tel))
            out.append(
                (
                    keys.state_key(SWARM, ident),
                    "State",
                    {**wire.example("State"), "id": ident, "seq": tick, "tick": tick, "t": t},
                )
            )
            out.append(
                (
                    keys.cmd_key(SWARM, ident),
                    "Command",
                    {**wire.example("Command"), "id": ident, "tick": tick, "t": t},
                )
            )
        out.append(
            (
                keys.diag_key(SWARM, 1),
                "Diag",
                {**wire.example("Diag"), "id": 1, "tick": tick, "t": t, "neighbours": [0, 2]},
            )
        )
        out.append(
            (keys.intruder_key(SWARM, 0), "Intruder", {**wire.example("Intruder"), "tick": tick, "t": t})
        )
        out.append(
            (
                keys.sim_status_key(SWARM),
                "SimStatus",
                {**wire.example("SimStatus"), "tick": tick, "t": t, "alive": [0, 1, 2]},
            )
        )
    out.append((keys.params_key(SWARM), "Params", wire.example("Params")))
    out.append((keys.events_key(SWARM), "Event", wire.example("Event")))
    return out


def write_sample(path: Path, **logger_args: Any) -> list[tuple[str, int, int, dict[str, Any]]]:
    expected = []
    meta = mcaplog.run_metadata(SWARM, "paper-sim", 7)
    with mcaplog.McapLogger(path, meta, {"scenario.toml": SCENARIO}, **logger_args) as log:
        for i, (topic, msg_type, msg) in enumerate(sample_run()):
            log_time = 1_000_000_000 + i * 1_000_003
            publish_time = log_time - 250_000
            log.log(topic, msg, log_time, publish_time, msg_type)
            expected.append((topic, log_time, publish_time, msg))
    return expected


def test_plain_mcap_reader_decodes_every_message_and_the_run_records(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    expected = write_sample(path)
    got = plain_mcap_read(path)
    assert got["messages"] == expected
    run = got["metadata"]["flockz.run"]
    assert run["swarm"] == SWARM and run["scenario"] == "paper-sim" and run["seed"] == "7"
    assert {"flockz", "zenoh", "mcap", "python", "wire"} <= set(json.loads(run["versions"]))
    assert got["attachments"] == {"scenario.toml": ("application/toml", SCENARIO)}
    assert got["summary"] is not None
    assert got["summary"].statistics.message_count == len(expected)


def test_every_channel_carries_the_json_schema_of_its_type(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    write_sample(path)
    for topic, (name, schema) in plain_mcap_read(path)["schemas"].items():
        msg_type = mcaplog.type_for_topic(topic)
        assert name == f"flockz.{msg_type}"
        assert schema == wire.json_schema(msg_type)


def test_messages_validate_against_the_schema_stored_in_the_file(tmp_path: Path) -> None:
    jsonschema = pytest.importorskip("jsonschema")
    path = tmp_path / "run.mcap"
    write_sample(path)
    with open(path, "rb") as stream:
        for schema, _, message in make_reader(stream).iter_messages():
            assert schema is not None
            jsonschema.Draft202012Validator(json.loads(schema.data)).validate(json.loads(message.data))


def test_floats_are_logged_exactly(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    write_sample(path)
    tel = [m for t, _, _, m in mcaplog.read_log(path) if t == keys.telemetry_key(SWARM, 2)]
    assert tel[3]["pos"] == [2 + 0.1 * 3, 1 / 3, 10.0 + 1e-12 * 3]


def test_read_log_and_summary_of_a_complete_log(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    expected = write_sample(path)
    assert list(mcaplog.read_log(path)) == expected
    summary = mcaplog.summarize_log(path)
    assert not summary.truncated and summary.error is None
    assert summary.message_count == len(expected)
    counts: dict[str, int] = {}
    for topic, _, _, _ in expected:
        counts[topic] = counts.get(topic, 0) + 1
    assert summary.topics == counts
    assert summary.attachments == {"scenario.toml": len(SCENARIO)}
    assert summary.metadata["flockz.run"]["swarm"] == SWARM
    assert summary.start_ns == expected[0][1] and summary.end_ns == expected[-1][1]
    assert summary.schemas[keys.clock_key(SWARM)] == "flockz.Clock"
    assert mcaplog.read_attachment(path, "scenario.toml") == SCENARIO


def test_a_log_cut_in_the_middle_is_reported_truncated_with_what_was_readable(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    # Small chunks, so that the first half of the file holds whole chunks.
    expected = write_sample(path, chunk_size=512)
    with open(path, "rb") as stream:
        summary = make_reader(stream).get_summary()
    assert summary is not None and len(summary.chunk_indexes) >= 4
    middle = summary.chunk_indexes[len(summary.chunk_indexes) // 2]
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    # Through the middle of the middle chunk: that chunk and everything after it are lost.
    cut.write_bytes(data[: middle.chunk_start_offset + middle.chunk_length // 2])

    summary = mcaplog.summarize_log(cut)
    assert summary.truncated
    assert 0 < summary.message_count < len(expected)
    assert summary.metadata["flockz.run"]["scenario"] == "paper-sim"
    readable = list(mcaplog.read_log(cut, strict=False))
    assert readable == expected[: len(readable)]  # a prefix, exactly as written
    assert len(readable) == summary.message_count

    got = []
    with pytest.raises(mcaplog.TruncatedLogError):
        for item in mcaplog.read_log(cut):
            got.append(item)
    assert got == readable


def test_a_cut_anywhere_never_raises_and_never_invents_messages(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    expected = write_sample(path, chunk_size=2048)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    previous = 0
    for end in list(range(0, len(data), max(1, len(data) // 97))) + [len(data) - 1]:
        cut.write_bytes(data[:end])
        summary = mcaplog.summarize_log(cut)
        assert summary.truncated
        assert previous <= summary.message_count <= len(expected)
        previous = summary.message_count
        assert list(mcaplog.read_log(cut, strict=False)) == expected[: summary.message_count]


class FakeClock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_a_crashed_writer_loses_only_what_arrived_since_the_last_timed_flush(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    clock = FakeClock()
    log = mcaplog.McapLogger(
        path, mcaplog.run_metadata(SWARM), {}, clock=clock, chunk_size=1 << 20, flush_interval=0.5
    )
    run = sample_run()
    try:
        for i, (topic, msg_type, msg) in enumerate(run[:10]):
            log.log(topic, msg, 1000 + i, 1000 + i, msg_type)
        assert not log.maybe_flush()  # less than flush_interval has passed
        clock.now = 0.6
        assert log.maybe_flush()
        for i, (topic, msg_type, msg) in enumerate(run[10:15]):
            log.log(topic, msg, 2000 + i, 2000 + i, msg_type)
        # A crash now: copy the file as it is on disk, without closing the writer.
        crashed = tmp_path / "crashed.mcap"
        shutil.copyfile(path, crashed)
        summary = mcaplog.summarize_log(crashed)
        assert summary.truncated and summary.message_count == 10

        clock.now = 1.2  # the next message past the interval flushes by itself
        topic, msg_type, msg = run[15]
        log.log(topic, msg, 3000, 3000, msg_type)
        shutil.copyfile(path, crashed)
        assert mcaplog.summarize_log(crashed).message_count == 16
    finally:
        log.close()
    assert mcaplog.summarize_log(path).message_count == 16


def test_logging_an_invalid_message_raises_and_writes_nothing(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with mcaplog.McapLogger(path, None, {}) as log:
        bad = {**wire.example("Clock"), "dt_c": float("nan")}
        with pytest.raises(wire.WireError):
            log.log(keys.clock_key(SWARM), bad, 1, 1)
        with pytest.raises(ValueError):
            log.log(keys.alive_sim_key(SWARM), {}, 1, 1)
    assert mcaplog.summarize_log(path).message_count == 0


def test_non_string_metadata_is_stored_as_json(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with mcaplog.McapLogger(path, {"swarm": SWARM, "n": 3, "ids": [0, 1]}, {}) as log:
        log.add_metadata("flockz.extra", {"counts": {"a": 1}})
    meta = plain_mcap_read(path)["metadata"]
    assert meta["flockz.run"] == {"swarm": SWARM, "n": "3", "ids": "[0, 1]"}
    assert json.loads(meta["flockz.extra"]["counts"]) == {"a": 1}
