"""Sweeps on a real Dask cluster on loopback: a ``dask scheduler`` and ``dask worker`` processes.

A sweep through the cluster is the local sweep bit for bit; a worker killed with SIGKILL mid-sweep
costs nothing (Dask reruns its chunk elsewhere, nothing is counted twice); a worker stopped with
SIGSTOP stalls nothing; a stopped scheduler, a killed or restarted one, an unreachable one, a
worker whose engine file differs, and a cluster that loses every worker are clear errors.
Timings are never asserted.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import shutil
import signal
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TypeVar

import numpy as np
import pytest

from flockz import Scenario
from flockz.cluster import ClusterError, ClusterRunner
from flockz.cluster.loopback import LoopbackCluster, free_port
from flockz.model.batch import RunResult, sweep
from harness import cli, wait_for

pytestmark = pytest.mark.slow

pytest.importorskip("distributed")

G_ALI = [0.0, 0.05, 0.1, 0.2, 0.4]
T = TypeVar("T")


def assert_same_bits(a: list[RunResult], b: list[RunResult]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert x.scenario == y.scenario and x.seed == y.seed
        assert x.summary == y.summary
        assert sorted(x.series) == sorted(y.series)
        for k in x.series:
            assert np.array_equal(x.series[k], y.series[k], equal_nan=True), k


def within(seconds: float, what: str, fn: Callable[[], T]) -> T | BaseException:
    """``fn()`` in a thread: its value, or the exception it raised; the test fails if it still
    runs after ``seconds`` (a hang becomes a failure that says what waited)."""
    out: list[T | BaseException] = []

    def run() -> None:
        try:
            out.append(fn())
        except BaseException as e:  # noqa: BLE001 - the test reads what it was
            out.append(e)

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(seconds)
    assert out, f"{what} still waits after {seconds:g} s"
    return out[0]


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LoopbackCluster]:
    with LoopbackCluster(workers=2, nthreads=1, log_dir=tmp_path_factory.mktemp("dask")) as c:
        yield c


def test_a_sweep_through_the_cluster_is_the_local_sweep_bit_for_bit(cluster: LoopbackCluster) -> None:
    # Two swarm sizes in one job list: chunks of different cost, finishing in any order.
    base = Scenario.from_preset("paper-sim", agents=10, duration=60.0, arena=False).with_params(t_skip=20.0)
    jobs_a = sweep(base, {"g_ali": G_ALI}, range(6), series=True, progress=False)
    with ClusterRunner(cluster.address) as runner:
        seen: list[int] = []
        remote = sweep(base, {"g_ali": G_ALI}, range(6), series=True, runner=runner,
                       progress=lambda done, total: seen.append(done))
        assert len(runner.last_chunks) >= 2  # really split over the workers
        assert seen[-1] == len(remote) and seen == sorted(seen)
        big = base.replace(agents=20)
        summaries = sweep(big, {"g_att": [0.3, 0.8], "g_ali": G_ALI}, range(4), progress=False,
                          runner=runner)
    assert_same_bits(jobs_a, remote)
    assert_same_bits(sweep(big, {"g_att": [0.3, 0.8], "g_ali": G_ALI}, range(4), progress=False,
                           threads=1), summaries)


def test_the_command_line_sweep_on_the_cluster_writes_the_local_table(cluster: LoopbackCluster,
                                                                      tmp_path: Path) -> None:
    args = ["sweep", "paper-sim", "--g-ali", "0:0.4:0.1", "--seeds", "4", "--duration", "60",
            "--no-progress"]
    here = cli([*args, "--out", str(tmp_path / "local.csv")], tmp_path)
    there = cli([*args, "--out", str(tmp_path / "cluster.csv"), "--cluster", cluster.address], tmp_path)
    assert here.returncode == 0 and there.returncode == 0, there.stderr
    assert "2 workers" in there.stderr
    assert (tmp_path / "local.csv").read_bytes() == (tmp_path / "cluster.csv").read_bytes()
    assert (tmp_path / "local-means.csv").read_bytes() == (tmp_path / "cluster-means.csv").read_bytes()


def test_the_comms_study_on_the_cluster_writes_the_local_table(cluster: LoopbackCluster,
                                                               tmp_path: Path) -> None:
    args = ["study", "comms", "paper-sim", "--latency", "0,0.5", "--loss", "0,0.3", "--seeds", "2",
            "--duration", "60", "--no-progress"]
    here = cli([*args, "--out", str(tmp_path / "local")], tmp_path)
    there = cli([*args, "--out", str(tmp_path / "cluster"), "--cluster", cluster.address], tmp_path)
    assert here.returncode == 0 and there.returncode == 0, there.stderr
    for name in ("runs.csv", "grid.csv"):
        assert (tmp_path / "local" / name).read_bytes() == (tmp_path / "cluster" / name).read_bytes()


def test_an_experiment_on_the_cluster_reduces_on_the_workers_and_matches_local(
        cluster: LoopbackCluster, tmp_path: Path) -> None:
    # finite-size reduces every run where it ran (positions to cluster counts): the workers run
    # that code, and the tables are the local ones byte for byte; on a variant of paper-sim, whose
    # change the workers' runs have too.
    args = ["experiment", "finite-size", "--quick", "--sizes", "10,20", "--boot", "50",
            "--set", "l_ali=3.33"]
    here = cli([*args, "--out", str(tmp_path / "local")], tmp_path)
    there = cli([*args, "--out", str(tmp_path / "cluster"), "--cluster", cluster.address], tmp_path)
    assert here.returncode == 0 and there.returncode == 0, there.stderr
    for name in ("finite_size_runs.csv", "finite_size_points.csv", "finite_size_scaling.csv",
                 "finite_size_equilibration.csv"):
        assert (tmp_path / "local" / "finite-size" / name).read_bytes() == \
            (tmp_path / "cluster" / "finite-size" / name).read_bytes(), name
    meta = json.loads((tmp_path / "cluster" / "finite-size" / "meta.json").read_text())
    assert meta["ran_on"].startswith(f"Dask cluster at {cluster.address}: 2 workers")
    assert meta["changes"] == {"l_ali": 3.33}


def test_a_worker_killed_mid_sweep_loses_and_doubles_nothing(tmp_path: Path) -> None:
    base = Scenario.from_preset("paper-sim", agents=20, duration=300.0, arena=False)
    axes = {"g_ali": [round(0.025 * i, 4) for i in range(17)]}
    local = sweep(base, axes, range(30), progress=False)
    with LoopbackCluster(workers=2, nthreads=1, log_dir=tmp_path / "dask") as c, \
            ClusterRunner(c.address) as runner, c.client() as watcher:
        names = {addr: info["name"] for addr, info in watcher.scheduler_info()["workers"].items()}
        reports: list[int] = []
        killed: list[tuple[str, int]] = []

        def progress(done: int, total: int) -> None:
            reports.append(done)
            if killed:
                return
            # Kill a worker that is computing a chunk right now.
            for addr, keys in watcher.processing().items():
                if keys:
                    victim = int(str(names[addr]).removeprefix("w"))
                    c.kill_worker(victim)
                    killed.append((addr, len(keys)))
                    return

        remote = sweep(base, axes, range(30), progress=progress, runner=runner)
        assert killed, "no worker was busy when the first chunk finished"
        assert c.worker_procs[int(str(names[killed[0][0]]).removeprefix("w"))].poll() is not None
        assert c.live_workers() == 1
    assert len(runner.last_chunks) >= 4
    assert_same_bits(local, remote)
    # Every chunk counted once: the reports climb to the total and never past it.
    assert reports == sorted(reports) and reports[-1] == len(local)
    assert len(reports) == len(runner.last_chunks)


def test_a_cluster_that_loses_every_worker_fails_clearly(tmp_path: Path) -> None:
    base = Scenario.from_preset("paper-sim", agents=40, duration=300.0, arena=False, r_init=10.0)
    with LoopbackCluster(workers=1, nthreads=1, log_dir=tmp_path / "dask") as c, \
            ClusterRunner(c.address, lost_after=3.0) as runner:
        timer = threading.Timer(1.5, c.kill_worker, args=(0,))
        timer.start()
        try:
            with pytest.raises(ClusterError, match="lost every worker"):
                sweep(base, {"g_ali": [0.05, 0.1, 0.2]}, range(200), progress=False, runner=runner)
        finally:
            timer.cancel()


def test_a_cluster_that_loses_its_worker_with_results_not_yet_fetched_fails_clearly(
        tmp_path: Path) -> None:
    # The one worker has finished every chunk and holds their results; the runner has fetched the
    # first (its progress report is where the worker is killed) but not the others, which Dask
    # can only compute again. The sweep must end with the clear error, not wait for them forever.
    base = Scenario.from_preset("paper-sim", agents=4, duration=5.0, arena=False)
    with LoopbackCluster(workers=1, nthreads=1, log_dir=tmp_path / "dask") as c, \
            ClusterRunner(c.address, lost_after=3.0) as runner, c.client() as watcher:
        held: list[int] = []

        def progress(done: int, total: int) -> None:
            if held:
                return
            deadline = time.monotonic() + 120.0
            while time.monotonic() < deadline:
                on_worker = sum(len(keys) for keys in watcher.has_what().values())
                if on_worker >= len(runner.last_chunks) and not any(watcher.processing().values()):
                    break
                time.sleep(0.05)
            held.append(on_worker)
            c.kill_worker(0)

        got = within(300.0, "the sweep", lambda: sweep(base, {"g_ali": [0.05, 0.1, 0.2, 0.3]}, range(40),
                                                       progress=progress, runner=runner))
    assert len(runner.last_chunks) >= 2 and held == [len(runner.last_chunks)]
    assert isinstance(got, ClusterError), got
    assert "lost every worker" in str(got)


def test_a_worker_that_stops_answering_stalls_neither_the_check_nor_the_sweep(tmp_path: Path) -> None:
    # A worker stopped with SIGSTOP keeps its connections open and answers nothing: the check
    # names it and goes on with the other worker, and a chunk Dask gives it moves to the other
    # once the scheduler drops it (worker_ttl). Before, the check waited for it forever.
    base = Scenario.from_preset("paper-sim", agents=10, duration=60.0, arena=False)
    axes = {"g_ali": [0.05, 0.1, 0.2, 0.3]}
    local = sweep(base, axes, range(6), progress=False)
    with LoopbackCluster(workers=2, nthreads=1, worker_ttl=30.0, log_dir=tmp_path / "dask") as c, \
            c.client() as watcher:
        by_name = {info["name"]: addr for addr, info in watcher.scheduler_info()["workers"].items()}
        os.kill(c.worker_procs[1].pid, signal.SIGSTOP)
        try:
            runner = ClusterRunner(c.address, timeout=5.0)
            try:
                first = within(60.0, "the check", lambda: (runner.open(), runner.describe()))
                got = within(300.0, "the sweep", lambda: sweep(base, axes, range(6), progress=False,
                                                               runner=runner))
            finally:
                runner.close()
            # Checked at once: within 5 s, long before the scheduler drops the worker (at 30-60 s).
            assert isinstance(first, tuple), first
            workers, described = first
            assert workers.silent == (by_name["w1"],) and list(workers.facts) == [by_name["w0"]]
            assert "1 more did not answer the check (" + by_name["w1"] in described
            assert isinstance(got, list), got
            assert_same_bits(local, got)
            # The scheduler drops the stopped worker (which is still there): at once if it held a
            # chunk the sweep waited for, else at its next look.
            assert wait_for(lambda: c.live_workers() == 1, 150.0)
            assert c.worker_procs[1].poll() is None
            # With the other one stopped too, no worker answers: a clear error, not a wait.
            os.kill(c.worker_procs[0].pid, signal.SIGSTOP)
            with pytest.raises(ClusterError, match="no worker of the Dask scheduler .* answered "
                               r"within 5 s \(" + re.escape(by_name["w0"])):
                ClusterRunner(c.address, timeout=5.0).open()
        finally:
            c.kill_worker(0)
            c.kill_worker(1)


def sweep_hit_once(runner: ClusterRunner, hit: Callable[[], None]) -> list[RunResult] | BaseException:
    """A sweep of 160 runs through ``runner``, ``hit()`` done once, when its first chunk is in:
    what the sweep returned or raised (the test fails if it still runs after 300 s)."""
    base = Scenario.from_preset("paper-sim", agents=10, duration=60.0, arena=False)
    hits: list[int] = []

    def progress(done: int, total: int) -> None:
        if not hits:
            hits.append(done)
            hit()

    got = within(300.0, "the sweep", lambda: sweep(base, {"g_ali": [0.05, 0.1, 0.2, 0.3]},
                                                   range(40), progress=progress, runner=runner))
    assert len(hits) == 1, hits
    return got


def test_a_scheduler_that_stops_answering_fails_the_sweep_clearly(tmp_path: Path) -> None:
    # A scheduler stopped with SIGSTOP mid-sweep keeps its connections open and answers nothing.
    # Before, the runner's watch waited for its answer forever, and so did a new client's handshake.
    with LoopbackCluster(workers=1, nthreads=1, log_dir=tmp_path / "dask") as c:
        assert c.scheduler is not None
        scheduler = c.scheduler
        runner = ClusterRunner(c.address, timeout=5.0, lost_after=3.0)
        try:
            got = sweep_hit_once(runner, lambda: os.kill(scheduler.pid, signal.SIGSTOP))
            # A new client on the stopped scheduler: Dask's handshake is bounded too.
            again = within(60.0, "the connection", lambda: ClusterRunner(c.address, timeout=3.0).open())
        finally:
            os.kill(scheduler.pid, signal.SIGCONT)
            runner.close()
    assert isinstance(got, ClusterError), got
    assert f"the Dask scheduler at {c.address} has not answered for 3 s" in str(got)
    assert isinstance(again, ClusterError), again
    assert f"cannot reach the Dask scheduler at {c.address} within 3 s (TimeoutError)" in str(again)


def test_a_scheduler_killed_mid_sweep_fails_the_sweep_at_once_and_clearly(
        tmp_path: Path, caplog: pytest.LogCaptureFixture) -> None:
    # A scheduler killed with SIGKILL closes its connections. Before, the fetch of a finished
    # chunk raised Dask's own CommClosedError out of the sweep, and closing the client logged
    # the cancelled reconnection's traceback after it.
    with LoopbackCluster(workers=1, nthreads=1, log_dir=tmp_path / "dask") as c:
        assert c.scheduler is not None
        scheduler = c.scheduler
        # lost_after far beyond the test's bound: the failure must not wait for it.
        runner = ClusterRunner(c.address, timeout=5.0, lost_after=3600.0)

        def kill() -> None:
            scheduler.kill()
            scheduler.wait()

        try:
            got = sweep_hit_once(runner, kill)
        finally:
            with caplog.at_level(logging.ERROR, logger="distributed.client"):
                runner.close()
    assert isinstance(got, ClusterError), got
    assert (f"lost the Dask scheduler at {c.address}: its port refuses connections "
            "(ConnectionRefusedError") in str(got)
    assert "the sweep cannot finish" in str(got)
    assert not [r for r in caplog.records if r.name.startswith("distributed")], caplog.records


def test_a_scheduler_restarted_mid_sweep_fails_the_sweep_clearly(tmp_path: Path) -> None:
    # A new scheduler on the same port knows none of the sweep's tasks: Dask cancels them under
    # the client, and before, the fetch raised Dask's CancelledError out of the sweep.
    with LoopbackCluster(workers=1, nthreads=1, log_dir=tmp_path / "dask") as c:
        runner = ClusterRunner(c.address, timeout=5.0, lost_after=3600.0)
        try:
            got = sweep_hit_once(runner, c.restart_scheduler)
        finally:
            runner.close()
    assert isinstance(got, ClusterError), got
    assert re.search(rf"the Dask scheduler at {re.escape(c.address)} dropped chunk \d+ \(\d+ runs\): "
                     "it lost this client, or was restarted; the sweep cannot finish", str(got)), got


def test_an_unreachable_scheduler_is_a_clear_error(tmp_path: Path) -> None:
    address = f"tcp://127.0.0.1:{free_port()}"  # nothing listens there
    start = time.monotonic()
    with pytest.raises(ClusterError, match=r"cannot reach the Dask scheduler at tcp://127\.0\.0\.1"):
        ClusterRunner(address, timeout=2.0).open()
    assert time.monotonic() - start < 60  # it gave up rather than hanging
    run = cli(["sweep", "paper-sim", "--seeds", "2", "--cluster", address, "--cluster-timeout", "2",
               "--out", str(tmp_path / "x.csv")], tmp_path)
    assert run.returncode == 1
    assert "cannot reach the Dask scheduler" in run.stderr and "Traceback" not in run.stderr
    bad = cli(["experiment", "transect", "--quick", "--cluster", "127.0.0.1:8786"], tmp_path)
    assert bad.returncode == 2 and "not a Dask scheduler address" in bad.stderr


def test_a_worker_with_another_engine_file_is_refused(tmp_path: Path) -> None:
    # A real copy of the package whose engine file differs by trailing bytes: it loads and runs,
    # so only the identity check (which hashes, on the worker, the file that worker loaded) can
    # tell. The version string is the engine's own, so here only the hash differs.
    import flockz

    copy = tmp_path / "other"
    shutil.copytree(Path(flockz.__file__).parent, copy / "flockz",
                    ignore=shutil.ignore_patterns("__pycache__"))
    engine = next((copy / "flockz").glob("_core*.so"))
    with engine.open("ab") as f:
        f.write(b"\0another build")
    other_hash = hashlib.sha256(engine.read_bytes()).hexdigest()[:16]
    with LoopbackCluster(workers=1, nthreads=1, log_dir=tmp_path / "dask") as c:
        c.add_worker({"PYTHONPATH": str(copy)})
        c.wait_for_workers(2)
        with pytest.raises(ClusterError, match="another flockz or engine") as err:
            ClusterRunner(c.address).open()
        text = str(err.value)
        assert f"engine_sha256 {other_hash}" in text
        assert text.count("worker tcp://") == 1  # only the odd one is named
