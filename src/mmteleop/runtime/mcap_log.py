"""The standard log of a run: an MCAP file with ROS 2 message schemas (DESIGN.md, "Data").

One row of the run's time series (:data:`mmteleop.runtime.recorder.COLUMNS`) becomes one
message on each topic of :data:`TOPICS`, stamped with the run time (``header.stamp`` and
the MCAP log time are both ``t`` plus an optional offset). Types are the standard ones
(``sensor_msgs/msg/JointState``, ``geometry_msgs/msg/PoseStamped``, ``TwistStamped``,
``WrenchStamped``) plus ``mmteleop_msgs/msg/TeleopStatus`` for what has no standard type
(base mode, manipulability P_a (4.8), message ages, the changes of (4.13)). Each schema
is embedded as ROS 2 ``.msg`` text, so Foxglove, PlotJuggler and the ``rosbags`` library
decode the file without a ROS installation.

Frames (docs/conventions.md): the end-effector pose is in ``world``, the pen pose in
``joystick``, twists in ``ee``, the device force in ``joystick``. Quaternions convert from
the recorder's ``(w, x, y, z)`` to ROS' ``(x, y, z, w)`` here, at the log boundary.

Speed: messages are packed to CDR by precompiled :class:`struct.Struct` layouts (about
1 us each instead of ~15 us through the generic encoder). The first message of every
topic is also encoded by mcap-ros2-support's encoder from the schema text and must match
byte for byte, so a layout can never drift from its schema unnoticed.

An interrupted run keeps a readable file: :class:`McapLogger` is a context manager,
closes itself at interpreter exit, and :func:`close_on_signals` turns SIGTERM into an
exception so ``with`` blocks unwind (SIGINT already raises ``KeyboardInterrupt``). A
file cut off by a hard kill keeps its completed chunks; :func:`recover` finishes it.
"""

from __future__ import annotations

import contextlib
import signal
import struct
import weakref
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap.writer import CompressionType
from mcap.writer import Writer as _McapWriter

from mmteleop.errors import InvalidInputError, MMTeleopError

SEP = "=" * 80

_TIME = "int32 sec\nuint32 nanosec\n"
_HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
_VECTOR3 = "float64 x\nfloat64 y\nfloat64 z\n"
_POINT = "float64 x\nfloat64 y\nfloat64 z\n"
_QUATERNION = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"


def _msgdef(main: str, deps: Sequence[tuple[str, str]]) -> str:
    """ROS 2 schema text: the main definition, then each dependency after a separator."""
    parts = [main]
    for name, text in deps:
        parts.append(f"{SEP}\nMSG: {name}\n{text}")
    return "\n".join(parts)


_HDR_DEPS = [("std_msgs/Header", _HEADER), ("builtin_interfaces/Time", _TIME)]

#: Schema name -> ROS 2 message definition text (main type first, then dependencies).
MSGDEFS: dict[str, str] = {
    "sensor_msgs/msg/JointState": _msgdef(
        "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\nfloat64[] effort\n",
        _HDR_DEPS,
    ),
    "geometry_msgs/msg/PoseStamped": _msgdef(
        "std_msgs/Header header\ngeometry_msgs/Pose pose\n",
        [
            *_HDR_DEPS,
            (
                "geometry_msgs/Pose",
                "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n",
            ),
            ("geometry_msgs/Point", _POINT),
            ("geometry_msgs/Quaternion", _QUATERNION),
        ],
    ),
    "geometry_msgs/msg/TwistStamped": _msgdef(
        "std_msgs/Header header\ngeometry_msgs/Twist twist\n",
        [
            *_HDR_DEPS,
            (
                "geometry_msgs/Twist",
                "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n",
            ),
            ("geometry_msgs/Vector3", _VECTOR3),
        ],
    ),
    "geometry_msgs/msg/WrenchStamped": _msgdef(
        "std_msgs/Header header\ngeometry_msgs/Wrench wrench\n",
        [
            *_HDR_DEPS,
            ("geometry_msgs/Wrench", "geometry_msgs/Vector3 force\ngeometry_msgs/Vector3 torque\n"),
            ("geometry_msgs/Vector3", _VECTOR3),
        ],
    ),
    "mmteleop_msgs/msg/TeleopStatus": _msgdef(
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
        "float64[3] error            # desired_change - measured_change [m]\n",
        _HDR_DEPS,
    ),
}


