"""Generate the MuJoCo MJCF of the mobile manipulator from the robot description.

Generated, never edited by hand: ``mmteleop model export --format mjcf``. The tree:
the base as planar joints (``base_x``, ``base_y`` slides; ``base_yaw`` hinge, all about
their body's z, which is world x, y and z), then the seven arm hinges. A site per DH
frame carries that frame's name (``arm_6`` is the thesis' reference frame, section
6.2.2); ``flange`` is the last DH frame; ``ee`` is the shared end-effector frame of
robot.toml ``[ee]``. Arm and base joints have a motor actuator each
(torque / force), bounded by the effort limits, so a plant can run its own low-level
controller (4.19). The floor lies ``base.frame_height`` below the base frame.

Robot geoms do not collide (contype = conaffinity = 0): the thesis models no contact,
and the base is driven through its planar joints. Each link is a capsule from its joint
to the next DH origin (a sphere where those coincide) with the link mass, so MuJoCo
derives the inertias from the shapes (docs/thesis.md: the xacro's are placeholders).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np

from mmteleop.model.layout import body_tree, fmt, quat_wxyz, world_poses_at_zero
from mmteleop.model.robot import RobotModel, load_robot

#: Mass [kg] given to the massless x/y slide bodies; MuJoCo needs moving bodies to have
#: mass, and 1 g beside the 70 kg base changes nothing measurable.
CARRIAGE_MASS = 1e-3
#: Largest base actuator force [N] and torque [N m]: far above what the 1 m/s^2 base
#: acceleration of ~100 kg needs, so the base controller, not the actuator, limits it.
BASE_FORCE_LIMIT = 5000.0


def mjcf_string(model: RobotModel | None = None, *, timestep: float = 0.001) -> str:
    """The MJCF XML of ``model`` (the packaged robot by default).

    Args:
        model: Robot description.
        timestep: Physics step [s] written into ``<option>``.
    """
    m = model or load_robot()
    bodies = body_tree(m)
    arm_index = {name: i for i, name in enumerate(m.arm.joints)}

    root = ET.Element("mujoco", model=m.name)
    ET.SubElement(root, "compiler", angle="radian", autolimits="true")
    ET.SubElement(root, "option", timestep=fmt(timestep), integrator="implicitfast")
    default = ET.SubElement(root, "default")
    ET.SubElement(default, "geom", contype="0", conaffinity="0", rgba="0.7 0.7 0.75 1")
    ET.SubElement(default, "site", size="0.01", rgba="1 0.3 0.3 1", group="4")
    visual = ET.SubElement(root, "visual")
    ET.SubElement(visual, "headlight", ambient="0.4 0.4 0.4", diffuse="0.6 0.6 0.6")
    asset = ET.SubElement(root, "asset")
    ET.SubElement(
        asset,
        "texture",
        name="grid",
        type="2d",
        builtin="checker",
        rgb1="0.25 0.27 0.3",
        rgb2="0.35 0.37 0.4",
        width="512",
        height="512",
    )
    ET.SubElement(asset, "material", name="grid", texture="grid", texrepeat="8 8")

    world = ET.SubElement(root, "worldbody")
    ET.SubElement(
        world,
        "geom",
        name="floor",
        type="plane",
        size="20 20 0.1",
        pos=fmt([0, 0, -m.base.frame_height]),
        material="grid",
        contype="1",
        conaffinity="1",
    )
    ET.SubElement(world, "light", pos="0 -2 4", dir="0 0.4 -1", directional="true")

    poses0 = world_poses_at_zero(bodies)
    parent = world
    for b, T0 in zip(bodies, poses0, strict=True):
        el = ET.SubElement(
            parent,
            "body",
            name=b.name,
            pos=fmt(b.T_parent_body[:3, 3]),
            quat=fmt(quat_wxyz(b.T_parent_body)),
        )
        if b.joint_type == "prismatic":
            ET.SubElement(el, "joint", name=b.name, type="slide", axis="0 0 1")
        elif b.name in arm_index:
            i = arm_index[b.name]
            ET.SubElement(
                el,
                "joint",
                name=b.name,
                type="hinge",
                axis="0 0 1",
                range=fmt([m.arm.position_lower[i], m.arm.position_upper[i]]),
                armature=fmt(m.arm.armature[i]),
                damping=fmt(m.arm.damping[i]),
                actuatorfrcrange=fmt([-m.arm.effort_limit[i], m.arm.effort_limit[i]]),
            )
        else:
            ET.SubElement(el, "joint", name=b.name, type="hinge", axis="0 0 1")

        if b.name in arm_index:
            i = arm_index[b.name]
            r = float(m.arm.link_radius[i])
            mass = fmt(m.arm.link_mass[i])
            if np.linalg.norm(b.segment_end) > 1e-9:
                ET.SubElement(
                    el,
                    "geom",
                    name=f"{b.name}_link",
                    type="capsule",
                    fromto=fmt(np.concatenate([np.zeros(3), b.segment_end])),
                    size=fmt(r),
                    mass=mass,
                )
            else:
                ET.SubElement(el, "geom", name=f"{b.name}_link", type="sphere", size=fmt(r * 1.15), mass=mass)
        elif b.joint_type == "prismatic":
            ET.SubElement(
                el,
                "inertial",
                pos="0 0 0",
                mass=fmt(CARRIAGE_MASS),
                diaginertia=fmt([1e-6, 1e-6, 1e-6]),
            )
        else:
            _add_chassis(el, m, T0)
        ET.SubElement(
            el,
            "site",
            name=b.name,
            pos=fmt(b.T_body_frame[:3, 3]),
            quat=fmt(quat_wxyz(b.T_body_frame)),
        )
        parent = el

    last = bodies[-1]
    ET.SubElement(
        parent,
        "site",
        name="flange",
        pos=fmt(last.T_body_frame[:3, 3]),
        quat=fmt(quat_wxyz(last.T_body_frame)),
        size="0.02",
        rgba="0.2 0.8 0.2 1",
        group="2",
    )

    # the shared end-effector frame: its parent DH frame turned by robot.toml [ee]
    T_ee = np.eye(4)
    T_ee[:3, :3] = m.ee.R_parent_ee
    parent_site = last.T_body_frame if m.ee.parent == "flange" else None
    if parent_site is None:
        ee_body = next(b for b in bodies if b.name == m.ee.parent)
        ee_parent = next(e for e in root.iter("body") if e.get("name") == m.ee.parent)
        parent_site = ee_body.T_body_frame
    else:
        ee_parent = parent
    T = parent_site @ T_ee
    ET.SubElement(
        ee_parent,
        "site",
        name="ee",
        pos=fmt(T[:3, 3]),
        quat=fmt(quat_wxyz(T)),
        size="0.015",
        rgba="0.2 0.4 1 1",
        group="2",
    )

    act = ET.SubElement(root, "actuator")
    for b in bodies:
        if b.name in arm_index:
            lim = m.arm.effort_limit[arm_index[b.name]]
        else:
            lim = BASE_FORCE_LIMIT
        ET.SubElement(act, "motor", name=b.name, joint=b.name, ctrlrange=fmt([-lim, lim]))

    sensor = ET.SubElement(root, "sensor")
    ET.SubElement(sensor, "framepos", name="flange_pos", objtype="site", objname="flange")
    ET.SubElement(sensor, "framequat", name="flange_quat", objtype="site", objname="flange")

    ET.indent(root)
    return ET.tostring(root, encoding="unicode") + "\n"


def _add_chassis(body: ET.Element, m: RobotModel, T_world_body: np.ndarray) -> None:
    """Base box and wheels, placed in world terms at q = 0 and mapped into the body."""
    Tinv = np.linalg.inv(T_world_body)
    lx, ly, lz = m.base.size
    # The box top is the top plate; the body frame's z may point anywhere, so place
    # every shape by its world pose at zero.
    box = np.eye(4)
    box[:3, 3] = (0.0, 0.0, m.base.top_plate_height - lz / 2.0)
    Tb = Tinv @ box
    ET.SubElement(
        body,
        "geom",
        name="chassis",
        type="box",
        size=fmt([lx / 2, ly / 2, lz / 2]),
        pos=fmt(Tb[:3, 3]),
        quat=fmt(quat_wxyz(Tb)),
        mass=fmt(m.base.mass),
        rgba="0.85 0.6 0.1 1",
    )
    wheel_z = m.base.wheel_radius - m.base.frame_height
    for sx in (-1, 1):
        for sy in (-1, 1):
            w = np.eye(4)
            # wheel axis along world y
            w[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]
            w[:3, 3] = (sx * m.base.wheelbase / 2, sy * m.base.track / 2, wheel_z)
            Tw = Tinv @ w
            ET.SubElement(
                body,
                "geom",
                name=f"wheel_{'f' if sx > 0 else 'r'}{'l' if sy > 0 else 'r'}",
                type="cylinder",
                size=fmt([m.base.wheel_radius, 0.07]),
                pos=fmt(Tw[:3, 3]),
                quat=fmt(quat_wxyz(Tw)),
                mass="0",
                rgba="0.1 0.1 0.1 1",
            )
