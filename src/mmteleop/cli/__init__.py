"""The ``mmteleop`` command line (layer 6): one module per command group."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from mmteleop import __version__
from mmteleop.cli import demo_cmd, experiments_cmd, keys_cmd, live_cmd, model_cmd, report_cmd, run_cmd
from mmteleop.errors import MMTeleopError


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every command registered."""
    parser = argparse.ArgumentParser(
        prog="mmteleop",
        description="Haptic, delay-tolerant teleoperation of a mobile manipulator "
        "(Seekur Jr + Schunk LWA3, after the 2012 NTNU thesis).",
    )
    parser.add_argument("--version", action="version", version=f"mmteleop {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for module in (model_cmd, run_cmd, experiments_cmd, report_cmd, demo_cmd, live_cmd, keys_cmd):
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``mmteleop`` script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except MMTeleopError as e:
        print(f"mmteleop: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
