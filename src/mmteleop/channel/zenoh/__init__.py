"""Network transport of the two channels over Zenoh: one endpoint per process.

A :class:`MasterLink` (operator side) sends :class:`MasterCommand` and receives
:class:`SlaveFeedback`; a :class:`SlaveLink` (robot side) does the opposite. Both have the
in-process delay line's interface: ``send(t, payload) -> Message``, ``receive(t) ->
Delivery | None`` (the newest message by sequence number, with its age), ``stats``.
Keys, scouting, drops, clocks, injection: docs/transport.md. Modules: :mod:`.config`,
:mod:`.endpoint` (what both ends share), :mod:`.sync` (pings, clock), :mod:`.handshake`
(hello, bye, the master lock), :mod:`.master`, :mod:`.slave`.
"""

from mmteleop.channel.zenoh.config import InjectionConfig as InjectionConfig
from mmteleop.channel.zenoh.config import MasterRefusedError as MasterRefusedError
from mmteleop.channel.zenoh.config import TransportError as TransportError
from mmteleop.channel.zenoh.config import ZenohLinkConfig as ZenohLinkConfig
from mmteleop.channel.zenoh.config import zenoh_config as zenoh_config
from mmteleop.channel.zenoh.endpoint import LinkStats as LinkStats
from mmteleop.channel.zenoh.handshake import MSG_NO_SLAVE as MSG_NO_SLAVE
from mmteleop.channel.zenoh.master import MSG_NOT_CONNECTED as MSG_NOT_CONNECTED
from mmteleop.channel.zenoh.master import MasterLink as MasterLink
from mmteleop.channel.zenoh.slave import SlaveLink as SlaveLink
