"""Which parameters decide the paper's claims: Morris screening, Sobol indices, causes, a fit.

Over the uncertain parameters of :data:`RANGES` (justified one by one in docs/sensitivity.md), each
parameter set is measured by a reduced campaign (``_claim_quantities``). Stages: seed noise at
``paper-sim``; Morris screening (SALib) of every parameter; Sobol indices (SALib, Saltelli
sampling) of the most influential ones; one-at-a-time scans of the parameters that move each claim
not in "agree"; a calibration (scipy differential evolution) of the Sobol parameters; the
metric definitions side by side. Files: see docs/sensitivity.md, "Outputs".
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
from scipy.optimize import differential_evolution

from flockz.experiments import _claim_quantities as cq
from flockz.experiments import _metric_definitions as md
from flockz.experiments._common import Context, command_line, leave_margins, progress_iter
from flockz.model.scenario import DEFAULTS, preset_params

DESCRIPTION = "global sensitivity of the claims' quantities: Morris, Sobol, causes, paper-fit"

#: Uncertain parameter -> (low, high) of its plausible range; docs/sensitivity.md says why.
RANGES: dict[str, tuple[float, float]] = {
    "a_ali": (0.3, 0.9),
    "d0_ali": (1.0, 4.0),
    "l_ali": (2.0, 6.0),
    "a_att": (-0.66, 0.0),
    "d0_att": (2.0, 4.5),
    "l_att": (3.0, 10.0),
    "g_acc": (0.1, 0.6),
    "d0_v": (2.5, 5.0),
    "l_acc": (1.5, 5.0),
    "v0": (0.7, 1.5),
    "g_z": (0.1, 0.4),
    "d0_z": (1.0, 3.0),
    "l_z": (3.0, 8.0),
    "sigma_z": (1.0, 3.0),
    "g_rep": (0.6, 2.4),
    "l_rep": (2.0, 10.0),
    "g_zi": (0.5, 2.0),
    "g_w": (0.75, 3.0),
    "l_w": (1.5, 5.0),
    "tau": (0.75, 1.5),
}
QUICK_PARAMS = ("tau", "l_rep", "g_w")

#: Stage sizes (full, quick): Morris trajectories, Sobol base samples, Sobol parameters, OAT
#: levels, differential-evolution generations and population factor, seed-noise replicates,
#: seeds of the metric-definition transects.
FULL_PLAN = {"morris_r": 5, "sobol_n": 16, "sobol_k": 3, "oat_levels": 4, "oat_per_claim": 2,
             "de_maxiter": 1, "de_popsize": 3, "replicates": 4, "definition_seeds": 30}
QUICK_PLAN = {"morris_r": 2, "sobol_n": 2, "sobol_k": 2, "oat_levels": 2, "oat_per_claim": 1,
              "de_maxiter": 0, "de_popsize": 1, "replicates": 2, "definition_seeds": 1}
SAMPLING_SEED = 20240501  # SALib and scipy draws: the same sample every time


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--morris-r", type=int, default=None,
                        help="Morris trajectories (default 5; quick 2)")
    parser.add_argument("--sobol-n", type=int, default=None,
                        help="Sobol base sample size, a power of 2 (default 16; quick 4)")
    parser.add_argument("--params", default=None,
                        help="comma-separated parameters to screen (default: all of RANGES)")
    parser.add_argument("--calibrate", default=None,
                        help="comma-separated parameters to calibrate (default: those whose "
                             "one-at-a-time scan fixed an open claim, then the Sobol ones; 5 at most)")
    parser.add_argument("--de-maxiter", type=int, default=None,
                        help="differential-evolution generations (default 1; quick 0)")
    parser.add_argument("--de-popsize", type=int, default=None,
                        help="differential-evolution population per parameter (default 3; quick 1)")
    parser.add_argument("--calibration-only", action="store_true",
                        help="rerun only the calibration into an existing sensitivity output "
                             "(its other files are kept; meta.json records both runs)")


def problem(names: Sequence[str], ranges: Mapping[str, tuple[float, float]] = RANGES
            ) -> dict[str, Any]:
    """The SALib problem over ``names``."""
    return {"num_vars": len(names), "names": list(names), "bounds": [list(ranges[n]) for n in names]}


class Evaluator:
    """Measures parameter sets with the reduced campaign, remembering each one it measured."""

    def __init__(self, size: cq.Size, preset: str = "paper-sim",
                 fixed: Mapping[str, Any] | None = None) -> None:
        self.size = size
        self.preset = preset
        self.fixed = dict(fixed or {})
        self.points: list[dict[str, Any]] = []
        self._cache: dict[tuple[Any, ...], dict[str, float]] = {}
        self.seconds = 0.0

    def __call__(self, params: Mapping[str, float], stage: str, size: cq.Size | None = None
                 ) -> dict[str, float]:
        sz = size or self.size
        full = {**self.fixed, **{k: float(v) for k, v in params.items()}}
        key = (sz, *sorted(full.items()))
        if key not in self._cache:
            t0 = time.perf_counter()
            self._cache[key] = cq.measure(full, sz, self.preset)
            self.seconds += time.perf_counter() - t0
        q = self._cache[key]
        v = cq.verdicts(q)
        self.points.append({"stage": stage, "seed0": sz.seed0, **full, **q,
                            **{f"claim_{c}": v[c] for c in cq.JUDGED}})
        return q

    def matrix(self, names: Sequence[str], x: np.ndarray, stage: str, progress: bool
               ) -> np.ndarray:
        """Quantities (rows: points of ``x``; columns: QUANTITIES) for a sample."""
        rows = []
        for row in progress_iter(list(x), stage, progress):
            q = self(dict(zip(names, row, strict=True)), stage)
            rows.append([q[k] for k in cq.QUANTITIES])
        return np.array(rows, dtype=float)


def _fill(y: np.ndarray) -> tuple[np.ndarray, int]:
    """NaNs replaced by the column's median (a locator that found no crossing), and how many."""
    out = y.copy()
    bad = ~np.isfinite(out)
    med = np.nanmedian(np.where(bad, np.nan, out)) if (~bad).any() else 0.0
    out[bad] = med
    return out, int(bad.sum())


