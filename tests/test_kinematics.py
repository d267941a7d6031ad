"""Kinematics against independent routes: MuJoCo, finite differences, closed forms."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from conftest import random_configurations
from helpers import assert_close, central_difference

from mmteleop.errors import InvalidInputError, MMTeleopError
from mmteleop.kinematics import MEASURES, MobileManipulator, nonholonomic_M
from mmteleop.model.mjcf import mjcf_string


@pytest.fixture(scope="module")
def mj():
    model = mujoco.MjModel.from_xml_string(mjcf_string())
    return model, mujoco.MjData(model)


def test_mjcf_joint_order_matches_q(mm, mj):
    model, _ = mj
    names = [model.joint(i).name for i in range(model.njnt)]
    assert names == list(mm.model.joint_names)
    assert model.nq == model.nv == 10


def test_fk_of_every_frame_matches_mujoco(mm, mj):
    model, data = mj
    for q in random_configurations(mm, 200, seed=1):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        F = mm.frames(q)
        for i, name in enumerate(mm.frame_names):
            if mm.model.dh[i].type == "fixed":
                continue
            sid = model.site(name).id
            assert_close(data.site_xpos[sid], F[i][:3, 3], 1e-9, f"position of {name}")
            assert_close(data.site_xmat[sid].reshape(3, 3), F[i][:3, :3], 1e-9, f"rotation of {name}")
        for frame in ("flange", "ee"):
            sid = model.site(frame).id
            T = mm.fk(q, frame)
            assert_close(data.site_xpos[sid], T[:3, 3], 1e-9, f"{frame} position")
            assert_close(data.site_xmat[sid].reshape(3, 3), T[:3, :3], 1e-9, f"{frame} rotation")


@pytest.mark.parametrize("frame", ["flange", "arm_6", "ee"])
def test_jacobian_matches_mujoco(mm, mj, frame):
    model, data = mj
    jp = np.zeros((3, model.nv))
    jr = np.zeros((3, model.nv))
    for q in random_configurations(mm, 200, seed=2):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        mujoco.mj_jacSite(model, data, jp, jr, model.site(frame).id)
        assert_close(mm.jacobian(q, frame), np.vstack([jp, jr]), 1e-9, f"J of {frame}")


def _rotvec_of(R: np.ndarray) -> np.ndarray:
    angle = np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))
    if angle < 1e-12:
        return np.zeros(3)
    return angle / (2 * np.sin(angle)) * np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])


def test_jacobian_matches_finite_differences_of_fk(mm):
    for q in random_configurations(mm, 50, seed=3):
        T0 = mm.fk(q)
        Jv = central_difference(lambda x: mm.fk(x)[:3, 3], q)
        # angular: omega such that R(q + dq) = exp([omega]) R(q), world frame
        Jw = central_difference(lambda x, R0=T0[:3, :3]: _rotvec_of(mm.fk(x)[:3, :3] @ R0.T), q)
        assert_close(mm.jacobian(q)[:3], Jv, 1e-7, "linear part")
        assert_close(mm.jacobian(q)[3:], Jw, 1e-7, "angular part")


def test_hessian_matches_finite_differences_of_jacobian(mm):
    for q in random_configurations(mm, 30, seed=4):
        fd = central_difference(lambda x: mm.jacobian(x), q)  # (6, 10, 10) last = k
        assert_close(mm.hessian(q), np.moveaxis(fd, -1, 0), 1e-7, "dJ/dq")


def test_jbar_is_J_times_M_and_fixed_base_zeroes_base_columns(mm):
    for q in random_configurations(mm, 20, seed=5):
        J = mm.jacobian(q)
        M = mm.M(q)
        assert_close(mm.jbar(q, base_moving=True), J @ M, 1e-12, "Jbar")
        fixed = mm.jbar(q, base_moving=False)
        assert_close(fixed[:, :2], np.zeros((6, 2)), 0.0, "base columns")
        assert_close(fixed[:, 2:], (J @ M)[:, 2:], 1e-12, "arm columns")
        # the moving-base twist equals the twist of q_dot = M u: (3.57)
        u = np.random.default_rng(0).normal(size=9)
        assert_close(mm.jbar(q, True) @ u, J @ (M @ u), 1e-12, "Jbar u")


def test_M_satisfies_the_nonholonomic_constraint_for_every_u():
    rng = np.random.default_rng(6)
    for _ in range(500):
        phi = rng.uniform(-10, 10)
        u = rng.normal(scale=3.0, size=9)
        qd = nonholonomic_M(phi) @ u
        # (3.47): x_dot sin(phi) - y_dot cos(phi) = 0
        assert abs(qd[0] * np.sin(phi) - qd[1] * np.cos(phi)) < 1e-12
        assert np.isclose(np.hypot(qd[0], qd[1]), abs(u[0]))
        assert qd[2] == u[1]
        assert np.array_equal(qd[3:], u[2:])


@pytest.mark.parametrize("measure", MEASURES)
@pytest.mark.parametrize("base_moving", [False, True])
def test_manipulability_gradient_matches_finite_differences(mm, measure, base_moving):
    for q in random_configurations(mm, 25, seed=7):
        g = mm.manipulability_gradient(q, measure, base_moving=base_moving)
        fd = central_difference(lambda x: mm.manipulability(x, measure, base_moving=base_moving), q)
        scale = max(1.0, np.abs(fd).max())
        assert_close(g / scale, fd / scale, 1e-6, f"gradient of {measure}")


def test_manipulability_closed_forms(mm):
    q = mm.q_home
    Ja = mm.jacobian(q)[:, 3:]
    s = np.linalg.svd(Ja, compute_uv=False)
    assert np.isclose(mm.manipulability(q, "w"), np.sqrt(np.linalg.det(Ja @ Ja.T)), rtol=1e-10)
    assert np.isclose(mm.manipulability(q, "w2"), s[-1] / s[0], rtol=1e-12)
    assert np.isclose(mm.manipulability(q, "P_a"), abs(q[6]) / (2 * np.pi) * np.prod(s), rtol=1e-12)
    sb = np.linalg.svd(mm.jbar(q, True), compute_uv=False)
    assert np.isclose(mm.manipulability(q, "P_ba"), np.sqrt(1 - sb[-1] ** 2 / sb[0] ** 2), rtol=1e-12)
    pa = mm.manipulability(q, "P_a")
    pb = mm.manipulability(q, "P_ba")
    assert np.isclose(mm.manipulability(q, "P", base_moving=True, c_alpha=0.3), 0.3 * pb + 0.7 * pa)
    assert mm.manipulability(q, "P", base_moving=False) == pa  # alpha = 0 while fixed (4.9)


def test_arm_straight_up_is_singular(mm):
    q = np.zeros(10)
    assert mm.manipulability(q, "w") < 1e-12
    assert mm.manipulability(q, "P_a") == 0.0


def test_base_motion_moves_flange_rigidly(mm):
    q = mm.q_home.copy()
    T0 = mm.fk(q)
    q2 = q.copy()
    q2[:3] = (1.5, -2.0, np.pi / 2)
    T = mm.fk(q2)
    Rz = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])
    assert_close(T[:3, 3], Rz @ T0[:3, 3] + [1.5, -2.0, 0.0], 1e-12, "translated + turned")
    assert_close(T[:3, :3], Rz @ T0[:3, :3], 1e-12, "turned")


MSG_Q = "argument 'q': expected a finite array of shape (10,) [x, y, phi, qa1..qa7] in [m, m, rad, rad...]"


@pytest.mark.parametrize(
    ("q", "got"),
    [
        (np.zeros(9), "shape (9,)"),
        (np.zeros((2, 10)), "shape (2, 10)"),
        (np.r_[np.zeros(9), np.nan], "nan at index 9"),
        (np.r_[np.inf, np.zeros(9)], "inf at index 0"),
        ("abc", "'abc'"),
    ],
)
def test_bad_q_is_refused_with_a_clear_message(mm, q, got):
    for call in (mm.fk, mm.frames, mm.jacobian, lambda x: mm.jbar(x, True), mm.manipulability):
        with pytest.raises(InvalidInputError) as e:
            call(q)
        assert str(e.value) == f"{MSG_Q}; got {got}"
        assert isinstance(e.value, MMTeleopError)


def test_unknown_measure_and_frame_are_refused(mm):
    with pytest.raises(InvalidInputError, match=r"argument 'measure': expected one of \['w', 'w2'"):
        mm.manipulability(mm.q_home, "w7")
    with pytest.raises(InvalidInputError, match="argument 'frame': expected one of"):
        mm.fk(mm.q_home, "hand")


def test_ee_frame_is_world_aligned_at_home(mm):
    # robot.toml [ee]: the flange turned so its axes point like the world's at home
    R = mm.fk(mm.q_home, "ee")[:3, :3]
    assert np.degrees(np.arccos((np.trace(R) - 1) / 2)) < 3.0


def test_public_surface():
    mm = MobileManipulator.default()
    assert mm.fk(mm.q_home).shape == (4, 4)
    assert mm.jacobian(mm.q_home).shape == (6, 10)
    assert mm.jbar(mm.q_home, base_moving=False).shape == (6, 9)
    assert mm.manipulability_gradient(mm.q_home).shape == (10,)
