"""Figures of a run in the style of the thesis' chapter 7, drawn from its saved columns.

Matplotlib's object API on the Agg canvas: no pyplot state, no display, safe to call from
any process. Every function takes the recorded columns
(:func:`mmteleop.runtime.recorder.load_timeseries`) and returns a
:class:`matplotlib.figure.Figure`; :func:`save` writes it as PNG.

- :func:`tracking_figure`: desired (k1-scaled) vs measured end-effector change per axis
  (Figs. 7.1a-7.3a, 7.4a).
- :func:`deviation_force_figure`: deviation and force per axis, base mode shaded
  (Figs. 7.1b-7.3b, 7.4b).
- :func:`manipulability_figure`: P_a (4.8) with delta_l, delta_h and the base-mode
  indicator scaled by delta_h (Figs. 7.5, 7.7, 7.9).
- :func:`path_figure`: end-effector (and base) path in the horizontal plane, with the
  cylinder of case 7 (Fig. 7.11).
- :func:`pen_vs_ee_figure`: master (pen, k1-scaled) vs slave change per axis with the
  base mode and the clutch (Fig. 7.12).
- :func:`prediction_figure`: the predictive display's ee position against the truth
  and the delayed view (docs/delay.md).
- :func:`delay_step_figure`: runs whose delay steps, with and without scheduled gains.
- :func:`passivity_figure`: the passivity layer's energies and dissipated power
  (docs/delay.md).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Circle

AXES = ("x", "y", "z")
DESIRED = "tab:blue"
MEASURED = "tab:red"
FORCE = "tab:green"
BASE = "tab:orange"


def _figure(rows: int, cols: int = 1, size: tuple[float, float] = (8.0, 7.0)) -> tuple[Figure, np.ndarray]:
    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    axs = np.atleast_1d(fig.subplots(rows, cols, sharex=True, squeeze=False)).reshape(rows, cols)
    return fig, axs


def _col(data: Mapping[str, np.ndarray], name: str, width: int) -> np.ndarray:
    n = np.asarray(data["t"]).size
    a = np.asarray(data.get(name, np.full((n, width), np.nan)), dtype=float)
    return a.reshape(n, width)


def _shade(ax: Axes, t: np.ndarray, on: np.ndarray, color: str, label: str) -> None:
    """Shade the spans where ``on`` holds (one legend entry)."""
    flag = np.isfinite(on) & (on > 0.5)
    if not flag.any():
        return
    edges = np.diff(np.concatenate([[0], flag.astype(int), [0]]))
    starts, stops = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0] - 1
    for k, (a, b) in enumerate(zip(starts, stops, strict=True)):
        ax.axvspan(t[a], t[b], color=color, alpha=0.15, lw=0, label=label if k == 0 else None)


def _stop_line(ax: Axes, input_stop: float | None) -> None:
    if input_stop is not None:
        ax.axvline(input_stop, color="0.5", ls=":", lw=1)


def tracking_figure(
    data: Mapping[str, np.ndarray], title: str = "", input_stop: float | None = None
) -> Figure:
    """Desired ``k1 p~*_e`` vs measured ``p~_e`` change [m] per axis, ee frame (4.13)."""
    t = np.asarray(data["t"], dtype=float)
    d, m = _col(data, "desired_change", 3), _col(data, "measured_change", 3)
    fig, axs = _figure(3)
    for j, ax in enumerate(axs[:, 0]):
        ax.plot(t, d[:, j], color=DESIRED, label="desired (k1-scaled master)")
        ax.plot(t, m[:, j], color=MEASURED, label="measured (slave)")
        _stop_line(ax, input_stop)
        ax.set_ylabel(f"{AXES[j]} [m]")
        ax.grid(True, alpha=0.3)
    axs[0, 0].legend(loc="best", fontsize="small")
    axs[-1, 0].set_xlabel("t [s]")
    fig.suptitle(f"{title}: desired vs measured end-effector change (ee frame)".lstrip(": "))
    return fig


def deviation_force_figure(
    data: Mapping[str, np.ndarray], title: str = "", input_stop: float | None = None
) -> Figure:
    """Deviation ``desired - measured`` [m] and device force [N] per axis, base mode shaded.

    The deviation is in the ee frame. The force is recorded in the joystick frame; it is
    drawn in the pen frame (``R_pen^T F``, from the recorded pen orientation), whose axes
    the master's ``ee`` mapping (4.15) lays onto the ee frame's, so each row pairs the
    same axis. The thesis scales the force onto the deviation axis; here it has its own
    axis in N, with both zeros on one line.
    """
    t = np.asarray(data["t"], dtype=float)
    e = _col(data, "desired_change", 3) - _col(data, "measured_change", 3)
    f = _col(data, "force", 3)
    if "pen_quat" in data:
        f = _in_pen_frame(f, _col(data, "pen_quat", 4))
    base = _col(data, "base_moving", 1)[:, 0]
    fig, axs = _figure(3)
    for j, ax in enumerate(axs[:, 0]):
        ax.plot(t, e[:, j], color=MEASURED, label="deviation")
        ax.set_ylabel(f"deviation {AXES[j]} [m]")
        ax.grid(True, alpha=0.3)
        _stop_line(ax, input_stop)
        _shade(ax, t, base, BASE, "base moving")
        axf = ax.twinx()
        axf.plot(t, f[:, j], color=FORCE, lw=0.8, label="force")
        axf.set_ylabel(f"force {AXES[j]} [N] (pen frame)", color=FORCE)
        for a, v in ((ax, e[:, j]), (axf, f[:, j])):  # zeros level across the two axes
            m = float(np.nanmax(np.abs(v))) if np.isfinite(v).any() else 0.0
            if m > 0:
                a.set_ylim(-1.1 * m, 1.1 * m)
        if j == 0:
            h1, l1 = ax.get_legend_handles_labels()
            h2, l2 = axf.get_legend_handles_labels()
            ax.legend(h1 + h2, l1 + l2, loc="best", fontsize="small")
    axs[-1, 0].set_xlabel("t [s]")
    fig.suptitle(f"{title}: deviation and force feedback".lstrip(": "))
    return fig


def _in_pen_frame(f: np.ndarray, quat_wxyz: np.ndarray) -> np.ndarray:
    """Rows of ``f`` (joystick frame) expressed in the pen frame of each row's quaternion."""
    w, x, y, z = (quat_wxyz[:, i] for i in range(4))
    # R (n, 3, 3) of (w, x, y, z); rows where the quaternion is missing stay as recorded
    R = np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )
    out = np.einsum("nji,nj->ni", R, f)  # R^T f
    bad = ~np.isfinite(quat_wxyz).all(axis=1)
    out[bad] = f[bad]
    return out


