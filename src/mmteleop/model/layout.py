"""Turn the DH table into a tree of bodies: the shared ground of the MJCF and URDF export.

A standard DH row ``A = Rz(theta0 + q) Tz(d) Tx(a) Rx(alpha)`` (revolute) or
``A = Rz(theta0) Tz(d + q) Tx(a) Rx(alpha)`` (prismatic) splits into the body frame
``B = F_prev Rz(theta0)`` whose z axis is the joint axis, the joint itself, and the fixed
rest ``Tz(d) Tx(a) Rx(alpha)`` that leads to DH frame ``F`` of the row. Fixed rows fold
into the placement of the next body. The joint sits at the body origin, so its axis is
z through the origin, as MuJoCo and URDF both expect.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mmteleop.model.robot import RobotModel


def rot_x(t: float) -> np.ndarray:
    """Homogeneous rotation about x (4, 4)."""
    c, s = np.cos(t), np.sin(t)
    T = np.eye(4)
    T[1:3, 1:3] = [[c, -s], [s, c]]
    return T


def rot_z(t: float) -> np.ndarray:
    """Homogeneous rotation about z (4, 4)."""
    c, s = np.cos(t), np.sin(t)
    T = np.eye(4)
    T[0:2, 0:2] = [[c, -s], [s, c]]
    return T


def trans(x: float, y: float, z: float) -> np.ndarray:
    """Homogeneous translation (4, 4)."""
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


@dataclass(frozen=True)
class BodySpec:
    """One moving body of the tree.

    Attributes:
        name: Joint/body name (the DH row name).
        joint_type: ``"prismatic"`` or ``"revolute"``; axis is the body z.
        T_parent_body: Pose (4, 4) of this body in its parent body (the world for the
            first), with the joint at zero.
        T_body_frame: Pose (4, 4) of the row's DH frame in this body.
        segment_end: End of the link segment in body coordinates (3,), from the body
            origin (the previous joint) to the origin of the DH frame.
    """

    name: str
    joint_type: str
    T_parent_body: np.ndarray
    T_body_frame: np.ndarray
    segment_end: np.ndarray


def body_tree(model: RobotModel) -> list[BodySpec]:
    """The chain of moving bodies, one per joint row, in order (each the parent of the next)."""
    bodies: list[BodySpec] = []
    pending = np.eye(4)  # pose of the next body's "previous frame" in the current body
    for r in model.dh:
        fixed_rest = trans(0.0, 0.0, r.d) @ trans(r.a, 0.0, 0.0) @ rot_x(r.alpha)
        if r.type == "fixed":
            pending = pending @ rot_z(r.theta) @ fixed_rest
            continue
        bodies.append(
            BodySpec(
                name=r.name,
                joint_type=r.type,
                T_parent_body=pending @ rot_z(r.theta),
                T_body_frame=fixed_rest,
                segment_end=fixed_rest[:3, 3].copy(),
            )
        )
        pending = fixed_rest
    return bodies


def world_poses_at_zero(bodies: list[BodySpec]) -> list[np.ndarray]:
    """World pose (4, 4) of each body with every joint at zero."""
    out, T = [], np.eye(4)
    for b in bodies:
        T = T @ b.T_parent_body
        out.append(T)
    return out


def quat_wxyz(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z) of a rotation matrix (Shepperd's method)."""
    m = R[:3, :3]
    tr = np.trace(m)
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    qa = np.asarray(q)
    return qa / np.linalg.norm(qa)


def rpy(R: np.ndarray) -> np.ndarray:
    """URDF roll-pitch-yaw (fixed axes x, y, z) of a rotation matrix."""
    m = R[:3, :3]
    pitch = np.arctan2(-m[2, 0], np.hypot(m[0, 0], m[1, 0]))
    if np.isclose(np.cos(pitch), 0.0, atol=1e-9):
        roll = 0.0
        yaw = np.arctan2(-m[0, 1], m[1, 1])
    else:
        roll = np.arctan2(m[2, 1], m[2, 2])
        yaw = np.arctan2(m[1, 0], m[0, 0])
    return np.array([roll, pitch, yaw])


def fmt(v: object) -> str:
    """Numbers as a space-separated string with enough digits for 1e-12 round trips."""
    arr = np.atleast_1d(np.asarray(v, dtype=float))
    return " ".join(f"{x:.17g}" if abs(x) > 1e-15 else "0" for x in arr)
