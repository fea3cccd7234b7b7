"""``flockz bench``: the engine's speed, measured and printed with the machine it ran on.

Figures are measurements of this run, never constants: agent-steps per second on one core,
the cost of one pair interaction, how the cost per agent-step scales with N when the range is
finite, what a point of a comms study costs beside perfect links, and (``--campaign``) the wall
time of the paper's whole simulation campaign (docs/model.md section 8). Benchmarks are not
tests: nothing here asserts a speed.
"""

from __future__ import annotations

import functools
import json
import os
import platform
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from flockz import __version__, _core
from flockz.model.grids import PHASE_G_ALI, PHASE_G_ATT, TRANSECT_G_ALI, same_density_r_init
from flockz.model.scenario import DEFAULTS


def machine() -> dict[str, Any]:
    """What the figures were measured on."""
    cpu = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "flockz": __version__,
        "load_average": os.getloadavg() if hasattr(os, "getloadavg") else None,
        "lane_loops": lane_loops(),
    }


def lane_loops() -> str:
    """Which compiled copy of the fast path's lane loops runs here (docs/engine.md)."""
    copies, one_run_from, side_by_side_from = _core.lane_copies()
    if one_run_from and len(copies) > 1:
        return (f"{copies[0]} from {one_run_from} lanes (runs side by side: from a diagonal of "
                f"{side_by_side_from}), {copies[1]} below")
    return copies[0]


def _scenario_json(agents: int, duration: float, **params: Any) -> str:
    p: dict[str, Any] = dict(DEFAULTS)
    p.update(params)
    if p.get("r_comm") == float("inf"):
        p["r_comm"] = None
    return json.dumps({"agents": agents, "duration": duration, "params": p})


def _best_of(repeats: int, fn: Callable[[], float]) -> tuple[float, float]:
    """(best, median) of ``repeats`` timings: the best is the least disturbed by other load."""
    times = [fn() for _ in range(repeats)]
    return min(times), statistics.median(times)


def _time_simulate(scenario_json: str, seed: int = 1) -> float:
    start = time.perf_counter()
    _core.simulate(scenario_json, seed, states=False, metrics=False)
    return time.perf_counter() - start


def verdict(met: bool) -> str:
    """How every benchmark words whether a goal is met."""
    return "met" if met else "not met"


@dataclass
class Figure:
    name: str
    value: float
    unit: str
    note: str = ""

    def line(self) -> str:
        note = f"  ({self.note})" if self.note else ""
        return f"  {self.name:<58} {self.value:>12.4g} {self.unit}{note}"


def agent_steps(repeats: int = 3, duration: float = 1000.0) -> list[Figure]:
    """N = 10, k = 2, control and physics at 20 Hz, no arena, one core: the fast pair path, the
    straightforward one, and four runs side by side as a sweep runs them, timed interleaved in
    this run (best of ``repeats``)."""
    fast, reference, side = [], [], []
    for _ in range(repeats):
        fast.append(_core.agent_steps_per_s(10, duration))
        reference.append(_core.agent_steps_per_s(10, duration, True))
        side.append(_core.agent_steps_per_s(10, duration, side_by_side=True))
    best, ref, four = max(fast), max(reference), max(side)
    return [
        Figure("agent-steps/s, N=10, k=2, 20 Hz, no arena, 1 core", best, "steps/s",
               f"median of {repeats}: {statistics.median(fast):.3g}"),
        Figure("  the same, straightforward pair path", ref, "steps/s",
               f"fast / straightforward = {best / ref:.2f}; the engine goal >= 3 in one run: "
               + verdict(best / ref >= 3)),
        Figure("  the same, four runs side by side (a sweep)", four, "steps/s",
               f"side by side / one run = {four / best:.2f}; / straightforward = {four / ref:.2f}; "
               f"the engine goal >= 3 side by side: {verdict(four / ref >= 3)}"),
    ]


