"""docs/model.md section 2: how far the calibrated vehicle (tau = 1.119 s) moves the transition
compared with a fast vehicle (tau ~ 0.1 s, the authors' point-mass implementation), with a sweep
of tau. Baseline transects (figure 2D / 3B) at g_att = 0.5 for tau in {0.1, 0.25, 0.5, 1.119, 2},
in unbounded space (as the authors' phase-diagram runs) and in the 50-m arena (as the figure 3
runs), unless ``--arena``/``--no-arena`` picks one.

Files: ``tau_points.csv``, ``tau_transitions.csv`` (locators per tau and arena), ``tau.png``,
``meta.json``.
"""

from __future__ import annotations

import argparse
from typing import Any

import matplotlib.pyplot as plt
import numpy as np

from flockz.experiments._common import Context, fig_caption, leave_margins, seeds_for
from flockz.experiments._transect import run_transect
from flockz.experiments.transect import base_scenario
from flockz.model.grids import PHASE_G_ALI
from flockz.model.metrics import random_heading_polarization

DESCRIPTION = "docs/model.md section 2: transition location against the vehicle time constant tau"
TAUS: tuple[float, ...] = (0.1, 0.25, 0.5, 1.119, 2.0)
FULL_SEEDS = 30
QUICK_SEEDS = 2


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--taus", type=lambda s: [float(x) for x in s.split(",")], default=None,
                        help="comma-separated time constants, s (default 0.1,0.25,0.5,1.119,2)")


def run(ctx: Context, *, agents: int | None = None, seeds: int | None = None,
        arena: bool | None = None, taus: list[float] | None = None, **_: Any) -> None:
    n = agents or 10
    seed_list = seeds_for(ctx.quick, FULL_SEEDS, QUICK_SEEDS, seeds)
    tau_list = list(taus or ((0.1, 1.119) if ctx.quick else TAUS))
    arenas = [arena] if arena is not None else [False, True]
    g = [0.0, 0.05, 0.1, 0.2, 0.4] if ctx.quick else list(PHASE_G_ALI)
    points, locs = [], []
    curves: dict[tuple[bool, float], Any] = {}
    for on in arenas:
        for tau in tau_list:
            base = base_scenario(n, on, ctx.quick, tau=tau)
            tr = run_transect(base, g, seed_list, condition=f"tau={tau:g}, arena={'on' if on else 'off'}",
                              progress=ctx.progress, extra={"tau": tau, "arena": on})
            points += tr.points
            locs.append({"tau": tau, "arena": on, **tr.locators(200 if ctx.quick else 1000)})
            curves[(on, tau)] = tr
    ctx.csv("tau_points.csv", points)
    ctx.csv("tau_transitions.csv", locs)

    fig, axes = plt.subplots(len(arenas), 3, figsize=(14, 4.2 * len(arenas)), squeeze=False,
                             constrained_layout=True)
    leave_margins(fig, 0.04)
    cmap = plt.get_cmap("viridis")
    for row, on in enumerate(arenas):
        ax_p, ax_c, ax_t = axes[row]
        for k, tau in enumerate(tau_list):
            tr = curves[(on, tau)]
            color = cmap(k / max(1, len(tau_list) - 1))
            gg = [p["g_ali"] for p in tr.points]
            ax_p.plot(gg, [p["mean_p"] for p in tr.points], "o-", ms=3, color=color,
                      label=f"$\\tau$ = {tau:g} s")
            ax_c.plot(gg, [p["chi_p"] for p in tr.points], "o-", ms=3, color=color)
        ax_p.axhline(random_heading_polarization(n), color="0.4", ls="--", lw=1, label="$P_0$")
        where = "50-m arena" if on else "unbounded"
        ax_p.set_title(f"mean polarization ({where})", fontsize=10)
        ax_c.set_title(f"fluctuations $\\chi_P$ ({where})", fontsize=10)
        ax_p.set_ylabel("polarization P")
        ax_c.set_ylabel("$\\chi_P$")
        ax_p.legend(fontsize=8)
        rows = [x for x in locs if x["arena"] == on]
        tt = np.array([x["tau"] for x in rows])
        for key, mk, lab in (("halfway", "o", "P halfway between $P_0$ and plateau"),
                             ("chi_peak", "s", "$\\chi_P$ maximum"),
                             ("saturation", "^", "P saturation (95 % of plateau)")):
            ax_t.errorbar(tt, [x[key] for x in rows], yerr=[x[f"{key}_boot_std"] for x in rows],
                          marker=mk, capsize=3, label=lab)
        ax_t.set_xscale("log")
        ax_t.set_xlabel("vehicle time constant $\\tau$ (s)")
        ax_t.set_ylabel("transition $\\gamma_{Ali}$ (rad/s)")
        ax_t.set_title(f"transition against $\\tau$ ({where}); bars: bootstrap std", fontsize=10)
        ax_t.axvline(1.119, color="0.5", ls=":", lw=1)
        ax_t.legend(fontsize=8)
        for ax in (ax_p, ax_c):
            ax.set_xlabel("alignment gain $\\gamma_{Ali}$ (rad/s)")
            ax.grid(alpha=0.3)
        ax_t.grid(alpha=0.3)
    runs = len(points) * len(seed_list)
    fig.suptitle("Vehicle time constant and the swarming-schooling transition "
                 "($\\gamma_{Att}$ = 0.5; docs/model.md section 2)")
    arena_text = ("both unbounded and 50-m arena" if len(arenas) == 2 else
                  ("50-m arena" if arenas[0] else "unbounded space"))
    ctx.figure(fig, "tau.png", fig_caption(n, runs, "paper-sim", bool(arenas[-1]),
                                           f"{len(seed_list)} runs x 300 s per point, seeds "
                                           f"{seed_list[0]}..{seed_list[-1]}").replace(
        "50-m arena" if arenas[-1] else "unbounded space (no arena)", arena_text))
    ctx.meta(seeds=seed_list, runs=runs, agents=n, preset="paper-sim",
             arena="both" if len(arenas) == 2 else arenas[0], taus=tau_list, g_ali=g)
