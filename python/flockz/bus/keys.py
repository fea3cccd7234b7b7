"""Zenoh key expressions of a distributed flockz run.

Every key of a run lives under ``flockz/<swarm>/`` (see docs/architecture.md, "Processes of a
distributed run"). This module is the one place that spells them: builders for each key, the
wildcards the processes subscribe to, and :func:`parse_key`, which maps a concrete key back to
``(swarm, kind, id)`` and rejects anything that is not a flockz key, so that a process never acts
on a message it merely happened to match.

Ids are written in canonical decimal (no sign, no leading zeros), so that one agent has exactly
one key and a recorded topic names it unambiguously.
"""

from __future__ import annotations

import re
from typing import Final, Literal, NamedTuple

PREFIX: Final = "flockz"

Kind = Literal[
    "telemetry",
    "cmd",
    "state",
    "diag",
    "intruder",
    "params",
    "clock",
    "sim_status",
    "events",
    "scene",
    "metrics",
    "alive_agent",
    "alive_sim",
    "alive_recorder",
]

TELEMETRY: Final = "telemetry"
CMD: Final = "cmd"
STATE: Final = "state"
DIAG: Final = "diag"
INTRUDER: Final = "intruder"
PARAMS: Final = "params"
CLOCK: Final = "clock"
SIM_STATUS: Final = "sim_status"
EVENTS: Final = "events"
SCENE: Final = "scene"
METRICS: Final = "metrics"
ALIVE_AGENT: Final = "alive_agent"
ALIVE_SIM: Final = "alive_sim"
ALIVE_RECORDER: Final = "alive_recorder"

#: Kinds whose key carries an id (an agent id, or an intruder index for ``intruder``).
KINDS_WITH_ID: Final[frozenset[str]] = frozenset({TELEMETRY, CMD, STATE, DIAG, INTRUDER, ALIVE_AGENT})
#: Kinds that are liveliness tokens, not data: they never carry a payload.
LIVELINESS_KINDS: Final[frozenset[str]] = frozenset({ALIVE_AGENT, ALIVE_SIM, ALIVE_RECORDER})
#: The wire message type (see :mod:`flockz.bus.wire`) carried by each data kind.
MESSAGE_TYPE: Final[dict[str, str]] = {
    TELEMETRY: "Telemetry",
    CMD: "Command",
    STATE: "State",
    DIAG: "Diag",
    INTRUDER: "Intruder",
    PARAMS: "Params",
    CLOCK: "Clock",
    SIM_STATUS: "SimStatus",
    EVENTS: "Event",
    METRICS: "Metrics",
}
#: The view's channels (the sim's scene and metrics of each recorded tick). In a recording and on
#: the live viewer's WebSocket they go by these fixed topic names instead of their keys, so that one
#: Foxglove layout fits every run whatever its swarm name.
VIEW_TOPICS: Final[dict[str, str]] = {SCENE: "/flockz/scene", METRICS: "/flockz/metrics"}
#: The scene's Foxglove schema (protobuf; see :mod:`flockz.model.scene`).
SCENE_TYPE: Final = "foxglove.SceneUpdate"

# A swarm name is one key chunk: no '/', and none of Zenoh's wildcard or reserved characters
# ('*', '$', '#', '?'), so a swarm can never match another swarm's keys.
_SWARM_RE: Final = re.compile(r"[A-Za-z0-9_-]{1,64}")
_ID_RE: Final = re.compile(r"0|[1-9][0-9]{0,17}")


class KeyExprError(ValueError):
    """A key expression that is not a flockz key, or an invalid swarm name or id."""


class ParsedKey(NamedTuple):
    """What a concrete flockz key names; unpacks as ``(swarm, kind, id)``."""

    swarm: str
    kind: str
    id: int | None


def check_swarm(swarm: str) -> str:
    """Return ``swarm`` if it is a valid swarm name, else raise :class:`KeyExprError`."""
    if not isinstance(swarm, str) or _SWARM_RE.fullmatch(swarm) is None:
        raise KeyExprError(f"invalid swarm name {swarm!r}: 1-64 characters of [A-Za-z0-9_-]")
    return swarm


def is_canonical_id(text: str) -> bool:
    """Whether ``text`` is an id as written in keys: decimal, no sign, no leading zeros."""
    return _ID_RE.fullmatch(text) is not None


def _check_id(ident: int) -> int:
    if type(ident) is not int or ident < 0 or ident >= 10**18:
        raise KeyExprError(f"invalid id {ident!r}: an int in [0, 1e18)")
    return ident


