"""Reaching a Dask scheduler and vouching for its workers before any work is sent.

:func:`connect` opens a ``distributed.Client`` (a clear :class:`ClusterError` when the scheduler
cannot be reached or does not finish Dask's handshake in time); :func:`check_workers` asks every
worker, on the worker, for its flockz version, engine hash, threads and resources, and refuses a
cluster where any differs from here.
A worker that does not answer within the wait (stopped, hung) is named and left out of the count;
the scheduler moves the chunks it is given once it drops the worker (``worker-ttl``).
"""

from __future__ import annotations

import asyncio
import re
import socket
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

from flockz.model.identity import identity

#: A scheduler address: ``tcp://host:port`` (or ``tls://``, ``ws://``, ``wss://``, ``inproc://``).
ADDRESS = re.compile(r"^(tcp|tls|ws|wss|inproc)://[^\s/]+(:\d{1,5})?$")
#: The worker resource that marks one engine slot: a worker started with ``--resources engine=1``
#: runs one chunk at a time, on all its threads (docs/architecture.md, "Sweeps on a cluster").
ENGINE_RESOURCE = "engine"


class ClusterError(RuntimeError):
    """The cluster cannot run the sweep; the message says why and what to do."""


def check_address(address: str) -> str:
    """``address`` if it is a scheduler address, else a :class:`ClusterError` naming it."""
    if not ADDRESS.match(address):
        raise ClusterError(f"--cluster: {address!r} is not a Dask scheduler address; "
                           "expected tcp://HOST:PORT (for example tcp://127.0.0.1:8786)")
    return address


def connect(address: str, timeout: float = 10.0) -> Any:
    """A ``distributed.Client`` on the scheduler at ``address``, or a :class:`ClusterError`."""
    check_address(address)
    try:
        from distributed import Client
    except ImportError as e:  # pragma: no cover - the cluster extra is not installed
        raise ClusterError("--cluster needs dask.distributed: pip install 'flockz[cluster]'") from e
    try:
        _handshake(address, timeout)
        return Client(address, timeout=f"{timeout}s", set_as_default=False)
    except (OSError, TimeoutError) as e:
        raise ClusterError(f"cannot reach the Dask scheduler at {address} within {timeout:g} s "
                           f"({describe_error(e)}); is `dask scheduler` running there, answering, and the "
                           "port open?") from None


def describe_error(e: BaseException) -> str:
    """An exception for a message: its type, and its text when it has one."""
    return f"{type(e).__name__}: {e}" if str(e) else type(e).__name__


def refusal(address: str, timeout: float) -> ConnectionRefusedError | None:
    """The refusal of a plain TCP connection to the scheduler's port, which says at once that no
    scheduler listens there any more; ``None`` when the port accepts it or does not answer."""
    from distributed.comm.addressing import get_address_host_port

    host, port = get_address_host_port(address)
    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except ConnectionRefusedError as e:
        return e
    except OSError:
        pass
    return None


def _handshake(address: str, timeout: float) -> None:
    """Dask's handshake with the scheduler, within ``timeout`` (else ``TimeoutError``).
    ``Client(timeout=)`` bounds the connection but not the handshake after it, so a scheduler
    that is stopped or hung with its port open would hold the client forever."""
    from distributed.comm import connect as dask_connect
    from distributed.security import Security

    async def shake() -> None:
        args = Security().get_connection_args("client")
        comm = await asyncio.wait_for(dask_connect(address, timeout=timeout, **args), timeout)
        await comm.close()

    # A loop of its own, on a thread of its own: whatever loop the caller's thread runs.
    with ThreadPoolExecutor(1) as pool:
        pool.submit(asyncio.run, shake()).result()


def worker_facts(dask_worker: Any) -> dict[str, Any]:
    """Run on a worker (``Client.run`` passes it): its identity, threads and resources, as that
    worker's process sees them."""
    return {**identity(), "nthreads": int(dask_worker.state.nthreads),
            "resources": dict(dask_worker.state.total_resources)}


