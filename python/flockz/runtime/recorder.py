"""The recorder process: everything said under ``flockz/<swarm>/`` into one MCAP file.

It subscribes to ``flockz/<swarm>/**``, checks each sample against the wire schema of its key and
writes the valid ones, byte for byte, to the channel of their key; invalid ones are counted per
key kind and reason and dropped. Presence changes of the liveliness tokens are written as
``Event`` messages on ``flockz/<swarm>/events``. When it stops it writes a final metadata record
``flockz.recorder`` (counts per topic, rejections, lost agents, notes) and closes the file. One
thread writes, from a bounded queue that pushes back on Zenoh rather than drop
(docs/architecture.md, "The recorder").
"""

from __future__ import annotations

import argparse
import queue
import secrets
import threading
import time
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Final, NamedTuple

import zenoh

from flockz.bus import keys, transport, wire
from flockz.exitcodes import EXIT_OK
from flockz.logs import mcap as mcaplog
from flockz.model import scene
from flockz.model.scenario import Scenario, ScenarioError
from flockz.runtime.process import (
    Process,
    UsageError,
    add_member_arguments,
    check_swarm,
    cpu_seconds,
    max_rss_kb,
    write_stats,
)

RECORDER_METADATA = "flockz.recorder"
#: How long before the sim's final status a token may go away and still count as leaving with the
#: run rather than lost.
_LEAVING_NS = 500_000_000
#: Samples the recorder may hold unwritten; at ~300 B each, about 30 MB.
DEFAULT_MAX_QUEUE = 100_000
_ROLES = {keys.ALIVE_AGENT: "agent", keys.ALIVE_SIM: "sim", keys.ALIVE_RECORDER: "recorder"}


class _Item(NamedTuple):
    liveliness: bool
    key: str
    kind: zenoh.SampleKind
    payload: bytes
    recv_ns: int
    sent_ns: int | None


@dataclass
class RecorderStats:
    """What a recording held, also written as the ``flockz.recorder`` metadata record."""

    topics: dict[str, int] = field(default_factory=dict)
    rejections: dict[str, dict[str, int]] = field(default_factory=dict)
    events: int = 0
    lost_agents: list[int] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    #: Times a Zenoh thread had to wait for room in the full queue (back-pressure, not loss).
    queue_stalls: int = 0

    @property
    def messages(self) -> int:
        """Messages written, events included."""
        return sum(self.topics.values())

    def as_metadata(self) -> dict[str, Any]:
        """The record's values (non-strings become JSON in the file)."""
        return {
            "messages": str(self.messages),
            "topics": self.topics,
            "rejected": str(sum(sum(r.values()) for r in self.rejections.values())),
            "rejections": self.rejections,
            "events": str(self.events),
            "lost_agents": self.lost_agents,
            "notes": self.notes,
            "queue_stalls": str(self.queue_stalls),
        }


class _Parts:
    """The files of one recording: one :class:`flockz.logs.mcap.McapLogger` at a time, and with
    ``split_after`` a new part (:func:`flockz.logs.mcap.part_path`) every that many seconds.

    Each part is a complete MCAP file: the run metadata (with the recording's id and the part's
    number, by which the readers chain the parts), the attachments, its messages, and a
    ``flockz.recorder`` record with the figures of the whole recording so far and the next
    part's file name.
    """

    def __init__(self, first: str | Path, metadata: Mapping[str, Any],
                 attachments: Mapping[str, bytes] | None, flush_interval: float,
                 split_after: float | None) -> None:
        self.first = Path(first)
        self.metadata = dict(metadata)
        self.attachments = attachments
        self.flush_interval = flush_interval
        self.split_after = split_after
        self.recording_id = secrets.token_hex(8)
        self.part = 0
        self._closed_counts: dict[str, int] = {}
        self.logger = self._open()

    def _open(self) -> mcaplog.McapLogger:
        self._started = time.monotonic()
        return mcaplog.McapLogger(
            mcaplog.part_path(self.first, self.part),
            {**self.metadata, "recording": self.recording_id, "part": str(self.part)},
            self.attachments,
            flush_interval=self.flush_interval,
        )

    @property
    def counts(self) -> dict[str, int]:
        """Messages per topic in the whole recording so far."""
        out = dict(self._closed_counts)
        for topic, n in self.logger.counts.items():
            out[topic] = out.get(topic, 0) + n
        return out

    def due(self) -> bool:
        return self.split_after is not None and time.monotonic() - self._started >= self.split_after

    def rotate(self, record: Mapping[str, Any]) -> None:
        """Close the current part with ``record`` (the figures so far) and open the next one."""
        nxt = mcaplog.part_path(self.first, self.part + 1)
        self.logger.add_metadata(RECORDER_METADATA, {**record, "part": str(self.part), "next": nxt.name})
        for topic, n in self.logger.counts.items():
            self._closed_counts[topic] = self._closed_counts.get(topic, 0) + n
        self.logger.close()
        self.part += 1
        self.logger = self._open()

    def close(self, record: Mapping[str, Any]) -> None:
        """Close the last part with the whole recording's figures."""
        self.logger.add_metadata(RECORDER_METADATA, {**record, "part": str(self.part),
                                                     "parts": str(self.part + 1)})
        self.logger.close()


