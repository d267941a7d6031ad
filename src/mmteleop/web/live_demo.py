"""A whole session in real time with the browser as master (``python -m mmteleop.web.live_demo``).

One process: a loop thread steps a :class:`~mmteleop.runtime.session.Session` (device
-> master -> channels -> slave -> plant, simulated robot) on the wall clock at the
physics rate (1 kHz), a view thread draws it at :data:`VIEW_HZ`, and viser serves the
page. The master device is a :class:`~mmteleop.web.device.WebDevice`, so the page's
handle drives the simulated robot through the configured delay.

Real time: the loop keeps simulated time ``tick * dt`` level with the wall clock since
start; when it is late it steps back to back to catch up; when it is more than
:data:`MAX_LAG` behind (the machine cannot keep up), it lets the backlog go (counted in
:attr:`LiveDemo.dropped`) so the robot never fast-forwards through a burst of old input.

Live settings (frame, delay, k3, k4) are applied between two steps on the loop thread by
:meth:`Session.retune <mmteleop.runtime.session.Session.retune>` (a frame change also
ends the clutch session, because the pen-to-ee map changes). Reset rebuilds the session
at its start configuration with the current settings. ``mmteleop teleop --device web``
runs the same page as the master of two processes over Zenoh.
"""

from __future__ import annotations

import argparse
import threading
import time
from dataclasses import replace
from typing import Any

from mmteleop.runtime.config import RunConfig, run_config_from_dict
from mmteleop.runtime.session import Session
from mmteleop.web.page import WebPage
from mmteleop.web.view import VIEW_HZ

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
        device: The page's :class:`~mmteleop.web.device.WebDevice` (its ``server``
            serves the page).
        view: The page's :class:`~mmteleop.web.view.WebView`.
        session: The running :class:`Session` (replaced on reset).
        dropped: Times the loop let a backlog of more than :data:`MAX_LAG` go.
    """

    def __init__(self, config: RunConfig, port: int = 8080, host: str = "127.0.0.1") -> None:
        self.config = live_config(config)
        self.config.validate()
        page = WebPage(self.config, port=port, host=host)
        self.device, self.view = page.device, page.view
        self.session = self._new_session()
        self.dropped = 0
        self.resets = 0
        self._stop = threading.Event()
        self._snapshot: tuple[float, Any, Any, Any] = (0.0, None, None, None)

    @property
    def port(self) -> int:
        """The port the page is served on."""
        return int(self.device.server.get_port())

    def _new_session(self) -> Session:
        self.device.settings.take_changes()  # the new session starts with them all
        s = self.device.settings.value
        link = self.config.link
        cfg = replace(
            self.config,
            master=replace(self.config.master, frame=s.frame, k3=s.k3, k4=s.k4),
            link=replace(link, channel=replace(link.channel, delay=s.delay)),
        )
        self.device.last_feedback = None
        return Session(cfg, device=self.device)

    def _apply_settings(self) -> None:
        changes = self.device.settings.take_changes()
        if changes:
            self.session.retune(**changes)

    def stop(self) -> None:
        """Ask the loop and view threads to end (:meth:`run` then returns)."""
        self._stop.set()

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
                self._snapshot = (s.tick * dt, self.device.last_feedback, s.master_output, s.prediction)
            else:
                time.sleep(0.0005)

    def _view_loop(self) -> None:
        period = 1.0 / VIEW_HZ
        while not self._stop.wait(period):
            t, fb, out, prediction = self._snapshot
            self.view.update(fb, out, t, prediction)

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


def main(argv: list[str] | None = None) -> None:
    """Command line of ``python -m mmteleop.web.live_demo``."""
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
    demo = LiveDemo(config, port=args.port, host=args.host)
    print(f"mmteleop browser master: {demo.device.url}  (Ctrl-C to stop)")
    demo.run()


if __name__ == "__main__":
    main()
