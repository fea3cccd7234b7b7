"""The sim process: the truth of a distributed run, and its clock.

It drives one Rust ``World`` (``flockz._core.Sim``: vehicle dynamics, wind, GPS noise, intruders,
the gain schedule). Per control tick it publishes the schedule's changes, every vehicle's
telemetry, every intruder's track and the clock, and per recorded tick the view's scene and
metrics (from the agents' diagnostics, on a thread of its own); in lockstep it waits for every
agent's command before integrating, in realtime it integrates on the wall clock with the newest
commands. It waits for the agents' liveliness tokens, notices lost ones, answers the run-config
query, and at the end saves the truth as a :class:`flockz.model.batch.RunResult` with the engine's summary.
The protocol (order of messages, resends, presence) is in docs/architecture.md.
"""

from __future__ import annotations

import argparse
import json
import math
import secrets
import threading
import time
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np
import zenoh

from flockz import _core
from flockz.bus import keys, transport, wire
from flockz.bus.messages import (
    clock_message,
    intruder_message,
    params_message,
    status_message,
    telemetry_message,
)
from flockz.bus.runconfig import CLOCKS, ClockMode, RunConfig
from flockz.exitcodes import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK
from flockz.model import options, scene
from flockz.model.batch import RunResult
from flockz.model.scenario import Scenario, ScenarioError
from flockz.runtime.process import (
    RECONNECT_GRACE,
    CountingPublisher,
    Process,
    UsageError,
    add_member_arguments,
    check_swarm,
    cpu_seconds,
    log_line,
    max_rss_kb,
    published_counts,
    write_stats,
)

# --- the run's result, as the batch engine summarises it --------------------------------------


@dataclass
class _Series:
    """The truth of recorded ticks, and the run summary fed tick by tick (the engine's own)."""

    agents: int
    record_every: int
    t_skip: float
    d_col: float
    t: list[float] = field(default_factory=list)
    pos: list[np.ndarray] = field(default_factory=list)
    vel: list[np.ndarray] = field(default_factory=list)
    phi_r: list[np.ndarray] = field(default_factory=list)
    p: list[float] = field(default_factory=list)
    d: list[float] = field(default_factory=list)
    dmin: list[float] = field(default_factory=list)
    milling: list[float] = field(default_factory=list)
    intruder_pos: list[list[float]] = field(default_factory=list)
    intruder_approach: list[int] = field(default_factory=list)
    g_ali: list[float] = field(default_factory=list)
    g_att: list[float] = field(default_factory=list)
    summary: _core.RunSummary = field(init=False)

    def __post_init__(self) -> None:
        self.summary = _core.RunSummary(self.agents, self.t_skip, self.d_col)

    def add(self, sim: _core.Sim, tick: int, now: float, gains: Mapping[str, float]
            ) -> tuple[float, float, float, float]:
        """Account tick ``tick``; returns its metrics (P, D, d_min, milling)."""
        metrics = sim.metrics()
        self.summary.add(now, *metrics)
        if tick % self.record_every:
            return metrics
        pol, disp, dmin, mill = metrics
        pos, vel, phi = sim.truth()
        self.t.append(now)
        self.pos.append(pos)
        self.vel.append(vel)
        self.phi_r.append(phi)
        self.p.append(pol)
        self.d.append(disp)
        self.dmin.append(dmin)
        self.milling.append(mill)
        self.g_ali.append(gains["g_ali"])
        self.g_att.append(gains["g_att"])
        rows, approaches = sim.intruders()
        active = [(r, a) for r, a in zip(rows.tolist(), approaches, strict=True) if r[6] > 0]
        if active:
            self.intruder_pos.append(active[0][0][:3])
            self.intruder_approach.append(int(active[0][1]))
        else:
            self.intruder_pos.append([math.nan] * 3)
            self.intruder_approach.append(-1)
        return metrics

    def arrays(self) -> dict[str, np.ndarray]:
        n = self.agents
        rows = len(self.t)
        return {
            "t": np.array(self.t, dtype=float),
            "pos": np.array(self.pos, dtype=float).reshape(rows, n, 3),
            "vel": np.array(self.vel, dtype=float).reshape(rows, n, 3),
            "phi_r": np.array(self.phi_r, dtype=float).reshape(rows, n),
            "P": np.array(self.p, dtype=float),
            "D": np.array(self.d, dtype=float),
            "dmin": np.array(self.dmin, dtype=float),
            "milling": np.array(self.milling, dtype=float),
            "intruder_pos": np.array(self.intruder_pos, dtype=float).reshape(rows, 3),
            "intruder_approach": np.array(self.intruder_approach, dtype=np.int64),
            "g_ali": np.array(self.g_ali, dtype=float),
            "g_att": np.array(self.g_att, dtype=float),
        }


