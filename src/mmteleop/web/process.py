"""The live master's page in a process of its own, so the 1 kHz loop never waits for it.

:class:`PageProcess` (in the master's process) starts the page process (spawned: its
own interpreter and GIL, at a lower CPU priority) that serves the
:class:`~mmteleop.web.page.WebPage`, and waits until it serves before the loop starts
(imports, viser's start and the first drawing stay out of the loop's first ticks). It
is both the master's :class:`~mmteleop.devices.Device` and its
:data:`~mmteleop.runtime.live_master.MasterHook`; the two processes share four
lock-free blocks (:class:`~mmteleop.web.shared.SeqBlock`) and a stop flag:

- ``pen`` (page -> loop, on every drag and clutch message): the handle's interpolation
  state and the clutch bit; :meth:`PageProcess.read` interpolates it on the loop's
  clock (``time.monotonic`` is one clock for both processes);
- ``control`` (page -> loop, when changed, polled at :data:`VIEW_HZ`): frame, k3, k4 and
  the count of Resets, which :meth:`PageProcess.on_tick` hands to the running controller;
- ``view`` (loop -> page, every 33rd tick at 1 kHz): the :func:`view_array` the page draws;
- ``prediction`` (loop -> page, with ``view``): the master's predictor
  (:attr:`~mmteleop.runtime.live_master.MasterProcess.prediction`: q now, ee now, ee at
  arrival; NaN while it is off), drawn as the ghost (:mod:`mmteleop.web.ghost`);
- ``stop`` (loop -> page, once): 1 asks the page process to end. A flag it polls, not a
  ``multiprocessing.Event``: setting an Event waits for every process asleep in its
  ``wait`` to acknowledge, so a page process killed while waiting on it (almost always)
  hung the master for good in its Ctrl-C.

The page process ends with the master, or by itself when its parent is gone. A page
process that ends first is noticed within :data:`CHECK_EVERY` ticks: the master says so
on its console (``page`` event), releases the clutch and holds the pen where it was, so
the robot stops following a page nobody sees.
"""

from __future__ import annotations

import importlib.util
import multiprocessing as mp
import os
import signal
import time
from dataclasses import replace
from multiprocessing.shared_memory import SharedMemory
from typing import TYPE_CHECKING, Any

import numpy as np

from mmteleop.control.pen import DeviceState
from mmteleop.devices import DeviceUnavailableError, clip_force
from mmteleop.model import load_robot
from mmteleop.runtime.config import RunConfig
from mmteleop.web.device import FRAMES, PEN_SIZE, LiveSettings, pen_state
from mmteleop.web.shared import SeqBlock
from mmteleop.web.view import VIEW_HZ, VIEW_SIZE, view_array

if TYPE_CHECKING:
    from mmteleop.channel.message import Delivery
    from mmteleop.control.master import MasterOutput
    from mmteleop.control.messages import SlaveFeedback
    from mmteleop.runtime.live_master import MasterProcess

#: Niceness the page process adds to itself: the loops get the CPU first.
PAGE_NICE = 10
#: Longest wait [s] for the page process to serve (spawn, imports, viser's start).
START_TIMEOUT = 120.0
#: Length of the control block: frame index, delay, k3, k4, Resets, port.
CONTROL_SIZE = 6
#: Length of the prediction block: q now (10), ee now (3), ee at arrival (3), world [m].
PREDICTION_SIZE = 16
SIZES = (PEN_SIZE, CONTROL_SIZE, VIEW_SIZE, PREDICTION_SIZE, 1)
#: Ticks between two checks that the page process still runs (a ``waitpid``).
CHECK_EVERY = 100

Blocks = tuple[SeqBlock, SeqBlock, SeqBlock, SeqBlock, SeqBlock]


def _blocks(buf: memoryview | None) -> Blocks:
    """The pen, control, view, prediction and stop blocks laid out in ``buf`` (a ``SharedMemory.buf``)."""
    assert buf is not None  # an open SharedMemory's
    out, offset = [], 0
    for n in SIZES:
        out.append(SeqBlock(buf, offset, n))
        offset += SeqBlock.nbytes(n)
    return out[0], out[1], out[2], out[3], out[4]


def prediction_array(prediction: tuple[np.ndarray, np.ndarray, np.ndarray] | None) -> np.ndarray:
    """A prediction ``(q now, ee now, ee at arrival)`` as the block's (PREDICTION_SIZE,) (NaN: none)."""
    return np.full(PREDICTION_SIZE, np.nan) if prediction is None else np.concatenate(prediction)


