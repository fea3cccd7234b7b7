"""What the process-spawning tests share: real swarms of processes on a real router, always cleaned up.

Every swarm runs inside :class:`flockz.runtime.launcher.Swarm`, whose exit stops every child (SIGTERM,
then SIGKILL) whatever the test did, and every child also stops when the test process dies (its
stdin is a pipe from the parent). Timeouts are generous: a fresh interpreter per process on a
small, busy machine. No test asserts a wall-clock duration. The tests of this file check the
harness itself.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import psutil
import pytest

import flockz
from flockz.bus import keys
from flockz.logs import mcap as mcaplog
from flockz.model import scene
from flockz.model.batch import RunResult
from flockz.model.scenario import Scenario
from flockz.runtime.launcher import Swarm, SwarmOutcome, SwarmSpec, child_env
from flockz.runtime.router import READY_PREFIX

#: Wall-clock bound on one swarm run in a test: far above what any run here needs.
RUN_TIMEOUT = 240.0
#: Arrays a lockstep run must reproduce bit for bit.
TRAJECTORY = ("t", "pos", "vel", "phi_r", "P", "D", "dmin", "milling", "intruder_pos", "intruder_approach",
              "g_ali", "g_att")


def _child_problem() -> str | None:
    probe = subprocess.run([sys.executable, "-m", "flockz.runtime", "agent", "--help"], env=child_env(),
                           capture_output=True, text=True, timeout=120, check=False, stdin=subprocess.DEVNULL)
    if probe.returncode == 0:
        return None
    lines = probe.stderr.strip().splitlines()
    return lines[-1] if lines else f"exit code {probe.returncode}"


_PROBLEM = _child_problem()
if _PROBLEM is not None and os.environ.get("CI"):
    raise RuntimeError(f"the swarm's processes cannot start: {_PROBLEM}")
needs_processes = pytest.mark.skipif(_PROBLEM is not None,
                                     reason=f"flockz processes cannot start: {_PROBLEM}")


def scenario(duration: float = 30.0, agents: int = 6, **params: Any) -> Scenario:
    """The demo scenario, shorter and smaller, transient shortened so the summary has samples."""
    base = Scenario.builtin("demo").replace(agents=agents, duration=duration)
    return base.with_params(t_skip=min(10.0, duration / 2), **params)


def spec(tmp_path: Path, sc: Scenario, seed: int = 0, **kwargs: Any) -> SwarmSpec:
    kwargs.setdefault("status", False)
    kwargs.setdefault("timeout", RUN_TIMEOUT)
    return SwarmSpec(scenario=sc, workdir=tmp_path / "swarm", seed=seed, **kwargs)


def fly(tmp_path: Path, sc: Scenario, seed: int = 0,
        during: Callable[[Swarm], None] | None = None, **kwargs: Any) -> SwarmOutcome:
    """Launch a swarm, optionally act on it while it flies, wait for the end; always clean up."""
    with Swarm(spec(tmp_path, sc, seed, **kwargs)) as swarm:
        swarm.start()
        if during is not None:
            during(swarm)
        outcome = swarm.wait()
    assert_all_exited(swarm)
    return outcome


def assert_all_exited(swarm: Swarm) -> None:
    for name, child in swarm.children.items():
        assert child.poll() is not None, f"{name} (pid {child.pid}) still running"


def batch_of(outcome: SwarmOutcome, seed: int, messages: bool = False) -> RunResult:
    """The batch engine's run of exactly the scenario the swarm flew (the file it read)."""
    files = [p for p in outcome.workdir.glob("*.toml")]
    assert len(files) == 1, files
    return flockz.simulate(Scenario.load(files[0]), seed, messages=messages)


def assert_bit_identical(batch: RunResult, distributed: RunResult) -> None:
    for name in TRAJECTORY:
        a, b = batch.series[name], distributed.series[name]
        assert a.shape == b.shape, name
        assert a.dtype == b.dtype, name
        # Equal bits: view the floats as integers, so that -0.0 != 0.0 and NaN == NaN.
        if a.dtype == np.float64:
            assert np.array_equal(a.view(np.int64), b.view(np.int64)), f"{name} differs"
        else:
            assert np.array_equal(a, b), f"{name} differs"
    assert batch.summary == distributed.summary


