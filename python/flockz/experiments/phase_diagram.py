"""Paper figure 2 (N = 10) and supplementary figure 1 (N = 20): the phase diagram.

Heatmaps of mean polarization, mean dispersion and polarization fluctuations chi_P over
(g_ali 0..0.4 step 0.025) x (g_att 0.2..0.8 step 0.05), 10 runs x 300 s per point (seeds 0..9),
with the line of maximal fluctuations (the g_ali of the largest chi_P at each g_att) and its
linear fit drawn; plus the transect g_att = 0.5 (panel D). docs/model.md: the authors' phase-diagram
runs flew in unbounded space, so the arena is off by default.

Files per N: ``phase_N<N>.csv`` (one row per grid point), ``phase_runs_N<N>.csv`` (per run),
``critical_line_N<N>.csv`` (per g_att: g_ali of the chi_P maximum and of the halfway
polarization), ``phase_N<N>.json`` (slope of the critical line with its bootstrap spread, peak
heights, transect locators), ``phase_N<N>.png``; ``meta.json``.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import LogNorm

from flockz import Scenario
from flockz.experiments._common import (
    Context,
    fig_caption,
    leave_margins,
    seeds_for,
)
from flockz.model import analysis
from flockz.model.batch import sweep
from flockz.model.grids import PHASE_G_ALI, PHASE_G_ATT
from flockz.model.metrics import random_heading_polarization

DESCRIPTION = "figure 2 / supplementary figure 1: heatmaps over (g_ali, g_att), N = 10 and 20"
FULL_SEEDS = 10
QUICK_SEEDS = 2
TRANSECT_G_ATT = 0.5


def add_arguments(parser: argparse.ArgumentParser) -> None:
    # --agents (common) picks one N; without it both of the paper's sizes are run.
    parser.add_argument("--boot", type=int, default=None,
                        help="bootstrap resamples for the critical-line slope (default 1000)")


def grids(quick: bool) -> tuple[list[float], list[float]]:
    if quick:
        return [0.0, 0.1, 0.2, 0.3, 0.4], [0.2, 0.5, 0.8]
    return list(PHASE_G_ALI), list(PHASE_G_ATT)


def _cube(results: list[Any], key: str, shape: tuple[int, int, int]) -> np.ndarray:
    return np.array([r.summary[key] for r in results], dtype=float).reshape(shape)


def _lines(g_ali: list[float], g_att: list[float], p: np.ndarray, chi: np.ndarray, p0: float
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
    """The two lines that separate the phases, and their slopes d g_ali / d g_att.

    The chi_P-maximum line (the g_ali of the largest chi_P at each g_att) is fitted only where
    the maximum stands out (at least half the diagram's largest chi_P): at low g_att large swarms
    fragment and their chi_P is flat, so its argmax is noise. The halfway line (where P crosses
    halfway between P0 and its plateau, the boundary seen in the polarization map, panel A) is
    fitted on the same rows. Returns (chi line, halfway line, rows used, chi slope, halfway
    slope).
    """
    gt = np.asarray(g_att, dtype=float)
    _, peaks, _, _ = analysis.critical_line(g_ali, g_att, chi)
    chi_max = chi.max(axis=1)
    strong = chi_max >= 0.5 * chi_max.max()
    half = np.array([analysis.transition_by_halfway(g_ali, p[a], p0) for a in range(len(g_att))])
    chi_slope = float(np.polyfit(gt[strong], peaks[strong], 1)[0]) if strong.sum() >= 2 else math.nan
    ok = np.isfinite(half) & strong  # the same rows: where the transition is well defined
    half_slope = float(np.polyfit(gt[ok], half[ok], 1)[0]) if ok.sum() >= 2 else math.nan
    return peaks, half, strong, chi_slope, half_slope


def run_one(ctx: Context, n: int, arena: bool, seed_list: list[int], n_boot: int) -> int:
    g_ali, g_att = grids(ctx.quick)
    base = Scenario.from_preset("paper-sim", agents=n, arena=arena,
                                duration=120.0 if ctx.quick else 300.0)
    if ctx.quick:
        base = base.with_params(t_skip=30.0)
    base = ctx.rebase(base)
    results = sweep(base, {"g_att": g_att, "g_ali": g_ali}, seed_list, progress=ctx.progress)
    shape = (len(g_att), len(g_ali), len(seed_list))
    cubes = {k: _cube(results, k, shape) for k in ("mean_p", "chi_p", "mean_d", "mean_dmin",
                                                   "std_p", "collisions")}
    ctx.csv(f"phase_runs_N{n}.csv", [
        {"agents": n, "g_att": r.scenario.params["g_att"], "g_ali": r.scenario.params["g_ali"],
         "seed": r.seed, **{k: r.summary[k] for k in cubes}} for r in results])
    mean = {k: v.mean(axis=2) for k, v in cubes.items()}
    rows = []
    for a, ga in enumerate(g_att):
        for i, gi in enumerate(g_ali):
            rows.append({"agents": n, "g_att": ga, "g_ali": gi, "runs": len(seed_list),
                         "mean_p": mean["mean_p"][a, i],
                         "std_mean_p": cubes["mean_p"][a, i].std(ddof=1) if len(seed_list) > 1
                         else math.nan,
                         "chi_p": mean["chi_p"][a, i], "mean_d": mean["mean_d"][a, i],
                         "mean_dmin": mean["mean_dmin"][a, i],
                         "collisions": cubes["collisions"][a, i].sum()})
    ctx.csv(f"phase_N{n}.csv", rows)

    p0 = random_heading_polarization(n)
    peaks, half, strong, slope, half_slope = _lines(g_ali, g_att, mean["mean_p"], mean["chi_p"], p0)
    ctx.csv(f"critical_line_N{n}.csv", [
        {"agents": n, "g_att": ga, "g_ali_chi_max": peaks[a], "g_ali_halfway": half[a],
         "chi_max": float(mean["chi_p"][a].max()), "in_fit": bool(strong[a])}
        for a, ga in enumerate(g_att)])
    # Bootstrap over seeds (the same seeds at every point, as the runs share them).
    rng = np.random.default_rng(0)
    s = len(seed_list)
    boot_slopes, boot_half = [], []
    for _ in range(n_boot):
        pick = rng.integers(0, s, s)
        *_, b_chi, b_half = _lines(g_ali, g_att, cubes["mean_p"][:, :, pick].mean(axis=2),
                                   cubes["chi_p"][:, :, pick].mean(axis=2), p0)
        boot_slopes.append(b_chi)
        boot_half.append(b_half)
    bs = np.array(boot_slopes)
    bh = np.array(boot_half)
    a5 = int(np.argmin(np.abs(np.array(g_att) - TRANSECT_G_ATT)))
    transect = {
        key: est.__dict__ for key, est in (
            ("chi_peak", analysis.bootstrap_transition(g_ali, cubes["chi_p"][a5],
                                                       analysis.transition_by_peak, n_boot=n_boot)),
            ("saturation", analysis.bootstrap_transition(g_ali, cubes["mean_p"][a5],
                                                         analysis.saturation_point, n_boot=n_boot)),
            ("halfway", analysis.bootstrap_transition(
                g_ali, cubes["mean_p"][a5], lambda g, p: analysis.transition_by_halfway(g, p, p0),
                n_boot=n_boot)))}
    chi_max = mean["chi_p"].max(axis=1)
    above = mean["chi_p"] >= 0.5 * chi_max[:, None]
    widths = above.sum(axis=1) * (g_ali[1] - g_ali[0])
    summary = {
        "agents": n, "arena": arena, "runs_per_point": s, "p0": p0,
        "slope": slope, "slope_boot_mean": float(np.nanmean(bs)),
        "slope_boot_std": float(np.nanstd(bs)),
        "slope_lo": float(np.nanpercentile(bs, 2.5)), "slope_hi": float(np.nanpercentile(bs, 97.5)),
        "slope_rows": [g for g, k in zip(g_att, strong, strict=True) if k],
        "halfway_slope": half_slope, "halfway_slope_boot_std": float(np.nanstd(bh)),
        "halfway_slope_lo": float(np.nanpercentile(bh, 2.5)),
        "halfway_slope_hi": float(np.nanpercentile(bh, 97.5)),
        "chi_max_mean": float(chi_max.mean()), "chi_max_std": float(chi_max.std()),
        "peak_width_mean": float(widths.mean()),
        "line_offset_mean": float(np.nanmean(np.abs(peaks - half))),
        "transect_g_att": g_att[a5], "transect": transect,
        "mean_d_low": float(mean["mean_d"][:, 0].mean()),
    }
    ctx.json(f"phase_N{n}.json", summary)
    _plot(ctx, n, arena, g_ali, g_att, mean, peaks, half, strong, (slope, half_slope), a5, cubes,
          len(results))
    return len(results)


def _edges(v: list[float]) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    d = np.diff(a)
    return np.concatenate(([a[0] - d[0] / 2], a[:-1] + d / 2, [a[-1] + d[-1] / 2]))


def _plot(ctx: Context, n: int, arena: bool, g_ali: list[float], g_att: list[float],
          mean: dict[str, np.ndarray], peaks: np.ndarray, half: np.ndarray, strong: np.ndarray,
          slopes: tuple[float, float], a5: int, cubes: dict[str, np.ndarray], runs: int) -> None:
    fig, axes = plt.subplots(2, 2, figsize=(12, 9.5), constrained_layout=True)
    leave_margins(fig, 0.03)
    xe, ye = _edges(g_ali), _edges(g_att)
    d = np.clip(mean["mean_d"], 1e-3, None)
    panels: list[tuple[Any, np.ndarray, str, str, dict[str, Any]]] = [
        (axes[0, 0], mean["mean_p"], "A  mean polarization P", "viridis", {"vmin": 0, "vmax": 1}),
        (axes[0, 1], d, "B  mean dispersion D (m), log scale", "magma_r",
         {"norm": LogNorm(vmin=d.min(), vmax=d.max())}),
        (axes[1, 0], mean["chi_p"], "C  polarization fluctuations $\\chi_P$", "inferno", {}),
    ]
    gt = np.asarray(g_att)
    fit = np.polyfit(gt[strong], peaks[strong], 1) if strong.sum() >= 2 else None
    for ax, z, title, cmap, kw in panels:
        mesh = ax.pcolormesh(xe, ye, z, cmap=cmap, shading="flat", **kw)
        fig.colorbar(mesh, ax=ax)
        ax.plot(peaks[strong], gt[strong], "o", color="cyan", mec="k", ms=5,
                label="max $\\chi_P$ at each $\\gamma_{Att}$ (fitted)")
        ax.plot(peaks[~strong], gt[~strong], "o", color="none", mec="cyan", ms=5,
                label="max $\\chi_P$, weak peak (not fitted)")
        if fit is not None:
            sel = gt[strong]
            ax.plot(np.polyval(fit, sel), sel, "-", color="cyan", lw=1.5,
                    label=f"line of max $\\chi_P$, d$\\gamma_{{Ali}}$/d$\\gamma_{{Att}}$ = {slopes[0]:.3f}")
        ax.plot(half, gt, "--", color="white", lw=1.4,
                label=f"P halfway between $P_0$ and plateau (fit slope {slopes[1]:.3f})")
        ax.axhline(g_att[a5], color="0.8", ls=":", lw=1)
        ax.set_xlabel("alignment gain $\\gamma_{Ali}$ (rad/s)")
        ax.set_ylabel("attraction gain $\\gamma_{Att}$ (rad/s)")
        ax.set_title(title, loc="left", fontsize=10)
        ax.set_xlim(xe[0], xe[-1])
        ax.set_ylim(ye[0], ye[-1])
    axes[0, 0].legend(fontsize=7, loc="upper right", framealpha=0.8)
    ax = axes[1, 1]
    p = cubes["mean_p"][a5]
    c = cubes["chi_p"][a5]
    ax.errorbar(g_ali, p.mean(axis=1), yerr=p.std(axis=1), marker="o", ms=4, capsize=2,
                color="tab:blue", label="mean P (bars: std over runs)")
    ax.axhline(random_heading_polarization(n), color="tab:blue", ls="--", lw=1,
               label=f"$P_0$ = {random_heading_polarization(n):.2f}")
    ax.set_ylim(0, 1.05)
    ax.set_xlabel("alignment gain $\\gamma_{Ali}$ (rad/s)")
    ax.set_ylabel("polarization P", color="tab:blue")
    ax2 = ax.twinx()
    ax2.plot(g_ali, c.mean(axis=1), "s-", ms=4, color="tab:red", label="$\\chi_P$")
    ax2.set_ylabel("$\\chi_P$", color="tab:red")
    ax.axvline(peaks[a5], color="tab:red", ls=":", lw=1.2, label="max $\\chi_P$")
    ax.set_title(f"D  transect $\\gamma_{{Att}}$ = {g_att[a5]:g}", loc="left", fontsize=10)
    ax.legend(fontsize=8, loc="center right")
    ax.grid(alpha=0.3)
    which = {10: "paper figure 2", 20: "paper supplementary figure 1"}.get(n, "figure 2 layout")
    fig.suptitle(f"Phase diagram, N = {n} ({which})")
    s = cubes["mean_p"].shape[2]
    ctx.figure(fig, f"phase_N{n}.png", fig_caption(
        n, runs, ctx.label, arena, f"{s} runs x {300 if not ctx.quick else 120} s per grid "
        f"point, seeds 0..{s - 1}, means over runs"))


def run(ctx: Context, *, agents: int | None = None, seeds: int | None = None,
        arena: bool | None = None, boot: int | None = None, **_: Any) -> None:
    sizes = [agents] if agents else [10, 20]
    on = False if arena is None else arena
    seed_list = seeds_for(ctx.quick, FULL_SEEDS, QUICK_SEEDS, seeds)
    n_boot = boot or (100 if ctx.quick else 1000)
    runs = sum(run_one(ctx, n, on, seed_list, n_boot) for n in sizes)
    g_ali, g_att = grids(ctx.quick)
    ctx.meta(seeds=seed_list, runs=runs, agents=sizes, preset=ctx.preset, arena=on,
             g_ali=g_ali, g_att=g_att, duration=120.0 if ctx.quick else 300.0)
