"""Browser master and view: the handle-to-pen map, live settings, the device, the view,
and an end-to-end run with a real headless Chromium driving the real page."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import largest_canvas
from scipy.spatial.transform import Rotation

from mmteleop.channel.message import Delivery, Message
from mmteleop.control.master import JOYSTICK_TO_ROBOT, MasterConfig, MasterController
from mmteleop.control.messages import SlaveFeedback
from mmteleop.control.pen import CLUTCH_BIT, DeviceState
from mmteleop.errors import ConfigError, InvalidInputError
from mmteleop.kinematics import omni_pose
from mmteleop.model import load_robot
from mmteleop.web.device import (
    HANDLE_SCALE,
    R_REST,
    LiveSettings,
    WebSettings,
    handle_to_pen,
    pen_box_in_scene,
    quat_to_matrix,
)

OMNI = load_robot().omni
WS = np.asarray(OMNI.workspace)
P_REST, _ = omni_pose(np.zeros(6))
ARTIFACTS = Path(__file__).parent / "artifacts"
CHROMIUM = "/usr/bin/chromium"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def feedback(T: np.ndarray, q: np.ndarray | None = None) -> Delivery:
    fb = SlaveFeedback(
        q=np.zeros(10) if q is None else q, T_world_ee=T, base_moving=False, manipulability=0.02
    )
    return Delivery(Message(seq=0, t_send=0.0, payload=fb), age=0.0)


def master_change(frame: str, pen0, pen1, T=None, k1=5.0):
    """desired_change and rotation_error of the real master for a pen move pen0 -> pen1."""
    ctrl = MasterController(MasterConfig(frame=frame, k1=k1, Bm=0.0))
    fb = feedback(np.eye(4) if T is None else T)
    ctrl.step(0.0, DeviceState(0.0, pen0[0], pen0[1], CLUTCH_BIT), fb)
    out = ctrl.step(0.001, DeviceState(0.001, pen1[0], pen1[1], CLUTCH_BIT), fb)
    return out


# ---------------------------------------------------------------- handle -> pen map


def test_world_frame_ee_moves_like_the_handle_times_k1_over_scale():
    """Through the real master (frame world): desired ee change = k1 / scale x handle move."""
    rng = np.random.default_rng(1)
    box = pen_box_in_scene(WS, 5.0)
    rest = handle_to_pen(np.zeros(3), np.eye(3), 5.0, WS, P_REST)
    for scale in (5.0, 2.5):
        for _ in range(20):
            d = rng.uniform(-0.45, 0.45, 3) * box * (scale / 5.0)  # inside the box
            pen = handle_to_pen(d, np.eye(3), scale, WS, P_REST)
            assert not pen[2]
            out = master_change("world", rest[:2], pen[:2])
            np.testing.assert_allclose(out.desired_change, 5.0 / scale * d, atol=1e-12)


def test_ee_frame_at_aligned_ee_equals_world_frame():
    """Pen rest orientation A^T: frame "ee" maps handle axes onto ee axes."""
    rest = handle_to_pen(np.zeros(3), np.eye(3), 5.0, WS, P_REST)
    d = np.array([0.1, -0.2, 0.15])
    pen = handle_to_pen(d, np.eye(3), 5.0, WS, P_REST)
    for frame in ("ee", "world", "base"):
        out = master_change(frame, rest[:2], pen[:2])
        np.testing.assert_allclose(out.desired_change, d, atol=1e-12, err_msg=frame)


def test_handle_rotation_is_the_same_turn_for_the_master():
    rest = handle_to_pen(np.zeros(3), np.eye(3), 5.0, WS, P_REST)
    rv = np.array([0.2, -0.1, 0.3])
    pen = handle_to_pen(np.zeros(3), Rotation.from_rotvec(rv).as_matrix(), 5.0, WS, P_REST)
    for frame in ("world", "ee"):
        out = master_change(frame, rest[:2], pen[:2])
        # rotation_error = theta_meas - k2 theta* = -theta* (ee did not turn)
        np.testing.assert_allclose(-out.rotation_error, rv, atol=1e-9, err_msg=frame)


def test_pen_is_clipped_to_the_omni_workspace_box():
    box = pen_box_in_scene(WS, 5.0)
    np.testing.assert_allclose(box, [0.35, 0.8, 0.6])  # 70 x 160 x 120 mm, 5 times
    d = np.array([1.0, -2.0, 0.1])  # x, y beyond the box, z inside
    p, R, clipped = handle_to_pen(d, np.eye(3), 5.0, WS, P_REST)
    assert clipped
    d_pen = p - P_REST
    # world x -> joystick -z (extent 70 mm), world y -> joystick -x (160 mm), z -> y
    np.testing.assert_allclose(d_pen, [0.08, 0.02, -0.035], atol=1e-12)
    np.testing.assert_allclose(R, R_REST)
    assert np.all(np.abs(d_pen) <= WS / 2 + 1e-15)


def test_bad_handle_input_is_refused_with_the_argument_named():
    with pytest.raises(InvalidInputError, match="argument 'displacement'"):
        handle_to_pen([np.nan, 0, 0], np.eye(3), 5.0, WS, P_REST)
    with pytest.raises(InvalidInputError, match="argument 'scale'"):
        handle_to_pen(np.zeros(3), np.eye(3), 0.0, WS, P_REST)
    with pytest.raises(InvalidInputError, match="argument 'wxyz'"):
        quat_to_matrix((0, 0, 0, 0))


def test_quaternion_matches_scipy():
    for q in Rotation.random(10, random_state=3):
        xyzw = q.as_quat()
        wxyz = np.r_[xyzw[3], xyzw[:3]] * 2.5  # not normalised on purpose
        np.testing.assert_allclose(quat_to_matrix(wxyz), q.as_matrix(), atol=1e-12)


def test_rest_orientation_is_a_rotation():
    np.testing.assert_allclose(R_REST @ R_REST.T, np.eye(3), atol=1e-15)
    assert np.isclose(np.linalg.det(R_REST), 1.0)
    np.testing.assert_allclose(R_REST, JOYSTICK_TO_ROBOT.T)


# ---------------------------------------------------------------- live settings


def test_settings_validate_and_refuse_without_changing():
    s = WebSettings(LiveSettings(frame="world"))
    assert s.update(k3=0.5) == LiveSettings(frame="world", k3=0.5)
    with pytest.raises(ConfigError, match="configuration 'delay': expected a delay >= 0 s, got -1"):
        s.update(delay=-1.0)
    with pytest.raises(ConfigError, match="configuration 'frame': expected one of"):
        s.update(frame="tool")
    assert s.value == LiveSettings(frame="world", k3=0.5)  # unchanged by refused updates
    assert s.take_changes() == {"k3": 0.5}


def test_settings_updates_from_threads_are_not_lost():
    """Four threads each write their own setting 200 times: every last write survives
    (an update read-modify-writes the whole frozen value, so an unlocked one would undo
    another thread's)."""
    s = WebSettings()
    frames = ("ee", "base", "world")
    writes = {
        "k3": lambda j: 0.1 + j * 1e-3,
        "k4": lambda j: 0.2 + j * 1e-3,
        "delay": lambda j: j * 1e-3,
        "frame": lambda j: frames[j % 3],
    }

    def bump(name):
        for j in range(200):
            s.update(**{name: writes[name](j)})

    ths = [threading.Thread(target=bump, args=(n,)) for n in writes]
    for t in ths:
        t.start()
    for t in ths:
        t.join()
    assert s.value == LiveSettings(**{n: f(199) for n, f in writes.items()})


def test_settings_take_changes_hands_out_each_net_change_once():
    s = WebSettings(LiveSettings(frame="world"))
    assert s.take_changes() == {}
    s.update(k3=0.5)
    s.update(k3=0.7, delay=0.2)
    s.update(delay=0.0)  # back where it was: no change to apply
    assert s.take_changes() == {"k3": 0.7}
    assert s.take_changes() == {}
    s.update(frame="base", k4=1.0)
    assert s.take_changes() == {"frame": "base", "k4": 1.0}


# ---------------------------------------------------------------- device and view

try:
    import viser
except ImportError:  # the optional extra [live]
    viser = None
needs_viser = pytest.mark.skipif(viser is None, reason="viser missing: pip install 'mmteleop[live]'")


class FakeClock:
    """Settable time for the device's wall-clock logic (the device itself is real)."""

    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


@pytest.fixture(scope="module")
def server():
    srv = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
    yield srv
    srv.stop()


@needs_viser
def test_device_clutch_holds_until_a_click_or_the_holders_disconnect(server):
    """By default silence does not release: a stalled page (or server) keeps the clutch."""
    from mmteleop.web.device import WebDevice

    clock = FakeClock()
    dev = WebDevice(server, anchor=(0.8, 0.0, 0.5), clock=clock)
    assert dev.hold_timeout is None and not dev.read(0.0).clutch
    dev.clutch_pulse(client_id=7)
    clock.t += 600.0  # ten minutes without a hold message
    assert dev.read(1.0).clutch and dev.clutch_held
    dev.client_disconnected(8)  # another page went away: not the holder
    assert dev.clutch_held
    dev.client_disconnected(7)
    assert not dev.clutch_held and dev.last_release == "disconnect"
    dev.clutch_pulse(client_id=8)
    dev.clutch_release()  # the click of letting go
    dev.clutch_release()  # a second click (the page's lost-capture one): nothing more
    assert not dev.read(2.0).clutch
    assert dev.releases == {"click": 1, "disconnect": 1, "timeout": 0}
    dev.close()


@needs_viser
def test_device_clutch_holds_for_the_timeout_and_interpolates(server):
    from mmteleop.web.device import WebDevice

    clock = FakeClock()
    dev = WebDevice(server, anchor=(0.8, 0.0, 0.5), clock=clock, hold_timeout=0.25, smoothing=0.05)
    s0 = dev.read(0.0)
    assert not s0.clutch
    np.testing.assert_allclose(s0.position, P_REST)
    dev.clutch_pulse()
    clock.t += 0.2
    assert dev.read(0.2).clutch
    clock.t += 0.06
    assert not dev.read(0.26).clutch  # 0.26 s since the last hold message
    assert dev.releases["timeout"] == 1 and dev.last_release == "timeout"
    dev.clutch_pulse()
    assert dev.clutch_held
    dev.clutch_release()  # the click of letting go: released at once
    assert not dev.clutch_held and not dev.read(0.3).clutch
    assert dev.releases == {"click": 1, "disconnect": 0, "timeout": 1}
    dev.handle_moved((0.8, 0.0, 0.7), (1, 0, 0, 0))  # +0.2 m up = +0.04 m joystick y
    clock.t += 0.025
    np.testing.assert_allclose(dev.read(0).position - P_REST, [0, 0.02, 0], atol=1e-12)
    clock.t += 0.05
    np.testing.assert_allclose(dev.read(0).position - P_REST, [0, 0.04, 0], atol=1e-12)
    dev.handle_moved((np.nan, 0, 0), (1, 0, 0, 0))  # ignored
    np.testing.assert_allclose(dev.read(0).position - P_REST, [0, 0.04, 0], atol=1e-12)
    dev.write_force(0.0, np.array([10.0, 0, 0]))
    np.testing.assert_allclose(dev.last_force, [OMNI.max_force, 0, 0])
    assert not dev.reset_requested
    dev.request_reset()
    assert dev.take_reset() and not dev.reset_requested
    clock.t += 1.0
    np.testing.assert_allclose(dev.read(0).position, P_REST, atol=1e-12)  # recentred
    dev.close()
    assert np.all(dev.last_force == 0)


@needs_viser
def test_device_refuses_bad_construction(server):
    from mmteleop.web.device import WebDevice

    with pytest.raises(InvalidInputError, match="argument 'anchor'"):
        WebDevice(server, anchor=(0, 0))
    with pytest.raises(InvalidInputError, match="argument 'scale'"):
        WebDevice(server, scale=-1.0)
    with pytest.raises(InvalidInputError, match="argument 'hold_timeout'"):
        WebDevice(server, hold_timeout=0.0)
    with pytest.raises(InvalidInputError, match="argument 'smoothing'"):
        WebDevice(server, smoothing=float("nan"))


@needs_viser
def test_view_shows_force_arrow_above_threshold_and_the_desired_pose(server, mm):
    from mmteleop.web.view import WebView

    view = WebView(server, mm, cylinder=(1.5, 0.0, 0.2))
    q = mm.q_home
    T = mm.fk(q, "ee")
    ctrl = MasterController(MasterConfig(frame="world", Bm=0.0))
    fb = feedback(T, q)
    pen0 = handle_to_pen(np.zeros(3), np.eye(3), 5.0, WS, P_REST)
    ctrl.step(0.0, DeviceState(0.0, pen0[0], pen0[1], CLUTCH_BIT), fb)
    d = np.array([0.0, 0.1, 0.05])
    pen = handle_to_pen(d, np.eye(3), 5.0, WS, P_REST)
    out = ctrl.step(0.001, DeviceState(0.001, pen[0], pen[1], CLUTCH_BIT), fb)
    shown = view.update(fb, out, 0.001)
    assert shown.force_visible and view.force_visible and view.arrow.visible
    np.testing.assert_allclose(view.desired.position, T[:3, 3] + d, atol=1e-9)
    assert view.desired.visible
    assert view.status_text.startswith("fixed base | P_a 0.0200 (77 % of best)")
    # the arrow points like the force, joystick axes mapped to the world, from the ee
    pts = np.asarray(view.arrow.points, float)[0]
    direction = (pts[1] - pts[0]) / np.linalg.norm(pts[1] - pts[0])
    f_world = JOYSTICK_TO_ROBOT @ out.force
    np.testing.assert_allclose(direction, f_world / np.linalg.norm(f_world), atol=1e-5)
    # eps_m = G^T (p* - p~/k1) lies along the pen move, F = -Km eps_m: the arrow pulls
    # the handle back towards where the (delayed) robot is, against d
    assert f_world @ d < -0.9 * np.linalg.norm(f_world) * np.linalg.norm(d)


@needs_viser
def test_view_hides_small_forces(server, mm):
    from mmteleop.web.view import FORCE_THRESHOLD, WebView

    view = WebView(server, mm)
    T = mm.fk(mm.q_home, "ee")
    ctrl = MasterController(MasterConfig(frame="world", Bm=0.0, Km=100.0))
    fb = feedback(T, mm.q_home)
    pen0 = handle_to_pen(np.zeros(3), np.eye(3), 5.0, WS, P_REST)
    ctrl.step(0.0, DeviceState(0.0, pen0[0], pen0[1], CLUTCH_BIT), fb)
    tiny = np.array([0.0, 0.0, 0.5 * FORCE_THRESHOLD / 100.0 * 5.0])  # |F| = half threshold
    pen = handle_to_pen(tiny, np.eye(3), 5.0, WS, P_REST)
    out = ctrl.step(0.001, DeviceState(0.001, pen[0], pen[1], CLUTCH_BIT), fb)
    assert 0 < np.linalg.norm(out.force) < FORCE_THRESHOLD
    assert not view.update(fb, out).force_visible and not view.arrow.visible
    assert not view.update(None, None).force_visible  # nothing yet: nothing drawn


@needs_viser
def test_page_hook_retunes_resets_and_draws_the_running_live_master(mm):
    """The page process as a live master's hook: the settings and Resets it publishes
    reach the running controller (the twist scales with k3 within one clutch session, a
    frame change and Reset each start a new clutch session), and the view block it draws
    gets the tick's feedback and output every 33rd tick of 1 kHz."""
    pytest.importorskip("zenoh", reason="the live master needs the [live] extra")
    from mmteleop.runtime.config import run_config_from_dict
    from mmteleop.runtime.live_master import MasterProcess
    from mmteleop.runtime.realtime import live_link_config
    from mmteleop.web.process import PageProcess, _control
    from mmteleop.web.view import view_array

    cfg = run_config_from_dict({"master": {"frame": "world", "k3": 2.0}})
    pp = PageProcess(cfg, port=free_port())
    proc = MasterProcess(cfg, live_link_config(cfg, "master"), pp, hooks=(pp.on_tick,))
    fb = feedback(mm.fk(mm.q_home, "ee"), mm.q_home)
    rest = handle_to_pen(np.zeros(3), np.eye(3), 5.0, WS, P_REST)
    moved = handle_to_pen(np.array([0.1, 0.0, 0.05]), np.eye(3), 5.0, WS, P_REST)
    port = int(pp.url.rsplit(":", 1)[1])
    settings, resets = LiveSettings(frame="world", k3=2.0), 0
    drawn = SeqBlockReader(pp)
    k = 0

    def page_publishes(reset=False, **changes):
        """What the page process writes after its sliders or Reset."""
        nonlocal settings, resets
        settings = LiveSettings(**{**vars(settings), **changes})
        resets += reset
        pp.control.write(_control(settings, resets, port))

    def tick(pen):
        nonlocal k
        out = proc.master.step(k * 0.001, DeviceState(k * 0.001, pen[0], pen[1], CLUTCH_BIT), fb)
        pp.on_tick(k, k * 0.001, fb, out, proc)
        k += 1
        return out

    try:
        tick(rest)  # the clutch session starts here
        v2 = tick(moved).command.twist_ee[:3]
        assert np.linalg.norm(v2) > 0.1
        page_publishes(k3=0.5)
        tick(moved)  # the hook applies it after this tick
        v05 = tick(moved).command.twist_ee[:3]
        np.testing.assert_allclose(v05, 0.25 * v2, rtol=1e-9)  # (4.13): v* = -k3 (...)
        page_publishes(frame="base")
        tick(moved)
        assert np.linalg.norm(tick(moved).desired_change) < 1e-12  # a new session at the pen
        tick(rest)
        assert np.linalg.norm(tick(rest).desired_change) > 0.05
        page_publishes(reset=True)
        tick(rest)
        assert np.linalg.norm(tick(rest).desired_change) < 1e-12  # Reset: a new session
        assert drawn.new() is not None  # tick 0's
        while k < 100:
            out = tick(rest)
            if (k - 1) % 33 == 0:
                np.testing.assert_array_equal(drawn.new(), view_array(fb, out))
            else:
                assert drawn.new() is None, k - 1
    finally:
        drawn.block.close()  # its view into the shared memory, before the memory closes
        pp.close()


@needs_viser
def test_a_page_process_that_dies_releases_the_clutch_and_the_master_still_closes(mm, capsys):
    """Killed while it waits (where it always is), the page process must not hang the
    master's exit, and the master must stop following the page: clutch released, pen held."""
    pytest.importorskip("zenoh", reason="the live master needs the [live] extra")
    from mmteleop.runtime.config import run_config_from_dict
    from mmteleop.runtime.live_master import MasterProcess
    from mmteleop.runtime.realtime import live_link_config
    from mmteleop.web.device import PEN_SIZE
    from mmteleop.web.process import CHECK_EVERY, PageProcess

    cfg = run_config_from_dict({"master": {"frame": "world"}})
    pp = PageProcess(cfg, port=free_port())
    proc = MasterProcess(cfg, live_link_config(cfg, "master"), pp, hooks=(pp.on_tick,))
    fb = feedback(mm.fk(mm.q_home, "ee"), mm.q_home)
    try:
        p = np.array([0.01, 0.02, 0.03])
        held = np.concatenate([p, [0.0], p, [0.0], np.eye(3).ravel(), [1.0, 0.0]])  # clutch held
        assert held.size == PEN_SIZE
        pp.pen.write(held)  # as the page writes it (WebDevice.pen_snapshot)
        assert pp.read(0.0).clutch and not pp.gone
        out = proc.master.step(0.0, pp.read(0.0), fb)
        pp.on_tick(1, 0.001, fb, out, proc)  # not a check tick
        os.kill(pp._proc.pid, signal.SIGKILL)
        pp._proc.join(10.0)
        pp.on_tick(CHECK_EVERY - 1, 0.099, fb, out, proc)
        assert not pp.gone  # noticed only on a check tick
        pp.on_tick(CHECK_EVERY, 0.1, fb, out, proc)
        assert pp.gone == "the page process ended (exit status -9)"
        err = capsys.readouterr().err
        assert "page: the page process ended (exit status -9): clutch released, the pen held" in err
        state = pp.read(0.2)
        assert not state.clutch
        np.testing.assert_allclose(state.position, p, atol=1e-12)  # the pen held where it was
        assert proc.events.counts["page"] == 1
    finally:
        closer = threading.Thread(target=pp.close, daemon=True)
        closer.start()
        closer.join(20.0)
    assert not closer.is_alive(), "PageProcess.close() hung on the dead page process"


class SeqBlockReader:
    """A second reader of a page process' view block (the test's own copy counter)."""

    def __init__(self, pp):
        from mmteleop.web.process import SIZES
        from mmteleop.web.shared import SeqBlock

        offset = SeqBlock.nbytes(SIZES[0]) + SeqBlock.nbytes(SIZES[1])
        self.block = SeqBlock(pp._shm.buf, offset, SIZES[2])

    def new(self):
        return self.block.read_new()


# ---------------------------------------------------------------- end to end, real browser

CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
    "--disable-sync",
]


