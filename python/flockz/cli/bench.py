"""The measurements: ``flockz bench`` (engine, campaign, distributed runtime, Dask cluster) and
``flockz soak``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from flockz.exitcodes import EXIT_OK


def cmd_bench(args: argparse.Namespace) -> int:
    from flockz.bench import engine as bench

    result = bench.run(campaign_too=args.campaign, quick=args.quick)
    print(bench.report(result))
    if args.distributed:
        from flockz.bench.distributed import format_report, run_distributed_bench

        print(format_report(run_distributed_bench(quick=args.quick)))
    if args.cluster:
        from flockz.bench.cluster import format_report as cluster_report
        from flockz.bench.cluster import run_cluster_bench

        print(cluster_report(run_cluster_bench(quick=args.quick)))
    if args.json:
        payload = {"machine": result["machine"],
                   "figures": [f.__dict__ for f in result["figures"]]}
        Path(args.json).write_text(json.dumps(payload, indent=2) + "\n")
    return EXIT_OK


def cmd_soak(args: argparse.Namespace) -> int:
    from flockz.bench import soak

    return soak.main(args)


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("bench", help="measure the engine's speed",
                       description="Measure agent-steps per second, the cost of a pair interaction, "
                       "scaling with N at finite range, and optionally the paper's whole campaign or "
                       "the distributed runtime. Prints the figures and the machine.")
    p.add_argument("--campaign", action="store_true",
                   help="also time the paper's whole simulation campaign")
    p.add_argument("--distributed", action="store_true",
                   help="also measure the distributed runtime (agent processes over Zenoh)")
    p.add_argument("--cluster", action="store_true",
                   help="also run the 2000-run transect through a loopback Dask cluster against "
                        "in-process, and estimate the finite-size campaign for W workers")
    p.add_argument("--quick", action="store_true", help="shorter runs (a smoke test, noisier figures)")
    p.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    p.set_defaults(func=cmd_bench)

    from flockz.bench.soak import add_arguments as soak_arguments

    p = sub.add_parser("soak", help="a long realtime flight under loss and latency, watched for leaks",
                       description="Fly N agent processes in realtime with Bernoulli loss and latency on "
                       "every link, recorded; report missed ticks, memory growth per process, messages "
                       "recorded vs sent and collisions; exit non-zero if a process grew too much or the "
                       "recorder lost a message.")
    soak_arguments(p)
    p.set_defaults(func=cmd_soak)
