"""Devices: thesis inputs, scripted playback, force clipping, the Omni over a fake HD API."""

from __future__ import annotations

import ctypes
import importlib.abc
import subprocess
import sys
import types

import numpy as np
import pytest
from omni_chain import chain
from scipy.spatial.transform import Rotation

from mmteleop.devices import (
    CLUTCH_BIT,
    Device,
    DeviceUnavailableError,
    PhantomOmni,
    ScriptedDevice,
    clip_force,
    thesis_angles,
    thesis_input_fixed_base,
    thesis_input_moving_base,
)
from mmteleop.errors import InvalidInputError, MMTeleopError
from mmteleop.kinematics import omni_pose
from mmteleop.model import load_robot

MM = 1e-3


# ---------------------------------------------------------------- thesis inputs (7.3)


@pytest.mark.parametrize("t", [0.0, 1.3, 2.5, 7.0, 9.99, 10.0])
def test_fixed_base_input_first_piece(t: float) -> None:
    c = np.cos(np.pi * t / 6)
    want = MM * np.array([40 * np.sin(np.pi * t / 5), 35 * (c - 1), 10 * (1 - c)])
    np.testing.assert_allclose(thesis_input_fixed_base(t), want, atol=1e-15)


@pytest.mark.parametrize("t", [10.01, 11.0, 11.99])
def test_fixed_base_input_second_piece(t: float) -> None:
    c = np.cos(np.pi * t / 6)
    np.testing.assert_allclose(thesis_input_fixed_base(t), MM * np.array([0, 35 * (c - 1), 10 * (1 - c)]))


@pytest.mark.parametrize("t", [0.0, 3.3, 10.0, 10.5, 11.9])
def test_moving_base_input(t: float) -> None:
    c = np.cos(np.pi * t / 6)
    x = 75 * np.sin(np.pi * t / 5) if t <= 10 else 0.0
    want = MM * np.array([x, 75 * (1 - c), 15 * (c - 1)])
    np.testing.assert_allclose(thesis_input_moving_base(t), want, atol=1e-15)


@pytest.mark.parametrize("f", [thesis_input_fixed_base, thesis_input_moving_base])
def test_inputs_rest_and_are_continuous(f) -> None:
    for t in (-1.0, 12.0, 15.0, 18.0, 22.0):
        np.testing.assert_array_equal(f(t), np.zeros(3))
    ts = np.arange(-0.5, 20.0, 1e-3)
    d = np.array([f(t) for t in ts])
    # Continuous: no step larger than a slope of 0.1 m/s allows in 1 ms.
    assert np.max(np.abs(np.diff(d, axis=0))) < 1e-4
    # The x amplitude the thesis gives: 40 mm (fixed base) or 75 mm (moving base).
    assert np.max(np.abs(d[:, 0])) == pytest.approx(
        0.040 if f is thesis_input_fixed_base else 0.075, rel=1e-3
    )


# ---------------------------------------------------------------- scripted device


def test_scripted_device_yields_the_input_through_4_15() -> None:
    """(4.15): R_pen^T (p(t) - p(t0)) is the scripted displacement, at a bent home pose."""
    home = np.array([0.3, -0.2, 0.4, 0.5, -0.3, 0.1])
    dev = ScriptedDevice(thesis_input_moving_base, home_angles=home)
    p0, R0 = omni_pose(home)
    s0 = dev.read(0.0)
    assert isinstance(dev, Device)
    np.testing.assert_allclose(s0.position, p0)
    for t in np.linspace(0, 14, 29):
        s = dev.read(t)
        np.testing.assert_allclose(s.rotation, R0)
        np.testing.assert_allclose(
            s.rotation.T @ (s.position - s0.position), thesis_input_moving_base(t), atol=1e-15
        )
        assert s.clutch and s.buttons & CLUTCH_BIT


def test_scripted_velocity_is_the_derivative() -> None:
    dev = ScriptedDevice(lambda t: np.array([np.sin(t), t**2, 0.0]))
    s = dev.read(0.7)
    np.testing.assert_allclose(dev.R_home.T @ s.velocity, [np.cos(0.7), 1.4, 0.0], atol=1e-8)


def test_scripted_clutch_and_rotation() -> None:
    dev = ScriptedDevice(
        lambda t: np.zeros(3),
        clutch=lambda t: t < 1.0,
        rotation_change=lambda t: np.array([0.0, 0.0, 0.1 * t]),
    )
    assert dev.read(0.5).clutch and not dev.read(1.5).clutch
    s = dev.read(2.0)
    rel = Rotation.from_matrix(dev.R_home.T @ s.rotation).as_rotvec()
    np.testing.assert_allclose(rel, [0, 0, 0.2], atol=1e-12)


