"""A :class:`flockz.model.batch.Runner` on a Dask cluster: chunks as tasks, results by job index.

The chunks of a sweep are submitted at once as pure tasks with deterministic keys; results are
put back in job order as they complete (``distributed.as_completed``), so they are the bits of a
local sweep whatever the number of workers and the order chunks finish in. A worker that dies has
its chunks rerun by Dask; this runner resubmits nothing and counts each chunk once. Clear errors:
an unreachable scheduler, a worker with another build, no worker answering the check, a cluster
that has lost every worker, a scheduler that stops answering, dies, or is restarted.
"""

from __future__ import annotations

import hashlib
import logging
import pickle
import time
from collections.abc import Sequence
from typing import Any

from flockz.cluster.chunks import Chunk, plan, run_chunk
from flockz.cluster.client import (
    ENGINE_RESOURCE,
    ClusterError,
    Workers,
    check_workers,
    connect,
    describe_error,
    mismatches,
    refusal,
)
from flockz.model.batch import Job, Progress, Reduce, RunResult
from flockz.model.identity import identity


def _task_key(chunk_jobs: Sequence[Job], series: bool, reduce: Reduce | None, threads: int | None) -> str:
    """The same key for the same work, so that the task is pure: an identical chunk submitted twice
    is computed once."""
    h = hashlib.sha256()
    h.update(identity()["engine_sha256"].encode())
    h.update(pickle.dumps(([(sc.to_json(), int(s)) for sc, s in chunk_jobs], series,
                           None if reduce is None else f"{reduce.__module__}.{reduce.__qualname__}",
                           threads)))
    return f"flockz-chunk-{h.hexdigest()[:32]}"


