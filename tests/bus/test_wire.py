"""Wire format and key expressions: round trips, exact floats, strict rejection, fuzzing."""

from __future__ import annotations

import contextlib
import json
import math
import struct
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flockz.bus import keys, wire

ALL_TYPES = sorted(wire.TYPES)

finite = st.floats(allow_nan=False, allow_infinity=False)
non_negative = st.floats(min_value=0.0, allow_nan=False, allow_infinity=False)
vec3 = st.lists(finite, min_size=3, max_size=3)
count = st.integers(min_value=0, max_value=2**63 - 1)
agent_id = st.integers(min_value=0, max_value=10_000)

MESSAGES: dict[str, st.SearchStrategy[dict[str, Any]]] = {
    "Telemetry": st.fixed_dictionaries(
        {
            "v": st.just(1),
            "id": agent_id,
            "tick": count,
            "t": non_negative,
            "pos": vec3,
            "vel": vec3,
            "phi_r": finite,
        }
    ),
    "State": st.fixed_dictionaries(
        {
            "v": st.just(1),
            "id": agent_id,
            "seq": count,
            "tick": count,
            "t": non_negative,
            "pos": vec3,
            "vel": vec3,
            "phi_r": finite,
        }
    ),
    "Command": st.fixed_dictionaries(
        {
            "v": st.just(1),
            "id": agent_id,
            "tick": count,
            "t": non_negative,
            "omega": finite,
            "v_cmd": finite,
            "vz_cmd": finite,
            "setpoint": vec3,
            "time_to_target": non_negative,
        }
    ),
    "Diag": st.integers(min_value=0, max_value=5).flatmap(
        lambda n: st.fixed_dictionaries(
            {
                "v": st.just(1),
                "id": agent_id,
                "tick": count,
                "t": non_negative,
                "neighbours": st.lists(agent_id, min_size=n, max_size=n),
                "influences": st.lists(finite, min_size=n, max_size=n),
                "links": st.dictionaries(
                    agent_id.map(str),
                    st.fixed_dictionaries({"delivered": count, "dropped": count, "late": count}),
                    max_size=4,
                ),
            }
        )
    ),
    "Intruder": st.fixed_dictionaries(
        {
            "v": st.just(1),
            "k": agent_id,
            "tick": count,
            "t": non_negative,
            "pos": vec3,
            "vel": vec3,
            "active": st.booleans(),
        }
    ),
    "Params": st.fixed_dictionaries(
        {
            "v": st.just(1),
            "tick": count,
            "t": non_negative,
            "values": st.dictionaries(
                st.from_regex(r"[A-Za-z_][A-Za-z0-9_]{0,10}", fullmatch=True), finite, max_size=5
            ),
        }
    ),
    "Clock": st.fixed_dictionaries(
        {
            "v": st.just(1),
            "tick": count,
            "t": non_negative,
            "mode": st.sampled_from(["lockstep", "realtime"]),
            "dt_c": st.floats(min_value=1e-9, allow_nan=False, allow_infinity=False),
        }
    ),
    "SimStatus": st.fixed_dictionaries(
        {
            "v": st.just(1),
            "tick": count,
            "t": non_negative,
            "alive": st.lists(agent_id, max_size=5),
            "lost": st.lists(agent_id, max_size=5),
            "P": finite,
            "D": finite,
            "dmin": finite,
            "rtf": finite,
            "state": st.sampled_from(["waiting", "running", "done", "failed"]),
        }
    ),
    "Metrics": st.fixed_dictionaries(
        {
            "v": st.just(1),
            "tick": count,
            "t": non_negative,
            "agents": count,
            "P": finite,
            "D": finite,
            "dmin": finite,
            "chi_P": non_negative,
            "window": non_negative,
            "delivered": count,
            "dropped": count,
            "late": count,
        }
    ),
    "Event": st.one_of(
        st.fixed_dictionaries(
            {
                "v": st.just(1),
                "kind": st.sampled_from(["alive", "lost"]),
                "role": st.just("agent"),
                "id": agent_id,
                "key": st.text(max_size=40),
                "wall_ns": count,
            }
        ),
        st.fixed_dictionaries(
            {
                "v": st.just(1),
                "kind": st.sampled_from(["alive", "lost"]),
                "role": st.sampled_from(["sim", "recorder"]),
                "id": st.none(),
                "key": st.text(max_size=40),
                "wall_ns": count,
            }
        ),
    ),
}