def pair_costs(sizes: tuple[int, ...] = (10, 20, 100, 1000)) -> list[Figure]:
    """ns per pair interaction inside the decision function (every agent sees all others), the
    fast pair path beside the straightforward one, interleaved in this run; then per directed
    pair inside the whole-swarm decision of the batch engine's perfect-link path, where each
    pair's shared part serves both directions."""
    out = []
    for n in sizes:
        reps = max(3, 2_000_000 // (n * n))
        fast, reference = [], []
        for _ in range(3):
            fast.append(_core.pair_interaction_ns(n, reps))
            reference.append(_core.pair_interaction_ns_reference(n, reps))
        goal = f"; the engine goal <= 12 ns: {verdict(min(fast) <= 12)}" if n in (10, 20) else ""
        out.append(Figure(f"pair interaction, N={n}", min(fast), "ns/pair",
                          f"straightforward {min(reference):.3g} ns, ratio {min(reference) / min(fast):.2f}"
                          + goal))
        fast, reference = [], []
        for _ in range(3):
            fast.append(_core.swarm_pair_ns(n, reps))
            reference.append(_core.swarm_pair_ns(n, reps, True))
        out.append(Figure("  the same inside the whole-swarm decision", min(fast), "ns/pair",
                          f"straightforward {min(reference):.3g} ns, ratio {min(reference) / min(fast):.2f}"))
    return out


def range_scaling(sizes: tuple[int, ...] = (100, 1000, 10_000), r_comm: float = 5.0,
                  duration: float = 10.0) -> list[Figure]:
    """Cost per agent-step with a finite range: a grid keeps it flat in N.

    The initial disc grows with N so that the density (and so the number of peers within range)
    stays the same; 20 Hz control and physics, no arena.
    """
    out = []
    rates = {}
    for n in sizes:
        r_init = 1.2 * (n ** 0.5)
        sc = _scenario_json(n, duration, arena=False, dt_c=0.05, h=0.05, t_share=0.05,
                            r_comm=r_comm, r_init=r_init)
        steps = n * round(duration / 0.05)
        best, _ = _best_of(1 if n >= 10_000 else 2, functools.partial(_time_simulate, sc))
        rates[n] = steps / best
        out.append(Figure(f"agent-steps/s, R_comm={r_comm:g} m, N={n}", rates[n], "steps/s"))
    if 100 in rates and max(sizes) > 100:
        big = max(sizes)
        out.append(Figure(f"rate(N={big}) / rate(N=100)", rates[big] / rates[100], "",
                          "asked >= 0.1"))
    return out


#: A point of ``flockz study comms``: latency 0.2 s and Bernoulli loss 0.1 on every link.
COMMS_POINT: dict[str, Any] = {"l0": 0.2, "p_loss": 0.1, "loss_model": "bernoulli"}


def comms_point(runs: int = 64, repeats: int = 3) -> list[Figure]:
    """A point of ``flockz study comms``: paper-sim (N = 10, 300 s, control at 2 Hz) through
    :data:`COMMS_POINT`'s links, where every agent's brain runs (its receiver, the link model's
    draws and queues, its own decision), ``runs`` seeds on one thread as a sweep runs them;
    beside the same runs over perfect links, interleaved in this run (best of ``repeats``)."""
    agents, duration = 10, 300.0
    lossy = [_scenario_json(agents, duration, **COMMS_POINT)] * runs
    perfect = [_scenario_json(agents, duration)] * runs
    seeds = list(range(runs))

    def timed(scs: list[str]) -> float:
        start = time.perf_counter()
        _core.sweep(scs, seeds, threads=1, states=False, metrics=True)
        return time.perf_counter() - start

    through, ideal = [], []
    for _ in range(repeats):
        through.append(timed(lossy))
        ideal.append(timed(perfect))
    steps = runs * agents * round(duration / float(DEFAULTS["dt_c"]))
    rate, base = steps / min(through), steps / min(ideal)
    return [
        Figure("agent-steps/s, a comms point, L0=0.2 s, loss 0.1, 1 core", rate, "steps/s",
               f"{runs} runs of paper-sim, N=10, 300 s, as a sweep runs them"),
        Figure("  the same runs over perfect links", base, "steps/s",
               f"through the links / perfect = {rate / base:.2f}"),
    ]


def campaign_jobs() -> list[tuple[str, list[str], list[int]]]:
    """The paper's simulation campaign, docs/model.md section 8, as (label, scenarios, seeds)."""
    jobs: list[tuple[str, list[str], list[int]]] = []
    for n in (10, 20):
        scs, seeds = [], []
        for a in PHASE_G_ALI:
            for b in PHASE_G_ATT:
                for s in range(10):
                    scs.append(_scenario_json(n, 300.0, arena=False, g_ali=a, g_att=b,
                                              r_init=5.0 if n <= 20 else 1.2 * n ** 0.5))
                    seeds.append(s)
        jobs.append((f"phase diagram N={n}: 17 x 13 x 10 runs x 300 s", scs, seeds))
    for label, intruder in (("baseline", None), ("intruder", True)):
        scs, seeds = [], []
        for a in TRANSECT_G_ALI:
            for s in range(100):
                d = json.loads(_scenario_json(10, 300.0, g_ali=a, g_att=0.5))
                if intruder:
                    d["intruder"] = {"start": 60.0, "attack_angles": [0.0], "approaches": 0}
                scs.append(json.dumps(d))
                seeds.append(s)
        jobs.append((f"transect {label}: 16 x 100 runs x 300 s", scs, seeds))
    scs, seeds = [], []
    for angle in range(0, 360, 45):
        for a in TRANSECT_G_ALI:
            # 200 approaches at 100 s each: about 30 s of flight through the swarm, 70 s pause.
            d = json.loads(_scenario_json(10, 60.0 + 200 * 100.0, g_ali=a, g_att=0.5, t_pause=70.0))
            d["intruder"] = {"start": 60.0, "attack_angles": [angle * 3.141592653589793 / 180],
                             "approaches": 200}
            scs.append(json.dumps(d))
            seeds.append(angle)
    jobs.append(("intruder campaign: 8 angles x 16 g_ali x 200 approaches x 100 s", scs, seeds))
    return jobs


def campaign(threads: int | None = None, progress: bool = True) -> list[Figure]:
    """Wall time of the whole campaign, run on all cores (summaries and metric series kept), as
    sweeps run it (four runs side by side); then, job by job in the same run, every run alone."""
    out = []
    total = 0.0
    alone = 0.0
    for label, scs, seeds in campaign_jobs():
        bar = None
        cb = None
        if progress:
            from tqdm import tqdm

            # disable=None: no bar when stderr is not a terminal (a log file gets only the figures).
            bar = tqdm(total=len(scs), unit="run", desc=label[:40], leave=False, disable=None)

            def cb(done: int, bar: Any = bar) -> None:
                bar.update(done - bar.n)
        start = time.perf_counter()
        _core.sweep(scs, seeds, threads=threads, states=False, metrics=True, progress=cb)
        elapsed = time.perf_counter() - start
        if bar is not None:
            bar.close()
        start = time.perf_counter()
        _core.sweep(scs, seeds, threads=threads, states=False, metrics=True, side_by_side=False)
        one_by_one = time.perf_counter() - start
        total += elapsed
        alone += one_by_one
        out.append(Figure(label, elapsed, "s",
                          f"{len(scs)} runs; every run alone {one_by_one:.3g} s"))
    out.append(Figure("whole campaign (docs/model.md section 8)", total, "s",
                      f"asked < 120 s: {verdict(total < 120)}; the engine goal < 12 s: "
                      + verdict(total < 12)))
    out.append(Figure("  the same, every run alone", alone, "s",
                      f"alone / side by side = {alone / total:.2f}"))
    return out


def _same_bits(a: dict[str, Any], b: dict[str, Any]) -> bool:
    """Whether two runs the engine returned hold the same bits in every array and figure."""
    def text(v: Any) -> Any:
        return v.tobytes() if isinstance(v, np.ndarray) else repr(v)
    return a.keys() == b.keys() and all(text(a[k]) == text(b[k]) for k in a)


def larger_swarms(threads: int | None = None) -> list[Figure]:
    """Sweeps of the finite-size campaign's larger swarms (the g_att = 0.5 transect, unbounded,
    16 g_ali), on all cores, as sweeps run them (four side by side up to
    ``_core.SIDE_BY_SIDE_MAX_AGENTS`` agents) and, in the same run, every run alone."""
    out = []
    for n, seeds, duration in ((40, 24, 300.0), (160, 4, 100.0)):
        points = [_scenario_json(n, duration, arena=False, g_ali=g, g_att=0.5,
                                 r_init=same_density_r_init(n)) for g in TRANSECT_G_ALI]
        scs = [sc for sc in points for _ in range(seeds)]
        seed_list = list(range(seeds)) * len(points)
        start = time.perf_counter()
        side = _core.sweep(scs, seed_list, threads=threads, states=False, metrics=True)
        together = time.perf_counter() - start
        start = time.perf_counter()
        each = _core.sweep(scs, seed_list, threads=threads, states=False, metrics=True, side_by_side=False)
        alone = time.perf_counter() - start
        same = all(_same_bits(a, b) for a, b in zip(side, each, strict=True))
        out.append(Figure(f"finite-size transect N={n}: 16 x {seeds} runs x {duration:g} s", together, "s",
                          f"{len(scs)} runs; every run alone {alone:.3g} s (alone / side by side = "
                          f"{alone / together:.2f}); bit-identical: {'yes' if same else 'NO'}"))
    return out


def run(campaign_too: bool = False, quick: bool = False, engine_figures: bool = True) -> dict[str, Any]:
    """Every benchmark; returns the figures (also printed by the CLI). ``engine_figures=False``
    leaves out the default ones (agent-steps, pair cost, range scaling, a comms point), as
    ``flockz bench --peer`` does."""
    # The machine first: its load average is the one the figures started from.
    machine_before = machine()
    figures: list[Figure] = []
    if engine_figures:
        figures += agent_steps(repeats=1 if quick else 3, duration=100.0 if quick else 1000.0)
        figures += pair_costs((10, 20) if quick else (10, 20, 100, 1000))
        figures += range_scaling((100, 1000) if quick else (100, 1000, 10_000),
                                 duration=2.0 if quick else 10.0)
        figures += comms_point(runs=8 if quick else 64, repeats=1 if quick else 3)
    if campaign_too:
        figures += campaign()
        figures += larger_swarms()
    return {"machine": machine_before, "figures": figures}


def report(result: dict[str, Any]) -> str:
    m = result["machine"]
    lines = [f"flockz {m['flockz']} on {m['cpu']} ({m['cores']} cores), Python {m['python']}",
             f"  load average at start: {m['load_average']}",
             f"  fast path's lane loops: {m['lane_loops']}"]
    lines += [f.line() for f in result["figures"]]
    return "\n".join(lines)