def _salib() -> Any:
    """SALib, an optional dependency (``pip install 'flockz[sensitivity]'``)."""
    try:
        import SALib.analyze.morris
        import SALib.analyze.sobol
        import SALib.sample.morris
        import SALib.sample.sobol  # noqa: F401
    except ImportError:
        raise ValueError("the sensitivity analysis needs SALib: pip install 'flockz[sensitivity]'"
                         ) from None
    import SALib

    return SALib


def morris_screen(names: Sequence[str], evaluate: Callable[[np.ndarray], np.ndarray], r: int,
                  seed: int = SAMPLING_SEED, num_levels: int = 4,
                  ranges: Mapping[str, tuple[float, float]] = RANGES
                  ) -> tuple[np.ndarray, np.ndarray, list[dict[str, Any]]]:
    """SALib Morris: the sample, its quantities and one row per (parameter, quantity)."""
    salib = _salib()
    prob = problem(names, ranges)
    x = salib.sample.morris.sample(prob, r, num_levels=num_levels, seed=seed)
    y = evaluate(x)
    rows = []
    for j, qname in enumerate(cq.QUANTITIES):
        col, filled = _fill(y[:, j])
        res = salib.analyze.morris.analyze(prob, x, col, num_levels=num_levels, num_resamples=200,
                                     conf_level=0.95, seed=seed)
        spread = float(np.std(col))
        for i, p in enumerate(names):
            mu_star = float(res["mu_star"][i])
            rows.append({"parameter": p, "quantity": qname, "claim": cq.QUANTITIES[qname][0],
                         "mu_star": mu_star, "mu_star_conf": float(res["mu_star_conf"][i]),
                         "sigma": float(res["sigma"][i]), "mu": float(res["mu"][i]),
                         "mu_star_norm": mu_star / spread if spread > 0 else 0.0,
                         "nan_filled": filled})
    return x, y, rows


