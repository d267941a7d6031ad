"""Phantom Omni (Geomagic Touch) over OpenHaptics' HD API, through pyOpenHaptics.

pyOpenHaptics loads ``libHD.so`` when it is imported, so it is imported only when a
:class:`PhantomOmni` is built; importing :mod:`mmteleop.devices` never needs it.

The HD servo loop (1 kHz, its own thread) runs :meth:`PhantomOmni._servo`, registered with
``@hd_callback`` and ``HapticDevice(callback=..., scheduler_type="async")``. Each tick reads
the joint angles, gimbal angles, buttons and the transform, and writes the latest
commanded force; :meth:`PhantomOmni.read` turns the latest sample into a
:class:`~mmteleop.devices.state.DeviceState`.

Mapping to the thesis' conventions (section 3.4.1, docs/thesis.md):

- ``J1, J2, J3`` = ``hd.get_joints()``, ``J4, J5, J6`` = ``hd.get_gimbals()`` [rad], as
  the thesis' omni-node took them from ``HD_CURRENT_JOINT_ANGLES`` and
  ``HD_CURRENT_GIMBAL_ANGLES`` (section 6.2.1). HD reports joint 3 as an absolute angle,
  which is the thesis' J3. Drivers that publish the relative elbow angle
  (``j3_rel = J3 - J2``) are read with ``joint3="relative"``: ``J3 = j3_rel + J2``.
- Pose from the angles with :func:`~mmteleop.kinematics.omni_pose` (3.40, 3.42), in
  metres and in the joystick frame whose origin the thesis fixes at the third joint.
  HD's own transform (``hd.get_transform()``, column-major 4x4, millimetres, origin near
  the workspace centre) is kept, converted to metres, in :attr:`OmniSample.hd_position`
  for checking the two against each other on a real device.
- Force [N] in the joystick frame; HD's device frame has the same axes (x right, y up, z
  towards the user), so it is sent as it is, its norm clipped to ``max_force``.
"""

from __future__ import annotations

import importlib
import threading
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from mmteleop.control.force import RunningVelocity
from mmteleop.devices.errors import DeviceUnavailableError
from mmteleop.devices.state import DeviceState, clip_force
from mmteleop.kinematics import omni_position, omni_rotation
from mmteleop.model import OmniParams, load_robot

MSG_MISSING = (
    "OpenHaptics/libHD is missing ({error}); install the OpenHaptics runtime (libHD.so) "
    "and `pip install pyOpenHaptics`, or run without the device, e.g. `--device web`"
)
MSG_INIT = "OpenHaptics could not initialise device {name!r}; check that it is plugged in"

MM = 1e-3  # [m/mm] HD reports millimetres


@dataclass(frozen=True)
class OmniSample:
    """One tick of the HD servo loop, as read.

    Attributes:
        joints: HD joint angles (3,) [rad].
        gimbals: HD gimbal angles (3,) [rad].
        buttons: HD button bitmask (bit 0: the blue/grey button, the clutch).
        hd_position: HD's pen position (3,) [m] in its own device frame.
    """

    joints: np.ndarray
    gimbals: np.ndarray
    buttons: int
    hd_position: np.ndarray


def thesis_angles(
    joints: object, gimbals: object, joint3: Literal["absolute", "relative"] = "absolute"
) -> np.ndarray:
    """``[J1..J6]`` [rad] of thesis 3.4.1 from HD joint and gimbal angles.

    Args:
        joints: HD joint angles (3,) [rad].
        gimbals: HD gimbal angles (3,) [rad].
        joint3: ``"absolute"`` (HD API) or ``"relative"`` (drivers that publish
            ``J3 - J2``).
    """
    j = np.asarray(joints, dtype=float).reshape(3).copy()
    g = np.asarray(gimbals, dtype=float).reshape(3)
    if joint3 == "relative":
        j[2] = j[2] + j[1]
    return np.concatenate([j, g])


def _import_backend() -> tuple[Any, Any, Any]:
    """Import pyOpenHaptics' ``hd``, ``hd_device`` and ``hd_callback`` modules.

    Raises:
        DeviceUnavailableError: The package or libHD.so is missing (pyOpenHaptics
            raises ``OSError`` from ``ctypes.CDLL`` at import when libHD.so is absent).
    """
    try:
        hd = importlib.import_module("pyOpenHaptics.hd")
        hd_device = importlib.import_module("pyOpenHaptics.hd_device")
        hd_callback = importlib.import_module("pyOpenHaptics.hd_callback")
    except (ImportError, OSError) as e:
        raise DeviceUnavailableError("phantom_omni", MSG_MISSING.format(error=e)) from e
    return hd, hd_device, hd_callback


