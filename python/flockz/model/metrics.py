"""Collective metrics on arrays (docs/model.md section 7, paper eqs. 21-23).

The same definitions as the Rust engine's ``metrics.rs``, vectorised over time so that they apply
to any source of states: a batch run, an MCAP log, a field recording. Arrays are ``(T, N, 3)``
for positions and velocities (a single frame ``(N, 3)`` works too).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

Float = NDArray[np.float64]


def polarization(vel: ArrayLike) -> Float:
    """``P = |sum_i v_i / |v_i|| / N``; an agent at rest contributes nothing but counts in N."""
    v = np.asarray(vel, dtype=float)
    norm = np.linalg.norm(v, axis=-1, keepdims=True)
    unit = np.divide(v, norm, out=np.zeros_like(v), where=norm > 0)
    return np.linalg.norm(unit.sum(axis=-2), axis=-1) / v.shape[-2]


def barycentre(pos: ArrayLike) -> Float:
    """``u_B``, the mean position."""
    return np.asarray(pos, dtype=float).mean(axis=-2)


def dispersion(pos: ArrayLike) -> Float:
    """``D = sqrt(mean_i |u_i - u_B|^2)``."""
    u = np.asarray(pos, dtype=float)
    d = u - u.mean(axis=-2, keepdims=True)
    return np.sqrt((d * d).sum(axis=-1).mean(axis=-1))


def min_distance(pos: ArrayLike) -> Float:
    """``d_min = min_{i<j} |u_i - u_j|`` (3D)."""
    u = np.asarray(pos, dtype=float)
    diff = u[..., :, None, :] - u[..., None, :, :]
    dist = np.sqrt((diff * diff).sum(axis=-1))
    n = u.shape[-2]
    dist[..., np.arange(n), np.arange(n)] = np.inf
    return dist.min(axis=(-1, -2))


def milling(pos: ArrayLike, vel: ArrayLike) -> Float:
    """``M = |sum_i ((u_i - u_B) x v_i)_z / (|u_i - u_B|_h |v_i|_h)| / N`` (1 for a mill)."""
    u = np.asarray(pos, dtype=float)
    v = np.asarray(vel, dtype=float)
    r = u - u.mean(axis=-2, keepdims=True)
    cross = r[..., 0] * v[..., 1] - r[..., 1] * v[..., 0]
    norm = np.hypot(r[..., 0], r[..., 1]) * np.hypot(v[..., 0], v[..., 1])
    terms = np.divide(cross, norm, out=np.zeros_like(cross), where=norm > 0)
    return np.abs(terms.sum(axis=-1)) / u.shape[-2]


def susceptibility(p: ArrayLike, n_agents: int) -> float:
    """``chi_P = N (<P^2> - <P>^2)`` over a series of polarizations."""
    x = np.asarray(p, dtype=float)
    return float(n_agents * x.var()) if x.size else math.nan


def collisions(dmin: ArrayLike, d_col: float = 0.5) -> int:
    """Number of samples with ``d_min < d_col``."""
    return int((np.asarray(dmin) < d_col).sum())


def random_heading_polarization(n_agents: int) -> float:
    """``P0 = 0.5 sqrt(pi / N)``: the polarization of N random headings (0.28 at N = 10)."""
    return 0.5 * math.sqrt(math.pi / n_agents)


def summarize(t: ArrayLike, pos: ArrayLike, vel: ArrayLike, *, t_skip: float = 60.0,
              d_col: float = 0.5) -> dict[str, float]:
    """Run summary after the transient ``t_skip``: the same fields as the engine's summary."""
    time = np.asarray(t, dtype=float)
    keep = time + 1e-9 >= t_skip
    u = np.asarray(pos, dtype=float)[keep]
    v = np.asarray(vel, dtype=float)[keep]
    n = u.shape[-2]
    p = polarization(v)
    dm = min_distance(u)
    return {
        "agents": n,
        "samples": int(keep.sum()),
        "mean_p": float(p.mean()) if p.size else math.nan,
        "std_p": float(p.std()) if p.size else math.nan,
        "mean_d": float(dispersion(u).mean()) if p.size else math.nan,
        "mean_dmin": float(dm.mean()) if p.size else math.nan,
        "min_dmin": float(dm.min()) if p.size else math.nan,
        "chi_p": susceptibility(p, n),
        "collisions": collisions(dm, d_col),
        "mean_milling": float(milling(u, v).mean()) if p.size else math.nan,
    }
