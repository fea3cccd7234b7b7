"""The unit of work on a cluster: a chunk of runs, planned by estimated cost, run by one task.

:func:`plan` deals a job list into chunks of about equal estimated engine time;
:func:`run_chunk` is the task a worker executes: the engine on the chunk, each run reduced there,
only summaries and kept series sent back, stamped with the worker's identity. It is pure (same
input, same bits), so a chunk Dask reruns after a worker died replaces nothing and adds nothing.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from flockz.model.batch import Job, Reduce, run_jobs
from flockz.model.identity import identity

#: Engine time of one control tick, seconds: pair evaluations (every agent weighs every other,
#: unlimited range) and per-agent work (dynamics, navigation). Measured on this project's machine
#: (docs/performance.md); only the ratios between jobs matter for the plan.
PAIR_S = 20e-9
AGENT_S = 500e-9
#: Engine time a chunk aims at: long enough that scheduling and the engine's 0.1-s progress poll
#: cost little, short enough that the last chunks balance over the workers.
TARGET_CHUNK_S = 3.0
#: At least this many chunks per engine slot, so that a late or lost worker's share spreads out.
MIN_CHUNKS_PER_SLOT = 2


def run_cost(job: Job) -> float:
    """Estimated one-thread engine seconds of one run."""
    sc = job[0]
    ticks = sc.duration / float(sc.params["dt_c"])
    n = sc.agents
    return ticks * (n * n * PAIR_S + n * AGENT_S)


@dataclass(frozen=True)
class Chunk:
    """The jobs at ``indices`` of the job list, and their estimated one-thread engine seconds."""

    index: int
    indices: tuple[int, ...]
    cost: float

    @property
    def runs(self) -> int:
        return len(self.indices)


def plan(jobs: Sequence[Job], slots: int, *, target_s: float = TARGET_CHUNK_S,
         min_per_slot: int = MIN_CHUNKS_PER_SLOT) -> list[Chunk]:
    """Chunks of about equal estimated cost: a multiple of ``slots`` (at least ``min_per_slot``
    each), each at most about ``target_s`` of engine time, never more than jobs.

    Jobs are dealt to the chunks in turn, the costliest first, each to the chunk with the least
    cost so far (longest processing time first): every chunk gets the same mix of grid points, so
    chunks whose runs differ in cost along the grid still finish together.
    """
    if not jobs:
        return []
    costs = [run_cost(j) for j in jobs]
    total = sum(costs)
    slots = max(1, slots)
    n = max(math.ceil(total / target_s), min_per_slot * slots)
    n = slots * math.ceil(n / slots)  # every slot gets as many chunks: no lone chunk at the end
    n = max(1, min(n, len(jobs)))
    members: list[list[int]] = [[] for _ in range(n)]
    load = [0.0] * n
    heap = [(0.0, k) for k in range(n)]
    heapq.heapify(heap)
    # Stable: equal costs are dealt in job order, round robin over the chunks.
    for i in sorted(range(len(jobs)), key=lambda i: -costs[i]):
        _, k = heapq.heappop(heap)
        members[k].append(i)
        load[k] += costs[i]
        heapq.heappush(heap, (load[k], k))
    return [Chunk(k, tuple(sorted(m)), load[k]) for k, m in enumerate(members) if m]


def engine_threads(requested: int | None) -> int:
    """The threads a chunk runs on: ``requested``, or (None) every thread of the worker running it."""
    if requested is not None:
        return requested
    from distributed import get_worker

    return int(get_worker().state.nthreads)


def worker_address() -> str:
    from distributed import get_worker

    try:
        return str(get_worker().address)
    except ValueError:  # not inside a worker (a direct call)
        return "this process"


def run_chunk(jobs: Sequence[Job], series: bool, reduce: Reduce | None,
              threads: int | None) -> dict[str, Any]:
    """The task: run ``jobs`` with the engine here; return the worker's identity and, per job,
    ``(summary, series)`` of the (reduced) run."""
    results = run_jobs(jobs, threads=engine_threads(threads), series=series, reduce=reduce)
    return {"identity": identity(), "worker": worker_address(),
            "runs": [(r.summary, r.series) for r in results]}
