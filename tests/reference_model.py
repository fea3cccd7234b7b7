"""Independent NumPy reference of the flockz flocking model, for differential testing.

Written from ``docs/model.md`` only (sections 1-7; the paper's eqs. 13-23 with the page's
**[fix]** choices), without reading or importing the Rust engine or the ``flockz`` package, so
that an agreement between the two is evidence and not a copy. Every term is one small function
named after the paper's term and written with the literal definitions of docs/model.md: angles come
from ``atan2`` and ``wrap``, decays from ``np.exp`` and ``np.tanh``. The engine is allowed (and
expected) to use dot/cross products of unit vectors instead; this module deliberately does not,
so that the two computations can only agree if both follow the page.

Speed is not a goal here: everything is scalar Python over one agent at a time.

Conventions taken where docs/model.md leaves a choice open (each is also listed in the test report):

* an agent's course is ``atan2(vy, vx)`` when its horizontal speed is ``>= 0.05`` and its course
  reference ``phi_r`` otherwise (section 1 says "when V < 0.05 ... use phi_r");
* the bearing to a horizontally coincident agent (``dx == dy == 0``) is ``atan2(0, 0) = 0``,
  and so is the polar angle of an agent standing exactly at the arena centre;
* ``V_i`` in the influence (eq. 18) is the observer's actual horizontal speed, never replaced;
* the influence uses the unattenuated course terms; ``A_w`` only scales the chosen sum;
* without an arena there is no wall, floor or ceiling term and ``A_w = 1``; altitude hold,
  vertical smoothing and the course target act with or without an arena;
* ``|v_i|`` in vertical smoothing is the full 3D speed;
* polarization counts a motionless agent as a zero vector but still divides by N;
  the minimum distance of fewer than two agents is ``inf``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
Params = Mapping[str, Any]

TWO_PI = 2.0 * math.pi
# Below this horizontal speed the measured course is noise: docs/model.md section 1 uses phi_r.
COURSE_SPEED_MIN = 0.05
# Floor of |v_i| in vertical smoothing, so that a hovering agent's ratio vz/|v| stays bounded.
SMOOTHING_SPEED_FLOOR = 0.1

# docs/model.md section 8, preset ``paper-sim``, under the snake_case names of the binding contract.
# Keys the page gives no value for (the Gilbert-Elliott rates, the wind correlation time) carry
# the ``field`` preset's or a neutral value; the reference never reads them.
DEFAULTS: dict[str, Any] = {
    "g_ali": 0.2,
    "a_ali": 0.6,
    "d0_ali": 2.0,
    "l_ali": 3.0,
    "g_att": 0.5,
    "a_att": -0.33,
    "d0_att": 3.0,
    "l_att": 5.0,
    "g_acc": 0.3,
    "d0_v": 3.5,
    "l_acc": 2.5,
    "v0": 1.0,
    "v_min": 0.2,
    "v_max": 2.0,
    "g_z": 0.2,
    "d0_z": 2.0,
    "a_z": 1.0,
    "l_z": 5.0,
    "sigma_z": 2.0,
    "vz_max": 1.0,
    "arena": True,
    "r_a": 25.0,
    "g_w": 1.5,
    "l_w": 2.5,
    "e_w1": 1.0,
    "e_w2": 0.25,
    "z_min": 5.0,
    "z_max": 15.0,
    "g_zw": 0.5,
    "dz_w": 1.0,
    "z_alt": 10.0,
    "g_perp": 0.5,
    "g_par": 0.1,
    "g_nav": 0.0,
    "phi_target": 0.0,
    "g_rep": 1.2,
    "l_rep": 4.0,
    "g_zi": 1.0,
    "v_i": 2.0,
    "z_i": 10.0,
    "r_i": 30.0,
    "d_lock": 10.0,
    "t_pause": 30.0,
    "k": 2,
    "dt_c": 0.5,
    "h": 0.05,
    "tau": 1.119,
    "omega_max": 2.0,
    "n_phi": 0.0035,
    "n_v": 0.01,
    "n_z": 0.05,
    "sigma_gps": 0.0,
    "sigma_wind": 0.0,
    "tau_wind": 2.0,
    "t_share": 0.5,
    "t_forget": 5.0,
    "dead_reckoning": False,
    "l0": 0.0,
    "jitter": 0.0,
    "loss_model": "none",
    "p_loss": 0.0,
    "p_gb": 0.0,
    "p_bg": 1.0,
    "p_bad": 1.0,
    "r_comm": None,
    "t_skip": 60.0,
    "d_col": 0.5,
    "r_init": 5.0,
}

# The subset of DEFAULTS that docs/model.md section 8 states explicitly (used to check the engine's).
SECTION_8_KEYS: tuple[str, ...] = tuple(
    key for key in DEFAULTS if key not in {"tau_wind", "p_gb", "p_bg", "p_bad"}
)


def make_params(**overrides: Any) -> dict[str, Any]:
    """Section 8 defaults with ``overrides`` applied; unknown names are a caller's typo."""
    unknown = set(overrides) - set(DEFAULTS)
    if unknown:
        raise KeyError(f"unknown parameter(s): {sorted(unknown)}")
    params = dict(DEFAULTS)
    params.update(overrides)
    return params


