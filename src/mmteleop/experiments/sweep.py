"""Sweeps: one case run over a grid (or a random sample) of configuration values (docs/sweeps.md).

A sweep is a :class:`SweepSpec`: a case, the swept
keys (``--grid key=start:stop:count`` or ``key=v1,v2,...``, any ``--set`` key of
``mmteleop run``), fixed overrides and a plant. :func:`plan` turns it into one validated
:class:`RunConfig` per point, each keyed by the hash of its full configuration (the
``config.toml`` ``mmteleop run`` would write), so a resumed sweep knows what it has.

:func:`~mmteleop.experiments.batch.run_rows` is the unit of work: a list of
configurations in, a list of table rows out (the scalar entries of ``metrics.json``,
verdict first), its sessions stepped by threads. :func:`execute` runs it here, on a
local process pool or on a Dask cluster, one run per task.
"""

from __future__ import annotations

import hashlib
import itertools
import time
import tomllib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from mmteleop.errors import ConfigError
from mmteleop.experiments.batch import run_rows
from mmteleop.experiments.cases import case_tables
from mmteleop.experiments.pool import check_workers, run_pool
from mmteleop.runtime.config import RunConfig, dump_run_config, run_config_from_dict

SPEC_FILE = "sweep.toml"
#: How long [s] to try to reach a cluster's scheduler (Dask's own default).
CONNECT_TIMEOUT_S = 30.0


@dataclass(frozen=True)
class Axis:
    """One swept key.

    Attributes:
        key: Dotted configuration key, e.g. ``master.k3``.
        values: The grid's values (a linspace, or the listed values).
        span: ``(start, stop)`` of a range (random samples are drawn from it); None for a
            list of values.
        text: The ``key=...`` text it was parsed from.
    """

    key: str
    values: tuple[Any, ...]
    span: tuple[float, float] | None
    text: str


def _number(text: str, piece: str) -> float | int:
    from mmteleop.configtools import parse_value

    v = parse_value(text.strip())
    if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
        raise ConfigError("--grid", f"{piece}: {text.strip()!r} is not a finite number")
    return v


def parse_axis(text: str) -> Axis:
    """``key=start:stop:count`` (linspace), ``key=start:stop`` (for ``--sample``) or ``key=v1,v2,...``.

    A range of whole numbers whose step is whole gives integers (``device.seed=0:9:10``).

    Raises:
        ConfigError: No ``=``, an empty key or value, a count < 1, start > stop, or a
            bound that is not a number; the message names the bad piece.
    """
    from mmteleop.configtools import parse_value

    key, eq, rhs = text.partition("=")
    key, rhs = key.strip(), rhs.strip()
    if not eq or not key or not rhs:
        raise ConfigError("--grid", f"{text!r}: expected KEY=START:STOP:COUNT or KEY=V1,V2,...")
    if ":" not in rhs:
        return Axis(key, tuple(parse_value(v.strip()) for v in rhs.split(",")), None, text)
    parts = rhs.split(":")
    if len(parts) not in (2, 3):
        raise ConfigError("--grid", f"{text!r}: a range is START:STOP:COUNT, got {len(parts)} parts")
    lo, hi = _number(parts[0], f"{key} start"), _number(parts[1], f"{key} stop")
    if lo > hi:
        raise ConfigError("--grid", f"{text!r}: start {lo} > stop {hi}")
    if len(parts) == 2:
        return Axis(key, (), (float(lo), float(hi)), text)
    count = _number(parts[2], f"{key} count")
    if not isinstance(count, int) or count < 1:
        raise ConfigError("--grid", f"{text!r}: count must be an integer >= 1, got {parts[2].strip()}")
    values: tuple[Any, ...] = tuple(float(v) for v in np.linspace(lo, hi, count))
    if isinstance(lo, int) and isinstance(hi, int) and (count == 1 or (hi - lo) % (count - 1) == 0):
        values = tuple(int(round(v)) for v in values)
    return Axis(key, values, (float(lo), float(hi)), text)


