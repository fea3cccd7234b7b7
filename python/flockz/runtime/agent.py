"""The agent process: one drone's onboard brain, as transport glue around the Rust decision.

It holds one ``flockz._core.Agent`` (the link-model receiver and the decision function of paper
eqs. 13-20) and feeds it from Zenoh: its own vehicle's telemetry, the peers' state broadcasts,
the intruders' tracks, the gain schedule and the clock; it publishes its state broadcast, its
command and its diagnostics (chosen neighbours, influences, per-link delivered / dropped / late
counts). It asks the sim for the run config, so it needs only the swarm name and its id. In
lockstep it answers each tick with exactly what the batch engine's agent would; in realtime it
ticks on its own timer. Every message is decoded strictly, bad ones counted and dropped. The
tick protocol, the admission rules and the latency design are in docs/architecture.md.
"""

from __future__ import annotations

import argparse
import math
import threading
import time
from collections.abc import Mapping
from typing import Any, Final, Protocol

import numpy as np
import zenoh

from flockz import _core
from flockz.bus import keys, transport, wire
from flockz.bus.messages import command_message, state_message
from flockz.bus.runconfig import RunConfig
from flockz.exitcodes import EXIT_FAILED, EXIT_INTERRUPTED, EXIT_OK, EXIT_SIM_LOST, EXIT_USAGE
from flockz.runtime.process import (
    RECONNECT_GRACE,
    CountingPublisher,
    Process,
    add_member_arguments,
    check_swarm,
    cpu_seconds,
    fetch_config,
    log_line,
    max_rss_kb,
    published_counts,
    write_stats,
)

_VERDICTS = ("delivered", "pending", "lost", "out_of_range", "ignored")


#: Bin edges (ms) of the latency histograms, about 5 % wide: several processes' histograms add up
#: to the swarm's, whose percentiles are then known to that precision.
LATENCY_EDGES_MS: Final = np.geomspace(1e-3, 1e5, 401)


def latency_summary(samples_ns: list[int]) -> dict[str, Any]:
    """Count, percentiles (ms) and histogram of delivery latencies given in ns (sender's stamp to
    arrival; on one machine both read the same clock)."""
    if not samples_ns:
        return {"count": 0}
    arr = np.asarray(samples_ns, dtype=float) / 1e6
    p50, p90, p99 = np.percentile(arr, [50, 90, 99])
    counts, _ = np.histogram(np.clip(arr, LATENCY_EDGES_MS[0], LATENCY_EDGES_MS[-1]), LATENCY_EDGES_MS)
    return {"count": int(arr.size), "p50_ms": float(p50), "p90_ms": float(p90), "p99_ms": float(p99),
            "max_ms": float(arr.max()), "mean_ms": float(arr.mean()), "histogram": counts.tolist()}


def default_phase(ident: int) -> float:
    """The fraction of a control period after its telemetry at which realtime agent ``ident``
    ticks: the golden-ratio sequence spreads any number of ids evenly over [0.05, 0.8) of a
    period, which leaves a command time to reach the sim before it integrates."""
    return 0.05 + 0.75 * ((ident * 0.6180339887498949) % 1.0)


class _Declared(Protocol):
    """What the agent declares on its session: a token, a subscriber, a publisher."""

    def undeclare(self) -> None: ...