def sobol_indices(names: Sequence[str], evaluate: Callable[[np.ndarray], np.ndarray], n: int,
                  seed: int = SAMPLING_SEED, ranges: Mapping[str, tuple[float, float]] = RANGES
                  ) -> tuple[np.ndarray, np.ndarray, list[dict[str, Any]]]:
    """SALib Saltelli/Sobol first-order and total indices with 95 % intervals."""
    salib = _salib()
    prob = problem(names, ranges)
    x = salib.sample.sobol.sample(prob, n, calc_second_order=False, seed=seed)
    y = evaluate(x)
    rows = []
    for j, qname in enumerate(cq.QUANTITIES):
        col, filled = _fill(y[:, j])
        if np.std(col) == 0:
            res = {k: np.zeros(len(names)) for k in ("S1", "S1_conf", "ST", "ST_conf")}
        else:
            res = salib.analyze.sobol.analyze(prob, col, calc_second_order=False, num_resamples=200,
                                        conf_level=0.95, seed=seed)
        for i, p in enumerate(names):
            rows.append({"parameter": p, "quantity": qname, "claim": cq.QUANTITIES[qname][0],
                         **{k: float(res[k][i]) for k in ("S1", "S1_conf", "ST", "ST_conf")},
                         "nan_filled": filled})
    return x, y, rows


def noise_floor(ev: Evaluator, replicates: int, names: Sequence[str]) -> list[dict[str, Any]]:
    """Each quantity at paper-sim for ``replicates`` disjoint seed sets: the seed noise, and the
    mu* that noise alone gives an elementary effect (|difference of two| / Morris delta 2/3)."""
    base = {n: float(DEFAULTS[n]) for n in names}
    qs = [ev(base, "noise", cq.Size(**{**ev.size.__dict__, "seed0": 1000 * k}))
          for k in range(replicates)]
    rows = []
    for qname in cq.QUANTITIES:
        a = np.array([q[qname] for q in qs], dtype=float)
        a = a[np.isfinite(a)]
        sd = float(a.std(ddof=1)) if a.size > 1 else math.nan
        rows.append({"quantity": qname, "claim": cq.QUANTITIES[qname][0],
                     "paper_sim": float(qs[0][qname]), "seed_std": sd,
                     "replicates": int(a.size), "mu_star_floor": sd * math.sqrt(2) * 1.5 * math.sqrt(
                         2 / math.pi) if math.isfinite(sd) else math.nan})
    return rows


def _claim_scores(morris_rows: list[dict[str, Any]], claim: int) -> dict[str, float]:
    """Parameter -> summed normalised mu* over the quantities of ``claim``."""
    out: dict[str, float] = {}
    for r in morris_rows:
        if r["claim"] == claim:
            out[r["parameter"]] = out.get(r["parameter"], 0.0) + r["mu_star_norm"]
    return out


def oat_scans(ev: Evaluator, morris_rows: list[dict[str, Any]], center: Mapping[str, float],
              claims: Sequence[int], per_claim: int, levels: int, progress: bool
              ) -> list[dict[str, Any]]:
    """For each claim, its ``per_claim`` most influential parameters, each scanned over its range
    (``levels`` values, the others at paper-sim): the verdict of every claim at every value."""
    picks: dict[str, list[int]] = {}
    for c in claims:
        score = _claim_scores(morris_rows, c)
        for p in sorted(score, key=lambda k: -score[k])[:per_claim]:
            picks.setdefault(p, []).append(c)
    rows = []
    jobs = [(p, float(v)) for p in picks for v in np.linspace(*RANGES[p], levels)]
    for p, v in progress_iter(jobs, "one-at-a-time scans", progress):
        q = ev({**center, p: v}, "oat")
        verdict = cq.verdicts(q)
        rows.append({"parameter": p, "value": v, "for_claims": ",".join(map(str, picks[p])),
                     **{k: q[k] for k in cq.QUANTITIES},
                     **{f"claim_{c}": verdict[c] for c in cq.JUDGED}})
    return rows


