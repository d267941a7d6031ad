"""``mmteleop report RUN_DIR``: redraw metrics and figures from a saved run."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the ``report`` command."""
    p = sub.add_parser("report", help="recompute metrics.json and redraw the figures of a saved run folder")
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="folder with timeseries.npz")
    p.set_defaults(func=cmd_report)


def cmd_report(args: argparse.Namespace) -> int:
    """Analyse the folder without rerunning anything."""
    from mmteleop.experiments.report_data import analyse_run

    m = analyse_run(args.run_dir)
    print(json.dumps({"stability": m["stability"], "rmse": m["rmse"], "lag": m["lag"]}, indent=2))
    print(f"wrote {args.run_dir / 'metrics.json'} and the figures")
    return 0
