"""MCAP logs of real runs: the README's command, and what its log holds.

One real ``flockz up`` run (10 agent processes, the embedded router, the recorder) is shared by
the tests of this file: the run summary and figures, nothing lost between what every process
published and what the file holds, every channel decodable by a reader that never imports flockz,
``flockz analyze`` on the log, and ``flockz replay`` republishing it. The batch engine writes the
recording of the same run (``batch_to_mcap``: the same messages on the same channels), which
``analyze`` reads back, resampling 1 Hz logs.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import zenoh

import flockz
import harness
from flockz.bus import keys, transport, wire
from flockz.logs import mcap as mcaplog
from flockz.logs.runlog import batch_to_mcap, link_report, result_from_mcap
from flockz.model import scene
from flockz.model.batch import RunResult
from flockz.model.scenario import Scenario
from flockz.runtime.launcher import Swarm, check_recording
from harness import assert_same_messages, cli, needs_processes

pytestmark = [needs_processes, pytest.mark.slow]

AGENTS = 10
DURATION = 30.0


@dataclass
class UpRun:
    out: Path
    record: Path
    stdout: str
    stderr: str
    returncode: int


@pytest.fixture(scope="module")
def up_run(tmp_path_factory: pytest.TempPathFactory) -> Iterator[UpRun]:
    out = tmp_path_factory.mktemp("up")
    record = out / "run.mcap"
    proc = cli(["up", "demo", "--agents", str(AGENTS), "--duration", str(DURATION), "--set", "t_skip=10",
                "--seed", "4", "--out", str(out), "--record", str(record), "--no-status"], cwd=out)
    yield UpRun(out, record, proc.stdout, proc.stderr, proc.returncode)


def test_flockz_up_flies_the_swarm_and_prints_the_summary_and_figures(up_run: UpRun) -> None:
    assert up_run.returncode == 0, up_run.stderr[-3000:]
    assert "mean polarization P" in up_run.stdout
    assert "nothing lost" in up_run.stdout
    for name in ("demo-seed4.npz", "demo-seed4.png", "demo-seed4.summary.json"):
        assert (up_run.out / name).stat().st_size > 0, name
    result = RunResult.load(up_run.out / "demo-seed4.npz")
    assert result.pos.shape == (round(DURATION / 0.5) + 1, AGENTS, 3)
    # The processes flew the batch engine's run.
    batch = flockz.simulate(Scenario.load(up_run.out / "demo.toml"), 4)
    assert np.array_equal(batch.pos, result.pos)


def test_recording_holds_every_message_every_process_published(up_run: UpRun) -> None:
    assert up_run.returncode == 0, up_run.stderr[-3000:]
    stats = [json.loads(p.read_text()) for p in (up_run.out / "stats").glob("*.json")]
    senders = [s for s in stats if s["role"] in ("sim", "agent")]
    assert len(senders) == AGENTS + 1
    check = check_recording(up_run.record, senders)
    assert check.lossless, check.missing
    # Topic by topic. A broadcast published again (a tick the sim had to ask for twice) is kept
    # once, the copy dropped as a replay: only broadcasts may differ, by exactly those copies.
    assert set(check.published) == set(check.recorded)
    for topic, sent in check.published.items():
        if topic.endswith("/state"):
            assert check.recorded[topic] <= sent
        else:
            assert check.recorded[topic] == sent, topic
    states = [t for t in check.published if t.endswith("/state")]
    assert sum(check.published[t] - check.recorded[t] for t in states) == check.replays_rejected
    kinds = {keys.view_kind(t) or keys.parse_key(t).kind for t in check.recorded}
    assert kinds == {"telemetry", "clock", "sim_status", "state", "cmd", "diag", "scene", "metrics"}
    meta = mcaplog.summarize_log(up_run.record).metadata
    assert json.loads(meta["flockz.recorder"]["lost_agents"]) == []
    assert meta["flockz.run"]["scenario"] == "demo" and meta["flockz.run"]["seed"] == "4"


#: Zenoh's lease for the stopped-recorder test's router and recorder: longer than the test's
#: longest stop (the sim's exit, waited for up to 60 s, and a second).
LONG_LEASE_MS = 90_000


def test_a_recorder_still_reading_after_the_sim_has_gone_gets_all_it_published(tmp_path: Path) -> None:
    """The recorder stops reading (SIGSTOP) for the last fiftieth of the flight and until a second
    after the sim has exited, so that the sim's last scenes (7 kB, over Zenoh's shared-memory
    threshold) reach it only once their sender is gone. Nothing is lost: payloads are sent
    inline, never as references into the sender's shared memory (which then lost them).

    A reader stopped for longer than Zenoh's lease (10 s by default) loses what the stop held,
    whatever room the buffers have: the router, hearing nothing from it, closes its link, or the
    reader closes it itself on waking (docs/architecture.md, section 11). The stop lasts as long as
    the sim takes to exit, which a loaded machine can stretch past that, so the router and the
    recorder of this run hold their links for 90 s. The swarm flies in real time: what is sent
    while the recorder is stopped (0.6 s of traffic) must fit in the transport's buffers, which
    hold far more. The sim's status comes every 0.25 s, so the first at or after 29.4 s comes
    before the last scene at 30 s."""
    sc = harness.scenario(duration=30.0, agents=10)
    record = tmp_path / "run.mcap"
    lease = {"transport": {"link": {"tx": {"lease": LONG_LEASE_MS}}},
             "scouting": {"multicast": {"enabled": False}}}
    router_config = tmp_path / "router.json5"
    router_config.write_text(json.dumps({"mode": "router", **lease}))
    recorder_config = tmp_path / "recorder.json5"
    recorder_config.write_text(json.dumps(lease))
    stopped: list[float] = []
    stopped_at: list[float] = []
    # How long the recorder was stopped, and how long after the stop the sim exited (wall s).
    timing: dict[str, float] = {}

    def slow_recorder(swarm: Swarm) -> None:
        recorder = swarm.children["recorder"].proc
        swarm.wait_until(lambda s: s.t >= 0.98 * sc.duration, 120.0)
        os.kill(recorder.pid, signal.SIGSTOP)
        start = time.monotonic()
        try:
            if swarm.children["sim"].poll() is None:
                stopped_at.append(swarm.snapshot().t)
            swarm.children["sim"].proc.wait(60.0)
            stopped.append(time.monotonic())
            timing["sim exited after"] = stopped[0] - start
            time.sleep(1.0)  # the reader stays behind well after its sender's exit
        finally:
            os.kill(recorder.pid, signal.SIGCONT)
            timing["stopped for"] = time.monotonic() - start

    outcome = harness.fly(tmp_path, sc, record=record, during=slow_recorder, clock="realtime",
                          router_config=router_config, listen=[f"tcp/127.0.0.1:{transport.free_port()}"],
                          recorder_args=["--zenoh-config", str(recorder_config)])
    assert stopped and outcome.code == 0, outcome.reason
    # The recorder was stopped while the sim still had scenes to send (the last at t = 30 s).
    assert stopped_at and stopped_at[0] < sc.duration, stopped_at
    assert outcome.sim_stats is not None
    check = check_recording(record, [outcome.sim_stats, *outcome.agent_stats.values()])
    assert check.lossless, (check.missing, timing)
    scenes = keys.scene_key(outcome.sim_stats["swarm"])
    assert check.recorded["/flockz/scene"] == outcome.sim_stats["published"][scenes] == 61


def test_every_channel_decodes_with_a_reader_that_does_not_import_flockz(up_run: UpRun) -> None:
    script = textwrap.dedent("""
        import json, sys, warnings
        from mcap.reader import make_reader
        from google.protobuf import descriptor_pb2, descriptor_pool, message_factory, unknown_fields
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            from foxglove.messages import SceneUpdate
        try:
            import jsonschema
        except ImportError:
            jsonschema = None
        counts, validators, scenes = {}, {}, 0
        published = SceneUpdate.get_schema()  # Foxglove's own, from the installed SDK
        with open(sys.argv[1], "rb") as f:
            reader = make_reader(f)
            for schema, channel, message in reader.iter_messages():
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
                if channel.message_encoding == "protobuf":
                    assert (schema.name, schema.encoding, schema.data) == (
                        published.name, published.encoding, published.data)
                    if "cls" not in validators:
                        pool = descriptor_pool.DescriptorPool()
                        for proto in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
                            pool.Add(proto)
                        validators["cls"] = message_factory.GetMessageClass(
                            pool.FindMessageTypeByName(schema.name))
                    scene = validators["cls"].FromString(message.data)
                    assert not len(unknown_fields.UnknownFieldSet(scene))
                    assert sum(e.id.startswith("drone/") for e in scene.entities) == 10
                    scenes += 1
                    continue
                assert channel.message_encoding == "json" and schema.encoding == "jsonschema"
                assert schema.name.startswith("flockz.")
                msg = json.loads(message.data)
                if jsonschema is not None:
                    if schema.id not in validators:
                        validators[schema.id] = jsonschema.Draft202012Validator(json.loads(schema.data))
                    validators[schema.id].validate(msg)
            attachments = [a.name for a in reader.iter_attachments()]
        assert scenes == 61, scenes
        assert "flockz" not in sys.modules and not any(m.startswith("flockz.") for m in sys.modules)
        print(json.dumps({"counts": counts, "attachments": attachments}))
    """)
    proc = subprocess.run([sys.executable, "-c", script, str(up_run.record)], capture_output=True, text=True,
                          timeout=120, check=False, cwd="/")
    assert proc.returncode == 0, proc.stderr
    found = json.loads(proc.stdout)
    summary = mcaplog.summarize_log(up_run.record)
    assert found["counts"] == summary.topics
    assert found["attachments"] == [mcaplog.SCENARIO_ATTACHMENT]


def test_the_foxglove_layout_shows_what_a_real_recording_holds(up_run: UpRun) -> None:
    """deploy/foxglove/flockz-layout.json against the recording of a real run, read with the mcap
    library and the protobuf runtime (not flockz): every topic a panel names is a channel of the
    file, every field a plot or the table reads is in its messages, and the 3D panel's follow frame
    is the frame of the scene's entities. (The layout was never opened in the Foxglove app here.)"""
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    from mcap.reader import make_reader

    assert up_run.returncode == 0, up_run.stderr[-3000:]
    layout_path = Path(__file__).resolve().parents[2] / "deploy" / "foxglove" / "flockz-layout.json"
    panels = json.loads(layout_path.read_text())["configById"]
    frame_ids: set[str] = set()
    fields: dict[str, set[str]] = {}
    with open(up_run.record, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        channels = {c.topic: c for c in summary.channels.values()}
        scene_cls = None
        for schema, channel, message in reader.iter_messages(topics=["/flockz/scene", "/flockz/metrics"]):
            if channel.message_encoding == "protobuf":
                if scene_cls is None:
                    pool = descriptor_pool.DescriptorPool()
                    for proto in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
                        pool.Add(proto)
                    scene_cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
                frame_ids |= {e.frame_id for e in scene_cls.FromString(message.data).entities}
            else:
                fields.setdefault(channel.topic, set()).update(json.loads(message.data))
    three_d = panels["3D!flockz"]
    assert three_d["topics"] and set(three_d["topics"]) <= set(channels)
    assert channels["/flockz/scene"].message_encoding == "protobuf"
    assert frame_ids and three_d["followTf"] in frame_ids
    plotted = [p["value"] for name, cfg in panels.items() if name.startswith("Plot!") for p in cfg["paths"]]
    assert plotted
    for path in plotted:
        topic, field = path.split(".", 1)
        assert topic in channels and field in fields[topic], path
    table = panels["Table!links"]["topicPath"]
    assert table in channels and {"delivered", "dropped", "late"} <= fields[table]


def test_the_scene_shows_each_drone_where_its_telemetry_of_the_same_tick_puts_it(up_run: UpRun) -> None:
    telemetry: dict[float, dict[int, list[float]]] = {}
    for topic, _log, _pub, msg in mcaplog.read_log(up_run.record):
        if keys.view_kind(topic) is None and keys.parse_key(topic).kind == keys.TELEMETRY:
            telemetry.setdefault(msg["t"], {})[msg["id"]] = msg["pos"]
    scenes = list(mcaplog.iter_scenes(up_run.record))
    assert len(scenes) == len(telemetry) == round(DURATION / 0.5) + 1
    for _log, view in scenes:
        t = scene.scene_time(view)
        assert scene.positions_of(view) == {i: tuple(p) for i, p in telemetry[t].items()}
        # Each agent's two chosen neighbours are lines (at the last tick, where nobody decides,
        # those of the tick before).
        lines = next(e for e in view["entities"] if e["id"] == "neighbours")["lines"]
        assert len(lines[0]["indices"]) == 2 * 2 * AGENTS
    metrics = [m for topic, _l, _p, m in mcaplog.read_log(up_run.record) if topic == "/flockz/metrics"]
    assert [m["t"] for m in metrics] == sorted(telemetry)
    assert metrics[-1]["delivered"] == 90 * 60 and metrics[-1]["dropped"] == 0


def test_analyze_computes_the_metrics_and_draws_the_figure_from_the_log(up_run: UpRun,
                                                                         tmp_path: Path) -> None:
    proc = cli(["analyze", str(up_run.record), "--out", str(tmp_path / "an")], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "mean polarization P" in proc.stdout
    assert (tmp_path / "an.png").stat().st_size > 0
    summary = json.loads((tmp_path / "an.summary.json").read_text())["summary"]
    truth = RunResult.load(up_run.out / "demo-seed4.npz")
    # paper-sim has no GPS noise: the logged telemetry is the truth, the metrics agree.
    assert summary["mean_p"] == pytest.approx(truth.summary["mean_p"], rel=1e-9)
    assert summary["mean_d"] == pytest.approx(truth.summary["mean_d"], rel=1e-9)
    assert summary["collisions"] == truth.summary["collisions"]
    # The agents' links, from their diagnostics: perfect links, every broadcast delivered (the
    # last diagnostics are of tick 59, after 60 broadcasts on each of the 90 links).
    assert "links (each agent's last diagnostics, tick 59): 10 agents, 90 links" in proc.stdout
    links = json.loads((tmp_path / "an.summary.json").read_text())["links"]
    assert (links["delivered"], links["dropped"], links["late"]) == (90 * 60, 0, 0)


def test_link_report_counts_what_the_links_lost(tmp_path: Path) -> None:
    sc = Scenario.builtin("demo").replace(agents=6, duration=60.0).with_params(
        loss_model="bernoulli", p_loss=0.3, l0=0.2, jitter=0.6)
    report = link_report(batch_to_mcap(flockz.simulate(sc, 5, messages=True), tmp_path / "lossy.mcap"))
    assert report is not None and report["agents"] == 6 and report["tick"] == 119
    # 120 broadcasts on each of 30 links, less those of retired links and those still in flight.
    counted = report["delivered"] + report["dropped"] + report["late"]
    assert 0.9 * 30 * 120 < counted <= 30 * 120
    assert 0.25 < report["dropped_fraction"] < 0.35
    assert report["late"] > 0  # jitter above the broadcast period reorders some messages
    perfect = batch_to_mcap(flockz.simulate(sc.with_params(loss_model="none", p_loss=0.0, l0=0.0, jitter=0.0),
                                            5, messages=True), tmp_path / "perfect.mcap")
    assert link_report(perfect) == {"agents": 6, "links": 30, "delivered": 30 * 120, "dropped": 0, "late": 0,
                                    "dropped_fraction": 0.0, "tick": 119}
    assert link_report(_log_without_diagnostics(tmp_path)) is None


def _log_without_diagnostics(tmp_path: Path) -> Path:
    """A log with telemetry and no diagnostics."""
    path = tmp_path / "nodiag.mcap"
    with mcaplog.McapLogger(path) as log:
        log.log(keys.telemetry_key("x", 0), wire.example("Telemetry"), 1, 1)
    return path


def test_replay_republishes_every_recorded_message(up_run: UpRun) -> None:
    received: dict[str, int] = {}
    lock = threading.Lock()

    def count(sample: zenoh.Sample) -> None:
        with lock:
            key = str(sample.key_expr)
            received[key] = received.get(key, 0) + 1

    swarm = mcaplog.summarize_log(up_run.record).metadata["flockz.run"]["swarm"]
    with transport.EmbeddedRouter() as router:
        assert router.session is not None
        sub = transport.declare_subscriber(router.session, keys.all_keys(swarm), count)
        proc = cli(["replay", str(up_run.record), "--rate", "0", "--connect", router.endpoint],
                   cwd=up_run.out)
        assert proc.returncode == 0, proc.stderr
        # On the keys they were heard on: the view's channels go back to the swarm's view keys.
        recorded = mcaplog.summarize_log(up_run.record).topics
        expected = {keys.key_of_topic(t, swarm): n for t, n in recorded.items() if not t.endswith("/events")}
        deadline = 30.0
        start = time.monotonic()
        while time.monotonic() - start < deadline:
            with lock:
                if received == expected:
                    break
            time.sleep(0.1)
        sub.undeclare()
    assert received == expected


def test_replay_keeps_the_relative_timing_divided_by_the_rate(tmp_path: Path) -> None:
    sc = Scenario.builtin("demo").replace(agents=3, duration=4.0)
    log = batch_to_mcap(flockz.simulate(sc, 1, messages=True), tmp_path / "short.mcap", swarm="timing")
    arrivals: list[float] = []
    with transport.EmbeddedRouter() as router:
        assert router.session is not None
        sub = transport.declare_subscriber(router.session, keys.telemetry_key("timing", 0),
                                           lambda s: arrivals.append(time.monotonic()))
        proc = cli(["replay", str(log), "--rate", "4", "--connect", router.endpoint], cwd=tmp_path)
        assert proc.returncode == 0, proc.stderr
        time.sleep(0.5)
        sub.undeclare()
    assert len(arrivals) == 9
    # 4 s of sim time at rate 4: vehicle 0's telemetry of ticks 0 to 8 comes about a second apart
    # in all (no upper bound asserted).
    assert arrivals[-1] - arrivals[0] >= 0.9


def test_the_batch_engine_writes_the_recording_of_the_same_run(up_run: UpRun, tmp_path: Path) -> None:
    sc = Scenario.load(up_run.out / "demo.toml")
    path = batch_to_mcap(flockz.simulate(sc, 4, messages=True), tmp_path / "batch.mcap")
    # Message for message: telemetry, clocks, broadcasts, commands and diagnostics of 60 ticks.
    assert assert_same_messages(up_run.record, path) > AGENTS * 4 * round(DURATION / 0.5)
    batch_log, up_log = mcaplog.summarize_log(path), mcaplog.summarize_log(up_run.record)
    swarm = up_log.metadata["flockz.run"]["swarm"]
    # The same channels with the same schemas; only presence events need processes.
    assert {t.replace(f"/{swarm}/", "/batch/"): s for t, s in up_log.schemas.items()
            if keys.view_kind(t) or keys.parse_key(t).kind != keys.EVENTS} == batch_log.schemas
    assert batch_log.attachments.get(mcaplog.SCENARIO_ATTACHMENT, 0) > 0


def test_a_batch_log_with_intruder_and_schedule_reads_back_into_the_run(tmp_path: Path) -> None:
    doc = Scenario.builtin("demo").replace(agents=6, duration=20.0).to_dict()
    doc["intruder"] = {"enabled": True, "start": 5.0, "attack_angles": [0.0], "approaches": 0}
    doc["schedule"] = [{"t": 10.0, "param": "g_ali", "value": 0.1}]
    sc = Scenario.from_dict(doc)
    batch = flockz.simulate(sc, 4, messages=True)
    path = batch_to_mcap(batch, tmp_path / "batch.mcap")
    kinds = {keys.view_kind(t) or keys.parse_key(t).kind for t in mcaplog.summarize_log(path).topics}
    assert kinds == {"telemetry", "intruder", "params", "clock", "sim_status", "state", "cmd", "diag",
                     "scene", "metrics"}
    # The intruder is in the scene while it is in play, and deleted from it before.
    seen = [any(e["id"] == "intruder/0" for e in view.get("entities", []))
            for _, view in mcaplog.iter_scenes(path)]
    assert seen == [bool(a >= 0) for a in batch.series["intruder_approach"]] and any(seen)
    back, info = result_from_mcap(path)
    assert not info["resampled"]
    assert np.array_equal(back.pos, batch.pos) and np.array_equal(back.vel, batch.vel)
    assert np.allclose(back.P, batch.P, rtol=0, atol=1e-12)
    assert np.array_equal(back.g_ali, batch.g_ali)
    assert np.array_equal(np.isfinite(back.intruder_pos), np.isfinite(batch.intruder_pos))


def test_analyze_resamples_a_1_hz_log_as_the_paper_did(tmp_path: Path) -> None:
    sc = Scenario.builtin("field").replace(agents=5, duration=60.0, record_every=2)
    path = batch_to_mcap(flockz.simulate(sc, 2, messages=True), tmp_path / "field.mcap")
    result, info = result_from_mcap(path, rate=10.0)
    assert info["resampled"] and info["raw_rate_hz"] == pytest.approx(1.0)
    assert np.allclose(np.diff(result.t), 0.1)
    proc = cli(["analyze", str(path)], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    assert "resampled at 10 Hz" in proc.stdout
    assert (tmp_path / "field.png").exists()


def test_a_split_recording_of_a_real_run_loses_nothing_and_analyzes_whole(tmp_path: Path) -> None:
    """flockz up --record-split-minutes: a realtime run recorded as several files; every message
    every process published is in one of them, and analyze given the first reads them all."""
    record = tmp_path / "split.mcap"
    duration = 16.0
    proc = cli(["up", "demo", "--agents", "3", "--duration", str(duration), "--clock", "realtime",
                "--set", "t_skip=2", "--out", str(tmp_path / "up"), "--record", str(record),
                "--record-split-minutes", "0.05", "--no-status", "--no-figures"], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "nothing lost" in proc.stdout
    parts = mcaplog.log_parts(record)
    assert len(parts) >= 3, parts  # 3 s per file over a flight of 16 s
    stats = [json.loads(p.read_text()) for p in (tmp_path / "up" / "stats").glob("*.json")]
    check = check_recording(record, [s for s in stats if s["role"] in ("sim", "agent")])
    assert check.lossless, (check.missing, check.recorded)
    telemetry = keys.telemetry_key(mcaplog.summarize_log(record).metadata["flockz.run"]["swarm"], 0)
    per_part = [mcaplog.summarize_log(p).topics.get(telemetry, 0) for p in parts[1:]]
    assert all(n > 0 for n in per_part[:-1])  # every full part holds telemetry of its stretch
    an = cli(["analyze", str(record), "--out", str(tmp_path / "an")], cwd=tmp_path)
    assert an.returncode == 0, an.stderr[-3000:]
    truth = RunResult.load(next((tmp_path / "up").glob("*.npz")))
    summary = json.loads((tmp_path / "an.summary.json").read_text())["summary"]
    assert summary["samples"] == truth.summary["samples"]
