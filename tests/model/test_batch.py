"""The batch engine from Python: determinism, thread-count independence, the phase transition."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys

import numpy as np
import pytest

import flockz
from flockz import _core
from flockz.model.batch import RunResult, grid, summary_table, sweep
from flockz.model.scenario import IntruderPlan, Scenario

ARRAYS = ("t", "pos", "vel", "phi_r", "neighbours", "P", "D", "dmin", "milling", "g_ali", "g_att")


def _noisy() -> Scenario:
    """Every source of randomness switched on, so determinism is tested where it can break."""
    return Scenario.from_preset("field", agents=8, duration=40.0).with_params(t_skip=10.0, jitter=0.4)


def _same_bits(a: RunResult, b: RunResult) -> None:
    for name in ARRAYS:
        x, y = a.series[name], b.series[name]
        assert x.dtype == y.dtype and x.shape == y.shape, name
        assert x.tobytes() == y.tobytes(), f"{name} differs"
    assert a.summary == b.summary


def test_same_seed_gives_identical_arrays() -> None:
    sc = _noisy()
    _same_bits(flockz.simulate(sc, 3), flockz.simulate(sc, 3))
    other = flockz.simulate(sc, 4)
    assert other.series["pos"].tobytes() != flockz.simulate(sc, 3).series["pos"].tobytes()


def test_one_thread_and_all_threads_give_identical_arrays() -> None:
    sc = _noisy()
    axes = {"g_ali": [0.05, 0.2]}
    one = sweep(sc, axes, seeds=range(3), threads=1, series=True, progress=False)
    many = sweep(sc, axes, seeds=range(3), threads=4, series=True, progress=False)
    assert len(one) == len(many) == 6
    for a, b in zip(one, many, strict=True):
        assert (a.scenario.params["g_ali"], a.seed) == (b.scenario.params["g_ali"], b.seed)
        _same_bits(a, b)
    # And a sweep run equals the same run on its own.
    _same_bits(one[4], flockz.simulate(one[4].scenario, one[4].seed))


def test_runs_side_by_side_give_each_runs_own_bits() -> None:
    # A sweep runs swarms of one size and length four at a time, one run to a SIMD lane: ten
    # runs make two groups of four and two alone. Every array of every run must be the run's
    # own, as when it runs alone, the gains differing from run to run and one run with an intruder.
    sc = Scenario.from_preset("paper-sim", agents=10, duration=60.0).with_params(t_skip=10.0)
    runs = sweep(sc, {"g_ali": [0.0, 0.1, 0.2, 0.3, 0.4]}, seeds=range(2), series=True, progress=False)
    intruded = dataclasses.replace(sc, intruder=IntruderPlan(start=20.0, attack_angles=(30.0,),
                                                             approaches=1))
    runs += sweep(intruded, {"g_ali": [0.1, 0.3]}, seeds=range(2), series=True, progress=False)
    for run in runs:
        _same_bits(run, flockz.simulate(run.scenario, run.seed))
    jsons = [r.scenario.to_json() for r in runs]
    seeds = [r.seed for r in runs]
    together = _core.sweep(jsons, seeds, states=True, metrics=True)
    alone = _core.sweep(jsons, seeds, states=True, metrics=True, side_by_side=False)
    for a, b in zip(together, alone, strict=True):
        assert a["summary"] == b["summary"]
        assert a["pos"].tobytes() == b["pos"].tobytes()


#: glibc picks its sin, cos, exp, ... by the CPU's extensions. This tunable makes it take the
#: variants of a CPU without AVX, AVX2 or FMA, as an older or smaller machine of a cluster would.
_WITHOUT_FMA = "glibc.cpu.hwcaps=-AVX2,-FMA,-AVX"

#: In a child process: a digest of the C library's own results (to see whether the tunable changed
#: anything), then of every array of three runs that use every elementary function of the engine
#: (noise, wind, GPS and jitter; the arena; an intruder).
_CHILD = """
import hashlib, json, math
import flockz
from flockz.model.scenario import Scenario

libc = hashlib.sha256()
for i in range(200_000):
    x = i * 0.001 - 100.0
    libc.update(repr((math.sin(x), math.cos(x), math.exp(x / 10), math.atan2(x, 1.7))).encode())
