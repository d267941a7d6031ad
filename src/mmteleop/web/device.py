"""A master device in the browser: a draggable 6-DOF handle in a viser scene (docs/web.md).

:class:`WebDevice` serves a page (viser, optional extra ``[live]``) with a transform
handle, a clutch button and live settings; its :meth:`~WebDevice.read` reports the
handle's pose as a pen pose, so the master controller treats it like a Phantom Omni.

Handle to pen (:func:`handle_to_pen`): a handle displacement ``d`` [m] (world axes) is
the pen displacement ``d_pen = clip(A^T d / scale, -w/2, w/2)`` (joystick frame), with
``A = JOYSTICK_TO_ROBOT``, ``w`` the Omni's workspace box around its rest position and
``scale`` by default the master's ``k1``: then ``k1 d_pen = d`` in frame ``"world"``, so
the handle previews where the end-effector should go. The pen rests at ``A^T`` (pen axes
= robot axes), so in the thesis' frame ``"ee"`` ((4.15), ``G = R_pen^T``) the handle's
axes are the end-effector's; a handle rotation ``R_h`` is the pen's ``A^T R_h A R_rest``.

Clutch (bit 0), one owner: the first hold message of a page (its button, or key ``C``,
wired by a small page script to the same button) holds it for that page until that
page's click, that page's disconnect, or (only with ``hold_timeout``) silence
(:attr:`WebDevice.releases`); other pages' hold messages and clicks change nothing, and
each page's panel says who holds it. It never releases by itself while its page is
connected: on a busy machine the hold messages arrive with gaps of more than a second,
and each false release would restart the clutch session. Drag messages arrive at about
20 Hz; each new position is reached by linear interpolation over ``smoothing`` s
(:func:`pen_position`), so the damping of (4.17) sees no steps.

:meth:`WebDevice.pen_snapshot` is the whole pen state as numbers (for the page process
of :mod:`mmteleop.web.process`, which reads the pen in the loop's process), and
:attr:`WebDevice.on_change` is called after every change of it.
"""

from __future__ import annotations

import html
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any, get_args

import numpy as np
from scipy.spatial.transform import Rotation

from mmteleop.configtools import require
from mmteleop.control.master import JOYSTICK_TO_ROBOT, Frame
from mmteleop.control.pen import CLUTCH_BIT, DeviceState
from mmteleop.devices import DeviceUnavailableError, clip_force
from mmteleop.errors import InvalidInputError
from mmteleop.kinematics import omni_pose
from mmteleop.model import OmniParams, load_robot

FRAMES: tuple[Frame, ...] = get_args(Frame)

#: Rate [Hz] at which the page repeats the clutch button's hold message.
HOLD_HZ = 20.0
#: Why a held clutch was released (the keys of :attr:`WebDevice.releases`).
RELEASE_REASONS = ("click", "disconnect", "timeout")
#: Default interpolation time [s] towards each new handle pose (one drag message period).
SMOOTHING = 0.05
#: Keyboard key (``KeyboardEvent.code``) that holds the clutch.
CLUTCH_KEY = "KeyC"
#: Length [m] of the handle's arrows, and their drawn width [px]: the grab zone of an
#: arrow is a cylinder of radius 0.07 x the length around it (viser's gizmo).
HANDLE_SCALE = 0.45
HANDLE_LINE_WIDTH = 8.0
#: Colours of the workspace box: inside, and with the handle at an edge.
BOX_COLOR, EDGE_COLOR = (90, 140, 220), (235, 60, 40)
#: Title of the browser tab.
TITLE = "mmteleop — master"
#: Length of :meth:`WebDevice.pen_snapshot`: p_from (3), t_from, p_to (3), smoothing,
#: R (9), held, clipped.
PEN_SIZE = 19
#: Ranges of the live sliders: (min, max, step).
DELAY_RANGE = (0.0, 2.0, 0.05)
GAIN_RANGE = (0.1, 6.0, 0.05)

#: Pen rest orientation: pen axes = robot axes (x forward, y left, z up) in the joystick
#: frame, so that frame "ee" maps handle axes onto ee axes.
R_REST = JOYSTICK_TO_ROBOT.T.copy()


