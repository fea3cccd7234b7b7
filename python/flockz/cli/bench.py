"""The measurements: ``flockz bench`` (engine, campaign, distributed runtime, Dask cluster) and
``flockz soak``."""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any

from flockz.exitcodes import EXIT_OK, EXIT_USAGE


def _peer_settings(args: argparse.Namespace) -> tuple[int, float, int] | str:
    """(agents, duration, repeats) of the peer comparison, or the message naming the bad option."""
    agents = args.peer_agents
    repeats = args.peer_repeats
    duration = args.peer_duration
    if duration is None:
        duration = 12.0 if args.quick else 120.0
    if not 2 <= agents <= 1000:
        return f"--peer-agents: {agents} is out of range: allowed [2, 1000]"
    if not (math.isfinite(duration) and 0.05 <= duration <= 100_000):
        return f"--peer-duration: {duration:g} is out of range: allowed [0.05, 100000] s"
    if not 1 <= repeats <= 100:
        return f"--peer-repeats: {repeats} is out of range: allowed [1, 100]"
    return agents, duration, repeats


def cmd_bench(args: argparse.Namespace) -> int:
    from flockz.bench import engine as bench

    peer_result: dict[str, Any] | None = None
    if args.peer is not None:
        from flockz.bench import peer

        settings = _peer_settings(args)
        if isinstance(settings, str):
            print(f"flockz bench: {settings}", file=sys.stderr)
            return EXIT_USAGE
        try:
            sf = peer.load_swarm_control(args.peer)
        except peer.PeerError as e:
            print(f"flockz bench: {e}", file=sys.stderr)
            return EXIT_USAGE
    # --peer alone runs only the comparison; the default figures need no peer.
    result = bench.run(campaign_too=args.campaign, quick=args.quick,
                       engine_figures=args.peer is None)
    print(bench.report(result))
    if args.peer is not None:
        peer_result = peer.compare_with(sf, args.peer, *settings)
        print(peer.format_report(peer_result))
        result["figures"] += peer.figures(peer_result)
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
        if peer_result is not None:
            payload["peer"] = peer_result
        Path(args.json).write_text(json.dumps(payload, indent=2) + "\n")
    return EXIT_OK


def cmd_soak(args: argparse.Namespace) -> int:
    from flockz.bench import soak

    return soak.main(args)


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("bench", help="measure the engine's speed",
                       description="Measure agent-steps per second, the cost of a pair interaction, "
                       "scaling with N at finite range, a comms study's point beside perfect links, "
                       "and optionally the authors' SwarmFish beside flockz (--peer DIR), the "
                       "paper's whole campaign or the distributed runtime. Prints the figures and "
                       "the machine.")
    p.add_argument("--campaign", action="store_true",
                   help="also time the paper's whole simulation campaign, and sweeps of the "
                        "finite-size campaign's larger swarms (N = 40, 160), each side by side "
                        "and every run alone")
    p.add_argument("--distributed", action="store_true",
                   help="also measure the distributed runtime (agent processes over Zenoh)")
    p.add_argument("--cluster", action="store_true",
                   help="also run the 2000-run transect through a loopback Dask cluster against "
                        "in-process, and estimate the finite-size campaign for W workers")
    p.add_argument("--peer", metavar="DIR",
                   help="time the authors' decision code (a SwarmFish checkout: DIR/swarmfish/"
                        "swarm_control.py) in a plain Python vehicle loop beside flockz on the same "
                        "workload, and print the ratio against the 1000x goal; alone, only this "
                        "comparison runs (add --campaign, --distributed or --cluster for those)")
    p.add_argument("--peer-agents", type=int, default=10, metavar="N",
                   help="agents of the peer comparison (default 10, the stated workload)")
    p.add_argument("--peer-duration", type=float, default=None, metavar="S",
                   help="simulated seconds of the peer comparison (default 120, the stated "
                        "workload; 12 with --quick)")
    p.add_argument("--peer-repeats", type=int, default=3, metavar="R",
                   help="peer runs, flockz timed before each and after the last; the best of each "
                        "side is compared (default 3)")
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
