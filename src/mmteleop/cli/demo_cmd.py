"""``mmteleop demo``: the main job a newcomer runs first (``make demo``).

Runs the whole experiment suite (the thesis' seven cases on the MuJoCo plant), prints
the summary table, the wall time and where the report is.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from mmteleop.cli.experiments_cmd import cmd_experiments


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the ``demo`` command."""
    p = sub.add_parser("demo", help="run the experiment suite (make demo)")
    p.add_argument("--out", type=Path, default=Path("runs/demo"), help="output folder")
    p.set_defaults(func=cmd_demo)


def cmd_demo(args: argparse.Namespace) -> int:
    """The experiment suite with its defaults: ``experiments --out OUT``.

    Parsed by the experiments command's own parser, so the two cannot disagree.
    """
    from mmteleop.cli import build_parser

    return cmd_experiments(demo_arguments(build_parser(), args.out))


def demo_arguments(parser: argparse.ArgumentParser, out: Path) -> argparse.Namespace:
    """What ``demo`` runs: ``experiments`` with every default and ``--out out``."""
    return parser.parse_args(["experiments", "--out", str(out)])
