"""The paper's campaigns in their --quick form: every experiment writes its files with sane
contents, the report lists every claim, and the movie renders from a run and from an MCAP log.

The quick campaigns run once per session (module fixture) into a temporary directory; the full
campaigns are not tests (they are what REPRODUCTION.md was generated from).
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

from flockz.experiments import (
    EXPERIMENTS,
    NOT_IN_ALL,
    add_arguments,
    add_common_arguments,
    names,
    run_experiment,
)
from flockz.experiments.report import CLAIMS, Data
from flockz.logs import reader
from flockz.logs.runlog import load_run
from flockz.model.movie import make_movie
from flockz.model.table import read_csv

#: Whole campaigns or fuzzers: out of the quick loop.
pytestmark = pytest.mark.slow

#: Files each experiment must write, and the columns its main CSV must have.
EXPECTED: dict[str, dict[str, list[str]]] = {
    "phase-diagram": {
        "phase_N10.csv": ["agents", "g_att", "g_ali", "runs", "mean_p", "chi_p", "mean_d",
                          "mean_dmin"],
        "phase_N20.csv": ["agents", "g_att", "g_ali", "mean_p", "chi_p"],
        "critical_line_N10.csv": ["g_att", "g_ali_chi_max", "g_ali_halfway", "chi_max"],
        "phase_runs_N10.csv": ["g_att", "g_ali", "seed", "mean_p"],
        "phase_N10.png": [], "phase_N20.png": [], "phase_N10.json": [],
    },
    "transect": {
        "transect_points.csv": ["condition", "g_ali", "runs", "mean_p", "std_p", "chi_p", "mean_d",
                                "std_d", "mean_dmin", "std_dmin"],
        "transect_runs.csv": ["condition", "g_ali", "seed", "mean_p", "chi_p"],
        "transect_transitions.csv": ["condition", "halfway", "chi_peak", "saturation"],
        "transect.png": [],
    },
    "tau": {"tau_points.csv": ["tau", "arena", "g_ali", "mean_p", "chi_p"],
            "tau_transitions.csv": ["tau", "arena", "halfway", "chi_peak", "saturation"],
            "tau.png": []},
    "ramp": {"ramp_series.csv": ["t", "P", "D", "dmin", "g_ali"],
             "ramp_levels.csv": ["g_ali", "mean_p", "mean_d", "runs"],
             "ramp_snapshots.csv": ["label", "t", "P"], "ramp.png": [], "ramp_run.npz": []},
    "switching": {"switches.csv": ["seed", "t_switch", "direction", "level_before", "level_after",
                                   "t50", "t90"],
                  "switching_series.csv": ["t", "P", "D", "g_ali"], "switching.png": [],
                  "switching_summary.json": []},
    "intruder": {"intruder_approaches.csv": ["g_ali", "seed", "angle", "opening", "fluct_amp",
                                             "velocity_change", "half_recovery", "t_in", "t_out"],
                 "intruder_summary.csv": ["g_ali", "angle", "approaches", "opening_mean"],
                 "intruder_response.png": [], "intruder_example.png": [],
                 "intruder_altitude.png": []},
    "sim-to-real": {"sim_to_real_points.csv": ["condition", "g_ali", "mean_p", "chi_p"],
                    "sim_to_real_transitions.csv": ["condition", "halfway", "chi_peak"],
                    "sim_to_real.png": [], "sim_to_real_factors.png": []},
    "finite-size": {"finite_size_points.csv": ["agents", "duration", "g_ali", "runs", "mean_p", "chi_p",
                                               "binder", "clusters", "largest", "p_largest", "tau_p"],
                    "finite_size_runs.csv": ["agents", "g_ali", "seed", "mean_p", "m2", "m4", "chi_p",
                                             "first_half_p", "second_half_p", "clusters", "largest"],
                    "finite_size_scaling.csv": ["agents", "duration", "chi_peak", "chi_max", "halfway",
                                                "saturation", "largest_at_low_g"],
                    "finite_size_equilibration.csv": ["agents", "duration", "stage", "equilibrated",
                                                      "worst_drift", "window_over_tau"],
                    "finite_size_fits.csv": ["observable", "exponent", "supported"],
                    "finite_size_costs.csv": ["agents", "engine_s_per_sim_s"],
                    "finite_size.png": []},
}
#: Columns that may hold NaN legitimately (a swarm that had not recovered before the next pass;
#: a switch P never crossed; a ratio with a single run).
MAY_BE_NAN = {"half_recovery", "t50", "t90", "std_mean_p", "sem_p", "sem_chi_p", "half_recovery_std",
              "half_recovery_sem", "half_recovery_mean",
              # finite-size: a perfectly ordered run has no fluctuation to correlate; a fit or a
              # crossing the few quick sizes do not support is NaN, and so are its bounds.
              "tau_p", "sem_tau_p", "binder_cross_prev", "binder_cross_prev_lo", "binder_cross_prev_hi",
              "exponent", "exponent_std", "prefactor", "chi2_red", "halfway_lo", "halfway_hi",
              "halfway", "saturation_lo", "saturation_hi", "saturation"}


@pytest.fixture(scope="module")
def quick_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("experiments")
    report = root / "site" / "REPRODUCTION.md"
    # "all" leaves out the long finite-size campaign: its quick variant runs first, so that the
    # report of "all" finds its data as it would after `flockz experiment finite-size`.
    run_experiment("finite-size", root, quick=True, progress=False, argv=["test"])
    files = run_experiment("all", root, quick=True, progress=False, argv=["test"], report=report)
    assert report in files
    return root


def test_every_experiment_writes_its_files(quick_root: Path) -> None:
    for name, files in EXPECTED.items():
        for filename in [*files, "meta.json"]:
            assert (quick_root / name / filename).is_file(), f"{name}/{filename} missing"


@pytest.mark.parametrize("name", list(EXPECTED))
def test_csv_columns_and_finite_values(quick_root: Path, name: str) -> None:
    for filename, columns in EXPECTED[name].items():
        if not filename.endswith(".csv"):
            continue
        rows = read_csv(quick_root / name / filename)
        assert rows, f"{name}/{filename} is empty"
        assert set(columns) <= set(rows[0]), f"{name}/{filename}: {set(columns) - set(rows[0])}"
        for row in rows:
            for key, value in row.items():
                if isinstance(value, float) and key not in MAY_BE_NAN and not key.endswith("_std") \
                        and not key.endswith("_sem"):
                    assert math.isfinite(value), f"{name}/{filename}: {key} = {value}"


def test_values_are_physical(quick_root: Path) -> None:
    for r in read_csv(quick_root / "transect" / "transect_points.csv"):
        assert 0 <= r["mean_p"] <= 1 and r["mean_d"] > 0 and r["mean_dmin"] > 0
        assert r["chi_p"] >= 0
    for r in read_csv(quick_root / "intruder" / "intruder_approaches.csv"):
        assert r["opening"] > -50 and r["velocity_change"] >= 0 and r["t_out"] > r["t_in"]
        assert r["angle"] in {0.0, 45.0, 90.0, 135.0, 180.0, 225.0, 270.0, 315.0}
    ups = [r for r in read_csv(quick_root / "switching" / "switches.csv") if r["direction"] == "up"]
    assert ups and all(r["level_after"] > r["level_before"] for r in ups)
    fs = read_csv(quick_root / "finite-size" / "finite_size_points.csv")
    assert {r["agents"] for r in fs} == {10, 20, 40}
    for r in fs:
        assert 0 <= r["mean_p"] <= 1 and r["chi_p"] >= 0 and 1 <= r["clusters"] <= r["agents"]
        assert 1 / r["agents"] <= r["largest"] <= 1 and 0 <= r["p_largest"] <= 1
        assert r["binder"] <= 2 / 3 + 1e-9  # 1 - <P^4>/3<P^2>^2 <= 2/3 for any P
    # Every N has its length from the rule: pilot rows, then one row for all its runs.
    eq = read_csv(quick_root / "finite-size" / "finite_size_equilibration.csv")
    for n in (10, 20, 40):
        rows = [r for r in eq if r["agents"] == n]
        assert rows[0]["stage"] == "pilot" and rows[-1]["stage"] == "all runs"
        assert rows[-1]["duration"] == rows[-2]["duration"]
        durations = [r["duration"] for r in rows[:-1]]
        assert all(b == 2 * a for a, b in zip(durations, durations[1:], strict=False))


@pytest.mark.parametrize("name", list(EXPECTED))
def test_pngs_are_real_pictures(quick_root: Path, name: str) -> None:
    for filename in EXPECTED[name]:
        if filename.endswith(".png"):
            path = quick_root / name / filename
            assert path.stat().st_size > 20_000
            img = mpimg.imread(path)
            assert img.shape[0] > 300 and img.shape[1] > 300
            assert float(np.std(img[..., :3])) > 0.05  # not blank


def test_meta_names_seeds_version_and_wall_time(quick_root: Path) -> None:
    for name in EXPECTED:
        meta = json.loads((quick_root / name / "meta.json").read_text())
        for key in ("seeds", "runs", "agents", "preset", "arena", "flockz_version", "wall_time_s",
                    "command", "engine_sha256", "git_commit"):
            assert key in meta, f"{name}: {key}"
        assert meta["quick"] is True and meta["runs"] > 0 and meta["wall_time_s"] > 0


def test_report_lists_every_claim_and_embeds_figures(quick_root: Path) -> None:
    report = quick_root / "site" / "REPRODUCTION.md"
    text = report.read_text()
    claims = [fn(Data(quick_root)) for fn in CLAIMS]
    assert len(claims) == 11
    for c in claims:
        assert f"### {c.number}. {c.title}" in text
        assert c.verdict in ("agree", "partly", "disagree")  # every claim was measured
    assert "--quick" in text and "wall time" in text and "0..1" in text
    figures = [line for line in text.splitlines() if line.startswith("![")]
    assert len(figures) >= 10
    for line in figures:
        rel = line.split("](")[1].rstrip(")")
        assert (report.parent / rel).is_file(), rel
    assert " missing)*" not in text  # no missing figure
    assert "## Finite-size scaling: does the transition move with N?" in text
    assert "Finite-size scaling, N = 10, 20, 40" in text  # claim 4 uses it


def test_movie_from_a_saved_run(quick_root: Path, tmp_path: Path) -> None:
    from PIL import Image

    gif = make_movie(load_run(quick_root / "ramp" / "ramp_run.npz"), tmp_path / "run.gif", speed=25.0,
                     fps=5.0, dpi=40)
    with Image.open(gif) as im:
        assert im.n_frames > 5


def test_movie_and_analysis_from_an_mcap_log(tmp_path: Path) -> None:
    from PIL import Image

    from flockz.bus import keys
    from flockz.logs.mcap import McapLogger

    log = tmp_path / "run.mcap"
    with McapLogger(log) as mcap:
        for tick in range(120):  # 1-Hz telemetry of 4 drones turning together
            t = float(tick)
            for i in range(4):
                pos = [10 * math.cos(0.05 * t) + 2 * i, 10 * math.sin(0.05 * t), 10.0]
                vel = [-0.5 * math.sin(0.05 * t), 0.5 * math.cos(0.05 * t), 0.0]
                msg = {"v": 1, "id": i, "tick": tick, "t": t, "pos": pos, "vel": vel, "phi_r": 0.0}
                mcap.log(keys.telemetry_key("demo", i), msg, int(t * 1e9))
    res = reader.analyze_log(log, t_skip=10.0)
    assert res["agents"] == 4 and res["raw_rate"] == pytest.approx(1.0)
    assert res["mean_p"] == pytest.approx(1.0, abs=1e-3)
    assert np.median(np.linalg.norm(res["vel"][:, 0, :2], axis=1)) == pytest.approx(0.5, abs=0.01)
    gif = make_movie(load_run(log), tmp_path / "log.gif", speed=30.0, fps=5.0, dpi=40)
    with Image.open(gif) as im:
        assert im.n_frames > 3


def test_registry_and_argument_hooks() -> None:
    # The sensitivity analysis (tests/experiments/test_sensitivity.py) and the finite-size
    # campaign are left out of "all": they take the better part of an hour each.
    assert set(EXPECTED) | {"report", "sensitivity"} == set(EXPERIMENTS)
    assert NOT_IN_ALL == {"sensitivity", "finite-size"}
    assert names()[-1] == "all"
    with pytest.raises(ValueError, match="unknown experiment"):
        run_experiment("nope", "/tmp/x")
    parser = argparse.ArgumentParser()
    add_common_arguments(parser)
    add_arguments("all", parser)
    args = parser.parse_args(["--quick", "--no-arena", "--seeds", "3", "--taus", "0.1,1",
                              "--snapshots", "10,20", "--report", "R.md"])
    assert args.quick and args.arena is False and args.seeds == 3 and args.taus == [0.1, 1.0]
    assert args.snapshots == [10.0, 20.0] and args.report == Path("R.md")