class ClusterRunner:
    """Runs sweeps on the Dask scheduler at ``address`` (``tcp://host:port``).

    ``timeout``: seconds to reach the scheduler and to wait for a first worker; ``lost_after``:
    seconds the cluster may have no worker at all before the sweep fails (Dask reruns a lost
    worker's chunks as soon as any worker is there).
    """

    def __init__(self, address: str, *, timeout: float = 10.0, lost_after: float = 60.0) -> None:
        self.address = address
        self.timeout = timeout
        self.lost_after = lost_after
        self._client: Any = None
        self.workers: Workers | None = None
        self.last_chunks: list[Chunk] = []
        # Since when the cluster has had no worker, while a sweep waits (None: it has some).
        self._no_worker_since: float | None = None

    def __enter__(self) -> ClusterRunner:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def open(self) -> Workers:
        """Connect and check the workers (done by the first :meth:`run` otherwise)."""
        if self._client is None:
            self._client = connect(self.address, self.timeout)
        try:
            self.workers = check_workers(self._client, self.address, self.timeout)
        except ClusterError:
            self.close()
            raise
        return self.workers

    def close(self) -> None:
        if self._client is not None:
            # A client that lost its scheduler is reconnecting; closing it cancels that, which
            # Dask logs as an error with its traceback, after the sweep's own clear one.
            log = logging.getLogger("distributed.client")
            level = log.level
            log.setLevel(logging.CRITICAL)
            try:
                self._client.close(timeout=self.timeout)
            except Exception:  # noqa: BLE001 - closing a client of a dead cluster may fail any way
                pass
            finally:
                log.setLevel(level)
            self._client = None

    def describe(self) -> str:
        w = self.workers
        if w is None:
            return f"Dask cluster at {self.address}"
        mode = "one chunk per worker on all its threads" if w.engine_resource else \
            "one single-thread chunk per worker thread"
        text = f"Dask cluster at {self.address}: {len(w.facts)} workers, {w.threads} threads ({mode})"
        if w.silent:
            text += (f"; {len(w.silent)} more did not answer the check ({', '.join(w.silent)}): a "
                     "chunk Dask gives them moves to the others once the scheduler drops them")
        return text

    def run(self, jobs: Sequence[Job], *, series: bool = False, reduce: Reduce | None = None,
            progress: Progress | None = None) -> list[RunResult]:
        if not jobs:
            return []
        workers = self.open()
        client = self._client
        threads = None if workers.engine_resource else 1
        resources = {ENGINE_RESOURCE: 1} if workers.engine_resource else None
        chunks = plan(jobs, workers.slots)
        self.last_chunks = chunks
        futures = []
        by_key: dict[str, Chunk] = {}
        for c in chunks:
            part = [jobs[i] for i in c.indices]
            key = _task_key(part, series, reduce, threads)
            by_key[key] = c
            # Larger chunks first, so that the last ones to finish are the short ones.
            futures.append(client.submit(run_chunk, part, series, reduce, threads, key=key, pure=True,
                                         resources=resources, priority=int(c.cost * 1000)))
        try:
            out = self._collect(futures, by_key, jobs, progress)
        except BaseException:
            client.cancel(futures)
            raise
        return out

    def _collect(self, futures: list[Any], by_key: dict[str, Chunk], jobs: Sequence[Job],
                 progress: Progress | None) -> list[RunResult]:
        from distributed import as_completed

        client = self._client
        here = identity()
        results: list[RunResult | None] = [None] * len(jobs)
        seen: set[int] = set()
        done = 0
        queue = as_completed(futures, loop=client.loop)
        self._no_worker_since = None
        next_check = 0.0
        while len(seen) < len(by_key):
            batch = queue.next_batch(block=False) if queue.has_ready() else []
            for fut in batch:
                chunk = by_key[fut.key]
                if chunk.index in seen:  # a key Dask reports twice is still one chunk
                    continue
                payload = self._result(fut, chunk)
                bad = mismatches({payload["worker"]: payload["identity"]}, here)
                if bad:
                    raise ClusterError("a worker that joined after the check runs another build: "
                                       + "; ".join(bad))
                for i, (summary, series) in zip(chunk.indices, payload["runs"], strict=True):
                    sc, seed = jobs[i]
                    results[i] = RunResult(scenario=sc, seed=int(seed), summary=dict(summary),
                                           series=series)
                seen.add(chunk.index)
                done += chunk.runs
                if progress is not None:
                    progress(done)
            if batch:
                continue
            now = time.monotonic()
            if now >= next_check:
                next_check = now + 1.0
                self._watch(now)
            time.sleep(0.02)
        assert all(r is not None for r in results)
        return [r for r in results if r is not None]

    def _result(self, fut: Any, chunk: Chunk) -> dict[str, Any]:
        """The finished chunk's payload, fetched from the worker that holds it. If that worker
        dies first, Dask computes the chunk again once a worker is there, and the fetch waits for
        that; so it waits in steps, the cluster watched between them as while chunks compute.
        Each step is twice the last: a step that ends drops its transfer, and a payload that takes
        long to come gets a step long enough. While the cluster has no worker nothing can be in
        transfer, so the steps go back to 1 s and the sweep fails ``lost_after`` after the last
        worker left, not up to twice that."""
        from concurrent.futures import CancelledError

        from distributed.scheduler import KilledWorker

        step = 1.0
        while True:
            try:
                return dict(fut.result(timeout=step))
            except KilledWorker as e:
                raise ClusterError(f"chunk {chunk.index} ({chunk.runs} runs) was on "
                                   f"several workers that all died ({e}); the runs may exhaust the "
                                   "workers' memory, or the workers are being killed") from None
            except TimeoutError:
                self._watch(time.monotonic())
                step = 1.0 if self._no_worker_since is not None else step * 2
            except OSError:
                # The connection the payload came on closed: the worker that held it died (Dask
                # computes the chunk again) or the scheduler did, which the watch tells.
                self._watch(time.monotonic())
                time.sleep(0.05)
            except CancelledError:
                # Only this runner cancels its tasks, and only once it has stopped waiting for
                # them: a task cancelled under it was dropped by the scheduler, which lost this
                # client (stopped, killed or restarted).
                self._watch(time.monotonic())
                raise ClusterError(f"the Dask scheduler at {self.address} dropped chunk "
                                   f"{chunk.index} ({chunk.runs} runs): it lost this client, or was "
                                   "restarted; the sweep cannot finish") from None

    def _watch(self, now: float) -> None:
        """Fail when the cluster has had no worker for ``lost_after`` seconds, when the scheduler
        has not answered for as long (a scheduler stopped or hung keeps its connection open), or
        at once when the client has lost its connection and the scheduler's port refuses a new
        one (nothing listens there: the scheduler has gone)."""
        if self._client.status != "running":
            refused = refusal(self.address, self.timeout)
            if refused is not None:
                raise ClusterError(f"lost the Dask scheduler at {self.address}: its port refuses "
                                   f"connections ({describe_error(refused)}): no scheduler listens "
                                   "there any more; the sweep cannot finish") from None
        try:
            n = len(self._client.nthreads(callback_timeout=self.lost_after))
        except TimeoutError:
            raise ClusterError(f"the Dask scheduler at {self.address} has not answered for "
                               f"{self.lost_after:g} s (stopped, hung or cut off?); the sweep "
                               "cannot finish") from None
        except OSError as e:
            raise ClusterError(f"lost the Dask scheduler at {self.address} "
                               f"({describe_error(e)}); the sweep cannot finish") from None
        if n > 0:
            self._no_worker_since = None
        elif self._no_worker_since is None:
            self._no_worker_since = now
        elif now - self._no_worker_since >= self.lost_after:
            raise ClusterError(f"the Dask cluster at {self.address} has lost every worker (none for "
                               f"{self.lost_after:g} s); the sweep cannot finish. Start workers with "
                               f"`dask worker {self.address}` and run it again")
