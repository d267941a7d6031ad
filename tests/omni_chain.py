"""An independent model of the Phantom Omni: a chain of 4x4 transforms from its geometry.

Not (3.40)/(3.42) retyped: the pen pose is the product of exponentials of the device's
joint screws (axis and a point on it, all at the zero pose), times the pen frame at the
zero pose. Every number is the device's physical description (docs/testing.md):

- zero pose: link 1 (shoulder to elbow, ``L1``) horizontal towards the operator (+z),
  link 2 (elbow to gimbal, ``L2``) hanging straight down (-y), the shoulder at
  ``(0, L3, -L4)`` in the joystick frame (x right, y up, z towards the operator);
- J1 turns the arm about the vertical line through the shoulder, positive towards -x;
- J2 (link 1, from the horizontal, plus ``J2_0``) and J3 (link 2, an absolute angle from
  the vertical, plus ``J3_0``) turn about horizontal axes perpendicular to the arm's
  plane, positive raising link 1 and swinging the gimbal towards the operator; J3 being
  absolute, the elbow's own turn is ``J3~ - J2~``;
- J4 turns the gimbal about link 2's long axis (positive: right-handed about the axis
  from the gimbal up to the elbow), J5 about the yoke's cross axis, J6 about the pen.

The senses of J4 and J5 are the device driver's conventions (OpenHaptics'
``HD_CURRENT_GIMBAL_ANGLES``); see docs/testing.md for where they come from.
"""

from __future__ import annotations

import numpy as np


def _skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def screw_exp(axis: np.ndarray, point: np.ndarray, angle: float) -> np.ndarray:
    """4x4 rigid motion turning by ``angle`` [rad] about the line ``point + s * axis``."""
    w = np.asarray(axis, dtype=float)
    w = w / np.linalg.norm(w)
    K = _skew(w)
    R = np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)  # Rodrigues
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(point, dtype=float) - R @ np.asarray(point, dtype=float)
    return T


#: The pen frame at the zero pose (a naming convention, the thesis' choice): its z along
#: the pen towards the base tower (-z), its x down (-y), its y = z cross x (-x).
PEN_AT_ZERO = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def chain(angles: np.ndarray, L1: float, L2: float, A: float, L3: float, J2_0: float, J3_0: float):
    """Joint frames of the Omni at ``angles`` (6,) [rad]: a dict of 4x4 transforms.

    Keys: ``shoulder``, ``elbow``, ``gimbal`` (the pen point, its orientation link 2's
    at the zero pose carried along), ``pen`` (the pen frame).
    """
    j1, j2, j3, j4, j5, j6 = np.asarray(angles, dtype=float)
    L4 = L1 + A
    shoulder = np.array([0.0, L3, -L4])
    elbow = shoulder + np.array([0.0, 0.0, L1])
    tip = elbow + np.array([0.0, -L2, 0.0])
    down, side, up = np.array([0.0, -1.0, 0.0]), np.array([-1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    t1 = screw_exp(down, shoulder, j1)  # J1: about the vertical, positive towards -x
    t2 = screw_exp(side, shoulder, j2 + J2_0)  # raises link 1
    t3 = screw_exp(side, elbow, (j3 + J3_0) - (j2 + J2_0))  # link 2 absolute
    t4 = screw_exp(up, tip, j4)  # about link 2, from the gimbal towards the elbow
    t5 = screw_exp(side, tip, j5)  # the yoke's cross axis at the zero pose
    t6 = screw_exp(np.array([0.0, 0.0, -1.0]), tip, j6)  # about the pen
    home = np.eye(4)
    home[:3, :3] = PEN_AT_ZERO
    home[:3, 3] = tip

    def at(p: np.ndarray) -> np.ndarray:
        T = np.eye(4)
        T[:3, 3] = p
        return T

    a12 = t1 @ t2
    a123 = a12 @ t3
    return {
        "shoulder": t1 @ at(shoulder),
        "elbow": a12 @ at(elbow),
        "gimbal": a123 @ at(tip),
        "pen": a123 @ t4 @ t5 @ t6 @ home,
    }