def prediction_of(a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The prediction of a block's values (NaN: the ghost hides)."""
    return a[0:10], a[10:13], a[13:16]


def _control(s: LiveSettings, resets: int, port: int) -> np.ndarray:
    return np.array([FRAMES.index(s.frame), s.delay, s.k3, s.k4, resets, port], float)


class PageProcess:
    """The live master's page, served by a child process (see the module docstring).

    Args:
        config: The run configuration (as :class:`~mmteleop.web.page.WebPage`).
        port: Port of the page.
        host: Address to serve on (``127.0.0.1``: this machine only).

    Raises:
        DeviceUnavailableError: viser is not installed, or the page process did not
            start (its error is on stderr).
    """

    def __init__(self, config: RunConfig, port: int = 8080, host: str = "127.0.0.1") -> None:
        if importlib.util.find_spec("viser") is None:
            raise DeviceUnavailableError(
                "web", "viser is not installed; pip install 'mmteleop[live]', or use --device scripted"
            )
        self.max_force = float(load_robot(config.robot_model or None).omni.max_force)
        self.last_force = np.zeros(3)
        self._shm: SharedMemory | None = SharedMemory(
            create=True, size=sum(SeqBlock.nbytes(n) for n in SIZES)
        )
        self.pen, self.control, self.view, self.prediction, self.stop = _blocks(self._shm.buf)  # type: ignore[union-attr]
        #: Why the page is gone (its exit), once the master noticed; empty while it runs.
        self.gone = ""
        m = config.master
        self._settings = LiveSettings(frame=m.frame, delay=config.link.channel.delay, k3=m.k3, k4=m.k4)
        self._resets = 0
        self._every = 0  # ticks between two redraws (from the master's period, first tick)
        ctx = mp.get_context("spawn")
        ready = ctx.Event()
        self._proc = ctx.Process(
            target=serve,
            args=(config, port, host, self._shm.name, ready, os.getpid()),
            name="mmteleop-page",
            daemon=True,
        )
        self._proc.start()
        end = time.monotonic() + START_TIMEOUT
        while not ready.wait(0.1):
            if not self._proc.is_alive() or time.monotonic() > end:
                self.close()
                raise DeviceUnavailableError(
                    "web", f"the page process did not start (exit status {self._proc.exitcode})"
                )
        self.url = f"http://{host}:{int(self.control.read()[5])}"
        self.read(0.0)  # the loop's first read and redraw cost what later ones do
        view_array(None, None)

    # ------------------------------------------------------------------ Device

    def read(self, t: float) -> DeviceState:
        """The pen at device time ``t`` [s]: the handle (interpolated now), the clutch bit.

        Once the page process is gone (:attr:`gone`): the last pen, clutch released.
        """
        state = pen_state(self.pen.read(), t, time.monotonic())
        return replace(state, buttons=0) if self.gone else state

    def write_force(self, t: float, force: np.ndarray) -> None:
        """Keep ``force`` [N] (clipped to :attr:`max_force`); the page draws the master's."""
        self.last_force = clip_force(force, self.max_force)

    def close(self) -> None:
        """Stop the page process and free the shared memory (idempotent)."""
        self.last_force = np.zeros(3)
        if self._shm is None:
            return
        self.stop.write(np.ones(1))
        self._proc.join(timeout=5.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=5.0)
        for b in (self.pen, self.control, self.view, self.prediction, self.stop):
            b.close()
        self._shm.close()
        self._shm.unlink()
        self._shm = None

    # ------------------------------------------------------------------ MasterHook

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
        ends the clutch session there); Reset ends the clutch session (the page put the
        handle on the end-effector already). The view block is written at :data:`VIEW_HZ`.
        Every :data:`CHECK_EVERY` ticks it checks that the page process still runs.
        """
        if k % CHECK_EVERY == 0 and not self.gone and not self._proc.is_alive():
            self.gone = f"the page process ended (exit status {self._proc.exitcode})"
            process.events("page", f"{self.gone}: clutch released, the pen held; Ctrl-C exits")
        c = self.control.read_new()
        if c is not None:
            new = LiveSettings(FRAMES[int(c[0])], float(c[1]), float(c[2]), float(c[3]))
            changes = {
                n: getattr(new, n)
                for n in ("frame", "k3", "k4")
                if getattr(new, n) != getattr(self._settings, n)
            }
            self._settings = new
            if changes:
                process.master.set_gains(**changes)
            if int(c[4]) != self._resets:
                self._resets = int(c[4])
                process.master.reset()
        if not self._every:
            self._every = max(1, round(1.0 / (VIEW_HZ * process.period)))
        if k % self._every == 0:
            self.view.write(view_array(feedback, output))
            self.prediction.write(prediction_array(process.prediction))


def serve(config: RunConfig, port: int, host: str, shm_name: str, ready: Any, parent: int) -> None:
    """The page process: serve the page, publish pen and control, draw the view block."""
    from mmteleop.web.page import WebPage

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a terminal's Ctrl-C: the master stops us
    try:
        os.nice(PAGE_NICE)
    except OSError:
        pass  # not allowed here: the page runs at the loop's priority
    shm = SharedMemory(name=shm_name)
    pen, control, view, prediction, stop = _blocks(shm.buf)
    page = WebPage(config, port=port, host=host, live=True)
    dev = page.device
    dev.on_change = lambda: pen.write(dev.pen_snapshot())
    dev.on_change()
    resets = 0
    real_port = int(dev.server.get_port())
    last = _control(dev.settings.value, resets, real_port)
    control.write(last)
    ready.set()
    try:
        while os.getppid() == parent and not stop.read()[0]:
            time.sleep(1.0 / VIEW_HZ)
            dev.clutch_held  # noqa: B018 -- applies hold_timeout (publishes a release)
            resets += dev.take_reset()
            c = _control(dev.settings.value, resets, real_port)
            if not np.array_equal(c, last):
                control.write(c)
                last = c
            v = view.read_new()
            if v is not None:
                page.view.ghost.draw(prediction_of(prediction.read()))
                page.view.draw(v)
    finally:
        dev.close()
        for b in (pen, control, view, prediction, stop):
            b.close()
        shm.close()
