"""Subcommands of the batch engine: ``flockz sim``, ``flockz sweep``, ``flockz bench``."""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from collections import defaultdict
from decimal import Decimal
from pathlib import Path
from typing import Any

from flockz.scenario import Scenario, ScenarioError

SCENARIO_HELP = ("a scenario TOML file, or the name of a bundled one (" +
                 ", ".join(Scenario.builtin_names()) + ")")


def load_scenario(spec: str) -> Scenario:
    """A path to a TOML file, or the name of a bundled scenario."""
    path = Path(spec)
    if path.suffix == ".toml" or path.exists():
        return Scenario.load(path)
    return Scenario.builtin(spec)


def parse_value(text: str) -> Any:
    """A parameter value as written on the command line: bool, int, float, inf or a string."""
    low = text.strip().lower()
    if low in ("true", "false"):
        return low == "true"
    if low in ("inf", "+inf", "infinity"):
        return math.inf
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def parse_grid(text: str) -> list[float]:
    """``0:0.4:0.025`` (inclusive, computed in decimal so 0.075 is 0.075) or ``0.1,0.2,0.3``."""
    if ":" in text:
        parts = text.split(":")
        if len(parts) != 3:
            raise argparse.ArgumentTypeError(f"{text!r}: a range is START:STOP:STEP")
        start, stop, step = (Decimal(p) for p in parts)
        if step <= 0:
            raise argparse.ArgumentTypeError(f"{text!r}: STEP must be > 0")
        values = []
        v = start
        while v <= stop + step / 1000:
            values.append(float(v))
            v += step
        return values
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError as e:
        raise argparse.ArgumentTypeError(f"{text!r}: {e}") from None


def apply_overrides(sc: Scenario, args: argparse.Namespace) -> Scenario:
    """Apply --agents, --duration and every --set NAME=VALUE."""
    fields: dict[str, Any] = {}
    if getattr(args, "agents", None) is not None:
        fields["agents"] = args.agents
    if getattr(args, "duration", None) is not None:
        fields["duration"] = args.duration
    if fields:
        sc = sc.replace(**fields)
    params: dict[str, Any] = {}
    for item in getattr(args, "set", None) or []:
        if "=" not in item:
            raise ScenarioError(f"--set {item!r}: write NAME=VALUE, e.g. --set g_ali=0.1")
        name, value = item.split("=", 1)
        params[name.strip()] = parse_value(value)
    return sc.with_params(**params) if params else sc


def add_scenario_options(p: argparse.ArgumentParser, default: str | None = "paper-sim", *,
                         seed: bool = False) -> None:
    """The scenario and its overrides (read back by :func:`load_scenario` and
    :func:`apply_overrides`), shared by every command that runs one; ``seed`` adds ``--seed``."""
    p.add_argument("scenario", nargs="?" if default else None, default=default, help=SCENARIO_HELP +
                   (f"; default {default}" if default else ""))
    p.add_argument("--agents", type=int, help="number of agents N (overrides the scenario)")
    p.add_argument("--duration", type=float, help="run length in seconds (overrides the scenario)")
    p.add_argument("--set", action="append", metavar="NAME=VALUE",
                   help="override a model parameter, e.g. --set g_ali=0.1 --set arena=false "
                        "(repeatable; names as in MODEL.md section 8)")
    if seed:
        p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")


def format_summary(summary: dict[str, Any]) -> str:
    labels = {
        "mean_p": "mean polarization P", "std_p": "std of P", "chi_p": "fluctuations chi_P",
        "mean_d": "mean dispersion D (m)", "mean_dmin": "mean d_min (m)",
        "min_dmin": "smallest d_min (m)", "collisions": "collision ticks (d_min < d_col)",
        "mean_milling": "mean milling M", "samples": "samples after T_skip",
    }
    width = max(len(v) for v in labels.values())
    lines = []
    for key, label in labels.items():
        value = summary[key]
        text = f"{value:.4f}" if isinstance(value, float) else str(value)
        lines.append(f"  {label:<{width}}  {text}")
    return "\n".join(lines)


