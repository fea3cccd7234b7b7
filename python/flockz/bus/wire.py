"""Wire format of the distributed runtime: message schemas, JSON encoding, strict validation.

Every message that crosses Zenoh is a JSON object of one of the types below, versioned by its
``v`` field. JSON round-trips every finite float exactly, which the determinism contract needs;
NaN and infinities are refused both ways. Validation is strict (exact field set, types, lengths,
finiteness, ranges, ids below the swarm size) and raises :class:`WireError` with a short reason
that :class:`Rejections` counts: processes count and drop, they never crash on a bad message. The
JSON Schemas are generated from the same field tables and registered in every MCAP file
(docs/architecture.md, "Wire format").
"""

from __future__ import annotations

import json
import math
import numbers
import re
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Final

from flockz.bus import keys

#: Current version of every message type (the ``v`` field).
VERSION: Final = 1
#: Largest payload accepted; far above any real message, it bounds the work a bad sender causes.
MAX_PAYLOAD: Final = 1 << 20
_MAX_INT: Final = 2**63 - 1  # fits the Rust side's i64/u64 counters
_MAX_EXACT_INT_AS_FLOAT: Final = 2**53
_DRAFT: Final = "https://json-schema.org/draft/2020-12/schema"
_ID_PATTERN: Final = "^(0|[1-9][0-9]*)$"
_NAME_PATTERN: Final = "^[A-Za-z_][A-Za-z0-9_]*$"
_NAME_RE: Final = re.compile(_NAME_PATTERN)


class WireError(ValueError):
    """A message that is not valid for its type; ``reason`` is a short code for counting."""

    def __init__(self, reason: str, detail: str = "") -> None:
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason
        self.detail = detail


# Limits a check may need: (number of agents, number of intruders), None = unchecked.
_Limits = tuple[int | None, int | None]
_Check = Callable[[Any, str, _Limits], Any]


@dataclass(frozen=True)
class _Field:
    name: str
    check: _Check
    schema: dict[str, Any]
    #: An optional field may be left out; added to a type later, it keeps older messages valid
    #: without a version bump (the type's ``v`` stays the same).
    optional: bool = False


# --- scalar checks -------------------------------------------------------------------------


def _as_int(value: Any, name: str) -> int:
    if type(value) is int:
        result = value
    elif isinstance(value, numbers.Integral) and not isinstance(value, bool):
        result = int(value)  # numpy integers from the Rust bindings
    else:
        raise WireError("type", f"{name}: expected an integer, got {type(value).__name__}")
    if result < 0 or result > _MAX_INT:
        raise WireError("range", f"{name}: {result} outside [0, 2^63)")
    return result


def _as_float(value: Any, name: str) -> float:
    kind = type(value)
    if kind is float:
        result = value
    elif kind is int:
        # An integer is a valid JSON number, but only if it converts to a double exactly.
        if abs(value) > _MAX_EXACT_INT_AS_FLOAT:
            raise WireError("range", f"{name}: integer {value} is not exact as a double")
        result = float(value)
    elif isinstance(value, numbers.Real) and not isinstance(value, bool):
        try:
            result = float(value)
        except (OverflowError, ValueError) as exc:
            raise WireError("range", f"{name}: {exc}") from None
    else:
        raise WireError("type", f"{name}: expected a number, got {kind.__name__}")
    if not math.isfinite(result):
        raise WireError("non_finite", f"{name}: {result}")
    return result


def _list(value: Any, name: str) -> list[Any] | tuple[Any, ...]:
    if type(value) is list or type(value) is tuple:
        return value
    if hasattr(value, "tolist") and hasattr(value, "ndim"):
        return value.tolist()  # a numpy array
    raise WireError("type", f"{name}: expected an array, got {type(value).__name__}")


def _object(value: Any, name: str) -> Mapping[Any, Any]:
    if not isinstance(value, Mapping):
        raise WireError("type", f"{name}: expected an object, got {type(value).__name__}")
    return value


def _agent_id(value: Any, name: str, limits: _Limits) -> int:
    ident = _as_int(value, name)
    n_agents = limits[0]
    if n_agents is not None and ident >= n_agents:
        raise WireError("range", f"{name}: agent id {ident} not below swarm size {n_agents}")
    return ident