@dataclass(frozen=True)
class SweepSpec:
    """What a sweep runs (the content of a sweep TOML, see :func:`load_spec`).

    Attributes:
        target: A case name (experiments/cases.py).
        grid: The ``--grid`` texts, one per swept key (parsed by :func:`parse_axis`).
        overrides: ``--set key=value`` texts applied to every run (before the point).
        plant: ``"kinematic"`` or ``"mujoco"``; None keeps the target's.
        sample: 0: the full grid (the product of the axes). N > 0: N random points, each
            key uniform over its range (or one of its listed values).
        seed: Seed of the random points.
    """

    target: str
    grid: tuple[str, ...]
    overrides: tuple[str, ...] = ()
    plant: str | None = None
    sample: int = 0
    seed: int = 0

    def axes(self) -> list[Axis]:
        """The parsed axes; refuses a key swept twice, or set and swept.

        Raises:
            ConfigError: A bad axis, a repeated key, or a range without a count outside
                ``--sample``.
        """
        if not self.grid:
            raise ConfigError("--grid", "a sweep needs at least one --grid KEY=...")
        axes = [parse_axis(g) for g in self.grid]
        fixed = {o.partition("=")[0].strip() for o in self.overrides}
        seen: set[str] = set()
        for a in axes:
            if a.key in seen or a.key in fixed:
                raise ConfigError("--grid", f"{a.key!r} is swept twice, or both swept and --set")
            seen.add(a.key)
            if not a.values and not self.sample:
                raise ConfigError("--grid", f"{a.text!r}: a range without a count needs --sample N")
        if self.sample < 0:
            raise ConfigError("--sample", f"expected a number of runs >= 1, got {self.sample}")
        return axes

    def to_toml(self) -> str:
        """The sweep file of this spec (what :func:`load_spec` reads)."""
        d: dict[str, Any] = {"target": self.target, "grid": list(self.grid), "set": list(self.overrides)}
        d |= {"sample": self.sample, "seed": self.seed} | ({"plant": self.plant} if self.plant else {})
        return tomli_w.dumps(d)


def load_spec(path: Path) -> SweepSpec:
    """Read a sweep TOML: the command line's options as keys.

    ``target`` (a case), ``grid`` (a list of ``--grid`` texts) and optional ``set`` (a
    list of ``--set`` texts), ``plant``, ``sample``, ``seed``.

    Raises:
        ConfigError: Not TOML, an unknown or missing key, or a wrong type.
    """
    try:
        d = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as e:
        raise ConfigError("<file>", f"cannot read the sweep file '{path}': {e}") from None
    kinds = {"target": str, "grid": list, "set": list, "plant": str, "sample": int, "seed": int}
    for k, v in d.items():
        if k not in kinds or not isinstance(v, kinds[k]):
            raise ConfigError(
                k, f"'{path}': expected {', '.join(f'{n} ({t.__name__})' for n, t in kinds.items())}"
            )
    if "target" not in d:
        raise ConfigError("target", f"'{path}': a sweep file names its case: target = \"case2\"")
    grid, sets = tuple(str(g) for g in d.get("grid", [])), tuple(str(s) for s in d.get("set", []))
    return SweepSpec(d["target"], grid, sets, d.get("plant"), d.get("sample", 0), d.get("seed", 0))


def points(spec: SweepSpec) -> list[dict[str, Any]]:
    """The swept values of every run: the grid's product, or ``spec.sample`` random points."""
    axes = spec.axes()
    if not spec.sample:
        return [
            dict(zip([a.key for a in axes], vs, strict=True))
            for vs in itertools.product(*(a.values for a in axes))
        ]
    rng = np.random.default_rng(spec.seed)
    out = []
    for _ in range(spec.sample):
        p: dict[str, Any] = {}
        for a in axes:
            if a.span is None:
                p[a.key] = a.values[int(rng.integers(len(a.values)))]
            elif all(isinstance(v, int) for v in a.values) and a.values:
                p[a.key] = int(rng.integers(int(a.span[0]), int(a.span[1]) + 1))
            else:
                p[a.key] = float(rng.uniform(*a.span))
        out.append(p)
    return out


def _literal(value: Any) -> str:
    """``value`` as the TOML text an override carries (exact for floats)."""
    return tomli_w.dumps({"v": value}).partition("=")[2].strip()


@dataclass(frozen=True)
class SweepRun:
    """One run of a sweep.

    Attributes:
        key: Hash of the run's full configuration (:func:`config_key`).
        point: The swept keys' values.
        config: The validated configuration.
    """

    key: str
    point: dict[str, Any]
    config: RunConfig = field(repr=False)


def config_key(config: RunConfig) -> str:
    """The first 16 hex digits of the SHA-256 of the run's ``config.toml`` text."""
    return hashlib.sha256(dump_run_config(config).encode()).hexdigest()[:16]


