"""Differential tests: the Rust engine (``flockz._core``) against the NumPy reference.

``reference_model`` is written from docs/model.md alone with the literal definitions (atan2, exp,
tanh), while the engine uses dot/cross products and its own code paths; agreement to 1e-9 on
thousands of random and deliberately awkward configurations is the evidence that both implement
the page. Three levels are compared: one pair (``pair_terms``), one agent's decision
(``Model.decide``) and the batch engine step for step (``simulate``).

Tolerance: a value agrees when it is within 1e-9 absolutely or relatively, whichever is looser.
Neighbour ids are compared exactly, except where two candidates' influences differ by less than
1e-12 relatively (then rounding alone may order them either way); such cases are counted and
must stay under 1 %. Candidates whose influence inputs are bit-identical (same state, or same
position seen by a stopped observer) are exact ties in any correct implementation, so they are
*not* skipped: they check the tie-to-lower-id rule.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

try:  # pytest's default (prepend) import mode puts tests/ itself on sys.path
    import reference_model as ref
except ModuleNotFoundError:  # tests/ imported as a package (importlib mode, tests/__init__.py)
    from tests import reference_model as ref

core = pytest.importorskip("flockz._core")

TOL = 1e-9
TIE = 1e-12
DECISION_KEYS = ("omega", "v_cmd", "vz_cmd", "dphi", "dv", "dvz")
PAIR_KEYS = ("dphi_ali", "dphi_att", "dv", "dvz", "influence")
DECIDE_SEEDS = range(5)
CASES_PER_SEED = 1000  # 5 x 1000 = 5000 random decisions
PAIR_SEEDS = range(2)
PAIRS_PER_SEED = 1000


def agrees(a: float, b: float) -> bool:
    return abs(a - b) <= max(TOL, TOL * max(abs(a), abs(b)))


def engine_defaults() -> dict[str, Any]:
    return dict(json.loads(core.default_params_json()))


def full_params(overrides: dict[str, Any]) -> dict[str, Any]:
    # The reference reads the engine's own defaults, so only the terms are under test here;
    # the defaults themselves are checked against docs/model.md section 8 separately.
    return {**ref.DEFAULTS, **engine_defaults(), **overrides}


def engine_model(params: dict[str, Any]) -> Any:
    return core.Model(json.dumps(params))


# --------------------------------------------------------------------------------------------
# Random configurations
# --------------------------------------------------------------------------------------------


def random_params(rng: np.random.Generator) -> dict[str, Any]:
    """Parameter values a user might plausibly set, well inside every term's sensible range."""

    def u(lo: float, hi: float) -> float:
        return float(rng.uniform(lo, hi))

    z_min = u(0.0, 8.0)
    z_max = z_min + u(4.0, 20.0)
    v_min = u(0.0, 0.5)
    v0 = v_min + u(0.1, 1.5)
    return {
        "g_ali": u(0.0, 0.5),
        "a_ali": u(-1.0, 1.0),
        "d0_ali": u(0.5, 5.0),
        "l_ali": u(1.0, 8.0),
        "g_att": u(0.0, 1.0),
        "a_att": u(-1.0, 1.0),
        "d0_att": u(0.5, 5.0),
        "l_att": u(1.0, 10.0),
        "g_acc": u(0.0, 1.0),
        "d0_v": u(0.5, 6.0),
        "l_acc": u(0.5, 5.0),
        "v0": v0,
        "v_min": v_min,
        "v_max": v0 + u(0.1, 1.5),
        "g_z": u(0.0, 0.5),
        "d0_z": u(0.5, 4.0),
        "a_z": u(0.3, 3.0),
        "l_z": u(1.0, 10.0),
        "sigma_z": u(0.5, 4.0),
        "vz_max": u(0.2, 2.0),
        "arena": bool(rng.random() < 0.5),
        "r_a": u(5.0, 50.0),
        "g_w": u(0.0, 3.0),
        "l_w": u(0.5, 5.0),
        "e_w1": u(-1.0, 2.0),
        "e_w2": u(-1.0, 1.0),
        "z_min": z_min,
        "z_max": z_max,
        "g_zw": u(0.0, 1.0),
        "dz_w": u(0.3, 3.0),
        "z_alt": u(z_min, z_max),
        "g_perp": u(0.0, 1.0),
        "g_par": u(0.0, 0.5),
        "g_nav": 0.0 if rng.random() < 0.5 else u(0.0, 1.0),
        "phi_target": u(-math.pi, math.pi),
        "g_rep": u(0.0, 3.0),
        "l_rep": u(1.0, 8.0),
        "g_zi": u(0.0, 2.0),
        "k": int(rng.integers(1, 5)),
        "omega_max": u(0.5, 4.0),
    }