def _intruder_id(value: Any, name: str, limits: _Limits) -> int:
    ident = _as_int(value, name)
    n_intruders = limits[1]
    if n_intruders is not None and ident >= n_intruders:
        raise WireError("range", f"{name}: intruder {ident} not below {n_intruders}")
    return ident


# --- field constructors (check + schema from one definition) ------------------------------


def _version() -> _Field:
    def check(value: Any, name: str, _: _Limits) -> int:
        if type(value) is not int or value != VERSION:
            raise WireError("version", f"{name}: unsupported version {value!r}")
        return VERSION

    return _Field("v", check, {"const": VERSION, "description": "message version"})


def _count(name: str, description: str) -> _Field:
    return _Field(
        name,
        lambda v, n, _: _as_int(v, n),
        {"type": "integer", "minimum": 0, "maximum": _MAX_INT, "description": description},
    )


def _agent(name: str, description: str) -> _Field:
    return _Field(name, _agent_id, {"type": "integer", "minimum": 0, "description": description})


def _intruder(name: str, description: str) -> _Field:
    return _Field(name, _intruder_id, {"type": "integer", "minimum": 0, "description": description})


def _number(
    name: str, description: str, minimum: float | None = None, exclusive_minimum: float | None = None
) -> _Field:
    def check(value: Any, n: str, _: _Limits) -> float:
        result = _as_float(value, n)
        if minimum is not None and result < minimum:
            raise WireError("range", f"{n}: {result} below {minimum}")
        if exclusive_minimum is not None and result <= exclusive_minimum:
            raise WireError("range", f"{n}: {result} not above {exclusive_minimum}")
        return result

    schema: dict[str, Any] = {"type": "number", "description": description}
    if minimum is not None:
        schema["minimum"] = minimum
    if exclusive_minimum is not None:
        schema["exclusiveMinimum"] = exclusive_minimum
    return _Field(name, check, schema)


def _vec3(name: str, description: str) -> _Field:
    def check(value: Any, n: str, _: _Limits) -> list[float]:
        items = _list(value, n)
        if len(items) != 3:
            raise WireError("length", f"{n}: expected 3 components, got {len(items)}")
        return [_as_float(items[0], n), _as_float(items[1], n), _as_float(items[2], n)]

    return _Field(
        name,
        check,
        {
            "type": "array",
            "items": {"type": "number"},
            "minItems": 3,
            "maxItems": 3,
            "description": description,
        },
    )


def _boolean(name: str, description: str) -> _Field:
    def check(value: Any, n: str, _: _Limits) -> bool:
        if type(value) is not bool:
            raise WireError("type", f"{n}: expected a boolean, got {type(value).__name__}")
        return value

    return _Field(name, check, {"type": "boolean", "description": description})


def _enum(name: str, values: tuple[str, ...], description: str) -> _Field:
    def check(value: Any, n: str, _: _Limits) -> str:
        if type(value) is not str:
            raise WireError("type", f"{n}: expected a string, got {type(value).__name__}")
        if value not in values:
            raise WireError("range", f"{n}: {value!r} not one of {values}")
        return value

    return _Field(name, check, {"enum": list(values), "description": description})


def _agent_list(name: str, description: str) -> _Field:
    def check(value: Any, n: str, limits: _Limits) -> list[int]:
        return [_agent_id(item, n, limits) for item in _list(value, n)]

    return _Field(
        name,
        check,
        {"type": "array", "items": {"type": "integer", "minimum": 0}, "description": description},
    )


def _number_list(name: str, description: str) -> _Field:
    def check(value: Any, n: str, _: _Limits) -> list[float]:
        return [_as_float(item, n) for item in _list(value, n)]

    return _Field(name, check, {"type": "array", "items": {"type": "number"}, "description": description})


_LINK_FIELDS: Final = ("delivered", "dropped", "late")


def _links(name: str, description: str) -> _Field:
    def check(value: Any, n: str, limits: _Limits) -> dict[str, dict[str, int]]:
        result: dict[str, dict[str, int]] = {}
        for peer, raw_counters in _object(value, n).items():
            if type(peer) is not str or not keys.is_canonical_id(peer):
                raise WireError("type", f"{n}: peer id {peer!r} is not a canonical decimal id")
            _agent_id(int(peer), f"{n}[{peer}]", limits)
            counters = _object(raw_counters, f"{n}[{peer}]")
            if len(counters) != 3 or any(f not in counters for f in _LINK_FIELDS):
                raise WireError(
                    "missing_field" if len(counters) < 3 else "extra_field",
                    f"{n}[{peer}]: expected exactly {_LINK_FIELDS}",
                )
            result[peer] = {f: _as_int(counters[f], f"{n}[{peer}].{f}") for f in _LINK_FIELDS}
        return result

    counter = {"type": "integer", "minimum": 0}
    return _Field(
        name,
        check,
        {
            "type": "object",
            "propertyNames": {"pattern": _ID_PATTERN},
            "additionalProperties": {
                "type": "object",
                "properties": {f: counter for f in _LINK_FIELDS},
                "required": list(_LINK_FIELDS),
                "additionalProperties": False,
            },
            "description": description,
        },
    )


