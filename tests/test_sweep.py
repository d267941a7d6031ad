"""`mmteleop sweep`: the grid parser, the plan, the table against `mmteleop run`, resume, the map."""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mmteleop.cli import main
from mmteleop.errors import ConfigError
from mmteleop.experiments.batch import scalar_columns
from mmteleop.experiments.sweep import (
    SweepSpec,
    load_spec,
    parse_axis,
    plan,
    points,
    run_sweep,
)
from mmteleop.experiments.sweep_plot import (
    comparison_figure,
    critical_gains,
    integrator_rows,
    map_figure,
    write_comparison,
    write_map,
)
from mmteleop.experiments.sweep_table import JOURNAL, SweepTable, read_journal

SRC = Path(__file__).resolve().parents[1] / "src"
#: Case 2 at 1 s on the kinematic plant: k3 0.3 and 0.8 stable, 2.5 and 4 unstable (the
#: must-classify set of docs/metrics.md), so the critical gain lies between 0.8 and 2.5.
BOUNDARY = ("master.k3=0.3,0.8,2.5,4", "link.channel.delay=1.0")


# --- the grid ---------------------------------------------------------------------------


def test_a_range_is_a_linspace_and_a_list_is_its_values():
    assert parse_axis("master.k3=0.1:4:40").values == tuple(np.linspace(0.1, 4, 40))
    assert parse_axis("slave.method=smooth,thesis").values == ("smooth", "thesis")
    assert parse_axis("master.k3=0.5, 2").values == (0.5, 2)
    assert parse_axis("master.k3=0.5:0.5:1").values == (0.5,)


def test_a_range_of_whole_numbers_with_a_whole_step_gives_integers():
    ax = parse_axis("link.channel.seed=0:9:10")
    assert ax.values == tuple(range(10)) and all(type(v) is int for v in ax.values)
    assert parse_axis("link.channel.seed=0:9:4").values == (0.0, 3.0, 6.0, 9.0)


@pytest.mark.parametrize(
    ("text", "piece"),
    [
        ("master.k3=4:0.1:3", "start 4 > stop 0.1"),
        ("master.k3=0:1:0", "count must be an integer >= 1, got 0"),
        ("master.k3=0:1:2.5", "count must be an integer >= 1, got 2.5"),
        ("master.k3=a:1:3", "master.k3 start: 'a' is not a finite number"),
        ("master.k3=0:inf:3", "master.k3 stop: 'inf' is not a finite number"),
        ("master.k3=0:1:2:3", "a range is START:STOP:COUNT, got 4 parts"),
        ("master.k3", "expected KEY=START:STOP:COUNT"),
        ("=1,2", "expected KEY=START:STOP:COUNT"),
    ],
)
def test_nonsense_in_a_grid_is_refused_naming_the_piece(text, piece):
    with pytest.raises(ConfigError, match="--grid") as e:
        parse_axis(text)
    assert piece in str(e.value) and "\n" not in str(e.value)


