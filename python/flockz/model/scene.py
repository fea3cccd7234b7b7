"""The view of a run: a Foxglove 3D scene and a metrics message per recorded tick, from arrays.

Pure functions of a tick's numbers, shared by the sim process (which publishes them) and the batch
log writer (which writes them from the engine's arrays), so that both give the same bytes. The
scene is Foxglove's own ``foxglove.SceneUpdate``, built and encoded (protobuf) by the Foxglove SDK,
whose schema is registered with it; what it shows and why protobuf: docs/architecture.md, "The view".
"""

from __future__ import annotations

import colorsys
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

#: Seconds of past positions a drone's tail shows, and at most this many points of it.
TAIL_SECONDS = 10.0
TAIL_POINTS = 11
#: Seconds of recorded ticks the susceptibility chi_P is taken over.
CHI_WINDOW = 30.0
#: The frame every entity is in: the arena's (x east, y north, z up, metres).
FRAME = "world"
SCENE_SCHEMA = "foxglove.SceneUpdate"

_ARROW = {"shaft_length": 1.2, "shaft_diameter": 0.35, "head_length": 0.8, "head_diameter": 0.8}
_INTRUDER_RGBA = (0.85, 0.1, 0.1, 1.0)
_NEIGHBOUR_RGBA = (0.2, 0.2, 0.2, 0.7)
_WALL_RGBA = (0.55, 0.6, 0.7, 0.12)
_EDGE_RGBA = (0.35, 0.4, 0.5, 0.8)


def _fox() -> Any:
    import warnings

    with warnings.catch_warnings():  # the SDK warns about its deprecated module names, not ours
        warnings.simplefilter("ignore", DeprecationWarning)
        from foxglove import messages
    return messages


def drone_rgba(ident: int) -> tuple[float, float, float, float]:
    """The colour of drone ``ident``: hues spread by the golden ratio, so neighbours in id differ."""
    r, g, b = colorsys.hsv_to_rgb((ident * 0.6180339887498949) % 1.0, 0.75, 0.9)
    return (r, g, b, 1.0)


@dataclass(frozen=True)
class ArenaShape:
    """What the scene draws of the arena: the wall's radius and the altitude band (None: no arena)."""

    radius: float
    z_min: float
    z_max: float


def arena_shape(params: Mapping[str, Any]) -> ArenaShape | None:
    """The arena of a scenario's parameters (``arena``, ``r_a``, ``z_min``, ``z_max``)."""
    if not params.get("arena", True):
        return None
    return ArenaShape(float(params["r_a"]), float(params["z_min"]), float(params["z_max"]))


def heading_quaternion(vx: float, vy: float, vz: float) -> tuple[float, float, float, float]:
    """``(x, y, z, w)`` turning the x axis onto the velocity: yaw about z, then pitch."""
    yaw = math.atan2(vy, vx)
    pitch = -math.atan2(vz, math.hypot(vx, vy))
    sz, cz = math.sin(yaw / 2), math.cos(yaw / 2)
    sy, cy = math.sin(pitch / 2), math.cos(pitch / 2)
    return (-sz * sy, cz * sy, cy * sz, cz * cy)


def tail_indices(times: Sequence[float], now: float) -> list[int]:
    """Which of the recorded ``times`` (ascending, the last one ``now``) a tail shows: those of
    the last :data:`TAIL_SECONDS`, thinned to at most :data:`TAIL_POINTS`, the newest always in."""
    first = len(times)
    while first > 0 and now - times[first - 1] <= TAIL_SECONDS + 1e-9:
        first -= 1
    span = len(times) - first
    stride = max(1, math.ceil(span / TAIL_POINTS))
    return list(range(len(times) - 1, first - 1, -stride))[::-1]


def _timestamp(m: Any, t: float) -> Any:
    sec = math.floor(t)
    return m.Timestamp(sec=int(sec), nsec=min(999_999_999, int(round((t - sec) * 1e9))))


def _color(m: Any, rgba: Sequence[float]) -> Any:
    return m.Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _point(m: Any, p: Sequence[float]) -> Any:
    return m.Point3(x=p[0], y=p[1], z=p[2])


