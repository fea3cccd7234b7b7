"""Paper figures 6, 7 and 8: the swarm's response to an approaching intruder.

Campaign (figure 8): at each g_ali of the transect (g_att 0.5), 200 runs of 900 s with 8
approaches each at attack angles 0..315 step 45; for each approach, the opening, fluctuation
amplification, velocity change and half recovery time (:func:`flockz.model.analysis.intruder_responses`).
Example (figures 6 and 7): one run whose g_ali steps through the regimes with an intruder coming
again and again: P and D against time, snapshots, and the altitudes during one approach.
Files: ``intruder_approaches.csv``, ``intruder_summary.csv``, ``intruder_response.png``,
``intruder_example.png``, ``intruder_altitude.png``, ``intruder_example.npz``, ``meta.json``.
"""

from __future__ import annotations

import math
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.colors import Normalize

from flockz import Scenario, simulate
from flockz.experiments._common import (
    Context,
    fig_caption,
    leave_margins,
    progress_iter,
    seeds_for,
)
from flockz.experiments._transect import ATTACK_ANGLES
from flockz.experiments.ramp import _series, draw_snapshots
from flockz.model import analysis, table
from flockz.model.batch import sweep
from flockz.model.grids import TRANSECT_G_ALI
from flockz.model.metrics import random_heading_polarization
from flockz.model.scenario import IntruderPlan, ScheduleEvent

DESCRIPTION = "figures 6-8: intruder campaign over attack angles and g_ali, example runs"
FULL_SEEDS = 200
QUICK_SEEDS = 2
METRICS = ("opening", "fluct_amp", "velocity_change", "half_recovery")
LABELS = {
    "opening": "A  maximal opening: max D - baseline D (m)",
    "fluct_amp": "B  fluctuation amplification: max 5-s $\\chi_P$ - baseline",
    "velocity_change": "C  maximal velocity change $|V_B(t) - V_B(t_{in})|$ (m/s)",
    "half_recovery": "D  half recovery time of D (s)",
}
EXAMPLE_LEVELS = (0.025, 0.075, 0.15, 0.225, 0.3, 0.375)


def campaign_scenario(agents: int, arena: bool, quick: bool) -> Scenario:
    sc = Scenario.builtin("intruder").replace(agents=agents).with_params(arena=arena)
    if quick:
        sc = sc.replace(duration=300.0, intruder=IntruderPlan(start=30.0,
                                                              attack_angles=ATTACK_ANGLES,
                                                              approaches=4))
        sc = sc.with_params(t_skip=30.0)
    return sc


def example_scenario(agents: int, arena: bool, quick: bool) -> Scenario:
    every = 60.0 if quick else 150.0
    levels = EXAMPLE_LEVELS[::2] if quick else EXAMPLE_LEVELS
    return Scenario.builtin("intruder").replace(
        agents=agents, duration=every * len(levels),
        intruder=IntruderPlan(start=30.0, attack_angles=ATTACK_ANGLES, approaches=0),
        schedule=[ScheduleEvent(t=i * every, param="g_ali", value=v) for i, v in enumerate(levels)],
    ).with_params(arena=arena)


