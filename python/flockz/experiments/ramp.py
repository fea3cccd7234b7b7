"""Paper figure 4: the gain ramp (Methods, scenario 1), g_ali 0 -> 0.4, +0.025 every 60 s.

(A) P and D against time with the g_ali schedule as a step curve; (B) a zoom on two consecutive
levels around the transition with six timestamps; (C) X-Y snapshots of the swarm at those times
with 5-s tails and the background shaded by the polarization. The example is seed 0; the ramp is
also run for seeds 0..19 to give the mean P of each level (the ramp as a quasi-static transect).
The field experiments flew in the 50-m arena, so the arena is on by default.

Files: ``ramp_series.csv`` (seed 0: t, P, D, d_min, g_ali), ``ramp_levels.csv`` (per level: mean
and spread of P and D over the last 40 s of the level, over seeds), ``ramp_snapshots.csv``,
``ramp.png``, ``ramp_run.npz`` (seed 0, for ``flockz movie``), ``meta.json``.
"""

from __future__ import annotations

import argparse
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.cm import ScalarMappable
from matplotlib.colors import Normalize

from flockz import Scenario
from flockz.experiments._common import Context, fig_caption, leave_margins, seeds_for
from flockz.model import analysis
from flockz.model.batch import sweep
from flockz.model.metrics import random_heading_polarization
from flockz.model.scenario import ScheduleEvent

DESCRIPTION = "figure 4: gain-ramp time series and X-Y snapshots"
FULL_SEEDS = 20
QUICK_SEEDS = 2
TAIL = 5.0  # s of trajectory behind each drone in a snapshot (the paper's tails)
P_CMAP = "Blues"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--snapshots", type=lambda s: [float(x) for x in s.split(",")],
                        default=None, help="comma-separated snapshot times, s (default: six "
                        "times across the two levels around the transition)")


def scenario(agents: int, arena: bool, quick: bool) -> Scenario:
    sc = Scenario.builtin("ramp").replace(agents=agents).with_params(arena=arena)
    if not quick:
        return sc
    every, levels = 15.0, [0.0, 0.1, 0.2, 0.3, 0.4]
    return sc.replace(duration=every * len(levels), schedule=[
        ScheduleEvent(t=i * every, param="g_ali", value=v) for i, v in enumerate(levels)])


def level_table(results: list[Any], settle: float) -> list[dict[str, Any]]:
    """Per level of the ramp: P and D over its last ``settle`` seconds, mean and spread over seeds."""
    sc = results[0].scenario
    events = sorted((e for e in sc.schedule if e.param == "g_ali"), key=lambda e: e.t)
    rows = []
    for k, ev in enumerate(events):
        end = events[k + 1].t if k + 1 < len(events) else sc.duration
        p_means, d_means, chis = [], [], []
        for r in results:
            t = r.series["t"]
            sel = (t >= end - settle - 1e-9) & (t < end - 1e-9)
            p_means.append(r.series["P"][sel].mean())
            d_means.append(r.series["D"][sel].mean())
            chis.append(sc.agents * r.series["P"][sel].var())
        rows.append({"g_ali": ev.value, "t_start": ev.t, "t_end": end, "runs": len(results),
                     "mean_p": float(np.mean(p_means)), "std_p_runs": float(np.std(p_means)),
                     "chi_p": float(np.mean(chis)), "mean_d": float(np.mean(d_means)),
                     "std_d_runs": float(np.std(d_means))})
    return rows


def choose_snapshots(levels: list[dict[str, Any]], p0: float) -> tuple[float, float, list[float]]:
    """The zoom (two consecutive levels, the second the first at or past the halfway polarization
    between P0 and the plateau) and six evenly spread times inside it."""
    g = [lv["g_ali"] for lv in levels]
    p = [lv["mean_p"] for lv in levels]
    g_half = analysis.transition_by_halfway(g, p, p0)
    k = next((i for i, lv in enumerate(levels) if lv["g_ali"] >= g_half), len(levels) - 1)
    k = max(1, k)
    t0, t1 = levels[k - 1]["t_start"], levels[k]["t_end"]
    span = t1 - t0
    times = [t0 + span * (i + 0.5) / 6 for i in range(6)]
    return t0, t1, times


