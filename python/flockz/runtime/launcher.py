"""``flockz up``: a whole swarm of processes on one machine, from one command, always cleaned up.

It starts an embedded Zenoh router (or uses one given with ``--connect``), then the recorder (the
run waits for its token, so it misses nothing), the sim and N agents, each its own OS process
(``python -m flockz.runtime ROLE``) in its own process group, logging to ``<out>/logs/``; shows a
live status line; and at the end prints the run summary and writes the figures. On Ctrl-C, a
child's failure or an exception every child gets SIGTERM, then SIGKILL; children also watch a pipe
from the launcher, so that even a launcher killed by SIGKILL leaves no orphan for long.
:class:`Swarm` is the same machinery for tests and benchmarks.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO, Any

import zenoh

from flockz.bus import keys, transport, wire
from flockz.bus.runconfig import CLOCKS, ClockMode
from flockz.exitcodes import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, EXIT_USAGE
from flockz.fleet.secure import SecureLocalSwarm
from flockz.logs import mcap as mcaplog
from flockz.model.batch import RunResult
from flockz.model.scenario import Scenario
from flockz.runtime.process import PARENT_PIPE_ENV

#: Seconds a child gets between SIGTERM and SIGKILL.
TERM_GRACE = 5.0


@dataclass
class SwarmSpec:
    """What to launch. ``workdir`` receives the scenario file, logs, stats and the result."""

    scenario: Scenario
    workdir: Path
    seed: int = 0
    clock: ClockMode = "lockstep"
    rate: float = 1.0
    swarm: str | None = None
    record: Path | None = None
    #: Endpoints of an existing router; empty: start an embedded one.
    connect: Sequence[str] = ()
    #: Where the embedded router listens (default a free port on loopback).
    listen: Sequence[str] = ()
    #: A Zenoh config file for the embedded router (its listen endpoints, transport, access
    #: rules); ``listen`` overrides its endpoints.
    router_config: Path | None = None
    #: Zenoh mode of the children: "client" (through the router) or "peer".
    child_mode: str = "client"
    #: Agent ids to start (default all); the others may be started by someone else.
    agent_ids: Sequence[int] | None = None
    #: An agent that dies does not end the run (the sim flies its vehicle on).
    tolerate_lost_agents: bool = False
    sim_args: Sequence[str] = ()
    agent_args: Sequence[str] = ()
    recorder_args: Sequence[str] = ()
    #: Give up after this many wall seconds (None: never).
    timeout: float | None = None
    status: bool = True
    env: Mapping[str, str] | None = None
    #: Mutual TLS with the access rules (deploy/README.md): every child holds its own certificate,
    #: made in ``workdir/certs`` by a swarm CA; the embedded router enforces who may publish what.
    secure: bool = False
    #: Start ``flockz live`` with its WebSocket server on this ``HOST:PORT`` (None: no live viewer).
    live: str | None = None
    live_args: Sequence[str] = ()


@dataclass
class Child:
    """One process of the swarm."""

    name: str
    argv: list[str]
    proc: subprocess.Popen[bytes]
    log_path: Path
    log: IO[bytes]
    stats_path: Path | None
    started: float = field(default_factory=time.monotonic)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def poll(self) -> int | None:
        return self.proc.poll()

    def signal(self, signum: int) -> None:
        """Send ``signum`` to the child's process group (it and anything it started)."""
        if self.proc.poll() is None:
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(self.proc.pid, signum)

    def log_tail(self, lines: int = 15) -> str:
        try:
            text = self.log_path.read_text(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.strip().splitlines()[-lines:])


@dataclass
class SwarmOutcome:
    """How a swarm run ended, with everything its processes reported."""

    code: int
    reason: str
    result: RunResult | None
    sim_stats: dict[str, Any] | None
    agent_stats: dict[int, dict[str, Any]]
    recorder_stats: dict[str, Any] | None
    record: Path | None
    workdir: Path
    wall_s: float
    exit_codes: dict[str, int | None]


@dataclass
class LiveStatus:
    """The newest ``SimStatus`` and presence seen by the launcher."""

    tick: int = 0
    t: float = 0.0
    P: float = 0.0
    D: float = 0.0
    dmin: float = 0.0
    rtf: float = 0.0
    state: str = "starting"
    alive: int = 0
    lost: tuple[int, ...] = ()
    recorder_alive: bool = False
    sim_alive: bool = False