def fit_parameters(ev: Evaluator, names: Sequence[str], center: Mapping[str, float], maxiter: int,
              popsize: int, progress: bool) -> dict[str, Any]:
    """scipy differential evolution of the summed claim penalties over ``names`` (others at
    paper-sim), started from paper-sim; the best set is re-measured on fresh seeds."""
    history: list[dict[str, Any]] = []

    def objective(x: np.ndarray) -> float:
        params = {**center, **dict(zip(names, map(float, x), strict=True))}
        q = ev(params, "calibration")
        pen = cq.penalty(q)
        total = float(sum(pen.values()))
        history.append({**params, "objective": total, **{f"penalty_{c}": pen[c] for c in pen}})
        if progress:
            print(f"  calibration {len(history)}: objective {total:.2f}", flush=True)
        return total

    x0 = np.array([center[n] for n in names])
    res = differential_evolution(objective, [RANGES[n] for n in names], maxiter=maxiter,
                                 popsize=popsize, seed=SAMPLING_SEED, polish=False, x0=x0, tol=0,
                                 init="sobol" if popsize * len(names) >= 2 else "latinhypercube")
    best = {**center, **dict(zip(names, map(float, res.x), strict=True))}
    fresh = cq.Size(**{**ev.size.__dict__, "seed0": 5000})
    q_best = ev(best, "calibration-check", fresh)
    q_base = ev(dict(center), "calibration-check", fresh)
    return {"parameters": list(names), "evaluations": len(history), "best": best,
            "objective": float(res.fun), "objective_paper_sim": history[0]["objective"],
            "verdicts_best": cq.verdicts(q_best), "verdicts_paper_sim": cq.verdicts(q_base),
            "penalty_best": cq.penalty(q_best), "penalty_paper_sim": cq.penalty(q_base),
            "check_seed0": fresh.seed0, "history": history}


def _heatmap(ctx: Context, names: Sequence[str], morris_rows: list[dict[str, Any]],
             sobol_rows: list[dict[str, Any]], text: str) -> None:
    qs = list(cq.QUANTITIES)
    m = np.array([[next(r["mu_star_norm"] for r in morris_rows if r["parameter"] == p
                        and r["quantity"] == q) for q in qs] for p in names])
    s_names = list(dict.fromkeys(r["parameter"] for r in sobol_rows))
    st = np.array([[next(r["ST"] for r in sobol_rows if r["parameter"] == p and r["quantity"] == q)
                    for q in qs] for p in s_names]) if s_names else np.zeros((0, len(qs)))
    fig, axes = plt.subplots(2, 1, figsize=(15, 0.32 * (len(names) + len(s_names)) + 5),
                             gridspec_kw={"height_ratios": [max(len(names), 1), max(len(s_names), 1)]},
                             constrained_layout=True)
    leave_margins(fig, 0.04)
    labels = [f"{q} ({cq.QUANTITIES[q][0]})" for q in qs]
    for ax, mat, rows, title, vmax in (
            (axes[0], m, names, "Morris $\\mu^*$ / std of the quantity over the sample", None),
            (axes[1], np.clip(st, 0, None), s_names, "Sobol total index $S_T$", 1.0)):
        im = ax.imshow(mat, aspect="auto", cmap="viridis", vmin=0, vmax=vmax)
        ax.set_yticks(range(len(rows)), rows)
        ax.set_xticks(range(len(qs)), labels, rotation=70, ha="right", fontsize=8)
        ax.set_title(title, loc="left", fontsize=10)
        fig.colorbar(im, ax=ax, fraction=0.02)
    fig.suptitle("Which parameters move the quantities behind each claim (claim number in "
                 "brackets)")
    ctx.figure(fig, "sensitivity.png", text)


def definitions(size: cq.Size, seeds: int, preset: str) -> list[dict[str, Any]]:
    base = cq.base_transect({}, size, preset=preset)
    return md.measure(base, size.g, list(range(seeds)))


