"""The default slave method keeps the arm manipulable on the movable-base cases (#11).

Whole runs on the MuJoCo plant (the default), judged on the logged arm manipulability
P_a (4.8) against the run's own delta_l: P_a never below delta_l / 2 and at most 3 s
below delta_l in total, on cases 4-7 and on case 7 with the cylinder moved to places the
defaults were not tuned on (sideways, behind, diagonal; 1.5-2.8 m from the base).
Keeping P_a is what base motion is for (thesis 6.3.2, 7.3.2); docs/slave.md, section
``method="smooth"``, has the design and the measured figures.
"""

from __future__ import annotations

import numpy as np
import pytest

from mmteleop.configtools import from_dict
from mmteleop.control.slave import SlaveConfig, SlaveController
from mmteleop.control.slave.limits import acceleration_step
from mmteleop.control.slave.smooth import braking_forecast
from mmteleop.errors import ConfigError
from mmteleop.experiments.cases import case_tables
from mmteleop.kinematics import MobileManipulator
from mmteleop.runtime.config import run_config_from_dict
from mmteleop.runtime.session import Session

MM = MobileManipulator.default()


def _stretching(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A pose near home and arm rates that lower P_a (the stretch before a release)."""
    while True:
        q = MM.q_home.copy()
        q[3:] += rng.uniform(-0.3, 0.3, size=7)
        qa_dot = rng.uniform(-0.6, 0.6, size=7)
        if MM.manipulability_gradient(q, "P_a")[3:] @ qa_dot < -2e-3:
            return q, qa_dot


def test_braking_forecast_is_where_the_acceleration_step_stops_the_arm() -> None:
    """Independent route: brake with the controller's own acceleration step towards u = 0
    and integrate; P_a at standstill against the forecast (factor 1). The forecast is
    first order, so it is held to 5 % at small rates (up to 0.06 rad/s); at 0.6 rad/s the
    true drop was 1.03-2.2 times the forecast on these samples (docs/slave.md)."""
    rng = np.random.default_rng(3)
    amax = SlaveController(SlaveConfig()).acceleration_limits
    dt = 1e-3
    for _ in range(20):
        q, qa_dot = _stretching(rng)
        qa_dot = 0.1 * qa_dot
        u = np.r_[0.0, 0.0, qa_dot]
        pa0 = MM.manipulability(q, "P_a")
        grad = MM.manipulability_gradient(q, "P_a")[3:]
        forecast = braking_forecast(pa0, grad, u, amax, 1.0)
        qb = q.copy()
        while np.any(u != 0.0):
            target = np.zeros(9)
            acceleration_step(target, u, amax, dt)
            u = target
            qb[3:] += u[2:] * dt
        drop_true = MM.manipulability(qb, "P_a") - pa0
        drop_fc = forecast - pa0
        assert drop_fc < 0.0
        assert drop_fc == pytest.approx(drop_true, rel=0.05)
        assert braking_forecast(pa0, grad, -np.r_[0.0, 0.0, qa_dot], amax, 1.0) == pa0  # regaining


def test_pa_task_sets_the_rate_of_p_a_and_leaves_the_twist_alone() -> None:
    """Base moving, P_a below the target: the command's dP_a/dt (finite difference of
    the kinematics along u) is at least pa_gain (target - P_a), and Jbar u is the twist."""
    rng = np.random.default_rng(4)
    common = dict(ee_frame="flange", limit_acceleration=False, pa_speed=2.0)
    checked = 0
    for _ in range(60):
        q, _ = _stretching(rng)
        q[6] = rng.uniform(-1.1, -0.8)  # stretched: P_a below the target
        tw = rng.normal(size=6) * 0.03
        on = SlaveController(SlaveConfig(**common))
        off = SlaveController(SlaveConfig(pa_gain=0.0, **common))
        on.reset(base_moving=True)
        off.reset(base_moving=True)
        a, b = off.step(q, tw, 0.001), on.step(q, tw, 0.001)
        if a.active_limits or b.active_limits or b.diagnostics["velocity_scale"] < 1:
            continue
        if b.diagnostics["damping"] > 0 or not b.base_moving:
            continue
        cfg = on.config
        want = cfg.pa_gain * (cfg.pa_target_ratio * cfg.delta_h - b.manipulability)
        h = 1e-6
        qdot = MM.M(q) @ b.u
        rate = (MM.manipulability(q + h * qdot, "P_a") - MM.manipulability(q - h * qdot, "P_a")) / (2 * h)
        assert rate >= want * (1 - 1e-4)
        assert b.diagnostics["pa_task"] > 0.0
        jb = MM.jbar(q, True, "flange")
        R = MM.fk(q, "flange")[:3, :3]
        xi = np.r_[R @ tw[:3], R @ tw[3:]]
        assert np.max(np.abs(jb @ b.u - xi)) < 1e-9
        assert np.max(np.abs(jb @ (b.u - a.u))) < 1e-9
        checked += 1
    assert checked > 20


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"pa_gain": -1.0}, "configuration 'pa_gain': must be >= 0, got -1.0"),
        (
            {"pa_target_ratio": 0.0},
            "configuration 'pa_target_ratio': must be > 0 (a multiple of delta_h), got 0.0",
        ),
        ({"release_anticipation": -0.5}, "configuration 'release_anticipation': must be >= 0, got -0.5"),
    ],
)
def test_new_options_reject_bad_values_naming_the_key(data: dict, message: str) -> None:
    with pytest.raises(ConfigError) as e:
        from_dict(SlaveConfig, data)
    assert str(e.value) == message


#: (label, case, overrides). Placements are [x, y, r] of the cylinder in the world frame
#: (base at the origin, facing +x): 1.6, 2.0, 1.7 and 2.8 m away at 90, -81, -135 and
#: -33 degrees, none of them used to choose the defaults' numbers. (Straight behind the
#: base, e.g. [-1.8, 1.7] or [-2.0, -0.2], the present simulated operator does not start
#: to move, so such a run would not test anything.)
RUNS = [
    ("case4", "case4", ()),
    ("case5", "case5", ()),
    ("case6", "case6", ()),
    ("case7_op1", "case7_op1", ()),
    ("case7_op2", "case7_op2", ()),
    ("case7_op3", "case7_op3", ()),
    ("left_1.6m_op1", "case7_op1", ("scene.cylinder=[0.0,1.6,0.1]",)),
    ("right_2.0m_op2", "case7_op2", ("scene.cylinder=[0.3,-2.0,0.1]",)),
    ("behind_right_1.7m_op2", "case7_op2", ("scene.cylinder=[-1.2,-1.2,0.1]",)),
    ("ahead_right_2.8m_op3", "case7_op3", ("scene.cylinder=[2.35,-1.5,0.1]",)),
]


def _run(case: str, overrides: tuple[str, ...]) -> tuple[dict[str, np.ndarray], float]:
    config = run_config_from_dict(case_tables(case), list(overrides))
    assert config.plant.kind == "mujoco"
    assert config.slave.method == "smooth" and config.slave.allow_base_motion
    data = Session(config).run().arrays()
    return data, float(config.slave.delta_l)


@pytest.mark.parametrize(("label", "case", "overrides"), RUNS, ids=[r[0] for r in RUNS])
def test_manipulability_kept_with_the_default_method(
    label: str, case: str, overrides: tuple[str, ...]
) -> None:
    data, delta_l = _run(case, overrides)
    t, pa, moving = data["t"], data["manipulability"], data["base_moving"]
    dt = float(np.median(np.diff(t)))
    ok = np.isfinite(pa)
    assert ok.mean() > 0.99
    assert np.nanmax(moving) == 1.0, "the base never moved: the run does not test the rule"
    assert np.nanmin(pa) >= 0.5 * delta_l, f"{label}: min P_a = {np.nanmin(pa) / delta_l:.3f} delta_l"
    below = float(np.sum(pa[ok] < delta_l) * dt)
    assert below <= 3.0, f"{label}: {below:.2f} s below delta_l"
