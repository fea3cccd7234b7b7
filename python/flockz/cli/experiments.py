"""The paper's campaigns and the studies past it: ``flockz experiment <name>``, ``flockz study``."""

from __future__ import annotations

import argparse
import sys

from flockz.exitcodes import EXIT_FAILED, EXIT_OK, EXIT_USAGE


def cmd_experiment(args: argparse.Namespace) -> int:
    from flockz.cluster import ClusterError
    from flockz.experiments import run_experiment

    options = {k: v for k, v in vars(args).items()
               if k not in ("func", "command", "experiment", "out", "quick")}
    # Unset common options mean "as the paper did"; unset experiment options take their defaults.
    options = {k: v for k, v in options.items() if v is not None or k in ("agents", "seeds", "arena")}
    try:
        files = run_experiment(args.experiment, args.out, args.quick, argv=sys.argv, **options)
    except ValueError as exc:  # a bad option value (ScenarioError is one): named, no traceback
        print(f"flockz experiment {args.experiment}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except ClusterError as e:
        print(f"flockz experiment {args.experiment}: {e}", file=sys.stderr)
        return EXIT_FAILED
    for f in files:
        print(f)
    return EXIT_OK


def cmd_study(args: argparse.Namespace) -> int:
    from flockz.experiments import comms

    return comms.main(args)


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    from flockz.experiments import EXPERIMENTS, add_arguments, add_common_arguments, names

    p = sub.add_parser("experiment", help="reproduce one of the paper's campaigns",
                       description="Run one of the paper's simulation campaigns, writing its data "
                       "(CSV), figures (PNG) and meta.json under OUT/<name>/; `report` writes "
                       "REPRODUCTION.md from what the others wrote; `all` runs every campaign but "
                       "the two long ones (sensitivity, finite-size), then the report.")
    exp = p.add_subparsers(dest="experiment", metavar="NAME", required=True,
                           help="the experiment: " + ", ".join(names()))
    for name in names():
        doc = getattr(EXPERIMENTS.get(name), "DESCRIPTION",
                      "every campaign but sensitivity and finite-size (long: run them on their own), "
                      "then the report")
        q = exp.add_parser(name, help=doc, description=doc)
        add_common_arguments(q)
        add_arguments(name, q)
        q.set_defaults(func=cmd_experiment)

    p = sub.add_parser(
        "study", help="latency / loss studies over a grid",
        description="Studies of the communication links.")
    study_sub = p.add_subparsers(dest="study", metavar="STUDY", required=True, help="the study to run")
    q = study_sub.add_parser(
        "comms", help="polarization, dispersion, d_min and collisions against latency and loss",
        description="Run a scenario over a grid of link latencies L0 and loss probabilities "
        "(Bernoulli unless --loss-model says otherwise) and seeds, with the batch engine (default) or "
        "through agent processes (--distributed), and write a CSV table and a heatmap figure.")
    from flockz.experiments.comms import add_arguments as study_arguments

    study_arguments(q)
    q.set_defaults(func=cmd_study)