def _coarse(x: float) -> float:
    """``x`` on a grid of 1/64 m: drawn the same, and its bytes compress (a drone's own pose stays exact)."""
    return round(x * 64.0) / 64.0


def _coarse_point(m: Any, p: Sequence[float], dz: float = 0.0) -> Any:
    return m.Point3(x=_coarse(p[0]), y=_coarse(p[1]), z=_coarse(p[2] + dz))


def _circle(m: Any, radius: float, z: float, n: int = 24) -> list[Any]:
    return [m.Point3(x=radius * math.cos(2 * math.pi * j / n), y=radius * math.sin(2 * math.pi * j / n), z=z)
            for j in range(n)]


def scene_update(
    t: float,
    telemetry: Sequence[Sequence[float]],
    tails: Sequence[Sequence[Sequence[float]]],
    neighbours: Sequence[Sequence[int]],
    intruders: Sequence[Sequence[float]],
    arena: ArenaShape | None,
) -> bytes:
    """The encoded ``foxglove.SceneUpdate`` of one tick at sim time ``t``.

    ``telemetry[i]`` is drone ``i``'s row ``[x, y, z, vx, vy, vz, phi_r]`` (its arrow sits at that
    position, turned along that velocity); ``tails[i]`` its past positions, oldest first;
    ``neighbours[i]`` the ids it chose (lines to them); ``intruders[k]`` a track row
    ``[x, y, z, vx, vy, vz, active]`` (an inactive one is deleted from the scene).
    """
    m = _fox()
    stamp = _timestamp(m, t)
    entities: list[Any] = []
    pair_indices: list[int] = []
    for i, row in enumerate(telemetry):
        rgba = drone_rgba(i)
        qx, qy, qz, qw = heading_quaternion(row[3], row[4], row[5])
        pose = m.Pose(position=m.Vector3(x=row[0], y=row[1], z=row[2]),
                      orientation=m.Quaternion(x=qx, y=qy, z=qz, w=qw))
        color = _color(m, rgba)
        tail = [_coarse_point(m, p) for p in tails[i]] if i < len(tails) else []
        entities.append(m.SceneEntity(
            timestamp=stamp, frame_id=FRAME, id=f"drone/{i}",
            arrows=[m.ArrowPrimitive(pose=pose, color=color, **_ARROW)],
            texts=[m.TextPrimitive(pose=m.Pose(position=m.Vector3(x=_coarse(row[0]), y=_coarse(row[1]),
                                                                  z=_coarse(row[2] + 1.2))),
                                   billboard=True, font_size=14.0, scale_invariant=True, color=color,
                                   text=str(i))],
            lines=[m.LinePrimitive(type=m.LinePrimitiveLineType.LineStrip, thickness=0.15, color=color,
                                   points=tail)] if len(tail) > 1 else [],
        ))
        for j in neighbours[i] if i < len(neighbours) else ():
            if 0 <= j < len(telemetry):
                pair_indices += [i, j]
    entities.append(m.SceneEntity(
        timestamp=stamp, frame_id=FRAME, id="neighbours",
        lines=[m.LinePrimitive(type=m.LinePrimitiveLineType.LineList, thickness=0.06,
                               points=[_coarse_point(m, row) for row in telemetry], indices=pair_indices,
                               color=_color(m, _NEIGHBOUR_RGBA))]
        if pair_indices else [],
    ))
    deletions = []
    for k, track in enumerate(intruders):
        if track[6]:
            red = _color(m, _INTRUDER_RGBA)
            at = m.Vector3(x=track[0], y=track[1], z=track[2])
            above = m.Vector3(x=track[0], y=track[1], z=track[2] + 1.6)
            entities.append(m.SceneEntity(
                timestamp=stamp, frame_id=FRAME, id=f"intruder/{k}",
                spheres=[m.SpherePrimitive(pose=m.Pose(position=at), size=m.Vector3(x=1.6, y=1.6, z=1.6),
                                           color=red)],
                texts=[m.TextPrimitive(pose=m.Pose(position=above), billboard=True, font_size=14.0,
                                       scale_invariant=True, color=red, text=f"intruder {k}")],
            ))
        else:
            deletions.append(m.SceneEntityDeletion(timestamp=stamp, type=m.SceneEntityDeletionType.MatchingId,
                                                   id=f"intruder/{k}"))
    if arena is not None:
        height = arena.z_max - arena.z_min
        entities.append(m.SceneEntity(
            timestamp=stamp, frame_id=FRAME, id="arena",
            cylinders=[m.CylinderPrimitive(
                pose=m.Pose(position=m.Vector3(x=0.0, y=0.0, z=arena.z_min + height / 2)),
                size=m.Vector3(x=2 * arena.radius, y=2 * arena.radius, z=height),
                bottom_scale=1.0, top_scale=1.0, color=_color(m, _WALL_RGBA))],
            lines=[m.LinePrimitive(type=m.LinePrimitiveLineType.LineLoop, thickness=0.1,
                                   color=_color(m, _EDGE_RGBA), points=_circle(m, arena.radius, 0.0))],
        ))
    return bytes(m.SceneUpdate(deletions=deletions, entities=entities).encode())