def run(ctx: Context, *, agents: int | None = None, seeds: int | None = None,
        arena: bool | None = None, **_: Any) -> None:
    n = agents or 10
    on = True if arena is None else arena
    seed_list = seeds_for(ctx.quick, FULL_SEEDS, QUICK_SEEDS, seeds)
    g_list = [0.025, 0.1, 0.3] if ctx.quick else list(TRANSECT_G_ALI)
    sc = ctx.rebase(campaign_scenario(n, on, ctx.quick))
    rows: list[dict[str, Any]] = []
    # One chunk per g_ali: the 900-s series of 200 runs (about 0.3 GB) are reduced, then dropped.
    for g in progress_iter(g_list, "intruder campaign", ctx.progress):
        for r in sweep(sc, {"g_ali": [g]}, seed_list, series=True, progress=False):
            s = r.series
            for resp in analysis.intruder_responses(s["t"], s["pos"], s["vel"], s["intruder_pos"],
                                                    s["intruder_approach"], p=s["P"], d=s["D"]):
                angles = sc.intruder.attack_angles if sc.intruder else (0.0,)
                rows.append({"g_ali": g, "seed": r.seed,
                             "angle": angles[resp.approach % len(angles)], **resp.as_dict()})
    ctx.csv("intruder_approaches.csv", rows)
    summary = summarize(rows, g_list)
    ctx.csv("intruder_summary.csv", summary)
    runs = len(g_list) * len(seed_list)
    text = fig_caption(n, runs, ctx.label, on, f"{len(seed_list)} runs x {sc.duration:g} s per "
                       f"g_ali, {len(rows)} approaches, seeds {seed_list[0]}..{seed_list[-1]}; "
                       "error bars: standard error")
    _plot_response(ctx, summary, g_list, text)
    ex_sc = ctx.rebase(example_scenario(n, on, ctx.quick))
    ex = simulate(ex_sc, 0)
    ex.save(ctx.path("intruder_example.npz"))
    ctx.files.append(ctx.path("intruder_example.npz"))
    ex_text = fig_caption(n, 1, ctx.label, on, "example run, seed 0, g_att 0.5")
    _plot_example(ctx, ex, ex_text)
    _plot_altitude(ctx, ex, ex_text)
    ctx.meta(seeds=seed_list, runs=runs, agents=n, preset=sc.preset, arena=on,
             duration=sc.duration, approaches=len(rows), g_ali=g_list,
             attack_angles=list(ATTACK_ANGLES), example_levels=list(EXAMPLE_LEVELS))


def summarize(rows: list[dict[str, Any]], g_list: list[float]) -> list[dict[str, Any]]:
    """Mean, std, standard error and count of each response per (g_ali, angle) and per g_ali."""
    out = []
    for g in g_list:
        at = [r for r in rows if r["g_ali"] == g]
        groups: list[tuple[Any, list[dict[str, Any]]]] = [("all", at)]
        groups += [(a, [r for r in at if r["angle"] == a]) for a in sorted({r["angle"] for r in at})]
        for angle, sel in groups:
            row: dict[str, Any] = {"g_ali": g, "angle": angle, "approaches": len(sel)}
            row.update(table.summarize_records(sel, (*METRICS, "p_window", "p_base", "closest")))
            row["never_recovered"] = sum(1 for r in sel if not math.isfinite(r["half_recovery"]))
            out.append(row)
    return out


def _plot_response(ctx: Context, summary: list[dict[str, Any]], g_list: list[float], text: str) -> None:
    fig, axes = plt.subplots(2, 2, figsize=(12, 8.5), sharex=True, constrained_layout=True)
    leave_margins(fig, 0.04)
    angles = sorted({r["angle"] for r in summary if r["angle"] != "all"})
    for ax, key in zip(axes.flat, METRICS, strict=True):
        for a in angles:
            if a == 0.0:
                continue
            sel = [r for r in summary if r["angle"] == a]
            ax.plot([r["g_ali"] for r in sel], [r[f"{key}_mean"] for r in sel], color="0.75",
                    lw=0.8, label="other attack angles" if a == angles[1] else None)
        for a, style, lab in ((0.0, "o-", "frontal attack (0$^\\circ$)"),
                              ("all", "s--", "all angles 0..315$^\\circ$")):
            sel = [r for r in summary if r["angle"] == a]
            ax.errorbar([r["g_ali"] for r in sel], [r[f"{key}_mean"] for r in sel],
                        yerr=[r[f"{key}_sem"] for r in sel], fmt=style, ms=4, capsize=2, label=lab,
                        color="tab:red" if a == 0.0 else "k")
        ax.axvspan(0.05, 0.075, color="tab:purple", alpha=0.12,
                   label="paper's critical region 0.05-0.075")
        ax.set_title(LABELS[key], loc="left", fontsize=10)
        ax.grid(alpha=0.3)
    for ax in axes[1]:
        ax.set_xlabel("alignment gain $\\gamma_{Ali}$ (rad/s)")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("Responsiveness and resilience under intruder attack (paper figure 8)")
    ctx.figure(fig, "intruder_response.png", text)


