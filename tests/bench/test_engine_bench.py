"""``flockz bench --campaign``'s sweeps of larger swarms: side by side and every run alone, timed in
one run and checked bit for bit against each other (no timed assertion)."""

from __future__ import annotations

import json

import numpy as np

from flockz import _core
from flockz.bench.engine import _same_bits, _scenario_json, larger_swarms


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