# ---------------------------------------------------------------------------------------------
# Section 1: state and relative geometry
# ---------------------------------------------------------------------------------------------


def wrap(a: float) -> float:
    """Angle wrapped to [-pi, pi): mod(a + pi, 2 pi) - pi (Python's % is a floored modulo)."""
    return (a + math.pi) % TWO_PI - math.pi


def _sq(x: float) -> float:
    # x * x gives inf on overflow where Python's x ** 2 would raise.
    return x * x


def _polar_angle(y: float, x: float) -> float:
    # The contract fixes atan2(0, 0) = 0 for coincident points; spelling it out also avoids the
    # IEEE atan2(+-0, -0) = +-pi cases that a signed zero would otherwise produce.
    if x == 0.0 and y == 0.0:
        return 0.0
    return math.atan2(y, x)


def course(vx: float, vy: float, phi_r: float) -> float:
    """Course phi = atan2(vy, vx), or the course reference phi_r when V < 0.05."""
    if math.hypot(vx, vy) >= COURSE_SPEED_MIN:
        return math.atan2(vy, vx)
    return float(phi_r)


class Geometry(NamedTuple):
    """What i sees of j (docs/model.md section 1 table)."""

    d: float  # sigma_z-weighted distance d_ij^c (eq. 17)
    psi: float  # viewing angle, > 0 when j is on i's left
    dphi: float  # heading difference wrap(phi_j - phi_i)
    dz: float  # z_j - z_i


def relative_geometry(
    u_i: ArrayLike, phi_i: float, u_j: ArrayLike, phi_j: float, sigma_z: float
) -> Geometry:
    """d, psi, dphi and dz of j as observed by i, straight from their definitions."""
    ui = np.asarray(u_i, dtype=np.float64)
    uj = np.asarray(u_j, dtype=np.float64)
    dx = float(uj[0] - ui[0])
    dy = float(uj[1] - ui[1])
    dz = float(uj[2] - ui[2])
    d = math.sqrt(_sq(dx) + _sq(dy) + _sq(dz / sigma_z))
    psi = wrap(_polar_angle(dy, dx) - phi_i)
    dphi = wrap(phi_j - phi_i)
    return Geometry(d=d, psi=psi, dphi=dphi, dz=dz)


# ---------------------------------------------------------------------------------------------
# Section 2: social interaction with one neighbour
# ---------------------------------------------------------------------------------------------


def alignment(d: float, psi: float, dphi: float, p: Params) -> float:
    """dphi_ali (eq. 15, d0-normalised [fix])."""
    return float(
        p["g_ali"]
        * (d / p["d0_ali"] + 1.0)
        * np.exp(-_sq(d / p["l_ali"]))
        * np.sin(dphi)
        * (1.0 + p["a_ali"] * np.cos(psi))
    )


