"""The package's architecture holds: layers import only downward, no import cycle, lean processes."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import grimp
import numpy as np
import pytest
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components


def test_the_import_contracts_of_pyproject_hold() -> None:
    exe = shutil.which("lint-imports")
    assert exe is not None, "import-linter is part of the test extras"
    run = subprocess.run([exe, "--no-cache"], capture_output=True, text=True, timeout=300, check=False)
    assert run.returncode == 0, run.stdout[-4000:] + run.stderr[-2000:]
    assert "0 broken" in run.stdout


def test_no_module_of_the_package_is_part_of_an_import_cycle() -> None:
    # Every import counts, also those inside functions: a cycle that only a lazy import hides
    # is still a cycle in the design.
    graph = grimp.build_graph("flockz", cache_dir=None)
    modules = sorted(graph.modules)
    index = {m: i for i, m in enumerate(modules)}
    rows, cols = [], []
    for m in modules:
        for target in graph.find_modules_directly_imported_by(m):
            if target in index:
                rows.append(index[m])
                cols.append(index[target])
    matrix = csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(len(modules), len(modules)))
    _count, labels = connected_components(matrix, directed=True, connection="strong")
    groups: dict[int, list[str]] = {}
    for m, label in zip(modules, labels, strict=True):
        groups.setdefault(int(label), []).append(m)
    # A package imports its own modules when it re-exports them; that is not a cycle of design.
    cycles = [g for g in groups.values() if len(g) > 1
              and not (len(g) == 2 and (g[1].startswith(g[0] + ".") or g[0].startswith(g[1] + ".")))]
    assert cycles == []


@pytest.mark.parametrize("module", ["flockz.runtime.agent", "flockz.runtime.sim", "flockz.runtime.recorder"])
def test_a_process_module_loads_no_command_line_campaign_bench_fleet_or_plotting(module: str) -> None:
    code = f"import json, sys, {module}; print(json.dumps(sorted(sys.modules)))"
    loaded = json.loads(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                       timeout=120, check=True).stdout)
    forbidden = ("flockz.cli", "flockz.experiments", "flockz.bench", "flockz.fleet",
                 "flockz.runtime.launcher", "matplotlib", "cryptography")
    assert [m for m in loaded if m.startswith(forbidden)] == []
