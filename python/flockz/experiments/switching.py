"""Paper figure 5: repeated switching of g_ali between 0.075 (swarming) and 0.4 (schooling).

The builtin ``switching`` scenario (switch every 60 s, 20 switches, g_att 0.5) for seeds 0..49;
T50 and T90 of every up (swarming -> schooling) and down switch (docs/model.md section 7: 1-s moving
average of P, levels the means of the 20 s before the switch and of the last 20 s before the
next), their means with standard errors and the asymmetry ratio down/up with a bootstrap
interval. 50-m arena on by default (the field experiment flew in it).

Files: ``switches.csv`` (one row per switch), ``switching_summary.json``, ``switching_series.csv``
(seed 0), ``switching.png``, ``switching_run.npz`` (seed 0), ``meta.json``.
"""

from __future__ import annotations

import math
from typing import Any

import matplotlib.pyplot as plt
import numpy as np

from flockz import Scenario
from flockz.experiments._common import Context, fig_caption, leave_margins, seeds_for
from flockz.experiments.ramp import _series, draw_snapshots
from flockz.model import analysis
from flockz.model.batch import sweep
from flockz.model.metrics import random_heading_polarization
from flockz.model.scenario import ScheduleEvent

DESCRIPTION = "figure 5: switching 0.075 <-> 0.4, T50/T90 and their asymmetry"
FULL_SEEDS = 50
QUICK_SEEDS = 2
LOW, HIGH = 0.075, 0.4


def scenario(agents: int, arena: bool, quick: bool) -> Scenario:
    sc = Scenario.builtin("switching").replace(agents=agents).with_params(arena=arena)
    if not quick:
        return sc
    every = 40.0  # still leaves the 20-s levels on both sides of each switch
    return sc.replace(duration=5 * every, schedule=[
        ScheduleEvent(t=i * every, param="g_ali", value=(LOW, HIGH)[i % 2]) for i in range(5)])


def _boot_ratio(up: np.ndarray, down: np.ndarray, n_boot: int = 2000) -> tuple[float, float, float]:
    """Ratio of means down / up with a 95 % bootstrap interval (switches resampled)."""
    up, down = up[np.isfinite(up)], down[np.isfinite(down)]
    if up.size == 0 or down.size == 0:
        return math.nan, math.nan, math.nan
    rng = np.random.default_rng(0)
    r = []
    for _ in range(n_boot):
        u = up[rng.integers(0, up.size, up.size)].mean()
        r.append(down[rng.integers(0, down.size, down.size)].mean() / u if u > 0 else math.inf)
    if up.mean() <= 0:
        return math.nan, math.nan, math.nan
    return float(down.mean() / up.mean()), float(np.percentile(r, 2.5)), float(np.percentile(r, 97.5))


def run(ctx: Context, *, agents: int | None = None, seeds: int | None = None,
        arena: bool | None = None, **_: Any) -> None:
    n = agents or 10
    on = True if arena is None else arena
    seed_list = seeds_for(ctx.quick, FULL_SEEDS, QUICK_SEEDS, seeds)
    sc = ctx.rebase(scenario(n, on, ctx.quick))
    results = sweep(sc, None, seed_list, series=True, progress=ctx.progress)
    switch_t = sorted(e.t for e in sc.schedule if e.t > 0)
    rows: list[dict[str, Any]] = []
    for r in results:
        for sw in analysis.switching_times(r.series["t"], r.series["P"], switch_t,
                                           end=sc.duration):
            rows.append({"seed": r.seed, **sw.as_dict()})
    ctx.csv("switches.csv", rows)
    summary: dict[str, Any] = {"runs": len(results), "switches": len(rows)}
    arrays = {}
    for d in ("up", "down"):
        for key in ("t50", "t90"):
            a = np.array([x[key] for x in rows if x["direction"] == d], dtype=float)
            arrays[(d, key)] = a
            ok = a[np.isfinite(a)]
            summary[f"{key}_{d}_mean"] = float(ok.mean()) if ok.size else math.nan
            summary[f"{key}_{d}_sem"] = float(ok.std(ddof=1) / math.sqrt(ok.size)) if ok.size > 1 \
                else math.nan
            summary[f"{key}_{d}_std"] = float(ok.std(ddof=1)) if ok.size > 1 else math.nan
            summary[f"{key}_{d}_median"] = float(np.median(ok)) if ok.size else math.nan
            summary[f"{key}_{d}_n"] = int(ok.size)
            summary[f"{key}_{d}_never"] = int((~np.isfinite(a)).sum())
        levels = [x for x in rows if x["direction"] == d]
        summary[f"level_before_{d}"] = float(np.mean([x["level_before"] for x in levels])) \
            if levels else math.nan
        summary[f"level_after_{d}"] = float(np.mean([x["level_after"] for x in levels])) \
            if levels else math.nan
    for key in ("t50", "t90"):
        r_, lo, hi = _boot_ratio(arrays[("up", key)], arrays[("down", key)])
        summary[f"ratio_{key}"], summary[f"ratio_{key}_lo"], summary[f"ratio_{key}_hi"] = r_, lo, hi
    ctx.json("switching_summary.json", summary)
    ex = results[0]
    s = ex.series
    ctx.csv("switching_series.csv", [{"t": s["t"][i], "P": s["P"][i], "D": s["D"][i],
                                      "g_ali": s["g_ali"][i]} for i in range(len(s["t"]))])
    ex.save(ctx.path("switching_run.npz"))
    ctx.files.append(ctx.path("switching_run.npz"))
    _plot(ctx, sc, ex, rows, arrays, summary, switch_t, on, len(results), seed_list)
    ctx.meta(seeds=seed_list, runs=len(results), agents=n, preset=sc.preset, arena=on,
             duration=sc.duration, switch_times=switch_t)


