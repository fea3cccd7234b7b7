"""The quantities behind REPRODUCTION.md's claims, from one short reduced campaign per parameter set.

:func:`measure` runs, for one set of model parameters, a baseline and an intruder transect in the
arena, the switching scenario, frontal intruder attacks in the three regimes and unbounded
transects for N = 10 and 20 at three g_att, all with :func:`flockz.model.batch.sweep`, and returns
the quantities of :data:`QUANTITIES`. :func:`verdicts` applies the report's thresholds to them and
:func:`penalty` measures how far each claim is from "agree" (docs/sensitivity.md).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.stats import spearmanr

from flockz import Scenario
from flockz.experiments._transect import run_samples, with_intruder
from flockz.model import analysis
from flockz.model.batch import sweep
from flockz.model.grids import PHASE_G_ALI, TRANSECT_G_ALI
from flockz.model.metrics import random_heading_polarization
from flockz.model.scenario import IntruderPlan, ScheduleEvent

STEP = 0.025  # the transect's grid step, the resolution of every locator
AGREE, PARTLY, DISAGREE = "agree", "partly", "disagree"

#: Quantity -> (claim number, meaning). The order is the heat map's.
QUANTITIES: dict[str, tuple[int, str]] = {
    "halfway": (1, "g_ali where P crosses halfway between P0 and its plateau (arena)"),
    "saturation": (1, "smallest g_ali from which P stays >= 95 % of its plateau"),
    "chi_peak": (1, "g_ali of the chi_P maximum"),
    "chi_height": (2, "height of the chi_P maximum"),
    "slope_ratio": (3, "slope d g_ali / d g_att of the halfway line, N = 20 over N = 10 (unbounded)"),
    "peak_ratio": (4, "chi_P peak position N = 20 over N = 10 (unbounded, g_att 0.5)"),
    "saturation_ratio": (4, "saturation N = 20 over N = 10 (unbounded, g_att 0.5)"),
    "d_swarm": (5, "mean D in the swarming regime (m)"),
    "d_crit": (5, "mean D in the critical region (m)"),
    "d_school": (5, "mean D in the schooling regime (m)"),
    "d_rho": (5, "Spearman correlation of mean D with g_ali"),
    "dmin_swarm": (6, "mean d_min in the swarming regime (m)"),
    "dmin_crit": (6, "mean d_min in the critical region (m)"),
    "dmin_school": (6, "mean d_min in the schooling regime (m)"),
    "dmin_crit_excess": (6, "d_min in the critical region minus the larger of the other two (m)"),
    "saturation_intruder": (7, "saturation of the intruder transect (samples within 25 m)"),
    "chi_ratio_intruder": (7, "mean chi_P for g_ali >= 0.2, intruder over baseline"),
    "d_ratio_school": (8, "mean D in schooling, intruder windows over baseline"),
    "dmin_change_school": (8, "mean d_min in schooling, intruder windows minus baseline (m)"),
    "t50_up": (9, "T50 of the swarming -> schooling switches (s)"),
    "t50_down": (9, "T50 of the schooling -> swarming switches (s)"),
    "t50_ratio": (9, "T50 down over up"),
    "opening_swarm": (10, "frontal attack: opening in swarming (m)"),
    "opening_crit": (11, "frontal attack: opening in the critical region (m)"),
    "opening_school": (10, "frontal attack: opening in schooling (m)"),
    "velocity_swarm": (10, "frontal attack: velocity change in swarming (m/s)"),
    "velocity_crit": (11, "frontal attack: velocity change in the critical region (m/s)"),
    "velocity_school": (10, "frontal attack: velocity change in schooling (m/s)"),
    "recovery_swarm": (11, "frontal attack: half recovery time in swarming (s)"),
    "recovery_crit": (11, "frontal attack: half recovery time in the critical region (s)"),
    "recovery_school": (11, "frontal attack: half recovery time in schooling (s)"),
    "opening_ratio": (10, "opening swarming over schooling"),
    "velocity_ratio": (10, "velocity change schooling over swarming"),
    "crit_opening_ratio": (11, "opening critical over swarming"),
    "crit_velocity_ratio": (11, "velocity change critical over swarming"),
    "crit_recovery_margin": (11, "half recovery: fastest of swarming and schooling minus critical (s)"),
}

#: The claims :func:`verdicts` can judge from these quantities (claim 2 needs the phase diagrams).
JUDGED: tuple[int, ...] = (1, 3, 4, 5, 6, 7, 8, 9, 10, 11)


@dataclass(frozen=True)
class Size:
    """How big the reduced campaign is: grids, seeds and durations of its five parts."""

    g: tuple[float, ...] = TRANSECT_G_ALI
    seeds: int = 8  #: transect runs per g_ali and condition
    duration: float = 300.0
    t_skip: float = 60.0
    switch_seeds: int = 8
    switch_every: float = 60.0
    switches: int = 20
    attack_seeds: int = 4
    attack_duration: float = 900.0
    scale_g: tuple[float, ...] = PHASE_G_ALI
    scale_g_att: tuple[float, ...] = (0.3, 0.5, 0.7)
    scale_seeds: int = 4
    seed0: int = 0  #: seeds are seed0 .. seed0 + n - 1 in every part (common random numbers)

    def runs(self) -> int:
        """Runs per parameter set (the attack part counts its largest size, 7 g_ali)."""
        return (2 * len(self.g) * self.seeds + self.switch_seeds + 7 * self.attack_seeds
                + 2 * len(self.scale_g_att) * len(self.scale_g) * self.scale_seeds)


FULL = Size()
QUICK = Size(g=(0.025, 0.075, 0.1, 0.3, 0.4), seeds=1, duration=90.0, t_skip=30.0,
             switch_seeds=1, switch_every=40.0, switches=2, attack_seeds=1, attack_duration=200.0,
             scale_g=(0.0, 0.1, 0.4), scale_g_att=(0.3, 0.7), scale_seeds=1)


def _seeds(size: Size, n: int) -> list[int]:
    return list(range(size.seed0, size.seed0 + n))


def _mean(values: Sequence[float] | np.ndarray) -> float:
    a = np.asarray(values, dtype=float)
    a = a[np.isfinite(a)]
    return float(a.mean()) if a.size else math.nan


def _div(a: float, b: float) -> float:
    return a / b if math.isfinite(a) and math.isfinite(b) and b != 0 else math.nan


def regimes(g: Sequence[float], chi: Sequence[float], saturation: float
            ) -> tuple[list[float], list[float], list[float]]:
    """The report's regimes: critical = the two adjacent g_ali of largest summed chi_P, swarming =
    the g_ali below it, schooling = g_ali >= max(0.3, saturation)."""
    c = np.nan_to_num(np.asarray(chi, dtype=float), nan=-math.inf)
    k = max(range(len(g) - 1), key=lambda i: c[i] + c[i + 1])
    crit = [g[k], g[k + 1]]
    swarm = [x for x in g if x < crit[0] - 1e-9] or [g[0]]
    sat = 0.3 if not math.isfinite(saturation) else saturation
    school = [x for x in g if x >= max(0.3, sat) - 1e-9] or [g[-1]]
    return swarm, crit, school


def base_transect(params: Mapping[str, Any], size: Size, *, agents: int = 10, arena: bool = True,
                  preset: str = "paper-sim") -> Scenario:
    sc = Scenario.from_preset(preset, agents=agents, duration=size.duration, g_att=0.5, arena=arena)
    return sc.with_params(t_skip=size.t_skip, **params)


@dataclass
class _Runs:
    """Per-run means of one transect, (G, S) each: P, chi_P, D, d_min."""

    mean_p: np.ndarray
    chi_p: np.ndarray
    mean_d: np.ndarray
    mean_dmin: np.ndarray

    def at(self, key: str, g: Sequence[float], gs: Sequence[float]) -> np.ndarray:
        rows = [k for k, x in enumerate(g) if any(abs(x - y) < 1e-9 for y in gs)]
        return getattr(self, key)[rows].ravel()


def _transect(sc: Scenario, g: Sequence[float], seeds: Sequence[int], intruder: bool) -> _Runs:
    """One sweep over every g_ali and seed (one call: the engine's per-call cost is paid once)."""
    if intruder:
        sc = with_intruder(sc)
    shape = (len(g), len(seeds))
    out = _Runs(*(np.full(shape, math.nan) for _ in range(4)))
    for k, r in enumerate(sweep(sc, {"g_ali": list(g)}, seeds, series=True, progress=False)):
        gi, si = divmod(k, len(seeds))
        p, d, m, _w = run_samples(r, intruder)
        if p.size:
            out.mean_p[gi, si], out.chi_p[gi, si] = p.mean(), sc.agents * p.var()
            out.mean_d[gi, si], out.mean_dmin[gi, si] = d.mean(), m.mean()
    return out


def _transects(params: Mapping[str, Any], size: Size, preset: str, out: dict[str, float]
               ) -> tuple[list[float], list[float], list[float]]:
    base = base_transect(params, size, preset=preset)
    seeds = _seeds(size, size.seeds)
    g = list(size.g)
    b = _transect(base, g, seeds, intruder=False)
    i = _transect(base, g, seeds, intruder=True)
    p0 = random_heading_polarization(base.agents)
    mp_b, chi_b = np.nanmean(b.mean_p, axis=1), np.nanmean(b.chi_p, axis=1)
    mp_i, chi_i = np.nanmean(i.mean_p, axis=1), np.nanmean(i.chi_p, axis=1)
    out["halfway"] = analysis.transition_by_halfway(g, mp_b, p0)
    out["saturation"] = analysis.saturation_point(g, mp_b)
    out["chi_peak"] = analysis.transition_by_peak(g, chi_b)
    out["chi_height"] = float(np.nanmax(chi_b))
    swarm, crit, school = regimes(g, chi_b, out["saturation"])
    for name, gs in (("swarm", swarm), ("crit", crit), ("school", school)):
        out[f"d_{name}"] = _mean(b.at("mean_d", g, gs))
        out[f"dmin_{name}"] = _mean(b.at("mean_dmin", g, gs))
    out["d_rho"] = float(spearmanr(g, np.nanmean(b.mean_d, axis=1)).statistic)
    out["dmin_argmax"] = float(g[int(np.nanargmax(np.nanmean(b.mean_dmin, axis=1)))])
    out["dmin_crit_excess"] = out["dmin_crit"] - max(out["dmin_swarm"], out["dmin_school"])
    out["crit_lo"], out["crit_hi"] = crit[0], crit[1]
    out["saturation_intruder"] = analysis.saturation_point(g, mp_i)
    hi = [k for k, x in enumerate(g) if x >= 0.2 - 1e-9]
    out["chi_ratio_intruder"] = _div(_mean(chi_i[hi]), _mean(chi_b[hi]))
    db, di = b.at("mean_d", g, school), i.at("mean_d", g, school)
    out["d_ratio_school"] = _div(_mean(di), _mean(db))
    out["d_ratio_school_lo"] = _boot_lo(di, db)
    out["dmin_change_school"] = _mean(i.at("mean_dmin", g, school)) - out["dmin_school"]
    return swarm, crit, school


def _boot_lo(a: np.ndarray, b: np.ndarray, n_boot: int = 500) -> float:
    """2.5 % point of the bootstrap distribution of mean(a) / mean(b) (records resampled)."""
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    if a.size == 0 or b.size == 0 or b.mean() == 0:
        return math.nan
    rng = np.random.default_rng(0)
    r = [a[rng.integers(0, a.size, a.size)].mean() / b[rng.integers(0, b.size, b.size)].mean()
         for _ in range(n_boot)]
    return float(np.percentile(r, 2.5))


def _switching(params: Mapping[str, Any], size: Size, preset: str, out: dict[str, float]) -> None:
    sc = Scenario.builtin("switching").replace(preset=preset).with_params(**{"arena": True, **params})
    if size.switches != 20 or size.switch_every != 60.0:
        ev = size.switch_every
        sc = sc.replace(duration=(size.switches + 1) * ev, schedule=[
            ScheduleEvent(t=k * ev, param="g_ali", value=(0.075, 0.4)[k % 2])
            for k in range(size.switches + 1)])
    switch_t = sorted(e.t for e in sc.schedule if e.t > 0)
    up: list[float] = []
    down: list[float] = []
    for r in sweep(sc, None, _seeds(size, size.switch_seeds), series=True, progress=False):
        for sw in analysis.switching_times(r.series["t"], r.series["P"], switch_t, end=sc.duration):
            (up if sw.direction == "up" else down).append(sw.t50)
    out["t50_up"], out["t50_down"] = _mean(up), _mean(down)
    out["t50_ratio"] = _div(out["t50_down"], out["t50_up"])


def _subsample(gs: list[float], n: int) -> list[float]:
    if len(gs) <= n:
        return gs
    return [gs[round(k * (len(gs) - 1) / (n - 1))] for k in range(n)]


def _attacks(params: Mapping[str, Any], size: Size, preset: str, regs: tuple[list[float], ...],
             out: dict[str, float]) -> None:
    """Frontal attacks only (the angle claims 10 and 11 are judged on), every approach at 0 deg."""
    swarm, crit, school = regs
    picks = {"swarm": _subsample(swarm, 2), "crit": crit, "school": _subsample(school, 3)}
    sc = Scenario.builtin("intruder").replace(
        preset=preset, duration=size.attack_duration,
        intruder=IntruderPlan(start=size.t_skip, attack_angles=(0.0,), approaches=0),
    ).with_params(**{"arena": True, "t_skip": size.t_skip, **params})
    g_all = sorted({g for gs in picks.values() for g in gs})
    resp: dict[float, list[Any]] = {g: [] for g in g_all}
    for r in sweep(sc, {"g_ali": g_all}, _seeds(size, size.attack_seeds), series=True,
                   progress=False):
        s = r.series
        resp[float(r.scenario.params["g_ali"])] += analysis.intruder_responses(
            s["t"], s["pos"], s["vel"], s["intruder_pos"], s["intruder_approach"], p=s["P"], d=s["D"])
    for name, gs in picks.items():
        rows = [x for g in gs for x in resp[g]]
        out[f"opening_{name}"] = _mean([x.opening for x in rows])
        out[f"velocity_{name}"] = _mean([x.velocity_change for x in rows])
        out[f"recovery_{name}"] = _mean([x.half_recovery for x in rows])
    out["opening_ratio"] = _div(out["opening_swarm"], out["opening_school"])
    out["velocity_ratio"] = _div(out["velocity_school"], out["velocity_swarm"])
    out["crit_opening_ratio"] = _div(out["opening_crit"], out["opening_swarm"])
    out["crit_velocity_ratio"] = _div(out["velocity_crit"], out["velocity_swarm"])
    out["crit_recovery_margin"] = min(out["recovery_swarm"], out["recovery_school"]) - out[
        "recovery_crit"]


def _scaling(params: Mapping[str, Any], size: Size, preset: str, out: dict[str, float]) -> None:
    """Unbounded transects (as the phase diagram) for N = 10, 20 at each g_att of ``scale_g_att``."""
    seeds = _seeds(size, size.scale_seeds)
    g = list(size.scale_g)
    loc: dict[tuple[int, float], tuple[float, float, float]] = {}
    for n in (10, 20):
        base = Scenario.from_preset(preset, agents=n, duration=size.duration).with_params(
            **{"t_skip": size.t_skip, **params, "arena": False})
        res = sweep(base, {"g_att": list(size.scale_g_att), "g_ali": g}, seeds, progress=False)
        p0 = random_heading_polarization(n)
        for ga in size.scale_g_att:
            mp = [_mean([r.summary["mean_p"] for r in res if r.scenario.params["g_att"] == ga
                         and r.scenario.params["g_ali"] == x]) for x in g]
            chi = [_mean([r.summary["chi_p"] for r in res if r.scenario.params["g_att"] == ga
                          and r.scenario.params["g_ali"] == x]) for x in g]
            loc[(n, ga)] = (analysis.transition_by_halfway(g, mp, p0),
                            analysis.transition_by_peak(g, chi), analysis.saturation_point(g, mp))
    slopes = {}
    for n in (10, 20):
        pts = [(ga, loc[(n, ga)][0]) for ga in size.scale_g_att if math.isfinite(loc[(n, ga)][0])]
        xs, ys = np.array([x for x, _ in pts]), np.array([y for _, y in pts])
        slopes[n] = float(np.polyfit(xs, ys, 1)[0]) if len(pts) >= 2 else math.nan
    out["slope_10"], out["slope_20"] = slopes[10], slopes[20]
    out["slope_ratio"] = _div(slopes[20], slopes[10])
    mid = min(size.scale_g_att, key=lambda x: abs(x - 0.5))
    out["peak_ratio"] = _div(loc[(20, mid)][1], loc[(10, mid)][1])
    out["saturation_ratio"] = _div(loc[(20, mid)][2], loc[(10, mid)][2])
    out["halfway_ratio"] = _div(loc[(20, mid)][0], loc[(10, mid)][0])


def measure(params: Mapping[str, Any], size: Size = FULL, preset: str = "paper-sim"
            ) -> dict[str, float]:
    """Every quantity of :data:`QUANTITIES` (and a few helpers) for one parameter set."""
    out: dict[str, float] = {}
    regs = _transects(params, size, preset, out)
    _switching(params, size, preset, out)
    _attacks(params, size, preset, regs, out)
    _scaling(params, size, preset, out)
    return out


# --------------------------------------------------------------------------------------------------
# The report's thresholds, applied to the reduced campaign's point estimates


def _within(x: float, lo: float, hi: float) -> bool:
    return math.isfinite(x) and lo - 1e-9 <= x <= hi + 1e-9


def verdicts(q: Mapping[str, float]) -> dict[int, str]:
    """Claim number -> verdict, with the report's thresholds on the point estimates (the report
    also accepts a locator whose bootstrap interval reaches the paper's value; this does not)."""
    v: dict[int, str] = {}
    sat, peak = q["saturation"], q["chi_peak"]
    sat_ok = _within(sat, 0.1 - STEP, 0.1 + STEP)
    peak_ok = _within(peak, 0.05 - STEP / 2, 0.075 + STEP / 2)
    near = _within(sat, 0.1 - 3 * STEP, 0.1 + 3 * STEP) and _within(peak, 0.05 - 2 * STEP,
                                                                       0.075 + 2 * STEP)
    v[1] = AGREE if sat_ok and peak_ok else PARTLY if sat_ok or peak_ok or near else DISAGREE
    r = q["slope_ratio"]
    v[3] = AGREE if _within(r, 1.5, 2.67) else PARTLY if r > 1.15 else DISAGREE
    rp, rs = q["peak_ratio"], q["saturation_ratio"]
    ok = [_within(x, 1.5, 2.67) for x in (rp, rs)]
    v[4] = AGREE if all(ok) else PARTLY if any(ok) or (rp > 1.15 and rs > 1.15) else DISAGREE
    v[5] = AGREE if q["d_rho"] <= -0.8 and q["d_swarm"] > q["d_school"] else \
        PARTLY if q["d_swarm"] > q["d_school"] else DISAGREE
    v[6] = AGREE if _within(q["dmin_argmax"], q["crit_lo"] - STEP, q["crit_hi"] + STEP) else DISAGREE
    si = q["saturation_intruder"]
    v[7] = AGREE if si >= 0.25 - 1e-9 else PARTLY if si > sat + 1e-9 or q["chi_ratio_intruder"] > 1.5 \
        else DISAGREE
    lo, dm = q["d_ratio_school_lo"], q["dmin_change_school"]
    v[8] = AGREE if lo > 1.1 and dm > 0.5 else PARTLY if lo > 1.0 else DISAGREE
    t = q["t50_ratio"]
    v[9] = AGREE if _within(t, 2.0, 4.5) else PARTLY if t > 1.3 else DISAGREE
    ro, rv = q["opening_ratio"], q["velocity_ratio"]
    both = _within(ro, 4 / 3, 3.0) and _within(rv, 4 / 3, 3.0)
    v[10] = AGREE if both else PARTLY if ro > 1 and rv > 1 else DISAGREE
    checks = [q["crit_opening_ratio"] >= 0.75, _within(q["crit_velocity_ratio"], 1.2, 2.25),
              q["crit_recovery_margin"] > 0]
    v[11] = AGREE if all(checks) else PARTLY if any(checks) else DISAGREE
    return v


def _gap(x: float, lo: float, hi: float, scale: float) -> float:
    if not math.isfinite(x):
        return 4.0
    return max(0.0, lo - x, x - hi) / scale


def penalty(q: Mapping[str, float]) -> dict[int, float]:
    """Claim number -> how far the quantities are from the claim's "agree", in units of the
    claim's tolerance (0 = agree). The calibration objective is their sum (docs/sensitivity.md)."""
    p: dict[int, float] = {}
    p[1] = _gap(q["saturation"], 0.1 - STEP, 0.1 + STEP, STEP) + _gap(
        q["chi_peak"], 0.05 - STEP / 2, 0.075 + STEP / 2, STEP)
    p[3] = _gap(q["slope_ratio"], 1.5, 2.67, 0.25)
    p[4] = _gap(q["peak_ratio"], 1.5, 2.67, 0.25) + _gap(q["saturation_ratio"], 1.5, 2.67, 0.25)
    p[5] = _gap(q["d_rho"], -1.0, -0.8, 0.1)
    p[6] = _gap(q["dmin_argmax"], q["crit_lo"] - STEP, q["crit_hi"] + STEP, STEP)
    p[7] = _gap(q["saturation_intruder"], 0.25, math.inf, STEP)
    p[8] = _gap(q["d_ratio_school_lo"], 1.1 + 1e-6, math.inf, 0.05) + _gap(
        q["dmin_change_school"], 0.5 + 1e-6, math.inf, 0.1)
    p[9] = _gap(q["t50_ratio"], 2.0, 4.5, 0.25)
    p[10] = _gap(q["opening_ratio"], 4 / 3, 3.0, 0.25) + _gap(q["velocity_ratio"], 4 / 3, 3.0, 0.25)
    p[11] = (_gap(q["crit_opening_ratio"], 0.75, math.inf, 0.1)
             + _gap(q["crit_velocity_ratio"], 1.2, 2.25, 0.1)
             + _gap(q["crit_recovery_margin"], 1e-6, math.inf, 0.5))
    return p
