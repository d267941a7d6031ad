"""``mmteleop experiments``: run the thesis' cases, measure them, write the report."""

from __future__ import annotations

import argparse
from pathlib import Path

from mmteleop.cli.run_cmd import add_overrides_argument, prepare_out_dir
from mmteleop.experiments.report import (
    METHOD_HEAD,
    SUMMARY_HEAD,
    TASK_HEAD,
    markdown_table,
    method_rows,
    summary_rows,
    task_rows,
)


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the ``experiments`` command."""
    p = sub.add_parser(
        "experiments",
        help="run the thesis' seven cases with metrics, figures, MCAP logs and a report",
    )
    p.add_argument("--cases", default=None, help="comma list, e.g. 1,2,7 (default: all)")
    p.add_argument("--out", type=Path, default=Path("runs/experiments"), help="output folder")
    p.add_argument("--plant", choices=("mujoco", "kinematic"), default="mujoco", help="plant")
    p.add_argument("--workers", type=int, default=None, help="parallel processes (default: CPUs)")
    p.add_argument(
        "--methods",
        default=None,
        help="slave methods to run every case with, side by side in the report, e.g. smooth,thesis "
        "(default: the configured one)",
    )
    add_overrides_argument(p, every_run=True)
    p.set_defaults(func=cmd_experiments)


def print_summary(result) -> None:  # type: ignore[no-untyped-def]
    """The summary tables of a suite on standard output."""
    rows = summary_rows(result.metrics)
    if rows:
        print(markdown_table(SUMMARY_HEAD[:-1], [r[:-1] for r in rows]))
    pairs = method_rows(result.metrics)
    if pairs:
        print()
        print(markdown_table(METHOD_HEAD, pairs))
    task = task_rows(result.metrics)
    if task:
        print()
        print(markdown_table(TASK_HEAD, task))


def cmd_experiments(args: argparse.Namespace) -> int:
    """Run the suite; print the summary table, the wall time and the report path."""
    from mmteleop.experiments.suite import parse_cases, parse_methods, run_suite

    cases = parse_cases(args.cases)
    methods = parse_methods(args.methods)
    out = prepare_out_dir(args.out)  # leaves nothing; run_suite refuses bad runs before it writes
    result = run_suite(
        cases, out, plant=args.plant, overrides=args.overrides, workers=args.workers, methods=methods
    )
    print_summary(result)
    compiled = f", of which {result.compile:.1f} s compiling (first run only)" if result.compile > 2 else ""
    print(f"\nsuite wall time: {result.wall:.1f} s for {len(result.metrics)} runs{compiled}")
    print(f"report: {result.report} (and {out / 'report.html'})")
    return 0
