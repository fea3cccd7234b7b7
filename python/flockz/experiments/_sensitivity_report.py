"""The report's sensitivity section and each open claim's measured cause, from the files that
``flockz experiment sensitivity`` wrote (``<root>/sensitivity/``); see docs/sensitivity.md.

``data`` is the report's reader (``.csv(name, file)``, ``.json(name, file)``, ``.meta(name)``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from flockz.experiments._metric_definitions import DMIN, WINDOWS
from flockz.model import analysis

NAME = "sensitivity"
AGREE = "agree"
#: The quantity that decides each claim, named in its cause.
HEADLINE: dict[int, str] = {1: "saturation", 3: "slope_ratio", 4: "peak_ratio", 5: "d_rho",
                            6: "dmin_crit_excess", 7: "saturation_intruder",
                            8: "dmin_change_school", 9: "t50_ratio", 10: "opening_ratio",
                            11: "crit_recovery_margin"}
STEP = 0.025


def _f(x: Any, nd: int = 3) -> str:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return str(x)
    return f"{v:.{nd}f}" if math.isfinite(v) else "n/a"


def _g(x: Any) -> str:
    return f"{float(x):.3g}"


def available(data: Any) -> bool:
    return bool(data.meta(NAME)) and bool(data.csv(NAME, "sensitivity_morris.csv"))


def _scores(data: Any, claim: int) -> list[tuple[str, float]]:
    tot: dict[str, float] = {}
    for r in data.csv(NAME, "sensitivity_morris.csv") or []:
        if int(r["claim"]) == claim:
            tot[r["parameter"]] = tot.get(r["parameter"], 0.0) + float(r["mu_star_norm"])
    return sorted(tot.items(), key=lambda kv: -kv[1])


def _morris(data: Any, quantity: str) -> dict[str, dict[str, Any]]:
    return {r["parameter"]: r for r in data.csv(NAME, "sensitivity_morris.csv") or []
            if r["quantity"] == quantity}


def _noise(data: Any) -> dict[str, dict[str, Any]]:
    return {r["quantity"]: r for r in data.csv(NAME, "sensitivity_noise.csv") or []}


def _center_verdicts(data: Any) -> dict[int, str]:
    meta = data.meta(NAME) or {}
    return {int(k): v for k, v in (meta.get("center_verdicts") or {}).items()}


def cause(data: Any, claim: int, agree_now: Sequence[int]) -> str:
    """The measured cause of a claim not in "agree": which parameters move its deciding
    quantity, which one-at-a-time values turn it into "agree" and at what cost to the claims
    ``agree_now`` (the report's), how many sampled parameter sets agree; "" when the sensitivity
    campaign has not run."""
    if not available(data):
        return ""
    meta = data.meta(NAME)
    q = HEADLINE.get(claim)
    if q is None:
        return ""
    noise = _noise(data).get(q, {})
    mor = _morris(data, q)
    ranked = sorted(mor.values(), key=lambda r: -float(r["mu_star"]))[:3]
    floor = float(noise.get("mu_star_floor", math.nan))
    parts = [f"*Measured cause (sensitivity campaign, {meta['parameter_sets']} parameter sets of the "
             f"reduced campaign):* {q} is {_f(noise.get('paper_sim'))} at paper-sim (seed noise "
             f"± {_f(noise.get('seed_std'))}); Morris ranks "
             + ", ".join(f"{r['parameter']} (mu* {_f(r['mu_star'])} ± {_f(r['mu_star_conf'])})"
                         for r in ranked)
             + f" first, against {_f(floor)} for seed noise alone"]
    sd, at = float(noise.get("seed_std", math.nan)), float(noise.get("paper_sim", math.nan))
    if math.isfinite(sd) and math.isfinite(at) and sd >= 0.25 * abs(at):
        part = {3: "scale_seeds", 4: "scale_seeds", 9: "switch_seeds", 10: "attack_seeds",
                11: "attack_seeds"}.get(claim, "seeds")
        parts.append(f"with {meta['size'][part]} seeds "
                     f"the reduced campaign measures {q} too noisily (± {_f(sd)} against "
                     f"{_f(at)}) for its single-set verdicts to decide this claim; its ranking "
                     "stands, the verdicts below are indicative only")
    center = _center_verdicts(data)
    judged = set(center)
    agree_now = [c for c in agree_now if c in judged and c != claim]
    # Every scan counts, whichever claim it was run for: a fix found for another claim is a fix.
    oat = data.csv(NAME, "sensitivity_oat.csv") or []
    fixes = [r for r in oat if r[f"claim_{claim}"] == AGREE]
    scanned = sorted({r["parameter"] for r in oat})
    if fixes:
        texts = []
        for p in dict.fromkeys(r["parameter"] for r in fixes):
            rows = [r for r in fixes if r["parameter"] == p]
            best = min(rows, key=lambda r: sum(r[f"claim_{c}"] != AGREE for c in agree_now))
            broken = [c for c in agree_now if best[f"claim_{c}"] != AGREE]
            worse = [c for c, v in center.items() if v == "partly" and c != claim
                     and best[f"claim_{c}"] == "disagree"]
            texts.append(f"{p} = {_g(best['value'])} ({q} {_f(best[q])}; "
                         + (f"breaks claim{'s' if len(broken) > 1 else ''} "
                            f"{', '.join(map(str, broken))}" if broken else
                            "no claim that agrees now breaks")
                         + (f", claim{'s' if len(worse) > 1 else ''} "
                            f"{', '.join(map(str, worse))} fall{'' if len(worse) > 1 else 's'} "
                            "from partly to disagree" if worse else "") + ")")
        parts.append("one parameter changed alone within its plausible range turns it into "
                     f"\"agree\" in the reduced campaign (one {meta['size']['seeds']}-seed measurement each, "
                     "to be read against the seed noise above): " + "; ".join(texts))
    elif scanned:
        parts.append("no single parameter changed alone within its plausible range turns it "
                     "into \"agree\" (scanned: " + ", ".join(scanned) + ")")
    pts = [r for r in data.csv(NAME, "sensitivity_points.csv") or []
           if r["stage"] in ("morris", "sobol", "calibration")]
    if pts:
        ok = [r for r in pts if r.get(f"claim_{claim}") == AGREE]
        vals = np.array([float(r[q]) for r in pts], dtype=float)
        vals = vals[np.isfinite(vals)]
        keep = [r for r in ok if all(r.get(f"claim_{c}") == AGREE for c in agree_now)]
        parts.append(f"over the {len(pts)} parameter sets sampled across the ranges (Morris, "
                     f"Sobol and calibration) {q} spans {_f(vals.min())}-{_f(vals.max())} and "
                     f"the claim agrees in {len(ok)}, of which {len(keep)} keep claims "
                     f"{', '.join(map(str, agree_now))} agreeing" + (
                         f" (for example {_departures(data, keep) or 'paper-sim itself'};"
                         f" each set is measured on {meta['size']['seeds']} seeds, so a few "
                         "agreeing sets are within the reduced campaign's seed noise)" if keep else ""))
        if not ok and not fixes:
            parts.append("so no plausible parameter change makes it agree: the difference lies in "
                         "the model's form or in the paper's analysis")
    return "; ".join(parts) + "."


def _departures(data: Any, rows: list[dict[str, Any]], n: int = 3) -> str:
    """The ``n`` largest departures from paper-sim (relative to each range) of the set whose
    claims 1, 3-11 agree most, among ``rows``."""
    ranges = {r["parameter"]: r for r in data.csv(NAME, "sensitivity_ranges.csv") or []}
    best = max(rows, key=lambda r: sum(str(r.get(f"claim_{c}")) == AGREE for c in HEADLINE))
    # A stage that varied only some parameters left the others at paper-sim (an empty cell).
    value = {p: float(best[p]) if best.get(p, "") != "" else float(r["default"])
             for p, r in ranges.items()}
    dist = {p: abs(value[p] - float(r["default"])) / (float(r["hi"]) - float(r["lo"]))
            for p, r in ranges.items()}
    top = [p for p in sorted(dist, key=lambda p: -dist[p])[:n] if dist[p] > 0]
    return ", ".join(f"{p} {_g(value[p])} (paper-sim {_g(ranges[p]['default'])})" for p in top)


# --------------------------------------------------------------------------------------------------
# Metric definitions side by side (claims 6, 7, 8)


def _def_curve(rows: list[dict[str, Any]], cond: str, window: str, key: str
               ) -> tuple[list[float], np.ndarray]:
    sel = [r for r in rows if r["condition"] == cond and r["window"] == window]
    g = sorted({float(r["g_ali"]) for r in sel})
    return g, np.array([np.nanmean([float(r[key]) for r in sel if abs(float(r["g_ali"]) - x) < 1e-9])
                        for x in g])


def _critical(rows: list[dict[str, Any]]) -> list[float]:
    g, chi = _def_curve(rows, "baseline", "baseline", "chi_p")
    k = max(range(len(g) - 1), key=lambda i: chi[i] + chi[i + 1])
    return [g[k], g[k + 1]]


def _at(g: Sequence[float], y: np.ndarray, gs: Sequence[float]) -> float:
    return float(np.nanmean([y[i] for i, x in enumerate(g) if any(abs(x - z) < 1e-9 for z in gs)]))


def dmin_definitions(data: Any) -> str:
    rows = data.csv(NAME, "sensitivity_definitions.csv") or []
    if not rows:
        return ""
    crit = _critical(rows)
    seeds = len({r["seed"] for r in rows})
    parts, match = [], []
    for key in DMIN:
        g, y = _def_curve(rows, "baseline", "baseline", key)
        i = int(np.nanargmax(y))
        inside = crit[0] - STEP - 1e-9 <= g[i] <= crit[1] + STEP + 1e-9
        falls = y[0] < y[i] > y[-1]
        parts.append(f"{key} peaks at g_ali = {g[i]:g} ({_f(y[i], 2)} m; {_f(y[0], 2)} m at "
                     f"{g[0]:g}, {_f(y[-1], 2)} m at {g[-1]:g})")
        if inside and falls:
            match.append(key)
    return (f"*Definitions of d_min side by side* (paper-sim transect, {seeds} seeds, critical "
            f"region {crit[0]:g}-{crit[1]:g}): " + "; ".join(parts) + ". "
            + (f"The paper's figure 3F (a peak in the critical region, falling to both sides) "
               f"matches {', '.join(match)}." if match else
               "None of them has the paper's shape (a peak in the critical region falling to both "
               "sides), so the averaging of d_min does not explain the difference."))


def window_definitions(data: Any, claim: int) -> str:
    rows = data.csv(NAME, "sensitivity_definitions.csv") or []
    if not rows:
        return ""
    g, pb = _def_curve(rows, "baseline", "baseline", "mean_p")
    sat_b = analysis.saturation_point(g, pb)
    _, db = _def_curve(rows, "baseline", "baseline", "mean_d")
    _, mb = _def_curve(rows, "baseline", "baseline", "tick_min_3d")
    crit = _critical(rows)
    school = [x for x in g if x >= max(0.3, sat_b) - 1e-9]
    parts, match = [], []
    for w in WINDOWS:
        _, pi = _def_curve(rows, "intruder", w, "mean_p")
        _, di = _def_curve(rows, "intruder", w, "mean_d")
        _, mi = _def_curve(rows, "intruder", w, "tick_min_3d")
        sat_i = analysis.saturation_point(g, pi)
        dr = _at(g, di, school) / _at(g, db, school)
        dm = _at(g, mi, school) - _at(g, mb, school)
        dm_c = _at(g, mi, crit) - _at(g, mb, crit)
        if claim == 7:
            parts.append(f"{w}: saturation {_f(sat_i)} (baseline {_f(sat_b)})")
            if sat_i >= 0.25 - 1e-9:
                match.append(w)
        else:
            parts.append(f"{w}: schooling D x{_f(dr, 2)}, d_min {'+' if dm >= 0 else ''}{_f(dm, 2)} m "
                         f"(critical {'+' if dm_c >= 0 else ''}{_f(dm_c, 2)} m)")
            if dr > 1.1 and dm > 0.5:
                match.append(w)
    want = ("saturation near 0.3" if claim == 7 else
            "marked schooling expansion with d_min up by about 1 m")
    return ("*Intruder windows side by side* (" + "; ".join(parts) + "). "
            + (f"The paper's {want} matches {', '.join(match)}." if match else
               f"None gives the paper's {want}, so the choice of window does not explain the "
               "difference."))


# --------------------------------------------------------------------------------------------------
# The section


def section(data: Any) -> tuple[str, list[str]]:
    if not available(data):
        return "*Not measured: run `flockz experiment sensitivity`.*\n", []
    meta = data.meta(NAME)
    ranges = data.csv(NAME, "sensitivity_ranges.csv") or []
    sob = data.csv(NAME, "sensitivity_sobol.csv") or []
    plan, size = meta["plan"], meta["size"]
    lines = [
        f"Reduced campaign per parameter set ({meta['runs_per_set']} runs: baseline and intruder "
        f"transects of {len(size['g'])} g_ali x {size['seeds']} seeds x {size['duration']:g} s in "
        f"the arena, {size['switch_seeds']} switching runs, frontal attacks {size['attack_seeds']} "
        f"seeds x {size['attack_duration']:g} s per regime g_ali, unbounded N = 10 and 20 "
        f"transects at g_att {', '.join(map(str, size['scale_g_att']))} x "
        f"{size['scale_seeds']} seeds); {meta['parameter_sets']} parameter sets in all: seed "
        f"noise ({plan['replicates']} seed sets at paper-sim), Morris (SALib, r = "
        f"{plan['morris_r']} trajectories, 4 levels) over {len(ranges)} parameters, Sobol "
        f"(SALib Saltelli sampling, N = {plan['sobol_n']}, first-order and total indices, 95 % "
        f"intervals by 200 bootstrap resamples) over the {len(meta['sobol_parameters'])} most "
        f"influential ({', '.join(meta['sobol_parameters'])}), one-at-a-time scans and the "
        f"calibration. Wall time {meta['wall_time_s'] / 60:.1f} min on this machine"
        + (" (**quick**)" if meta.get("quick") else "") + "; the ranges and why are in "
        "docs/sensitivity.md; every index is in `out/experiments/sensitivity/"
        "sensitivity_indices.csv`.", ""]
    lines += ["| parameter | paper-sim | range |", "|---|---|---|"]
    lines += [f"| {r['parameter']} | {_g(r['default'])} | {_g(r['lo'])}-{_g(r['hi'])} |"
              for r in ranges]
    lines += ["", "Most influential parameters per claim (Morris mu* over the claim's quantities, "
              "each divided by the quantity's spread over the sample; the deciding quantity's "
              "largest Sobol total index where it was computed):", "",
              "| claim | deciding quantity | first three (Morris) | Sobol S_T of the deciding "
              "quantity (95 % interval) |", "|---|---|---|---|"]
    for c, q in HEADLINE.items():
        top = ", ".join(f"{p} {_f(s, 2)}" for p, s in _scores(data, c)[:3])
        st = sorted((r for r in sob if r["quantity"] == q), key=lambda r: -float(r["ST"]))[:2]
        st_text = ", ".join(f"{r['parameter']} {_f(r['ST'], 2)} ± {_f(r['ST_conf'], 2)}"
                            for r in st) or "n/a"
        lines.append(f"| {c} | {q} | {top} | {st_text} |")
    lines.append("")
    cal = data.json(NAME, "sensitivity_calibration.json")
    if cal:
        vb, vp = cal["verdicts_best"], cal["verdicts_paper_sim"]
        n_b = sum(v == AGREE for v in vb.values())
        n_p = sum(v == AGREE for v in vp.values())
        broken = [c for c in vp if vp[c] == AGREE and vb[c] != AGREE]
        gained = [c for c in vp if vp[c] != AGREE and vb[c] == AGREE]
        best = ", ".join(f"{p} = {_g(cal['best'][p])}" for p in cal["parameters"])
        hist = data.csv(NAME, "sensitivity_calibration.csv") or []
        pen0 = {int(c): float(v) for c, v in cal["penalty_paper_sim"].items()}
        same = cal["objective"] >= cal["objective_paper_sim"] - 1e-12
        lines.append(
            f"Calibration: scipy differential evolution ({cal['evaluations']} evaluations) of the "
            f"summed distance of the claims from \"agree\" over {', '.join(cal['parameters'])}, "
            f"from paper-sim (objective {_f(cal['objective_paper_sim'], 2)}) to {best} "
            f"(objective {_f(cal['objective'], 2)}). Re-measured on fresh seeds "
            f"({cal['check_seed0']}..): {n_b} of {len(vb)} judged claims agree against {n_p} at "
            f"paper-sim; gained {', '.join(gained) or 'none'}, broken {', '.join(broken) or 'none'}.")
        if same or not gained or broken:
            alts = sorted((r for r in hist if float(r["objective"]) > cal["objective_paper_sim"]
                           + 1e-12), key=lambda r: float(r["objective"]))[:3]
            texts = []
            for r in alts:
                fixed = [c for c in pen0 if pen0[c] > 0 and float(r[f"penalty_{c}"]) == 0]
                lost = [c for c in pen0 if pen0[c] == 0 and float(r[f"penalty_{c}"]) > 0]
                texts.append(", ".join(f"{p} {_g(r[p])}" for p in cal["parameters"])
                             + f" (objective {_f(r['objective'], 2)}: fixes claim(s) "
                             f"{', '.join(map(str, fixed)) or 'none'}, breaks "
                             f"{', '.join(map(str, lost)) or 'none'})")
            lines[-1] += (" **No calibrated preset is shipped:** no parameter set found within "
                          "the ranges makes more claims agree without breaking one"
                          + ("; the search's best is paper-sim itself" if same else "")
                          + (". The closest others: " + "; ".join(texts) if texts else "") + ".")
        lines.append("")
    lines += ["The verdicts of single sets above come from the reduced campaign. A change it "
              "suggests is checked in the full campaigns with `flockz experiment all --set "
              "NAME=VALUE --out DIR`, then `flockz experiment report --beside DIR`; "
              "docs/sensitivity.md gives the changes checked so far and what they did."]
    return "\n".join(lines) + "\n", [f"{NAME}/sensitivity.png"]