def _base(swarm: str) -> str:
    return f"{PREFIX}/{check_swarm(swarm)}"


def telemetry_key(swarm: str, ident: int) -> str:
    """``flockz/<swarm>/vehicle/<id>/telemetry``: the sim's state of vehicle ``ident``."""
    return f"{_base(swarm)}/vehicle/{_check_id(ident)}/telemetry"


def cmd_key(swarm: str, ident: int) -> str:
    """``flockz/<swarm>/agent/<id>/cmd``: agent ``ident``'s command to its vehicle."""
    return f"{_base(swarm)}/agent/{_check_id(ident)}/cmd"


def state_key(swarm: str, ident: int) -> str:
    """``flockz/<swarm>/agent/<id>/state``: agent ``ident``'s broadcast to its peers."""
    return f"{_base(swarm)}/agent/{_check_id(ident)}/state"


def diag_key(swarm: str, ident: int) -> str:
    """``flockz/<swarm>/agent/<id>/diag``: agent ``ident``'s neighbours and link counters."""
    return f"{_base(swarm)}/agent/{_check_id(ident)}/diag"


def intruder_key(swarm: str, k: int) -> str:
    """``flockz/<swarm>/intruder/<k>/state``: the track of intruder ``k``."""
    return f"{_base(swarm)}/intruder/{_check_id(k)}/state"


def params_key(swarm: str) -> str:
    """``flockz/<swarm>/params``: the gain schedule published by the sim."""
    return f"{_base(swarm)}/params"


def clock_key(swarm: str) -> str:
    """``flockz/<swarm>/clock``: sim time and lockstep ticks."""
    return f"{_base(swarm)}/clock"


def sim_status_key(swarm: str) -> str:
    """``flockz/<swarm>/sim/status``: the sim's run state and live metrics."""
    return f"{_base(swarm)}/sim/status"


def config_key(swarm: str) -> str:
    """``flockz/<swarm>/sim/config``: the sim's queryable, which answers with the run's setup.

    A query key, not a topic: nothing is ever published on it, so :func:`parse_key` does not
    accept it and a sample put there is dropped as a bad key by every subscriber.
    """
    return f"{_base(swarm)}/sim/config"


def events_key(swarm: str) -> str:
    """``flockz/<swarm>/events``: presence changes, written to the log by the recorder."""
    return f"{_base(swarm)}/events"


def scene_key(swarm: str) -> str:
    """``flockz/<swarm>/view/scene``: the sim's 3D scene of each recorded tick (Foxglove's
    ``SceneUpdate``, protobuf)."""
    return f"{_base(swarm)}/view/scene"


def metrics_key(swarm: str) -> str:
    """``flockz/<swarm>/view/metrics``: the sim's metrics and link counts of each recorded tick."""
    return f"{_base(swarm)}/view/metrics"


def view_keys(swarm: str) -> str:
    """Wildcard of the view's channels (what ``flockz live`` subscribes to)."""
    return f"{_base(swarm)}/view/*"


def log_topic(key: str) -> str:
    """The topic a recording stores the samples of ``key`` under: the key itself, but the view's
    fixed names (:data:`VIEW_TOPICS`) for the view's channels."""
    try:
        kind = parse_key(key).kind
    except KeyExprError:
        return key
    return VIEW_TOPICS.get(kind, key)


def key_of_topic(topic: str, swarm: str) -> str:
    """The key a recorded ``topic`` was heard on (the inverse of :func:`log_topic`, given the swarm)."""
    for kind, name in VIEW_TOPICS.items():
        if topic == name:
            return key_for(swarm, kind)
    return topic


def view_kind(topic: str) -> str | None:
    """:data:`SCENE` or :data:`METRICS` for a recorded view topic, None for any other."""
    for kind, name in VIEW_TOPICS.items():
        if topic == name:
            return kind
    return None


def alive_agent_key(swarm: str, ident: int) -> str:
    """``flockz/<swarm>/alive/agent/<id>``: liveliness token of agent ``ident``."""
    return f"{_base(swarm)}/alive/agent/{_check_id(ident)}"


def alive_sim_key(swarm: str) -> str:
    """``flockz/<swarm>/alive/sim``: liveliness token of the sim."""
    return f"{_base(swarm)}/alive/sim"


def alive_recorder_key(swarm: str) -> str:
    """``flockz/<swarm>/alive/recorder``: liveliness token of the recorder."""
    return f"{_base(swarm)}/alive/recorder"