def _distance(s: dict[str, np.ndarray]) -> np.ndarray:
    return np.linalg.norm(s["intruder_pos"] - s["pos"].mean(axis=1), axis=1)


def _shade_distance(ax: plt.Axes, t: np.ndarray, dist: np.ndarray, vmax: float = 30.0) -> None:
    """Background shading: darker the closer the intruder is to B (white when none flies)."""
    closeness = np.where(np.isfinite(dist), np.clip(1 - dist / vmax, 0, 1), 0.0)
    ylim = ax.get_ylim()
    ax.imshow(closeness[None, :], aspect="auto", cmap="Reds", vmin=0, vmax=1.6, alpha=0.6,
              extent=(t[0], t[-1], 0, 1), transform=ax.get_xaxis_transform(), zorder=0,
              interpolation="nearest")
    ax.set_ylim(ylim)  # imshow would reset the data limits to its extent


def _plot_example(ctx: Context, ex: Any, text: str) -> None:
    s = ex.series
    n = ex.scenario.agents
    p0 = random_heading_polarization(n)
    dist = _distance(s)
    fig = plt.figure(figsize=(15, 12), constrained_layout=True)
    leave_margins(fig, 0.03)
    outer = fig.add_gridspec(4, 1, height_ratios=[1.2, 1.1, 1.1, 1.1])
    ax_a = fig.add_subplot(outer[0])
    _series(ax_a, s, p0, "A  P, D and $\\gamma_{Ali}$; red shading: intruder close to the barycentre "
                         "(darkest at 0 m, none beyond 30 m)")
    _shade_distance(ax_a, s["t"], dist)
    # Zoom: the level just after the critical one (as the paper's 0.225 "right after the critical
    # region"): the third level of the example.
    events = sorted(ex.scenario.schedule, key=lambda e: e.t)
    k = min(2, len(events) - 1)
    z0 = events[k].t
    z1 = events[k + 1].t if k + 1 < len(events) else ex.scenario.duration
    ax_a.axvspan(z0, z1, fill=False, hatch="//", edgecolor="0.4", lw=0)
    zoom = (s["t"] >= z0) & (s["t"] <= z1)
    ax_b = fig.add_subplot(outer[1])
    zs = {k2: v[zoom] for k2, v in s.items() if k2 in ("t", "P", "D", "g_ali")}
    _series(ax_b, zs, p0, f"B  zoom on $\\gamma_{{Ali}}$ = {events[k].value:g} (hatched in A)")
    _shade_distance(ax_b, zs["t"], dist[zoom])
    ap = s["intruder_approach"]
    wins = [w for w in analysis.intruder_windows(s["t"], s["pos"], s["intruder_pos"], ap)
            if z0 <= s["t"][w[1]] <= z1][:2]
    times = []
    for _k, i_in, i_out in wins:
        i_c = i_in + int(np.nanargmin(dist[i_in:i_out + 1]))
        # Around the closest approach, where the intruder is inside the snapshot's view.
        tc = float(s["t"][i_c])
        times += [tc - 4.0, tc, tc + 4.0]
    times = times or [z0 + (z1 - z0) * (i + 0.5) / 6 for i in range(6)]
    labels = [f"t{i + 1}" for i in range(len(times))]
    for lab, tk in zip(labels, times, strict=True):
        ax_b.axvline(tk, color="0.3", lw=0.8, ls=":")
        ax_b.text(tk, 1.02, lab, ha="center", fontsize=8, transform=ax_b.get_xaxis_transform())
    draw_snapshots(fig, outer[2].subgridspec(1, len(times)), s["t"], s["pos"], s["P"], times,
                   labels, intruder=s["intruder_pos"], plane="xy")
    draw_snapshots(fig, outer[3].subgridspec(1, len(times)), s["t"], s["pos"], s["P"], times,
                   labels, intruder=s["intruder_pos"], plane="xz")
    fig.suptitle("Swarm response to an intruder (paper figure 6): C  X-Y and D  X-Z snapshots, "
                 "5-s tails, intruder in red")
    ctx.figure(fig, "intruder_example.png", text)


