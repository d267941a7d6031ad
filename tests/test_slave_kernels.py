"""The compiled pieces of the slave step against independent routes.

MobileManipulator (the shared DH kernels and its exact gradients), numpy's pinv, and
central finite differences.
"""

import numpy as np
import pytest

from mmteleop.control.slave import _geometry as G
from mmteleop.control.slave import _linalg as L
from mmteleop.control.slave import limits as LIM
from mmteleop.control.slave.base_rule import alpha_of, next_base_moving
from mmteleop.kinematics import MobileManipulator

MM = MobileManipulator.default()
DH = np.array([[r.a, r.alpha, r.d, r.theta] for r in MM.model.dh])


def random_q(rng: np.random.Generator) -> np.ndarray:
    q = MM.q_home.copy()
    q[:3] = rng.uniform([-2, -2, -np.pi], [2, 2, np.pi])
    q[3:] = rng.uniform(MM.q_lower[3:], MM.q_upper[3:])
    return q


def geometry(q: np.ndarray, frame: str = "flange") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    J = np.empty((6, 10))
    R = np.empty((3, 3))
    p = np.empty(3)
    G.ee_jacobian(q, DH, MM._jtype, MM._qidx, MM.frame_row(frame), J, R, p)
    return J, R, p


@pytest.mark.parametrize("frame", ["flange", "arm_6"])
def test_fused_jacobian_matches_mobile_manipulator(frame: str) -> None:
    rng = np.random.default_rng(1)
    for _ in range(50):
        q = random_q(rng)
        J, R, p = geometry(q, frame)
        T = MM.fk(q, frame)
        np.testing.assert_allclose(J, MM.jacobian(q, frame), atol=1e-12)
        np.testing.assert_allclose(R, T[:3, :3], atol=1e-12)
        np.testing.assert_allclose(p, T[:3, 3], atol=1e-12)


def test_jbar_matches_mobile_manipulator() -> None:
    rng = np.random.default_rng(2)
    for _ in range(20):
        q = random_q(rng)
        J, _, _ = geometry(q)
        for moving in (False, True):
            Jb = np.empty((6, 9))
            G.jbar_of(J, q[2], moving, Jb)
            np.testing.assert_allclose(Jb, MM.jbar(q, moving), atol=1e-12)


def test_pa_gradient_matches_exact_gradient_of_kinematics() -> None:
    rng = np.random.default_rng(3)
    colq = np.arange(3, 10)
    for _ in range(30):
        q = random_q(rng)
        J, _, _ = geometry(q)
        U, s, Vt = np.linalg.svd(J[:, 3:], full_matrices=False)
        ds = G.sv_gradient(J, U, s, Vt, colq)
        pa, g = G.pa_and_gradient(q, s, ds)
        ref, gref = MM.manipulability_and_gradient(q, "P_a")
        assert pa == pytest.approx(ref, rel=1e-10, abs=1e-15)
        np.testing.assert_allclose(g, gref[3:], atol=1e-10)
        np.testing.assert_allclose(gref[:3], 0.0, atol=1e-10)  # base invariance


def test_whole_body_gradients_match_finite_differences() -> None:
    rng = np.random.default_rng(4)
    colq = np.array([-1, 2, 3, 4, 5, 6, 7, 8, 9])
    h = 1e-6
    for _ in range(10):
        q = random_q(rng)
        J, _, _ = geometry(q)
        U, s, Vt = np.linalg.svd(MM.jbar(q, True), full_matrices=False)
        ds = G.sv_gradient(J, U, s, Vt, colq)
        r, gr = G.ratio_and_gradient(s, ds)
        w5, g5 = G.w5_and_gradient(s, ds)
        assert r == pytest.approx(MM.manipulability(q, "w2", base_moving=True), rel=1e-10)
        assert w5 == pytest.approx(MM.manipulability(q, "P_ba"), rel=1e-10)
        fd = np.empty(7)
        for k in range(7):
            dq = np.zeros(10)
            dq[3 + k] = h
            fd[k] = (
                MM.manipulability(q + dq, "w2", base_moving=True)
                - MM.manipulability(q - dq, "w2", base_moving=True)
            ) / (2 * h)
        np.testing.assert_allclose(gr, fd, atol=1e-6)
        np.testing.assert_allclose(g5, MM.manipulability_gradient(q, "P_ba")[3:], atol=1e-9)


