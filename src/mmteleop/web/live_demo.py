"""A whole session in real time with the browser as master (``python -m mmteleop.viz.live_demo``).

One process: a loop thread steps a :class:`~mmteleop.runtime.session.Session` (device
-> master -> channels -> slave -> plant, simulated robot) on the wall clock at the
physics rate (1 kHz), a view thread draws it at :data:`VIEW_HZ`, and viser serves the
page. The master device is a :class:`~mmteleop.devices.web.WebDevice`, so the page's
handle drives the simulated robot through the configured delay.

Real time: the loop keeps simulated time ``tick * dt`` level with the wall clock since
start; when it is late it steps back to back to catch up; when it is more than
:data:`MAX_LAG` behind (the machine cannot keep up), it lets the backlog go (counted in
:attr:`LiveDemo.dropped`) so the robot never fast-forwards through a burst of old input.

Live settings (frame, delay, k3, k4) are applied between two steps on the loop thread:
the master's config is replaced (a frame change also ends the clutch session, because
the pen-to-ee map changes), the delay lines get the new constant delay. Reset rebuilds
the session at its start configuration.

Until ``mmteleop master --device web`` exists this is the way to try the browser master::

    python -m mmteleop.viz.live_demo --port 8080 --delay 0.5
"""

from __future__ import annotations

import argparse
import threading
import time
from dataclasses import replace
from typing import Any

import numpy as np

from mmteleop.devices.web import LiveSettings, WebDevice
from mmteleop.kinematics import MobileManipulator
from mmteleop.model import load_robot
from mmteleop.runtime.config import RunConfig, run_config_from_dict
from mmteleop.runtime.session import Session
from mmteleop.viz.web_view import WebView

#: Rate [Hz] of the view thread.
VIEW_HZ = 30.0
#: Largest lag [s] of simulated behind wall time the loop catches up on.
MAX_LAG = 0.2
#: A live run's nominal length [s] (the recorder grows past it; the loop runs until stopped).
LIVE_DURATION = 3600.0


def live_config(config: RunConfig) -> RunConfig:
    """``config`` made fit for an open-ended live run (a long nominal duration)."""
    return replace(config, duration=max(config.duration, LIVE_DURATION))


