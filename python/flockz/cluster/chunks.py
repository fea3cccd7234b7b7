"""The unit of work on a cluster: a chunk of runs, planned by estimated cost, run by one task.

:func:`plan` cuts a job list into contiguous chunks of about equal estimated engine time;
:func:`run_chunk` is the task a worker executes: the engine on the chunk, each run reduced there,
only summaries and kept series sent back, stamped with the worker's identity. It is pure (same
input, same bits), so a chunk Dask reruns after a worker died replaces nothing and adds nothing.
"""

from __future__ import annotations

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
    """Jobs ``start .. stop - 1`` of the job list."""

    index: int
    start: int
    stop: int
    cost: float

    @property
    def runs(self) -> int:
        return self.stop - self.start


def plan(jobs: Sequence[Job], slots: int, *, target_s: float = TARGET_CHUNK_S,
         min_per_slot: int = MIN_CHUNKS_PER_SLOT) -> list[Chunk]:
    """Contiguous chunks of about equal estimated cost: a multiple of ``slots`` (at least
    ``min_per_slot`` each), each at most about ``target_s`` of engine time, never more than jobs."""
    if not jobs:
        return []
    costs = [run_cost(j) for j in jobs]
    total = sum(costs)
    slots = max(1, slots)
    n = max(math.ceil(total / target_s), min_per_slot * slots)
    n = slots * math.ceil(n / slots)  # every slot gets as many chunks: no lone chunk at the end
    n = max(1, min(n, len(jobs)))
    share = total / n
    chunks: list[Chunk] = []
    start, acc = 0, 0.0
    for i, c in enumerate(costs):
        acc += c
        left_jobs = len(jobs) - (i + 1)
        left_chunks = n - len(chunks) - 1
        # Cut when this chunk holds its share, or when every remaining chunk needs one job.
        if (acc >= share and left_chunks > 0) or (left_jobs == left_chunks and left_chunks > 0):
            chunks.append(Chunk(len(chunks), start, i + 1, acc))
            start, acc = i + 1, 0.0
    if start < len(jobs):
        chunks.append(Chunk(len(chunks), start, len(jobs), acc))
    return chunks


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
