"""Fixed CDR layouts (little-endian, XCDR1) packed by one precompiled :class:`struct.Struct`.

About 1 us a message instead of ~15 us through the generic encoder. Strings and sequence
lengths are constants of a topic (frame_id, joint names); the values given at pack time
are the stamp and the float64 / bool / uint8 fields, in field order.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import Any

_ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR_LE


class Layout:
    """A CDR layout built field by field (each method appends and returns ``self``)."""

    def __init__(self) -> None:
        self.fmt = "<"
        self.offset = 0  # bytes since the start of the payload (after the 4-byte header)
        self.slots: list[Any] = []  # constants, or None for a value given at pack time

    def prim(self, code: str, size: int, count: int = 1, const: Any = None) -> Layout:
        """``count`` primitives of ``struct`` ``code`` and ``size`` bytes, aligned to it."""
        pad = (-self.offset) % size
        self.fmt += "x" * pad + code * count
        self.offset += pad + size * count
        self.slots.extend([const] * count)
        return self

    def string(self, s: str) -> Layout:
        """A constant string: its length (with the NUL) then its bytes."""
        b = s.encode()
        self.prim("I", 4, const=len(b) + 1)
        self.fmt += f"{len(b) + 1}s"
        self.offset += len(b) + 1
        self.slots.append(b)
        return self

    def header(self, frame_id: str) -> Layout:
        """``std_msgs/Header``: the stamp (given at pack time) and a constant frame_id."""
        return self.prim("i", 4).prim("I", 4).string(frame_id)

    def float64_seq(self, n: int) -> Layout:
        """A ``float64[]`` of constant length ``n``."""
        return self.prim("I", 4, const=n).prim("d", 8, n)

    def build(self) -> Packer:
        """The packer of this layout."""
        return Packer(struct.Struct(self.fmt), self.slots)


class Packer:
    """Packs the values of a layout into a CDR message (with its 4-byte header)."""

    def __init__(self, st: struct.Struct, slots: list[Any]) -> None:
        self.st = st
        self.slots = slots
        self.var = [i for i, s in enumerate(slots) if s is None]

    def pack(self, values: Sequence[Any]) -> bytes:
        """The message of ``values``: one per slot left open, in field order."""
        args = list(self.slots)
        for i, v in zip(self.var, values, strict=True):
            args[i] = v
        return _ENCAPSULATION + self.st.pack(*args)