def all_keys(swarm: str) -> str:
    """Wildcard of every key of the swarm (what the recorder subscribes to)."""
    return f"{_base(swarm)}/**"


def alive_keys(swarm: str) -> str:
    """Wildcard of every liveliness token of the swarm."""
    return f"{_base(swarm)}/alive/**"


def alive_agent_keys(swarm: str) -> str:
    """Wildcard of the agents' liveliness tokens (what the sim waits on)."""
    return f"{_base(swarm)}/alive/agent/*"


def all_states_key(swarm: str) -> str:
    """Wildcard of every agent's broadcast (what an agent subscribes to)."""
    return f"{_base(swarm)}/agent/*/state"


def all_cmds_key(swarm: str) -> str:
    """Wildcard of every agent's command (what the sim subscribes to)."""
    return f"{_base(swarm)}/agent/*/cmd"


def all_diags_key(swarm: str) -> str:
    """Wildcard of every agent's diagnostics (what the sim subscribes to, for the view)."""
    return f"{_base(swarm)}/agent/*/diag"


def all_intruders_key(swarm: str) -> str:
    """Wildcard of every intruder track."""
    return f"{_base(swarm)}/intruder/*/state"


def key_for(swarm: str, kind: str, ident: int | None = None) -> str:
    """Build the key of ``kind`` (one of :data:`Kind`); ``ident`` is required iff the kind has one."""
    if kind in KINDS_WITH_ID:
        if ident is None:
            raise KeyExprError(f"kind {kind!r} needs an id")
        return _ID_BUILDERS[kind](swarm, ident)
    if kind in _PLAIN_BUILDERS:
        if ident is not None:
            raise KeyExprError(f"kind {kind!r} takes no id")
        return _PLAIN_BUILDERS[kind](swarm)
    raise KeyExprError(f"unknown kind {kind!r}")


_ID_BUILDERS: Final = {
    TELEMETRY: telemetry_key,
    CMD: cmd_key,
    STATE: state_key,
    DIAG: diag_key,
    INTRUDER: intruder_key,
    ALIVE_AGENT: alive_agent_key,
}
_PLAIN_BUILDERS: Final = {
    PARAMS: params_key,
    CLOCK: clock_key,
    SIM_STATUS: sim_status_key,
    EVENTS: events_key,
    SCENE: scene_key,
    METRICS: metrics_key,
    ALIVE_SIM: alive_sim_key,
    ALIVE_RECORDER: alive_recorder_key,
}

# The part after flockz/<swarm>/, split on '/': (shape, kind) with "#" where the id goes.
_SHAPES: Final[dict[tuple[str, ...], str]] = {
    ("vehicle", "#", "telemetry"): TELEMETRY,
    ("agent", "#", "cmd"): CMD,
    ("agent", "#", "state"): STATE,
    ("agent", "#", "diag"): DIAG,
    ("intruder", "#", "state"): INTRUDER,
    ("params",): PARAMS,
    ("clock",): CLOCK,
    ("sim", "status"): SIM_STATUS,
    ("events",): EVENTS,
    ("view", "scene"): SCENE,
    ("view", "metrics"): METRICS,
    ("alive", "agent", "#"): ALIVE_AGENT,
    ("alive", "sim"): ALIVE_SIM,
    ("alive", "recorder"): ALIVE_RECORDER,
}


def parse_key(key: str) -> ParsedKey:
    """Map a concrete flockz key to ``(swarm, kind, id | None)``.

    Raises :class:`KeyExprError` for anything else: other prefixes, wildcards, unknown shapes,
    non-canonical ids (``"007"``, ``"-1"``), trailing slashes.
    """
    if not isinstance(key, str):
        raise KeyExprError(f"key must be a str, not {type(key).__name__}")
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != PREFIX:
        raise KeyExprError(f"not a flockz key: {key!r}")
    swarm = parts[1]
    if _SWARM_RE.fullmatch(swarm) is None:
        raise KeyExprError(f"invalid swarm in key {key!r}")
    rest = parts[2:]
    ident: int | None = None
    shape = tuple(rest)
    if len(rest) == 3:
        # The id sits in the middle for data keys and at the end for agent tokens.
        pos = 2 if rest[0] == "alive" else 1
        if _ID_RE.fullmatch(rest[pos]) is not None:
            ident = int(rest[pos])
            shape = tuple("#" if i == pos else p for i, p in enumerate(rest))
    kind = _SHAPES.get(shape)
    if kind is None:
        raise KeyExprError(f"not a flockz key: {key!r}")
    return ParsedKey(swarm, kind, ident)
