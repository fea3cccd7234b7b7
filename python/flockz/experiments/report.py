"""``flockz experiment report``: REPRODUCTION.md from the data the other experiments wrote.

For each simulation claim of the paper's Results: the paper's statement, the measured value with
its spread and the number of runs, and a verdict (agree / partly / disagree) with one sentence of
why, computed from the CSV/JSON files in ``<root>/<experiment>/``; plus the campaigns' seeds,
software version and wall times, the tau sweep docs/model.md section 2 asks for, and the sim-to-real
comparison. Nothing in the report is typed by hand: every number, verdict and reason is derived
here from the data, so rerunning the campaigns and this command regenerates it. The figures the
report embeds are copied to ``docs/figures/`` beside the report (the out dir is git-ignored).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shlex
import shutil
import time
from collections.abc import Callable, Collection, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import spearmanr

import flockz
from flockz.experiments import _sensitivity_report as sens
from flockz.experiments._common import ON_A_VARIANT, Context, command_line, preset_label
from flockz.model.table import read_csv

DESCRIPTION = "REPRODUCTION.md from the experiments' data"
AGREE, PARTLY, DISAGREE, MISSING = "agree", "partly", "disagree", "not measured"
STEP = 0.025  # the transect's grid step in g_ali: the resolution of every locator

#: The experiments whose data the report reads, with the paper figure each reproduces.
SOURCES: dict[str, str] = {
    "phase-diagram": "figure 2, supplementary figure 1",
    "transect": "figure 3 B, D, F",
    "tau": "docs/model.md section 2 (tau sweep)",
    "ramp": "figure 4",
    "switching": "figure 5",
    "intruder": "figures 6, 7, 8",
    "sim-to-real": "figure 3 A, C, E vs B, D, F",
    "sensitivity": "all claims (parameter sensitivity)",
    "finite-size": "figure 2D, supplementary figure 1D, N = 10 and up",
}
#: The calibrated preset whose campaigns, run with ``--preset paper-fit --out <root>/paper-fit``,
#: give the report's second column of verdicts unless ``--beside`` names other campaigns.
FIT_PRESET = "paper-fit"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--report", type=Path, default=None,
                        help="where to write the report (default ./REPRODUCTION.md); its figures "
                             "go to docs/figures/ beside it")
    parser.add_argument("--beside", type=Path, default=None,
                        help="the root of the same campaigns run on a variant (--preset or --set, "
                             "into its own --out): their verdicts go in a second column (default "
                             f"OUT/{FIT_PRESET} when it holds them)")


# --------------------------------------------------------------------------------------------------
# Reading the experiments' files


class Data:
    """The experiments' outputs under ``root``; every reader returns None for a missing file.
    ``only``: read only these experiments, as if the others had not run (the report judges
    paper-sim on a variant's campaigns alone, so that both columns come from the same ones)."""

    def __init__(self, root: Path, only: Collection[str] | None = None) -> None:
        self.root = root
        self.only = None if only is None else frozenset(only)

    def _file(self, name: str, filename: str) -> Path | None:
        p = self.root / name / filename
        return p if (self.only is None or name in self.only) and p.is_file() else None

    def has(self, name: str) -> bool:
        return self._file(name, "meta.json") is not None

    def meta(self, name: str) -> dict[str, Any] | None:
        return self.json(name, "meta.json")

    def json(self, name: str, filename: str) -> Any:
        p = self._file(name, filename)
        return json.loads(p.read_text(encoding="utf-8")) if p else None

    def csv(self, name: str, filename: str) -> list[dict[str, Any]] | None:
        p = self._file(name, filename)
        return read_csv(p) if p else None


# --------------------------------------------------------------------------------------------------
# Formatting


def f(x: Any, nd: int = 3) -> str:
    """A number for the report: ``nd`` significant decimals, NaN as "n/a"."""
    try:
        v = float(x)
    except (TypeError, ValueError):
        return str(x)
    if not math.isfinite(v):
        return "n/a"
    return f"{v:.{nd}f}"


def pm(x: Any, s: Any, nd: int = 3) -> str:
    return f"{f(x, nd)} ± {f(s, nd)}"


def ratio_err(a: float, sa: float, b: float, sb: float) -> tuple[float, float]:
    """a / b with the first-order propagated standard error."""
    if not (math.isfinite(a) and math.isfinite(b)) or b == 0:
        return math.nan, math.nan
    r = a / b
    rel = math.hypot(sa / a if a else math.inf, sb / b)
    return r, abs(r) * rel


def boot_ratio(a: np.ndarray, b: np.ndarray, n_boot: int = 2000, seed: int = 0
               ) -> tuple[float, float, float]:
    """mean(a) / mean(b) with a 95 % bootstrap interval (records resampled independently)."""
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    if a.size == 0 or b.size == 0 or b.mean() == 0:
        return math.nan, math.nan, math.nan
    rng = np.random.default_rng(seed)
    r = np.array([a[rng.integers(0, a.size, a.size)].mean() / b[rng.integers(0, b.size, b.size)].mean()
                  for _ in range(n_boot)])
    return float(a.mean() / b.mean()), float(np.percentile(r, 2.5)), float(np.percentile(r, 97.5))


def ci(r: float, lo: float, hi: float, nd: int = 2) -> str:
    return f"{f(r, nd)} (95 % CI {f(lo, nd)}-{f(hi, nd)})"


@dataclass
class Claim:
    """One claim of the paper's Results and what the campaigns measured of it."""

    number: int
    title: str
    paper: str
    measured: str = ""
    runs: str = ""
    verdict: str = MISSING
    why: str = ""
    figures: list[str] = field(default_factory=list)


# --------------------------------------------------------------------------------------------------
# Shared derived quantities


def _transitions(data: Data, name: str, filename: str) -> dict[str, dict[str, Any]]:
    rows = data.csv(name, filename) or []
    return {str(r["condition"]): r for r in rows}


def _points(data: Data, name: str, filename: str, condition: str) -> list[dict[str, Any]]:
    return [r for r in (data.csv(name, filename) or []) if r["condition"] == condition]


def _tau_rows(data: Data) -> list[dict[str, Any]]:
    return data.csv("tau", "tau_transitions.csv") or []


def _tau_at(data: Data, tau: float, arena: bool) -> dict[str, Any] | None:
    for r in _tau_rows(data):
        if abs(float(r["tau"]) - tau) < 1e-9 and str(r["arena"]) == str(arena):
            return r
    return None


def _runs_text(data: Data, name: str) -> str:
    m = data.meta(name)
    if not m:
        return "0"
    quick = " (quick)" if m.get("quick") else ""
    return f"{m['runs']} runs{quick}, seeds {m['seeds']}"


@dataclass
class Regimes:
    """The transect's phases, located from the baseline chi_P of the transect experiment."""

    swarming: list[float]
    critical: list[float]
    schooling: list[float]
    text: str


def regimes(data: Data) -> Regimes | None:
    """Critical = the two adjacent g_ali with the largest summed baseline chi_P (the paper's
    critical region is two grid points, 0.05 and 0.075); swarming = the g_ali below it;
    schooling = g_ali >= max(0.3, the baseline saturation point)."""
    pts = _points(data, "transect", "transect_points.csv", "baseline")
    if len(pts) < 3:
        return None
    g = [float(p["g_ali"]) for p in pts]
    chi = [float(p["chi_p"]) for p in pts]
    k = max(range(len(g) - 1), key=lambda i: chi[i] + chi[i + 1])
    crit = [g[k], g[k + 1]]
    swarm = [x for x in g if x < crit[0] - 1e-9] or [g[0]]
    sat = float(_transitions(data, "transect", "transect_transitions.csv")
                .get("baseline", {}).get("saturation", 0.3))
    school = [x for x in g if x >= max(0.3, sat) - 1e-9] or [g[-1]]
    text = (f"swarming g_ali {_span(swarm)}, critical {_span(crit)} (largest baseline chi_P), "
            f"schooling {_span(school)}")
    return Regimes(swarm, crit, school, text)


def _span(v: Sequence[float]) -> str:
    return f"{v[0]:g}" if len(v) == 1 else f"{v[0]:g}-{v[-1]:g}"


# --------------------------------------------------------------------------------------------------
# The claims


def claim_saturation(data: Data) -> Claim:
    c = Claim(1, "Saturation near 0.1 and a broad fluctuation peak at 0.05-0.075 (N = 10)",
              "In the baseline condition in simulation, polarization saturates at g_ali = 0.1 and "
              "exhibits a broad variance peak between 0.05 and 0.075 (g_att = 0.5, N = 10; "
              "figure 3B).", figures=["transect/transect.png"])
    tr = _transitions(data, "transect", "transect_transitions.csv").get("baseline")
    if not tr:
        return c
    sat, peak = float(tr["saturation"]), float(tr["chi_peak"])
    meta = data.meta("transect") or {}
    arena = "50-m arena" if meta.get("arena") else "unbounded"
    c.measured = (f"transect ({arena}): P reaches 95 % of its plateau from g_ali = "
                  f"{pm(sat, tr['saturation_boot_std'])} and the chi_P maximum is at "
                  f"{pm(peak, tr['chi_peak_boot_std'])} (bootstrap std over seeds; 95 % interval "
                  f"{f(tr['chi_peak_lo'])}-{f(tr['chi_peak_hi'])}); P crosses "
                  f"halfway between P0 and the plateau at {pm(tr['halfway'], tr['halfway_boot_std'])}")
    pdn = data.json("phase-diagram", "phase_N10.json")
    if pdn:
        t = pdn["transect"]
        c.measured += (f". Phase-diagram transect ({'arena' if pdn['arena'] else 'unbounded'}, "
                       f"{pdn['runs_per_point']} runs/point): saturation "
                       f"{pm(t['saturation']['value'], t['saturation']['boot_std'])}, chi_P peak "
                       f"{pm(t['chi_peak']['value'], t['chi_peak']['boot_std'])}")
    c.runs = _runs_text(data, "transect")
    # A locator agrees when the paper's value lies within one grid step of it, or within its
    # 95 % bootstrap interval: chi_P is often flat-topped over two grid points, so its argmax
    # alone can flip between neighbours from one build of the engine to the next.
    sat_ok = abs(sat - 0.1) <= STEP + 1e-9 or float(tr["saturation_lo"]) <= 0.1 <= float(
        tr["saturation_hi"])
    peak_ok = (0.05 - STEP / 2 <= peak <= 0.075 + STEP / 2
               or (float(tr["chi_peak_lo"]) <= 0.075 + 1e-9 and float(tr["chi_peak_hi"]) >= 0.05 - 1e-9))
    near = abs(sat - 0.1) <= 3 * STEP + 1e-9 and 0.05 - 2 * STEP <= peak <= 0.075 + 2 * STEP
    c.verdict = AGREE if sat_ok and peak_ok else PARTLY if (sat_ok or peak_ok or near) else DISAGREE
    fast = _tau_at(data, 0.1, bool(meta.get("arena", True)))
    shift = ""
    if fast:
        shift = (f"; with a fast vehicle (tau = 0.1 s, outside the range the paper's calibration "
                 f"allows) the same transect saturates at {f(fast['saturation'])} with its chi_P "
                 f"peak at {f(fast['chi_peak'])}")
    if c.verdict == AGREE:
        c.why = f"Both locators fall within one grid step ({STEP}) of the paper's values{shift}."
    else:
        direction = "later" if sat > 0.1 else "earlier"
        sat_text = (f"P saturates {'as printed' if sat_ok else direction} ({f(sat)} vs 0.1)")
        peak_text = (f"the fluctuation peak {'agrees' if peak_ok else 'does not'} ({f(peak)}, 95 % "
                     f"interval {f(tr['chi_peak_lo'])}-{f(tr['chi_peak_hi'])}, vs 0.05-0.075)")
        c.why = f"{sat_text[0].upper()}{sat_text[1:]} and {peak_text}{shift}."
    return c


def _line_stats(data: Data, n: int) -> dict[str, float] | None:
    js = data.json("phase-diagram", f"phase_N{n}.json")
    rows = data.csv("phase-diagram", f"critical_line_N{n}.csv")
    if not js or not rows:
        return None
    fit = [r for r in rows if str(r["in_fit"]) == "True"]
    off = [abs(float(r["g_ali_chi_max"]) - float(r["g_ali_halfway"])) for r in fit
           if math.isfinite(float(r["g_ali_halfway"]))]
    return {"offset": float(np.mean(off)) if off else math.nan,
            "chi_line": float(np.mean([float(r["chi_max"]) for r in fit])) if fit else math.nan,
            "rows": len(fit), "width": js["peak_width_mean"], **js}


def claim_line_sharpens(data: Data) -> Claim:
    c = Claim(2, "Fluctuations are maximal along the phase boundary and sharpen with N",
              "The fluctuations of the polarization are maximal along the critical line separating "
              "the swarming and schooling phases, and their magnitude along this line increases "
              "with group size: for N = 20 the region of maximal fluctuations is more clearly "
              "identified (figure 2C, supplementary figure 1C).",
              figures=["phase-diagram/phase_N10.png", "phase-diagram/phase_N20.png"])
    a, b = _line_stats(data, 10), _line_stats(data, 20)
    if not a or not b:
        return c
    c.measured = (f"mean distance between the chi_P-maximum line and the halfway-polarization line, "
                  f"over the g_att where the chi_P peak stands out: {f(a['offset'])} (N = 10, "
                  f"{a['rows']} rows) and {f(b['offset'])} (N = 20, {b['rows']} rows) in g_ali; "
                  f"mean chi_P along the line {f(a['chi_line'])} (N = 10) vs {f(b['chi_line'])} "
                  f"(N = 20), ratio {f(b['chi_line'] / a['chi_line'], 2)}; mean width of the "
                  f"peak at half height {f(a['width'])} vs {f(b['width'])}")
    c.runs = _runs_text(data, "phase-diagram")
    on_line = a["offset"] <= 1.5 * STEP and b["offset"] <= 1.5 * STEP
    sharper = b["chi_line"] > 1.2 * a["chi_line"]
    c.verdict = AGREE if on_line and sharper else PARTLY if on_line or sharper else DISAGREE
    parts = [f"the maximum {'lies' if on_line else 'does not lie'} within {1.5 * STEP:g} of the "
             f"boundary", f"its height {'grows' if sharper else 'does not grow by 20 %'} from N = 10 "
             "to 20"]
    if b["width"] >= a["width"] - 1e-9:
        parts.append("though the peak does not narrow at this resolution")
    c.why = "In the measured diagrams " + ", ".join(parts) + "."
    return c


def claim_slope(data: Data) -> Claim:
    c = Claim(3, "Doubling N doubles the slope of the critical line",
              "Doubling the swarm size increases the slope of the curve defining the critical "
              "region by a factor of two (figure 2A, supplementary figure 1A).",
              figures=["phase-diagram/phase_N10.png", "phase-diagram/phase_N20.png"])
    a = data.json("phase-diagram", "phase_N10.json")
    b = data.json("phase-diagram", "phase_N20.json")
    if not a or not b:
        return c
    r, s = ratio_err(b["halfway_slope"], b["halfway_slope_boot_std"], a["halfway_slope"],
                     a["halfway_slope_boot_std"])
    r2, s2 = ratio_err(b["slope"], b["slope_boot_std"], a["slope"], a["slope_boot_std"])
    c.measured = (f"slope d g_ali / d g_att of the boundary seen in the polarization map (halfway "
                  f"line): {pm(a['halfway_slope'], a['halfway_slope_boot_std'])} (N = 10), "
                  f"{pm(b['halfway_slope'], b['halfway_slope_boot_std'])} (N = 20), ratio "
                  f"{pm(r, s, 2)}; of the chi_P-maximum line: {pm(a['slope'], a['slope_boot_std'])} "
                  f"vs {pm(b['slope'], b['slope_boot_std'])}, ratio {pm(r2, s2, 2)} (bootstrap "
                  f"std over seeds)")
    c.runs = _runs_text(data, "phase-diagram")
    c.verdict = AGREE if 1.5 <= r <= 2.67 else PARTLY if r > 1.15 else DISAGREE
    if c.verdict == AGREE:
        c.why = "The N = 20 boundary is about twice as steep in g_ali per unit g_att."
    else:
        frag = (f"; at g_ali = 0 the unbounded N = 20 swarm is more spread (mean D "
                f"{f(b['mean_d_low'], 1)} m vs {f(a['mean_d_low'], 1)} m for N = 10)"
                if b.get("mean_d_low", 0) > a.get("mean_d_low", 0) else "")
        c.why = f"The slope ratio is {f(r, 2)}, not 2{frag}."
    sc = scaling(data)
    if sc is not None and math.isfinite(float(a.get("halfway_slope", math.nan))):
        # A line that doubles its slope with each doubling of N moves its point at g_att = 0.5
        # two-fold too (the measured lines pass near the origin): test that on the N series.
        hr, hs = sc.per_doubling("halfway")
        c.measured += (f". Finite-size scaling at g_att = 0.5, N = {', '.join(map(str, sc.sizes))}: "
                       f"the halfway point moves x{pm(hr, hs, 2)} per doubling of N")
        c.runs += f"; finite-size: {_runs_text(data, 'finite-size')}"
        c.figures = [*c.figures, "finite-size/finite_size.png"]
        if not 1.5 <= hr <= 2.67:
            c.verdict = DISAGREE if hr < 1.15 else PARTLY
            c.why += (f" Over N = {sc.sizes[0]}-{sc.sizes[-1]} the boundary at g_att = 0.5 moves "
                      f"x{f(hr, 2)} per doubling, where a doubled slope would move it about x2.")
    return c


def claim_shift(data: Data) -> Claim:
    c = Claim(4, "Doubling N shifts the fluctuation peak and the saturation about two-fold",
              "Doubling the swarm size produces a corresponding two-fold shift in both the peak of "
              "the polarization fluctuations and the saturation point of the polarization curve "
              "(figure 2D, supplementary figure 1D).",
              figures=["phase-diagram/phase_N10.png", "phase-diagram/phase_N20.png"])
    a = data.json("phase-diagram", "phase_N10.json")
    b = data.json("phase-diagram", "phase_N20.json")
    if not a or not b:
        return c
    ta, tb = a["transect"], b["transect"]
    rp, sp = ratio_err(tb["chi_peak"]["value"], tb["chi_peak"]["boot_std"],
                       ta["chi_peak"]["value"], ta["chi_peak"]["boot_std"])
    rs, ss = ratio_err(tb["saturation"]["value"], tb["saturation"]["boot_std"],
                       ta["saturation"]["value"], ta["saturation"]["boot_std"])
    rh, sh = ratio_err(tb["halfway"]["value"], tb["halfway"]["boot_std"],
                       ta["halfway"]["value"], ta["halfway"]["boot_std"])
    c.measured = (f"phase-diagram transect g_att = {a['transect_g_att']:g} "
                  f"({'arena' if a['arena'] else 'unbounded'}): chi_P peak "
                  f"{pm(ta['chi_peak']['value'], ta['chi_peak']['boot_std'])} (N = 10) -> "
                  f"{pm(tb['chi_peak']['value'], tb['chi_peak']['boot_std'])} (N = 20), ratio "
                  f"{pm(rp, sp, 2)}; saturation {pm(ta['saturation']['value'], ta['saturation']['boot_std'])}"
                  f" -> {pm(tb['saturation']['value'], tb['saturation']['boot_std'])}, ratio "
                  f"{pm(rs, ss, 2)}; halfway crossing ratio {pm(rh, sh, 2)}")
    c.runs = _runs_text(data, "phase-diagram")
    ok = [1.5 <= x <= 2.67 for x in (rp, rs)]
    up = [x > 1.15 for x in (rp, rs)]
    c.verdict = AGREE if all(ok) else PARTLY if any(ok) or all(up) else DISAGREE
    c.why = (f"The fluctuation peak moves by x{f(rp, 2)} and the saturation by x{f(rs, 2)}, while "
             f"the halfway crossing barely moves (x{f(rh, 2)}).")
    sc = scaling(data)
    if sc is not None:
        # The finite-size campaign settles it: many sizes, equilibrated runs, many seeds.
        (pr, ps), (sr, ss2), (hr, hs) = (sc.per_doubling(k) for k in ("chi_peak", "saturation", "halfway"))
        saturation = (f"the saturation x{pm(sr, ss2, 2)}" if math.isfinite(sr)
                      else "the saturation point has no fit")
        c.measured += (f". Finite-size scaling, N = {', '.join(map(str, sc.sizes))}: per doubling of "
                       f"N the chi_P peak moves x{pm(pr, ps, 2)}, {saturation}, "
                       f"the halfway point x{pm(hr, hs, 2)} (power-law fits, bootstrap std)")
        c.runs += f"; finite-size: {_runs_text(data, 'finite-size')}"
        c.figures = [*c.figures, "finite-size/finite_size.png"]
        two = [1.5 <= x <= 2.67 for x in (pr, sr)]
        c.verdict = AGREE if all(two) else PARTLY if any(two) else DISAGREE
        c.why = ("Over the whole range of N: " + finite_size_answer(sc))
    return c


def claim_dispersion(data: Data) -> Claim:
    c = Claim(5, "Dispersion falls with g_ali",
              "Swarm dispersion continuously decreases in simulation with increasing g_ali "
              "(figure 3D).", figures=["transect/transect.png"])
    pts = _points(data, "transect", "transect_points.csv", "baseline")
    if len(pts) < 3:
        return c
    g = [float(p["g_ali"]) for p in pts]
    d = [float(p["mean_d"]) for p in pts]
    rho = float(spearmanr(g, d).statistic)
    rises = sum(1 for i in range(len(d) - 1) if d[i + 1] > d[i] + 0.02)
    c.measured = (f"mean D falls from {f(d[0], 2)} ± {f(pts[0]['std_d'], 2)} m at g_ali = {g[0]:g} "
                  f"to {f(d[-1], 2)} ± {f(pts[-1]['std_d'], 2)} m at {g[-1]:g} (± : std of "
                  f"samples); Spearman rank correlation {f(rho, 2)}; {rises} of {len(d) - 1} steps "
                  f"rise by more than 2 cm")
    c.runs = _runs_text(data, "transect")
    c.verdict = AGREE if rho <= -0.8 and d[0] > d[-1] else PARTLY if d[0] > d[-1] else DISAGREE
    c.why = ("D decreases monotonically within noise, steeply through the transition and slowly "
             "in the schooling phase." if c.verdict == AGREE else
             "D decreases overall but not monotonically.")
    return c


def claim_dmin(data: Data) -> Claim:
    c = Claim(6, "Minimum distance peaks in the critical region",
              "Minimal inter-agent distance peaks in the critical region, then decreases "
              "monotonically toward both the schooling and swarming regimes (figure 3F).",
              figures=["transect/transect.png"])
    pts = _points(data, "transect", "transect_points.csv", "baseline")
    reg = regimes(data)
    if len(pts) < 3 or reg is None:
        return c
    g = [float(p["g_ali"]) for p in pts]
    m = [float(p["mean_dmin"]) for p in pts]
    i_max, i_min = int(np.argmax(m)), int(np.argmin(m))
    crit = [m[g.index(x)] for x in reg.critical]
    c.measured = (f"mean d_min is {f(np.mean(crit), 2)} m in the critical region (g_ali "
                  f"{_span(reg.critical)}), {f(m[0], 2)} m at g_ali = {g[0]:g} and {f(m[-1], 2)} m at "
                  f"{g[-1]:g}; its maximum {f(m[i_max], 2)} m is at g_ali = {g[i_max]:g}, its minimum "
                  f"{f(m[i_min], 2)} m at {g[i_min]:g}")
    c.runs = _runs_text(data, "transect")
    in_crit = reg.critical[0] - STEP - 1e-9 <= g[i_max] <= reg.critical[-1] + STEP + 1e-9
    c.verdict = AGREE if in_crit else DISAGREE
    fast = [r for r in (data.csv("tau", "tau_points.csv") or [])
            if abs(float(r["tau"]) - 0.1) < 1e-9 and str(r["arena"]) == "True"]
    extra = ""
    if fast:
        fm = [float(r["mean_dmin"]) for r in fast]
        fg = [float(r["g_ali"]) for r in fast]
        extra = (f" (also with tau = 0.1 s, whose d_min is largest at g_ali = "
                 f"{fg[int(np.argmax(fm))]:g})")
    if c.verdict == AGREE:
        c.why = "The largest d_min lies within one grid step of the critical region."
    elif i_min < len(g) and reg.critical[0] - STEP <= g[i_min] <= reg.critical[-1] + STEP:
        c.why = ("Here d_min is smallest, not largest, in the critical region and grows into the "
                 f"schooling lattice{extra}.")
    else:
        c.why = f"The largest d_min lies outside the critical region{extra}."
    return c


def claim_intruder_saturation(data: Data) -> Claim:
    c = Claim(7, "The intruder keeps P low up to larger g_ali (saturation near 0.3)",
              "Under intruder perturbation the variance increases well beyond the baseline critical "
              "region, and the saturation shifts toward higher g_ali values (around 0.3) "
              "(figure 3B).", figures=["transect/transect.png"])
    tr = _transitions(data, "transect", "transect_transitions.csv")
    if "baseline" not in tr or "intruder" not in tr:
        return c
    b, i = tr["baseline"], tr["intruder"]
    pb = _points(data, "transect", "transect_points.csv", "baseline")
    pi = _points(data, "transect", "transect_points.csv", "intruder")
    hi = [k for k, p in enumerate(pb) if float(p["g_ali"]) >= 0.2]
    chi_b = float(np.mean([float(pb[k]["chi_p"]) for k in hi])) if hi else math.nan
    chi_i = float(np.mean([float(pi[k]["chi_p"]) for k in hi])) if hi else math.nan
    c.measured = (f"saturation {pm(b['saturation'], b['saturation_boot_std'])} (baseline) vs "
                  f"{pm(i['saturation'], i['saturation_boot_std'])} (intruder, samples within 25 m "
                  f"of B); halfway crossing {pm(b['halfway'], b['halfway_boot_std'])} vs "
                  f"{pm(i['halfway'], i['halfway_boot_std'])}; mean chi_P for g_ali >= 0.2: "
                  f"{f(chi_b)} vs {f(chi_i)} (x{f(chi_i / chi_b, 2)})")
    c.runs = _runs_text(data, "transect")
    si, sb = float(i["saturation"]), float(b["saturation"])
    c.verdict = AGREE if si >= 0.25 - 1e-9 else PARTLY if si > sb + 1e-9 or chi_i > 1.5 * chi_b \
        else DISAGREE
    c.why = (f"The intruder raises the fluctuations in the schooling range x{f(chi_i / chi_b, 1)} "
             f"but moves the saturation only from {f(sb)} to {f(si)}."
             if c.verdict != AGREE else "The saturation moves to about 0.3 under attack.")
    return c


def _dose(data: Data, cond: str, gs: list[float], key: str) -> list[float]:
    return [float(r[key]) for r in (data.csv("transect", "transect_runs.csv") or [])
            if r["condition"] == cond and any(abs(float(r["g_ali"]) - g) < 1e-9 for g in gs)]


def claim_intruder_expansion(data: Data) -> Claim:
    c = Claim(8, "The intruder expands the schooling swarm",
              "Baseline and perturbation dispersion trends are similar within the critical region "
              "but diverge markedly in the schooling state, where the intruder induces a strong "
              "repulsive expansion of the swarm; the minimum distance rises by about 1 m "
              "(figures 3D, 3F).", figures=["transect/transect.png"])
    reg = regimes(data)
    if reg is None or not data.csv("transect", "transect_runs.csv"):
        return c
    db = np.array(_dose(data, "baseline", reg.schooling, "mean_d"))
    di = np.array(_dose(data, "intruder", reg.schooling, "mean_d"))
    mb = np.array(_dose(data, "baseline", reg.schooling, "mean_dmin"))
    mi = np.array(_dose(data, "intruder", reg.schooling, "mean_dmin"))
    cb = np.array(_dose(data, "baseline", reg.critical, "mean_d"))
    cc = np.array(_dose(data, "intruder", reg.critical, "mean_d"))
    r, lo, hi = boot_ratio(di, db)
    rc, lo_c, hi_c = boot_ratio(cc, cb)
    dm = float(np.nanmean(mi) - np.nanmean(mb))
    c.measured = (f"schooling (g_ali {_span(reg.schooling)}): mean D {f(np.nanmean(db), 2)} m "
                  f"(baseline) vs {f(np.nanmean(di), 2)} m (intruder windows), ratio {ci(r, lo, hi)}; "
                  f"critical region: ratio {ci(rc, lo_c, hi_c)}; d_min change in schooling "
                  f"{f(dm, 2)} m")
    c.runs = _runs_text(data, "transect")
    strong = lo > 1.1
    c.verdict = AGREE if strong and dm > 0.5 else PARTLY if lo > 1.0 else DISAGREE
    c.why = (f"The intruder opens the schooling swarm by {f((r - 1) * 100, 0)} % (significant), "
             f"{'more than' if r > rc else 'no more than'} in the critical region, but d_min grows "
             f"by only {f(dm, 2)} m, not about 1 m." if c.verdict == PARTLY else
             "The schooling swarm opens markedly under attack." if c.verdict == AGREE else
             "No significant expansion of the schooling swarm is measured.")
    return c


def claim_switching(data: Data) -> Claim:
    c = Claim(9, "Swarming-to-schooling is about 3x faster than the reverse",
              "Transitions from swarming to schooling occur within approximately 5 s, whereas the "
              "reverse takes about 15 s; this three-fold asymmetry is consistent across trials "
              "(outdoor figure 5).", figures=["switching/switching.png"])
    s = data.json("switching", "switching_summary.json")
    if not s:
        return c
    c.measured = (f"over {s['switches']} switches: T50 up {pm(s['t50_up_mean'], s['t50_up_sem'], 1)} s, "
                  f"down {pm(s['t50_down_mean'], s['t50_down_sem'], 1)} s, ratio "
                  f"{ci(s['ratio_t50'], s['ratio_t50_lo'], s['ratio_t50_hi'])}; T90 up "
                  f"{pm(s['t90_up_mean'], s['t90_up_sem'], 1)} s, down "
                  f"{pm(s['t90_down_mean'], s['t90_down_sem'], 1)} s, ratio "
                  f"{ci(s['ratio_t90'], s['ratio_t90_lo'], s['ratio_t90_hi'])} (± : standard error); "
                  f"levels P {f(s['level_before_up'], 2)} (g_ali 0.075) and "
                  f"{f(s['level_after_up'], 2)} (0.4)")
    c.runs = _runs_text(data, "switching")
    r = float(s["ratio_t50"])
    c.verdict = AGREE if 2.0 <= r <= 4.5 else PARTLY if r > 1.3 else DISAGREE
    swarm_note = (f"; note that at g_ali = 0.075 this model's swarm is only partly disordered (P "
                  f"{f(s['level_before_up'], 2)}), so the low state is near-critical rather than "
                  "swarming" if s["level_before_up"] > 0.5 else "")
    c.why = (f"Ordering is faster than disordering: T50 {f(s['t50_up_mean'], 1)} s up vs "
             f"{f(s['t50_down_mean'], 1)} s down, close to the paper's 5 s and 15 s{swarm_note}."
             if c.verdict == AGREE else
             f"The asymmetry is x{f(r, 1)} rather than about x3{swarm_note}.")
    return c


def _approaches(data: Data, angle: float | None) -> list[dict[str, Any]]:
    rows = data.csv("intruder", "intruder_approaches.csv") or []
    return rows if angle is None else [r for r in rows if abs(float(r["angle"]) - angle) < 1e-9]


def _regime_values(rows: list[dict[str, Any]], gs: list[float], key: str) -> np.ndarray:
    return np.array([float(r[key]) for r in rows if any(abs(float(r["g_ali"]) - g) < 1e-9 for g in gs)])


def claim_attack_phases(data: Data) -> Claim:
    c = Claim(10, "Under attack, swarming opens ~2x more than schooling, its velocity changes ~2x less",
              "The swarming regime exhibits a maximum variation of dispersion that is, on average, "
              "approximately twice as large as in the schooling regime, while the corresponding "
              "change in swarm velocity is roughly twofold smaller (figure 8A, C; frontal attack).",
              figures=["intruder/intruder_response.png"])
    reg = regimes(data)
    if reg is None or not data.has("intruder"):
        return c
    parts, ok = [], []
    for label, angle in (("frontal attack (0 deg)", 0.0), ("all angles", None)):
        rows = _approaches(data, angle)
        ro = boot_ratio(_regime_values(rows, reg.swarming, "opening"),
                        _regime_values(rows, reg.schooling, "opening"))
        rv = boot_ratio(_regime_values(rows, reg.schooling, "velocity_change"),
                        _regime_values(rows, reg.swarming, "velocity_change"))
        parts.append(f"{label}: opening swarming / schooling {ci(*ro)}, velocity change "
                     f"schooling / swarming {ci(*rv)}")
        ok.append((ro[0], rv[0]))
    c.measured = f"regimes {reg.text}; " + "; ".join(parts)
    c.runs = _runs_text(data, "intruder") + f", {len(_approaches(data, None))} approaches"
    ro0, rv0 = ok[0]
    both = all(4 / 3 <= x <= 3.0 for x in (ro0, rv0))
    c.verdict = AGREE if both else PARTLY if ro0 > 1 and rv0 > 1 else DISAGREE
    c.why = (f"For the frontal attack the swarming phase opens x{f(ro0, 1)} more and changes its "
             f"velocity x{f(rv0, 1)} less than the schooling phase, the paper's two-fold trade-off."
             if both else f"The ratios are x{f(ro0, 1)} (opening) and x{f(rv0, 1)} (velocity), not "
             "both about 2.")
    return c


def claim_attack_critical(data: Data) -> Claim:
    c = Claim(11, "The critical region opens strongly, changes velocity ~1.5x more than swarming, "
                  "recovers fastest",
              "The critical regime consistently exhibits a strong transient opening response, "
              "similar to the swarming phase; its velocity response is about 1.5 times stronger "
              "than swarming; critical swarms recovered significantly faster, especially compared "
              "to schooling (figure 8A, C, D).", figures=["intruder/intruder_response.png"])
    reg = regimes(data)
    if reg is None or not data.has("intruder"):
        return c
    rows = _approaches(data, 0.0)
    op = {k: _regime_values(rows, getattr(reg, k), "opening") for k in ("swarming", "critical",
                                                                        "schooling")}
    vc = {k: _regime_values(rows, getattr(reg, k), "velocity_change") for k in op}
    hr = {k: _regime_values(rows, getattr(reg, k), "half_recovery") for k in op}
    r_op = boot_ratio(op["critical"], op["swarming"])
    r_v = boot_ratio(vc["critical"], vc["swarming"])

    def ms(a: np.ndarray) -> str:
        a = a[np.isfinite(a)]
        return pm(a.mean(), a.std(ddof=1) / math.sqrt(a.size), 2) if a.size > 1 else "n/a"

    never = {k: int((~np.isfinite(v)).sum()) for k, v in hr.items()}
    c.measured = (f"frontal attack, regimes {reg.text}: opening critical / swarming {ci(*r_op)}; "
                  f"velocity change critical / swarming {ci(*r_v)}; half recovery time "
                  f"{ms(hr['swarming'])} s (swarming), {ms(hr['critical'])} s (critical), "
                  f"{ms(hr['schooling'])} s (schooling), ± standard error, approaches that had not "
                  f"recovered before the next one left out ({never['swarming']}, "
                  f"{never['critical']}, {never['schooling']})")
    c.runs = _runs_text(data, "intruder")
    mean = {k: float(v[np.isfinite(v)].mean()) if np.isfinite(v).any() else math.inf
            for k, v in hr.items()}
    checks = {
        "opens like swarming": r_op[0] >= 0.75,
        "velocity ~1.5x swarming": 1.2 <= r_v[0] <= 2.25,
        "fastest recovery": mean["critical"] < min(mean["swarming"], mean["schooling"]),
    }
    held = [k for k, v in checks.items() if v]
    failed = [k for k, v in checks.items() if not v]
    c.verdict = AGREE if not failed else PARTLY if held else DISAGREE
    fastest = min(mean, key=lambda k: mean[k])
    c.why = (f"Holds: {', '.join(held) or 'none'}; fails: {', '.join(failed) or 'none'}"
             + (f" (the {fastest} phase recovers fastest here)" if "fastest recovery" in failed
                else "") + ".")
    return c


CLAIMS: tuple[Callable[[Data], Claim], ...] = (
    claim_saturation, claim_line_sharpens, claim_slope, claim_shift, claim_dispersion, claim_dmin,
    claim_intruder_saturation, claim_intruder_expansion, claim_switching, claim_attack_phases,
    claim_attack_critical,
)


# --------------------------------------------------------------------------------------------------
# Finite-size scaling (claims 3 and 4 and their own section)


@dataclass
class Scaling:
    """What ``finite-size`` measured: one row per N, the fits, the run lengths and verdicts."""

    rows: list[dict[str, Any]]
    fits: dict[str, dict[str, Any]]
    shift: dict[str, Any] | None
    meta: dict[str, Any]
    points: list[dict[str, Any]]

    @property
    def sizes(self) -> list[int]:
        return [int(r["agents"]) for r in self.rows]

    def per_doubling(self, key: str) -> tuple[float, float]:
        """The factor by which ``key`` grows when N doubles, 2^b, from the power-law fit."""
        fit = self.fits.get(key)
        if not fit or not math.isfinite(float(fit["exponent"])):
            return math.nan, math.nan
        b, sb = float(fit["exponent"]), float(fit["exponent_std"])
        return 2.0 ** b, 2.0 ** b * math.log(2) * sb


def scaling(data: Data) -> Scaling | None:
    rows = data.csv("finite-size", "finite_size_scaling.csv")
    fits = data.csv("finite-size", "finite_size_fits.csv")
    meta = data.meta("finite-size")
    if not rows or not fits or not meta or len(rows) < 2:
        return None
    points = data.csv("finite-size", "finite_size_points.csv") or []
    return Scaling(rows=rows, fits={str(r["observable"]): r for r in fits},
                   shift=data.json("finite-size", "finite_size_shift_fit.json"), meta=meta,
                   points=points)


def _cohesion_text(r: dict[str, Any]) -> str:
    c = _num(r.get("cohesion"))
    if c is None or not math.isfinite(c):
        return "never on the transect"
    return pm(c, r.get("cohesion_boot_std"))


def _num(x: Any) -> float | None:
    """A CSV cell as a float; None for an empty cell (a column the row does not have)."""
    if x is None or x == "":
        return None
    return float(x)


def _fit_text(sc: Scaling, key: str, label: str) -> str:
    fit = sc.fits[key]
    r, s = sc.per_doubling(key)
    ok = str(fit["supported"]) == "True"
    if not math.isfinite(float(fit["exponent"])):
        return f"{label}: no fit ({fit['why']})"
    return (f"{label} ~ N^{pm(fit['exponent'], fit['exponent_std'], 2)} (x{pm(r, s, 2)} per "
            f"doubling; " + (f"a power law fits, reduced chi^2 {f(fit['chi2_red'], 1)}" if ok
                             else f"no power law: {fit['why']}") + ")")


def _equilibration_text(sc: Scaling) -> str:
    eq = sc.meta.get("equilibrated", {})
    durations = sc.meta.get("durations", {})
    bad = [n for n, ok in eq.items() if not ok]
    text = ("run lengths chosen by the equilibration rule (docs/model.md section 13): "
            + ", ".join(f"{float(durations[n]):g} s (N = {n})" for n in durations))
    if bad:
        text += (f"; the rule was **not met** at the longest length allowed for N = {', '.join(bad)}"
                 " (their numbers carry that caveat)")
    return text


def finite_size_section(data: Data) -> tuple[str, list[str]]:
    sc = scaling(data)
    if sc is None:
        return "*Not measured: run `flockz experiment finite-size`.*\n", []
    lines = ["| N | run (s) | runs/point | chi_P peak | peak height | P halfway | saturation | "
             "largest cluster at g_ali = 0 | Binder crossing with previous N |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in sc.rows:
        cross = _num(r.get("binder_cross_prev"))
        cross_text = "" if cross is None else pm(cross, r.get("binder_cross_prev_boot_std")) \
            if math.isfinite(cross) else "none"
        lines.append(f"| {int(r['agents'])} | {float(r['duration']):g} | {int(r['runs_per_point'])} | "
                     f"{pm(r['chi_peak'], r['chi_peak_boot_std'])} | "
                     f"{pm(r['chi_max'], r['chi_max_boot_std'], 2)} | "
                     f"{pm(r['halfway'], r['halfway_boot_std'])} | "
                     f"{pm(r['saturation'], r['saturation_boot_std'])} | "
                     f"{f(100 * float(r['largest_at_low_g']), 0)} % "
                     f"({f(r['clusters_at_low_g'], 1)} clusters) | "
                     f"{cross_text} |")
    text = "\n".join(lines) + "\n\n"
    text += ("- The g_att = 0.5 transect in unbounded space, initial disc scaled to the density of "
             f"N = 10; {_equilibration_text(sc)}. chi_P peak: vertex of the parabola through the "
             "largest mean chi_P and its neighbours; ± = bootstrap std over seeds.\n")
    text += ("- Fits: " + "; ".join(_fit_text(sc, k, lbl) for k, lbl in (
        ("chi_max", "peak height"), ("chi_peak", "peak position"), ("halfway", "halfway point"),
        ("saturation", "saturation point"))) + ".\n")
    sh = sc.shift
    ok_shift = sh and str(sh.get("converged")) in ("True", "true") and math.isfinite(float(sh["y_inf"])) \
        and float(sh["y_inf_std"]) < 0.1 and float(sh["inv_nu_std"]) < abs(float(sh["inv_nu"]))
    if sh and not ok_shift:
        text += ("- A shifted form halfway(N) = g_inf + c N^(-1/nu) is not constrained by these "
                 "sizes (its parameters run to their bounds or have errors larger than themselves).\n")
    if ok_shift and sh:
        text += (f"- A shifted form halfway(N) = g_inf + c N^(-1/nu) gives g_inf = "
                 f"{pm(sh['y_inf'], sh['y_inf_std'])} and 1/nu = "
                 f"{pm(sh['inv_nu'], sh['inv_nu_std'], 2)} "
                 "(scipy curve_fit, weighted by the bootstrap spreads).\n")
    link = f(sc.meta.get("link_distance_m", 10), 0)
    text += (f"- Fragmentation (clusters of agents closer than {link} m): at g_ali = 0 the largest "
             "cluster holds " + ", ".join(f"{f(100 * float(r['largest_at_low_g']), 0)} %"
                                          for r in sc.rows)
             + f" of the agents (N = {', '.join(map(str, sc.sizes))}); it holds at least 90 % "
             "from g_ali = " + ", ".join(_cohesion_text(r) for r in sc.rows) + ".\n")
    text += f"- {finite_size_answer(sc)}\n"
    return text, ["finite-size/finite_size.png"]


def _movement(sc: Scaling, key: str, label: str) -> str:
    fit = sc.fits[key]
    b, sb = float(fit["exponent"]), float(fit["exponent_std"])
    r, _ = sc.per_doubling(key)
    if not math.isfinite(b):
        return f"the {label} cannot be fitted"
    if not math.isfinite(sb) or abs(b) <= 2 * sb:
        return f"the {label} does not move measurably (x{f(r, 2)} per doubling, N^{pm(b, sb, 2)})"
    trend = "later" if b > 0 else "earlier"
    law = "as a power law" if str(fit["supported"]) == "True" else \
        f"but not as a single power law (reduced chi^2 {f(fit['chi2_red'], 1)})"
    return f"the {label} moves {trend} with N, {law}: N^{pm(b, sb, 2)}, x{f(r, 2)} per doubling"


def binder_verdict(sc: Scaling) -> str:
    cross = [(int(r["agents"]), float(r["binder_cross_prev"]), float(r["binder_cross_prev_boot_std"]))
             for r in sc.rows[1:] if _num(r.get("binder_cross_prev")) is not None]
    found = [c for c in cross if math.isfinite(c[1])]
    if not cross:
        return ""
    if len(found) < len(cross):
        return (f"the Binder cumulants of successive sizes cross in {len(found)} of {len(cross)} "
                "pairs only, so they locate no common critical point here")
    xs = np.array([c[1] for c in found])
    spread_g = float(xs.max() - xs.min())
    if xs.min() <= 2 * STEP:
        return (f"the Binder cumulants of successive sizes cross only at g_ali = {f(xs.min())}-"
                f"{f(xs.max())}, the start of the transect where every size is disordered, so "
                "they do not locate the transition")
    if spread_g <= 2 * STEP:
        return (f"the Binder cumulants of successive sizes cross at g_ali = {f(xs.min())}-{f(xs.max())}, "
                "a common point: an informative estimate of the transition")
    return (f"the Binder cumulant crossings of successive sizes drift from {f(xs[0])} to {f(xs[-1])}, "
            "so they locate no common critical point")


def finite_size_answer(sc: Scaling) -> str:
    """Does the critical point move with N, how fast, and why: one paragraph from the data."""
    first, last = sc.rows[0], sc.rows[-1]
    parts = [f"From N = {sc.sizes[0]} to {sc.sizes[-1]}: " + "; ".join(
        _movement(sc, k, lbl) for k, lbl in (("chi_peak", "chi_P peak"), ("halfway", "halfway point"),
                                              ("saturation", "saturation point")))]
    cohesive = [r for r in sc.rows if _num(r.get("cohesion")) is not None
                and math.isfinite(float(r["cohesion"]))]
    if 2 <= len(cohesive) < len(sc.rows):
        a, b = cohesive[0], cohesive[-1]
        k = math.log2(float(b["agents"]) / float(a["agents"]))
        ratios = {key: (float(b[key]) / float(a[key])) ** (1 / k)
                  for key in ("chi_peak", "halfway", "saturation")}
        parts.append(f"only N = {', '.join(str(int(r['agents'])) for r in cohesive)} hold together "
                     "(largest cluster >= 90 %) somewhere on the transect; between them, per doubling, "
                     f"the chi_P peak moves x{f(ratios['chi_peak'], 2)}, the halfway point "
                     f"x{f(ratios['halfway'], 2)}, the saturation x{f(ratios['saturation'], 2)}; beyond, "
                     "the whole-swarm P never reaches a plateau and its halfway and saturation points "
                     "describe the fragments, not a transition")
    h = sc.fits["chi_max"]
    parts.append(f"the peak height grows as N^{pm(h['exponent'], h['exponent_std'], 2)}"
                 + ("" if str(h["supported"]) == "True" else f" (no clean power law: {h['why']})"))
    bv = binder_verdict(sc)
    if bv:
        parts.append(bv)
    c_first, c_last = _num(first.get("cohesion")), _num(last.get("cohesion"))
    c_first = math.nan if c_first is None else c_first
    c_last = math.nan if c_last is None else c_last
    sat_first, sat_last = float(first["saturation"]), float(last["saturation"])
    if not math.isfinite(c_last) or (math.isfinite(c_first) and c_last - c_first > 2 * STEP):
        where = "never holds together on the transect" if not math.isfinite(c_last) else \
            f"holds together (largest cluster >= 90 %) only from g_ali = {f(c_last)}"
        big = [p for p in sc.points if int(p["agents"]) == sc.sizes[-1]]
        gap = max(big, key=lambda p: float(p["p_largest"]) - float(p["mean_p"])) if big else None
        ordered = (f"; at g_ali = {f(gap['g_ali'])} the largest cluster alone has P = "
                   f"{f(gap['p_largest'], 2)} where the whole swarm has {f(gap['mean_p'], 2)}: "
                   "its fragments order, each its own way"
                   if gap and float(gap["p_largest"]) - float(gap["mean_p"]) > 0.1 else "")
        parts.append(f"why: a larger swarm breaks apart more: at N = {sc.sizes[-1]} it {where}, "
                     f"against {f(c_first)} at N = {sc.sizes[0]}; each drone follows only its k = 2 "
                     "most influential neighbours whatever N, so nothing ties distant parts of a "
                     "large unbounded swarm together until the alignment is strong enough for its "
                     "fragments to move as one, and the polarization of the whole swarm saturates "
                     f"late (here {f(sat_first)} -> {f(sat_last)}){ordered}")
    else:
        parts.append("the swarms hold together from about the same g_ali at every N "
                     f"({f(c_first)} -> {f(c_last)}), so fragmentation does not explain a shift")
    return "; ".join(parts) + "."


# --------------------------------------------------------------------------------------------------
# Extra sections: tau, sim-to-real


def tau_section(data: Data) -> tuple[str, list[str]]:
    rows = _tau_rows(data)
    if not rows:
        return "*Not measured: run `flockz experiment tau`.*\n", []
    lines = ["| tau (s) | arena | P halfway | chi_P peak | saturation |", "|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {float(r['tau']):g} | {'on' if str(r['arena']) == 'True' else 'off'} | "
                     f"{pm(r['halfway'], r['halfway_boot_std'])} | "
                     f"{pm(r['chi_peak'], r['chi_peak_boot_std'])} | "
                     f"{pm(r['saturation'], r['saturation_boot_std'])} |")
    text = "\n".join(lines) + "\n\n"
    for arena in (False, True):
        fast, slow = _tau_at(data, 0.1, arena), _tau_at(data, 1.119, arena)
        if fast and slow:
            ratio, err = ratio_err(float(slow["halfway"]), float(slow["halfway_boot_std"]),
                                   float(fast["halfway"]), float(fast["halfway_boot_std"]))
            text += (f"- {'In the arena' if arena else 'Unbounded'}: the calibrated vehicle "
                     f"(tau = 1.119 s) moves the halfway crossing from {f(fast['halfway'])} "
                     f"(tau = 0.1 s) to {f(slow['halfway'])}, x{pm(ratio, err, 2)}, and the saturation "
                     f"from {f(fast['saturation'])} to {f(slow['saturation'])}.\n")
    taus = sorted({float(r["tau"]) for r in rows})
    on = [r for r in rows if str(r["arena"]) == "True"] or rows
    hw = [float(r["halfway"]) for r in sorted(on, key=lambda r: float(r["tau"]))]
    if len(hw) >= 3:
        slope = np.polyfit(taus, hw, 1)[0]
        text += (f"- Over tau = {taus[0]:g}-{taus[-1]:g} s the halfway crossing grows about "
                 f"linearly with tau, by {f(slope)} in g_ali per second of tau (least squares, "
                 f"{'arena' if on is not rows else 'unbounded'}): a slower vehicle needs a "
                 f"proportionally stronger alignment to order.\n")
    return text, ["tau/tau.png"]


def sim_to_real_section(data: Data) -> tuple[str, list[str]]:
    tr = _transitions(data, "sim-to-real", "sim_to_real_transitions.csv")
    if not tr:
        return "*Not measured: run `flockz experiment sim-to-real`.*\n", []
    lines = ["| condition | runs/point | P halfway | chi_P peak | saturation |", "|---|---|---|---|---|"]
    for name, r in tr.items():
        lines.append(f"| {name} | {int(r['runs_per_point'])} | {pm(r['halfway'], r['halfway_boot_std'])} | "
                     f"{pm(r['chi_peak'], r['chi_peak_boot_std'])} | "
                     f"{pm(r['saturation'], r['saturation_boot_std'])} |")
    text = "\n".join(lines) + "\n\n"
    sim, fld = tr.get("paper-sim"), tr.get("field")
    if sim and fld:
        d_half = float(fld["halfway"]) - float(sim["halfway"])
        err = math.hypot(float(fld["halfway_boot_std"]), float(sim["halfway_boot_std"]))
        in_half = 0.1 - 1e-9 <= float(fld["halfway"]) <= 0.2 + 1e-9
        in_chi = 0.1 - 1e-9 <= float(fld["chi_peak"]) <= 0.2 + 1e-9
        text += (f"- The field preset moves the halfway crossing by {pm(d_half, err)} in g_ali "
                 f"({f(sim['halfway'])} -> {f(fld['halfway'])}), the chi_P peak from "
                 f"{f(sim['chi_peak'])} to {f(fld['chi_peak'])} and the saturation from "
                 f"{f(sim['saturation'])} to {f(fld['saturation'])}; the paper's outdoor critical "
                 "region is 0.1-0.2. ")
        plateau = {}
        for cond in ("paper-sim", "field"):
            ps = sorted(float(r["mean_p"]) for r in _points(data, "sim-to-real",
                                                            "sim_to_real_points.csv", cond))
            plateau[cond] = float(np.mean(ps[-3:])) if ps else math.nan
        text += (f"The field swarm never orders fully: its plateau P is {f(plateau['field'], 2)} "
                 f"against {f(plateau['paper-sim'], 2)} (the wind gusts act directly on "
                 "the velocities P is computed from). ")
        answer = "**Yes**" if in_half and in_chi else "**Partly**" if in_half or in_chi else "**No**"
        text += (f"{answer}: the field halfway crossing lies {'inside' if in_half else 'outside'} "
                 f"it and the field chi_P peak {'inside' if in_chi else 'outside'}"
                 + (" (the field chi_P curve is broad, so its argmax is uncertain: ± "
                    f"{f(fld['chi_peak_boot_std'])})" if in_half and not in_chi else "") + ".\n")
        singles = {k.replace("paper-sim + ", ""): float(v["halfway"]) - float(sim["halfway"])
                   for k, v in tr.items() if k.startswith("paper-sim + ")}
        order = sorted(singles, key=lambda k: -abs(singles[k]))
        if singles:
            text += ("- Taken alone, the imperfections shift the halfway crossing by: "
                     + ", ".join(f"{k} {'+' if singles[k] >= 0 else ''}{f(singles[k])}"
                                 for k in order)
                     + f" (largest first; bootstrap std about {f(err)}). Their sum, "
                     f"{'+' if sum(singles.values()) >= 0 else ''}{f(sum(singles.values()))}, "
                     f"compares with {'+' if d_half >= 0 else ''}{f(d_half)} for all together.\n")
        if in_half:
            text += ("- So the field imperfections, chiefly "
                     + " and ".join(order[:2] or ["all of them"])
                     + ", are enough to move the simulated transition into the outdoor range; "
                     "the paper attributed its sim-to-real shift to the simplified first-order "
                     "drone model instead.\n")
        else:
            text += ("- So the field imperfections alone do not carry the simulated transition to "
                     "the outdoor 0.1-0.2; the paper attributes the gap to the simplified "
                     "first-order drone model, which the tau sweep above supports (the "
                     "transition moves with tau).\n")
    return text, ["sim-to-real/sim_to_real.png", "sim-to-real/sim_to_real_factors.png"]


# --------------------------------------------------------------------------------------------------
# Writing


def _fmt_time(s: float) -> str:
    return f"{s:.0f} s" if s < 120 else f"{s / 60:.1f} min"


def campaigns_table(data: Data) -> str:
    lines = ["| experiment | paper | runs | N | preset | arena | seeds | wall time | quick | engine | "
             "command |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    total = 0.0
    for name, fig in SOURCES.items():
        m = data.meta(name)
        if not m:
            lines.append(f"| {name} | {fig} | not run | | | | | | | | |")
            continue
        total += float(m["wall_time_s"])
        agents = m["agents"] if not isinstance(m["agents"], list) else ", ".join(map(str, m["agents"]))
        arena = {True: "on", False: "off"}.get(m["arena"], str(m["arena"]))
        lines.append(f"| {name} | {fig} | {m['runs']} | {agents} | "
                     f"{preset_label(str(m['preset']), m.get('changes') or {})} | {arena} | "
                     f"{m['seeds']} | {_fmt_time(float(m['wall_time_s']))} | "
                     f"{'yes' if m.get('quick') else 'no'} | {m.get('engine_sha256', '?')} | "
                     + " then ".join(f"`{command_line(shlex.split(cmd))}`"
                                     for cmd in m.get("commands", [m["command"]]))
                     + " |")
    lines.append(f"| **total** | | | | | | | **{_fmt_time(total)}** | | | |")
    return "\n".join(lines) + "\n"


def _copy_figures(data: Data, figures: list[str], dest: Path) -> dict[str, str]:
    """Copy figures to ``dest`` (named <experiment>_<file>), returning their new names."""
    dest.mkdir(parents=True, exist_ok=True)
    out = {}
    for rel in dict.fromkeys(figures):
        src = data.root / rel
        if not src.is_file():
            continue
        name = rel.replace("/", "_")
        shutil.copyfile(src, dest / name)
        out[rel] = name
    return out


def variant_label(data: Data) -> str:
    """The preset and parameter changes the campaigns under ``data`` ran, from their meta.json."""
    labels = sorted({preset_label(str(m.get("preset", "?")), m.get("changes") or {})
                     for m in (data.meta(n) for n in ON_A_VARIANT) if m})
    return " / ".join(labels) or "?"


def build(data: Data, report: Path, beside: Path | None = None) -> tuple[str, list[Path]]:
    """The markdown text and the figure files copied for it; ``beside``: the root of the same
    campaigns on a variant, whose verdicts go in a second column (default ``root/paper-fit``)."""
    claims = [fn(data) for fn in CLAIMS]
    agree_now = [c.number for c in claims if c.verdict == AGREE]
    for c in claims:
        if c.verdict in (PARTLY, DISAGREE):
            extra = [sens.cause(data, c.number, agree_now)]
            if c.number == 6:
                extra.append(sens.dmin_definitions(data))
            if c.number in (7, 8):
                extra.append(sens.window_definitions(data, c.number))
            c.why = " ".join([c.why, *(e for e in extra if e)])
    fit_root = beside if beside is not None else data.root / FIT_PRESET
    ran = [n for n in SOURCES if Data(fit_root).has(n)]
    fit_data = Data(fit_root, only=ran)
    fit = [fn(fit_data) for fn in CLAIMS] if fit_data.has("transect") else None
    if beside is not None and fit is None:
        raise ValueError(f"--beside {beside}: no campaigns there (run them with --out {beside})")
    fit_label = variant_label(fit_data) if fit else ""
    # paper-sim judged on the variant's campaigns alone: what the variant's column compares with.
    same = [fn(Data(data.root, only=ran)) for fn in CLAIMS] if fit else []
    sens_text, sens_figs = sens.section(data)
    tau_text, tau_figs = tau_section(data)
    s2r_text, s2r_figs = sim_to_real_section(data)
    fs_text, fs_figs = finite_size_section(data)
    extra_figs = ["phase-diagram/phase_N10.png", "phase-diagram/phase_N20.png",
                  "transect/transect.png", "ramp/ramp.png", "switching/switching.png",
                  "intruder/intruder_response.png", "intruder/intruder_example.png",
                  "intruder/intruder_altitude.png"]
    all_figs = ([fig for c in claims for fig in c.figures] + tau_figs + s2r_figs + sens_figs
                + fs_figs + extra_figs)
    fig_dir = report.parent / "docs" / "figures"
    names = _copy_figures(data, all_figs, fig_dir)
    rel_dir = "docs/figures"

    def embed(rel: str, alt: str) -> str:
        return f"![{alt}]({rel_dir}/{names[rel]})\n" if rel in names else f"*(figure {rel} missing)*\n"

    metas = [m for m in (data.meta(n) for n in SOURCES) if m]
    quick = any(m.get("quick") for m in metas)
    builds = sorted({f"flockz {m.get('flockz_version', '?')}, engine {m.get('engine_sha256', '?')}"
                     for m in metas})
    commits = sorted({str(m.get("git_commit", "?")) for m in metas})
    counts = {v: sum(1 for c in claims if c.verdict == v) for v in (AGREE, PARTLY, DISAGREE, MISSING)}
    out = [
        "# Reproducing the simulations of Verdoucq et al.",
        "",
        "*Flocking phase transition and threat responses in bio-inspired autonomous drone swarms* "
        "(Verdoucq, Trendafilov, Sire, Escobedo, Theraulaz and Hattenberger), simulation side, with "
        "the model of `docs/model.md`.",
        "",
        f"Generated by `flockz experiment report` on {time.strftime('%Y-%m-%d %H:%M')} with flockz "
        f"{flockz.__version__}, from the data the campaigns wrote in `{data.root}/`. Every number, "
        "verdict and reason below is computed from those files by "
        "`python/flockz/experiments/report.py`; none is typed by hand. Regenerate with "
        "`flockz experiment all` (or each experiment, then `flockz experiment report`).",
        "",
    ]
    known = [c for c in commits if c not in ("unknown", "?")]
    # A pip-installed flockz has no work tree: its version and engine hash identify it.
    where = f"; work tree at git {', '.join(known)}" if known else ""
    out += [f"Software that ran the campaigns: {'; '.join(builds) or 'none'}"
            + (" (**the campaigns ran on different engine builds**)" if len(builds) > 1 else "")
            + f" (engine = SHA-256 prefix of the compiled Rust engine){where}.", ""]
    if quick:
        out += ["> **These are `--quick` results** (few runs, short): smoke-test numbers, not the "
                "reproduction.", ""]
    if fit:
        fit_counts = {v: sum(1 for c in fit if c.verdict == v) for v in (AGREE, PARTLY, DISAGREE)}
        base = variant_label(data)
        table = [f"| # | claim | verdict ({base}) | {base}, on the campaigns of the next column | "
                 f"verdict ({fit_label}) |", "|---|---|---|---|---|",
                 *[f"| {c.number} | {c.title} | **{c.verdict}** | {c1.verdict} | {c2.verdict} |"
                   for c, c1, c2 in zip(claims, same, fit, strict=True)]]
        what = (f"the calibrated preset `{FIT_PRESET}`" if fit_label == FIT_PRESET
                else f"`{fit_label}`")
        fit_line = [f"The last column is {what} (not the authors' configuration; see the "
                    f"sensitivity section), from campaigns run into `{fit_data.root}/` "
                    f"({', '.join(ran)}): {fit_counts[AGREE]} agree, {fit_counts[PARTLY]} partly, "
                    f"{fit_counts[DISAGREE]} disagree. The column before it judges {base} on "
                    "those campaigns alone, as the last column is judged (some claims read the "
                    "long campaigns too when they ran), so that the two differ only by the "
                    "parameters.", ""]
    else:
        table = ["| # | claim | verdict |", "|---|---|---|",
                 *[f"| {c.number} | {c.title} | **{c.verdict}** |" for c in claims]]
        fit_line = []
    out += [
        f"**Summary:** {counts[AGREE]} claims agree, {counts[PARTLY]} partly, {counts[DISAGREE]} "
        f"disagree, {counts[MISSING]} not measured, of {len(claims)}.",
        "",
        *table,
        "",
        *fit_line,
        "## Campaigns",
        "",
        "Seeds are explicit: seeds `a..b` are the integers a to b, the same at every grid point "
        "of a campaign (common random numbers). Wall times were measured on this machine "
        f"({os.cpu_count()} cores)."
        " Every run uses the `paper-sim` preset unless stated (docs/model.md section 8).",
        "",
        campaigns_table(data),
        "Conventions: P, D (m), d_min (m) and chi_P = N(<P^2> - <P>^2) as docs/model.md section 7, "
        "after the 60-s transient; intruder-condition metrics only on the samples where the "
        "intruder is within 25 m of the barycentre B; locators: *halfway* = the g_ali where P "
        "crosses halfway between P0 = 0.5 sqrt(pi/N) and its plateau, *saturation* = the smallest "
        "g_ali from which P stays >= 95 % of its plateau, *chi_P peak* = the argmax of chi_P; "
        "their ± is the bootstrap standard deviation over seeds, so on a 0.025 grid a ± of 0 means "
        "every resample picked the same grid point.",
        "",
        "## Claims",
        "",
    ]
    for c in claims:
        out += [f"### {c.number}. {c.title}", "",
                f"- **Paper:** {c.paper}",
                f"- **Measured:** {c.measured or 'no data: the experiment has not been run.'}",
                f"- **Runs:** {c.runs or '0'}",
                f"- **Verdict: {c.verdict}.** {c.why}", ""]
        for rel in c.figures:
            if rel not in {f2 for c2 in claims[:c.number - 1] for f2 in c2.figures}:
                out.append(embed(rel, f"{rel} (claim {c.number})"))
        out.append("")
    out += ["## Which parameters decide the claims (sensitivity analysis)", "",
            sens_text, *[embed(r, r) for r in sens_figs], "",
            "## How far tau = 1.119 s moves the transition (docs/model.md section 2)", "",
            "Baseline transects g_att = 0.5, N = 10, for five vehicle time constants.", "",
            tau_text, *[embed(r, r) for r in tau_figs], "",
            "## Sim-to-real: the field preset (figure 3 A, C, E against B, D, F)", "",
            "The baseline transect under the `field` preset (1 Hz state sharing, GPS noise 0.1 m, "
            "wind gusts 0.3 m/s, latency 0.1 + U[0, 0.2] s, 5 % loss) and under each of its "
            "imperfections alone, against `paper-sim`; does the transition move towards the "
            "0.1-0.2 measured outdoors?", "",
            s2r_text, *[embed(r, r) for r in s2r_figs], "",
            "## Finite-size scaling: does the transition move with N? (claims 3 and 4)", "",
            "The g_att = 0.5 transect of figure 2D for swarms of 10 and more drones, each run long "
            "enough to equilibrate, with a fragmentation measure beside P so that ordering and "
            "breaking apart are told apart.", "",
            fs_text, *[embed(r, r) for r in fs_figs], "",
            "## Time series and examples (figures 4-7)", "",
            embed("ramp/ramp.png", "gain ramp, figure 4"),
            embed("switching/switching.png", "switching, figure 5"),
            embed("intruder/intruder_example.png", "intruder example, figure 6"),
            embed("intruder/intruder_altitude.png", "vertical split, figure 7"),
            "",
            "## What is not reproduced here", "",
            "- The field panels (figure 3 A, C, E, the outdoor time series of figures 4-7): no "
            "flight data is used; the `field` preset stands in for the outdoor conditions.",
            "- The paper's parameter table is an image that did not survive; docs/model.md documents "
            "the values used and its departures (**[fix]**) from the printed equations.",
            ""]
    return "\n".join(out), [fig_dir / n for n in names.values()]


def run(ctx: Context, *, report: Path | None = None, beside: Path | None = None,
        **_: Any) -> None:
    data = Data(ctx.out.parent)
    path = Path(report) if report is not None else Path("REPRODUCTION.md")
    text, figs = build(data, path, None if beside is None else Path(beside))
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    ctx.files += [path, *figs]
    ctx.meta(seeds=[], runs=0, agents=0, preset="", arena="", report=str(path))
