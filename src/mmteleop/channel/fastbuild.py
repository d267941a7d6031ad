"""Build the channel's frozen dataclasses on the receive path without their ``__init__``.

A frozen dataclass's generated ``__init__`` sets each field through
``object.__setattr__``: ~0.45 us for a :class:`Message`, ~0.9 us for a
:class:`SlaveFeedback`, paid for every message the transport hands out. The makers here
write the same fields straight into the new instance's ``__dict__`` (what
``object.__setattr__`` does for these classes) and give an instance equal, field for
field, to the constructor's: the same type, the same attributes, still frozen.

That is only valid while a class has no ``__slots__``, no ``__post_init__`` and exactly
the fields the maker writes; each maker checks that once, at import, and falls back to
the plain constructor otherwise, so a later change to a class cannot make it build
wrong objects. Callers pass every field positionally, in declaration order.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

from mmteleop.channel.message import Delivery, Message
from mmteleop.control.messages import MasterCommand, SlaveFeedback

_new = object.__new__


def _plain_dict_class(cls: type, names: tuple[str, ...]) -> bool:
    """Whether writing ``names`` into an instance's ``__dict__`` is what ``cls()`` does.

    True for a dataclass with exactly these fields, in this order, an instance
    ``__dict__`` (no ``__slots__``) and no ``__post_init__``.
    """
    return (
        dataclasses.is_dataclass(cls)
        and tuple(f.name for f in dataclasses.fields(cls)) == names
        and "__slots__" not in cls.__dict__
        and not hasattr(cls, "__post_init__")
    )


def _message(seq: int, t_send: float, payload: Any) -> Message[Any]:
    o = _new(Message)
    d = o.__dict__
    d["seq"] = seq
    d["t_send"] = t_send
    d["payload"] = payload
    return o


def _delivery(message: Message[Any], age: float) -> Delivery[Any]:
    o = _new(Delivery)
    d = o.__dict__
    d["message"] = message
    d["age"] = age
    return o


def _command(twist_ee: Any, clutch: bool, session: int) -> MasterCommand:
    o = _new(MasterCommand)
    d = o.__dict__
    d["twist_ee"] = twist_ee
    d["clutch"] = clutch
    d["session"] = session
    return o


def _feedback(
    q: Any,
    T_world_ee: Any,
    base_moving: bool,
    manipulability: float,
    command_age: float,
    status: str,
    extra: Any,
) -> SlaveFeedback:
    o = _new(SlaveFeedback)
    d = o.__dict__
    d["q"] = q
    d["T_world_ee"] = T_world_ee
    d["base_moving"] = base_moving
    d["manipulability"] = manipulability
    d["command_age"] = command_age
    d["status"] = status
    d["extra"] = extra
    return o


def _pick(cls: type, names: tuple[str, ...], maker: Callable[..., Any]) -> Callable[..., Any]:
    return maker if _plain_dict_class(cls, names) else cls


#: ``message(seq, t_send, payload)``: a :class:`Message`.
message: Callable[[int, float, Any], Message[Any]] = _pick(Message, ("seq", "t_send", "payload"), _message)
#: ``delivery(message, age)``: a :class:`Delivery`.
delivery: Callable[[Message[Any], float], Delivery[Any]] = _pick(Delivery, ("message", "age"), _delivery)
#: ``command(twist_ee, clutch, session)``: a :class:`MasterCommand`.
command: Callable[[Any, bool, int], MasterCommand] = _pick(
    MasterCommand, ("twist_ee", "clutch", "session"), _command
)
#: ``feedback(q, T_world_ee, base_moving, manipulability, command_age, status, extra)``:
#: a :class:`SlaveFeedback`.
feedback: Callable[..., SlaveFeedback] = _pick(
    SlaveFeedback,
    ("q", "T_world_ee", "base_moving", "manipulability", "command_age", "status", "extra"),
    _feedback,
)