def random_velocity(rng: np.random.Generator) -> tuple[list[float], float]:
    """[vx, vy, vz] and a phi_r; speeds avoid +-10 % around the 0.05 course threshold, where
    the course switches discontinuously between atan2 and phi_r."""
    phi_r = float(rng.uniform(-math.pi, math.pi))
    draw = rng.random()
    if draw < 0.10:
        return [0.0, 0.0, 0.0], phi_r
    speed = float(rng.uniform(0.0, 0.045)) if draw < 0.25 else float(rng.uniform(0.055, 2.5))
    heading = float(rng.uniform(-math.pi, math.pi))
    vz = 0.0 if rng.random() < 0.3 else float(rng.uniform(-1.5, 1.5))
    if rng.random() < 0.5:
        # A reference close to the velocity's course, as in flight (it leads by atan(omega tau)).
        phi_r = ref.wrap(heading + float(rng.normal(0.0, 0.3)))
    return [speed * math.cos(heading), speed * math.sin(heading), vz], phi_r


def random_own(rng: np.random.Generator, p: dict[str, Any]) -> np.ndarray:
    where = rng.random()
    r_a = p["r_a"]
    if where < 0.05:
        xy = [0.0, 0.0]  # the arena centre: atan2(0, 0) in the wall term
    else:
        if where < 0.55:
            rho = r_a * math.sqrt(float(rng.random()))
        elif where < 0.75:
            rho = r_a - float(rng.uniform(0.0, 2.0 * p["l_w"]))  # near the wall
        else:
            rho = r_a * float(rng.uniform(1.0, 2.0))  # outside the arena
        angle = float(rng.uniform(-math.pi, math.pi))
        xy = [max(rho, 0.0) * math.cos(angle), max(rho, 0.0) * math.sin(angle)]
    height = rng.random()
    if height < 0.2:
        z = p["z_min"] + float(rng.normal(0.0, p["dz_w"]))
    elif height < 0.4:
        z = p["z_max"] + float(rng.normal(0.0, p["dz_w"]))
    elif height < 0.45:
        z = p["z_alt"]
    elif height < 0.5:
        z = float(rng.uniform(-60.0, 80.0))  # far outside the band: exp() overflows
    else:
        z = float(rng.uniform(p["z_min"] - 3.0, p["z_max"] + 3.0))
    velocity, phi_r = random_velocity(rng)
    return np.array([*xy, z, *velocity, phi_r])


def random_offset(rng: np.random.Generator, lo: float, hi: float) -> np.ndarray:
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    return direction * math.exp(float(rng.uniform(math.log(lo), math.log(hi))))


def random_peers(rng: np.random.Generator, own: np.ndarray) -> np.ndarray:
    n_peers = 0 if rng.random() < 0.02 else int(rng.integers(1, 13))
    ids = rng.choice(100, size=n_peers, replace=False)  # unsorted ids test the tie rule
    rows: list[np.ndarray] = []
    for ident in ids:
        kind = rng.random()
        if kind < 0.08:
            position = own[:3].copy()  # coincident with the observer
        elif kind < 0.16:
            position = own[:3] + np.array([0.0, 0.0, float(rng.uniform(-5.0, 5.0))])  # stacked
        elif kind < 0.24 and rows:
            twin = rows[int(rng.integers(len(rows)))].copy()  # same state, another id
            twin[0] = float(ident)
            rows.append(twin)
            continue
        else:
            position = own[:3] + random_offset(rng, 1e-3, 40.0)
        velocity, phi_r = random_velocity(rng)
        rows.append(np.array([float(ident), *position, *velocity, phi_r]))
    return np.array(rows, dtype=np.float64).reshape(-1, 8)


