"""``mmteleop campaign``: seeded random fault sessions, every tick checked (docs/campaign.md)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mmteleop.cli.run_cmd import prepare_out_dir
from mmteleop.errors import ConfigError


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the ``campaign`` command."""
    p = sub.add_parser(
        "campaign",
        help="run seeded random fault sessions and check the safety invariants at every tick",
        description="Each session draws its operator, link faults, slave and plant from "
        "(--seed, its index); a failing one is saved as a run configuration that "
        "`mmteleop run` replays. --check FOLDER checks one run folder instead.",
    )
    p.add_argument("--sessions", type=int, default=100, help="number of sessions (default 100)")
    p.add_argument("--seed", type=int, default=0, help="campaign seed (default 0)")
    p.add_argument("--workers", type=int, default=1, help="parallel processes (default 1)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default runs/campaign-SEED)")
    p.add_argument("--duration", type=float, default=3.0, help="operator time per session [s] (default 3)")
    p.add_argument("--check", type=Path, default=None, metavar="RUN_FOLDER",
                   help="check the invariants of one run folder (from `mmteleop run`) and exit")  # fmt: skip
    p.set_defaults(func=cmd_campaign)


def cmd_campaign(args: argparse.Namespace) -> int:
    """Run the campaign (or check a folder); exit status 1 if any invariant broke."""
    from mmteleop.experiments.campaign import run_campaign, summary_table
    from mmteleop.experiments.invariants import check_folder

    if args.check is not None:
        found = check_folder(args.check)
        for v in found:
            print(v)
        print(f"{args.check}: {len(found)} invariant(s) broken")
        return 1 if found else 0
    for name, value in (("--sessions", args.sessions), ("--workers", args.workers)):
        if value < 1:
            raise ConfigError(name, f"expected a whole number >= 1, got {value}")
    if not args.duration > 0:
        raise ConfigError("--duration", f"expected seconds > 0, got {args.duration}")
    out = prepare_out_dir(args.out or Path("runs") / f"campaign-{args.seed}")

    def progress(done: int, total: int) -> None:
        if done % max(1, total // 20) == 0 or done == total:
            print(f"  {done}/{total} sessions", file=sys.stderr, flush=True)

    try:
        summary, _ = run_campaign(
            args.sessions, args.seed, args.workers, out, args.duration, progress=progress
        )
    except KeyboardInterrupt:
        print(f"interrupted; what finished is in {out}", file=sys.stderr)
        return 130
    print(summary_table(summary))
    failing = (
        f" and {summary.failed} failing configuration(s) in {out / 'failures'}" if summary.failed else ""
    )
    print(f"wrote {out / 'summary.csv'}, {out / 'summary.json'}{failing}")
    return 1 if summary.failed else 0
