"""A run's log: a batch run written as a distributed run's recording, and any log read back.

:func:`batch_to_mcap` writes what the processes of the lockstep distributed run of the same
scenario and seed would have published, in the recorder's layout (docs/architecture.md, "Wire and log
format"), from ``flockz.simulate(..., messages=True)``; :func:`result_from_mcap` turns a log, from
either source, back into a :class:`~flockz.model.batch.RunResult` for ``flockz analyze``.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from flockz.bus import keys, wire
from flockz.bus.messages import (
    clock_message,
    command_message,
    diag_message,
    intruder_message,
    params_message,
    state_message,
    status_message,
    telemetry_message,
)
from flockz.logs import mcap as mcaplog
from flockz.logs.reader import LogError, load_npz, open_log
from flockz.model import scene
from flockz.model.batch import RunResult
from flockz.model.scenario import Scenario, schedule_ticks

#: The series :func:`batch_to_mcap` writes from: states, metrics and messages of the run.
MESSAGE_SERIES = ("t", "P", "D", "dmin", "neighbours", "telemetry", "intruder_tracks", "commands",
                  "broadcast_seq", "influences", "links")


def batch_to_mcap(result: RunResult, path: str | Path, *, swarm: str = "batch",
                  start_ns: int | None = None) -> Path:
    """Write a batch :class:`~flockz.model.batch.RunResult` as the recording of its distributed run.

    Per recorded tick, in the order the processes publish them: the schedule's changes of the tick
    (``Params``), every vehicle's ``Telemetry`` (GPS readings, as the sim publishes them), every
    intruder's track, the ``Clock`` (except on the last tick, which nobody answers), then every
    agent's ``State`` broadcast (on broadcast ticks), ``Command`` and ``Diag``; a ``SimStatus``
    with P, D and d_min ("done" on the last tick); and the view's scene and metrics of the tick
    (:func:`flockz.model.scene.view_frames`, the sim's builders). The messages are built by the processes' own
    builders (:mod:`flockz.bus.messages`) from the engine's numbers, so that they equal the recording
    of a lockstep run of the same scenario and seed (a test compares them); what only a swarm of
    processes has is not written: presence ``events``, a real-time factor (0 here) and the
    recorder's wall-clock ``SimStatus`` cadence (here one per tick). A scenario that records every
    n-th tick (``record_every``) gives the log of every n-th tick, as a thinned recording would.
    Log and publish times are ``start_ns`` (default: now) plus the sim time. Needs
    ``simulate(..., messages=True)``.
    """
    series = result.series
    missing = [name for name in MESSAGE_SERIES if name not in series]
    if missing:
        raise ValueError(f"batch_to_mcap needs the series {missing}: simulate with messages=True "
                         "(and states and metrics)")
    sc = result.scenario
    dt_c = float(sc.params["dt_c"])
    t = series["t"]
    rows, n = series["telemetry"].shape[:2]
    telemetry = series["telemetry"].tolist()
    tracks = series["intruder_tracks"].tolist()
    commands = series["commands"].tolist()
    seqs = series["broadcast_seq"].tolist()
    neighbours, influences, links = series["neighbours"], series["influences"], series["links"]
    last_tick = sc.tick_count()
    base = time.time_ns() if start_ns is None else int(start_ns)
    changes = schedule_ticks(sc)
    views = scene.view_frames(series, sc.params, last_tick)
    scheduled: dict[str, float] = {}
    metadata = mcaplog.run_metadata(swarm, sc.name, result.seed, {"source": "batch", "clock": "batch"})
    with mcaplog.McapLogger(path, metadata, {mcaplog.SCENARIO_ATTACHMENT: sc.to_toml().encode()}) as log:

        def put(topic: str, msg: dict[str, Any], stamp: int) -> None:
            log.log(topic, msg, stamp, stamp)  # validated: no message leaves flockz unchecked

        prev_tick = -1
        for row, now in enumerate(t.tolist()):
            tick = int(round(now / dt_c))
            stamp = base + int(round(now * 1e9))
            for k in range(prev_tick + 1, tick + 1):
                if k in changes:
                    scheduled.update(changes[k])
                    put(keys.params_key(swarm), params_message(k, k * dt_c, changes[k]), stamp)
            prev_tick = tick
            for i in range(n):
                put(keys.telemetry_key(swarm, i), telemetry_message(i, tick, now, telemetry[row][i]), stamp)
            for j, track in enumerate(tracks[row]):
                put(keys.intruder_key(swarm, j), intruder_message(j, tick, now, track), stamp)
            if tick != last_tick:
                put(keys.clock_key(swarm), clock_message(tick, now, "lockstep", dt_c, range(n), scheduled,
                                                         len(tracks[row])), stamp)
                for i in range(n):
                    row_i = telemetry[row][i]
                    if seqs[row] >= 0:
                        put(keys.state_key(swarm, i), state_message(i, seqs[row], tick, now, row_i), stamp)
                    omega, v_cmd, vz_cmd = commands[row][i]
                    put(keys.cmd_key(swarm, i),
                        command_message(i, tick, now, row_i, omega, v_cmd, vz_cmd, dt_c), stamp)
                    put(keys.diag_key(swarm, i), diag_message(i, tick, now, neighbours[row, i].tolist(),
                                                              influences[row, i].tolist(),
                                                              links[row, i].tolist()), stamp)
            metrics = (float(series["P"][row]), float(series["D"][row]), float(series["dmin"][row]))
            state = "done" if row == rows - 1 else "running"
            status = status_message(tick, now, range(n), [], metrics, 0.0, state)
            put(keys.sim_status_key(swarm), status, stamp)
            _, _, scene_bytes, view_metrics = views[row]
            log.log_bytes(keys.VIEW_TOPICS[keys.SCENE], scene_bytes, stamp, stamp, keys.SCENE_TYPE)
            put(keys.VIEW_TOPICS[keys.METRICS], view_metrics, stamp)
    return Path(path)


def result_from_mcap(path: str | Path, *, resample: bool | None = None, rate: float = 10.0,
                     log: mcaplog.LogSummary | None = None) -> tuple[RunResult, dict[str, Any]]:
    """A :class:`~flockz.model.batch.RunResult` rebuilt from a flockz MCAP log, metrics computed anew.

    Reads the vehicles' telemetry (the first copy of each (vehicle, tick)), the intruder's track,
    the schedule (clocks and params) and the scenario attachment; computes P, D, d_min, milling and
    the summary with :mod:`flockz.model.metrics` from the logged positions and velocities (the GPS
    readings the agents saw, in a recording as in a batch log: with GPS noise these differ from the
    truth of the run's ``.npz``). ``resample`` (None: when telemetry comes at 1 Hz or slower, as in the
    field) resamples the tracks at ``rate`` Hz with :func:`flockz.model.analysis.resample_log` (Akima +
    Savitzky-Golay, the paper's preprocessing) before the metrics. Returns the result and facts
    about the log (rate, span, whether it was resampled). ``log`` is the log's
    :func:`~flockz.logs.reader.open_log` summary when the caller has it already.
    """
    from flockz.model import metrics

    summary_log = open_log(path) if log is None else log
    meta = summary_log.metadata.get(mcaplog.RUN_METADATA, {})
    scenario_bytes = mcaplog.read_attachment(path, mcaplog.SCENARIO_ATTACHMENT)
    tel: dict[int, dict[int, tuple[float, list[float], list[float], float]]] = {}
    intr: dict[int, list[float]] = {}
    gains: dict[int, dict[str, float]] = {}
    for topic, _log_ns, _pub_ns, msg in mcaplog.read_log(path, strict=False):
        try:
            kind = keys.parse_key(topic).kind
        except keys.KeyExprError:
            continue
        if not isinstance(msg, dict):
            continue
        try:
            if kind == keys.TELEMETRY:
                m = wire.validate("Telemetry", msg)
                tel.setdefault(m["tick"], {}).setdefault(m["id"], (m["t"], m["pos"], m["vel"], m["phi_r"]))
            elif kind == keys.INTRUDER:
                m = wire.validate("Intruder", msg)
                if m["active"]:
                    intr.setdefault(m["tick"], m["pos"])
            elif kind == keys.PARAMS:
                m = wire.validate("Params", msg)
                gains.setdefault(m["tick"], {}).update(m["values"])
        except wire.WireError:
            continue
    if not tel:
        raise LogError(f"{path}: an MCAP log without vehicle telemetry (is it a flockz recording?)")
    n = max(max(row) for row in tel.values()) + 1
    ticks = sorted(k for k, row in tel.items() if len(row) == n)
    if len(ticks) < 2:
        raise LogError(f"{path}: fewer than two ticks with the telemetry of every vehicle")
    if scenario_bytes is not None:
        scenario = Scenario.from_toml(scenario_bytes, source=f"{path}:{mcaplog.SCENARIO_ATTACHMENT}")
    else:
        scenario = Scenario.from_preset("paper-sim", agents=n)
    if scenario.agents != n:
        scenario = scenario.replace(agents=n)
    t = np.array([tel[k][0][0] for k in ticks])
    pos = np.array([[tel[k][i][1] for i in range(n)] for k in ticks])
    vel = np.array([[tel[k][i][2] for i in range(n)] for k in ticks])
    phi = np.array([[tel[k][i][3] for i in range(n)] for k in ticks])
    raw_dt = float(np.median(np.diff(t)))
    do_resample = raw_dt >= 1.0 - 1e-9 if resample is None else resample
    ipos = np.array([intr.get(k, [math.nan] * 3) for k in ticks], dtype=float).reshape(len(ticks), 3)
    if do_resample:
        from flockz.model.analysis import resample_log

        res = resample_log(t, pos, rate)
        grid = res.t
        pos, vel = res.pos, res.vel
        # The course reference and intruder are not smoothed: the nearest logged tick stands in.
        nearest = np.clip(np.searchsorted(t, grid), 0, len(t) - 1)
        phi, ipos = phi[nearest], ipos[nearest]
        t = grid
    gali, gatt = float(scenario.params["g_ali"]), float(scenario.params["g_att"])
    first = {k: v for k, v in gains.items()}
    g_ali, g_att = [], []
    tick_of = [round(x / float(scenario.params["dt_c"])) for x in t]
    changes = sorted(first.items())
    j = 0
    for k in tick_of:
        while j < len(changes) and changes[j][0] <= k:
            gali = changes[j][1].get("g_ali", gali)
            gatt = changes[j][1].get("g_att", gatt)
            j += 1
        g_ali.append(gali)
        g_att.append(gatt)
    p_series = metrics.polarization(vel)
    series = {
        "t": t, "pos": pos, "vel": vel, "phi_r": phi,
        "P": p_series, "D": metrics.dispersion(pos), "dmin": metrics.min_distance(pos),
        "milling": metrics.milling(pos, vel), "intruder_pos": ipos,
        "intruder_approach": np.where(np.isfinite(ipos).all(axis=1), 0, -1).astype(np.int64),
        "g_ali": np.array(g_ali), "g_att": np.array(g_att),
    }
    t_skip = float(scenario.params["t_skip"])
    span = float(t[-1] - t[0])
    if span < t_skip:
        # Every sample is inside the transient: the means are taken over the whole span instead
        # of over nothing, and the report says so.
        t_skip = 0.0
    summary: dict[str, Any] = metrics.summarize(t - t[0], pos, vel, t_skip=t_skip,
                                                d_col=float(scenario.params["d_col"]))
    summary.update(duration=float(t[-1] - t[0]), final_g_ali=gali, final_g_att=gatt)
    seed_text = meta.get("seed", "")
    seed = int(seed_text) if seed_text.isdigit() else 0
    info = {"raw_rate_hz": 1.0 / raw_dt if raw_dt > 0 else math.nan, "span_s": float(t[-1] - t[0]),
            "resampled": bool(do_resample), "ticks": len(ticks), "agents": n,
            "swarm": meta.get("swarm", ""), "truncated": summary_log.truncated,
            "t_skip": t_skip, "t_skip_scenario": float(scenario.params["t_skip"])}
    return RunResult(scenario=scenario, seed=seed, summary=summary, series=series), info


def link_report(path: str | Path) -> dict[str, Any] | None:
    """What the agents' links did, from the last ``Diag`` each agent logged (None without any).

    Sums each agent's per-link counters (``delivered``, ``dropped``: lost or out of range,
    ``late``: delivered after a newer message) at its last diagnostics, and the share of dropped
    broadcasts among those counted. The counters are the agents' own, cumulative since each link
    was set up; a link forgotten with nothing in flight is retired and leaves the diagnostics, so
    its counts are not in these sums.
    """
    last: dict[int, dict[str, Any]] = {}
    for topic, _log_ns, _pub_ns, msg in mcaplog.read_log(path, strict=False):
        try:
            if keys.parse_key(topic).kind != keys.DIAG:
                continue
            m = wire.validate("Diag", msg)
        except (keys.KeyExprError, wire.WireError):
            continue
        if m["id"] not in last or m["tick"] >= last[m["id"]]["tick"]:
            last[m["id"]] = m
    if not last:
        return None
    totals = {"delivered": 0, "dropped": 0, "late": 0}
    links = 0
    for m in last.values():
        for counters in m["links"].values():
            links += 1
            for name in totals:
                totals[name] += counters[name]
    counted = sum(totals.values())
    return {"agents": len(last), "links": links, **totals,
            "dropped_fraction": totals["dropped"] / counted if counted else math.nan,
            "tick": max(m["tick"] for m in last.values())}


@dataclass
class RecordingReport:
    """What ``flockz analyze`` says of a log: the run rebuilt from it, facts, link counts."""

    path: str
    log: mcaplog.LogSummary
    result: RunResult
    info: dict[str, Any]
    links: dict[str, Any] | None

    def lines(self) -> list[str]:
        """The heading lines: the log, the run, and why the summary is what it is."""
        sc, info = self.result.scenario, self.info
        cut = " (truncated: the writer did not finish; read up to the cut)" if self.log.truncated else ""
        resampled = (f", resampled at {info['rate_hz']:g} Hz (Akima + Savitzky-Golay)"
                     if info["resampled"] else "")
        out = [f"{self.path}: {self.log.message_count} messages on {len(self.log.topics)} topics{cut}"]
        out.append(f"{sc.name}: N = {sc.agents}, {info['span_s']:.1f} s of telemetry at "
                   f"{info['raw_rate_hz']:.3g} Hz{resampled}, preset {sc.preset}, seed {self.result.seed}")
        if info["t_skip"] < info["t_skip_scenario"]:
            out.append(f"  note: the log spans {info['span_s']:.1f} s, less than the transient T_skip = "
                       f"{info['t_skip_scenario']:g} s: the means below are over the whole span, "
                       "transient included")
        return out

    def footer_lines(self) -> list[str]:
        """The link counts and the recorder's own figures."""
        out = []
        links = self.links
        if links is not None:
            out.append(f"  links (each agent's last diagnostics, tick {links['tick']}): "
                       f"{links['agents']} agents, {links['links']} links; {links['delivered']} delivered, "
                       f"{links['dropped']} dropped ({100 * links['dropped_fraction']:.1f} %), "
                       f"{links['late']} late")
        recorder_meta = self.log.metadata.get("flockz.recorder", {})
        if recorder_meta:
            lost = json.loads(recorder_meta.get("lost_agents", "[]"))
            out.append(f"  recorder: {recorder_meta.get('messages', '?')} messages, "
                       f"{recorder_meta.get('rejected', '0')} rejected"
                       + (f", lost agents {lost}" if lost else ""))
        return out


def analyze_recording(path: str | Path, *, resample: bool | None = None, rate: float = 10.0
                      ) -> RecordingReport:
    """The run, facts and link counts of the log at ``path``; :class:`LogError` for a bad file."""
    log = open_log(path)
    result, info = result_from_mcap(path, resample=resample, rate=rate, log=log)
    info["rate_hz"] = rate
    return RecordingReport(str(path), log, result, info, link_report(path))


def load_run(path: str | Path, *, resample: bool | None = None, rate: float = 10.0) -> RunResult:
    """A run from an ``.mcap`` log (rebuilt from its telemetry) or an ``.npz`` (as saved);
    :class:`LogError` for a file that is neither."""
    path = Path(path)
    if path.suffix == ".npz":
        return load_npz(path)
    return result_from_mcap(path, resample=resample, rate=rate)[0]
