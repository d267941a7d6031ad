"""Master controller: (4.13)-(4.18) against direct formulas, clutch, frames, limits, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from mmteleop.channel import ChannelConfig, DelayLine, Delivery, Message
from mmteleop.configtools import from_dict
from mmteleop.control.master import (
    HOLD_FEEDBACK_POSE,
    HOLD_FEEDBACK_Q,
    HOLD_NO_FEEDBACK,
    HOLD_POSITION,
    HOLD_ROTATION,
    HOLD_TIME,
    JOYSTICK_TO_ROBOT,
    STATUS_OK,
    STATUS_RELEASED,
    MasterConfig,
    MasterController,
    rotation_vector,
)
from mmteleop.control.messages import SlaveFeedback
from mmteleop.devices import DeviceState, ScriptedDevice, thesis_input_fixed_base
from mmteleop.errors import ConfigError

DT = 1e-3


def pose(p, R=None) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.eye(3) if R is None else R
    T[:3, 3] = p
    return T


def feedback(T: np.ndarray, q=None, age: float = 0.0, seq: int = 0) -> Delivery:
    q = np.zeros(10) if q is None else q
    fb = SlaveFeedback(q=q, T_world_ee=T, base_moving=False, manipulability=0.05)
    return Delivery(Message(seq=seq, t_send=0.0, payload=fb), age=age)


def state(t, p, R=None, clutch=True) -> DeviceState:
    return DeviceState(
        t=t,
        position=np.asarray(p, float),
        rotation=np.eye(3) if R is None else R,
        buttons=1 if clutch else 0,
    )


def rot(seed: int) -> np.ndarray:
    return Rotation.random(random_state=seed).as_matrix()


def assert_still(out) -> None:
    np.testing.assert_array_equal(out.command.twist_ee, np.zeros(6))
    np.testing.assert_array_equal(out.force, np.zeros(3))
    assert not out.command.clutch
    for a in (out.desired_change, out.measured_change, out.error, out.epsilon_m, out.velocity):
        assert np.all(np.isfinite(a))


# ---------------------------------------------------------------- (4.13)-(4.18)


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10**6), frame=st.sampled_from(["ee", "world", "base"]))
def test_twist_and_force_match_the_equations(seed: int, frame: str) -> None:
    """Random start/now poses: the output equals (4.13)-(4.18) written out directly."""
    rng = np.random.default_rng(seed)
    cfg = MasterConfig(frame=frame, Km=50.0, Bm=0.0, max_force=1e9)
    ctrl = MasterController(cfg)
    Rp0, Rp = rot(seed), rot(seed + 1)
    Re0, Re = rot(seed + 2), rot(seed + 3)
    pp0, pp = rng.normal(scale=0.02, size=3), rng.normal(scale=0.02, size=3)
    pe0, pe = rng.normal(size=3), rng.normal(size=3)
    q0, q = rng.normal(size=10), rng.normal(size=10)
    ctrl.step(0.0, state(0.0, pp0, Rp0), feedback(pose(pe0, Re0), q0))
    out = ctrl.step(0.5, state(0.5, pp0, Rp), feedback(pose(pe, Re), q))
    # Still pen for the velocity (same position), then a displaced one with Bm = 0.
    out = ctrl.step(0.6, state(0.6, pp, Rp), feedback(pose(pe, Re), q))

    def rv(R):
        return Rotation.from_matrix(R).as_rotvec()

    if frame == "ee":
        p_star = Rp.T @ (pp - pp0)  # (4.15)
        th_star = rv(Rp0.T @ Rp)
        back = Rp  # R_bar_g^e of (4.18)
    else:
        yaw = q[2] if frame == "base" else 0.0
        Rz = Rotation.from_euler("z", yaw).as_matrix()
        p_star = Re.T @ Rz @ JOYSTICK_TO_ROBOT @ (pp - pp0)
        th_star = Re.T @ Rz @ JOYSTICK_TO_ROBOT @ rv(Rp @ Rp0.T)
        back = (Re.T @ Rz @ JOYSTICK_TO_ROBOT).T
    p_meas = Re.T @ (pe - pe0)
    th_meas = rv(Re0.T @ Re)
    v = -cfg.k3 * (p_meas - cfg.k1 * p_star)  # (4.13)
    w = -cfg.k4 * (th_meas - cfg.k2 * th_star)  # (4.14)
    eps = back @ (p_star - p_meas / cfg.k1)  # (4.18)
    np.testing.assert_allclose(out.command.twist_ee, np.concatenate([v, w]), atol=1e-12)
    np.testing.assert_allclose(out.measured_change, p_meas, atol=1e-12)
    np.testing.assert_allclose(out.desired_change, cfg.k1 * p_star, atol=1e-12)
    np.testing.assert_allclose(out.epsilon_m, eps, atol=1e-12)
    np.testing.assert_allclose(out.force, -cfg.Km * eps, atol=1e-9)  # (4.17), Bm = 0
    assert out.status == STATUS_OK and out.command.clutch and out.t0 == 0.0


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 10**6),
    scale=st.floats(0.01, 3.0),
    frame=st.sampled_from(["ee", "world", "base"]),
)
def test_force_proportional_to_error_when_still(seed: int, scale: float, frame: str) -> None:
    """Still joystick: F = -Km eps_m exactly, and scaling the ee offset scales F."""
    rng = np.random.default_rng(seed)
    Rp, Re = rot(seed), rot(seed + 7)
    pp0 = rng.normal(scale=0.02, size=3)
    pp = pp0 + rng.normal(scale=0.01, size=3)
    offset = rng.normal(scale=0.01, size=3)
    for s in (1.0, scale):
        ctrl = MasterController(MasterConfig(frame=frame, max_force=1e6))
        ctrl.step(0.0, state(0.0, pp0, Rp), feedback(pose(np.zeros(3), Re)))
        for k in range(1, 30):  # hold the pen at pp long past the velocity window
            out = ctrl.step(k * DT + 1.0, state(k * DT + 1.0, pp, Rp), feedback(pose(s * offset, Re)))
        np.testing.assert_array_equal(out.velocity, np.zeros(3))
        np.testing.assert_allclose(out.force, -ctrl.config.Km * out.epsilon_m, atol=1e-12)
    # eps_m = d - G^T R_we^T offset / k1 is affine in the offset; with the pen at its
    # start (d = 0) it is linear, which the next case checks.
    ctrl = MasterController(MasterConfig(frame=frame, max_force=1e6))
    ctrl.step(0.0, state(0.0, pp0, Rp), feedback(pose(np.zeros(3), Re)))
    f1 = ctrl.step(1.0, state(1.0, pp0, Rp), feedback(pose(offset, Re))).force
    ctrl = MasterController(MasterConfig(frame=frame, max_force=1e6))
    ctrl.step(0.0, state(0.0, pp0, Rp), feedback(pose(np.zeros(3), Re)))
    f2 = ctrl.step(1.0, state(1.0, pp0, Rp), feedback(pose(scale * offset, Re))).force
    np.testing.assert_allclose(f2, scale * f1, atol=1e-12)
    # and f1 from the equations, not from the kernel's own eps_m: with the pen at its
    # start, eps_m = -G^T R_we^T offset / k1; in the world frame G^T R_we^T = A^T, so
    # the pen is pushed along the robot's offset mapped back to joystick axes
    if frame == "world":
        cfg = ctrl.config
        np.testing.assert_allclose(f1, cfg.Km / cfg.k1 * (JOYSTICK_TO_ROBOT.T @ offset), atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(
    seed=st.integers(0, 10**6),
    pen_scale=st.floats(0.0, 0.1),
    ee_scale=st.floats(0.0, 10.0),
    dt=st.floats(1e-4, 0.05),
    Km=st.floats(0.0, 5000.0),
    Bm=st.floats(0.0, 100.0),
    max_force=st.floats(0.1, 5.0),
    frame=st.sampled_from(["ee", "world", "base"]),
)
def test_force_never_exceeds_limit(seed, pen_scale, ee_scale, dt, Km, Bm, max_force, frame) -> None:
    rng = np.random.default_rng(seed)
    ctrl = MasterController(MasterConfig(Km=Km, Bm=Bm, max_force=max_force, frame=frame))
    for k in range(20):
        p = rng.normal(scale=pen_scale, size=3)
        T = pose(rng.normal(scale=ee_scale, size=3), rot(seed + k))
        out = ctrl.step(
            k * dt,
            state(k * dt, p, rot(seed + 100 + k), clutch=rng.random() < 0.8),
            feedback(T, rng.normal(size=10)),
        )
        assert np.linalg.norm(out.force) <= max_force * (1 + 1e-12)
        if out.saturated:
            raw = -Km * out.epsilon_m - Bm * out.velocity
            np.testing.assert_allclose(out.force, raw * max_force / np.linalg.norm(raw))


def test_damping_uses_running_average_velocity() -> None:
    """Pen moving at constant speed, ee tracking exactly: F = -Bm v (eps_m = 0)."""
    cfg = MasterConfig(velocity_window=5)
    ctrl = MasterController(cfg)
    v = np.array([0.02, -0.01, 0.03])
    for k in range(20):
        t = k * DT
        p = v * t
        # ee at exactly k1 times the pen motion, in the ee frame (identity pen rotation)
        out = ctrl.step(t, state(t, p), feedback(pose(cfg.k1 * p)))
    np.testing.assert_allclose(out.velocity, v, atol=1e-12)
    np.testing.assert_allclose(out.epsilon_m, np.zeros(3), atol=1e-15)
    np.testing.assert_allclose(out.force, -cfg.Bm * v, atol=1e-12)


# ---------------------------------------------------------------- clutch


def test_clutch_press_release_press() -> None:
    ctrl = MasterController()
    T0 = pose([1.0, 0.0, 0.5])
    out = ctrl.step(0.0, state(0.0, [0.0, 0.0, 0.0], clutch=False), feedback(T0))
    assert out.status == STATUS_RELEASED and ctrl.start is None
    assert_still(out)
    out = ctrl.step(0.1, state(0.1, [0.01, 0.0, 0.0]), feedback(T0))
    assert out.status == STATUS_OK and out.t0 == 0.1 and out.command.clutch
    np.testing.assert_array_equal(ctrl.start.p_pen, [0.01, 0.0, 0.0])
    np.testing.assert_array_equal(ctrl.start.p_ee, [1.0, 0.0, 0.5])
    np.testing.assert_allclose(out.command.twist_ee, np.zeros(6), atol=1e-15)
    out = ctrl.step(0.2, state(0.2, [0.03, 0.0, 0.0]), feedback(T0))
    np.testing.assert_allclose(out.desired_change, [0.1, 0.0, 0.0])
    np.testing.assert_allclose(out.command.twist_ee[:3], [0.2, 0.0, 0.0])  # -k3 (0 - 0.1)
    out = ctrl.step(0.3, state(0.3, [0.05, 0.0, 0.0], clutch=False), feedback(T0))
    assert out.status == STATUS_RELEASED and ctrl.start is None
    assert_still(out)
    # Pressing again: a new start at the pen and the (now moved) delivered ee pose.
    T1 = pose([1.2, 0.0, 0.5])
    out = ctrl.step(0.4, state(0.4, [0.06, 0.0, 0.0]), feedback(T1))
    assert out.t0 == 0.4
    np.testing.assert_array_equal(ctrl.start.p_ee, [1.2, 0.0, 0.5])
    np.testing.assert_allclose(out.command.twist_ee, np.zeros(6), atol=1e-15)


def test_uses_delivered_delayed_pose_and_reports_age() -> None:
    ctrl = MasterController()
    ctrl.step(0.0, state(0.0, np.zeros(3)), feedback(pose(np.zeros(3))))
    out = ctrl.step(1.0, state(1.0, np.zeros(3)), feedback(pose([0.1, 0, 0]), age=0.7))
    np.testing.assert_allclose(out.measured_change, [0.1, 0.0, 0.0])
    assert out.feedback_age == 0.7


# ---------------------------------------------------------------- closed loops


def integrate_ee(T: np.ndarray, twist: np.ndarray, dt: float) -> np.ndarray:
    """A perfect slave: apply the ee-frame twist for dt (body-frame exponential)."""
    T = T.copy()
    R = T[:3, :3]
    T[:3, 3] = T[:3, 3] + R @ twist[:3] * dt
    w = twist[3:] * dt
    th = np.linalg.norm(w)
    if th > 0.0:  # Rodrigues
        K = np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]]) / th
        T[:3, :3] = R @ (np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K)
    return T


def run_loop(device, cfg: MasterConfig, delay: float, T_end: float, jitter: float = 0.0, dt: float = DT):
    ctrl = MasterController(cfg)
    back = DelayLine(ChannelConfig(delay=delay, jitter=jitter, policy="thesis", seed=2))
    T = pose([0.8, 0.1, 1.0], rot(3))
    log = []
    for k in range(int(round(T_end / dt))):
        t = k * dt
        back.send(t, SlaveFeedback(q=np.zeros(10), T_world_ee=T, base_moving=False, manipulability=0.05))
        out = ctrl.step(t, device.read(t), back.receive(t))
        device.write_force(t, out.force)
        T = integrate_ee(T, out.command.twist_ee, dt)
        log.append((t, out, T))
    return ctrl, log


def test_still_pen_converges_exponentially_at_rate_k3() -> None:
    """A step of the pen: error e(t) = e0 exp(-k3 t) for a perfect, undelayed slave."""
    step = np.array([0.01, -0.02, 0.005])
    dev = ScriptedDevice(lambda t: step if t > 0.0 else np.zeros(3))
    cfg = MasterConfig(k3=2.0)
    _, log = run_loop(dev, cfg, delay=0.0, T_end=3.0)
    errs = np.array([np.linalg.norm(o.error) for _, o, _ in log[2:]])
    assert np.all(np.diff(errs) < 0)  # strictly decreasing
    e0 = np.linalg.norm(cfg.k1 * step)
    assert errs[-1] / e0 == pytest.approx(np.exp(-2.0 * (3.0 - 2 * DT)), rel=1e-2)


def test_pen_rotation_is_followed_with_scaling_k2() -> None:
    r = np.array([0.2, -0.1, 0.3])
    dev = ScriptedDevice(lambda t: np.zeros(3), rotation_change=lambda t: r if t > 0 else np.zeros(3))
    cfg = MasterConfig(k2=0.5, k4=3.0)
    ctrl, log = run_loop(dev, cfg, delay=0.0, T_end=4.0)
    T_final = log[-1][2]
    R0 = ctrl.start.R_ee
    np.testing.assert_allclose(Rotation.from_matrix(R0.T @ T_final[:3, :3]).as_rotvec(), 0.5 * r, atol=1e-4)


@pytest.mark.parametrize(("delay", "jitter", "k3"), [(0.0, 0.0, 2.0), (1.0, 0.0, 0.5), (0.5, 0.5, 0.5)])
def test_thesis_input_tracked_and_settles(delay, jitter, k3) -> None:
    """Cases 1-3 with a perfect slave: settles at the input's rest value (zero change)."""
    dev = ScriptedDevice(thesis_input_fixed_base)
    cfg = MasterConfig(k3=k3, k4=k3 * 1.5)
    # 5 ms steps: the thesis' slave runs well below the 1 kHz master; keeps the test fast.
    ctrl, log = run_loop(dev, cfg, delay=delay, T_end=18.0 if delay == 0 else 24.0, jitter=jitter, dt=5e-3)
    final = log[-1][1]
    assert np.linalg.norm(final.error) < 0.01
    peak = max(np.linalg.norm(o.measured_change) for _, o, _ in log)
    assert 0.3 < peak < 0.6  # the ee moved the 0.2 / 0.35 / 0.1 m the input asks for
    assert all(np.linalg.norm(o.force) <= cfg.max_force + 1e-12 for _, o, _ in log)


