"""Paper figure 3, simulation panels (B, D, F): the transect g_att = 0.5, g_ali 0.025..0.4.

Mean and standard deviation of polarization, dispersion and minimum distance against g_ali, for
the baseline (no intruder, samples after the 60-s transient) and the intruder condition (samples
inside the approach windows), on the same axes, with the random-heading level P0. The paper ran
100 runs of 300 s per g_ali (seeds 0..99 here) in the field scenario's 50-m arena (the
simulations reproduced the field experiments), so the arena is on by default.

Files: ``transect_points.csv`` (one row per condition and g_ali), ``transect_runs.csv`` (one row
per run), ``transect_transitions.csv`` (halfway, chi_P-peak and saturation locators with
bootstrap spreads), ``transect.png``, ``meta.json``.
"""

from __future__ import annotations

import argparse
from typing import Any

import matplotlib.pyplot as plt
import numpy as np

from flockz import Scenario
from flockz.experiments._common import Context, fig_caption, leave_margins, seeds_for
from flockz.experiments._transect import Transect, run_transect
from flockz.model.grids import TRANSECT_G_ALI
from flockz.model.metrics import random_heading_polarization

DESCRIPTION = "figure 3 (simulation): P, D, d_min against g_ali, baseline and intruder"
FULL_SEEDS = 100
QUICK_SEEDS = 2
COLORS = {"baseline": "tab:blue", "intruder": "tab:red"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--g-att", type=float, default=None, help="attraction gain (default 0.5)")


def base_scenario(agents: int, arena: bool, quick: bool, g_att: float = 0.5,
                  preset: str = "paper-sim", **params: Any) -> Scenario:
    """The transect's steady run: 300 s (quick: 120 s with a 30-s transient)."""
    sc = Scenario.from_preset(preset, agents=agents, duration=120.0 if quick else 300.0,
                         g_att=g_att, arena=arena, **params)
    return sc.with_params(t_skip=30.0) if quick else sc


def grid(quick: bool) -> list[float]:
    return [0.025, 0.1, 0.2, 0.4] if quick else list(TRANSECT_G_ALI)


def plot_transects(transects: list[Transect], path_ctx: Context, filename: str, title: str,
                   caption_text: str, colors: dict[str, str] | None = None) -> None:
    """Four panels: P (with P0), chi_P, D and d_min against g_ali, mean +- standard deviation."""
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5), sharex=True, constrained_layout=True)
    leave_margins(fig, 0.04)
    n = transects[0].agents
    panels = [("mean_p", "std_p", "polarization P"), ("chi_p", "sem_chi_p",
              "fluctuations $\\chi_P = N(\\langle P^2\\rangle - \\langle P\\rangle^2)$"),
              ("mean_d", "std_d", "dispersion D (m)"), ("mean_dmin", "std_dmin",
                                                          "minimum distance $d_{min}$ (m)")]
    palette = colors or COLORS
    for ax, (key, err, label) in zip(axes.flat, panels, strict=True):
        for k, tr in enumerate(transects):
            g = np.array([p["g_ali"] for p in tr.points])
            y = np.array([p[key] for p in tr.points])
            e = np.array([p[err] for p in tr.points])
            shift = (k - (len(transects) - 1) / 2) * 0.002  # keep error bars apart
            ax.errorbar(g + shift, y, yerr=e, marker="o", ms=4, capsize=2, lw=1.2,
                        color=palette.get(tr.condition, f"C{k}"), label=tr.condition)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[0, 0].axhline(random_heading_polarization(n), color="0.4", ls="--", lw=1,
                       label=f"random headings $P_0$ = {random_heading_polarization(n):.2f}")
    axes[0, 0].set_ylim(0, 1.05)
    axes[0, 0].legend(fontsize=8, loc="lower right")
    axes[0, 1].set_title("error bars: standard error over runs", fontsize=9)
    axes[0, 0].set_title("error bars: standard deviation of all samples", fontsize=9)
    for ax in axes[1]:
        ax.set_xlabel("alignment gain $\\gamma_{Ali}$ (rad/s)")
    fig.suptitle(title)
    path_ctx.figure(fig, filename, caption_text)


def run(ctx: Context, *, agents: int | None = None, seeds: int | None = None,
        arena: bool | None = None, g_att: float | None = None, **_: Any) -> None:
    n = agents or 10
    on = True if arena is None else arena
    ga = 0.5 if g_att is None else g_att
    seed_list = seeds_for(ctx.quick, FULL_SEEDS, QUICK_SEEDS, seeds)
    base = ctx.rebase(base_scenario(n, on, ctx.quick, ga))
    g = grid(ctx.quick)
    trs = [run_transect(base, g, seed_list, condition=c, intruder=c == "intruder",
                        progress=ctx.progress) for c in ("baseline", "intruder")]
    ctx.csv("transect_points.csv", [p for tr in trs for p in tr.points])
    ctx.csv("transect_runs.csv", [r for tr in trs for r in tr.runs])
    ctx.csv("transect_transitions.csv", [tr.locators(200 if ctx.quick else 1000) for tr in trs])
    runs = sum(len(tr.runs) for tr in trs)
    plot_transects(trs, ctx, "transect.png",
                   f"Transect $\\gamma_{{Att}}$ = {ga:g}: baseline and intruder (paper figure 3 B, D, F)",
                   fig_caption(n, runs, ctx.label, on, f"{len(seed_list)} runs x "
                               f"{base.duration:g} s per point and condition, seeds "
                               f"{seed_list[0]}..{seed_list[-1]}; intruder: samples within 25 m"))
    ctx.meta(seeds=seed_list, runs=runs, agents=n, preset=base.preset, arena=on, g_att=ga,
             duration=base.duration, g_ali=g)
