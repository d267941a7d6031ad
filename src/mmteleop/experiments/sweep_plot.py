"""Stability maps of a sweep: the verdict and one metric over two swept keys (docs/sweeps.md).

Over ``master.k3`` and a key that sets the delay, the map also shows the delayed
integrator's boundary ``k3 T = pi/2`` (experiments/verdict.py; ``T`` is each run's own
``stability.linear.round_trip``, so the linear model's reading of delay, jitter and
``link.mode`` is used as it is) and the measured critical gain of each delay column
(:func:`critical_gains`), also written to ``critical.csv`` and ``critical.json``, and the
same gains measured on the delayed integrator itself over the same grid
(:func:`integrator_rows`, judged by the same verdict).
"""

from __future__ import annotations

import csv
import itertools
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.artist import Artist
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import BoundaryNorm, ListedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Patch
from numba import njit

from mmteleop.errors import ConfigError

K3, ROUND_TRIP, STABLE, RATE = (
    "master.k3",
    "stability.linear.round_trip",
    "stability.stable",
    "stability.rate",
)
MAP_FILE, CRITICAL_CSV, CRITICAL_JSON = "map.png", "critical.csv", "critical.json"
#: The verdict's labels (experiments/verdict.py) and their colours on the map.
VERDICTS = ("stable, at rest", "stable, converging", "marginal", "unstable", "undetermined")
COLORS = ("#1a9850", "#a6d96a", "#fdae61", "#d73027", "#bdbdbd")


def _crossing(lo: dict[str, Any], hi: dict[str, Any]) -> float:
    """k3 between the last stable and the first unstable run of a column.

    Where the verdict's envelope rate changes sign between them, the zero of its linear
    interpolation (the dominant root crosses the imaginary axis at the boundary); else
    the midpoint.
    """
    k0, k1, r0, r1 = lo[K3], hi[K3], lo.get(RATE), hi.get(RATE)
    if r0 is not None and r1 is not None and r0 < 0 < r1:
        return float(k0 + (k1 - k0) * -r0 / (r1 - r0))
    return 0.5 * float(k0 + k1)


def critical_gains(rows: Sequence[dict[str, Any]], delay_key: str) -> list[dict[str, Any]]:
    """The measured critical k3 of each value of ``delay_key``.

    In each column (rows of one ``delay_key`` value, by k3): the smallest unstable k3
    (verdict stable = false) above the column's smallest stable one, the k3 just below
    it, the critical gain between them (:func:`_crossing`) and ``k3 T`` there against
    pi/2. None where the column has no unstable run, or no stable one.
    """
    by: dict[Any, list[dict[str, Any]]] = {}
    for r in rows:
        if r.get(K3) is not None and r.get(delay_key) is not None:
            by.setdefault(r[delay_key], []).append(r)
    out = []
    for d in sorted(by):
        col = sorted(by[d], key=lambda r: r[K3])
        T = float(np.mean([r[ROUND_TRIP] for r in col if r.get(ROUND_TRIP) is not None] or [math.nan]))
        e: dict[str, Any] = {delay_key: d, "round_trip": T, "k3_stable": None, "k3_unstable": None}
        e |= {"k3_critical": None, "k3T_critical": None, "k3T_over_pi_2": None}
        e |= {"k3_rate_zero": None, "rate_zero_over_pi_2": None}
        # from the first stable run up: a gain too small to settle in the tail reads marginal
        s0 = next((i for i, r in enumerate(col) if r.get(STABLE) is True), None)
        if s0 is None:  # no stable run: unstable (or undetermined) from the smallest k3 on
            e["k3_unstable"] = next((r[K3] for r in col if r.get(STABLE) is False), None)
        elif (
            first := next((i for i in range(s0 + 1, len(col)) if col[i].get(STABLE) is False), None)
        ) is not None:
            k = _crossing(col[first - 1], col[first])
            e |= {"k3_stable": col[first - 1][K3], "k3_unstable": col[first][K3], "k3_critical": k}
            e |= {"k3T_critical": k * T, "k3T_over_pi_2": k * T / (math.pi / 2)}
        # where the swings stop dying out: the envelope rate's first rise through zero.
        # The verdict calls a slow decay that still swings at the tail's end unstable.
        rates = [(r[K3], r.get(RATE)) for r in col[s0 or 0 :] if s0 is not None]
        for (k0, r0), (k1, r1) in itertools.pairwise(rates):
            if r0 is not None and r1 is not None and r0 < 0 <= r1:
                k = float(k0 + (k1 - k0) * -r0 / (r1 - r0))
                e |= {"k3_rate_zero": k, "rate_zero_over_pi_2": k * T / (math.pi / 2)}
                break
        out.append(e)
    return out


@njit(cache=True)
def _integrate(k, n_lag, d, dt):  # type: ignore[no-untyped-def]
    """Error d - m of m' = k (d - m(t - n_lag dt)), explicit steps of ``dt`` (m = 0 before 0)."""
    m = np.zeros(d.shape)
    for i in range(d.shape[0] - 1):
        for j in range(d.shape[1]):
            m[i + 1, j] = m[i, j] + dt * k * (d[i, j] - (m[i - n_lag, j] if i >= n_lag else 0.0))
    return d - m


