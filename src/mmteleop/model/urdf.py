"""Generate a URDF of the mobile manipulator from the robot description.

Same tree as the MJCF (:mod:`mmteleop.model.mjcf`, both built on
:func:`mmteleop.model.layout.body_tree`): links named after the DH rows, joints of the
same names about their link's z axis, ``flange`` and ``arm_6_frame`` as fixed child
links at the DH frames. The base is planar (two prismatic joints and a yaw joint), which
is what URDF tools can display; its nonholonomy lives in the controllers, not here.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np

from mmteleop.model.layout import body_tree, fmt, rpy, world_poses_at_zero
from mmteleop.model.robot import RobotModel, load_robot

#: Prismatic base joints are unbounded in reality; URDF needs numbers.
BASE_TRAVEL = 1000.0  # [m]


def _origin(parent: ET.Element, T: np.ndarray) -> None:
    ET.SubElement(parent, "origin", xyz=fmt(T[:3, 3]), rpy=fmt(rpy(T)))


def _inertial(link: ET.Element, mass: float, com: np.ndarray, inertia: np.ndarray) -> None:
    el = ET.SubElement(link, "inertial")
    ET.SubElement(el, "origin", xyz=fmt(com), rpy="0 0 0")
    ET.SubElement(el, "mass", value=fmt(mass))
    ET.SubElement(
        el,
        "inertia",
        ixx=fmt(inertia[0, 0]),
        ixy=fmt(inertia[0, 1]),
        ixz=fmt(inertia[0, 2]),
        iyy=fmt(inertia[1, 1]),
        iyz=fmt(inertia[1, 2]),
        izz=fmt(inertia[2, 2]),
    )


def _segment_shape(end: np.ndarray, radius: float) -> tuple[np.ndarray, float]:
    """Pose (4, 4) of a cylinder from the origin to ``end`` (z along it), and its length."""
    length = float(np.linalg.norm(end))
    T = np.eye(4)
    T[:3, 3] = end / 2.0
    if length > 1e-9:
        z = end / length
        x = np.cross([0.0, 1.0, 0.0], z) if abs(z[1]) < 0.9 else np.cross([1.0, 0.0, 0.0], z)
        x /= np.linalg.norm(x)
        T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    return T, length


def _cylinder_inertia(mass: float, radius: float, length: float, R: np.ndarray) -> np.ndarray:
    """Inertia (3, 3) at the centre of a solid cylinder with axis R[:, 2]."""
    ix = mass * (3 * radius**2 + length**2) / 12.0
    iz = mass * radius**2 / 2.0
    return R @ np.diag([ix, ix, iz]) @ R.T


def urdf_string(model: RobotModel | None = None) -> str:
    """The URDF XML of ``model`` (the packaged robot by default)."""
    m = model or load_robot()
    bodies = body_tree(m)
    arm_index = {name: i for i, name in enumerate(m.arm.joints)}
    root = ET.Element("robot", name=m.name)
    ET.SubElement(root, "link", name="world")
    parent = "world"
    for b, T0 in zip(bodies, world_poses_at_zero(bodies), strict=True):
        link = ET.SubElement(root, "link", name=f"{b.name}_link")
        if b.name in arm_index:
            i = arm_index[b.name]
            radius, mass = float(m.arm.link_radius[i]), float(m.arm.link_mass[i])
            Ts, length = _segment_shape(b.segment_end, radius)
            vis = ET.SubElement(link, "visual")
            _origin(vis, Ts)
            geo = ET.SubElement(vis, "geometry")
            if length > 1e-9:
                ET.SubElement(geo, "cylinder", radius=fmt(radius), length=fmt(length))
            else:
                ET.SubElement(geo, "sphere", radius=fmt(radius * 1.15))
            inertia = _cylinder_inertia(mass, radius, max(length, radius), Ts[:3, :3])
            _inertial(link, mass, Ts[:3, 3], inertia)
        elif b.joint_type == "revolute":
            lx, ly, lz = m.base.size
            Tbox = np.linalg.inv(T0)
            Tbox = Tbox @ np.block(
                [
                    [np.eye(3), np.array([[0.0], [0.0], [m.base.top_plate_height - lz / 2]])],
                    [np.zeros((1, 3)), np.ones((1, 1))],
                ]
            )
            vis = ET.SubElement(link, "visual")
            _origin(vis, Tbox)
            ET.SubElement(ET.SubElement(vis, "geometry"), "box", size=fmt([lx, ly, lz]))
            R = Tbox[:3, :3]
            box_i = m.base.mass / 12.0 * np.diag([ly**2 + lz**2, lx**2 + lz**2, lx**2 + ly**2])
            _inertial(link, m.base.mass, Tbox[:3, 3], R @ box_i @ R.T)
        else:
            _inertial(link, 1e-3, np.zeros(3), np.eye(3) * 1e-6)

        jt = "prismatic" if b.joint_type == "prismatic" else "revolute"
        if b.name not in arm_index and jt == "revolute":
            jt = "continuous"
        joint = ET.SubElement(root, "joint", name=b.name, type=jt)
        _origin(joint, b.T_parent_body)
        ET.SubElement(joint, "parent", link=parent)
        ET.SubElement(joint, "child", link=f"{b.name}_link")
        ET.SubElement(joint, "axis", xyz="0 0 1")
        if b.name in arm_index:
            i = arm_index[b.name]
            ET.SubElement(
                joint,
                "limit",
                lower=fmt(m.arm.position_lower[i]),
                upper=fmt(m.arm.position_upper[i]),
                velocity=fmt(m.arm.velocity_limit[i]),
                effort=fmt(m.arm.effort_limit[i]),
            )
        elif jt == "prismatic":
            ET.SubElement(
                joint,
                "limit",
                lower=fmt(-BASE_TRAVEL),
                upper=fmt(BASE_TRAVEL),
                velocity=fmt(m.base.velocity_limit),
                effort="5000",
            )
        parent = f"{b.name}_link"
        ee_here = m.ee.parent == ("flange" if b is bodies[-1] else b.name)
        if ee_here:
            T_ee = b.T_body_frame.copy()
            T_ee[:3, :3] = T_ee[:3, :3] @ m.ee.R_parent_ee
            ET.SubElement(root, "link", name="ee")
            ej = ET.SubElement(root, "joint", name="ee_joint", type="fixed")
            _origin(ej, T_ee)
            ET.SubElement(ej, "parent", link=parent)
            ET.SubElement(ej, "child", link="ee")
        if b.name == "arm_6" or b is bodies[-1]:
            fname = "flange" if b is bodies[-1] else "arm_6_frame"
            ET.SubElement(root, "link", name=fname)
            fj = ET.SubElement(root, "joint", name=f"{fname}_joint", type="fixed")
            _origin(fj, b.T_body_frame)
            ET.SubElement(fj, "parent", link=parent)
            ET.SubElement(fj, "child", link=fname)
    ET.indent(root)
    return '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n"
