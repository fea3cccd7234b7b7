"""The code stays as the project's style asks: ruff, mypy, rustfmt and clippy clean, rustdoc without warnings.

These run the real tools on the real tree; a tool missing from the machine is a skip, not a pass.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _run(cmd: list[str], timeout: float = 600,
         env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout,
                          env=None if env is None else {**os.environ, **env})


def test_python_is_ruff_clean() -> None:
    ruff = shutil.which("ruff")
    if ruff is None:
        pytest.skip("ruff is not installed (it is in the test extras: pip install -e '.[test]')")
    r = _run([ruff, "check", "python", "tests"])
    assert r.returncode == 0, r.stdout + r.stderr


def test_python_types_check_with_mypy() -> None:
    """The package's annotations and the `_core.pyi` stub agree with each other and with the code
    (configured in pyproject.toml)."""
    mypy = shutil.which("mypy")
    if mypy is None:
        pytest.skip("mypy is not installed (it is in the test extras: pip install -e '.[test]')")
    r = _run([mypy])
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-4000:]


def test_the_engine_stub_matches_the_compiled_module() -> None:
    """`_core.pyi` has every function and class of the compiled `flockz._core`, with the same
    parameters, and nothing the module lacks (mypy's stubtest, on the installed build)."""
    if shutil.which("mypy") is None:
        pytest.skip("mypy is not installed (it is in the test extras: pip install -e '.[test]')")
    r = _run([sys.executable, "-m", "mypy.stubtest", "flockz._core"])
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-4000:]


def _cargo_has(sub: str) -> bool:
    cargo = shutil.which("cargo")
    return cargo is not None and _run([cargo, sub, "--version"], 60).returncode == 0


def test_rust_is_rustfmt_clean() -> None:
    if not _cargo_has("fmt"):
        pytest.skip("cargo fmt is not available on this machine")
    r = _run(["cargo", "fmt", "--all", "--check"])
    assert r.returncode == 0, r.stdout + r.stderr


def test_rust_is_clippy_clean_with_and_without_bindings() -> None:
    if not _cargo_has("clippy"):
        pytest.skip("cargo clippy is not available on this machine")
    for features in ([], ["--features", "python"]):
        r = _run(["cargo", "clippy", "--release", "--all-targets", *features, "--", "-D", "warnings"], 1200)
        assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-4000:]


def test_rust_docs_build_without_warnings() -> None:
    """Broken intra-doc links and malformed doc comments fail here, not in a reader's browser."""
    if shutil.which("cargo") is None or shutil.which("rustdoc") is None:
        pytest.skip("cargo and rustdoc are not available on this machine")
    # --release: the dependencies' metadata of the clippy test above serve again (seconds, not a
    # minute).
    r = _run(["cargo", "doc", "--release", "--no-deps", "-p", "flock_core"], 1200,
             env={"RUSTDOCFLAGS": "-D warnings"})
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-4000:]
