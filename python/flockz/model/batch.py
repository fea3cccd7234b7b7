"""The batch engine from Python: one run (:func:`simulate`) or many in parallel (:func:`sweep`).

Both hand the scenario to the Rust engine as JSON and get numpy arrays back; the GIL is released
while Rust works, and a sweep spreads its runs over all cores with rayon. Results never depend on
the thread count (docs/model.md section 6: every random draw is counter-based). Where the runs of
a sweep execute is a :class:`Runner`: in this process (:class:`LocalRunner`, the default) or on a
cluster (``flockz.cluster``), chosen per call or with :func:`use_runner`.
"""

from __future__ import annotations

import contextlib
import contextvars
import itertools
import json
import math
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from flockz import _core
from flockz.model.scenario import Scenario

#: Time-series arrays a run may carry, with their meaning (shapes: T rows, N agents, k neighbours).
SERIES: dict[str, str] = {
    "t": "(T,) time of each recorded control tick, s",
    "pos": "(T, N, 3) true positions, m",
    "vel": "(T, N, 3) velocities over ground, m/s",
    "phi_r": "(T, N) course references, rad",
    "neighbours": "(T, N, k) ids of the chosen neighbours, -1 = none",
    "P": "(T,) polarization",
    "D": "(T,) dispersion, m",
    "dmin": "(T,) minimum 3D distance between two agents, m",
    "milling": "(T,) milling parameter",
    "intruder_pos": "(T, 3) intruder position, NaN when none is in flight, m",
    "intruder_approach": "(T,) index of the approach in flight, -1 when none",
    "g_ali": "(T,) alignment gain in force",
    "g_att": "(T,) attraction gain in force",
    # With simulate(..., messages=True): what the processes of the distributed run would publish
    # (see flockz.logs.runlog.batch_to_mcap); the last row, which nobody answers, has no answers.
    "telemetry": "(T, N, 7) telemetry [x, y, z, vx, vy, vz, phi_r] the agents read (GPS positions)",
    "intruder_tracks": "(T, K, 7) intruder tracks [x, y, z, vx, vy, vz, active] as the sim publishes them",
    "commands": "(T, N, 3) commands [omega, v_cmd, vz_cmd], NaN on the last row",
    "broadcast_seq": "(T,) sequence number of the tick's state broadcasts, -1 when none",
    "influences": "(T, N, k) influence of each chosen neighbour, NaN = none",
    "links": "(T, N, N, 3) [delivered, dropped, late] of the link from j into i, -1 = no link",
}


@dataclass(frozen=True)
class RunResult:
    """One finished run: its scenario, seed, summary and whatever time series were kept."""

    scenario: Scenario
    seed: int
    summary: dict[str, float]
    series: dict[str, np.ndarray] = field(repr=False)

    def __getattr__(self, name: str) -> np.ndarray:
        series = object.__getattribute__(self, "series")
        if name in series:
            return series[name]
        raise AttributeError(f"RunResult has no series {name!r}; it has {sorted(series)}")

    def save(self, path: str | Path) -> Path:
        """Write the series, summary and scenario to one ``.npz`` file."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, Any] = {
            **self.series,
            "summary_json": np.array(json.dumps(self.summary)),
            "scenario_toml": np.array(self.scenario.to_toml()),
            "seed": np.array(self.seed),
        }
        np.savez_compressed(path, **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> RunResult:
        """Read a file written by :meth:`save`."""
        with np.load(path, allow_pickle=False) as z:
            series = {k: z[k] for k in z.files if k in SERIES}
            return cls(
                scenario=Scenario.from_toml(str(z["scenario_toml"]), source=str(path)),
                seed=int(z["seed"]),
                summary=json.loads(str(z["summary_json"])),
                series=series,
            )


def _result(scenario: Scenario, seed: int, raw: Mapping[str, Any]) -> RunResult:
    series = {k: v for k, v in raw.items() if k != "summary"}
    return RunResult(scenario=scenario, seed=seed, summary=dict(raw["summary"]), series=series)


def simulate(scenario: Scenario | str, seed: int = 0, *, states: bool = True,
             metrics: bool = True, messages: bool = False) -> RunResult:
    """Run one scenario (a :class:`Scenario` or the name of a bundled one) with one seed.

    ``messages`` also keeps what the processes of the distributed run would publish (the
    telemetry, intruder tracks, commands, broadcasts, influences and link counters of
    :data:`SERIES`), for :func:`flockz.logs.runlog.batch_to_mcap`; the trajectories are the same.
    """
    sc = Scenario.builtin(scenario) if isinstance(scenario, str) else scenario
    raw = _core.simulate(sc.to_json(), int(seed), states=states, metrics=metrics, messages=messages)
    return _result(sc, int(seed), raw)


def grid(axes: Mapping[str, Sequence[float]]) -> list[dict[str, float]]:
    """Every combination of the axes' values, the last axis varying fastest."""
    names = list(axes)
    return [dict(zip(names, values, strict=True))
            for values in itertools.product(*(axes[n] for n in names))]