class LatencyStats:
    """Delivery latencies of a long run in bounded memory: samples are folded into the
    histogram of :data:`LATENCY_EDGES_MS` in batches; count, mean and max stay exact."""

    _BATCH = 8192

    def __init__(self) -> None:
        self._pending: list[int] = []
        self._counts = np.zeros(len(LATENCY_EDGES_MS) - 1, dtype=np.int64)
        self._n = 0
        self._sum_ms = 0.0
        self._max_ms = -math.inf

    def add(self, ns: int) -> None:
        self._pending.append(ns)
        if len(self._pending) >= self._BATCH:
            self._fold()

    def _fold(self) -> None:
        if not self._pending:
            return
        arr = np.asarray(self._pending, dtype=float) / 1e6
        self._pending.clear()
        counts, _ = np.histogram(np.clip(arr, LATENCY_EDGES_MS[0], LATENCY_EDGES_MS[-1]), LATENCY_EDGES_MS)
        self._counts += counts
        self._n += arr.size
        self._sum_ms += float(arr.sum())
        self._max_ms = max(self._max_ms, float(arr.max()))

    def summary(self) -> dict[str, Any]:
        """Like :func:`latency_summary`, percentiles to the histogram's precision."""
        self._fold()
        if not self._n:
            return {"count": 0}
        hist = [self._counts.tolist()]
        return {"count": self._n, "p50_ms": pooled_percentile(hist, 50),
                "p90_ms": pooled_percentile(hist, 90), "p99_ms": pooled_percentile(hist, 99),
                "max_ms": self._max_ms, "mean_ms": self._sum_ms / self._n, "histogram": hist[0]}


def pooled_percentile(histograms: list[list[int]], q: float) -> float:
    """The ``q``-th percentile (ms) of several processes' latencies from their histograms (the
    upper edge of the bin it falls in)."""
    total = np.sum(np.asarray(histograms, dtype=np.int64), axis=0)
    if total.sum() == 0:
        return math.nan
    cum = np.cumsum(total)
    index = int(np.searchsorted(cum, q / 100.0 * cum[-1]))
    return float(LATENCY_EDGES_MS[min(index + 1, len(LATENCY_EDGES_MS) - 1)])


class _Peer:
    """One peer broadcast, decoded: its row is ``[x, y, z, vx, vy, vz, phi_r]``."""

    __slots__ = ("id", "seq", "tick", "t", "row")

    def __init__(self, ident: int, seq: int, tick: int, t: float, row: np.ndarray) -> None:
        self.id = ident
        self.seq = seq
        self.tick = tick
        self.t = t
        self.row = row

    @classmethod
    def from_message(cls, msg: Mapping[str, Any]) -> _Peer:
        return cls(msg["id"], msg["seq"], msg["tick"], msg["t"],
                   np.array([*msg["pos"], *msg["vel"], msg["phi_r"]]))


