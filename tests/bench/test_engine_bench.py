"""``flockz bench``'s comms point beside perfect links, and ``--campaign``'s sweeps of larger swarms:
side by side and every run alone, timed in one run and checked bit for bit against each other (no
timed assertion); and that a run reads the machine it reports before its figures."""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from flockz import _core
from flockz.bench.engine import COMMS_POINT, _same_bits, _scenario_json, comms_point, larger_swarms


def test_larger_swarms_report_the_same_bits_side_by_side_as_alone() -> None:
    figures = larger_swarms()
    assert [f.name.split(":")[0] for f in figures] == ["finite-size transect N=40",
                                                       "finite-size transect N=160"]
    for f in figures:
        assert f.value > 0 and f.unit == "s"
        assert "every run alone" in f.note and f.note.endswith("bit-identical: yes"), f.note


def test_same_bits_tells_one_changed_bit() -> None:
    sc = json.loads(_scenario_json(40, 5.0, arena=False, r_init=10.0))
    [a] = _core.sweep([json.dumps(sc)], [3], threads=1, states=False, metrics=True)
    [b] = _core.sweep([json.dumps(sc)], [3], threads=1, states=False, metrics=True)
    assert _same_bits(a, b)
    arrays = [k for k, v in b.items() if isinstance(v, np.ndarray) and v.size]
    assert arrays
    changed = dict(b)
    x = changed[arrays[0]].copy()
    x.flat[0] = np.nextafter(x.flat[0], np.inf)
    changed[arrays[0]] = x
    assert not _same_bits(a, changed)


def test_the_comms_point_times_runs_through_imperfect_links_beside_perfect_ones() -> None:
    lossy, perfect = comms_point(runs=4, repeats=1)
    assert lossy.name.startswith("agent-steps/s, a comms point") and lossy.unit == "steps/s"
    assert perfect.name.strip() == "the same runs over perfect links"
    assert lossy.value > 0 and perfect.value > 0
    assert f"through the links / perfect = {lossy.value / perfect.value:.2f}" in perfect.note
    # The point's links lose and delay broadcasts: its runs are not the perfect links' runs.
    runs = [_core.sweep([_scenario_json(10, 300.0, **params)], [0], threads=1, states=False,
                        metrics=True)[0] for params in (COMMS_POINT, {})]
    assert not _same_bits(*runs)


def test_the_machine_and_its_load_are_read_before_the_figures(monkeypatch: pytest.MonkeyPatch) -> None:
    """The report says "load average at start": the machine is read before any figure runs.
    The figures themselves are replaced here by recorders (each is run for real elsewhere)."""
    from flockz.bench import engine

    order: list[str] = []
    real_machine = engine.machine

    def machine() -> dict[str, Any]:
        order.append("machine")
        return real_machine()

    def recorder(name: str) -> Callable[..., list[Any]]:
        def figures(*args: Any, **kwargs: Any) -> list[Any]:
            order.append(name)
            return []
        return figures

    monkeypatch.setattr(engine, "machine", machine)
    for name in ("agent_steps", "pair_costs", "range_scaling", "comms_point"):
        monkeypatch.setattr(engine, name, recorder(name))
    result = engine.run(quick=True)
    assert order == ["machine", "agent_steps", "pair_costs", "range_scaling", "comms_point"]
    assert result["machine"]["load_average"] is not None
