"""The view's channels in a batch log: Foxglove's schema from the installed SDK, drones where the
telemetry of the same tick puts them."""

from __future__ import annotations

import warnings
from pathlib import Path

from mcap.reader import make_reader

import flockz
from flockz.bus import keys
from flockz.logs import mcap as mcaplog
from flockz.logs.runlog import batch_to_mcap
from flockz.model import scene

with warnings.catch_warnings():
    warnings.simplefilter("ignore", DeprecationWarning)
    from foxglove.messages import SceneUpdate


def test_a_batch_log_carries_the_scene_in_foxglove_s_schema_and_the_metrics(tmp_path: Path) -> None:
    sc = flockz.Scenario.builtin("demo").replace(agents=4, duration=10.0)
    path = batch_to_mcap(flockz.simulate(sc, 1, messages=True), tmp_path / "run.mcap")
    published = SceneUpdate.get_schema()
    with open(path, "rb") as f:
        for schema, channel, _message in make_reader(f).iter_messages():
            if channel.topic == keys.VIEW_TOPICS[keys.SCENE]:
                assert channel.message_encoding == "protobuf"
                assert (schema.name, schema.encoding, schema.data) == (published.name, published.encoding,
                                                                       published.data)
            elif channel.topic == keys.VIEW_TOPICS[keys.METRICS]:
                assert (channel.message_encoding, schema.name) == ("json", "flockz.Metrics")
    telemetry: dict[float, dict[int, tuple[float, ...]]] = {}
    for topic, _l, _p, msg in mcaplog.read_log(path):
        if keys.view_kind(topic) is None and keys.parse_key(topic).kind == keys.TELEMETRY:
            telemetry.setdefault(msg["t"], {})[msg["id"]] = tuple(msg["pos"])
    views = [view for _, view in mcaplog.iter_scenes(path)]
    assert len(views) == len(telemetry) == 21
    for view in views:
        assert scene.positions_of(view) == telemetry[scene.scene_time(view)]


def test_the_shipped_foxglove_layout_names_the_channels_and_fields_a_recording_has() -> None:
    import json

    from flockz.bus import wire

    layout = json.loads((Path(__file__).resolve().parents[2] / "deploy" / "foxglove" / "flockz-layout.json")
                        .read_text())
    panels = layout["configById"]
    assert set(panels["3D!flockz"]["topics"]) == {keys.VIEW_TOPICS[keys.SCENE]}
    assert panels["3D!flockz"]["followTf"] == scene.FRAME
    fields = set(wire.TYPES["Metrics"].field_names)
    paths = [p["value"] for name, cfg in panels.items() if name.startswith("Plot!") for p in cfg["paths"]]
    assert {p.split(".", 1)[1] for p in paths} == {"P", "chi_P", "D", "dmin"} <= fields
    assert all(p.split(".", 1)[0] == keys.VIEW_TOPICS[keys.METRICS] for p in paths)
    assert panels["Table!links"]["topicPath"] == keys.VIEW_TOPICS[keys.METRICS]
    assert {"delivered", "dropped", "late"} <= fields

    def leaves(node: object) -> set[str]:
        return {node} if isinstance(node, str) else leaves(node["first"]) | leaves(node["second"])  # type: ignore[index]

    assert leaves(layout["layout"]) == set(panels)
