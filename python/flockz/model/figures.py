"""Figures of one run: top view with tails, and the metric time series.

Every figure states N, the number of runs and the preset in its caption, and
uses the non-interactive Agg backend so that it draws on machines without a display.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from flockz.model.metrics import random_heading_polarization  # noqa: E402

if TYPE_CHECKING:
    from flockz.model.batch import RunResult


def caption(n_agents: int, runs: int, preset: str, extra: str = "") -> str:
    """The caption line every figure carries."""
    text = f"N = {n_agents}, {runs} run{'s' if runs != 1 else ''}, preset {preset}"
    return f"{text}; {extra}" if extra else text


def plot_run(result: RunResult, path: str | Path, tail: float = 5.0) -> Path:
    """Top view of the last positions with ``tail`` seconds of trajectory, and P, D, d_min
    against time, for one run that kept its states and metrics."""
    sc = result.scenario
    t, pos = result.series["t"], result.series["pos"]
    n = pos.shape[1]
    fig = plt.figure(figsize=(12, 5.5), constrained_layout=True)
    grid = fig.add_gridspec(3, 2, width_ratios=[1, 1.4])
    top = fig.add_subplot(grid[:, 0])
    dt = float(t[1] - t[0]) if len(t) > 1 else 1.0
    rows = max(2, int(round(tail / dt)))
    for i in range(n):
        top.plot(pos[-rows:, i, 0], pos[-rows:, i, 1], lw=1, color="tab:blue", alpha=0.6)
    top.scatter(pos[-1, :, 0], pos[-1, :, 1], s=14, color="tab:blue", zorder=3, label="agents")
    if sc.params.get("arena", False):
        ring = np.linspace(0, 2 * np.pi, 200)
        r_a = float(sc.params["r_a"])
        top.plot(r_a * np.cos(ring), r_a * np.sin(ring), color="0.6", lw=1, label="arena wall")
    ip = result.series.get("intruder_pos")
    if ip is not None and np.isfinite(ip[-rows:]).any():
        top.plot(ip[-rows:, 0], ip[-rows:, 1], color="tab:red", lw=1.5, label="intruder")
    top.set_aspect("equal", adjustable="datalim")
    top.set_xlabel("x (m)")
    top.set_ylabel("y (m)")
    top.set_title(f"top view at t = {t[-1]:.0f} s, {tail:g}-s tails")
    top.legend(loc="upper right", fontsize=8)

    axes = [fig.add_subplot(grid[r, 1]) for r in range(3)]
    axes[0].plot(t, result.series["P"], color="tab:blue")
    axes[0].axhline(random_heading_polarization(n), color="0.5", ls="--", lw=1,
                    label="random headings $P_0$")
    axes[0].set_ylabel("polarization P")
    axes[0].set_ylim(0, 1.02)
    axes[0].legend(loc="lower right", fontsize=8)
    axes[1].plot(t, result.series["D"], color="tab:green")
    axes[1].set_ylabel("dispersion D (m)")
    axes[2].plot(t, result.series["dmin"], color="tab:purple")
    axes[2].axhline(float(sc.params["d_col"]), color="tab:red", ls=":", lw=1, label="$d_{col}$")
    axes[2].set_ylabel("$d_{min}$ (m)")
    axes[2].set_xlabel("time (s)")
    axes[2].legend(loc="upper right", fontsize=8)
    for ax in axes:
        ax.axvspan(0, float(sc.params["t_skip"]), color="0.92", zorder=0)
        ax.grid(alpha=0.3)
    g_ali, g_att = sc.params["g_ali"], sc.params["g_att"]
    fig.suptitle(f"{sc.name}: g_ali = {g_ali:g}, g_att = {g_att:g}, seed {result.seed}\n"
                 + caption(n, 1, sc.preset, "grey band: transient T_skip, excluded from means"),
                 fontsize=11)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
