"""Type stubs for the native module ``flockz._core`` (crates/flock_core/src/python.rs).

Arrays are numpy float64 unless stated. Parameters and scenarios cross as JSON text (see
``flockz.model.scenario.Scenario.to_json``).
"""

from collections.abc import Callable
from typing import Any, Literal, Self, final

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "SIDE_BY_SIDE_MAX_AGENTS",
    "SIDE_BY_SIDE_RUNS",
    "Agent",
    "Model",
    "RunSummary",
    "Sim",
    "__version__",
    "agent_steps_per_s",
    "check_scenario_json",
    "decode_state",
    "default_params_json",
    "lane_copies",
    "pair_interaction_ns",
    "pair_interaction_ns_reference",
    "simulate",
    "swarm_pair_ns",
    "sweep",
]

__version__: str
#: A sweep runs this many runs at once side by side (one to a SIMD lane) ...
SIDE_BY_SIDE_RUNS: int
#: ... for swarms of at most this many agents; larger ones run one at a time.
SIDE_BY_SIDE_MAX_AGENTS: int

_Float = NDArray[np.float64]
_Verdict = Literal["delivered", "pending", "lost", "out_of_range", "ignored"]
_Heard = _Verdict | Literal["tick_range", "inconsistent_time", "own", "replayed_seq", "not_flying"]

def default_params_json() -> str:
    """The default parameters (preset ``paper-sim``) as a JSON object."""

def decode_state(
    key: str, payload: bytes, n_agents: int | None = None
) -> tuple[int, int, int, float, _Float] | None:
    """A state broadcast on ``key`` as ``(id, seq, tick, t, [x, y, z, vx, vy, vz, phi_r])`` when
    the fast reader vouches for it; None otherwise (decode it with :mod:`flockz.bus.wire`, which
    accepts it or names the reason)."""

def check_scenario_json(scenario_json: str) -> str:
    """Check a scenario as the engine reads it; returns its normalised JSON. Raises ValueError."""

def pair_interaction_ns(n: int, reps: int, seed: int = 1) -> float:
    """Nanoseconds per pair interaction with ``n`` agents all considering each other."""

def pair_interaction_ns_reference(n: int, reps: int, seed: int = 1) -> float:
    """:func:`pair_interaction_ns` of the straightforward (reference) pair path, same swarm."""

def swarm_pair_ns(n: int, reps: int, reference: bool = False, seed: int = 1) -> float:
    """Nanoseconds per directed pair interaction inside the whole-swarm decision (the batch
    engine's perfect-link path, each pair's shared part once for both directions), same swarm as
    :func:`pair_interaction_ns`; ``reference`` takes the straightforward pair path."""

def lane_copies() -> tuple[list[str], int, int]:
    """The compiled copies of the fast path's lane loops this CPU runs, widest first
    (``Avx512``, ``Avx2``, ``Baseline``), and the shortest loops the widest runs (0: every loop):
    of one run's decisions, and the longest diagonal of runs side by side."""

def agent_steps_per_s(
    n: int, duration: float, reference: bool = False, seed: int = 1, side_by_side: bool = False
) -> float:
    """Agent-steps/s of one batch run on this thread (``n`` agents, 20 Hz, no arena); ``reference``
    takes the straightforward pair path; ``side_by_side``: four runs side by side, as a sweep
    runs them."""

def simulate(
    scenario_json: str, seed: int, states: bool = True, metrics: bool = True, messages: bool = False
) -> dict[str, Any]:
    """Run one scenario; returns ``summary`` (dict) and the time series arrays (``messages``: also
    what the distributed run's processes would publish)."""

def sweep(
    scenario_jsons: list[str],
    seeds: list[int],
    threads: int | None = None,
    states: bool = False,
    metrics: bool = False,
    progress: Callable[[int], object] | None = None,
    side_by_side: bool = True,
) -> list[dict[str, Any]]:
    """Run many (scenario, seed) jobs in parallel with the GIL released; runs of one swarm size and
    length go four at a time side by side unless ``side_by_side`` is false (the same results).

    ``progress(done)`` is called a few times a second. Ctrl-C, or an exception from ``progress``,
    stops the sweep: the runs in flight finish, no other starts, and the exception is raised."""

