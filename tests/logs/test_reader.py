"""The one reader of logs and runs: tracks of a log, and clear errors for files that hold nothing usable."""

from __future__ import annotations

import numpy as np

from flockz.logs import reader
from flockz.model import analysis


def test_analyze_log_reads_telemetry_through_a_reader(tmp_path) -> None:
    # A fake reader stands in for flockz.logs.mcap.read_log: 3 drones at 1 Hz along x.
    def fake_reader(_path):
        for tick in range(0, 100):
            for i in range(3):
                yield (f"flockz/demo/vehicle/{i}/telemetry", 0, 0,
                       {"id": i, "tick": tick, "t": float(tick), "pos": [tick * 1.0, 3.0 * i, 10.0],
                        "vel": [1.0, 0.0, 0.0], "phi_r": 0.0})

    tracks, extras = reader.read_mcap_tracks(tmp_path / "x.mcap", reader=fake_reader)
    assert sorted(tracks) == [0, 1, 2] and extras["swarm"] == "demo"
    res = analysis.resample_log([tr[0] for tr in tracks.values()],
                                [tr[1] for tr in tracks.values()], 10.0)
    p = analysis.metrics.polarization(res.vel)
    assert np.allclose(p, 1.0)
