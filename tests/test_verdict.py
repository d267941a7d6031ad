"""The stability verdict against runs whose answer is known (docs/metrics.md, "Stability verdict").

Two known-answer sets:

- the closed-form delayed integrator ``x' = -k x(t - T)`` (stable iff k T < pi/2),
  integrated here by fine steps independently of the product's loop and checked against
  its exact method-of-steps series; with and without a velocity saturation (which turns
  the growth of k T > pi/2 into a limit cycle, the case the old verdict called converging);
- full-robot runs either side of the measured boundary, at 0.5, 1 and 2 s delay, fixed
  and moving base, on the kinematic plant, and the 1 s pair on MuJoCo. Runs in the band
  the measurements call ambiguous (docs/metrics.md) are not in the must-classify set.
"""

from __future__ import annotations

import math
import re
import tomllib

import numpy as np
import pytest
from synthetic_run import thesis_fixed_base_input

from mmteleop.errors import ConfigError
from mmteleop.experiments.cases import case_tables
from mmteleop.experiments.metrics import MetricsConfig, compute_metrics, stability_verdict
from mmteleop.experiments.verdict import (
    LoopModel,
    dominant_root,
    linear_prediction,
    loop_from_config,
)
from mmteleop.runtime.config import dump_run_config, run_config_from_dict
from mmteleop.runtime.session import run_session

DT = 0.001
T_STOP = 12.0


# --- the closed-form delayed integrator --------------------------------------------------


