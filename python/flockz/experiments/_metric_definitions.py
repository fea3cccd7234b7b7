"""Plausible definitions of the metrics whose averaging the paper leaves open, side by side.

d_min (claim 6): the mean over ticks of the swarm's smallest 3D distance (flockz's), the run's
smallest, each drone's nearest neighbour averaged, or the smallest horizontal distance. Intruder
windows (claims 7, 8): 25 m in to 25 m out (flockz's), 25 m inbound up to the closest approach, the
intruder within 10 m of B, or every sample after the transient. Computed on one transect pair.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from flockz import Scenario
from flockz.experiments._transect import with_intruder
from flockz.model import analysis
from flockz.model.batch import sweep

#: d_min definition -> (label, function of the (T, N, 3) positions giving one value per tick).
DMIN: dict[str, str] = {
    "tick_min_3d": "mean over ticks of the smallest 3D distance (flockz, eq. 23)",
    "run_min_3d": "smallest 3D distance of the whole run",
    "nearest_mean_3d": "mean over ticks and drones of each drone's nearest-neighbour distance",
    "tick_min_xy": "mean over ticks of the smallest horizontal distance",
}
WINDOWS: dict[str, str] = {
    "in_out_25": "intruder within 25 m of B, inbound to outbound (flockz)",
    "inbound_25": "from 25 m inbound to the closest approach",
    "within_10": "intruder within 10 m of B",
    "whole_run": "every sample after the transient, intruder campaign running",
}


def _pair_dist(pos: np.ndarray, horizontal: bool = False) -> np.ndarray:
    u = pos[..., :2] if horizontal else pos
    d = np.linalg.norm(u[:, :, None, :] - u[:, None, :, :], axis=-1)
    n = pos.shape[1]
    d[:, np.arange(n), np.arange(n)] = np.inf
    return d


def _dmin_values(pos: np.ndarray, keep: np.ndarray) -> dict[str, float]:
    p = pos[keep]
    if p.shape[0] == 0:
        return {k: math.nan for k in DMIN}
    d3 = _pair_dist(p)
    per_tick = d3.min(axis=(1, 2))
    return {"tick_min_3d": float(per_tick.mean()), "run_min_3d": float(per_tick.min()),
            "nearest_mean_3d": float(d3.min(axis=2).mean()),
            "tick_min_xy": float(_pair_dist(p, True).min(axis=(1, 2)).mean())}


def _window_masks(r: Any) -> dict[str, np.ndarray]:
    s = r.series
    t = s["t"]
    after = t + 1e-9 >= float(r.scenario.params["t_skip"])
    dist = np.linalg.norm(s["intruder_pos"] - s["pos"].mean(axis=1), axis=1)
    masks = {k: np.zeros_like(after) for k in WINDOWS}
    for _k, i_in, i_out in analysis.intruder_windows(t, s["pos"], s["intruder_pos"],
                                                     s["intruder_approach"]):
        masks["in_out_25"][i_in:i_out + 1] = True
        i_c = i_in + int(np.nanargmin(dist[i_in:i_out + 1]))
        masks["inbound_25"][i_in:i_c + 1] = True
    masks["within_10"] = np.isfinite(dist) & (dist <= 10.0)
    masks["whole_run"] = after.copy()
    return {k: m & after for k, m in masks.items()}


def _transect_rows(sc: Scenario, g_values: Sequence[float], seeds: Sequence[int],
                   masks: Callable[[Any], dict[str, np.ndarray]]) -> list[dict[str, Any]]:
    rows = []
    n = sc.agents
    for g in g_values:
        for r in sweep(sc, {"g_ali": [g]}, seeds, series=True, progress=False):
            for name, keep in masks(r).items():
                p = r.series["P"][keep]
                rows.append({"g_ali": g, "seed": r.seed, "window": name,
                             "mean_p": float(p.mean()) if p.size else math.nan,
                             "chi_p": float(n * p.var()) if p.size else math.nan,
                             "mean_d": float(r.series["D"][keep].mean()) if p.size else math.nan,
                             **_dmin_values(r.series["pos"], keep)})
    return rows


def measure(base: Scenario, g_values: Sequence[float], seeds: Sequence[int]) -> list[dict[str, Any]]:
    """One row per (condition, window, g_ali, seed): P, chi_P, D and every d_min definition."""
    def baseline(r: Any) -> dict[str, np.ndarray]:
        return {"baseline": r.series["t"] + 1e-9 >= float(r.scenario.params["t_skip"])}

    rows = [{"condition": "baseline", **x} for x in _transect_rows(base, g_values, seeds, baseline)]
    rows += [{"condition": "intruder", **x}
             for x in _transect_rows(with_intruder(base), g_values, seeds, _window_masks)]
    return rows


def curves(rows: list[dict[str, Any]], condition: str, window: str, key: str
           ) -> tuple[list[float], list[float], np.ndarray]:
    """(g_ali, mean over seeds of ``key``, (G, S) matrix) for one condition and window."""
    sel = [r for r in rows if r["condition"] == condition and r["window"] == window]
    g = sorted({float(r["g_ali"]) for r in sel})
    mat = np.array([[float(r[key]) for r in sel if abs(float(r["g_ali"]) - x) < 1e-9] for x in g])
    return g, [float(np.nanmean(m)) for m in mat], mat
