"""``flockz bench --cluster``'s estimate of the finite-size campaign for W workers (no timed
assertion: the per-run costs are measured, the test checks how the estimate is built from them)."""

from __future__ import annotations

import math
from pathlib import Path

from flockz import _core
from flockz.bench.cluster import campaign_estimate
from flockz.model.batch import runs_together
from flockz.model.table import write_csv


def test_the_estimate_prices_runs_as_sweeps_group_them(tmp_path: Path) -> None:
    # A finished campaign's record, as `flockz experiment finite-size` writes it: one size whose
    # runs go side by side, one just too large for that.
    small, large = 10, _core.SIDE_BY_SIDE_MAX_AGENTS + 1
    write_csv(tmp_path / "finite_size_points.csv", [{"agents": n, "g_ali": g} for n in (small, large)
                                                    for g in (0.1, 0.2)])
    write_csv(tmp_path / "finite_size_equilibration.csv", [
        {"agents": small, "stage": "pilot", "seeds": 4, "duration": 20.0},
        {"agents": small, "stage": "all runs", "seeds": 12, "duration": 20.0},
        {"agents": large, "stage": "pilot", "seeds": 2, "duration": 2.0},
        {"agents": large, "stage": "all runs", "seeds": 2, "duration": 2.0},
    ])
    assert runs_together(small) == _core.SIDE_BY_SIDE_RUNS == 4 and runs_together(large) == 1
    got = campaign_estimate(tmp_path, workers=(1, 10_000), extra_sizes=())
    assert got is not None
    costs = got["costs"]
    assert set(costs) == {small, large} and all(0 < c < math.inf for c in costs.values())
    # Stages: each size's pilot over both gains, then the rest of its seeds.
    assert got["stages"] == [(small, 8, 20.0), (large, 4, 2.0), (small, 16, 20.0)]
    work = sum(runs * dur * costs[n] for n, runs, dur in got["stages"])
    est = got["as run"]
    assert math.isclose(est["cpu_s"], work) and math.isclose(est["wall_s"][1], work)
    # With workers to spare, a stage lasts as long as its longest group of runs computed
    # together: four of the small swarms side by side, one large at a time.
    floor = 4 * 20.0 * costs[small] + 1 * 2.0 * costs[large] + 4 * 20.0 * costs[small]
    assert math.isclose(est["wall_s"][10_000], floor)