def any_message() -> st.SearchStrategy[tuple[str, dict[str, Any]]]:
    return st.sampled_from(ALL_TYPES).flatmap(lambda name: MESSAGES[name].map(lambda msg: (name, msg)))


def bits(value: Any) -> Any:
    """A float's exact bit pattern (so -0.0 != 0.0), recursively."""
    if isinstance(value, float):
        return struct.pack("<d", value)
    if isinstance(value, list):
        return [bits(v) for v in value]
    if isinstance(value, dict):
        return {k: bits(v) for k, v in value.items()}
    return value


def test_strategies_cover_every_type() -> None:
    assert set(MESSAGES) == set(wire.TYPES)


@pytest.mark.parametrize("name", ALL_TYPES)
def test_example_of_every_type_round_trips(name: str) -> None:
    msg = wire.example(name)
    data = wire.encode(name, msg)
    assert isinstance(data, bytes)
    assert wire.decode(name, data) == msg


@settings(max_examples=300)
@given(any_message())
def test_every_valid_message_round_trips_bit_for_bit(case: tuple[str, dict[str, Any]]) -> None:
    name, msg = case
    decoded = wire.decode(name, wire.encode(name, msg))
    assert bits(decoded) == bits(msg)


@given(vec3, vec3, finite, non_negative)
def test_any_finite_float_crosses_the_wire_exactly(
    pos: list[float], vel: list[float], phi_r: float, t: float
) -> None:
    msg = {"v": 1, "id": 0, "seq": 1, "tick": 0, "t": t, "pos": pos, "vel": vel, "phi_r": phi_r}
    decoded = wire.decode("State", wire.encode("State", msg))
    for key in ("pos", "vel"):
        assert [struct.pack("<d", x) for x in decoded[key]] == [struct.pack("<d", x) for x in msg[key]]
    assert struct.pack("<d", decoded["phi_r"]) == struct.pack("<d", phi_r)
    assert struct.pack("<d", decoded["t"]) == struct.pack("<d", t)


def test_encode_fills_in_the_version() -> None:
    msg = wire.example("Clock")
    del msg["v"]
    assert json.loads(wire.encode("Clock", msg))["v"] == wire.VERSION


def test_integers_in_float_fields_decode_as_floats() -> None:
    msg = wire.example("Telemetry")
    msg["pos"] = [1, 2, 3]
    decoded = wire.decode("Telemetry", json.dumps(msg).encode())
    assert decoded["pos"] == [1.0, 2.0, 3.0]
    assert all(type(x) is float for x in decoded["pos"])


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("field", ["t", "phi_r", "pos", "vel"])
def test_encode_rejects_non_finite_numbers(bad: float, field: str) -> None:
    msg = wire.example("State")
    msg[field] = [0.0, bad, 0.0] if field in ("pos", "vel") else bad
    with pytest.raises(wire.WireError) as err:
        wire.encode("State", msg)
    assert err.value.reason == "non_finite"


@pytest.mark.parametrize("token", ["NaN", "Infinity", "-Infinity", "1e400", "-1e999"])
def test_decode_rejects_non_finite_numbers(token: str) -> None:
    text = json.dumps(wire.example("Command")).replace('"omega": 0.2', f'"omega": {token}')
    assert token in text
    with pytest.raises(wire.WireError) as err:
        wire.decode("Command", text.encode())
    assert err.value.reason == "non_finite"