def random_intruders(rng: np.random.Generator, own: np.ndarray, p: dict[str, Any]) -> np.ndarray:
    rows: list[np.ndarray] = []
    for _ in range(int(rng.integers(0, 4))):
        kind = rng.random()
        if kind < 0.1:
            rows.append(own[:3].copy())
        elif kind < 0.25:
            rows.append(own[:3] - np.array([0.0, 0.0, float(rng.uniform(0.2, 3.0))]))
        elif kind < 0.65:
            rows.append(own[:3] + random_offset(rng, 0.05, p["l_rep"]))
        else:
            rows.append(own[:3] + random_offset(rng, p["l_rep"], 50.0))
    return np.array(rows, dtype=np.float64).reshape(-1, 3)


def random_noise(rng: np.random.Generator) -> np.ndarray:
    if rng.random() < 0.5:
        return np.zeros(3)
    return rng.normal(size=3) * np.array([0.05, 0.05, 0.1])


@dataclass(frozen=True)
class Case:
    params: dict[str, Any]
    own: np.ndarray
    peers: np.ndarray
    intruders: np.ndarray
    noise: np.ndarray


def random_cases(seed: int, count: int) -> Iterator[Case]:
    rng = np.random.default_rng([20240607, seed])
    for _ in range(count):
        params = full_params(random_params(rng))
        own = random_own(rng, params)
        peers = random_peers(rng, own)
        intruders = random_intruders(rng, own, params)
        yield Case(params, own, peers, intruders, random_noise(rng))


# --------------------------------------------------------------------------------------------
# Comparison helpers
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Ties:
    in_order: bool  # two of the chosen are within TIE: only their order is uncertain
    at_cut: bool  # the k-th and (k+1)-th are within TIE: the chosen set itself is uncertain


def near_ties(own: np.ndarray, peers: np.ndarray, p: dict[str, Any]) -> Ties:
    influences = [ref.pair_terms(own, row, p).influence for row in peers]
    order = ref.select_neighbours(influences, [int(row[0]) for row in peers], len(peers))
    # A stopped observer's influence ignores the course terms (V_i = 0 multiplies them), so
    # then only the candidates' positions matter.
    relevant = slice(1, 4) if math.hypot(own[3], own[4]) == 0.0 else slice(1, 8)
    in_order = at_cut = False
    for rank in range(min(int(p["k"]), len(order) - 1)):
        a, b = order[rank], order[rank + 1]
        if np.array_equal(peers[a, relevant], peers[b, relevant]):
            continue  # an exact tie by construction: the id rule must decide it
        if abs(influences[a] - influences[b]) <= TIE * max(influences[a], influences[b]):
            if rank == int(p["k"]) - 1:
                at_cut = True
            else:
                in_order = True
    return Ties(in_order, at_cut)


def describe(case: Case) -> str:
    return (
        f"own={case.own.tolist()}\npeers={case.peers.tolist()}\n"
        f"intruders={case.intruders.tolist()}\nnoise={case.noise.tolist()}\n"
        f"params={json.dumps(case.params)}"
    )