def run(ctx: Context, *, seeds: int | None = None, arena: bool | None = None,
        morris_r: int | None = None, sobol_n: int | None = None, params: str | None = None,
        calibrate: str | None = None, de_maxiter: int | None = None,
        de_popsize: int | None = None, calibration_only: bool = False, **_: Any) -> None:
    plan = dict(QUICK_PLAN if ctx.quick else FULL_PLAN)
    plan["morris_r"] = morris_r or plan["morris_r"]
    plan["sobol_n"] = sobol_n or plan["sobol_n"]
    plan["de_maxiter"] = plan["de_maxiter"] if de_maxiter is None else de_maxiter
    plan["de_popsize"] = de_popsize or plan["de_popsize"]
    chosen = [p.strip() for p in calibrate.split(",")] if calibrate else None
    bad = [p for p in chosen or [] if p not in RANGES]
    if bad:
        raise ValueError(f"--calibrate: unknown {', '.join(bad)}; allowed: {', '.join(RANGES)}")
    size = cq.QUICK if ctx.quick else cq.FULL
    if seeds is not None:
        size = cq.Size(**{**size.__dict__, "seeds": seeds})
    names = [p.strip() for p in params.split(",")] if params else list(
        QUICK_PARAMS if ctx.quick else RANGES)
    unknown = [p for p in names if p not in RANGES]
    if unknown:
        raise ValueError(f"--params: unknown {', '.join(unknown)}; allowed: {', '.join(RANGES)}")
    base_preset = ctx.preset
    fixed = {"arena": False} if arena is False else {}
    ev = Evaluator(size, base_preset, fixed)
    defaults = preset_params(base_preset)
    center = {n: float(defaults[n]) for n in names}
    if calibration_only:
        _calibration_only(ctx, ev, center, chosen, plan)
        return
    ctx.csv("sensitivity_ranges.csv", [{"parameter": n, "default": defaults[n], "lo": RANGES[n][0],
                                        "hi": RANGES[n][1]} for n in names])
    stage_t: dict[str, float] = {}

    def timed(stage: str, fn: Callable[[], Any]) -> Any:
        t0 = time.perf_counter()
        out = fn()
        stage_t[stage] = round(time.perf_counter() - t0, 1)
        return out

    noise = timed("noise", lambda: noise_floor(ev, plan["replicates"], names))
    ctx.csv("sensitivity_noise.csv", noise)
    _, _, m_rows = timed("morris", lambda: morris_screen(
        names, lambda x: ev.matrix(names, x, "morris", ctx.progress), plan["morris_r"]))
    ctx.csv("sensitivity_morris.csv", m_rows)
    total: dict[str, float] = {}
    for r in m_rows:
        total[r["parameter"]] = total.get(r["parameter"], 0.0) + r["mu_star_norm"]
    top = sorted(total, key=lambda k: -total[k])[:plan["sobol_k"]]
    _, _, s_rows = timed("sobol", lambda: sobol_indices(
        top, lambda x: ev.matrix(top, x, "sobol", ctx.progress), plan["sobol_n"]))
    ctx.csv("sensitivity_sobol.csv", s_rows)
    ctx.csv("sensitivity_indices.csv", _combined(m_rows, s_rows))
    center_v = cq.verdicts(ev(center, "paper-sim"))
    # A claim is open when it is not "agree" on any of the seed replicates at paper-sim.
    reps = [p for p in ev.points if p["stage"] == "noise"]
    open_claims = [c for c in cq.JUDGED if any(p[f"claim_{c}"] != cq.AGREE for p in reps)]
    oat = timed("oat", lambda: oat_scans(ev, m_rows, center, open_claims, plan["oat_per_claim"],
                                         plan["oat_levels"], ctx.progress))
    ctx.csv("sensitivity_oat.csv", oat)
    fixers = [r["parameter"] for r in oat if any(r[f"claim_{c}"] == cq.AGREE for c in open_claims)]
    cal_names = chosen or list(dict.fromkeys([*fixers, *top]))[:max(plan["sobol_k"], 2) + 2]
    cal = timed("calibration", lambda: fit_parameters(ev, cal_names, center, plan["de_maxiter"],
                                                      plan["de_popsize"], ctx.progress))
    ctx.csv("sensitivity_calibration.csv", cal.pop("history"))
    ctx.json("sensitivity_calibration.json", cal)
    defs = timed("definitions", lambda: definitions(size, plan["definition_seeds"], base_preset))
    ctx.csv("sensitivity_definitions.csv", defs)
    ctx.csv("sensitivity_points.csv", ev.points)
    runs = len(ev._cache) * size.runs() + len(defs) // (1 + len(md.WINDOWS))
    _heatmap(ctx, names, m_rows, s_rows, (
        f"N = 10 (and 20 for claims 3-4); preset {base_preset}; {len(ev._cache)} parameter sets x "
        f"{size.runs()} runs of the reduced campaign, seeds {size.seed0}..{size.seed0 + size.seeds - 1}"
        f"; Morris r = {plan['morris_r']}, Sobol N = {plan['sobol_n']}"))
    ctx.meta(seeds=list(range(size.seeds)), runs=runs, agents=[10, 20], preset=base_preset,
             arena=fixed.get("arena", True), parameters=names, sobol_parameters=top,
             calibration_parameters=cal_names, plan=plan, size=size.__dict__,
             parameter_sets=len(ev._cache), runs_per_set=size.runs(), stage_seconds=stage_t,
             reduced_campaign_seconds=round(ev.seconds, 1), sampling_seed=SAMPLING_SEED,
             center_verdicts=center_v, open_claims=open_claims)


