"""``run_distributed_bench`` (printed by ``flockz bench --distributed``) runs and reports, in small."""

from __future__ import annotations

import pytest

from flockz.bench.distributed import format_report, run_distributed_bench
from harness import needs_processes

pytestmark = [needs_processes, pytest.mark.slow]


def test_distributed_bench_measures_every_figure_in_small() -> None:
    result = run_distributed_bench(lockstep_agents=3, lockstep_duration=10.0, realtime_agents=3,
                                   realtime_duration=4.0, recorder_messages=2000, fanout_subscribers=3,
                                   mesh_periods=4, page_duration=10.0, live_pair_count=2, progress=False)
    for key in ("lockstep", "lockstep_live", "lockstep_recorded", "realtime", "realtime_live", "recorder",
                "fanout", "mesh", "page"):
        assert result[key]["ok"], (key, result[key])
    assert result["lockstep_live"]["bit_identical_to_batch"]
    pairs = result["live_pairs"]
    assert pairs["ok"] and len(pairs["ratios"]) == 2 and len(pairs["with_live"]) == len(pairs["without"]) == 2
    assert all(r["bit_identical_to_batch"] for r in pairs["with_live"] + pairs["without"])
    assert pairs["ratio_min"] <= pairs["ratio_median"] <= pairs["ratio_max"]
    assert result["lockstep_live"]["live_served"] + result["lockstep_live"]["live_dropped"] > 0
    assert result["realtime_live"]["view_frames_published"] > 0
    assert result["lockstep"]["bit_identical_to_batch"]
    assert result["lockstep_recorded"]["lossless"]
    assert result["recorder"]["lossless"]
    assert result["realtime"]["latency_samples"] > 0
    assert result["fanout"]["received"] == 3 * result["fanout"]["samples"]
    # Every member hears every other member's every broadcast.
    assert result["mesh"]["received"] == result["mesh"]["expected"] == 3 * 2 * 4
    text = format_report(result)
    for words in ("real time", "missed ticks", "latency p99", "resident memory", "msgs/s", "fan-out floor",
                  "mesh floor", "load average", "view frames served", "frames dropped", "headless chromium",
                  "interleaved pairs"):
        assert words in text
