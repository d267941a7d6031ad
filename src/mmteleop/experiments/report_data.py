"""Turn a run folder's saved data into metrics.json, figures and (if missing) the MCAP log.

A run folder holds ``timeseries.npz`` (the recorder's columns) and ``config.toml`` (the
exact configuration used). :func:`analyse_run` reads both, computes the metrics of
:mod:`mmteleop.experiments.metrics`, writes ``metrics.json``, draws the figures of
:mod:`mmteleop.viz.figures` next to them and returns the metrics; it is what
``mmteleop report RUN_DIR`` calls, and it never reruns anything (DESIGN.md, "Data").

The configuration is read defensively, since only a few of its keys matter here:

- ``name`` (the figure titles), ``[slave] delta_l`` / ``delta_h`` (thresholds of the
  base rule; thesis values 0.036 / 0.042 if absent),
- an optional ``[metrics]`` table with any field of
  :class:`~mmteleop.experiments.metrics.MetricsConfig` (``input_stop`` defaults to the
  12 s of the thesis inputs, section 7.3),
- an optional ``[scene] cylinder = [x, y, radius]`` [m, world frame]: the target of
  case 7, drawn in the path figure.

A run counts as human-operated (case 7: path and pen-vs-ee figures, Figs. 7.11-7.12)
when its name starts with ``case7`` or ``[device] kind`` is not ``"scripted"``.
"""

from __future__ import annotations

import json
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mmteleop.configtools import from_dict
from mmteleop.errors import ConfigError, InvalidInputError
from mmteleop.experiments.case7 import read_operator
from mmteleop.experiments.metrics import MetricsConfig, compute_metrics
from mmteleop.experiments.run_setup import run_setup
from mmteleop.experiments.verdict import loop_from_config
from mmteleop.runtime.recorder import load_timeseries

METRICS_FILE = "metrics.json"
MCAP_FILE = "run.mcap"
#: Figure file names, by figure.
FIGURES = {
    "tracking": "fig_tracking.png",
    "deviation_force": "fig_deviation_force.png",
    "manipulability": "fig_manipulability.png",
    "path": "fig_path_xy.png",
    "pen_vs_ee": "fig_pen_vs_ee.png",
}


def read_run_config(run_dir: str | Path) -> dict[str, Any]:
    """Parse the ``config.toml`` of a run folder ({} when the file is absent).

    Raises:
        ConfigError: The file is not valid TOML.
    """
    p = Path(run_dir) / "config.toml"
    if not p.exists():
        return {}
    try:
        return tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as e:
        raise ConfigError("<file>", f"'{p}' is not valid TOML: {e}") from None


def _table(cfg: Mapping[str, Any], key: str) -> dict[str, Any]:
    v = cfg.get(key, {})
    return dict(v) if isinstance(v, Mapping) else {}


def metrics_config(cfg: Mapping[str, Any], overrides: Mapping[str, Any] | None = None) -> MetricsConfig:
    """Build the :class:`MetricsConfig` of a run: ``[slave]``, ``[metrics]``, overrides.

    Raises:
        ConfigError: An unknown ``[metrics]`` key, a wrong type or a bad value (the key is
            named as ``metrics.<key>``).
    """
    table: dict[str, Any] = {}
    slave = _table(cfg, "slave")
    for k in ("delta_l", "delta_h"):
        if k in slave:
            table[k] = slave[k]
    table.update(_table(cfg, "metrics"))
    table.update(overrides or {})
    return from_dict(MetricsConfig, table, prefix="metrics")


def cylinder_of(cfg: Mapping[str, Any]) -> tuple[float, float, float] | None:
    """``[scene] cylinder = [x, y, radius]`` [m], or None.

    Raises:
        ConfigError: The value is not three numbers with a positive radius.
    """
    v = _table(cfg, "scene").get("cylinder")
    if v is None or (isinstance(v, list | tuple) and len(v) == 0):
        return None  # no cylinder (a run configuration writes an empty list)
    ok = isinstance(v, list | tuple) and len(v) == 3 and all(isinstance(x, int | float) for x in v)
    if not ok or v[2] <= 0:
        raise ConfigError("scene.cylinder", f"expected [x, y, radius] in m with radius > 0, got {v!r}")
    return float(v[0]), float(v[1]), float(v[2])


def is_human_operated(cfg: Mapping[str, Any]) -> bool:
    """Tell whether a run is human-operated, case 7 style (see the module docstring)."""
    name = str(cfg.get("name", ""))
    kind = _table(cfg, "device").get("kind", "scripted")
    return name.startswith("case7") or kind != "scripted"