def _project(x, cam_pos, look_at, fov, width, height):
    """Pixel (canvas) of world point x for viser's perspective camera (vertical fov)."""
    f = (look_at - cam_pos) / np.linalg.norm(look_at - cam_pos)
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    d = np.asarray(x) - cam_pos
    t = np.tan(fov / 2)
    return np.array(
        [
            (d @ r / (d @ f * t * width / height) + 1) / 2 * width,
            (1 - d @ u / (d @ f * t)) / 2 * height,
        ]
    )


def _wait(cond, timeout=2.0):
    """Poll ``cond`` until true or ``timeout`` [s]; its last value."""
    end = time.monotonic() + timeout
    while not cond() and time.monotonic() < end:
        time.sleep(0.01)
    return cond()


def _drag(page, start, end, steps=6, pause=0.02, shot=None):
    page.mouse.move(*start)
    time.sleep(0.3)  # let the page see the hover before the press (slow software GL)
    page.mouse.down()
    time.sleep(0.1)
    for s in np.linspace(0.0, 1.0, steps + 1)[1:]:
        page.mouse.move(*(start + (end - start) * s))
        time.sleep(pause)
    if shot is not None:  # while the handle is still held: the error is large
        page.screenshot(path=str(shot))
    page.mouse.up()


@needs_viser
def test_browser_master_end_to_end():
    """Chromium loads the page, holds the clutch key, drags the handle up and back with
    the mouse; the simulated robot's ee follows by the handle's displacement (scale = k1,
    frame world), the force arrow shows while the error is large; every request stays on
    this machine; the GUI clutch button works by pointer too, and Reset resets."""
    if not os.path.exists(CHROMIUM) or shutil.which(CHROMIUM) is None:
        pytest.skip(f"no browser at {CHROMIUM}: apt-get install chromium")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright missing: pip install playwright")
    from mmteleop.runtime.config import run_config_from_dict
    from mmteleop.web.live_demo import LiveDemo

    cfg = run_config_from_dict(
        {
            "master": {"frame": "world"},
            "link": {"channel": {"delay": 0.2}},
            "rates": {"slave_period": 0.005, "log_period": 0.01},
        }
    )
    demo = LiveDemo(cfg, port=free_port())
    dev, view = demo.device, demo.view
    # The test waits on the states it drives, never on time: drag ends seen by the
    # device (viser's "end" phase, after the device's own handler: both run in order on
    # viser's event loop), the master's clutch session (the view's samples).
    drag_ends: list[np.ndarray] = []

    async def on_drag(event):
        if event.phase == "end":
            drag_ends.append(np.asarray(event.target.position, float))

    dev.handle.on_update(on_drag)

    def master_clutch():
        return bool(view.history) and view.history[-1].clutch

    anchor = dev.anchor.copy()
    # from the robot's right side, the handle left of centre, clear of the GUI panel
    look_at = anchor + np.array([0.3, 0.0, 0.0])
    cam_pos, fov = look_at + np.array([0.0, -2.2, 0.1]), np.deg2rad(50)
    cam = dev.server.initial_camera
    cam.position, cam.look_at, cam.up, cam.fov = cam_pos, look_at, (0.0, 0.0, 1.0), fov
    runner = threading.Thread(target=demo.run, daemon=True)
    runner.start()
    ARTIFACTS.mkdir(exist_ok=True)
    (ARTIFACTS / ".gitignore").write_text("*\n")
    requests: list[str] = []
    T0 = time.monotonic()
    try:
        with sync_api.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
            page = browser.new_page(viewport={"width": 960, "height": 600})
            page.on("request", lambda r: requests.append(r.url))
            page.on("websocket", lambda ws: requests.append(ws.url))
            page.goto(f"http://127.0.0.1:{demo.port}/")
            page.wait_for_selector("canvas", state="attached", timeout=30_000)
            button_id = dev.clutch_button._impl.uuid
            page.wait_for_selector(f"[id='{button_id}']", state="attached", timeout=30_000)
            assert _wait(lambda: bool(dev.server.get_clients()), 60.0), "the page never connected"
            time.sleep(1.0)  # first frames drawn
            # the loop steps and the feedback arrives (its first step compiles the
            # kernels when the numba cache is cold: 40 s on a loaded 2-core machine)
            assert _wait(lambda: dev.last_feedback is not None, 300.0), "the loop never ran"
            print(f"[e2e] page up t={time.monotonic() - T0:.1f}s")
            box = largest_canvas(page)
            W, H = box["width"], box["height"]

            def px(x):
                return _project(x, cam_pos, look_at, fov, W, H) + [box["x"], box["y"]]

            # clutch by keyboard (held), then drag the x arrow of the handle back 0.1 m
            page.mouse.move(W * 0.2, H * 0.9)
            page.keyboard.down("c")
            assert _wait(lambda: dev.clutch_held, 30.0), "key C did not hold the clutch"
            assert _wait(master_clutch, 30.0), "the master's clutch session did not start"
            grab = 0.9 * HANDLE_SCALE  # along an arrow: clear of the rotation rings
            back = np.array([-0.1, 0.0, 0.0])
            start = anchor + [grab, 0, 0]
            _drag(page, px(start), px(start + back))
            assert _wait(lambda: len(drag_ends) == 1, 30.0), "the first drag did not end"
            print(f"[e2e] first drag done t={time.monotonic() - T0:.1f}s")
            moved_back = dev.handle_position - anchor
            np.testing.assert_allclose(moved_back, drag_ends[0] - anchor)
            # then the z arrow up 0.15 m
            up = np.array([0.0, 0.0, 0.15])
            start = dev.handle_position + [0, 0, grab]
            _drag(page, px(start), px(start + up), shot=ARTIFACTS / "web_drag.png")
            assert _wait(lambda: len(drag_ends) == 2, 30.0), "the second drag did not end"
            print(f"[e2e] second drag done t={time.monotonic() - T0:.1f}s")
            # k3 = 2 through 0.2 s of delay settles in ~2.5 s; wait for it (a slow machine
            # may run the loop behind the wall clock)
            dt = cfg.rates.physics_dt
            t_drag = demo.session.tick * dt

            def settled_now():
                h = view.history[-1]
                return demo.session.tick * dt > t_drag + 2.5 and h.t > t_drag + 2.5 and h.error_norm < 0.003

            settled = _wait(settled_now, 60.0)
            print(f"[e2e] settled={settled} after drags, t={time.monotonic() - T0:.1f}s")
            page.screenshot(path=str(ARTIFACTS / "web_settled.png"))
            handle_delta = dev.handle_position - anchor
            no_release = {"click": 0, "disconnect": 0, "timeout": 0}
            key_held_to_the_end = master_clutch() and dev.releases == no_release
            page.keyboard.up("c")
            assert _wait(lambda: not dev.clutch_held, 30.0), "releasing key C did not release it"
            key_release = dev.last_release
            # the GUI button held by the pointer
            b = page.evaluate(f"""() => {{ const r = document.getElementById('{button_id}')
                .getBoundingClientRect(); return {{x: r.x, y: r.y, width: r.width,
                height: r.height}}; }}""")
            page.mouse.move(b["x"] + b["width"] / 2, b["y"] + b["height"] / 2)
            page.mouse.down()
            # held until the master's clutch session runs again (so it is recorded)
            button_held = _wait(lambda: dev.clutch_held and master_clutch(), 30.0)
            page.mouse.up()
            button_released = _wait(lambda: not dev.clutch_held, 30.0)
            releases = dict(dev.releases)
            # the Reset button rebuilds the session and puts the handle home
            run_session = demo.session
            reset_id = dev.reset_button._impl.uuid
            page.click(f"[id='{reset_id}']", timeout=60_000)
            reset_done = _wait(lambda: demo.resets == 1, 60.0)  # a new Session: seconds, loaded
            handle_home = np.allclose(dev.handle_position, anchor)
            # the frame selector: open the dropdown, pick "base"
            page.click("input[value='world']", timeout=60_000)
            page.get_by_role("option", name="base").click(timeout=60_000)
            frame_set = _wait(
                lambda: dev.settings.value.frame == demo.session.master.config.frame == "base",
                60.0,
            )
            browser.close()
    finally:
        demo.stop()
        runner.join(timeout=5)
    data = run_session.recorder.arrays()
    assert reset_done and demo.session is not run_session and handle_home
    assert frame_set, "the frame selector did not reach the running master"

    # every request went to this machine: the page needs no internet
    local = (
        f"http://127.0.0.1:{demo.port}/",
        f"ws://127.0.0.1:{demo.port}",
        f"blob:http://127.0.0.1:{demo.port}/",
        "data:",
    )
    assert any(u.startswith("ws://") for u in requests), "no websocket seen"
    assert all(u.startswith(local) for u in requests), requests
    assert button_held and button_released, "the GUI clutch button did not hold / release"
    # the key's clutch lasted from its press to its release (no release before), and
    # both releases travelled as the button's click
    assert settled and key_held_to_the_end, dev.releases
    assert key_release == "click" and releases == {"click": 2, "disconnect": 0, "timeout": 0}, releases
    # the pointer path moved the handle as projected (within 15 % of each leg)
    np.testing.assert_allclose(moved_back, back, atol=0.15 * 0.1)
    np.testing.assert_allclose(handle_delta, up + back, atol=0.15 * 0.15)
    # the pen moved by A^T d / k1 (the documented map, k1 = scale = 5)
    on = np.nonzero(data["clutch"] > 0.5)[0]
    presses = int(np.sum(np.diff(np.r_[0.0, data["clutch"] > 0.5]) > 0))
    # one press by the key and one by the button (the robot is settled by then, so the
    # latter adds no motion); more would mean the clutch flickered
    edges = data["t"][np.nonzero(np.diff(np.r_[0.0, data["clutch"] > 0.5]) != 0)[0]]
    assert presses == 2, f"clutch engaged {presses} times; changes at t = {edges} s"
    falls = np.nonzero(np.diff((data["clutch"] > 0.5).astype(int)) < 0)[0]
    on = on[on <= falls[0]]  # the key's clutch session
    assert on.size > 100
    i0, i1 = on[0], on[-1]
    pen_delta = data["pen_pos"][i1] - data["pen_pos"][i0]
    np.testing.assert_allclose(pen_delta, JOYSTICK_TO_ROBOT.T @ handle_delta / 5.0, atol=1e-6)
    # the robot's ee moved the way of the handle by k1 x the pen move (within 20 %:
    # the residual of a settled delayed loop is ~1 %; the rest covers the slave's
    # null-space motion and the ee's small rotation)
    ee_delta = data["ee_pos"][i1] - data["ee_pos"][i0]
    expected = 5.0 * JOYSTICK_TO_ROBOT @ pen_delta
    assert np.linalg.norm(ee_delta - expected) < 0.2 * np.linalg.norm(expected), (
        ee_delta,
        expected,
    )
    assert ee_delta @ expected / (np.linalg.norm(ee_delta) * np.linalg.norm(expected)) > 0.98
    # the error became large: each handle message moves the pen by at least one of the
    # mouse's 6 steps (25 mm on the second leg), and the 0.2 s delay keeps the robot's
    # answer out of the error meanwhile (judged on the log, whatever the drag's speed)
    err = np.linalg.norm(data["error"][on], axis=1)
    assert err.max() > 0.02, err.max()
    # the force arrow was shown during the drags and on every sample with a large error,
    # hidden once settled
    hist = list(view.history)
    assert any(h.force_visible for h in hist if h.clutch), "the arrow never showed"
    assert all(h.force_visible for h in hist if h.clutch and h.error_norm > 0.03)
    settled = [h for h in hist if h.clutch][-5:]
    assert all(h.error_norm < 0.01 and not h.force_visible for h in settled)
    assert (ARTIFACTS / "web_drag.png").stat().st_size > 10_000
    # not asserted: on a shared machine the loop may fall behind; it then lets the
    # backlog go instead of fast-forwarding, which the checks above tolerate
    print(f"[e2e] loop let a backlog go {demo.dropped} times")


