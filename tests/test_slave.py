"""SlaveController: configuration, exactness of the task, null space, bad input."""

import dataclasses

import numpy as np
import pytest

from mmteleop.configtools import from_dict, to_dict
from mmteleop.control.slave import PA_BEST, SlaveCommand, SlaveConfig, SlaveController
from mmteleop.errors import ConfigError, InvalidInputError
from mmteleop.kinematics import MobileManipulator

MM = MobileManipulator.default()
METHODS = ("smooth", "thesis")


def world_twist(q: np.ndarray, tw_ee: np.ndarray, frame: str = "flange") -> np.ndarray:
    R = MM.fk(q, frame)[:3, :3]
    return np.r_[R @ tw_ee[:3], R @ tw_ee[3:]]


def near_home(rng: np.random.Generator) -> np.ndarray:
    q = MM.q_home.copy()
    q[:3] = rng.uniform([-1, -1, -np.pi], [1, 1, np.pi])
    q[3:] += rng.uniform(-0.3, 0.3, size=7)
    return q


# ----------------------------------------------------------------- configuration


def test_config_round_trips_through_configtools() -> None:
    cfg = from_dict(SlaveConfig, {"method": "thesis", "ee_frame": "arm_6", "kappa1": 5})
    assert cfg.method == "thesis" and cfg.kappa1 == 5.0
    assert from_dict(SlaveConfig, to_dict(cfg)) == cfg


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (
            {"method": "qp"},
            "configuration 'method': expected one of ['smooth', 'thesis'], got 'qp'",
        ),
        ({"delta": 0.5}, "configuration 'delta': must be < 0 rad/s (4.3), got 0.5"),
        (
            {"delta_l": 0.02, "delta_h": 0.01},
            "configuration 'delta_h': must exceed delta_l = 0.02 (hysteresis), got 0.01",
        ),
        ({"epsilon": 0.0}, "configuration 'epsilon': must be > 0 rad (4.2), got 0.0"),
        (
            {"ee_frame": "arm_3"},
            "configuration 'ee_frame': expected one of ['ee', 'flange', 'arm_6'], got 'arm_3'",
        ),
    ],
)
def test_config_errors_name_the_key(data: dict, message: str) -> None:
    with pytest.raises(ConfigError) as e:
        from_dict(SlaveConfig, data)
    assert str(e.value) == message


def test_default_thresholds_follow_the_derivation() -> None:
    cfg = SlaveConfig(ee_frame="flange")
    assert cfg.delta_h == pytest.approx(0.70 * PA_BEST)
    assert cfg.delta_l / cfg.delta_h == pytest.approx(0.036 / 0.042)
    # home is fixed-base with margin; a stretched elbow falls below delta_l
    assert MM.manipulability(MM.q_home, "P_a") > cfg.delta_h * 1.05
    q = MM.q_home.copy()
    q[6] = -1.0
    assert MM.manipulability(q, "P_a") < cfg.delta_l


def test_command_is_a_frozen_value() -> None:
    ctrl = SlaveController()
    cmd = ctrl.step(MM.q_home, np.array([0.01, 0, 0, 0, 0, 0]), 0.001)
    assert isinstance(cmd, SlaveCommand)
    with pytest.raises(dataclasses.FrozenInstanceError):
        cmd.base_moving = True  # type: ignore[misc]
    assert cmd.u.shape == (9,) and isinstance(cmd.active_limits, tuple)
    assert {"P", "damping", "velocity_scale", "residual"} <= set(cmd.diagnostics)
    assert cmd.manipulability == pytest.approx(MM.manipulability(MM.q_home, "P_a"), rel=1e-10)


# ----------------------------------------------------------- end-effector task


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("frame", ["ee", "flange", "arm_6"])
def test_feasible_twist_is_met_exactly(method: str, frame: str) -> None:
    cfg = SlaveConfig(method=method, ee_frame=frame, kappa1=0.0, kappa2=0.0,
                      kappa_limit=0.0, limit_acceleration=False)  # fmt: skip
    rng = np.random.default_rng(10)
    checked = 0
    for i in range(200):
        ctrl = SlaveController(cfg)
        ctrl.reset(base_moving=bool(i % 2))
        q = near_home(rng)
        tw = rng.normal(size=6) * np.r_[0.05, 0.05, 0.05, 0.1, 0.1, 0.1]
        cmd = ctrl.step(q, tw, 0.001)
        d = cmd.diagnostics
        if cmd.active_limits or d["velocity_scale"] < 1 or d["damping"] > 0:
            continue  # not the feasible, limit-free case
        checked += 1
        err = MM.jbar(q, cmd.base_moving, frame) @ cmd.u - world_twist(q, tw, frame)
        assert np.max(np.abs(err)) < 1e-9
    assert checked > 150


