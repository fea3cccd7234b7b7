"""The chunk plan without a cluster: every job in exactly one chunk, chunks balanced by cost, a
multiple of the engine slots; the task itself run in this process gives the local results."""

from __future__ import annotations

import pytest

from flockz import Scenario
from flockz.cluster.chunks import plan, run_chunk, run_cost
from flockz.model.batch import sweep, sweep_jobs


def jobs_of_two_sizes() -> list:
    base = Scenario.from_preset("paper-sim", agents=10, duration=60.0)
    return (sweep_jobs(base, {"g_ali": [0.0, 0.1, 0.2, 0.4]}, range(25))
            + sweep_jobs(base.replace(agents=40, params={**base.params, "r_init": 10.0}),
                         {"g_ali": [0.1]}, range(6)))


@pytest.mark.parametrize("slots", [1, 2, 3, 8])
def test_every_job_is_in_exactly_one_chunk_and_chunks_balance(slots: int) -> None:
    jobs = jobs_of_two_sizes()
    chunks = plan(jobs, slots, target_s=0.05)
    seen = sorted(i for c in chunks for i in c.indices)
    assert seen == list(range(len(jobs)))
    assert len(chunks) % slots == 0 and len(chunks) >= 2 * slots
    costs = [c.cost for c in chunks]
    biggest = max(run_cost(j) for j in jobs)
    assert max(costs) - min(costs) <= biggest + 1e-12  # greedy: within one run of each other
    assert sum(costs) == pytest.approx(sum(run_cost(j) for j in jobs))


def test_few_jobs_give_one_chunk_each_and_none_is_empty() -> None:
    jobs = jobs_of_two_sizes()[:3]
    chunks = plan(jobs, 4)
    assert len(chunks) == 3 and all(c.runs == 1 for c in chunks)
    assert plan([], 4) == []


def test_the_task_in_this_process_returns_the_local_runs_and_its_identity() -> None:
    jobs = jobs_of_two_sizes()[::7]
    out = run_chunk(jobs, False, None, 1)
    assert out["worker"] == "this process" and set(out["identity"]) == {"flockz_version", "engine_sha256"}
    local = sweep(jobs[0][0], None, [jobs[0][1]], progress=False)
    assert out["runs"][0][0] == local[0].summary
