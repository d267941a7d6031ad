"""The experiment suite: the thesis' seven cases, run, measured and reported.

Each job is one headless run written to its own folder (``config.toml``,
``timeseries.npz``, ``run.mcap``, ``metrics.json``, figures); jobs run in parallel
processes (:mod:`mmteleop.experiments.pool`). :func:`run_suite` returns the metrics of
every job and writes the report; stopped, it writes the report of the jobs that finished.
"""

from __future__ import annotations

import functools
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from mmteleop.errors import ConfigError
from mmteleop.experiments.cases import CASES, case_tables
from mmteleop.experiments.pool import Interrupted, check_workers, run_pool

if TYPE_CHECKING:
    from mmteleop.runtime.config import RunConfig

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
        compile: Of that, the wall time [s] of warming (compiling) the kernels.
        report: Path of report.md.
    """

    out: Path
    metrics: dict[str, dict[str, Any]] = field(default_factory=dict)
    wall: float = 0.0
    compile: float = 0.0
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


def plan_jobs(
    cases: Sequence[str],
    plant: str = "mujoco",
    overrides: Sequence[str] = (),
    methods: Sequence[str] = (),
) -> list[Job]:
    """The jobs for ``cases``, plus the ``ordered``-policy twins of cases 3 and 6.

    With ``methods`` (slave methods, e.g. ``("smooth", "thesis")``) every case runs once
    per method: under its own name with the first method, as ``<case>_<method>`` with
    each other one, so the report can put them side by side. The policy twins run with
    the first method only.
    """
    common = (f"plant.kind={plant}", *overrides)
    first = (f"slave.method={methods[0]}",) if methods else ()
    jobs = [Job(c, c, (*common, *first)) for c in cases]
    for m in methods[1:]:
        jobs += [Job(f"{c}_{m}", c, (*common, f"slave.method={m}")) for c in cases]
    for c in POLICY_CASES:
        if c in cases:
            jobs.append(Job(f"{c}_ordered", c, (*common, *first, "link.channel.policy=ordered")))
    return jobs


def parse_methods(text: str | None) -> list[str]:
    """``"smooth,thesis"`` -> the slave methods to run, each checked.

    Raises:
        ConfigError: An unknown method (the message lists the known ones).
    """
    if not text:
        return []
    from mmteleop.runtime.config import run_config_from_dict

    names = list(dict.fromkeys(m.strip() for m in text.split(",") if m.strip()))
    for m in names:
        try:  # the configuration's own check, so the known methods are listed in one place
            run_config_from_dict({}, [f"slave.method={m}"])
        except ConfigError as e:
            raise ConfigError("--methods", f"unknown slave method {m!r} ({e})") from None
    return names


def job_config(job: Job) -> RunConfig:
    """The validated configuration of ``job``.

    Raises:
        ConfigError: A bad override.
    """
    from mmteleop.runtime.config import run_config_from_dict

    return run_config_from_dict({**case_tables(job.case), "name": job.name}, list(job.overrides))


def check_jobs(jobs: Sequence[Job], workers: int) -> list[RunConfig]:
    """Every job's configuration, refused unless it can run, ``workers`` of them side by side.

    Nothing is written (:func:`~mmteleop.runtime.config.preflight`).

    Raises:
        ConfigError: A bad override, or a run that cannot work or fit in memory.
    """
    from mmteleop.runtime.config import preflight

    configs = [job_config(j) for j in jobs]
    for c in configs:
        preflight(c, share=workers)
    return configs


def run_job(job: Job, out: Path) -> dict[str, Any]:
    """Run one job into ``out / job.name`` (as ``mmteleop run`` would); returns its metrics.

    The metrics are those of ``metrics.json`` plus, in memory only, the job's ``case``
    and its wall time and real-time factor (``timing.json``).
    """
    from mmteleop.experiments.run_folder import run_into

    outcome = run_into(job_config(job), out / job.name)
    metrics = outcome.metrics
    assert metrics is not None
    metrics["run"]["wall_time"] = outcome.wall
    metrics["run"]["real_time_factor"] = outcome.real_time_factor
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
    methods: Sequence[str] = (),
) -> SuiteResult:
    """Run ``cases`` (plus the policy twins) in parallel and write the report.

    The kernels are compiled first (:func:`~mmteleop.experiments.run_folder.warm_up`),
    once, so no run's timing counts it and the workers start compiled.

    Args:
        cases: Case names.
        out: Output folder (one subfolder per job).
        plant: ``"mujoco"`` or ``"kinematic"``.
        overrides: ``key=value`` overrides for every job.
        workers: Parallel processes (default: the number of CPUs, at most the jobs).
        progress: Called with a line per finished job.
        show_bar: Show progress bars (tqdm) on standard error.
        methods: Slave methods to run every case with (:func:`plan_jobs`); empty: the
            configured one.

    Raises:
        ConfigError: Bad workers or overrides, or a run that cannot work (:func:`check_jobs`).
        Interrupted: Ctrl-C or SIGTERM: the workers are stopped, unfinished run folders
            removed, and the report of the finished runs written; the message says so.
    """
    from mmteleop.experiments.run_folder import remove_partial, warm_up

    check_workers(workers)
    order = plan_jobs(cases, plant, overrides, methods)
    n = workers or min(len(order), os.cpu_count() or 1)
    configs = check_jobs(order, n)
    # Long jobs first, so the last process is not left alone with a 32 s case.
    jobs = sorted(order, key=lambda j: -float(CASES[j.case]["duration"]))
    result = SuiteResult(out=out)
    t0 = time.perf_counter()
    bar = None
    try:
        result.compile = warm_up(configs, show=show_bar)
        if show_bar:
            from tqdm import tqdm

            bar = tqdm(total=len(jobs), desc="experiments", unit="run")
        run_pool(
            functools.partial(run_job, out=out), jobs, n, lambda j, m: _done(j, m, result, bar, progress)
        )
    except KeyboardInterrupt as e:
        for j in jobs:
            remove_partial(out / j.name)
        _finish(result, order, t0, plant)
        done = (
            f"interrupted after {len(result.metrics)} of {len(jobs)} runs; report of those: {result.report}"
        )
        raise Interrupted(done, getattr(e, "code", 130)) from None
    finally:
        if bar is not None:
            bar.close()
    return _finish(result, order, t0, plant)


def _finish(result: SuiteResult, order: list[Job], t0: float, plant: str) -> SuiteResult:
    from mmteleop.experiments.report import write_report

    result.wall = time.perf_counter() - t0
    rank = {j.name: i for i, j in enumerate(order)}
    result.out.mkdir(parents=True, exist_ok=True)
    result.metrics = dict(sorted(result.metrics.items(), key=lambda kv: rank[kv[0]]))
    result.report = write_report(result.out, result.metrics, result.wall, plant)
    return result


def _done(
    job: Job, m: dict[str, Any], result: SuiteResult, bar: Any, progress: Callable[[str], None] | None
) -> None:
    result.metrics[job.name] = m
    if bar is not None:
        bar.update(1)
        bar.set_postfix_str(job.name)
    if progress is not None:
        progress(f"{job.name}: {m['stability']['label']}")