def _plot_altitude(ctx: Context, ex: Any, text: str) -> None:
    s = ex.series
    t = s["t"]
    dist = _distance(s)
    events = sorted(ex.scenario.schedule, key=lambda e: e.t)
    wins = analysis.intruder_windows(t, s["pos"], s["intruder_pos"], s["intruder_approach"])
    # One approach in the first (swarming), second (critical) and last (schooling) levels.
    picks = []
    for k, label in ((0, "swarming"), (1, "critical"), (len(events) - 1, "schooling")):
        lo = events[k].t
        hi = events[k + 1].t if k + 1 < len(events) else ex.scenario.duration
        w = next((w for w in wins if lo <= t[w[1]] < hi), None)
        if w is not None:
            picks.append((label, events[k].value, w))
    fig = plt.figure(figsize=(15, 8), constrained_layout=True)
    leave_margins(fig, 0.04)
    gs = fig.add_gridspec(2, max(1, len(picks)), height_ratios=[1, 1.3])
    ax_a = fig.add_subplot(gs[0, :])
    _series(ax_a, s, random_heading_polarization(ex.scenario.agents),
            "A  P, D and $\\gamma_{Ali}$; red shading: intruder distance; boxes: panels below")
    _shade_distance(ax_a, t, dist)
    norm = Normalize(0, 1)
    for j, (label, g, (_k, i_in, i_out)) in enumerate(picks):
        a0, a1 = max(0, i_in - 20), min(len(t) - 1, i_out + 30)
        ax_a.axvspan(t[a0], t[a1], fill=False, hatch="//", edgecolor="0.4", lw=0)
        ax = fig.add_subplot(gs[1, j])
        sl = slice(a0, a1 + 1)
        for i in range(s["pos"].shape[1]):
            ax.plot(t[sl], s["pos"][sl, i, 2], color="k", lw=0.8)
        zi = s["intruder_pos"][sl, 2]
        pts = np.column_stack([t[sl], zi]).reshape(-1, 1, 2)
        segs = np.concatenate([pts[:-1], pts[1:]], axis=1)
        lc = LineCollection(list(segs), cmap="viridis", norm=norm, lw=3)
        lc.set_array(s["P"][sl][:-1])
        ax.add_collection(lc)
        zs = np.concatenate([s["pos"][sl, :, 2].ravel(), zi[np.isfinite(zi)]])
        ax.set_ylim(float(zs.min()) - 0.5, float(zs.max()) + 0.5)
        _shade_distance(ax, t[sl], dist[sl])
        ax.set_xlim(t[a0], t[a1])
        ax.set_xlabel("time (s)")
        ax.set_ylabel("altitude z (m)")
        ax.set_title(f"{'BCD'[j]}  {label}: $\\gamma_{{Ali}}$ = {g:g}", loc="left", fontsize=10)
        ax.grid(alpha=0.3)
        if j == len(picks) - 1:
            fig.colorbar(lc, ax=ax, label="intruder line colour: swarm P")
    fig.suptitle("Vertical split of the swarm during an intruder pass (paper figure 7): drones in "
                 "black, intruder at its fixed altitude coloured by P")
    ctx.figure(fig, "intruder_altitude.png", text)