def test_an_unknown_or_doubled_key_is_refused_before_anything_runs(capsys, tmp_path):
    rc = main(["sweep", "case2", "--grid", "master.k33=0.1:1:2", "--out", str(tmp_path / "s")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "master.k33" in err and "unknown key" in err and "\n" not in err
    assert not (tmp_path / "s").exists()
    with pytest.raises(ConfigError, match="swept twice"):
        plan(SweepSpec("case2", ("master.k3=1,2", "master.k3=3")))
    with pytest.raises(ConfigError, match="both swept and --set"):
        plan(SweepSpec("case2", ("master.k3=1,2",), ("master.k3=3",)))
    with pytest.raises(ConfigError, match="needs --sample"):
        plan(SweepSpec("case2", ("master.k3=1:2",)))
    with pytest.raises(ConfigError, match="link.channel.delay"):  # the configuration's own range check
        plan(SweepSpec("case2", ("link.channel.delay=-1,1",)))
    with pytest.raises(ConfigError, match="scripted inputs"):
        plan(SweepSpec("case7_op1", ("master.k3=1,2",)))


def test_the_plan_is_the_product_and_a_repeated_point_runs_once():
    runs = plan(SweepSpec("case2", ("master.k3=0.5,1,1", "link.channel.delay=0:1:3"), plant="kinematic"))
    assert [r.point for r in runs] == [
        {"master.k3": k, "link.channel.delay": d} for k in (0.5, 1) for d in (0.0, 0.5, 1.0)
    ]
    for r in runs:
        assert r.config.master.k3 == r.point["master.k3"]
        assert r.config.link.channel.delay == r.point["link.channel.delay"]
        assert r.config.plant.kind == "kinematic" and r.config.name == "case2"
    assert len({r.key for r in runs}) == 6


def test_a_seeded_sample_is_reproducible_and_inside_its_ranges():
    spec = SweepSpec(
        "case2", ("master.k3=0.1:4", "link.channel.delay=0:2:5", "slave.method=smooth,thesis"), sample=50
    )
    a, b = points(spec), points(spec)
    assert a == b and len(a) == 50
    assert points(SweepSpec(spec.target, spec.grid, sample=50, seed=1)) != a
    assert all(0.1 <= p["master.k3"] <= 4 and 0 <= p["link.channel.delay"] <= 2 for p in a)
    assert {p["slave.method"] for p in a} == {"smooth", "thesis"}
    assert len({p["master.k3"] for p in a}) == 50  # drawn from the range, not from a grid


def test_a_sweep_file_holds_the_same_as_the_command_line(tmp_path):
    sweep = tmp_path / "s.toml"
    sweep.write_text(
        'target = "case3"\ngrid = ["master.k3=0.5,1", "link.channel.delay=0.5"]\n'
        'set = ["duration=14"]\nplant = "kinematic"\n'
    )
    spec = load_spec(sweep)
    same = SweepSpec("case3", ("master.k3=0.5,1", "link.channel.delay=0.5"), ("duration=14",), "kinematic")
    assert spec == same and [r.key for r in plan(spec)] == [r.key for r in plan(same)]
    sweep.write_text(spec.to_toml())
    assert load_spec(sweep) == spec
    for bad, key in (('target = "case2"\ngrids = []\n', "grids"), ('grid = ["master.k3=1"]\n', "target")):
        sweep.write_text(bad)
        with pytest.raises(ConfigError, match=f"'{key}'"):
            load_spec(sweep)
    sweep.write_text('target = "case9"\ngrid = ["master.k3=1"]\n')
    with pytest.raises(ConfigError, match="unknown case 'case9'"):
        plan(load_spec(sweep))


# --- the table ----------------------------------------------------------------------------


def test_a_row_is_what_mmteleop_run_writes_to_metrics_json(tmp_path):
    """Independent route: `mmteleop run` with the same settings, through its files on disk."""
    spec = SweepSpec("case2", ("master.k3=0.7", "link.channel.delay=0.8"), ("duration=20",), "kinematic")
    runs = plan(spec)
    (tmp_path / "s").mkdir()
    run_sweep(spec, runs, tmp_path / "s", workers=1)
    (row,) = read_journal(tmp_path / "s")
    sets = ["--set", "master.k3=0.7", "--set", "link.channel.delay=0.8", "--set", "duration=20"]
    assert main(["run", "case2", *sets, "--set", "plant.kind=kinematic", "--out", str(tmp_path / "r")]) == 0
    metrics = json.loads((tmp_path / "r" / "metrics.json").read_text())
    metrics.pop("run")
    expected = scalar_columns(metrics)
    assert row["key"] == hashlib.sha256((tmp_path / "r" / "config.toml").read_bytes()).hexdigest()[:16]
    assert row["master.k3"] == 0.7 and row["link.channel.delay"] == 0.8 and row["wall_time"] > 0
    swept = ("key", "master.k3", "link.channel.delay", "wall_time")
    assert {k: v for k, v in row.items() if k not in swept} == expected
    assert row["stability.linear.k3T"] == pytest.approx(0.7 * 0.8, abs=1e-15)  # feedback mode: T = delay
    assert row["stability.label"] == "stable, converging" and row["stability.agrees"] is True
    assert "force_ripple.combined" in row and "lag.combined" in row
    # the Parquet and CSV tables hold the journal's row
    import pyarrow.parquet as pq

    assert pq.read_table(tmp_path / "s" / "sweep.parquet").to_pylist() == [row]
    with (tmp_path / "s" / "sweep.csv").open() as f:
        (text,) = list(csv.DictReader(f))
    assert (
        float(text["lag.combined"]) == row["lag.combined"]
        and text["stability.label"] == row["stability.label"]
    )


def test_rows_missing_a_column_or_mixing_kinds_still_make_one_table(tmp_path):
    table = SweepTable(tmp_path)
    table.append([{"key": "a", "x": 1.0, "m": "one", "wall_time": 0.1}, {"key": "b", "x": 2, "y": True}])
    table.append([{"key": "c", "m": 3}])
    table.write()
    import pyarrow.parquet as pq

    t = pq.read_table(tmp_path / "sweep.parquet")
    assert t.column_names == ["key", "x", "m", "y", "wall_time"]
    assert t.column("x").to_pylist() == [1.0, 2.0, None]
    assert t.column("m").to_pylist() == ["one", None, "3"]


def _sweep_cmd(out: Path) -> list[str]:
    grid = ["--grid", "master.k3=0.3:0.6:8", "--grid", "link.channel.delay=1.0"]
    return [sys.executable, "-m", "mmteleop", "sweep", "case2", *grid, "--set", "duration=14"] + [
        "--plant",
        "kinematic",
        "--workers",
        "1",
        "--out",
        str(out),
    ]


def test_ctrl_c_keeps_every_finished_run_and_the_same_command_goes_on(tmp_path):
    out = tmp_path / "s"
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    p = subprocess.Popen(_sweep_cmd(out), env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 240
        while not ((out / JOURNAL).exists() and (out / JOURNAL).read_text().count("\n") >= 2):
            assert p.poll() is None and time.monotonic() < deadline, p.communicate()
            time.sleep(0.02)
        p.send_signal(signal.SIGINT)
        stdout, _ = p.communicate(timeout=120)
    finally:
        p.kill()
    kept = read_journal(out)
    assert p.returncode == 130 and 2 <= len(kept) < 8
    assert f"interrupted: {len(kept)} runs kept" in stdout
    # a crash in the middle of a write leaves half a line: it is dropped, that run runs again
    with (out / JOURNAL).open("a") as f:
        f.write('{"key": "cut off')
    done = subprocess.run(_sweep_cmd(out), env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert f"8 runs: {8 - len(kept)} new" in done.stdout and f"{len(kept)} from the table" in done.stdout
    rows = read_journal(out)
    assert len(rows) == 8 and len({r["key"] for r in rows}) == 8 and rows[: len(kept)] == kept
    spec = load_spec(out / "sweep.toml")
    assert spec is not None and {r.key for r in plan(spec)} == {r["key"] for r in rows}
    import pyarrow.parquet as pq

    assert pq.read_table(out / "sweep.parquet").column("key").to_pylist() == [r["key"] for r in rows]


def test_a_resumed_sweep_runs_only_what_the_table_lacks_and_finds_the_boundary(tmp_path):
    spec = SweepSpec("case2", BOUNDARY, plant="kinematic")
    runs = plan(spec)
    first = run_sweep(spec, runs[1:3], tmp_path, workers=1)
    assert first.done_before == 0 and len(read_journal(tmp_path)) == 2
    again = run_sweep(spec, runs, tmp_path, workers=1)
    assert again.done_before == 2
    rows = read_journal(tmp_path)
    # the journal holds rows as runs finish: two sessions at a time may finish in either order
    keys = [r["key"] for r in rows]
    assert set(keys[:2]) == {runs[1].key, runs[2].key} and set(keys[2:]) == {runs[0].key, runs[3].key}
    assert len(keys) == 4
    assert [r["stability.stable"] for r in sorted(rows, key=lambda r: r["master.k3"])] == [
        True,
        True,
        False,
        False,
    ]
    assert run_sweep(spec, runs, tmp_path, workers=1).done_before == 4
    (c,) = critical_gains(rows, "link.channel.delay")
    assert (c["k3_stable"], c["k3_unstable"]) == (0.8, 2.5) and 0.8 <= c["k3_critical"] <= 2.5
    assert c["round_trip"] == 1.0 and c["k3T_critical"] == c["k3_critical"]


# --- the map ------------------------------------------------------------------------------


def _synthetic_rows(boundary: float) -> list[dict]:
    """Rows of a loop stable iff k3 T < boundary, its envelope rate k3 T - boundary."""
    rows = []
    for d in (0.5, 1.0, 2.0):
        for k3 in np.linspace(0.1, 4.0, 14):
            kT = k3 * 2 * d  # link.mode = both: T = 2 x delay
            stable = kT < boundary
            rows.append(
                {
                    "master.k3": float(k3),
                    "link.channel.delay": d,
                    "stability.linear.round_trip": 2 * d,
                    "stability.stable": bool(stable),
                    "stability.label": "stable, converging" if stable else "unstable",
                    "stability.rate": kT - boundary,
                    "lag.combined": kT,
                }
            )
    # a gain too small to settle in the tail reads marginal: not the boundary
    rows.append({**rows[0], "master.k3": 0.02, "stability.stable": False, "stability.label": "marginal"})
    rows.append({**rows[0], "master.k3": 0.05, "stability.stable": False, "link.channel.delay": 3.0})
    return rows


def test_the_critical_gain_is_where_the_envelope_rate_crosses_zero(tmp_path):
    rows = _synthetic_rows(1.2)
    crit = critical_gains(rows, "link.channel.delay")
    assert [c["link.channel.delay"] for c in crit] == [0.5, 1.0, 2.0, 3.0]
    for c in crit[:3]:
        T = 2 * c["link.channel.delay"]
        assert c["round_trip"] == T
        assert c["k3_critical"] == pytest.approx(1.2 / T, rel=1e-12)
        assert c["k3T_over_pi_2"] == pytest.approx(1.2 / (math.pi / 2), rel=1e-12)
        assert c["k3_stable"] < c["k3_critical"] < c["k3_unstable"]
    assert crit[3]["k3_unstable"] == 0.05 and crit[3]["k3_critical"] is None  # unstable from the start
    files = write_map(tmp_path, rows, "master.k3", "link.channel.delay")
    assert [f.name for f in files] == ["map.png", "critical.csv", "critical.json"]
    assert (tmp_path / "map.png").read_bytes()[:4] == b"\x89PNG"
    assert json.loads((tmp_path / "critical.json").read_text()) == json.loads(json.dumps(crit))
    with (tmp_path / "critical.csv").open() as f:
        assert [float(r["k3_critical"] or "nan") for r in csv.DictReader(f)][:3] == [
            c["k3_critical"] for c in crit[:3]
        ]


@pytest.mark.parametrize("k3_on_x", [True, False])
def test_the_map_draws_k3_t_equal_pi_over_2_and_the_measured_gains(k3_on_x):
    rows = _synthetic_rows(1.2)[:-2]
    x, y = ("master.k3", "link.channel.delay") if k3_on_x else ("link.channel.delay", "master.k3")
    fig = map_figure(rows, x, y)
    theory, measured = fig.axes[0].lines[:2]
    k, d = theory.get_data() if k3_on_x else theory.get_data()[::-1]
    ok = np.isfinite(k)
    assert ok.sum() > 100 and np.allclose(np.asarray(k)[ok] * 2 * np.asarray(d)[ok], math.pi / 2)
    km, dm = measured.get_data() if k3_on_x else measured.get_data()[::-1]
    assert np.allclose(np.asarray(km) * 2 * np.asarray(dm), 1.2)
    with pytest.raises(ConfigError, match="not a column"):
        map_figure(rows, x, "force_ripple.nope")


def test_the_delayed_integrator_run_on_a_grid_has_its_boundary_within_10_percent_of_pi_2():
    """Independent route: the closed form, stable iff k T < pi/2 (dominant root, verdict.py)."""
    D = "link.channel.delay"
    grid = [
        {"master.k3": k, D: d, "stability.linear.round_trip": d, "duration": 30.0}
        for d in (0.5, 1.0, 2.0)
        for k in np.linspace(0.2, 4.0, 12)
    ]
    rows = integrator_rows(grid, D)
    assert len(rows) == 36 and {r["stability.label"] for r in rows} >= {"stable, converging", "unstable"}
    for c in critical_gains(rows, D):
        assert c["rate_zero_over_pi_2"] == pytest.approx(1.0, abs=0.10), c
        # the verdict itself calls a slow decay still swinging at the end of 18 s unstable
        assert c["k3T_over_pi_2"] <= c["rate_zero_over_pi_2"]
    # the map of these rows draws the same boundary as the integrator's own line
    k, d = map_figure(rows, "master.k3", D, "stability.rate").axes[0].lines[2].get_data()
    assert np.allclose(np.asarray(k) * np.asarray(d), math.pi / 2, rtol=0.10)


def test_the_comparison_draws_each_sweep_with_its_own_boundary_on_one_lag_scale(tmp_path):
    x, y = "master.k3", "link.channel.delay"
    without, layer = _synthetic_rows(1.2)[:-2], _synthetic_rows(2.4)[:-2]
    for r in layer:  # the layer's lag: its own range, for the shared colour scale
        r["lag.combined"] = 0.5 * r["lag.combined"] + 7.0
    fig = comparison_figure([("off", without), ("tdpa", layer)], x, y)
    top, bottom = fig.axes[0:2], fig.axes[2:4]
    assert [ax.get_title() for ax in fig.axes[:4]] == [
        "off: stability verdict", "tdpa: stability verdict", "off: lag.combined", "tdpa: lag.combined"
    ]  # fmt: skip
    for ax, boundary in zip(top, (1.2, 2.4), strict=True):  # each map its own measured gains
        km, dm = ax.lines[1].get_data()
        assert len(km) == 3 and np.allclose(np.asarray(km) * 2 * np.asarray(dm), boundary)
    lags = [r["lag.combined"] for r in without + layer]
    for ax in bottom:
        assert ax.collections[0].get_clim() == (min(lags), max(lags))
    # the verdict cells: each run's own label, from each table
    unstable = [np.asarray(ax.collections[0].get_array()).ravel() == 3 for ax in top]
    assert [int(u.sum()) for u in unstable] == [
        sum(r["stability.label"] == "unstable" for r in rows) for rows in (without, layer)
    ]
    for name, rows in (("a", without), ("b", layer)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "sweep.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    png = write_comparison(
        tmp_path / "img" / "cmp.png", [("off", tmp_path / "a"), ("tdpa", tmp_path / "b")], x, y
    )
    assert png.read_bytes()[:4] == b"\x89PNG"
    with pytest.raises(ConfigError, match="two sweeps"):
        comparison_figure([("off", without)], x, y)
    with pytest.raises(ConfigError, match="no sweep rows"):
        write_comparison(tmp_path / "x.png", [("off", tmp_path / "a"), ("none", tmp_path / "c")], x, y)
