"""The receive path of one stream: raw arrivals in, the newest accepted message out.

A receiver that polls gets every arrival since its last poll, of which it uses only the
newest that passes its :class:`~mmteleop.channel.receiver_guard.ReceiverGuard`. So
:class:`Intake` reads of each arrival only what the guard checks (sequence number, send
stamp, finiteness and, for commands, the session and the twist's bounds:
:func:`~mmteleop.channel.codec.scan_command`, :func:`~mmteleop.channel.codec.scan_feedback`),
runs the guard on those fields, and builds the message (arrays, dataclasses) of the
newest accepted one only. Arrivals in any other layout take the full decoder
(:func:`~mmteleop.channel.codec.decode_checked`) and the same checks, so what is
accepted, dropped and counted is what decoding each arrival and passing it to
:meth:`ReceiverGuard.check` would give.
"""

from __future__ import annotations

import struct
from collections import deque
from collections.abc import Callable
from typing import Any

from mmteleop.channel.codec import (
    DecodeError,
    build_command,
    build_feedback,
    decode_checked,
    scan_command,
    scan_feedback,
)
from mmteleop.channel.message import Message
from mmteleop.channel.receiver_guard import DropReason, ReceiverGuard
from mmteleop.control.messages import MasterCommand, SlaveFeedback
from mmteleop.errors import InvalidInputError

_TWIST = struct.Struct("<6d")  # a command's twist, after the 18-byte header


class Intake:
    """Decodes and checks the arrivals of one stream of ``expect`` messages.

    Args:
        guard: The stream's guard (it keeps the counts and the last sequence number).
        expect: :class:`MasterCommand` or :class:`SlaveFeedback`.

    Raises:
        InvalidInputError: ``expect`` is another type.
    """

    def __init__(self, guard: ReceiverGuard, expect: type) -> None:
        self._scan: Callable[[bytes], tuple[int, float, bool, int] | None]
        self._build: Callable[[bytes], Message[Any]]
        if expect is MasterCommand:
            self._scan, self._build = scan_command, build_command
        elif expect is SlaveFeedback:
            self._scan, self._build = scan_feedback, build_feedback
        else:
            name = getattr(expect, "__name__", repr(expect))
            raise InvalidInputError("expect", "MasterCommand or SlaveFeedback", name)
        self.guard = guard
        self.expect = expect
        self._commands = expect is MasterCommand

    def drain(
        self,
        inbox: deque[tuple[float, bytes]],
        offset: float,
        uncertainty: float,
        holder: int | None,
        each: Callable[[float, Message[Any]], object] | None = None,
    ) -> tuple[Message[Any] | None, float, int]:
        """Check every arrival of ``inbox`` (in order) and empty it.

        Args:
            inbox: ``(t_arrival, bytes)`` pairs, arrival times [s] on the local clock.
            offset: Peer clock minus local clock [s]; a send stamp minus it is local.
            uncertainty: Bound [s] on the offset's error (the guard's future check).
            holder: For commands: the session that holds the robot (``None``: none).
            each: If given, called with ``(t_arrival, message)`` for every accepted
                arrival, in order (each one then gets built).

        Returns:
            ``(newest, t_arrival, accepted)``: the newest accepted message (``None`` if
            none), its arrival time, and how many arrivals were accepted.
        """
        guard = self.guard
        scan, build, check, commands = self._scan, self._build, guard.check_fields, self._commands
        plausible = guard.config.plausible
        newest: Message[Any] | None = None
        newest_data = b""
        t_newest = 0.0
        accepted = 0
        for t_arr, data in inbox:
            h = scan(data)
            msg: Message[Any] | None = None
            if h is None:  # not the common layout: decode it all (or count it bad)
                try:
                    msg, finite = decode_checked(data, self.expect)
                except DecodeError:
                    guard.drop(DropReason.SCHEMA)
                    continue
                seq, t_send = msg.seq, msg.t_send
                other = commands and msg.payload.session != holder
            else:
                seq, t_send, finite, session = h
                other = commands and session != holder
            ok = not (commands and finite) or plausible(_TWIST.unpack_from(data, 18))
            if check(seq, t_send - offset, t_arr, uncertainty, finite, other, ok) is not None:
                continue
            accepted += 1
            if each is not None:
                if msg is None:
                    msg = build(data)
                each(t_arr, msg)
            newest, newest_data, t_newest = msg, data, t_arr
        inbox.clear()
        if accepted and newest is None:
            newest = build(newest_data)
        return newest, t_newest, accepted
