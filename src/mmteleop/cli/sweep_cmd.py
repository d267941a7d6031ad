"""``mmteleop sweep CASE_OR_FILE --grid KEY=START:STOP:COUNT ...``: a stability map over many runs."""

from __future__ import annotations

import argparse
import dataclasses
import signal
import sys
from pathlib import Path

from mmteleop.cli.run_cmd import add_overrides_argument, prepare_out_dir
from mmteleop.errors import ConfigError
from mmteleop.experiments.cases import CASES


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the ``sweep`` command."""
    p = sub.add_parser(
        "sweep",
        help="run a case over a grid of configuration values: one table row per run, a stability map",
        description="Run a case (" + ", ".join(CASES) + ") or a sweep TOML over a grid or a random "
        "sample of configuration values (docs/sweeps.md). Rerunning the same command on the same "
        "--out goes on where it stopped.",
    )
    p.add_argument("target", metavar="CASE_OR_FILE", help="a case name or a sweep TOML")
    p.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=START:STOP:COUNT",
        help="a swept key: KEY=START:STOP:COUNT (evenly spaced), KEY=V1,V2,... or, with --sample, "
        "KEY=START:STOP (repeatable)",
    )
    p.add_argument("--sample", type=int, default=None, help="N random points instead of the full grid")
    p.add_argument("--seed", type=int, default=None, help="seed of the random points (default 0)")
    add_overrides_argument(p, every_run=True)
    p.add_argument(
        "--plant", choices=("mujoco", "kinematic"), default=None, help="plant (default: the case's)"
    )
    p.add_argument("--out", type=Path, default=None, help="output folder (default: runs/sweep_<name>)")
    p.add_argument("--workers", type=int, default=None, help="processes, one run each (default 1: batched)")
    p.add_argument(
        "--cluster", metavar="ADDRESS", default=None, help="a Dask scheduler, e.g. tcp://host:8786"
    )
    p.add_argument(
        "--plot", metavar="X,Y", default=None, help="the map's keys (default: the first two swept)"
    )
    p.add_argument("--metric", default="lag.combined", help="the map's metric column (default lag.combined)")
    p.set_defaults(func=cmd_sweep)


def build_spec(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    """The sweep of a command line: a sweep file's, with the options added (or replacing)."""
    from mmteleop.experiments.sweep import SweepSpec, load_spec

    file = args.target.endswith(".toml")
    base = load_spec(Path(args.target)) if file else SweepSpec(args.target, ())
    return dataclasses.replace(
        base,
        grid=(*base.grid, *args.grid),
        overrides=(*base.overrides, *args.overrides),
        plant=args.plant or base.plant,
        sample=base.sample if args.sample is None else args.sample,
        seed=base.seed if args.seed is None else args.seed,
    )


def cmd_sweep(args: argparse.Namespace) -> int:
    """Plan (every configuration checked first), run what the table lacks, draw the map."""
    from tqdm import tqdm

    from mmteleop.experiments.sweep import plan, run_sweep
    from mmteleop.experiments.sweep_table import JOURNAL, read_journal

    spec = build_spec(args)
    runs = plan(spec)
    axes = [a.key for a in spec.axes()]
    plot = args.plot.split(",") if args.plot else axes[:2]
    if args.plot and (len(plot) != 2 or len(set(plot)) != 2 or not all(plot)):
        raise ConfigError("--plot", f"expected two different keys X,Y, got {args.plot!r}")
    if args.workers is not None and args.workers < 1:
        raise ConfigError("--workers", f"expected a number of processes >= 1, got {args.workers}")
    name = Path(args.target).stem
    out = prepare_out_dir(args.out or Path("runs") / f"sweep_{name}")
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    bar = tqdm(desc="sweep", unit="run")
    where = f"cluster {args.cluster}" if args.cluster else f"{args.workers} local processes"
    where = where if args.cluster or (args.workers or 1) > 1 else "1 process, a thread per CPU"

    def tick(finished: int, to_do: int) -> None:
        bar.total = to_do
        bar.update(finished - bar.n)

    try:
        result = run_sweep(spec, runs, out, args.workers, args.cluster, tick)
    except KeyboardInterrupt:
        print(f"interrupted: {len(read_journal(out))} runs kept in {out / JOURNAL}; the same command goes on")
        return 130
    finally:
        bar.close()
    new, old = len(runs) - result.done_before, result.done_before
    rate = f" ({new / result.wall:.2f} runs/s)" if new and result.wall > 0 else ""
    print(f"{len(runs)} runs: {new} new in {result.wall:.1f} s{rate} on {where}, {old} from the table")
    print(f"table: {out / 'sweep.parquet'} and {out / 'sweep.csv'}")
    if len(plot) == 2:
        print_map(out, plot[0], plot[1], args.metric)
    return 0


def print_map(out: Path, x: str, y: str, metric: str) -> None:
    """Draw the map and print the measured critical gains, if k3 is an axis."""
    from mmteleop.experiments.sweep_plot import K3, critical_gains, write_map
    from mmteleop.experiments.sweep_table import read_journal

    rows = read_journal(out)
    files = write_map(out, rows, x, y, metric)
    print("map: " + ", ".join(str(f) for f in files))
    if K3 in (x, y):
        other = y if x == K3 else x
        keys = ("round_trip", "k3_stable", "k3_unstable", "k3_critical", "k3T_critical", "k3T_over_pi_2")
        print(other.ljust(20) + "".join(k.rjust(14) for k in keys))
        for c in critical_gains(rows, other):
            print(
                f"{c[other]:<20.4g}"
                + "".join(("-" if c[k] is None else f"{c[k]:.4g}").rjust(14) for k in keys)
            )
