"""The experiment suite: the thesis' seven cases, run, measured and reported.

Each job is one headless run written to its own folder (``config.toml``,
``timeseries.npz``, ``run.mcap``, ``metrics.json``, figures); jobs run in parallel
processes. :func:`run_suite` returns the metrics of every job and writes the report.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mmteleop.errors import ConfigError
from mmteleop.experiments.cases import CASES, case_tables

#: Cases whose thesis and ordered channel policies are compared (the ripple of 7.3.1).
POLICY_CASES = ("case3", "case6")


@dataclass(frozen=True)
class Job:
    """One run of the suite.

    Attributes:
        name: Folder name and label.
        case: The case it runs.
        overrides: ``key=value`` overrides on top of the case.
    """

    name: str
    case: str
    overrides: tuple[str, ...] = ()


@dataclass
class SuiteResult:
    """What a suite run produced.

    Attributes:
        out: Output folder.
        metrics: Job name -> its metrics.
        wall: Wall time of the whole suite [s].
        report: Path of report.md.
    """

    out: Path
    metrics: dict[str, dict[str, Any]] = field(default_factory=dict)
    wall: float = 0.0
    report: Path | None = None


def parse_cases(text: str | None) -> list[str]:
    """``"1,2,7"`` or ``"case1,case7_op2"`` -> case names (case 7 is its three operators).

    Raises:
        ConfigError: An unknown case (the message lists the known ones).
    """
    if not text:
        return list(CASES)
    names: list[str] = []
    for raw in text.split(","):
        item = raw.strip()
        if not item:
            continue
        name = item if item.startswith("case") else f"case{item}"
        if name == "case7":
            names += [c for c in CASES if c.startswith("case7_")]
        elif name in CASES:
            names.append(name)
        else:
            raise ConfigError("--cases", f"unknown case {item!r}; known: 1-7 or {', '.join(CASES)}")
    return list(dict.fromkeys(names))


def plan_jobs(cases: Sequence[str], plant: str = "mujoco", overrides: Sequence[str] = ()) -> list[Job]:
    """The jobs for ``cases``, plus the ``ordered``-policy twins of cases 3 and 6."""
    common = (f"plant.kind={plant}", *overrides)
    jobs = [Job(c, c, common) for c in cases]
    for c in POLICY_CASES:
        if c in cases:
            jobs.append(Job(f"{c}_ordered", c, (*common, "link.channel.policy=ordered")))
    return jobs


def run_job(job: Job, out: Path) -> dict[str, Any]:
    """Run one job into ``out / job.name`` and analyse it; returns its metrics."""
    from mmteleop.experiments.case7 import write_operator
    from mmteleop.experiments.report_data import analyse_run
    from mmteleop.runtime.config import dump_run_config, run_config_from_dict
    from mmteleop.runtime.session import Session

    config = run_config_from_dict({**case_tables(job.case), "name": job.name}, list(job.overrides))
    folder = out / job.name
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "config.toml").write_text(dump_run_config(config))
    session = Session(config)
    t0 = time.perf_counter()
    recorder = session.run()
    wall = time.perf_counter() - t0
    recorder.save(folder)
    log = getattr(session.device, "log", None)
    if log is not None:
        write_operator(folder, log, session.device.skill.name, config.device.operator)  # type: ignore[attr-defined]
    metrics = analyse_run(folder)
    metrics["run"]["wall_time"] = wall
    metrics["run"]["real_time_factor"] = config.duration / wall
    metrics["run"]["case"] = job.case
    return metrics


def run_suite(
    cases: Sequence[str],
    out: Path,
    plant: str = "mujoco",
    overrides: Sequence[str] = (),
    workers: int | None = None,
    progress: Callable[[str], None] | None = None,
    show_bar: bool = True,
) -> SuiteResult:
    """Run ``cases`` (plus the policy twins) in parallel and write the report.

    Args:
        cases: Case names.
        out: Output folder (one subfolder per job).
        plant: ``"mujoco"`` or ``"kinematic"``.
        overrides: ``key=value`` overrides for every job.
        workers: Parallel processes (default: the number of CPUs, at most the jobs).
        progress: Called with a line per finished job.
        show_bar: Show a progress bar (tqdm) on standard error.
    """
    from mmteleop.experiments.report import write_report

    jobs = plan_jobs(cases, plant, overrides)
    # Long jobs first, so the last process is not left alone with a 32 s case.
    jobs.sort(key=lambda j: -float(CASES[j.case]["duration"]))
    result = SuiteResult(out=out)
    n = workers or min(len(jobs), os.cpu_count() or 1)
    t0 = time.perf_counter()
    bar = None
    if show_bar:
        from tqdm import tqdm

        bar = tqdm(total=len(jobs), desc="experiments", unit="run")
    try:
        if n <= 1:
            for job in jobs:
                result.metrics[job.name] = run_job(job, out)
                _done(job, result, bar, progress)
        else:
            with ProcessPoolExecutor(max_workers=n) as pool:
                futures = {pool.submit(run_job, job, out): job for job in jobs}
                for fut in as_completed(futures):
                    job = futures[fut]
                    result.metrics[job.name] = fut.result()
                    _done(job, result, bar, progress)
    finally:
        if bar is not None:
            bar.close()
    result.wall = time.perf_counter() - t0
    order = {j.name: i for i, j in enumerate(plan_jobs(cases, plant, overrides))}
    result.metrics = dict(sorted(result.metrics.items(), key=lambda kv: order[kv[0]]))
    result.report = write_report(out, result.metrics, result.wall, plant)
    return result


def _done(job: Job, result: SuiteResult, bar: Any, progress: Callable[[str], None] | None) -> None:
    m = result.metrics[job.name]
    if bar is not None:
        bar.update(1)
        bar.set_postfix_str(job.name)
    if progress is not None:
        progress(f"{job.name}: {m['stability']['label']}")