@pytest.mark.parametrize("name", ALL_TYPES)
def test_every_missing_field_is_rejected(name: str) -> None:
    for field in wire.TYPES[name].field_names:
        msg = wire.example(name)
        del msg[field]
        with pytest.raises(wire.WireError) as err:
            wire.decode(name, json.dumps(msg).encode())
        assert err.value.reason == "missing_field", field


@pytest.mark.parametrize("name", ALL_TYPES)
def test_extra_field_is_rejected(name: str) -> None:
    msg = wire.example(name)
    msg["surprise"] = 1
    with pytest.raises(wire.WireError) as err:
        wire.decode(name, json.dumps(msg).encode())
    assert err.value.reason == "extra_field"
    with pytest.raises(wire.WireError):
        wire.encode(name, msg)


@pytest.mark.parametrize(
    ("name", "field", "value", "reason"),
    [
        ("Telemetry", "id", True, "type"),
        ("Telemetry", "id", 1.0, "type"),
        ("Telemetry", "id", "1", "type"),
        ("Telemetry", "id", -1, "range"),
        ("Telemetry", "tick", 2**63, "range"),
        ("Telemetry", "t", -0.5, "range"),
        ("Telemetry", "t", "6.0", "type"),
        ("Telemetry", "phi_r", True, "type"),
        ("Telemetry", "phi_r", None, "type"),
        ("Telemetry", "phi_r", 2**60, "range"),
        ("Telemetry", "pos", [1.0, 2.0], "length"),
        ("Telemetry", "pos", [1.0, 2.0, 3.0, 4.0], "length"),
        ("Telemetry", "pos", {"x": 1.0}, "type"),
        ("Telemetry", "vel", [1.0, "2", 3.0], "type"),
        ("Telemetry", "v", 2, "version"),
        ("Telemetry", "v", "1", "version"),
        ("State", "seq", 3.5, "type"),
        ("Intruder", "active", 1, "type"),
        ("Clock", "mode", "fast", "range"),
        ("Clock", "dt_c", 0.0, "range"),
        ("SimStatus", "state", 3, "type"),
        ("SimStatus", "alive", [0, "1"], "type"),
        ("Params", "values", {"g ali": 1.0}, "type"),
        ("Params", "values", {"g_ali": "x"}, "type"),
        ("Diag", "influences", [0.1], "length"),
        ("Diag", "links", {"01": {"delivered": 1, "dropped": 0, "late": 0}}, "type"),
        ("Diag", "links", {"1": {"delivered": 1, "dropped": 0}}, "missing_field"),
        ("Diag", "links", {"1": {"delivered": 1, "dropped": 0, "late": 0, "x": 1}}, "extra_field"),
        ("Diag", "links", {"1": {"delivered": -1, "dropped": 0, "late": 0}}, "range"),
        ("Event", "id", None, "type"),
    ],
)
def test_wrong_types_and_values_are_rejected(name: str, field: str, value: Any, reason: str) -> None:
    msg = wire.example(name)
    msg[field] = value
    with pytest.raises(wire.WireError) as err:
        wire.decode(name, json.dumps(msg).encode())
    assert err.value.reason == reason


@pytest.mark.parametrize(
    ("name", "field", "value"),
    [
        ("Telemetry", "id", 10),
        ("Diag", "neighbours", [1, 10]),
        ("Diag", "links", {"10": {"delivered": 1, "dropped": 0, "late": 0}}),
        ("SimStatus", "lost", [12]),
    ],
)
def test_agent_ids_beyond_the_swarm_size_are_rejected(name: str, field: str, value: Any) -> None:
    msg = wire.example(name)
    msg[field] = value
    data = json.dumps(msg).encode()
    wire.decode(name, data)  # no swarm size given: any id goes
    with pytest.raises(wire.WireError) as err:
        wire.decode(name, data, n_agents=10)
    assert err.value.reason == "range"