def integrator_rows(
    rows: Sequence[dict[str, Any]], delay_key: str, t_stop: float = 12.0, dt: float = 1e-3
) -> list[dict[str, Any]]:
    """The delayed integrator ``m' = k3 (d(t) - m(t - T))`` at every (k3, delay) of ``rows``.

    The linear reading of the position loop (experiments/verdict.py): ``d`` the thesis'
    fixed-base input (its desired change, stopping at ``t_stop`` [s]), ``T`` each row's
    ``stability.linear.round_trip``, as long as the row's ``duration``, judged by the same
    verdict on 100 Hz samples. Rows with the same columns as a sweep's
    (``stability.*`` of the verdict), so :func:`critical_gains` reads them alike.
    """
    from mmteleop.devices.scripted import thesis_input_fixed_base
    from mmteleop.experiments.metrics import MetricsConfig, stability_verdict

    out, inputs = [], {}
    for r in rows:
        if r.get(K3) is None or r.get(ROUND_TRIP) is None:
            continue
        n = int(round(float(r.get("duration") or 30.0) / dt))
        if n not in inputs:
            t = np.arange(n + 1) * dt
            inputs[n] = (t, np.array([thesis_input_fixed_base(x) for x in t]))
        t, d = inputs[n]
        e = _integrate(float(r[K3]), int(round(r[ROUND_TRIP] / dt)), d, dt)
        v = stability_verdict(t[::10], e[::10], d[::10], t_stop, MetricsConfig())
        out.append({K3: r[K3], delay_key: r[delay_key], ROUND_TRIP: r[ROUND_TRIP], STABLE: v.stable,
                    RATE: v.rate, "stability.label": v.label})  # fmt: skip
    return out


def _numbers(rows: Sequence[dict[str, Any]], key: str) -> np.ndarray:
    try:
        return np.array([math.nan if r.get(key) is None else float(r[key]) for r in rows])
    except (TypeError, ValueError):
        raise ConfigError("--plot", f"{key!r} does not hold numbers; a map needs two numeric keys") from None


def _cells(ax: Axes, x: np.ndarray, y: np.ndarray, v: np.ndarray, **style: Any) -> Any:
    """A cell per run on a full grid (one run per (x, y), 2+ values each way), else dots."""
    ux, uy = np.unique(x), np.unique(y)
    if len(ux) >= 2 and len(uy) >= 2 and len(set(zip(x, y, strict=True))) == len(x):
        z = np.full((len(uy), len(ux)), np.nan)
        z[np.searchsorted(uy, y), np.searchsorted(ux, x)] = v
        return ax.pcolormesh(ux, uy, z, shading="nearest", **style)
    return ax.scatter(x, y, c=v, marker="s", s=40, **style)


def _check_columns(rows: Sequence[dict[str, Any]], *keys: str) -> None:
    for k in keys:
        if not any(k in r for r in rows):
            raise ConfigError("--plot", f"{k!r} is not a column of the sweep's table")


def _verdict_panel(ax: Axes, rows: Sequence[dict[str, Any]], x: str, y: str) -> None:
    """The verdict of every run over ``x``, ``y`` on ``ax``, with the boundaries over k3 and its legend."""
    codes = np.array([VERDICTS.index(r.get("stability.label", "undetermined")) for r in rows], dtype=float)
    norm = BoundaryNorm(np.arange(-0.5, 5), 5)
    _cells(ax, _numbers(rows, x), _numbers(rows, y), codes, cmap=ListedColormap(COLORS), norm=norm)
    handles: list[Artist] = [Patch(color=c, label=v) for v, c in zip(VERDICTS, COLORS, strict=True)]
    if K3 in (x, y):
        _boundary(ax, rows, y if x == K3 else x, k3_on_x=x == K3)
        handles = ax.get_legend_handles_labels()[0] + handles
    ax.legend(handles=handles, fontsize=7)


def map_figure(rows: Sequence[dict[str, Any]], x: str, y: str, metric: str = "lag.combined") -> Figure:
    """Verdict (left) and ``metric`` (right) of every run over the swept keys ``x``, ``y``.

    Raises:
        ConfigError: A key that is not a column of the table, or not numeric.
    """
    _check_columns(rows, x, y, metric)
    fig = Figure(figsize=(12.0, 5.0), layout="constrained")
    FigureCanvasAgg(fig)
    ax_v, ax_m = fig.subplots(1, 2, sharex=True, sharey=True)
    _verdict_panel(ax_v, rows, x, y)
    cells = _cells(ax_m, _numbers(rows, x), _numbers(rows, y), _numbers(rows, metric), cmap="viridis")
    fig.colorbar(cells, ax=ax_m, label=metric)
    ax_v.set_title("stability verdict")
    ax_m.set_title(metric)
    for ax in (ax_v, ax_m):
        ax.set_xlabel(x)
    ax_v.set_ylabel(y)
    return fig


