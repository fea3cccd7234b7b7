"""A real Dask cluster on this machine's loopback: ``dask scheduler`` and ``dask worker`` processes.

For the tests and ``flockz bench --cluster``: the same programs an operator runs (deploy/), bound
to 127.0.0.1 on free ports, without nannies (a worker killed stays dead), every process stopped on
exit; the scheduler also ends itself after ``idle_timeout`` s without work, should its parent die,
and drops a worker that has not been heard from for ``worker_ttl`` s (as the deploy units do).
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

#: The environment variable of the scheduler's ``distributed.scheduler.worker-ttl``: how long a
#: worker may go unheard (no heartbeat) before the scheduler drops it and moves its chunks. The
#: scheduler looks once a ``worker-ttl``: a silent worker goes after one to two of them.
WORKER_TTL_ENV = "DASK_DISTRIBUTED__SCHEDULER__WORKER_TTL"


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        port: int = sock.getsockname()[1]
        return port


def package_env(extra: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment of a child: this flockz importable first."""
    root = str(Path(__file__).absolute().parents[2])
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, env.get("PYTHONPATH")) if p)
    env.update(extra or {})
    return env


@dataclass
class LoopbackCluster:
    """``workers`` Dask workers of ``nthreads`` threads each, and their scheduler, on 127.0.0.1."""

    workers: int = 2
    nthreads: int = 1
    log_dir: Path | None = None
    idle_timeout: float = 600.0
    worker_ttl: float = 60.0
    start_timeout: float = 120.0
    port: int = field(default_factory=free_port)
    scheduler: subprocess.Popen[bytes] | None = field(default=None, init=False)
    worker_procs: list[subprocess.Popen[bytes]] = field(default_factory=list, init=False)
    _logs: list[IO[bytes]] = field(default_factory=list, init=False)

    @property
    def address(self) -> str:
        return f"tcp://127.0.0.1:{self.port}"

    def __enter__(self) -> LoopbackCluster:
        try:
            self.start()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _spawn(self, args: list[str], name: str, env: Mapping[str, str] | None) -> subprocess.Popen[bytes]:
        out: IO[bytes] | int = subprocess.DEVNULL
        if self.log_dir is not None:
            self.log_dir.mkdir(parents=True, exist_ok=True)
            out = open(self.log_dir / f"{name}.log", "wb")  # noqa: SIM115 - closed in close()
            self._logs.append(out)
        return subprocess.Popen([sys.executable, "-m", *args], env=package_env(env),
                                stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                                start_new_session=True)

    def start(self) -> None:
        self.scheduler = self._spawn_scheduler("scheduler")
        for _ in range(self.workers):
            self.add_worker()
        self.wait_for_workers(self.workers)

    def _spawn_scheduler(self, name: str) -> subprocess.Popen[bytes]:
        return self._spawn(
            ["distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", str(self.port),
             "--no-dashboard", "--no-show", "--idle-timeout", f"{self.idle_timeout:g}s"],
            name, {WORKER_TTL_ENV: f"{self.worker_ttl:g}s"})

    def restart_scheduler(self) -> None:
        """Kill the scheduler (SIGKILL: it says goodbye to nobody) and start a new one on the same
        port, returning once that one accepts connections (a TimeoutError after
        ``start_timeout``). The workers find it again by themselves; it knows no earlier task."""
        if self.scheduler is not None and self.scheduler.poll() is None:
            self.scheduler.kill()
            self.scheduler.wait(timeout=30)
        self.scheduler = self._spawn_scheduler("scheduler-restarted")
        deadline = time.monotonic() + self.start_timeout
        while True:
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=1.0).close()
                return
            except OSError:
                if time.monotonic() > deadline:
                    raise TimeoutError(f"no scheduler accepts connections on {self.address} "
                                       f"{self.start_timeout:g} s after its restart") from None
                time.sleep(0.1)

    def add_worker(self, env: Mapping[str, str] | None = None, *extra: str) -> subprocess.Popen[bytes]:
        """One more worker (``env``: extra environment variables, e.g. another PYTHONPATH)."""
        i = len(self.worker_procs)
        proc = self._spawn(["distributed.cli.dask_worker", self.address, "--host", "127.0.0.1",
                            "--nthreads", str(self.nthreads), "--no-nanny", "--no-dashboard",
                            "--name", f"w{i}", "--death-timeout", "60", *extra], f"worker{i}", env)
        self.worker_procs.append(proc)
        return proc

    def client(self) -> Any:
        from distributed import Client

        return Client(self.address, timeout=f"{self.start_timeout}s", set_as_default=False)

    def wait_for_workers(self, n: int) -> None:
        """Until ``n`` workers are connected (a TimeoutError after ``start_timeout``)."""
        with self.client() as c:
            c.wait_for_workers(n, timeout=self.start_timeout)

    def live_workers(self) -> int:
        with self.client() as c:
            return len(c.nthreads())

    def kill_worker(self, i: int, sig: int = signal.SIGKILL) -> None:
        """Send ``sig`` to worker ``i`` (default SIGKILL: no goodbye to the scheduler)."""
        proc = self.worker_procs[i]
        if proc.poll() is None:
            os.kill(proc.pid, sig)
            proc.wait(timeout=30)

    def close(self) -> None:
        procs = [*self.worker_procs, *([self.scheduler] if self.scheduler else [])]
        for proc in procs:
            if proc.poll() is None:
                try:
                    os.killpg(proc.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + 15
        for proc in procs:
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                try:
                    os.killpg(proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
                proc.wait(timeout=15)
        for f in self._logs:
            f.close()
        self._logs.clear()
