"""Faults and bad input, on real processes and a real router.

An agent killed with SIGKILL is forgotten by the others and reported lost by the sim and the
recorder while the run completes; a sim that disappears makes the agents stop commanding and exit
in order; a router that restarts mid-run is reconnected to and the run goes on; garbage,
wrong-schema, non-finite, mismatched and replayed messages on every key are counted and dropped
by every process, none dies, and the lockstep run is still bit-identical to the batch engine. The
launcher stops every child on a failure, on Ctrl-C, and even when it is itself killed.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import psutil
import pytest
import zenoh

from flockz.bus import keys, transport, wire
from flockz.exitcodes import EXIT_SIM_LOST
from flockz.logs import mcap as mcaplog
from flockz.runtime.launcher import Swarm, child_env
from harness import (
    RUN_TIMEOUT,
    assert_all_exited,
    assert_bit_identical,
    batch_of,
    fly,
    kill_all,
    needs_processes,
    processes_with,
    scenario,
    spec,
    wait_gone,
)

pytestmark = [needs_processes, pytest.mark.slow]


def test_killed_agent_is_forgotten_reported_lost_and_the_run_completes(tmp_path: Path) -> None:
    record = tmp_path / "run.mcap"
    # 800 ticks, so that the kill lands mid-flight however fast lockstep flies (see below).
    sc = scenario(duration=400.0, agents=6)
    victim = 2

    def kill(swarm: Swarm) -> None:
        assert swarm.wait_until(lambda s: s.tick >= 20, RUN_TIMEOUT)
        swarm.children[f"agent-{victim}"].signal(signal.SIGKILL)

    outcome = fly(tmp_path, sc, seed=5, during=kill, record=record, tolerate_lost_agents=True)
    assert outcome.code == 0, outcome.reason
    assert outcome.result is not None and len(outcome.result.t) == sc.tick_count() + 1
    assert outcome.exit_codes[f"agent-{victim}"] == -signal.SIGKILL
    assert outcome.sim_stats is not None and outcome.sim_stats["lost"] == [victim]
    survivors = {i: s for i, s in outcome.agent_stats.items() if i != victim}
    assert len(survivors) == 5
    for stats in survivors.values():
        assert stats["code"] == 0
        assert victim in stats["peers_lost"]
        # Unheard for more than t_forget (5 s) by the end: forgotten by the link model.
        assert victim not in stats["known_ids"]
        assert stats["peer_timeouts"] == 0
    meta = mcaplog.summarize_log(record).metadata["flockz.recorder"]
    assert json.loads(meta["lost_agents"]) == [victim]
    assert any(f"agent {victim} lost" in note for note in json.loads(meta["notes"]))


def test_agents_stop_commanding_and_exit_when_the_sim_disappears(tmp_path: Path) -> None:
    sc = scenario(duration=600.0, agents=4)
    with Swarm(spec(tmp_path, sc, agent_args=["--sim-grace", "2"])) as swarm:
        swarm.start()
        assert swarm.wait_until(lambda s: s.tick >= 10, RUN_TIMEOUT)
        swarm.children["sim"].signal(signal.SIGKILL)
        agents = [c for name, c in swarm.children.items() if name.startswith("agent")]
        codes = [c.proc.wait(RUN_TIMEOUT) for c in agents]
        stats = [json.loads(c.stats_path.read_text()) for c in agents if c.stats_path is not None]
    assert_all_exited(swarm)
    assert codes == [EXIT_SIM_LOST] * 4
    for s in stats:
        assert "sim" in s["reason"]
        assert 10 <= s["answers"] < sc.tick_count()


def test_router_restart_mid_run_clients_reconnect_and_the_run_goes_on(tmp_path: Path) -> None:
    port = transport.free_port()
    router = transport.EmbeddedRouter(port=port).start()
    # 800 ticks: far more than lockstep flies while the status of tick 20 reaches the test, so
    # that the router goes away mid-flight and not after a fast run has already ended.
    sc = scenario(duration=400.0, agents=5)
    try:
        def restart(swarm: Swarm) -> None:
            nonlocal router
            assert swarm.wait_until(lambda s: s.tick >= 20, RUN_TIMEOUT)
            router.close()
            time.sleep(1.5)
            router = transport.EmbeddedRouter(port=port).start()

        outcome = fly(tmp_path, sc, seed=2, during=restart, connect=[router.endpoint],
                      sim_args=["--resend-after", "0.5"])
    finally:
        router.close()
    assert outcome.code == 0, outcome.reason
    assert outcome.result is not None and len(outcome.result.t) == sc.tick_count() + 1
    assert outcome.sim_stats is not None
    assert outcome.sim_stats["lost"] == []
    assert outcome.sim_stats["flight_wall_s"] > 1.5  # the router's 1.5 s outage was inside the flight
    assert outcome.sim_stats["resends"] >= 1  # the tick in flight when the router went was asked again
    assert all(s["code"] == 0 for s in outcome.agent_stats.values())


# --- bad input on every key ---------------------------------------------------------------------


def _bad_payloads(valid: bytes, key_id: int | None) -> list[bytes]:
    """Garbage, wrong schema, non-finite numbers and wrong types, derived from a valid message;
    every one invalid on a key of id ``key_id`` (none may pass as a real message)."""
    msg = json.loads(valid)
    out = [b"", b"\xff\xfe\x00", b"not json", b"[]", b"{}", b'{"v": 1}', b"1e999",
           json.dumps({**msg, "v": 2}).encode(), json.dumps({**msg, "surprise": 1}).encode()]
    for name, value in msg.items():
        if isinstance(value, float):
            out.append(json.dumps({**msg, name: 1.5}).replace("1.5", "NaN").encode())
            out.append(json.dumps({**msg, name: 1.5}).replace("1.5", "Infinity").encode())
            out.append(json.dumps({**msg, name: "x"}).encode())
            break
    for name, value in msg.items():
        if isinstance(value, list) and value and isinstance(value[0], float):
            out.append(json.dumps({**msg, name: [value[0], "NaN", 1.0]}).replace('"NaN"', "NaN").encode())
            out.append(json.dumps({**msg, name: value[:2]}).encode())
            break
    if "id" in msg and isinstance(msg["id"], int):
        if key_id is not None:
            out.append(json.dumps({**msg, "id": key_id + 1}).encode())  # not the id of its key
        out.append(json.dumps({**msg, "id": 10**6}).encode())
    if "tick" in msg:
        out.append(json.dumps({**msg, "t": msg["t"] + 0.25}).encode())  # a time no tick has
    return out


def _key_id(key: str) -> int | None:
    try:
        return keys.parse_key(key).id
    except keys.KeyExprError:
        return None


class Attacker:
    """A session that first listens to a swarm (to replay its messages later), then floods every
    key with bad input until stopped: a round every 50 ms until the flight starts, then a round
    at each clock the sim publishes (clocks that come during a round count as one). Paced by the
    flight, the flood goes on through the whole flight however loaded the machine is, and never
    outruns the swarm it attacks (at a fixed rate, a machine too slow to read it all would
    starve the swarm of time)."""

    def __init__(self, endpoint: str, swarm: str, n: int) -> None:
        self.swarm, self.n = swarm, n
        self.session = transport.open_session("client", [endpoint])
        self.captured: dict[str, list[bytes]] = {}
        self.sent = 0
        self.rounds = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._clock = threading.Event()  # set by every clock the sim publishes
        self._clock_key = keys.clock_key(swarm)
        # Remote only: its own garbage must not be what it "replays".
        self._sub = transport.declare_subscriber(self.session, keys.all_keys(swarm), self._capture,
                                                 remote_only=True)
        self._thread = threading.Thread(target=self._flood, daemon=True)

    def _capture(self, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        if key == self._clock_key:
            self._clock.set()
        with self._lock:
            bucket = self.captured.setdefault(key, [])
            if len(bucket) < 3:
                bucket.append(sample.payload.to_bytes())

    def start(self) -> None:
        self._thread.start()

    def _targets(self) -> list[tuple[str, str]]:
        s, ids = self.swarm, range(self.n)
        out = [(keys.telemetry_key(s, i), "Telemetry") for i in ids]
        out += [(keys.cmd_key(s, i), "Command") for i in ids]
        out += [(keys.state_key(s, i), "State") for i in ids]
        out += [(keys.diag_key(s, i), "Diag") for i in ids]
        out += [(keys.intruder_key(s, 0), "Intruder"), (keys.params_key(s), "Params"),
                (keys.clock_key(s), "Clock"), (keys.sim_status_key(s), "SimStatus"),
                (keys.events_key(s), "Event"), (keys.state_key(s, 99), "State"),
                (f"flockz/{s}/agent/007/state", "State"), (f"flockz/{s}/agent/x/cmd", "Command"),
                (keys.alive_agent_key(s, 1), "State"), (keys.config_key(s), "State")]
        return out

    def _flood(self) -> None:
        pubs = {key: transport.declare_publisher(self.session, key) for key, _ in self._targets()}
        payloads = {key: _bad_payloads(wire.encode(t, wire.example(t)), _key_id(key))
                    for key, t in self._targets()}
        flying = False
        while not self._stop.is_set():
            # Before the flight, every 50 ms; in flight, at each clock, and at least once a second
            # (while the sim waits to resend a tick, and after the last).
            flying = self._clock.wait(1.0 if flying else 0.05) or flying
            self._clock.clear()
            if self._stop.is_set():
                break
            self.rounds += 1
            with self._lock:
                replays = {k: list(v) for k, v in self.captured.items()}
            for key, bad in payloads.items():
                for data in bad:
                    pubs[key].put(data)
                    self.sent += 1
            # Replays of real messages from the start of the run: stale ticks, old sequence numbers.
            for key, old in replays.items():
                if key.endswith("/sim/status"):
                    continue
                for data in old:
                    pubs.setdefault(key, transport.declare_publisher(self.session, key)).put(data)
                    self.sent += 1

    def stop(self) -> None:
        if self._stop.is_set():
            return
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(10)
        self.session.close()


def _rejected(stats: dict[str, Any] | None) -> int:
    return sum(sum(r.values()) for r in (stats or {}).get("rejections", {}).values())


def test_garbage_wrong_schema_non_finite_and_replays_on_every_key_are_dropped(tmp_path: Path) -> None:
    record = tmp_path / "attacked.mcap"
    n = 4
    sc = scenario(duration=60.0, agents=n, l0=0.2, loss_model="bernoulli", p_loss=0.1)
    attackers: list[Attacker] = []

    def attack(swarm: Swarm) -> None:
        # The flood starts while the sim waits for its last agent, and lasts the whole flight.
        attacker = Attacker(swarm.endpoints[0], swarm.swarm, n)
        attackers.append(attacker)
        attacker.start()
        deadline = time.monotonic() + RUN_TIMEOUT
        while attacker.sent < 5000 and time.monotonic() < deadline:
            time.sleep(0.05)
        swarm.start_agent(n - 1)
        swarm.wait_until(lambda s: s.state == "done", RUN_TIMEOUT)
        attacker.stop()

    try:
        outcome = fly(tmp_path, sc, seed=13, during=attack, record=record, agent_ids=range(n - 1))
    finally:
        for a in attackers:
            a.stop()
    assert attackers and attackers[0].sent > 1000
    assert outcome.code == 0, outcome.reason
    assert all(code == 0 for code in outcome.exit_codes.values()), outcome.exit_codes
    # No waiting gave up under the flood (a command reused or a peer decided without would make
    # the run differ from the batch engine's for a reason that is not the bad input's).
    assert outcome.sim_stats is not None
    assert outcome.sim_stats["missed_total"] == 0 and outcome.sim_stats["lost"] == [], outcome.sim_stats
    assert all(s["peer_timeouts"] == 0 and s["late_states"] == 0 for s in outcome.agent_stats.values()), \
        outcome.agent_stats
    # Nothing of it reached the model: still the batch engine's run, bit for bit.
    assert outcome.result is not None
    assert_bit_identical(batch_of(outcome, 13), outcome.result)
    assert _rejected(outcome.sim_stats) > 0
    for stats in outcome.agent_stats.values():
        reasons = {r for kind in stats["rejections"].values() for r in kind}
        assert {"json", "non_finite", "missing_field", "id_mismatch", "stale_tick",
                "replayed_seq"} <= reasons, reasons
    rec = outcome.recorder_stats
    assert rec is not None and _rejected(rec) > 0
    # What the recorder kept is all valid.
    for topic, _log, _pub, msg in mcaplog.read_log(record):
        wire.validate(mcaplog.type_for_topic(topic), msg, n_agents=n, n_intruders=0)


# --- the launcher's supervision -------------------------------------------------------------------


def test_a_crashed_agent_stops_the_whole_swarm_with_its_reason(tmp_path: Path) -> None:
    sc = scenario(duration=600.0, agents=4)

    def crash(swarm: Swarm) -> None:
        assert swarm.wait_until(lambda s: s.tick >= 5, RUN_TIMEOUT)
        swarm.children["agent-1"].signal(signal.SIGKILL)

    outcome = fly(tmp_path, sc, during=crash)
    assert outcome.code != 0
    assert "agent-1" in outcome.reason and "-9" in outcome.reason
    assert all(code is not None for code in outcome.exit_codes.values())


def _launch_up(tmp_path: Path, swarm: str) -> subprocess.Popen[bytes]:
    env = {**child_env(), "FLOCKZ_PARENT_PIPE": "0"}
    return subprocess.Popen(
        # Long enough (hours of flight, minutes of wall time even at 100x) that the run cannot end
        # by itself before the test interrupts or kills it, however slowly it started.
        [sys.executable, "-m", "flockz", "up", "--agents", "3", "--duration", "36000", "--swarm", swarm,
         "--out", str(tmp_path / "up"), "--record", str(tmp_path / "up.mcap"), "--no-figures"],
        env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        start_new_session=True)


def _wait_flying(swarm: str, tmp_path: Path, launcher: subprocess.Popen[bytes]) -> None:
    # The sim's stats appear only at its end; flight shows in the recording growing instead.
    deadline = time.monotonic() + RUN_TIMEOUT
    while time.monotonic() < deadline:
        assert launcher.poll() is None, "flockz up ended early"
        record = tmp_path / "up.mcap"
        if len(processes_with(f"--swarm {swarm}")) >= 5 and record.exists():
            summary = mcaplog.summarize_log(record)
            if any(t.endswith("/clock") for t in summary.topics):
                return
        time.sleep(0.3)
    raise AssertionError("the swarm never flew")


def test_ctrl_c_on_flockz_up_stops_every_child_and_exits_non_zero(tmp_path: Path, reaper: list[str]) -> None:
    swarm = "ctrlc-test"
    reaper.append(f"--swarm {swarm}")
    launcher = _launch_up(tmp_path, swarm)
    try:
        _wait_flying(swarm, tmp_path, launcher)
        launcher.send_signal(signal.SIGINT)
        assert launcher.wait(RUN_TIMEOUT) == 130
    finally:
        if launcher.poll() is None:
            launcher.kill()
    assert wait_gone(f"--swarm {swarm}", 30.0) == []
    # The recorder was stopped in order: its file is complete.
    assert not mcaplog.summarize_log(tmp_path / "up.mcap").truncated


def test_a_killed_launcher_leaves_no_orphans(tmp_path: Path, reaper: list[str]) -> None:
    swarm = "orphan-test"
    reaper.append(f"--swarm {swarm}")
    launcher = _launch_up(tmp_path, swarm)
    try:
        _wait_flying(swarm, tmp_path, launcher)
        children = processes_with(f"--swarm {swarm}")
        launcher.kill()
        launcher.wait(30)
    finally:
        if launcher.poll() is None:
            launcher.kill()
    left = wait_gone(f"--swarm {swarm}", 60.0)
    kill_all(left)
    assert left == [], [p.pid for p in left]
    assert all(_dead(p) for p in children)


def _dead(proc: psutil.Process) -> bool:
    # Orphans are reparented; in a container nobody may reap them, so a zombie counts as dead.
    try:
        return proc.status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True