@dataclass(frozen=True)
class Workers:
    """The workers a sweep may use: how many engine slots they offer and how chunks use them."""

    facts: dict[str, dict[str, Any]]
    #: True when every worker declares the engine resource: one chunk per worker at a time, on
    #: all its threads; otherwise Dask runs one single-thread chunk per worker thread.
    engine_resource: bool
    #: Workers that did not answer the check in time. Dask may still give them chunks; it moves
    #: those to the others once the scheduler drops the silent worker (its ``worker-ttl``).
    silent: tuple[str, ...] = ()

    @property
    def slots(self) -> int:
        if self.engine_resource:
            return sum(int(f["resources"][ENGINE_RESOURCE]) for f in self.facts.values())
        return sum(int(f["nthreads"]) for f in self.facts.values())

    @property
    def threads(self) -> int:
        return sum(int(f["nthreads"]) for f in self.facts.values())


def mismatches(facts: dict[str, dict[str, Any]], here: dict[str, str]) -> list[str]:
    """One line per worker whose version or engine differs from ``here``."""
    lines = []
    for addr, f in sorted(facts.items()):
        diffs = [f"{key} {f.get(key)!s} (here {here[key]})" for key in ("flockz_version", "engine_sha256")
                 if f.get(key) != here[key]]
        if diffs:
            lines.append(f"worker {addr}: " + ", ".join(diffs))
    return lines


async def _ask_each(client: Any, addresses: list[str], wait: float) -> list[Any]:
    """:func:`worker_facts` of each worker, each asked on its own with its own deadline: a worker
    stopped with its connections open never answers, and must not hold up the answers of the
    others. A worker's entry is its facts, the exception its call raised, or None: no answer in
    time, or its connection closed (an ``OSError``, raised or returned)."""
    async def one(addr: str) -> Any:
        try:
            got = await client.run(worker_facts, workers=[addr], on_error="return",
                                   asynchronous=True, callback_timeout=wait)
        except (TimeoutError, OSError):
            return None
        answer = got.get(addr)
        return None if isinstance(answer, OSError) else answer
    return list(await asyncio.gather(*(one(a) for a in addresses)))


def check_workers(client: Any, address: str, wait: float = 10.0) -> Workers:
    """The cluster's workers that answer within ``wait`` seconds, once at least one is there and
    all that answer run this flockz and engine."""
    try:
        client.wait_for_workers(1, timeout=wait)
    except (TimeoutError, OSError):
        raise ClusterError(f"the Dask scheduler at {address} has no worker (waited {wait:g} s); "
                           f"start one with `dask worker {address}`") from None
    try:
        addresses = sorted(client.nthreads(callback_timeout=wait))
    except (TimeoutError, OSError) as e:
        raise ClusterError(f"the Dask scheduler at {address} did not answer within {wait:g} s "
                           f"({describe_error(e)}); is it stopped or hung?") from None
    answers = client.sync(_ask_each, client, addresses, wait)
    facts: dict[str, dict[str, Any]] = {}
    failed: list[str] = []
    silent: list[str] = []
    for addr, got in zip(addresses, answers, strict=True):
        if got is None:
            silent.append(addr)
        elif isinstance(got, BaseException):
            failed.append(f"worker {addr}: cannot report its build ({describe_error(got)})")
        else:
            facts[addr] = got
    if not facts and not failed:
        raise ClusterError(f"no worker of the Dask scheduler at {address} answered within {wait:g} s "
                           f"({', '.join(silent)}): are they stopped, hung or overloaded? "
                           "(--cluster-timeout sets the wait)")
    bad = failed + mismatches(facts, identity())
    if bad:
        raise ClusterError("workers run another flockz or engine, so their results would not be "
                           "the bits of a local run; install the same build on them:\n  "
                           + "\n  ".join(bad))
    with_resource = all(ENGINE_RESOURCE in f["resources"] for f in facts.values())
    return Workers(facts=facts, engine_resource=with_resource, silent=tuple(silent))
