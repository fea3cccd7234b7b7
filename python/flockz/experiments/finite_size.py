"""Finite-size scaling of the transition: the g_att = 0.5 transect for N = 10 ... 320 (and more).

For each N (unbounded space, initial disc scaled to keep the density of N = 10) the run length is
chosen by an equilibration rule on pilot runs (docs/model.md section 12), then the transect is run
with many seeds; each run is reduced where it ran to P moments, chi_P, an autocorrelation time and
the fragmentation of the swarm (clusters of agents closer than the linking distance). It reports,
with bootstrap intervals over seeds, the chi_P peak (position, height), the halfway and saturation
points and Binder cumulant crossings against N, and power-law fits where the data support one.

Files: ``finite_size_points.csv``, ``finite_size_runs.csv``, ``finite_size_scaling.csv`` (one row
per N), ``finite_size_fits.csv``, ``finite_size_equilibration.csv``, ``finite_size_costs.csv``,
``finite_size.png``, ``meta.json``.
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from flockz import Scenario
from flockz.experiments._common import Context, fig_caption, leave_margins, seed_text
from flockz.model import analysis
from flockz.model.batch import RunResult, current_runner, engine_cost, sweep
from flockz.model.grids import PHASE_G_ALI, same_density_r_init
from flockz.model.metrics import polarization, random_heading_polarization

DESCRIPTION = "finite-size scaling of the g_att = 0.5 transect: chi_P peak, halfway, saturation, " \
              "fragmentation and Binder cumulant against N"
SIZES: tuple[int, ...] = (10, 20, 40, 80, 160, 320)
#: Sizes added when the runs go to a cluster (``--cluster``), which has the room.
CLUSTER_SIZES: tuple[int, ...] = (640,)
QUICK_SIZES: tuple[int, ...] = (10, 20, 40)
#: Seeds per N: the small swarms are cheap and noisy, the large ones costly and self-averaging.
SEEDS: dict[int, int] = {10: 100, 20: 100, 40: 64, 80: 48, 160: 24, 320: 12, 640: 16}
QUICK_SEEDS = 4
G_ATT = 0.5
QUICK_G_ALI: tuple[float, ...] = (0.0, 0.05, 0.1, 0.2, 0.4)
#: Run length to start from (the paper's 300 s with its 60-s transient), and the longest allowed.
START_DURATION, MAX_DURATION = 300.0, 1200.0
QUICK_START, QUICK_MAX = 60.0, 240.0
#: The transient is this fraction of the run, whatever its length.
SKIP_FRACTION = 0.2
PILOT_SEEDS, QUICK_PILOT_SEEDS = 4, 2
#: Equilibration rule: half-window means agree within DRIFT_SIGMAS standard errors plus
#: DRIFT_TOL, and the kept window spans at least WINDOW_TAUS autocorrelation times.
DRIFT_SIGMAS, DRIFT_TOL, WINDOW_TAUS = 2.0, 0.02, 20.0
#: Linking distance of the clusters, m: two agents closer than this are in one cluster. The
#: attraction pulls hardest at d0_att + sqrt(d0_att^2 + l_att^2) = 8.8 m and weakens beyond, so
#: agents farther apart than 2 l_att = 10 m are no longer held together (docs/model.md section 12).
LINK_DISTANCE = 10.0
#: Frames used for the clusters: one every this many recorded ticks (5 s at 2 Hz).
FRAME_EVERY = 10
BOOT = 1000


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--sizes", type=lambda s: [int(v) for v in s.split(",")], default=None,
                        metavar="N,N,...", help="swarm sizes (default 10,20,40,80,160,320; with "
                                                "--cluster also 640)")
    parser.add_argument("--boot", type=int, default=None, help=f"bootstrap resamples (default {BOOT})")
    parser.add_argument("--max-duration", type=float, default=None,
                        help=f"longest run the equilibration rule may choose, s (default {MAX_DURATION:g})")
    parser.add_argument("--analyze-only", action="store_true", default=None,
                        help="redo the analysis, tables and figure from the runs an earlier "
                             "finite-size run saved in its output (finite_size_sizes.pickle)")


# --------------------------------------------------------------------------------------------------
# One run, reduced where it ran


def autocorrelation_time(x: np.ndarray, dt: float, c: float = 5.0) -> float:
    """Integrated autocorrelation time of ``x`` in seconds (Sokal's window: the smallest M with
    M >= c tau(M)); 0.5 dt for white noise, NaN for a constant series."""
    x = np.asarray(x, dtype=float) - np.mean(x)
    n = x.size
    var = float(x @ x) / n if n else 0.0
    if n < 4 or var <= 1e-15:
        return math.nan
    f = np.fft.rfft(x, 2 * n)
    acf = np.fft.irfft(f * np.conj(f))[:n] / (var * n)
    tau = 0.5
    for m in range(1, n):
        tau += float(acf[m])
        if m >= c * tau:
            break
    return max(tau, 0.5) * dt


def clusters(pos: np.ndarray, link: float = LINK_DISTANCE) -> np.ndarray:
    """Cluster label of each agent: connected components of the graph 'closer than ``link``'."""
    n = pos.shape[0]
    pairs = cKDTree(pos).query_pairs(link, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)) if len(pairs) \
        else coo_matrix((n, n))
    return connected_components(graph, directed=False)[1]


def fragmentation(pos: np.ndarray, vel: np.ndarray) -> tuple[float, float, float]:
    """(number of clusters, largest cluster's share of N, polarization of the largest cluster)
    of one frame."""
    labels = clusters(pos)
    counts = np.bincount(labels)
    big = int(np.argmax(counts))
    share = float(counts[big]) / pos.shape[0]
    p_big = float(polarization(vel[labels == big]))
    return float(counts.size), share, p_big


def reduce_run(r: RunResult) -> RunResult:
    """A run as the scaling needs it: moments of P, chi_P, half-window means, autocorrelation
    time and fragmentation over the kept window; no time series (they stay where the run ran)."""
    s = r.series
    t, p = s["t"], s["P"]
    n = r.scenario.agents
    keep = t + 1e-9 >= float(r.scenario.params["t_skip"])
    pk = p[keep]
    half = pk.size // 2
    dt = float(t[1] - t[0]) if t.size > 1 else 1.0
    frames = np.flatnonzero(keep)[::FRAME_EVERY]
    frag = np.array([fragmentation(s["pos"][i], s["vel"][i]) for i in frames])
    out = {
        "mean_p": float(pk.mean()), "m2": float(np.mean(pk ** 2)), "m4": float(np.mean(pk ** 4)),
        "chi_p": float(n * pk.var()), "first_half_p": float(pk[:half].mean()),
        "second_half_p": float(pk[half:].mean()), "tau_p": autocorrelation_time(pk, dt),
        "clusters": float(frag[:, 0].mean()), "largest": float(frag[:, 1].mean()),
        "p_largest": float(frag[:, 2].mean()), "mean_d": float(s["D"][keep].mean()),
        "samples": float(pk.size),
    }
    return RunResult(scenario=r.scenario, seed=r.seed, summary=out, series={})


# --------------------------------------------------------------------------------------------------
# Scenarios, costs, equilibration


def scenario(n: int, duration: float, ctx: Context | None = None) -> Scenario:
    """The transect's run for N agents: unbounded space, the initial disc of N = 10 scaled to the
    same density (r_init = 5 m sqrt(N / 10)), transient SKIP_FRACTION of the run; on the
    campaign's parameters (``ctx``'s preset and changes, :meth:`Context.rebase`) when given."""
    sc = Scenario.from_preset("paper-sim", agents=n, duration=duration, g_att=G_ATT, arena=False,
                              r_init=same_density_r_init(n)).with_params(t_skip=SKIP_FRACTION * duration)
    return ctx.rebase(sc) if ctx is not None else sc


def per_run_cost(n: int, probe_s: float = 30.0, ctx: Context | None = None) -> float:
    """Measured one-thread engine seconds of one run of ``n`` agents per simulated second, as the
    campaign's sweeps run it (``engine_cost``: a group side by side where they fit)."""
    return engine_cost(scenario(n, probe_s, ctx).with_params(g_ali=0.1), series=True)


