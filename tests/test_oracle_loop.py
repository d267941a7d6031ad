"""Whole-loop oracles judged on the recorded columns of real runs (docs/testing.md).

- Joint limits are the controller's own business: the plant here is the stock kinematic
  plant given a robot description whose arm limits are moved to +-100 rad, so it neither
  clamps nor damps at the real limits; every recorded arm angle must still lie within
  the real limits, on runs that do reach them, whether the plant follows each command at
  once or ramps it in at the real 0.8 rad/s^2, and with every command within its
  acceleration limit.
- Base switching is judged by the literal rule of section 6.3.2 on the recorded P_a:
  a fixed base starts moving exactly when ``P_a < delta_l``, a moving one stops exactly
  when ``P_a > delta_h``, never otherwise; runs that visit the band between the two
  while the base moves show the hysteresis.
- The force (4.17)-(4.18) with the pen still points against the pen-minus-robot error,
  rebuilt from the recorded pen and end-effector poses, not from the master's own terms.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mmteleop.experiments.cases import case_tables
from mmteleop.model import load_robot
from mmteleop.model.robot import default_model_path, model_from_dict
from mmteleop.runtime.config import run_config_from_dict
from mmteleop.runtime.session import Session
from mmteleop.sim import KinematicPlant

ROBOT = load_robot()
LO, HI = ROBOT.arm.position_lower, ROBOT.arm.position_upper
METHODS = ["smooth", "thesis"]


def _unlimited_plant(config) -> KinematicPlant:  # type: ignore[no-untyped-def]
    """The stock kinematic plant with its arm limits at +-100 rad: it cannot keep q."""
    import tomllib

    with default_model_path().open("rb") as f:
        data = tomllib.load(f)
    data["arm"]["position_lower"] = [-100.0] * 7
    data["arm"]["position_upper"] = [100.0] * 7
    return KinematicPlant(config.plant, model_from_dict(data))


def _run(case: str, *overrides: str, unlimited: bool = False):  # type: ignore[no-untyped-def]
    config = run_config_from_dict(case_tables(case), ["plant.kind=kinematic", *overrides])
    plant = _unlimited_plant(config) if unlimited else None
    s = Session(config, plant=plant)
    assert s.compiled_unsupported is None, s.compiled_unsupported
    return s, s.run().arrays()


# Runs that drive the arm into its limits: the 1 s delay overshoot at k1 = 5 (the
# elbow), and the unstable k3 T = 3 limit cycle, also at the campaign's slowest 10 ms
# slave period (where one period covers the most).
LIMIT_RUNS = {
    "delay_overshoot": ("case2",),
    "limit_cycle": ("case2", "master.k3=3.0", "duration=12"),
    "limit_cycle_10ms": ("case2", "master.k3=3.0", "duration=12", "rates.slave_period=0.01"),
}


# The plant follows each command at once (1e-9: rounding), or ramps it in at the arm's
# real 0.8 rad/s^2 (1e-3 rad, the campaign's tolerance): the guard's braking distance
# must hold there too, with the controller's own acceleration limit binding.
PLANT_ACC = {
    "instant": ("plant.arm_acceleration_limited=false", 1e-9),
    "ramped": ("plant.arm_acceleration_limited=true", 1e-3),
}


@pytest.mark.parametrize("plant", list(PLANT_ACC))
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("run", list(LIMIT_RUNS))
def test_the_controller_keeps_the_joint_limits_on_a_plant_that_does_not(
    run: str, method: str, plant: str
) -> None:
    case, *over = LIMIT_RUNS[run]
    acc, tol = PLANT_ACC[plant]
    s, d = _run(case, *over, f"slave.method={method}", acc, unlimited=True)
    qa = d["q"][:, 3:]
    assert np.all(np.isfinite(qa))
    below, above = LO - qa, qa - HI
    worst = float(max(below.max(), above.max()))
    assert worst <= tol, f"{method}: a joint {worst:.3g} rad beyond its limit"
    # the run did reach a limit zone, so the property was exercised
    assert float(np.minimum(HI - qa, qa - LO).min()) < 0.15
    # ... and every commanded u kept the acceleration limits, stops included
    du = np.abs(np.diff(d["u_cmd"], axis=0)) / s.config.rates.slave_period
    assert np.all(du <= s.slave.acceleration_limits * (1 + 1e-9))


def literal_rule_violations(moving: np.ndarray, pa: np.ndarray, twist: np.ndarray, delta_l: float,
                            delta_h: float, anticipates: bool = False) -> list[str]:  # fmt: skip
    """Rows where the recorded base state breaks the literal rule of section 6.3.2.

    The rule is evaluated on every slave period with a command (a nonzero twist); a
    period without one may keep the previous state or apply the rule.

    ``anticipates``: the smooth method applies the rule to a forecast of P_a (where a
    braking arm would leave it, lowered near a joint limit: docs/slave.md), which is
    never above P_a. What P_a alone then still decides: the base is fixed again only
    with P_a above delta_h (the forecast above delta_h needs P_a above it), and it
    never stays fixed under a command with P_a below delta_l. A release may come early
    and the base may stay released above delta_h while the forecast says so.
    """
    bad = []
    prev = False  # a run starts with the base fixed
    for i in range(len(moving)):
        m = bool(moving[i])
        rule = (not pa[i] > delta_h) if prev else bool(pa[i] < delta_l)
        if anticipates and m and not rule:
            rule = m  # released early, or kept released, on the forecast
        commanded = bool(np.any(twist[i] != 0.0))
        if (commanded and m != rule) or (not commanded and m not in (prev, rule)):
            bad.append(f"row {i}: was {prev}, P_a = {pa[i]:.6f}, recorded {m}, rule {rule}")
        prev = m
    return bad


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("case", ["case4", "case5"])
def test_base_switches_exactly_where_the_literal_rule_says(case: str, method: str) -> None:
    s, d = _run(case, f"slave.method={method}")
    c = s.config.slave
    moving = d["base_moving"].astype(bool)
    pa = d["manipulability"]
    assert np.all(np.isfinite(pa))
    early = method == "smooth" and c.release_anticipation > 0
    bad = literal_rule_violations(moving, pa, d["twist_slave"], c.delta_l, c.delta_h, early)
    assert not bad, f"{len(bad)} rows, first: {bad[:3]}"
    # the rule was exercised both ways, and the hysteresis band while moving
    assert np.any(~moving[:-1] & moving[1:]), "the base never started"
    band = moving & (pa >= c.delta_l) & (pa <= c.delta_h)
    assert band.any(), "never in the band between delta_l and delta_h while moving"


def test_literal_rule_oracle_flags_a_rule_without_hysteresis() -> None:
    """The oracle itself: a state that drops out inside the band is caught."""
    pa = np.array([0.5, 0.2, 0.1, 0.25, 0.35])
    tw = np.ones((5, 6))
    ok = np.array([0, 0, 1, 1, 0])  # delta_l = 0.15, delta_h = 0.3
    assert not literal_rule_violations(ok, pa, tw, 0.15, 0.3)
    no_hysteresis = np.array([0, 0, 1, 0, 0])
    assert literal_rule_violations(no_hysteresis, pa, tw, 0.15, 0.3)
    # an anticipating rule may release early, but never drops out in the band nor stays
    # fixed below delta_l
    early = np.array([0, 1, 1, 1, 0])
    assert literal_rule_violations(early, pa, tw, 0.15, 0.3)
    assert not literal_rule_violations(early, pa, tw, 0.15, 0.3, anticipates=True)
    assert literal_rule_violations(no_hysteresis, pa, tw, 0.15, 0.3, anticipates=True)
    assert literal_rule_violations(np.array([0, 0, 0, 1, 0]), pa, tw, 0.15, 0.3, anticipates=True)


def _rot(quat_wxyz: np.ndarray) -> np.ndarray:
    return Rotation.from_quat(np.roll(quat_wxyz, -1, axis=-1)).as_matrix()


@pytest.mark.parametrize("frame", ["ee", "world"])
def test_force_points_against_the_pen_minus_robot_error(frame: str) -> None:
    """With the pen still, F = -Km eps_m: rebuilt from the recorded poses, sign included."""
    s, d = _run("case2", "duration=16", f"master.frame={frame}")
    m = s.config.master
    dt = s.config.rates.log_period
    lag = int(round(s.config.link.channel.delay / dt))  # backward delay, in rows
    t = d["t"]
    i0 = int(np.argmax(d["clutch"] > 0))  # clutch pressed
    # the delivered end-effector pose: the one recorded ``lag`` rows earlier (before the
    # first feedback, the home pose the line was filled with)
    idx = np.maximum(np.arange(len(t)) - lag, 0)
    p_ee, R_ee = d["ee_pos"][idx], _rot(d["ee_quat"][idx])
    p_pen, R_pen = d["pen_pos"], _rot(d["pen_quat"])
    dp_pen = p_pen - p_pen[i0]
    dp_ee = p_ee - p_ee[i0]
    if frame == "ee":  # G = R_pen^T: the robot's change in ee axes, read as pen axes
        robot = np.einsum("nij,nkj,nk->ni", R_pen, R_ee, dp_ee)
    else:  # G = R_we^T A: joystick = A^T world
        A = np.array([[0.0, 0.0, -1.0], [-1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
        robot = dp_ee @ A
    err = dp_pen - robot / m.k1  # pen minus robot, joystick frame [m]
    still = (t > 12.2) & (t < 15.5)  # the scripted input is zero from 12 s on
    F = d["force"][still]
    e = err[still]
    big = np.linalg.norm(e, axis=1) > 1e-4
    assert big.sum() > 500
    unsat = big & (np.linalg.norm(F, axis=1) < m.max_force - 1e-9)
    cos = np.einsum("ij,ij->i", F[big], -e[big]) / (
        np.linalg.norm(F[big], axis=1) * np.linalg.norm(e[big], axis=1)
    )
    assert cos.min() > 0.999, cos.min()
    np.testing.assert_allclose(F[unsat], -m.Km * e[unsat], rtol=1e-3, atol=1e-6)