@needs_viser
def test_live_settings_reach_the_running_session_and_reset_rebuilds_it():
    from mmteleop.runtime.config import run_config_from_dict
    from mmteleop.web.live_demo import LiveDemo

    cfg = run_config_from_dict({"plant": {"kind": "kinematic"}, "rates": {"log_period": 0.01}})
    demo = LiveDemo(cfg, port=free_port())
    try:
        s = demo.session
        demo.device.settings.update(k3=0.5, k4=0.75, delay=1.0)
        demo._apply_settings()
        assert (s.master.config.k3, s.master.config.k4) == (0.5, 0.75)
        assert s.backward.config.delay == 1.0 and s.forward.config.delay == 0.0  # feedback mode
        demo.device.settings.update(frame="base")
        demo._apply_settings()
        assert s.master.config.frame == "base"
        # the page's reset rebuilds the session with the current settings
        runner = threading.Thread(target=demo.run, daemon=True)
        runner.start()
        assert _wait(lambda: demo.session.tick > 50)
        demo.device.request_reset()
        assert _wait(lambda: demo.resets == 1)
        new = demo.session
        assert new is not s and new.master.config.k3 == 0.5 and new.backward.config.delay == 1.0
        assert _wait(lambda: demo.view.updates > 3)  # the view thread draws
    finally:
        demo.stop()
        time.sleep(0.3)
        demo.device.close()  # idempotent: run() closes it too


