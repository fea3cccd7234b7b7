"""The multi-host recipe: three network namespaces joined by veth pairs, routers in between.

deploy/netns/recipe.sh stands up the three "machines" of the walkthrough in deploy/README.md
(a ground station with the router and the sim, two agent hosts) on one Linux host. These tests
run it, with ``flockz router`` and the deploy/netns/probe.py publisher and subscriber as the
swarm's stand-ins, and check that messages cross between namespaces, that the links are shaped
by tc netem where the kernel has it, and that with two routers, stopping one keeps the swarm
connected through the other, over plain TCP and over mutual TLS with the access rules.

They need to create network namespaces (root, or CAP_SYS_ADMIN and CAP_NET_ADMIN): without that
they skip, saying why. Every namespace they make is removed afterwards, whatever happens.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import pytest

import flockz.runtime.router
from flockz.fleet import certs, secure

REPO = Path(__file__).resolve().parents[2]
RECIPE = REPO / "deploy" / "netns" / "recipe.sh"
PROBE = REPO / "deploy" / "netns" / "probe.py"
PREFIX = f"fz{os.getpid() % 100_000}"
NAMESPACES = {"hub": f"{PREFIX}hub", "a": f"{PREFIX}a", "b": f"{PREFIX}b"}
TIMEOUT = 60.0
# The recipe's addresses (deploy/netns/recipe.sh): router-0 in hub, router-1 in a.
R0_FROM_HUB, R0_FROM_B = "198.18.1.1", "198.18.2.1"
R1_FROM_HUB, R1_FROM_B = "198.18.1.2", "198.18.3.1"


def _privilege_problem() -> str | None:
    """None if this process may create network namespaces, else why not."""
    if not sys.platform.startswith("linux"):
        return "network namespaces are Linux only"
    if shutil.which("ip") is None:
        return "the ip command (iproute2) is not installed"
    probe = f"{PREFIX}probe"
    result = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True, check=False)
    if result.returncode != 0:
        reason = result.stderr.strip() or f"exit code {result.returncode}"
        return f"cannot create a network namespace (needs root or CAP_SYS_ADMIN): {reason}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True, check=False)
    return None


_PROBLEM = _privilege_problem()
pytestmark = [pytest.mark.skipif(_PROBLEM is not None, reason=str(_PROBLEM)), pytest.mark.slow]


def recipe(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "FLOCKZ_NETNS_PREFIX": PREFIX}
    return subprocess.run(
        ["bash", str(RECIPE), *args], env=env, capture_output=True, text=True, timeout=TIMEOUT, check=check
    )


def netem_available() -> bool:
    return recipe("netem-check", check=False).returncode == 0


def child_env() -> dict[str, str]:
    package_root = str(Path(flockz.runtime.router.__file__).absolute().parents[2])
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (package_root, env.get("PYTHONPATH")) if p)
    return env


@dataclass
class NsProcess:
    """A process in one of the recipe's namespaces; its stderr lines are collected as they come."""

    where: str
    argv: list[str]
    ready_text: str
    proc: subprocess.Popen[str] = field(init=False)
    lines: list[str] = field(default_factory=list)
    _ready: threading.Event = field(default_factory=threading.Event)
    _out: list[str] = field(default_factory=list)
    _readers: list[threading.Thread] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.proc = subprocess.Popen(
            ["ip", "netns", "exec", NAMESPACES[self.where], *self.argv],
            env=child_env(),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        # Each pipe has one reader, which ends at its EOF: nothing else reads or closes them.
        self._readers = [threading.Thread(target=self._read_stderr, daemon=True),
                         threading.Thread(target=self._read_stdout, daemon=True)]
        for reader in self._readers:
            reader.start()

    def _read_stderr(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.lines.append(line.rstrip())
            if self.ready_text in line:
                self._ready.set()
        self._ready.set()  # EOF: it died; wait_ready() tells which

    def _read_stdout(self) -> None:
        assert self.proc.stdout is not None
        self._out.append(self.proc.stdout.read())

    def wait_ready(self, timeout: float = TIMEOUT) -> None:
        assert self._ready.wait(timeout), f"{self.argv}: not ready in {timeout} s: {self.lines}"
        assert self.proc.poll() is None, f"{self.argv} exited: {self.lines}"

    def stop(self, sig: int = signal.SIGTERM) -> str:
        """Stop it (SIGTERM, then SIGKILL after a while) and return its stdout."""
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            self.proc.wait(timeout=TIMEOUT)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        for reader in self._readers:
            reader.join(TIMEOUT)
        return "".join(self._out)


@pytest.fixture(scope="module")
def namespaces() -> Iterator[dict[str, str]]:
    recipe("down", check=False)  # leftovers of a run that was killed before its clean-up
    try:
        result = recipe("up")
        assert "namespaces up" in result.stdout, result.stdout + result.stderr
        yield NAMESPACES
    finally:
        recipe("down", check=False)
        for name in NAMESPACES.values():
            subprocess.run(["ip", "netns", "del", name], capture_output=True, check=False)


@pytest.fixture
def processes() -> Iterator[list[NsProcess]]:
    """Processes a test starts in the namespaces; every one is ended after the test."""
    started: list[NsProcess] = []
    yield started
    for process in started:
        process.stop(signal.SIGKILL)


def router(processes: list[NsProcess], where: str, *args: str) -> NsProcess:
    process = NsProcess(where, [sys.executable, "-m", "flockz.runtime", "router", *args],
                        flockz.runtime.router.READY_PREFIX)
    processes.append(process)
    process.wait_ready()
    return process


def probe(processes: list[NsProcess], where: str, role: str, key: str, *args: str) -> NsProcess:
    process = NsProcess(where, [sys.executable, str(PROBE), role, "--key", key, *args], "ready")
    processes.append(process)
    return process


def received(output: str) -> list[dict[str, int]]:
    return [json.loads(line) for line in output.splitlines() if line.startswith("{")]


def test_recipe_makes_three_namespaces_joined_by_veth_pairs(namespaces: dict[str, str]) -> None:
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, check=True).stdout
    for name in namespaces.values():
        assert name in listed
    status = recipe("status").stdout
    for address in (R0_FROM_HUB, R0_FROM_B, R1_FROM_HUB, R1_FROM_B, "198.18.2.2", "198.18.3.2"):
        assert address in status
    # The namespaces are joined to each other only: none has a route out of the triangle.
    for name in namespaces.values():
        routes = subprocess.run(
            ["ip", "-n", name, "route"], capture_output=True, text=True, check=True
        ).stdout
        assert "default" not in routes


def test_messages_cross_from_both_agent_hosts_to_the_ground_station(
    namespaces: dict[str, str], processes: list[NsProcess]
) -> None:
    router(processes, "hub", "--listen", "tcp/0.0.0.0:7447")
    sim = probe(
        processes, "hub", "sub", "probe/**", "--connect", f"tcp/{R0_FROM_HUB}:7447", "--duration", "60"
    )
    sim.wait_ready()
    agents = [
        probe(processes, "a", "pub", "probe/a", "--connect", f"tcp/{R0_FROM_HUB}:7447", "--duration", "1"),
        probe(processes, "b", "pub", "probe/b", "--connect", f"tcp/{R0_FROM_B}:7447", "--duration", "1"),
    ]
    for agent in agents:
        agent.wait_ready()
    for agent in agents:
        assert agent.proc.wait(TIMEOUT) == 0, agent.lines
    sent = [int(next(line for line in agent.lines if line.startswith("sent")).split()[1]) for agent in agents]
    time.sleep(0.5)
    messages = received(sim.stop())
    # Two publishers on one key pattern: 20 Hz each for a second, every one delivered (TCP).
    assert len(messages) == sum(sent), (len(messages), sent)


def test_netem_delays_the_links(namespaces: dict[str, str], processes: list[NsProcess]) -> None:
    if not netem_available():
        pytest.skip("tc netem is not available in this kernel (sch_netem): links cannot be shaped here")
    recipe("shape", "--delay", "40ms")
    try:
        router(processes, "hub", "--listen", "tcp/0.0.0.0:7447")
        sim = probe(
            processes, "hub", "sub", "probe/**", "--connect", f"tcp/{R0_FROM_HUB}:7447", "--duration", "60"
        )
        sim.wait_ready()
        agent = probe(
            processes, "b", "pub", "probe/b", "--connect", f"tcp/{R0_FROM_B}:7447", "--duration", "1"
        )
        agent.wait_ready()
        assert agent.proc.wait(TIMEOUT) == 0
        time.sleep(0.5)
        latencies = sorted((m["recv_ns"] - m["sent_ns"]) / 1e6 for m in received(sim.stop()))
    finally:
        recipe("shape", "--delay", "0ms")
    assert latencies
    # One hop b -> hub, shaped 40 ms each way on egress of each end: at least 40 ms.
    assert latencies[len(latencies) // 2] >= 40.0, latencies


def _secure_files(tmp_path: Path) -> Path:
    pki = tmp_path / "pki"
    certs.init(pki, "demo")
    for ident in range(4):
        certs.issue(pki, "agent", ident)
    certs.issue(pki, "sim")
    certs.issue(pki, "recorder")
    # Each router's certificate names the addresses clients dial it by (verify_name_on_connect).
    certs.issue(pki, "router", 0, hosts=[R0_FROM_HUB, R0_FROM_B])
    certs.issue(pki, "router", 1, hosts=[R1_FROM_HUB, R1_FROM_B])
    return pki


@pytest.mark.parametrize("security", ["plain", "mtls"])
def test_stopping_one_of_two_routers_keeps_the_swarm_connected(
    namespaces: dict[str, str], processes: list[NsProcess], tmp_path: Path, security: str
) -> None:
    scheme = "tcp" if security == "plain" else "tls"
    sim_dials = [f"{scheme}/{R0_FROM_HUB}:7447", f"{scheme}/{R1_FROM_HUB}:7447"]
    agent_dials = [f"{scheme}/{R0_FROM_B}:7447", f"{scheme}/{R1_FROM_B}:7447"]
    key = "flockz/demo/agent/2/state"  # one agent 2 may publish on (the access rules)
    if security == "plain":
        r0 = router(processes, "hub", "--listen", "tcp/0.0.0.0:7447")
        router(processes, "a", "--listen", "tcp/0.0.0.0:7447", "--connect", f"tcp/{R0_FROM_HUB}:7447")
        sim_args = [arg for dial in sim_dials for arg in ("--connect", dial)]
        agent_args = [arg for dial in agent_dials for arg in ("--connect", dial)]
    else:
        pki = _secure_files(tmp_path)
        common = ["--certs", str(pki), "--agents", "4", "--listen", "tls/0.0.0.0:7447"]
        r0 = router(processes, "hub", *common, "--name", "router-0")
        router(processes, "a", *common, "--name", "router-1", "--connect", f"tls/{R0_FROM_HUB}:7447")
        sim_args = ["--zenoh-config", str(secure.secure_session_config("sim", None, pki, sim_dials))]
        agent_args = ["--zenoh-config", str(secure.secure_session_config("agent", 2, pki, agent_dials))]
    sim = probe(processes, "hub", "sub", key, *sim_args, "--duration", "60")
    sim.wait_ready()
    agent = probe(processes, "b", "pub", key, *agent_args, "--rate", "20", "--duration", "6")
    agent.wait_ready()
    time.sleep(1.5)
    stopped_ns = time.time_ns()
    r0.stop()
    assert agent.proc.wait(TIMEOUT) == 0, agent.lines
    sent = int(next(line for line in agent.lines if line.startswith("sent")).split()[1])
    time.sleep(0.5)
    messages = received(sim.stop())
    before = [m for m in messages if m["sent_ns"] < stopped_ns]
    after = [m for m in messages if m["sent_ns"] >= stopped_ns]
    assert before, "nothing crossed before the router stopped"
    # After router-0 goes, both ends move to router-1 (agent host b -> a -> hub): about 4 s of
    # the 6 s run is after the stop; at most a second's worth may be lost while they move.
    assert len(after) >= 20 * 3, (len(before), len(after), sent)
    assert sent - len(messages) <= 20, (sent, len(messages))
    gaps = [(b["recv_ns"] - a["recv_ns"]) / 1e9 for a, b in zip(messages, messages[1:], strict=False)]
    assert max(gaps) < 2.0, max(gaps)


def test_walkthrough_flies_a_secure_swarm_across_three_hosts_as_the_batch_engine_does(tmp_path: Path) -> None:
    # deploy/netns/walkthrough.sh: router, sim and recorder on the hub, two agents on each agent
    # host, every link mutual TLS under the access rules; lockstep, so the run must be the batch
    # engine's, bit for bit (docs/architecture.md, "Determinism contract").
    import numpy as np

    from flockz.logs import mcap as mcaplog
    from flockz.model.batch import RunResult, simulate

    work = tmp_path / "walk"
    env = {
        **child_env(),
        "FLOCKZ_NETNS_PREFIX": f"{PREFIX}w",
        "FLOCKZ_DURATION": "10",
        "PYTHON": sys.executable,
    }
    result = subprocess.run(
        ["bash", str(REPO / "deploy" / "netns" / "walkthrough.sh"), str(work)],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    logs = "\n".join(f"--- {p.name}\n{p.read_text()[-2000:]}" for p in sorted((work / "logs").glob("*.log")))
    assert result.returncode == 0, result.stdout + result.stderr + logs
    assert "walkthrough: ok" in result.stdout
    listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True, check=True).stdout
    assert f"{PREFIX}whub" not in listed  # it cleaned up after itself
    summary = mcaplog.summarize_log(work / "run.mcap")
    assert not summary.truncated and summary.message_count > 0
    assert json.loads(summary.metadata["flockz.recorder"]["rejections"]) == {}
    # The operator's first multi-host run reports numbers: 10 s of flight is inside the transient,
    # and the analysis says so and averages over the whole span.
    analysis = (work / "analysis.txt").read_text()
    assert "less than the transient" in analysis and "nan" not in analysis.lower(), analysis
    flown = RunResult.load(work / "result.npz")
    reference = simulate(flown.scenario, flown.seed)
    for name, series in flown.series.items():
        assert np.array_equal(series, reference.series[name], equal_nan=True), name