class _Recording:
    """The per-sample logic, separate from the session so that it runs on one thread."""

    def __init__(self, parts: _Parts, swarm: str, n_agents: int | None, n_intruders: int | None) -> None:
        self.parts = parts
        self.swarm = swarm
        self.n_agents = n_agents
        self.n_intruders = n_intruders
        self.rejections = wire.Rejections()
        self.seq_guard = wire.Deduper()
        self.events = 0
        self.alive_agents: set[int] = set()
        self.notes: list[str] = []
        # Tokens that went away: (who, agent id or None, key, receive time). Whether that was a
        # loss or a departure is decided at the end (see stats()).
        self.departures: list[tuple[str, int | None, str, int]] = []
        self.run_over_ns: int | None = None
        self._events_key = keys.events_key(swarm)

    def handle(self, item: _Item) -> None:
        if item.liveliness:
            self._presence(item)
        else:
            self._data(item)

    def _data(self, item: _Item) -> None:
        kind = _kind_label(item.key)
        if item.kind != zenoh.SampleKind.PUT:
            self.rejections.add(kind, "delete")
            return
        if kind == keys.SCENE:
            self._scene(item)
            return
        try:
            parsed, msg = wire.decode_on_key(
                item.key, item.payload, n_agents=self.n_agents, n_intruders=self.n_intruders
            )
            if parsed.kind == keys.EVENTS:
                # The events topic is the recorder's own account of presence, not a bus topic.
                raise wire.WireError("reserved", "events are written by the recorder")
            if parsed.kind == keys.STATE:
                self.seq_guard.check(msg["id"], msg["seq"])
            elif parsed.kind == keys.SIM_STATUS and msg["state"] in ("done", "failed"):
                if self.run_over_ns is None:
                    self.run_over_ns = item.recv_ns
        except wire.WireError as exc:
            self.rejections.add(kind, exc.reason)
            return
        self.parts.logger.log_bytes(
            keys.log_topic(item.key),
            item.payload,
            item.recv_ns,
            item.sent_ns if item.sent_ns is not None else item.recv_ns,
            keys.MESSAGE_TYPE[parsed.kind],
        )

    def _scene(self, item: _Item) -> None:
        # The scene is Foxglove's protobuf, not a wire type: it must parse with the SDK's schema.
        if len(item.payload) > wire.MAX_PAYLOAD:
            self.rejections.add(keys.SCENE, "too_large")
            return
        try:
            scene.check_scene(item.payload)
        except ValueError:
            self.rejections.add(keys.SCENE, "protobuf")
            return
        sent = item.sent_ns if item.sent_ns is not None else item.recv_ns
        topic = keys.log_topic(item.key)
        self.parts.logger.log_bytes(topic, item.payload, item.recv_ns, sent, keys.SCENE_TYPE)

    def _presence(self, item: _Item) -> None:
        parsed = self.rejections.parse_key("alive", item.key)
        if parsed is None:
            return
        if parsed.kind not in _ROLES:
            self.rejections.add("alive", "bad_key")
            return
        role = _ROLES[parsed.kind]
        if parsed.id is not None and self.n_agents is not None and parsed.id >= self.n_agents:
            self.rejections.add("alive", "range")
            return
        alive = item.kind == zenoh.SampleKind.PUT
        if parsed.id is not None:
            if alive:
                self.alive_agents.add(parsed.id)
            else:
                self.alive_agents.discard(parsed.id)
        if not alive:
            who = f"agent {parsed.id}" if parsed.id is not None else role
            self.departures.append((who, parsed.id, item.key, item.recv_ns))
        event = {
            "v": wire.VERSION,
            "kind": "alive" if alive else "lost",
            "role": role,
            "id": parsed.id,
            "key": item.key,
            "wall_ns": item.recv_ns,
        }
        self.parts.logger.log(self._events_key, event, item.recv_ns, item.recv_ns, "Event")
        self.events += 1

    def stats(self) -> RecorderStats:
        # A token that went away before the sim said the run was over (or in a run that never
        # ended) was lost; one that went within a moment of the end, or after, left with the run:
        # processes leave on the sim's last status, which reaches them and the recorder by
        # different paths, in either order.
        lost: set[int] = set()
        notes = list(self.notes)
        for who, ident, key, recv_ns in self.departures:
            if self.run_over_ns is not None and recv_ns >= self.run_over_ns - _LEAVING_NS:
                continue
            if ident is not None:
                lost.add(ident)
            notes.append(f"{who} lost (token {key} went away at {recv_ns} ns)")
        return RecorderStats(
            topics=self.parts.counts,
            rejections=self.rejections.as_dict(),
            events=self.events,
            lost_agents=sorted(lost),
            notes=notes,
        )


