"""The finite-size campaign's pieces on data whose answer is known: clusters, the autocorrelation
time, the Binder cumulant, the refined peak, the crossing and the power-law fit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flockz.experiments import finite_size as fs

#: Whole campaigns or fuzzers: out of the quick loop.
pytestmark = pytest.mark.slow


def test_clusters_are_groups_closer_than_the_linking_distance() -> None:
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 4, (6, 3))
    b = a + np.array([30.0, 0, 0])  # 30 m away: a second group
    lone = np.array([[0.0, 60.0, 0.0]])
    labels = fs.clusters(np.vstack([a, b, lone]))
    assert len(set(labels)) == 3
    assert len(set(labels[:6])) == 1 and len(set(labels[6:12])) == 1 and labels[12] not in labels[:12]
    # A chain of agents 9 m apart is one cluster: single linkage.
    chain = np.array([[9.0 * i, 0, 0] for i in range(8)])
    assert len(set(fs.clusters(chain))) == 1
    vel = np.vstack([np.tile([1.0, 0, 0], (6, 1)), np.tile([0, 1.0, 0], (6, 1)), [[-1.0, 0, 0]]])
    n, share, p_big = fs.fragmentation(np.vstack([a, b, lone]), vel)
    assert n == 3 and share == pytest.approx(6 / 13) and p_big == pytest.approx(1.0)


def test_autocorrelation_time_of_an_ar1_series() -> None:
    rng = np.random.default_rng(1)
    phi, n = 0.9, 200_000
    from scipy.signal import lfilter

    x = lfilter([1.0], [1.0, -phi], rng.normal(size=n))  # x[i] = phi x[i-1] + e[i]
    expected = 0.5 * (1 + phi) / (1 - phi)  # integrated time of AR(1), in steps
    assert fs.autocorrelation_time(x, dt=0.5) == pytest.approx(0.5 * expected, rel=0.1)
    assert fs.autocorrelation_time(rng.normal(size=5000), dt=1.0) == pytest.approx(0.5, abs=0.1)
    assert math.isnan(fs.autocorrelation_time(np.ones(100), dt=1.0))


def test_binder_cumulant_limits() -> None:
    # An ordered swarm (P fixed) has U = 2/3; a 2D Gaussian order parameter has U = 1/3.
    p = np.full((1, 50), 0.8)
    assert fs.binder(p ** 2, p ** 4)[0] == pytest.approx(2 / 3)
    rng = np.random.default_rng(2)
    v = rng.normal(size=(400_000, 2))
    mag = np.linalg.norm(v, axis=1)
    m2, m4 = np.array([[np.mean(mag ** 2)]]), np.array([[np.mean(mag ** 4)]])
    assert fs.binder(m2, m4)[0] == pytest.approx(1 / 3, abs=0.01)


def test_refined_peak_and_crossing() -> None:
    g = np.linspace(0, 0.4, 17)
    chi = 2.0 - 100 * (g - 0.113) ** 2
    pos, height = fs.refined_peak(g, chi)
    assert pos == pytest.approx(0.113, abs=1e-9) and height == pytest.approx(2.0)
    assert fs.refined_peak(g, g)[0] == pytest.approx(0.4)  # at the end: the grid value
    assert fs.crossing(g, g, 0.2 + 0 * g) == pytest.approx(0.2)
    assert math.isnan(fs.crossing(g, g, g - 1))


def test_power_law_fit_finds_a_known_exponent_and_rejects_a_flat_line() -> None:
    rng = np.random.default_rng(3)
    ns = [10, 20, 40, 80, 160]
    y = [0.3 * n ** 0.8 for n in ns]
    reps = [v * np.exp(rng.normal(0, 0.05, 500)) for v in y]
    fit = fs.power_law(ns, y, reps, "chi_max")
    assert fit["exponent"] == pytest.approx(0.8, abs=1e-6) and fit["supported"]
    assert fit["exponent_std"] == pytest.approx(0.05 / np.std(np.log(ns)) / math.sqrt(len(ns)), rel=0.3)
    flat = fs.power_law(ns, [0.1] * 5, [0.1 * np.exp(rng.normal(0, 0.05, 500)) for _ in ns], "halfway")
    assert not flat["supported"] and "within two standard errors" in flat["why"]
    assert not fs.power_law(ns, [0.1, -1, 1, 1, 1], reps, "x")["supported"]


def test_the_rule_asks_for_a_longer_run_while_the_halves_drift() -> None:
    g = [0.0, 0.1]
    first = np.array([[0.2] * 8, [0.5] * 8])
    runs = {"first_half_p": first, "second_half_p": first + np.array([[0.0], [0.1]]),
            "tau_p": np.full((2, 8), 1.0)}
    size = fs.Size(n=10, duration=300.0, seeds=list(range(8)), g=g, runs=runs)
    v = fs.equilibration(size)
    assert not v["drift_ok"] and v["tau_ok"] and v["worst_g_ali"] == 0.1 and not v["equilibrated"]
    runs["second_half_p"] = first.copy()
    runs["tau_p"] = np.full((2, 8), 20.0)  # window 240 s = 12 tau < 20 tau
    v = fs.equilibration(size)
    assert v["drift_ok"] and not v["tau_ok"]