def test_world_and_base_frames_map_pen_axes_to_robot_axes() -> None:
    """Pen pushed away from the operator (-z joystick) -> ee forward (+x world / base)."""
    Re = rot(11)
    for frame, yaw, want in (("world", 0.7, [1.0, 0, 0]), ("base", np.pi / 2, [0, 1.0, 0])):
        ctrl = MasterController(MasterConfig(frame=frame))
        q = np.zeros(10)
        q[2] = yaw
        ctrl.step(0.0, state(0.0, np.zeros(3), rot(5)), feedback(pose(np.zeros(3), Re), q))
        out = ctrl.step(0.1, state(0.1, [0, 0, -0.01], rot(5)), feedback(pose(np.zeros(3), Re), q))
        np.testing.assert_allclose(Re @ out.desired_change, 0.05 * np.array(want), atol=1e-12)
        # pen up (+y joystick) -> ee up (+z world) in either frame
        out = ctrl.step(0.2, state(0.2, [0, 0.01, 0], rot(5)), feedback(pose(np.zeros(3), Re), q))
        np.testing.assert_allclose(Re @ out.desired_change, [0, 0, 0.05], atol=1e-12)
    assert np.linalg.det(JOYSTICK_TO_ROBOT) == pytest.approx(1.0)


# ---------------------------------------------------------------- bad input


