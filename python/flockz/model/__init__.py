"""A run computed and measured in one process: scenarios, the batch engine, metrics, analysis, figures.

The lowest layer of the package. It drives the Rust engine (``flockz._core``) and never imports
Zenoh or anything of the distributed runtime.
"""