def _param_values(name: str, description: str) -> _Field:
    def check(value: Any, n: str, _: _Limits) -> dict[str, float]:
        result: dict[str, float] = {}
        for key, item in _object(value, n).items():
            if type(key) is not str or not _NAME_RE.fullmatch(key):
                raise WireError("type", f"{n}: parameter name {key!r} is not an identifier")
            result[key] = _as_float(item, f"{n}.{key}")
        return result

    return _Field(
        name,
        check,
        {
            "type": "object",
            "propertyNames": {"pattern": _NAME_PATTERN},
            "additionalProperties": {"type": "number"},
            "description": description,
        },
    )


def _nullable_agent(name: str, description: str) -> _Field:
    def check(value: Any, n: str, limits: _Limits) -> int | None:
        return None if value is None else _agent_id(value, n, limits)

    return _Field(
        name,
        check,
        {"type": ["integer", "null"], "minimum": 0, "description": description},
    )


def _text(name: str, description: str, max_length: int = 256) -> _Field:
    def check(value: Any, n: str, _: _Limits) -> str:
        if type(value) is not str:
            raise WireError("type", f"{n}: expected a string, got {type(value).__name__}")
        if len(value) > max_length:
            raise WireError("length", f"{n}: longer than {max_length}")
        return value

    return _Field(name, check, {"type": "string", "maxLength": max_length, "description": description})


# --- message types -------------------------------------------------------------------------


@dataclass(frozen=True)
class MessageType:
    """One versioned message type: its fields in wire order and its cross-field rule."""

    name: str
    description: str
    fields: tuple[_Field, ...]
    cross_check: Callable[[dict[str, Any]], None] | None = None

    @property
    def field_names(self) -> tuple[str, ...]:
        """The required fields, in wire order."""
        return tuple(f.name for f in self.fields if not f.optional)

    @property
    def optional_names(self) -> tuple[str, ...]:
        """The optional fields, in wire order."""
        return tuple(f.name for f in self.fields if f.optional)


def _diag_lengths(msg: dict[str, Any]) -> None:
    if len(msg["influences"]) != len(msg["neighbours"]):
        raise WireError("length", "influences: one per neighbour")


def _optional(field: _Field) -> _Field:
    return _Field(field.name, field.check, field.schema, optional=True)


def _event_role_id(msg: dict[str, Any]) -> None:
    if (msg["role"] == "agent") != (msg["id"] is not None):
        raise WireError("type", "id: an integer for role 'agent', null otherwise")


_TICK = _count("tick", "control tick index k")
_T = _number("t", "sim time of the tick, s", minimum=0.0)