def _svd_inputs(rng: np.random.Generator) -> list[np.ndarray]:
    out = []
    for i in range(400):
        n = (7, 9)[i % 2]
        A = rng.standard_normal((6, n)) * rng.uniform(1e-3, 3.0)
        if i % 5 == 0:
            A[:, :2] = 0.0  # Jbar with the base columns zeroed
        if i % 7 == 0:
            A[5] = A[4] * (1 + 1e-10)  # near rank deficiency
        if i % 11 == 0:
            A[:, 6:] = 0.0
            A[:, :6] = np.linalg.qr(rng.standard_normal((6, 6)))[0]  # six equal singular values
        out.append(A)
    rng_q = np.random.default_rng(5)
    for _ in range(100):  # the arm Jacobians the slave really decomposes
        J, _, _ = geometry(random_q(rng_q), "ee")
        out.append(np.ascontiguousarray(J[:, 3:]))
    return out


def test_jacobi_svd_matches_lapack_and_is_a_decomposition() -> None:
    for A in _svd_inputs(np.random.default_rng(11)):
        U, s, Vt = L.svd(A)
        ref = np.linalg.svd(A, compute_uv=False)
        scale = ref[0]
        np.testing.assert_allclose(s, ref, rtol=0, atol=1e-13 * scale)
        assert np.all(np.diff(s) <= 0.0)  # decreasing, as LAPACK
        np.testing.assert_allclose(U @ np.diag(s) @ Vt, A, rtol=0, atol=1e-13 * scale)
        np.testing.assert_allclose(U.T @ U, np.eye(6), atol=1e-13)
        keep = s > 1e-9 * scale
        np.testing.assert_allclose(Vt[keep] @ Vt[keep].T, np.eye(int(keep.sum())), atol=1e-9)


def test_solve_with_null_is_pinv_and_projector() -> None:
    rng = np.random.default_rng(5)
    for _ in range(20):
        A = rng.normal(size=(6, 9))
        xi, z = rng.normal(size=6), rng.normal(size=9)
        U, s, Vt = np.linalg.svd(A, full_matrices=False)
        out = np.empty(9)
        rank = L.solve_with_null(U, s, Vt, xi, z, 0.0, 1e-7, out)
        Ap = np.linalg.pinv(A)
        assert rank == 6
        np.testing.assert_allclose(out, Ap @ xi + (np.eye(9) - Ap @ A) @ z, atol=1e-10)
        lam2 = 0.3
        L.solve_with_null(U, s, Vt, xi, np.zeros(9), lam2, 1e-7, out)
        dls = A.T @ np.linalg.solve(A @ A.T + lam2 * np.eye(6), xi)
        np.testing.assert_allclose(out, dls, atol=1e-10)


def test_rank_tolerance_drops_tiny_singular_values() -> None:
    A = np.zeros((6, 9))
    A[:5, :5] = np.eye(5)
    A[5, 5] = 1e-9  # below 1.19e-7 * 9 * 1
    U, s, Vt = np.linalg.svd(A, full_matrices=False)
    out = np.empty(9)
    rank = L.solve_with_null(U, s, Vt, np.ones(6), np.zeros(9), 0.0, float(np.finfo(np.float32).eps), out)
    assert rank == 5
    assert out[5] == 0.0  # no 1e9 gain through the dropped direction


def test_damping_is_zero_above_sigma0_and_grows_below() -> None:
    assert L.damping_squared(0.06, 0.05, 0.05) == 0.0
    assert L.damping_squared(0.05, 0.05, 0.05) == 0.0
    vals = [L.damping_squared(s, 0.05, 0.05) for s in (0.04, 0.02, 0.0)]
    assert vals[0] < vals[1] < vals[2] == pytest.approx(0.05**2)


def test_base_rule_thresholds_are_strict_with_hysteresis() -> None:
    dl, dh = 0.0156, 0.0182
    assert next_base_moving(False, dl, dl, dh) is False
    assert next_base_moving(False, np.nextafter(dl, 0.0), dl, dh) is True
    assert next_base_moving(True, dh, dl, dh) is True
    assert next_base_moving(True, np.nextafter(dh, 1.0), dl, dh) is False
    for p in np.linspace(dl, dh, 7):  # inside the band the state holds
        assert next_base_moving(False, p, dl, dh) is False
        assert next_base_moving(True, p, dl, dh) is True
    assert alpha_of(True, 0.5) == 0.5 and alpha_of(False, 0.5) == 0.0