def cmd_sim(args: argparse.Namespace) -> int:
    from flockz.batch import simulate
    from flockz.figures import plot_run

    try:
        sc = apply_overrides(load_scenario(args.scenario), args)
    except (ScenarioError, FileNotFoundError) as e:
        print(f"flockz sim: {e}", file=sys.stderr)
        return 2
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
        from flockz.runlog import batch_to_mcap

        try:
            Path(args.record).parent.mkdir(parents=True, exist_ok=True)
            log = batch_to_mcap(result, args.record)
        except OSError as e:
            print(f"flockz sim: cannot write the recording {args.record}: {e}", file=sys.stderr)
            return 1
        print(f"wrote {log} (the recording of the lockstep run)")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from flockz.batch import summary_table, sweep

    try:
        sc = apply_overrides(load_scenario(args.scenario), args)
        axes = {"g_ali": args.g_ali or [sc.params["g_ali"]], "g_att": args.g_att or [sc.params["g_att"]]}
        results = sweep(sc, axes, seeds=range(args.seed0, args.seed0 + args.seeds),
                        threads=args.threads, progress=not args.no_progress)
    except ScenarioError as e:
        print(f"flockz sweep: {e}", file=sys.stderr)
        return 2
    rows = summary_table(results)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with out.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    groups: dict[tuple[float, float], list[dict[str, Any]]] = defaultdict(list)
    for r in rows:
        groups[(r["g_ali"], r["g_att"])].append(r)
    means = out.with_name(out.stem + "-means.csv")
    keys = ("mean_p", "chi_p", "mean_d", "mean_dmin", "collisions")
    with means.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["g_ali", "g_att", "runs"] + [f"{k}_mean" for k in keys] + [f"{k}_std" for k in keys])
        for (a, b), rs in sorted(groups.items()):
            vals = {k: [float(r[k]) for r in rs] for k in keys}
            mean = {k: sum(v) / len(v) for k, v in vals.items()}
            std = {k: math.sqrt(sum((x - mean[k]) ** 2 for x in v) / len(v)) for k, v in vals.items()}
            w.writerow([a, b, len(rs)] + [mean[k] for k in keys] + [std[k] for k in keys])
    print(f"{len(results)} runs ({len(groups)} grid points x {args.seeds} seeds), N = {sc.agents}")
    print(f"{'g_ali':>7} {'g_att':>7} {'P':>7} {'chi_P':>7} {'D (m)':>7}")
    for (a, b), rs in sorted(groups.items()):
        n = len(rs)
        print(f"{a:7.3f} {b:7.3f} {sum(r['mean_p'] for r in rs) / n:7.3f} "
              f"{sum(r['chi_p'] for r in rs) / n:7.3f} {sum(r['mean_d'] for r in rs) / n:7.2f}")
    print(f"wrote {out} (one row per run) and {means} (means and spreads per grid point)")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from flockz import bench

    result = bench.run(campaign_too=args.campaign, quick=args.quick)
    print(bench.report(result))
    if args.distributed:
        from flockz.distributed_bench import format_report, run_distributed_bench

        print(format_report(run_distributed_bench(quick=args.quick)))
    if args.json:
        payload = {"machine": result["machine"],
                   "figures": [f.__dict__ for f in result["figures"]]}
        Path(args.json).write_text(json.dumps(payload, indent=2) + "\n")
    return 0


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
    p.add_argument("--out", default="out/sweep.csv", help="CSV table to write (default out/sweep.csv)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser("bench", help="measure the engine's speed",
                       description="Measure agent-steps per second, the cost of a pair interaction, "
                       "scaling with N at finite range, and optionally the paper's whole campaign or "
                       "the distributed runtime. Prints the figures and the machine.")
    p.add_argument("--campaign", action="store_true",
                   help="also time the paper's whole simulation campaign (MODEL.md section 8)")
    p.add_argument("--distributed", action="store_true",
                   help="also measure the distributed runtime (agent processes over Zenoh)")
    p.add_argument("--quick", action="store_true", help="shorter runs (a smoke test, noisier figures)")
    p.add_argument("--json", metavar="PATH", help="also write the figures as JSON")
    p.set_defaults(func=cmd_bench)
