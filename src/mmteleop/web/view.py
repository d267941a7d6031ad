"""The browser view of a teleoperation session (viser): robot, target, poses, force.

:class:`WebView` draws, on a viser server (usually the one of
:class:`~mmteleop.web.device.WebDevice`; docs/web.md has the table): the robot at the
*delivered* ``q`` (the Seekur Jr's body and wheels, the arm's links), the case-7
cylinder, the delayed-measured end-effector pose and the desired one (``p_ee - R_we e``,
``R_we exp(-e_theta)`` with ``e``, ``e_theta`` the brackets of (4.13), (4.14)), the force
of (4.17) as an arrow beside the handle (offset towards the camera, so the arm never
hides it) while ``|F| > FORCE_THRESHOLD``, and a status in the GUI panel (base mode,
``P_a`` (4.8), feedback age, the force as numbers, the master's status).
:attr:`WebView.force_visible`, :attr:`WebView.history` and :attr:`WebView.status_text`
show Python what was drawn. The page opens on a camera framing the robot
(:func:`robot_camera`).

:meth:`WebView.draw` takes a :func:`view_array` (numbers only, so it can cross a process
boundary: :mod:`mmteleop.web.process`); :meth:`WebView.update` the feedback and master
output. Either is meant for :data:`VIEW_HZ`, never every tick of a 1 kHz loop: each
call queues a few dozen small messages on viser's websocket.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from mmteleop.control.master import JOYSTICK_TO_ROBOT
from mmteleop.kinematics import MobileManipulator
from mmteleop.model.layout import quat_wxyz

#: Rate [Hz] at which the page is redrawn.
VIEW_HZ = 30.0
#: Force arrow length per newton [m/N]: the Omni's 3.3 N peak draws 0.83 m.
FORCE_SCALE = 0.25
#: Where the force arrow starts relative to the handle [m, world]: towards the camera
#: (the robot's right) and up, clear of the arm along any direction of the force.
FORCE_OFFSET = (0.0, -0.45, 0.15)
#: Camera: view direction (from the look-at point) and vertical field of view [rad]
#: (viser's default, so URL camera parameters keep the same projection).
CAMERA_DIRECTION = (0.35, -1.0, 0.45)
CAMERA_FOV = math.radians(75.0)
#: Camera distance per distance that fits the bounding sphere (< 1: closer; the box's
#: corners are empty space).
ZOOM = 0.85
#: Share of the half width of the view the camera pans right (the GUI panel's side).
PANEL_SHIFT = 0.25
#: Width [m] of the drawn wheels.
WHEEL_WIDTH = 0.16
#: Force norm [N] above which the arrow shows (0.05 N: a tenth of what a hand notices,
#: well above the rounding noise of a settled loop).
FORCE_THRESHOLD = 0.05
#: Best P_a of this arm (robot.toml [home] note), the 100 % of the status.
PA_FULL_SCALE = 0.026
#: How many updates :attr:`WebView.history` keeps.
HISTORY = 4000
#: Bytes of the master's status that :func:`view_array` keeps, and its length.
STATUS_BYTES = 96
VIEW_SIZE = 39 + STATUS_BYTES // 8


@dataclass(frozen=True)
class ViewSample:
    """What one :meth:`WebView.update` showed.

    Attributes:
        t: Time [s] given to the update.
        force_visible: Whether the force arrow was shown.
        force_norm: ``|F|`` [N].
        error_norm: ``|p~_e - k1 p~*_e|`` [m] of (4.13) (0 without a clutch session).
        clutch: Whether the master's command had the clutch engaged.
    """

    t: float
    force_visible: bool
    force_norm: float
    error_norm: float
    clutch: bool


def view_array(feedback: Any, master_output: Any) -> np.ndarray:
    """What one redraw shows, as float64 (:data:`VIEW_SIZE`,): a frame's numbers.

    ``feedback``: a :class:`~mmteleop.channel.message.Delivery` of a
    :class:`~mmteleop.control.messages.SlaveFeedback`, the feedback itself, or ``None``
    (``q`` and the pose NaN); ``master_output``: a
    :class:`~mmteleop.control.master.MasterOutput` or ``None``. Layout: ``q`` (10),
    ``T_world_ee`` (16), base moving, ``P_a``, feedback age [s], clutch, force (3) [N],
    error (3) [m] and rotation error (3) [rad] of (4.13), (4.14), the master's status as
    :data:`STATUS_BYTES` UTF-8 bytes.
    """
    a = np.full(VIEW_SIZE, np.nan)
    fb = getattr(getattr(feedback, "message", None), "payload", feedback)
    if fb is not None:
        a[0:10], a[10:26] = fb.q, np.asarray(fb.T_world_ee).ravel()
        a[26:29] = fb.base_moving, fb.manipulability, getattr(feedback, "age", np.nan)
    out = master_output
    a[29:39] = 0.0
    if out is not None:
        a[29], a[30:33], a[33:36], a[36:39] = out.command.clutch, out.force, out.error, out.rotation_error
    text = b"" if out is None else str(out.status).encode()[:STATUS_BYTES]
    a[39:] = np.frombuffer(text.ljust(STATUS_BYTES, b"\0"), np.float64)
    return a


def robot_camera(
    robot: MobileManipulator, q0: np.ndarray, aspect: float = 1.6
) -> tuple[np.ndarray, np.ndarray]:
    """The page's first camera ``(position, look_at)`` [m]: the robot at ``q0`` large.

    The points framed are the base box's corners, the DH frames' origins and the handle's
    box about the ee. The camera looks along :data:`CAMERA_DIRECTION` at their bounding
    box's centre, from :data:`ZOOM` times the distance at which the box's bounding sphere
    fills the narrower field of view (``aspect`` = width / height of the page), panned
    so that the robot sits left of centre, clear of the GUI panel (:data:`PANEL_SHIFT`).
    """
    b = robot.model.base
    lx, ly, _ = b.size
    corners = np.array([[sx * lx / 2, sy * ly / 2, z] for sx in (-1, 1) for sy in (-1, 1)
                        for z in (-b.frame_height, b.top_plate_height)])  # fmt: skip
    c, s = math.cos(q0[2]), math.sin(q0[2])
    world = corners @ np.array([[c, s, 0], [-s, c, 0], [0, 0, 1]]) + [q0[0], q0[1], 0.0]
    reach = robot.fk(q0, "ee")[:3, 3] + np.array([[-0.2, -0.45, -0.3], [0.2, 0.45, 0.3]])
    points = np.vstack([world, robot.frames(q0)[:, :3, 3], reach])
    lo, hi = points.min(axis=0), points.max(axis=0)
    radius = 0.5 * float(np.linalg.norm(hi - lo))
    half = min(CAMERA_FOV / 2, math.atan(aspect * math.tan(CAMERA_FOV / 2)))
    d = np.asarray(CAMERA_DIRECTION, float) / np.linalg.norm(CAMERA_DIRECTION)
    distance = ZOOM * radius / math.sin(half)
    right = np.cross(-d, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    look = 0.5 * (lo + hi) + right * PANEL_SHIFT * distance * math.tan(CAMERA_FOV / 2) * aspect
    return look + d * distance, look


def _z_to(v: np.ndarray) -> np.ndarray:
    """Quaternion (w, x, y, z) turning +z onto the unit vector ``v``."""
    z = np.array([0.0, 0.0, 1.0])
    c = float(z @ v)
    if c < -1 + 1e-12:
        return np.array([0.0, 1.0, 0.0, 0.0])
    axis = np.cross(z, v)
    q = np.array([1.0 + c, *axis])
    return q / np.linalg.norm(q)


class WebView:
    """Draws a session on a viser server (see the module docstring).

    Args:
        server: The viser server.
        robot: Kinematics of the robot to draw.
        cylinder: ``[x, y, radius]`` [m] of the target cylinder, or empty.
        cylinder_height: Height [m] of its top above the base frame.
        handle_position: Callable returning the handle's world position (3,) [m], near
            which the force arrow starts; the end-effector's delayed position if ``None``.
        q0: Configuration (10,) the camera frames (with the handle's box around the
            ee); the robot's home by default.
        status_order: GUI order of the status (viser's ``order``: lower is higher up).
    """

    def __init__(
        self,
        server: Any,
        robot: MobileManipulator,
        cylinder: tuple[float, ...] | list[float] = (),
        cylinder_height: float = 0.45,
        handle_position: Any = None,
        q0: np.ndarray | None = None,
        status_order: float | None = None,
    ) -> None:
        self.server = server
        self.robot = robot
        m = robot.model
        self._handle_position = handle_position
        self._lock = threading.Lock()
        self.history: deque[ViewSample] = deque(maxlen=HISTORY)
        self.force_visible = False
        self.updates = 0
        self.ee_position = np.full(3, np.nan)
        sc = server.scene
        floor = -m.base.frame_height
        sc.add_grid("/floor", width=6.0, height=6.0, position=(0.0, 0.0, floor))
        self._base = sc.add_frame("/robot/base", show_axes=False)
        self._add_base(m.base)
        # one cylinder per arm DH row with a non-zero offset (sqrt(d^2 + a^2) is fixed)
        self._links: list[tuple[int, float, Any]] = []
        arm_rows = set(m.arm.joints)
        radii = dict(zip(m.arm.joints, m.arm.link_radius, strict=True))
        for i, row in enumerate(m.dh):
            length = math.hypot(row.d, row.a)
            if row.name in arm_rows and length > 1e-9:
                r = float(radii[row.name])
                h = sc.add_cylinder(f"/robot/link_{row.name}", radius=r, height=length, color=(150, 150, 160))
                self._links.append((i, length, h))
        self._joints = [
            sc.add_icosphere(f"/robot/joint_{n}", radius=float(r) * 1.1, color=(70, 70, 80))
            for n, r in zip(m.arm.joints, m.arm.link_radius, strict=True)
        ]
        self._joint_rows = [robot.frame_row(n) - 1 for n in m.arm.joints]  # joint i sits at frame i-1
        if len(cylinder) == 3:
            x, y, r = (float(v) for v in cylinder)
            height = cylinder_height - floor
            sc.add_cylinder(
                "/scene/cylinder",
                radius=r,
                height=height,
                color=(200, 60, 60),
                opacity=0.8,
                position=(x, y, floor + height / 2.0),
            )
        self.measured = sc.add_frame("/ee/measured", axes_length=0.12, axes_radius=0.008)
        self.desired = sc.add_frame(
            "/ee/desired", axes_length=0.18, axes_radius=0.005, origin_color=(40, 200, 255)
        )
        self.desired.visible = False
        self.arrow = sc.add_arrows(
            "/force",
            points=np.zeros((1, 2, 3)),
            colors=(255, 40, 200),
            shaft_radius=0.015,
            head_radius=0.04,
            head_length=0.06,
            visible=False,
        )
        self.status = server.gui.add_markdown("waiting for the robot", order=status_order)
        self.status_text = ""
        from mmteleop.web.ghost import Ghost  # (it draws with this module's helpers)

        self.ghost = Ghost(server, robot)
        pos, look = robot_camera(robot, robot.q_home if q0 is None else np.asarray(q0, float))
        cam = server.initial_camera
        cam.position, cam.look_at, cam.up = pos, look, (0.0, 0.0, 1.0)

    def _add_base(self, base: Any) -> None:
        """Draw the Seekur Jr (robot.toml [base]) under ``/robot/base``.

        A body between the wheels' axle height and the top plate, a top plate the full
        size, four wheels on the track and wheelbase.
        """
        sc = self.server.scene
        lx, ly, _ = (float(v) for v in base.size)
        r, top = float(base.wheel_radius), float(base.top_plate_height)
        axle = r - float(base.frame_height)  # wheel centres above the base frame
        body_w = float(base.track) - WHEEL_WIDTH
        sc.add_box("/robot/base/body", dimensions=(lx, body_w, top - axle), color=(200, 170, 60),
                   position=(0.0, 0.0, (top + axle) / 2.0))  # fmt: skip
        sc.add_box(
            "/robot/base/plate",
            dimensions=(lx, ly, 0.03),
            color=(120, 100, 40),
            position=(0.0, 0.0, top - 0.015),
        )
        c, sn = math.cos(math.pi / 4), math.sin(math.pi / 4)  # cylinder axis z -> y
        for i, (x, y) in enumerate(
            (sx * base.wheelbase / 2, sy * base.track / 2) for sx in (1, -1) for sy in (1, -1)
        ):
            sc.add_cylinder(f"/robot/base/wheel_{i}", radius=r, height=WHEEL_WIDTH, color=(40, 40, 40),
                            position=(x, y, axle), wxyz=(c, sn, 0.0, 0.0))  # fmt: skip

    # ------------------------------------------------------------------ drawing

    def _draw_robot(self, q: np.ndarray) -> None:
        F = self.robot.frames(q)
        phi = float(q[2])
        self._base.position = (float(q[0]), float(q[1]), 0.0)
        self._base.wxyz = (math.cos(phi / 2), 0.0, 0.0, math.sin(phi / 2))
        for i, length, h in self._links:
            a, b = F[i - 1][:3, 3], F[i][:3, 3]
            h.position = tuple(0.5 * (a + b))
            h.wxyz = tuple(_z_to((b - a) / length))
        for j, row in zip(self._joints, self._joint_rows, strict=True):
            j.position = tuple(F[row][:3, 3])

    def update(
        self, feedback: Any, master_output: Any, t: float = float("nan"), prediction: Any = None
    ) -> ViewSample:
        """Show the newest feedback and master output (see :func:`view_array`).

        ``prediction``: ``Session.prediction``, drawn as the ghost (:mod:`mmteleop.web.ghost`).
        """
        self.ghost.draw(prediction)
        return self.draw(view_array(feedback, master_output), t)

    def draw(self, v: np.ndarray, t: float = float("nan")) -> ViewSample:
        """Show a :func:`view_array` ``v``; ``t`` [s] is the time of the data (for :attr:`history`).

        Returns:
            What was shown (also appended to :attr:`history`).
        """
        q, T, force, err = v[0:10], v[10:26].reshape(4, 4), v[30:33], v[33:36]
        clutch = bool(v[29])
        fnorm = float(np.linalg.norm(force))
        visible = fnorm > FORCE_THRESHOLD
        f_world = JOYSTICK_TO_ROBOT @ force
        with self.server.atomic():
            if np.isfinite(q).all():
                self._draw_robot(q)
            if np.isfinite(T).all():
                self.ee_position = T[:3, 3].copy()
                self.measured.position = tuple(T[:3, 3])
                self.measured.wxyz = tuple(quat_wxyz(T))
                if clutch:
                    R = T[:3, :3]
                    T_des = np.eye(4)
                    T_des[:3, :3] = R @ Rotation.from_rotvec(-v[36:39]).as_matrix()
                    T_des[:3, 3] = T[:3, 3] - R @ err  # start + k1 p~*_e (4.13)
                    self.desired.position = tuple(T_des[:3, 3])
                    self.desired.wxyz = tuple(quat_wxyz(T_des))
                self.desired.visible = clutch
                if visible:
                    near = self._handle_position() if self._handle_position is not None else T[:3, 3]
                    origin = np.asarray(near, float) + FORCE_OFFSET
                    tip = origin + FORCE_SCALE * f_world
                    self.arrow.points = np.stack([origin, tip])[None].astype(np.float32)
                mode = "moving base" if v[26] else "fixed base"
                status = v[39:].tobytes().rstrip(b"\0").decode(errors="replace") or "-"
                fx, fy, fz = f_world
                text = (
                    f"{mode} | P_a {v[27]:.4f} ({100.0 * v[27] / PA_FULL_SCALE:.0f} % of best)  \n"
                    f"feedback age {v[28] * 1000:.0f} ms | {status}  \n"
                    f"force |F| {fnorm:.2f} N (x {fx:+.2f}, y {fy:+.2f}, z {fz:+.2f} N)"
                )
                if text != self.status_text:
                    self.status.content = text
                    self.status_text = text
            self.arrow.visible = visible
        sample = ViewSample(float(t), visible, fnorm, float(np.linalg.norm(err)), clutch)
        with self._lock:
            self.force_visible = visible
            self.history.append(sample)
            self.updates += 1
        return sample
