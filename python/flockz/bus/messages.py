"""The messages of a run, built from the engine's numbers: one builder per message a process writes.

The sim-node builds its ``Telemetry``, ``Intruder``, ``Clock`` and ``SimStatus`` here, an agent
its ``State`` broadcast and its ``Command``, and :func:`flockz.logs.runlog.batch_to_mcap` builds all of
them, and the agents' ``Diag``, from a batch run's arrays (``flockz.simulate(..., messages=True)``).
One builder per message is what makes a batch log and the recording of a lockstep distributed run
of the same scenario and seed hold the same messages, number for number (a test compares them).

Rows are the engine's: telemetry ``[x, y, z, vx, vy, vz, phi_r]``, intruder tracks
``[x, y, z, vx, vy, vz, active]``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from flockz.bus import wire


def telemetry_message(ident: int, tick: int, t: float, row: Sequence[float]) -> dict[str, Any]:
    """The ``Telemetry`` of vehicle ``ident``: ``row`` is ``[x, y, z, vx, vy, vz, phi_r]``."""
    return {
        "v": wire.VERSION,
        "id": ident,
        "tick": tick,
        "t": t,
        "pos": [row[0], row[1], row[2]],
        "vel": [row[3], row[4], row[5]],
        "phi_r": row[6],
    }


def intruder_message(k: int, tick: int, t: float, row: Sequence[float]) -> dict[str, Any]:
    """The ``Intruder`` track ``k``: ``row`` is ``[x, y, z, vx, vy, vz, active]``."""
    return {
        "v": wire.VERSION,
        "k": k,
        "tick": tick,
        "t": t,
        "pos": [row[0], row[1], row[2]],
        "vel": [row[3], row[4], row[5]],
        "active": bool(row[6]),
    }


def params_message(tick: int, t: float, values: Mapping[str, float]) -> dict[str, Any]:
    """The ``Params`` of the schedule's changes at ``tick``."""
    return {"v": wire.VERSION, "tick": tick, "t": t, "values": dict(values)}


def clock_message(tick: int, t: float, mode: str, dt_c: float, alive: Sequence[int],
                  params: Mapping[str, float], intruders: int) -> dict[str, Any]:
    """The ``Clock`` of ``tick``, with what an agent needs to answer it exactly (see ``wire``)."""
    return {
        "v": wire.VERSION,
        "tick": tick,
        "t": t,
        "mode": mode,
        "dt_c": dt_c,
        "alive": sorted(alive),
        "params": dict(params),
        "intruders": intruders,
    }


def status_message(
    tick: int,
    t: float,
    alive: Sequence[int],
    lost: Sequence[int],
    metrics: Sequence[float],
    rtf: float,
    state: str,
) -> dict[str, Any]:
    """A ``SimStatus``; ``metrics`` is ``(P, D, dmin, ...)``."""
    return {
        "v": wire.VERSION,
        "tick": tick,
        "t": t,
        "alive": sorted(alive),
        "lost": sorted(lost),
        "P": float(metrics[0]),
        "D": float(metrics[1]),
        "dmin": float(metrics[2]) if math.isfinite(metrics[2]) else 0.0,
        "rtf": float(rtf) if math.isfinite(rtf) else 0.0,
        "state": state,
    }


def state_message(ident: int, seq: int, tick: int, t: float, row: Sequence[float]) -> dict[str, Any]:
    """Agent ``ident``'s ``State`` broadcast number ``seq``: its telemetry ``row`` of ``tick``."""
    return {
        "v": wire.VERSION,
        "id": ident,
        "seq": seq,
        "tick": tick,
        "t": t,
        "pos": [row[0], row[1], row[2]],
        "vel": [row[3], row[4], row[5]],
        "phi_r": row[6],
    }


def command_message(ident: int, tick: int, t: float, row: Sequence[float], omega: float, v_cmd: float,
                    vz_cmd: float, dt_c: float) -> dict[str, Any]:
    """Agent ``ident``'s ``Command`` for ``tick``, decided on telemetry ``row``.

    Besides the rates, the set-point the command steers to within one control period, for
    autopilots that take positions rather than rates: the course turned by ``omega * dt_c``, then
    ``v_cmd * dt_c`` along it and ``vz_cmd * dt_c`` up.
    """
    heading = float(row[6]) + omega * dt_c
    setpoint = [float(row[0]) + v_cmd * dt_c * math.cos(heading),
                float(row[1]) + v_cmd * dt_c * math.sin(heading),
                float(row[2]) + vz_cmd * dt_c]
    return {
        "v": wire.VERSION, "id": ident, "tick": tick, "t": t, "omega": omega, "v_cmd": v_cmd,
        "vz_cmd": vz_cmd, "setpoint": setpoint, "time_to_target": dt_c,
    }


def diag_message(ident: int, tick: int, t: float, neighbours: Sequence[int], influences: Sequence[float],
                 links: Sequence[Sequence[int]]) -> dict[str, Any]:
    """Agent ``ident``'s ``Diag`` from a batch run's arrays: ``neighbours`` and ``influences`` of
    the chosen peers (-1 / NaN entries where fewer were chosen are left out), ``links[j]`` the
    ``[delivered, dropped, late]`` counters of the link from ``j`` (-1: no such link).

    An agent process writes the same message from Rust (``_core.Agent.diagnostics``).
    """
    chosen = [(int(j), float(x)) for j, x in zip(neighbours, influences, strict=True) if j >= 0]
    return {
        "v": wire.VERSION,
        "id": ident,
        "tick": tick,
        "t": t,
        "neighbours": [j for j, _ in chosen],
        "influences": [x for _, x in chosen],
        "links": {str(j): {"delivered": int(c[0]), "dropped": int(c[1]), "late": int(c[2])}
                  for j, c in enumerate(links) if c[0] >= 0},
    }