def attraction(d: float, psi: float, p: Params) -> float:
    """dphi_att (eq. 16, d0-normalised [fix]); negative (repulsive) below d0_att."""
    return float(
        p["g_att"]
        * (d / p["d0_att"] - 1.0)
        / (1.0 + _sq(d / p["l_att"]))
        * np.sin(psi)
        * (1.0 - p["a_att"] * np.cos(psi))
    )


def speed_term(d: float, psi: float, p: Params) -> float:
    """dv_ij (eq. 13 with the [fix] sign: a far neighbour ahead speeds i up)."""
    return float(p["g_acc"] * np.cos(psi) * (d / p["d0_v"] - 1.0) / (1.0 + d / p["l_acc"]))


def vertical_term(d: float, dz: float, p: Params) -> float:
    """dvz_ij (eq. 14 with the [fix] sign s): keeps about d0_z of vertical separation."""
    # s = +1 at dz == 0 exactly, as the page writes it (dz >= 0).
    s = 1.0 if dz >= 0.0 else -1.0
    return float(p["g_z"] * np.tanh((dz - s * p["d0_z"]) / p["a_z"]) * np.exp(-_sq(d / p["l_z"])))


def influence(dv: float, dvz: float, dphi_ali: float, dphi_att: float, speed_i: float) -> float:
    """I_ij (eq. 18): the course terms enter as the lateral speed change V_i * dphi."""
    return math.sqrt(_sq(dv) + _sq(dvz) + _sq(speed_i * (dphi_ali + dphi_att)))


class PairTerms(NamedTuple):
    """The four social terms of one pair and its influence (the engine's ``pair_terms``)."""

    dphi_ali: float
    dphi_att: float
    dv: float
    dvz: float
    influence: float


def pair_terms(own: ArrayLike, peer: ArrayLike, p: Params) -> PairTerms:
    """Social terms of ``peer`` = [id, x, y, z, vx, vy, vz, phi_r] on ``own`` = [x, ..., phi_r]."""
    o = np.asarray(own, dtype=np.float64)
    q = np.asarray(peer, dtype=np.float64)
    phi_i = course(o[3], o[4], o[6])
    phi_j = course(q[4], q[5], q[7])
    g = relative_geometry(o[0:3], phi_i, q[1:4], phi_j, p["sigma_z"])
    dphi_ali = alignment(g.d, g.psi, g.dphi, p)
    dphi_att = attraction(g.d, g.psi, p)
    dv = speed_term(g.d, g.psi, p)
    dvz = vertical_term(g.d, g.dz, p)
    speed_i = math.hypot(o[3], o[4])
    return PairTerms(dphi_ali, dphi_att, dv, dvz, influence(dv, dvz, dphi_ali, dphi_att, speed_i))


# ---------------------------------------------------------------------------------------------
# Section 3: the influential neighbours
# ---------------------------------------------------------------------------------------------


def select_neighbours(influences: Sequence[float], ids: Sequence[int], k: int) -> list[int]:
    """Positions (into the candidate list) of the k largest influences, largest first.

    Ties go to the lower agent id, so the choice never depends on the candidates' order.
    """
    order = sorted(range(len(influences)), key=lambda c: (-influences[c], ids[c]))
    return order[: max(int(k), 0)]


# ---------------------------------------------------------------------------------------------
# Section 4: arena
# ---------------------------------------------------------------------------------------------


def _wall_distance(x: float, y: float, p: Params) -> float:
    # Clamped at 0 outside the arena [fix]: the wall then acts at full strength.
    return max(0.0, p["r_a"] - math.hypot(x, y))


def wall_course(x: float, y: float, phi: float, p: Params) -> float:
    """dphi_w: turns i away from the outward normal of the circular wall."""
    r_w = _wall_distance(x, y, p)
    theta_w = wrap(phi - _polar_angle(y, x))
    return float(
        p["g_w"]
        * np.sin(theta_w)
        * (1.0 + p["e_w1"] * np.cos(theta_w) + p["e_w2"] * np.cos(2.0 * theta_w))
        * np.exp(-_sq(r_w / p["l_w"]))
    )


