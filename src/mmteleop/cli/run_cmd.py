"""``mmteleop run CONFIG_OR_CASE``: one headless scripted session, written to a folder."""

from __future__ import annotations

import argparse
import signal
import time
from pathlib import Path

from mmteleop.errors import ConfigError
from mmteleop.experiments.cases import CASES, case_tables
from mmteleop.runtime.config import RunConfig, dump_run_config, load_run_config, run_config_from_dict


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
    path = Path(target)
    if path.suffix == ".toml" or path.exists():
        return load_run_config(path, overrides)
    raise ConfigError("case", f"unknown case {target!r}; known cases: {', '.join(CASES)} (or a .toml file)")


def prepare_out_dir(out: Path) -> Path:
    """Create ``out`` and check it is writable, before anything runs.

    Raises:
        ConfigError: The folder cannot be created or written.
    """
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".write-test"
        probe.write_text("")
        probe.unlink()
    except OSError as e:
        raise ConfigError("--out", f"cannot write to '{out}': {e.strerror or e}") from None
    return out


def cmd_run(args: argparse.Namespace) -> int:
    """Run the session; write ``config.toml``, ``timeseries.npz`` and ``run.mcap``.

    Ctrl-C or SIGTERM stops the run early: what was recorded so far is saved and logged
    as a complete, readable MCAP file, and the command says where.
    """
    from mmteleop.experiments.report_data import MCAP_FILE
    from mmteleop.runtime.mcap_log import write_mcap
    from mmteleop.runtime.session import Session

    config = resolve_config(args.target, args.overrides)
    out = prepare_out_dir(args.out or Path("runs") / config.name)
    (out / "config.toml").write_text(dump_run_config(config))
    session = Session(config)
    stop = {"signal": None}

    def _on_signal(signum, _frame):  # type: ignore[no-untyped-def]
        stop["signal"] = signal.Signals(signum).name

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        t0 = time.perf_counter()
        recorder = session.run(should_stop=lambda: stop["signal"] is not None)
        wall = time.perf_counter() - t0
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    path = recorder.save(out)
    data = recorder.arrays()
    write_mcap(out / MCAP_FILE, data, metadata={"name": config.name, "config.toml": dump_run_config(config)})
    simulated = float(data["t"][-1]) if len(data["t"]) else 0.0
    if stop["signal"] is not None:
        print(
            f"{config.name}: stopped by {stop['signal']} at t = {simulated:.2f} s "
            f"of {config.duration:.1f} s; saved what ran to {path} and the log {out / MCAP_FILE}"
        )
        return 130 if stop["signal"] == "SIGINT" else 143
    print(
        f"{config.name}: {config.duration:.1f} s simulated in {wall:.2f} s "
        f"({config.duration / wall:.1f}x real time); wrote {path}, {out / MCAP_FILE} "
        f"and {out / 'config.toml'}"
    )
    return 0
