"""``flockz bench --peer DIR``: the authors' decision code (SwarmFish) timed beside flockz, same run.

SwarmFish's ``compute_interactions`` is imported from DIR (never copied into flockz) and driven by
a minimal plain-Python/numpy loop of the first-order vehicle of docs/model.md section 6, whose cost
is counted: that loop is what a SwarmFish user has to write. The mapping of flockz's parameters
onto ``SwarmParams`` and what the loop does are in docs/performance.md ("The peer comparison").
"""

from __future__ import annotations

import importlib.util
import math
import statistics
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from flockz import _core
from flockz.bench.engine import Figure, verdict
from flockz.model.batch import simulate
from flockz.model.scenario import Scenario

#: The performance goal: flockz per simulated agent-step at least this many times the peer.
GOAL_RATIO = 1000.0
#: The file of SwarmFish that holds ``SwarmParams``, ``State`` and ``compute_interactions``.
CONTROL_FILE = Path("swarmfish") / "swarm_control.py"


class PeerError(Exception):
    """DIR is not a usable SwarmFish checkout; the message names the path."""


def workload(agents: int = 10, duration: float = 120.0) -> Scenario:
    """``flock_core::bench::agent_steps_scenario`` as a Scenario: paper-sim, k = 2, control,
    physics and broadcasts at 20 Hz (dt_c = h = T_share = 0.05 s), no arena."""
    return Scenario.from_dict({"preset": "paper-sim", "agents": agents, "duration": duration,
                               "params": {"arena": False, "dt_c": 0.05, "h": 0.05, "t_share": 0.05}})


def load_swarm_control(directory: str | Path) -> ModuleType:
    """SwarmFish's ``swarm_control`` module, imported from ``DIR/swarmfish/swarm_control.py``.

    Loaded from its file path under a private module name, so nothing is added to ``sys.path``
    and an installed ``swarmfish`` (if any) is neither used nor shadowed.
    """
    root = Path(directory)
    path = root / CONTROL_FILE
    if not root.is_dir():
        raise PeerError(f"--peer {directory}: not a directory")
    if not path.is_file():
        raise PeerError(f"--peer {directory}: {path} not found (expected a SwarmFish checkout, "
                        f"the directory that holds {CONTROL_FILE})")
    name = "_flockz_peer_swarm_control"
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise PeerError(f"--peer {directory}: cannot import {path}")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up while the file executes
    try:
        spec.loader.exec_module(module)
    except Exception as e:  # whatever the peer's code raises on import is its failure, named
        raise PeerError(f"--peer {directory}: importing {path} failed: {type(e).__name__}: {e}") from None
    finally:
        sys.modules.pop(name, None)
    missing = [n for n in ("SwarmParams", "State", "compute_interactions") if not hasattr(module, n)]
    if missing:
        raise PeerError(f"--peer {directory}: {path} has no {', '.join(missing)}")
    return module


def swarm_params(sf: ModuleType, p: dict[str, Any]) -> Any:
    """flockz's parameters ``p`` as SwarmFish's ``SwarmParams``, every field (docs/performance.md).

    Where SwarmFish's form differs from flockz's, the field is chosen to give flockz's term:
    flockz's alignment anisotropy ``1 + a_ali cos psi`` is SwarmFish's ``b1_ali`` (its ``a_ali``
    multiplies ``cos 2 dphi``: 0); flockz's ``1 - a_att cos psi`` is SwarmFish's
    ``1 + a_att cos psi``, so the sign flips. Wall, floor, ceiling and obstacle terms keep their
    values but are off in the loop (no arena: no wall, z_min, z_max or obstacles are passed).
    """
    return sf.SwarmParams(
        # wall (off: no arena)
        y_w=p["g_w"], l_w=p["l_w"], e1_w=p["e_w1"], e2_w=p["e_w2"], y_z_w=p["g_zw"], dz_w=p["dz_w"],
        # attraction
        y_att=p["g_att"], l_att=p["l_att"], d0_att=p["d0_att"], a_att=-p["a_att"],
        b1_att=0.0, b2_att=0.0,
        # alignment
        y_ali=p["g_ali"], l_ali=p["l_ali"], d0_ali=p["d0_ali"], a_ali=0.0,
        b1_ali=p["a_ali"], b2_ali=0.0,
        # speed
        y_acc=p["g_acc"], l_acc=p["l_acc"], d0_v=p["d0_v"],
        # vertical
        y_z=p["g_z"], l_z=p["l_z"], a_z=p["a_z"], d0_z=p["d0_z"], sigma_z=p["sigma_z"],
        # navigation: course target, altitude hold, vertical damping
        y_nav=p["g_nav"], y_z_nav=p["g_perp"], y_vz_nav=p["g_par"],
        # intruders (none in the workload)
        y_intruder=p["g_rep"], y_z_intruder=p["g_zi"], l_intruder=p["l_rep"],
        # obstacles: flockz has none; config/demo.yaml's values, never used (none are passed)
        y_obs=1.0, t_obs=3.0, e1_obs=1.4, e2_obs=0.0,
        use_heading=False,
    )


