"""Pieces of the distributed runtime that need no swarm: run config, schedule ticks, the clock's
extra fields, latency histograms, the published-vs-recorded check."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest

import flockz
from flockz.bus import keys, transport, wire
from flockz.bus.runconfig import RunConfig
from flockz.logs import mcap as mcaplog
from flockz.model.scenario import Scenario, schedule_ticks
from flockz.runtime.agent import LATENCY_EDGES_MS, latency_summary, pooled_percentile
from flockz.runtime.launcher import check_recording


def _config(**changes: object) -> RunConfig:
    base = dict(swarm="s", run_id="abc", scenario="demo", seed=3, agents=10, ticks=240, dt_c=0.5,
                intruders=0, clock="lockstep", rate=1.0, params_json=flockz._core.default_params_json())
    base.update(changes)
    return RunConfig(**base)  # type: ignore[arg-type]


def test_run_config_round_trips_and_knows_the_broadcast_period() -> None:
    cfg = _config()
    assert RunConfig.from_bytes(cfg.to_bytes()) == cfg
    assert cfg.share_every == 1


@pytest.mark.parametrize("change", [{"seed": -1}, {"agents": 0}, {"dt_c": 0.0}, {"clock": "fast"},
                                    {"intruders": 1000}, {"params_json": 5}])
def test_run_config_with_a_bad_field_is_refused(change: dict[str, object]) -> None:
    raw = json.loads(_config().to_bytes())
    raw.update(change)
    with pytest.raises(wire.WireError):
        RunConfig.from_bytes(json.dumps(raw).encode())


@pytest.mark.parametrize("data", [b"", b"[]", b'{"v": 2}', b"nonsense"])
def test_run_config_garbage_is_a_wire_error(data: bytes) -> None:
    with pytest.raises(wire.WireError):
        RunConfig.from_bytes(data)


def test_schedule_ticks_are_the_ticks_the_engine_applies_the_events_at() -> None:
    doc = Scenario.builtin("demo").replace(agents=3, duration=30.0).to_dict()
    doc["schedule"] = [{"t": 0.0, "param": "g_ali", "value": 0.1},
                       {"t": 10.2, "param": "g_ali", "value": 0.3},
                       {"t": 10.4, "param": "g_att", "value": 0.7},
                       {"t": 20.0, "param": "g_ali", "value": 0.05}]
    sc = Scenario.from_dict(doc)
    ticks = schedule_ticks(sc)
    assert ticks == {0: {"g_ali": 0.1}, 21: {"g_ali": 0.3, "g_att": 0.7}, 40: {"g_ali": 0.05}}
    run = flockz.simulate(sc, 0)
    changed = {int(k) for k in np.flatnonzero(np.diff(run.g_ali) != 0) + 1}
    changed |= {int(k) for k in np.flatnonzero(np.diff(run.g_att) != 0) + 1}
    assert changed == set(ticks) - {0}


def test_clock_carries_the_tick_s_members_schedule_and_intruder_count_optionally() -> None:
    full = wire.example("Clock", full=True)
    assert wire.decode("Clock", wire.encode("Clock", full)) == full
    # Older clocks without them stay valid: no version bump.
    assert "alive" not in wire.decode("Clock", wire.encode("Clock", wire.example("Clock")))
    with pytest.raises(wire.WireError):
        wire.encode("Clock", {**full, "params": {"g_ali": float("nan")}})
    with pytest.raises(wire.WireError):
        wire.decode("Clock", wire.encode("Clock", full), n_agents=3)  # id 4 is not in a swarm of 3
    assert set(wire.json_schema("Clock")["properties"]) >= {"alive", "params", "intruders"}
    assert "alive" not in wire.json_schema("Clock")["required"]


def test_latency_histograms_of_several_agents_pool_to_the_percentiles() -> None:
    rng = np.random.default_rng(0)
    a, b = rng.exponential(1e6, 5000), rng.exponential(3e6, 5000)  # ns
    hists = [latency_summary(list(x.astype(int)))["histogram"] for x in (a, b)]
    exact = float(np.percentile(np.concatenate([a, b]) / 1e6, 99))
    pooled = pooled_percentile(hists, 99)
    ratio = LATENCY_EDGES_MS[1] / LATENCY_EDGES_MS[0]
    assert exact <= pooled <= exact * ratio * ratio
    assert latency_summary([]) == {"count": 0}


def test_recording_check_finds_what_is_missing(tmp_path: Path) -> None:
    swarm = "chk"
    path = tmp_path / "x.mcap"
    tel = wire.example("Telemetry")
    with mcaplog.McapLogger(path, mcaplog.run_metadata(swarm)) as log:
        for tick in range(3):
            log.log(keys.telemetry_key(swarm, 0), {**tel, "tick": tick, "t": tick * 0.5}, 1, 1)
        log.add_metadata("flockz.recorder", {"rejections": {"state": {"replayed_seq": 1}}})
    ok = check_recording(path, [{"published": {keys.telemetry_key(swarm, 0): 3}}])
    assert ok.lossless
    short = check_recording(path, [{"published": {keys.telemetry_key(swarm, 0): 4,
                                                  keys.state_key(swarm, 1): 1}}])
    # The broadcast published once more than recorded is covered by the recorder's replay count.
    assert short.missing == {keys.telemetry_key(swarm, 0): 1}


def test_a_session_knows_when_it_is_cut_off() -> None:
    router = transport.EmbeddedRouter().start()
    session = transport.open_session("client", [router.endpoint])
    try:
        assert transport.is_connected(session)
        router.close()
        deadline = time.monotonic() + 10
        while transport.is_connected(session) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not transport.is_connected(session)
    finally:
        session.close()
        router.close()
