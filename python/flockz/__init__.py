"""flockz: the bio-inspired 3D flocking model of Verdoucq et al., exact and fast.

The model lives once, in Rust (``flockz._core``); this package loads scenarios, runs the batch
engine (:func:`simulate`, :func:`sweep`), computes metrics, and runs the distributed swarm.
"""

from __future__ import annotations

from flockz import _core
from flockz.model.batch import RunResult, simulate, sweep
from flockz.model.scenario import Scenario, ScenarioError

__version__: str = _core.__version__

__all__ = ["RunResult", "Scenario", "ScenarioError", "__version__", "simulate", "sweep"]
