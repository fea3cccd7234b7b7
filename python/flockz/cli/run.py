"""The batch engine's commands: ``flockz sim`` (one run) and ``flockz sweep`` (a grid of runs)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from flockz.cluster import add_cluster_arguments
from flockz.exitcodes import EXIT_FAILED, EXIT_OK, EXIT_USAGE
from flockz.model import table
from flockz.model.batch import format_summary
from flockz.model.options import add_scenario_options, parse_grid, scenario_from_args
from flockz.model.scenario import ScenarioError

#: The figures of a run that ``flockz sweep`` aggregates per grid point.
SWEEP_FIGURES = ("mean_p", "chi_p", "mean_d", "mean_dmin", "collisions")

def cmd_sim(args: argparse.Namespace) -> int:
    from flockz.model.batch import simulate
    from flockz.model.figures import plot_run

    try:
        sc = scenario_from_args(args)
    except ScenarioError as e:
        print(f"flockz sim: {e}", file=sys.stderr)
        return EXIT_USAGE
    result = simulate(sc, args.seed, messages=args.record is not None)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    stem = f"{sc.name}-seed{args.seed}"
    npz = result.save(out / f"{stem}.npz")
    png = plot_run(result, out / f"{stem}.png")
    (out / f"{stem}.summary.json").write_text(json.dumps(result.summary, indent=2) + "\n")
    p = sc.params
    print(f"{sc.name}: N = {sc.agents}, {sc.duration:g} s, g_ali = {p['g_ali']:g}, "
          f"g_att = {p['g_att']:g}, preset {sc.preset}, seed {args.seed}")
    print(format_summary(result.summary))
    print(f"wrote {npz}, {png}")
    if args.record is not None:
        from flockz.logs.runlog import batch_to_mcap

        try:
            Path(args.record).parent.mkdir(parents=True, exist_ok=True)
            log = batch_to_mcap(result, args.record)
        except OSError as e:
            print(f"flockz sim: cannot write the recording {args.record}: {e}", file=sys.stderr)
            return EXIT_FAILED
        print(f"wrote {log} (the recording of the lockstep run)")
    return EXIT_OK


def cmd_sweep(args: argparse.Namespace) -> int:
    from flockz.cluster import ClusterError, on_cluster
    from flockz.model.batch import summary_table, sweep

    try:
        sc = scenario_from_args(args)
        axes = {"g_ali": args.g_ali or [sc.params["g_ali"]], "g_att": args.g_att or [sc.params["g_att"]]}
        with on_cluster(args.cluster, timeout=args.cluster_timeout):
            results = sweep(sc, axes, seeds=range(args.seed0, args.seed0 + args.seeds),
                            threads=args.threads, progress=not args.no_progress)
    except ScenarioError as e:
        print(f"flockz sweep: {e}", file=sys.stderr)
        return EXIT_USAGE
    except ClusterError as e:
        print(f"flockz sweep: {e}", file=sys.stderr)
        return EXIT_FAILED
    rows = summary_table(results)
    out = table.write_csv(args.out, rows)
    grid = table.aggregate(rows, ("g_ali", "g_att"), SWEEP_FIGURES)
    means = table.write_csv(out.with_name(out.stem + "-means.csv"), grid)
    print(f"{len(results)} runs ({len(grid)} grid points x {args.seeds} seeds), N = {sc.agents}")
    print(f"{'g_ali':>7} {'g_att':>7} {'P':>7} {'chi_P':>7} {'D (m)':>7}")
    for g in grid:
        print(f"{g['g_ali']:7.3f} {g['g_att']:7.3f} {g['mean_p_mean']:7.3f} {g['chi_p_mean']:7.3f} "
              f"{g['mean_d_mean']:7.2f}")
    print(f"wrote {out} (one row per run) and {means} (means and spreads per grid point)")
    return EXIT_OK


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("sim", help="run one scenario in the batch engine",
                       description="Run one scenario in the batch engine, print its summary, and "
                       "write the time series (.npz), a trajectory/metrics figure (.png) and the "
                       "summary (.json).")
    add_scenario_options(p, seed=True)
    p.add_argument("--out", default="out/sim", help="output directory (default out/sim)")
    p.add_argument("--record", metavar="OUT.mcap",
                   help="also write the run as the MCAP recording of its lockstep distributed run: "
                        "the channels and messages of `flockz up --record` (for analyze, replay)")
    p.set_defaults(func=cmd_sim)

    p = sub.add_parser("sweep", help="a grid over g_ali x g_att x seeds",
                       description="Run a scenario over a grid of alignment and attraction gains and "
                       "seeds, in parallel on all cores, and write a table of run summaries.")
    add_scenario_options(p)
    p.add_argument("--g-ali", type=parse_grid, metavar="GRID",
                   help="alignment gains: START:STOP:STEP (inclusive) or a comma list; "
                        "default the scenario's value")
    p.add_argument("--g-att", type=parse_grid, metavar="GRID", help="attraction gains, as --g-ali")
    p.add_argument("--seeds", type=int, default=10, help="runs per grid point (default 10)")
    p.add_argument("--seed0", type=int, default=0, help="first seed (default 0)")
    p.add_argument("--threads", type=int, help="worker threads (default: all cores)")
    add_cluster_arguments(p)
    p.add_argument("--out", default="out/sweep.csv", help="CSV table to write (default out/sweep.csv)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_sweep)