@dataclass
class Size:
    """Every run of one N at its chosen length, as (G, S) matrices of the per-run figures."""

    n: int
    duration: float
    seeds: list[int]
    g: list[float]
    runs: dict[str, np.ndarray]  # key -> (G, S)

    def col(self, key: str) -> np.ndarray:
        return self.runs[key]


def run_size(n: int, duration: float, g: Sequence[float], seeds: Sequence[int],
             progress: bool, ctx: Context | None = None) -> Size:
    res = sweep(scenario(n, duration, ctx), {"g_ali": list(g)}, seeds, series=True,
                reduce=reduce_run, progress=progress)
    keys = list(res[0].summary)
    runs = {k: np.array([r.summary[k] for r in res], dtype=float).reshape(len(g), len(seeds))
            for k in keys}
    return Size(n=n, duration=duration, seeds=list(seeds), g=list(g), runs=runs)


def equilibration(size: Size) -> dict[str, Any]:
    """The rule's verdict on one set of runs: drift of the half-window means and window / tau."""
    d = size.col("second_half_p") - size.col("first_half_p")
    s = d.shape[1]
    drift = np.nanmean(d, axis=1)
    se = np.nanstd(d, axis=1, ddof=1) / math.sqrt(s) if s > 1 else np.full(d.shape[0], math.nan)
    bound = DRIFT_SIGMAS * np.nan_to_num(se, nan=0.0) + DRIFT_TOL
    worst = int(np.argmax(np.abs(drift) - bound))
    tau = np.nanmedian(size.col("tau_p"), axis=1)
    tau_max = float(np.nanmax(tau)) if np.isfinite(tau).any() else 0.0
    window = (1.0 - SKIP_FRACTION) * size.duration
    ok_drift = bool(np.all(np.abs(drift) <= bound))
    ok_tau = window >= WINDOW_TAUS * tau_max
    return {"agents": size.n, "duration": size.duration, "t_skip": SKIP_FRACTION * size.duration,
            "seeds": s, "worst_g_ali": size.g[worst], "worst_drift": float(drift[worst]),
            "worst_drift_bound": float(bound[worst]), "tau_max_s": tau_max,
            "window_over_tau": window / tau_max if tau_max > 0 else math.inf,
            "drift_ok": ok_drift, "tau_ok": bool(ok_tau), "equilibrated": ok_drift and bool(ok_tau)}