def quat_to_matrix(wxyz: object) -> np.ndarray:
    """Rotation matrix (3, 3) of a quaternion ``(w, x, y, z)`` (normalised first).

    Raises:
        InvalidInputError: Not 4 finite numbers with a non-zero norm.
    """
    q = np.asarray(wxyz, dtype=float).reshape(-1)
    if q.shape != (4,) or not np.isfinite(q).all() or np.linalg.norm(q) < 1e-12:
        raise InvalidInputError("wxyz", "4 finite numbers (w, x, y, z), not all zero", repr(wxyz))
    return Rotation.from_quat(q[[1, 2, 3, 0]]).as_matrix()


def handle_to_pen(
    displacement: object,
    rotation: object,
    scale: float,
    workspace: tuple[float, float, float] | np.ndarray,
    p_rest: np.ndarray,
    R_rest: np.ndarray = R_REST,
) -> tuple[np.ndarray, np.ndarray, bool]:
    """Map a handle pose change (world) to a pen pose (joystick frame).

    Args:
        displacement: Handle position minus its anchor (3,) [m], world axes.
        rotation: Handle orientation (3, 3) in the world, relative to its start
            (identity).
        scale: Metres of handle per metre of pen (> 0).
        workspace: Extent (3,) [m] of the pen box along the joystick x, y, z axes.
        p_rest: Pen rest position (3,) [m], the centre of the box.
        R_rest: Pen rest orientation (3, 3), ``R_joystick_pen``.

    Returns:
        ``(position, rotation, clipped)``: the pen position (3,) [m] and orientation
        (3, 3) in the joystick frame, and whether the box clipped the position.

    Raises:
        InvalidInputError: A non-finite displacement or a non-positive scale.
    """
    d = np.asarray(displacement, dtype=float).reshape(-1)
    if d.shape != (3,) or not np.isfinite(d).all():
        raise InvalidInputError("displacement", "a finite (3,) vector [m]", repr(displacement))
    if not (np.isfinite(scale) and scale > 0):
        raise InvalidInputError("scale", "a finite number > 0 [m/m]", repr(scale))
    A = JOYSTICK_TO_ROBOT
    half = 0.5 * np.asarray(workspace, dtype=float)
    raw = A.T @ d / scale
    d_pen = np.clip(raw, -half, half)
    R_h = np.asarray(rotation, dtype=float)
    return p_rest + d_pen, A.T @ R_h @ A @ R_rest, bool(np.any(d_pen != raw))


def pen_position(
    p_from: np.ndarray, t_from: float, p_to: np.ndarray, smoothing: float, now: float
) -> np.ndarray:
    """Pen position (3,) [m] at ``now`` [s]: ``p_from`` (at ``t_from``) to ``p_to`` in ``smoothing`` s."""
    if smoothing <= 0:
        return p_to
    s = min(1.0, max(0.0, (now - t_from) / smoothing))
    return p_from + s * (p_to - p_from)


def pen_state(snapshot: np.ndarray, t: float, now: float) -> DeviceState:
    """The :class:`DeviceState` (stamped ``t``) of a :meth:`WebDevice.pen_snapshot` at wall time ``now``."""
    p = pen_position(snapshot[0:3], snapshot[3], snapshot[4:7], snapshot[7], now)
    buttons = CLUTCH_BIT if snapshot[17] > 0.5 else 0
    return DeviceState(t=float(t), position=p, rotation=snapshot[8:17].reshape(3, 3), buttons=buttons)


def pen_box_in_scene(workspace: object, scale: float) -> np.ndarray:
    """Extent (3,) [m] along world x, y, z of the handle's box (the pen box, scaled)."""
    return np.abs(JOYSTICK_TO_ROBOT) @ np.asarray(workspace, dtype=float) * scale


def box_edges(extent: np.ndarray) -> np.ndarray:
    """Return the 12 edges (12, 2, 3) of a box of ``extent`` (3,) [m] centred at the origin."""
    h = 0.5 * np.asarray(extent, dtype=float)
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * h
    edges = [
        (a, b) for a in range(8) for b in range(a + 1, 8) if np.count_nonzero(corners[a] != corners[b]) == 1
    ]
    return np.array([[corners[a], corners[b]] for a, b in edges])


