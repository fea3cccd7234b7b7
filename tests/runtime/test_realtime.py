"""The realtime clock: wall clock, own timers, nothing waits.

No assertion here depends on how fast this machine is: the run must complete, every agent must
have commanded its vehicle, broadcasts must have been delivered and timed, and latency injected
into the link model must show up as messages held back, not as anything waiting.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from harness import fly, needs_processes, scenario

pytestmark = [needs_processes, pytest.mark.slow]


def test_realtime_swarm_flies_on_the_wall_clock_and_completes(tmp_path: Path) -> None:
    # Four times faster than real time (a 125 ms control period) to keep the test short.
    sc = scenario(duration=20.0, agents=5, l0=0.3)
    outcome = fly(tmp_path, sc, seed=1, clock="realtime", rate=4.0)
    assert outcome.code == 0, outcome.reason
    assert outcome.result is not None and len(outcome.result.t) == sc.tick_count() + 1
    sim = outcome.sim_stats
    assert sim is not None and sim["clock"] == "realtime"
    assert sim["commands_received"] > 0
    assert sim["missed_fraction"] < 0.5  # loose: a loaded machine misses some, never most
    for stats in outcome.agent_stats.values():
        assert stats["code"] == 0
        assert stats["answers"] > sc.tick_count() // 2
        assert stats["state_latency"]["count"] > 0
        # A 0.3 s latency at a 0.5 s control period: broadcasts wait in the model for later ticks.
        assert stats["verdicts"]["pending"] > 0
        assert stats["peer_timeouts"] == 0  # nothing waits in realtime