def test_box_edges_are_the_twelve_edges_of_the_box():
    from mmteleop.web.device import box_edges

    e = box_edges(np.array([0.35, 0.8, 0.6]))
    assert e.shape == (12, 2, 3)
    lengths = np.sort(np.linalg.norm(e[:, 1] - e[:, 0], axis=1))
    np.testing.assert_allclose(lengths, np.repeat([0.35, 0.6, 0.8], 4))
    np.testing.assert_allclose(np.abs(e).max(axis=(0, 1)), [0.175, 0.4, 0.3])


def _master_ticks(pp, proc, fb, stop, outs):
    """The live master's tick on the page process' pen, at ~500 Hz, against a robot that
    stays where ``fb`` says (the loop of runtime.live_master without the link)."""
    k, t0 = 0, time.monotonic()
    while not stop.is_set():
        t = time.monotonic() - t0
        out = proc.master.step(t, pp.read(t), fb)
        pp.on_tick(k, t, fb, out, proc)
        outs.append(out)
        k += 1
        time.sleep(0.002)


def _text(page, needle, timeout=30.0):
    """Whether the page shows ``needle`` within ``timeout`` s."""
    return _wait(lambda: needle in page.inner_text("body"), timeout)


@needs_viser
def test_two_pages_one_clutch_owner_and_the_live_page(mm):
    """Two real Chromium pages on the live master's page process: while page A holds the
    clutch (key C, typed into a slider's number box), page B's tap and key change nothing
    and B shows that A holds it; A's drag shows the force arrow, its drag past the box the
    edge hint; once A lets go, B takes it and A shows that. The pen the loop reads (shared
    memory) follows. Screenshots: tests/artifacts/web_start.png, web_drag.png, web_edge.png."""
    if not os.path.exists(CHROMIUM) or shutil.which(CHROMIUM) is None:
        pytest.skip(f"no browser at {CHROMIUM}: apt-get install chromium")
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright missing: pip install playwright")
    pytest.importorskip("zenoh", reason="the live master needs the [live] extra")
    from mmteleop.runtime.config import run_config_from_dict
    from mmteleop.runtime.live_master import MasterProcess
    from mmteleop.runtime.realtime import live_link_config
    from mmteleop.web.device import TITLE
    from mmteleop.web.process import PageProcess
    from mmteleop.web.view import robot_camera

    cfg = run_config_from_dict({"master": {"frame": "world"}})
    pp = PageProcess(cfg, port=free_port())
    proc = MasterProcess(cfg, live_link_config(cfg, "master"), pp, hooks=(pp.on_tick,))
    q = mm.q_home
    anchor = mm.fk(q, "ee")[:3, 3]
    fb = feedback(mm.fk(q, "ee"), q)
    stop, outs = threading.Event(), []
    ticker = threading.Thread(target=_master_ticks, args=(pp, proc, fb, stop, outs), daemon=True)
    ticker.start()
    cam_pos, look_at = robot_camera(mm, q)
    ARTIFACTS.mkdir(exist_ok=True)
    (ARTIFACTS / ".gitignore").write_text("*\n")

    def held():
        return pp.read(0.0).clutch

    try:
        with sync_api.sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True)
            a, b = (browser.new_page(viewport={"width": 960, "height": 600}) for _ in range(2))
            for page in (a, b):
                page.goto(pp.url)
                page.wait_for_selector("canvas", state="attached", timeout=60_000)
            assert _text(a, "Clutch free", 60.0) and _text(b, "Clutch free", 60.0)
            assert _text(a, "How to drive") and a.title() == TITLE
            assert "Delay" not in a.inner_text("body")  # live: the link's delays are fixed
            assert _text(a, "fixed base | P_a", 60.0), "the loop's drawing never reached the page"
            time.sleep(1.0)  # first frames drawn
            a.screenshot(path=str(ARTIFACTS / "web_start.png"))
            box = largest_canvas(a)
            W, H = box["width"], box["height"]
            # the robot is shown large: base corners to ee span over a third of the width (half
            # the part the GUI panel leaves), inside it
            lx, ly, _ = mm.model.base.size
            pts = [[sx * lx / 2, sy * ly / 2, 0.0] for sx in (-1, 1) for sy in (-1, 1)] + [anchor]
            xs = np.array([_project(np.asarray(x), cam_pos, look_at, np.deg2rad(75), W, H)[0] for x in pts])
            assert xs.max() - xs.min() > W / 3 and xs.min() > 0 and xs.max() < W, xs

            def px(x):
                return _project(x, cam_pos, look_at, np.deg2rad(75), W, H) + [box["x"], box["y"]]

            # A holds the clutch with C while a slider's number box has the focus
            focused = a.evaluate("""() => { const e = [...document.querySelectorAll('input')]
                .find(e => e.value === '2' && e.type !== 'hidden'); e.focus();
                return document.activeElement === e; }""")
            assert focused, "the k3 number box did not take the focus"
            a.keyboard.down("c")
            assert _wait(held, 30.0), "key C in a number box did not hold the clutch"
            assert _text(a, "You hold the clutch") and _text(b, "holds the clutch")
            # B taps its button and types C: A keeps the clutch
            bid = b.evaluate("() => [...document.querySelectorAll('button')].find("
                             "e => e.innerText.includes('Clutch')).id")  # fmt: skip
            b.click(f"[id='{bid}']", timeout=60_000)
            b.keyboard.press("c")
            time.sleep(1.0)
            assert held() and _text(b, "holds the clutch", 5.0), "page B released or stole A's clutch"
            # A drags the z arrow up: the error grows against the still robot, the arrow shows
            grab = 0.9 * HANDLE_SCALE
            start = anchor + [0.0, 0.0, grab]
            n0 = len(outs)
            _drag(a, px(start), px(start + [0.0, 0.0, 0.15]), shot=ARTIFACTS / "web_drag.png")
            assert _wait(lambda: pp.read(0.0).position[1] - P_REST[1] > 0.02, 30.0), (
                "the drag did not move the pen"
            )
            assert max(np.linalg.norm(o.force) for o in outs[n0:]) > 0.05, "no force to draw"
            # then up past the box's top (0.3 m above the anchor): the pen stops at its face
            handle_z = anchor[2] + 5.0 * (pp.read(0.0).position[1] - P_REST[1])
            start = np.array([anchor[0], anchor[1], handle_z + grab])
            _drag(a, px(start), px(start + [0.0, 0.0, 0.3]))
            assert _text(a, "Handle at the edge", 30.0), "no edge hint"
            assert _wait(lambda: pp.pen.read()[18] > 0.5, 10.0)  # the pen was clipped
            a.screenshot(path=str(ARTIFACTS / "web_edge.png"))
            assert held()
            a.keyboard.up("c")
            assert _wait(lambda: not held(), 30.0) and _text(b, "Clutch free")
            # now B takes it (its button held); A shows it and cannot release it
            r = b.evaluate(f"() => {{ const r = document.getElementById('{bid}').getBoundingClientRect();"
                           " return [r.x + r.width / 2, r.y + r.height / 2]; }")  # fmt: skip
            b.mouse.move(*r)
            b.mouse.down()
            assert _wait(held, 30.0) and _text(a, "holds the clutch") and _text(b, "You hold the clutch")
            a.keyboard.press("c")
            a.close()  # A's disconnect does not release B's clutch either
            time.sleep(1.0)
            assert held(), "page A released B's clutch"
            b.mouse.up()
            assert _wait(lambda: not held(), 30.0)
            browser.close()
    finally:
        stop.set()
        ticker.join(timeout=5)
        pp.close()
    assert (ARTIFACTS / "web_drag.png").stat().st_size > 10_000
    print(f"[two pages] screenshots in {ARTIFACTS}")


