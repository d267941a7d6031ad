"""The predictive display on the page: a ghost robot where the robot is now.

:class:`Ghost` draws, beside the delayed robot of :class:`~mmteleop.web.view.WebView`,
a translucent copy at the predicted configuration (:mod:`mmteleop.control.predictor`,
``Session.prediction``), a sphere at the predicted end-effector position now and a
smaller one where it will be when the current command arrives. Hidden while there is no
prediction (``master.predict_period = 0``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mmteleop.kinematics import MobileManipulator
from mmteleop.web.view import _z_to

GHOST = (120, 220, 255)
OPACITY = 0.35


class Ghost:
    """The ghost robot and end-effector markers on a viser server.

    Args:
        server: The viser server.
        robot: Kinematics of the robot to draw.
    """

    def __init__(self, server: Any, robot: MobileManipulator) -> None:
        self.robot = robot
        m = robot.model
        sc = server.scene
        lx, ly, lz = (float(v) for v in m.base.size)
        self._base_z = m.base.top_plate_height - lz / 2.0
        self._base = sc.add_box("/ghost/base", dimensions=(lx, ly, lz), color=GHOST, opacity=OPACITY)
        radii = dict(zip(m.arm.joints, m.arm.link_radius, strict=True))
        self._links = [
            (i, h, sc.add_cylinder(f"/ghost/link_{r.name}", radius=float(radii[r.name]), height=h,
                                   color=GHOST, opacity=OPACITY))
            for i, r in enumerate(m.dh) if r.name in radii and (h := math.hypot(r.d, r.a)) > 1e-9
        ]  # fmt: skip
        self.now = sc.add_icosphere("/ghost/ee_now", radius=0.04, color=GHOST)
        self.arrival = sc.add_icosphere("/ghost/ee_arrival", radius=0.025, color=(40, 120, 255))
        self.visible = False
        self._show(False)

    def _show(self, on: bool) -> None:
        for h in (self._base, self.now, self.arrival, *(h for _, _, h in self._links)):
            h.visible = on
        self.visible = on

    def draw(self, prediction: tuple[np.ndarray, np.ndarray, np.ndarray] | None) -> None:
        """Show ``(q now (10,), ee now (3,), ee at arrival (3,))`` [m, world], or hide."""
        if prediction is None or not all(np.isfinite(x).all() for x in prediction):
            if self.visible:
                self._show(False)
            return
        q, now, arrival = prediction
        F = self.robot.frames(q)
        phi = float(q[2])
        self._base.position = (float(q[0]), float(q[1]), self._base_z)
        self._base.wxyz = (math.cos(phi / 2), 0.0, 0.0, math.sin(phi / 2))
        for i, length, h in self._links:
            a, b = F[i - 1][:3, 3], F[i][:3, 3]
            h.position = tuple(0.5 * (a + b))
            h.wxyz = tuple(_z_to((b - a) / length))
        self.now.position = tuple(float(v) for v in now)
        self.arrival.position = tuple(float(v) for v in arrival)
        if not self.visible:
            self._show(True)
