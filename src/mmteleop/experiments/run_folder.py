"""One run into one folder: the single way a headless run is run and saved.

``mmteleop run`` and ``mmteleop experiments`` both call :func:`run_into`, so a run made
either way leaves the same files (docs/metrics.md, "Files a run writes"):

- ``config.toml``: the exact configuration, written before anything runs; running it
  again (``mmteleop run FOLDER/config.toml``) reproduces ``metrics.json`` exactly;
- ``timeseries.npz``, ``run.mcap``: what was recorded;
- ``operator.json``: what a simulated operator reported (case 7);
- ``metrics.json`` and the figures (:func:`~mmteleop.experiments.report_data.analyse_run`);
- ``timing.json``: wall time and real-time factor. Kept apart from ``metrics.json``,
  which holds only what the saved data determine, so it is the same on every machine.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mmteleop.runtime.config import RunConfig, dump_run_config

TIMING_FILE = "timing.json"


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
    from mmteleop.experiments.case7 import write_operator
    from mmteleop.experiments.report_data import MCAP_FILE, analyse_run
    from mmteleop.runtime.mcap import write_mcap
    from mmteleop.runtime.session import Session

    folder.mkdir(parents=True, exist_ok=True)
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