def plan(spec: SweepSpec) -> list[SweepRun]:
    """Every run of the sweep, validated before anything runs (repeated points once).

    Raises:
        ConfigError: A bad axis or override, an unknown key (named), a value out of range,
            or a simulated-operator target (its verdict needs the operator's own stop).
    """
    tables = case_tables(spec.target)
    fixed = [*([f"plant.kind={spec.plant}"] if spec.plant else []), *spec.overrides]
    runs: dict[str, SweepRun] = {}
    for p in points(spec):
        config = run_config_from_dict(tables, [*fixed, *(f"{k}={_literal(v)}" for k, v in p.items())])
        if config.device.kind != "scripted":
            raise ConfigError("device.kind", "a sweep runs scripted inputs (cases 1-6); got 'operator'")
        key = config_key(config)
        runs.setdefault(key, SweepRun(key, p, config))
    return list(runs.values())


def _one_row(job: tuple[int, RunConfig]) -> dict[str, Any]:
    return run_rows([job[1]], 1)[0]


def execute(
    configs: Sequence[RunConfig],
    on_row: Callable[[int, dict[str, Any]], None],
    workers: int | None = None,
    cluster: str | None = None,
) -> None:
    """Run every configuration, calling ``on_row(index, row)`` here as each one is done.

    Args:
        configs: The runs.
        on_row: Receives each row (:func:`~mmteleop.experiments.batch.run_rows`').
        workers: None or 1: batched, in this process, a session thread per CPU. N > 1:
            one run at a time in each of N processes
            (:func:`~mmteleop.experiments.pool.run_pool`).
        cluster: Address of a Dask scheduler (``tcp://host:8786``): each run is a task of
            its workers instead (docs/sweeps.md, "Cluster").

    Raises:
        ConfigError: A bad ``workers``, the scheduler cannot be reached, or Dask is not
            installed.
    """
    check_workers(workers)
    if cluster:
        try:
            from distributed import Client, as_completed
        except ImportError:
            raise ConfigError("--cluster", "needs Dask: pip install 'mmteleop[cluster]'") from None
        try:
            client = Client(address := cluster, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError) as e:
            raise ConfigError("--cluster", f"cannot reach a Dask scheduler at {address!r}: {e}") from None
        futures = []
        try:
            futures = [client.submit(run_rows, [c], 1, pure=False) for c in configs]
            index = {f.key: i for i, f in enumerate(futures)}
            for fut in as_completed(futures):
                on_row(index[fut.key], fut.result()[0])
        finally:
            client.cancel(futures)
            client.close()
    elif (workers or 1) == 1:
        run_rows(configs, on_row=on_row)
    else:
        run_pool(_one_row, list(enumerate(configs)), workers or 1, lambda job, row: on_row(job[0], row))


def _row(run: SweepRun, metrics: dict[str, Any]) -> dict[str, Any]:
    """A table row: the key, the swept values (a swept ``duration`` wins over the metric's)."""
    return {"key": run.key, **run.point, **{k: v for k, v in metrics.items() if k not in run.point}}


@dataclass
class SweepResult:
    """What :func:`run_sweep` did.

    Attributes:
        runs: Every run of the plan.
        done_before: How many were already in the table (skipped).
        wall: Wall time of the new runs [s].
    """

    runs: list[SweepRun]
    done_before: int
    wall: float


def run_sweep(
    spec: SweepSpec,
    runs: list[SweepRun],
    out: Path,
    workers: int | None = None,
    cluster: str | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> SweepResult:
    """Run what of ``runs`` (:func:`plan` of ``spec``) the table in ``out`` lacks, row by row.

    Writes ``out/sweep.toml`` (this spec: ``mmteleop sweep out/sweep.toml`` resumes it)
    and the table (:class:`~mmteleop.experiments.sweep_table.SweepTable`). An interrupt
    keeps every finished row; the runs in flight are done again by the next call.

    Args:
        spec: The sweep (written to ``out/sweep.toml``).
        runs: Its runs.
        out: The sweep folder (made if missing).
        workers: Local processes (:func:`execute`).
        cluster: A Dask scheduler's address instead (:func:`execute`).
        progress: Called as ``progress(finished, to_do)`` as runs finish.
    """
    from mmteleop.experiments.sweep_table import SweepTable

    out.mkdir(parents=True, exist_ok=True)  # prepare_out_dir leaves nothing it made
    (out / SPEC_FILE).write_text(spec.to_toml())
    table = SweepTable(out)
    todo = [r for r in runs if r.key not in table.keys]
    t0 = time.perf_counter()
    finished = 0

    def on_row(i: int, row: dict[str, Any]) -> None:
        nonlocal finished
        table.append([_row(todo[i], row)])
        finished += 1
        if progress is not None:
            progress(finished, len(todo))

    try:
        execute([r.config for r in todo], on_row, workers, cluster)
    finally:
        table.write()
    return SweepResult(runs, len(runs) - len(todo), time.perf_counter() - t0)
