"""``mmteleop demo``: the main job a newcomer runs first (``make demo``).

For now it prints the robot model summary and the end-effector pose at home; the
experiment suite replaces it once it exists.
"""

from __future__ import annotations

import argparse

from mmteleop.cli.model_cmd import model_summary
from mmteleop.kinematics import MobileManipulator


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the ``demo`` command."""
    p = sub.add_parser("demo", help="run the main demonstration (make demo)")
    p.set_defaults(func=cmd_demo)


def cmd_demo(args: argparse.Namespace) -> int:
    """Print the model summary."""
    print(model_summary(MobileManipulator.default()))
    return 0