def draw_snapshots(fig: plt.Figure, spec: Any, t: np.ndarray, pos: np.ndarray, p: np.ndarray,
                   times: list[float], labels: list[str], intruder: np.ndarray | None = None,
                   plane: str = "xy") -> None:
    """Snapshots with ``TAIL``-s tails, centred on the barycentre, background shaded by P."""
    norm = Normalize(0, 1)
    cmap = plt.get_cmap(P_CMAP)
    dt = float(t[1] - t[0])
    tail_rows = max(2, int(round(TAIL / dt)))
    axis = (0, 1) if plane == "xy" else (0, 2)
    idx = [int(np.argmin(np.abs(t - tk))) for tk in times]
    half = 3.0
    for i in idx:
        seg = pos[max(0, i - tail_rows):i + 1]
        b = pos[i].mean(axis=0)
        half = max(half, float(np.abs(seg[..., axis[0]] - b[axis[0]]).max()),
                   float(np.abs(seg[..., axis[1]] - b[axis[1]]).max()))
    half *= 1.1
    half_z = max(2.0, 1.2 * max(float(np.abs(pos[i, :, 2] - pos[i, :, 2].mean()).max()) for i in idx))
    axes = [fig.add_subplot(spec[0, j]) for j in range(len(idx))]
    for ax, i, lab in zip(axes, idx, labels, strict=True):
        b = pos[i].mean(axis=0)
        ax.set_facecolor(cmap(norm(p[i]) * 0.7))  # 0.7: keep the darkest shade readable
        lo = max(0, i - tail_rows)
        for a in range(pos.shape[1]):
            ax.plot(pos[lo:i + 1, a, axis[0]] - b[axis[0]], pos[lo:i + 1, a, axis[1]] - b[axis[1]],
                    color="k", lw=0.8, alpha=0.7)
        ax.plot(pos[i, :, axis[0]] - b[axis[0]], pos[i, :, axis[1]] - b[axis[1]], "o", color="k",
                ms=3.5)
        if intruder is not None and np.isfinite(intruder[i]).all():
            seg = intruder[lo:i + 1]
            ax.plot(seg[:, axis[0]] - b[axis[0]], seg[:, axis[1]] - b[axis[1]], color="tab:red",
                    lw=1.5)
            ax.plot(intruder[i, axis[0]] - b[axis[0]], intruder[i, axis[1]] - b[axis[1]], "o",
                    color="tab:red", ms=5)
        ax.set_xlim(-half, half)
        if plane == "xy":
            ax.set_ylim(-half, half)
            ax.set_aspect("equal")
        else:
            # Altitude spreads are a few metres: an equal aspect would flatten the vertical split.
            ax.set_ylim(-half_z, half_z)
        ax.set_title(f"{lab}: t = {t[i]:.0f} s, P = {p[i]:.2f}", fontsize=8)
        ax.set_xlabel(f"{'x'} - $x_B$ (m)", fontsize=8)
        ax.tick_params(labelsize=7)
    axes[0].set_ylabel(f"{'y' if plane == 'xy' else 'z'} - ${'y' if plane == 'xy' else 'z'}_B$ (m)",
                       fontsize=8)
    fig.colorbar(ScalarMappable(norm=norm, cmap=cmap), ax=axes, shrink=0.8,
                 label="background: P", pad=0.01)


