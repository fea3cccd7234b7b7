"""The agent's receive path for state broadcasts in one call (``Agent.hear_state``: wire.rs, then
inbox.rs, then the link model) against the same steps taken one by one through Python's strict
decoder: same outcome for every message, same link state after a stream of them.

The one-call path is what a realtime agent runs N - 1 times per broadcast period; the step-by-step
path is what it falls back to for any payload the fast reader does not vouch for. They must be
one behaviour, whichever a message takes.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flockz import _core
from flockz.bus import keys, wire

N = 6
TICKS = 40
SWARM = "inbox"
ME = 0


def brain(params: dict[str, Any], dt_c: float) -> _core.Agent:
    return _core.Agent(ME, 7, json.dumps(params), N, TICKS, dt_c)


def step_by_step(agent: _core.Agent, key: str, payload: bytes, my_pos: tuple[float, float, float] | None,
                 now: float) -> str:
    """What flockz.runtime.agent does with a payload the fast reader turned down, for any payload."""
    try:
        msg = wire.decode_on_key(key, payload, n_agents=N)[1]
    except wire.WireError as exc:
        return f"wire:{exc.reason}"
    refusal = agent.timely(msg["tick"], msg["t"])
    if refusal is not None:
        return refusal
    if msg["id"] == ME:
        return "own"
    if not agent.accept_seq(msg["id"], msg["seq"]):
        return "replayed_seq"
    if my_pos is None:
        return "not_flying"
    row = np.array([*msg["pos"], *msg["vel"], msg["phi_r"]])
    return agent.receive(msg["id"], msg["seq"], msg["tick"], msg["t"], row, np.array(my_pos), now)


@st.composite
def streams(draw: st.DrawFn) -> tuple[dict[str, Any], float, list[tuple[str, bytes, Any, float]]]:
    """Loss and latency settings, dt_c, and a stream of broadcasts as an agent may hear them:
    mostly of the run, some replayed, some of another time or tick, its own echo, some mangled."""
    params = json.loads(_core.default_params_json())
    params.update(loss_model="bernoulli", p_loss=draw(st.sampled_from([0.0, 0.3])),
                  l0=draw(st.sampled_from([0.0, 0.4])))
    dt_c = params["dt_c"]
    out = []
    for _ in range(draw(st.integers(min_value=1, max_value=60))):
        sender = draw(st.integers(min_value=0, max_value=N - 1))
        tick = draw(st.integers(min_value=0, max_value=TICKS + 2))
        t = tick * dt_c if draw(st.integers(0, 9)) else tick * dt_c + draw(st.sampled_from([1e-9, 0.5]))
        msg = {"v": 1, "id": sender, "seq": draw(st.integers(min_value=0, max_value=TICKS)), "tick": tick,
               "t": t, "pos": [draw(st.floats(-300, 300)) for _ in range(3)],
               "vel": [draw(st.floats(-3, 3)) for _ in range(3)], "phi_r": draw(st.floats(-3.2, 3.2))}
        payload = wire.encode_own(msg)
        mangle = draw(st.integers(0, 19))
        if mangle == 0:
            payload = payload[: len(payload) // 2]
        elif mangle == 1:
            payload = payload.replace(b'"v":1', b'"v":2')
        key = keys.state_key(SWARM, sender if mangle != 2 else (sender + 1) % N)
        my_pos = None if draw(st.integers(0, 9)) == 0 else (0.0, 0.0, 0.0)
        out.append((key, payload, my_pos, t + draw(st.sampled_from([0.0, 0.1, 0.3]))))
    return params, dt_c, out


@settings(max_examples=400, deadline=None)
@given(streams())
def test_one_call_and_step_by_step_are_one_behaviour(stream: Any) -> None:
    params, dt_c, messages = stream
    fast, slow = brain(params, dt_c), brain(params, dt_c)
    for key, payload, my_pos, now in messages:
        heard = fast.hear_state(key, payload, my_pos, now)
        stepped = step_by_step(slow, key, payload, my_pos, now)
        if heard is None:
            # Turned down by the fast reader: the agent takes the step-by-step path on this brain.
            heard = step_by_step(fast, key, payload, my_pos, now)
        assert heard == stepped, (key, payload, my_pos, now)
    assert fast.link_counters() == slow.link_counters()
    assert fast.known_ids() == slow.known_ids()
    me = np.zeros(7)
    assert fast.decide(TICKS, TICKS * dt_c, me, np.zeros((0, 3))) == slow.decide(
        TICKS, TICKS * dt_c, me, np.zeros((0, 3)))


def test_every_refusal_is_named() -> None:
    params = json.loads(_core.default_params_json())
    dt_c = params["dt_c"]
    agent = brain(params, dt_c)
    here = (0.0, 0.0, 0.0)

    def hear(sender: int, seq: int, tick: int, t: float, pos: Any = here) -> str | None:
        msg = {"v": 1, "id": sender, "seq": seq, "tick": tick, "t": t, "pos": [1.0, 0.0, 0.0],
               "vel": [1.0, 0.0, 0.0], "phi_r": 0.0}
        return agent.hear_state(keys.state_key(SWARM, sender), wire.encode_own(msg), pos, t)

    assert hear(1, 1, 2, 2 * dt_c) == "delivered"
    assert hear(1, 1, 2, 2 * dt_c) == "replayed_seq"
    assert hear(1, 2, TICKS + 1, (TICKS + 1) * dt_c) == "tick_range"
    assert hear(1, 2, 3, 3 * dt_c + 1e-9) == "inconsistent_time"
    assert hear(ME, 9, 3, 3 * dt_c) == "own"
    assert hear(2, 1, 3, 3 * dt_c, pos=None) == "not_flying"
    assert hear(2, 1, 3, 3 * dt_c) == "replayed_seq"  # admitted above, though not offered
    assert agent.hear_state(keys.state_key(SWARM, 1), b"{not json", here, 0.0) is None
    with pytest.raises(ValueError, match="my_pos"):
        hear(3, 1, 3, 3 * dt_c, pos=(float("nan"), 0.0, 0.0))


def test_an_agent_of_no_run_is_refused() -> None:
    params = _core.default_params_json()
    with pytest.raises(ValueError, match="not in"):
        _core.Agent(N, 1, params, N, TICKS, 0.5)
    with pytest.raises(ValueError, match="dt_c"):
        _core.Agent(0, 1, params, N, TICKS, 0.0)