#: Seconds the view's thread waits for a tick's diagnostics once the sim has moved two ticks on
#: (they are sent right after each command, so in practice they are there long before).
VIEW_WAIT = 2.0


@dataclass
class _ViewTick:
    tick: int
    t: float
    telemetry: list[list[float]]
    intruders: list[list[float]]
    metrics: tuple[float, float, float, float]
    members: frozenset[int]


class _View:
    """The view's channels: a scene and a metrics message per recorded tick (:mod:`flockz.model.scene`).

    The scene of tick j shows the telemetry and intruder tracks of tick j and, for each agent, the
    neighbours of its newest diagnostics of a tick at or before j (those of tick j itself, except
    at the last tick, where nobody decides). The sim holds a recorded tick until every member's
    diagnostics of it are in (:meth:`ready`), so that in lockstep the view is the batch engine's
    (:func:`flockz.logs.runlog.batch_to_mcap` builds the same from arrays).
    """

    def __init__(self, n: int, last_tick: int, arena: scene.ArenaShape | None) -> None:
        self.n = n
        self.last_tick = last_tick
        self.arena = arena
        self.pending: deque[_ViewTick] = deque()
        self.diags: dict[int, dict[int, tuple[list[int], dict[str, dict[str, int]]]]] = {}
        self.newest: dict[int, tuple[int, list[int], dict[str, dict[str, int]]]] = {}
        # The recorded ticks a tail or the susceptibility's window can still reach.
        self.trail: deque[tuple[float, list[list[float]]]] = deque()
        self.window: deque[tuple[float, float]] = deque()

    def hear(self, ident: int, tick: int, neighbours: list[int], links: dict[str, dict[str, int]]) -> None:
        """An agent's diagnostics (under the sim's lock)."""
        self.diags.setdefault(tick, {})[ident] = (neighbours, links)
        if ident not in self.newest or tick >= self.newest[ident][0]:
            self.newest[ident] = (tick, neighbours, links)

    def _decided(self, view: _ViewTick) -> int:
        return min(view.tick, self.last_tick - 1)

    def ready(self, view: _ViewTick, members: set[int]) -> bool:
        """Whether every agent still a member has sent its diagnostics of the tick ``view`` shows."""
        got = self.diags.get(self._decided(view), {})
        return all(i in got for i in view.members & members)

    def frame(self, view: _ViewTick) -> tuple[bytes, bytes]:
        """The encoded scene and metrics of ``view`` (the oldest pending tick)."""
        decided = self._decided(view)
        got = self.diags.get(decided, {})
        neighbours: list[list[int]] = []
        links: list[dict[str, dict[str, int]]] = []
        for i in range(self.n):
            if i in got:
                chosen, counters = got[i]
            elif i in self.newest and self.newest[i][0] <= decided:
                chosen, counters = self.newest[i][1], self.newest[i][2]
            else:
                chosen, counters = [], {}
            neighbours.append(chosen)
            links.append(counters)
        self.trail.append((view.t, [row[:3] for row in view.telemetry]))
        while view.t - self.trail[0][0] > scene.TAIL_SECONDS + 1e-9:
            self.trail.popleft()
        self.window.append((view.t, view.metrics[0]))
        while view.t - self.window[0][0] > scene.CHI_WINDOW + 1e-9:
            self.window.popleft()
        idx = scene.tail_indices([t for t, _ in self.trail], view.t)
        tails = [[self.trail[j][1][i] for j in idx] for i in range(self.n)]
        data = scene.scene_update(view.t, view.telemetry, tails, neighbours, view.intruders, self.arena)
        metrics = scene.metrics_message(view.tick, view.t, self.n, view.metrics, [t for t, _ in self.window],
                                        [p for _, p in self.window], scene.link_totals(links))
        for tick in [k for k in self.diags if k < decided]:
            del self.diags[tick]
        return data, wire.encode_own(metrics)