# --------------------------------------------------------------------------------------------------
# Observables with bootstrap over seeds


def binder(m2: np.ndarray, m4: np.ndarray) -> np.ndarray:
    """U = 1 - <P^4> / (3 <P^2>^2) per g_ali from per-run moments (G, S)."""
    a2, a4 = np.nanmean(m2, axis=1), np.nanmean(m4, axis=1)
    return 1.0 - a4 / (3.0 * a2 * a2)


def refined_peak(g: np.ndarray, chi: np.ndarray) -> tuple[float, float]:
    """(position, height) of the chi_P maximum: the vertex of the parabola through the largest
    grid value and its two neighbours (the grid value itself at an end of the transect)."""
    i = int(np.nanargmax(chi))
    if 0 < i < len(g) - 1:
        y0, y1, y2 = chi[i - 1], chi[i], chi[i + 1]
        den = y0 - 2 * y1 + y2
        if den < 0:
            step = g[i + 1] - g[i]
            off = 0.5 * (y0 - y2) / den
            return float(g[i] + off * step), float(y1 - 0.25 * (y0 - y2) * off)
    return float(g[i]), float(chi[i])


def crossing(g: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """The first g where a - b changes sign (linear interpolation), NaN if it never does."""
    d = np.asarray(a) - np.asarray(b)
    for i in range(len(g) - 1):
        if d[i] == 0:
            return float(g[i])
        if np.isfinite(d[i]) and np.isfinite(d[i + 1]) and d[i] * d[i + 1] < 0:
            return float(g[i] + d[i] * (g[i + 1] - g[i]) / (d[i] - d[i + 1]))
    return math.nan


#: The swarm holds together when its largest cluster has at least this share of the agents.
COHESIVE = 0.9


def cohesion_point(g: np.ndarray, largest: np.ndarray, level: float = COHESIVE) -> float:
    """The smallest g from which the mean largest-cluster share stays >= ``level`` (NaN if never)."""
    ok = np.asarray(largest) >= level
    for i in range(len(g)):
        if ok[i:].all():
            return float(g[i])
    return math.nan


def observables(size: Size, idx: np.ndarray | None = None) -> dict[str, float]:
    """Locators and heights of one N (on the seeds ``idx``, a bootstrap resample, or all)."""
    g = np.asarray(size.g)
    cols = {k: (v if idx is None else v[:, idx]) for k, v in size.runs.items()}
    p = np.nanmean(cols["mean_p"], axis=1)
    chi = np.nanmean(cols["chi_p"], axis=1)
    pos, height = refined_peak(g, chi)
    return {"chi_peak": pos, "chi_peak_grid": analysis.transition_by_peak(g, chi),
            "chi_max": height,
            "halfway": analysis.transition_by_halfway(g, p, random_heading_polarization(size.n)),
            "saturation": analysis.saturation_point(g, p),
            "cohesion": cohesion_point(g, np.nanmean(cols["largest"], axis=1)),
            "plateau_p": float(np.sort(p)[-3:].mean())}


def bootstrap(sizes: list[Size], n_boot: int, seed: int = 0
              ) -> tuple[list[dict[str, float]], list[dict[str, np.ndarray]]]:
    """Point estimates per N and ``n_boot`` replicates of every observable (seeds resampled with
    replacement, independently for each N: the sizes share no runs)."""
    rng = np.random.default_rng(seed)
    point = [observables(s) for s in sizes]
    reps: list[dict[str, np.ndarray]] = []
    for s in sizes:
        k = len(s.seeds)
        rows = [observables(s, rng.integers(0, k, k)) for _ in range(n_boot)]
        reps.append({key: np.array([r[key] for r in rows]) for key in rows[0]})
    return point, reps


def binder_boot(sizes: list[Size], n_boot: int, seed: int = 1) -> tuple[list[float], list[np.ndarray]]:
    """Crossings of the Binder cumulant of successive sizes, with bootstrap replicates."""
    rng = np.random.default_rng(seed)
    g = np.asarray(sizes[0].g)
    point, reps = [], []
    for a, b in zip(sizes, sizes[1:], strict=False):
        point.append(crossing(g, binder(a.col("m2"), a.col("m4")), binder(b.col("m2"), b.col("m4"))))
        boots = []
        for _ in range(n_boot):
            ia = rng.integers(0, len(a.seeds), len(a.seeds))
            ib = rng.integers(0, len(b.seeds), len(b.seeds))
            boots.append(crossing(g, binder(a.col("m2")[:, ia], a.col("m4")[:, ia]),
                                  binder(b.col("m2")[:, ib], b.col("m4")[:, ib])))
        reps.append(np.array(boots))
    return point, reps


def spread(x: np.ndarray) -> tuple[float, float, float, float]:
    """(std, 2.5 %, 97.5 %, finite fraction) of bootstrap replicates."""
    ok = x[np.isfinite(x)]
    if ok.size == 0:
        return math.nan, math.nan, math.nan, 0.0
    return float(ok.std()), float(np.percentile(ok, 2.5)), float(np.percentile(ok, 97.5)), ok.size / x.size


def power_law(ns: Sequence[int], y: Sequence[float], reps: Sequence[np.ndarray], name: str,
              floor: float = 0.0) -> dict[str, Any]:
    """Fit y = A N^b by least squares in log-log, weighted by the bootstrap spread of each log y
    (at least ``floor`` / y: a locator on a grid is known no better than its quantization);
    b's uncertainty from refitting every bootstrap replicate. ``supported`` when every y > 0, the
    fit's reduced chi^2 is at most 3 and b differs from 0 by more than two of its standard errors."""
    logn = np.log(np.asarray(ns, dtype=float))
    yy = np.asarray(y, dtype=float)
    out: dict[str, Any] = {"observable": name, "sizes": ",".join(map(str, ns))}
    if len(ns) < 3 or not np.all(yy > 0):
        return {**out, "exponent": math.nan, "exponent_std": math.nan, "prefactor": math.nan,
                "chi2_red": math.nan, "supported": False, "why": "a value <= 0 or fewer than 3 sizes"}
    sig = np.array([np.nanstd(np.log(r[np.isfinite(r) & (r > 0)])) if np.any(r > 0) else math.nan
                    for r in reps])
    sig = np.where(np.isfinite(sig) & (sig > 0), sig, np.nanmax(sig[np.isfinite(sig)], initial=0.05))
    sig = np.maximum(sig, np.maximum(floor / yy, 1e-3))
    w = 1.0 / sig
    b, a = np.polyfit(logn, np.log(yy), 1, w=w)
    resid = (np.log(yy) - (a + b * logn)) / sig
    chi2_red = float((resid ** 2).sum() / (len(ns) - 2))
    k = min(r.size for r in reps)
    boots = []
    for j in range(k):
        yj = np.array([r[j] for r in reps])
        if np.all(np.isfinite(yj) & (yj > 0)):
            boots.append(np.polyfit(logn, np.log(yj), 1, w=w)[0])
    b_std = float(np.std(boots)) if len(boots) > 10 else math.nan
    supported = bool(chi2_red <= 3.0 and np.isfinite(b_std) and abs(b) > 2 * b_std)
    why = ("consistent with a power law" if supported else
           f"reduced chi^2 {chi2_red:.2g} > 3" if chi2_red > 3 else
           "exponent within two standard errors of 0")
    return {**out, "exponent": float(b), "exponent_std": b_std, "prefactor": float(math.exp(a)),
            "chi2_red": chi2_red, "supported": supported, "why": why}


def shift_fit(ns: Sequence[int], y: Sequence[float], sig: Sequence[float], name: str) -> dict[str, Any]:
    """Fit y = y_inf + c N^(-1/nu) (scipy curve_fit, weighted); NaNs when it does not converge."""
    from scipy.optimize import curve_fit

    nn = np.asarray(ns, dtype=float)
    yy = np.asarray(y, dtype=float)
    ss = np.maximum(np.asarray(sig, dtype=float), 1e-4)
    out: dict[str, Any] = {"observable": name, "sizes": ",".join(map(str, ns))}
    if len(ns) < 4 or not np.all(np.isfinite(yy)):
        return {**out, "y_inf": math.nan, "y_inf_std": math.nan, "inv_nu": math.nan,
                "inv_nu_std": math.nan, "converged": False}
    try:
        popt, pcov = curve_fit(lambda x, y0, c, e: y0 + c * x ** (-e), nn, yy,
                               p0=(yy[-1], yy[0] - yy[-1], 0.5), sigma=ss, absolute_sigma=True,
                               bounds=((-1, -10, 0.01), (2, 10, 3)), maxfev=20000)
        err = np.sqrt(np.diag(pcov))
        return {**out, "y_inf": float(popt[0]), "y_inf_std": float(err[0]), "inv_nu": float(popt[2]),
                "inv_nu_std": float(err[2]), "converged": bool(np.all(np.isfinite(err)))}
    except (RuntimeError, ValueError):
        return {**out, "y_inf": math.nan, "y_inf_std": math.nan, "inv_nu": math.nan,
                "inv_nu_std": math.nan, "converged": False}


# --------------------------------------------------------------------------------------------------
# The campaign


def choose_length(n: int, g: Sequence[float], pilot: Sequence[int], start: float, longest: float,
                  progress: bool, log: list[dict[str, Any]], ctx: Context | None = None
                  ) -> tuple[float, Size]:
    """Double the run (and its transient) from ``start`` until the pilot runs pass the rule or the
    length reaches ``longest``; returns the length and the pilot runs made at it."""
    duration = start
    while True:
        size = run_size(n, duration, g, pilot, progress, ctx)
        verdict = equilibration(size)
        log.append({**verdict, "stage": "pilot"})
        if verdict["equilibrated"] or duration * 2 > longest:
            return duration, size
        duration *= 2


def merge(a: Size, b: Size) -> Size:
    return Size(n=a.n, duration=a.duration, seeds=a.seeds + b.seeds, g=a.g,
                runs={k: np.concatenate([a.runs[k], b.runs[k]], axis=1) for k in a.runs})


def run(ctx: Context, *, agents: int | None = None, seeds: int | None = None,
        arena: bool | None = None, sizes: list[int] | None = None, boot: int | None = None,
        max_duration: float | None = None, analyze_only: bool | None = None, **_: Any) -> None:
    if arena:
        raise ValueError("finite-size runs in unbounded space: a fixed arena would change the "
                         "density with N (leave --arena off)")
    import pickle

    saved = ctx.path("finite_size_sizes.pickle")
    n_boot = boot or (200 if ctx.quick else BOOT)
    if analyze_only:
        if not saved.is_file():
            raise ValueError(f"--analyze-only: {saved} does not exist; run the experiment first")
        saved_done, saved_costs, saved_timing, saved_log = pickle.loads(saved.read_bytes())
        ctx.csv("finite_size_costs.csv", saved_costs)
        ctx.csv("finite_size_equilibration.csv", saved_log)
        _write(ctx, saved_done, n_boot, saved_costs, saved_timing, saved_log, analysis_redone=True)
        return
    on_cluster = current_runner() is not None
    if sizes:
        ns = sorted(set(sizes))
    elif agents:
        ns = [agents]
    elif ctx.quick:
        ns = list(QUICK_SIZES)
    else:
        ns = sorted(SIZES + (CLUSTER_SIZES if on_cluster else ()))
    if any(n < 2 for n in ns):
        raise ValueError(f"--sizes: every N must be >= 2, got {ns}")
    g = list(QUICK_G_ALI if ctx.quick else PHASE_G_ALI)
    start = QUICK_START if ctx.quick else START_DURATION
    longest = max_duration or (QUICK_MAX if ctx.quick else MAX_DURATION)
    pilots = QUICK_PILOT_SEEDS if ctx.quick else PILOT_SEEDS

    # Checked on the smallest run first: a change the campaign cannot take fails before any run.
    scenario(ns[0], start, ctx)
    costs = [{"agents": n, "engine_s_per_sim_s": per_run_cost(n, ctx=ctx)} for n in ns]
    ctx.csv("finite_size_costs.csv", costs)
    log: list[dict[str, Any]] = []
    done: list[Size] = []
    timing: list[dict[str, Any]] = []
    for n in ns:
        t0 = time.perf_counter()
        count = seeds or (QUICK_SEEDS if ctx.quick else SEEDS.get(n, 16))
        pilot = list(range(min(pilots, count)))
        duration, size = choose_length(n, g, pilot, start, longest, ctx.progress, log, ctx)
        rest = list(range(len(pilot), count))
        if rest:
            size = merge(size, run_size(n, duration, g, rest, ctx.progress, ctx))
        log.append({**equilibration(size), "stage": "all runs"})
        done.append(size)
        timing.append({"agents": n, "wall_s": time.perf_counter() - t0})
    ctx.csv("finite_size_equilibration.csv", log)
    # Every run's reduced figures, so that the analysis can be redone without the runs.
    ctx.path("finite_size_sizes.pickle").write_bytes(pickle.dumps((done, costs, timing, log)))
    _write(ctx, done, n_boot, costs, timing, log)


def _write(ctx: Context, sizes: list[Size], n_boot: int, costs: list[dict[str, Any]],
           timing: list[dict[str, Any]], log: list[dict[str, Any]], analysis_redone: bool = False
           ) -> None:
    g = np.asarray(sizes[0].g)
    point, reps = bootstrap(sizes, n_boot)
    b_point, b_reps = binder_boot(sizes, n_boot) if len(sizes) > 1 else ([], [])
    run_rows, point_rows, scale_rows = [], [], []
    for s, obs, rep in zip(sizes, point, reps, strict=True):
        u = binder(s.col("m2"), s.col("m4"))
        for gi, ga in enumerate(s.g):
            for si, seed in enumerate(s.seeds):
                run_rows.append({"agents": s.n, "duration": s.duration, "g_ali": ga, "seed": seed,
                                 **{k: float(v[gi, si]) for k, v in s.runs.items()}})
            row: dict[str, Any] = {"agents": s.n, "duration": s.duration, "g_ali": ga,
                                   "runs": len(s.seeds), "binder": float(u[gi])}
            for key in ("mean_p", "chi_p", "clusters", "largest", "p_largest", "mean_d", "tau_p"):
                v = s.col(key)[gi]
                v = v[np.isfinite(v)]
                row[key] = float(v.mean()) if v.size else math.nan
                row[f"sem_{key}"] = float(v.std(ddof=1) / math.sqrt(v.size)) if v.size > 1 else math.nan
            point_rows.append(row)
        srow: dict[str, Any] = {"agents": s.n, "duration": s.duration, "t_skip": SKIP_FRACTION * s.duration,
                                "runs_per_point": len(s.seeds), "p0": random_heading_polarization(s.n)}
        for key, value in obs.items():
            std, lo, hi, _frac = spread(rep[key])
            srow[key] = value
            srow[f"{key}_boot_std"] = std
            srow[f"{key}_lo"] = lo
            srow[f"{key}_hi"] = hi
        fr = s.col("largest")
        srow["largest_at_low_g"] = float(np.nanmean(fr[0]))
        srow["largest_min"] = float(np.nanmin(np.nanmean(fr, axis=1)))
        srow["clusters_at_low_g"] = float(np.nanmean(s.col("clusters")[0]))
        scale_rows.append(srow)
    for i, (cx, rp) in enumerate(zip(b_point, b_reps, strict=True)):
        std, lo, hi, frac = spread(rp)
        scale_rows[i + 1].update({"binder_cross_prev": cx, "binder_cross_prev_boot_std": std,
                                  "binder_cross_prev_lo": lo, "binder_cross_prev_hi": hi,
                                  "binder_cross_prev_found": frac})
    ctx.csv("finite_size_runs.csv", run_rows)
    ctx.csv("finite_size_points.csv", point_rows)
    ctx.csv("finite_size_scaling.csv", scale_rows)
    ns = [s.n for s in sizes]
    step = float(np.min(np.diff(g))) if len(g) > 1 else 0.0
    fits = [power_law(ns, [p[k] for p in point], [r[k] for r in reps], k,
                      floor=step / math.sqrt(12) if k == "saturation" else 0.0)
            for k in ("chi_max", "chi_peak", "halfway", "saturation")]
    shift = shift_fit(ns, [p["halfway"] for p in point], [spread(r["halfway"])[0] for r in reps],
                      "halfway")
    ctx.csv("finite_size_fits.csv", fits)
    ctx.json("finite_size_shift_fit.json", shift)
    runs = sum(len(s.seeds) * len(s.g) for s in sizes)
    extra_runs = sum(r["seeds"] * len(g) for r in log if r["stage"] == "pilot") - \
        sum(min(len(s.seeds), PILOT_SEEDS if not ctx.quick else QUICK_PILOT_SEEDS) * len(g) for s in sizes)
    plot(ctx, sizes, point, reps, fits, runs)
    ctx.meta(seeds=list(range(max(len(s.seeds) for s in sizes))), runs=runs + extra_runs, agents=ns,
             seeds_text=", ".join(f"{seed_text(s.seeds)} (N = {s.n})" for s in sizes),
             preset=ctx.preset, arena=False, g_att=G_ATT, g_ali=list(g),
             durations={str(s.n): s.duration for s in sizes},
             seeds_per_size={str(s.n): len(s.seeds) for s in sizes},
             pilot_runs_discarded=extra_runs, link_distance_m=LINK_DISTANCE,
             engine_s_per_sim_s={str(c["agents"]): c["engine_s_per_sim_s"] for c in costs},
             wall_s_per_size={str(t["agents"]): round(t["wall_s"], 2) for t in timing},
             equilibrated={str(r["agents"]): r["equilibrated"] for r in log if r["stage"] == "all runs"},
             # Redone from the saved runs: the wall time is that of the runs, not of the analysis.
             **({"analysis_redone": True, "wall_time_s": round(sum(t["wall_s"] for t in timing), 2)}
                if analysis_redone else {}))


def plot(ctx: Context, sizes: list[Size], point: list[dict[str, float]],
         reps: list[dict[str, np.ndarray]], fits: list[dict[str, Any]], runs: int) -> None:
    """Six panels: P, chi_P, largest-cluster share and the Binder cumulant against g_ali for every
    N; the locators and the chi_P peak height against N (log scales) with the fits."""
    fig, axes = plt.subplots(2, 3, figsize=(15, 8.5), constrained_layout=True)
    leave_margins(fig, 0.04)
    cmap = plt.get_cmap("viridis")
    colors = [cmap(i / max(1, len(sizes) - 1) * 0.9) for i in range(len(sizes))]
    g = np.asarray(sizes[0].g)
    panels: list[tuple[Any, Callable[[Size], tuple[np.ndarray, np.ndarray]], str]] = [
        (axes[0, 0], lambda s: _ms(s.col("mean_p")), "polarization P"),
        (axes[0, 1], lambda s: _ms(s.col("chi_p")),
         "fluctuations $\\chi_P = N(\\langle P^2\\rangle - \\langle P\\rangle^2)$"),
        (axes[0, 2], lambda s: _ms(s.col("largest")), "largest cluster's share of N"),
        (axes[1, 0], lambda s: (binder(s.col("m2"), s.col("m4")), np.zeros(len(g))),
         "Binder cumulant $U = 1 - \\langle P^4\\rangle / 3\\langle P^2\\rangle^2$"),
    ]
    for ax, fn, label in panels:
        for s, c in zip(sizes, colors, strict=True):
            y, e = fn(s)
            ax.errorbar(g, y, yerr=e, marker="o", ms=3.5, capsize=2, lw=1.2, color=c,
                        label=f"N = {s.n} ({s.duration:g} s)")
        ax.set_xlabel("alignment gain $\\gamma_{Ali}$ (rad/s)")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0, 0].set_ylim(0, 1.05)
    axes[0, 0].legend(fontsize=8, loc="lower right", title="error bars: s.e. over runs",
                      title_fontsize=8)
    axes[0, 1].set_yscale("log")
    ns = np.array([s.n for s in sizes], dtype=float)
    ax = axes[1, 1]
    for key, marker, label in (("chi_peak", "o", "$\\chi_P$ peak"), ("halfway", "s", "P halfway"),
                               ("saturation", "^", "P saturation (95 %)")):
        y = np.array([p[key] for p in point])
        e = np.array([spread(r[key])[0] for r in reps])
        ax.errorbar(ns, y, yerr=e, marker=marker, capsize=3, lw=1.2, label=label)
    ax.set_xscale("log")
    ax.set_xticks(ns, [f"{n:g}" for n in ns])
    ax.minorticks_off()
    ax.set_xlabel("swarm size N")
    ax.set_ylabel("$\\gamma_{Ali}$ of the transition (rad/s)")
    ax.set_title("error bars: bootstrap std over seeds", fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    ax = axes[1, 2]
    y = np.array([p["chi_max"] for p in point])
    e = np.array([spread(r["chi_max"])[0] for r in reps])
    ax.errorbar(ns, y, yerr=e, marker="o", capsize=3, lw=0, elinewidth=1.2, color="k",
                label="$\\chi_P$ peak height")
    fit = next(f for f in fits if f["observable"] == "chi_max")
    if np.isfinite(fit["exponent"]):
        xx = np.geomspace(ns.min(), ns.max(), 50)
        ax.plot(xx, fit["prefactor"] * xx ** fit["exponent"], color="tab:red", lw=1.2,
                label=f"fit $N^{{{fit['exponent']:.2f} \\pm {fit['exponent_std']:.2f}}}$")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xticks(ns, [f"{n:g}" for n in ns])
    ax.minorticks_off()
    ax.set_xlabel("swarm size N")
    ax.set_ylabel("largest mean $\\chi_P$")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    fig.suptitle(f"Finite-size scaling of the transect $\\gamma_{{Att}}$ = {G_ATT:g} "
                 "(paper figure 2D, supplementary figure 1D, extended to larger N)")
    ctx.figure(fig, "finite_size.png",
               fig_caption(",".join(str(s.n) for s in sizes), runs, ctx.label, False,
                           "r_init = 5 m sqrt(N/10); run length per N by the equilibration rule; "
                           f"clusters: agents within {LINK_DISTANCE:g} m"))


def _ms(m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    s = m.shape[1]
    mean = np.nanmean(m, axis=1)
    sem = np.nanstd(m, axis=1, ddof=1) / math.sqrt(s) if s > 1 else np.zeros(m.shape[0])
    return mean, sem
