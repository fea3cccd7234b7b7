"""The deploy kit's Dask recipe runs as written: the systemd units' commands on loopback form a
cluster of engine slots that a sweep uses bit-identically, and the SLURM recipe writes its job
script with dask-jobqueue (SLURM itself cannot run here: the script is checked, not submitted).
"""

from __future__ import annotations

import os
import re
import shlex
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from flockz import Scenario
from flockz.cluster import ClusterRunner
from flockz.cluster.loopback import free_port, package_env
from flockz.model.batch import sweep

pytestmark = pytest.mark.slow

DEPLOY = Path(__file__).resolve().parents[2] / "deploy"


def exec_start(unit: str, env: dict[str, str]) -> list[str]:
    """The unit's ExecStart as this machine runs it: systemd's variable expansion, then this
    interpreter for ``/usr/local/bin/dask`` (the same program as ``python -m distributed.cli``)."""
    text = (DEPLOY / "systemd" / unit).read_text()
    line = next(x for x in text.splitlines() if x.startswith("ExecStart="))[len("ExecStart="):]
    line = re.sub(r"\$\{(\w+)\}", lambda m: env[m.group(1)], line)
    line = re.sub(r"\$(?!\$)(\w+)", lambda m: env.get(m.group(1), "$" + m.group(1)), line)
    line = line.replace("$$", "$")
    for role in ("scheduler", "worker"):
        line = line.replace(f"/usr/local/bin/dask {role}", f"{sys.executable} -m distributed.cli.dask_{role}")
    return shlex.split(line)


def unit_environment(unit: str) -> dict[str, str]:
    """The unit's ``Environment=`` assignments."""
    text = (DEPLOY / "systemd" / unit).read_text()
    pairs = (x[len("Environment="):].split("=", 1) for x in text.splitlines()
             if x.startswith("Environment="))
    return {k: v for k, v in pairs}


def test_the_systemd_units_make_a_cluster_of_engine_slots(tmp_path: Path) -> None:
    from distributed import Client

    port = free_port()
    env = {"FLOCKZ_DASK_HOST": "127.0.0.1", "FLOCKZ_DASK_PORT": str(port),
           "FLOCKZ_DASK_SCHEDULER": f"tcp://127.0.0.1:{port}", "FLOCKZ_DASK_THREADS": "2"}
    scheduler = exec_start("flockz-dask-scheduler.service", env)
    worker = [a.replace("/var/lib/flockz/dask", str(tmp_path / "dask")) for a in
              exec_start("flockz-dask-worker.service", env)]
    assert "--resources" in " ".join(worker) and "engine=1" in " ".join(worker)
    procs = []
    try:
        for unit, cmd in (("flockz-dask-scheduler.service", scheduler),
                          ("flockz-dask-worker.service", worker)):
            procs.append(subprocess.Popen(cmd, env=package_env({**unit_environment(unit), **env}),
                                          stdin=subprocess.DEVNULL,
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                          start_new_session=True))
        base = Scenario.from_preset("paper-sim", agents=10, duration=60.0).with_params(t_skip=20.0)
        axes = {"g_ali": [0.0, 0.1, 0.2, 0.4]}
        with ClusterRunner(f"tcp://127.0.0.1:{port}", timeout=60.0) as runner:
            workers = runner.open()
            assert workers.engine_resource and workers.slots == 1 and workers.threads == 2
            # The scheduler drops a worker unheard for 60 s, not Dask's 5 minutes.
            with Client(f"tcp://127.0.0.1:{port}", timeout="60s", set_as_default=False) as client:
                ttl = client.run_on_scheduler(lambda dask_scheduler: float(dask_scheduler.worker_ttl))
                assert ttl == 60.0
            remote = sweep(base, axes, range(5), progress=False, runner=runner)
        local = sweep(base, axes, range(5), progress=False)
        assert [r.summary for r in remote] == [r.summary for r in local]
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=30)


def test_the_slurm_recipe_writes_a_job_of_one_engine_slot(tmp_path: Path) -> None:
    pytest.importorskip("dask_jobqueue")
    run = subprocess.run([sys.executable, str(DEPLOY / "slurm" / "flockz_slurm.py"), "--print-job-script",
                          "--scheduler-host", "127.0.0.1", "--port", "0", "--cores", "16",
                          "--memory", "8GB", "--queue", "compute",
                          "--prologue", "source /opt/flockz/bin/activate"],
                         cwd=tmp_path, env=package_env(), capture_output=True, text=True, timeout=120,
                         check=False)
    assert run.returncode == 0, run.stderr
    script = run.stdout
    assert script.startswith("#!/usr/bin/env bash")
    assert "#SBATCH -p compute" in script and "#SBATCH --cpus-per-task=16" in script
    assert "source /opt/flockz/bin/activate" in script
    assert re.search(r"dask_worker tcp://127\.0\.0\.1:\d+ .*--nthreads 16 .*--resources engine=1", script)