def test_velocity_scale_keeps_direction() -> None:
    vmax = np.array([1.2, 1.396] + [2.0] * 7)
    u = np.array([3.0, 0.1, 4.0, -1.0, 0, 0, 0, 0, 0.5])
    u0 = u.copy()
    s = LIM.velocity_scale(u, vmax)
    assert s == pytest.approx(0.4)
    np.testing.assert_allclose(u, 0.4 * u0)
    assert np.all(np.abs(u) <= vmax + 1e-15)


def test_acceleration_step_bounds_every_change() -> None:
    amax = np.array([1.0, 1.745] + [0.8] * 7)
    rng = np.random.default_rng(6)
    for _ in range(100):
        u_prev, u = rng.normal(size=9), rng.normal(size=9)
        target = u.copy()
        LIM.acceleration_step(u, u_prev, amax, 0.01)
        assert np.all(np.abs(u - u_prev) <= amax * 0.01 * (1 + 1e-12))
        d, dt_ = u - u_prev, target - u_prev  # same direction as the wanted change
        assert np.dot(d, dt_) == pytest.approx(np.linalg.norm(d) * np.linalg.norm(dt_))


def test_position_guard_without_braking_never_crosses_and_recovers() -> None:
    vmax = np.array([1.2, 1.396] + [2.0] * 7)
    lo, hi = MM.q_lower[3:].copy(), MM.q_upper[3:].copy()
    q = MM.q_home.copy()
    q[4] = hi[1] - 1e-4  # just inside
    q[6] = lo[3] - 0.05  # outside, below
    u = np.full(9, 2.0)
    u[5] = -2.0
    LIM.position_guard(u, np.zeros(9), q, lo, hi, vmax, np.full(9, 0.8), 0.01, False)
    assert q[4] + u[3] * 0.01 < hi[1]
    assert u[5] > 0.0  # moves back up


@pytest.mark.parametrize("dt", [0.001, 0.01])
def test_braking_speed_is_the_discrete_stop_that_ends_at_the_limit(dt: float) -> None:
    a = 0.8
    for d in (1e-6, 1e-3, 0.05, 2.0):
        s = LIM.braking_speed(d, a, dt)
        assert s * s == pytest.approx(max(2 * a * (d - s * dt - a * dt * dt), 0.0), rel=1e-12, abs=1e-18)
        # one period at s, then a dt less each period: the joint stops before the limit
        u, covered = s, 0.0
        while u > 0:
            covered += u * dt
            u = max(u - a * dt, 0.0)
        assert covered <= d * (1 + 1e-12)
        # following the bound, it shrinks by no more than a dt per period, and the
        # joint does not pass the limit (but for rounding, as d goes to 0)
        for _ in range(1000):
            d1 = d - s * dt
            s1 = LIM.braking_speed(d1, a, dt)
            assert d1 > -1e-15 and s1 >= s - a * dt * (1 + 1e-9)
            d, s = d1, s1


@pytest.mark.parametrize("dt", [0.002, 0.01])
def test_position_guard_stops_a_joint_at_full_speed_before_its_limit(dt: float) -> None:
    """A ramping plant (the new command reached within the period, at a_max) drives qa4
    at its limit at full speed: the guard alone stops it before the limit, each change
    within a_max dt, and lets it sit close to the limit."""
    vmax, amax = np.array([1.2, 1.396] + [2.0] * 7), np.array([1.0, 1.745] + [0.8] * 7)
    lo, hi = MM.q_lower[3:].copy(), MM.q_upper[3:].copy()
    q = MM.q_home.copy()
    u_prev = np.zeros(9)
    worst = -1.0
    for _ in range(int(8.0 / dt)):
        u = np.zeros(9)
        u[5] = 2.0  # the method's wish: full speed into the upper limit
        LIM.acceleration_step(u, u_prev, amax, dt)
        LIM.position_guard(u, u_prev, q, lo, hi, vmax, amax, dt, True)
        assert np.all(np.abs(u - u_prev) <= amax * dt * (1 + 1e-9))
        q[6] += 0.5 * (u[5] + u_prev[5]) * dt
        worst = max(worst, q[6] - hi[3])
        u_prev = u
    assert -1e-3 < hi[3] - q[6]
    assert worst <= 0
