"""The launcher's :class:`~flockz.runtime.launcher.Swarm`: leaving its context stops every child."""

from __future__ import annotations

from pathlib import Path

import psutil
import pytest

from flockz.runtime.launcher import Swarm
from harness import RUN_TIMEOUT, needs_processes, scenario, spec

pytestmark = [needs_processes, pytest.mark.slow]


def test_leaving_the_swarm_context_stops_every_child(tmp_path: Path) -> None:
    sc = scenario(duration=600.0, agents=3)
    with Swarm(spec(tmp_path, sc)) as swarm:
        swarm.start()
        assert swarm.wait_until(lambda s: s.tick >= 2, RUN_TIMEOUT)
        pids = [c.pid for c in swarm.children.values()]
    assert all(not psutil.pid_exists(pid) or psutil.Process(pid).status() == psutil.STATUS_ZOMBIE
               for pid in pids)