def test_nan_device_gives_safe_hold_then_a_new_start() -> None:
    def d(t):
        return np.array([np.nan, 0, 0]) if 0.5 <= t < 0.6 else np.array([0.01 * t, 0, 0])

    dev = ScriptedDevice(d)
    cfg = MasterConfig()
    ctrl = MasterController(cfg)
    T = pose([0.5, 0, 1.0])
    statuses = []
    for k in range(1000):
        t = k * DT
        out = ctrl.step(t, dev.read(t), feedback(T))
        statuses.append(out.status)
        for a in (out.command.twist_ee, out.force, out.error, out.velocity, out.epsilon_m):
            assert np.all(np.isfinite(a))
        if 0.5 <= t < 0.6:
            assert out.status == HOLD_POSITION
            assert_still(out)
    assert statuses.count(HOLD_POSITION) == 100
    assert out.status == STATUS_OK and out.t0 == pytest.approx(0.6)


def test_jump_larger_than_workspace_holds() -> None:
    ctrl = MasterController()
    T = pose(np.zeros(3))
    ctrl.step(0.0, state(0.0, np.zeros(3)), feedback(T))
    out = ctrl.step(0.001, state(0.001, [0.3, 0.0, 0.0]), feedback(T))
    assert out.status == "hold: device jumped 0.300 m in one sample (limit 0.212 m)"
    assert_still(out)
    out = ctrl.step(0.002, state(0.002, [0.0, 0.0, 0.0]), feedback(T))  # back again
    assert out.status.startswith("hold: device jumped")
    out = ctrl.step(0.003, state(0.003, [0.0, 0.0, 0.0]), feedback(T))
    assert out.status == STATUS_OK and out.t0 == 0.003