def test_intruder_index_beyond_the_intruder_count_is_rejected() -> None:
    msg = wire.example("Intruder")
    msg["k"] = 2
    data = json.dumps(msg).encode()
    assert wire.decode("Intruder", data, n_intruders=3)["k"] == 2
    with pytest.raises(wire.WireError):
        wire.decode("Intruder", data, n_intruders=2)


@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"\xff\xfe\x00",
        b"null",
        b"[]",
        b"42",
        b'"x"',
        b'{"v":1',
        b"{}",
        b'{"v":1,"v":1}',
        b"[" * 100_000,
        b" " * (wire.MAX_PAYLOAD + 1),
        b'{"v":1,"tick":' + b"9" * 5000 + b"}",
    ],
)
def test_garbage_is_rejected_with_a_wire_error(data: bytes) -> None:
    with pytest.raises(wire.WireError):
        wire.decode("Clock", data)


def test_duplicate_keys_are_rejected() -> None:
    with pytest.raises(wire.WireError) as err:
        wire.decode("Clock", b'{"v":1,"tick":1,"tick":2,"t":0.5,"mode":"lockstep","dt_c":0.5}')
    assert err.value.reason == "json"


def test_unknown_message_type_is_a_wire_error() -> None:
    with pytest.raises(wire.WireError) as err:
        wire.decode("Nope", b"{}")
    assert err.value.reason == "unknown_type"


@settings(max_examples=500)
@given(st.binary(max_size=300))
def test_decode_of_random_bytes_raises_nothing_but_wire_error(data: bytes) -> None:
    for name in ALL_TYPES:
        with contextlib.suppress(wire.WireError):
            wire.decode(name, data)


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=10),
    lambda children: (
        st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=8), children, max_size=4)
    ),
    max_leaves=20,
)


@settings(max_examples=300)
@given(json_values)
def test_decode_of_random_json_raises_nothing_but_wire_error(value: Any) -> None:
    data = json.dumps(value).encode()  # NaN and inf become the JSON constants, refused too
    for name in ALL_TYPES:
        with contextlib.suppress(wire.WireError):
            wire.decode(name, data)


@settings(max_examples=300)
@given(st.sampled_from(ALL_TYPES), st.data())
def test_messages_with_a_randomly_replaced_field_raise_nothing_but_wire_error(
    name: str, data: st.DataObject
) -> None:
    msg = wire.example(name)
    field = data.draw(st.sampled_from(wire.TYPES[name].field_names))
    msg[field] = data.draw(json_values)
    try:
        decoded = wire.decode(name, json.dumps(msg).encode())
    except wire.WireError:
        return
    # Accepted: then it must re-encode, since decode only lets valid messages through.
    assert wire.decode(name, wire.encode(name, decoded)) == decoded


def jsonschema() -> Any:
    """The jsonschema package, or skip: it is an optional cross-check, not a dependency."""
    return pytest.importorskip("jsonschema")


@settings(max_examples=300)
@given(any_message())
def test_every_valid_message_validates_against_its_json_schema(case: tuple[str, dict[str, Any]]) -> None:
    validator_module = jsonschema()
    name, msg = case
    schema = wire.json_schema(name)
    validator_module.Draft202012Validator(schema).validate(json.loads(wire.encode(name, msg)))


def test_json_schemas_are_valid_draft_2020_12_and_named() -> None:
    validator_module = jsonschema()
    for name in ALL_TYPES:
        schema = wire.json_schema(name)
        validator_module.Draft202012Validator.check_schema(schema)
        assert schema["$id"] == schema["title"] == f"flockz.{name}"
        assert set(schema["required"]) == set(wire.TYPES[name].field_names)
        assert "v" in schema["properties"]
        assert json.loads(wire.schema_bytes(name)) == schema


# --- keyed decoding, sequence guard, rejection counts ---------------------------------------


