"""Master devices (layer 4): one small interface, read state and write force.

- :class:`ScriptedDevice` plays any function of time, e.g. the thesis' predefined inputs
  :func:`thesis_input_fixed_base` and :func:`thesis_input_moving_base` (section 7.3).
- :class:`PhantomOmni` talks to a Phantom Omni through pyOpenHaptics, which is imported
  only when one is built (it needs the vendor's libHD.so).

Every device reports a :class:`~mmteleop.control.pen.DeviceState` (re-exported here),
the master controller's input. The browser device is :mod:`mmteleop.web`.
"""

from mmteleop.devices.errors import DeviceUnavailableError
from mmteleop.devices.phantom_omni import OmniSample, PhantomOmni, thesis_angles
from mmteleop.devices.scripted import (
    ScriptedDevice,
    thesis_input_fixed_base,
    thesis_input_moving_base,
)
from mmteleop.devices.state import CLUTCH_BIT, Device, DeviceState, clip_force

__all__ = [
    "CLUTCH_BIT",
    "Device",
    "DeviceState",
    "DeviceUnavailableError",
    "OmniSample",
    "PhantomOmni",
    "ScriptedDevice",
    "clip_force",
    "thesis_angles",
    "thesis_input_fixed_base",
    "thesis_input_moving_base",
]