def _kind_label(key: str) -> str:
    try:
        return keys.parse_key(key).kind
    except keys.KeyExprError:
        return "unknown"


def run_recorder(
    out_path: str | Path,
    swarm: str,
    *,
    mode: transport.Mode | None = None,
    connect: Sequence[str] = (),
    listen: Sequence[str] = (),
    config_file: str | Path | None = None,
    stop_event: threading.Event,
    session: zenoh.Session | None = None,
    metadata: Mapping[str, Any] | None = None,
    attachments: Mapping[str, bytes] | None = None,
    n_agents: int | None = None,
    n_intruders: int | None = None,
    ready_event: threading.Event | None = None,
    flush_interval: float = mcaplog.DEFAULT_FLUSH_INTERVAL,
    linger: float = 0.0,
    max_queue: int = DEFAULT_MAX_QUEUE,
    split_after: float | None = None,
) -> RecorderStats:
    """Record swarm ``swarm`` to ``out_path`` until ``stop_event`` is set.

    ``metadata`` is the ``flockz.run`` record (default :func:`flockz.logs.mcap.run_metadata`);
    ``attachments`` typically ``{"scenario.toml": bytes}``. ``n_agents`` / ``n_intruders``, when
    given, make out-of-range ids invalid. ``ready_event`` is set once the subscriptions and the
    recorder's own liveliness token are declared. With ``linger`` > 0, once ``stop_event`` is set
    the recorder goes on until no sample has arrived for ``linger`` seconds since the stop (at
    most 20 times that), so that what was still on its way when the run ended is kept. The file
    is complete (summary, footer, the ``flockz.recorder`` record) when this returns, also if it
    returns by an exception. ``max_queue`` bounds the samples waiting to be written (see the
    module docstring). With ``split_after`` (seconds) the recording goes into a new file that
    often (:class:`_Parts`); the readers of :mod:`flockz.logs.mcap` given ``out_path`` read them
    all. ``session``, if given, is used and left open; otherwise one is opened from the other
    session arguments.
    """
    keys.check_swarm(swarm)
    if max_queue < 1:
        raise ValueError(f"max_queue must be at least 1, not {max_queue}")
    if mode is None and config_file is None:
        mode = "client" if connect else "peer"
    items: queue.Queue[_Item] = queue.Queue(maxsize=max_queue)
    last_arrival = [time.monotonic()]
    stalls = [0]
    stalls_lock = threading.Lock()

    def enqueue(item: _Item) -> None:
        try:
            items.put_nowait(item)
        except queue.Full:
            with stalls_lock:  # several Zenoh threads may be waiting at once
                stalls[0] += 1
            items.put(item)

    def on_sample(sample: zenoh.Sample) -> None:
        last_arrival[0] = time.monotonic()
        enqueue(
            _Item(
                False,
                str(sample.key_expr),
                sample.kind,
                transport.payload_bytes(sample),
                time.time_ns(),
                transport.sample_time_ns(sample),
            )
        )

    def on_presence(sample: zenoh.Sample) -> None:
        enqueue(_Item(True, str(sample.key_expr), sample.kind, b"", time.time_ns(), None))

    def figures() -> RecorderStats:
        stats = recording.stats()
        stats.queue_stalls = stalls[0]
        if stalls[0]:
            stats.notes.append(f"the writer fell {max_queue} samples behind {stalls[0]} times; "
                               "Zenoh waited for it (nothing was dropped)")
        return stats

    if split_after is not None and not split_after > 0:
        raise ValueError(f"split_after must be a positive number of seconds, not {split_after}")
    own_session = session is None
    if session is None:
        session = transport.open_session(mode, connect, listen, config_file)
    try:
        parts = _Parts(out_path, metadata if metadata is not None else mcaplog.run_metadata(swarm),
                       attachments, flush_interval, split_after)
        recording = _Recording(parts, swarm, n_agents, n_intruders)
        try:
            data_sub = transport.declare_subscriber(session, keys.all_keys(swarm), on_sample)
            alive_sub = transport.declare_liveliness_subscriber(
                session, keys.alive_keys(swarm), on_presence, history=True
            )
            # Declared after the subscriptions: once the token is visible, they are declared
            # too (a publisher should still wait for its match before relying on it).
            token = transport.declare_token(session, keys.alive_recorder_key(swarm))
            if ready_event is not None:
                ready_event.set()
            stopped_at: float | None = None
            while True:
                if stop_event.is_set():
                    now = time.monotonic()
                    if stopped_at is None:
                        stopped_at = now
                    # Quiet counted from the stop at the earliest: a recorder told to stop while
                    # it was suspended still reads what waited for it in the transport.
                    quiet = now - max(last_arrival[0], stopped_at)
                    if linger <= 0 or quiet >= linger or now >= stopped_at + 20 * linger:
                        break
                if parts.due():
                    parts.rotate(figures().as_metadata())
                try:
                    item = items.get(timeout=0.1)
                except queue.Empty:
                    parts.logger.maybe_flush()
                    continue
                recording.handle(item)
                parts.logger.maybe_flush()
            # Undeclared on a helper thread while this one keeps writing: a Zenoh thread waiting
            # for room in a full queue must get it, or undeclaring could wait for it forever.
            undeclared = threading.Event()

            def undeclare() -> None:
                try:
                    data_sub.undeclare()
                    alive_sub.undeclare()
                finally:
                    undeclared.set()

            threading.Thread(target=undeclare, name="recorder-undeclare", daemon=True).start()
            while not undeclared.is_set():
                try:
                    recording.handle(items.get(timeout=0.05))
                except queue.Empty:
                    pass
            # What Zenoh handed over before the undeclare is still queued: keep it.
            while True:
                try:
                    recording.handle(items.get_nowait())
                except queue.Empty:
                    break
            token.undeclare()
        except BaseException as exc:
            recording.notes.append(f"recorder stopped by {type(exc).__name__}: {exc}"[:300])
            raise
        finally:
            stats = figures()
            parts.close(stats.as_metadata())
    finally:
        if own_session:
            session.close()
    return stats


