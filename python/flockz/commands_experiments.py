"""Subcommands of the paper's reproduction: ``flockz experiment <name>`` and ``flockz movie``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def cmd_experiment(args: argparse.Namespace) -> int:
    from flockz.experiments import run_experiment

    options = {k: v for k, v in vars(args).items()
               if k not in ("func", "command", "experiment", "out", "quick")}
    # Unset common options mean "as the paper did"; unset experiment options take their defaults.
    options = {k: v for k, v in options.items() if v is not None or k in ("agents", "seeds", "arena")}
    files = run_experiment(args.experiment, args.out, args.quick, argv=sys.argv, **options)
    for f in files:
        print(f)
    return 0


def cmd_movie(args: argparse.Namespace) -> int:
    from flockz.experiments.movie import make_movie

    source = Path(args.run)
    if not source.exists():
        print(f"flockz movie: {source} does not exist", file=sys.stderr)
        return 2
    out = make_movie(source, args.output, fps=args.fps, speed=args.speed, tail=args.tail,
                     start=args.start, stop=args.stop)
    print(out)
    return 0


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    from flockz.experiments import EXPERIMENTS, add_arguments, add_common_arguments, names

    p = sub.add_parser("experiment", help="reproduce one of the paper's campaigns",
                       description="Run one of the paper's simulation campaigns, writing its data "
                       "(CSV), figures (PNG) and meta.json under OUT/<name>/; `report` writes "
                       "REPRODUCTION.md from what the others wrote; `all` runs everything.")
    exp = p.add_subparsers(dest="experiment", metavar="NAME", required=True,
                           help="the experiment: " + ", ".join(names()))
    for name in names():
        doc = getattr(EXPERIMENTS.get(name), "DESCRIPTION", "every campaign, then the report")
        q = exp.add_parser(name, help=doc, description=doc)
        add_common_arguments(q)
        add_arguments(name, q)
        q.set_defaults(func=cmd_experiment)

    p = sub.add_parser("movie", help="an animated top view of a run (GIF)",
                       description="Animate the top view of a run with tails: the counterpart of "
                       "the paper's supplementary movies. RUN is an .npz written by `flockz sim` or "
                       "an .mcap log.")
    p.add_argument("run", metavar="RUN", help="an .npz from `flockz sim` or an .mcap log")
    p.add_argument("-o", "--output", default="run.gif", help="GIF to write (default run.gif)")
    p.add_argument("--fps", type=float, default=10.0, help="frames per second of the GIF (default 10)")
    p.add_argument("--speed", type=float, default=10.0,
                   help="seconds of flight per second of GIF (default 10)")
    p.add_argument("--tail", type=float, default=5.0, help="length of the tails in seconds (default 5)")
    p.add_argument("--start", type=float, help="first time to show, s (default: the start)")
    p.add_argument("--stop", type=float, help="last time to show, s (default: the end)")
    p.set_defaults(func=cmd_movie)
