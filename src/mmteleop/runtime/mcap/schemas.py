"""The topics of the log: one class per message type, one instance per topic.

A topic class holds its ROS 2 schema (``.msg`` text, embedded in the file so Foxglove,
PlotJuggler and ``rosbags`` decode it without ROS), its CDR layout, how recorder columns
become its field values, and the same message as the dict a ROS 2 decoder yields (the
writer checks the layout against it). A new topic is one small subclass of :class:`Topic`
(or one more instance of an existing one) in :data:`TOPICS`.

Frames (docs/conventions.md): the end-effector pose is in ``world``, the pen pose in
``joystick``, twists in ``ee``, the device force in ``joystick``. Quaternions convert from
the recorder's ``(w, x, y, z)`` to ROS' ``(x, y, z, w)`` here, at the log boundary.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from mmteleop.runtime.mcap.cdr import Layout, Packer

SEP = "=" * 80
_TIME = "int32 sec\nuint32 nanosec\n"
_HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
_VECTOR3 = ("geometry_msgs/Vector3", "float64 x\nfloat64 y\nfloat64 z\n")


def _msgdef(main: str, *deps: tuple[str, str]) -> str:
    """ROS 2 schema text: ``main``, then the Header's and each of ``deps`` after a separator."""
    header = (("std_msgs/Header", _HEADER), ("builtin_interfaces/Time", _TIME))
    return "\n".join([main, *(f"{SEP}\nMSG: {name}\n{text}" for name, text in (*header, *deps))])


def _keyed(keys: Sequence[str], v: Sequence[Any]) -> dict[str, Any]:
    return dict(zip(keys, v, strict=True))


@dataclass(frozen=True)
class Topic(ABC):
    """One topic of the log; a subclass is its message type.

    Attributes:
        name: Topic name.
        frame_id: ``header.frame_id`` (docs/conventions.md).
        columns: Recorder columns the message is made from; written when all are given.
    """

    name: str
    frame_id: str
    columns: tuple[str, ...]

    schema: ClassVar[str]  # ROS 2 message type
    msgdef: ClassVar[str]  # its .msg text: main type first, then dependencies
    optional: ClassVar[bool] = False  # in the file only if a run has its columns

    def packer(self, joint_names: Sequence[str]) -> Packer:
        """CDR packer of the message; it takes the stamp, then :meth:`pack_values`."""
        return self.body(Layout().header(self.frame_id), joint_names).build()

    @abstractmethod
    def body(self, lay: Layout, joint_names: Sequence[str]) -> Layout:
        """Append the fields after the header to ``lay``."""

    @abstractmethod
    def fields(self, v: list[Any], joint_names: Sequence[str]) -> dict[str, Any]:
        """The fields after the header, as a decoder yields them, from :meth:`pack_values`."""

    def values(self, cols: Mapping[str, np.ndarray]) -> np.ndarray:
        """Float values of every row, (n, k), in field order: the columns side by side."""
        return np.hstack([cols[c] for c in self.columns])

    def pack_values(self, row: np.ndarray) -> list[Any]:
        """One row of :meth:`values` as the packer takes it."""
        return row.tolist()


class _JointState(Topic):
    """``sensor_msgs/msg/JointState`` of the joints ``joints`` of ``q``: no effort."""

    schema = "sensor_msgs/msg/JointState"
    msgdef = _msgdef(
        "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n"
    )
    joints: ClassVar[slice]

    def body(self, lay: Layout, joint_names: Sequence[str]) -> Layout:
        names = joint_names[self.joints]
        lay.prim("I", 4, const=len(names))
        for n in names:
            lay.string(n)
        return lay.float64_seq(len(names)).float64_seq(len(names)).prim("I", 4, const=0)

    def fields(self, v: list[Any], joint_names: Sequence[str]) -> dict[str, Any]:
        names = list(joint_names[self.joints])
        return {"name": names, "position": v[: len(names)], "velocity": v[len(names) :], "effort": []}


class ArmJoints(_JointState):
    """The arm: position ``q[3:10]`` [rad], velocity ``u_meas[2:9]`` [rad/s]."""

    joints = slice(3, 10)

    def values(self, cols: Mapping[str, np.ndarray]) -> np.ndarray:
        """Arm joint positions, then rates."""
        return np.hstack([cols["q"][:, 3:10], cols["u_meas"][:, 2:9]])