@pytest.mark.parametrize(
    ("R", "status"),
    [
        (np.full((3, 3), np.nan), HOLD_ROTATION),
        (2.0 * np.eye(3), HOLD_ROTATION),
        (-np.eye(3), HOLD_ROTATION),
    ],
)
def test_bad_rotation_holds(R, status) -> None:
    ctrl = MasterController()
    out = ctrl.step(0.0, state(0.0, np.zeros(3), R), feedback(pose(np.zeros(3))))
    assert out.status == status
    assert_still(out)


def test_bad_or_missing_feedback_holds() -> None:
    ctrl = MasterController(MasterConfig(frame="base"))
    out = ctrl.step(0.0, state(0.0, np.zeros(3)), None)
    assert out.status == HOLD_NO_FEEDBACK and np.isinf(out.feedback_age)
    assert_still(out)
    out = ctrl.step(0.1, state(0.1, np.zeros(3)), feedback(pose([np.nan, 0, 0]), age=0.2))
    assert out.status == HOLD_FEEDBACK_POSE and out.feedback_age == 0.2
    assert_still(out)
    q = np.zeros(10)
    q[2] = np.inf
    out = ctrl.step(0.2, state(0.2, np.zeros(3)), feedback(pose(np.zeros(3)), q))
    assert out.status == HOLD_FEEDBACK_Q
    assert_still(out)
    out = ctrl.step(float("nan"), state(0.3, np.zeros(3)), feedback(pose(np.zeros(3))))
    assert out.status == HOLD_TIME
    assert_still(out)


