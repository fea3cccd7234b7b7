"""docs/model.md section 9 behaviours, checked on the NumPy reference itself.

The differential tests trust ``reference_model`` as the oracle for the Rust engine; these tests
are what makes that trust earned: each of the ten behaviours every implementation must show is
checked here on the reference, with the section 8 defaults unless a test says otherwise.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

try:  # pytest's default (prepend) import mode puts tests/ itself on sys.path
    import reference_model as ref
except ModuleNotFoundError:  # tests/ imported as a package (importlib mode, tests/__init__.py)
    from tests import reference_model as ref

NO_NOISE = np.zeros(3)
NO_INTRUDERS = np.zeros((0, 3))
NO_PEERS = np.zeros((0, 8))


def own_state(
    x: float = 0.0,
    y: float = 0.0,
    z: float = 10.0,
    vx: float = 1.0,
    vy: float = 0.0,
    vz: float = 0.0,
    phi_r: float | None = None,
) -> np.ndarray:
    course = math.atan2(vy, vx) if phi_r is None else phi_r
    return np.array([x, y, z, vx, vy, vz, course])


def peer_state(
    ident: int,
    x: float,
    y: float,
    z: float = 10.0,
    vx: float = 1.0,
    vy: float = 0.0,
    vz: float = 0.0,
    phi_r: float | None = None,
) -> np.ndarray:
    return np.concatenate([[float(ident)], own_state(x, y, z, vx, vy, vz, phi_r)])


def social_only(**overrides: Any) -> dict[str, Any]:
    # No arena and the agent flying level at z_alt: the vertical navigation terms vanish and
    # what is left is the social interaction under test.
    return ref.make_params(arena=False, **overrides)


def decide_with(
    own: np.ndarray,
    peers: list[np.ndarray] | np.ndarray,
    params: dict[str, Any],
    intruders: np.ndarray = NO_INTRUDERS,
) -> ref.Decision:
    rows = np.asarray(peers, dtype=np.float64).reshape(-1, 8)
    return ref.decide(own, rows, intruders, NO_NOISE, params)


# --- 1 -----------------------------------------------------------------------------------------


def test_far_neighbour_ahead_left_attracts_and_speeds_up() -> None:
    params = social_only()
    own = own_state()
    peer = peer_state(1, 9.0, 4.0)
    terms = ref.pair_terms(own, peer, params)
    assert terms.dphi_att > 0.0
    assert terms.dv > 0.0
    assert terms.dphi_ali == pytest.approx(0.0, abs=1e-15)  # same course: nothing to align

    decision = decide_with(own, [peer], params)
    assert decision.neighbours == [1]
    assert decision.dphi > 0.0 and decision.omega > 0.0
    assert decision.v_cmd > params["v0"]


# --- 2 -----------------------------------------------------------------------------------------


@pytest.mark.parametrize(("x", "y"), [(0.0, 1.5), (1.0, 1.0), (-1.0, 2.0), (0.5, 2.9)])
def test_neighbour_closer_than_d0_att_on_left_repels(x: float, y: float) -> None:
    params = social_only()
    own = own_state()
    peer = peer_state(1, x, y)
    geometry = ref.relative_geometry(own[:3], 0.0, peer[1:4], 0.0, params["sigma_z"])
    assert geometry.d < params["d0_att"] and geometry.psi > 0.0

    assert ref.pair_terms(own, peer, params).dphi_att < 0.0
    decision = decide_with(own, [peer], params)
    assert decision.dphi < 0.0 and decision.omega < 0.0


# --- 3 -----------------------------------------------------------------------------------------


def test_neighbour_overhead_one_metre_makes_descend_and_four_metres_makes_climb() -> None:
    params = social_only()
    own = own_state(z=params["z_alt"])
    close = decide_with(own, [peer_state(1, 0.0, 0.0, params["z_alt"] + 1.0)], params)
    far = decide_with(own, [peer_state(1, 0.0, 0.0, params["z_alt"] + 4.0)], params)
    assert close.dvz_alt == 0.0 and close.dvz_par == 0.0
    assert close.dvz < 0.0 and close.vz_cmd < 0.0
    assert far.dvz > 0.0 and far.vz_cmd > 0.0
    # The same rule mirrored: a neighbour just below pushes i up.
    below = decide_with(own, [peer_state(1, 0.0, 0.0, params["z_alt"] - 1.0)], params)
    assert below.dvz > 0.0


# --- 4 -----------------------------------------------------------------------------------------


def test_neighbour_turned_left_aligns_left_more_when_ahead_than_behind() -> None:
    params = social_only()
    own = own_state()
    heading = 0.5
    vx, vy = math.cos(heading), math.sin(heading)
    ahead = ref.pair_terms(own, peer_state(1, 2.0, 0.0, vx=vx, vy=vy), params)
    behind = ref.pair_terms(own, peer_state(1, -2.0, 0.0, vx=vx, vy=vy), params)
    assert ahead.dphi_ali > 0.0
    assert behind.dphi_ali > 0.0
    assert ahead.dphi_ali > behind.dphi_ali
    # The term depends on the neighbour's course, not on where its phi_r points.
    stale = ref.pair_terms(own, peer_state(1, 2.0, 0.0, vx=vx, vy=vy, phi_r=-2.0), params)
    assert stale.dphi_ali == ahead.dphi_ali


# --- 5 -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("normal", [0.0, 1.0, 2.5, -2.0])
@pytest.mark.parametrize("offset_deg", [30.0, -30.0])
def test_wall_one_metre_away_turns_inwards_fast(normal: float, offset_deg: float) -> None:
    params = ref.make_params()
    rho = params["r_a"] - 1.0
    x, y = rho * math.cos(normal), rho * math.sin(normal)
    phi = normal + math.radians(offset_deg)
    dphi_w = ref.wall_course(x, y, phi, params)
    # Turning away from the outward normal means dphi_w has the sign of the offset.
    assert math.copysign(1.0, dphi_w) == math.copysign(1.0, offset_deg)
    assert abs(dphi_w) > 0.5

    own = own_state(x, y, params["z_alt"], math.cos(phi), math.sin(phi))
    decision = decide_with(own, NO_PEERS, params)
    assert decision.dphi == pytest.approx(dphi_w, abs=1e-15)


def test_wall_term_vanishes_at_centre_of_25m_arena() -> None:
    params = ref.make_params(r_a=25.0)
    for phi in np.linspace(-math.pi, math.pi, 73):
        assert abs(ref.wall_course(0.0, 0.0, float(phi), params)) < 1e-6
    assert ref.wall_attenuation(0.0, 0.0, params) == pytest.approx(1.0, abs=1e-12)


def test_wall_beyond_arena_acts_at_full_strength() -> None:
    # r_w clamps at 0 outside the arena [fix]: the push is the one at the wall itself.
    params = ref.make_params()
    phi = math.radians(30.0)
    at_wall = ref.wall_course(params["r_a"], 0.0, phi, params)
    outside = ref.wall_course(params["r_a"] + 7.0, 0.0, phi, params)
    assert outside == pytest.approx(at_wall, rel=1e-12)
    assert ref.wall_attenuation(params["r_a"] + 7.0, 0.0, params) == 0.0


def test_floor_pushes_up_and_ceiling_pushes_down() -> None:
    params = ref.make_params()
    assert ref.floor_ceiling(params["z_min"], params) > 0.5 * params["g_zw"]
    assert ref.floor_ceiling(params["z_max"], params) < -0.5 * params["g_zw"]
    mid = 0.5 * (params["z_min"] + params["z_max"])
    assert abs(ref.floor_ceiling(mid, params)) < 1e-12


# --- 6 -----------------------------------------------------------------------------------------


def test_intruder_ahead_left_within_l_rep_turns_right() -> None:
    params = social_only()
    own = own_state()
    intruder = np.array([[2.0, 1.5, 10.0]])
    decision = decide_with(own, NO_PEERS, params, intruders=intruder)
    assert math.hypot(2.0, 1.5) < params["l_rep"]
    assert decision.dphi_int < 0.0 and decision.dphi < 0.0
    assert decision.neighbours == []  # an intruder is never an influential neighbour


def test_intruder_one_metre_below_makes_climb() -> None:
    params = social_only()
    own = own_state(z=params["z_alt"])
    intruder = np.array([[0.0, 0.0, params["z_alt"] - 1.0]])
    decision = decide_with(own, NO_PEERS, params, intruders=intruder)
    assert decision.dvz_int > 0.0 and decision.dvz > 0.0 and decision.vz_cmd > 0.0


# --- 7 -----------------------------------------------------------------------------------------


def five_candidates(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    rows = []
    for ident in rng.permutation(np.arange(10, 15)):
        x, y = rng.uniform(-8.0, 8.0, 2)
        z = 10.0 + rng.uniform(-2.0, 2.0)
        heading = rng.uniform(-math.pi, math.pi)
        speed = rng.uniform(0.5, 1.5)
        rows.append(
            peer_state(int(ident), x, y, z, speed * math.cos(heading), speed * math.sin(heading))
        )
    return np.array(rows)


@pytest.mark.parametrize("seed", range(5))
@pytest.mark.parametrize("k", [1, 2, 3, 4])
def test_of_five_candidates_the_k_most_influential_are_used_in_any_order(
    seed: int, k: int
) -> None:
    params = social_only(k=k)
    own = own_state(vx=0.8, vy=0.3)
    peers = five_candidates(seed)
    terms = {int(row[0]): ref.pair_terms(own, row, params) for row in peers}
    by_influence = sorted(terms, key=lambda ident: -terms[ident].influence)

    decision = decide_with(own, peers, params)
    assert decision.neighbours == by_influence[:k]
    assert decision.influences == [terms[i].influence for i in by_influence[:k]]
    assert decision.dv == pytest.approx(sum(terms[i].dv for i in by_influence[:k]), abs=1e-15)
    assert decision.dvz == pytest.approx(
        sum(terms[i].dvz for i in by_influence[:k]) + decision.dvz_par + decision.dvz_alt,
        abs=1e-15,
    )

    for perm in itertools.permutations(range(len(peers))):
        assert decide_with(own, peers[list(perm)], params) == decision


def test_equally_influential_candidates_tie_to_the_lower_id() -> None:
    params = social_only(k=1)
    own = own_state()
    twins = [peer_state(ident, 4.0, 2.0) for ident in (7, 3, 5)]
    assert decide_with(own, twins, params).neighbours == [3]
    assert ref.select_neighbours([1.0, 2.0, 2.0, 0.5], [9, 4, 2, 1], 2) == [2, 1]


# --- 8 -----------------------------------------------------------------------------------------

coordinate = st.floats(-1e4, 1e4, allow_nan=False)
velocity = st.one_of(st.just(0.0), st.floats(-1e-3, 1e-3), st.floats(-20.0, 20.0))
angle = st.floats(-10.0, 10.0, allow_nan=False)


def agent_row(draw: st.DrawFn, position: list[float] | None = None) -> list[float]:
    where = position if position is not None else [draw(coordinate) for _ in range(3)]
    return [*where, *(draw(velocity) for _ in range(3)), draw(angle)]


@st.composite
def agent_rows(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    own = np.array(agent_row(draw))
    peers = []
    for ident in range(draw(st.integers(0, 6))):
        # Half of the peers coincide with the observer, moving or stopped.
        on_top = own[:3].tolist() if draw(st.booleans()) else None
        peers.append([float(ident), *agent_row(draw, on_top)])
    intruders = [
        own[:3].tolist() if draw(st.booleans()) else [draw(coordinate) for _ in range(3)]
        for _ in range(draw(st.integers(0, 2)))
    ]
    return own, np.array(peers).reshape(-1, 8), np.array(intruders).reshape(-1, 3)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(case=agent_rows(), arena=st.booleans(), k=st.integers(1, 4))
def test_every_output_is_finite_for_finite_inputs(
    case: tuple[np.ndarray, np.ndarray, np.ndarray], arena: bool, k: int
) -> None:
    own, peers, intruders = case
    decision = ref.decide(own, peers, intruders, NO_NOISE, ref.make_params(arena=arena, k=k))
    numbers = [
        decision.omega,
        decision.v_cmd,
        decision.vz_cmd,
        decision.dphi,
        decision.dv,
        decision.dvz,
        *decision.influences,
    ]
    assert all(math.isfinite(x) for x in numbers)


@pytest.mark.parametrize("arena", [True, False])
def test_coincident_motionless_agents_stay_finite(arena: bool) -> None:
    params = ref.make_params(arena=arena)
    # Everyone at the arena centre, stopped, on top of an intruder: every atan2(0, 0) at once.
    pos = np.zeros((4, 3))
    vel = np.zeros((4, 3))
    phi_r = np.array([0.0, 1.0, -2.0, 3.0])
    result = ref.control_tick(pos, vel, phi_r, params, intruders=np.zeros((1, 3)))
    assert np.all(np.isfinite(result.pos)) and np.all(np.isfinite(result.vel))
    assert np.all(np.isfinite(result.phi_r))
    for decision in result.decisions:
        assert all(math.isfinite(x) for x in (decision.omega, decision.v_cmd, decision.vz_cmd))
        assert len(decision.neighbours) == params["k"]
    assert math.isfinite(ref.polarization(vel)) and ref.polarization(vel) == 0.0
    assert ref.min_distance(pos) == 0.0 and ref.dispersion(pos) == 0.0


def test_stopped_agent_steers_by_its_course_reference() -> None:
    params = social_only()
    # Below V = 0.05 the course is phi_r: a neighbour at bearing pi/2 is then dead ahead.
    stopped = own_state(vx=0.03, vy=0.0, phi_r=math.pi / 2)
    terms = ref.pair_terms(stopped, peer_state(1, 0.0, 9.0), params)
    assert terms.dphi_att == pytest.approx(0.0, abs=1e-15)
    assert terms.dv > 0.0


# --- 9 -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("omega", [0.0, 0.7, -2.0])
def test_exact_integrator_matches_fine_euler(omega: float) -> None:
    params = ref.make_params()
    h, tau = params["h"], params["tau"]
    u = np.array([1.0, -2.0, 10.0])
    v = np.array([-0.3, 1.2, 0.4])
    phi_r, v_cmd, vz_cmd = 0.4, 1.7, -0.6

    n_euler = 10000  # per physics step: the Euler error, ~ h dt / tau^2, is then ~ 1e-7
    dt = h / n_euler
    for step in range(10):  # one full control period, each step checked from the same start
        phi_mid = phi_r + omega * h / 2.0
        target = np.array([v_cmd * math.cos(phi_mid), v_cmd * math.sin(phi_mid), vz_cmd])
        euler_u, euler_v = u.copy(), v.copy()
        for _ in range(n_euler):
            euler_u = euler_u + euler_v * dt
            euler_v = euler_v + (target - euler_v) / tau * dt
        u, v, next_phi = ref.integrate_step(u, v, phi_r, omega, v_cmd, vz_cmd, h, tau)
        np.testing.assert_allclose(v, euler_v, rtol=0.0, atol=1e-6, err_msg=f"step {step}")
        np.testing.assert_allclose(u, euler_u, rtol=0.0, atol=1e-6, err_msg=f"step {step}")
        assert next_phi == pytest.approx(ref.wrap(phi_r + omega * h), abs=1e-15)
        phi_r = next_phi


def test_velocity_relaxes_to_command_with_time_constant_tau() -> None:
    params = ref.make_params()
    u, v, phi = np.zeros(3), np.zeros(3), 0.0
    n_steps = round(params["tau"] / params["h"] * 50)
    for _ in range(n_steps):
        u, v, phi = ref.integrate_step(u, v, phi, 0.0, 1.0, 0.0, params["h"], params["tau"])
    np.testing.assert_allclose(v, [1.0, 0.0, 0.0], atol=1e-12)


# --- 10 ----------------------------------------------------------------------------------------


def random_swarm(seed: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    pos = np.column_stack([rng.uniform(-6.0, 6.0, (n, 2)), rng.uniform(9.0, 11.0, n)])
    heading = rng.uniform(-math.pi, math.pi, n)
    vel = np.column_stack([np.cos(heading), np.sin(heading), rng.normal(0.0, 0.1, n)])
    return pos, vel, heading


def run_reference(seed: int, n: int, ticks: int) -> list[ref.TickResult]:
    params = ref.make_params()
    pos, vel, phi_r = random_swarm(seed, n)
    noise_rng = np.random.default_rng([seed, 1])
    scale = np.array([params["n_phi"], params["n_v"], params["n_z"]])
    history = []
    for _ in range(ticks):
        noise = noise_rng.normal(size=(n, 3)) * scale
        result = ref.control_tick(pos, vel, phi_r, params, noise=noise)
        history.append(result)
        pos, vel, phi_r = result.pos, result.vel, result.phi_r
    return history


def test_same_seed_same_scenario_gives_identical_trajectories() -> None:
    first = run_reference(11, 7, 20)
    second = run_reference(11, 7, 20)
    for a, b in zip(first, second, strict=True):
        assert np.array_equal(a.pos, b.pos) and np.array_equal(a.vel, b.vel)
        assert np.array_equal(a.phi_r, b.phi_r) and a.decisions == b.decisions


@pytest.mark.parametrize("seed", range(3))
def test_agent_processing_order_does_not_change_the_tick(seed: int) -> None:
    # The reference's stand-in for "whatever the thread count": relabelling the storage order of
    # the agents (ids kept) permutes the result and changes nothing else, bit for bit.
    params = ref.make_params()
    n = 6
    pos, vel, phi_r = random_swarm(seed, n)
    base = ref.control_tick(pos, vel, phi_r, params)
    perm = np.random.default_rng(seed + 100).permutation(n)
    shuffled = ref.control_tick(pos[perm], vel[perm], phi_r[perm], params, ids=perm)
    assert np.array_equal(shuffled.pos, base.pos[perm])
    assert np.array_equal(shuffled.vel, base.vel[perm])
    assert np.array_equal(shuffled.phi_r, base.phi_r[perm])
    assert [base.decisions[i] for i in perm] == shuffled.decisions


# --- metrics (section 7) -----------------------------------------------------------------------


def test_metrics_of_known_configurations() -> None:
    aligned = np.tile([1.0, 2.0, 0.5], (5, 1))
    assert ref.polarization(aligned) == pytest.approx(1.0, abs=1e-15)
    opposed = np.array([[1.0, 0.0, 0.0], [-3.0, 0.0, 0.0]])
    assert ref.polarization(opposed) == pytest.approx(0.0, abs=1e-15)
    square = np.array([[1.0, 1.0, 0.0], [-1.0, 1.0, 0.0], [-1.0, -1.0, 0.0], [1.0, -1.0, 0.0]])
    assert ref.dispersion(square + 7.0) == pytest.approx(math.sqrt(2.0), abs=1e-12)
    assert ref.min_distance(np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 4.0], [9.0, 9.0, 9.0]])) == 5.0
    assert ref.min_distance(np.zeros((1, 3))) == math.inf
    assert ref.susceptibility(np.array([0.2, 0.4]), 10) == pytest.approx(0.1, abs=1e-12)


def test_random_headings_give_the_p0_baseline() -> None:
    # docs/model.md section 7: P0 = 0.5 sqrt(pi / N) for random (horizontal) headings.
    n = 10
    rng = np.random.default_rng(5)
    heading = rng.uniform(-math.pi, math.pi, (20000, n))
    values = [
        ref.polarization(np.column_stack([np.cos(h), np.sin(h), np.zeros(n)])) for h in heading
    ]
    assert np.mean(values) == pytest.approx(0.5 * math.sqrt(math.pi / n), rel=0.02)