@dataclass(frozen=True)
class LiveSettings:
    """What the operator can change on the page while the loop runs.

    Attributes:
        frame: How pen motion maps to end-effector motion (``MasterConfig.frame``).
        delay: Constant delay [s] of the impaired path(s) of the link.
        k3: Position gain of (4.13) [1/s].
        k4: Orientation gain of (4.14) [1/s].
    """

    frame: Frame = "ee"
    delay: float = 0.0
    k3: float = 2.0
    k4: float = 3.0

    def validate(self) -> None:
        """Refuse an unknown frame, a negative delay and non-positive gains."""
        require(self.frame in FRAMES, "frame", f"expected one of {list(FRAMES)}, got {self.frame!r}")
        require(
            np.isfinite(self.delay) and self.delay >= 0,
            "delay",
            f"expected a delay >= 0 s, got {self.delay!r}",
        )
        for name in ("k3", "k4"):
            v = getattr(self, name)
            require(np.isfinite(v) and v > 0, name, f"expected a number > 0, got {v!r}")


class WebSettings:
    """Thread-safe holder of :class:`LiveSettings`.

    The page writes it (from viser's threads); the loop reads :attr:`value` (one
    attribute read: the current frozen snapshot) or applies :meth:`take_changes`.
    """

    def __init__(self, initial: LiveSettings | None = None) -> None:
        self._value = initial or LiveSettings()
        self._value.validate()
        self._taken = self._value  # the value the last take_changes() handed out
        self._lock = threading.Lock()

    @property
    def value(self) -> LiveSettings:
        """The current settings."""
        return self._value

    def update(self, **changes: Any) -> LiveSettings:
        """Change some settings; returns the new value.

        Raises:
            ConfigError: A value out of range (nothing is changed then).
            TypeError: An unknown setting name.
        """
        with self._lock:
            new = replace(self._value, **changes)
            new.validate()
            self._value = new
        return new

    def take_changes(self) -> dict[str, Any]:
        """The settings changed since the last call, ``{name: new value}`` (empty: none).

        For the one loop that applies them between its steps: any number of page events
        between two calls come out as one net change.
        """
        if self._value is self._taken:  # the loop's every tick: no lock
            return {}
        with self._lock:
            old, new = self._taken, self._value
            self._taken = new
        return {name: v for name, v in vars(new).items() if vars(old)[name] != v}


def _clutch_key_script(button_id: str, key: str) -> str:
    """HTML whose inline handler makes ``key`` press and release the clutch button.

    It also titles the tab :data:`TITLE`.

    It also clicks the button when the browser cancels a pointer on it or takes the
    pointer's capture away from it: viser's button then stops its hold messages without
    a click, and the click is what releases the clutch.

    Viser has no key events; its HTML element sets ``innerHTML``, where a ``<script>``
    does not run but an ``onerror`` handler of an image does. ``data:,`` is not a
    decodable image, so the handler runs without any request leaving the page. The
    script dispatches pointer events on the button, so the key takes the button's own
    hold path. It listens on the window in the capture phase, whatever has focus: a
    slider's number box keeps its other keys, but C holds the clutch (and types no "c").
    """
    js = (
        "(function(){if(window.__mmClutch)return;window.__mmClutch=1;"
        f"document.title={TITLE!r};"
        f"var id={button_id!r},key={key!r},down=false;"
        "function b(){return document.getElementById(id);}"
        "window.addEventListener('keydown',function(e){if(e.code!==key)return;"
        "e.preventDefault();e.stopPropagation();"
        "if(e.repeat||down)return;var el=b();if(!el)return;"
        "down=true;el.dispatchEvent(new PointerEvent('pointerdown',"
        "{bubbles:true,button:0,pointerId:9001,isPrimary:true}));},true);"
        "function up(){if(!down)return;down=false;var el=b();if(el)el.dispatchEvent("
        "new PointerEvent('pointerup',{bubbles:true,button:0,pointerId:9001}));if(el)el.click();}"
        "window.addEventListener('keyup',function(e){if(e.code===key){e.stopPropagation();up();}},true);"
        "window.addEventListener('blur',up);"
        # the hold ends in the page without a click (viser stops its hold timer on
        # these two): click, so the release reaches the device
        "function lost(e){var el=b();if(el&&el.contains(e.target)&&!down)el.click();}"
        "document.addEventListener('pointercancel',lost,true);"
        "document.addEventListener('lostpointercapture',lost,true);})()"
    )
    return f'<img src="data:," alt="" style="display:none" onerror="{html.escape(js)}">'