class BaseJoints(_JointState):
    """The planar base: position ``q[0:3]``, velocity ``q_dot = S(phi) [v, omega]`` (3.56)."""

    joints = slice(0, 3)

    def values(self, cols: Mapping[str, np.ndarray]) -> np.ndarray:
        """Base joint positions, then rates."""
        q, u = cols["q"], cols["u_meas"]
        qd = np.column_stack([u[:, 0] * np.cos(q[:, 2]), u[:, 0] * np.sin(q[:, 2]), u[:, 1]])
        return np.hstack([q[:, :3], qd])


class PoseStamped(Topic):
    """A pose from a position column and a ``(w, x, y, z)`` quaternion column."""

    schema = "geometry_msgs/msg/PoseStamped"
    msgdef = _msgdef(
        "std_msgs/Header header\ngeometry_msgs/Pose pose\n",
        ("geometry_msgs/Pose", "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n"),
        ("geometry_msgs/Point", _VECTOR3[1]),
        ("geometry_msgs/Quaternion", "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"),
    )

    def body(self, lay: Layout, joint_names: Sequence[str]) -> Layout:
        """Position then orientation: seven float64."""
        return lay.prim("d", 8, 7)

    def values(self, cols: Mapping[str, np.ndarray]) -> np.ndarray:
        """Position, then the quaternion reordered (w, x, y, z) -> (x, y, z, w)."""
        pos, quat = (cols[c] for c in self.columns)
        return np.hstack([pos, quat[:, [1, 2, 3, 0]]])

    def fields(self, v: list[Any], joint_names: Sequence[str]) -> dict[str, Any]:
        """``pose.position`` and ``pose.orientation``."""
        return {"pose": {"position": _keyed("xyz", v[:3]), "orientation": _keyed("xyzw", v[3:])}}


class _TwoVectors(Topic):
    """A stamped pair of ``Vector3`` (``parts``: the field, then its two vectors)."""

    parts: ClassVar[tuple[str, str, str]]

    def body(self, lay: Layout, joint_names: Sequence[str]) -> Layout:
        return lay.prim("d", 8, 6)

    def fields(self, v: list[Any], joint_names: Sequence[str]) -> dict[str, Any]:
        field, a, b = self.parts
        return {field: {a: _keyed("xyz", v[:3]), b: _keyed("xyz", v[3:])}}


class TwistStamped(_TwoVectors):
    """A twist column: linear [m/s] then angular [rad/s]."""

    schema = "geometry_msgs/msg/TwistStamped"
    msgdef = _msgdef(
        "std_msgs/Header header\ngeometry_msgs/Twist twist\n",
        ("geometry_msgs/Twist", "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n"),
        _VECTOR3,
    )
    parts = ("twist", "linear", "angular")


class ForceStamped(_TwoVectors):
    """A force column [N] as a wrench with zero torque."""

    schema = "geometry_msgs/msg/WrenchStamped"
    msgdef = _msgdef(
        "std_msgs/Header header\ngeometry_msgs/Wrench wrench\n",
        ("geometry_msgs/Wrench", "geometry_msgs/Vector3 force\ngeometry_msgs/Vector3 torque\n"),
        _VECTOR3,
    )
    parts = ("wrench", "force", "torque")

    def values(self, cols: Mapping[str, np.ndarray]) -> np.ndarray:
        """The force, then a zero torque."""
        f = cols[self.columns[0]]
        return np.hstack([f, np.zeros((f.shape[0], 3))])