def comparison_figure(
    tables: Sequence[tuple[str, Sequence[dict[str, Any]]]], x: str, y: str, metric: str = "lag.combined"
) -> Figure:
    """Sweeps over the same keys side by side: verdicts (top row), ``metric`` (bottom row).

    ``tables`` holds ``(title, rows)`` per sweep (e.g. without and with the passivity
    layer); the metric panels share one colour scale, so a cell's colour reads the same
    in each.

    Raises:
        ConfigError: Fewer than two tables, or a key that is not a numeric column of one.
    """
    if len(tables) < 2:
        raise ConfigError("tables", f"a comparison needs two sweeps or more, got {len(tables)}")
    for _, rows in tables:
        _check_columns(rows, x, y, metric)
    values = [_numbers(rows, metric) for _, rows in tables]
    finite = np.concatenate([v[np.isfinite(v)] for v in values])
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    n = len(tables)
    fig = Figure(figsize=(6.0 * n, 10.0), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, n, sharex=True, sharey=True, squeeze=False)
    cells: list[Any] = []
    for j, ((title, rows), v) in enumerate(zip(tables, values, strict=True)):
        _verdict_panel(axes[0, j], rows, x, y)
        xs, ys = _numbers(rows, x), _numbers(rows, y)
        cells.append(_cells(axes[1, j], xs, ys, v, cmap="viridis", vmin=lo, vmax=hi))
        axes[0, j].set_title(f"{title}: stability verdict")
        axes[1, j].set_title(f"{title}: {metric}")
        axes[1, j].set_xlabel(x)
    fig.colorbar(cells[-1], ax=list(axes[1]), label=metric)
    for ax in axes[:, 0]:
        ax.set_ylabel(y)
    return fig


def _boundary(ax: Axes, rows: Sequence[dict[str, Any]], other: str, k3_on_x: bool) -> None:
    """``k3 = pi / (2 T)``, the measured critical gains, and the integrator's own on this grid."""
    crit = [c for c in critical_gains(rows, other) if c["round_trip"] > 0]
    lims = ax.get_xlim(), ax.get_ylim()
    d = np.array([float(c[other]) for c in crit])
    T = np.array([c["round_trip"] for c in crit])
    if len(d) >= 2:  # T is affine in a delay or a jitter (verdict.loop_from_config): a smooth curve
        a, b = np.polyfit(d, T, 1)
        d_fine = np.linspace(d.min(), d.max(), 200)
        d, T = d_fine, np.where(a * d_fine + b > 0, a * d_fine + b, np.nan)

    def measured(crit: list[dict[str, Any]], key: str) -> tuple[list[float], list[float]]:
        return [float(c[other]) for c in crit], [math.nan if c[key] is None else c[key] for c in crit]

    ref = [c for c in critical_gains(integrator_rows(rows, other), other) if c["round_trip"] > 0]
    for dd, k, style, label in (
        (d, math.pi / 2 / T, "k--", "k3 T = pi/2 (delayed integrator)"),
        (*measured(crit, "k3_critical"), "b^-", "measured critical k3"),
        (*measured(ref, "k3_rate_zero"), "mo:", "delayed integrator run on this grid: rate = 0"),
    ):
        ax.plot(*((k, dd) if k3_on_x else (dd, k)), style, lw=1.5, ms=5, label=label)
    ax.set_xlim(lims[0])
    ax.set_ylim(lims[1])


def write_map(
    out: Path, rows: Sequence[dict[str, Any]], x: str, y: str, metric: str = "lag.combined"
) -> list[Path]:
    """Draw ``map.png`` into ``out``; with ``master.k3`` on an axis also ``critical.csv/json``.

    Returns:
        The files written.
    """
    from mmteleop.viz.figures import save

    files = [save(map_figure(rows, x, y, metric), out / MAP_FILE)]
    if K3 in (x, y):
        crit = critical_gains(rows, y if x == K3 else x)
        (out / CRITICAL_JSON).write_text(json.dumps(crit, indent=2) + "\n")
        with (out / CRITICAL_CSV).open("w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(crit[0]) if crit else [])
            w.writeheader()
            w.writerows(crit)
        files += [out / CRITICAL_CSV, out / CRITICAL_JSON]
    return files


def write_comparison(
    path: Path, tables: Sequence[tuple[str, Path]], x: str, y: str, metric: str = "lag.combined"
) -> Path:
    """Draw :func:`comparison_figure` of the sweep folders ``tables`` (``(title, folder)``) to ``path``.

    Each folder's rows are read from its journal (``sweep.jsonl``), as ``mmteleop sweep``
    wrote them.

    Raises:
        ConfigError: A folder without a sweep's rows (and as :func:`comparison_figure`).
    """
    from mmteleop.experiments.sweep_table import read_journal
    from mmteleop.viz.figures import save

    loaded = []
    for title, folder in tables:
        rows = read_journal(Path(folder))
        if not rows:
            raise ConfigError("tables", f"{str(folder)!r} holds no sweep rows (no sweep.jsonl)")
        loaded.append((title, rows))
    return save(comparison_figure(loaded, x, y, metric), Path(path))