class WebDevice:
    """The browser master: a viser transform handle as the pen (see the module docstring).

    Args:
        server: A running ``viser.ViserServer`` to add the handle and GUI to; ``None``
            starts one on ``host:port``.
        host: Address to serve on when ``server`` is None (``127.0.0.1``: this machine
            only; ``0.0.0.0`` to let others on the network connect).
        port: Port to serve on when ``server`` is None.
        anchor: World position (3,) [m] of the handle at rest (the centre of its box);
            the end-effector's home position is a good choice.
        scale: Metres of handle per metre of pen; the master's ``k1`` by default.
        settings: Initial live settings.
        params: Omni constants (workspace, rest pose, force limit); the packaged Omni by
            default.
        hold_timeout: ``None`` (default): a held clutch releases on a click or the
            holding page's disconnect only; a time [s]: also after that long without a
            hold message (a deadman for a page that stays connected but goes silent; on
            a busy machine it releases falsely, see the module docstring).
        smoothing: Interpolation time [s] towards each new handle pose.
        clock: Monotonic wall clock [s] (injectable for tests).
        show_delay: Whether the page has the Delay slider (not in the live master,
            whose delays the link injects at its receivers).

    Attributes:
        on_change: Called (no arguments) after every change of :meth:`pen_snapshot`.
        reset_to: Where Reset puts the handle: a callable returning a world position
            (3,) [m] (the live page: the robot's end-effector, so handle and robot
            agree), or ``None``: its anchor.

    Raises:
        DeviceUnavailableError: viser is not installed.
        InvalidInputError: A bad anchor, scale, timeout or smoothing time.
    """

    def __init__(
        self,
        server: Any = None,
        *,
        host: str = "127.0.0.1",
        port: int = 8080,
        anchor: object = (0.864, 0.0, 0.514),
        scale: float = 5.0,
        settings: LiveSettings | None = None,
        params: OmniParams | None = None,
        hold_timeout: float | None = None,
        smoothing: float = SMOOTHING,
        clock: Callable[[], float] = time.monotonic,
        show_delay: bool = True,
    ) -> None:
        a = np.asarray(anchor, dtype=float).reshape(-1)
        if a.shape != (3,) or not np.isfinite(a).all():
            raise InvalidInputError("anchor", "a finite (3,) world position [m]", repr(anchor))
        if not (np.isfinite(scale) and scale > 0):
            raise InvalidInputError("scale", "a finite number > 0 [m of handle per m of pen]", repr(scale))
        if hold_timeout is not None and not (np.isfinite(hold_timeout) and hold_timeout > 0):
            raise InvalidInputError("hold_timeout", "None or a time > 0 s", repr(hold_timeout))
        if not (np.isfinite(smoothing) and smoothing >= 0):
            raise InvalidInputError("smoothing", "a time >= 0 s", repr(smoothing))
        params = params or load_robot().omni
        self.params = params
        self.max_force = float(params.max_force)
        self.anchor = a
        self.scale = float(scale)
        self.workspace = np.asarray(params.workspace, dtype=float)
        self.p_rest, _ = omni_pose(np.zeros(6), params)
        self.hold_timeout = None if hold_timeout is None else float(hold_timeout)
        self.smoothing = float(smoothing)
        self.settings = WebSettings(settings)
        self._clock = clock
        self._lock = threading.Lock()
        self.on_change: Callable[[], None] | None = None
        self.reset_to: Callable[[], object] | None = None
        # Interpolation state: from (p_from at t_from) to p_to over `smoothing`.
        p0, R0, _ = handle_to_pen(np.zeros(3), np.eye(3), self.scale, self.workspace, self.p_rest)
        self._p_from = p0
        self._p_to = p0
        self._R = R0
        self._t_from = -np.inf
        self._clipped = False
        self._clutch_lock = threading.Lock()
        self._last_hold = -np.inf
        self._held = False
        self._holder: int | None = None  # client id of the page holding the clutch
        self.releases = dict.fromkeys(RELEASE_REASONS, 0)
        self.last_release: str | None = None
        self._reset = False
        self.last_force = np.zeros(3)
        self.last_feedback: Any = None
        self.closed = False
        self.handle_position = a.copy()
        self._own_server = server is None
        self._host = host
        self._clutch_notes: dict[int, Any] = {}  # client id -> its "who holds" markdown
        self.server = server if server is not None else self._start_server(host, port)
        self._build_gui(show_delay)

    # ------------------------------------------------------------------ page

    @staticmethod
    def _start_server(host: str, port: int) -> Any:
        try:
            import viser
        except ImportError:
            raise DeviceUnavailableError(
                "web",
                "viser is not installed; pip install 'mmteleop[live]', or use --device scripted "
                "(or --device omni with a Phantom Omni)",
            ) from None
        return viser.ViserServer(host=host, port=port, verbose=False)

    def _build_gui(self, show_delay: bool) -> None:
        srv = self.server
        box = pen_box_in_scene(self.workspace, self.scale)
        self.box_handle = srv.scene.add_line_segments(
            "/master/workspace",
            points=box_edges(box),
            colors=BOX_COLOR,
            thickness=0.004,
            position=tuple(self.anchor),
        )
        self.handle = srv.scene.add_transform_controls(
            "/master/handle",
            scale=HANDLE_SCALE,
            line_width=HANDLE_LINE_WIDTH,
            depth_test=False,
            position=tuple(self.anchor),
        )

        # async, for the same reason as the clutch below: the drag's last pose must not
        # be overtaken by an earlier one
        async def on_handle(event: Any) -> None:
            self._on_handle(event)

        self.handle.on_update(on_handle)
        s = self.settings.value
        gui = srv.gui
        self.clutch_button = gui.add_button(
            "Clutch (hold, or hold key C)", color="teal", hint="Hold to drive the robot"
        )

        # async: run on viser's event loop in arrival order, so a late hold message can
        # never overtake the release (a thread pool could reorder them)
        async def on_hold(event: Any) -> None:
            self.clutch_pulse(event.client_id)

        async def on_release(event: Any) -> None:
            self.clutch_release(event.client_id)

        async def on_connect(client: Any) -> None:
            self._clutch_notes[client.client_id] = client.gui.add_markdown(
                "", order=self.clutch_button.order + 0.01
            )
            self._show_holder()

        async def on_disconnect(client: Any) -> None:
            self._clutch_notes.pop(client.client_id, None)
            self.client_disconnected(client.client_id)

        self.clutch_button.on_hold(on_hold, callback_hz=HOLD_HZ)
        self.clutch_button.on_click(on_release)
        srv.on_client_connect(on_connect)
        srv.on_client_disconnect(on_disconnect)
        gui.add_html(_clutch_key_script(self.clutch_button._impl.uuid, CLUTCH_KEY))
        self.edge_hint = gui.add_markdown(
            "**Handle at the edge of its box** (the Omni's workspace): the pen stops there. "
            "Drag it back inside, or let go of the clutch and press Reset.",
            visible=False,
        )
        self.frame_dropdown = gui.add_dropdown("Frame", FRAMES, initial_value=s.frame)
        self.delay_slider = gui.add_slider(
            "Delay [s]", *DELAY_RANGE, initial_value=s.delay, visible=show_delay
        )
        self.k3_slider = gui.add_slider("k3 [1/s]", *GAIN_RANGE, initial_value=s.k3)
        self.k4_slider = gui.add_slider("k4 [1/s]", *GAIN_RANGE, initial_value=s.k4)
        self.reset_button = gui.add_button(
            "Reset", color="red", hint="Put the handle on the robot's end-effector"
        )
        self.frame_dropdown.on_update(lambda _e: self._set(frame=self.frame_dropdown.value))
        self.delay_slider.on_update(lambda _e: self._set(delay=float(self.delay_slider.value)))
        self.k3_slider.on_update(lambda _e: self._set(k3=float(self.k3_slider.value)))
        self.k4_slider.on_update(lambda _e: self._set(k4=float(self.k4_slider.value)))
        self.reset_button.on_click(lambda _e: self.request_reset())

    def _set(self, **changes: Any) -> None:
        try:
            self.settings.update(**changes)
        except ValueError:
            pass  # the sliders' ranges keep values valid; a stale event is ignored

    def _on_handle(self, event: Any) -> None:
        target = event.target
        self.handle_moved(np.asarray(target.position), np.asarray(target.wxyz))

    # ------------------------------------------------------------------ inputs

    def _show_holder(self) -> None:
        """Write each page's "who holds the clutch" line (after a change of holder)."""
        holder = self._holder if self._held else None
        for cid, note in list(self._clutch_notes.items()):
            if holder is None:
                text = "Clutch free" if not self._held else "Clutch held (by a script)"
            elif holder == cid:
                text = f"**You hold the clutch** (page {cid})"
            else:
                text = (
                    f"**Page {holder} holds the clutch**: yours waits until it lets go (you are page {cid})"
                )
            note.content = text

    def handle_moved(self, position: object, wxyz: object) -> None:
        """Take the handle at ``position`` (3,) [m] with orientation ``wxyz`` (world).

        The path the browser's drag events take; usable from scripts too. A non-finite
        pose is ignored (the pen keeps its last pose).
        """
        p = np.asarray(position, dtype=float).reshape(-1)
        try:
            R_h = quat_to_matrix(wxyz)
            pen_p, pen_R, clipped = handle_to_pen(
                p - self.anchor, R_h, self.scale, self.workspace, self.p_rest
            )
        except InvalidInputError:
            return
        now = self._clock()
        with self._lock:
            self._p_from = self._position_at(now)
            self._t_from = now
            self._p_to = pen_p
            self._R = pen_R
            edge = clipped != self._clipped
            self._clipped = clipped
            self.handle_position = p.copy()
        if edge:  # the box turns red and the hint shows while the pen is clipped
            color = EDGE_COLOR if clipped else BOX_COLOR
            self.box_handle.colors = np.array(color, np.uint8)  # one colour, as created
            self.edge_hint.visible = clipped
        self._clutch_changed(holder=False)

    def clutch_pulse(self, client_id: int | None = None) -> None:
        """One hold message from the page ``client_id``: the clutch is held from now.

        Unless another page holds it: then nothing changes.
        """
        with self._clutch_lock:
            if self._held and self._holder is not None and client_id != self._holder:
                return
            new = not self._held
            self._last_hold = self._clock()
            self._held = True
            self._holder = client_id
        if new:
            self._clutch_changed()

    def clutch_release(self, client_id: int | None = None) -> None:
        """Release the clutch at once (the button's click: let go, or the pointer lost).

        Unless another page than ``client_id`` holds it (``None``: a script, always).
        """
        with self._clutch_lock:
            if client_id is not None and self._holder is not None and client_id != self._holder:
                return
            released = self._release("click")
        if released:
            self._clutch_changed()

    def client_disconnected(self, client_id: int | None) -> None:
        """Release the clutch if the page ``client_id`` held it (its websocket closed)."""
        with self._clutch_lock:
            released = (self._holder is None or self._holder == client_id) and self._release("disconnect")
        if released:
            self._clutch_changed()

    def _release(self, reason: str) -> bool:
        """Release a held clutch and count ``reason``; whether it was held.

        The caller holds ``_clutch_lock``, and calls :meth:`_clutch_changed` after it on True.
        """
        if not self._held:
            return False
        self._held = False
        self._holder = None
        self.releases[reason] += 1
        self.last_release = reason
        return True

    def _clutch_changed(self, holder: bool = True) -> None:
        """After a change of the pen state: the pages' "who holds" lines, :attr:`on_change`."""
        if holder:
            self._show_holder()
        if self.on_change is not None:
            self.on_change()

    def _clutch_at(self, now: float) -> bool:
        """Whether the clutch is held at wall time ``now`` (applies ``hold_timeout``)."""
        with self._clutch_lock:
            timed_out = (
                self._held and self.hold_timeout is not None and now - self._last_hold >= self.hold_timeout
            ) and self._release("timeout")
            held = self._held
        if timed_out:
            self._clutch_changed()
        return held

    def request_reset(self) -> None:
        """Put the handle on :attr:`reset_to` (or its anchor) and ask for a reset.

        The handle is unrotated; the loop takes the request with :meth:`take_reset`.

        In this order, so that a loop taking the reset finds the handle there already.
        """
        self.recentre(None if self.reset_to is None else self.reset_to())
        self._reset = True

    @property
    def url(self) -> str:
        """Address of the page."""
        return f"http://{self._host}:{self.server.get_port()}"

    def recentre(self, anchor: object = None) -> None:
        """Move the handle (in the page and here) to its anchor, unrotated.

        A new ``anchor`` (3,) [m] moves the anchor and its box there first (a non-finite
        one is ignored).
        """
        a = None if anchor is None else np.asarray(anchor, dtype=float).reshape(-1)
        if a is not None and a.shape == (3,) and np.isfinite(a).all():
            self.anchor = a
            self.box_handle.position = tuple(a)
        self.handle.position = tuple(self.anchor)
        self.handle.wxyz = (1.0, 0.0, 0.0, 0.0)
        self.handle_moved(self.anchor, (1.0, 0.0, 0.0, 0.0))

    @property
    def reset_requested(self) -> bool:
        """Whether the page asked for a reset not yet taken by :meth:`take_reset`."""
        return self._reset

    def take_reset(self) -> bool:
        """Return whether a reset was requested, and clear the request."""
        r, self._reset = self._reset, False
        return r

    @property
    def clutch_held(self) -> bool:
        """Whether the clutch is held now (see the module docstring for what releases it)."""
        return self._clutch_at(self._clock())

    @property
    def clipped(self) -> bool:
        """Whether the newest handle position lay outside the pen box (and was clipped)."""
        return self._clipped

    # ------------------------------------------------------------------ Device

    def _position_at(self, now: float) -> np.ndarray:
        return pen_position(self._p_from, self._t_from, self._p_to, self.smoothing, now)

    def pen_snapshot(self) -> np.ndarray:
        """The pen state (:data:`PEN_SIZE`,): what :func:`pen_state` turns into a reading."""
        held = self._clutch_at(self._clock())
        with self._lock:
            return np.concatenate(
                [
                    self._p_from,
                    [self._t_from],
                    self._p_to,
                    [self.smoothing],
                    self._R.ravel(),
                    [held, self._clipped],
                ]
            )

    def read(self, t: float) -> DeviceState:
        """Return the pen at time ``t`` [s]: the (interpolated) handle pose, the clutch bit.

        ``t`` is stamped on the sample; the interpolation runs on the wall clock, as the
        browser's messages do.
        """
        now = self._clock()
        with self._lock:
            p = self._position_at(now)
            R = self._R
        held = self._clutch_at(now)
        return DeviceState(t=float(t), position=p, rotation=R, buttons=CLUTCH_BIT if held else 0)

    def write_force(self, t: float, force: np.ndarray) -> None:
        """Keep ``force`` [N] (joystick frame, clipped to :attr:`max_force`) for the view.

        A browser cannot push back; the view draws it as an arrow at the handle.
        """
        self.last_force = clip_force(force, self.max_force)

    def observe(self, t: float, feedback: Any) -> None:
        """Keep the newest delivered feedback (the loop calls this each master tick)."""
        if feedback is not None:
            self.last_feedback = feedback

    def close(self) -> None:
        """Zero the force and stop the server if this device started it."""
        self.last_force = np.zeros(3)
        if not self.closed:
            self.closed = True
            if self._own_server:
                self.server.stop()