class McapLogError(MMTeleopError, ValueError):
    """A row cannot be logged, or a CDR layout disagrees with its schema."""


# --- CDR layouts ------------------------------------------------------------------------


class _Layout:
    """A fixed CDR (little-endian, XCDR1) layout built field by field.

    Strings and sequence lengths are constants of the topic (frame_id, joint names); the
    variable parts are the stamp and float64 / bool / uint8 values, in field order.
    """

    def __init__(self) -> None:
        self.fmt = "<"
        self.offset = 0  # bytes since the start of the payload (after the 4-byte header)
        self.slots: list[Any] = []  # constants, or None for a value given at pack time

    def _align(self, n: int) -> None:
        pad = (-self.offset) % n
        self.fmt += "x" * pad
        self.offset += pad

    def prim(self, code: str, size: int, count: int = 1, const: Any = None) -> _Layout:
        self._align(size)
        self.fmt += code * count
        self.offset += size * count
        self.slots.extend([const] * count)
        return self

    def string(self, s: str) -> _Layout:
        b = s.encode()
        self.prim("I", 4, const=len(b) + 1)
        self.fmt += f"{len(b) + 1}s"
        self.offset += len(b) + 1
        self.slots.append(b)
        return self

    def header(self, frame_id: str) -> _Layout:
        return self.prim("i", 4).prim("I", 4).string(frame_id)

    def float64_seq(self, n: int) -> _Layout:
        return self.prim("I", 4, const=n).prim("d", 8, n)

    def build(self) -> _Packer:
        return _Packer(struct.Struct(self.fmt), self.slots)


class _Packer:
    """Packs the variable values of a layout into a CDR message (with its 4-byte header)."""

    _ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR_LE

    def __init__(self, st: struct.Struct, slots: list[Any]) -> None:
        self.st = st
        self.slots = slots
        self.var = [i for i, s in enumerate(slots) if s is None]

    def pack(self, values: Sequence[Any]) -> bytes:
        args = list(self.slots)
        for i, v in zip(self.var, values, strict=True):
            args[i] = v
        return self._ENCAPSULATION + self.st.pack(*args)


@dataclass(frozen=True)
class Topic:
    """One topic of the log.

    Attributes:
        name: Topic name.
        schema: ROS 2 message type (a key of :data:`MSGDEFS`).
        frame_id: ``header.frame_id`` (docs/conventions.md).
        columns: Recorder columns the message is made from.
    """

    name: str
    schema: str
    frame_id: str
    columns: tuple[str, ...]


#: Every topic of the log, in the order they are written per row.
TOPICS: tuple[Topic, ...] = (
    Topic("/arm/joint_states", "sensor_msgs/msg/JointState", "", ("q", "u_meas")),
    Topic("/base/joint_states", "sensor_msgs/msg/JointState", "", ("q", "u_meas")),
    Topic("/ee/pose", "geometry_msgs/msg/PoseStamped", "world", ("ee_pos", "ee_quat")),
    Topic("/pen/pose", "geometry_msgs/msg/PoseStamped", "joystick", ("pen_pos", "pen_quat")),
    Topic("/master/twist", "geometry_msgs/msg/TwistStamped", "ee", ("twist_master",)),
    Topic("/slave/twist", "geometry_msgs/msg/TwistStamped", "ee", ("twist_slave",)),
    Topic("/master/force", "geometry_msgs/msg/WrenchStamped", "joystick", ("force",)),
    Topic(
        "/teleop/status",
        "mmteleop_msgs/msg/TeleopStatus",
        "ee",
        (
            "clutch",
            "base_moving",
            "watchdog",
            "master_hold",
            "active_limits",
            "manipulability",
            "fwd_age",
            "bwd_age",
            "desired_change",
            "measured_change",
            "error",
        ),
    ),
)

