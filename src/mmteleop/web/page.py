"""The browser page of a run: device, 3D view and the operator's instructions on one server.

:class:`WebPage` is the page in the process that serves it: the live demo's own process
(:mod:`~mmteleop.web.live_demo`), or the page process of the live master
(:mod:`~mmteleop.web.process`, which keeps the 1 kHz loop out of viser's way).
"""

from __future__ import annotations

import numpy as np

from mmteleop.kinematics import MobileManipulator
from mmteleop.model import load_robot
from mmteleop.runtime.config import RunConfig
from mmteleop.web.device import LiveSettings, WebDevice
from mmteleop.web.view import WebView

#: The "how to drive" panel, first in the GUI.
HOW_TO = """**How to drive**
1. Hold **Clutch** (or the key **C**, whatever has focus): the robot follows the handle.
2. Drag the handle's arrows (move) or rings (turn); the blue box is the Omni's
   workspace (red at its edge).
3. Let go to stop; the pink arrow is the force the Omni would push back with.
4. **Reset** puts the handle on the robot's end-effector. Scroll to zoom, drag the
   background to turn the view."""


class WebPage:
    """The page of a run: device and view, set up from the run's configuration.

    The handle rests on the end-effector's start (previewing the goal), moves ``k1``
    times the pen, and the live settings start at the run's gains, frame and delay.

    Args:
        config: The run configuration (master gains and frame, delay, scene, robot).
        port: Port of the page.
        host: Address to serve on (``127.0.0.1``: this machine only).
        live: The live master's page: no Delay slider (the link injects its delays at
            its receivers and cannot change them while it runs), and Reset puts the
            handle on the robot's delivered end-effector (the robot is not reset: it is
            the slave's).

    Attributes:
        device: The :class:`WebDevice` (its ``server`` serves the page).
        view: The :class:`WebView` on the same server.

    Raises:
        DeviceUnavailableError: viser is not installed.
    """

    def __init__(
        self, config: RunConfig, port: int = 8080, host: str = "127.0.0.1", live: bool = False
    ) -> None:
        m = config.master
        robot = MobileManipulator(load_robot(config.robot_model or None))
        q0 = np.asarray(config.q0, float) if config.q0 else robot.q_home
        settings = LiveSettings(frame=m.frame, delay=config.link.channel.delay, k3=m.k3, k4=m.k4)
        self.device = WebDevice(
            host=host,
            port=port,
            anchor=robot.fk(q0, m.ee_frame)[:3, 3],
            scale=m.k1,
            settings=settings,
            show_delay=not live,
        )
        self.device.server.gui.add_markdown(HOW_TO, order=-2.0)
        self.view = WebView(
            self.device.server,
            robot,
            cylinder=config.scene.cylinder,
            cylinder_height=config.scene.cylinder_height,
            handle_position=lambda: self.device.handle_position,
            q0=q0,
            status_order=-1.0,
        )
        if live:
            self.device.reset_to = lambda: self.view.ee_position