@dataclass
class PeerRun:
    """One timed run of the peer loop."""

    agents: int
    duration: float
    ticks: int
    seconds: float
    #: Of ``seconds``, the time spent inside ``compute_interactions`` (the rest is the loop).
    decision_seconds: float
    final_polarization: float
    #: Every chosen neighbour was another agent of the swarm, k of them at every call.
    neighbours_ok: bool
    checks: list[str] = field(default_factory=list)

    @property
    def agent_steps_per_s(self) -> float:
        return self.agents * self.ticks / self.seconds


def run_peer(sf: ModuleType, agents: int = 10, duration: float = 120.0, seed: int = 1) -> PeerRun:
    """Fly the workload with SwarmFish's decisions and the first-order vehicle, timed.

    Each control tick every agent calls ``compute_interactions`` with all the others as
    neighbours and ``nb_influent = k``, holding the target altitude; the commands are clamped as
    flockz clamps them, Gaussian noises of flockz's standard deviations added (numpy's generator,
    not flockz's), and the vehicle integrated exactly over each physics step (docs/model.md
    section 6). The initial states are flockz's for the same scenario and seed.
    """
    sc = workload(agents, duration)
    p: dict[str, Any] = dict(sc.params)
    start_state = simulate(workload(agents, float(p["dt_c"])), seed, states=True, metrics=False)
    pos = np.array(start_state.pos[0], dtype=float)
    vel = np.array(start_state.vel[0], dtype=float)
    phi_r = np.array(start_state.phi_r[0], dtype=float)
    params = swarm_params(sf, p)
    k, dt_c, h, tau = int(p["k"]), float(p["dt_c"]), float(p["h"]), float(p["tau"])
    substeps = round(dt_c / h)
    decay = math.exp(-h / tau)
    gain = tau * (1.0 - decay)
    sigma = np.array([p["n_phi"], p["n_v"], p["n_z"]], dtype=float)
    lo = np.array([-p["omega_max"], p["v_min"], -p["vz_max"]], dtype=float)
    hi = np.array([p["omega_max"], p["v_max"], p["vz_max"]], dtype=float)
    v0, z_alt = float(p["v0"]), float(p["z_alt"])
    ticks = sc.tick_count()
    names = [str(i) for i in range(agents)]
    rng = np.random.default_rng(seed)
    state_cls, decide = sf.State, sf.compute_interactions
    picks: list[list[tuple[str, str]]] = []  # checked after the timing, not inside it
    clock = time.perf_counter
    in_decisions = 0.0

    begin = clock()
    for tick in range(ticks):
        now = tick * dt_c
        states = [state_cls(pos=pos[i].copy(), speed=vel[i].copy(), heading=float(phi_r[i]),
                            timestamp=now, name=names[i]) for i in range(agents)]
        raw = np.empty((agents, 3))
        for i in range(agents):
            others = states[:i] + states[i + 1:]
            t0 = clock()
            cmd, chosen = decide(states[i], params, neighbors=others, nb_influent=k, direction=None,
                                 altitude=z_alt, wall=None, z_min=None, z_max=None, obstacles=[],
                                 intruders=[])
            in_decisions += clock() - t0
            raw[i] = (cmd.delta_course, v0 + cmd.delta_speed, cmd.delta_vz)
            picks.append(chosen)
        cmds = np.clip(raw + rng.standard_normal((agents, 3)) * sigma, lo, hi)
        omega, v_cmd, vz_cmd = cmds[:, 0], cmds[:, 1], cmds[:, 2]
        for _ in range(substeps):
            mid = phi_r + omega * (0.5 * h)
            target = np.column_stack((v_cmd * np.cos(mid), v_cmd * np.sin(mid), vz_cmd))
            pos += target * h + (vel - target) * gain
            vel = target + (vel - target) * decay
            phi_r = phi_r + omega * h
    seconds = clock() - begin

    expect = min(k, agents - 1)
    neighbours_ok = all(
        len(chosen) == expect and all(o == names[n % agents] and j != o and j in names for o, j in chosen)
        for n, chosen in enumerate(picks))

    speeds = np.linalg.norm(vel, axis=1)
    unit = vel / np.where(speeds > 0, speeds, 1.0)[:, None]
    pol = float(np.linalg.norm(unit.sum(axis=0)) / agents)
    checks = []
    if not (math.isfinite(pol) and 0.0 <= pol <= 1.0 + 1e-12):
        checks.append(f"final polarization {pol} is not in [0, 1]")
    if not np.isfinite(pos).all():
        checks.append("non-finite positions")
    if not neighbours_ok:
        checks.append(f"a call did not choose {expect} other agents of the swarm")
    return PeerRun(agents, sc.duration, ticks, seconds, in_decisions, pol, neighbours_ok, checks)