class AgentNode:
    """Agent ``ident`` of a run (see the module docstring for the protocol)."""

    def __init__(
        self,
        ident: int,
        config: RunConfig,
        session: zenoh.Session,
        *,
        peer_timeout: float = 5.0,
        lost_grace: float = 2.0,
        sim_grace: float = 10.0,
        clock_timeout: float = 120.0,
        diag_every: int = 1,
        phase: float | None = None,
        stop: threading.Event | None = None,
        quiet: bool = False,
    ) -> None:
        if not 0 <= ident < config.agents:
            raise ValueError(f"agent id {ident} is not in [0, {config.agents})")
        self.id = ident
        self.config = config
        self.session = session
        self.n = config.agents
        self.dt_c = config.dt_c
        self.lockstep = config.clock == "lockstep"
        self.period = config.dt_c / config.rate
        self.peer_timeout = peer_timeout
        self.lost_grace = lost_grace
        self.sim_grace = sim_grace
        self.clock_timeout = clock_timeout
        self.diag_every = max(1, diag_every)
        self.phase = phase if phase is not None else default_phase(ident)
        self.stop = stop or threading.Event()
        self.quiet = quiet
        self.brain = _core.Agent(ident, config.seed, config.params_json,
                                 config.agents, config.ticks, config.dt_c)

        self._lock = threading.Lock()
        self._done = threading.Event()
        self._code = EXIT_OK
        self._reason = ""
        self.rejections = wire.Rejections()
        # Lockstep: inputs by tick, the tick being answered, the last tick answered.
        self._clocks: dict[int, dict[str, Any]] = {}
        self._tels: dict[int, tuple[float, np.ndarray]] = {}
        self._intrs: dict[int, dict[int, dict[str, Any]]] = {}
        self._buffered: dict[int, list[_Peer]] = {}
        self._k = -1
        self._answered = -1
        self._broadcast_tick = -1
        self._expect: set[int] = set()
        self._offered: set[int] = set()
        self._wait_since = 0.0
        self._force = False
        self._my_row: np.ndarray | None = None
        self._my_t = 0.0
        self._sent_state: bytes | None = None
        self._sent_cmd: bytes | None = None
        # Realtime: the newest telemetry (tick, t, row, arrival), intruders and the timer.
        self._rt_tel: tuple[int, float, np.ndarray, float] | None = None
        self._rt_pos: tuple[float, float, float] | None = None  # _rt_tel's position, as the brain takes it
        self._rt_intr: dict[int, dict[str, Any]] = {}
        self._rt_params_tick = -1
        self._rt_wake = threading.Condition(self._lock)
        self._rt_next: float | None = None
        # Presence.
        self._peer_gone: dict[int, float] = {}
        self._peers_lost: set[int] = set()
        self._sim_seen = False
        self._sim_gone_since: float | None = None
        self._last_clock: float | None = None
        # Figures.
        self._latency = LatencyStats()
        self._count_lock = threading.Lock()
        self._verdicts = dict.fromkeys(_VERDICTS, 0)
        self._received: dict[str, int] = {}
        self._answers = 0
        self._peer_timeouts = 0
        self._abandoned = 0
        self._republished = 0
        self._late_states = 0
        self._skipped = 0
        self._bad_params = 0
        self._publishers: list[CountingPublisher] = []

    # -- Zenoh side --

    def _declare(self) -> None:
        s, me = self.config.swarm, self.id
        self._state_pub = CountingPublisher(self.session, keys.state_key(s, me), express=False)
        self._cmd_pub = CountingPublisher(self.session, keys.cmd_key(s, me), express=False)
        self._diag_pub = CountingPublisher(self.session, keys.diag_key(s, me), express=False)
        self._publishers = [self._state_pub, self._cmd_pub, self._diag_pub]
        sub = transport.declare_subscriber
        self._subs = [
            sub(self.session, keys.telemetry_key(s, me), self._on_telemetry),
            # Realtime: peers' broadcasts are handled on Zenoh's network thread as they are
            # read, without the hop to a Python thread of their own (the delivery latency).
            sub(self.session, keys.all_states_key(s), self._on_state, remote_only=True,
                direct=not self.lockstep),
            sub(self.session, keys.all_intruders_key(s), self._on_intruder),
            sub(self.session, keys.params_key(s), self._on_params),
            sub(self.session, keys.clock_key(s), self._on_clock),
            sub(self.session, keys.sim_status_key(s), self._on_status),
            transport.declare_liveliness_subscriber(self.session, keys.alive_keys(s), self._on_alive),
        ]
        # Declared last: once the sim sees the token, the subscriptions above exist.
        self._token = transport.declare_token(self.session, keys.alive_agent_key(s, me))

    def _undeclare(self) -> None:
        entities: list[_Declared] = [self._token, *self._subs, *self._publishers]
        for entity in entities:
            try:
                entity.undeclare()
            except zenoh.ZError:
                pass

    def _count(self, kind: str) -> None:
        with self._count_lock:
            self._received[kind] = self._received.get(kind, 0) + 1

    def _decode(self, kind: str, sample: zenoh.Sample, **limits: int) -> dict[str, Any] | None:
        """Decode a sample on a flockz key, checking its time; None (counted) if invalid."""
        return self._decode_payload(kind, str(sample.key_expr), sample.payload.to_bytes(), **limits)

    def _decode_payload(self, kind: str, key: str, data: bytes, **limits: int) -> dict[str, Any] | None:
        msg = self.rejections.decode_on_key(kind, key, data, **limits)
        return msg if msg is not None and self._timely(kind, msg["tick"], msg["t"]) else None

    def _timely(self, kind: str, tick: int, t: float) -> bool:
        """Whether a valid message's tick and time belong to this run (counted either way)."""
        refusal = self.brain.timely(tick, t)  # the inbox's rule (inbox.rs), for every kind
        if refusal is not None:
            self.rejections.add(kind, refusal)
            return False
        self._count(kind)
        return True

    # -- callbacks (Zenoh threads) --

    def _on_telemetry(self, sample: zenoh.Sample) -> None:
        msg = self._decode(keys.TELEMETRY, sample, n_agents=self.n)
        if msg is None:
            return
        tick, t = msg["tick"], msg["t"]
        row = np.array([*msg["pos"], *msg["vel"], msg["phi_r"]])
        with self._lock:
            if self.lockstep:
                if tick <= self._answered or tick in self._tels:
                    self.rejections.add(keys.TELEMETRY, "stale_tick")
                    return
                if tick < self.config.ticks:
                    self._tels[tick] = (t, row)
                    self._progress()
                return
            if self._rt_tel is not None and tick <= self._rt_tel[0]:
                self.rejections.add(keys.TELEMETRY, "stale_tick")
                return
            arrival = time.monotonic()
            self._rt_tel = (tick, t, row, arrival)
            self._rt_pos = tuple(msg["pos"])
            if tick < self.config.ticks:
                self._rt_next = arrival + self.phase * self.period
                self._rt_wake.notify_all()

    def _on_clock(self, sample: zenoh.Sample) -> None:
        msg = self._decode(keys.CLOCK, sample, n_agents=self.n)
        if msg is None:
            return
        if msg["mode"] != self.config.clock or msg["dt_c"] != self.dt_c:
            self.rejections.add(keys.CLOCK, "wrong_run")
            return
        tick = msg["tick"]
        with self._lock:
            self._last_clock = time.monotonic()
            if not self.lockstep:
                self._apply_params(msg.get("params", {}))
                return
            if tick == self._answered:
                # The sim asks again: something it needed from this tick went missing.
                self._republish()
                return
            if tick < self._k or tick < self._answered:
                self.rejections.add(keys.CLOCK, "stale_tick")
                return
            if tick == self._k:
                if self._broadcast_tick == tick and self._sent_state is not None:
                    self._state_pub.put(self._sent_state)
                    self._republished += 1
                return
            if self._k > self._answered:
                self._abandoned += 1  # the sim moved on without this agent's answer
            self._k = tick
            self._clocks[tick] = msg
            self._progress()

    def _on_intruder(self, sample: zenoh.Sample) -> None:
        msg = self._decode(keys.INTRUDER, sample, n_intruders=self.config.intruders)
        if msg is None:
            return
        with self._lock:
            if self.lockstep:
                if msg["tick"] <= self._answered:
                    self.rejections.add(keys.INTRUDER, "stale_tick")
                    return
                self._intrs.setdefault(msg["tick"], {})[msg["k"]] = msg
                self._progress()
            else:
                old = self._rt_intr.get(msg["k"])
                if old is None or msg["tick"] > old["tick"]:
                    self._rt_intr[msg["k"]] = msg

    def _on_params(self, sample: zenoh.Sample) -> None:
        msg = self._decode(keys.PARAMS, sample)
        if msg is None or self.lockstep:
            # In lockstep the clock of each tick carries the values in force: nothing to do.
            return
        with self._lock:
            if msg["tick"] <= self._rt_params_tick:
                self.rejections.add(keys.PARAMS, "stale_tick")
                return
            self._rt_params_tick = msg["tick"]
            self._apply_params(msg["values"])

    def _on_state(self, sample: zenoh.Sample) -> None:
        # The hot path: N - 1 of these per broadcast period. In realtime it runs on Zenoh's
        # network thread (see _declare), so it never waits for anything but the lock, which no
        # thread holds across a Zenoh call there.
        recv_ns = time.time_ns()
        key, data = str(sample.key_expr), sample.payload.to_bytes()
        sent_ns = transport.sample_time_ns(sample)
        if not self.lockstep and self._hear_realtime(key, data, recv_ns, sent_ns):
            return
        fast = None if not self.lockstep else _core.decode_state(key, data, self.n)
        if fast is not None:
            peer = _Peer(*fast)
            if not self._timely(keys.STATE, peer.tick, peer.t):
                return
        else:
            # Not vouched for by the fast reader: the strict decoder decides and names why.
            msg = self._decode_payload(keys.STATE, key, data, n_agents=self.n)
            if msg is None:
                return
            peer = _Peer.from_message(msg)
        if peer.id == self.id:
            return  # another session speaking for this agent; its own are filtered by Zenoh
        with self._lock:
            if not self.brain.accept_seq(peer.id, peer.seq):
                self.rejections.add(keys.STATE, "replayed_seq")
                return
            if sent_ns is not None:
                self._latency.add(recv_ns - sent_ns)
            if not self.lockstep:
                self._offer_realtime(peer)
                return
            if peer.tick > self._k or (peer.tick == self._k and self._broadcast_tick != self._k):
                self._buffered.setdefault(peer.tick, []).append(peer)
                return
            if peer.tick < self._k:
                self._late_states += 1
            self._offer(peer)
            self._progress()

    def _hear_realtime(self, key: str, data: bytes, recv_ns: int, sent_ns: int | None) -> bool:
        """The realtime receive path in one call into the brain (read, admit, offer: the steps
        of the path below, without building a message in Python); False if its fast reader did
        not vouch for the payload."""
        with self._lock:
            tel = self._rt_tel
            now = 0.0 if tel is None else tel[1] + (time.monotonic() - tel[3]) * self.config.rate
            outcome = self.brain.hear_state(key, data, self._rt_pos, now)
            if outcome is None:
                return False
            admitted = outcome in _VERDICTS or outcome == "not_flying"
            if outcome in _VERDICTS:
                self._verdicts[outcome] += 1
            if admitted and sent_ns is not None:
                self._latency.add(recv_ns - sent_ns)
        if outcome in ("tick_range", "inconsistent_time"):
            self.rejections.add(keys.STATE, outcome)
            return True
        self._count(keys.STATE)
        if outcome == "replayed_seq":
            self.rejections.add(keys.STATE, outcome)
        return True

    def _on_status(self, sample: zenoh.Sample) -> None:
        msg = self.rejections.decode(keys.SIM_STATUS, "SimStatus", sample.payload.to_bytes(), n_agents=self.n)
        if msg is None:
            return
        self._count(keys.SIM_STATUS)
        if msg["state"] in ("done", "failed"):
            with self._lock:
                self._finish(EXIT_OK if msg["state"] == "done" else EXIT_SIM_LOST, f"sim {msg['state']}")

    def _on_alive(self, sample: zenoh.Sample) -> None:
        parsed = self.rejections.parse_key("alive", str(sample.key_expr))
        if parsed is None:
            return
        put = sample.kind == zenoh.SampleKind.PUT
        now = time.monotonic()
        with self._lock:
            if parsed.kind == keys.ALIVE_SIM:
                self._sim_seen = self._sim_seen or put
                self._sim_gone_since = None if put else now
            elif parsed.kind == keys.ALIVE_AGENT and parsed.id is not None and parsed.id < self.n:
                if put:
                    self._peer_gone.pop(parsed.id, None)
                    self._peers_lost.discard(parsed.id)
                elif parsed.id != self.id:
                    self._peer_gone[parsed.id] = now

    # -- the model (called with the lock held) --

    def _apply_params(self, values: Mapping[str, float]) -> None:
        for name, value in values.items():
            try:
                self.brain.set_param(name, value)
            except ValueError:
                self._bad_params += 1
                self.rejections.add(keys.PARAMS, "bad_param")

    def _broadcast(self, tick: int, t: float, row: np.ndarray) -> bool:
        state = self._state_payload(tick, t, row)
        if state is not None:
            self._state_pub.put(state)
        return state is not None

    def _state_payload(self, tick: int, t: float, row: np.ndarray) -> bytes | None:
        """The tick's state broadcast, or None if it is not a broadcast tick."""
        seq = self.brain.broadcast(tick, t, row)
        if seq is None:
            self._sent_state = None
            return None
        self._sent_state = wire.encode_own(state_message(self.id, seq, tick, t, row.tolist()))
        return self._sent_state

    def _offer(self, peer: _Peer) -> None:
        assert self._my_row is not None
        verdict = self.brain.receive(peer.id, peer.seq, peer.tick, peer.t, peer.row, self._my_row[:3],
                                     self._my_t)
        self._verdicts[verdict] = self._verdicts.get(verdict, 0) + 1
        if peer.tick == self._k:
            self._offered.add(peer.id)

    def _offer_realtime(self, peer: _Peer) -> None:
        tel = self._rt_tel
        if tel is None:
            return  # no own position yet: the broadcast reached a radio that is not flying
        _, t, row, arrival = tel
        now = t + (time.monotonic() - arrival) * self.config.rate
        verdict = self.brain.receive(peer.id, peer.seq, peer.tick, peer.t, peer.row, row[:3], now)
        self._verdicts[verdict] = self._verdicts.get(verdict, 0) + 1

    def _progress(self) -> None:
        k = self._k
        if k <= self._answered:
            return
        clock = self._clocks.get(k)
        tel = self._tels.get(k)
        if clock is None or tel is None:
            return
        t, row = tel
        if self._broadcast_tick != k:
            self._broadcast_tick = k
            self._my_row, self._my_t = row, t
            self._apply_params(clock.get("params", {}))
            if self._broadcast(k, t, row):
                alive = clock.get("alive", range(self.n))
                self._expect = set(alive) - {self.id} - self._peers_lost
            else:
                self._expect = set()
            self._offered = set()
            self._wait_since = time.monotonic()
            for tick in sorted(self._buffered):
                if tick > k:
                    break
                for peer in self._buffered.pop(tick):
                    self._offer(peer)
        if len(self._intrs.get(k, ())) < clock.get("intruders", self.config.intruders):
            return
        if not self._force and not self._expect <= self._offered:
            return
        self._decide(k, t, row, self._intrs.get(k, {}))
        self._answered = k
        for store in (self._clocks, self._tels, self._intrs):
            for tick in [x for x in store if x <= k]:
                del store[tick]

    def _decide(self, k: int, t: float, row: np.ndarray, intruders: Mapping[int, Mapping[str, Any]]) -> None:
        self._send_answer(*self._answer(k, t, row, intruders))

    def _send_answer(self, cmd: bytes, diag: bytes | None) -> None:
        # The command first: the sim waits for it, nobody waits for the diagnostics.
        self._cmd_pub.put(cmd)
        if diag is not None:
            self._diag_pub.put(diag)

    def _answer(self, k: int, t: float, row: np.ndarray, intruders: Mapping[int, Mapping[str, Any]],
                model_t: float | None = None) -> tuple[bytes, bytes | None]:
        """Decide tick ``k``: the command's and (on diagnostics ticks) the diagnostics' payloads."""
        active = [intruders[j]["pos"] for j in sorted(intruders) if intruders[j]["active"]]
        intr = np.array(active, dtype=float).reshape(len(active), 3)
        omega, v_cmd, vz_cmd = self.brain.decide(k, t if model_t is None else model_t, row, intr)
        self._sent_cmd = wire.encode_own(command_message(self.id, k, t, row.tolist(), omega, v_cmd, vz_cmd,
                                                         self.dt_c))
        self._answers += 1
        # The diagnostics (about 2 kB at N = 50, every tick) are written by the Rust side.
        return self._sent_cmd, None if k % self.diag_every else self.brain.diagnostics(k, t)

    def _republish(self) -> None:
        self._republished += 1
        if self._sent_state is not None and self._broadcast_tick == self._answered:
            self._state_pub.put(self._sent_state)
        if self._sent_cmd is not None:
            self._cmd_pub.put(self._sent_cmd)

    def _finish(self, code: int, reason: str) -> None:
        if not self._done.is_set():
            self._code, self._reason = code, reason
            self._done.set()
            self._rt_wake.notify_all()

    # -- the realtime timer --

    def _realtime_loop(self) -> None:
        # Messages are built under the lock and sent after it is released: a put may wait for
        # the network, and the state callback, on Zenoh's network thread, waits for the lock.
        while not self._done.is_set():
            with self._lock:
                tel = self._realtime_due()
                if tel is None:
                    continue
                tick, t, row, _ = tel
                state = self._state_payload(tick, t, row)
            if state is not None:
                self._state_pub.put(state)
            with self._lock:
                # The model's clock is the agent's sim time now, a phase after its telemetry's.
                now = t + (time.monotonic() - tel[3]) * self.config.rate
                answer = self._answer(tick, t, row, self._rt_intr, model_t=now)
                self._answered = tick
            self._send_answer(*answer)

    def _realtime_due(self) -> tuple[int, float, np.ndarray, float] | None:
        """Wait (lock held) for the timer; the telemetry to answer when it fires, else None."""
        now = time.monotonic()
        due = self._rt_next
        if self._done.is_set():
            return None
        if due is None or now < due:
            self._rt_wake.wait(0.5 if due is None else min(0.5, due - now))
            return None
        self._rt_next = due + self.period
        tel = self._rt_tel
        if tel is None or tel[0] <= self._answered or tel[0] >= self.config.ticks:
            self._skipped += 1
            return None
        return tel

    # -- the watchdog (main thread) --

    def _watch(self, now: float, connected: bool) -> None:
        if (self._peer_gone or self._sim_gone_since is not None) and not connected:
            # Cut off (the router restarting, say): every token looks gone. Wait for the link, and
            # then give the others time to find the router again too.
            self._peer_gone = dict.fromkeys(self._peer_gone, now + RECONNECT_GRACE)
            if self._sim_gone_since is not None:
                self._sim_gone_since = now
            return
        for ident, since in list(self._peer_gone.items()):
            if now - since >= self.lost_grace:
                del self._peer_gone[ident]
                self._peers_lost.add(ident)
                if self.lockstep and ident in self._expect:
                    self._expect.discard(ident)
                    self._progress()
        if (self.lockstep and self._broadcast_tick == self._k > self._answered
                and now - self._wait_since > self.peer_timeout):
            missing = sorted(self._expect - self._offered)
            self._peer_timeouts += 1
            if not self.quiet:
                log_line(f"agent[{self.id}]", f"tick {self._k}: no broadcast from {missing} within "
                         f"{self.peer_timeout:g} s, deciding without them")
            self._force = True
            try:
                self._progress()
            finally:
                self._force = False
        if self._sim_gone_since is not None and now - self._sim_gone_since > self.sim_grace:
            self._finish(EXIT_SIM_LOST, f"the sim's token has been gone for {self.sim_grace:g} s")
        elif self._last_clock is not None and now - self._last_clock > self.clock_timeout:
            self._finish(EXIT_SIM_LOST, f"no clock for {self.clock_timeout:g} s")
        elif (not self.lockstep and self._rt_tel is not None
              and now - self._rt_tel[3] > max(self.sim_grace, 5 * self.period)):
            self._finish(EXIT_SIM_LOST, "no telemetry for too long")

    def run(self) -> int:
        """Fly until the sim says done, the sim is lost, or ``stop``; returns the exit code."""
        self._declare()
        timer = None
        if not self.lockstep:
            timer = threading.Thread(target=self._realtime_loop, name=f"agent{self.id}-timer", daemon=True)
            timer.start()
        try:
            while not self._done.wait(0.1):
                if self.stop.is_set():
                    with self._lock:
                        self._finish(EXIT_INTERRUPTED, "interrupted")
                    break
                with self._lock:
                    suspect = bool(self._peer_gone) or self._sim_gone_since is not None
                # Asked without the lock: the callback on Zenoh's network thread may be waiting
                # for it, and a session query may need that thread.
                connected = transport.is_connected(self.session) if suspect else True
                with self._lock:
                    self._watch(time.monotonic(), connected)
        finally:
            self._done.set()
            with self._lock:
                self._rt_wake.notify_all()
            if timer is not None:
                timer.join(2.0)
            self._undeclare()
        return self._code

    def stats(self) -> dict[str, Any]:
        """The agent's end-of-run figures."""
        with self._lock:
            return {
                "role": "agent",
                "id": self.id,
                "swarm": self.config.swarm,
                "run_id": self.config.run_id,
                "clock": self.config.clock,
                "code": self._code,
                "reason": self._reason,
                "answers": self._answers,
                "published": published_counts(self._publishers),
                "received": dict(self._received),
                "rejections": self.rejections.as_dict(),
                "verdicts": dict(self._verdicts),
                "state_latency": self._latency.summary(),
                "peer_timeouts": self._peer_timeouts,
                "abandoned_ticks": self._abandoned,
                "republished": self._republished,
                "late_states": self._late_states,
                "skipped_timer_ticks": self._skipped,
                "peers_lost": sorted(self._peers_lost),
                "known_ids": list(self.brain.known_ids()),
                "link_counters": {str(p): {"delivered": d, "dropped": dr, "late": la, "stale": st}
                                  for p, d, dr, la, st in self.brain.link_counters()},
                "max_rss_kb": max_rss_kb(),
                "cpu_s": cpu_seconds(),
            }

    @property
    def reason(self) -> str:
        return self._reason


