"""``flockz bench --distributed``: the distributed runtime's speed, measured on this machine.

Real OS processes on an embedded loopback router: the lockstep flight (10 agents, 300 s, with and
without the recorder, and with ``flockz live`` and a viewer, checked bit-identical to the batch
engine); the realtime swarm (50 agents, 2 minutes: missed ticks, broadcast delivery latency,
memory per process; again with the live viewer, its dropped frames); the ``flockz view`` page's
open time in headless chromium; the recorder's throughput; and two floors measured in the same
run, one publisher to 49 do-nothing processes and the mesh of 50 processes broadcasting at the
agents' phases and doing nothing else, which say how much of the realtime tail is the machine's.
Figures are measurements of this run, never constants; nothing here asserts a speed
(docs/performance.md keeps the record).
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from flockz.bus import keys, transport, wire
from flockz.logs import mcap as mcaplog
from flockz.model.batch import simulate
from flockz.model.scenario import Scenario
from flockz.runtime.agent import default_phase, pooled_percentile
from flockz.runtime.launcher import Swarm, SwarmSpec, check_recording, child_env, process_command


def demo_scenario(agents: int, duration: float) -> Scenario:
    """The demo scenario with ``agents`` agents, its initial disc widened to fit them."""
    sc = Scenario.builtin("demo")
    r_init = max(float(sc.params["r_init"]), 1.2 * math.sqrt(agents))
    return sc.with_params(r_init=r_init).replace(agents=agents, duration=duration)


def _bit_identical(result: Any, scenario: Scenario, seed: int) -> bool:
    batch = simulate(scenario, seed)
    return all(np.array_equal(batch.series[k], result.series[k], equal_nan=True)
               for k in ("t", "pos", "vel", "phi_r", "P", "D", "dmin"))


class _Viewer:
    """A Foxglove WebSocket client on a thread: subscribes to every channel ``flockz live``
    advertises and reads every frame until closed (what a connected viewer costs the swarm)."""

    PROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]

    def __init__(self, port: int) -> None:
        self.frames = 0
        self._ws: Any = None
        self._error: BaseException | None = None
        self._connected = threading.Event()
        self._thread = threading.Thread(target=self._read, args=(port,), daemon=True)
        self._thread.start()
        if not self._connected.wait(60.0):
            raise RuntimeError(f"no WebSocket connection to flockz live on port {port}")
        if self._error is not None:
            raise RuntimeError(f"cannot connect to flockz live on port {port}: {self._error}")

    def _read(self, port: int) -> None:
        import json

        from websockets.sync.client import connect

        try:
            with connect(f"ws://127.0.0.1:{port}", subprotocols=self.PROTOCOLS,  # type: ignore[arg-type]
                         open_timeout=30, max_size=None) as ws:
                self._ws = ws
                self._connected.set()
                while True:
                    data = ws.recv()
                    if isinstance(data, str):
                        msg = json.loads(data)
                        if msg.get("op") == "advertise":
                            subs = [{"id": c["id"], "channelId": c["id"]} for c in msg["channels"]]
                            ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    else:
                        self.frames += 1
        except Exception as exc:  # closed (or never open: said by __init__)
            if not self._connected.is_set():
                self._error = exc
                self._connected.set()

    def close(self) -> int:
        self._ws.close()
        self._thread.join(10.0)
        return self.frames


def _live_port(swarm: Swarm, timeout: float = 60.0) -> int:
    log = swarm.children["live"].log_path
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        text = log.read_text(errors="replace")
        if "ws://" in text:
            return int(text.split("ws://")[1].split()[0].rsplit(":", 1)[1])
        time.sleep(0.05)
    raise RuntimeError("flockz live did not say where it serves")


def lockstep_figures(agents: int = 10, duration: float = 300.0, record: bool = False, seed: int = 1,
                     workdir: Path | None = None, live: bool = False) -> dict[str, Any]:
    """One lockstep run of the demo scenario with ``agents`` agent processes (with ``live``:
    ``flockz live`` too, and a viewer connected to it that reads every frame)."""
    sc = demo_scenario(agents, duration)
    with tempfile.TemporaryDirectory(prefix="flockz-bench-") as tmp:
        work = Path(workdir or tmp)
        rec = work / "bench.mcap" if record else None
        spec = SwarmSpec(scenario=sc, workdir=work, seed=seed, status=False, record=rec, timeout=900.0,
                         live="127.0.0.1:0" if live else None)
        viewer: _Viewer | None = None
        with Swarm(spec) as swarm:
            swarm.start()
            if live:
                viewer = _Viewer(_live_port(swarm))
            out = swarm.wait()
        frames = viewer.close() if viewer is not None else 0
        if out.result is None or out.sim_stats is None:
            return {"ok": False, "reason": out.reason}
        s = out.sim_stats
        figures: dict[str, Any] = {
            "ok": True,
            "agents": agents,
            "sim_s": s["sim_s"],
            "ticks": s["ticks"],
            "flight_wall_s": s["flight_wall_s"],
            "rtf": s["rtf"],
            "ms_per_tick": 1000.0 * s["flight_wall_s"] / max(1, s["ticks"]),
            "total_wall_s": out.wall_s,
            "missed": s["missed_total"],
            "bit_identical_to_batch": _bit_identical(out.result, Scenario.load(work / f"{sc.name}.toml"),
                                                     seed),
            "agent_rss_mb": statistics.mean(a["max_rss_kb"] for a in out.agent_stats.values()) / 1024,
        }
        if rec is not None:
            check = check_recording(rec, [out.sim_stats, *out.agent_stats.values()])
            figures.update(recorded=sum(check.recorded.values()), published=check.total_published,
                           lossless=check.lossless, record_kb=rec.stat().st_size / 1024)
        if live:
            figures.update(_live_stats(work), viewer_frames=frames)
        return figures


def live_pairs(agents: int = 10, duration: float = 300.0, pairs: int = 3, seed: int = 1) -> dict[str, Any]:
    """The lockstep flight with ``flockz live`` and a reading viewer against the same flight
    without, in ``pairs`` interleaved pairs (the order alternating, so that a trend in the
    machine's load falls on both arms): each pair's ratio of flight wall times, their median and
    spread. The figures of the first pair's runs are ``without[0]`` and ``with_live[0]``."""
    without: list[dict[str, Any]] = []
    with_live: list[dict[str, Any]] = []
    loads: list[float] = []
    for k in range(pairs):
        loads.append(os.getloadavg()[0])
        for live in ((False, True) if k % 2 == 0 else (True, False)):
            (with_live if live else without).append(lockstep_figures(agents, duration, seed=seed, live=live))
    ok = all(r.get("ok") for r in without + with_live)
    out: dict[str, Any] = {"ok": ok, "pairs": pairs, "without": without, "with_live": with_live,
                           "load_1min": loads}
    if not ok:
        failed = next(r for r in without + with_live if not r.get("ok"))
        out["reason"] = failed.get("reason", "a run failed")
        return out
    ratios = [w["flight_wall_s"] / b["flight_wall_s"] for w, b in zip(with_live, without, strict=True)]
    out.update(ratios=ratios, ratio_median=statistics.median(ratios), ratio_min=min(ratios),
               ratio_max=max(ratios), without_s=[r["flight_wall_s"] for r in without],
               with_live_s=[r["flight_wall_s"] for r in with_live])
    return out


def _live_stats(work: Path) -> dict[str, Any]:
    import json

    try:
        stats = json.loads((work / "stats" / "live.json").read_text())
    except (OSError, ValueError):
        return {"live_served": -1, "live_dropped": -1}
    return {"live_served": stats["served"], "live_dropped": stats["dropped"]}


def realtime_figures(agents: int = 50, duration: float = 120.0, seed: int = 1, live: bool = False
                     ) -> dict[str, Any]:
    """One realtime run of the demo scenario (2 Hz control) with ``agents`` agent processes (with
    ``live``: ``flockz live`` and a viewer reading every frame, whose drops are counted)."""
    sc = demo_scenario(agents, duration)
    with tempfile.TemporaryDirectory(prefix="flockz-bench-") as tmp:
        spec = SwarmSpec(scenario=sc, workdir=Path(tmp), seed=seed, clock="realtime", status=False,
                         timeout=duration + 600.0, sim_args=["--wait", "600"], agent_args=["--wait", "600"],
                         live="127.0.0.1:0" if live else None)
        viewer: _Viewer | None = None
        with Swarm(spec) as swarm:
            swarm.start()
            if live:
                viewer = _Viewer(_live_port(swarm))
            started = time.monotonic()
            if not swarm.wait_until(lambda st: st.state == "running", 600.0):
                swarm.stop(graceful=False)
                return {"ok": False, "reason": "the agents did not all come up"}
            startup = time.monotonic() - started
            rss = _sample_rss(swarm, after=min(30.0, duration / 2))
            out = swarm.wait()
        frames = viewer.close() if viewer is not None else 0
        live_figures = {**_live_stats(Path(tmp)), "viewer_frames": frames,
                        "view_frames_published": sum(n for k, n in out.sim_stats["published"].items()
                                                     if "/view/" in k)} if live and out.sim_stats else {}
        if out.sim_stats is None or out.result is None:
            return {"ok": False, "reason": out.reason}
        s = out.sim_stats
        lat = [a["state_latency"] for a in out.agent_stats.values() if a["state_latency"].get("count")]
        hists = [x["histogram"] for x in lat]
        peak_rss = [a["max_rss_kb"] / 1024 for a in out.agent_stats.values()]
        return {
            "ok": True,
            "agents": agents,
            "sim_s": s["sim_s"],
            "startup_s": startup,
            "missed_fraction": s["missed_fraction"],
            "missed": s["missed_total"],
            "agent_ticks": s["ticks"] * agents,
            "late_commands": s["late_commands"],
            "latency_samples": sum(x["count"] for x in lat),
            "latency_p50_ms": pooled_percentile(hists, 50),
            "latency_p99_ms": pooled_percentile(hists, 99),
            "latency_max_ms": max((x["max_ms"] for x in lat), default=float("nan")),
            "agent_rss_mb_now": rss,
            "agent_rss_mb_peak_mean": statistics.mean(peak_rss) if peak_rss else float("nan"),
            "agent_rss_mb_peak_max": max(peak_rss, default=float("nan")),
            **live_figures,
        }


def page_figures(agents: int = 10, duration: float = 300.0, seed: int = 1) -> dict[str, Any]:
    """``flockz view``'s page of a batch run, opened from disk in headless chromium: its size and
    the time from the navigation to the plot drawn (None without chromium or selenium)."""
    import shutil

    from flockz.model.page import write_page

    chromium, driver_path = shutil.which("chromium"), shutil.which("chromedriver")
    if chromium is None or driver_path is None:
        return {"ok": False, "reason": "chromium and chromedriver are not installed"}
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        return {"ok": False, "reason": "selenium is not installed"}
    run = simulate(demo_scenario(agents, duration), seed)
    with tempfile.TemporaryDirectory(prefix="flockz-bench-") as tmp:
        started = time.perf_counter()
        page = write_page(run, Path(tmp) / "run.html")
        write_s = time.perf_counter() - started
        opts = webdriver.ChromeOptions()
        opts.binary_location = chromium
        for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--window-size=1400,900",
                    "--use-angle=swiftshader", "--enable-unsafe-swiftshader"):
            opts.add_argument(arg)
        driver = webdriver.Chrome(service=Service(driver_path), options=opts)
        try:
            opens = []
            for _ in range(3):
                driver.get("about:blank")
                started = time.perf_counter()
                driver.get(page.as_uri())
                while not driver.execute_script("const g = document.querySelector('.js-plotly-plot');"
                                                "return !!(g && g._fullLayout);"):
                    time.sleep(0.01)
                opens.append(time.perf_counter() - started)
        finally:
            driver.quit()
        return {"ok": True, "agents": agents, "sim_s": duration, "frames": len(run.series["t"]),
                "page_mb": page.stat().st_size / 1e6, "write_s": write_s, "open_s": opens,
                "open_s_median": statistics.median(opens)}


