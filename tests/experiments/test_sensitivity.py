"""The sensitivity analysis: Morris screening on a case with a known answer (a wall parameter with
the arena off is provably ignored, so its elementary effects are exactly 0), deterministic outputs
for a given seed set, and ``flockz experiment sensitivity --quick`` end to end with its report."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from flockz.cli.main import main as cli_main
from flockz.experiments import _claim_quantities as cq
from flockz.experiments import sensitivity
from flockz.experiments.report import Data, build
from flockz.model.table import read_csv

#: Whole campaigns or fuzzers: out of the quick loop.
pytestmark = pytest.mark.slow

TINY = cq.QUICK


def _screen(names: list[str]) -> list[dict[str, object]]:
    ev = sensitivity.Evaluator(TINY, fixed={"arena": False})
    _, _, rows = sensitivity.morris_screen(names, lambda x: ev.matrix(names, x, "t", False), r=2)
    return rows


@pytest.fixture(scope="module")
def screened() -> list[dict[str, object]]:
    return _screen(["tau", "g_w", "l_w"])


def test_wall_parameters_do_not_change_a_run_without_arena() -> None:
    a = cq.measure({"arena": False, "g_w": 0.75, "l_w": 1.5}, TINY)
    b = cq.measure({"arena": False, "g_w": 3.0, "l_w": 5.0}, TINY)
    assert a.keys() == b.keys()
    for k in a:
        assert (a[k] == b[k]) or (math.isnan(a[k]) and math.isnan(b[k])), k
    # ...while with the arena on the same change does move the swarm.
    on_a = cq.measure({"g_w": 0.75, "l_w": 1.5}, TINY)
    on_b = cq.measure({"g_w": 3.0, "l_w": 5.0}, TINY)
    assert any(on_a[k] != on_b[k] for k in ("d_swarm", "dmin_swarm", "d_school"))


def test_morris_finds_the_ignored_wall_parameters_non_influential(screened: list[dict[str, object]]
                                                                  ) -> None:
    by = {(r["parameter"], r["quantity"]): r for r in screened}
    assert {q for _, q in by} == set(cq.QUANTITIES)
    for q in cq.QUANTITIES:
        for p in ("g_w", "l_w"):
            assert by[(p, q)]["mu_star"] == 0.0, (p, q)
            assert by[(p, q)]["sigma"] == 0.0, (p, q)
    moved = [q for q in cq.QUANTITIES if float(by[("tau", q)]["mu_star"]) > 0]
    # The vehicle's time constant moves nearly everything the reduced campaign measures.
    assert len(moved) >= len(cq.QUANTITIES) // 2, moved
    assert float(by[("tau", "d_swarm")]["mu_star"]) > 0


def test_morris_screening_is_deterministic_for_a_seed_set(screened: list[dict[str, object]]) -> None:
    again = _screen(["tau", "g_w", "l_w"])
    assert len(again) == len(screened)
    for a, b in zip(screened, again, strict=True):
        assert a.keys() == b.keys()
        for k in a:
            assert a[k] == b[k] or (isinstance(a[k], float) and math.isnan(a[k])
                                    and math.isnan(b[k])), (a["parameter"], a["quantity"], k)


def test_sobol_indices_rank_the_parameter_that_matters() -> None:
    ev = sensitivity.Evaluator(TINY, fixed={"arena": False})
    names = ["tau", "g_w"]
    _, y, rows = sensitivity.sobol_indices(names, lambda x: ev.matrix(names, x, "t", False), n=2)
    assert y.shape == (2 * (len(names) + 2), len(cq.QUANTITIES))
    st = {(r["parameter"], r["quantity"]): r for r in rows}
    # g_w is ignored without the arena: its total index is exactly 0 wherever tau moves anything.
    for q in cq.QUANTITIES:
        assert st[("g_w", q)]["ST"] == 0.0 or np.isnan(st[("g_w", q)]["ST"]), q


def test_verdicts_follow_the_penalties() -> None:
    q = cq.measure({}, TINY)
    v, p = cq.verdicts(q), cq.penalty(q)
    assert set(v) == set(p) == set(cq.JUDGED)
    for c in (1, 3, 4, 6, 7, 9, 10, 11):
        assert (v[c] == cq.AGREE) == (p[c] == 0.0), (c, v[c], p[c])


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("sens")
    assert cli_main(["experiment", "sensitivity", "--quick", "--out", str(root)]) == 0
    return root


def test_quick_command_writes_tables_figure_and_meta(quick_run: Path) -> None:
    d = quick_run / "sensitivity"
    for name in ("sensitivity_indices.csv", "sensitivity_morris.csv", "sensitivity_sobol.csv",
                 "sensitivity_noise.csv", "sensitivity_oat.csv", "sensitivity_definitions.csv",
                 "sensitivity_points.csv", "sensitivity_calibration.json", "sensitivity.png",
                 "meta.json"):
        assert (d / name).is_file(), name
    idx = read_csv(d / "sensitivity_indices.csv")
    assert {"parameter", "quantity", "mu_star", "mu_star_conf", "sigma", "S1", "S1_conf", "ST",
            "ST_conf"} <= set(idx[0])
    assert {r["parameter"] for r in idx} == set(sensitivity.QUICK_PARAMS)
    meta = json.loads((d / "meta.json").read_text())
    assert meta["quick"] is True and meta["parameter_sets"] > 0
    assert len(meta["sobol_parameters"]) == sensitivity.QUICK_PLAN["sobol_k"]
    cal = json.loads((d / "sensitivity_calibration.json").read_text())
    assert cal["evaluations"] >= 1 and set(cal["best"]) >= set(cal["parameters"])


def test_report_has_the_sensitivity_section(quick_run: Path, tmp_path: Path) -> None:
    text, _ = build(Data(quick_run), tmp_path / "REPRODUCTION.md")
    assert "## Which parameters decide the claims (sensitivity analysis)" in text
    assert "Morris" in text and "differential evolution" in text


def test_unknown_parameter_is_a_clear_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]
                                            ) -> None:
    code = cli_main(["experiment", "sensitivity", "--quick", "--out", str(tmp_path),
                     "--params", "tau,nope"])
    err = capsys.readouterr().err
    assert code != 0
    assert "unknown nope" in err and "allowed: a_ali" in err and "Traceback" not in err
