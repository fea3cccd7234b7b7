"""``flockz bench --cluster``: sweeps through Dask on this machine, against in-process, same run.

A real loopback cluster (``dask scheduler`` and two one-thread ``dask worker`` processes) runs the
2000-run transect; the in-process sweep on both cores runs it in between, repeat by repeat, so
both see the same load; the results are checked bit-identical. Then the finite-size campaign's
wall time for W one-thread workers, estimated from per-run costs measured here (as a sweep runs
them: side by side where they fit) and the stages (pilot and main sweeps per N) the campaign in
``out/experiments/finite-size`` ran. Nothing here asserts a speed (docs/performance.md keeps the
record).
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from flockz import _core
from flockz.cluster import ClusterRunner
from flockz.cluster.loopback import LoopbackCluster
from flockz.model.batch import engine_cost, runs_together, sweep
from flockz.model.grids import TRANSECT_G_ALI, same_density_r_init
from flockz.model.scenario import Scenario
from flockz.model.table import read_csv


def transect_base() -> Scenario:
    return Scenario.from_preset("paper-sim", agents=10, duration=300.0, g_att=0.5, arena=True)


def transect_vs_local(seeds: int = 125, repeats: int = 3, workers: int = 2) -> dict[str, Any]:
    """Wall times of the transect (16 g_ali x ``seeds``) in-process and through Dask."""
    base = transect_base()
    axes = {"g_ali": TRANSECT_G_ALI}
    local_t: list[float] = []
    dask_t: list[float] = []
    identical = True
    with LoopbackCluster(workers=workers, nthreads=1) as c, ClusterRunner(c.address) as runner:
        sweep(base, axes, range(10_000, 10_004), progress=False, runner=runner)  # workers import
        for k in range(repeats):
            # Other seeds every repeat: a chunk Dask still holds from the last one is not reused.
            seed_range = range(k * seeds, (k + 1) * seeds)
            start = time.perf_counter()
            local = sweep(base, axes, seed_range, progress=False)
            local_t.append(time.perf_counter() - start)
            start = time.perf_counter()
            remote = sweep(base, axes, seed_range, progress=False, runner=runner)
            dask_t.append(time.perf_counter() - start)
            identical &= all(a.summary == b.summary for a, b in zip(local, remote, strict=True))
        chunks = len(runner.last_chunks)
    runs = len(TRANSECT_G_ALI) * seeds
    return {"runs": runs, "workers": workers, "chunks": chunks, "local_s": local_t, "dask_s": dask_t,
            "ratio_best": min(dask_t) / min(local_t),
            "ratio_median": statistics.median(dask_t) / statistics.median(local_t),
            "identical": identical}


def per_run_cost(n: int, probe_s: float = 30.0) -> float:
    """One-thread engine seconds per simulated second of a finite-size run of ``n`` agents, as a
    sweep runs it (``engine_cost``: a group side by side where they fit)."""
    return engine_cost(Scenario.from_preset("paper-sim", agents=n, duration=probe_s, g_att=0.5, g_ali=0.1,
                                            arena=False, r_init=same_density_r_init(n)))


def campaign_estimate(root: Path, workers: Sequence[int] = (1, 2, 8, 32, 128),
                      extra_sizes: Sequence[int] = (640,)) -> dict[str, Any] | None:
    """The finite-size campaign's wall time for W one-thread workers, from its stages (each a
    sweep: the pilot lengths tried, then the remaining seeds) and per-run costs measured now.

    A stage on W workers takes max(work / W, its longest group of runs computed together,
    ``runs_together``); stages run one after another. The ``extra_sizes`` are priced as the
    largest size was run (its seeds and length)."""
    if not (root / "finite_size_equilibration.csv").is_file() or \
            not (root / "finite_size_points.csv").is_file():
        return None
    log = read_csv(root / "finite_size_equilibration.csv")
    points = read_csv(root / "finite_size_points.csv")
    g_count = len({r["g_ali"] for r in points})
    stages: list[tuple[int, int, float]] = []  # (N, runs, duration)
    for r in log:
        n, seeds, duration = int(r["agents"]), int(r["seeds"]), float(r["duration"])
        if r["stage"] == "pilot":
            stages.append((n, seeds * g_count, duration))
    finals = {int(r["agents"]): r for r in log if r["stage"] == "all runs"}
    pilots = {}
    for r in log:
        if r["stage"] == "pilot":
            pilots[int(r["agents"])] = int(r["seeds"])
    for n, r in finals.items():
        rest = int(r["seeds"]) - pilots.get(n, 0)
        if rest > 0:
            stages.append((n, rest * g_count, float(r["duration"])))
    largest = max(finals)
    for extra in extra_sizes:
        lr = finals[largest]
        stages.append((extra, int(lr["seeds"]) * g_count, float(lr["duration"])))
    costs = {n: per_run_cost(n) for n in sorted({s[0] for s in stages})}
    out: dict[str, Any] = {"costs": costs, "g_count": g_count, "extra_sizes": list(extra_sizes),
                           "stages": stages}
    for label, include in (("as run", lambda n: n not in extra_sizes), ("with extra", lambda n: True)):
        work = sum(runs * dur * costs[n] for n, runs, dur in stages if include(n))
        # A stage lasts at least as long as its longest group of runs computed together.
        out[label] = {"cpu_s": work,
                      "wall_s": {w: sum(max(runs / w, min(runs, runs_together(n))) * dur * costs[n]
                                        for n, runs, dur in stages if include(n)) for w in workers}}
    return out


def run_cluster_bench(quick: bool = False, root: Path = Path("out/experiments/finite-size")
                      ) -> dict[str, Any]:
    result: dict[str, Any] = {"transect": transect_vs_local(seeds=25 if quick else 125,
                                                            repeats=1 if quick else 3)}
    result["campaign"] = campaign_estimate(root)
    meta = root / "meta.json"
    if meta.is_file():
        import json

        result["campaign_meta"] = json.loads(meta.read_text())
    return result


def format_report(r: dict[str, Any]) -> str:
    t = r["transect"]
    lines = [f"  transect through Dask: {t['runs']} runs, scheduler + {t['workers']} one-thread workers "
             f"on loopback, {t['chunks']} chunks; results bit-identical to in-process: {t['identical']}",
             "    in-process (both cores) s: " + ", ".join(f"{x:.2f}" for x in t["local_s"]),
             "    through Dask s:            " + ", ".join(f"{x:.2f}" for x in t["dask_s"]),
             f"    Dask / in-process: best {t['ratio_best']:.3f}, median {t['ratio_median']:.3f} "
             "(goal: within 1.15)"]
    m = r.get("campaign_meta")
    if m:
        lines.append(f"  finite-size campaign as run here: {m['runs']} runs, wall {m['wall_time_s']:.0f} s "
                     f"on {m.get('ran_on', 'this process')}, N = {m['agents']}, lengths {m['durations']}")
    c = r.get("campaign")
    if c:
        lines.append("  per-run cost measured now (one thread, engine s per simulated s; runs of up to "
                     f"{_core.SIDE_BY_SIDE_MAX_AGENTS} agents {_core.SIDE_BY_SIDE_RUNS} side by side): "
                     + ", ".join(f"N={n}: {v:.3g}" for n, v in c["costs"].items()))
        for label in ("as run", "with extra"):
            e = c[label]
            what = "the campaign as run" if label == "as run" else \
                f"with N = {', '.join(map(str, c['extra_sizes']))} added"
            lines.append(f"  estimate, {what}: {e['cpu_s']:.0f} engine-s; wall for W one-thread "
                         "workers: " + ", ".join(f"W={w}: {s / 60:.1f} min" for w, s in e["wall_s"].items()))
    else:
        lines.append("  no finite-size campaign in out/experiments/finite-size: run "
                     "`flockz experiment finite-size` for the W-worker estimate")
    return "\n".join(lines)
