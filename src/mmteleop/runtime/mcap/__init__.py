"""The standard log of a run: an MCAP file with ROS 2 message schemas (DESIGN.md, "Data").

Types are the standard ones (``sensor_msgs/msg/JointState``, ``geometry_msgs/msg/PoseStamped``,
``TwistStamped``, ``WrenchStamped``) plus ``mmteleop_msgs/msg/TeleopStatus`` for what has
no standard type (base mode, manipulability P_a (4.8), message ages, the changes of (4.13)).

Modules: :mod:`.schemas` (the topics, one class per message type: :data:`TOPICS`),
:mod:`.cdr` (their packed CDR layouts), :mod:`.writer` (:class:`McapLogger`,
:func:`write_mcap`), :mod:`.offthread` (the thread it writes on, out of signals' way),
:mod:`.recovery` (:func:`recover` of a hard-killed writer's file).
"""

from mmteleop.runtime.mcap.recovery import recover
from mmteleop.runtime.mcap.schemas import TOPICS, Topic
from mmteleop.runtime.mcap.writer import McapLogError, McapLogger, stamp_of, write_mcap

__all__ = ["TOPICS", "McapLogError", "McapLogger", "Topic", "recover", "stamp_of", "write_mcap"]