def link_totals(links: Sequence[Mapping[str, Mapping[str, int]]]) -> tuple[int, int, int]:
    """``(delivered, dropped, late)`` summed over every agent's ``Diag`` ``links`` object."""
    totals = [0, 0, 0]
    for per_agent in links:
        for counters in per_agent.values():
            totals[0] += counters["delivered"]
            totals[1] += counters["dropped"]
            totals[2] += counters["late"]
    return totals[0], totals[1], totals[2]


def metrics_message(tick: int, t: float, agents: int, metrics: Sequence[float], window_t: Sequence[float],
                    window_p: Sequence[float], links: tuple[int, int, int]) -> dict[str, Any]:
    """The ``Metrics`` of a recorded tick: ``metrics`` is ``(P, D, d_min, ...)``; ``window_t`` and
    ``window_p`` the times and polarizations of the recorded ticks up to this one (chi_P is taken
    over those of the last :data:`CHI_WINDOW` seconds)."""
    first = len(window_t)
    while first > 0 and t - window_t[first - 1] <= CHI_WINDOW + 1e-9:
        first -= 1
    p = np.asarray(window_p[first:], dtype=float)
    chi = float(agents * (np.mean(p * p) - np.mean(p) ** 2)) if p.size else 0.0
    dmin = float(metrics[2])
    return {
        "v": 1, "tick": tick, "t": t, "agents": agents,
        "P": float(metrics[0]), "D": float(metrics[1]), "dmin": dmin if math.isfinite(dmin) else 0.0,
        "chi_P": max(0.0, chi), "window": float(t - window_t[first]) if p.size else 0.0,
        "delivered": links[0], "dropped": links[1], "late": links[2],
    }


def scene_schema() -> tuple[str, str, bytes]:
    """``(name, encoding, data)`` of the scene's schema, as the Foxglove SDK ships it."""
    schema = _fox().SceneUpdate.get_schema()
    return str(schema.name), str(schema.encoding), bytes(schema.data)


def check_scene(data: bytes) -> Any:
    """The scene parsed with the SDK's own schema (a protobuf ``FileDescriptorSet``) by the
    protobuf runtime; :class:`ValueError` if the bytes are not a ``SceneUpdate`` or carry fields
    the schema does not know. What the recorder and ``flockz live`` check each scene with."""
    msg = _scene_class()()
    try:
        msg.ParseFromString(bytes(data))
    except Exception as exc:  # the runtime raises its own DecodeError
        raise ValueError(f"not a {SCENE_SCHEMA}: {exc}") from None
    if _has_unknown_fields(msg):
        raise ValueError(f"not a {SCENE_SCHEMA}: fields its schema does not know")
    return msg


def decode_scene(data: bytes) -> dict[str, Any]:
    """A recorded scene as a dict (field names as in the schema), checked as :func:`check_scene`."""
    return _as_dict(check_scene(data))


