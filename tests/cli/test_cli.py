"""The batch subcommands of the ``flockz`` command line, run as a user runs them."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest

from flockz.bus import keys
from flockz.cli.main import build_parser, main
from flockz.logs import mcap as mcaplog
from flockz.logs.runlog import result_from_mcap


def test_every_subcommand_explains_every_option() -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    for name, p in sub.choices.items():  # type: ignore[union-attr]
        for action in p._actions:
            if action.dest != "help":
                assert action.help, f"flockz {name}: option {action.dest} has no help"


def test_sim_prints_summary_and_writes_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "demo", "--duration", "80", "--seed", "3", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "mean polarization P" in out
    summary = json.loads((tmp_path / "demo-seed3.summary.json").read_text())
    assert 0.0 <= summary["mean_p"] <= 1.0
    assert (tmp_path / "demo-seed3.png").stat().st_size > 10_000
    assert (tmp_path / "demo-seed3.npz").exists()


def test_sim_records_the_run_as_its_distributed_recording(tmp_path: Path) -> None:
    log = tmp_path / "logs" / "run.mcap"
    assert main(["sim", "demo", "--agents", "4", "--duration", "20", "--set", "t_skip=5", "--seed", "2",
                 "--out", str(tmp_path), "--record", str(log)]) == 0
    topics = mcaplog.summarize_log(log).topics
    # Every process's channels: the sim's (telemetry, clock, status) and each agent's.
    expected = ((keys.telemetry_key, 41), (keys.state_key, 40), (keys.cmd_key, 40), (keys.diag_key, 40))
    for key, count in expected:
        assert [topics[key("batch", i)] for i in range(4)] == [count] * 4, key
    assert topics[keys.clock_key("batch")] == 40
    result, _ = result_from_mcap(log)
    assert result.summary["mean_p"] == pytest.approx(json.loads(
        (tmp_path / "demo-seed2.summary.json").read_text())["mean_p"], abs=1e-12)


def test_sim_says_why_it_cannot_write_the_recording(tmp_path: Path,
                                                    capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "file").write_text("not a directory")
    target = tmp_path / "file" / "run.mcap"
    assert main(["sim", "demo", "--duration", "5", "--out", str(tmp_path), "--record", str(target)]) == 1
    err = capsys.readouterr().err
    assert "cannot write the recording" in err and str(target) in err
    assert (tmp_path / "demo-seed0.npz").exists()  # what was done is kept


def test_sim_reports_a_bad_field_with_its_range(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sim", "demo", "--set", "tau=-1", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "params.tau" in err and "-1" in err


def test_sweep_writes_a_table(tmp_path: Path) -> None:
    table = tmp_path / "t.csv"
    assert main(["sweep", "demo", "--g-ali", "0.05:0.15:0.05", "--g-att", "0.5", "--seeds", "2",
                 "--duration", "70", "--no-progress", "--out", str(table)]) == 0
    rows = list(csv.DictReader(table.open()))
    assert len(rows) == 3 * 2
    assert sorted({float(r["g_ali"]) for r in rows}) == [0.05, 0.1, 0.15]
    means = list(csv.DictReader((tmp_path / "t-means.csv").open()))
    assert len(means) == 3 and all(int(r["runs"]) == 2 for r in means)


@pytest.mark.slow
def test_bench_quick_prints_its_figures_and_machine() -> None:
    out = subprocess.run([sys.executable, "-m", "flockz", "bench", "--quick"], capture_output=True,
                         text=True, timeout=600, check=True).stdout
    assert "agent-steps/s" in out and "ns/pair" in out and "cores" in out
    assert "four runs side by side" in out
    assert "a comms point" in out and "through the links / perfect" in out
