"""flockz.model.analysis on synthetic signals with known answers (docs/model.md section 7, paper Methods)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flockz.model import analysis, table


def test_moving_average_is_centred_and_flat_on_constants() -> None:
    x = np.full(50, 3.0)
    assert np.allclose(analysis.moving_average(x, 1.0, 0.5), 3.0)
    ramp = np.arange(20.0)
    # A centred window leaves a linear ramp unchanged away from the edges: no lag.
    assert np.allclose(analysis.moving_average(ramp, 1.5, 0.5)[2:-2], ramp[2:-2])


def test_rolling_susceptibility_of_a_constant_is_zero_and_of_alternation_known() -> None:
    assert np.allclose(analysis.rolling_susceptibility(np.full(30, 0.7), 10, 5.0, 0.5), 0)
    alt = np.tile([0.0, 1.0], 50)
    chi = analysis.rolling_susceptibility(alt, 10, 5.0, 0.5)  # 10 samples: var = 0.25
    assert chi[20:-20] == pytest.approx(np.full(60, 2.5))


def exponential_switch(tau_up: float, tau_down: float, dt: float = 0.05):
    """P steps between 0.3 and 0.9 every 60 s with exponential relaxation."""
    t = np.arange(0, 300, dt)
    switches = [60.0, 120.0, 180.0, 240.0]
    p = np.full_like(t, 0.3)
    lo, hi = 0.3, 0.9
    for k, ts in enumerate(switches):
        seg = t >= ts
        up = k % 2 == 0
        start, target, tau = (lo, hi, tau_up) if up else (hi, lo, tau_down)
        p[seg] = target + (start - target) * np.exp(-(t[seg] - ts) / tau)
    return t, p, switches


def test_switching_times_of_exponential_relaxations() -> None:
    t, p, switches = exponential_switch(2.0, 6.0)
    res = analysis.switching_times(t, p, switches, smooth=0.0)
    assert [r.direction for r in res] == ["up", "down", "up", "down"]
    for r in res:
        tau = 2.0 if r.direction == "up" else 6.0
        # Levels are reached to within exp(-60/tau) ~ 1e-4 of the step.
        assert r.t50 == pytest.approx(tau * math.log(2), abs=0.06)
        assert r.t90 == pytest.approx(tau * math.log(10), abs=0.06)
        assert abs(r.level_before - (0.3 if r.direction == "up" else 0.9)) < 0.01


def test_switching_times_with_one_second_smoothing_stay_close() -> None:
    t, p, switches = exponential_switch(3.0, 9.0, dt=0.5)
    res = analysis.switching_times(t, p, switches)
    ups = [r.t50 for r in res if r.direction == "up"]
    downs = [r.t50 for r in res if r.direction == "down"]
    assert np.mean(downs) / np.mean(ups) == pytest.approx(3.0, rel=0.2)


def test_switch_without_a_full_level_window_is_skipped() -> None:
    t, p, _ = exponential_switch(2.0, 6.0)
    assert analysis.switching_times(t, p, [10.0]) == []


def test_resample_log_recovers_the_speed_on_a_circle() -> None:
    # Two drones on a circle of radius 10 m at 1 m/s, logged at 1 Hz with 2 cm of noise.
    rng = np.random.default_rng(1)
    t = np.arange(0, 120.0, 1.0)
    omega = 0.1
    pos = np.zeros((t.size, 2, 3))
    for i in range(2):
        pos[:, i, 0] = 10 * np.cos(omega * t + i)
        pos[:, i, 1] = 10 * np.sin(omega * t + i)
        pos[:, i, 2] = 10.0
    noisy = pos + rng.normal(0, 0.02, pos.shape)
    res = analysis.resample_log(t, noisy, rate=10.0)
    assert res.t[0] == 0 and res.t[-1] == pytest.approx(119.0)
    assert np.diff(res.t) == pytest.approx(np.full(res.t.size - 1, 0.1))
    speed = np.linalg.norm(res.vel[20:-20, :, :2], axis=-1)
    assert np.median(speed) == pytest.approx(1.0, abs=0.01)
    assert np.abs(speed - 1.0).max() < 0.1
    # The Savitzky-Golay smoothing lowers the velocity noise.
    raw = analysis.resample_log(t, noisy, rate=10.0, sg_window=0)
    raw_speed = np.linalg.norm(raw.vel[20:-20, :, :2], axis=-1)
    assert np.std(speed - 1.0) < np.std(raw_speed - 1.0)
    # Positions pass through the samples.
    assert res.pos[::10][:-1] == pytest.approx(noisy[:-1], abs=1e-9)


def test_resample_log_with_per_agent_times_uses_the_common_span() -> None:
    t_a = np.arange(0, 50, 1.0)
    t_b = np.arange(0.4, 60, 1.0)
    tracks = [np.column_stack([tt, 0 * tt, 0 * tt + 10]) for tt in (t_a, t_b)]
    res = analysis.resample_log([t_a, t_b], tracks, rate=5.0)
    assert res.t[0] == pytest.approx(0.4) and res.t[-1] <= 49.0 + 1e-9
    assert np.allclose(res.vel[5:-5, :, 0], 1.0, atol=1e-6)  # x = t: unit speed


def synthetic_pass(dt: float = 0.5):
    """A swarm of 4 moving at 1 m/s along x; an intruder crosses B along y at 2 m/s, reaching it at
    t = 100 s; the swarm opens from D = 2 to D = 4 around the pass and closes again."""
    t = np.arange(0, 200, dt)
    n = 4
    base = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0]], float) * 2
    b = np.column_stack([t, 0 * t, 10 + 0 * t])
    scale = 1 + np.exp(-((t - 105) / 5) ** 2)  # D = 2 * scale, peak 4 at t = 105
    pos = b[:, None, :] + base[None] * scale[:, None, None]
    vel = np.gradient(pos, dt, axis=0)
    ip = np.full((t.size, 3), np.nan)
    ap = np.full(t.size, -1)
    fly = (t >= 70) & (t <= 130)
    ip[fly] = np.column_stack([t[fly], 2 * (t[fly] - 100), 10 + 0 * t[fly]])
    ap[fly] = 0
    return t, pos, vel, ip, ap, n


def test_intruder_window_is_where_the_intruder_is_within_25_m() -> None:
    t, pos, vel, ip, ap, _ = synthetic_pass()
    wins = analysis.intruder_windows(t, pos, ip, ap)
    assert len(wins) == 1
    k, i_in, i_out = wins[0]
    assert k == 0
    assert t[i_in] == pytest.approx(87.5)  # |2 (t - 100)| <= 25
    assert t[i_out] == pytest.approx(112.5)


def test_intruder_responses_on_a_synthetic_pass() -> None:
    t, pos, vel, ip, ap, n = synthetic_pass()
    (r,) = analysis.intruder_responses(t, pos, vel, ip, ap)
    assert r.t_in == pytest.approx(87.5) and r.t_out == pytest.approx(112.5)
    assert r.closest == pytest.approx(0.0, abs=1e-9)
    d_base = 2 * (1 + np.exp(-((np.arange(77.5, 87.5, 0.5) - 105) / 5) ** 2)).mean()
    assert r.d_base == pytest.approx(d_base, rel=1e-6)
    assert r.opening == pytest.approx(4.0 - d_base, abs=1e-3)
    assert r.t_peak == pytest.approx(105.0)
    # D - D_base halves when exp(-((t-105)/5)^2) = (peak excess / 2 + D_base - 2) / 2.
    target = (0.5 * (4.0 - d_base) + d_base - 2.0) / 2.0
    expected_half = 5 * math.sqrt(-math.log(target))
    assert r.half_recovery == pytest.approx(expected_half, abs=0.6)  # 0.5-s grid + smoothing
    assert r.velocity_change == pytest.approx(0.0, abs=1e-9)  # a symmetric opening: B goes on
    assert r.fluct_amp >= 0


def test_intruder_velocity_change_of_a_swerving_swarm() -> None:
    t, pos, vel, ip, ap, _ = synthetic_pass()
    swerve = 0.5 * np.clip(t - 100, 0, None)  # from t = 100 s, B also moves at 0.5 m/s along y
    pos = pos.copy()
    pos[:, :, 1] += swerve[:, None]
    vel = np.gradient(pos, 0.5, axis=0)
    (r,) = analysis.intruder_responses(t, pos, vel, ip, ap)
    assert r.velocity_change == pytest.approx(0.5, abs=1e-9)


def test_intruder_response_needs_a_baseline_and_an_exit() -> None:
    t, pos, vel, ip, ap, _ = synthetic_pass()
    cut = t <= 100  # the record ends with the intruder inside 25 m
    assert analysis.intruder_responses(t[cut], pos[cut], vel[cut], ip[cut], ap[cut]) == []


def test_transition_locators() -> None:
    g = np.linspace(0, 0.4, 17)
    p = 0.28 + 0.7 / (1 + np.exp(-(g - 0.1) / 0.01))
    chi = np.exp(-((g - 0.075) / 0.02) ** 2)
    assert analysis.transition_by_halfway(g, p, 0.28) == pytest.approx(0.1, abs=0.003)
    assert analysis.transition_by_peak(g, chi) == pytest.approx(0.075)
    assert analysis.saturation_point(g, p) == pytest.approx(0.15)


def test_bootstrap_transition_spread_shrinks_with_agreeing_seeds() -> None:
    g = np.linspace(0, 0.4, 17)
    rng = np.random.default_rng(0)
    clean = 0.28 + 0.7 / (1 + np.exp(-(g - 0.1) / 0.02))
    per_seed = clean[:, None] + rng.normal(0, 0.05, (17, 40))
    est = analysis.bootstrap_transition(g, per_seed, lambda x, y: analysis.transition_by_halfway(
        x, y, 0.28), n_boot=200)
    assert est.value == pytest.approx(0.1, abs=0.01)
    assert 0 < est.boot_std < 0.01
    assert est.lo <= est.value <= est.hi
    assert est.n_seeds == 40


def test_critical_line_slope() -> None:
    g_ali = np.linspace(0, 0.4, 17)
    g_att = np.linspace(0.2, 0.8, 13)
    centre = 0.05 + 0.25 * (g_att - 0.2)  # slope 0.25
    chi = np.exp(-((g_ali[None, :] - centre[:, None]) / 0.03) ** 2)
    _, peaks, slope, _ = analysis.critical_line(g_ali, g_att, chi)
    assert slope == pytest.approx(0.25, abs=0.03)
    assert np.abs(peaks - centre).max() <= 0.0125 + 1e-12


def test_pooled_std_matches_direct_pooling() -> None:
    rng = np.random.default_rng(3)
    runs = [rng.normal(m, s, 1000) for m, s in ((0.2, 0.1), (0.5, 0.05), (0.9, 0.02))]
    direct = np.concatenate(runs).std()
    assert analysis.pooled_std([r.mean() for r in runs], [r.std() for r in runs]) == \
        pytest.approx(direct, rel=1e-9)


def test_window_metrics_and_summaries() -> None:
    m = analysis.window_metrics([0.5, 0.7], [2.0, 4.0], [1.0, 1.0], 10)
    assert m["mean_p"] == pytest.approx(0.6) and m["chi_p"] == pytest.approx(0.1)
    s = table.summarize_records([{"x": 1.0}, {"x": 3.0}, {"x": math.nan}], ["x"])
    assert s["x_mean"] == 2.0 and s["x_n"] == 2
