"""A synthetic run folder built from closed forms: every recorder column, a config.toml.

The desired change is the thesis' fixed-base input of section 7.3.1 (times k1 = 5 m/m,
in metres); the measured change is the same signal ``delay`` seconds late; the force is
a spring on the error plus a sinusoidal ripple; the base switches mode at known times.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mmteleop.runtime.recorder import COLUMNS, OPTIONAL

K1 = 5.0
RIPPLE_HZ = 5.0


def thesis_fixed_base_input(t: np.ndarray) -> np.ndarray:
    """k1 p~*_e (n, 3) [m] of section 7.3.1 (inputs in mm scaled by 0.005 m/mm)."""
    x = np.where(t <= 10, 40 * np.sin(np.pi / 5 * t), 0.0)
    y = np.where(t < 12, 35 * (np.cos(np.pi / 6 * t) - 1), 0.0)
    z = np.where(t < 12, 10 * (1 - np.cos(np.pi / 6 * t)), 0.0)
    return 0.005 * np.column_stack([x, y, z])


def synthetic_columns(
    duration: float = 18.0,
    dt: float = 0.001,
    delay: float = 0.7,
    ripple: float = 0.05,
    switches: tuple[float, ...] = (3.0, 6.0),
) -> dict[str, np.ndarray]:
    """All COLUMNS of a closed-form run (1-wide columns flattened, as the recorder saves)."""
    t = np.arange(0.0, duration + 0.5 * dt, dt)
    n = t.size
    d = thesis_fixed_base_input(t)
    m = thesis_fixed_base_input(t - delay) * (t >= delay)[:, None]
    e = d - m
    force = -2.0 * e + ripple * np.sin(2 * np.pi * RIPPLE_HZ * t)[:, None] * np.array([1.0, 0.5, 0.0])
    base = np.zeros(n)
    for i, ts in enumerate(switches):
        base[t >= ts] = 1.0 - (i % 2)
    q = np.zeros((n, 10))
    q[:, 0] = 0.1 * t
    q[:, 2] = 0.05 * np.sin(t)
    q[:, 3:] = 0.3 + 0.1 * np.sin(np.outer(t, np.arange(1, 8)) * 0.2)
    u = np.gradient(q, dt, axis=0)[:, 1:]
    half = 0.5 * 0.3 * np.sin(0.5 * t)  # ee turns about world z
    ee_quat = np.column_stack([np.cos(half), np.zeros(n), np.zeros(n), np.sin(half)])
    pen_quat = np.column_stack([np.cos(0.1 * t), np.sin(0.1 * t), np.zeros(n), np.zeros(n)])
    twist = np.hstack([np.gradient(d, dt, axis=0), np.zeros((n, 3))])
    cols = {
        "t": t,
        "q": q,
        "u_cmd": u,
        "u_meas": u,
        "twist_master": twist,
        "twist_slave": twist,
        "force": force,
        "desired_change": d,
        "measured_change": m,
        "error": e,
        "ee_pos": np.array([0.6, 0.0, 0.9]) + m,
        "ee_quat": ee_quat,
        "pen_pos": d / K1,
        "pen_quat": pen_quat,
        "clutch": np.ones(n),
        "base_moving": base,
        "manipulability": 0.03 + 0.01 * np.cos(0.5 * t),
        "fwd_age": np.full(n, 0.001),
        "bwd_age": np.full(n, delay),
        "watchdog": np.zeros(n),
        "master_hold": np.zeros(n),
        "active_limits": (t > 9).astype(float),
        "pred_ee_now": np.full((n, 3), np.nan),  # the predictor is off
        "pred_ee_arrival": np.full((n, 3), np.nan),
    }
    assert set(cols) == set(COLUMNS) - set(OPTIONAL)  # a run without the passivity layer
    return cols


CONFIG = """name = "{name}"
duration = {duration}

[master]
k1 = 5.0
k3 = 2.0

[slave]
delta_l = 0.026
delta_h = 0.031
"""


def write_run(folder: Path, name: str = "synthetic", **kw: float) -> Path:
    """Write ``timeseries.npz`` and ``config.toml`` of a synthetic run into ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    cols = synthetic_columns(**kw)  # type: ignore[arg-type]
    np.savez_compressed(folder / "timeseries.npz", **cols)
    (folder / "config.toml").write_text(CONFIG.format(name=name, duration=float(cols["t"][-1])))
    return folder
