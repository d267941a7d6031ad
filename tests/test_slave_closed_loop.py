"""Closed-loop properties of the slave controller on a kinematic integrator.

The integrator is the smallest plant there is: ``q <- q + M(q) u dt`` (3.56), so any
failure here is the controller's.
"""

import numpy as np
import pytest

from mmteleop.control.slave import SlaveConfig, SlaveController, next_base_moving
from mmteleop.kinematics import MobileManipulator, nonholonomic_M

MM = MobileManipulator.default()
LO, HI = MM.q_lower[3:], MM.q_upper[3:]
METHODS = ("smooth", "thesis")


def integrate(q: np.ndarray, u: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
    qdot = nonholonomic_M(q[2]) @ u
    return q + qdot * dt, qdot


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("seed", [0, 1])
def test_random_walk_never_passes_a_limit(method: str, seed: int) -> None:
    """10 000 steps of random, often infeasible twists: limits always hold."""
    rng = np.random.default_rng(seed)
    ctrl = SlaveController(SlaveConfig(ee_frame="flange", method=method))
    vmax = ctrl.velocity_limits
    q = MM.q_home.copy()
    dt = 0.01
    tw = np.zeros(6)
    touched = np.zeros(7, dtype=bool)
    for k in range(10_000):
        if k % 100 == 0:  # a new operator command every second, sometimes huge
            tw = rng.normal(size=6) * rng.choice([0.05, 0.3, 2.0]) * (rng.random() > 0.1)
        cmd = ctrl.step(q, tw, dt)
        assert np.all(np.abs(cmd.u) <= vmax * (1 + 1e-12))
        phi = q[2]
        q, qdot = integrate(q, cmd.u, dt)
        # nonholonomic constraint (3.47) at the phi of the step: no sideways motion
        assert abs(qdot[0] * np.sin(phi) - qdot[1] * np.cos(phi)) < 1e-12
        assert np.all(q[3:] <= HI) and np.all(q[3:] >= LO), f"step {k}: {q[3:]}"
        touched |= np.minimum(HI - q[3:], q[3:] - LO) < 0.05
    assert touched.sum() >= 2  # the walk really went to the limits


def stretch_and_roll(method: str, T: float = 20.0, dt: float = 0.01, reverse_at: float = np.inf, **kw):  # type: ignore[no-untyped-def]  # noqa: E501
    """Forward 0.1 m/s (world x) and roll 0.2 rad/s about the joint-7 axis.

    The forward motion stretches the arm until the base must move; the roll drives the
    flange joint qa7 into its limit zone after about 15 s, where the others must take
    over: the limit task's behaviour at the zone boundary shows. From ``reverse_at`` [s]
    on the end effector moves back at 0.1 m/s, which folds the arm again.
    """
    ctrl = SlaveController(SlaveConfig(ee_frame="flange", method=method, **kw))
    q = MM.q_home.copy()
    log = {
        "pa": [],
        "moving": [],
        "active": [],
        "residual": [],
        "switched": [],
        "pa_rule": [],
        "ee": [],
        "ref": [],
    }
    ref = MM.fk(q)[:3, 3].copy()
    for k in range(int(T / dt)):
        F = MM.frames(q)
        R, axis = F[-1][:3, :3], F[-2][:3, 2]
        v = np.array([0.1 if k * dt < reverse_at else -0.1, 0.0, 0.0])
        tw = np.r_[R.T @ v, R.T @ (0.2 * axis)]
        cmd = ctrl.step(q, tw, dt)
        log["pa"].append(cmd.manipulability)
        log["moving"].append(cmd.base_moving)
        log["active"].append(cmd.active_limits)
        log["residual"].append(cmd.diagnostics["residual"])
        log["switched"].append(cmd.diagnostics["switched"])
        log["pa_rule"].append(cmd.diagnostics["pa_rule"])
        q, _ = integrate(q, cmd.u, dt)
        ref = ref + v * dt
        log["ee"].append(MM.fk(q)[:3, 3])
        log["ref"].append(ref.copy())
    return ctrl.config, {k: np.array(v, dtype=object if k == "active" else float) for k, v in log.items()}


def active_set_changes(active: np.ndarray) -> int:
    return sum(1 for a, b in zip(active[:-1], active[1:], strict=True) if a != b)


def test_manipulability_kept_and_smooth_chatters_less() -> None:
    """Thesis Fig. 7.5: P_a stays at the threshold once the base has moved (no
    acceleration limits, like the thesis); the smooth limit task does not chatter."""
    runs = {m: stretch_and_roll(m, limit_acceleration=False) for m in METHODS}
    changes = {}
    for m, (cfg, log) in runs.items():
        moving = log["moving"].astype(bool)
        assert moving.any()
        first = int(np.argmax(moving))
        assert 0.5 < first * 0.01 < 3.0  # the stretch does release the base
        # after the release P_a never sinks more than one period's worth below delta_l
        assert log["pa"][first:].min() > 0.98 * cfg.delta_l
        assert log["pa"][-1] > cfg.delta_l
        changes[m] = active_set_changes(log["active"])
    assert changes["smooth"] <= 2
    assert changes["thesis"] > 20 * changes["smooth"]
    # and the smooth method keeps tracking while a joint sits in its limit zone
    assert runs["smooth"][1]["residual"].max() < 1e-9
    # (4.4) as printed misses the twist while a limit is active; the default strict
    # hierarchy (2.26) lets the other joints make up for most of it (docs/slave.md)
    printed = stretch_and_roll("thesis", limit_acceleration=False, thesis_hierarchy="printed")[1]
    assert printed["residual"].max() > 0.1
    assert runs["thesis"][1]["residual"].max() < 0.5 * printed["residual"].max()


@pytest.mark.parametrize("method", METHODS)
def test_manipulability_recovers_with_acceleration_limits(method: str) -> None:
    """With the 0.8 rad/s^2 arm limit the arm cannot stop stretching at once: P_a dips
    below delta_l after each release, and recovers above it within 3 s."""
    cfg, log = stretch_and_roll(method)
    pa, moving = log["pa"], log["moving"].astype(bool)
    first = int(np.argmax(moving))
    assert pa[first:].min() > 0.7 * cfg.delta_l
    below = pa < cfg.delta_l
    run = 0
    for b in below[first:]:
        run = run + 1 if b else 0
        assert run * 0.01 < 3.0


@pytest.mark.parametrize("method", METHODS)
def test_base_rule_switches_exactly_at_the_thresholds(method: str) -> None:
    """The rule of 6.3.2 on the P_a it was given: P_a itself (thesis), or the smooth
    method's forecast, which is never above P_a (it only releases the base earlier).
    The reach reverses at 6 s: the smooth method keeps its base moving while the arm is
    stretched, and the folding arm fixes it again."""
    cfg, log = stretch_and_roll(method, T=12.0, reverse_at=6.0)
    moving = log["moving"].astype(bool)
    if method == "thesis":
        np.testing.assert_array_equal(log["pa_rule"], log["pa"])
    else:
        assert np.all(log["pa_rule"] <= log["pa"])
        assert np.any(log["pa_rule"] < log["pa"])
    prev = False
    for pa, m, sw in zip(log["pa_rule"], moving, log["switched"], strict=True):
        assert m == next_base_moving(prev, pa, cfg.delta_l, cfg.delta_h)
        assert sw == float(m != prev)
        prev = m
    toggles = np.nonzero(np.diff(moving.astype(int)))[0]
    assert len(toggles) >= 2  # released and fixed again
    assert np.all(np.diff(toggles) > 1)  # never twice within one period, nor in two


@pytest.mark.parametrize("method", METHODS)
def test_reach_limit_moves_the_base_and_tracking_continues(method: str) -> None:
    dt = 0.01
    ctrl = SlaveController(SlaveConfig(ee_frame="flange", method=method, limit_acceleration=False))
    q = MM.q_home.copy()
    p0 = MM.fk(q)[:3, 3].copy()
    v = np.array([0.15, 0.0, 0.0])
    T = 8.0
    for _ in range(int(T / dt)):
        R = MM.fk(q)[:3, :3]
        cmd = ctrl.step(q, np.r_[R.T @ v, 0.0, 0.0, 0.0], dt)
        q, _ = integrate(q, cmd.u, dt)
    assert np.hypot(q[0], q[1]) > 0.5  # the base carried the end effector
    # 1.2 m of end-effector travel, far beyond the fixed-base reach, tracked to 1 mm
    np.testing.assert_allclose(MM.fk(q)[:3, 3], p0 + v * T, atol=1e-3)
    assert MM.manipulability(q, "P_a") > 0.9 * ctrl.config.delta_l


@pytest.mark.parametrize("method", METHODS)
def test_reach_limit_with_acceleration_limits_keeps_tracking(method: str) -> None:
    """Defaults: the acceleration ramps at the start and at each release cost a few
    centimetres of lag (5.9 cm of it in the first second, from rest), after which the
    end effector moves with the command."""
    dt = 0.01
    ctrl = SlaveController(SlaveConfig(ee_frame="flange", method=method))
    q = MM.q_home.copy()
    p0 = MM.fk(q)[:3, 3].copy()
    v = np.array([0.15, 0.0, 0.0])
    err = []
    for k in range(800):
        R = MM.fk(q)[:3, :3]
        cmd = ctrl.step(q, np.r_[R.T @ v, 0.0, 0.0, 0.0], dt)
        q, _ = integrate(q, cmd.u, dt)
        err.append(MM.fk(q)[:3, 3] - (p0 + v * (k + 1) * dt))
    err_a = np.array(err)
    assert cmd.base_moving and np.hypot(q[0], q[1]) > 0.5
    assert np.max(np.abs(err_a)) < 0.1  # lag [m]
    if method == "smooth":  # from 4 s on no further lag; the thesis' base keeps toggling
        assert np.max(np.abs(err_a[-1] - err_a[400])) < 1e-3