def flockz_rates(agents: int, duration: float, repeats: int, seed: int = 1) -> dict[str, list[float]]:
    """flockz's agent-steps/s on the same workload (``_core.agent_steps_per_s``: the Rust
    ``agent_steps_scenario``), fast and straightforward pair paths and four runs side by side (as
    a sweep runs them) interleaved."""
    fast: list[float] = []
    reference: list[float] = []
    side: list[float] = []
    for _ in range(repeats):
        fast.append(_core.agent_steps_per_s(agents, duration, False, seed))
        reference.append(_core.agent_steps_per_s(agents, duration, True, seed))
        side.append(_core.agent_steps_per_s(agents, duration, False, seed, side_by_side=True))
    return {"fast": fast, "straightforward": reference, "side_by_side": side}


def compare(directory: str | Path, agents: int = 10, duration: float = 120.0, repeats: int = 3,
            flockz_repeats: int = 10) -> dict[str, Any]:
    """The peer runs and flockz's, in this run; raises :class:`PeerError` for a bad DIR."""
    return compare_with(load_swarm_control(directory), directory, agents, duration, repeats,
                        flockz_repeats)


def compare_with(sf: ModuleType, directory: str | Path, agents: int = 10, duration: float = 120.0,
                 repeats: int = 3, flockz_repeats: int = 10) -> dict[str, Any]:
    """:func:`compare` with SwarmFish already loaded from ``directory``.

    The peer runs ``repeats`` times; flockz runs ``flockz_repeats`` times (each path) before each
    peer run and once more after the last, so both are timed under the same conditions. Each
    side's best is its least disturbed figure; the ratio is best over best (medians beside it).
    """
    fast: list[float] = []
    reference: list[float] = []
    side: list[float] = []
    runs: list[PeerRun] = []
    for _ in range(repeats):
        rates = flockz_rates(agents, duration, flockz_repeats)
        fast += rates["fast"]
        reference += rates["straightforward"]
        side += rates["side_by_side"]
        runs.append(run_peer(sf, agents, duration))
    rates = flockz_rates(agents, duration, flockz_repeats)
    fast += rates["fast"]
    reference += rates["straightforward"]
    side += rates["side_by_side"]
    best = max(runs, key=lambda r: r.agent_steps_per_s)
    checks = sorted({c for r in runs for c in r.checks})
    if len({r.final_polarization for r in runs}) != 1:
        checks.append("repeated runs of the same seed ended differently")
    x = best.agent_steps_per_s
    x_med = statistics.median(r.agent_steps_per_s for r in runs)
    y, y_ref, y_med = max(fast), max(reference), statistics.median(fast)
    ratio, side_ratio = y / x, max(side) / x
    return {
        "peer": {
            "directory": str(Path(directory).resolve()),
            "file": str((Path(directory) / CONTROL_FILE).resolve()),
            "agents": agents, "duration": best.duration, "ticks": best.ticks, "runs": len(runs),
            "seconds": best.seconds, "decision_seconds": best.decision_seconds,
            "agent_steps_per_s": x, "median": x_med,
            "final_polarization": best.final_polarization, "sanity_checks_failed": checks,
            "what": "SwarmFish compute_interactions (imported from DIR) + flockz's plain-Python/numpy "
                    "first-order vehicle loop, loop cost counted",
        },
        "flockz": {
            "agent_steps_per_s": y, "median": y_med,
            "straightforward_agent_steps_per_s": y_ref,
            "straightforward_median": statistics.median(reference), "runs": len(fast),
            "side_by_side_agent_steps_per_s": max(side),
        },
        "ratio": ratio, "ratio_of_medians": y_med / x_med, "ratio_straightforward": y_ref / x,
        "ratio_side_by_side": side_ratio,
        "goal_ratio": GOAL_RATIO, "goal_met": ratio >= GOAL_RATIO,
        "goal_met_side_by_side": side_ratio >= GOAL_RATIO,
    }