def run(ctx: Context, *, agents: int | None = None, seeds: int | None = None,
        arena: bool | None = None, snapshots: list[float] | None = None, **_: Any) -> None:
    n = agents or 10
    on = True if arena is None else arena
    seed_list = seeds_for(ctx.quick, FULL_SEEDS, QUICK_SEEDS, seeds)
    sc = ctx.rebase(scenario(n, on, ctx.quick))
    results = sweep(sc, None, seed_list, series=True, progress=ctx.progress)
    ex = results[0]
    s = ex.series
    every = sorted(e.t for e in sc.schedule)[1]
    levels = level_table(results, settle=min(40.0, 2 * every / 3))
    ctx.csv("ramp_levels.csv", levels)
    ctx.csv("ramp_series.csv", [{"t": s["t"][i], "P": s["P"][i], "D": s["D"][i],
                                 "dmin": s["dmin"][i], "g_ali": s["g_ali"][i]}
                                for i in range(len(s["t"]))])
    p0 = random_heading_polarization(n)
    z0, z1, times = choose_snapshots(levels, p0)
    if snapshots:
        times = list(snapshots)
        z0, z1 = min(times) - 10.0, max(times) + 10.0
    labels = [f"t{i + 1}" for i in range(len(times))]
    ctx.csv("ramp_snapshots.csv", [{"label": lab, "t": tk, "P": float(np.interp(tk, s["t"], s["P"])),
                                    "g_ali": float(np.interp(tk, s["t"], s["g_ali"]))}
                                   for lab, tk in zip(labels, times, strict=True)])
    ex.save(ctx.path("ramp_run.npz"))
    ctx.files.append(ctx.path("ramp_run.npz"))

    fig = plt.figure(figsize=(15, 11), constrained_layout=True)
    leave_margins(fig, 0.03)
    outer = fig.add_gridspec(4, 1, height_ratios=[1.2, 1.0, 1.1, 1.3])
    ax_a = fig.add_subplot(outer[0])
    _series(ax_a, s, p0, title="A  gain ramp: P and D against time, $\\gamma_{Ali}$ schedule "
                               f"(step curve); seed {ex.seed}")
    ax_b = fig.add_subplot(outer[1])
    zoom = (s["t"] >= z0) & (s["t"] <= z1)
    _series(ax_b, {k: v[zoom] for k, v in s.items() if k in ("t", "P", "D", "g_ali")}, p0,
            title="B  zoom on two levels around the transition", pad=14)
    for lab, tk in zip(labels, times, strict=True):
        ax_b.axvline(tk, color="0.3", lw=0.8, ls=":")
        ax_b.text(tk, 1.02, lab, ha="center", fontsize=8, transform=ax_b.get_xaxis_transform())
    ax_l = fig.add_subplot(outer[2])
    g = [lv["g_ali"] for lv in levels]
    ax_l.errorbar(g, [lv["mean_p"] for lv in levels], yerr=[lv["std_p_runs"] for lv in levels],
                  marker="o", capsize=2, label=f"mean P over the last part of each level "
                                               f"({len(results)} runs; bars: std over runs)")
    ax_l.axhline(p0, color="0.4", ls="--", lw=1, label="$P_0$")
    ax_l.set_xlabel("alignment gain $\\gamma_{Ali}$ of the level (rad/s)")
    ax_l.set_ylabel("polarization P")
    ax_l.set_ylim(0, 1.05)
    ax_l.grid(alpha=0.3)
    ax_l.legend(fontsize=8, loc="lower right")
    ax_l.set_title("ramp levels, all seeds", loc="left", fontsize=10)
    snap = outer[3].subgridspec(1, len(times))
    draw_snapshots(fig, snap, s["t"], s["pos"], s["P"], times, labels)
    fig.suptitle("Gain ramp (paper figure 4): C  X-Y snapshots (bottom) with 5-s tails")
    ctx.figure(fig, "ramp.png", fig_caption(
        n, len(results), ctx.label, on, f"g_att 0.5, g_ali +0.025 every {every:g} s; "
        f"example seed {ex.seed}, level means over seeds {seed_list[0]}..{seed_list[-1]}"))
    ctx.meta(seeds=seed_list, runs=len(results), agents=n, preset=sc.preset, arena=on,
             duration=sc.duration, snapshots=times)


def _series(ax: plt.Axes, s: dict[str, np.ndarray], p0: float, title: str, *, offset: float = 1.06,
            pad: float = 6.0) -> None:
    """P (left axis), D (right) and the g_ali schedule as a step curve (outer right axis)."""
    t = s["t"]
    ax.plot(t, s["P"], color="tab:blue", lw=0.9, label="polarization P")
    ax.axhline(p0, color="tab:blue", ls="--", lw=0.8, alpha=0.6)
    ax.set_ylim(0, 1.05)
    ax.set_ylabel("polarization P", color="tab:blue")
    ax.set_xlabel("time (s)")
    ax.grid(alpha=0.3)
    ax_d = ax.twinx()
    ax_d.plot(t, s["D"], color="tab:green", lw=0.9, label="dispersion D")
    ax_d.set_ylabel("dispersion D (m)", color="tab:green")
    ax_g = ax.twinx()
    ax_g.spines["right"].set_position(("axes", offset))
    ax_g.step(t, s["g_ali"], where="post", color="tab:orange", lw=1.8, label="$\\gamma_{Ali}$")
    ax_g.set_ylabel("$\\gamma_{Ali}$ (rad/s)", color="tab:orange")
    ax_g.set_ylim(-0.01, max(0.42, float(np.max(s["g_ali"])) * 1.05))
    ax.set_xlim(t[0], t[-1])
    ax.set_title(title, loc="left", fontsize=10, pad=pad)
    lines = [*ax.get_lines()[:1], *ax_d.get_lines(), *ax_g.get_lines()]
    ax.legend(lines, [str(ln.get_label()) for ln in lines], fontsize=8, loc="upper left")
