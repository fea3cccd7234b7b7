"""The transect machinery shared by ``transect``, ``tau`` and ``sim-to-real`` (paper figure 3).

A transect runs one scenario at every g_ali of a list for a set of seeds and reduces each run to
the samples that count: after the transient ``t_skip`` for a baseline run; for an intruder run,
the samples inside the approach windows (the intruder within 25 m of the barycentre, inbound to
outbound), as the paper computed its intruder indicators ("on the time interval during which the
intruder approached the swarm barycenter from a distance of 25 m").
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from flockz import Scenario
from flockz.experiments._common import progress_iter
from flockz.model import analysis
from flockz.model.batch import RunResult, sweep
from flockz.model.metrics import random_heading_polarization
from flockz.model.scenario import IntruderPlan

#: Attack angles of the intruder campaign (docs/model.md section 8), cycled over the approaches.
ATTACK_ANGLES: tuple[float, ...] = tuple(float(a) for a in range(0, 360, 45))


def with_intruder(sc: Scenario, start: float | None = None, approaches: int = 0) -> Scenario:
    """The scenario with the campaign's intruder: first approach after the transient, angles
    0..315 step 45 cycled, ``approaches`` in all (0 = as many as fit)."""
    t0 = float(sc.params["t_skip"]) if start is None else start
    return sc.replace(intruder=IntruderPlan(start=t0, attack_angles=ATTACK_ANGLES,
                                            approaches=approaches))


def run_samples(r: RunResult, intruder: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """(P, D, d_min) samples of one run that enter the transect, and the number of windows."""
    s = r.series
    t = s["t"]
    keep = t + 1e-9 >= float(r.scenario.params["t_skip"])
    windows = 0
    if intruder:
        mask = np.zeros_like(keep)
        for _k, i_in, i_out in analysis.intruder_windows(t, s["pos"], s["intruder_pos"],
                                                         s["intruder_approach"]):
            mask[i_in:i_out + 1] = True
            windows += 1
        keep &= mask
    return s["P"][keep], s["D"][keep], s["dmin"][keep], windows


def sem(a: np.ndarray) -> float:
    """Standard error of the mean (NaN for fewer than two values)."""
    return float(a.std(ddof=1) / math.sqrt(a.size)) if a.size > 1 else math.nan


@dataclass
class Transect:
    """A finished transect: one row per run, one row per g_ali, the per-seed matrices."""

    condition: str
    g: list[float]
    seeds: list[int]
    runs: list[dict[str, Any]]
    points: list[dict[str, Any]]
    mean_p: np.ndarray  # (G, S) per-run mean P
    chi_p: np.ndarray  # (G, S) per-run chi_P
    agents: int

    def locators(self, n_boot: int = 1000) -> dict[str, Any]:
        """Transition locators on the mean curves with bootstrap spreads over seeds."""
        p0 = random_heading_polarization(self.agents)
        half = analysis.bootstrap_transition(
            self.g, self.mean_p, lambda g, p: analysis.transition_by_halfway(g, p, p0),
            n_boot=n_boot)
        peak = analysis.bootstrap_transition(self.g, self.chi_p, analysis.transition_by_peak,
                                             n_boot=n_boot)
        sat = analysis.bootstrap_transition(self.g, self.mean_p, analysis.saturation_point,
                                            n_boot=n_boot)
        out: dict[str, Any] = {"condition": self.condition, "agents": self.agents,
                               "runs_per_point": len(self.seeds), "p0": p0}
        for key, est in (("halfway", half), ("chi_peak", peak), ("saturation", sat)):
            out[key] = est.value
            out[f"{key}_boot_std"] = est.boot_std
            out[f"{key}_lo"] = est.lo
            out[f"{key}_hi"] = est.hi
        return out


def run_transect(base: Scenario, g_values: Sequence[float], seeds: Sequence[int], *,
                 condition: str, intruder: bool = False, progress: bool = True,
                 extra: dict[str, Any] | None = None) -> Transect:
    """Run ``base`` (with the campaign intruder if ``intruder``) at every g_ali and seed."""
    sc = with_intruder(base) if intruder else base
    n = sc.agents
    runs: list[dict[str, Any]] = []
    points: list[dict[str, Any]] = []
    mean_p = np.full((len(g_values), len(seeds)), math.nan)
    chi_p = np.full_like(mean_p, math.nan)
    tag = extra or {}
    # One chunk per g_ali keeps the time series of at most len(seeds) runs in memory at once.
    for gi, g in enumerate(progress_iter(list(g_values), f"{condition} transect", progress)):
        results = sweep(sc, {"g_ali": [g]}, seeds, series=True, progress=False)
        ps, ds, ms = [], [], []
        for si, r in enumerate(results):
            p, d, m, windows = run_samples(r, intruder)
            ps.append(p)
            ds.append(d)
            ms.append(m)
            if p.size:
                mean_p[gi, si] = p.mean()
                chi_p[gi, si] = n * p.var()
            runs.append({**tag, "condition": condition, "g_ali": g, "seed": r.seed,
                         "samples": int(p.size), "windows": windows,
                         "mean_p": float(p.mean()) if p.size else math.nan,
                         "std_p": float(p.std()) if p.size else math.nan,
                         "chi_p": float(n * p.var()) if p.size else math.nan,
                         "mean_d": float(d.mean()) if d.size else math.nan,
                         "mean_dmin": float(m.mean()) if m.size else math.nan,
                         "min_dmin": float(m.min()) if m.size else math.nan,
                         "collisions": int((m < float(sc.params["d_col"])).sum())})
        p_all, d_all, m_all = (np.concatenate(x) for x in (ps, ds, ms))
        run_means = mean_p[gi][np.isfinite(mean_p[gi])]
        chis = chi_p[gi][np.isfinite(chi_p[gi])]
        points.append({
            **tag, "condition": condition, "g_ali": g, "runs": len(results),
            "samples": int(p_all.size),
            # mean and standard deviation of all the samples pooled (the paper's error bars),
            "mean_p": float(p_all.mean()), "std_p": float(p_all.std()),
            "sem_p": sem(run_means),  # and the standard error of the mean over runs
            "chi_p": float(chis.mean()) if chis.size else math.nan, "sem_chi_p": sem(chis),
            "mean_d": float(d_all.mean()), "std_d": float(d_all.std()),
            "mean_dmin": float(m_all.mean()), "std_dmin": float(m_all.std()),
            "collisions": int(sum(r["collisions"] for r in runs[-len(results):])),
        })
    return Transect(condition=condition, g=[float(g) for g in g_values], seeds=list(seeds),
                    runs=runs, points=points, mean_p=mean_p, chi_p=chi_p, agents=n)
