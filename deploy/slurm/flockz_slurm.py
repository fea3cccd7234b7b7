"""flockz studies on a SLURM machine: Dask workers as SLURM jobs (dask-jobqueue), then a flockz
command with ``--cluster`` pointed at them.

    python deploy/slurm/flockz_slurm.py --jobs 8 --cores 32 --memory 64GB --queue compute \\
        -- flockz experiment finite-size --sizes 10,20,40,80,160,320,640

Run it on the login node, inside the environment where flockz is installed (the jobs activate the
same one, see --prologue). Each job is one Dask worker with one engine slot on all its cores.
``--print-job-script`` prints the batch script the jobs would get and submits nothing: that part
runs anywhere, SLURM or not (deploy/README.md).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time


def cluster_options(args: argparse.Namespace) -> dict[str, object]:
    return {
        "cores": args.cores,
        "processes": 1,  # one worker per job, and
        "memory": args.memory,
        "walltime": args.walltime,
        "queue": args.queue,
        "account": args.account,
        # one engine slot on all its cores: each chunk of runs uses every core of the node.
        "worker_extra_args": ["--resources", "engine=1"],
        "job_script_prologue": args.prologue,
        "scheduler_options": {"host": args.scheduler_host, "port": args.port},
        "log_directory": args.log_directory,
    }


def main(argv: list[str] | None = None) -> int:
    raw = list(sys.argv[1:] if argv is None else argv)
    command: list[str] = []
    if "--" in raw:
        cut = raw.index("--")
        raw, command = raw[:cut], raw[cut + 1:]
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--jobs", type=int, default=4, help="SLURM jobs = Dask workers (default 4)")
    p.add_argument("--cores", type=int, default=32, help="cores per job (default 32)")
    p.add_argument("--memory", default="32GB", help="memory per job (default 32GB)")
    p.add_argument("--walltime", default="02:00:00", help="time limit per job (default 02:00:00)")
    p.add_argument("--queue", default=None, help="SLURM partition")
    p.add_argument("--account", default=None, help="SLURM account")
    p.add_argument("--scheduler-host", default=None,
                   help="address the scheduler binds on the login node, reachable from the nodes")
    p.add_argument("--port", type=int, default=8786, help="scheduler port (default 8786)")
    p.add_argument("--prologue", action="append", default=[],
                   help="a line the job runs first, e.g. 'source ~/flockz-env/bin/activate'")
    p.add_argument("--log-directory", default="dask-logs", help="where the jobs write their logs")
    p.add_argument("--wait", type=float, default=1800.0,
                   help="seconds to wait for the first worker (queues can be slow; default 1800)")
    p.add_argument("--print-job-script", action="store_true",
                   help="print the batch script of one job and exit (submits nothing)")
    args = p.parse_args(raw)
    import dask
    from dask_jobqueue import SLURMCluster

    # The scheduler runs in this process: a worker unheard for 60 s (a hung node) is dropped at its
    # next look (one every 60 s) and its chunks move to the others, as with the systemd units
    # (Dask's default waits 5 minutes).
    with dask.config.set({"distributed.scheduler.worker-ttl": "60s"}), \
            SLURMCluster(**cluster_options(args)) as cluster:
        if args.print_job_script:
            print(cluster.job_script())
            return 0
        if not command:
            p.error("give the flockz command to run after --, e.g. -- flockz experiment finite-size")
        cluster.scale(jobs=args.jobs)
        print(f"scheduler {cluster.scheduler_address}; {args.jobs} jobs submitted", file=sys.stderr)
        from distributed import Client

        with Client(cluster) as client:
            start = time.monotonic()
            client.wait_for_workers(1, timeout=args.wait)
            print(f"first worker after {time.monotonic() - start:.0f} s", file=sys.stderr)
        # flockz checks every worker's version and engine before it submits anything.
        return subprocess.call([*command, "--cluster", cluster.scheduler_address])


if __name__ == "__main__":
    raise SystemExit(main())