class TeleopStatus(Topic):
    """What has no standard type; its fields are named and ordered like its columns."""

    schema = "mmteleop_msgs/msg/TeleopStatus"
    msgdef = _msgdef(
        "# State of the teleoperation loop that has no standard ROS 2 type.\n"
        "std_msgs/Header header\n"
        "bool clutch                 # true while the operator holds the clutch\n"
        "bool base_moving            # slave base mode: true while the base may move (6.3.2)\n"
        "bool watchdog               # true while the slave holds still for a stale command\n"
        "bool master_hold            # true while the master holds for bad device input\n"
        "uint8 active_limits         # number of active joint-limit tasks (4.1)-(4.3)\n"
        "float64 manipulability      # arm manipulability P_a (4.8)\n"
        "float64 fwd_age             # age [s] of the command the slave used (NaN: none)\n"
        "float64 bwd_age             # age [s] of the feedback the master used (NaN: none)\n"
        "float64[3] desired_change   # k1 p~*_e [m], ee frame (4.13)\n"
        "float64[3] measured_change  # p~_e [m], ee frame, from the delayed feedback\n"
        "float64[3] error            # desired_change - measured_change [m]\n"
    )

    def body(self, lay: Layout, joint_names: Sequence[str]) -> Layout:
        """Four bools, a uint8, three float64 and three float64[3]."""
        return lay.prim("?", 1, 4).prim("B", 1).prim("d", 8, 3).prim("d", 8, 9)

    def pack_values(self, row: np.ndarray) -> list[Any]:
        """Flags true above 0.5 (NaN: false); the limit count clipped to a uint8."""
        flags = [bool(x > 0.5) if np.isfinite(x) else False for x in row[:4]]
        limits = int(row[4]) if np.isfinite(row[4]) else 0
        return [*flags, min(max(limits, 0), 255), *row[5:].tolist()]

    def fields(self, v: list[Any], joint_names: Sequence[str]) -> dict[str, Any]:
        """Eight scalars, then three 3-vectors, named like the columns."""
        vectors = {c: v[8 + 3 * i : 11 + 3 * i] for i, c in enumerate(self.columns[8:])}
        return {**_keyed(self.columns[:8], v[:8]), **vectors}


class PassivityStatus(Topic):
    """The passivity layer's energies and dissipated powers (docs/delay.md), when it ran."""

    schema = "mmteleop_msgs/msg/Passivity"
    msgdef = _msgdef(
        "# Time-domain passivity layer on the link; [linear, angular] per field.\n"
        "std_msgs/Header header\n"
        "float64[2] master_in        # energy into the link at the master port [J]\n"
        "float64[2] master_out       # energy out of it at the master port [J]\n"
        "float64[2] slave_in         # energy into the link at the slave port [J]\n"
        "float64[2] slave_out        # energy out of it at the slave port [J]\n"
        "float64 master_dissipated   # power of the master's damper [W]\n"
        "float64 slave_dissipated    # power of the slave's damper [W]\n"
    )
    names: ClassVar[tuple[str, ...]] = ("master_in", "master_out", "slave_in", "slave_out")
    optional = True

    def body(self, lay: Layout, joint_names: Sequence[str]) -> Layout:
        """Ten float64."""
        return lay.prim("d", 8, 10)

    def fields(self, v: list[Any], joint_names: Sequence[str]) -> dict[str, Any]:
        """Four pairs, then two scalars."""
        pairs = {n: v[2 * i : 2 * i + 2] for i, n in enumerate(self.names)}
        return {**pairs, "master_dissipated": v[8], "slave_dissipated": v[9]}


#: Every topic of the log, in the order they are written per row (schemas: first use).
TOPICS: tuple[Topic, ...] = (
    ArmJoints("/arm/joint_states", "", ("q", "u_meas")),
    BaseJoints("/base/joint_states", "", ("q", "u_meas")),
    PoseStamped("/ee/pose", "world", ("ee_pos", "ee_quat")),
    PoseStamped("/pen/pose", "joystick", ("pen_pos", "pen_quat")),
    TwistStamped("/master/twist", "ee", ("twist_master",)),
    TwistStamped("/slave/twist", "ee", ("twist_slave",)),
    ForceStamped("/master/force", "joystick", ("force",)),
    TeleopStatus(
        "/teleop/status",
        "ee",
        ("clutch", "base_moving", "watchdog", "master_hold", "active_limits", "manipulability")
        + ("fwd_age", "bwd_age", "desired_change", "measured_change", "error"),
    ),
    PassivityStatus("/link/passivity", "", ("tdpa_energy", "tdpa_power")),
)


class Events:
    """The events topic of a live process: ``rcl_interfaces/msg/Log``, as ROS 2's ``/rosout``.

    Not a row topic (its text varies, so it has no fixed CDR layout): written by
    mcap-ros2-support's encoder from this schema, one message per event (a few a second
    at most), by :class:`mmteleop.runtime.events.Console`. ``name`` is the process's role,
    ``function`` the event's kind, ``msg`` its line.
    """

    name = "/rosout"
    schema = "rcl_interfaces/msg/Log"
    msgdef = (
        "byte DEBUG=10\nbyte INFO=20\nbyte WARN=30\nbyte ERROR=40\nbyte FATAL=50\n"
        "builtin_interfaces/Time stamp\nuint8 level\nstring name\nstring msg\nstring file\n"
        f"string function\nuint32 line\n{SEP}\nMSG: builtin_interfaces/Time\n{_TIME}"
    )