#: One run of a sweep: a scenario and a seed.
Job = tuple[Scenario, int]
#: Keeps what a caller needs of one finished run (a module-level function, so that it travels to
#: cluster workers, where it runs next to the engine and only its output crosses the network).
Reduce = Callable[[RunResult], RunResult]
#: Told the number of runs finished so far.
Progress = Callable[[int], None]

#: Bytes of time series per chunk of a local sweep with a ``reduce`` (two chunks are in memory at once).
LOCAL_CHUNK_BYTES = 1024 * 2**20


@runtime_checkable
class Runner(Protocol):
    """Where the runs of a sweep execute. ``run`` returns one result per job, in job order, each
    the same bits whatever runner computed it."""

    def run(self, jobs: Sequence[Job], *, series: bool = False, reduce: Reduce | None = None,
            progress: Progress | None = None) -> list[RunResult]: ...


def series_bytes(scenario: Scenario) -> int:
    """An upper estimate of the bytes of time series one run of ``scenario`` returns."""
    p = scenario.params
    rows = int(scenario.duration / (float(p["dt_c"]) * max(1, scenario.record_every))) + 2
    per_row = scenario.agents * (3 + 3 + 1 + int(p["k"])) + 16
    return rows * per_row * 8


def runs_together(agents: int) -> int:
    """How many runs of swarms of ``agents`` the engine computes at once on one thread: side by
    side (one to a SIMD lane) up to its limit, one at a time beyond."""
    return _core.SIDE_BY_SIDE_RUNS if agents <= _core.SIDE_BY_SIDE_MAX_AGENTS else 1


def engine_cost(scenario: Scenario, *, series: bool = False, repeats: int = 2) -> float:
    """Measured one-thread engine seconds per simulated second of one run of ``scenario``, as a
    sweep computes it: a group of ``runs_together`` runs (seeds 0, 1, ...) on one thread in this
    process, the best of ``repeats``, its time shared among them."""
    group = runs_together(scenario.agents)
    jobs = [(scenario, seed) for seed in range(group)]
    best = math.inf
    for _ in range(repeats):
        start = time.perf_counter()
        run_jobs(jobs, threads=1, series=series)
        best = min(best, time.perf_counter() - start)
    return best / (group * scenario.duration)


