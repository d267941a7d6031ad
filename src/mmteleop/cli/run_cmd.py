"""``mmteleop run CONFIG_OR_CASE``: one headless scripted session, written to a folder."""

from __future__ import annotations

import argparse
import signal
from pathlib import Path

from mmteleop.errors import ConfigError
from mmteleop.experiments.cases import CASES, case_tables
from mmteleop.runtime.config import RunConfig, load_run_config, preflight, run_config_from_dict


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add the ``run`` command."""
    p = sub.add_parser(
        "run",
        help="run one scripted session headless and save its configuration and time series",
        description="Run a thesis case (" + ", ".join(CASES) + ") or a run configuration TOML.",
    )
    p.add_argument("target", metavar="CONFIG_OR_CASE", help="a case name or a TOML file")
    add_overrides_argument(p)
    p.add_argument("--out", type=Path, default=None, help="output folder (default: runs/<name>)")
    p.set_defaults(func=cmd_run)
    w = sub.add_parser("warmup", help="compile the simulation's kernels now (make's install step runs it)")
    w.set_defaults(func=cmd_warmup)


def cmd_warmup(args: argparse.Namespace) -> int:
    """Compile (or load from numba's cache) the kernels of every case on both plants and methods."""
    from mmteleop.experiments.run_folder import warm_up

    configs = [
        run_config_from_dict(
            case_tables(c), [f"plant.kind={p}", f"slave.method={m}", f"link.channel.policy={o}"]
        )
        for c in CASES
        for p in ("mujoco", "kinematic")
        for m in ("smooth", "thesis")
        for o in ("thesis", "ordered")
    ]
    print(f"kernels ready in {warm_up(configs):.1f} s")
    return 0


def add_overrides_argument(p: argparse.ArgumentParser, every_run: bool = False) -> None:
    """The repeatable ``--set KEY=VALUE`` option of the commands that take a configuration."""
    where = " in every run" if every_run else ""
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help=f"override one configuration entry{where}, e.g. --set master.k3=0.5 (repeatable)",
    )


def resolve_config(target: str, overrides: list[str]) -> RunConfig:
    """A case name or a TOML path, with overrides, as a validated :class:`RunConfig`.

    Raises:
        ConfigError: Neither a known case nor an existing file, or an invalid entry.
    """
    if target in CASES:
        return run_config_from_dict(case_tables(target), overrides)
    if target.endswith(".toml") or Path(target).exists():
        return load_run_config(Path(target), overrides)
    raise ConfigError("case", f"unknown case {target!r}; known cases: {', '.join(CASES)} (or a .toml file)")


def prepare_out_dir(out: Path) -> Path:
    """Check that ``out`` can be created and written, before anything runs.

    Folders it had to create are removed again: a run that never starts leaves none.

    Raises:
        ConfigError: The folder cannot be created or written.
    """
    made = [p for p in (out, *out.parents) if not p.exists()]  # deepest first
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        raise ConfigError("--out", f"cannot write to '{out}': {e.strerror or e}") from None
    for p in made:
        p.rmdir()
    return out


def cmd_run(args: argparse.Namespace) -> int:
    """Run the session and write every file of a run (experiments/run_folder.py).

    Prints the verdict line. Ctrl-C or SIGTERM stops the run early: what was recorded so
    far is saved and logged as a complete, readable MCAP file, and the command says where.
    """
    from mmteleop.experiments.report_data import MCAP_FILE
    from mmteleop.experiments.run_folder import run_into, verdict_line, warm_up

    config = resolve_config(args.target, args.overrides)
    preflight(config)  # a run that cannot work or fit is refused before its folder exists
    out = prepare_out_dir(args.out or Path("runs") / config.name)
    stop = {"signal": None}

    def _on_signal(signum, _frame):  # type: ignore[no-untyped-def]
        stop["signal"] = signal.Signals(signum).name

    warm_up([config])  # compiling is not the run: it stays out of the run's timing
    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        outcome = run_into(config, out, should_stop=lambda: stop["signal"] is not None)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    if outcome.stopped:
        print(
            f"{config.name}: stopped by {stop['signal']} at t = {outcome.simulated:.2f} s "
            f"of {config.duration:.1f} s; saved what ran to {out / 'timeseries.npz'} and the log "
            f"{out / MCAP_FILE} (`mmteleop report {out}` analyses it)"
        )
        return 130 if stop["signal"] == "SIGINT" else 143
    assert outcome.metrics is not None
    print(verdict_line(config.name, outcome.metrics))
    print(
        f"{outcome.simulated:.1f} s simulated in {outcome.wall:.2f} s "
        f"({outcome.real_time_factor:.1f}x real time); wrote {out} (config.toml, timeseries.npz, "
        f"{MCAP_FILE}, metrics.json, figures)"
    )
    return 0
