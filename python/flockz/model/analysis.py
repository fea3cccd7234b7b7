"""Operational analysis of flockz runs: the measurements behind the paper's figures.

docs/model.md section 7 turns the paper's descriptions into definitions; this module implements
them as named functions on plain arrays, so that a batch run, a recording and a field log are
analysed the same way: :func:`intruder_responses` (figure 8), :func:`switching_times` (figure 5),
:func:`resample_log` (the paper's preprocessing of 1-Hz field data: Akima resampling and
Savitzky-Golay smoothing), :func:`transition_by_halfway`, :func:`transition_by_peak`,
:func:`bootstrap_transition` (where a transect passes from swarming to schooling, figures 2D
and 3) and :func:`window_metrics`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import Akima1DInterpolator
from scipy.ndimage import uniform_filter1d
from scipy.signal import savgol_filter

from flockz.model import metrics

Float = NDArray[np.float64]

__all__ = [
    "IntruderResponse",
    "ResampledLog",
    "SwitchTiming",
    "TransitionEstimate",
    "bootstrap_transition",
    "critical_line",
    "intruder_responses",
    "moving_average",
    "resample_log",
    "rolling_susceptibility",
    "switching_times",
    "transition_by_halfway",
    "transition_by_peak",
    "window_metrics",
]


# --------------------------------------------------------------------------------------------------
# Smoothing helpers


def _samples(window: float, dt: float) -> int:
    """The number of samples of a window of ``window`` seconds at spacing ``dt`` (at least 1)."""
    return max(1, int(round(window / dt)))


def moving_average(x: ArrayLike, window: float, dt: float) -> Float:
    """Centred moving average of ``window`` seconds (docs/model.md's "1-s moving average").

    Centred rather than trailing so that smoothing does not delay the crossings T50 and T90
    measure; the edges repeat the nearest sample (scipy's ``nearest`` mode).
    """
    a = np.asarray(x, dtype=float)
    w = _samples(window, dt)
    if w <= 1 or a.size == 0:
        return a.copy()
    return uniform_filter1d(a, size=w, mode="nearest")


def rolling_susceptibility(p: ArrayLike, n_agents: int, window: float, dt: float) -> Float:
    """``chi_P = N (<P^2> - <P>^2)`` over a centred rolling window of ``window`` seconds."""
    a = np.asarray(p, dtype=float)
    w = _samples(window, dt)
    if a.size == 0:
        return a.copy()
    mean = uniform_filter1d(a, size=w, mode="nearest")
    mean2 = uniform_filter1d(a * a, size=w, mode="nearest")
    return n_agents * np.maximum(mean2 - mean * mean, 0.0)


def _spacing(t: Float) -> float:
    if t.size < 2:
        raise ValueError("need at least two time samples")
    dt = float(np.median(np.diff(t)))
    if not dt > 0:
        raise ValueError("time must increase")
    return dt


# --------------------------------------------------------------------------------------------------
# Window metrics


def window_metrics(p: ArrayLike, d: ArrayLike, dmin: ArrayLike, n_agents: int) -> dict[str, float]:
    """Mean and standard deviation of P, D and d_min, and chi_P, over the samples given."""
    out: dict[str, float] = {}
    for name, x in (("p", p), ("d", d), ("dmin", dmin)):
        a = np.asarray(x, dtype=float)
        out[f"mean_{name}"] = float(a.mean()) if a.size else math.nan
        out[f"std_{name}"] = float(a.std()) if a.size else math.nan
    out["chi_p"] = metrics.susceptibility(p, n_agents)
    out["samples"] = int(np.asarray(p).size)
    return out


# --------------------------------------------------------------------------------------------------
# Intruder responses (docs/model.md section 7, paper figure 8)


@dataclass(frozen=True)
class IntruderResponse:
    """The swarm's response to one intruder approach; times in s, lengths in m."""

    approach: int
    t_in: float  #: the intruder comes within ``radius`` of B (window start)
    t_out: float  #: it leaves ``radius`` (window end)
    t_closest: float
    closest: float  #: smallest intruder-barycentre distance, m
    d_base: float  #: mean D over the baseline
    opening: float  #: max D in window - d_base, m
    chi_base: float  #: chi_P over the baseline
    fluct_amp: float  #: max 5-s rolling chi_P in window - chi_base
    velocity_change: float  #: max |V_B(t) - V_B(t_in)| in window, m/s
    t_peak: float  #: time of the peak of the smoothed D in the window
    half_recovery: float  #: from t_peak until D - d_base <= half the peak excess, s (NaN: never)
    p_base: float  #: mean P over the baseline
    p_window: float  #: mean P over the window

    def as_dict(self) -> dict[str, float]:
        return asdict(self)


def intruder_windows(t: ArrayLike, pos: ArrayLike, intruder_pos: ArrayLike,
                     intruder_approach: ArrayLike, radius: float = 25.0
                     ) -> list[tuple[int, int, int]]:
    """``(approach, i_in, i_out)`` for each approach that came within ``radius`` of B.

    ``i_in`` is the first row of the approach at or inside ``radius`` (inbound), ``i_out`` the
    last such row (outbound); an approach that never comes that close, or that is still inside
    ``radius`` when the record ends (cut short), is left out.
    """
    u = np.asarray(pos, dtype=float)
    ip = np.asarray(intruder_pos, dtype=float)
    ap = np.asarray(intruder_approach)
    dist = np.linalg.norm(ip - u.mean(axis=1), axis=1)
    out = []
    for k in np.unique(ap[ap >= 0]):
        rows = np.flatnonzero(ap == k)
        inside = rows[np.isfinite(dist[rows]) & (dist[rows] <= radius)]
        if inside.size == 0:
            continue
        i_in, i_out = int(inside[0]), int(inside[-1])
        if i_out == rows[-1] and i_out == len(ap) - 1:
            continue  # the record ended with the intruder still inside: no outbound crossing
        out.append((int(k), i_in, i_out))
    return out


def intruder_responses(t: ArrayLike, pos: ArrayLike, vel: ArrayLike, intruder_pos: ArrayLike,
                       intruder_approach: ArrayLike, *, radius: float = 25.0,
                       baseline: float = 10.0, chi_window: float = 5.0, smooth: float = 1.0,
                       p: ArrayLike | None = None, d: ArrayLike | None = None
                       ) -> list[IntruderResponse]:
    """One :class:`IntruderResponse` per approach (docs/model.md section 7).

    Window: from the intruder ``radius`` (25 m) from the barycentre B inbound to ``radius``
    outbound. Baseline: the ``baseline`` (10 s) before the window. Opening = max D in window -
    baseline mean D. Fluctuation amplification = max of the ``chi_window`` (5-s) rolling chi_P in
    window - baseline chi_P. Velocity change = max |V_B(t) - V_B(t_in)|, V_B the barycentre
    velocity. Half recovery = time from the peak of D in the window until D - D_base falls to half
    of D_peak - D_base, D smoothed by a ``smooth`` (1-s) moving average; it may end after the
    window (the swarm is still open when the intruder leaves) but not after the next approach
    starts; NaN if it never recovers by then. ``p`` and ``d`` default to values computed from
    ``vel`` and ``pos``.
    """
    time = np.asarray(t, dtype=float)
    u = np.asarray(pos, dtype=float)
    v = np.asarray(vel, dtype=float)
    ap = np.asarray(intruder_approach)
    n = u.shape[1]
    dt = _spacing(time)
    pp = metrics.polarization(v) if p is None else np.asarray(p, dtype=float)
    dd = metrics.dispersion(u) if d is None else np.asarray(d, dtype=float)
    d_smooth = moving_average(dd, smooth, dt)
    chi_roll = rolling_susceptibility(pp, n, chi_window, dt)
    vb = v.mean(axis=1)
    ip = np.asarray(intruder_pos, dtype=float)
    dist = np.linalg.norm(ip - u.mean(axis=1), axis=1)
    nb = _samples(baseline, dt)
    out: list[IntruderResponse] = []
    for k, i_in, i_out in intruder_windows(time, u, ip, ap, radius):
        b0 = i_in - nb
        if b0 < 0:
            continue  # no full baseline before the window
        base = slice(b0, i_in)
        win = slice(i_in, i_out + 1)
        d_base = float(dd[base].mean())
        chi_base = metrics.susceptibility(pp[base], n)
        opening = float(dd[win].max() - d_base)
        fluct = float(chi_roll[win].max() - chi_base)
        dv = np.linalg.norm(vb[win] - vb[i_in], axis=1)
        i_peak = i_in + int(np.argmax(d_smooth[win]))
        excess = d_smooth[i_peak] - d_base
        later = np.flatnonzero(ap[i_out + 1:] > k)
        stop = i_out + 1 + int(later[0]) if later.size else len(time)
        half = math.nan
        if excess > 0:
            below = np.flatnonzero(d_smooth[i_peak:stop] - d_base <= 0.5 * excess)
            if below.size:
                half = float(time[i_peak + int(below[0])] - time[i_peak])
        i_close = i_in + int(np.nanargmin(dist[win]))
        out.append(IntruderResponse(
            approach=k, t_in=float(time[i_in]), t_out=float(time[i_out]),
            t_closest=float(time[i_close]), closest=float(dist[i_close]), d_base=d_base,
            opening=opening, chi_base=chi_base, fluct_amp=fluct, velocity_change=float(dv.max()),
            t_peak=float(time[i_peak]), half_recovery=half, p_base=float(pp[base].mean()),
            p_window=float(pp[win].mean()),
        ))
    return out


# --------------------------------------------------------------------------------------------------
# Switching times (docs/model.md section 7, paper figure 5)


@dataclass(frozen=True)
class SwitchTiming:
    """How fast P follows one gain switch at ``t_switch``; NaN times: never crossed."""

    t_switch: float
    direction: str  #: "up" (P rises: swarming -> schooling) or "down"
    level_before: float  #: mean P over the 20 s before the switch
    level_after: float  #: mean P over the last 20 s before the next switch
    t50: float
    t90: float

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def switching_times(t: ArrayLike, p: ArrayLike, switch_times: Sequence[float], *,
                    level_window: float = 20.0, smooth: float = 1.0,
                    end: float | None = None) -> list[SwitchTiming]:
    """T50 and T90 after each switch (docs/model.md section 7).

    The levels are the means of the raw P over the ``level_window`` before the switch and over
    the last ``level_window`` before the next switch (``end``, default the end of the record, for
    the last one). T50 (T90) is the time from the switch until the ``smooth``-second moving average
    of P first crosses 50 % (90 %) of the way from the first level to the second. A switch without
    a full ``level_window`` on both sides is skipped.
    """
    time = np.asarray(t, dtype=float)
    x = np.asarray(p, dtype=float)
    dt = _spacing(time)
    ps = moving_average(x, smooth, dt)
    t_end = float(time[-1]) + dt if end is None else float(end)
    switches = sorted(float(s) for s in switch_times)
    out: list[SwitchTiming] = []
    eps = 1e-9
    for n, ts in enumerate(switches):
        tn = switches[n + 1] if n + 1 < len(switches) else t_end
        before = (time >= ts - level_window - eps) & (time < ts - eps)
        after = (time >= tn - level_window - eps) & (time < tn - eps)
        if ts - level_window < time[0] - eps or tn - level_window < ts or not before.any():
            continue
        if not after.any():
            continue
        lo, hi = float(x[before].mean()), float(x[after].mean())
        span = hi - lo
        seg = (time >= ts - eps) & (time < tn - eps)
        ts_rows = np.flatnonzero(seg)
        times = []
        for frac in (0.5, 0.9):
            level = lo + frac * span
            crossed = ps[ts_rows] >= level if span > 0 else ps[ts_rows] <= level
            hit = np.flatnonzero(crossed)
            times.append(float(time[ts_rows[hit[0]]] - ts) if hit.size else math.nan)
        out.append(SwitchTiming(t_switch=ts, direction="up" if span > 0 else "down",
                                level_before=lo, level_after=hi, t50=times[0], t90=times[1]))
    return out


# --------------------------------------------------------------------------------------------------
# Log preprocessing (paper Methods, "Preprocessing of the drone trajectory data")


@dataclass(frozen=True)
class ResampledLog:
    """Trajectories on a common time grid: ``t`` (T,), ``pos`` and ``vel`` (T, N, 3)."""

    t: Float
    pos: Float
    vel: Float


def _resample_track(t: Float, x: Float, grid: Float, sg_window: int, sg_order: int
                    ) -> tuple[Float, Float]:
    order = np.argsort(t, kind="stable")
    t, x = t[order], x[order]
    keep = np.concatenate(([True], np.diff(t) > 0))  # Akima needs strictly increasing times
    t, x = t[keep], x[keep]
    if t.size < 2:
        raise ValueError("a track needs at least two distinct time stamps")
    interp = Akima1DInterpolator(t, x, axis=0)
    pos = interp(grid)
    vel = interp.derivative()(grid)  # analytic derivative of the C1 interpolant (paper Methods)
    if sg_window >= sg_order + 2 and grid.size >= sg_window:
        # Savitzky-Golay smooths the residual noise without a lag (a symmetric window).
        vel = savgol_filter(vel, sg_window, sg_order, axis=0, mode="interp")
    return pos, vel


def resample_log(t: ArrayLike | Sequence[ArrayLike], pos: ArrayLike | Sequence[ArrayLike],
                 rate: float = 10.0, *, sg_window: float = 2.0, sg_order: int = 3,
                 t_start: float | None = None, t_stop: float | None = None) -> ResampledLog:
    """Positions logged at a low rate (1 Hz) resampled at ``rate`` Hz on a common time grid.

    As the paper's Methods describe: an Akima interpolant per agent and axis
    (``scipy.interpolate.Akima1DInterpolator``, C1, through the data points), its analytic
    derivative for the velocities, smoothed by a Savitzky-Golay filter (``sg_window`` seconds,
    polynomial order ``sg_order``; ``sg_window = 0`` skips it). ``t``/``pos`` are either one time
    vector (T,) with positions (T, N, 3), or one time vector and one (T_i, 3) track per agent
    (agents logged at their own times). The grid spans the times all agents cover (intersection),
    so no value is extrapolated, unless ``t_start``/``t_stop`` narrow it.
    """
    if rate <= 0:
        raise ValueError("rate must be > 0")
    arr_t = t if isinstance(t, np.ndarray) else None
    if arr_t is not None and arr_t.ndim == 1 and np.asarray(pos).ndim == 3:
        p = np.asarray(pos, dtype=float)
        times = [np.asarray(arr_t, dtype=float)] * p.shape[1]
        tracks = [p[:, i, :] for i in range(p.shape[1])]
    else:
        times = [np.asarray(ti, dtype=float) for ti in t]  # type: ignore[union-attr]
        tracks = [np.asarray(x, dtype=float) for x in pos]  # type: ignore[union-attr]
        if len(times) != len(tracks):
            raise ValueError("one time vector per track is needed")
    lo = max(float(ti.min()) for ti in times)
    hi = min(float(ti.max()) for ti in times)
    if t_start is not None:
        lo = max(lo, t_start)
    if t_stop is not None:
        hi = min(hi, t_stop)
    if not hi > lo:
        raise ValueError("the tracks share no time span")
    step = 1.0 / rate
    grid = np.asarray(lo + step * np.arange(int(math.floor((hi - lo) / step + 1e-9)) + 1), dtype=np.float64)
    w = int(round(sg_window * rate)) if sg_window > 0 else 0
    w = w + 1 if w % 2 == 0 and w > 0 else w  # Savitzky-Golay needs an odd window
    pos_out = np.empty((grid.size, len(tracks), 3))
    vel_out = np.empty_like(pos_out)
    for i, (ti, xi) in enumerate(zip(times, tracks, strict=True)):
        pos_out[:, i, :], vel_out[:, i, :] = _resample_track(ti, xi, grid, w, sg_order)
    return ResampledLog(t=grid, pos=pos_out, vel=vel_out)


# --------------------------------------------------------------------------------------------------
# Transition locators (figures 2D and 3)


def transition_by_halfway(g: ArrayLike, p: ArrayLike, p0: float, plateau: float | None = None
                          ) -> float:
    """The g where P first crosses halfway between ``p0`` and its plateau (linear interpolation).

    The plateau defaults to the mean of the three largest values of P along the transect (the
    saturated schooling level). NaN if the curve never crosses.
    """
    gg = np.asarray(g, dtype=float)
    pp = np.asarray(p, dtype=float)
    order = np.argsort(gg)
    gg, pp = gg[order], pp[order]
    top = float(np.sort(pp)[-3:].mean()) if plateau is None else float(plateau)
    level = 0.5 * (p0 + top)
    above = np.flatnonzero(pp >= level)
    if above.size == 0:
        return math.nan
    i = int(above[0])
    if i == 0:
        return float(gg[0])
    x0, x1, y0, y1 = gg[i - 1], gg[i], pp[i - 1], pp[i]
    return float(x0 + (level - y0) * (x1 - x0) / (y1 - y0)) if y1 != y0 else float(x1)


def transition_by_peak(g: ArrayLike, chi: ArrayLike) -> float:
    """The g of the largest chi_P along the transect."""
    gg = np.asarray(g, dtype=float)
    return float(gg[int(np.nanargmax(np.asarray(chi, dtype=float)))])


def saturation_point(g: ArrayLike, p: ArrayLike, fraction: float = 0.95) -> float:
    """The smallest g from which P stays at or above ``fraction`` of its plateau (the "saturation"
    of the paper's transect); the plateau is the mean of the three largest values."""
    gg = np.asarray(g, dtype=float)
    pp = np.asarray(p, dtype=float)
    order = np.argsort(gg)
    gg, pp = gg[order], pp[order]
    top = float(np.sort(pp)[-3:].mean())
    ok = pp >= fraction * top
    for i in range(len(gg)):
        if ok[i:].all():
            return float(gg[i])
    return math.nan


@dataclass(frozen=True)
class TransitionEstimate:
    """A locator's value on the mean curve, and its bootstrap mean, std and 95 % interval."""

    value: float
    boot_mean: float
    boot_std: float
    lo: float
    hi: float
    n_seeds: int


def bootstrap_transition(g: ArrayLike, per_seed: ArrayLike,
                         locator: Callable[[Float, Float], float], *, n_boot: int = 1000,
                         seed: int = 0) -> TransitionEstimate:
    """A transition locator with its spread over seeds.

    ``per_seed`` is (G, S): one value (mean P, or chi_P) per grid point and seed. The seeds are
    resampled with replacement ``n_boot`` times (the same seeds at every g, as the runs share
    them), the curve re-averaged and the locator applied to it.
    """
    gg = np.asarray(g, dtype=float)
    m = np.asarray(per_seed, dtype=float)
    s = m.shape[1]
    rng = np.random.default_rng(seed)
    value = locator(gg, np.nanmean(m, axis=1))
    boots = np.array([locator(gg, np.nanmean(m[:, rng.integers(0, s, s)], axis=1))
                      for _ in range(n_boot)])
    ok = boots[np.isfinite(boots)]
    if ok.size == 0:
        return TransitionEstimate(value, math.nan, math.nan, math.nan, math.nan, s)
    return TransitionEstimate(value=value, boot_mean=float(ok.mean()), boot_std=float(ok.std()),
                              lo=float(np.percentile(ok, 2.5)), hi=float(np.percentile(ok, 97.5)),
                              n_seeds=s)


def critical_line(g_ali: ArrayLike, g_att: ArrayLike, chi: ArrayLike
                  ) -> tuple[Float, Float, float, float]:
    """The line of maximal fluctuations of a phase diagram and its linear fit.

    ``chi`` is (len(g_att), len(g_ali)). For each g_att the g_ali of the largest chi_P; returns
    (g_att values, g_ali of the maxima, slope d g_ali / d g_att, intercept) of a least-squares
    line through them.
    """
    ga = np.asarray(g_ali, dtype=float)
    gt = np.asarray(g_att, dtype=float)
    c = np.asarray(chi, dtype=float)
    peaks = ga[np.nanargmax(c, axis=1)]
    if gt.size >= 2:
        slope, intercept = np.polyfit(gt, peaks, 1)
    else:
        slope, intercept = math.nan, math.nan
    return gt, peaks, float(slope), float(intercept)


def pooled_std(means: ArrayLike, stds: ArrayLike) -> float:
    """The standard deviation of all samples pooled from runs of equal length, from each run's
    mean and standard deviation (within-run and between-run spread together)."""
    m = np.asarray(means, dtype=float)
    s = np.asarray(stds, dtype=float)
    return float(np.sqrt(np.mean(s * s + (m - m.mean()) ** 2)))