def build_figures(
    data: Mapping[str, Any],
    mcfg: MetricsConfig,
    title: str = "",
    human: bool = False,
    cylinder: tuple[float, float, float] | None = None,
    base_may_move: bool = True,
) -> dict[str, Any]:
    """The run's figures (matplotlib ``Figure`` by name), not yet saved.

    Every run gets tracking, deviation/force and manipulability figures; a human-operated
    run (or one with a cylinder) also the path and pen-vs-ee figures. Markers appear only
    where they mean something: the dotted "input stops" line belongs to the scripted
    inputs of section 7.3 (a human-operated run has no such moment), and the base rule's
    thresholds to a run whose base may move.
    """
    from mmteleop.viz import figures as fg

    stop = None if human else mcfg.input_stop
    figs = {
        "tracking": fg.tracking_figure(data, title, stop),
        "deviation_force": fg.deviation_force_figure(data, title, stop),
        "manipulability": fg.manipulability_figure(
            data, mcfg.delta_l, mcfg.delta_h, title, thresholds=base_may_move
        ),
    }
    if human or cylinder is not None:
        figs["path"] = fg.path_figure(data, cylinder, title)
        figs["pen_vs_ee"] = fg.pen_vs_ee_figure(data, title)
    return figs


def _operator_stop(
    cfg: Mapping[str, Any], data: Mapping[str, np.ndarray], op: Mapping[str, Any] | None
) -> dict[str, float]:
    """The ``input_stop`` of a human-operated run: when the operator stopped commanding.

    The 12 s default belongs to the scripted inputs of section 7.3. An operator stops
    when it lets go for good: its reported ``done_time``, else the last clutch release,
    else never (the end of the run, so the verdict says it cannot tell). A ``[metrics]
    input_stop`` in the configuration wins.
    """
    if not is_human_operated(cfg) or "input_stop" in _table(cfg, "metrics"):
        return {}
    t = np.asarray(data["t"], dtype=float)
    if op is not None and op.get("done_time") is not None:
        return {"input_stop": float(op["done_time"])}
    clutch = np.nan_to_num(np.asarray(data["clutch"], dtype=float).reshape(-1))
    if clutch.size and clutch[-1] < 0.5 and (clutch > 0.5).any():
        last_held = int(np.nonzero(clutch > 0.5)[0][-1])
        return {"input_stop": float(t[min(last_held + 1, t.size - 1)])}
    return {"input_stop": float(t[-1])}


def analyse_run(
    run_dir: str | Path,
    overrides: Mapping[str, Any] | None = None,
    figures: bool = True,
    mcap: bool = True,
) -> dict[str, Any]:
    """Metrics, figures and MCAP log of a saved run; writes them into the run folder.

    Args:
        run_dir: Folder with ``timeseries.npz`` and (optionally) ``config.toml``.
        overrides: MetricsConfig fields that win over the configuration.
        figures: Draw the figures.
        mcap: Write ``run.mcap`` from the saved data if the folder has none (a log
            written live by the run is left as it is).

    Returns:
        The metrics (also written to ``metrics.json``), with a ``run`` entry naming the
        run, the thresholds used and the files written.

    Raises:
        InvalidInputError: The folder has no ``timeseries.npz``.
        ConfigError: The configuration is unreadable or has bad metric options.
    """
    folder = Path(run_dir)
    ts = folder / "timeseries.npz"
    if not ts.is_file():
        raise InvalidInputError("run_dir", "a run folder with timeseries.npz", f"'{folder}'")
    data = load_timeseries(ts)
    cfg = read_run_config(folder)
    op = read_operator(folder)
    mcfg = metrics_config(cfg, {**_operator_stop(cfg, data, op), **(overrides or {})})
    # k3 and the round-trip delay for the linear prediction beside the verdict
    metrics = compute_metrics(data, mcfg, loop_from_config(cfg))
    name = str(cfg.get("name", folder.name))
    setup = run_setup(cfg)
    files: dict[str, str] = {}
    if figures:
        human, cylinder, base = is_human_operated(cfg), cylinder_of(cfg), bool(setup["allow_base_motion"])
        from mmteleop.viz.figures import save

        for k, fig in build_figures(data, mcfg, name, human, cylinder, base).items():
            files[k] = save(fig, folder / FIGURES[k]).name
    if mcap:
        from mmteleop.runtime.mcap import write_mcap

        target = folder / MCAP_FILE
        if not target.exists():
            meta = {"name": name}
            if (folder / "config.toml").is_file():
                meta["config.toml"] = (folder / "config.toml").read_text()
            write_mcap(target, data, metadata=meta)
        files["mcap"] = MCAP_FILE
    scene = _table(cfg, "scene")
    if scene.get("cylinder"):
        from mmteleop.experiments.case7 import task_metrics

        x, y, _ = cylinder_of(cfg)  # type: ignore[misc]
        goal = np.array(
            [x, y, float(scene.get("cylinder_height", 0.45)) + float(scene.get("clearance", 0.05))]
        )
        metrics["task"] = task_metrics(data, goal, (op or {}).get("done_time"))
        metrics["task"]["operator"] = (op or {}).get("operator")
    metrics["run"] = {
        "name": name,
        "thresholds": {"delta_l": mcfg.delta_l, "delta_h": mcfg.delta_h},
        "thresholds_from_config": all(k in _table(cfg, "slave") for k in ("delta_l", "delta_h")),
        "setup": setup,
        "files": files,
    }
    (folder / METRICS_FILE).write_text(json.dumps(metrics, indent=2, allow_nan=False) + "\n")
    return metrics
