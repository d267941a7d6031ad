"""Metrics against closed forms: delayed signals, first-order and second-order responses,
known ripples, kinks at mode switches, converging and growing errors."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from synthetic_run import synthetic_columns

from mmteleop.configtools import from_dict
from mmteleop.errors import ConfigError, InvalidInputError
from mmteleop.experiments.metrics import (
    MetricsConfig,
    compute_metrics,
    lag,
    manipulability_stats,
    overshoot_after_stop,
    ripple_index,
    rmse,
    settling_time,
    stability_verdict,
    switch_jumps,
    time_where,
)

DT = 0.001


def _t(duration: float, dt: float = DT) -> np.ndarray:
    return np.arange(0.0, duration + 0.5 * dt, dt)


def test_lag_of_the_thesis_input_delayed_by_0p7_s():
    cols = synthetic_columns(delay=0.7)
    per_axis, combined = lag(cols["t"], cols["desired_change"], cols["measured_change"])
    assert np.all(np.abs(per_axis - 0.7) <= DT)
    assert abs(combined - 0.7) <= DT


@pytest.mark.parametrize("seed", range(4))
def test_lag_of_seeded_random_signals(seed):
    rng = np.random.default_rng(seed)
    dt = 0.01
    t = _t(30.0, dt)
    # Band-limited noise that starts and ends at zero (a "change" from t0).
    raw = np.convolve(rng.standard_normal(t.size + 400), np.hanning(200), "same")[: t.size]
    d = raw * np.sin(np.pi * t / t[-1]) ** 2
    k = int(rng.integers(10, 300))
    m = np.concatenate([np.zeros(k), d[:-k]])
    per_axis, _ = lag(t, d, m, max_lag=5.0)
    assert abs(per_axis[0] - k * dt) <= dt


def test_lag_of_an_axis_without_desired_motion_is_nan():
    t = _t(5.0)
    d = np.column_stack([np.sin(t), np.zeros_like(t)])
    per_axis, _ = lag(t, d, d)
    assert abs(per_axis[0]) <= DT and math.isnan(per_axis[1])


def test_rmse_of_offset_plus_sine():
    t = _t(10.0)
    c, a = 0.01, 0.02
    d = np.column_stack([np.zeros_like(t)] * 3)
    m = d - (c + a * np.sin(2 * np.pi * t))[:, None]
    np.testing.assert_allclose(rmse(d, m), math.sqrt(c**2 + a**2 / 2), rtol=1e-3)


def test_rmse_skips_rows_without_feedback():
    d = np.ones((4, 3))
    m = np.array([[np.nan] * 3, [1.0] * 3, [0.0] * 3, [1.0] * 3])
    np.testing.assert_allclose(rmse(d, m), math.sqrt(1 / 3))


@pytest.mark.parametrize("tau", [0.3, 0.8])
def test_settling_time_of_a_first_order_step(tau):
    t = _t(18.0)
    t_stop, A = 12.0, 0.2
    e = np.where(t >= t_stop, A * np.exp(-(t - t_stop) / tau), A)
    ts = settling_time(t, e, t_stop, fraction=0.02, abs_tol=0.001)
    assert abs(ts - tau * math.log(50)) < 1e-3


def test_settling_time_is_nan_when_never_inside_the_band():
    t = _t(14.0)
    e = 0.1 * np.sin(2 * np.pi * t)  # crosses zero at the very end
    assert math.isnan(settling_time(t, e, 12.0, 0.02, 0.001, hold=0.5))
    assert math.isnan(settling_time(t, 0.1 * np.cos(2 * np.pi * t), 12.0, 0.02, 0.001))


def test_overshoot_of_an_underdamped_second_order_step():
    zeta, wn, t_stop, target = 0.3, 4.0, 12.0, 0.25
    t = _t(20.0)
    s = np.clip(t - t_stop, 0.0, None)
    wd = wn * math.sqrt(1 - zeta**2)
    step = 1 - np.exp(-zeta * wn * s) * (np.cos(wd * s) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * s))
    m = (target * step)[:, None]
    d = np.where(t >= t_stop, target, 0.0)[:, None]
    os, rel = overshoot_after_stop(t, d, m, t_stop, tol=0.001)
    expected = math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    assert abs(rel[0] - expected) < 1e-3
    assert abs(os[0] - target * expected) < 1e-3 * target


def test_ripple_index_of_a_5_hz_ripple_on_a_slow_force():
    t = _t(18.0)
    amp = np.array([0.05, 0.2, 0.0])
    slow = np.column_stack([np.sin(2 * np.pi * 0.2 * t), 0.5 * np.cos(2 * np.pi * 0.1 * t), t / 18])
    f = slow + np.sin(2 * np.pi * 5.0 * t)[:, None] * amp
    per_axis, combined = ripple_index(t, f, cutoff=2.0)
    np.testing.assert_allclose(per_axis[:2], amp[:2] / math.sqrt(2), rtol=0.01)
    assert per_axis[2] < 1e-3 * 0.05
    assert abs(combined - np.linalg.norm(amp) / math.sqrt(2)) < 0.01 * combined


def test_ripple_index_needs_a_sampling_rate_above_the_cutoff():
    t = _t(100.0, 0.5)
    per_axis, combined = ripple_index(t, np.sin(t)[:, None], cutoff=2.0)
    assert math.isnan(combined) and math.isnan(per_axis[0])


def test_switch_jumps_of_a_kinked_path_and_a_force_step():
    t = _t(4.0)
    tk = 2.0
    v1, v2 = np.array([0.1, 0.0, 0.0]), np.array([0.05, 0.04, -0.02])
    s = (t - tk)[:, None]
    p = np.where(s < 0, s * v1, s * v2)
    f = np.where(t >= tk, 0.3, 0.1)[:, None] * np.array([1.0, 0.0, 0.0])
    base = (t >= tk).astype(float)
    (j,) = switch_jumps(t, base, p, f, window=0.05)
    assert j["to"] == "moving" and abs(j["t"] - tk) < DT
    assert abs(j["velocity_jump"] - np.linalg.norm(v2 - v1)) < 1e-9
    assert abs(j["force_jump"] - 0.2) < 1e-12


def test_switch_jumps_are_zero_for_a_straight_path():
    t = _t(6.0)
    p = np.outer(t, [0.1, -0.2, 0.05])
    base = ((t > 2) & (t < 4)).astype(float)
    jumps = switch_jumps(t, base, p, np.zeros((t.size, 3)), 0.05)
    assert [j["to"] for j in jumps] == ["moving", "fixed"]
    assert all(j["velocity_jump"] < 1e-9 and j["force_jump"] == 0 for j in jumps)


def test_manipulability_time_below_threshold_of_a_triangle():
    t = _t(20.0)
    p = 0.05 - 0.004 * np.minimum(t, 20 - t)  # down to 0.01 at t = 10, back up
    stats = manipulability_stats(t, p, delta_l=0.03, delta_h=0.04)
    # P_a < 0.03 while 0.004 min(t, 20 - t) > 0.02: t in (5, 15).
    assert abs(stats["time_below_delta_l"] - 10.0) < 2 * DT
    assert abs(stats["time_below_delta_h"] - 15.0) < 2 * DT
    assert abs(stats["min"] - 0.01) < 1e-9 and abs(stats["t_min"] - 10.0) < DT


def test_time_where_counts_each_sample_until_the_next():
    t = np.array([0.0, 1.0, 3.0, 4.0])
    assert time_where(t, np.array([False, True, True, False])) == 3.0


# --- stability verdict -----------------------------------------------------------------


def _verdict(e: np.ndarray, t: np.ndarray, **watched):
    d = np.where(t < 12, 0.2 * np.sin(t), 0.0)[:, None] * np.ones(3)
    return stability_verdict(t, e, d, 12.0, MetricsConfig(), watched or None)


def test_exponentially_converging_error_is_stable_converging():
    t = _t(18.0)
    e = (0.05 * np.exp(-np.clip(t - 12, 0, None) / 0.8) * np.cos(3 * t))[:, None] * np.ones(3)
    v = _verdict(e, t)
    assert v.stable is True and v.label == "stable, converging", v.reason
    assert "decays" in v.reason


def test_growing_oscillation_is_unstable_with_the_reason():
    t = _t(22.0)
    e = (0.01 * np.exp(0.3 * np.clip(t - 12, 0, None)) * np.sin(2 * np.pi * 0.4 * t))[:, None] * np.ones(3)
    v = _verdict(e, t)
    assert v.stable is False and v.label == "unstable"
    assert v.reason.startswith("error envelope grows at 0.3")


def test_growth_after_an_early_peak_is_unstable_by_the_slope():
    t = _t(30.0)
    s = np.clip(t - 12, 0, None)
    # A decaying transient, then an oscillation that grows at 0.25 1/s.
    e = 0.1 * np.exp(-s / 0.3) + 0.002 * np.exp(0.25 * s) * np.abs(np.sin(2 * np.pi * 0.5 * t))
    e = np.where(t < 12, 0.1, e)[:, None] * np.ones(3)
    v = _verdict(e, t)
    assert v.stable is False and v.label == "unstable", v.reason


def test_sustained_oscillation_is_an_unstable_limit_cycle_with_its_period():
    # Issue #11: a sustained oscillation after the input stops is unstable (a limit
    # cycle), not "marginal" as this test used to say; the reason names its period.
    t = _t(22.0)
    e = (0.02 * np.sin(2 * np.pi * 0.5 * t))[:, None] * np.ones(3)
    v = _verdict(e, t)
    assert v.stable is False and v.label == "unstable" and v.mode == "limit cycle", v.reason
    assert abs(v.period - 2.0) < 0.01 and "period 2 s" in v.reason


def test_slow_drift_that_does_not_oscillate_is_marginal():
    t = _t(22.0)
    e = (0.01 + 0.004 * np.clip(t - 12, 0, None))[:, None] * np.ones(3)
    v = _verdict(e, t)
    assert v.stable is False and v.label == "marginal" and v.mode == "drift", v.reason


def test_offset_at_rest_is_stable_at_rest():
    t = _t(18.0)
    s = np.clip(t - 12, 0, None)
    e = (0.02 + 0.01 * np.exp(-s / 0.2) * np.cos(5 * s))[:, None] * np.ones(3)
    v = _verdict(e, t)
    assert v.stable is True and v.label in ("stable, at rest", "stable, converging"), v.reason


def test_non_finite_state_is_unstable_and_says_when():
    t = _t(18.0)
    e = np.zeros((t.size, 3))
    q = np.zeros((t.size, 10))
    q[:100] = np.nan  # before the first sample: normal
    q[15000:] = np.inf
    v = _verdict(e, t, q=q)
    assert v.stable is False and v.reason == "q became non-finite at t = 15.000 s"


def test_blow_up_is_unstable():
    t = _t(18.0)
    e = np.where(t > 5, 50.0, 0.0)[:, None] * np.ones(3)
    v = _verdict(e, t)
    assert v.stable is False and "exceeded 10 x the largest desired change" in v.reason


def test_too_short_a_run_is_undetermined():
    t = _t(13.0)
    v = _verdict(np.zeros((t.size, 3)), t)
    assert v.stable is None and v.label == "undetermined"


# --- all together -----------------------------------------------------------------------


def test_compute_metrics_of_the_synthetic_run():
    cols = synthetic_columns(delay=0.7, ripple=0.05, switches=(3.0, 6.0))
    m = compute_metrics(cols, MetricsConfig(delta_l=0.026, delta_h=0.031))
    json.dumps(m)  # JSON-ready
    assert abs(m["lag"]["combined"] - 0.7) <= DT
    assert abs(m["force_ripple"]["x"] - 0.05 / math.sqrt(2)) < 0.01 * 0.05
    assert abs(m["base_moving_time"] - 3.0) < 2 * DT
    assert m["base_switches"]["count"] == 2
    # The 0.7 s late copy of an input that stops at 12 s has reached its target at 12.7 s.
    assert m["stability"]["stable"] is True
    assert abs(m["steady_state_error"]["norm"]) < 1e-12
    assert m["manipulability"]["delta_l"] == 0.026
    # P_a = 0.03 + 0.01 cos(t / 2): below 0.026 while cos < -0.4.
    frac = 1 - math.acos(-0.4) / math.pi
    assert abs(m["manipulability"]["min"] - 0.02) < 1e-6
    assert 0 < m["manipulability"]["time_below_delta_l"] < 18.0 * frac + 1.5


def test_missing_column_is_refused_by_name():
    cols = synthetic_columns(duration=2.0)
    del cols["measured_change"]
    with pytest.raises(InvalidInputError, match="expected a column 'measured_change'"):
        compute_metrics(cols)


def test_bad_time_is_refused():
    with pytest.raises(InvalidInputError, match="argument 't': expected at least 2 finite"):
        settling_time(np.array([0.0, 0.0]), np.zeros(2), 0.0, 0.02, 0.001)


def test_metrics_config_thresholds_out_of_order_are_refused():
    with pytest.raises(ConfigError, match="configuration 'delta_h': must exceed delta_l"):
        from_dict(MetricsConfig, {"delta_l": 0.05, "delta_h": 0.04})


def _delayed_integrator(kT: float, T: float = 1.0, duration: float = 30.0) -> dict:
    """m' = k (d(t) - m(t - T)): after the input stops, x' = -k x(t - T) with x = m."""
    from synthetic_run import thesis_fixed_base_input

    t = _t(duration)
    d = thesis_fixed_base_input(t)
    m = np.zeros_like(d)
    lag_n, k = int(round(T / DT)), kT / T
    for i in range(t.size - 1):
        delayed = m[i - lag_n] if i >= lag_n else 0.0
        m[i + 1] = m[i] + DT * k * (d[i] - delayed)
    return {"t": t, "desired_change": d, "measured_change": m}


@pytest.mark.parametrize("kT", [0.5, 1.3, 1.8, 2.5])
def test_verdict_matches_the_delayed_integrator_bound(kT):
    # docs/thesis.md: x' = -k x(t - T) is stable iff k T < pi / 2.
    verdict = compute_metrics(_delayed_integrator(kT))["stability"]
    assert verdict["stable"] is (kT < math.pi / 2), verdict["reason"]
