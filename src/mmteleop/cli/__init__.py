"""The ``mmteleop`` command line (layer 6): one module per command group.

Every way a command ends is one line at most: a refused input (``mmteleop: error: ...``,
exit 2), Ctrl-C or SIGTERM at any point, imports and compiling included (exit 130 or
143), a closed output pipe (``| head``: quiet, exit 141).
"""

from __future__ import annotations

import argparse
import os
import signal
import sys
from collections.abc import Sequence

from mmteleop import __version__
from mmteleop.errors import MMTeleopError


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every command registered."""
    from mmteleop.cli import (
        campaign_cmd,
        demo_cmd,
        experiments_cmd,
        keys_cmd,
        live_cmd,
        model_cmd,
        report_cmd,
        run_cmd,
        sweep_cmd,
    )

    parser = argparse.ArgumentParser(
        prog="mmteleop",
        description="Haptic, delay-tolerant teleoperation of a mobile manipulator "
        "(Seekur Jr + Schunk LWA3, after the 2012 NTNU thesis).",
    )
    parser.add_argument("--version", action="version", version=f"mmteleop {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for module in (
        model_cmd,
        run_cmd,
        experiments_cmd,
        sweep_cmd,
        campaign_cmd,
        report_cmd,
        demo_cmd,
        live_cmd,
        keys_cmd,
    ):
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``mmteleop`` script; returns the exit status."""
    old_sigterm = signal.getsignal(signal.SIGTERM)
    try:
        # the commands' modules import inside, so Ctrl-C while importing is caught too
        from mmteleop.experiments.pool import interrupt_on_sigterm

        interrupt_on_sigterm()
        args = build_parser().parse_args(argv)
        return int(args.func(args) or 0)
    except MMTeleopError as e:
        print(f"mmteleop: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as e:  # or its subclass pool.Interrupted, with a message and code
        print(f"mmteleop: {getattr(e, 'message', 'interrupted')}", file=sys.stderr)
        return int(getattr(e, "code", 130))
    except BrokenPipeError:
        # the reader has gone (``| head``): nothing more to say; keep the exit flush quiet
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    finally:
        signal.signal(signal.SIGTERM, old_sigterm)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