def compare_decision(case: Case) -> tuple[list[str], bool]:
    """Mismatch descriptions for one case, and whether the id comparison had to be skipped."""
    got = engine_model(case.params).decide(
        np.ascontiguousarray(case.own),
        np.ascontiguousarray(case.peers),
        np.ascontiguousarray(case.intruders),
        np.ascontiguousarray(case.noise),
    )
    want = ref.decide(case.own, case.peers, case.intruders, case.noise, case.params)
    ties = near_ties(case.own, case.peers, case.params)
    problems: list[str] = []
    if not ties.at_cut:
        for key in DECISION_KEYS:
            if not agrees(float(got[key]), getattr(want, key)):
                problems.append(f"{key}: engine {got[key]!r} reference {getattr(want, key)!r}")
    got_ids = [int(i) for i in got["neighbours"]]
    got_influences = [float(x) for x in got["influences"]]
    if len(got_ids) != len(want.neighbours) or len(got_influences) != len(want.influences):
        problems.append(f"neighbour count: engine {got_ids} reference {want.neighbours}")
    else:
        if not (ties.in_order or ties.at_cut) and got_ids != want.neighbours:
            problems.append(f"neighbours: engine {got_ids} reference {want.neighbours}")
        for rank, (a, b) in enumerate(zip(got_influences, want.influences, strict=True)):
            if not agrees(a, b):
                problems.append(f"influence[{rank}]: engine {a!r} reference {b!r}")
    return problems, ties.in_order or ties.at_cut


def assert_no_problems(failures: list[str], total: int) -> None:
    assert not failures, f"{len(failures)} of {total} cases disagree; first:\n" + "\n\n".join(
        failures[:5]
    )


# --------------------------------------------------------------------------------------------
# a. decide
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", DECIDE_SEEDS)
def test_decide_agrees_with_reference_on_random_configurations(seed: int) -> None:
    failures: list[str] = []
    skipped = 0
    for case in random_cases(seed, CASES_PER_SEED):
        problems, tie_skipped = compare_decision(case)
        skipped += tie_skipped
        if problems:
            failures.append("\n".join(problems) + "\n" + describe(case))
    assert_no_problems(failures, CASES_PER_SEED)
    assert skipped < 0.01 * CASES_PER_SEED, f"{skipped} near-tie cases skipped"


def hard_cases() -> Iterator[tuple[str, Case]]:
    base = full_params({})
    stopped = np.array([0.0, 0.0, 10.0, 0.0, 0.0, 0.0, 1.3])
    # Identical rows: exact ties in any implementation, decided by the lower id.
    crowd = np.array([[float(i), 0.0, 0.0, 10.0, 0.0, 0.0, 0.0, 0.4] for i in (4, 2, 9)])
    none = np.zeros((0, 3))
    yield "all coincident and stopped at the centre", Case(base, stopped, crowd, none, np.zeros(3))
    # Only the peers' phi_r differ, and a stopped observer's influence ignores course terms.
    mixed = crowd.copy()
    mixed[:, 7] = [0.4, -2.0, 3.0]
    yield "coincident, stopped, phi_r differ", Case(base, stopped, mixed, none, np.zeros(3))
    on_top = stopped[None, :3].copy()
    yield "coincident with an intruder too", Case(base, stopped, crowd, on_top, np.zeros(3))
    yield "alone", Case(base, stopped, np.zeros((0, 8)), none, np.zeros(3))
    outside = np.array([80.0, -30.0, -40.0, 0.5, 0.5, -1.0, 0.0])
    yield "far outside, far below the floor", Case(base, outside, crowd, none, np.zeros(3))
    above = np.array([3.0, 4.0, 90.0, -1.0, 0.2, 2.0, 3.0])
    yield "far above the ceiling", Case(base, above, crowd, none, np.array([0.1, -0.2, 0.3]))
    twins = np.array([[float(i), 4.0, 2.0, 11.0, 1.0, 0.0, 0.0, 0.0] for i in (8, 5, 6, 7)])
    moving = np.array([0.0, 0.0, 10.0, 1.0, 0.0, 0.0, 0.0])
    yield "four identical candidates", Case({**base, "k": 3}, moving, twins, none, np.zeros(3))
    navigating = {**base, "arena": False, "g_nav": 0.7, "phi_target": 2.0}
    yield "no arena, navigation on", Case(navigating, outside, twins, none, np.zeros(3))
    saturated = np.array([[1.0, 0.3, 0.0, 10.0, -1.0, 0.0, 0.0, math.pi]])
    yield "saturated turn", Case({**base, "g_att": 50.0}, moving, saturated, none, np.zeros(3))


