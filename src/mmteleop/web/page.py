"""The browser page of a run: device and 3D view on one server, and the live master's hook.

``mmteleop master --device web`` runs :meth:`WebPage.on_tick` as a
:data:`~mmteleop.runtime.live_master.MasterHook`; :mod:`~mmteleop.web.live_demo` uses
the page's device and view alone.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from mmteleop.kinematics import MobileManipulator
from mmteleop.model import load_robot
from mmteleop.runtime.config import RunConfig
from mmteleop.web.device import LiveSettings, WebDevice
from mmteleop.web.view import VIEW_HZ, WebView

if TYPE_CHECKING:
    from mmteleop.channel.message import Delivery
    from mmteleop.control.master import MasterOutput
    from mmteleop.control.messages import SlaveFeedback
    from mmteleop.runtime.live_master import MasterProcess


class WebPage:
    """The page of a run: device and view, set up from the run's configuration.

    The handle rests on the end-effector's start (previewing the goal), moves ``k1``
    times the pen, and the live settings start at the run's gains, frame and delay.

    Args:
        config: The run configuration (master gains and frame, delay, scene, robot).
        port: Port of the page.
        host: Address to serve on (``127.0.0.1``: this machine only).

    Attributes:
        device: The :class:`WebDevice` (its ``server`` serves the page).
        view: The :class:`WebView` on the same server.

    Raises:
        DeviceUnavailableError: viser is not installed.
    """

    def __init__(self, config: RunConfig, port: int = 8080, host: str = "127.0.0.1") -> None:
        m = config.master
        robot = MobileManipulator(load_robot(config.robot_model or None))
        q0 = np.asarray(config.q0, float) if config.q0 else robot.q_home
        settings = LiveSettings(frame=m.frame, delay=config.link.channel.delay, k3=m.k3, k4=m.k4)
        self.device = WebDevice(
            host=host, port=port, anchor=robot.fk(q0, m.ee_frame)[:3, 3], scale=m.k1, settings=settings
        )
        self.view = WebView(
            self.device.server,
            robot,
            cylinder=config.scene.cylinder,
            cylinder_height=config.scene.cylinder_height,
            handle_position=lambda: self.device.handle_position,
        )

    def on_tick(
        self,
        k: int,
        t: float,
        feedback: Delivery[SlaveFeedback] | None,
        output: MasterOutput,
        process: MasterProcess,
    ) -> None:
        """After a live master's tick: the page's gains, frame and Reset, and the drawing.

        Gains and frame go to the running controller between two ticks (a frame change
        ends the clutch session there); the delay slider has no effect on a live link,
        whose delay the slave's side injects. Reset ends the clutch session (the page put
        the handle home already). The robot is drawn at :data:`VIEW_HZ`.
        """
        changes = self.device.settings.take_changes()
        changes.pop("delay", None)
        if changes:
            process.master.set_gains(**changes)
        if self.device.take_reset():
            process.master.reset()
        if k % max(1, round(1.0 / (VIEW_HZ * process.period))) == 0:
            self.view.update(feedback, output, t)