def test_scripted_bad_shape_raises() -> None:
    dev = ScriptedDevice(lambda t: np.zeros(2))
    with pytest.raises(
        InvalidInputError,
        match="argument 'displacement': expected a callable returning an array of shape",
    ):
        dev.read(0.0)


def test_scripted_records_clipped_force() -> None:
    dev = ScriptedDevice(thesis_input_fixed_base, max_force=2.0)
    dev.write_force(0.0, np.array([3.0, 4.0, 0.0]))
    np.testing.assert_allclose(dev.last_force, [1.2, 1.6, 0.0])
    dev.close()
    np.testing.assert_array_equal(dev.last_force, np.zeros(3))


def test_clip_force_keeps_direction_and_rejects_garbage() -> None:
    rng = np.random.default_rng(0)
    for _ in range(200):
        f = rng.normal(scale=10.0, size=3)
        c = clip_force(f, 3.3)
        assert np.linalg.norm(c) <= 3.3 + 1e-12
        assert np.linalg.norm(np.cross(c, f)) < 1e-9 and c @ f > 0
    np.testing.assert_array_equal(clip_force([1.0, 0.5, 0.0], 3.3), [1.0, 0.5, 0.0])
    for bad in ([np.nan, 0, 0], [np.inf, 0, 0], [1.0, 2.0], "x"):
        np.testing.assert_array_equal(clip_force(bad, 3.3), np.zeros(3))


# ---------------------------------------------------------------- Phantom Omni


class FakeHD:
    """Stands in for libHD behind pyOpenHaptics' module boundary: state set by the test."""

    HD_BAD_HANDLE = 0xFFFFFFFF

    def __init__(self) -> None:
        self.joints = [0.0, 0.0, 0.0]
        self.gimbals = [0.0, 0.0, 0.0]
        self.buttons = 0
        self.position_mm = [0.0, 0.0, 0.0]
        self.forces: list[list[float]] = []
        self.device = None
        self.init_ok = True

    def modules(self) -> dict[str, types.ModuleType]:
        fake = self
        hd = types.ModuleType("pyOpenHaptics.hd")
        hd.HD_BAD_HANDLE = self.HD_BAD_HANDLE

        def get_transform():
            m = ((ctypes.c_double * 4) * 4)()
            for i in range(4):
                m[i][i] = 1.0
            for i in range(3):
                m[3][i] = fake.position_mm[i]
            return m

        hd.get_transform = get_transform
        hd.get_joints = lambda: (ctypes.c_double * 3)(*fake.joints)
        hd.get_gimbals = lambda: (ctypes.c_double * 3)(*fake.gimbals)
        hd.get_buttons = lambda: fake.buttons
        hd.set_force = lambda f: fake.forces.append(list(f))

        cb = types.ModuleType("pyOpenHaptics.hd_callback")

        def hd_callback(fn):
            def _callback():
                fn()
                return 0

            return _callback

        cb.hd_callback = hd_callback

        dev = types.ModuleType("pyOpenHaptics.hd_device")

        class HapticDevice:
            def __init__(self, callback, device_name="Default Device", scheduler_type="async"):
                self.callback = callback
                self.scheduler_type = scheduler_type
                self.id = 1 if fake.init_ok else None
                self.closed = False
                fake.device = self

            def close(self):
                self.closed = True

        dev.HapticDevice = HapticDevice
        pkg = types.ModuleType("pyOpenHaptics")
        pkg.__path__ = []
        pkg.hd, pkg.hd_callback, pkg.hd_device = hd, cb, dev
        return {
            "pyOpenHaptics": pkg,
            "pyOpenHaptics.hd": hd,
            "pyOpenHaptics.hd_callback": cb,
            "pyOpenHaptics.hd_device": dev,
        }

    def tick(self) -> None:
        assert self.device is not None
        self.device.callback()


@pytest.fixture
def fake_hd(monkeypatch) -> FakeHD:
    fake = FakeHD()
    for name, mod in fake.modules().items():
        monkeypatch.setitem(sys.modules, name, mod)
    return fake


def test_importing_devices_needs_no_libhd() -> None:
    code = "import sys, mmteleop.devices; print('pyOpenHaptics' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_missing_library_raises_clear_error(monkeypatch) -> None:
    monkeypatch.setitem(sys.modules, "pyOpenHaptics", None)  # import -> ImportError
    with pytest.raises(DeviceUnavailableError) as e:
        PhantomOmni()
    assert isinstance(e.value, MMTeleopError)
    assert "OpenHaptics/libHD is missing" in str(e.value)
    assert "--device web" in str(e.value)


