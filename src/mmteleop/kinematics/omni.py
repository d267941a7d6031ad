"""Phantom Omni forward kinematics (thesis section 3.4.1, appendix B.3).

Frame: the global joystick frame of section 3.4.1, z from the base tower towards the pen
in its initial position, y up, x completing a right-handed frame; origin at the third
joint when the first link is horizontal. Angles [rad] as the thesis names them:
``J1, J2, J3`` the joint angles (J3 absolute, from a fixed axis, docs/thesis.md), ``J4, J5,
J6`` the gimbal angles. ``J2_0`` and ``J3_0`` are the initial angles of links 1 and 2
from the horizontal and the vertical.
"""

from __future__ import annotations

import numpy as np

from mmteleop.kinematics.mobile_manipulator import check_vector
from mmteleop.model import OmniParams, load_robot

_DEFAULT: OmniParams | None = None


def _default_params() -> OmniParams:
    global _DEFAULT  # cache of the packaged constants; immutable, so sharing is safe
    if _DEFAULT is None:
        _DEFAULT = load_robot().omni
    return _DEFAULT


def _rx(t: float) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ry(t: float) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _rz(t: float) -> np.ndarray:
    c, s = np.cos(t), np.sin(t)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def omni_position(angles: object, params: OmniParams | None = None) -> np.ndarray:
    """Pen position [m] in the joystick frame, (3.40). ``angles``: (6,) or (3,)."""
    p = params or _default_params()
    a = np.asarray(angles, dtype=float)
    j1, j2, j3 = a[0], a[1] + p.J2_0, a[2] + p.J3_0
    r = p.L1 * np.cos(j2) + p.L2 * np.sin(j3)
    return np.array(
        [
            -np.sin(j1) * r,
            p.L3 + p.L1 * np.sin(j2) - p.L2 * np.cos(j3),
            -p.L4 + np.cos(j1) * r,
        ]
    )


def omni_rotation(angles: object, params: OmniParams | None = None) -> np.ndarray:
    """Pen orientation (3, 3) in the joystick frame, (3.42) with the matrices of B.3.

    ``R = Rz(pi) Ry(J1) Rx(J3 + J3_0) Ry(-J4) Rx(pi + J5) Rz(-pi/2)``. B.3 prints the
    (3, 2) entry of R2 as 1; it is 0 (docs/thesis.md, reading 5), so R2 is the plain Ry(J1).
    J6 (pen roll) does not enter (3.42): the thesis uses it only as the reference of the
    last slave joint.
    """
    p = params or _default_params()
    a = np.asarray(angles, dtype=float)
    return _rz(np.pi) @ _ry(a[0]) @ _rx(a[2] + p.J3_0) @ _ry(-a[3]) @ _rx(np.pi + a[4]) @ _rz(-np.pi / 2.0)


def omni_pose(angles: object, params: OmniParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Pen pose from the six joint angles: ``(position [m] (3,), rotation (3, 3))``.

    Args:
        angles: ``[J1, J2, J3, J4, J5, J6]`` [rad], finite.
        params: Device constants; the packaged Phantom Omni by default.

    Raises:
        InvalidInputError: ``angles`` is not a finite array of shape (6,).
    """
    a = check_vector(angles, 6, "angles", "[J1, J2, J3, J4, J5, J6] in rad")
    return omni_position(a, params), omni_rotation(a, params)