def _sample_rss(swarm: Swarm, after: float) -> float:
    """Mean resident memory (MB) of the agent processes, ``after`` seconds into the flight."""
    import psutil

    time.sleep(after)
    values = []
    for name, child in swarm.children.items():
        if name.startswith("agent"):
            with contextlib.suppress(psutil.Error):
                values.append(psutil.Process(child.pid).memory_info().rss / 2**20)
    return statistics.mean(values) if values else float("nan")


def recorder_figures(messages: int = 50_000, topics: int = 50) -> dict[str, Any]:
    """Messages per second a recorder process writes: ``messages`` telemetry samples on ``topics``
    keys, sent as fast as Zenoh takes them; the time is from the first sent to the file closed,
    less the recorder's linger (stopped as soon as the router has taken every message). Checks
    that the file holds every one."""
    swarm = "benchrec"
    with tempfile.TemporaryDirectory(prefix="flockz-bench-") as tmp, transport.EmbeddedRouter() as router:
        out = Path(tmp) / "rec.mcap"
        linger = 1.0
        proc = subprocess.Popen(
            process_command("record", str(out), "--swarm", swarm, "--linger", str(linger), "--quiet",
                           "--connect", router.endpoint),
            env=child_env({"FLOCKZ_PARENT_PIPE": "0"}), stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
        assert router.session is not None
        ready = _wait_token(router.session, keys.alive_recorder_key(swarm), 60.0)
        if not ready:
            proc.kill()
            return {"ok": False, "reason": "the recorder did not start"}
        session = transport.open_session("client", [router.endpoint])
        try:
            pubs = [transport.declare_publisher(session, keys.telemetry_key(swarm, i)) for i in range(topics)]
            for pub in pubs:
                transport.wait_matching(pub, 10.0)
            example = wire.example("Telemetry")
            payloads = [wire.encode("Telemetry", {**example, "id": i % topics, "tick": i // topics,
                                                  "t": (i // topics) * 0.5}) for i in range(messages)]
            start = time.perf_counter()
            for i, data in enumerate(payloads):
                pubs[i % topics].put(data)
            sent = time.perf_counter() - start
            # The stop once the router has taken every message: what the recorder then lacks it
            # lost, and its linger, counted from the later of its last arrival and the stop,
            # starts about when the last message reaches it.
            transport.flush(session)
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(600.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                return {"ok": False, "reason": "the recorder did not finish"}
            elapsed = time.perf_counter() - start - linger
        finally:
            session.close()
        summary = mcaplog.summarize_log(out)
        recorded = sum(n for t, n in summary.topics.items() if not t.endswith("/events"))
    return {"ok": True, "messages": messages, "recorded": recorded, "lossless": recorded == messages,
            "publish_s": sent, "elapsed_s": elapsed, "msgs_per_s": messages / elapsed}


_FANOUT_KEY = "flockz/benchfanout/data"
_FANOUT_STOP = b"stop"


def _fanout_subscriber() -> None:
    """Child of :func:`fanout_floor_figures`: ``argv = [endpoint, out.json]``. Stamps every
    sample's arrival against its sender's stamp, as an agent does, and does nothing else."""
    import json
    import threading

    endpoint, out = sys.argv[1], sys.argv[2]
    transport.use_one_runtime_thread()
    session = transport.open_session("client", [endpoint])
    latencies: list[int] = []
    done = threading.Event()

    def on_sample(sample: Any) -> None:
        arrival = time.time_ns()
        if sample.payload.to_bytes() == _FANOUT_STOP:
            done.set()
            return
        sent = transport.sample_time_ns(sample)
        if sent is not None:
            latencies.append(arrival - sent)

    sub = transport.declare_subscriber(session, _FANOUT_KEY, on_sample, direct=True)
    token = transport.declare_token(session, f"flockz/benchfanout/alive/{os.getpid()}")
    done.wait(600.0)
    Path(out).write_text(json.dumps(latencies))
    del sub, token
    session.close()


def _floor_latencies(code: str, children: int, argv: Callable[[int, str, str], list[str]],
                     alive_key: str, pub_key: str, drive: Callable[[Any], None], wait_s: float,
                     what: str) -> np.ndarray | str:
    """Run a floor: ``children`` processes (``python -c code`` with ``argv(i, endpoint, out)``) on
    an embedded router; once all their ``alive_key`` tokens are up and a publisher on ``pub_key``
    matches them, ``drive(publisher)``; then wait up to ``wait_s`` s for each to exit. Returns
    the latencies (ms) they wrote, pooled, or the reason there are none."""
    import json

    with tempfile.TemporaryDirectory(prefix="flockz-bench-") as tmp, transport.EmbeddedRouter() as router:
        outs = [Path(tmp) / f"child{i}.json" for i in range(children)]
        procs = [subprocess.Popen([sys.executable, "-c", code, *argv(i, router.endpoint, str(out))],
                                  env=child_env({"FLOCKZ_PARENT_PIPE": "0"}), stdin=subprocess.DEVNULL,
                                  stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
                 for i, out in enumerate(outs)]
        session = transport.open_session("client", [router.endpoint])
        try:
            deadline = time.monotonic() + 300.0
            while sum(1 for _ in session.liveliness().get(alive_key, timeout=2.0)) < children:
                if time.monotonic() > deadline or any(p.poll() is not None for p in procs):
                    return f"the {what} processes did not all come up"
                time.sleep(0.2)
            pub = transport.declare_publisher(session, pub_key)
            transport.wait_matching(pub, 10.0)
            time.sleep(1.0)  # let every child's subscriptions settle before the first sample
            drive(pub)
            for proc in procs:
                try:
                    proc.wait(wait_s)
                except subprocess.TimeoutExpired:
                    proc.kill()
        finally:
            for proc in procs:
                if proc.poll() is None:
                    proc.kill()
            session.close()
        lat = [np.asarray(json.loads(o.read_text()), dtype=float) for o in outs if o.exists()]
    if not lat or sum(x.size for x in lat) == 0:
        return "no sample arrived"
    return np.concatenate(lat) / 1e6


def _latency_figures(ms: np.ndarray) -> dict[str, Any]:
    p50, p99 = np.percentile(ms, [50, 99])
    return {"received": int(ms.size), "p50_ms": float(p50), "p99_ms": float(p99), "max_ms": float(ms.max())}


def fanout_floor_figures(subscribers: int = 49, samples: int = 600, gap: float = 0.01) -> dict[str, Any]:
    """Latency of one publisher's samples, ``gap`` s apart, to ``subscribers`` do-nothing processes."""

    def drive(pub: Any) -> None:
        payload = wire.encode("State", wire.example("State"))  # an agent broadcast's size
        for _ in range(samples):
            pub.put(payload)
            time.sleep(gap)
        for _ in range(3):
            pub.put(_FANOUT_STOP)
            time.sleep(0.2)

    ms = _floor_latencies("from flockz.bench.distributed import _fanout_subscriber; _fanout_subscriber()",
                          subscribers, lambda _i, endpoint, out: [endpoint, out],
                          "flockz/benchfanout/alive/*", _FANOUT_KEY, drive, 60.0, "subscriber")
    if isinstance(ms, str):
        return {"ok": False, "reason": ms}
    return {"ok": True, "subscribers": subscribers, "samples": samples, **_latency_figures(ms)}


_MESH_SWARM = "benchmesh"


def _mesh_member() -> None:
    """Child of :func:`mesh_floor_figures`: ``argv = [endpoint, id, members, period, periods,
    out.json]``. Broadcasts at its agent's phase once a period from the start time the parent
    publishes, and stamps every other member's broadcast as an agent does; nothing else. It stays
    until it has heard every broadcast of the others (or a minute more), however late they come."""
    import json
    import threading

    endpoint, ident, members = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    period, periods, out = float(sys.argv[4]), int(sys.argv[5]), sys.argv[6]
    expected = periods * (members - 1)
    transport.use_one_runtime_thread()
    session = transport.open_session("client", [endpoint])
    latencies: list[int] = []
    start: list[float] = []
    go, heard_all = threading.Event(), threading.Event()

    def on_state(sample: Any) -> None:
        arrival = time.time_ns()
        _ = str(sample.key_expr), sample.payload.to_bytes()  # what an agent reads of each sample
        sent = transport.sample_time_ns(sample)
        if sent is not None:
            latencies.append(arrival - sent)
            if len(latencies) >= expected:
                heard_all.set()

    def on_go(sample: Any) -> None:
        start.append(float(sample.payload.to_bytes()))
        go.set()

    subs = [transport.declare_subscriber(session, keys.all_states_key(_MESH_SWARM), on_state,
                                         remote_only=True, direct=True),
            transport.declare_subscriber(session, keys.clock_key(_MESH_SWARM), on_go)]
    pub = transport.declare_publisher(session, keys.state_key(_MESH_SWARM, ident))
    token = transport.declare_token(session, keys.alive_agent_key(_MESH_SWARM, ident))
    payload = wire.encode("State", {**wire.example("State"), "id": ident})
    transport.freeze_heap()
    if go.wait(600.0):
        phase = default_phase(ident)
        for k in range(periods):
            delay = start[0] + (k + phase) * period - time.time()
            if delay > 0:
                time.sleep(delay)
            pub.put(payload)
        heard_all.wait(60.0)
    Path(out).write_text(json.dumps(latencies))
    del subs, token
    session.close()


def mesh_floor_figures(members: int = 50, periods: int = 80, period: float = 0.5) -> dict[str, Any]:
    """Latency of ``members`` processes broadcasting to each other at their agents' phases."""

    def drive(go: Any) -> None:
        go.put(repr(time.time() + 1.0).encode())  # the start time, a second from now

    ms = _floor_latencies("from flockz.bench.distributed import _mesh_member; _mesh_member()", members,
                          lambda i, endpoint, out: [endpoint, str(i), str(members), str(period),
                                                    str(periods), out],
                          keys.alive_agent_keys(_MESH_SWARM), keys.clock_key(_MESH_SWARM), drive,
                          periods * period + 120.0, "member")
    if isinstance(ms, str):
        return {"ok": False, "reason": ms}
    return {"ok": True, "members": members, "periods": periods,
            "expected": members * (members - 1) * periods, **_latency_figures(ms)}


def _wait_token(session: Any, key: str, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if any(True for _ in session.liveliness().get(key, timeout=1.0)):
            return True
        time.sleep(0.1)
    return False


def run_distributed_bench(quick: bool = False, *, lockstep_agents: int = 10, lockstep_duration: float = 300.0,
                          realtime_agents: int = 50, realtime_duration: float = 120.0,
                          recorder_messages: int = 50_000, fanout_subscribers: int = 49,
                          mesh_periods: int = 80, page_duration: float = 300.0, live_pair_count: int = 3,
                          progress: bool = True) -> dict[str, Any]:
    """Measure the distributed runtime; ``quick`` shrinks every run (a smoke test, not figures)."""
    from flockz.bench.engine import machine

    if quick:
        lockstep_duration, realtime_agents, realtime_duration, recorder_messages = 60.0, 10, 20.0, 10_000
        page_duration, live_pair_count = 60.0, min(live_pair_count, 2)
        fanout_subscribers, mesh_periods = 10, 20

    def say(text: str) -> None:
        if progress:
            print(f"bench --distributed: {text}", file=sys.stderr, flush=True)

    result: dict[str, Any] = {"machine": machine(), "quick": quick}
    # Other work on the machine moves every figure here: the load is part of the result.
    result["load_before"] = os.getloadavg()
    say(f"lockstep, {lockstep_agents} agent processes, {lockstep_duration:g} s of flight, without and with "
        f"flockz live and a viewer reading every frame, {live_pair_count} interleaved pairs")
    pairs = live_pairs(lockstep_agents, lockstep_duration, live_pair_count)
    result["live_pairs"] = pairs
    result["lockstep"] = pairs["without"][0]
    result["lockstep_live"] = pairs["with_live"][0]
    say("lockstep again, with the recorder")
    result["lockstep_recorded"] = lockstep_figures(lockstep_agents, lockstep_duration, record=True)
    say(f"realtime, {realtime_agents} agent processes, {realtime_duration:g} s at 2 Hz")
    result["realtime"] = realtime_figures(realtime_agents, realtime_duration)
    say("realtime again, with flockz live and a viewer reading every frame")
    result["realtime_live"] = realtime_figures(realtime_agents, realtime_duration, live=True)
    say("flockz view: the page of a 300-s, 10-drone run, opened in headless chromium")
    result["page"] = page_figures(10, page_duration)
    say(f"recorder throughput, {recorder_messages} messages")
    result["recorder"] = recorder_figures(recorder_messages)
    say(f"fan-out floor, 1 publisher to {fanout_subscribers} do-nothing subscriber processes")
    result["fanout"] = fanout_floor_figures(fanout_subscribers)
    say(f"mesh floor, {realtime_agents} processes broadcasting to each other at their agents' phases")
    result["mesh"] = mesh_floor_figures(realtime_agents, mesh_periods)
    result["load_after"] = os.getloadavg()
    return result


def format_report(result: dict[str, Any]) -> str:
    """The figures as lines for a terminal."""
    lines = ["distributed runtime (agent processes over Zenoh, embedded router, loopback):"]

    def line(name: str, value: float, unit: str, note: str = "") -> None:
        tail = f"  ({note})" if note else ""
        lines.append(f"  {name:<58} {value:>12.4g} {unit}{tail}")

    for label, key in (("lockstep", "lockstep"), ("lockstep + live + viewer", "lockstep_live"),
                       ("lockstep + recorder", "lockstep_recorded")):
        r = result.get(key, {})
        if not r.get("ok"):
            lines.append(f"  {label}: failed: {r.get('reason', 'not run')}")
            continue
        line(f"{label}, N={r['agents']}: wall time of {r['sim_s']:g} s of flight", r["flight_wall_s"], "s",
             f"{r['rtf']:.1f}x real time, {r['ms_per_tick']:.2f} ms/tick, "
             f"bit-identical to batch: {'yes' if r['bit_identical_to_batch'] else 'NO'}")
        if "lossless" in r:
            line(f"{label}: messages recorded", r["recorded"], "msgs",
                 f"{r['published']} published, {'nothing lost' if r['lossless'] else 'LOSS'}, "
                 f"{r['record_kb']:.0f} kB")
        if "live_served" in r:
            line(f"{label}: view frames served", r["live_served"], "frames",
                 f"{r['live_dropped']} dropped, {r['viewer_frames']} read by the viewer")
    pairs = result.get("live_pairs", {})
    if pairs.get("ok"):
        ratios = ", ".join(f"{x:.2f}" for x in pairs["ratios"])
        line(f"lockstep with live + viewer / without, median of {pairs['pairs']} interleaved pairs",
             pairs["ratio_median"], "x", f"goal: at most 1.1; pairs {ratios}, spread "
             f"{pairs['ratio_min']:.2f}-{pairs['ratio_max']:.2f}")
        walls = " / ".join(f"{a:.2f} & {b:.2f}" for a, b in zip(pairs["without_s"], pairs["with_live_s"],
                                                                 strict=True))
        line("lockstep flight wall time without live, median of the pairs",
             statistics.median(pairs["without_s"]), "s", f"without & with, pair by pair: {walls}")
    elif pairs:
        lines.append(f"  lockstep with / without live: failed: {pairs.get('reason', 'not run')}")
    r = result.get("realtime", {})
    if r.get("ok"):
        line(f"realtime, N={r['agents']}, 2 Hz, {r['sim_s']:g} s: missed ticks", 100 * r["missed_fraction"],
             "%", f"{r['missed']} of {r['agent_ticks']} agent-ticks")
        line("realtime: state broadcast delivery latency p99", r["latency_p99_ms"], "ms",
             f"p50 {r['latency_p50_ms']:.2f} ms, max {r['latency_max_ms']:.1f} ms, "
             f"{r['latency_samples']} samples")
        line("realtime: resident memory per agent process", r["agent_rss_mb_now"], "MB",
             f"peak {r['agent_rss_mb_peak_mean']:.0f} MB mean, {r['agent_rss_mb_peak_max']:.0f} MB max")
    else:
        lines.append(f"  realtime: failed: {r.get('reason', 'not run')}")
    r = result.get("realtime_live", {})
    if r.get("ok"):
        line(f"realtime + live + viewer, N={r['agents']}: view frames dropped", r.get("live_dropped", -1),
             "frames", f"{r.get('live_served', -1)} served of {r.get('view_frames_published', -1)} "
             "published, "
             f"{r.get('viewer_frames', -1)} read; missed ticks {100 * r['missed_fraction']:.2f} %")
    else:
        lines.append(f"  realtime + live: failed: {r.get('reason', 'not run')}")
    r = result.get("page", {})
    if r.get("ok"):
        line(f"flockz view page, N={r['agents']}, {r['sim_s']:g} s: open in headless chromium",
             r["open_s_median"], "s", f"median of {len(r['open_s'])}, {r['page_mb']:.1f} MB, "
             f"{r['frames']} frames, written in {r['write_s']:.1f} s")
    else:
        lines.append(f"  flockz view page: not measured: {r.get('reason', 'not run')}")
    r = result.get("recorder", {})
    if r.get("ok"):
        line("recorder: messages written per second", r["msgs_per_s"], "msgs/s",
             f"{r['recorded']}/{r['messages']} recorded, {'nothing lost' if r['lossless'] else 'LOSS'}")
    else:
        lines.append(f"  recorder: failed: {r.get('reason', 'not run')}")
    r = result.get("fanout", {})
    if r.get("ok"):
        line(f"fan-out floor, 1 publisher to {r['subscribers']} do-nothing processes: p99", r["p99_ms"], "ms",
             f"p50 {r['p50_ms']:.2f} ms, max {r['max_ms']:.1f} ms, {r['received']} samples")
    else:
        lines.append(f"  fan-out floor: failed: {r.get('reason', 'not run')}")
    r = result.get("mesh", {})
    if r.get("ok"):
        line(f"mesh floor, {r['members']} do-nothing processes at 2 Hz, all to all: p99", r["p99_ms"], "ms",
             f"p50 {r['p50_ms']:.2f} ms, max {r['max_ms']:.1f} ms, {r['received']}/{r['expected']} samples")
    else:
        lines.append(f"  mesh floor: failed: {r.get('reason', 'not run')}")
    if "load_before" in result:
        before, after = result["load_before"], result.get("load_after", (math.nan,) * 3)
        lines.append(f"  load average (1 min) before / after: {before[0]:.2f} / {after[0]:.2f} "
                     f"on {os.cpu_count()} cores (other work on the machine moves these figures)")
    if result.get("quick"):
        lines.append("  (--quick: shorter runs and fewer agents than the issue's figures)")
    return "\n".join(lines)


if __name__ == "__main__":
    import json

    quick = "--quick" in sys.argv
    figures = run_distributed_bench(quick=quick)
    print(format_report(figures))
    if "--json" in sys.argv:
        print(json.dumps(figures, indent=1, default=str))
