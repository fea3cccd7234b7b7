"""Lockstep equivalence: a swarm of processes flies exactly the batch run.

N = 10 agent processes, 60 s of sim time (120 control ticks), the same scenario file and seed as
``flockz.simulate``: every trajectory array and the summary must be equal bit for bit, without
and with injected latency and loss, and with a gain schedule, an intruder, a finite range and a
slower broadcast period (which exercise the params-before-decision ordering, the intruder tracks,
range drops and off-period ticks); that run is also recorded, and its log must hold the messages
the batch engine writes for it (``batch_to_mcap``). And the same holds whatever the process layout:
agents in peer mode, meshed over direct links, and a swarm spread over two routers (a second
router process, as on a second machine) fly the batch run too.
"""

from __future__ import annotations

import signal
from pathlib import Path

import pytest

from flockz.bus import transport
from flockz.logs.runlog import batch_to_mcap
from flockz.model.scenario import Scenario
from flockz.runtime.launcher import Swarm
from harness import (
    RouterProcess,
    assert_bit_identical,
    assert_same_messages,
    batch_of,
    fly,
    needs_processes,
    scenario,
)

pytestmark = [needs_processes, pytest.mark.slow]

N = 10
DURATION = 60.0


def _check(tmp_path: Path, sc: Scenario, seed: int, record: bool = False) -> dict[int, dict[str, int]]:
    outcome = fly(tmp_path, sc, seed, record=tmp_path / "run.mcap" if record else None)
    assert outcome.code == 0, outcome.reason
    assert outcome.result is not None
    assert outcome.sim_stats is not None and outcome.sim_stats["missed_total"] == 0
    assert_bit_identical(batch_of(outcome, seed), outcome.result)
    if record:
        # And the batch engine writes the messages the processes sent: commands, broadcasts, and
        # diagnostics with every link's counters, through latency, bursty loss and range drops.
        batch = batch_of(outcome, seed, messages=True)
        assert assert_same_messages(tmp_path / "run.mcap", batch_to_mcap(batch, tmp_path / "batch.mcap")) > 0
    return {i: s["verdicts"] for i, s in outcome.agent_stats.items()}


def test_lockstep_swarm_of_processes_is_bit_identical_to_the_batch_engine(tmp_path: Path) -> None:
    # GPS noise and wind on: the sim's randomness crosses the wire in the telemetry.
    sc = scenario(DURATION, N, sigma_gps=0.1, sigma_wind=0.2)
    verdicts = _check(tmp_path, sc, seed=7)
    assert all(v["delivered"] > 0 and v["lost"] == 0 for v in verdicts.values())


def test_lockstep_with_injected_latency_and_loss_is_bit_identical(tmp_path: Path) -> None:
    sc = scenario(DURATION, N, l0=0.3, jitter=0.4, loss_model="bernoulli", p_loss=0.2)
    verdicts = _check(tmp_path, sc, seed=3)
    # The link model really acted: messages held back for later ticks, and lost.
    assert all(v["pending"] > 0 and v["lost"] > 0 for v in verdicts.values())


def test_lockstep_with_schedule_intruder_range_and_bursty_loss_is_bit_identical(tmp_path: Path) -> None:
    base = scenario(DURATION, N, l0=0.1, loss_model="gilbert_elliott", p_gb=0.1, p_bg=0.3, p_bad=0.8,
                    r_comm=12.0, t_share=1.0)
    doc = base.to_dict()
    # A gain step and a switch back, inside the run: agents must apply them at the right tick.
    doc["schedule"] = [{"t": 20.0, "param": "g_ali", "value": 0.05},
                       {"t": 20.0, "param": "g_att", "value": 0.6},
                       {"t": 41.3, "param": "g_ali", "value": 0.3}]
    doc["intruder"] = {"enabled": True, "start": 15.0, "attack_angles": [30.0], "approaches": 0}
    sc = Scenario.from_dict(doc)
    _check(tmp_path, sc, seed=11, record=True)


def test_lockstep_is_bit_identical_whatever_the_process_layout(tmp_path: Path) -> None:
    # Another layout of the same processes: peers that find each other through the router and
    # then exchange their broadcasts over direct links, with latency and loss on.
    sc = scenario(DURATION, 6, l0=0.2, jitter=0.3, loss_model="bernoulli", p_loss=0.1)
    outcome = fly(tmp_path, sc, seed=5, child_mode="peer")
    assert outcome.code == 0, outcome.reason
    assert outcome.result is not None
    assert_bit_identical(batch_of(outcome, 5), outcome.result)


def test_lockstep_is_bit_identical_across_two_routers(tmp_path: Path) -> None:
    # The layout of a swarm spread over two hosts: the sim and agents 0-2 on the swarm's router,
    # agents 3-5 on a second router process linked to it, as a second machine's would be.
    sc = scenario(DURATION, 6, l0=0.3, loss_model="bernoulli", p_loss=0.15)
    port = transport.free_port()
    routers: list[RouterProcess] = []

    def second_host(swarm: Swarm) -> None:
        routers.append(RouterProcess("--listen", f"tcp/127.0.0.1:{port}", "--connect", swarm.endpoints[0]))
        for i in range(3, 6):
            swarm.spawn(f"agent-{i}", ["agent", "--swarm", swarm.swarm, "--id", str(i), "--quiet",
                                       "--mode", "client", "--connect", f"tcp/127.0.0.1:{port}"])

    try:
        outcome = fly(tmp_path, sc, seed=9, during=second_host, agent_ids=range(3))
    finally:
        for router in routers:
            router.stop(signal.SIGKILL)
    assert outcome.code == 0, outcome.reason
    assert sorted(outcome.agent_stats) == list(range(6))
    assert outcome.result is not None
    assert_bit_identical(batch_of(outcome, 9), outcome.result)