@final
class Model:
    """The decision function with a fixed parameter set."""

    def __new__(cls, params_json: str) -> Self: ...
    def params_json(self) -> str: ...
    def decide(self, own: _Float, peers: _Float, intruders: _Float, noise: _Float) -> dict[str, Any]:
        """own (7,) [x,y,z,vx,vy,vz,phi_r]; peers (M,8) [id, ...]; intruders (K,3); noise (3,).

        Returns omega, v_cmd, vz_cmd (clamped), dphi, dv, dvz (totals), neighbours, influences."""
    def pair_terms(self, own: _Float, peer: _Float) -> dict[str, float]:
        """dphi_ali, dphi_att, dv, dvz and influence of ``peer`` (8,) on ``own`` (7,)."""

@final
class RunSummary:
    """The run summary fed one control tick at a time, as the batch engine computes it."""

    def __new__(cls, agents: int, t_skip: float, d_col: float) -> Self: ...
    def add(self, now: float, pol: float, disp: float, dmin: float, mill: float) -> None: ...
    @property
    def samples(self) -> int: ...
    def finish(
        self, duration: float, seed: int, final_g_ali: float, final_g_att: float
    ) -> dict[str, Any]: ...

@final
class Sim:
    """The simulator's side of a run: truth, dynamics, intruders, schedule, clock."""

    def __new__(cls, scenario_json: str, seed: int) -> Self: ...
    @property
    def tick(self) -> int: ...
    @property
    def time(self) -> float: ...
    @property
    def ticks(self) -> int: ...
    @property
    def agents(self) -> int: ...
    def params_json(self) -> str: ...
    def apply_schedule(self) -> list[tuple[str, float]]: ...
    def telemetry(self) -> _Float:
        """(N, 7) [x, y, z, vx, vy, vz, phi_r], GPS noise applied."""
    def intruders(self) -> tuple[_Float, list[int]]:
        """((K, 7) [x, y, z, vx, vy, vz, active], approach indices)."""
    def intruder_positions(self) -> _Float:
        """(K, 3) positions of the intruders in flight."""
    def truth(self) -> tuple[_Float, _Float, _Float]:
        """(positions (N, 3), ground velocities (N, 3), course references (N,))."""
    def metrics(self) -> tuple[float, float, float, float]:
        """(polarization, dispersion, minimum distance, milling) of the true state."""
    def step(self, commands: _Float) -> None:
        """Integrate to the next tick with (N, 3) [omega, v_cmd, vz_cmd]."""

@final
class Agent:
    """One agent's brain: its inbox, link-model receiver and decision."""

    def __new__(cls, id: int, seed: int, params_json: str, n_agents: int, ticks: int, dt_c: float) -> Self:
        """Agent ``id`` of a run of ``n_agents`` agents and ``ticks`` control ticks of ``dt_c`` s."""
    @property
    def id(self) -> int: ...
    def params_json(self) -> str: ...
    def set_param(self, name: str, value: float) -> None: ...
    def broadcast(self, tick: int, t: float, telemetry: _Float) -> int | None:
        """The sequence number of this tick's state broadcast, or None off-period."""
    def receive(self, id: int, seq: int, tick: int, t: float, state: _Float, my_pos: _Float,
                now: float) -> _Verdict: ...
    def timely(self, tick: int, t: float) -> Literal["tick_range", "inconsistent_time"] | None:
        """None if a message stamped ``tick``, ``t`` belongs to the run, else why not."""
    def accept_seq(self, sender: int, seq: int) -> bool:
        """The replay guard: whether ``seq`` is new from ``sender`` (then noted)."""
    def hear_state(self, key: str, payload: bytes, my_pos: tuple[float, float, float] | None,
                   now: float) -> _Heard | None:
        """Read, admit and offer a peer's broadcast in one call; None if the fast reader does
        not vouch for the payload (decode it strictly, then ``timely``, ``accept_seq``, ``receive``)."""
    def decide(self, tick: int, t: float, telemetry: _Float, intruders: _Float) -> tuple[float, float, float]:
        """(omega, v_cmd, vz_cmd) for this tick."""
    def chosen(self) -> tuple[list[int], list[float]]: ...
    def diagnostics(self, tick: int, t: float) -> bytes:
        """This agent's ``Diag`` message of ``tick`` as JSON (chosen neighbours and
        influences of its last decision, every link's delivered / dropped / late counts)."""

    def known_ids(self) -> list[int]: ...
    def link_counters(self) -> list[tuple[int, int, int, int, int]]:
        """[(peer, delivered, dropped, late, stale)]."""