class PhantomOmni:
    """The Phantom Omni as a :class:`~mmteleop.devices.state.Device`.

    Args:
        device_name: OpenHaptics device name.
        max_force: Force limit [N]; the packaged Omni's peak force by default.
        joint3: How the backend reports joint 3 (see :func:`thesis_angles`).
        velocity_window: Samples averaged for :attr:`DeviceState.velocity` (logs only).
        params: Device constants for (3.40)-(3.42); the packaged Omni by default.

    Raises:
        DeviceUnavailableError: pyOpenHaptics or libHD.so is missing, or the device does
            not initialise.
    """

    def __init__(
        self,
        device_name: str = "Default Device",
        max_force: float | None = None,
        joint3: Literal["absolute", "relative"] = "absolute",
        velocity_window: int = 10,
        params: OmniParams | None = None,
    ) -> None:
        self.params = params or load_robot().omni
        self.max_force = float(self.params.max_force if max_force is None else max_force)
        self.joint3 = joint3
        self._hd, hd_device, hd_callback = _import_backend()
        self._lock = threading.Lock()
        self._sample: OmniSample | None = None
        self._force = np.zeros(3)
        self._velocity = RunningVelocity(velocity_window)
        # ctypes must keep the decorated callback alive as long as the scheduler runs it.
        self._callback = hd_callback.hd_callback(self._servo)
        self._device = hd_device.HapticDevice(
            callback=self._callback, device_name=device_name, scheduler_type="async"
        )
        device_id = getattr(self._device, "id", None)
        # pyOpenHaptics prints and returns None (or HD_BAD_HANDLE) when init fails.
        if device_id is None or device_id == getattr(self._hd, "HD_BAD_HANDLE", object()):
            raise DeviceUnavailableError("phantom_omni", MSG_INIT.format(name=device_name))

    def _servo(self) -> None:
        """One HD servo tick (HD thread, inside begin/end frame): sample, then force."""
        hd = self._hd
        transform = hd.get_transform()
        joints = hd.get_joints()
        gimbals = hd.get_gimbals()
        buttons = int(hd.get_buttons())
        sample = OmniSample(
            joints=np.array([joints[0], joints[1], joints[2]], dtype=float),
            gimbals=np.array([gimbals[0], gimbals[1], gimbals[2]], dtype=float),
            buttons=buttons,
            # Column-major: the translation is the fourth column, stored as row 3.
            hd_position=MM * np.array([transform[3][0], transform[3][1], transform[3][2]]),
        )
        with self._lock:
            self._sample = sample
            force = self._force
        hd.set_force([float(force[0]), float(force[1]), float(force[2])])

    @property
    def last_sample(self) -> OmniSample | None:
        """The latest raw servo sample (``None`` before the first tick)."""
        with self._lock:
            return self._sample

    def read(self, t: float) -> DeviceState:
        """Return the pen at ``t`` [s] from the latest servo sample.

        Before the first tick, or when HD returns non-finite angles, the position and
        rotation are NaN (the master then holds and says why).
        """
        sample = self.last_sample
        nan3 = np.full(3, np.nan)
        if sample is None:
            return DeviceState(t=t, position=nan3, rotation=np.full((3, 3), np.nan))
        angles = thesis_angles(sample.joints, sample.gimbals, self.joint3)
        if not np.all(np.isfinite(angles)):
            return DeviceState(
                t=t,
                position=nan3,
                rotation=np.full((3, 3), np.nan),
                buttons=sample.buttons,
                velocity=nan3,
                joint_angles=angles,
            )
        position = omni_position(angles, self.params)
        return DeviceState(
            t=t,
            position=position,
            rotation=omni_rotation(angles, self.params),
            buttons=sample.buttons,
            velocity=self._velocity.update(t, position),
            joint_angles=angles,
        )

    def write_force(self, t: float, force: np.ndarray) -> None:
        """Command ``force`` (3,) [N]; its norm is clipped to :attr:`max_force`."""
        f = clip_force(force, self.max_force)
        with self._lock:
            self._force = f

    def close(self) -> None:
        """Zero the force and stop the HD scheduler."""
        with self._lock:
            self._force = np.zeros(3)
        self._device.close()
