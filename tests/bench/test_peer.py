"""``flockz bench --peer DIR``: the authors' SwarmFish timed beside flockz (no timed assertion).

A real SwarmFish checkout comes from ``FLOCKZ_SWARMFISH`` (a directory holding
``swarmfish/swarm_control.py``) or is extracted with ``git archive`` from this machine's mirror;
SwarmFish is not on PyPI, so elsewhere those tests skip and say why. Bad input always runs.
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import os
import shutil
import subprocess
import tarfile
from pathlib import Path

import pytest

from flockz.bench import peer
from flockz.cli.main import main

MIRROR = Path("/work/.mirror/GuillaumeCldn+UavSwarmFish/repo")


@pytest.fixture(scope="module")
def swarmfish(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real SwarmFish checkout, or a skip naming what was looked for."""
    given = os.environ.get("FLOCKZ_SWARMFISH")
    if given:
        if not (Path(given) / peer.CONTROL_FILE).is_file():
            pytest.fail(f"FLOCKZ_SWARMFISH={given} holds no {peer.CONTROL_FILE}")
        return Path(given)
    if not MIRROR.is_dir() or shutil.which("git") is None:
        pytest.skip(f"no SwarmFish checkout: set FLOCKZ_SWARMFISH to one (not on PyPI), "
                    f"and the mirror {MIRROR} is absent here")
    out = subprocess.run(["git", f"--git-dir={MIRROR}", "archive", "--format=tar", "HEAD"],
                         capture_output=True, check=True, timeout=120).stdout
    root = tmp_path_factory.mktemp("swarmfish")
    with tarfile.open(fileobj=io.BytesIO(out)) as tar:
        tar.extractall(root, filter="data")
    return root


@pytest.mark.slow  # the checkout comes out of git (a process)
def test_a_short_peer_run_prints_finite_figures_and_the_ratio(
        swarmfish: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out_json = tmp_path / "bench.json"
    assert main(["bench", "--peer", str(swarmfish), "--peer-agents", "4", "--peer-duration", "2",
                 "--json", str(out_json)]) == 0
    text = capsys.readouterr().out
    assert "peer (SwarmFish + loop)" in text and "ratio" in text and "1000x" in text
    assert "load average" in text
    result = json.loads(out_json.read_text())["peer"]
    assert result["peer"]["agents"] == 4 and result["peer"]["ticks"] == 40
    for value in (result["peer"]["agent_steps_per_s"], result["flockz"]["agent_steps_per_s"],
                  result["flockz"]["straightforward_agent_steps_per_s"],
                  result["flockz"]["side_by_side_agent_steps_per_s"], result["ratio"]):
        assert math.isfinite(value) and value > 0
    assert result["ratio"] == pytest.approx(result["flockz"]["agent_steps_per_s"]
                                            / result["peer"]["agent_steps_per_s"])
    assert result["goal_met"] == (result["ratio"] >= 1000)
    assert result["goal_met_side_by_side"] == (result["ratio_side_by_side"] >= 1000)
    assert result["peer"]["sanity_checks_failed"] == []
    assert 0 <= result["peer"]["final_polarization"] <= 1
    assert f"{result['ratio']:.4g}" in text
    assert "side by side" in text and f"{result['ratio_side_by_side']:.4g}" in text


@pytest.mark.slow
def test_every_swarm_params_field_is_mapped_from_flockz(swarmfish: Path) -> None:
    sf = peer.load_swarm_control(swarmfish)
    p = dict(peer.workload().params)
    sp = peer.swarm_params(sf, p)
    fields = {f.name for f in dataclasses.fields(sp)}
    assert all(getattr(sp, name) is not None for name in fields)
    # The anisotropies are where SwarmFish's form differs from flockz's (docs/performance.md).
    assert sp.b1_ali == p["a_ali"] and sp.a_ali == 0.0
    assert sp.a_att == -p["a_att"] and sp.b1_att == sp.b2_att == 0.0
    assert (sp.y_ali, sp.y_att, sp.y_acc, sp.y_z) == (p["g_ali"], p["g_att"], p["g_acc"], p["g_z"])
    assert (sp.y_z_nav, sp.y_vz_nav) == (p["g_perp"], p["g_par"])


@pytest.mark.slow
def test_the_peer_loop_chooses_k_other_agents_and_stays_finite(swarmfish: Path) -> None:
    run = peer.run_peer(peer.load_swarm_control(swarmfish), agents=4, duration=2.0)
    assert run.ticks == 40 and run.neighbours_ok and run.checks == []
    assert 0 < run.decision_seconds < run.seconds


def _fails_with_one_line(argv: list[str], capsys: pytest.CaptureFixture[str], *words: str) -> None:
    assert main(argv) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in err and err.startswith("flockz bench: ")
    for word in words:
        assert word in err
    assert captured.out == ""


def test_a_missing_directory_is_one_clear_line(capsys: pytest.CaptureFixture[str]) -> None:
    _fails_with_one_line(["bench", "--peer", "/nonexistent"], capsys, "/nonexistent", "not a directory")


def test_an_empty_directory_names_the_file_it_lacks(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    _fails_with_one_line(["bench", "--peer", str(tmp_path)], capsys,
                         str(tmp_path / "swarmfish" / "swarm_control.py"), "not found")


def test_a_checkout_whose_import_fails_names_the_file_and_the_error(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "swarmfish").mkdir()
    (tmp_path / "swarmfish" / "swarm_control.py").write_text("import numpy\nraise RuntimeError('boom')\n")
    _fails_with_one_line(["bench", "--peer", str(tmp_path)], capsys, "swarm_control.py", "RuntimeError: boom")


def test_a_module_without_the_decision_function_is_refused(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "swarmfish").mkdir()
    (tmp_path / "swarmfish" / "swarm_control.py").write_text("class State:\n    pass\n")
    _fails_with_one_line(["bench", "--peer", str(tmp_path)], capsys, "SwarmParams", "compute_interactions")


def test_a_bad_peer_duration_names_its_range(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    _fails_with_one_line(["bench", "--peer", str(tmp_path), "--peer-duration", "nan"], capsys,
                         "--peer-duration", "allowed")