def test_decode_on_key_takes_the_type_from_the_key_and_checks_the_id() -> None:
    state = wire.example("State")
    parsed, msg = wire.decode_on_key(keys.state_key("s", 1), wire.encode("State", state))
    assert parsed == ("s", "state", 1) and msg == state
    with pytest.raises(wire.WireError) as err:
        wire.decode_on_key(keys.state_key("s", 2), wire.encode("State", state))
    assert err.value.reason == "id_mismatch"
    with pytest.raises(wire.WireError) as err:
        wire.decode_on_key(keys.cmd_key("s", 1), wire.encode("State", state))
    assert err.value.reason == "missing_field"
    with pytest.raises(wire.WireError) as err:
        wire.decode_on_key(keys.alive_agent_key("s", 1), b"{}")
    assert err.value.reason == "not_data"
    with pytest.raises(wire.WireError) as err:
        wire.decode_on_key("other/s/agent/1/state", wire.encode("State", state))
    assert err.value.reason == "bad_key"


def test_decode_on_key_checks_the_intruder_index() -> None:
    data = wire.encode("Intruder", wire.example("Intruder"))
    wire.decode_on_key(keys.intruder_key("s", 0), data)
    with pytest.raises(wire.WireError):
        wire.decode_on_key(keys.intruder_key("s", 1), data)


def test_sequence_guard_rejects_replayed_and_old_sequence_numbers() -> None:
    guard = wire.Deduper()
    assert guard.accept(1, 5)
    assert not guard.accept(1, 5)  # replayed
    assert not guard.accept(1, 4)  # older
    assert guard.accept(2, 1)  # other sender, own sequence
    assert guard.accept(1, 9)  # gaps are fine: the link model drops messages
    with pytest.raises(wire.WireError) as err:
        guard.check(1, 9)
    assert err.value.reason == "replayed_seq"
    assert guard.last(1) == 9
    guard.forget(1)
    assert guard.accept(1, 0)


def test_rejections_count_per_kind_and_reason() -> None:
    rejections = wire.Rejections()
    assert rejections.decode("state", "State", b"garbage") is None
    assert rejections.decode("state", "State", b'{"v":1}') is None
    assert rejections.decode("clock", "Clock", wire.encode("Clock", wire.example("Clock")))
    rejections.add("state", "replayed_seq")
    assert rejections.as_dict() == {"state": {"json": 1, "missing_field": 1, "replayed_seq": 1}}
    assert rejections.total() == 3
    assert rejections.count(kind="state", reason="json") == 1
    assert rejections.count(reason="replayed_seq") == 1


def test_rejections_decode_on_key_counts_what_the_key_refuses() -> None:
    rejections = wire.Rejections()
    state = wire.encode("State", {**wire.example("State"), "id": 1})
    assert rejections.decode_on_key("state", "flockz/demo/agent/1/state", state, n_agents=4) == wire.decode(
        "State", state)
    assert rejections.decode_on_key("state", "flockz/demo/agent/2/state", state) is None
    assert rejections.decode_on_key("state", "flockz/demo/agent/1/state", state, n_agents=1) is None
    assert rejections.decode_on_key("state", "not/a/flockz/key", state) is None
    assert rejections.as_dict() == {"state": {"bad_key": 1, "id_mismatch": 1, "range": 1}}


def test_rejections_parse_key_counts_what_is_not_a_flockz_key() -> None:
    rejections = wire.Rejections()
    key = "flockz/demo/alive/agent/3"
    assert rejections.parse_key("alive", key) == keys.parse_key(key)
    for bad in ("flockz/demo/alive/agent/007", "flockz/demo/alive/agent/*", "other/demo/alive/sim"):
        assert rejections.parse_key("alive", bad) is None
    assert rejections.as_dict() == {"alive": {"bad_key": 3}}