def wall_attenuation(x: float, y: float, p: Params) -> float:
    """A_w: social course terms fade out near (and beyond) the wall."""
    r_w = _wall_distance(x, y, p)
    return float(1.0 - np.exp(-_sq(r_w / p["l_w"])))


def floor_ceiling(z: float, p: Params) -> float:
    """dvz_w: logistic push up near the floor z_min, down near the ceiling z_max."""
    # Far outside the band exp() overflows to inf and the logistic correctly becomes 0.
    with np.errstate(over="ignore"):
        up = 2.0 * p["g_zw"] / (1.0 + np.exp((z - p["z_min"] - p["dz_w"]) / p["dz_w"]))
        down = 2.0 * p["g_zw"] / (1.0 + np.exp((p["z_max"] - z - p["dz_w"]) / p["dz_w"]))
    return float(up - down)


# ---------------------------------------------------------------------------------------------
# Section 5: navigation and intruders
# ---------------------------------------------------------------------------------------------


def altitude_hold(z: float, p: Params) -> float:
    """dvz_alt (eq. 19, restoring sign [fix])."""
    return float(-p["g_perp"] * np.tanh((z - p["z_alt"]) / p["a_z"]))


def vertical_smoothing(v: ArrayLike, p: Params) -> float:
    """dvz_par (damping sign [fix]): opposes the climb rate relative to the 3D speed."""
    vel = np.asarray(v, dtype=np.float64)
    speed = math.sqrt(_sq(float(vel[0])) + _sq(float(vel[1])) + _sq(float(vel[2])))
    return float(-p["g_par"] * np.sin(vel[2] / max(speed, SMOOTHING_SPEED_FLOOR)))


def course_target(phi: float, p: Params) -> float:
    """dphi_nav (eq. 20): steers towards phi_target; off by default (g_nav = 0)."""
    return float(p["g_nav"] * np.sin(wrap(p["phi_target"] - phi)))


def intruder_course(d: float, psi: float, p: Params) -> float:
    """dphi_ik (turn-away sign [fix]): an intruder on the left turns i right."""
    return float(-p["g_rep"] * np.sin(psi) * (1.0 + np.cos(psi)) * np.exp(-_sq(d / p["l_rep"])))


def intruder_climb(d: float, dz_ik: float, p: Params) -> float:
    """dvz_ik with dz_ik = z_i - z_k: climbs when above the intruder."""
    return float(p["g_zi"] * np.tanh(dz_ik / p["a_z"]) * np.exp(-_sq(d / p["l_z"])))


# ---------------------------------------------------------------------------------------------
# Section 6: decision, commands, dynamics
# ---------------------------------------------------------------------------------------------


def _clamp(x: float, lo: float, hi: float) -> float:
    return min(max(x, lo), hi)


@dataclass(frozen=True)
class Decision:
    """One agent's decision at one control tick; the first eight fields mirror the engine's."""

    omega: float
    v_cmd: float
    vz_cmd: float
    dphi: float
    dv: float
    dvz: float
    neighbours: list[int]
    influences: list[float]
    # Contributions, kept for tests that check one term inside the full decision.
    dphi_soc: float
    dphi_w: float
    dphi_nav: float
    dphi_int: float
    dv_soc: float
    dvz_soc: float
    dvz_w: float
    dvz_alt: float
    dvz_par: float
    dvz_int: float
    a_w: float


