"""What computed a result: the flockz version and a hash of the compiled engine as loaded.

Two processes with the same identity give the same bits for the same (scenario, seed); the cluster
runner compares every worker's identity with its own before it submits any work.
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

from flockz import _core


@functools.cache
def engine_sha256() -> str:
    """The first 16 hex digits of the SHA-256 of the engine file this process loaded."""
    try:
        return hashlib.sha256(Path(_core.__file__).read_bytes()).hexdigest()[:16]
    except (OSError, AttributeError, TypeError):
        return "unknown"


def identity() -> dict[str, str]:
    """``{"flockz_version": ..., "engine_sha256": ...}`` of this process."""
    return {"flockz_version": str(_core.__version__), "engine_sha256": engine_sha256()}


# Hash the engine as this process loaded it, so that a rebuild on disk later is not credited with
# results the loaded engine computed.
engine_sha256()