# --- command line -------------------------------------------------------------------------------


HELP: Final = "run one agent process (onboard brain) of a swarm"
DESCRIPTION: Final = (
    "One agent: subscribes to its vehicle's telemetry, its peers' broadcasts, the intruders, the gain "
    "schedule and the clock; runs the link model and the decision in Rust; publishes its command, its "
    "broadcast and its diagnostics. Gets the run's setup from the sim.")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``flockz agent``."""
    p.add_argument("--id", type=int, required=True, dest="ident", help="this agent's id, 0..N-1")
    p.add_argument("--wait", type=float, default=120.0,
                   help="seconds to wait for the sim's run config (default 120)")
    p.add_argument("--peer-timeout", type=float, default=5.0,
                   help="lockstep: seconds to wait for a peer's broadcast (default 5)")
    p.add_argument("--lost-grace", type=float, default=2.0,
                   help="seconds a peer's token may be gone before it is not waited for (default 2)")
    p.add_argument("--sim-grace", type=float, default=10.0,
                   help="seconds the sim's token may be gone before the agent stops (default 10)")
    p.add_argument("--clock-timeout", type=float, default=120.0,
                   help="lockstep: seconds without a clock before the agent stops (default 120)")
    p.add_argument("--diag-every", type=int, default=1, help="ticks between diagnostics (default 1)")
    p.add_argument("--phase", type=float, default=None,
                   help="realtime: tick this fraction of a period after the telemetry (default: a phase "
                        "of its own in [0.05, 0.8), spread by id)")
    add_member_arguments(p, "the agent's figures")


class AgentProcess(Process):
    """``flockz agent``: fetch the run config, fly, exit 0 when the run is done."""

    one_runtime_thread = True

    def __init__(self, args: argparse.Namespace) -> None:
        super().__init__(args)
        self.role = f"agent[{args.ident}]"

    def check(self) -> None:
        check_swarm(self.args.swarm)

    def serve(self, session: zenoh.Session, stop: threading.Event) -> int:
        a = self.args
        config = fetch_config(session, a.swarm, a.wait, stop)
        if config is None:
            self.log("interrupted" if stop.is_set() else
                     f"no sim answered on {keys.config_key(a.swarm)} within {a.wait:g} s")
            return EXIT_INTERRUPTED if stop.is_set() else EXIT_FAILED
        if not 0 <= a.ident < config.agents:
            self.log(f"id {a.ident} is not in the swarm of {config.agents}")
            return EXIT_USAGE
        node = AgentNode(a.ident, config, session, peer_timeout=a.peer_timeout,
                         lost_grace=a.lost_grace, sim_grace=a.sim_grace,
                         clock_timeout=a.clock_timeout, diag_every=a.diag_every,
                         phase=a.phase, stop=stop, quiet=a.quiet)
        transport.freeze_heap()
        code = node.run()
        write_stats(a.stats, node.stats())
        if not a.quiet or code != EXIT_OK:
            self.log(f"{node.reason or 'stopped'} after {node.stats()['answers']} commands")
        return code


def main(args: argparse.Namespace) -> int:
    """``flockz agent``."""
    return AgentProcess(args).main()
