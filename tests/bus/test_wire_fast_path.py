"""The Rust reader of state broadcasts (crates/flock_core/src/wire.rs) against flockz.bus.wire.

The fast path must never be looser than the Python decoder, which defines the wire format: on
every payload it accepts, ``wire.decode_on_key`` must accept too, with the same values to the
bit. And it must be worth having: every valid broadcast a flockz process sends takes it.
"""

from __future__ import annotations

import json
import struct
from typing import Any

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flockz import _core
from flockz.bus import keys, wire

N_AGENTS = 8
SWARM = "fast"

finite = st.floats(allow_nan=False, allow_infinity=False)
ints = st.integers(min_value=0, max_value=2**63 - 1)
# Numbers as a sender might write them: doubles, exact and inexact integers, huge literals.
numbers = st.one_of(
    finite,
    st.integers(min_value=-(2**53), max_value=2**53),
    st.integers(min_value=-(2**70), max_value=2**70),
)
json_values = st.recursive(
    st.none() | st.booleans() | numbers | st.text(max_size=5),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=4), inner, max_size=3),
    max_leaves=8,
)


@st.composite
def states(draw: st.DrawFn) -> dict[str, Any]:
    return {
        "v": 1,
        "id": draw(st.integers(min_value=0, max_value=N_AGENTS - 1)),
        "seq": draw(ints),
        "tick": draw(ints),
        "t": draw(st.floats(min_value=0.0, allow_infinity=False)),
        "pos": draw(st.lists(finite, min_size=3, max_size=3)),
        "vel": draw(st.lists(finite, min_size=3, max_size=3)),
        "phi_r": draw(finite),
    }


def bits(x: float) -> bytes:
    return struct.pack("<d", x)


def check(key: str, payload: bytes) -> bool:
    """Compare both decoders on one payload; True if the fast path accepted it."""
    fast = _core.decode_state(key, payload, N_AGENTS)
    if fast is None:
        return False
    # Accepted fast: Python must agree, value for value (raises WireError if it does not).
    _, msg = wire.decode_on_key(key, payload, n_agents=N_AGENTS)
    ident, seq, tick, t, row = fast
    assert (ident, seq, tick) == (msg["id"], msg["seq"], msg["tick"])
    assert bits(t) == bits(msg["t"])
    want = [*msg["pos"], *msg["vel"], msg["phi_r"]]
    assert [bits(x) for x in row.tolist()] == [bits(x) for x in want]
    return True


@settings(max_examples=3000, deadline=None)
@given(states())
def test_every_valid_broadcast_takes_the_fast_path(msg: dict[str, Any]) -> None:
    key = keys.state_key(SWARM, msg["id"])
    assert check(key, wire.encode("State", msg))
    assert check(key, wire.encode_own(msg))


@settings(max_examples=2000, deadline=None)
@given(states(), st.randoms(use_true_random=False), st.booleans())
def test_key_order_and_whitespace_do_not_matter(msg: dict[str, Any], rnd: Any, spaced: bool) -> None:
    items = list(msg.items())
    rnd.shuffle(items)
    text = json.dumps(dict(items), indent=1 if spaced else None)
    assert check(keys.state_key(SWARM, msg["id"]), text.encode())


MUTATIONS = ("replace", "drop", "add", "duplicate", "bytes", "wrap", "key")