HARD_CASES = dict(hard_cases())


@pytest.mark.parametrize("name", list(HARD_CASES))
def test_decide_agrees_with_reference_on_hard_cases(name: str) -> None:
    case = HARD_CASES[name]
    problems, _ = compare_decision(case)
    assert not problems, name + "\n" + "\n".join(problems) + "\n" + describe(case)


# --------------------------------------------------------------------------------------------
# a'. decide on geometries hypothesis looks for: the fast pair path's edge cases
# --------------------------------------------------------------------------------------------

#: Separations of a candidate from the observer, by family: coincident, tiny, ordinary, at the
#: zero crossings of the attraction and speed profiles, where the Gaussians of the alignment and
#: vertical terms underflow, far, astronomically far. Not below 1e-150 m: squares of such
#: separations underflow and the engine takes the pair as coincident (docs/engine.md, "Numerics").
SEPARATIONS = st.one_of(
    st.just(0.0),
    st.floats(1e-9, 1e-3),
    st.floats(1e-9, 40.0),
    st.sampled_from([3.0, 3.5]),
    st.floats(80.0, 83.0),
    st.floats(134.0, 138.0),
    st.floats(1e3, 1e9),
    st.floats(1e12, 1e100),
)
ANGLES = st.floats(-math.pi, math.pi)
#: Horizontal speeds: stopped, below the 0.05 m/s course threshold, ordinary (+-10 % around the
#: threshold is left out: the course switches discontinuously there).
SPEEDS = st.one_of(st.just(0.0), st.floats(0.0, 0.045), st.floats(0.055, 2.5))


@st.composite
def awkward_cases(draw: st.DrawFn) -> Case:
    arena = draw(st.booleans())
    params = full_params({"arena": arena, "k": draw(st.integers(1, 6))})
    # The observer at the centre, anywhere, or exactly on the wall.
    where = draw(st.sampled_from(["centre", "anywhere", "wall"]))
    bearing = draw(ANGLES)
    radius = {"centre": 0.0, "anywhere": draw(st.floats(0.0, 60.0)), "wall": params["r_a"]}[where]
    z = draw(st.one_of(st.just(10.0), st.floats(-50.0, 60.0)))
    speed, heading, phi_r = draw(SPEEDS), draw(ANGLES), draw(ANGLES)
    own = np.array([radius * math.cos(bearing), radius * math.sin(bearing), z,
                    speed * math.cos(heading), speed * math.sin(heading),
                    draw(st.floats(-1.0, 1.0)), phi_r])
    rows = []
    for n in range(draw(st.integers(0, 8))):
        d, b, dz = draw(SEPARATIONS), draw(ANGLES), draw(st.one_of(st.just(0.0), st.floats(-5.0, 5.0)))
        v, h = draw(SPEEDS), draw(ANGLES)
        rows.append([float(n + 1), own[0] + d * math.cos(b), own[1] + d * math.sin(b), z + dz,
                     v * math.cos(h), v * math.sin(h), draw(st.floats(-0.5, 0.5)), draw(ANGLES)])
    if rows and draw(st.booleans()):
        # A candidate in the very state of another one: an exact tie, decided by the lower id.
        rows.append([float(len(rows) + 1), *rows[0][1:]])
    peers = np.array(rows, dtype=float).reshape(-1, 8)
    noise = np.array(draw(st.sampled_from([[0.0, 0.0, 0.0], [0.01, -0.02, 0.03]])))
    return Case(params, own, peers, np.zeros((0, 3)), noise)


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(awkward_cases())
def test_decide_agrees_with_reference_on_awkward_geometries(case: Case) -> None:
    """The engine's decision (its fast pair path: lanes, fused multiply-adds, its own exp, the
    one-pass top-k) against the straightforward NumPy reference, on the geometries where a
    vectorised path goes wrong first: coincident agents, zero speed, an observer on the wall,
    tiny and huge distances, the profiles' zero crossings and underflows, k above the number of
    candidates."""
    problems, _ = compare_decision(case)
    assert not problems, "\n".join(problems) + "\n" + describe(case)