def test_missing_libhd_shared_object_raises_clear_error(monkeypatch) -> None:
    """pyOpenHaptics calls CDLL('libHD.so') at import: an OSError there is reported too."""

    class Finder(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.startswith("pyOpenHaptics"):
                raise OSError("libHD.so: cannot open shared object file")
            return None

    for name in [n for n in sys.modules if n.startswith("pyOpenHaptics")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setattr(sys, "meta_path", [Finder(), *sys.meta_path])
    with pytest.raises(DeviceUnavailableError, match="libHD.so: cannot open shared object file"):
        PhantomOmni()


def test_device_that_does_not_initialise(fake_hd) -> None:
    fake_hd.init_ok = False
    with pytest.raises(DeviceUnavailableError, match="could not initialise device 'Default Device'"):
        PhantomOmni()


def test_omni_pose_from_hd_angles(fake_hd) -> None:
    omni = PhantomOmni()
    assert fake_hd.device.scheduler_type == "async"
    assert isinstance(omni, Device)
    s = omni.read(0.0)  # before the first servo tick
    assert not np.any(np.isfinite(s.position)) and s.buttons == 0
    fake_hd.joints = [0.2, 0.3, -0.1]
    fake_hd.gimbals = [0.4, -0.5, 0.6]
    fake_hd.buttons = 0b11
    fake_hd.position_mm = [10.0, -20.0, 30.0]
    fake_hd.tick()
    s = omni.read(0.001)
    # the pen from the independent chain of joint screws (tests/omni_chain.py), not from
    # omni_pose itself; (3.42) leaves J6 out of the pen frame
    o = load_robot().omni
    geom = dict(L1=o.L1, L2=o.L2, A=o.A, L3=o.L3, J2_0=o.J2_0, J3_0=o.J3_0)
    np.testing.assert_allclose(
        s.position, chain([0.2, 0.3, -0.1, 0.4, -0.5, 0.6], **geom)["pen"][:3, 3], atol=1e-12
    )
    np.testing.assert_allclose(
        s.rotation, chain([0.2, 0.3, -0.1, 0.4, -0.5, 0.0], **geom)["pen"][:3, :3], atol=1e-12
    )
    np.testing.assert_allclose(s.joint_angles, [0.2, 0.3, -0.1, 0.4, -0.5, 0.6])
    assert s.clutch
    np.testing.assert_allclose(omni.last_sample.hd_position, [0.010, -0.020, 0.030])


def test_omni_relative_joint3(fake_hd) -> None:
    omni = PhantomOmni(joint3="relative")
    fake_hd.joints = [0.2, 0.3, -0.4]  # elbow relative to J2: absolute J3 = -0.1
    fake_hd.tick()
    np.testing.assert_allclose(omni.read(0.0).joint_angles[:3], [0.2, 0.3, -0.1])
    np.testing.assert_allclose(thesis_angles([0, 0.5, 0.25], [0, 0, 0], "relative")[2], 0.75)


def test_omni_velocity_is_running_average(fake_hd) -> None:
    omni = PhantomOmni(velocity_window=4)
    for k in range(10):
        fake_hd.joints = [0.01 * k, 0.0, 0.0]
        fake_hd.tick()
        s = omni.read(0.001 * k)
    p_now, _ = omni_pose([0.09, 0, 0, 0, 0, 0])
    p_then, _ = omni_pose([0.05, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(s.velocity, (p_now - p_then) / 0.004)


def test_omni_non_finite_angles_give_nan_state_not_an_exception(fake_hd) -> None:
    omni = PhantomOmni()
    fake_hd.joints = [np.nan, 0.0, 0.0]
    fake_hd.buttons = 1
    fake_hd.tick()
    s = omni.read(0.0)
    assert np.all(np.isnan(s.position)) and s.clutch


def test_omni_never_sends_more_than_max_force(fake_hd) -> None:
    omni = PhantomOmni(max_force=3.3)
    rng = np.random.default_rng(1)
    sent = []
    for _ in range(100):
        f = rng.normal(scale=20.0, size=3)
        omni.write_force(0.0, f)
        fake_hd.tick()
        sent.append((f, np.array(fake_hd.forces[-1])))
    for f, s in sent:
        assert np.linalg.norm(s) <= 3.3 + 1e-12
        np.testing.assert_allclose(s, f * min(1.0, 3.3 / np.linalg.norm(f)))
    omni.write_force(0.0, [np.nan, 1.0, 1.0])
    fake_hd.tick()
    assert fake_hd.forces[-1] == [0.0, 0.0, 0.0]
    omni.write_force(0.0, [1.0, 0.0, 0.0])
    omni.close()
    fake_hd.tick()
    assert fake_hd.forces[-1] == [0.0, 0.0, 0.0] and fake_hd.device.closed
