"""Fixtures every test directory shares; the swarm harness itself is ``harness.py`` beside this file.

The tests mirror the package (``model/``, ``bus/``, ``logs/``, ``runtime/``, ``fleet/``,
``experiments/``, ``bench/``, ``cli/``). Every test that starts OS processes, runs a whole
campaign or fuzzes is marked ``slow``: ``pytest -m "not slow"`` is the quick loop, the whole suite
is what ``.ci/run`` runs.
"""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from hypothesis import settings

from flockz.bus import transport
from harness import kill_all, processes_with

# No property test has a deadline per example: hypothesis's default (200 ms) is a wall-clock
# assertion, and on a shared, loaded machine an example now and then takes longer.
settings.register_profile("flockz", deadline=None)
settings.load_profile("flockz")


@pytest.fixture
def router() -> Iterator[transport.EmbeddedRouter]:
    """A Zenoh router in this process, on a free loopback port."""
    with transport.EmbeddedRouter() as r:
        yield r


@pytest.fixture
def reaper() -> Iterator[list[str]]:
    """Markers (swarm names) whose processes are killed after the test, whatever happened."""
    markers: list[str] = []
    yield markers
    for marker in markers:
        kill_all(processes_with(marker))
