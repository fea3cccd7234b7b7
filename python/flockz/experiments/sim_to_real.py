"""Paper figure 3, field panels (A, C, E) against simulation (B, D, F): the sim-to-real gap.

The baseline transect again under the ``field`` preset (1 Hz state sharing, GPS noise, wind
gusts, radio latency and loss; docs/model.md section 8) against the ``paper-sim`` transect, plus each
of the field preset's imperfections alone, to see which one moves the transition, and whether it
moves towards the 0.1-0.2 the paper measured outdoors. 50-m arena on by default (the field
experiments flew in it).

Files: ``sim_to_real_points.csv``, ``sim_to_real_transitions.csv``, ``sim_to_real.png``,
``meta.json``.
"""

from __future__ import annotations

from typing import Any

import matplotlib.pyplot as plt

from flockz import Scenario
from flockz.experiments._common import Context, fig_caption, leave_margins, seeds_for
from flockz.experiments._transect import run_transect
from flockz.experiments.transect import base_scenario, plot_transects
from flockz.model.grids import TRANSECT_G_ALI
from flockz.model.metrics import random_heading_polarization

DESCRIPTION = "figure 3 A/C/E vs B/D/F: field preset against paper-sim"
FULL_SEEDS = 100
#: Each imperfection alone gets fewer runs: it serves to rank them, not to be reported alone.
FULL_SEEDS_SINGLE = 30
QUICK_SEEDS = 2

#: The field preset's departures from paper-sim, grouped as the paper names the causes.
SINGLE: dict[str, tuple[str, ...]] = {
    "1 Hz sharing": ("t_share",),
    "GPS noise": ("sigma_gps",),
    "wind gusts": ("sigma_wind", "tau_wind"),
    "latency": ("l0", "jitter"),
    "5 % loss": ("loss_model", "p_loss"),
}


def run(ctx: Context, *, agents: int | None = None, seeds: int | None = None,
        arena: bool | None = None, **_: Any) -> None:
    n = agents or 10
    on = True if arena is None else arena
    seed_list = seeds_for(ctx.quick, FULL_SEEDS, QUICK_SEEDS, seeds)
    single_seeds = seed_list if ctx.quick else seed_list[:FULL_SEEDS_SINGLE]
    g = [0.025, 0.1, 0.2, 0.4] if ctx.quick else list(TRANSECT_G_ALI)
    sim = base_scenario(n, on, ctx.quick)
    field_params = Scenario.from_preset("field").params
    conditions: list[tuple[str, Scenario, list[int]]] = [
        ("paper-sim", sim, seed_list),
        ("field", base_scenario(n, on, ctx.quick, preset="field"), seed_list),
    ]
    for label, names in SINGLE.items():
        conditions.append((f"paper-sim + {label}",
                           sim.with_params(**{k: field_params[k] for k in names}), single_seeds))
    trs = [run_transect(sc, g, s, condition=label, progress=ctx.progress)
           for label, sc, s in conditions]
    ctx.csv("sim_to_real_points.csv", [p for tr in trs for p in tr.points])
    ctx.csv("sim_to_real_transitions.csv", [tr.locators(200 if ctx.quick else 1000) for tr in trs])
    runs = sum(len(tr.runs) for tr in trs)
    text = fig_caption(n, runs, "paper-sim and field", on,
                       f"{len(seed_list)} runs x {sim.duration:g} s per point (single "
                       f"imperfections: {len(single_seeds)}), seeds {seed_list[0]}..{seed_list[-1]}")
    plot_transects(trs[:2], ctx, "sim_to_real.png",
                   "Sim-to-real: field preset against paper-sim (baseline, $\\gamma_{Att}$ = 0.5)",
                   text, colors={"paper-sim": "tab:blue", "field": "tab:orange"})

    fig, (ax_p, ax_c) = plt.subplots(1, 2, figsize=(12, 4.5), constrained_layout=True)
    leave_margins(fig, 0.05)
    for k, tr in enumerate(trs):
        style = "-" if k < 2 else "--"
        gg = [p["g_ali"] for p in tr.points]
        ax_p.plot(gg, [p["mean_p"] for p in tr.points], style, marker="o", ms=3, label=tr.condition,
                  lw=2 if k < 2 else 1)
        ax_c.plot(gg, [p["chi_p"] for p in tr.points], style, marker="o", ms=3, lw=2 if k < 2 else 1)
    ax_p.axhline(random_heading_polarization(n), color="0.4", ls=":", lw=1, label="$P_0$")
    ax_p.axvspan(0.1, 0.2, color="tab:orange", alpha=0.1, label="paper's outdoor critical region")
    ax_c.axvspan(0.1, 0.2, color="tab:orange", alpha=0.1)
    ax_p.set_ylabel("mean polarization P")
    ax_c.set_ylabel("fluctuations $\\chi_P$")
    for ax in (ax_p, ax_c):
        ax.set_xlabel("alignment gain $\\gamma_{Ali}$ (rad/s)")
        ax.grid(alpha=0.3)
    ax_p.legend(fontsize=7)
    fig.suptitle("Which imperfection of the field preset moves the transition?")
    ctx.figure(fig, "sim_to_real_factors.png", text)
    ctx.meta(seeds=seed_list, runs=runs, agents=n, preset="paper-sim, field", arena=on, g_ali=g,
             single_seeds=len(single_seeds), duration=sim.duration)