class LiveDemo:
    """A real-time session driven from the browser (see the module docstring).

    Args:
        config: The run configuration (device table ignored: the page is the device).
        port: Port of the page.
        host: Address to serve on (``127.0.0.1``: this machine only).

    Attributes:
        device: The :class:`WebDevice` (its ``server`` serves the page).
        view: The :class:`WebView`.
        session: The running :class:`Session` (replaced on reset).
        dropped: Times the loop let a backlog of more than :data:`MAX_LAG` go.
    """

    def __init__(self, config: RunConfig, port: int = 8080, host: str = "127.0.0.1") -> None:
        self.config = live_config(config)
        self.config.validate()
        m = self.config.master
        delay = self.config.link.channel.delay
        settings = LiveSettings(frame=m.frame, delay=delay, k3=m.k3, k4=m.k4)
        # The handle rests on the end-effector's start position, so it previews the goal.
        robot = MobileManipulator(load_robot(self.config.robot_model or None))
        q0 = np.asarray(self.config.q0, float) if self.config.q0 else robot.q_home
        ee0 = robot.fk(q0, m.ee_frame)[:3, 3]
        self.device = WebDevice(host=host, port=port, anchor=ee0, scale=m.k1, settings=settings)
        self.session = self._new_session()
        self.view = WebView(
            self.device.server,
            self.session.robot,
            cylinder=self.config.scene.cylinder,
            cylinder_height=self.config.scene.cylinder_height,
            handle_position=lambda: self.device.handle_position,
        )
        self.dropped = 0
        self.resets = 0
        self._stop = threading.Event()
        self._pending: list[tuple[LiveSettings, LiveSettings]] = []
        self._pending_lock = threading.Lock()
        self.device.settings.on_change(self._on_settings)
        self._snapshot: tuple[float, Any, Any] = (0.0, None, None)

    @property
    def port(self) -> int:
        """The port the page is served on."""
        return int(self.device.server.get_port())

    def _new_session(self) -> Session:
        s = self.device.settings.value
        link = self.config.link
        cfg = replace(
            self.config,
            master=replace(self.config.master, frame=s.frame, k3=s.k3, k4=s.k4),
            link=replace(link, channel=replace(link.channel, delay=s.delay)),
        )
        self.device.last_feedback = None
        return Session(cfg, device=self.device)

    def _on_settings(self, old: LiveSettings, new: LiveSettings) -> None:
        with self._pending_lock:
            self._pending.append((old, new))

    def _apply_settings(self) -> None:
        with self._pending_lock:
            pending, self._pending = self._pending, []
        if not pending:
            return
        s = self.session
        old, new = pending[0][0], pending[-1][1]
        s.master.config = replace(s.master.config, frame=new.frame, k3=new.k3, k4=new.k4)
        if new.frame != old.frame:
            s.master.reset()  # G changes: start a new clutch session
        if new.delay != old.delay:
            s.backward.config = replace(s.backward.config, delay=new.delay)
            if s.config.link.mode == "both" and s.config.watchdog.max_age is None:
                s.forward.config = replace(s.forward.config, delay=new.delay)
                fwd = s.forward.config
                s.watchdog.max_age = fwd.delay + fwd.jitter + s.config.watchdog.timeout

    def stop(self) -> None:
        """Ask the loop and view threads to end (:meth:`run` then returns)."""
        self._stop.set()

    @property
    def stopped(self) -> bool:
        """Whether :meth:`stop` was called."""
        return self._stop.is_set()

    def _loop(self) -> None:
        dt = self.config.rates.physics_dt
        t_start = time.perf_counter()
        while not self._stop.is_set():
            if self.device.take_reset():
                self.session = self._new_session()
                self.resets += 1
                t_start = time.perf_counter()
            self._apply_settings()
            s = self.session
            target = int((time.perf_counter() - t_start) / dt)
            if target - s.tick > MAX_LAG / dt:
                self.dropped += 1
                t_start += (target - s.tick) * dt  # let the backlog go
                target = s.tick
            n = 0
            while s.tick < target and n < 50:  # re-check settings every 50 ms of steps
                s.step()
                n += 1
            if n:
                # the newest master output is the session's (no public accessor yet)
                self._snapshot = (s.tick * dt, self.device.last_feedback, s._master_out)
            else:
                time.sleep(0.0005)

    def _view_loop(self) -> None:
        period = 1.0 / VIEW_HZ
        while not self._stop.wait(period):
            t, fb, out = self._snapshot
            self.view.update(fb, out, t)

    def run(self) -> None:
        """Serve and run until :meth:`stop` (or Ctrl-C); then close the device."""
        threads = [
            threading.Thread(target=self._loop, name="mmteleop-loop", daemon=True),
            threading.Thread(target=self._view_loop, name="mmteleop-view", daemon=True),
        ]
        for th in threads:
            th.start()
        try:
            while not self._stop.wait(0.2):
                if not all(th.is_alive() for th in threads):
                    break
        except KeyboardInterrupt:
            pass
        finally:
            self._stop.set()
            for th in threads:
                th.join(timeout=2.0)
            self.device.close()


def serve_in_process(config: RunConfig, port: int = 8080, host: str = "127.0.0.1") -> None:
    """Serve the browser master and run the session in real time until Ctrl-C.

    Args:
        config: The run configuration (``[device]`` is ignored: the page is the device).
        port: Port of the page (``http://host:port``).
        host: Address to serve on.
    """
    demo = LiveDemo(config, port=port, host=host)
    print(f"mmteleop browser master: http://{host}:{demo.port}  (Ctrl-C to stop)")
    demo.run()


def main(argv: list[str] | None = None) -> None:
    """Command line of ``python -m mmteleop.viz.live_demo``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--port", type=int, default=8080)
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--config", help="run configuration TOML (defaults otherwise)")
    ap.add_argument("--delay", type=float, default=None, help="feedback delay [s]")
    ap.add_argument("--frame", choices=["ee", "base", "world"], default=None)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args(argv)
    overrides = list(args.set)
    if args.delay is not None:
        overrides.append(f"link.channel.delay={args.delay}")
    if args.frame is not None:
        overrides.append(f"master.frame={args.frame}")
    if args.config:
        from mmteleop.runtime.config import load_run_config

        config = load_run_config(args.config, overrides)
    else:
        config = run_config_from_dict({}, overrides)
    serve_in_process(config, port=args.port, host=args.host)


if __name__ == "__main__":
    main()
