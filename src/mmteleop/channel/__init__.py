"""Channels between master and slave (layer 4): in-process delay lines and the network."""

from mmteleop.channel.message import Delivery, Message

__all__ = ["Delivery", "Message"]