TYPES: Final[dict[str, MessageType]] = {
    t.name: t
    for t in (
        MessageType(
            "Telemetry",
            "The sim's state of one vehicle at a tick (its autopilot's measurements).",
            (
                _version(),
                _agent("id", "vehicle / agent id"),
                _TICK,
                _T,
                _vec3("pos", "position (x, y, z), m"),
                _vec3("vel", "velocity (vx, vy, vz), m/s"),
                _number("phi_r", "course reference of the vehicle, rad"),
            ),
        ),
        MessageType(
            "State",
            "An agent's broadcast of its own state to its peers (the decentralised link).",
            (
                _version(),
                _agent("id", "sender agent id"),
                _count("seq", "broadcast sequence number, increasing per sender"),
                _TICK,
                _T,
                _vec3("pos", "position (x, y, z), m"),
                _vec3("vel", "velocity (vx, vy, vz), m/s"),
                _number("phi_r", "course reference, rad"),
            ),
        ),
        MessageType(
            "Command",
            "An agent's command to its vehicle for a tick.",
            (
                _version(),
                _agent("id", "agent id"),
                _TICK,
                _T,
                _number("omega", "commanded turn rate, rad/s"),
                _number("v_cmd", "commanded horizontal speed, m/s"),
                _number("vz_cmd", "commanded climb rate, m/s"),
                _vec3("setpoint", "position set-point, m"),
                _number("time_to_target", "time to reach the set-point, s", minimum=0.0),
            ),
        ),
        MessageType(
            "Diag",
            "An agent's chosen neighbours, their influences and its link counters.",
            (
                _version(),
                _agent("id", "agent id"),
                _TICK,
                _T,
                _agent_list("neighbours", "ids of the chosen neighbours"),
                _number_list("influences", "influence I_ij of each chosen neighbour"),
                _links("links", "per-peer counters of the incoming link"),
            ),
            _diag_lengths,
        ),
        MessageType(
            "Intruder",
            "The track of one intruder.",
            (
                _version(),
                _intruder("k", "intruder index"),
                _TICK,
                _T,
                _vec3("pos", "position (x, y, z), m"),
                _vec3("vel", "velocity (vx, vy, vz), m/s"),
                _boolean("active", "whether the intruder is in play"),
            ),
        ),
        MessageType(
            "Params",
            "The gain schedule in force from a tick on.",
            (
                _version(),
                _TICK,
                _T,
                _param_values("values", "parameter name (as in docs/model.md) to value"),
            ),
        ),
        MessageType(
            "Clock",
            "Sim time; in lockstep mode, the tick the agents answer.",
            (
                _version(),
                _TICK,
                _T,
                _enum("mode", ("lockstep", "realtime"), "clock mode"),
                _number("dt_c", "control period, s", exclusive_minimum=0.0),
                # What an agent needs to answer this tick exactly as the batch engine would: the
                # agents whose broadcasts it waits for, every scheduled parameter value in force
                # (so the tick's gains never depend on a separate params message arriving first),
                # and how many intruder tracks the sim publishes for this tick.
                _optional(_agent_list("alive", "ids of the agents the sim expects commands from")),
                _optional(_param_values("params", "every scheduled parameter value in force at this tick")),
                _optional(_count("intruders", "number of intruder tracks published for this tick")),
            ),
        ),
        MessageType(
            "SimStatus",
            "The sim's run state and live metrics.",
            (
                _version(),
                _TICK,
                _T,
                _agent_list("alive", "ids of the agents alive"),
                _agent_list("lost", "ids of the agents lost"),
                _number("P", "polarization"),
                _number("D", "dispersion, m"),
                _number("dmin", "minimum pairwise distance, m"),
                _number("rtf", "real-time factor"),
                _enum("state", ("waiting", "running", "done", "failed"), "run state"),
            ),
        ),
        MessageType(
            "Metrics",
            "The swarm's metrics and link counts at a recorded tick, for plots (the view's channel).",
            (
                _version(),
                _TICK,
                _T,
                _count("agents", "number of agents N"),
                _number("P", "polarization"),
                _number("D", "dispersion, m"),
                _number("dmin", "minimum pairwise distance, m (0 with fewer than two agents)"),
                _number("chi_P", "susceptibility N (<P^2> - <P>^2) over the window", minimum=0.0),
                _number("window", "span of the recorded ticks chi_P is taken over, s", minimum=0.0),
                _count("delivered", "broadcasts delivered, summed over every agent's links"),
                _count("dropped", "broadcasts dropped (lost or out of range), summed over the links"),
                _count("late", "broadcasts delivered after a newer one, summed over the links"),
            ),
        ),
        MessageType(
            "Event",
            "A presence change seen by the recorder (a liveliness token appearing or going away).",
            (
                _version(),
                _enum("kind", ("alive", "lost"), "token appeared or went away"),
                _enum("role", ("agent", "sim", "recorder"), "whose token"),
                _nullable_agent("id", "agent id for role 'agent', null otherwise"),
                _text("key", "the liveliness key expression"),
                _count("wall_ns", "wall-clock time the recorder saw the change, ns"),
            ),
            _event_role_id,
        ),
    )
}


def message_type(name: str) -> MessageType:
    """The :class:`MessageType` called ``name``; raises ``WireError("unknown_type")``."""
    try:
        return TYPES[name]
    except KeyError:
        raise WireError("unknown_type", f"{name!r}") from None


# --- validation, encoding, decoding --------------------------------------------------------