_BOOLS = ("clutch", "base_moving", "watchdog", "master_hold")


def _default_joint_names() -> tuple[str, ...]:
    from mmteleop.model import load_robot

    return load_robot().joint_names


def _layout(topic: Topic, joint_names: Sequence[str]) -> _Layout:
    lay = _Layout().header(topic.frame_id)
    if topic.schema == "sensor_msgs/msg/JointState":
        names = joint_names[3:] if topic.name.startswith("/arm") else joint_names[:3]
        lay.prim("I", 4, const=len(names))
        for n in names:
            lay.string(n)
        return lay.float64_seq(len(names)).float64_seq(len(names)).prim("I", 4, const=0)
    if topic.schema == "geometry_msgs/msg/PoseStamped":
        return lay.prim("d", 8, 7)
    if topic.schema in ("geometry_msgs/msg/TwistStamped", "geometry_msgs/msg/WrenchStamped"):
        return lay.prim("d", 8, 6)
    # TeleopStatus
    return lay.prim("?", 1, 4).prim("B", 1).prim("d", 8, 3).prim("d", 8, 9)


def _row_values(topic: Topic, cols: Mapping[str, np.ndarray]) -> np.ndarray:
    """Collect the float values of ``topic`` for every row, (n, k), in field order."""
    if topic.name == "/arm/joint_states":
        return np.hstack([cols["q"][:, 3:10], cols["u_meas"][:, 2:9]])
    if topic.name == "/base/joint_states":
        q, u = cols["q"], cols["u_meas"]
        # Joint rates of the planar base: q_dot = S(phi) [v, omega] (3.56).
        qd = np.column_stack([u[:, 0] * np.cos(q[:, 2]), u[:, 0] * np.sin(q[:, 2]), u[:, 1]])
        return np.hstack([q[:, :3], qd])
    if topic.schema == "geometry_msgs/msg/PoseStamped":
        pos, quat = (cols[c] for c in topic.columns)
        return np.hstack([pos, quat[:, [1, 2, 3, 0]]])  # (w, x, y, z) -> (x, y, z, w)
    if topic.schema == "geometry_msgs/msg/WrenchStamped":
        return np.hstack([cols["force"], np.zeros((cols["force"].shape[0], 3))])
    if topic.schema == "geometry_msgs/msg/TwistStamped":
        return cols[topic.columns[0]]
    return np.hstack([cols[c].reshape(cols[c].shape[0], -1) for c in topic.columns])


def _as_message(
    topic: Topic, stamp: tuple[int, int], vals: Sequence[float], joint_names: Sequence[str]
) -> dict[str, Any]:
    """Build the same message as a dict, for the check against mcap-ros2-support."""
    header = {"stamp": {"sec": stamp[0], "nanosec": stamp[1]}, "frame_id": topic.frame_id}
    v = [float(x) for x in vals]
    if topic.schema == "sensor_msgs/msg/JointState":
        names = joint_names[3:] if topic.name.startswith("/arm") else joint_names[:3]
        k = len(names)
        return {
            "header": header,
            "name": list(names),
            "position": v[:k],
            "velocity": v[k:],
            "effort": [],
        }
    if topic.schema == "geometry_msgs/msg/PoseStamped":
        return {
            "header": header,
            "pose": {
                "position": dict(zip("xyz", v[:3], strict=True)),
                "orientation": dict(zip("xyzw", v[3:], strict=True)),
            },
        }
    if topic.schema == "geometry_msgs/msg/TwistStamped":
        return {
            "header": header,
            "twist": {
                "linear": dict(zip("xyz", v[:3], strict=True)),
                "angular": dict(zip("xyz", v[3:], strict=True)),
            },
        }
    if topic.schema == "geometry_msgs/msg/WrenchStamped":
        return {
            "header": header,
            "wrench": {
                "force": dict(zip("xyz", v[:3], strict=True)),
                "torque": dict(zip("xyz", v[3:], strict=True)),
            },
        }
    return {
        "header": header,
        **{b: bool(x) for b, x in zip(_BOOLS, vals[:4], strict=True)},
        "active_limits": int(vals[4]),
        "manipulability": v[5],
        "fwd_age": v[6],
        "bwd_age": v[7],
        "desired_change": v[8:11],
        "measured_change": v[11:14],
        "error": v[14:17],
    }