@pytest.mark.parametrize("method", METHODS)
def test_null_space_terms_never_change_the_twist(method: str) -> None:
    rng = np.random.default_rng(11)
    base = dict(method=method, limit_acceleration=False)
    for i in range(100):
        q = near_home(rng)
        tw = rng.normal(size=6) * 0.03
        moving = bool(i % 2)
        c0 = SlaveController(SlaveConfig(ee_frame="flange", kappa1=0.0, kappa2=0.0, kappa_limit=0.0, **base))
        c1 = SlaveController(SlaveConfig(ee_frame="flange", kappa1=50.0, kappa2=2.0, **base))
        c0.reset(moving)
        c1.reset(moving)
        a, b = c0.step(q, tw, 0.001), c1.step(q, tw, 0.001)
        if a.active_limits or b.active_limits or b.diagnostics["velocity_scale"] < 1:
            continue
        assert a.base_moving == b.base_moving
        du = b.u - a.u
        assert np.linalg.norm(du) > 1e-4  # the null-space terms do act ...
        assert np.max(np.abs(MM.jbar(q, a.base_moving) @ du)) < 1e-9  # ... invisibly


def test_thesis_and_smooth_agree_without_limits_and_null_space() -> None:
    rng = np.random.default_rng(12)
    # pa_gain: the smooth method's P_a task is a null-space term too
    common = dict(kappa1=0.0, kappa2=0.0, kappa_limit=0.0, pa_gain=0.0, limit_acceleration=False)
    for _ in range(50):
        q = near_home(rng)
        tw = rng.normal(size=6) * 0.03
        a = SlaveController(SlaveConfig(ee_frame="flange", method="thesis", **common)).step(q, tw, 0.001)
        b = SlaveController(SlaveConfig(ee_frame="flange", method="smooth", **common)).step(q, tw, 0.001)
        if a.active_limits or b.active_limits or b.diagnostics["damping"] > 0:
            continue
        np.testing.assert_allclose(a.u, b.u, atol=1e-10)  # both are the pseudoinverse solution


@pytest.mark.parametrize("method", METHODS)
def test_velocity_limit_scales_uniformly(method: str) -> None:
    ctrl = SlaveController(
        SlaveConfig(ee_frame="flange", method=method, kappa1=0, kappa2=0, limit_acceleration=False)
    )
    q = MM.q_home
    tw = np.array([3.0, -1.0, 2.0, 0.0, 0.0, 0.0])  # far too fast for 2 rad/s joints
    cmd = ctrl.step(q, tw, 0.001)
    assert cmd.diagnostics["velocity_scale"] < 1
    assert np.all(np.abs(cmd.u) <= ctrl.velocity_limits * (1 + 1e-12))
    assert np.max(np.abs(cmd.u) / ctrl.velocity_limits) == pytest.approx(1.0)
    xi = world_twist(q, tw)
    got = MM.jbar(q, cmd.base_moving) @ cmd.u
    cos = got @ xi / (np.linalg.norm(got) * np.linalg.norm(xi))
    assert cos == pytest.approx(1.0, abs=1e-12)  # direction of the end-effector motion kept


@pytest.mark.parametrize("method", METHODS)
def test_acceleration_limits_hold_over_one_period(method: str) -> None:
    ctrl = SlaveController(SlaveConfig(ee_frame="flange", method=method))
    rng = np.random.default_rng(13)
    q, dt = MM.q_home.copy(), 0.01
    prev = np.zeros(9)
    for k in range(300):
        tw = rng.normal(size=6) * 0.2 if k % 30 else np.zeros(6)
        cmd = ctrl.step(q, tw, dt)  # stops (zero twists) included
        assert np.all(np.abs(cmd.u - prev) <= ctrl.acceleration_limits * dt * (1 + 1e-9))
        prev = cmd.u
        q = q + MM.M(q) @ cmd.u * dt


# --------------------------------------------------------------- zero twist


