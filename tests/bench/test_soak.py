"""The soak's memory verdict: each process from its first sample after the warm-up to its last
sample while alive; a process without such a pair fails the soak instead of passing unseen."""

from __future__ import annotations

import pytest

from flockz.bench.soak import memory_growth


def test_growth_runs_from_the_first_sample_after_the_warm_up_to_the_last_while_alive() -> None:
    samples = [
        (10.0, {"sim": 50.0, "agent-0": 40.0, "agent-1": 40.0}),
        (70.0, {"sim": 60.0, "agent-0": 44.0, "agent-1": 41.0}),
        (130.0, {"sim": 66.0, "agent-0": 44.0, "agent-1": 41.0}),
        # agent-1 has exited: it has no sample any more, and its last one stands
        (190.0, {"sim": 72.0, "agent-0": 46.2}),
    ]
    growth, baseline, final, invalid = memory_growth(samples, warm_up=60.0)
    assert invalid == []
    assert baseline == {"agent-0": 44.0, "agent-1": 41.0, "sim": 60.0}
    assert final == {"agent-0": 46.2, "agent-1": 41.0, "sim": 72.0}
    assert growth["sim"] == pytest.approx(0.2) and growth["agent-1"] == 0.0
    assert growth["agent-0"] == pytest.approx(0.05)


def test_a_process_without_two_samples_after_the_warm_up_has_no_verdict() -> None:
    samples = [
        (10.0, {"sim": 50.0, "agent-0": 40.0}),
        (70.0, {"sim": 55.0, "agent-0": 41.0}),
        (130.0, {"sim": 56.0}),
        (190.0, {"sim": 57.0, "agent-0": 0.0}),  # a zero reading is no reading
    ]
    growth, _baseline, _final, invalid = memory_growth(samples, warm_up=60.0)
    assert invalid == ["agent-0"]
    assert set(growth) == {"sim"}