runs = {}
for name, sc, seed in [
    ("field", Scenario.from_preset("field", agents=8, duration=40.0).with_params(jitter=0.4), 3),
    ("paper-sim", Scenario.from_preset("paper-sim", agents=10, duration=120.0), 5),
    ("intruder", Scenario.builtin("intruder").replace(duration=150.0), 7),
]:
    r = flockz.simulate(sc, seed)
    digest = hashlib.sha256()
    for key in sorted(r.series):
        digest.update(key.encode() + r.series[key].tobytes())
    runs[name] = digest.hexdigest()
print(json.dumps({"libc": libc.hexdigest(), "runs": runs}))
"""


def _digests(tunables: str | None) -> dict[str, object]:
    env = dict(os.environ)
    env.pop("GLIBC_TUNABLES", None)
    if tunables:
        env["GLIBC_TUNABLES"] = tunables
    out = subprocess.run([sys.executable, "-c", _CHILD], env=env, capture_output=True, text=True,
                         timeout=600, check=True)
    return json.loads(out.stdout)


def test_a_run_has_the_same_bits_whichever_variant_of_the_c_library_the_cpu_gets() -> None:
    """The same seed gives the same bits on a CPU with FMA and on one without: glibc's elementary
    functions differ in their last bits between the two, the engine's (the libm crate's) do not."""
    usual, without_fma = _digests(None), _digests(_WITHOUT_FMA)
    if usual["libc"] == without_fma["libc"]:
        pytest.skip("the C library gave the same bits with and without FMA here (no such CPU "
                    "extension, or no tunables): nothing to compare")
    assert usual["runs"] == without_fma["runs"]


def test_transect_goes_from_swarming_to_schooling() -> None:
    """Paper figure 2 transect, g_att = 0.5, N = 10, paper-sim: low P at small g_ali, high at large."""
    base = Scenario.builtin("paper-sim")
    results = sweep(base, {"g_ali": [0.025, 0.4]}, seeds=range(10), progress=False)
    p = {g: np.mean([r.summary["mean_p"] for r in results if r.scenario.params["g_ali"] == g])
         for g in (0.025, 0.4)}
    assert p[0.025] < 0.5, p
    assert p[0.4] > 0.9, p


def test_series_have_documented_shapes_and_schedule_is_followed() -> None:
    sc = Scenario.builtin("ramp").replace(duration=130.0, agents=6)
    r = flockz.simulate(sc, 1)
    rows = round(130.0 / 0.5) + 1
    assert r.pos.shape == (rows, 6, 3) and r.neighbours.shape == (rows, 6, 2)
    assert r.P.shape == (rows,) and r.intruder_pos.shape == (rows, 3)
    assert r.g_ali[0] == 0.0 and r.g_ali[120] == 0.025 and r.g_ali[-1] == 0.05


def test_save_and_load_round_trip(tmp_path) -> None:  # type: ignore[no-untyped-def]
    r = flockz.simulate(Scenario.builtin("demo").replace(duration=80.0), 2)
    back = RunResult.load(r.save(tmp_path / "run.npz"))
    assert back.scenario == r.scenario and back.seed == 2 and back.summary == r.summary
    _same_bits(back, r)


def test_grid_and_summary_table() -> None:
    assert grid({"a": [1, 2], "b": [3]}) == [{"a": 1, "b": 3}, {"a": 2, "b": 3}]
    res = sweep("demo", {"g_ali": [0.1]}, seeds=[0, 1], progress=False)
    rows = summary_table(res)
    assert [r["seed"] for r in rows] == [0, 1] and all(r["g_ali"] == 0.1 for r in rows)


def test_a_progress_callback_that_raises_stops_the_sweep_with_its_own_error() -> None:
    # Long enough that the callback is called (every 0.1 s) while runs are still to start; that no
    # further run then starts is tested in the engine
    # (a_stopped_sweep_starts_no_further_run_and_gives_an_error).
    job = json.dumps({"agents": 10, "duration": 3000.0})
    calls: list[int] = []

    def progress(done: int) -> None:
        calls.append(done)
        raise RuntimeError("the caller gave up")

    with pytest.raises(RuntimeError, match="the caller gave up"):
        _core.sweep([job] * 400, list(range(400)), threads=1, progress=progress)
    assert len(calls) == 1, calls
    # The engine is left as it was: the next sweep runs every job.
    assert len(_core.sweep([job] * 2, [0, 1], threads=1)) == 2


def test_engine_refuses_bad_scenarios_clearly() -> None:

    with pytest.raises(ValueError, match="agents"):
        _core.simulate('{"agents": 1, "duration": 10}', 0)
    with pytest.raises(ValueError, match="unknown field"):
        _core.simulate('{"agents": 3, "duration": 10, "params": {"g_alli": 1}}', 0)
    with pytest.raises(ValueError, match="one seed per scenario"):
        _core.sweep(['{"agents": 3, "duration": 10}'], [1, 2])


def test_array_metrics_match_the_engine() -> None:
    from flockz.model import metrics

    r = flockz.simulate(Scenario.builtin("demo").replace(duration=90.0), 5)
    np.testing.assert_allclose(metrics.polarization(r.vel), r.P, rtol=0, atol=1e-12)
    np.testing.assert_allclose(metrics.dispersion(r.pos), r.D, rtol=0, atol=1e-12)
    np.testing.assert_allclose(metrics.min_distance(r.pos), r.dmin, rtol=0, atol=1e-12)
    np.testing.assert_allclose(metrics.milling(r.pos, r.vel), r.milling, rtol=0, atol=1e-12)
    s = metrics.summarize(r.t, r.pos, r.vel, t_skip=r.scenario.params["t_skip"])
    for key in ("mean_p", "std_p", "mean_d", "mean_dmin", "min_dmin", "chi_p", "mean_milling"):
        assert s[key] == pytest.approx(r.summary[key], abs=1e-12), key
    assert s["collisions"] == r.summary["collisions"] and s["samples"] == r.summary["samples"]
    assert metrics.random_heading_polarization(10) == pytest.approx(0.2802, abs=1e-4)


def test_a_runner_set_with_use_runner_runs_every_sweep_in_the_block() -> None:
    from flockz.model import batch

    seen: list[int] = []

    class Recorder:
        def run(self, jobs, *, series=False, reduce=None, progress=None):  # noqa: ANN001, ANN202
            seen.append(len(jobs))
            return batch.LocalRunner(1).run(jobs, series=series, reduce=reduce, progress=progress)

    sc = flockz.Scenario.from_preset("paper-sim", duration=60.0)
    assert isinstance(Recorder(), batch.Runner)
    with batch.use_runner(Recorder()):
        inside = batch.sweep(sc, {"g_ali": [0.1, 0.3]}, range(3), progress=False)
    outside = batch.sweep(sc, {"g_ali": [0.1, 0.3]}, range(3), progress=False)
    assert seen == [6] and batch.current_runner() is None
    assert [r.summary for r in inside] == [r.summary for r in outside]


def keep_p_mean(r):  # noqa: ANN001, ANN201 - a reduce: module level, as workers need it
    from flockz.model.batch import RunResult

    return RunResult(r.scenario, r.seed, {"p": float(r.series["P"].mean())}, {})


def test_a_reduced_sweep_in_chunks_equals_reducing_the_whole_sweep(monkeypatch: pytest.MonkeyPatch) -> None:
    from flockz.model import batch

    sc = flockz.Scenario.from_preset("paper-sim", duration=60.0)
    whole = batch.sweep(sc, {"g_ali": [0.0, 0.1, 0.3]}, range(4), series=True, progress=False)
    # Chunks of 2 runs: the engine runs chunk k + 1 while chunk k is reduced.
    monkeypatch.setattr(batch, "LOCAL_CHUNK_BYTES", 2 * batch.series_bytes(sc))
    done: list[int] = []
    reduced = batch.sweep(sc, {"g_ali": [0.0, 0.1, 0.3]}, range(4), series=True, reduce=keep_p_mean,
                          progress=lambda d, t: done.append(d))
    assert [r.summary for r in reduced] == [keep_p_mean(r).summary for r in whole]
    assert all(r.series == {} for r in reduced) and done[-1] == 12 and done == sorted(done)
