"""Gains that follow the measured delay (``master.gain_schedule = "delay"``).

Oracles: the rule's closed form ``min(2, c (pi/2) / (T + T_s))``; the first-order filter's
exponential; (4.13) on the recorded error with the scheduled gain; the live master
(``MasterController.step`` on Python deliveries) against the compiled tick; the
stability verdict and the lag of a run whose delay steps 0 -> 1.5 s -> 0.2 s.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from mmteleop.channel import Delivery, Message
from mmteleop.control import _master_kernel as MK
from mmteleop.control import gain_schedule as GS
from mmteleop.control.master import MasterConfig, MasterController
from mmteleop.control.messages import SlaveFeedback
from mmteleop.devices import DeviceState
from mmteleop.errors import ConfigError
from mmteleop.experiments.cases import case_tables
from mmteleop.experiments.metrics import MetricsConfig, compute_metrics
from mmteleop.runtime.config import run_config_from_dict
from mmteleop.runtime.session import Session

#: The delay-step run of docs/delay.md: the thesis' fast gains (case 1), the delay of the
#: feedback path 0 s, 1.5 s from t = 4 s, 0.2 s from t = 26 s; the input stops at 12 s.
STEP_RUN = ["duration=40", "link.delay_steps=[[4, 1.5], [26, 0.2]]"]


def _schedule(c: float = 0.6, lag: float = 0.5, fall: float = 2.0) -> tuple[np.ndarray, np.ndarray]:
    return GS.schedule_array(True, c, lag, fall), np.zeros(MK.N_P)


def test_the_rule_is_the_closed_form_capped_at_the_fast_gains() -> None:
    for T in (0.0, 0.2, 0.5, 1.0, 1.25, 2.0, 5.0):
        G, P = _schedule()
        GS.schedule_gains(0.0, T, G, P)
        want = min(2.0, 0.6 * (math.pi / 2) / (T + 0.5))
        assert P[MK.P_K3] == pytest.approx(want, rel=1e-12)
        assert P[MK.P_K4] == pytest.approx(1.5 * want, rel=1e-12)  # the thesis' ratio
    # at 1 s the thesis' slow gain 0.5 and a margin to the measured boundary (0.8-1.0)
    assert 0.5 < GS.scheduled_k3(1.0, 0.6, 0.5) < 0.8
    assert GS.scheduled_k3(0.0, 0.6, 0.5) == pytest.approx(1.885, abs=1e-3)


def test_the_filter_rises_fast_and_falls_slowly() -> None:
    G, P = _schedule(fall=2.0)
    GS.schedule_gains(0.0, 0.0, G, P)
    t = np.arange(1, 2001) * 1e-3
    rise = []
    for tk in t:  # a step 0 -> 1.5 s at t = 0
        GS.schedule_gains(tk, 1.5, G, P)
        rise.append(G[GS.G_T])
    np.testing.assert_allclose(rise, 1.5 * (1 - np.exp(-t / GS.RISE)), rtol=1e-9)
    fall = []
    for tk in 2.0 + t:  # then 1.5 -> 0.2 s
        GS.schedule_gains(tk, 0.2, G, P)
        fall.append(G[GS.G_T])
    T2 = rise[-1]
    np.testing.assert_allclose(fall, 0.2 + (T2 - 0.2) * np.exp(-t / 2.0), rtol=1e-9)
    assert P[MK.P_K3] == pytest.approx(GS.scheduled_k3(fall[-1], 0.6, 0.5), rel=1e-12)


def test_off_or_a_bad_reading_leaves_the_gains() -> None:
    G, P = GS.schedule_array(False, 0.6, 0.5, 2.0), np.full(MK.N_P, 7.0)
    GS.schedule_gains(0.0, 1.0, G, P)
    assert np.all(P == 7.0)
    G, P = _schedule()
    P[:] = 7.0
    for bad in (math.inf, math.nan, -0.1):
        GS.schedule_gains(0.0, bad, G, P)
    assert np.all(P == 7.0) and math.isnan(G[GS.G_T])
    assert GS.round_trip(0.3, math.inf) == 0.3 and GS.round_trip(0.3, 0.2) == pytest.approx(0.5)


def test_bad_keys_are_refused_by_name() -> None:
    with pytest.raises(ConfigError, match="master.gain_schedule"):
        run_config_from_dict({}, ["master.gain_schedule=fast"])
    with pytest.raises(ConfigError, match="master.schedule_margin"):
        run_config_from_dict({}, ["master.schedule_margin=0"])
    with pytest.raises(ConfigError, match="link.delay_steps"):
        run_config_from_dict({}, ["link.delay_steps=[[4, 1], [2, 0.5]]"])  # times not increasing
    with pytest.raises(ConfigError, match="link.delay_steps"):
        run_config_from_dict({}, ["link.delay_steps=[[4, -1]]"])


def test_the_loop_commands_4_13_with_the_scheduled_gain() -> None:
    """Every master tick: (4.13) with the k3 the schedule makes of the recorded round trip."""
    cfg = run_config_from_dict(case_tables("case2"), ["plant.kind=kinematic", "duration=8",
                                                      "master.gain_schedule=delay"])  # fmt: skip
    s = Session(cfg)
    d = s.run().arrays()
    G, P = _schedule()
    k3 = np.empty(d["t"].size)
    for i, (t, age) in enumerate(zip(d["t"], d["bwd_age"], strict=True)):
        GS.schedule_gains(t, age, G, P)  # the forward path is ideal: command_age 0
        k3[i] = P[MK.P_K3]
    # the pre-rolled feedback ages to 2 s before the first one of the run arrives at 1 s:
    # the reading follows that ramp RISE behind (a first-order filter's lag on a ramp),
    # then falls back towards 1 s with the slow time constant
    assert k3.min() == pytest.approx(GS.scheduled_k3(2.0 - GS.RISE, 0.6, 0.5), rel=0.01)
    assert k3[-1] == pytest.approx(GS.scheduled_k3(1.0 + 0.9 * np.exp(-7 / 2.0), 0.6, 0.5), rel=0.02)
    on = d["clutch"] == 1.0
    want = -k3[on, None] * d["error"][on]
    np.testing.assert_allclose(d["twist_master"][on, :3], want, rtol=1e-9, atol=1e-15)


def test_the_live_master_schedules_as_the_tick() -> None:
    """``MasterController.step`` (the live master) reads the round trip off its deliveries."""
    m = MasterController(MasterConfig(gain_schedule="delay"))
    G, P = _schedule()
    fb = SlaveFeedback(q=np.zeros(10), T_world_ee=np.eye(4), base_moving=False, manipulability=0.0)
    pen = DeviceState(t=0.0, position=np.zeros(3), rotation=np.eye(3), buttons=1)
    for k, (age_b, age_f) in enumerate([(0.2, 0.0), (0.5, 0.3), (1.5, 0.4), (0.1, 0.1)] * 50):
        t = k * 1e-3
        f = replace(fb, command_age=age_f)
        m.step(t, pen, Delivery(Message(k, t - age_b, f), age_b))
        GS.schedule_gains(t, age_b + age_f, G, P)
        assert m.state.P[MK.P_K3] == P[MK.P_K3] and m.state.P[MK.P_K4] == P[MK.P_K4]


def _step_run(schedule: str) -> tuple[dict[str, object], dict[str, np.ndarray]]:
    cfg = run_config_from_dict(case_tables("case1"), [*STEP_RUN, f"master.gain_schedule={schedule}"])
    d = Session(cfg).run().arrays()
    held = d["t"] < 26.0  # the input stops at 12 s: 14 s of rest under the 1.5 s delay
    return compute_metrics({k: v[held] for k, v in d.items()}, MetricsConfig()), d


def test_a_delay_step_is_stable_with_the_schedule_and_not_without() -> None:
    m_on, d_on = _step_run("delay")
    m_off, _ = _step_run("off")
    assert m_on["stability"]["stable"] is True, m_on["stability"]["reason"]
    assert m_off["stability"]["stable"] is False, m_off["stability"]["reason"]
    # the delay steps show in the recorded ages and the scheduled loop ends at rest
    t, age = d_on["t"], d_on["bwd_age"]
    np.testing.assert_allclose(age[(t > 10) & (t < 26)], 1.5, atol=1e-9)
    np.testing.assert_allclose(age[t > 28], 0.2, atol=1e-9)
    assert np.linalg.norm(d_on["error"][-1]) < 1e-3
    assert m_on["lag"]["combined"] < 2.5  # 1 / k3 at 1.5 s is 1.9 s