@pytest.mark.parametrize(
    ("table", "key", "text"),
    [
        ({"k1": 0.0}, "k1", "expected a number > 0, got 0.0"),
        ({"k3": -1.0}, "k3", "expected a number > 0, got -1.0"),
        ({"Km": -1.0}, "Km", "expected a number >= 0, got -1.0"),
        ({"velocity_window": 0}, "velocity_window", "expected at least 1 sample, got 0"),
        ({"frame": "tool"}, "frame", "expected one of ['ee', 'base', 'world'], got 'tool'"),
        ({"max_force": 0.0}, "max_force", "expected a number > 0, got 0.0"),
    ],
)
def test_bad_config(table, key, text) -> None:
    with pytest.raises(ConfigError) as e:
        from_dict(MasterConfig, table)
    assert str(e.value) == f"configuration '{key}': {text}"
    with pytest.raises(ConfigError):
        MasterController(MasterConfig(**table))


# ---------------------------------------------------------------- rotation vector


@settings(max_examples=200, deadline=None)
@given(
    axis=st.lists(st.floats(-1, 1), min_size=3, max_size=3).filter(lambda a: np.linalg.norm(a) > 1e-3),
    angle=st.one_of(st.floats(0.0, np.pi), st.floats(np.pi - 1e-6, np.pi), st.floats(0.0, 1e-7)),
)
def test_rotation_vector_matches_scipy(axis, angle) -> None:
    r = np.asarray(axis) / np.linalg.norm(axis) * angle
    R = Rotation.from_rotvec(r).as_matrix()
    got = rotation_vector(R)
    want = Rotation.from_matrix(R).as_rotvec()
    if angle > np.pi - 1e-5:  # r and -r are the same rotation at pi
        assert np.linalg.norm(got) == pytest.approx(np.linalg.norm(want), abs=1e-7)
        np.testing.assert_allclose(Rotation.from_rotvec(got).as_matrix(), R, atol=1e-9)
    else:
        np.testing.assert_allclose(got, want, atol=1e-10)
