"""The Phantom Omni's pose against an independent model of the device (docs/testing.md).

The oracle (:mod:`omni_chain`) is a product of exponentials of the joint screws built
from the link lengths L1, L2, A, L3, the offsets J2_0, J3_0 and the joint axes of the
device's physical description, not from (3.40)/(3.42). A second, model-free check turns
each angle by a small step and asks about which axis the pen turned.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers import assert_close
from omni_chain import chain

from mmteleop.kinematics import omni_pose, omni_position, omni_rotation
from mmteleop.model import load_robot

P = load_robot().omni
GEOM = dict(L1=P.L1, L2=P.L2, A=P.A, L3=P.L3, J2_0=P.J2_0, J3_0=P.J3_0)


def random_angles(seed: int, n: int) -> np.ndarray:
    """Joint angles within +-1 rad, gimbal angles within +-2.5 rad (the device's ranges)."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(-1.0, 1.0, size=(n, 6))
    a[:, 3:] = rng.uniform(-2.5, 2.5, size=(n, 3))
    return a


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pose_equals_the_chain_of_joint_screws(seed: int) -> None:
    for a in random_angles(seed, 200):
        T = chain(a, **GEOM)
        p, R = omni_pose(a)
        assert_close(p, T["pen"][:3, 3], 1e-12, f"position at {a}")
        # (3.42) leaves out J6 (the thesis uses it only as the last slave joint's
        # reference): the chain without the J6 turn.
        T0 = chain(np.r_[a[:5], 0.0], **GEOM)
        assert_close(R, T0["pen"][:3, :3], 1e-12, f"rotation at {a}")
        # ... and J6 turns the pen about the pen frame's z: the z column is the same.
        assert_close(R[:, 2], T["pen"][:3, 2], 1e-12, f"pen axis at {a}")


def test_other_geometry_still_matches() -> None:
    """Not tuned on the packaged numbers: a device twice as long, other offsets."""
    import dataclasses

    other = dataclasses.replace(P, L1=0.2, L2=0.31, A=0.05, L3=0.04, J2_0=-0.3, J3_0=0.4)
    geom = dict(L1=0.2, L2=0.31, A=0.05, L3=0.04, J2_0=-0.3, J3_0=0.4)
    for a in random_angles(7, 50):
        T = chain(a, **geom)
        assert_close(omni_position(a, other), T["pen"][:3, 3], 1e-12, "position")
        T0 = chain(np.r_[a[:5], 0.0], **geom)
        assert_close(omni_rotation(a, other), T0["pen"][:3, :3], 1e-12, "rotation")


def _spatial_rate(a: np.ndarray, i: int, h: float = 1e-6) -> np.ndarray:
    """Angular velocity (world) of the pen frame per unit rate of angle ``i``."""
    e = np.zeros(6)
    e[i] = h
    dR = (omni_rotation(a + e) - omni_rotation(a - e)) / (2 * h)
    W = dR @ omni_rotation(a).T
    return np.array([W[2, 1], W[0, 2], W[1, 0]])


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


@pytest.mark.parametrize("seed", [3, 4])
def test_each_angle_turns_the_pen_about_its_own_axis(seed: int) -> None:
    """Finite differences of the product's rotation, axes from the geometry alone."""
    for a in random_angles(seed, 25):
        T = chain(a, **GEOM)
        shoulder, elbow, pen = T["shoulder"][:3, 3], T["elbow"][:3, 3], T["pen"][:3, 3]
        assert_close(np.linalg.norm(elbow - shoulder), P.L1, 1e-12, "link 1 length")
        assert_close(np.linalg.norm(pen - elbow), P.L2, 1e-12, "link 2 length")
        w = [_spatial_rate(a, i) for i in range(5)]
        # J1: about the vertical, positive towards -x (i.e. about -y)
        assert_close(w[0], [0.0, -1.0, 0.0], 1e-8, "J1 axis")
        # J2: J3 is absolute, so raising link 1 does not turn the pen
        assert_close(w[1], np.zeros(3), 1e-8, "J2 turns nothing")
        # J3: about the elbow's horizontal axis, perpendicular to the arm's plane
        plane_normal = _unit(np.cross(elbow - shoulder, pen - elbow))
        side = np.array([-np.cos(a[0]), 0.0, -np.sin(a[0])])  # -x turned by J1 about -y
        assert_close(abs(plane_normal @ side), 1.0, 1e-9, "arm plane")
        assert_close(w[2], side, 1e-8, "J3 axis")
        # J4: about link 2, right-handed about the direction from the gimbal to the elbow
        assert_close(w[3], _unit(elbow - pen), 1e-8, "J4 axis: link 2")
        # J5: about the yoke's cross axis: perpendicular to link 2 and to the pen
        pen_axis = omni_rotation(a)[:, 2]
        assert abs(w[4] @ (elbow - pen)) < 1e-8 and abs(w[4] @ pen_axis) < 1e-8
        assert_close(np.linalg.norm(w[4]), 1.0, 1e-8, "J5 unit rate")
        # its sense: J4 carries the cross axis (-x of link 2 at zero) round link 2
        R2 = T["gimbal"][:3, :3]
        c, s = np.cos(a[3]), np.sin(a[3])
        cross = R2 @ np.array([-c, 0.0, s])  # Rot(y, J4) applied to -x
        assert_close(w[4], cross, 1e-8, "J5 axis")


def test_gimbal_angles_do_not_move_the_pen_point() -> None:
    for a in random_angles(5, 20):
        for i in (3, 4, 5):
            e = np.zeros(6)
            e[i] = 0.3
            assert_close(omni_position(a + e), omni_position(a), 1e-15, f"J{i + 1} moved the point")
