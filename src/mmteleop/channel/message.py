"""The envelope every channel message travels in: sequence number, send stamp, payload."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Generic, TypeVar

P = TypeVar("P")


@dataclass(frozen=True)
class Message(Generic[P]):
    """One message on a channel.

    Attributes:
        seq: Sequence number, increasing by one per message a sender sends (from 0).
        t_send: Send time [s] on the sender's clock.
        payload: The content (:class:`~mmteleop.control.messages.MasterCommand` or
            :class:`~mmteleop.control.messages.SlaveFeedback`).
    """

    seq: int
    t_send: float
    payload: P


@dataclass(frozen=True)
class Delivery(Generic[P]):
    """A message as a receiver sees it at time ``t``.

    Attributes:
        message: The message.
        age: ``t - t_send`` [s] as the receiver estimates it (exact in one process;
            offset-corrected across machines).
    """

    message: Message[P]
    age: float