@dataclass
class SimOutcome:
    """How a sim-node run ended: the exit code and reason, the truth, and the run's figures."""

    code: int
    reason: str
    result: RunResult | None
    stats: dict[str, Any]


# --- the sim node -----------------------------------------------------------------------------


class SimNode:
    """One run of the sim over a Zenoh session (see the module docstring for the protocol)."""

    def __init__(
        self,
        scenario: Scenario,
        seed: int,
        swarm: str,
        session: zenoh.Session,
        *,
        clock: ClockMode = "lockstep",
        rate: float = 1.0,
        wait_timeout: float = 120.0,
        cmd_timeout: float = 10.0,
        resend_after: float = 1.0,
        lost_grace: float = 2.0,
        status_every: float = 0.25,
        stop: threading.Event | None = None,
        quiet: bool = False,
    ) -> None:
        if clock not in CLOCKS:
            raise ValueError(f"clock must be one of {CLOCKS}, not {clock!r}")
        if not (rate > 0 and math.isfinite(rate)):
            raise ValueError(f"rate must be a positive number, not {rate}")
        keys.check_swarm(swarm)
        self.scenario = scenario
        self.seed = int(seed)
        self.swarm = swarm
        self.session = session
        self.clock: ClockMode = clock
        self.rate = float(rate)
        self.wait_timeout = wait_timeout
        self.cmd_timeout = cmd_timeout
        self.resend_after = resend_after
        self.lost_grace = lost_grace
        self.status_every = status_every
        self.stop = stop or threading.Event()
        self.quiet = quiet

        self.sim = _core.Sim(scenario.to_json(), self.seed)
        self.n = self.sim.agents
        self.ticks = self.sim.ticks
        params = json.loads(self.sim.params_json())
        self.params0 = self.sim.params_json()
        self.dt_c = float(params["dt_c"])
        self.v0 = float(params["v0"])
        self.k_intruders = 1 if scenario.intruder is not None else 0
        self.gains = {"g_ali": float(params["g_ali"]), "g_att": float(params["g_att"])}
        self.series = _Series(self.n, scenario.record_every, float(params["t_skip"]), float(params["d_col"]))
        self.config = RunConfig(
            swarm=swarm,
            run_id=secrets.token_hex(8),
            scenario=scenario.name,
            seed=self.seed,
            agents=self.n,
            ticks=self.ticks,
            dt_c=self.dt_c,
            intruders=self.k_intruders,
            clock=clock,
            rate=self.rate,
            params_json=self.params0,
        )

        self.rejections = wire.Rejections()
        self._cond = threading.Condition()
        # Presence: members are the agents of the run (alive, or gone for less than the grace).
        self._alive: set[int] = set()
        self._members: set[int] = set()
        self._gone_since: dict[int, tuple[float, float]] = {}  # since, grace
        self._lost: set[int] = set()
        self._lost_events: list[dict[str, Any]] = []
        # Commands: the newest of each agent, the tick it was for, and who answered this tick.
        self._cmd = np.empty((self.n, 3))
        self._cmd[:] = (0.0, self.v0, 0.0)  # hold course at cruise speed until a first command
        self._cmd_tick = np.full(self.n, -1, dtype=np.int64)
        self._got: set[int] = set()
        self._tick = -1
        self._missed = np.zeros(self.n, dtype=np.int64)
        self._late = 0
        self._duplicates = 0
        self._resends = 0
        self._received = 0
        self._scheduled: dict[str, float] = {}
        self._last_status = -math.inf
        self._start_wall = 0.0
        self._metrics: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

        self._publishers: list[CountingPublisher] = []
        self._tick_walls: list[float] = []
        self._record_every = max(1, int(scenario.record_every))
        self._view = _View(self.n, self.ticks, scene.arena_shape(params))
        self._view_done = False
        self._view_thread = threading.Thread(target=self._serve_views, name="sim-view", daemon=True)

    # -- Zenoh side --

    def _pub(self, key: str, express: bool = False) -> CountingPublisher:
        pub = CountingPublisher(self.session, key, express=express)
        self._publishers.append(pub)
        return pub

    def _declare(self) -> None:
        s = self.swarm
        self._tel_pubs = [self._pub(keys.telemetry_key(s, i)) for i in range(self.n)]
        self._intr_pubs = [self._pub(keys.intruder_key(s, k)) for k in range(self.k_intruders)]
        self._params_pub = self._pub(keys.params_key(s))
        self._clock_pub = self._pub(keys.clock_key(s))
        self._status_pub = self._pub(keys.sim_status_key(s), express=False)
        self._scene_pub = self._pub(keys.scene_key(s))
        self._metrics_pub = self._pub(keys.metrics_key(s))
        self._diag_sub = transport.declare_subscriber(self.session, keys.all_diags_key(s), self._on_diag)
        self._queryable = self.session.declare_queryable(keys.config_key(s), self._on_query)
        self._cmd_sub = transport.declare_subscriber(self.session, keys.all_cmds_key(s), self._on_cmd)
        self._alive_sub = transport.declare_liveliness_subscriber(
            self.session, keys.alive_agent_keys(s), self._on_alive, history=True
        )
        self._token = transport.declare_token(self.session, keys.alive_sim_key(s))

    def _undeclare(self) -> None:
        for entity in (self._cmd_sub, self._diag_sub, self._alive_sub, self._queryable, self._token):
            try:
                entity.undeclare()
            except zenoh.ZError:
                pass
        for pub in self._publishers:
            try:
                pub.undeclare()
            except zenoh.ZError:
                pass

    def _on_query(self, query: zenoh.Query) -> None:
        query.reply(keys.config_key(self.swarm), self.config.to_bytes())

    def _on_alive(self, sample: zenoh.Sample) -> None:
        parsed = self.rejections.parse_key("alive", str(sample.key_expr))
        if parsed is None:
            return
        ident = parsed.id
        if parsed.kind != keys.ALIVE_AGENT or ident is None or ident >= self.n:
            self.rejections.add("alive", "range")
            return
        with self._cond:
            if sample.kind == zenoh.SampleKind.PUT:
                self._alive.add(ident)
                self._gone_since.pop(ident, None)
                if ident not in self._members:
                    self._members.add(ident)
                    if ident in self._lost:
                        self._lost.discard(ident)
                        self._note(f"agent {ident} is back", ident, "back")
            else:
                self._alive.discard(ident)
                if ident in self._members:
                    self._gone_since[ident] = (time.monotonic(), self.lost_grace)
            self._cond.notify_all()

    def _on_cmd(self, sample: zenoh.Sample) -> None:
        msg = self.rejections.decode_on_key("cmd", str(sample.key_expr), sample.payload.to_bytes(),
                                            n_agents=self.n)
        if msg is None:
            return
        ident, tick = msg["id"], msg["tick"]
        if msg["t"] != tick * self.dt_c:
            self.rejections.add("cmd", "inconsistent_time")
            return
        with self._cond:
            if tick != self._tick:
                if tick < self._tick:
                    self._late += 1
                self.rejections.add("cmd", "stale_tick" if tick < self._tick else "future_tick")
                return
            if ident in self._got:
                self._duplicates += 1
                self.rejections.add("cmd", "duplicate")
                return
            self._received += 1
            self._cmd[ident, 0] = msg["omega"]
            self._cmd[ident, 1] = msg["v_cmd"]
            self._cmd[ident, 2] = msg["vz_cmd"]
            self._cmd_tick[ident] = tick
            self._got.add(ident)
            if self.clock == "lockstep" and self._members <= self._got:
                self._cond.notify_all()

    def _on_diag(self, sample: zenoh.Sample) -> None:
        msg = self.rejections.decode_on_key("diag", str(sample.key_expr), sample.payload.to_bytes(),
                                            n_agents=self.n)
        if msg is None:
            return
        with self._cond:
            self._view.hear(msg["id"], msg["tick"], msg["neighbours"], msg["links"])
            self._cond.notify_all()

    # -- the view --

    def _hold_view(self, k: int, t: float, msgs: Mapping[str, Any]) -> None:
        if k % self._record_every == 0:
            with self._cond:
                self._view.pending.append(_ViewTick(k, t, msgs["tel_rows"], msgs["intr_rows"], self._metrics,
                                                    frozenset(self._members)))
                self._cond.notify_all()

    def _serve_views(self) -> None:
        """The view's thread: publish each held tick once its diagnostics are in (off the sim's
        path: the sim never waits for it), or once the sim is two ticks on and ``VIEW_WAIT`` has
        passed (then with each agent's newest), and the rest when the run is over."""
        overdue: float | None = None
        while True:
            with self._cond:
                while True:
                    pending = self._view.pending
                    if not pending:
                        if self._view_done:
                            return
                        self._cond.wait(0.2)
                        continue
                    view = pending[0]
                    if self._view.ready(view, self._members) or self.stop.is_set():
                        break
                    if self._tick >= view.tick + 2 or self._view_done:
                        now = time.monotonic()
                        overdue = now + (0.0 if self.clock == "realtime" else VIEW_WAIT) \
                            if overdue is None else overdue
                        if now >= overdue:
                            break
                    self._cond.wait(0.05)
                overdue = None
                pending.popleft()
                data, metrics = self._view.frame(view)
            self._scene_pub.put(data)
            self._metrics_pub.put(metrics)

    def _finish_views(self, timeout: float) -> None:
        with self._cond:
            self._view_done = True
            self._cond.notify_all()
        self._view_thread.join(timeout)

    # -- presence --

    def _note(self, text: str, ident: int, kind: str) -> None:
        self._lost_events.append({"tick": max(self._tick, 0), "agent": ident, "event": kind})
        if not self.quiet:
            log_line("sim", f"t = {max(self._tick, 0) * self.dt_c:.1f} s: {text}")

    def _declare_lost(self, now: float) -> float:
        """Members gone for longer than their grace become lost; returns the next such deadline.

        Not while the sim itself is cut off from the network: then every token looks gone, and
        the agents are waited for until the link is back, and then for ``RECONNECT_GRACE`` more
        (each client finds the restarted router on its own retry schedule).
        """
        next_deadline = math.inf
        if self._gone_since and not transport.is_connected(self.session):
            for ident in self._gone_since:
                self._gone_since[ident] = (now, max(self.lost_grace, RECONNECT_GRACE))
            return now + self.lost_grace
        for ident, (since, grace) in list(self._gone_since.items()):
            if now - since >= grace:
                del self._gone_since[ident]
                self._members.discard(ident)
                self._lost.add(ident)
                self._note(f"agent {ident} lost (its token went away)", ident, "lost")
            else:
                next_deadline = min(next_deadline, since + grace)
        return next_deadline

    def _wait_for_agents(self) -> bool:
        deadline = time.monotonic() + self.wait_timeout
        expected = set(range(self.n))
        next_status = 0.0
        with self._cond:
            while not expected <= self._alive:
                now = time.monotonic()
                if self.stop.is_set() or now >= deadline:
                    return False
                if now >= next_status:
                    self._cond.release()
                    try:
                        self._publish_status(0, "waiting", force=True)
                    finally:
                        self._cond.acquire()
                    next_status = now + 1.0
                self._cond.wait(min(0.2, deadline - now, max(0.0, next_status - now)))
            self._members = set(expected)
            self._gone_since.clear()
        return True

    # -- publishing a tick --

    def _tick_messages(self, k: int, t: float, changes: Mapping[str, float]) -> dict[str, Any]:
        tel = self.sim.telemetry().tolist()
        out: dict[str, Any] = {"tel": [wire.encode_own(telemetry_message(i, k, t, row))
                                       for i, row in enumerate(tel)], "tel_rows": tel, "intr_rows": []}
        if self.k_intruders:
            rows, _ = self.sim.intruders()
            out["intr_rows"] = rows.tolist()
            out["intr"] = [wire.encode_own(intruder_message(j, k, t, row))
                           for j, row in enumerate(out["intr_rows"])]
        else:
            out["intr"] = []
        out["params"] = wire.encode("Params", params_message(k, t, changes)) if changes else None
        return out

    def _clock_bytes(self, k: int, t: float) -> bytes:
        with self._cond:
            alive = sorted(self._members)
        return wire.encode_own(clock_message(k, t, self.clock, self.dt_c, alive, self._scheduled,
                                             self.k_intruders))

    def _publish_tick(self, k: int, t: float, msgs: Mapping[str, Any], clock: bytes,
                      only: set[int] | None = None) -> None:
        if msgs["params"] is not None and only is None:
            self._params_pub.put(msgs["params"])
        for i, data in enumerate(msgs["tel"]):
            if only is None or i in only:
                self._tel_pubs[i].put(data)
        for j, data in enumerate(msgs["intr"]):
            self._intr_pubs[j].put(data)
        self._clock_pub.put(clock)

    def _publish_status(self, k: int, state: str, force: bool = False) -> None:
        now = time.monotonic()
        if not force and now - self._last_status < self.status_every:
            return
        self._last_status = now
        with self._cond:
            alive, lost = sorted(self._alive & self._members), sorted(self._lost)
        elapsed = now - self._start_wall if self._start_wall else 0.0
        rtf = k * self.dt_c / elapsed if elapsed > 0 else 0.0
        t = k * self.dt_c
        self._status_pub.put(wire.encode("SimStatus", status_message(k, t, alive, lost, self._metrics, rtf,
                                                                     state)))

    # -- the run --

    def _begin_tick(self, k: int) -> tuple[float, dict[str, Any]]:
        changes = dict(self.sim.apply_schedule())
        t = self.sim.time
        self._scheduled.update(changes)
        for name in ("g_ali", "g_att"):
            if name in changes:
                self.gains[name] = changes[name]
        self._metrics = self.series.add(self.sim, k, t, self.gains)
        with self._cond:
            self._tick = k
            self._got = set()
        return t, self._tick_messages(k, t, changes)

    def _wait_lockstep(self, k: int, t: float, msgs: Mapping[str, Any], clock: bytes) -> None:
        start = time.monotonic()
        next_resend = start + self.resend_after
        give_up = start + self.cmd_timeout
        with self._cond:
            while True:
                now = time.monotonic()
                next_lost = self._declare_lost(now)
                missing = self._members - self._got
                if not missing or self.stop.is_set():
                    return
                if now >= give_up:
                    for ident in missing:
                        self._missed[ident] += 1
                    if not self.quiet:
                        log_line("sim", f"tick {k}: no command from {sorted(missing)} within "
                                 f"{self.cmd_timeout:g} s, their last one is reused")
                    return
                if now >= next_resend and not transport.is_connected(self.session):
                    # Cut off: asking again is pointless, and the wait does not count.
                    give_up = max(give_up, now + self.cmd_timeout)
                    next_resend = now + self.resend_after
                    continue
                if now >= next_resend:
                    self._resends += 1
                    self._cond.release()
                    try:
                        self._publish_tick(k, t, msgs, self._clock_bytes(k, t), only=missing)
                    finally:
                        self._cond.acquire()
                    next_resend = time.monotonic() + self.resend_after
                    continue
                self._cond.wait(max(0.0, min(give_up, next_resend, next_lost, now + 0.2) - now))

    def _realtime_step_due(self, k: int) -> None:
        with self._cond:
            self._declare_lost(time.monotonic())
            for ident in self._members:
                if self._cmd_tick[ident] != k:
                    self._missed[ident] += 1

    def run(self) -> SimOutcome:
        """Serve the config, wait for the agents, fly the scenario; never raises on bad input."""
        self._declare()
        wall0 = time.monotonic()
        try:
            if not self.quiet:
                log_line("sim", f"swarm {self.swarm}: {self.scenario.name}, N = {self.n}, "
                         f"{self.ticks} ticks, {self.clock} clock, waiting for the agents")
            if not self._wait_for_agents():
                with self._cond:
                    absent = sorted(set(range(self.n)) - self._alive)
                reason = ("interrupted while waiting for the agents" if self.stop.is_set() else
                          f"agents {absent} did not come up within {self.wait_timeout:g} s")
                self._publish_status(0, "failed", force=True)
                return self._outcome(EXIT_INTERRUPTED if self.stop.is_set() else EXIT_FAILED, reason,
                                     None, wall0)
            self._start_wall = time.monotonic()
            self._view_thread.start()
            try:
                completed = self._fly()
            finally:
                self._finish_views(VIEW_WAIT + 5.0)
            if not completed:
                self._publish_status(max(self._tick, 0), "failed", force=True)
                return self._outcome(EXIT_INTERRUPTED, f"interrupted at tick {self._tick}", None, wall0)
            result = RunResult(
                scenario=self.scenario,
                seed=self.seed,
                summary=self.series.summary.finish(self.scenario.duration, self.seed, self.gains["g_ali"],
                                                   self.gains["g_att"]),
                series=self.series.arrays(),
            )
            self._publish_status(self.ticks, "done", force=True)
            return self._outcome(EXIT_OK, "done", result, wall0)
        finally:
            self._undeclare()

    def _fly(self) -> bool:
        period = self.dt_c / self.rate
        for k in range(self.ticks + 1):
            if self.stop.is_set():
                return False
            if self.clock == "realtime":
                due = self._start_wall + k * period
                delay = due - time.monotonic()
                if delay > 0 and self.stop.wait(delay):
                    return False
                if k > 0:
                    self._realtime_step_due(k - 1)
                    self.sim.step(self._cmd)
            t, msgs = self._begin_tick(k)
            self._hold_view(k, t, msgs)
            if k == self.ticks:
                # The final state is published for the log; nobody answers it (no decision at the
                # last tick, as in the batch engine).
                for i, data in enumerate(msgs["tel"]):
                    self._tel_pubs[i].put(data)
                for j, data in enumerate(msgs["intr"]):
                    self._intr_pubs[j].put(data)
                if msgs["params"] is not None:
                    self._params_pub.put(msgs["params"])
                return True
            clock = self._clock_bytes(k, t)
            self._publish_tick(k, t, msgs, clock)
            self._publish_status(k, "running", force=(k == 0))
            if self.clock == "lockstep":
                self._wait_lockstep(k, t, msgs, clock)
                self._tick_walls.append(time.monotonic())
                if self.stop.is_set():
                    return False
                self.sim.step(self._cmd)
        return True

    def _outcome(self, code: int, reason: str, result: RunResult | None, wall0: float) -> SimOutcome:
        wall = time.monotonic() - wall0
        flown = (time.monotonic() - self._start_wall) if self._start_wall else 0.0
        with self._cond:
            members = sorted(self._members)
            lost = sorted(self._lost)
        agent_ticks = max(1, self.ticks * self.n)
        stats = {
            "role": "sim",
            "swarm": self.swarm,
            "run_id": self.config.run_id,
            "scenario": self.scenario.name,
            "seed": self.seed,
            "clock": self.clock,
            "agents": self.n,
            "ticks": self.ticks,
            "code": code,
            "reason": reason,
            "wall_s": wall,
            "flight_wall_s": flown,
            "sim_s": self.ticks * self.dt_c,
            "rtf": self.ticks * self.dt_c / flown if flown > 0 and code == EXIT_OK else 0.0,
            "members": members,
            "lost": lost,
            "presence": self._lost_events,
            "missed": {str(i): int(m) for i, m in enumerate(self._missed) if m},
            "missed_total": int(self._missed.sum()),
            "missed_fraction": float(self._missed.sum()) / agent_ticks,
            "late_commands": self._late,
            "duplicate_commands": self._duplicates,
            "commands_received": self._received,
            "resends": self._resends,
            "published": published_counts(self._publishers),
            "rejections": self.rejections.as_dict(),
            "max_rss_kb": max_rss_kb(),
            "cpu_s": cpu_seconds(),
            "tick_ms": _tick_profile(self._start_wall, self._tick_walls),
        }
        return SimOutcome(code, reason, result, stats)


