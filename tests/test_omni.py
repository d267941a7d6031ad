"""Phantom Omni forward kinematics (3.40)-(3.42) against the thesis' stated poses.

The pose at random angles is checked against an independent chain of joint screws in
test_oracle_omni.py (docs/testing.md)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from helpers import assert_close
from omni_chain import chain

from mmteleop.errors import InvalidInputError
from mmteleop.kinematics import omni_pose
from mmteleop.model import load_robot

P = load_robot().omni


def test_pen_at_geometric_zero_is_where_section_3_4_1_says():
    # "In the initial position the angles J1, J2, J3 are (0, 0, 0), and the position is
    # (0, L3 - L2, -L4 + L1)": true of the geometric angles, i.e. with the offsets J2_0,
    # J3_0 taken out (link 1 horizontal, link 2 vertical).
    expected = [0.0, P.L3 - P.L2, -P.L4 + P.L1]
    no_offsets = dataclasses.replace(P, J2_0=0.0, J3_0=0.0)
    assert_close(omni_pose(np.zeros(6), no_offsets)[0], expected, 1e-15, "no offsets")
    angles = np.array([0.0, -P.J2_0, -P.J3_0, 0.0, 0.0, 0.0])
    assert_close(omni_pose(angles)[0], expected, 1e-15, "device angles cancelling the offsets")


def test_position_with_offsets_is_the_chain_of_joint_screws():
    # At device zero the links sit at J2_0 above horizontal and J3_0 from vertical: the
    # independent chain of tests/omni_chain.py (not (3.40) retyped) puts the pen there.
    p, R = omni_pose(np.zeros(6))
    T = chain(np.zeros(6), L1=P.L1, L2=P.L2, A=P.A, L3=P.L3, J2_0=P.J2_0, J3_0=P.J3_0)
    assert_close(p, T["pen"][:3, 3], 1e-15, "p")
    assert_close(R, T["pen"][:3, :3], 1e-15, "R")


def test_base_rotation_j1_turns_about_vertical_axis():
    p0, _ = omni_pose(np.zeros(6))
    p1, _ = omni_pose([0.4, 0, 0, 0, 0, 0])
    # J1 rotates the arm about y through (0, *, -L4): horizontal distance to that axis kept
    d0 = np.hypot(p0[0], p0[2] + P.L4)
    d1 = np.hypot(p1[0], p1[2] + P.L4)
    assert np.isclose(d0, d1) and np.isclose(p0[1], p1[1])
    assert p1[0] < 0  # x = -sin(J1) r


def test_rotations_are_orthonormal_over_random_angles():
    rng = np.random.default_rng(0)
    for a in rng.uniform(-np.pi, np.pi, size=(500, 6)):
        _, R = omni_pose(a)
        assert_close(R.T @ R, np.eye(3), 1e-12, "R^T R")
        assert np.isclose(np.linalg.det(R), 1.0, atol=1e-12)


def test_rotation_at_zero_is_the_product_of_b3_matrices():
    _, R = omni_pose(np.zeros(6))
    c, s = np.cos(P.J3_0), np.sin(P.J3_0)
    R1 = np.diag([-1.0, -1.0, 1.0])
    R3 = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    R5 = np.array([[1, 0, 0], [0, -1, 0], [0, 0, -1.0]])
    R6 = np.array([[0, 1, 0], [-1, 0, 0], [0, 0, 1.0]])
    assert_close(R, R1 @ R3 @ R5 @ R6, 1e-15, "B.3 at zero (R2 = R4 = I)")


def test_j6_does_not_change_the_pen_frame():
    a = np.array([0.3, 0.2, -0.1, 0.5, -0.4, 0.0])
    b = a.copy()
    b[5] = 1.3
    assert_close(omni_pose(a)[1], omni_pose(b)[1], 0.0, "J6 ignored by (3.42)")


def test_bad_angles_are_refused():
    with pytest.raises(
        InvalidInputError, match=r"argument 'angles': expected a finite array of shape \(6,\)"
    ):
        omni_pose(np.zeros(5))
    with pytest.raises(InvalidInputError, match="got nan at index 2"):
        omni_pose([0, 0, np.nan, 0, 0, 0])