def decide(
    own: ArrayLike, peers: ArrayLike, intruders: ArrayLike, noise: ArrayLike, p: Params
) -> Decision:
    """Decision of one agent (sections 3-6).

    ``own`` = [x, y, z, vx, vy, vz, phi_r]; ``peers`` rows = [id, x, y, z, vx, vy, vz, phi_r];
    ``intruders`` rows = [x, y, z]; ``noise`` = [n_phi, n_v, n_z], already drawn.
    """
    o = np.asarray(own, dtype=np.float64).reshape(7)
    candidates = np.asarray(peers, dtype=np.float64).reshape(-1, 8)
    threats = np.asarray(intruders, dtype=np.float64).reshape(-1, 3)
    n_phi, n_v, n_z = (float(x) for x in np.asarray(noise, dtype=np.float64).reshape(3))

    x, y, z = float(o[0]), float(o[1]), float(o[2])
    phi_i = course(o[3], o[4], o[6])

    terms = [pair_terms(o, peer, p) for peer in candidates]
    ids = [int(round(float(peer[0]))) for peer in candidates]
    chosen = select_neighbours([t.influence for t in terms], ids, p["k"])

    arena = bool(p["arena"])
    a_w = wall_attenuation(x, y, p) if arena else 1.0
    # Summed in the selection order, which does not depend on the candidates' input order.
    dphi_soc = a_w * sum((terms[c].dphi_ali + terms[c].dphi_att for c in chosen), 0.0)
    dv_soc = sum((terms[c].dv for c in chosen), 0.0)
    dvz_soc = sum((terms[c].dvz for c in chosen), 0.0)

    dphi_w = wall_course(x, y, phi_i, p) if arena else 0.0
    dvz_w = floor_ceiling(z, p) if arena else 0.0
    dvz_alt = altitude_hold(z, p)
    dvz_par = vertical_smoothing(o[3:6], p)
    dphi_nav = course_target(phi_i, p)

    dphi_int = 0.0
    dvz_int = 0.0
    for threat in threats:
        # The intruder has no course of its own that matters; only d and psi are used.
        g = relative_geometry(o[0:3], phi_i, threat, phi_i, p["sigma_z"])
        dphi_int += intruder_course(g.d, g.psi, p)
        dvz_int += intruder_climb(g.d, z - float(threat[2]), p)

    dphi = dphi_soc + dphi_w + dphi_nav + dphi_int + n_phi
    dv = dv_soc + n_v
    dvz = dvz_soc + dvz_w + dvz_alt + dvz_par + dvz_int + n_z

    return Decision(
        omega=_clamp(dphi, -p["omega_max"], p["omega_max"]),
        v_cmd=_clamp(p["v0"] + dv, p["v_min"], p["v_max"]),
        vz_cmd=_clamp(dvz, -p["vz_max"], p["vz_max"]),
        dphi=dphi,
        dv=dv,
        dvz=dvz,
        neighbours=[ids[c] for c in chosen],
        influences=[terms[c].influence for c in chosen],
        dphi_soc=dphi_soc,
        dphi_w=dphi_w,
        dphi_nav=dphi_nav,
        dphi_int=dphi_int,
        dv_soc=dv_soc,
        dvz_soc=dvz_soc,
        dvz_w=dvz_w,
        dvz_alt=dvz_alt,
        dvz_par=dvz_par,
        dvz_int=dvz_int,
        a_w=a_w,
    )


def integrate_step(
    u: ArrayLike,
    v: ArrayLike,
    phi_r: float,
    omega: float,
    v_cmd: float,
    vz_cmd: float,
    h: float,
    tau: float,
) -> tuple[FloatArray, FloatArray, float]:
    """One physics substep of tau v' + v = v_cmd, solved exactly (section 6).

    The commanded velocity is held at its mid-step value (phi_r + omega h / 2); the course
    reference itself advances exactly, phi_r' = omega.
    """
    u0 = np.asarray(u, dtype=np.float64)
    v0 = np.asarray(v, dtype=np.float64)
    phi_mid = phi_r + omega * h / 2.0
    target = np.array([v_cmd * math.cos(phi_mid), v_cmd * math.sin(phi_mid), vz_cmd])
    e = float(np.exp(-h / tau))
    u1 = u0 + target * h + (v0 - target) * tau * (1.0 - e)
    v1 = target + (v0 - target) * e
    return u1, v1, wrap(phi_r + omega * h)


class TickResult(NamedTuple):
    pos: FloatArray  # (N, 3) after the tick
    vel: FloatArray  # (N, 3)
    phi_r: FloatArray  # (N,)
    decisions: list[Decision]  # taken from the state before the tick