HELP: Final = "record everything of a swarm to an MCAP file"
DESCRIPTION: Final = (
    "Record every message under flockz/<swarm>/** to one MCAP file, with the run metadata and the "
    "scenario as an attachment; invalid messages are counted, not kept. Stops on SIGINT / SIGTERM "
    "after what is still on its way has arrived.")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``flockz record``."""
    p.add_argument("out", help="MCAP file to write")
    p.add_argument("--scenario", help="scenario TOML (or bundled name) to attach")
    p.add_argument("--seed", type=int, help="seed, for the run metadata")
    p.add_argument("--n-agents", type=int, help="swarm size (ids beyond it are invalid)")
    p.add_argument("--n-intruders", type=int, help="intruder count (indices beyond it are invalid)")
    p.add_argument("--linger", type=float, default=1.0,
                   help="on stop, go on until nothing has arrived for this many seconds (default 1)")
    p.add_argument("--max-queue", type=int, default=DEFAULT_MAX_QUEUE,
                   help="samples that may wait to be written; when full, Zenoh waits for the writer "
                        f"(default {DEFAULT_MAX_QUEUE})")
    p.add_argument("--split-minutes", type=float, metavar="M",
                   help="start a new file every M minutes (OUT.mcap, OUT.001.mcap, ...; for flights of "
                        "hours, so that no file's index grows without bound); analyze and replay "
                        "given OUT.mcap read them all")
    add_member_arguments(p, "the recorder's figures")


def _scenario_attachment(spec: str) -> tuple[str, bytes]:
    """The scenario's name and TOML text, from a file or a bundled name."""
    path = Path(spec)
    if path.exists():
        name, text = path.stem, path.read_bytes()
    else:
        try:
            sc = Scenario.builtin(spec)
        except ScenarioError as exc:
            raise UsageError(str(exc)) from None
        name, text = sc.name, sc.to_toml().encode()
    try:
        parsed = tomllib.loads(text.decode())
        if isinstance(parsed.get("name"), str):
            name = parsed["name"]
    except (ValueError, UnicodeDecodeError):
        pass
    return name, text


