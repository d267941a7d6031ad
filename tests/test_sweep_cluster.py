"""`mmteleop sweep --cluster`: a real Dask cluster (a scheduler and two workers, each its own
process on loopback) gives the table a local run gives, verdicts and metrics to the last digit."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mmteleop.experiments.sweep import SweepSpec, plan, run_sweep
from mmteleop.experiments.sweep_table import read_journal

distributed = pytest.importorskip("distributed")

SRC = Path(__file__).resolve().parents[1] / "src"
GRID = ("master.k3=0.5,3", "link.channel.delay=0.5,1")
SETS = ("duration=20",)


def _start(args: list[str], log: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(SRC)}  # the workers import this checkout's mmteleop
    return subprocess.Popen(
        [sys.executable, "-m", *args], env=env, stdout=log.open("w"), stderr=subprocess.STDOUT
    )


@pytest.fixture
def cluster(tmp_path):
    """A scheduler on a free loopback port and two single-threaded workers; its address."""
    info = tmp_path / "scheduler.json"
    procs = [
        _start(
            ["distributed.cli.dask_scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard"]
            + ["--scheduler-file", str(info)],
            tmp_path / "scheduler.log",
        )
    ]
    try:
        deadline = time.monotonic() + 120
        while not info.exists():
            assert procs[0].poll() is None and time.monotonic() < deadline, (
                tmp_path / "scheduler.log"
            ).read_text()
            time.sleep(0.1)
        address = json.loads(info.read_text())["address"]
        for i in range(2):
            worker = [
                "distributed.cli.dask_worker",
                address,
                "--nthreads",
                "1",
                "--no-dashboard",
                "--name",
                f"w{i}",
            ]
            procs.append(_start(worker, tmp_path / f"worker{i}.log"))
        with distributed.Client(address, timeout=60) as client:
            client.wait_for_workers(2, timeout=180)
        yield address
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()


def test_a_sweep_on_a_real_cluster_gives_the_local_table(cluster, tmp_path):
    out = tmp_path / "on_cluster"
    grid = [a for g in GRID for a in ("--grid", g)]
    cmd = [
        sys.executable,
        "-m",
        "mmteleop",
        "sweep",
        "case2",
        *grid,
        "--set",
        SETS[0],
        "--plant",
        "kinematic",
    ]
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    done = subprocess.run(
        [*cmd, "--cluster", cluster, "--out", str(out)], env=env, capture_output=True, text=True, timeout=420
    )
    assert done.returncode == 0, done.stderr
    assert "4 runs: 4 new" in done.stdout and f"cluster {cluster}" in done.stdout
    with distributed.Client(cluster, timeout=60) as client:  # the scheduler saw the four runs computed
        counts = client.run_on_scheduler(
            lambda dask_scheduler: dict(dask_scheduler.task_prefixes["run_rows"].state_counts)
        )
    assert counts["memory"] == 4

    spec = SweepSpec("case2", GRID, SETS, "kinematic")
    (tmp_path / "here").mkdir()
    run_sweep(spec, plan(spec), tmp_path / "here", workers=1)

    def table(folder: Path) -> dict[str, dict]:
        return {r["key"]: {k: v for k, v in r.items() if k != "wall_time"} for r in read_journal(folder)}

    remote, local = table(out), table(tmp_path / "here")
    assert remote == local and len(local) == 4
    assert sorted(r["stability.stable"] for r in local.values()) == [False, False, True, True]
    import pyarrow.parquet as pq

    def parquet(folder: Path):
        return pq.read_table(folder / "sweep.parquet").drop(["wall_time"]).sort_by("key")

    assert parquet(out).equals(parquet(tmp_path / "here"))


def test_an_unreachable_scheduler_is_refused_in_one_line(tmp_path, capsys, monkeypatch):
    from mmteleop.cli import main
    from mmteleop.experiments import sweep

    monkeypatch.setattr(sweep, "CONNECT_TIMEOUT_S", 2.0)

    argv = ["sweep", "case2", "--grid", "master.k3=0.5", "--set", "duration=14", "--plant", "kinematic"]
    rc = main([*argv, "--cluster", "tcp://127.0.0.1:9", "--out", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()[-1]  # after the progress bar's
    assert (
        rc == 2
        and "cannot reach a Dask scheduler at 'tcp://127.0.0.1:9'" in err
        and err.startswith("mmteleop: error")
    )