@needs_viser
def test_live_page_reset_puts_the_handle_on_the_robot(mm):
    """In the live master's page Reset moves the handle and its box onto the delivered
    end-effector (the robot is the slave's: it stays), the pen to rest; no Delay slider;
    past the box the hint shows and the box turns red."""
    from mmteleop.runtime.config import run_config_from_dict
    from mmteleop.web.device import EDGE_COLOR
    from mmteleop.web.page import WebPage

    page = WebPage(run_config_from_dict({}), port=free_port(), live=True)
    try:
        dev = page.device
        assert not dev.delay_slider.visible
        q = mm.q_home.copy()
        q[0] += 0.3  # the robot drove 0.3 m forward
        page.view.update(feedback(mm.fk(q, "ee"), q), None)
        dev.handle_moved(dev.anchor + [0.0, 0.0, 0.5], (1, 0, 0, 0))  # past the box's top
        assert dev.clipped and dev.edge_hint.visible
        assert np.all(np.asarray(dev.box_handle.colors) == EDGE_COLOR)
        dev.handle_moved(dev.anchor + [0.0, 0.1, 0.0], (1, 0, 0, 0))
        assert not dev.clipped and not dev.edge_hint.visible
        dev.request_reset()
        np.testing.assert_allclose(dev.anchor, mm.fk(q, "ee")[:3, 3])
        np.testing.assert_allclose(dev.handle_position, dev.anchor)
        np.testing.assert_allclose(dev.box_handle.position, dev.anchor)
        clock_far = time.monotonic() + 1.0
        from mmteleop.web.device import pen_state

        np.testing.assert_allclose(pen_state(dev.pen_snapshot(), 0.0, clock_far).position, P_REST, atol=1e-12)
        assert dev.take_reset()
    finally:
        page.device.close()