def _tick_profile(start: float, walls: Sequence[float]) -> dict[str, float]:
    """Wall time per lockstep tick (ms): the first ten, and the median and p99 of the rest."""
    if not walls:
        return {}
    d = np.diff(np.asarray([start, *walls])) * 1000.0
    rest = d[10:] if d.size > 10 else d
    return {"first_10": float(d[:10].sum()), "median": float(np.median(rest)),
            "p99": float(np.percentile(rest, 99)), "max": float(d.max())}


# --- the process ------------------------------------------------------------------------------

HELP: Final = "run the sim of a swarm: dynamics, wind, GPS, intruders, schedule, clock"
DESCRIPTION: Final = ("The sim node: waits for the agents (liveliness), then flies the scenario "
                      "with the lockstep or realtime clock, and notices lost agents.")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``flockz sim-node``."""
    options.add_scenario_options(p, "demo", seed=True)
    p.add_argument("--clock", choices=CLOCKS, default="lockstep", help="lockstep (default) or realtime")
    p.add_argument("--rate", type=float, default=1.0,
                   help="realtime only: sim seconds per wall second (default 1)")
    p.add_argument("--wait", type=float, default=120.0, help="seconds to wait for the agents (default 120)")
    p.add_argument("--cmd-timeout", type=float, default=10.0,
                   help="lockstep: seconds before a missing command is reused (default 10)")
    p.add_argument("--resend-after", type=float, default=1.0,
                   help="lockstep: seconds before an unanswered tick is published again (default 1)")
    p.add_argument("--lost-grace", type=float, default=2.0,
                   help="seconds an agent's token may be gone before it is lost (default 2)")
    p.add_argument("--result", metavar="NPZ", help="write the truth and summary here (RunResult.save)")
    add_member_arguments(p, "the run's figures (messages, misses)")


class SimProcess(Process):
    """``flockz sim-node``: run the sim until the scenario ends (0) or fails."""

    role = "sim"

    def check(self) -> None:
        try:
            self.scenario = options.scenario_from_args(self.args)
        except ScenarioError as exc:
            raise UsageError(str(exc)) from None
        check_swarm(self.args.swarm)

    def serve(self, session: zenoh.Session, stop: threading.Event) -> int:
        a = self.args
        node = SimNode(self.scenario, a.seed, a.swarm, session, clock=a.clock, rate=a.rate,
                       wait_timeout=a.wait, cmd_timeout=a.cmd_timeout, resend_after=a.resend_after,
                       lost_grace=a.lost_grace, stop=stop, quiet=a.quiet)
        transport.freeze_heap()
        outcome = node.run()
        if outcome.result is not None and a.result:
            outcome.result.save(a.result)
        write_stats(a.stats, outcome.stats)
        if not a.quiet or outcome.code != EXIT_OK:
            s = outcome.stats
            self.log(f"{outcome.reason}: {s['ticks']} ticks in {s['flight_wall_s']:.2f} s "
                     f"({s['rtf']:.1f}x real time), missed commands {s['missed_total']}, lost {s['lost']}")
        return outcome.code


def main(args: argparse.Namespace) -> int:
    """``flockz sim-node``."""
    return SimProcess(args).main()
