"""``flockz movie RUN -o run.gif``: an animated top view with tails, the counterpart of the
paper's supplementary movies 1-7.

The run is a :class:`~flockz.model.batch.RunResult` with its states: a batch run, or one rebuilt
from a log by :func:`flockz.logs.runlog.load_run`. Each frame shows the drones, their last
``tail`` seconds of trajectory, the intruder when one flies, the arena wall, and P and time in the
title; the background is shaded by the polarization as in the paper's snapshots.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.animation import FuncAnimation, PillowWriter  # noqa: E402

from flockz.model import metrics  # noqa: E402
from flockz.model.batch import RunResult  # noqa: E402
from flockz.model.figures import caption  # noqa: E402

__all__ = ["MovieData", "make_movie", "movie_data"]


@dataclass
class MovieData:
    """What a movie needs: time (T,), positions (T, N, 3), polarization (T,), the intruder's
    positions (T, 3) or None, the arena radius or None, and a caption."""

    t: np.ndarray
    pos: np.ndarray
    p: np.ndarray
    intruder: np.ndarray | None
    arena_radius: float | None
    text: str


def movie_data(run: RunResult) -> MovieData:
    """What a movie needs of a run (a batch run with its states, or one rebuilt from a log)."""
    s = run.series
    if "pos" not in s:
        raise ValueError("the run was saved without its states (pos)")
    p = s["P"] if "P" in s else metrics.polarization(s["vel"])
    ip = s.get("intruder_pos")
    if ip is not None and not np.isfinite(ip).any():
        ip = None
    sc = run.scenario
    radius = float(sc.params["r_a"]) if sc.params.get("arena", False) else None
    return MovieData(t=s["t"] - s["t"][0], pos=s["pos"], p=p, intruder=ip, arena_radius=radius,
                     text=caption(sc.agents, 1, sc.preset, f"{sc.name}, seed {run.seed}"))


def make_movie(run: RunResult, out_gif: str | Path, *, fps: float = 10.0, speed: float = 10.0,
               tail: float = 5.0, start: float | None = None, stop: float | None = None,
               follow: bool | None = None, dpi: int = 80, max_frames: int = 2000) -> Path:
    """Write an animated GIF of ``run`` to ``out_gif``.

    ``speed`` is simulated seconds per second of movie, ``fps`` the frame rate, ``tail`` the
    length of the trails (s); ``start``/``stop`` cut the run (s). ``follow`` centres the view on
    the barycentre (default: when there is no arena). At most ``max_frames`` frames are drawn.
    """
    data = movie_data(run)
    t, pos = data.t, data.pos
    t0 = t[0] if start is None else start
    t1 = t[-1] if stop is None else stop
    step = speed / fps
    frames_t = np.arange(t0, t1 + 1e-9, step)
    if frames_t.size > max_frames:
        frames_t = np.linspace(t0, t1, max_frames)
    idx = np.clip(np.searchsorted(t, frames_t), 0, len(t) - 1)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    tail_rows = max(2, int(round(tail / dt)))
    follow = data.arena_radius is None if follow is None else follow
    if data.arena_radius is not None and not follow:
        half = data.arena_radius * 1.08
    else:
        spread = np.abs(pos[..., :2] - pos.mean(axis=1, keepdims=True)[..., :2]).max()
        half = float(min(max(6.0, spread * 1.1), 60.0))

    fig, ax = plt.subplots(figsize=(6, 6.4))
    fig.subplots_adjust(bottom=0.12)
    fig.text(0.5, 0.01, data.text, ha="center", va="bottom", fontsize=8, color="0.25")
    cmap = plt.get_cmap("Blues")
    tails = [ax.plot([], [], color="k", lw=0.8, alpha=0.7)[0] for _ in range(pos.shape[1])]
    dots = ax.plot([], [], "o", color="k", ms=4)[0]
    intr_tail = ax.plot([], [], color="tab:red", lw=1.5)[0]
    intr_dot = ax.plot([], [], "o", color="tab:red", ms=6)[0]
    if data.arena_radius is not None:
        ring = np.linspace(0, 2 * math.pi, 200)
        wall = ax.plot(data.arena_radius * np.cos(ring), data.arena_radius * np.sin(ring),
                       color="0.5", lw=1)[0]
    else:
        wall = None
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")

    def draw(k: int) -> list[Any]:
        i = int(idx[k])
        lo = max(0, i - tail_rows)
        cx, cy = (pos[i, :, 0].mean(), pos[i, :, 1].mean()) if follow else (0.0, 0.0)
        ax.set_xlim(cx - half, cx + half)
        ax.set_ylim(cy - half, cy + half)
        ax.set_facecolor(cmap(float(np.clip(data.p[i], 0, 1)) * 0.6))
        for a, line in enumerate(tails):
            line.set_data(pos[lo:i + 1, a, 0], pos[lo:i + 1, a, 1])
        dots.set_data(pos[i, :, 0], pos[i, :, 1])
        if data.intruder is not None and np.isfinite(data.intruder[i]).all():
            seg = data.intruder[lo:i + 1]
            intr_tail.set_data(seg[:, 0], seg[:, 1])
            intr_dot.set_data([data.intruder[i, 0]], [data.intruder[i, 1]])
        else:
            intr_tail.set_data([], [])
            intr_dot.set_data([], [])
        ax.set_title(f"t = {t[i]:6.1f} s   P = {data.p[i]:.2f}   ({tail:g}-s tails)")
        return [*tails, dots, intr_tail, intr_dot] + ([wall] if wall is not None else [])

    anim = FuncAnimation(fig, draw, frames=len(idx), blit=False)
    out = Path(out_gif)
    out.parent.mkdir(parents=True, exist_ok=True)
    # PillowWriter takes a float frame rate (its stub says int): the frame duration is 1000 / fps ms.
    anim.save(out, writer=PillowWriter(fps=fps), dpi=dpi)  # type: ignore[arg-type]
    plt.close(fig)
    return out