def validate(
    msg_type: str, msg: Any, *, n_agents: int | None = None, n_intruders: int | None = None
) -> dict[str, Any]:
    """Check ``msg`` against ``msg_type`` and return a normalised copy in wire field order.

    Normalised: numbers of float fields are ``float``, arrays are lists (tuples and numpy arrays
    are accepted). Raises :class:`WireError` on the first problem found.
    """
    spec = message_type(msg_type)
    if not isinstance(msg, Mapping):
        raise WireError("not_object", f"{msg_type}: expected an object, got {type(msg).__name__}")
    limits: _Limits = (n_agents, n_intruders)
    out: dict[str, Any] = {}
    for field in spec.fields:
        name = field.name
        if name not in msg:
            if field.optional:
                continue
            raise WireError("missing_field", f"{msg_type}.{name}")
        out[name] = field.check(msg[name], name, limits)
    if len(msg) != len(out):
        extra = sorted(str(k) for k in msg if k not in out)
        raise WireError("extra_field", f"{msg_type}: {extra}")
    if spec.cross_check is not None:
        spec.cross_check(out)
    return out


def encode(
    msg_type: str, msg: Mapping[str, Any], *, n_agents: int | None = None, n_intruders: int | None = None
) -> bytes:
    """Validate ``msg`` and encode it as compact UTF-8 JSON.

    A missing ``v`` is filled with the current :data:`VERSION`, so that senders need not repeat
    it. Raises :class:`WireError` if the message is not valid (non-finite numbers included).
    """
    if isinstance(msg, Mapping) and "v" not in msg:
        msg = {"v": VERSION, **msg}
    clean = validate(msg_type, msg, n_agents=n_agents, n_intruders=n_intruders)
    # allow_nan=False is a second line of defence: validate() already refused non-finite floats.
    return json.dumps(clean, allow_nan=False, separators=(",", ":")).encode("utf-8")


def encode_own(msg: Mapping[str, Any]) -> bytes:
    """Encode a message a flockz process built itself, in wire field order, ``v`` included.

    For the per-tick hot path of the sim and the agents, whose messages are made by one builder
    each from the Rust engine's numbers: the schema check of :func:`encode` is skipped, but a
    non-finite number is still refused (``WireError("non_finite")``), so that nothing invalid
    can leave a process; the tests decode every message a run sent with :func:`decode`.
    """
    try:
        return json.dumps(msg, allow_nan=False, separators=(",", ":")).encode("utf-8")
    except ValueError as exc:
        raise WireError("non_finite", str(exc)) from None


def _refuse_constant(token: str) -> Any:
    raise WireError("non_finite", f"JSON constant {token}")


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    result = dict(pairs)
    if len(result) != len(pairs):
        raise WireError("json", "duplicate key in object")
    return result


def loads(data: bytes | bytearray | memoryview) -> Any:
    """Parse strict JSON (UTF-8, no NaN/Infinity, no duplicate keys); raises :class:`WireError`."""
    if len(data) > MAX_PAYLOAD:
        raise WireError("too_large", f"{len(data)} bytes")
    try:
        text = bytes(data).decode("utf-8")
        return json.loads(text, parse_constant=_refuse_constant, object_pairs_hook=_no_duplicates)
    except WireError:
        raise
    except (ValueError, RecursionError, TypeError) as exc:
        # ValueError covers JSONDecodeError, bad UTF-8 and over-long integer literals.
        raise WireError("json", str(exc)[:200]) from None


def decode(
    msg_type: str,
    data: bytes | bytearray | memoryview,
    *,
    n_agents: int | None = None,
    n_intruders: int | None = None,
) -> dict[str, Any]:
    """Decode and strictly validate one message of ``msg_type``; raises :class:`WireError`."""
    return validate(msg_type, loads(data), n_agents=n_agents, n_intruders=n_intruders)


def decode_on_key(
    key: str,
    data: bytes | bytearray | memoryview,
    *,
    n_agents: int | None = None,
    n_intruders: int | None = None,
) -> tuple[keys.ParsedKey, dict[str, Any]]:
    """Decode a sample received on ``key``: the type follows from the key, and the message's
    id must be the one in the key (an agent cannot speak for another). Raises :class:`WireError`.
    """
    try:
        parsed = keys.parse_key(key)
    except keys.KeyExprError as exc:
        raise WireError("bad_key", str(exc)) from None
    msg_type = keys.MESSAGE_TYPE.get(parsed.kind)
    if msg_type is None:
        raise WireError("not_data", f"{parsed.kind} keys carry no messages")
    msg = decode(msg_type, data, n_agents=n_agents, n_intruders=n_intruders)
    if parsed.id is not None:
        field = "k" if parsed.kind == keys.INTRUDER else "id"
        if msg[field] != parsed.id:
            raise WireError("id_mismatch", f"{field}={msg[field]} on key of id {parsed.id}")
    return parsed, msg


