"""Campaigns on a variant of paper-sim (``flockz experiment <name> --set NAME=VALUE``): the change
reaches every run and nothing else changes, what a campaign chooses itself cannot be changed,
bad names and values are named before anything runs, and the report sets the variant's verdicts
beside paper-sim's.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from flockz.experiments import NOT_IN_ALL, ON_A_VARIANT, PAPER_SIM_ONLY, run_experiment
from flockz.experiments._transect import run_transect
from flockz.experiments.report import Data as ReportData
from flockz.experiments.report import build
from flockz.experiments.transect import base_scenario
from flockz.model.table import read_csv


def _transect(root: Path, changes: list[str] | None = None) -> list[dict[str, object]]:
    run_experiment("transect", root, quick=True, progress=False, argv=["test"], seeds=2,
                   changes=changes)
    return [r for r in read_csv(root / "transect" / "transect_runs.csv")
            if r["condition"] == "baseline"]


def test_a_change_reaches_every_run_and_changes_nothing_else(tmp_path: Path) -> None:
    plain = _transect(tmp_path / "plain")
    changed = _transect(tmp_path / "changed", ["l_ali=3.33"])
    assert [(r["g_ali"], r["seed"]) for r in plain] == [(r["g_ali"], r["seed"]) for r in changed]
    assert any(a["mean_p"] != b["mean_p"] for a, b in zip(plain, changed, strict=True))
    # Each run is the paper-sim transect's run with l_ali = 3.33 and nothing else changed.
    by_hand = base_scenario(10, True, True).with_params(l_ali=3.33)
    for g in (changed[0]["g_ali"], changed[-1]["g_ali"]):
        tr = run_transect(by_hand, [float(g)], [0, 1], condition="baseline", progress=False)
        want = [r["mean_p"] for r in changed if r["g_ali"] == g]
        assert [r["mean_p"] for r in tr.runs] == want
    meta = json.loads((tmp_path / "changed" / "transect" / "meta.json").read_text())
    assert meta["preset"] == "paper-sim" and meta["changes"] == {"l_ali": 3.33}
    assert json.loads((tmp_path / "plain" / "transect" / "meta.json").read_text())["changes"] == {}


@pytest.mark.parametrize(("name", "changes", "message"), [
    ("transect", ["lali=3"], "unknown parameter 'lali'; did you mean 'l_ali'"),
    ("transect", ["l_ali=-1"], r"-1.0 is out of range for l_ali: allowed \(0, 1000\]"),
    ("transect", ["l_ali"], "write NAME=VALUE"),
    ("transect", ["g_ali=0.1"], "the campaigns choose arena, g_ali, g_att themselves"),
    ("phase-diagram", ["arena=false"], "the campaigns choose arena, g_ali, g_att themselves"),
    ("tau", ["l_ali=3.33"], "tau does not run with changed parameters"),
    ("sensitivity", ["l_ali=3.33"], "sensitivity does not run with changed parameters"),
])
def test_a_bad_change_is_named_before_anything_runs(tmp_path: Path, name: str,
                                                    changes: list[str], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        run_experiment(name, tmp_path, quick=True, progress=False, argv=["test"], changes=changes)
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize("name", ["intruder", "finite-size"])
def test_what_a_campaign_sets_itself_cannot_be_changed(tmp_path: Path, name: str) -> None:
    # The quick intruder campaign shortens the transient itself; finite-size scales it with
    # the run's length.
    with pytest.raises(ValueError, match=f"the {name} campaign chooses t_skip itself"):
        run_experiment(name, tmp_path, quick=True, progress=False, argv=["test"],
                       changes={"t_skip": 10.0})
    assert not list(tmp_path.rglob("*.*"))


@pytest.mark.parametrize("name", sorted(PAPER_SIM_ONLY))
def test_the_paper_sim_comparisons_refuse_another_preset(tmp_path: Path, name: str) -> None:
    with pytest.raises(ValueError, match=f"{name} compares on paper-sim itself"):
        run_experiment(name, tmp_path, quick=True, progress=False, argv=["test"], preset="field")


@pytest.mark.slow
def test_all_on_a_variant_runs_its_campaigns_and_the_report_sets_them_beside(
        tmp_path: Path) -> None:
    variant = tmp_path / "variant"
    changes = ["l_ali=3.33", "tau=1"]
    run_experiment("all", variant, quick=True, progress=False, argv=["test"], changes=changes)
    assert {p.name for p in variant.iterdir()} == ON_A_VARIANT - NOT_IN_ALL
    run_experiment("finite-size", variant, quick=True, progress=False, argv=["test"],
                   changes=changes)
    for name in ON_A_VARIANT:
        meta = json.loads((variant / name / "meta.json").read_text())
        assert meta["changes"] == {"l_ali": 3.33, "tau": 1}, name
    _transect(tmp_path / "plain")
    report = tmp_path / "site" / "REPRODUCTION.md"
    text, _ = build(ReportData(tmp_path / "plain"), report, beside=variant)
    assert ("| # | claim | verdict (paper-sim) | paper-sim, on the campaigns of the next column | "
            "verdict (paper-sim + l_ali=3.33, tau=1) |") in text
    assert f"from campaigns run into `{variant}/` (phase-diagram, transect, ramp, " in text
    with pytest.raises(ValueError, match="no campaigns there"):
        build(ReportData(tmp_path / "plain"), report, beside=tmp_path / "nothing")