def control_tick(
    pos: ArrayLike,
    vel: ArrayLike,
    phi_r: ArrayLike,
    p: Params,
    intruders: ArrayLike | None = None,
    noise: ArrayLike | None = None,
    ids: ArrayLike | None = None,
) -> TickResult:
    """One control period for all agents: perfect links (every agent knows every other's
    current state, no latency, no loss, no GPS noise), then round(dt_c / h) physics substeps.

    All decisions are taken from the same pre-tick state (a synchronous update), so the result
    cannot depend on the order in which agents are processed. ``noise`` is (N, 3) of already
    drawn [n_phi, n_v, n_z]; ``ids`` default to 0..N-1.
    """
    u = np.asarray(pos, dtype=np.float64).reshape(-1, 3)
    v = np.asarray(vel, dtype=np.float64).reshape(-1, 3)
    ref = np.asarray(phi_r, dtype=np.float64).reshape(-1)
    n = u.shape[0]
    agent_ids = np.arange(n) if ids is None else np.asarray(ids).reshape(n)
    threats = np.zeros((0, 3)) if intruders is None else np.asarray(intruders, dtype=np.float64)
    draws = np.zeros((n, 3)) if noise is None else np.asarray(noise, dtype=np.float64)

    decisions: list[Decision] = []
    for i in range(n):
        own = np.concatenate([u[i], v[i], [ref[i]]])
        others = [j for j in range(n) if j != i]
        peers = np.column_stack(
            [agent_ids[others].astype(np.float64), u[others], v[others], ref[others]]
        )
        decisions.append(decide(own, peers, threats, draws[i], p))

    n_sub = round(p["dt_c"] / p["h"])
    new_u = u.copy()
    new_v = v.copy()
    new_ref = ref.copy()
    for i, dec in enumerate(decisions):
        ui, vi, ri = u[i], v[i], float(ref[i])
        for _ in range(n_sub):
            ui, vi, ri = integrate_step(
                ui, vi, ri, dec.omega, dec.v_cmd, dec.vz_cmd, p["h"], p["tau"]
            )
        new_u[i], new_v[i], new_ref[i] = ui, vi, ri
    return TickResult(new_u, new_v, new_ref, decisions)


# ---------------------------------------------------------------------------------------------
# Section 7: metrics (eqs. 21-23)
# ---------------------------------------------------------------------------------------------


def polarization(vel: ArrayLike) -> float:
    """P = |sum_i v_i / |v_i|| / N with 3D unit velocities; a motionless agent adds nothing."""
    v = np.asarray(vel, dtype=np.float64).reshape(-1, 3)
    if v.shape[0] == 0:
        return 0.0
    total = np.zeros(3)
    for vi in v:
        norm = math.sqrt(float(vi @ vi))
        if norm > 0.0:
            total += vi / norm
    return math.sqrt(float(total @ total)) / v.shape[0]


def dispersion(pos: ArrayLike) -> float:
    """D = sqrt(mean_i |u_i - u_B|^2) about the barycentre u_B."""
    u = np.asarray(pos, dtype=np.float64).reshape(-1, 3)
    offsets = u - u.mean(axis=0)
    return math.sqrt(float(np.mean(np.sum(offsets * offsets, axis=1))))


def min_distance(pos: ArrayLike) -> float:
    """d_min = min_{i<j} |u_i - u_j|, plain 3D Euclidean (not sigma_z weighted)."""
    u = np.asarray(pos, dtype=np.float64).reshape(-1, 3)
    best = math.inf
    for i in range(u.shape[0]):
        for j in range(i + 1, u.shape[0]):
            diff = u[j] - u[i]
            best = min(best, math.sqrt(float(diff @ diff)))
    return best


def susceptibility(p_series: ArrayLike, n_agents: int) -> float:
    """chi_P = N (<P^2> - <P>^2) over a time series of P (population moments)."""
    series = np.asarray(p_series, dtype=np.float64).reshape(-1)
    return float(n_agents * (np.mean(series * series) - np.mean(series) ** 2))
