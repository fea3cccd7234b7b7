"""The view's builders: Foxglove scenes that decode with the SDK's own schema, metrics on the wire."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

import flockz
from flockz.bus import wire
from flockz.model import scene

with warnings.catch_warnings():
    warnings.simplefilter("ignore", DeprecationWarning)
    from foxglove.messages import SceneUpdate


@pytest.fixture(scope="module")
def run() -> flockz.RunResult:
    sc = flockz.Scenario.builtin("demo").replace(agents=5, duration=15.0)
    return flockz.simulate(sc, 2, messages=True)


def _published_class() -> type:
    # Foxglove's schema as the installed SDK ships it, read by the protobuf runtime: not flockz's.
    schema = SceneUpdate.get_schema()
    pool = descriptor_pool.DescriptorPool()
    for proto in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
        pool.Add(proto)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))


def test_every_frame_is_a_foxglove_scene_with_each_drone_at_its_telemetry(run: flockz.RunResult) -> None:
    frames = scene.view_frames(run.series, run.scenario.params, run.scenario.tick_count())
    assert len(frames) == run.series["t"].size
    cls = _published_class()
    tel = run.series["telemetry"]
    for row, (_tick, t, data, metrics) in enumerate(frames):
        msg = cls.FromString(data)
        drones = {e.id: e for e in msg.entities if e.id.startswith("drone/")}
        assert sorted(drones) == [f"drone/{i}" for i in range(5)]
        for i in range(5):
            p = drones[f"drone/{i}"].arrows[0].pose.position
            assert (p.x, p.y, p.z) == tuple(tel[row, i, :3])
            assert drones[f"drone/{i}"].timestamp.seconds + drones[f"drone/{i}"].timestamp.nanos * 1e-9 == \
                pytest.approx(t, abs=1e-9)
        assert {e.id for e in msg.entities} >= {"neighbours", "arena"}
        wire.validate("Metrics", metrics)
    # The arrow points along the velocity.
    last = scene.decode_scene(frames[-1][2])
    arrow = next(e for e in last["entities"] if e["id"] == "drone/0")["arrows"][0]
    q = arrow["pose"]["orientation"]
    x, y, z, w = (q.get(k, 0.0) for k in "xyzw")
    forward = np.array([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)])
    v = tel[-1, 0, 3:6]
    assert np.allclose(forward, v / np.linalg.norm(v), atol=1e-9)


def test_tails_cover_the_last_seconds_and_neighbours_join_the_chosen(run: flockz.RunResult) -> None:
    t = run.series["t"].tolist()
    idx = scene.tail_indices(t, t[-1])
    assert t[-1] - t[idx[0]] <= scene.TAIL_SECONDS + 1e-9 and idx[-1] == len(t) - 1
    assert len(idx) <= scene.TAIL_POINTS
    frames = scene.view_frames(run.series, run.scenario.params, run.scenario.tick_count())
    view = scene.decode_scene(frames[10][2])
    pairs = next(e for e in view["entities"] if e["id"] == "neighbours")["lines"][0]["indices"]
    chosen = run.series["neighbours"][10]
    assert [(pairs[k], pairs[k + 1]) for k in range(0, len(pairs), 2)] == [
        (i, int(j)) for i in range(5) for j in chosen[i] if j >= 0]


def test_metrics_take_chi_over_the_window() -> None:
    times = [0.5 * k for k in range(200)]
    p = [0.5 + 0.1 * math.sin(k) for k in range(200)]
    m = scene.metrics_message(199, times[-1], 10, (p[-1], 2.0, math.inf), times, p, (5, 1, 0))
    inside = np.array([x for tt, x in zip(times, p, strict=True) if times[-1] - tt <= scene.CHI_WINDOW])
    assert m["chi_P"] == pytest.approx(10 * inside.var())
    assert m["window"] == pytest.approx(scene.CHI_WINDOW) and m["dmin"] == 0.0
    assert (m["delivered"], m["dropped"], m["late"]) == (5, 1, 0)
    wire.validate("Metrics", m)


def test_a_payload_that_is_not_a_scene_is_refused() -> None:
    for bad in (b"\xff\xff\xff", b"\x12\x05abc", b"{\"entities\": []}"):
        with pytest.raises(ValueError, match="foxglove.SceneUpdate"):
            scene.decode_scene(bad)


def test_a_scene_with_a_field_its_schema_does_not_know_is_refused_at_any_depth(run: flockz.RunResult) -> None:
    frames = scene.view_frames(run.series, run.scenario.params, run.scenario.tick_count())
    data = frames[5][2]
    msg = scene.check_scene(data)
    assert len(msg.entities) > 0
    unknown = bytes([0xB8, 0x3E, 0x01])  # field 999, varint 1
    with pytest.raises(ValueError, match="does not know"):
        scene.check_scene(data + unknown)
    entity = type(msg.entities[0])()
    entity.ParseFromString(msg.entities[0].SerializeToString() + unknown)
    msg.entities[0].CopyFrom(entity)
    with pytest.raises(ValueError, match="does not know"):
        scene.check_scene(msg.SerializeToString())
    with pytest.raises(ValueError, match="does not know"):
        scene.decode_scene(msg.SerializeToString())
