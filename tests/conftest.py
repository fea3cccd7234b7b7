"""Test setup: import flockz from python/ when it is not installed, and let the pure-Python
modules (scenario, wire, ...) be tested before the native core `flockz._core` is built.

Without the core, `flockz/__init__.py` cannot run, so the package is stood up without it: its
submodules import normally, and tests that need the core skip or fail on their own. In CI (CI set)
this fallback is off, so that a missing build fails the run instead of skipping its tests.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys
from pathlib import Path

PYTHON = Path(__file__).resolve().parent.parent / "python"
_CORE_MISSING: str | None = None


def _drop_flockz() -> None:
    for name in [m for m in sys.modules if m == "flockz" or m.startswith("flockz.")]:
        del sys.modules[name]


def _import_flockz() -> None:
    importlib.import_module("flockz")


try:
    _import_flockz()  # an installed or already importable package wins
except ImportError:
    _drop_flockz()
    if str(PYTHON) not in sys.path:
        sys.path.insert(0, str(PYTHON))
    try:
        _import_flockz()
    except ImportError as exc:
        if os.environ.get("CI"):
            raise
        _drop_flockz()
        _CORE_MISSING = str(exc)
        # A real spec (not executed) keeps importlib.resources working for the bundled files.
        spec = importlib.util.spec_from_file_location(
            "flockz", PYTHON / "flockz" / "__init__.py",
            submodule_search_locations=[str(PYTHON / "flockz")])
        assert spec is not None
        sys.modules["flockz"] = importlib.util.module_from_spec(spec)


def pytest_report_header(config: object) -> str | None:
    if _CORE_MISSING is None:
        return None
    return f"flockz imported without its native core ({_CORE_MISSING}): build it to run all tests"
