"""``flockz study comms``: how the swarm degrades with link latency and loss (docs/model.md section 6).

A scenario is run over a grid of fixed latencies ``L0`` and Bernoulli loss probabilities
``p_loss`` (the jitter, range and broadcast period stay as the scenario sets them), several seeds
per grid point, with the batch engine (:func:`flockz.sweep`, all cores) or, with
``distributed=True``, through the distributed runtime: one lockstep swarm of agent processes per
run, which gives the same numbers bit for bit and shows that the processes do. It writes one CSV
row per run, one per grid point (means and spreads over seeds), and a heatmap of polarization,
dispersion, minimum distance and collisions against latency and loss.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from flockz.exitcodes import EXIT_FAILED, EXIT_OK, EXIT_USAGE
from flockz.model import table
from flockz.model.scenario import Scenario, ScenarioError

#: The run summaries a comms study keeps, in table order.
METRICS: tuple[str, ...] = ("mean_p", "std_p", "chi_p", "mean_d", "mean_dmin", "min_dmin", "collisions",
                            "mean_milling")
#: The four panels of the heatmap: (summary key, aggregate over seeds, label).
PANELS: tuple[tuple[str, str, str], ...] = (
    ("mean_p", "mean", "polarization P"),
    ("mean_d", "mean", "dispersion D (m)"),
    ("min_dmin", "min", "smallest d_min (m)"),
    ("collisions", "mean", "collision ticks per run"),
)


@dataclass(frozen=True)
class StudyOutput:
    runs_csv: Path
    grid_csv: Path
    figure: Path | None
    rows: list[dict[str, Any]]
    grid: list[dict[str, Any]]
    wall_s: float


def comms_scenario(base: Scenario, latency: float, loss: float) -> Scenario:
    """``base`` with a fixed latency ``L0 = latency`` and Bernoulli loss ``p_loss = loss``."""
    return base.with_params(l0=latency, p_loss=loss, loss_model="bernoulli")


def _batch_runs(base: Scenario, latencies: Sequence[float], losses: Sequence[float], seeds: Sequence[int],
                threads: int | None, progress: bool) -> list[tuple[float, float, int, dict[str, Any]]]:
    from flockz.model.batch import sweep

    sc = base.with_params(loss_model="bernoulli")
    results = sweep(sc, {"l0": list(latencies), "p_loss": list(losses)}, seeds=seeds, threads=threads,
                    progress=progress)
    return [(float(r.scenario.params["l0"]), float(r.scenario.params["p_loss"]), r.seed, dict(r.summary))
            for r in results]


def _distributed_runs(base: Scenario, latencies: Sequence[float], losses: Sequence[float],
                      seeds: Sequence[int], workdir: Path, progress: bool
                      ) -> list[tuple[float, float, int, dict[str, Any]]]:
    from flockz.runtime.launcher import Swarm, SwarmSpec

    out = []
    total = len(latencies) * len(losses) * len(seeds)
    done = 0
    for latency in latencies:
        for loss in losses:
            sc = comms_scenario(base, latency, loss)
            for seed in seeds:
                run_dir = workdir / f"l0-{latency:g}_loss-{loss:g}_seed-{seed}"
                spec = SwarmSpec(scenario=sc, workdir=run_dir, seed=seed, clock="lockstep", status=False,
                                 timeout=max(600.0, 2.0 * sc.duration))
                with Swarm(spec) as swarm:
                    swarm.start()
                    outcome = swarm.wait()
                if outcome.result is None:
                    raise RuntimeError(f"distributed run L0 = {latency:g}, p_loss = {loss:g}, seed {seed} "
                                       f"failed: {outcome.reason}")
                out.append((latency, loss, seed, dict(outcome.result.summary)))
                done += 1
                if progress:
                    print(f"\rstudy comms (distributed): {done}/{total} runs", end="", file=sys.stderr,
                          flush=True)
    if progress:
        print(file=sys.stderr)
    return out


def heatmap(grid: Sequence[dict[str, Any]], path: Path, base: Scenario, seeds: int, engine: str) -> Path:
    """Four panels (P, D, d_min, collisions) of the grid's means against latency and loss."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from flockz.model.figures import caption

    lat = sorted({g["latency"] for g in grid})
    loss = sorted({g["loss"] for g in grid})
    fig, axes = plt.subplots(2, 2, figsize=(11, 8.5), constrained_layout=True)
    for ax, (key, agg, label) in zip(axes.flat, PANELS, strict=True):
        z = np.full((len(loss), len(lat)), np.nan)
        for g in grid:
            z[loss.index(g["loss"]), lat.index(g["latency"])] = g[f"{key}_{agg}"]
        im = ax.imshow(z, origin="lower", aspect="auto", cmap="viridis" if key != "collisions" else "magma")
        ax.set_xticks(range(len(lat)), [f"{v:g}" for v in lat])
        ax.set_yticks(range(len(loss)), [f"{v:g}" for v in loss])
        ax.set_xlabel("latency L0 (s)")
        ax.set_ylabel("loss probability p_loss")
        ax.set_title(f"{label} ({agg} over seeds)")
        for (r, c), value in np.ndenumerate(z):
            if np.isfinite(value):
                ax.text(c, r, f"{value:.3g}", ha="center", va="center", fontsize=8,
                        color="white" if value < np.nanmean(z) else "black")
        fig.colorbar(im, ax=ax, shrink=0.85)
    p = base.params
    fig.suptitle(f"{base.name}: link latency and loss (Bernoulli), g_ali = {p['g_ali']:g}, "
                 f"g_att = {p['g_att']:g}, {engine} engine\n"
                 + caption(base.agents, len(grid) * seeds, base.preset,
                           f"{seeds} seeds per cell, jitter {p['jitter']:g} s, T_share {p['t_share']:g} s"),
                 fontsize=11)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def run_comms_study(base: Scenario, latencies: Sequence[float], losses: Sequence[float],
                    seeds: Sequence[int] = range(5), *, out: str | Path = "out/study-comms",
                    distributed: bool = False, threads: int | None = None, figure: bool = True,
                    progress: bool = True) -> StudyOutput:
    """Run the grid, write ``runs.csv``, ``grid.csv`` and ``heatmap.png`` under ``out``."""
    if not latencies or not losses:
        raise ValueError("the grid needs at least one latency and one loss value")
    out = Path(out)
    started = time.perf_counter()
    seed_list = [int(s) for s in seeds]
    for latency in latencies:  # every point is checked before anything runs
        for loss in losses:
            comms_scenario(base, latency, loss)
    if distributed:
        workdir = out / "runs"
        raw = _distributed_runs(base, latencies, losses, seed_list, workdir, progress)
    else:
        raw = _batch_runs(base, latencies, losses, seed_list, threads, progress)
    rows = []
    for latency, loss, seed, summary in raw:
        row: dict[str, Any] = {"latency": latency, "loss": loss, "seed": seed, "agents": base.agents,
                               "engine": "distributed" if distributed else "batch"}
        row.update({k: summary[k] for k in METRICS})
        rows.append(row)
    grid = table.aggregate(rows, ("latency", "loss"), METRICS)
    runs_csv = table.write_csv(out / "runs.csv", rows)
    grid_csv = table.write_csv(out / "grid.csv", grid)
    fig = heatmap(grid, out / "heatmap.png", base, len(seed_list),
                  "distributed" if distributed else "batch") if figure else None
    return StudyOutput(runs_csv, grid_csv, fig, rows, grid, time.perf_counter() - started)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``flockz study comms``."""
    from flockz.cluster import add_cluster_arguments
    from flockz.model.options import add_scenario_options, parse_grid

    add_scenario_options(p, "demo")
    p.add_argument("--latency", type=parse_grid, default=[0.0, 0.25, 0.5, 1.0], metavar="GRID",
                   help="latencies L0 in s: START:STOP:STEP or a comma list (default 0,0.25,0.5,1)")
    p.add_argument("--loss", type=parse_grid, default=[0.0, 0.1, 0.3, 0.5], metavar="GRID",
                   help="loss probabilities: START:STOP:STEP or a comma list (default 0,0.1,0.3,0.5)")
    p.add_argument("--seeds", type=int, default=5, help="runs per grid point (default 5)")
    p.add_argument("--seed0", type=int, default=0, help="first seed (default 0)")
    p.add_argument("--distributed", action="store_true",
                   help="run every point through agent processes (lockstep) instead of the batch engine")
    p.add_argument("--threads", type=int, help="batch worker threads (default: all cores)")
    add_cluster_arguments(p)
    p.add_argument("--out", default="out/study-comms", help="output directory (default out/study-comms)")
    p.add_argument("--no-progress", action="store_true", help="no progress display")


def main(args: argparse.Namespace) -> int:
    """``flockz study comms``."""
    from flockz.cluster import ClusterError, on_cluster
    from flockz.model.options import scenario_from_args

    if args.cluster is not None and args.distributed:
        print("flockz study comms: --cluster runs the batch engine on a Dask cluster; it cannot be "
              "combined with --distributed (agent processes)", file=sys.stderr)
        return EXIT_USAGE
    try:
        base = scenario_from_args(args)
        with on_cluster(args.cluster, timeout=args.cluster_timeout):
            output = run_comms_study(base, args.latency, args.loss,
                                     range(args.seed0, args.seed0 + args.seeds), out=args.out,
                                     distributed=args.distributed, threads=args.threads,
                                     progress=not args.no_progress)
    except ClusterError as exc:
        print(f"flockz study comms: {exc}", file=sys.stderr)
        return EXIT_FAILED
    except (ScenarioError, ValueError, RuntimeError) as exc:
        print(f"flockz study comms: {exc}", file=sys.stderr)
        return EXIT_USAGE
    print(f"{base.name}: N = {base.agents}, {len(output.rows)} runs "
          f"({len(output.grid)} grid points x {args.seeds} seeds), "
          f"{'distributed' if args.distributed else 'batch'} engine, {output.wall_s:.1f} s")
    print(f"{'L0 (s)':>7} {'p_loss':>7} {'P':>7} {'D (m)':>7} {'min d_min':>9} {'collisions':>10}")
    for g in output.grid:
        print(f"{g['latency']:7.3g} {g['loss']:7.3g} {g['mean_p_mean']:7.3f} {g['mean_d_mean']:7.2f} "
              f"{g['min_dmin_min']:9.2f} {g['collisions_mean']:10.1f}")
    files = [output.runs_csv, output.grid_csv] + ([output.figure] if output.figure else [])
    print("wrote " + ", ".join(str(f) for f in files))
    return EXIT_OK