def _messages_by_topic(path: Path) -> dict[str, dict[Any, dict[str, Any]]]:
    """``{topic without the swarm: {tick: first message of that tick}}`` of a log's data (the
    scene's by sim time: it carries no tick)."""
    out: dict[str, dict[Any, dict[str, Any]]] = {}
    for topic, _log_ns, _pub_ns, msg in mcaplog.read_log(path):
        if keys.view_kind(topic) is not None:
            out.setdefault(topic, {}).setdefault(msg["tick"], msg)
            continue
        key = keys.parse_key(topic)
        if key.kind in keys.LIVELINESS_KINDS or key.kind == keys.EVENTS:
            continue
        # Copies (a tick published again for an agent that missed it) are kept once, as a
        # reader of the log does.
        out.setdefault(topic.removeprefix(f"{keys.PREFIX}/{key.swarm}/"), {}).setdefault(msg["tick"], msg)
    # The scene (protobuf) by its sim time, decoded with the Foxglove SDK's schema.
    for _log_ns, view in mcaplog.iter_scenes(path):
        out.setdefault(keys.VIEW_TOPICS[keys.SCENE], {}).setdefault(scene.scene_time(view), view)
    return out


def assert_same_messages(recording: Path, batch_log: Path) -> int:
    """The recording of a lockstep run holds the messages of ``batch_to_mcap`` of its batch run.

    Every topic the same, every message of every tick equal field for field, except the sim's
    status: the sim publishes it on a wall-clock cadence, with a real-time factor, and (while
    waiting for the agents) before the run; the ticks it was published at must carry the batch
    run's metrics. Returns the number of messages compared.
    """
    rec, batch = _messages_by_topic(recording), _messages_by_topic(batch_log)
    assert sorted(rec) == sorted(batch)
    compared = 0
    for topic, by_tick in rec.items():
        if topic == "sim/status":
            for tick, msg in by_tick.items():
                if msg["state"] == "waiting":
                    continue
                assert {**msg, "rtf": 0.0} == batch[topic][tick], (topic, tick)
                compared += 1
            continue
        assert sorted(by_tick) == sorted(batch[topic]), topic
        for tick, msg in by_tick.items():
            assert msg == batch[topic][tick], (topic, tick)
        compared += len(by_tick)
    return compared


def processes_with(marker: str) -> list[psutil.Process]:
    """Live processes whose command line contains ``marker`` (e.g. a swarm name)."""
    found = []
    for proc in psutil.process_iter(["cmdline", "status"]):
        try:
            if proc.info["status"] == psutil.STATUS_ZOMBIE:
                continue
            if marker in " ".join(proc.info["cmdline"] or ()):
                found.append(proc)
        except psutil.Error:
            continue
    return [p for p in found if p.pid != os.getpid()]


def wait_for(condition: Callable[[], bool], timeout: float) -> bool:
    """Poll ``condition`` until it holds (True) or ``timeout`` seconds pass (False)."""
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.01)
    return True


def wait_gone(marker: str, timeout: float = 60.0) -> list[psutil.Process]:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        left = processes_with(marker)
        if not left:
            return []
        time.sleep(0.2)
    return processes_with(marker)


def kill_all(procs: Sequence[psutil.Process]) -> None:
    for proc in procs:
        try:
            proc.kill()
        except psutil.Error:
            pass


def cli(args: Sequence[str], cwd: Path, env: Mapping[str, str] | None = None,
        timeout: float = RUN_TIMEOUT) -> subprocess.CompletedProcess[str]:
    """``python -m flockz <args>`` to its end (killed with its process group if it overruns)."""
    proc = subprocess.Popen([sys.executable, "-m", "flockz", *args], cwd=cwd,
                            env={**child_env(), **(env or {}), "FLOCKZ_PARENT_PIPE": "0"},
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, 9)
        out, err = proc.communicate()
        raise AssertionError(f"flockz {' '.join(args)} overran {timeout} s:\n{err[-3000:]}") from None
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def detached_env() -> dict[str, str]:
    """A child's environment: this same flockz importable, no launcher's pipe to watch."""
    return child_env({"FLOCKZ_PARENT_PIPE": "0"})


class RouterProcess:
    """``python -m flockz.runtime router ARGS`` as a child, waited for until it listens."""

    def __init__(self, *args: str, timeout: float = 30.0) -> None:
        self.timeout = timeout
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "flockz.runtime", "router", *args],
            env=detached_env(),
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        assert self.proc.stderr is not None
        line = self.proc.stderr.readline()  # blocks until the ready line, or EOF if it died
        if not line.startswith(READY_PREFIX):
            self.stop()
            raise AssertionError(f"router did not start: {line}{self.proc.stderr.read()}")

    def stop(self, sig: int = signal.SIGTERM) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(self.timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self.proc.stderr is not None:
            self.proc.stderr.close()
        return self.proc.returncode