def _pack_values(topic: Topic, vals: np.ndarray) -> list[Any]:
    if topic.schema != "mmteleop_msgs/msg/TeleopStatus":
        return vals.tolist()
    flags = [bool(x > 0.5) if np.isfinite(x) else False for x in vals[:4]]
    limits = int(vals[4]) if np.isfinite(vals[4]) else 0
    return [*flags, min(max(limits, 0), 255), *vals[5:].tolist()]


def stamp_of(t: float, offset_ns: int = 0) -> tuple[int, int]:
    """``(sec, nanosec)`` of run time ``t`` [s] plus ``offset_ns`` (builtin_interfaces/Time)."""
    ns = int(round(t * 1e9)) + offset_ns
    return ns // 1_000_000_000, ns % 1_000_000_000


# --- the writer -------------------------------------------------------------------------


def _finish(writer: _McapWriter, stream: IO[bytes], state: dict[str, bool]) -> None:
    if not state["closed"]:
        state["closed"] = True
        try:
            writer.finish()
        finally:
            stream.close()


class McapLogger:
    """Streaming MCAP writer of a run's rows; usable row by row from a running loop.

    Args:
        path: File to write (``.mcap``); its folder is created.
        joint_names: Names of ``q`` (10); the packaged model's when None.
        period: Minimum time [s] between logged rows (None: every row given).
        stamp_offset_ns: Added to every stamp (e.g. the wall-clock start of the run);
            0 leaves stamps at run time.
        chunk_size: MCAP chunk size [bytes]: smaller loses less on a hard kill.
        metadata: Key-value strings stored as MCAP metadata ``"mmteleop"`` (run name,
            configuration text).

    Use as a context manager, or call :meth:`close`; a logger not closed is closed at
    interpreter exit.
    """

    def __init__(
        self,
        path: str | Path,
        joint_names: Sequence[str] | None = None,
        period: float | None = None,
        stamp_offset_ns: int = 0,
        chunk_size: int = 256 * 1024,
        metadata: Mapping[str, str] | None = None,
    ) -> None:
        names = tuple(joint_names) if joint_names is not None else _default_joint_names()
        if len(names) != 10:
            raise InvalidInputError("joint_names", "10 names in the order of q", f"{len(names)}")
        if period is not None and not period > 0:
            raise InvalidInputError("period", "a positive time [s] or None", repr(period))
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.joint_names = names
        self.period = period
        self.offset_ns = int(stamp_offset_ns)
        self.counts: dict[str, int] = {tp.name: 0 for tp in TOPICS}
        self._last_t = -np.inf
        self._stream: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 (closed by close())
        self._writer = _McapWriter(self._stream, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._writer.start(profile="ros2", library="mmteleop mcap_log")
        schema_ids = {
            name: self._writer.register_schema(name=name, encoding="ros2msg", data=text.encode())
            for name, text in MSGDEFS.items()
        }
        self._channels = {
            tp.name: self._writer.register_channel(
                topic=tp.name, message_encoding="cdr", schema_id=schema_ids[tp.schema]
            )
            for tp in TOPICS
        }
        self._packers = {tp.name: _layout(tp, names).build() for tp in TOPICS}
        self._checked: set[str] = set()
        if metadata:
            self._writer.add_metadata("mmteleop", {str(k): str(v) for k, v in metadata.items()})
        self._state = {"closed": False}
        self._finalizer = weakref.finalize(self, _finish, self._writer, self._stream, self._state)

    @property
    def closed(self) -> bool:
        """True once the file is finished (summary and footer written)."""
        return self._state["closed"]

    def __enter__(self) -> McapLogger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Write the summary and footer and close the file; safe to call twice."""
        self._finalizer()

    def _check(self, topic: Topic, stamp: tuple[int, int], vals: np.ndarray, data: bytes) -> None:
        """Compare the first message of a topic with mcap-ros2-support's encoding."""
        from mcap_ros2._dynamic import serialize_dynamic

        enc = serialize_dynamic(topic.schema, MSGDEFS[topic.schema])[topic.schema]
        ref = enc(_as_message(topic, stamp, _pack_values(topic, vals), self.joint_names))
        if bytes(ref) != data:
            raise McapLogError(f"CDR layout of {topic.schema} on {topic.name} disagrees with its schema")
        self._checked.add(topic.name)

    def _write(self, t: float, values: Mapping[str, np.ndarray], i: int) -> None:
        stamp = stamp_of(t, self.offset_ns)
        log_time = stamp[0] * 1_000_000_000 + stamp[1]
        for tp in TOPICS:
            arr = values.get(tp.name)
            if arr is None:
                continue
            vals = arr[i]
            data = self._packers[tp.name].pack([stamp[0], stamp[1], *_pack_values(tp, vals)])
            if tp.name not in self._checked:
                self._check(tp, stamp, vals, data)
            seq = self.counts[tp.name]
            self._writer.add_message(
                channel_id=self._channels[tp.name],
                log_time=log_time,
                publish_time=log_time,
                sequence=seq,
                data=data,
            )
            self.counts[tp.name] = seq + 1

    def _due(self, t: float) -> bool:
        if self.period is None:
            return True
        return t >= self._last_t + self.period - 1e-9

    def write_row(self, row: Mapping[str, Any]) -> None:
        """Log one row: ``t`` [s] and any recorder columns.

        A topic is written when all its columns are present.

        Raises:
            McapLogError: The logger is closed.
            InvalidInputError: ``t`` is missing or a column has the wrong width.
        """
        if self.closed:
            raise McapLogError(f"McapLogger for '{self.path}' is closed")
        if "t" not in row:
            raise InvalidInputError(
                "row", "a mapping with 't' [s] and recorder columns", f"keys {sorted(row)}"
            )
        t = float(np.asarray(row["t"]).reshape(-1)[0])
        if not self._due(t):
            return
        cols = {k: np.asarray(v, dtype=float).reshape(1, -1) for k, v in row.items() if k != "t"}
        self._write(t, _topic_values(cols), 0)
        self._last_t = t

    def write_timeseries(self, data: Mapping[str, np.ndarray]) -> None:
        """Log every row of a saved time series (``recorder.load_timeseries``).

        Raises:
            InvalidInputError: ``t`` is missing or a column has a different length.
        """
        if "t" not in data:
            raise InvalidInputError("data", "a column 't'", f"columns {sorted(data)}")
        t = np.asarray(data["t"], dtype=float).reshape(-1)
        cols = {}
        for k, v in data.items():
            if k == "t":
                continue
            a = np.asarray(v, dtype=float)
            a = a.reshape(a.shape[0], -1) if a.ndim else a.reshape(1, 1)
            if a.shape[0] != t.size:
                raise InvalidInputError(k, f"{t.size} rows like 't'", f"{a.shape[0]} rows")
            cols[k] = a
        values = _topic_values(cols)
        for i in range(t.size):
            if self.closed:
                raise McapLogError(f"McapLogger for '{self.path}' is closed")
            if self._due(t[i]):
                self._write(float(t[i]), values, i)
                self._last_t = float(t[i])


def _topic_values(cols: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    from mmteleop.runtime.recorder import COLUMNS

    for k, a in cols.items():
        if k in COLUMNS and a.shape[1] != COLUMNS[k]:
            raise InvalidInputError(k, f"{COLUMNS[k]} values per row", f"{a.shape[1]}")
    return {tp.name: _row_values(tp, cols) for tp in TOPICS if all(c in cols for c in tp.columns)}


def write_mcap(
    path: str | Path,
    data: Mapping[str, np.ndarray],
    **kwargs: Any,
) -> dict[str, int]:
    """Write a whole saved time series as one MCAP file.

    Args:
        path: Output file.
        data: Recorder columns.
        **kwargs: Passed to :class:`McapLogger` (``period``, ``joint_names``, ...).

    Returns:
        Messages written per topic.
    """
    with McapLogger(path, **kwargs) as log:
        log.write_timeseries(data)
    return dict(log.counts)


def recover(path: str | Path, out: str | Path) -> dict[str, int]:
    """Copy every complete message of an unfinished MCAP file into a finished one.

    A writer killed hard (SIGKILL, power loss) leaves its header, schemas, channels and
    the chunks completed so far, but no summary or footer; readers that seek to the
    footer refuse such a file. This streams its records until the truncated tail and
    writes them again with a proper end (like ``mcap recover``). Works on finished files
    too (a plain copy).

    Args:
        path: The unfinished file.
        out: The file to write (must differ from ``path``).

    Returns:
        Messages recovered per topic.

    Raises:
        InvalidInputError: ``out`` is ``path``.
    """
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader

    src, dst = Path(path), Path(out)
    if src.resolve() == dst.resolve():
        raise InvalidInputError("out", "a file other than the one recovered", f"'{dst}'")
    counts: dict[str, int] = {}
    with open(src, "rb") as f, open(dst, "wb") as g:
        w = _McapWriter(g, compression=CompressionType.ZSTD)
        w.start(profile="ros2", library="mmteleop mcap_log recover")
        schemas: dict[int, int] = {}
        channels: dict[int, tuple[int, str]] = {}
        try:
            for rec in StreamReader(f, validate_crcs=True).records:
                # A finished file repeats schemas and channels in its summary: once each.
                if isinstance(rec, Schema) and rec.id not in schemas:
                    schemas[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                elif isinstance(rec, Channel) and rec.id not in channels:
                    cid = w.register_channel(
                        rec.topic, rec.message_encoding, schemas.get(rec.schema_id, 0), rec.metadata
                    )
                    channels[rec.id] = (cid, rec.topic)
                elif isinstance(rec, Message) and rec.channel_id in channels:
                    cid, topic = channels[rec.channel_id]
                    w.add_message(cid, rec.log_time, rec.data, rec.publish_time, rec.sequence)
                    counts[topic] = counts.get(topic, 0) + 1
                elif isinstance(rec, Metadata):
                    w.add_metadata(rec.name, rec.metadata)
        except McapError:
            pass  # the truncated tail: a record cut off by the kill
        w.finish()
    return counts


@contextlib.contextmanager
def close_on_signals(signals: Sequence[int] = (signal.SIGTERM,)) -> Iterator[None]:
    """Turn the given signals into ``SystemExit(128 + signum)`` inside the block.

    So a run stopped by ``kill`` unwinds its ``with McapLogger(...)`` and leaves a
    finished file, as Ctrl-C (``KeyboardInterrupt``) already does. Main thread only;
    the previous handlers come back on exit.
    """

    def _raise(signum: int, _frame: object) -> None:
        raise SystemExit(128 + signum)

    old = {s: signal.signal(s, _raise) for s in signals}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)
