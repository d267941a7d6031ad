"""Channels between master and slave (layer 4): in-process delay lines and the network.

Every message carries a sequence number and its send time (:class:`Message`); a receiver
gets a :class:`Delivery` that adds the message's age. :class:`DelayLine` is one direction
of an in-process link; :class:`LinkConfig` says where the delay sits.
"""

from typing import Any

from mmteleop.channel.clock_sync import ClockSync
from mmteleop.channel.codec import DecodeError, decode, encode
from mmteleop.channel.config import ChannelConfig, DelayMode, LinkConfig, Policy
from mmteleop.channel.delay_line import ChannelStats, DelayLine
from mmteleop.channel.message import Delivery, Message
from mmteleop.channel.receiver_guard import (
    MSG_MASTER_REFUSED,
    DropReason,
    GuardConfig,
    MasterLock,
    ReceiverGuard,
)

#: The Zenoh transport lives in mmteleop.channel.zenoh (the optional [live] extra);
#: it imports zenoh only when a link is opened.

__all__ = [
    "MSG_MASTER_REFUSED",
    "ChannelConfig",
    "ClockSync",
    "DecodeError",
    "DropReason",
    "GuardConfig",
    "MasterLock",
    "ReceiverGuard",
    "decode",
    "encode",
    "ChannelStats",
    "DelayLine",
    "DelayMode",
    "Delivery",
    "LinkConfig",
    "Message",
    "Policy",
    "make_link",
]


def make_link(config: LinkConfig | None = None) -> tuple[DelayLine[Any], DelayLine[Any]]:
    """Make the two lines of a link: ``(forward master->slave, backward slave->master)``."""
    config = config or LinkConfig()
    config.validate()
    return DelayLine(config.forward()), DelayLine(config.backward())