@settings(max_examples=6000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(states(), st.sampled_from(MUTATIONS), st.sampled_from(wire.message_type("State").field_names),
       json_values, st.integers(min_value=0, max_value=10**6), st.binary(min_size=1, max_size=3))
def test_whatever_the_fast_path_accepts_python_accepts_identically(
    msg: dict[str, Any], mutation: str, field: str, value: Any, where: int, junk: bytes
) -> None:
    key = keys.state_key(SWARM, msg["id"])
    text = json.dumps(msg)
    if mutation == "replace":
        payload = json.dumps({**msg, field: value}).encode()
    elif mutation == "drop":
        payload = json.dumps({k: v for k, v in msg.items() if k != field}).encode()
    elif mutation == "add":
        payload = json.dumps({**msg, f"{field}_": value}).encode()
    elif mutation == "duplicate":
        payload = (text[:-1] + f', "{field}": {json.dumps(value)}}}').encode()
    elif mutation == "bytes":
        raw = bytearray(text.encode())
        i = where % len(raw)
        raw[i:i + len(junk)] = junk
        payload = bytes(raw)
    elif mutation == "wrap":
        payload = f"[{text}]".encode()
    else:
        key = keys.state_key(SWARM, (msg["id"] + 1 + where) % (N_AGENTS + 2))
        payload = text.encode()
    check(key, payload)


def test_literals_at_the_edges_of_the_rules() -> None:
    base = {**wire.example("State"), "id": 1}
    key = keys.state_key(SWARM, 1)
    accepted = {"phi_r": ["-0", "9007199254740992", "1E2", "-0.0", "5e-324", "1e-400"],
                "t": ["-0.0", "0"], "seq": ["9223372036854775807", "-0"]}
    refused = {"phi_r": ["9007199254740993", "18446744073709551616", "1e400", "NaN", "-Infinity",
                         "\"0\"", "true", "null", "[0]"],
               "t": ["-1e-300", "-5e-324"], "seq": ["9223372036854775808", "1.0", "1e0", "-1"],
               "v": ["1.0", "2", "true"], "id": ["1.0", "2", "true"]}
    text = json.dumps(base)
    for field, literals in accepted.items():
        for literal in literals:
            payload = text.replace(f'"{field}": {json.dumps(base[field])}', f'"{field}": {literal}')
            assert check(key, payload.encode()), (field, literal)
    for field, literals in refused.items():
        for literal in literals:
            payload = text.replace(f'"{field}": {json.dumps(base[field])}', f'"{field}": {literal}')
            assert _core.decode_state(key, payload.encode(), N_AGENTS) is None, (field, literal)
    # Beyond the swarm, and on another agent's key.
    assert _core.decode_state(keys.state_key(SWARM, 1), wire.encode("State", base), 1) is None
    assert _core.decode_state(keys.state_key(SWARM, 2), wire.encode("State", base), N_AGENTS) is None


@settings(max_examples=200, deadline=None)
@given(st.integers(min_value=2, max_value=12), st.integers(min_value=0, max_value=2**32),
       st.integers(min_value=0, max_value=40), st.floats(min_value=0.0, max_value=1.0))
def test_diagnostics_written_in_rust_are_what_the_wire_defines(
    n: int, seed: int, ticks: int, loss: float
) -> None:
    """The agent's Diag payload (written by wire.rs) decodes strictly, and says what the
    agent's own accessors say: chosen neighbours, influences and link counters."""
    params = json.loads(_core.default_params_json())
    params.update(loss_model="bernoulli", p_loss=loss)
    dt = params["dt_c"]
    brain = _core.Agent(0, seed, json.dumps(params), n, ticks, dt)
    rng = np.random.default_rng(seed)
    for k in range(ticks):
        me = rng.normal(size=7)
        for peer in range(1, n):
            row = rng.normal(scale=5.0, size=7)
            brain.receive(peer, k + 1, k, k * dt, row, me[:3], k * dt)
        brain.decide(k, k * dt, me, np.zeros((0, 3)))
    tick, t = ticks, ticks * dt
    msg = wire.decode("Diag", brain.diagnostics(tick, t), n_agents=n)
    ids, influences = brain.chosen()
    assert msg == {
        "v": wire.VERSION, "id": 0, "tick": tick, "t": t, "neighbours": list(ids),
        "influences": list(influences),
        "links": {str(p): {"delivered": d, "dropped": dr, "late": late}
                  for p, d, dr, late, _stale in brain.link_counters()},
    }