# --- JSON Schemas as data ------------------------------------------------------------------


def json_schema(msg_type: str) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of ``msg_type``; finiteness is implied (JSON has no NaN)."""
    spec = message_type(msg_type)
    return {
        "$schema": _DRAFT,
        "$id": f"flockz.{spec.name}",
        "title": f"flockz.{spec.name}",
        "description": spec.description,
        "type": "object",
        "properties": {f.name: dict(f.schema) for f in spec.fields},
        "required": list(spec.field_names),  # optional fields are properties, not required
        "additionalProperties": False,
    }


def schema_name(msg_type: str) -> str:
    """The name under which ``msg_type``'s schema is registered in MCAP (``flockz.<Type>``)."""
    return f"flockz.{message_type(msg_type).name}"


def schema_bytes(msg_type: str) -> bytes:
    """``msg_type``'s JSON Schema serialised deterministically, as stored in MCAP files."""
    return json.dumps(json_schema(msg_type), sort_keys=True, separators=(",", ":")).encode()


# --- counting rejections, guarding sequences ----------------------------------------------


class Rejections:
    """Thread-safe counts of dropped messages per key kind and reason.

    Zenoh calls subscriber callbacks from its own threads, hence the lock.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._counts: dict[tuple[str, str], int] = {}

    def add(self, kind: str, reason: str) -> None:
        """Count one dropped message of ``kind`` for ``reason``."""
        with self._lock:
            self._counts[(kind, reason)] = self._counts.get((kind, reason), 0) + 1

    def count(self, kind: str | None = None, reason: str | None = None) -> int:
        """Dropped messages matching ``kind`` and ``reason`` (None matches any)."""
        with self._lock:
            return sum(
                n
                for (k, r), n in self._counts.items()
                if (kind is None or k == kind) and (reason is None or r == reason)
            )

    def total(self) -> int:
        """All dropped messages."""
        return self.count()

    def as_dict(self) -> dict[str, dict[str, int]]:
        """``{kind: {reason: count}}``, for logs and summaries."""
        with self._lock:
            result: dict[str, dict[str, int]] = {}
            for (kind, reason), n in sorted(self._counts.items()):
                result.setdefault(kind, {})[reason] = n
            return result

    def parse_key(self, kind: str, key: str) -> keys.ParsedKey | None:
        """:func:`keys.parse_key`'s reading of ``key``, or count ``bad_key`` under ``kind`` and
        return None (a liveliness token's key is all there is to check of it)."""
        try:
            return keys.parse_key(key)
        except keys.KeyExprError:
            self.add(kind, "bad_key")
            return None

    def decode(
        self,
        kind: str,
        msg_type: str,
        data: bytes | bytearray | memoryview,
        *,
        n_agents: int | None = None,
        n_intruders: int | None = None,
    ) -> dict[str, Any] | None:
        """Decode ``data``, or count the rejection under ``kind`` and return None."""
        try:
            return decode(msg_type, data, n_agents=n_agents, n_intruders=n_intruders)
        except WireError as exc:
            self.add(kind, exc.reason)
            return None

    def decode_on_key(
        self,
        kind: str,
        key: str,
        data: bytes | bytearray | memoryview,
        *,
        n_agents: int | None = None,
        n_intruders: int | None = None,
    ) -> dict[str, Any] | None:
        """:func:`decode_on_key`'s message, or count the rejection under ``kind`` and return None."""
        try:
            return decode_on_key(key, data, n_agents=n_agents, n_intruders=n_intruders)[1]
        except WireError as exc:
            self.add(kind, exc.reason)
            return None

    def __repr__(self) -> str:
        return f"Rejections({self.as_dict()})"


class Deduper:
    """Sequence guard: per sender, accept only sequence numbers above the last one accepted.

    Rejects replayed and reordered-old broadcasts (docs/architecture.md: "replayed sequence
    numbers are counted and dropped"). Thread-safe.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._last: dict[Any, int] = {}

    def check(self, sender: Any, seq: int) -> None:
        """Accept ``seq`` from ``sender`` or raise ``WireError("replayed_seq")``."""
        with self._lock:
            last = self._last.get(sender)
            if last is not None and seq <= last:
                raise WireError("replayed_seq", f"sender {sender}: seq {seq} <= {last}")
            self._last[sender] = seq

    def accept(self, sender: Any, seq: int) -> bool:
        """Like :meth:`check`, returning False instead of raising."""
        try:
            self.check(sender, seq)
        except WireError:
            return False
        return True

    def last(self, sender: Any) -> int | None:
        """The last sequence number accepted from ``sender``."""
        with self._lock:
            return self._last.get(sender)

    def forget(self, sender: Any | None = None) -> None:
        """Forget ``sender`` (all senders if None), e.g. when an agent restarts."""
        with self._lock:
            if sender is None:
                self._last.clear()
            else:
                self._last.pop(sender, None)


# --- examples ------------------------------------------------------------------------------

_EXAMPLES: Final[dict[str, dict[str, Any]]] = {
    "Telemetry": {
        "v": 1,
        "id": 0,
        "tick": 12,
        "t": 6.0,
        "pos": [1.5, -2.25, 10.0],
        "vel": [0.8, 0.1, 0.0],
        "phi_r": 0.125,
    },
    "State": {
        "v": 1,
        "id": 1,
        "seq": 12,
        "tick": 12,
        "t": 6.0,
        "pos": [3.0, 0.5, 9.75],
        "vel": [0.75, -0.25, 0.05],
        "phi_r": -0.3,
    },
    "Command": {
        "v": 1,
        "id": 2,
        "tick": 12,
        "t": 6.0,
        "omega": 0.2,
        "v_cmd": 1.1,
        "vz_cmd": -0.05,
        "setpoint": [4.0, 1.0, 10.0],
        "time_to_target": 0.5,
    },
    "Diag": {
        "v": 1,
        "id": 3,
        "tick": 12,
        "t": 6.0,
        "neighbours": [1, 4],
        "influences": [0.31, 0.07],
        "links": {
            "1": {"delivered": 12, "dropped": 1, "late": 0},
            "4": {"delivered": 11, "dropped": 0, "late": 2},
        },
    },
    "Intruder": {
        "v": 1,
        "k": 0,
        "tick": 12,
        "t": 6.0,
        "pos": [20.0, 0.0, 10.0],
        "vel": [-2.0, 0.0, 0.0],
        "active": True,
    },
    "Params": {"v": 1, "tick": 40, "t": 20.0, "values": {"g_ali": 0.1, "g_att": 0.5}},
    "Clock": {"v": 1, "tick": 12, "t": 6.0, "mode": "lockstep", "dt_c": 0.5},
    "SimStatus": {
        "v": 1,
        "tick": 12,
        "t": 6.0,
        "alive": [0, 1, 2, 3, 4],
        "lost": [],
        "P": 0.92,
        "D": 2.4,
        "dmin": 1.1,
        "rtf": 35.5,
        "state": "running",
    },
    "Metrics": {
        "v": 1,
        "tick": 12,
        "t": 6.0,
        "agents": 5,
        "P": 0.92,
        "D": 2.4,
        "dmin": 1.1,
        "chi_P": 0.03,
        "window": 6.0,
        "delivered": 230,
        "dropped": 4,
        "late": 1,
    },
    "Event": {
        "v": 1,
        "kind": "alive",
        "role": "agent",
        "id": 3,
        "key": "flockz/demo/alive/agent/3",
        "wall_ns": 1_700_000_000_000_000_000,
    },
}


#: The optional fields of the examples, added by ``example(..., full=True)``.
_OPTIONAL_EXAMPLES: Final[dict[str, dict[str, Any]]] = {
    "Clock": {"alive": [0, 1, 2, 4], "params": {"g_ali": 0.1}, "intruders": 1},
}


def example(msg_type: str, *, full: bool = False) -> dict[str, Any]:
    """A valid message of ``msg_type`` (a fresh copy), for documentation and tests; ``full`` also
    fills in the optional fields."""
    message_type(msg_type)
    msg = {**_EXAMPLES[msg_type], **(_OPTIONAL_EXAMPLES.get(msg_type, {}) if full else {})}
    return json.loads(json.dumps(msg))
