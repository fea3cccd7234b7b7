"""Measurements: the engine (``flockz bench``), the distributed runtime, the soak test."""
