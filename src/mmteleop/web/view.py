"""The browser view of a teleoperation session (viser): robot, target, poses, force.

:class:`WebView` draws, on a viser server (usually the one of
:class:`~mmteleop.web.device.WebDevice`; docs/web.md has the table): the robot at the
*delivered* ``q``, the case-7 cylinder, the delayed-measured end-effector pose and the
desired one (``p_ee - R_we e``, ``R_we exp(-e_theta)`` with ``e``, ``e_theta`` the
brackets of (4.13), (4.14)), the force of (4.17) as an arrow at the handle while ``|F| >
FORCE_THRESHOLD``, and a status label (base mode, ``P_a`` (4.8), feedback age, ``|F|``,
the master's status). :attr:`WebView.force_visible`, :attr:`WebView.history` and
:attr:`WebView.status_text` show Python what was drawn.

:meth:`WebView.update` is meant for :data:`VIEW_HZ` (a view thread, or every 33rd tick of a
1 kHz loop), never every tick: each call queues a few dozen small messages on viser's
websocket.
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
#: Force arrow length per newton [m/N]: the Omni's 3.3 N peak draws 0.83 m, 0.2 N still
#: clears the handle's centre.
FORCE_SCALE = 0.25
#: Force norm [N] above which the arrow shows (0.05 N: a tenth of what a hand notices,
#: well above the rounding noise of a settled loop).
FORCE_THRESHOLD = 0.05
#: Best P_a of this arm (robot.toml [home] note), the 100 % of the status label.
PA_FULL_SCALE = 0.026
#: Height [m] of the status label above the delivered end-effector (in view with it).
STATUS_HEIGHT = 0.45
#: How many updates :attr:`WebView.history` keeps.
HISTORY = 4000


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
        handle_position: Callable returning the handle's world position (3,) [m], where
            the force arrow starts; the end-effector's delayed position if ``None``.
    """

    def __init__(
        self,
        server: Any,
        robot: MobileManipulator,
        cylinder: tuple[float, ...] | list[float] = (),
        cylinder_height: float = 0.45,
        handle_position: Any = None,
    ) -> None:
        self.server = server
        self.robot = robot
        m = robot.model
        self._handle_position = handle_position
        self._lock = threading.Lock()
        self.history: deque[ViewSample] = deque(maxlen=HISTORY)
        self.force_visible = False
        self.updates = 0
        sc = server.scene
        floor = -m.base.frame_height
        sc.add_grid("/floor", width=6.0, height=6.0, position=(0.0, 0.0, floor))
        lx, ly, lz = (float(v) for v in m.base.size)
        self._base_z = m.base.top_plate_height - lz / 2.0
        self._base = sc.add_box("/robot/base", dimensions=(lx, ly, lz), color=(200, 170, 60))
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
            shaft_radius=0.012,
            head_radius=0.03,
            head_length=0.05,
            visible=False,
        )
        # The status is a scene label, not GUI markdown: updating a GUI element at the
        # view rate re-renders the control panel, which stops the clutch button's hold
        # timers in the page (measured: one hold message, then none).
        self.status = sc.add_label(
            "/status",
            "waiting for the robot",
            position=(0.0, 0.0, STATUS_HEIGHT),
            anchor="bottom-center",
        )
        self.status_text = ""
        from mmteleop.web.ghost import Ghost  # (it draws with this module's helpers)

        self.ghost = Ghost(server, robot)

    # ------------------------------------------------------------------ drawing

    def _draw_robot(self, q: np.ndarray) -> None:
        F = self.robot.frames(q)
        phi = float(q[2])
        self._base.position = (float(q[0]), float(q[1]), self._base_z)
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
        """Show the newest feedback and master output.

        Args:
            feedback: The delivered :class:`~mmteleop.channel.message.Delivery` of a
                :class:`~mmteleop.control.messages.SlaveFeedback` (or the feedback
                itself), or ``None`` before any arrived.
            master_output: The newest :class:`~mmteleop.control.master.MasterOutput`, or
                ``None``.
            t: Time [s] of the data (for :attr:`history`).
            prediction: ``Session.prediction``, drawn as the ghost (:mod:`mmteleop.web.ghost`).

        Returns:
            What was shown (also appended to :attr:`history`).
        """
        fb = getattr(getattr(feedback, "message", None), "payload", feedback)
        age = float(getattr(feedback, "age", float("nan")))
        force = np.zeros(3) if master_output is None else np.asarray(master_output.force, float)
        err = np.zeros(3) if master_output is None else np.asarray(master_output.error, float)
        clutch = bool(master_output is not None and master_output.command.clutch)
        fnorm = float(np.linalg.norm(force))
        visible = fnorm > FORCE_THRESHOLD
        with self.server.atomic():
            self.ghost.draw(prediction)
            if fb is not None:
                q = np.asarray(fb.q, dtype=float)
                if q.shape == (10,) and np.isfinite(q).all():
                    self._draw_robot(q)
                T = np.asarray(fb.T_world_ee, dtype=float)
                if T.shape == (4, 4) and np.isfinite(T).all():
                    self.measured.position = tuple(T[:3, 3])
                    self.measured.wxyz = tuple(quat_wxyz(T))
                    if clutch:
                        R = T[:3, :3]
                        R_des = (
                            R @ Rotation.from_rotvec(-np.asarray(master_output.rotation_error)).as_matrix()
                        )
                        T_des = np.eye(4)
                        T_des[:3, :3] = R_des
                        T_des[:3, 3] = T[:3, 3] - R @ err  # start + k1 p~*_e (4.13)
                        self.desired.position = tuple(T_des[:3, 3])
                        self.desired.wxyz = tuple(quat_wxyz(T_des))
                    self.desired.visible = clutch
                    if visible:
                        origin = (
                            np.asarray(self._handle_position(), float)
                            if self._handle_position is not None
                            else T[:3, 3]
                        )
                        tip = origin + FORCE_SCALE * (JOYSTICK_TO_ROBOT @ force)
                        self.arrow.points = np.stack([origin, tip])[None].astype(np.float32)
                mode = "moving base" if fb.base_moving else "fixed base"
                pa = float(fb.manipulability)
                status = "-" if master_output is None else master_output.status
                text = (
                    f"{mode} | P_a {pa:.4f} ({100.0 * pa / PA_FULL_SCALE:.0f} % of best)\n"
                    f"feedback age {age * 1000:.0f} ms | |F| {fnorm:.2f} N | {status}"
                )
                if T.shape == (4, 4) and np.isfinite(T).all():
                    self.status.position = tuple(T[:3, 3] + [0.0, 0.0, STATUS_HEIGHT])
                if text != self.status_text:
                    self.status.text = text
                    self.status_text = text
            self.arrow.visible = visible
        sample = ViewSample(float(t), visible, fnorm, float(np.linalg.norm(err)), clutch)
        with self._lock:
            self.force_visible = visible
            self.history.append(sample)
            self.updates += 1
        return sample
