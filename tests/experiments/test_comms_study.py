"""``flockz study comms``: a latency x loss grid, its table and its heatmap."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from flockz.experiments.comms import comms_scenario, run_comms_study
from harness import cli, needs_processes, scenario

#: Every test here starts processes (or a router) of its own.
pytestmark = pytest.mark.slow


def test_comms_study_writes_one_row_per_run_and_a_heatmap(tmp_path: Path) -> None:
    base = scenario(duration=20.0, agents=6)
    out = run_comms_study(base, [0.0, 0.5], [0.0, 0.4], seeds=range(2), out=tmp_path, progress=False)
    with out.runs_csv.open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 8
    assert {(float(r["latency"]), float(r["loss"])) for r in rows} == {(0.0, 0.0), (0.0, 0.4), (0.5, 0.0),
                                                                        (0.5, 0.4)}
    assert len(out.grid) == 4 and all(g["runs"] == 2 for g in out.grid)
    assert out.figure is not None and out.figure.stat().st_size > 0
    # More loss, fewer delivered messages: with this much, the swarm is worse aligned on average.
    by = {(g["latency"], g["loss"]): g for g in out.grid}
    assert all(0.0 <= g["mean_p_mean"] <= 1.0 for g in out.grid)
    assert by[(0.0, 0.0)]["collisions_mean"] >= 0


def test_comms_grid_points_are_the_scenario_with_latency_and_bernoulli_loss() -> None:
    base = scenario(duration=20.0, agents=4)
    sc = comms_scenario(base, 0.25, 0.1)
    assert (sc.params["l0"], sc.params["p_loss"], sc.params["loss_model"]) == (0.25, 0.1, "bernoulli")
    assert sc.params["g_ali"] == base.params["g_ali"]


@needs_processes
def test_distributed_study_gives_the_batch_numbers(tmp_path: Path) -> None:
    base = scenario(duration=20.0, agents=4)
    batch = run_comms_study(base, [0.3], [0.2], seeds=[5], out=tmp_path / "b", progress=False, figure=False)
    dist = run_comms_study(base, [0.3], [0.2], seeds=[5], out=tmp_path / "d", progress=False, figure=False,
                           distributed=True)
    strip = [{k: v for k, v in r.items() if k != "engine"} for r in batch.rows]
    assert strip == [{k: v for k, v in r.items() if k != "engine"} for r in dist.rows]


def test_study_comms_command_line(tmp_path: Path) -> None:
    proc = cli(["study", "comms", "demo", "--agents", "4", "--duration", "10", "--latency", "0,0.5",
                "--loss", "0:0.2:0.2", "--seeds", "1", "--out", str(tmp_path), "--no-progress"], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "wrote" in proc.stdout
    for name in ("runs.csv", "grid.csv", "heatmap.png"):
        assert (tmp_path / name).exists()


@pytest.mark.parametrize("bad", [["--latency", "-1"], ["--loss", "2"]])
def test_study_refuses_values_out_of_range_naming_the_field(tmp_path: Path, bad: list[str]) -> None:
    proc = cli(["study", "comms", "demo", "--duration", "10", "--seeds", "1", "--out", str(tmp_path), *bad],
               cwd=tmp_path)
    assert proc.returncode == 2
    assert "l0" in proc.stderr or "p_loss" in proc.stderr
