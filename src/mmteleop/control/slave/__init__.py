"""Slave controller (thesis sections 4.1 and 6.3.2): twist -> control input u.

``SlaveController(config).step(q, twist_ee, dt) -> SlaveCommand``; ``method="smooth"``
(default) or ``"thesis"`` (the literal (4.12)). See docs/slave.md.
"""

from mmteleop.control.slave.base_rule import alpha_of, next_base_moving
from mmteleop.control.slave.config import PA_BEST, SlaveConfig
from mmteleop.control.slave.controller import SlaveCommand, SlaveController

__all__ = [
    "PA_BEST",
    "SlaveCommand",
    "SlaveConfig",
    "SlaveController",
    "alpha_of",
    "next_base_moving",
]