def _calibration_only(ctx: Context, ev: Evaluator, center: Mapping[str, float],
                      chosen: list[str] | None, plan: dict[str, Any]) -> None:
    """The calibration stage again, into the files of an earlier full run."""
    import json

    from flockz.model.table import read_csv

    meta_path = ctx.path("meta.json")
    if not meta_path.is_file():
        raise ValueError(f"--calibration-only: no earlier sensitivity run in {ctx.out}")
    meta = json.loads(meta_path.read_text(encoding="utf-8"))
    names = chosen or list(meta["calibration_parameters"])
    t0 = time.perf_counter()
    cal = fit_parameters(ev, names, center, plan["de_maxiter"], plan["de_popsize"], ctx.progress)
    seconds = round(time.perf_counter() - t0, 1)
    ctx.csv("sensitivity_calibration.csv", cal.pop("history"))
    ctx.json("sensitivity_calibration.json", cal)
    old = read_csv(ctx.path("sensitivity_points.csv")) if ctx.path("sensitivity_points.csv").is_file() \
        else []
    ctx.csv("sensitivity_points.csv", [r for r in old if not str(r["stage"]).startswith("calibration")]
            + ev.points)
    runs_new = len(ev._cache) * ev.size.runs()
    meta.update(calibration_parameters=names, runs=meta["runs"] + runs_new,
                parameter_sets=meta["parameter_sets"] + len(ev._cache),
                wall_time_s=round(meta["wall_time_s"] + seconds, 2),
                reduced_campaign_seconds=round(meta["reduced_campaign_seconds"] + ev.seconds, 1))
    meta["plan"].update(de_maxiter=plan["de_maxiter"], de_popsize=plan["de_popsize"])
    meta["stage_seconds"]["calibration_rerun"] = seconds
    meta.setdefault("commands", [meta["command"]]).append(command_line(ctx.argv))
    ctx.json("meta.json", meta)


def _combined(m_rows: list[dict[str, Any]], s_rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per (parameter, quantity): Morris mu*, its interval and sigma; Sobol S1 and ST with
    their intervals where the parameter went on to the Sobol stage."""
    sob = {(r["parameter"], r["quantity"]): r for r in s_rows}
    out = []
    for r in m_rows:
        s = sob.get((r["parameter"], r["quantity"]), {})
        out.append({"parameter": r["parameter"], "quantity": r["quantity"], "claim": r["claim"],
                    "mu_star": r["mu_star"], "mu_star_conf": r["mu_star_conf"],
                    "sigma": r["sigma"], "mu_star_norm": r["mu_star_norm"],
                    **{k: s.get(k, math.nan) for k in ("S1", "S1_conf", "ST", "ST_conf")}})
    return out