def delayed_integrator(
    k: np.ndarray, T: float, duration: float, v_max: float | None = None, dt: float = DT
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """m' = sat(k (d(t) - m(t - T))), by explicit steps of ``dt``, for every k at once.

    The thesis' fixed-base input d(t) stops at 12 s; after it, the error x = d - m obeys
    x' = -sat(k x(t - T)). Returns t (n,), d (n, 3) and e (len(k), n, 3).
    """
    t = np.arange(0.0, duration + 0.5 * dt, dt)
    d = thesis_fixed_base_input(t)
    n_lag = int(round(T / dt))
    kk = np.asarray(k, dtype=float)[:, None]
    m = np.zeros((kk.shape[0], t.size, 3))
    for i in range(t.size - 1):
        delayed = m[:, i - n_lag] if i >= n_lag else 0.0
        v = kk * (d[i] - delayed)
        if v_max is not None:
            v = np.clip(v, -v_max, v_max)
        m[:, i + 1] = m[:, i] + dt * v
    return t, d, d[None] - m


def method_of_steps(k: float, T: float, t: np.ndarray) -> np.ndarray:
    """Exact solution of x' = -k x(t - T) with x = 1 on [-T, 0].

    ``x(t) = sum_{n >= 0, t > (n - 1) T} (-k)^n (t - (n - 1) T)^n / n!``.
    """
    out = np.zeros_like(t)
    for n in range(int(t.max() / T) + 2):
        s = np.clip(t - (n - 1) * T, 0.0, None)
        out += (-k) ** n * s**n / math.factorial(n)
    return out


@pytest.mark.parametrize("kT", [0.7, 1.5, 2.5])
def test_fine_step_integrator_matches_the_method_of_steps(kT):
    T, dt = 1.0, 1e-4
    t = np.arange(0.0, 8.0 + 0.5 * dt, dt)
    n_lag = int(round(T / dt))
    x = np.ones(t.size + n_lag)  # history x = 1 on [-T, 0]
    for i in range(n_lag, x.size - 1):
        x[i + 1] = x[i] - dt * (kT / T) * x[i - n_lag]
    err = np.max(np.abs(x[n_lag:] - method_of_steps(kT / T, T, t)))
    assert err < 5e-3 * max(1.0, float(np.max(np.abs(x))))


STABLE_KT = (0.3, 0.7, 1.0, 1.2)
UNSTABLE_KT = (1.9, 2.2, 2.6, 3.0)


def _tail(T: float) -> float:
    """Rest tail [s]: at least 18 s and 4 periods of the boundary oscillation (4 T)."""
    return max(18.0, 16.0 * T)


@pytest.fixture(scope="module")
def integrator_set():
    """{(T, saturated): (kT values, verdicts)}: 3 delays x 8 gains x 2 = 48 runs."""
    out = {}
    for T in (0.5, 1.0, 2.0):
        kTs = np.array(STABLE_KT + UNSTABLE_KT)
        for v_max in (None, 0.1):
            t, d, e = delayed_integrator(kTs / T, T, T_STOP + _tail(T), v_max)
            verdicts = [stability_verdict(t, e[i], d, T_STOP, MetricsConfig()) for i in range(kTs.size)]
            out[(T, v_max)] = (kTs, verdicts)
    return out


def test_delayed_integrator_set_is_classified_by_k_T_vs_pi_2(integrator_set):
    wrong = []
    for (T, v_max), (kTs, verdicts) in integrator_set.items():
        for kT, v in zip(kTs, verdicts, strict=True):
            if v.stable is not bool(kT < math.pi / 2):
                wrong.append((T, v_max, kT, v.label, v.reason))
    assert sum(len(k) for k, _ in integrator_set.values()) >= 40
    assert not wrong, wrong


def test_saturated_delayed_integrator_is_a_limit_cycle_with_its_period(integrator_set):
    for T in (0.5, 1.0, 2.0):
        kTs, verdicts = integrator_set[(T, 0.1)]
        for kT, v in zip(kTs, verdicts, strict=True):
            if kT > math.pi / 2:
                # bounded by the saturation, so the old rule (1) never fires: the signal
                # itself must say it keeps swinging, and with what period
                assert v.mode in ("limit cycle", "growing"), (T, kT, v.reason)
                assert v.period is not None and re.search(r"period [0-9.]+ s", v.reason), v.reason
                # the period of the delayed loop's oscillation is a few round trips
                assert 2 * T < v.period < 12 * T, (T, kT, v.period)


def test_unsaturated_growth_names_its_growth_rate(integrator_set):
    kTs, verdicts = integrator_set[(1.0, None)]
    for kT, v in zip(kTs, verdicts, strict=True):
        if kT > math.pi / 2:
            assert v.label == "unstable"
            assert "grows at" in v.reason or "exceeded" in v.reason, v.reason


def test_reason_of_a_growing_oscillation_gives_the_rate_of_the_linear_model():
    # Without saturation and short of the blow-up limit, the measured growth rate is the
    # dominant root's real part.
    T, kT = 1.0, 1.7
    t, d, e = delayed_integrator(np.array([kT / T]), T, T_STOP + 18.0)
    v = stability_verdict(t, e[0], d, T_STOP, MetricsConfig(blowup_factor=1e6))
    sigma = dominant_root(kT / T, T).real
    assert v.mode == "growing" and v.rate is not None
    assert abs(v.rate - sigma) < 0.25 * sigma, (v.rate, sigma)
    assert f"grows at {v.rate:.3g} 1/s" in v.reason


# --- the linear prediction ---------------------------------------------------------------


def test_dominant_root_solves_the_characteristic_equation_and_crosses_at_pi_2():
    rng = np.random.default_rng(11)
    for k, T in zip(rng.uniform(0.05, 5.0, 30), rng.uniform(0.05, 3.0, 30), strict=True):
        s = dominant_root(k, T)
        assert abs(s + k * np.exp(-s * T)) < 1e-9 * max(1.0, k)
        assert bool(s.real < 0) is bool(k * T < math.pi / 2)
        # no root to its right: the real part of any root is at most that of W_0's
        for branch in (1, -1, 2):
            from scipy.special import lambertw

            assert (lambertw(-k * T, branch) / T).real <= s.real + 1e-12
    s = dominant_root(math.pi / 2, 1.0)
    assert abs(s.real) < 1e-12 and abs(s.imag - math.pi / 2) < 1e-12  # period 4 T


def test_margins_of_the_delayed_integrator():
    p = linear_prediction(LoopModel(k3=0.5, k4=0.75, round_trip=1.0, round_trip_max=1.0))
    assert p["predicted"] == "stable" and abs(p["margin_pi_2"] - (math.pi / 2 - 0.5)) < 1e-12
    assert abs(p["gain_margin"] - math.pi) < 1e-12  # pi / (2 k T)
    assert abs(p["phase_margin_deg"] - (90 - math.degrees(0.5))) < 1e-9
    assert abs(p["delay_margin"] - (math.pi - 1.0)) < 1e-12
    # the loop with k times the gain margin sits at the boundary
    q = linear_prediction(LoopModel(k3=0.5 * p["gain_margin"], k4=0.75, round_trip=1.0, round_trip_max=1.0))
    assert abs(q["rate"]) < 1e-9 and abs(q["period"] - 4.0) < 1e-9
    # jitter either side of the boundary: borderline
    b = linear_prediction(LoopModel(k3=1.5, k4=1.0, round_trip=1.0, round_trip_max=1.2))
    assert b["predicted"] == "borderline"
    # no delay: no phase crossover, no gain margin
    z = linear_prediction(LoopModel(k3=2.0, k4=3.0, round_trip=0.0, round_trip_max=0.0))
    assert z["gain_margin"] is None and z["predicted"] == "stable" and z["rate"] == -2.0


def test_loop_from_config_sums_the_delayed_directions():
    def tables(mode, delay, jitter):
        return {
            "master": {"k3": 0.5, "k4": 0.75},
            "link": {"mode": mode, "channel": {"delay": delay, "jitter": jitter}},
        }

    fb = loop_from_config(tables("feedback", 0.5, 0.5))
    assert (fb.round_trip, fb.round_trip_max) == (0.75, 1.0)  # mean of U(0.5, 1.0), max
    both = loop_from_config(tables("both", 0.5, 0.5))
    assert (both.round_trip, both.round_trip_max) == (1.5, 2.0)
    assert loop_from_config({}) is None
    with pytest.raises(ConfigError, match="master.k3"):
        loop_from_config({"master": {"k3": "fast"}})


def test_loop_of_a_run_configuration_matches_its_case():
    cfg = run_config_from_dict(case_tables("case3"), [])
    loop = loop_from_config(tomllib.loads(dump_run_config(cfg)))
    assert loop == LoopModel(k3=0.5, k4=0.75, round_trip=0.75, round_trip_max=1.0)


def test_disagreement_is_said_in_the_reason():
    # a saturated limit cycle called stable by a (wrong) loop description: the two disagree
    T = 1.0
    t, d, e = delayed_integrator(np.array([2.5]), T, T_STOP + 18.0, v_max=0.1)
    cols = {"t": t, "desired_change": d, "measured_change": d - e[0]}
    wrong_loop = LoopModel(k3=0.5, k4=0.75, round_trip=1.0, round_trip_max=1.0)
    st = compute_metrics(cols, loop=wrong_loop)["stability"]
    assert st["stable"] is False and st["agrees"] is False
    assert "the signal disagrees" in st["reason"] and "predicted stable" in st["reason"]
    right = compute_metrics(cols, loop=LoopModel(2.5, 3.75, 1.0, 1.0))["stability"]
    assert right["agrees"] is True and right["linear"]["k3T"] == 2.5


# --- full-robot runs either side of the measured boundary --------------------------------

#: (case, delay [s], k3) with k4 = 1.5 k3 (the thesis' ratio). The measured boundary at
#: 1 s is between k3 = 0.8 and 1.0 (docs/metrics.md); k3 T in [0.9, 1.6) is left out.
ROBOT_STABLE = [
    ("case2", 1.0, 0.3),
    ("case2", 1.0, 0.8),
    ("case2", 0.5, 1.0),
    ("case2", 2.0, 0.35),
    ("case5", 1.0, 0.5),
    ("case3", 0.5, 0.8),
]
ROBOT_UNSTABLE = [
    ("case2", 1.0, 2.5),
    ("case2", 1.0, 4.0),
    ("case2", 0.5, 5.0),
    ("case2", 2.0, 1.0),
    ("case5", 1.0, 3.0),
    ("case3", 0.5, 4.0),
]


def robot_run(case: str, delay: float, k3: float, plant: str = "kinematic", k4: float | None = None) -> dict:
    tables = case_tables(case)
    tables["duration"] = T_STOP + _tail(delay)
    k4 = 1.5 * k3 if k4 is None else k4
    over = [f"plant.kind={plant}", f"master.k3={k3}", f"master.k4={k4}", f"link.channel.delay={delay}"]
    cfg = run_config_from_dict(tables, over)
    _, data = run_session(cfg)
    loop = loop_from_config(tomllib.loads(dump_run_config(cfg)))
    return compute_metrics(data, MetricsConfig(), loop)["stability"]


@pytest.mark.parametrize("case,delay,k3", ROBOT_STABLE + ROBOT_UNSTABLE)
def test_robot_runs_either_side_of_the_boundary(case, delay, k3):
    st = robot_run(case, delay, k3)
    want = (case, delay, k3) in ROBOT_STABLE
    assert st["stable"] is want, st["reason"]
    if not want:
        assert re.search(r"period [0-9.]+ s|grows at [0-9.]+ 1/s", st["reason"]), st["reason"]


@pytest.mark.parametrize("plant", ["kinematic", "mujoco"])
def test_issue_example_is_unstable_and_k3_0p5_stable_on_both_plants(plant):
    # k3 T = 3 > pi/2 at 1 s: the end-effector swings ~1 m off the path for the whole run
    bad = robot_run("case2", 1.0, 3.0, plant, k4=4.5)
    assert bad["label"] == "unstable" and bad["agrees"] is True, bad["reason"]
    assert re.search(r"period [0-9.]+ s|grows at [0-9.]+ 1/s", bad["reason"]), bad["reason"]
    good = robot_run("case2", 1.0, 0.5, plant, k4=0.75)
    assert good["stable"] is True and good["label"].startswith("stable"), good["reason"]
    assert good["linear"]["predicted"] == "stable" and good["agrees"] is True


def _crossings_one_by_one(t: np.ndarray, x: np.ndarray) -> list[float]:
    """The mean crossings with hysteresis, sample by sample (the plain reading of the rule)."""
    x = x - np.mean(x)
    h = 0.1 * np.ptp(x) / 2
    if h <= 0:
        return []
    side, out = 0, []
    for i in range(x.size):
        if abs(x[i]) > h:
            s = 1 if x[i] > 0 else -1
            if side and s != side:
                out.append(float(t[i]))
            side = s
    return out


def test_mean_crossings_equal_the_sample_by_sample_rule_on_seeded_signals() -> None:
    from mmteleop.experiments.verdict import _crossings

    rng = np.random.default_rng(3)
    for k in range(200):
        n = int(rng.integers(1, 3000))
        t = np.cumsum(rng.uniform(0.001, 0.01, n))
        x = np.sin(t * rng.uniform(0.5, 20)) + rng.normal(0, rng.uniform(0, 1), n)
        if k % 10 == 0:
            x[:] = 1.0  # no range: no crossing
        assert _crossings(t, x) == _crossings_one_by_one(t, x), k