def figures(result: dict[str, Any]) -> list[Figure]:
    """The comparison as rows of ``flockz bench``'s figures (for ``--json``)."""
    peer, fz = result["peer"], result["flockz"]
    where = f"N={peer['agents']}, {peer['duration']:g} s, 20 Hz, no arena"
    return [
        Figure(f"peer (SwarmFish + Python loop) agent-steps/s, {where}", peer["agent_steps_per_s"],
               "steps/s", f"{peer['seconds']:.3g} s wall"),
        Figure("flockz agent-steps/s, same workload, same run", fz["agent_steps_per_s"], "steps/s",
               f"best of {fz['runs']}, median {fz['median']:.3g}"),
        Figure("flockz / peer per agent-step", result["ratio"], "x",
               f"asked >= {result['goal_ratio']:g}x: {verdict(result['goal_met'])}"),
        Figure("  the same, four runs side by side", result["ratio_side_by_side"], "x",
               f"asked >= {result['goal_ratio']:g}x: {verdict(result['goal_met_side_by_side'])}"),
    ]


def format_report(result: dict[str, Any]) -> str:
    peer, fz = result["peer"], result["flockz"]
    share = 100 * peer["decision_seconds"] / peer["seconds"]
    sanity = ("neighbours all among the agents" if not peer["sanity_checks_failed"]
              else "FAILED: " + "; ".join(peer["sanity_checks_failed"]))
    lines = [
        f"peer comparison: N={peer['agents']}, {peer['duration']:g} s simulated, control and physics "
        "at 20 Hz, k=2, no arena, one core",
        f"  the peer: SwarmFish compute_interactions from {peer['file']}, driven by flockz's plain "
        "Python/numpy first-order vehicle loop (what a SwarmFish user writes; its cost is counted)",
        f"  peer (SwarmFish + loop) {peer['agent_steps_per_s']:.4g} agent-steps/s, "
        f"flockz {fz['agent_steps_per_s']:.4g} agent-steps/s, ratio {result['ratio']:.4g}",
        f"    peer: best of {peer['runs']} runs (median {peer['median']:.4g}), {peer['ticks']} ticks in "
        f"{peer['seconds']:.3g} s wall, {share:.0f} % of it inside compute_interactions",
        f"    flockz: best of {fz['runs']} runs of the same workload (median {fz['median']:.4g}); "
        f"straightforward pair path {fz['straightforward_agent_steps_per_s']:.4g}, "
        f"ratio {result['ratio_straightforward']:.4g}; ratio of the medians {result['ratio_of_medians']:.4g}",
        f"    flockz, four runs side by side (as a sweep runs them): "
        f"{fz['side_by_side_agent_steps_per_s']:.4g} agent-steps/s, ratio {result['ratio_side_by_side']:.4g}",
        f"  goal: flockz >= {result['goal_ratio']:g}x the peer per agent-step: one run "
        f"{verdict(result['goal_met'])}, four runs side by side {verdict(result['goal_met_side_by_side'])}",
        f"  sanity (not a differential test): peer's final polarization {peer['final_polarization']:.3f}, "
        + sanity,
    ]
    return "\n".join(lines)