def _moving(ctrl: SlaveController, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Reach forward until the base runs at full speed, the arm moving too."""
    q = MM.q_home.copy()
    for _ in range(int(3.0 / dt)):
        cmd = ctrl.step(q, np.array([1.5, 0, 0, 0, 0, 0]), dt)
        q = q + MM.M(q) @ cmd.u * dt
    assert cmd.u[0] == pytest.approx(ctrl.velocity_limits[0]) and np.abs(cmd.u[2:]).max() > 0.05
    return q, cmd.u


@pytest.mark.parametrize("method", METHODS)
def test_zero_twist_stops_as_fast_as_the_acceleration_limits_allow(method: str) -> None:
    """A clutch release at full speed. 6.3.2's "the control input is set to zero", read
    as the time-optimal stop: each entry moves towards zero by its limit a dt per period,
    never past it, then stays."""
    ctrl, dt = SlaveController(SlaveConfig(ee_frame="flange", method=method)), 0.01
    q, u = _moving(ctrl, dt)
    step = ctrl.acceleration_limits * dt
    for _ in range(int(np.ceil(np.max(np.abs(u) / step))) + 5):
        want = np.sign(u) * np.maximum(np.abs(u) - step, 0.0)
        cmd = ctrl.step(q, np.zeros(6), dt)
        np.testing.assert_allclose(cmd.u, want, rtol=0, atol=1e-15)
        q, u = q + MM.M(q) @ cmd.u * dt, cmd.u
    assert np.all(u == 0.0)


@pytest.mark.parametrize("method", METHODS)
def test_zero_twist_without_acceleration_limits_is_zero_at_once(method: str) -> None:
    ctrl = SlaveController(SlaveConfig(ee_frame="flange", method=method, limit_acceleration=False))
    q, _ = _moving(ctrl, 0.01)
    assert np.all(ctrl.step(q, np.zeros(6), 0.01).u == 0.0)


@pytest.mark.parametrize("method", METHODS)
def test_zero_twist_does_not_drift(method: str) -> None:
    ctrl = SlaveController(SlaveConfig(ee_frame="flange", method=method))
    q = MM.q_home.copy()
    q[3:] += np.array([0.2, 0.3, -0.4, 0.1, 0.5, -0.2, 0.3])  # posture terms would act
    for _ in range(50):
        cmd = ctrl.step(q, np.zeros(6), 0.01)
        assert np.all(cmd.u == 0.0)
        assert cmd.base_moving is False


@pytest.mark.parametrize("method", METHODS)
def test_zero_twist_leaves_the_base_state(method: str) -> None:
    ctrl = SlaveController(SlaveConfig(ee_frame="flange", method=method))
    ctrl.reset(base_moving=True)
    cmd = ctrl.step(MM.q_home, np.zeros(6), 0.01)  # P_a(home) > delta_h, but idle
    assert cmd.base_moving is True


# --------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    ("q", "tw", "dt", "message"),
    [
        (np.r_[MM.q_home[:9], np.nan], np.zeros(6), 0.01,
         "argument 'q': expected a finite array of shape (10,) [x, y, phi, qa1..qa7] in "
         "[m, m, rad, rad...]; got nan at index 9"),
        (MM.q_home, np.zeros(5), 0.01,
         "argument 'twist_ee': expected a finite array of shape (6,) [vx, vy, vz, wx, wy, wz] "
         "in [m/s, rad/s]; got shape (5,)"),
        (MM.q_home, np.array([0, 0, np.inf, 0, 0, 0]), 0.01,
         "argument 'twist_ee': expected a finite array of shape (6,) [vx, vy, vz, wx, wy, wz] "
         "in [m/s, rad/s]; got inf at index 2"),
        (MM.q_home, np.zeros(6), 0.0,
         "argument 'dt': expected a finite period > 0 in seconds; got 0.0"),
        (MM.q_home, np.zeros(6), float("nan"),
         "argument 'dt': expected a finite period > 0 in seconds; got nan"),
        (MM.q_home[:3], np.zeros(6), 0.01,
         "argument 'q': expected a finite array of shape (10,) [x, y, phi, qa1..qa7] in "
         "[m, m, rad, rad...]; got shape (3,)"),
    ],
)  # fmt: skip
def test_bad_input_raises_before_anything_changes(q, tw, dt, message) -> None:  # type: ignore[no-untyped-def]
    ctrl = SlaveController(SlaveConfig(ee_frame="flange", method="thesis"))
    ref = SlaveController(SlaveConfig(ee_frame="flange", method="thesis"))
    good_q, good_tw = MM.q_home.copy(), np.array([0.05, 0, 0, 0, 0, 0])
    ctrl.step(good_q, good_tw, 0.01)
    ref.step(good_q, good_tw, 0.01)
    with pytest.raises(InvalidInputError) as e:
        ctrl.step(q, tw, dt)
    assert str(e.value) == message
    np.testing.assert_array_equal(ctrl.step(good_q, good_tw, 0.01).u, ref.step(good_q, good_tw, 0.01).u)


@pytest.mark.parametrize("method", METHODS)
def test_joint_outside_its_limits_is_moved_back_never_further(method: str) -> None:
    rng = np.random.default_rng(14)
    hi, lo = MM.q_upper[3:], MM.q_lower[3:]
    for trial in range(60):
        ctrl = SlaveController(SlaveConfig(ee_frame="flange", method=method))
        q = near_home(rng)
        j = trial % 7
        over = rng.uniform(0.01, 0.2)
        q[3 + j] = hi[j] + over if trial % 2 else lo[j] - over
        dt = 0.01
        for _ in range(200):
            tw = rng.normal(size=6) * 0.1
            cmd = ctrl.step(q, tw, dt)
            outside_hi, outside_lo = q[3:] > hi, q[3:] < lo
            assert np.all(cmd.u[2:][outside_hi] < 0.0)
            assert np.all(cmd.u[2:][outside_lo] > 0.0)
            q_next = q + MM.M(q) @ cmd.u * dt
            dist = np.maximum(q[3:] - hi, lo - q[3:])  # > 0 outside
            dist_next = np.maximum(q_next[3:] - hi, lo - q_next[3:])
            assert np.all(dist_next[dist > 0] < dist[dist > 0])
            assert np.all(dist_next[dist <= 0] <= 0.0)
            q = q_next
        assert np.all(q[3:] <= hi) and np.all(q[3:] >= lo)


def test_thesis_singularity_rule_forces_joints_away_from_zero() -> None:
    cfg = SlaveConfig(ee_frame="flange", method="thesis", limit_acceleration=False)
    q = MM.q_home.copy()
    q[6] = -0.05  # elbow almost straight: P_a ~ 0
    q[8] = 0.1  # wrist too
    cmd = SlaveController(cfg).step(q, np.array([0.02, 0, 0, 0, 0, 0]), 0.01)
    assert cmd.manipulability < cfg.thesis_singular_pa
    assert cmd.u[5] == -cfg.thesis_singular_speed  # joint 4
    assert cmd.u[7] == -cfg.thesis_singular_speed  # joint 6
    assert abs(q[4]) > cfg.thesis_singular_angle and cmd.u[3] != -cfg.thesis_singular_speed


def test_smooth_damps_near_singularity_and_stays_bounded() -> None:
    # thresholds near zero keep the base fixed, so the arm alone meets the singularity
    cfg = SlaveConfig(
        ee_frame="flange", limit_acceleration=False, kappa1=0.0, kappa2=0.0, delta_l=1e-12, delta_h=2e-12
    )
    q = MM.q_home.copy()
    q[6] = -0.01
    tw = np.array([0.05, 0, 0, 0, 0, 0])  # along the stretched arm: infeasible
    cmd = SlaveController(cfg).step(q, tw, 0.01)
    assert cmd.diagnostics["damping"] > 0.5 * cfg.damping_max
    assert np.max(np.abs(cmd.u)) < 1.0  # no 1/sigma blow-up
    undamped = SlaveController(SlaveConfig(ee_frame="flange", method="thesis", **{
        k: getattr(cfg, k)
        for k in ("limit_acceleration", "kappa1", "kappa2", "delta_l", "delta_h")
    }), ).step(q, tw, 0.01)  # fmt: skip
    assert not cmd.base_moving and not undamped.base_moving
    assert np.linalg.norm(cmd.u) < np.linalg.norm(undamped.u)


def test_fixed_base_option_never_moves_the_base():
    # Thesis cases 1-3 run with the base fixed: a stretching twist must not release it.
    import numpy as np

    from mmteleop.control.slave import SlaveConfig, SlaveController
    from mmteleop.kinematics import MobileManipulator

    mm = MobileManipulator.default()
    ctrl = SlaveController(SlaveConfig(allow_base_motion=False), robot=mm)
    ctrl.reset(base_moving=True)
    assert not ctrl.base_moving
    q = mm.q_home.copy()
    for _ in range(3000):  # 3 s at 1 kHz, pulling the flange away from the base
        tw = np.zeros(6)
        T = mm.fk(q, "ee")
        tw[:3] = T[:3, :3].T @ np.array([0.15, 0.0, 0.0])
        cmd = ctrl.step(q, tw, 1e-3)
        assert not cmd.base_moving
        assert cmd.u[0] == 0.0 and cmd.u[1] == 0.0
        q = q + mm.M(q) @ cmd.u * 1e-3
    assert cmd.manipulability < SlaveConfig().delta_l  # it would have released the base