# --- key expressions ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kind", "ident", "expected"),
    [
        ("telemetry", 3, "flockz/demo/vehicle/3/telemetry"),
        ("cmd", 3, "flockz/demo/agent/3/cmd"),
        ("state", 0, "flockz/demo/agent/0/state"),
        ("diag", 12, "flockz/demo/agent/12/diag"),
        ("intruder", 1, "flockz/demo/intruder/1/state"),
        ("params", None, "flockz/demo/params"),
        ("clock", None, "flockz/demo/clock"),
        ("sim_status", None, "flockz/demo/sim/status"),
        ("events", None, "flockz/demo/events"),
        ("alive_agent", 7, "flockz/demo/alive/agent/7"),
        ("alive_sim", None, "flockz/demo/alive/sim"),
        ("alive_recorder", None, "flockz/demo/alive/recorder"),
    ],
)
def test_every_key_is_built_and_parsed_back(kind: str, ident: int | None, expected: str) -> None:
    key = keys.key_for("demo", kind, ident)
    assert key == expected
    assert keys.parse_key(key) == ("demo", kind, ident)


@pytest.mark.parametrize(
    "key",
    [
        "",
        "flockz",
        "flockz/demo",
        "flockz/demo/",
        "flockz/demo/clock/",
        "/flockz/demo/clock",
        "other/demo/clock",
        "flockz/de mo/clock",
        "flockz/*/clock",
        "flockz/demo/**",
        "flockz/demo/agent/*/state",
        "flockz/demo/agent/03/state",
        "flockz/demo/agent/-1/state",
        "flockz/demo/agent/1/telemetry",
        "flockz/demo/vehicle/1/state",
        "flockz/demo/agent/1",
        "flockz/demo/alive/agent",
        "flockz/demo/alive/agent/x",
        "flockz/demo/alive/agent/1/x",
        "flockz/demo/sim",
        "flockz/demo/intruder/1/cmd",
        "flockz/demo/agent/1e3/state",
        "flockz/demo/agent/" + "9" * 19 + "/state",
    ],
)
def test_parse_key_rejects_anything_else(key: str) -> None:
    with pytest.raises(keys.KeyExprError):
        keys.parse_key(key)


@given(st.text(max_size=60))
def test_parse_key_of_random_text_parses_back_to_the_same_key_or_rejects(text: str) -> None:
    try:
        swarm, kind, ident = keys.parse_key(text)
    except keys.KeyExprError:
        return
    assert keys.key_for(swarm, kind, ident) == text


@pytest.mark.parametrize("swarm", ["", "a/b", "a*", "$x", "a b", "x" * 65])
def test_invalid_swarm_names_are_refused(swarm: str) -> None:
    with pytest.raises(keys.KeyExprError):
        keys.clock_key(swarm)


def test_builders_refuse_bad_ids() -> None:
    for bad in (-1, True, 1.0, "1"):
        with pytest.raises(keys.KeyExprError):
            keys.state_key("demo", bad)  # type: ignore[arg-type]
    with pytest.raises(keys.KeyExprError):
        keys.key_for("demo", "clock", 1)
    with pytest.raises(keys.KeyExprError):
        keys.key_for("demo", "state")


def test_every_data_kind_has_a_message_type() -> None:
    data_kinds = {"telemetry", "cmd", "state", "diag", "intruder", "params", "clock", "sim_status", "events",
                  "metrics"}
    assert set(keys.MESSAGE_TYPE) == data_kinds
    assert set(keys.MESSAGE_TYPE.values()) == set(wire.TYPES)
    # The scene is the one data kind that is not a wire type: Foxglove's protobuf SceneUpdate.
    assert keys.parse_key(keys.scene_key("demo")).kind == keys.SCENE not in keys.MESSAGE_TYPE


def test_view_channels_are_recorded_under_fixed_names_and_map_back_to_their_keys() -> None:
    for kind, topic in keys.VIEW_TOPICS.items():
        key = keys.key_for("up-1", kind)
        assert keys.log_topic(key) == topic and keys.view_kind(topic) == kind
        assert keys.key_of_topic(topic, "up-1") == key
    assert keys.log_topic(keys.clock_key("up-1")) == keys.clock_key("up-1")
    assert keys.view_kind(keys.clock_key("up-1")) is None
