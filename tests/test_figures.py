"""Figures: drawn from the saved columns, labelled with units, PNG files on disk."""

from __future__ import annotations

import numpy as np
import pytest
from synthetic_run import synthetic_columns

from mmteleop.viz import figures as fg

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def cols():
    return synthetic_columns(duration=4.0, dt=0.01, switches=(1.0, 2.5))


def _labels_have_units(fig):
    for ax in fig.axes:
        if ax.get_ylabel():
            assert "[" in ax.get_ylabel() and "]" in ax.get_ylabel(), ax.get_ylabel()
    assert any("[" in ax.get_xlabel() for ax in fig.axes)


def test_tracking_figure_draws_desired_and_measured_per_axis(cols):
    fig = fg.tracking_figure(cols, "case1", input_stop=12.0)
    axes = fig.axes
    assert [a.get_ylabel() for a in axes] == ["x [m]", "y [m]", "z [m]"]
    assert axes[-1].get_xlabel() == "t [s]"
    for j, ax in enumerate(axes):
        desired, measured = ax.get_lines()[:2]
        np.testing.assert_array_equal(desired.get_ydata(), cols["desired_change"][:, j])
        np.testing.assert_array_equal(measured.get_ydata(), cols["measured_change"][:, j])
    assert "case1" in fig.get_suptitle()


def test_deviation_force_figure(cols):
    fig = fg.deviation_force_figure(cols)
    _labels_have_units(fig)
    dev_axes = [a for a in fig.axes if a.get_ylabel().startswith("deviation")]
    force_axes = [a for a in fig.axes if a.get_ylabel().startswith("force")]
    assert len(dev_axes) == len(force_axes) == 3
    np.testing.assert_allclose(dev_axes[1].get_lines()[0].get_ydata(), cols["error"][:, 1], atol=1e-15)
    # the force is drawn in the pen frame: R_pen^T F, checked through scipy's rotations
    from scipy.spatial.transform import Rotation

    q = cols["pen_quat"]
    R = Rotation.from_quat(np.column_stack([q[:, 1], q[:, 2], q[:, 3], q[:, 0]]))
    f_pen = R.inv().apply(cols["force"])
    np.testing.assert_allclose(force_axes[2].get_lines()[0].get_ydata(), f_pen[:, 2], atol=1e-12)
    # The base moves from 1.0 s to 2.5 s: one shaded span per deviation axis.
    assert all(len(a.patches) == 1 for a in dev_axes)


def test_manipulability_figure_has_thresholds_and_scaled_indicator(cols):
    fig = fg.manipulability_figure(cols, delta_l=0.026, delta_h=0.031)
    (ax,) = fig.axes
    _labels_have_units(fig)
    lines = {ln.get_label(): ln for ln in ax.get_lines()}
    assert set(np.unique(lines["base moving x delta_h"].get_ydata())) == {0.0, 0.031}
    assert lines["delta_l = 0.026"].get_ydata()[0] == 0.026


def test_path_figure_with_cylinder(cols):
    fig = fg.path_figure(cols, cylinder=(1.2, 0.8, 0.1))
    (ax,) = fig.axes
    (circle,) = ax.patches
    assert circle.center == (1.2, 0.8) and circle.radius == 0.1
    assert ax.get_xlabel() == "x [m] (world)"
    np.testing.assert_array_equal(ax.get_lines()[0].get_xdata(), cols["ee_pos"][:, 0])


def test_pen_vs_ee_figure(cols):
    fig = fg.pen_vs_ee_figure(cols)
    _labels_have_units(fig)
    assert len(fig.axes) == 4
    assert fig.axes[3].get_ylabel() == "base mode [-]"


def test_save_writes_png(cols, tmp_path):
    p = fg.save(fg.tracking_figure(cols), tmp_path / "sub" / "f.png")
    data = p.read_bytes()
    assert data[:8] == PNG and len(data) > 10_000