def _plot(ctx: Context, sc: Scenario, ex: Any, rows: list[dict[str, Any]],
          arrays: dict[tuple[str, str], np.ndarray], summary: dict[str, Any],
          switch_t: list[float], arena: bool, runs: int, seed_list: list[int]) -> None:
    s = ex.series
    n = sc.agents
    p0 = random_heading_polarization(n)
    fig = plt.figure(figsize=(15, 11), constrained_layout=True)
    leave_margins(fig, 0.03)
    outer = fig.add_gridspec(3, 1, height_ratios=[1.1, 1.1, 1.2])
    ax_a = fig.add_subplot(outer[0])
    _series(ax_a, s, p0, f"A  P and D, $\\gamma_{{Ali}}$ switched {LOW:g} <-> {HIGH:g}; seed {ex.seed}")
    mid = outer[1].subgridspec(1, 2, width_ratios=[1.6, 1])
    ax_b = fig.add_subplot(mid[0])
    # A full cycle swarming -> schooling -> swarming: from before the second switch (an up one
    # after the first down) to the end of the following down level.
    up_t = [x["t_switch"] for x in rows if x["seed"] == ex.seed and x["direction"] == "up"]
    # The second up switch: the first one starts from the initial transient.
    t_up = up_t[1] if len(up_t) > 1 else up_t[0] if up_t else switch_t[0]
    every = switch_t[1] - switch_t[0] if len(switch_t) > 1 else 60.0
    z0, z1 = t_up - 0.3 * every, t_up + 2 * every
    zoom = (s["t"] >= z0) & (s["t"] <= z1)
    _series(ax_b, {k: v[zoom] for k, v in s.items() if k in ("t", "P", "D", "g_ali")}, p0,
            "B  one cycle swarming -> schooling -> swarming, with T50 (dashed) and T90 (dotted)",
            offset=1.12, pad=14)
    times: list[float] = []
    for x in rows:
        if x["seed"] == ex.seed and z0 <= x["t_switch"] <= z1:
            for key, ls in (("t50", "--"), ("t90", ":")):
                if np.isfinite(x[key]):
                    ax_b.axvline(x["t_switch"] + x[key], color="tab:red", ls=ls, lw=1)
            if len(times) < 6:
                # Snapshots just before the switch, at T50 and at T90 (the paper's t1-t6).
                times += [x["t_switch"] - 1.0] + [x["t_switch"] + x[k] for k in ("t50", "t90")
                                                  if np.isfinite(x[k])]
    times = times[:6] or [z0 + (z1 - z0) * (i + 0.5) / 6 for i in range(6)]
    labels = [f"t{i + 1}" for i in range(len(times))]
    for lab, tk in zip(labels, times, strict=True):
        ax_b.text(tk, 1.02, lab, ha="center", fontsize=8, transform=ax_b.get_xaxis_transform())
    ax_h = fig.add_subplot(mid[1])
    data, names = [], []
    for d in ("up", "down"):
        for key in ("t50", "t90"):
            a = arrays[(d, key)]
            data.append(a[np.isfinite(a)])
            names.append(f"{key.upper()} {d}")
    ax_h.boxplot(data, showmeans=True)
    ax_h.set_xticks(range(1, len(names) + 1), names)
    ax_h.set_ylabel("time after the switch (s)")
    ax_h.set_title(f"C  {summary['switches']} switches: T50 down/up = {summary['ratio_t50']:.2f}, "
                   f"T90 down/up = {summary['ratio_t90']:.2f}", loc="left", fontsize=10)
    ax_h.grid(alpha=0.3)
    snap = outer[2].subgridspec(1, len(times))
    draw_snapshots(fig, snap, s["t"], s["pos"], s["P"], times, labels)
    fig.suptitle("Switching between swarming and schooling (paper figure 5); D  X-Y snapshots "
                 "(bottom), 5-s tails")
    ctx.figure(fig, "switching.png", fig_caption(
        n, runs, ctx.label, arena, f"g_att 0.5, switch every {every:g} s; boxes over seeds "
        f"{seed_list[0]}..{seed_list[-1]}, example seed {ex.seed}"))
