"""One run into one folder: the single way a headless run is run and saved.

``mmteleop run`` and ``mmteleop experiments`` both call :func:`run_into`, so a run made
either way leaves the same files (docs/metrics.md, "Files a run writes"):

- ``config.toml``: the exact configuration, written before anything runs; running it
  again (``mmteleop run FOLDER/config.toml``) reproduces ``metrics.json`` exactly;
- ``timeseries.npz``, ``run.mcap``: what was recorded;
- ``operator.json``: what a simulated operator reported (case 7);
- ``metrics.json`` and the figures (:func:`~mmteleop.experiments.report_data.analyse_run`);
- ``timing.json``: wall time and real-time factor of the simulation alone (compiling
  the kernels is :func:`warm_up`'s, before). Kept apart from ``metrics.json``, which
  holds only what the saved data determine, so it is the same on every machine.

A run is written into a hidden temporary folder beside ``folder`` and moved into place
when complete, so a run folder is complete or absent (:func:`remove_partial` clears what
a killed process left).
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from mmteleop.runtime.config import RunConfig, dump_run_config

TIMING_FILE = "timing.json"
#: The passivity layer's figure, drawn when the run had the layer (link.passivity).
PASSIVITY_FIGURE = "passivity.png"


@dataclass
class RunOutcome:
    """What :func:`run_into` produced.

    Attributes:
        folder: The run folder.
        metrics: The metrics written to ``metrics.json`` (None when the run was stopped
            early and not analysed).
        wall: Wall time of the simulation alone [s].
        simulated: Simulated time reached [s].
        stopped: True when ``should_stop`` ended the run before its duration.
    """

    folder: Path
    metrics: dict[str, Any] | None
    wall: float
    simulated: float
    stopped: bool

    @property
    def real_time_factor(self) -> float:
        """Simulated over wall time (inf for an instant run)."""
        return self.simulated / self.wall if self.wall > 0 else float("inf")


def run_into(
    config: RunConfig,
    folder: Path,
    should_stop: Callable[[], bool] | None = None,
    analyse: bool = True,
) -> RunOutcome:
    """Run ``config`` headless and write every file of a run into ``folder``.

    Args:
        config: A validated run configuration.
        folder: Output folder (created).
        should_stop: Polled by the session between stretches of ticks; True ends the run
            early, and what was recorded is still saved (data, log, configuration).
        analyse: Compute metrics and figures (skipped, whatever this says, for a run that
            was stopped early: its metrics would describe a run that did not happen;
            ``mmteleop report FOLDER`` still analyses it on request).
    """
    folder.parent.mkdir(parents=True, exist_ok=True)
    partial = folder.parent / f".{folder.name}.partial-{os.getpid()}"
    shutil.rmtree(partial, ignore_errors=True)
    partial.mkdir()
    try:
        outcome = _run_in(config, partial, should_stop, analyse)
        if folder.is_dir() and any(folder.iterdir()):  # a folder given to `run`: file by file
            for f in partial.iterdir():
                os.replace(f, folder / f.name)
            partial.rmdir()
        else:  # one rename, onto nothing or an empty folder: complete or absent
            os.replace(partial, folder)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    outcome.folder = folder
    return outcome


def remove_partial(folder: Path) -> None:
    """Remove the temporary folders of runs into ``folder`` that never completed."""
    for p in folder.parent.glob(f".{folder.name}.partial-*"):
        shutil.rmtree(p, ignore_errors=True)


def warm_up(configs: Iterable[RunConfig], show: bool = True) -> float:
    """Compile the kernels the runs of ``configs`` use, so no run's timing counts compiling.

    Runs a few ticks of each distinct kind of run (plant, slave method, device, channel
    policy, link mode). Numba compiles once per machine (its cache), so only a first
    run takes long; while it compiles, a bar on standard error says so and counts the
    functions compiled. Returns the wall time [s].
    """
    from numba.core import event

    from mmteleop.runtime.session import Session

    bar: Any = None

    class _Count(event.Listener):  # numba's compile event fires only on a cache miss
        def on_start(self, e: event.Event) -> None:
            nonlocal bar
            if bar is None and show:
                from tqdm import tqdm

                bar = tqdm(desc="compiling (first run only)", unit=" functions")

        def on_end(self, e: event.Event) -> None:
            if bar is not None:
                bar.update(1)
                bar.set_postfix_str(e.data["dispatcher"].py_func.__name__)

    kinds: dict[tuple[str, ...], RunConfig] = {}
    for c in configs:
        key = (c.plant.kind, c.slave.method, c.device.kind, c.link.channel.policy, c.link.mode)
        kinds.setdefault(key, replace(c, duration=10 * c.rates.physics_dt))
    t0 = time.perf_counter()
    with event.install_listener("numba:compile", _Count()):
        try:
            for c in kinds.values():
                Session(c).run()
        finally:
            if bar is not None:
                bar.close()
    return time.perf_counter() - t0


def _run_in(
    config: RunConfig, folder: Path, should_stop: Callable[[], bool] | None, analyse: bool
) -> RunOutcome:
    from mmteleop.experiments.case7 import write_operator
    from mmteleop.experiments.report_data import MCAP_FILE, analyse_run
    from mmteleop.runtime.mcap import write_mcap
    from mmteleop.runtime.session import Session

    text = dump_run_config(config)
    (folder / "config.toml").write_text(text)
    session = Session(config)
    log = getattr(session.device, "log", None)
    asked = [False]

    def stop_now() -> bool:  # an operator's done ends the run too: Session.run does that
        asked[0] = should_stop is not None and should_stop()
        return asked[0]

    t0 = time.perf_counter()
    recorder = session.run(should_stop=stop_now)
    wall = time.perf_counter() - t0
    recorder.save(folder)
    data = recorder.arrays()
    simulated = float(data["t"][-1]) if len(data["t"]) else 0.0
    stopped = asked[0]
    if log is not None:
        write_operator(folder, log, session.device.skill.name, config.device.operator)  # type: ignore[attr-defined]
    write_mcap(folder / MCAP_FILE, data, metadata={"name": config.name, "config.toml": text})
    outcome = RunOutcome(folder, None, wall, simulated, stopped)
    rtf = outcome.real_time_factor
    timing = {
        "wall_time": wall,
        "simulated": simulated,
        "real_time_factor": rtf if rtf < float("inf") else None,
    }
    (folder / TIMING_FILE).write_text(json.dumps(timing, indent=2) + "\n")
    if analyse and not stopped:
        outcome.metrics = analyse_run(folder)
        if "tdpa_energy" in data:
            from mmteleop.viz.figures import passivity_figure, save

            save(passivity_figure(data, config.name), folder / PASSIVITY_FIGURE)
    return outcome


def verdict_line(name: str, metrics: dict[str, Any]) -> str:
    """One line a person reads first: the run, its setup, the verdict and why."""
    s = metrics["stability"]
    setup = metrics["run"].get("setup")
    where = f" [{describe_setup(setup)}]" if setup else ""
    line = f"{name}: {s['label']}{where}: {s['reason']}"
    task = metrics.get("task")
    if task is not None:
        if task.get("completed"):
            line += f"; task completed at {task['completion_time']:.1f} s"
        elif "completed" in task:
            line += "; task not completed"
    return line


def describe_setup(setup: dict[str, Any]) -> str:
    """E.g. ``method smooth, k3 0.5, k4 0.75, delay 0.5 s + U(0, 0.5) s (feedback, thesis), mujoco``."""
    delay = f"delay {setup['delay']:g} s"
    if setup.get("jitter"):
        delay += f" + U(0, {setup['jitter']:g}) s"
    return (
        f"method {setup['method']}, k3 {setup['k3']:g}, k4 {setup['k4']:g}, {delay} "
        f"({setup['delay_mode']}, {setup['policy']}), {setup['plant']}"
    )