class RecorderProcess(Process):
    """``flockz record``: record the swarm until SIGINT / SIGTERM or the launcher goes."""

    role = "record"

    def check(self) -> None:
        a = self.args
        check_swarm(a.swarm)
        if a.split_minutes is not None and not a.split_minutes > 0:
            raise UsageError(f"--split-minutes must be a positive number of minutes, not {a.split_minutes}")
        if a.max_queue < 1:
            raise UsageError(f"--max-queue must be at least 1, not {a.max_queue}")
        self.name: str | None = None
        self.attachments: dict[str, bytes] = {}
        if a.scenario is not None:
            self.name, text = _scenario_attachment(a.scenario)
            self.attachments = {mcaplog.SCENARIO_ATTACHMENT: text}

    def serve(self, session: zenoh.Session, stop: threading.Event) -> int:
        a = self.args
        ready = threading.Event()

        def announce() -> None:
            if ready.wait() and not a.quiet:
                self.log(f"recording {keys.all_keys(a.swarm)} to {a.out}")

        threading.Thread(target=announce, daemon=True).start()
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        stats = run_recorder(
            a.out, a.swarm, session=session, stop_event=stop,
            metadata=mcaplog.run_metadata(a.swarm, self.name, a.seed), attachments=self.attachments,
            n_agents=a.n_agents, n_intruders=a.n_intruders, ready_event=ready, linger=a.linger,
            max_queue=a.max_queue,
            split_after=None if a.split_minutes is None else 60.0 * a.split_minutes,
        )
        figures: dict[str, Any] = {"role": "recorder", **asdict(stats), "messages": stats.messages,
                                   "max_rss_kb": max_rss_kb(), "cpu_s": cpu_seconds()}
        write_stats(a.stats, figures)
        rejected = sum(sum(r.values()) for r in stats.rejections.values())
        if not a.quiet:
            self.log(f"{stats.messages} messages to {a.out}, {rejected} rejected"
                     + (f", lost agents {stats.lost_agents}" if stats.lost_agents else ""))
        return EXIT_OK


def main(args: argparse.Namespace) -> int:
    """``flockz record``."""
    return RecorderProcess(args).main()