def manipulability_figure(
    data: Mapping[str, np.ndarray],
    delta_l: float,
    delta_h: float,
    title: str = "",
    thresholds: bool = True,
) -> Figure:
    """P_a (4.8) with the thresholds of section 6.3.2 and the base-mode indicator x delta_h.

    ``thresholds=False`` (a run whose base may not move) draws P_a alone: the base rule
    and its thresholds play no part there.
    """
    t = np.asarray(data["t"], dtype=float)
    p = _col(data, "manipulability", 1)[:, 0]
    base = _col(data, "base_moving", 1)[:, 0]
    fig, axs = _figure(1, size=(8.0, 3.5))
    ax = axs[0, 0]
    ax.plot(t, p, color=DESIRED, label="P_a")
    if thresholds:
        ax.step(
            t,
            np.where(np.isfinite(base), base, 0.0) * delta_h,
            where="post",
            color=BASE,
            label="base moving x delta_h",
        )
        ax.axhline(delta_l, color="k", ls="--", lw=1, label=f"delta_l = {delta_l:.4g}")
        ax.axhline(delta_h, color="k", ls=":", lw=1, label=f"delta_h = {delta_h:.4g}")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("manipulability P_a [-]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    fig.suptitle(f"{title}: manipulability and base mode".lstrip(": "))
    return fig


def path_figure(
    data: Mapping[str, np.ndarray],
    cylinder: tuple[float, float, float] | None = None,
    title: str = "",
) -> Figure:
    """End-effector and base paths in the horizontal plane of the world frame [m].

    Args:
        data: Recorded columns (``ee_pos``, ``q``).
        cylinder: ``(x, y, radius)`` [m] of the target cylinder of case 7, world frame.
        title: Run name.
    """
    ee = _col(data, "ee_pos", 3)
    q = _col(data, "q", 10)
    fig, axs = _figure(1, size=(6.0, 6.0))
    ax = axs[0, 0]
    ax.plot(ee[:, 0], ee[:, 1], color=MEASURED, label="end-effector")
    ok = np.all(np.isfinite(ee[:, :2]), axis=1)
    if ok.any():
        ax.plot(*ee[ok][0, :2], "o", color=MEASURED, label="start")
        ax.plot(*ee[ok][-1, :2], "s", color=MEASURED, label="end")
    ax.plot(q[:, 0], q[:, 1], color="0.4", ls="--", lw=1, label="base")
    if cylinder is not None:
        x, y, r = cylinder
        ax.add_patch(Circle((x, y), r, color="tab:green", alpha=0.5, label="cylinder"))
    ax.set_xlabel("x [m] (world)")
    ax.set_ylabel("y [m] (world)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    fig.suptitle(f"{title}: horizontal path".lstrip(": "))
    return fig


def pen_vs_ee_figure(data: Mapping[str, np.ndarray], title: str = "") -> Figure:
    """Master (k1-scaled pen) vs slave end-effector change [m] per axis (Fig. 7.12).

    In the ee frame, with the base mode (indicator line) and the clutch (shaded while held).
    """
    t = np.asarray(data["t"], dtype=float)
    d, m = _col(data, "desired_change", 3), _col(data, "measured_change", 3)
    base = _col(data, "base_moving", 1)[:, 0]
    clutch = _col(data, "clutch", 1)[:, 0]
    fig, axs = _figure(4, size=(8.0, 8.0))
    for j in range(3):
        ax = axs[j, 0]
        ax.plot(t, d[:, j], color=DESIRED, label="master (k1 x pen change)")
        ax.plot(t, m[:, j], color=MEASURED, label="slave (end-effector change)")
        _shade(ax, t, clutch, "0.6", "clutch held")
        ax.set_ylabel(f"{AXES[j]} [m]")
        ax.grid(True, alpha=0.3)
    axs[0, 0].legend(loc="best", fontsize="small")
    ax = axs[3, 0]
    ax.step(t, np.where(np.isfinite(base), base, 0.0), where="post", color=BASE)
    ax.set_ylim(-0.1, 1.1)
    ax.set_yticks([0, 1], ["fixed", "moving"])
    ax.set_ylabel("base mode [-]")
    ax.set_xlabel("t [s]")
    ax.grid(True, alpha=0.3)
    fig.suptitle(f"{title}: master vs slave position change".lstrip(": "))
    return fig


def _delayed(t: np.ndarray, x: np.ndarray, age: np.ndarray) -> np.ndarray:
    """``x`` as seen ``age`` late: ``x(t - age)`` per column (NaN where no age)."""
    out = np.stack([np.interp(t - age, t, x[:, j]) for j in range(x.shape[1])], axis=1)
    out[~np.isfinite(age)] = np.nan
    return out


def prediction_figure(data: Mapping[str, np.ndarray], title: str = "") -> Figure:
    """True, delayed (as the master sees it) and predicted ee position [m], world frame.

    Per axis, then the distance of the delayed view and of the prediction from the truth.
    """
    t = np.asarray(data["t"], dtype=float)
    ee, pred = _col(data, "ee_pos", 3), _col(data, "pred_ee_now", 3)
    seen = _delayed(t, ee, _col(data, "bwd_age", 1)[:, 0])
    fig, axs = _figure(4, size=(8.0, 8.0))
    for j in range(3):
        ax = axs[j, 0]
        ax.plot(t, ee[:, j], color="k", lw=2.5, alpha=0.35, label="true")
        ax.plot(t, seen[:, j], color=MEASURED, label="delayed view (feedback)")
        ax.plot(t, pred[:, j], color=DESIRED, ls="--", label="predicted now")
        ax.set_ylabel(f"{AXES[j]} [m]")
        ax.grid(True, alpha=0.3)
    axs[0, 0].legend(loc="best", fontsize="small")
    ax = axs[3, 0]
    ax.semilogy(t, np.linalg.norm(seen - ee, axis=1), color=MEASURED, label="delayed view")
    ax.semilogy(t, np.linalg.norm(pred - ee, axis=1), color=DESIRED, label="prediction")
    ax.set_ylim(bottom=1e-6)
    ax.set_ylabel("distance to true [m]")
    ax.set_xlabel("t [s]")
    ax.legend(loc="best", fontsize="small")
    ax.grid(True, alpha=0.3)
    fig.suptitle(f"{title}: predictive display vs delayed view".lstrip(": "))
    return fig


def delay_step_figure(runs: Mapping[str, Mapping[str, np.ndarray]], title: str = "") -> Figure:
    """Runs of one delay schedule: |error of (4.13)| [m], the feedback's age, the k3 used.

    The k3 is read off the log: ``-v* . e / |e|^2`` of (4.13) where ``|e| > 1 mm``.
    """
    fig, axs = _figure(3, size=(8.0, 7.0))
    for (label, d), color in zip(runs.items(), (DESIRED, MEASURED, FORCE, BASE), strict=False):
        t = np.asarray(d["t"], dtype=float)
        e, v = _col(d, "error", 3), _col(d, "twist_master", 6)[:, :3]
        n2 = np.sum(e * e, axis=1)
        axs[0, 0].plot(t, np.sqrt(n2), color=color, label=label)
        axs[1, 0].plot(t, _col(d, "bwd_age", 1)[:, 0], color=color, label=label)
        k3 = np.where(n2 > 1e-6, -np.sum(v * e, axis=1) / np.maximum(n2, 1e-300), np.nan)
        axs[2, 0].plot(t, k3, color=color, label=label)
    for ax, ylabel in zip(axs[:, 0], ("|error| [m]", "feedback age [s]", "k3 [1/s]"), strict=True):
        ax.set_ylabel(ylabel)
        ax.grid(True, alpha=0.3)
    axs[0, 0].legend(loc="best", fontsize="small")
    axs[-1, 0].set_xlabel("t [s]")
    fig.suptitle(f"{title}: a delay that steps, with and without scheduled gains".lstrip(": "))
    return fig


def passivity_figure(data: Mapping[str, np.ndarray], title: str = "") -> Figure:
    """The passivity layer's port energies [J], the link's energy, the dampers' power [W].

    Per channel (linear, angular): what entered and left the link at each port
    (``tdpa_energy``), the link's own energy ``IN - OUT`` summed over both ports (the
    layer keeps it from going below zero), and the power its dampers dissipated
    (``tdpa_power``).
    """
    t = np.asarray(data["t"], dtype=float)
    E, P = _col(data, "tdpa_energy", 8), _col(data, "tdpa_power", 2)
    fig, axs = _figure(4, size=(8.0, 9.0))
    names = ("master in", "master out", "slave in", "slave out")
    for c, what in enumerate(("linear", "angular")):
        ax = axs[c, 0]
        for k, name in enumerate(names):
            ax.plot(t, E[:, 2 * k + c], label=name, ls="-" if "in" in name else "--")
        ax.set_ylabel(f"{what} [J]")
        ax.grid(True, alpha=0.3)
    axs[0, 0].legend(loc="best", fontsize="small", ncols=2)
    link = E[:, 0:2] - E[:, 2:4] + E[:, 4:6] - E[:, 6:8]
    ax = axs[2, 0]
    ax.plot(t, link[:, 0], label="linear")
    ax.plot(t, link[:, 1], label="angular")
    ax.axhline(0.0, color="0.5", lw=1)
    ax.set_ylabel("link energy [J]")
    ax.legend(loc="best", fontsize="small")
    ax.grid(True, alpha=0.3)
    ax = axs[3, 0]
    ax.plot(t, P[:, 0], label="master damper")
    ax.plot(t, P[:, 1], label="slave damper")
    ax.set_ylabel("dissipated [W]")
    ax.set_xlabel("t [s]")
    ax.legend(loc="best", fontsize="small")
    ax.grid(True, alpha=0.3)
    fig.suptitle(f"{title}: passivity layer".lstrip(": "))
    return fig


def save(fig: Figure, path: str | Path, dpi: int = 120) -> Path:
    """Write ``fig`` as PNG to ``path`` (folders created) and return the path."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=dpi, format="png")
    return p
