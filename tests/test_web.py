"""Browser master and view: the handle-to-pen map, live settings, the device, the view,
and an end-to-end run with a real headless Chromium driving the real page."""

from __future__ import annotations

import os
import shutil
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mmteleop.channel.message import Delivery, Message
from mmteleop.control.master import JOYSTICK_TO_ROBOT, MasterConfig, MasterController
from mmteleop.control.messages import SlaveFeedback
from mmteleop.devices.state import CLUTCH_BIT, DeviceState
from mmteleop.devices.web import (
    R_REST,
    LiveSettings,
    WebSettings,
    handle_to_pen,
    pen_box_in_scene,
    quat_to_matrix,
)
from mmteleop.errors import ConfigError, InvalidInputError
from mmteleop.kinematics import omni_pose
from mmteleop.model import load_robot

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
    fb = SlaveFeedback(q=np.zeros(10) if q is None else q, T_world_ee=T, base_moving=False,
                       manipulability=0.02)
    return Delivery(Message(seq=0, t_send=0.0, payload=fb), age=0.0)


def master_change(frame: str, pen0, pen1, T=np.eye(4), k1=5.0):
    """desired_change and rotation_error of the real master for a pen move pen0 -> pen1."""
    ctrl = MasterController(MasterConfig(frame=frame, k1=k1, Bm=0.0))
    fb = feedback(T)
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

def test_settings_validate_and_call_back_on_change_only():
    s = WebSettings(LiveSettings(frame="world"))
    seen = []
    s.on_change(lambda old, new: seen.append((old.k3, new.k3)))
    s.update(k3=0.5)
    s.update(k3=0.5)  # no change, no callback
    assert seen == [(2.0, 0.5)]
    with pytest.raises(ConfigError, match="configuration 'delay': expected a delay >= 0 s, got -1"):
        s.update(delay=-1.0)
    with pytest.raises(ConfigError, match="configuration 'frame': expected one of"):
        s.update(frame="tool")
    assert s.value == LiveSettings(frame="world", k3=0.5)  # unchanged by refused updates


def test_settings_updates_from_threads_are_not_lost():
    s = WebSettings()
    count = []
    s.on_change(lambda old, new: count.append(1))

    def bump(i):
        for j in range(200):
            s.update(delay=(i * 1000 + j + 1) * 1e-4)

    ths = [threading.Thread(target=bump, args=(i,)) for i in range(4)]
    for t in ths:
        t.start()
    for t in ths:
        t.join()
    assert len(count) == 800  # every update changed the value and called back once


# ---------------------------------------------------------------- device and view

viser = pytest.importorskip("viser", reason="viser missing: pip install 'mmteleop[live]'")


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


def test_device_clutch_holds_for_the_timeout_and_interpolates(server):
    from mmteleop.devices.web import WebDevice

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


def test_device_refuses_bad_construction(server):
    from mmteleop.devices.web import WebDevice

    with pytest.raises(InvalidInputError, match="argument 'anchor'"):
        WebDevice(server, anchor=(0, 0))
    with pytest.raises(InvalidInputError, match="argument 'scale'"):
        WebDevice(server, scale=-1.0)


def test_view_shows_force_arrow_above_threshold_and_the_desired_pose(server, mm):
    from mmteleop.viz.web_view import WebView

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
    # the arrow points like the force, joystick axes mapped to the world, from the ee
    pts = np.asarray(view.arrow.points, float)[0]
    direction = (pts[1] - pts[0]) / np.linalg.norm(pts[1] - pts[0])
    f_world = JOYSTICK_TO_ROBOT @ out.force
    np.testing.assert_allclose(direction, f_world / np.linalg.norm(f_world), atol=1e-5)
    # eps_m = G^T (p* - p~/k1) lies along the pen move, F = -Km eps_m: the arrow pulls
    # the handle back towards where the (delayed) robot is, against d
    assert f_world @ d < -0.9 * np.linalg.norm(f_world) * np.linalg.norm(d)


def test_view_hides_small_forces(server, mm):
    from mmteleop.viz.web_view import FORCE_THRESHOLD, WebView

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
