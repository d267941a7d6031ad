# The C versions of mmteleop.channel.codec's hot-path functions (see _wire.c).
from collections.abc import Callable
from typing import Any

from mmteleop.channel.message import Message
from mmteleop.control.messages import MasterCommand, SlaveFeedback

VERSION: int
CMD_SIZE: int
FB_OK_SIZE: int
OK_TAIL: bytes

def setup(
    message: type,
    command: type,
    feedback: type,
    scan_command: Callable[..., Any],
    scan_feedback: Callable[..., Any],
    build_command: Callable[..., Any],
    build_feedback: Callable[..., Any],
    encode_fields: Callable[..., Any],
) -> None: ...
def scan_command(data: bytes) -> tuple[int, float, bool, int] | None: ...
def scan_feedback(data: bytes) -> tuple[int, float, bool, int] | None: ...
def build_command(data: bytes) -> Message[MasterCommand]: ...
def build_feedback(data: bytes) -> Message[SlaveFeedback]: ...
def encode_fields(seq: int, t_send: float, payload: Any, session: int | None = None) -> bytes: ...
