"""Behaviour of the plants (mmteleop.sim): PI drives, unicycle base, limits, bad input."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mmteleop.configtools import from_dict, to_dict
from mmteleop.errors import ConfigError, InvalidInputError
from mmteleop.kinematics import MobileManipulator, nonholonomic_M
from mmteleop.model import load_robot
from mmteleop.sim import (
    KinematicPlant,
    MujocoPlant,
    Plant,
    PlantConfig,
    PlantDivergedError,
    PlantState,
    build_mj_model,
    make_plant,
)
from mmteleop.sim.config import DEFAULT_BANDWIDTH, HOME_INERTIA

ROBOT = load_robot()
MM = MobileManipulator(ROBOT)
DT = 0.001
NO_ARM_ACC = PlantConfig(arm_acceleration_limited=False)


@pytest.fixture(scope="module")
def mj() -> MujocoPlant:
    return MujocoPlant()


@pytest.fixture(scope="module")
def mj_step() -> MujocoPlant:
    return MujocoPlant(NO_ARM_ACC)


def fresh(p: Plant) -> Plant:
    p.reset(ROBOT.q_home)
    return p


# ---------------------------------------------------------------- interface


def test_both_plants_implement_the_protocol() -> None:
    for kind in ("mujoco", "kinematic"):
        p = make_plant(PlantConfig(kind=kind))
        assert isinstance(p, Plant)
        assert p.dt == DT and p.time == 0.0
        s = p.state()
        assert isinstance(s, PlantState)
        assert s.q.shape == (10,) and s.u.shape == (9,) and s.q_dot.shape == (10,)
        assert s.tau.shape == (7,)
        np.testing.assert_array_equal(s.q, ROBOT.q_home)
    assert isinstance(make_plant(PlantConfig(kind="mujoco")), MujocoPlant)
    assert isinstance(make_plant(PlantConfig(kind="kinematic")), KinematicPlant)


def test_state_arrays_are_copies(mj: MujocoPlant) -> None:
    fresh(mj)
    s = mj.state()
    s.q[:] = 99.0
    assert mj.state().q[0] == ROBOT.q_home[0]


def test_mujoco_model_matches_the_dh_kinematics(mj: MujocoPlant) -> None:
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = MM.q_home + rng.uniform(-0.5, 0.5, 10)
        mj.reset(q)
        np.testing.assert_allclose(mj.site_pose("flange"), MM.fk(q), atol=1e-12)
    # The base actuators are velocity servos now, unclamped (see mujoco_plant doc).
    m = build_mj_model(PlantConfig())
    for i in range(3):
        assert m.actuator_gainprm[i, 0] == -m.actuator_biasprm[i, 2] > 0
        assert m.actuator_forcelimited[i] == 0 and m.actuator_ctrllimited[i] == 0


# ---------------------------------------------------------------- arm PI (4.19)


def test_home_pose_held_still_by_gravity_compensation_and_pi(mj: MujocoPlant) -> None:
    fresh(mj)
    mj.step(np.zeros(9), 2000)
    s = mj.state()
    assert s.t == pytest.approx(2.0)
    assert np.abs(s.q - ROBOT.q_home).max() < 1e-4
    # The held torque is the gravity load: joint 2 (shoulder pitch) carries ~41 N m.
    assert 30.0 < abs(s.tau[1]) < 60.0


def test_without_gravity_compensation_the_pi_alone_sags() -> None:
    p = MujocoPlant(PlantConfig(gravity_compensation=False))
    p.step(np.zeros(9), 2000)
    # The integral has to build the 41 N m first: the shoulder sags by ~g / Ki [rad].
    sag = np.abs(p.state().q - ROBOT.q_home).max()
    assert sag > 1e-3


@pytest.mark.parametrize("joint", [0, 1, 3, 6])
def test_velocity_step_is_tracked(mj_step: MujocoPlant, joint: int) -> None:
    p = fresh(mj_step)
    u = np.zeros(9)
    u[2 + joint] = 0.3
    y = []
    for _ in range(1000):
        p.step(u)
        y.append(p.state().u[2 + joint] / 0.3)
    y = np.array(y)
    rise = (np.argmax(y >= 0.9) + 1) * DT
    # Sized for 25 Hz: first-order rise to 90 % would be 2.3 / omega_c = 15 ms.
    assert rise < 0.02
    assert y.max() - 1.0 < 0.12  # measured ~7 %
    assert abs(y[299] - 1.0) < 1e-3  # 0.3 s
    assert abs(y[-1] - 1.0) < 1e-6  # 1 s: the integral removes the error
    others = np.delete(p.state().u[2:], joint)
    assert np.abs(others).max() < 1e-3


def test_arm_reference_is_rate_limited_by_default(mj: MujocoPlant) -> None:
    p = fresh(mj)
    u = np.zeros(9)
    u[5] = 0.4  # elbow
    p.step(u, 250)
    # 0.8 rad/s^2 * 0.25 s = 0.2 rad/s, lagging the ramp by ~1/omega_c.
    assert p.state().u[5] == pytest.approx(0.2, abs=0.8 / DEFAULT_BANDWIDTH * 1.5)
    p.step(u, 750)
    assert p.state().u[5] == pytest.approx(0.4, abs=1e-4)


def test_anti_windup_limits_overshoot_after_saturation() -> None:
    # A weak drive on joint 1 (20 N m against 2.2 kg m^2): a 2 rad/s step saturates
    # the torque for ~0.2 s; without anti-windup the integral would store ~0.2 rad of
    # error and overshoot by far more than 100 %.
    arm = dataclasses.replace(ROBOT.arm, effort_limit=np.array([20.0, 370, 176, 176, 41.6, 20.1, 9.6]))
    robot = dataclasses.replace(ROBOT, arm=arm)
    p = MujocoPlant(NO_ARM_ACC, robot)
    u = np.zeros(9)
    u[2] = 2.0
    y, sat = [], 0
    for _ in range(800):
        p.step(u)
        s = p.state()
        y.append(s.u[2])
        sat += abs(s.tau[0]) >= 20.0 - 1e-9
    assert sat * DT > 0.1
    assert max(y) < 2.0 * 1.1
    assert y[-1] == pytest.approx(2.0, abs=1e-3)


def test_joint_limits_are_respected() -> None:
    for p in (MujocoPlant(), KinematicPlant(), MujocoPlant(NO_ARM_ACC)):
        u = np.zeros(9)
        u[3] = 2.0  # shoulder pitch up towards +1.97 rad
        u[4] = -2.0  # upper-arm roll down towards -3.1415 rad
        peak = np.full(7, -np.inf)
        trough = np.full(7, np.inf)
        for _ in range(400):
            p.step(u, 10)
            qa = p.state().q[3:]
            peak, trough = np.maximum(peak, qa), np.minimum(trough, qa)
        assert np.all(peak <= ROBOT.arm.position_upper + 1e-9)
        assert np.all(trough >= ROBOT.arm.position_lower - 1e-9)
        # ... and they got there (within 1 mrad).
        assert peak[1] > ROBOT.arm.position_upper[1] - 1e-3
        assert trough[2] < ROBOT.arm.position_lower[2] + 1e-3


def test_default_gains_give_the_stated_bandwidth() -> None:
    m = build_mj_model(PlantConfig())
    d = mujoco.MjData(m)
    d.qpos[:] = ROBOT.q_home
    mujoco.mj_forward(m, d)
    M = np.zeros((10, 10))
    mujoco.mj_fullM(m, d, M)
    inertia = np.diag(M)[3:]
    np.testing.assert_allclose(inertia, HOME_INERTIA, rtol=0.01)
    c = PlantConfig()
    np.testing.assert_allclose(np.array(c.kp) / inertia, DEFAULT_BANDWIDTH, rtol=0.02)
    np.testing.assert_allclose(np.array(c.ki) / np.array(c.kp), DEFAULT_BANDWIDTH / 8, rtol=0.01)


# ---------------------------------------------------------------- base (unicycle)


def ramp(t: np.ndarray, target: float, a: float) -> np.ndarray:
    """Closed form of a rate-limited step from rest: ``min(a t, target)``."""
    return np.sign(target) * np.minimum(a * t, abs(target))


@pytest.mark.parametrize("kind", ["mujoco", "kinematic"])
def test_base_follows_rate_limited_v_omega_and_keeps_the_constraint(kind: str) -> None:
    p = make_plant(PlantConfig(kind=kind))
    u = np.zeros(9)
    u[0], u[1] = 5.0, -0.9  # v beyond its 1.2 m/s limit: saturated
    u[2], u[3] = 0.5, 0.4  # arm moving too: its reaction must not make the base slip
    t, v, w, lat, lat_state = [], [], [], [], []
    q_prev = p.state().q
    for _ in range(3000):
        p.step(u)
        s = p.state()
        phi_m = 0.5 * (q_prev[2] + s.q[2])
        dx = s.q[:2] - q_prev[:2]
        lat.append((dx[0] * np.sin(phi_m) - dx[1] * np.cos(phi_m)) / DT)  # (3.47)
        lat_state.append(s.q_dot[0] * np.sin(s.q[2]) - s.q_dot[1] * np.cos(s.q[2]))
        t.append(s.t)
        v.append(s.u[0])
        w.append(s.u[1])
        q_prev = s.q
    t = np.array(t)
    np.testing.assert_allclose(
        v, ramp(t, ROBOT.base.velocity_limit, ROBOT.base.acceleration_limit), atol=1e-5
    )
    np.testing.assert_allclose(w, ramp(t, -0.9, ROBOT.base.angular_acceleration_limit), atol=1e-5)
    assert np.abs(lat).max() < 1e-5  # m/s, against v = 1.2 m/s
    # At the end-of-step heading the velocity is off by v omega dt / 2 (base.py doc).
    assert np.abs(lat_state).max() < 1.2 * 0.9 * DT / 2 + 1e-5


def test_base_acceleration_limit_when_braking(mj: MujocoPlant) -> None:
    p = fresh(mj)
    u = np.zeros(9)
    u[0] = 1.0
    p.step(u, 1500)
    p.step(np.zeros(9), 500)
    assert p.state().u[0] == pytest.approx(0.5, abs=1e-4)
    p.step(np.zeros(9), 600)
    assert abs(p.state().u[0]) < 1e-5


# ---------------------------------------------------------------- MuJoCo vs kinematic


def test_plants_agree_on_the_end_effector_path_for_a_slow_command() -> None:
    # Tolerance: the PI loop is a stiff position servo in disguise (Ki acts on the
    # integral of the velocity error), so its joint-position error is the disturbance
    # torque over Ki: the inertial coupling of the other joints' ~0.6 rad/s^2 (~1 N m)
    # over Ki ~ 2000 N m/rad is ~5e-4 rad, which the ~1 m arm turns into ~1 mm.
    a, b = MujocoPlant(), KinematicPlant()
    w = 2 * np.pi * np.array([0.2, 0.15, 0.5, 0.4, 0.45, 0.35, 0.5, 0.3, 0.55])
    amp = np.array([0.3, 0.3, 0.2, 0.2, 0.2, 0.2, 0.2, 0.2, 0.2])
    err, travel = 0.0, 0.0
    p0 = MM.fk(ROBOT.q_home)[:3, 3]
    for k in range(400):  # 4 s at a 100 Hz slave rate
        u = amp * np.sin(w * k * 0.01)
        a.step(u, 10)
        b.step(u, 10)
        pa = a.site_pose()[:3, 3]
        pb = MM.fk(b.state().q)[:3, 3]
        err = max(err, float(np.linalg.norm(pa - pb)))
        travel = max(travel, float(np.linalg.norm(pb - p0)))
    assert travel > 0.2  # the path is not trivial
    assert err < 2e-3


# ---------------------------------------------------------------- kinematic plant


def test_kinematic_step_is_m_of_q_times_u() -> None:
    p = KinematicPlant()
    rng = np.random.default_rng(1)
    for _ in range(50):
        u = rng.uniform(-1, 1, 9)
        q0 = p.state().q
        p.step(u)
        s = p.state()
        phi_m = 0.5 * (q0[2] + s.q[2])
        np.testing.assert_allclose((s.q - q0) / DT, nonholonomic_M(phi_m) @ s.u, atol=1e-9)


def test_kinematic_lag_is_first_order() -> None:
    tau = 0.02
    p = KinematicPlant(PlantConfig(kind="kinematic", kinematic_lag=tau, arm_acceleration_limited=False))
    u = np.zeros(9)
    u[4] = 1.0
    for k in range(1, 101):
        p.step(u)
        assert p.state().u[4] == pytest.approx(1.0 - np.exp(-k * DT / tau), rel=1e-12)


# ---------------------------------------------------------------- stepping, reset


@pytest.mark.parametrize("kind", ["mujoco", "kinematic"])
def test_n_steps_equal_n_single_steps(kind: str) -> None:
    a, b = make_plant(PlantConfig(kind=kind)), make_plant(PlantConfig(kind=kind))
    u = np.array([0.5, 0.3, 0.2, -0.3, 0.1, 0.4, -0.2, 0.3, 0.5])
    a.step(u, 37)
    for _ in range(37):
        b.step(u)
    sa, sb = a.state(), b.state()
    assert sa.t == sb.t
    for f in ("q", "u", "q_dot", "tau"):
        np.testing.assert_array_equal(getattr(sa, f), getattr(sb, f))


@pytest.mark.parametrize("kind", ["mujoco", "kinematic"])
def test_reset_restores_rest_and_repeats_exactly(kind: str) -> None:
    p = make_plant(PlantConfig(kind=kind))
    u = np.array([0.5, 0.3, 0.2, -0.3, 0.1, 0.4, -0.2, 0.3, 0.5])
    q0 = ROBOT.q_home + 0.1
    p.reset(q0)
    p.step(u, 300)
    first = p.state()
    p.reset(q0)
    s = p.state()
    assert s.t == 0.0 and p.time == 0.0
    np.testing.assert_array_equal(s.q, q0)
    assert not s.u.any() and not s.q_dot.any()
    p.step(u, 300)
    np.testing.assert_array_equal(p.state().q, first.q)


def test_reset_refuses_bad_q0(mj: MujocoPlant) -> None:
    with pytest.raises(InvalidInputError, match=r"argument 'q0': expected a finite array of shape \(10,\)"):
        mj.reset(np.zeros(9))
    q = ROBOT.q_home.copy()
    q[4] = 2.5
    with pytest.raises(InvalidInputError) as e:
        mj.reset(q)
    assert str(e.value) == (
        "argument 'q0[4]': expected arm joints inside their position limits [-1.97, 1.97]; got 2.5"
    )


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize("kind", ["mujoco", "kinematic"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_command_is_refused_and_never_integrated(kind: str, bad: float) -> None:
    p = make_plant(PlantConfig(kind=kind))
    p.step(np.full(9, 0.1), 5)
    before = p.state()
    u = np.full(9, 0.1)
    u[4] = bad
    with pytest.raises(InvalidInputError) as e:
        p.step(u, 3)
    assert str(e.value) == (
        "argument 'u_cmd': expected a finite array of shape (9,) "
        f"[v, omega, qa1_dot..qa7_dot] in [m/s, rad/s, rad/s...]; got {bad!r} at index 4"
    )
    after = p.state()
    assert after.t == before.t
    np.testing.assert_array_equal(after.q, before.q)
    p.step(np.full(9, 0.1), 5)  # still runs
    assert np.isfinite(p.state().q).all()


def test_huge_finite_commands_are_saturated(mj: MujocoPlant) -> None:
    p = fresh(mj)
    p.step(np.full(9, 1e300), 50)
    s = p.state()
    assert np.isfinite(s.q).all()
    assert s.u[0] == pytest.approx(50 * DT * ROBOT.base.acceleration_limit, rel=1e-3)


def test_bad_shape_and_bad_n_are_refused(mj: MujocoPlant) -> None:
    with pytest.raises(InvalidInputError, match=r"got shape \(10,\)"):
        mj.step(np.zeros(10))
    with pytest.raises(InvalidInputError, match=r"argument 'u_cmd'"):
        mj.step("fast")  # type: ignore[arg-type]
    for n in (0, -3, 1.5, True):
        with pytest.raises(InvalidInputError) as e:
            mj.step(np.zeros(9), n)  # type: ignore[arg-type]
        assert str(e.value) == (
            f"argument 'n': expected a positive integer number of physics steps; got {n!r}"
        )
    mj.step([0.0] * 9, np.int64(2))  # a list and a numpy integer are fine


@settings(max_examples=15, deadline=None)
@given(
    st.lists(
        st.floats(min_value=-1e12, max_value=1e12, allow_nan=False, allow_infinity=False),
        min_size=9,
        max_size=9,
    ),
    st.sampled_from(["mujoco", "kinematic"]),
)
def test_huge_finite_commands_saturate_without_nan(u: list[float], kind: str) -> None:
    p = make_plant(PlantConfig(kind=kind))
    for _ in range(20):
        p.step(np.array(u), 10)
    s = p.state()
    assert np.isfinite(s.q).all() and np.isfinite(s.u).all() and np.isfinite(s.tau).all()
    assert np.all(np.abs(s.u) <= ROBOT.u_limit * (1 + 1e-3) + 1e-3)
    assert np.all(s.q[3:] <= ROBOT.arm.position_upper + 1e-9)
    assert np.all(s.q[3:] >= ROBOT.arm.position_lower - 1e-9)
    assert np.all(np.abs(s.tau) <= ROBOT.arm.effort_limit)


def test_unstable_gains_raise_instead_of_returning_garbage(
    tmp_path: pytest.TempPathFactory, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)  # MuJoCo writes MUJOCO_LOG.TXT into the cwd
    # Kp dt / I = 1e5 * 1e-3 / 0.02 = 5000, far beyond the explicit bound 2, with the
    # effort limits lifted so saturation cannot hide it: MuJoCo flags a bad acceleration.
    arm = dataclasses.replace(ROBOT.arm, effort_limit=np.full(7, 1e12))
    p = MujocoPlant(
        PlantConfig(kp=(1e5,) * 7, arm_acceleration_limited=False),
        dataclasses.replace(ROBOT, arm=arm),
    )
    u = np.zeros(9)
    u[8] = 0.1
    with pytest.raises(PlantDivergedError, match=r"plant diverged at t = 0\.00\d+ s: MuJoCo"):
        p.step(u, 200)
    with pytest.raises(PlantDivergedError):  # sticky until reset
        p.step(u)
    p.reset(ROBOT.q_home)
    p.step(np.zeros(9), 5)


# ---------------------------------------------------------------- config


def test_config_round_trips_and_refuses_bad_values() -> None:
    c = PlantConfig(kind="kinematic", kinematic_lag=0.01)
    assert from_dict(PlantConfig, to_dict(c)) == c
    with pytest.raises(ConfigError) as e:
        from_dict(PlantConfig, {"dt": 0.0})
    assert str(e.value) == "configuration 'dt': must be positive [s], got 0.0"
    with pytest.raises(ConfigError, match="configuration 'dt': must be at most 0.01 s"):
        PlantConfig(dt=0.05)
    with pytest.raises(ConfigError, match=r"configuration 'kp\[2\]': must be positive"):
        PlantConfig(kp=(1.0, 1.0, 0.0, 1.0, 1.0, 1.0, 1.0))
    with pytest.raises(ConfigError, match=r"configuration 'ki\[0\]': must be >= 0"):
        PlantConfig(ki=(-1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0))
    with pytest.raises(ConfigError, match="configuration 'joint_limit_gain': must be positive and below"):
        PlantConfig(joint_limit_gain=1000.0)
    with pytest.raises(ConfigError, match="configuration 'kinematic_lag'"):
        PlantConfig(kinematic_lag=-1.0)
    with pytest.raises(ConfigError, match="configuration 'kind': expected one of"):
        from_dict(PlantConfig, {"kind": "bullet"})
    with pytest.raises(ConfigError, match="configuration 'kp': expected a list of 7 values"):
        from_dict(PlantConfig, {"kp": [1.0, 2.0]})