def _as_dict(msg: Any) -> dict[str, Any]:
    # Field names as in the schema; fields at their default value are absent, as on the wire.
    out: dict[str, Any] = {}
    for field, value in msg.ListFields():
        if field.message_type is None:
            out[field.name] = list(value) if field.is_repeated else value
        elif field.is_repeated:
            out[field.name] = [_as_dict(item) for item in value]
        else:
            out[field.name] = _as_dict(value)
    return out


_SCENE_CLASS: Any = None


def _scene_class() -> Any:
    global _SCENE_CLASS
    if _SCENE_CLASS is None:
        from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

        files = descriptor_pb2.FileDescriptorSet.FromString(scene_schema()[2])
        pool = descriptor_pool.DescriptorPool()
        for proto in files.file:
            pool.Add(proto)
        _SCENE_CLASS = message_factory.GetMessageClass(pool.FindMessageTypeByName(SCENE_SCHEMA))
    return _SCENE_CLASS


def _has_unknown_fields(msg: Any) -> bool:
    # The runtime keeps unknown fields, at any depth, and counts them in the message's size:
    # dropping them shrinks it exactly when there were some (one pass in C, not a walk in Python).
    whole = msg.ByteSize()
    stripped = type(msg)()
    stripped.CopyFrom(msg)
    stripped.DiscardUnknownFields()
    return bool(stripped.ByteSize() != whole)


def positions_of(scene: Mapping[str, Any]) -> dict[int, tuple[float, float, float]]:
    """``{drone id: arrow position}`` of a decoded scene (:func:`decode_scene`)."""
    out = {}
    for entity in scene.get("entities", []):
        ident = entity.get("id", "")
        if ident.startswith("drone/"):
            p = entity["arrows"][0]["pose"]["position"]
            out[int(ident.split("/")[1])] = (p.get("x", 0.0), p.get("y", 0.0), p.get("z", 0.0))
    return out


def scene_time(scene: Mapping[str, Any]) -> float:
    """The sim time of a decoded scene (its entities' timestamp)."""
    for entity in scene.get("entities", []):
        stamp = entity.get("timestamp", {})
        return float(stamp.get("seconds", 0)) + float(stamp.get("nanos", 0)) * 1e-9
    return math.nan


def view_frames(series: Mapping[str, np.ndarray], params: Mapping[str, Any], last_tick: int
                ) -> list[tuple[int, float, bytes, dict[str, Any]]]:
    """``(tick, t, scene, metrics)`` of every recorded row of a batch run's arrays
    (``simulate(..., messages=True)``), exactly as the sim process builds them: the telemetry and
    intruder tracks of the row, each agent's neighbours and link counters of the row (of the row
    before at the last tick, where nobody decides), tails and the susceptibility's window over the
    recorded rows."""
    dt_c = float(params["dt_c"])
    arena = arena_shape(params)
    times = series["t"].tolist()
    telemetry = series["telemetry"].tolist()
    tracks = series["intruder_tracks"].tolist()
    p_series = series["P"].tolist()
    n = len(telemetry[0]) if telemetry else 0
    out = []
    for row, now in enumerate(times):
        tick = int(round(now / dt_c))
        decided = row - 1 if tick == last_tick and row > 0 else row
        chosen = [[int(j) for j in series["neighbours"][decided, i] if j >= 0] for i in range(n)]
        link_rows = series["links"][decided]
        totals = link_rows[link_rows[..., 0] >= 0].sum(axis=0) if n else np.zeros(3, dtype=np.int64)
        idx = tail_indices(times[: row + 1], now)
        tails = [[telemetry[j][i][:3] for j in idx] for i in range(n)]
        data = scene_update(now, telemetry[row], tails, chosen, tracks[row], arena)
        values = (p_series[row], float(series["D"][row]), float(series["dmin"][row]))
        metrics = metrics_message(tick, now, n, values, times[: row + 1], p_series[: row + 1],
                                  (int(totals[0]), int(totals[1]), int(totals[2])))
        out.append((tick, now, data, metrics))
    return out