def run_jobs(jobs: Sequence[Job], *, threads: int | None = None, series: bool = False,
             reduce: Reduce | None = None, progress: Progress | None = None) -> list[RunResult]:
    """Run ``jobs`` with the engine in this process on ``threads`` threads (None: all cores).

    With ``reduce`` (and ``series``) the jobs run in chunks of at most :data:`LOCAL_CHUNK_BYTES`
    of series, and each chunk is reduced while the engine runs the next one (the engine releases
    the GIL). Neither the chunking nor the overlap changes a result.
    """
    if not jobs:
        return []
    size = len(jobs)
    if reduce is not None and series:
        size = max(1, min(size, LOCAL_CHUNK_BYTES // max(series_bytes(j[0]) for j in jobs)))
    starts = list(range(0, len(jobs), size))

    def engine(start: int) -> list[RunResult]:
        chunk = jobs[start:start + size]
        cb = None
        if progress is not None:
            narrowed: Progress = progress

            def cb(done: int, base: int = start, report: Progress = narrowed) -> None:
                report(base + done)
        raw = _core.sweep([j[0].to_json() for j in chunk], [int(j[1]) for j in chunk],
                          threads=threads, states=series, metrics=series, progress=cb)
        return [_result(j[0], int(j[1]), r) for j, r in zip(chunk, raw, strict=True)]

    if reduce is None or len(starts) == 1:
        whole = [r for start in starts for r in engine(start)]
        return whole if reduce is None else [reduce(r) for r in whole]
    from concurrent.futures import ThreadPoolExecutor

    out: list[RunResult] = []
    with ThreadPoolExecutor(max_workers=1) as pool:
        pending = pool.submit(engine, starts[0])
        for nxt in [*starts[1:], None]:
            done = pending.result()
            if nxt is not None:
                pending = pool.submit(engine, nxt)
            out.extend(reduce(r) for r in done)
    return out


@dataclass(frozen=True)
class LocalRunner:
    """The engine in this process, on ``threads`` threads (None: all cores)."""

    threads: int | None = None

    def run(self, jobs: Sequence[Job], *, series: bool = False, reduce: Reduce | None = None,
            progress: Progress | None = None) -> list[RunResult]:
        return run_jobs(jobs, threads=self.threads, series=series, reduce=reduce, progress=progress)


_RUNNER: contextvars.ContextVar[Runner | None] = contextvars.ContextVar("flockz_runner", default=None)


def current_runner() -> Runner | None:
    """The runner :func:`use_runner` set, or None (sweeps run in this process)."""
    return _RUNNER.get()


@contextlib.contextmanager
def use_runner(runner: Runner | None) -> Iterator[None]:
    """Every :func:`sweep` inside the block that names no runner runs on ``runner``."""
    token = _RUNNER.set(runner)
    try:
        yield
    finally:
        _RUNNER.reset(token)


def sweep_jobs(base: Scenario | str, axes: Mapping[str, Sequence[float]] | None = None,
               seeds: Iterable[int] = range(10), *, agents: int | None = None) -> list[Job]:
    """The jobs of :func:`sweep`: every grid point (last axis fastest), every seed within it."""
    sc = Scenario.builtin(base) if isinstance(base, str) else base
    if agents is not None:
        sc = sc.replace(agents=agents)
    points = grid(axes or {})
    seed_list = [int(s) for s in seeds]
    jobs: list[Job] = []
    for point in points:
        at = sc.with_params(**point) if point else sc
        jobs.extend((at, s) for s in seed_list)
    return jobs


def sweep(base: Scenario | str, axes: Mapping[str, Sequence[float]] | None = None,
          seeds: Iterable[int] = range(10), *, agents: int | None = None,
          threads: int | None = None, series: bool = False,
          progress: bool | Callable[[int, int], None] = True, runner: Runner | None = None,
          reduce: Reduce | None = None) -> list[RunResult]:
    """Run ``base`` for every point of the parameter grid ``axes`` and every seed, in parallel.

    Each result's scenario holds its grid point; summaries come back always, the time series only
    with ``series=True`` (a phase diagram needs only the summaries). ``progress`` shows a tqdm bar
    (with its estimate of the time left) or calls ``progress(done, total)``. ``runner`` says where
    the runs execute (default: the one :func:`use_runner` set, else this process on ``threads``
    threads); ``reduce`` is applied to every run where it ran (see :data:`Reduce`).
    """
    jobs = sweep_jobs(base, axes, seeds, agents=agents)
    where: Runner = runner or current_runner() or LocalRunner(threads)
    total = len(jobs)
    callback: Progress | None = None
    bar = None
    if progress is True:
        from tqdm import tqdm

        name = jobs[0][0].name if jobs else str(base)
        bar = tqdm(total=total, unit="run", desc=f"sweep {name}", leave=False)

        def callback(done: int) -> None:
            bar.update(done - bar.n)
    elif callable(progress):
        user = progress

        def callback(done: int) -> None:
            user(done, total)
    try:
        return where.run(jobs, series=series, reduce=reduce, progress=callback)
    finally:
        if bar is not None:
            bar.close()


def summary_table(results: Sequence[RunResult], columns: Sequence[str] = ("g_ali", "g_att")
                  ) -> list[dict[str, Any]]:
    """One row per run: the scenario parameters named in ``columns``, the seed and the summary."""
    rows = []
    for r in results:
        row: dict[str, Any] = {c: r.scenario.params[c] for c in columns}
        row["agents"] = r.scenario.agents
        row["seed"] = r.seed
        row.update({k: v for k, v in r.summary.items() if k not in ("agents", "seed")})
        rows.append(row)
    return rows


def format_summary(summary: Mapping[str, Any]) -> str:
    """A run summary as the commands print it, one labelled line per figure."""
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