# --------------------------------------------------------------------------------------------
# b. pair_terms
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", PAIR_SEEDS)
def test_pair_terms_agree_with_reference_on_random_pairs(seed: int) -> None:
    rng = np.random.default_rng([777, seed])
    failures: list[str] = []
    compared = 0
    while compared < PAIRS_PER_SEED:
        params = full_params(random_params(rng))
        own = random_own(rng, params)
        peers = random_peers(rng, own)
        if len(peers) == 0:
            continue
        peer = peers[0]
        compared += 1
        model = engine_model(params)
        got = model.pair_terms(np.ascontiguousarray(own), np.ascontiguousarray(peer))
        want = ref.pair_terms(own, peer, params)._asdict()
        bad = [
            f"{key}: engine {got[key]!r} reference {want[key]!r}"
            for key in PAIR_KEYS
            if not agrees(float(got[key]), want[key])
        ]
        if bad:
            failures.append(
                "\n".join(bad) + f"\nown={own.tolist()}\npeer={peer.tolist()}\n"
                f"params={json.dumps(params)}"
            )
    assert_no_problems(failures, PAIRS_PER_SEED)


# --------------------------------------------------------------------------------------------
# c. the batch engine, step for step
# --------------------------------------------------------------------------------------------

QUIET = {"n_phi": 0.0, "n_v": 0.0, "n_z": 0.0, "sigma_gps": 0.0, "sigma_wind": 0.0}
N_AGENTS = 6
DURATION = 10.0


def run_engine(overrides: dict[str, Any], seed: int) -> dict[str, Any]:
    scenario = {
        "agents": N_AGENTS,
        "duration": DURATION,
        "params": overrides,
        "schedule": [],
        "intruder": None,
    }
    return dict(core.simulate(json.dumps(scenario), seed))


def angle_agrees(a: float, b: float) -> bool:
    # phi_r is wrapped; two values either side of +-pi are the same angle.
    return abs(ref.wrap(a - b)) <= TOL


# Ten seconds from r_init = 5 m never reach a 25 m wall, so one variant squeezes the arena (and
# the altitude band) around the swarm to make the wall, floor and ceiling terms act.
BATCH_VARIANTS: dict[str, dict[str, Any]] = {
    "arena": {"arena": True},
    "open": {"arena": False},
    "tight-arena": {"arena": True, "r_a": 6.0, "z_min": 8.5, "z_max": 11.5, "k": 3},
    "open-navigating": {"arena": False, "g_nav": 0.5, "phi_target": 1.0, "k": 1},
}


def tick_mismatches(
    tick: int, run: dict[str, np.ndarray], step: ref.TickResult, params: dict[str, Any]
) -> list[str]:
    pos, vel, phi_r, neighbours = run["pos"], run["vel"], run["phi_r"], run["neighbours"]
    n_agents = pos.shape[1]
    problems: list[str] = []
    for i in range(n_agents):
        label = f"tick {tick} agent {i}"
        for name, want, got in (
            ("pos", step.pos[i], pos[tick + 1, i]),
            ("vel", step.vel[i], vel[tick + 1, i]),
        ):
            if not all(agrees(float(a), float(b)) for a, b in zip(got, want, strict=True)):
                problems.append(f"{label} {name}: engine {got.tolist()} ref {want.tolist()}")
        if not angle_agrees(float(phi_r[tick + 1, i]), float(step.phi_r[i])):
            problems.append(f"{label} phi_r: engine {phi_r[tick + 1, i]!r} ref {step.phi_r[i]!r}")
        # Row `tick` holds the neighbours chosen by the decision taken at that tick.
        others = [j for j in range(n_agents) if j != i]
        own = np.concatenate([pos[tick, i], vel[tick, i], [phi_r[tick, i]]])
        peers = np.column_stack(
            [np.array(others, dtype=np.float64), pos[tick, others], vel[tick, others],
             phi_r[tick, others]]
        )
        ties = near_ties(own, peers, params)
        chosen = step.decisions[i].neighbours
        padded = chosen + [-1] * (int(params["k"]) - len(chosen))
        if not (ties.in_order or ties.at_cut) and neighbours[tick, i].tolist() != padded:
            problems.append(f"{label} neighbours: engine {neighbours[tick, i].tolist()} "
                            f"ref {padded}")
    return problems


