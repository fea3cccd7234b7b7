"""The run config: what the sim tells every process about the run it serves.

The sim answers queries on ``flockz/<swarm>/sim/config`` with it, so that an agent needs only
the swarm name and its id (docs/architecture.md, "Start-up").
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, Final, Literal

from flockz.bus import wire

ClockMode = Literal["lockstep", "realtime"]
CLOCKS: Final = ("lockstep", "realtime")
CONFIG_VERSION: Final = 1


@dataclass(frozen=True)
class RunConfig:
    """What the sim tells an agent about the run (the reply on ``flockz/<swarm>/sim/config``)."""

    swarm: str
    run_id: str
    scenario: str
    seed: int
    agents: int
    ticks: int
    dt_c: float
    intruders: int
    clock: ClockMode
    rate: float
    #: The model parameters at tick 0, before the schedule, as the Rust engine writes them.
    params_json: str

    @property
    def share_every(self) -> int:
        """Control ticks between two state broadcasts (``T_share / dt_c``)."""
        return max(1, round(float(json.loads(self.params_json)["t_share"]) / self.dt_c))

    def to_bytes(self) -> bytes:
        return json.dumps({"v": CONFIG_VERSION, **asdict(self)}, allow_nan=False).encode()

    @classmethod
    def from_bytes(cls, data: bytes) -> RunConfig:
        """Parse and check a config reply; raises :class:`flockz.bus.wire.WireError`."""
        raw = wire.loads(data)
        if not isinstance(raw, dict) or raw.get("v") != CONFIG_VERSION:
            raise wire.WireError("version", "run config")
        names = {f for f in cls.__dataclass_fields__}
        if set(raw) != names | {"v"}:
            raise wire.WireError("missing_field", f"run config fields {sorted(raw)}")
        checks: dict[str, Callable[[Any], bool]] = {
            "swarm": lambda x: isinstance(x, str),
            "run_id": lambda x: isinstance(x, str),
            "scenario": lambda x: isinstance(x, str),
            "seed": lambda x: type(x) is int and 0 <= x < 2**64,
            "agents": lambda x: type(x) is int and 1 <= x <= 100_000,
            "ticks": lambda x: type(x) is int and x >= 0,
            "dt_c": lambda x: type(x) is float and math.isfinite(x) and x > 0,
            "intruders": lambda x: type(x) is int and 0 <= x <= 64,
            "clock": lambda x: x in CLOCKS,
            "rate": lambda x: type(x) in (int, float) and math.isfinite(x) and x > 0,
            "params_json": lambda x: isinstance(x, str),
        }
        for name, ok in checks.items():
            if not ok(raw[name]):
                raise wire.WireError("range", f"run config {name} = {raw[name]!r}")
        raw.pop("v")
        raw["rate"] = float(raw["rate"])
        return cls(**raw)