def child_env(extra: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment of a child: this flockz importable, the parent pipe announced."""
    package_root = str(Path(__file__).absolute().parents[2])
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (package_root, env.get("PYTHONPATH")) if p)
    env[PARENT_PIPE_ENV] = "1"
    env.setdefault("PYTHONUNBUFFERED", "1")
    env.update(extra or {})
    return env


def process_command(*args: str) -> list[str]:
    """``python -m flockz.runtime ROLE ...`` with this interpreter: one process of a swarm,
    without the rest of the command line."""
    return [sys.executable, "-m", "flockz.runtime", *args]


class Swarm:
    """Launch and supervise one swarm (see the module docstring). Use as a context manager:
    leaving it always stops every child."""

    def __init__(self, spec: SwarmSpec) -> None:
        self.spec = spec
        self.workdir = Path(spec.workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        (self.workdir / "logs").mkdir(exist_ok=True)
        (self.workdir / "stats").mkdir(exist_ok=True)
        sc = spec.scenario
        self.swarm = spec.swarm or f"up-{os.getpid()}-{int(time.time() * 1000) % 100000}"
        keys.check_swarm(self.swarm)
        self.n = sc.agents
        self.scenario_path = self.workdir / f"{sc.name}.toml"
        self.scenario_path.write_text(sc.to_toml())
        self.result_path = self.workdir / f"{sc.name}-seed{spec.seed}.npz"
        self.router: transport.EmbeddedRouter | None = None
        self.secure: SecureLocalSwarm | None = None
        self.session: zenoh.Session | None = None
        self.endpoints: list[str] = []
        self.children: dict[str, Child] = {}
        self.status = LiveStatus()
        self._lock = threading.Lock()
        self._alive_agents: set[int] = set()
        self._subs: list[Any] = []
        self._started = time.monotonic()
        self._closed = False

    # -- starting --

    def start(self) -> Swarm:
        """Router, recorder (ready before anything flies), sim and agents."""
        spec = self.spec
        if spec.router_config is not None and (spec.secure or spec.connect):
            raise RuntimeError("--router-config configures the embedded router: it takes no --secure "
                               "(which makes its own) and no --connect (which uses another router)")
        if spec.secure:
            if spec.connect or spec.listen:
                raise RuntimeError("--secure runs its own mutual-TLS router: it takes no --connect/--listen")
            self.secure = SecureLocalSwarm(self.workdir, self.swarm, self.n).start()
            self.session = self.secure.session
            self.endpoints = [self.secure.endpoint]
        elif spec.connect:
            self.endpoints = list(spec.connect)
            self.session = transport.open_session("client", self.endpoints)
        else:
            if spec.listen or spec.router_config is not None:
                self.session = transport.open_session("router", listen=list(spec.listen),
                                                      config_file=spec.router_config)
                listen = list(spec.listen)
                if not listen and spec.router_config is not None:
                    listen = transport.listen_endpoints(spec.router_config)
                if not listen:
                    raise RuntimeError(f"{spec.router_config}: the router listens on no endpoint")
                self.endpoints = [_loopback(e) for e in listen]
            else:
                self.router = transport.EmbeddedRouter().start()
                self.session = self.router.session
                self.endpoints = [self.router.endpoint]
        assert self.session is not None
        self._subs.append(transport.declare_subscriber(
            self.session, keys.sim_status_key(self.swarm), self._on_status))
        self._subs.append(transport.declare_liveliness_subscriber(
            self.session, keys.alive_keys(self.swarm), self._on_alive))
        if spec.record is not None:
            self.start_recorder()
            if not self.wait_until(lambda s: s.recorder_alive, 60.0):
                raise RuntimeError(f"the recorder did not start: {self.children['recorder'].log_tail()}")
        if spec.live is not None:
            live = self.start_live()
            if not _wait_log(live, "serving", 60.0):
                raise RuntimeError(f"the live viewer did not start:\n{live.log_tail()}")
        self.start_sim()
        for i in spec.agent_ids if spec.agent_ids is not None else range(self.n):
            self.start_agent(i)
        return self

    def _session_args(self, role: str, ident: int | None = None) -> list[str]:
        """How child ``role`` (agent ``ident``, sim, recorder) reaches the router: with --secure,
        its own certificate's session config; otherwise the router's endpoints."""
        if self.secure is not None:
            return ["--zenoh-config", str(self.secure.config_for(role, ident))]
        args = ["--mode", self.spec.child_mode]
        for e in self.endpoints:
            args += ["--connect", e]
        return args

    def spawn(self, name: str, args: Sequence[str], stats: bool = True) -> Child:
        """Start ``python -m flockz <args>`` as the child ``name``."""
        if name in self.children and self.children[name].poll() is None:
            raise RuntimeError(f"{name} is already running")
        stats_path = self.workdir / "stats" / f"{name}.json" if stats else None
        if stats_path is not None and stats_path.exists():
            stats_path.unlink()
        argv = process_command(*args, *(["--stats", str(stats_path)] if stats_path else []))
        log_path = self.workdir / "logs" / f"{name}.log"
        log = open(log_path, "ab")  # noqa: SIM115  # closed in close()
        proc = subprocess.Popen(
            argv, stdin=subprocess.PIPE, stdout=log, stderr=subprocess.STDOUT,
            env=child_env(self.spec.env), start_new_session=True, cwd=os.getcwd(),
        )
        child = Child(name, argv, proc, log_path, log, stats_path)
        self.children[name] = child
        return child

    def start_recorder(self) -> Child:
        assert self.spec.record is not None
        args = ["record", str(self.spec.record), "--swarm", self.swarm, "--scenario", str(self.scenario_path),
                "--seed", str(self.spec.seed), "--n-agents", str(self.n),
                "--n-intruders", str(1 if self.spec.scenario.intruder is not None else 0),
                *self.spec.recorder_args, *self._session_args("recorder")]
        return self.spawn("recorder", args)

    def start_live(self) -> Child:
        assert self.spec.live is not None
        args = ["live", "--listen", self.spec.live, "--swarm", self.swarm, *self.spec.live_args,
                *self._session_args("viewer")]
        return self.spawn("live", args)

    def live_url(self) -> str | None:
        """Where ``flockz live`` serves (``ws://HOST:PORT``, from its log), None without it."""
        live = self.children.get("live")
        if live is None:
            return None
        for word in live.log_path.read_text(errors="replace").split():
            if word.startswith("ws://"):
                return word
        return None

    def start_sim(self) -> Child:
        args = ["sim-node", str(self.scenario_path), "--seed", str(self.spec.seed), "--swarm", self.swarm,
                "--clock", self.spec.clock, "--rate", repr(self.spec.rate), "--result", str(self.result_path),
                "--quiet", *self.spec.sim_args, *self._session_args("sim")]
        return self.spawn("sim", args)

    def start_agent(self, ident: int) -> Child:
        args = ["agent", "--swarm", self.swarm, "--id", str(ident), "--quiet", *self.spec.agent_args,
                *self._session_args("agent", ident)]
        return self.spawn(f"agent-{ident}", args)

    # -- watching --

    def _on_status(self, sample: zenoh.Sample) -> None:
        try:
            msg = wire.decode("SimStatus", sample.payload.to_bytes())
        except wire.WireError:
            return
        with self._lock:
            st = self.status
            st.tick, st.t, st.P, st.D, st.dmin = msg["tick"], msg["t"], msg["P"], msg["D"], msg["dmin"]
            st.rtf, st.state, st.lost = msg["rtf"], msg["state"], tuple(msg["lost"])

    def _on_alive(self, sample: zenoh.Sample) -> None:
        try:
            parsed = keys.parse_key(str(sample.key_expr))
        except keys.KeyExprError:
            return
        put = sample.kind == zenoh.SampleKind.PUT
        with self._lock:
            if parsed.kind == keys.ALIVE_RECORDER:
                self.status.recorder_alive = put
            elif parsed.kind == keys.ALIVE_SIM:
                self.status.sim_alive = put
            elif parsed.kind == keys.ALIVE_AGENT and parsed.id is not None:
                (self._alive_agents.add if put else self._alive_agents.discard)(parsed.id)
            self.status.alive = len(self._alive_agents)

    def snapshot(self) -> LiveStatus:
        with self._lock:
            return LiveStatus(**self.status.__dict__)

    def wait_until(self, condition: Callable[[LiveStatus], bool], timeout: float) -> bool:
        """Wait until ``condition(status)`` holds; False on timeout or if the sim has exited."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if condition(self.snapshot()):
                return True
            sim = self.children.get("sim")
            if sim is not None and sim.poll() is not None:
                return condition(self.snapshot())
            time.sleep(0.02)
        return False

    def status_line(self) -> str:
        s = self.snapshot()
        total = self.spec.scenario.tick_count() * float(self.spec.scenario.params["dt_c"])
        if s.state in ("starting", "waiting"):
            return f"[{self.swarm}] waiting for agents: {s.alive}/{self.n} alive"
        lost = f", lost {list(s.lost)}" if s.lost else ""
        return (f"[{self.swarm}] t {s.t:6.1f}/{total:g} s | {s.rtf:6.1f}x real time | P {s.P:.3f} | "
                f"D {s.D:5.2f} m | d_min {s.dmin:5.2f} m | agents {s.alive}/{self.n}{lost}")

    # -- ending --

    def wait(self, interrupt: threading.Event | None = None) -> SwarmOutcome:
        """Supervise until the sim ends, a child fails, ``timeout`` or ``interrupt``; then stop
        everything and collect the outcome."""
        code, reason = EXIT_OK, "done"
        tty = self.spec.status and sys.stderr.isatty()
        last_print = 0.0
        printed = False
        try:
            while True:
                if interrupt is not None and interrupt.is_set():
                    code, reason = EXIT_INTERRUPTED, "interrupted"
                    break
                now = time.monotonic()
                if self.spec.timeout is not None and now - self._started > self.spec.timeout:
                    code, reason = EXIT_FAILED, f"timed out after {self.spec.timeout:g} s"
                    break
                failure = self._failure()
                if failure is not None:
                    code, reason = EXIT_FAILED, failure
                    break
                sim = self.children["sim"]
                if sim.poll() is not None:
                    if sim.poll() != EXIT_OK:
                        code = EXIT_FAILED
                        reason = f"the sim exited with code {sim.poll()}:\n{sim.log_tail()}"
                    break
                if self.spec.status and now - last_print >= (0.25 if tty else 10.0):
                    line = self.status_line()
                    print(("\r\x1b[K" + line) if tty else line, end="" if tty else "\n",
                          file=sys.stderr, flush=True)
                    printed = True
                    last_print = now
                time.sleep(0.05)
        except KeyboardInterrupt:
            code, reason = EXIT_INTERRUPTED, "interrupted (Ctrl-C)"
        finally:
            if printed and tty:
                print("\r\x1b[K" + self.status_line(), file=sys.stderr, flush=True)
        self.stop(graceful=code == EXIT_OK)
        return self._outcome(code, reason)

    def _failure(self) -> str | None:
        for name, child in self.children.items():
            rc = child.poll()
            if rc is None or name in ("sim", "live"):
                continue  # the swarm never waits for its viewer, nor fails with it
            if name == "recorder":
                return f"the recorder exited with code {rc}:\n{child.log_tail()}"
            if rc != EXIT_OK and not self.spec.tolerate_lost_agents:
                return f"{name} exited with code {rc}:\n{child.log_tail()}"
        return None

    def stop(self, graceful: bool = True) -> None:
        """End every child: after a completed run the agents leave by themselves and the recorder
        drains; otherwise (and for stragglers) SIGTERM, then SIGKILL."""
        agents = [c for n, c in self.children.items() if n.startswith("agent")]
        others = [c for n, c in self.children.items() if n in ("sim", "live")]
        if graceful:
            _wait_all(agents, 15.0)
        _terminate(agents + others)
        recorder = self.children.get("recorder")
        if recorder is not None and recorder.poll() is None:
            # After the others: what they sent last is then already on its way to the recorder.
            recorder.signal(signal.SIGTERM)
            _wait_all([recorder], 120.0)
            _terminate([recorder])
        self.close()

    def close(self) -> None:
        """Kill anything still running and release the router (idempotent)."""
        if self._closed:
            return
        self._closed = True
        _terminate(list(self.children.values()), grace=1.0)
        for child in self.children.values():
            with contextlib.suppress(OSError):
                if child.proc.stdin is not None:
                    child.proc.stdin.close()
            child.log.close()
        for sub in self._subs:
            with contextlib.suppress(zenoh.ZError):
                sub.undeclare()
        if self.router is not None:
            self.router.close()
        elif self.secure is not None:
            self.secure.close()
        elif self.session is not None:
            self.session.close()

    def _outcome(self, code: int, reason: str) -> SwarmOutcome:
        stats = {name: _read_json(c.stats_path) for name, c in self.children.items()}
        result = None
        if code == EXIT_OK and self.result_path.exists():
            result = RunResult.load(self.result_path)
        elif code == EXIT_OK:
            code, reason = EXIT_FAILED, "the sim ended without writing its result"
        agent_stats = {int(n.split("-", 1)[1]): s for n, s in stats.items() if n.startswith("agent") and s}
        return SwarmOutcome(
            code=code,
            reason=reason,
            result=result,
            sim_stats=stats.get("sim"),
            agent_stats=agent_stats,
            recorder_stats=stats.get("recorder"),
            record=self.spec.record,
            workdir=self.workdir,
            wall_s=time.monotonic() - self._started,
            exit_codes={name: c.poll() for name, c in self.children.items()},
        )

    def __enter__(self) -> Swarm:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        _terminate(list(self.children.values()))
        self.close()


def _loopback(endpoint: str) -> str:
    # Children on this machine reach a router listening on all interfaces through loopback.
    return endpoint.replace("0.0.0.0", "127.0.0.1").replace("[::]", "[::1]")


def _wait_log(child: Child, text: str, timeout: float) -> bool:
    """Wait until ``child``'s log holds ``text`` (True) or it exits or ``timeout`` passes (False)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        child.log.flush()
        try:
            if text in child.log_path.read_text(errors="replace"):
                return True
        except OSError:
            pass
        if child.poll() is not None:
            return False
        time.sleep(0.05)
    return False


def _wait_all(children: Sequence[Child], timeout: float) -> None:
    deadline = time.monotonic() + timeout
    for child in children:
        with contextlib.suppress(subprocess.TimeoutExpired):
            child.proc.wait(max(0.0, deadline - time.monotonic()))


def _terminate(children: Sequence[Child], grace: float = TERM_GRACE) -> None:
    running = [c for c in children if c.poll() is None]
    for child in running:
        child.signal(signal.SIGTERM)
    _wait_all(running, grace)
    for child in running:
        if child.poll() is None:
            child.signal(signal.SIGKILL)
            with contextlib.suppress(subprocess.TimeoutExpired):
                child.proc.wait(5.0)


def _read_json(path: Path | None) -> dict[str, Any] | None:
    if path is None or not path.exists():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


# --- published vs recorded ------------------------------------------------------------------------


@dataclass
class RecordingCheck:
    """What the processes said they published against what the log holds, topic by topic."""

    published: dict[str, int]
    recorded: dict[str, int]
    replays_rejected: int

    @property
    def missing(self) -> dict[str, int]:
        """Topics with fewer messages in the log than published (state copies aside)."""
        out = {}
        for topic, sent in self.published.items():
            got = self.recorded.get(topic, 0)
            if got < sent and not _is_state(topic):
                out[topic] = sent - got
        states_sent = sum(n for t, n in self.published.items() if _is_state(t))
        states_got = sum(n for t, n in self.recorded.items() if _is_state(t))
        # A state broadcast published twice (a tick asked for again) is recorded once: the
        # recorder drops the copy as a replayed sequence number.
        if states_got + self.replays_rejected < states_sent:
            out["state (all agents)"] = states_sent - states_got - self.replays_rejected
        return out

    @property
    def lossless(self) -> bool:
        return not self.missing

    @property
    def total_published(self) -> int:
        return sum(self.published.values())


def _is_state(topic: str) -> bool:
    return topic.endswith("/state") and "/agent/" in topic


def check_recording(record: Path, process_stats: Sequence[Mapping[str, Any] | None]) -> RecordingCheck:
    """Compare the ``published`` counts of every process with the recorder's counts in ``record``."""
    published: dict[str, int] = {}
    for stats in process_stats:
        for key, count in (stats or {}).get("published", {}).items():
            topic = keys.log_topic(key)  # the view's channels are recorded under fixed names
            published[topic] = published.get(topic, 0) + int(count)
    summary = mcaplog.summarize_log(record)
    rec_meta = summary.metadata.get("flockz.recorder", {})
    rejections = json.loads(rec_meta.get("rejections", "{}"))
    replays = int(rejections.get(keys.STATE, {}).get("replayed_seq", 0))
    recorded = {t: n for t, n in summary.topics.items() if not t.endswith("/events")}
    return RecordingCheck(published, recorded, replays)


# --- the command ------------------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``flockz up``."""
    from flockz.model.options import add_scenario_options

    add_scenario_options(p, "demo", seed=True)
    p.add_argument("--clock", choices=CLOCKS, default="lockstep",
                   help="lockstep: deterministic, as fast as possible (default); realtime: wall clock")
    p.add_argument("--rate", type=float, default=1.0, help="realtime: sim seconds per wall second")
    p.add_argument("--record", nargs="?", const="auto", metavar="OUT.mcap",
                   help="record everything to this MCAP file (no value: <out>/<scenario>-seed<seed>.mcap)")
    p.add_argument("--record-split-minutes", type=float, metavar="M",
                   help="the recorder starts a new file every M minutes (OUT.001.mcap, ...)")
    p.add_argument("--out", default="out/up",
                   help="directory for the result, figures and logs (default out/up)")
    p.add_argument("--swarm", help="swarm name (default: unique to this run)")
    p.add_argument("--listen", action="append", default=[], metavar="ENDPOINT",
                   help="where the embedded router listens (default a free loopback port); e.g. "
                        "tcp/0.0.0.0:7447 to let agents on other machines join")
    p.add_argument("--router-config", type=Path, metavar="FILE",
                   help="Zenoh config of the embedded router, e.g. deploy/zenoh/plain/router.json5 "
                        "(its listen endpoints unless --listen is given)")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT",
                   help="use this router instead of an embedded one")
    p.add_argument("--child-mode", choices=("client", "peer"), default="client",
                   help="Zenoh mode of the processes (default client: everything through the router)")
    p.add_argument("--tolerate-lost-agents", action="store_true",
                   help="an agent that dies does not end the run (its vehicle flies on)")
    p.add_argument("--timeout", type=float, help="give up after this many wall seconds")
    p.add_argument("--no-figures", action="store_true", help="do not draw the figures")
    p.add_argument("--no-status", action="store_true", help="no live status line")
    p.add_argument("--live", nargs="?", const="127.0.0.1:8765", metavar="HOST:PORT",
                   help="also start flockz live: the 3D scene and metrics served to Foxglove over "
                        "WebSocket while the swarm flies (default 127.0.0.1:8765)")
    p.add_argument("--secure", action="store_true",
                   help="mutual TLS with the access rules: a swarm CA and one certificate per process "
                        "(made in <out>/certs), a TLS router that lets agent i publish only as agent i, "
                        "only the sim publish telemetry, clock, params and intruders")


def main(args: argparse.Namespace) -> int:
    """``flockz up``: launch, fly, summarise."""
    from flockz.model.batch import format_summary
    from flockz.model.options import scenario_from_args
    from flockz.model.scenario import ScenarioError

    try:
        scenario = scenario_from_args(args)
    except ScenarioError as exc:
        print(f"flockz up: {exc}", file=sys.stderr)
        return EXIT_USAGE
    out = Path(args.out)
    stem = f"{scenario.name}-seed{args.seed}"
    record = None
    if args.record is not None:
        record = out / f"{stem}.mcap" if args.record == "auto" else Path(args.record)
        record.parent.mkdir(parents=True, exist_ok=True)
    spec = SwarmSpec(scenario=scenario, workdir=out, seed=args.seed, clock=args.clock, rate=args.rate,
                     swarm=args.swarm, record=record, connect=args.connect, listen=args.listen,
                     router_config=args.router_config,
                     recorder_args=[] if args.record_split_minutes is None else
                     ["--split-minutes", repr(args.record_split_minutes)],
                     child_mode=args.child_mode, tolerate_lost_agents=args.tolerate_lost_agents,
                     timeout=args.timeout, status=not args.no_status, secure=args.secure, live=args.live)
    interrupt = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: interrupt.set())
    # Ctrl-C must stop the swarm even when flockz up was started with SIGINT ignored (as a
    # background job of a non-interactive shell is), which Python would otherwise inherit.
    previous_int = signal.signal(signal.SIGINT, signal.default_int_handler)
    print(f"flockz up: {scenario.name}, N = {scenario.agents} agent processes, {scenario.duration:g} s, "
          f"{args.clock} clock, seed {args.seed}" + (f", recording to {record}" if record else ""),
          file=sys.stderr)
    try:
        with Swarm(spec) as swarm:
            try:
                swarm.start()
            except (RuntimeError, zenoh.ZError) as exc:
                print(f"flockz up: could not start the swarm: {exc}", file=sys.stderr)
                return EXIT_FAILED
            print(f"flockz up: swarm {swarm.swarm} on {', '.join(swarm.endpoints)}; logs in {out / 'logs'}",
                  file=sys.stderr)
            if args.live is not None:
                print(f"flockz up: live view for Foxglove on {swarm.live_url()} (Open connection, "
                      "Foxglove WebSocket; layout deploy/foxglove/flockz-layout.json)", file=sys.stderr)
            outcome = swarm.wait(interrupt)
    except KeyboardInterrupt:
        print("flockz up: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    finally:
        signal.signal(signal.SIGTERM, previous)
        signal.signal(signal.SIGINT, previous_int)
    if outcome.code != EXIT_OK or outcome.result is None:
        print(f"flockz up: failed: {outcome.reason}", file=sys.stderr)
        return outcome.code or EXIT_FAILED
    return _report(outcome, scenario, args.seed, out, stem, format_summary, figures=not args.no_figures)


def _report(outcome: SwarmOutcome, scenario: Scenario, seed: int, out: Path, stem: str,
            format_summary: Callable[[dict[str, Any]], str], figures: bool) -> int:
    result = outcome.result
    assert result is not None
    sim = outcome.sim_stats or {}
    p = scenario.params
    print(f"{scenario.name}: N = {scenario.agents} agent processes, {scenario.duration:g} s, "
          f"g_ali = {p['g_ali']:g}, g_att = {p['g_att']:g}, preset {scenario.preset}, seed {seed}, "
          f"{sim.get('clock', '?')} clock")
    print(format_summary(result.summary))
    print(f"  {'wall time of the flight (s)':<31}  {sim.get('flight_wall_s', 0.0):.2f}"
          f"  ({sim.get('rtf', 0.0):.1f}x real time)")
    print(f"  {'missed commands':<31}  {sim.get('missed_total', 0)}"
          f"  ({100 * sim.get('missed_fraction', 0.0):.2f} % of agent-ticks)")
    if sim.get("lost"):
        print(f"  {'agents lost':<31}  {sim['lost']}")
    written = [outcome.workdir / f"{stem}.npz"]
    (out / f"{stem}.summary.json").write_text(json.dumps({"summary": result.summary, "sim": sim}, indent=1,
                                                         default=str) + "\n")
    written.append(out / f"{stem}.summary.json")
    if figures:
        from flockz.model.figures import plot_run

        written.append(plot_run(result, out / f"{stem}.png"))
    if outcome.record is not None:
        check = check_recording(outcome.record, [outcome.sim_stats, *outcome.agent_stats.values()])
        topics = mcaplog.summarize_log(outcome.record).topics
        events = sum(n for t, n in topics.items() if t.endswith("/events"))
        verdict = "nothing lost" if check.lossless else f"MISSING {check.missing}"
        print(f"  {'recording':<31}  {sum(check.recorded.values())} messages on {len(check.recorded)} "
              f"topics (+ {events} presence events), {check.total_published} published: {verdict}")
        written.append(outcome.record)
    print("wrote " + ", ".join(str(w) for w in written))
    return EXIT_OK