@pytest.mark.parametrize("variant", list(BATCH_VARIANTS))
def test_batch_engine_matches_reference_tick_by_tick(variant: str) -> None:
    overrides = {**QUIET, **BATCH_VARIANTS[variant]}
    params = full_params(overrides)
    run = {key: np.asarray(value) for key, value in run_engine(overrides, seed=3).items()
           if key != "summary"}
    n_rows = round(DURATION / params["dt_c"]) + 1
    assert run["pos"].shape == (n_rows, N_AGENTS, 3)
    assert run["vel"].shape == (n_rows, N_AGENTS, 3)
    assert run["phi_r"].shape == (n_rows, N_AGENTS)
    assert run["neighbours"].shape == (n_rows, N_AGENTS, params["k"])
    np.testing.assert_allclose(run["t"], np.arange(n_rows) * params["dt_c"], rtol=0, atol=1e-12)

    failures: list[str] = []
    for tick in range(n_rows - 1):
        step = ref.control_tick(run["pos"][tick], run["vel"][tick], run["phi_r"][tick], params)
        failures += tick_mismatches(tick, run, step, params)
    assert not failures, f"{len(failures)} mismatches; first:\n" + "\n".join(failures[:10])


@pytest.mark.parametrize("variant", list(BATCH_VARIANTS))
def test_batch_metrics_match_reference_metric_functions(variant: str) -> None:
    run = run_engine({**QUIET, **BATCH_VARIANTS[variant]}, seed=4)
    pos, vel = np.asarray(run["pos"]), np.asarray(run["vel"])
    for name, series, metric, state in (
        ("P", run["P"], ref.polarization, vel),
        ("D", run["D"], ref.dispersion, pos),
        ("dmin", run["dmin"], ref.min_distance, pos),
    ):
        values = np.asarray(series)
        assert values.shape == (pos.shape[0],), name
        for tick, value in enumerate(values):
            want = metric(state[tick])
            assert agrees(float(value), want), f"{name} at tick {tick}: {value!r} vs {want!r}"


def test_same_seed_gives_identical_runs_and_another_seed_does_not() -> None:
    # Noise on (the section 8 defaults), so that the seed actually matters.
    first = run_engine({}, seed=21)
    second = run_engine({}, seed=21)
    other = run_engine({}, seed=22)
    for key in ("t", "pos", "vel", "phi_r", "P", "D", "dmin", "neighbours"):
        assert np.array_equal(np.asarray(first[key]), np.asarray(second[key])), key
    assert not np.array_equal(np.asarray(first["pos"]), np.asarray(other["pos"]))


def test_engine_defaults_are_model_section_8() -> None:
    defaults = engine_defaults()
    missing = [key for key in ref.DEFAULTS if key not in defaults]
    assert not missing, f"default_params_json lacks {missing}"
    wrong = {
        key: (defaults[key], ref.DEFAULTS[key])
        for key in ref.SECTION_8_KEYS
        if defaults[key] != ref.DEFAULTS[key]
    }
    assert not wrong, f"engine default vs docs/model.md section 8: {wrong}"
    assert defaults["t_share"] == defaults["dt_c"]
