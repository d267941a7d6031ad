"""The command line refuses nonsense early, in one line, and Ctrl-C leaves nothing half done.

Refusals run through ``main`` (and one real subprocess); the interruptions send real
signals to real ``mmteleop`` processes and wait on states (a folder, a bar, a mapped
library), never on sleeps.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from mmteleop.cli import main
from mmteleop.errors import ConfigError
from mmteleop.experiments.cases import case_tables
from mmteleop.runtime.config import (
    MEMORY_FRACTION,
    RECORDER_COPIES,
    memory_needs,
    preflight,
    run_config_from_dict,
)

E = "mmteleop: error: configuration "
NO_RESPONSE = "a round-trip delay of {} s is not shorter than the run (duration = 30 s)"
MEMORY = re.compile(
    r"the run would need about [\d.e+]+ GB of memory \([\d.e+]+ GB for its (delay lines|record)\), "
    r"more than 50% of the [\d.]+ GB available.*; expected a smaller (\S+)$"
)


@pytest.mark.parametrize(
    ("argv", "key", "message"),
    [
        (
            ["run", "case1", "--set", "link.channel.delay=1e9"],
            "link.channel.delay",
            NO_RESPONSE.format("1e+09"),
        ),
        (
            ["run", "case1", "--set", "link.channel.delay=1e5"],
            "link.channel.delay",
            NO_RESPONSE.format(100000),
        ),
        (["run", "case1", "--set", "link.channel.delay=100"], "link.channel.delay", NO_RESPONSE.format(100)),
        (
            ["experiments", "--set", "link.channel.delay=20", "--set", "link.mode=both"],
            "link.channel.delay",
            NO_RESPONSE.format(40),
        ),
        (["run", "case1", "--set", "link.channel.jitter=1e6"], "link.channel.jitter", MEMORY),
        (["run", "case1", "--set", "duration=1e7"], "duration", MEMORY),
        (["experiments", "--set", "link.channel.jitter=1e6"], "link.channel.jitter", MEMORY),
        (["experiments", "--workers", "0"], "--workers", "expected a whole number of processes >= 1, got 0"),
        (
            ["experiments", "--workers", "-3"],
            "--workers",
            "expected a whole number of processes >= 1, got -3",
        ),
    ],
)
def test_nonsense_is_refused_in_one_line_before_anything_is_written(
    argv, key, message, tmp_path, monkeypatch, capsys
):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"{E}'{key}': "), err
    text = err[0].removeprefix(f"{E}'{key}': ")
    if isinstance(message, re.Pattern):
        m = message.match(text)
        assert m and m.group(2) == key, text
    else:
        assert text.startswith(message), text
    assert not any(tmp_path.iterdir())  # no folder holding only config.toml


@pytest.mark.parametrize("name", ["../../etc/x", "a/b", "..", ".hidden", "", "tab\there"])
def test_a_run_name_must_be_one_safe_folder_name(name, tmp_path, monkeypatch, capsys):
    (tmp_path / "r.toml").write_text(f"name = {json.dumps(name)}\n")
    monkeypatch.chdir(tmp_path)
    assert main(["run", "r.toml"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == (
        f"{E}'name': expected one folder name (no '/', '\\', '..', leading '.' or control characters), "
        f"got {name!r}"
    )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.toml"]


def test_the_memory_estimate_is_what_a_session_allocates():
    """The estimate against the arrays a real session and its delay lines allocate when run."""
    from mmteleop.runtime.session import Session

    config = run_config_from_dict(
        case_tables("case3"), ["duration=2", "link.channel.delay=3", "link.mode=both", "plant.kind=kinematic"]
    )
    s = Session(config)
    s.run()
    needs = memory_needs(config)
    assert needs["duration"] == RECORDER_COPIES * s.recorder.buffer.nbytes
    ring = 0
    for line in (s.forward, s.backward):
        st = line.state
        ring += sum(x.nbytes for x in (st.times, st.seqs, st.rows, st.used, st.ha, st.hs, st.hc))
    assert needs["link.channel.delay"] == ring


def test_memory_refusal_scales_with_the_available_memory_and_parallel_runs():
    config = run_config_from_dict(case_tables("case1"))
    need = sum(memory_needs(config).values())
    preflight(config, available=int(need / MEMORY_FRACTION) + 1)
    with pytest.raises(ConfigError, match="shared by 2 parallel runs") as e:
        preflight(config, share=2, available=int(need / MEMORY_FRACTION) + 1)
    assert e.value.key == "duration"


def test_a_refusal_from_a_real_process_is_one_line_and_exit_2(tmp_path):
    r = subprocess.run(
        [sys.executable, "-m", "mmteleop", "run", "case1", "--set", "link.channel.jitter=1e6"],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=120,
    )
    assert r.returncode == 2 and r.stdout == ""
    assert len(r.stderr.splitlines()) == 1 and MEMORY.match(r.stderr.split("': ", 1)[1].strip()), r.stderr
    assert not any(tmp_path.iterdir())


def _children(pid: int) -> set[int]:
    kids = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            kids.add(int(stat.parent.name))
    return kids


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


class _Stderr:
    """Collects a process's standard error in a thread, so a test can wait on what it says."""

    def __init__(self, p: subprocess.Popen) -> None:
        self.text = ""
        self._t = threading.Thread(target=self._read, args=(p,), daemon=True)
        self._t.start()

    def _read(self, p: subprocess.Popen) -> None:
        while chunk := p.stderr.read1(4096):  # type: ignore[union-attr]
            self.text += chunk.decode(errors="replace")

    def wait_for(self, pattern: str, p: subprocess.Popen, timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while not re.search(pattern, self.text):
            assert p.poll() is None, f"exited {p.returncode} before {pattern!r}: {self.text[-2000:]}"
            assert time.monotonic() < deadline, f"no {pattern!r} in {timeout} s: {self.text[-2000:]}"
            time.sleep(0.05)

    def last_line(self) -> str:
        self._t.join(timeout=30)
        return re.split(r"[\r\n]+", self.text.strip())[-1]


def test_ctrl_c_during_experiments_stops_the_workers_and_keeps_only_complete_runs(tmp_path):
    out = tmp_path / "exp"
    p = subprocess.Popen(
        [sys.executable, "-m", "mmteleop", "experiments", "--plant", "kinematic", "--cases", "1,2,3,4,5,6",
         "--workers", "2", "--set", "duration=3", "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )  # fmt: skip
    try:
        err = _Stderr(p)
        err.wait_for(r"\| 1/8 ", p, timeout=300)  # the parent has the first run's result
        workers = _children(p.pid)
        assert len(workers) == 2, workers
        p.send_signal(signal.SIGINT)
        p.wait(timeout=120)
    finally:
        p.kill()
    assert p.returncode == 130
    last = err.last_line()
    assert re.fullmatch(r"mmteleop: interrupted after (\d) of 8 runs; report of those: .*report\.md", last), (
        last
    )
    assert "Traceback" not in err.text
    assert not [w for w in workers if _alive(w)]
    complete = set()
    for d in out.iterdir():
        assert not d.name.startswith("."), f"half-written run left: {d.name}"
        if d.is_dir():
            assert {"config.toml", "timeseries.npz", "run.mcap", "metrics.json", "timing.json"} <= {
                f.name for f in d.iterdir()
            }, d
            complete.add(d.name)
    reported = set(re.findall(r"^\| (case\w+) \|", (out / "report.md").read_text(), re.M))
    finished = int(re.search(r"after (\d)", last).group(1))  # type: ignore[union-attr]
    assert 1 <= finished < 8 and len(reported) == finished and reported <= complete


def test_ctrl_c_while_importing_or_compiling_is_one_line(tmp_path):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}  # nothing cached: it compiles
    p = subprocess.Popen(
        [sys.executable, "-m", "mmteleop", "run", "case1", "--out", str(tmp_path / "r")],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
    )
    try:
        err = _Stderr(p)
        err.wait_for("compiling \\(first run only\\)", p, timeout=120)
        p.send_signal(signal.SIGINT)
        p.wait(timeout=60)
    finally:
        p.kill()
    assert p.returncode == 130 and err.last_line() == "mmteleop: interrupted", err.text[-2000:]
    assert "Traceback" not in err.text
    assert not (tmp_path / "r").exists()


def test_ctrl_c_while_importing_is_one_line(tmp_path):
    p = subprocess.Popen(
        [sys.executable, "-m", "mmteleop", "model", "show"], stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    try:
        err = _Stderr(p)
        deadline = time.monotonic() + 60
        # numpy is imported inside main, by the commands' modules: main's handler is active
        while "numpy" not in Path(f"/proc/{p.pid}/maps").read_text():
            assert p.poll() is None and time.monotonic() < deadline
            time.sleep(0.01)
        p.send_signal(signal.SIGINT)
        p.wait(timeout=60)
    finally:
        p.kill()
    assert p.returncode == 130 and err.last_line() == "mmteleop: interrupted", err.text
    assert "Traceback" not in err.text


def test_a_closed_pipe_ends_report_quietly(tmp_path):
    from mmteleop.experiments.run_folder import run_into

    run_into(
        run_config_from_dict(case_tables("case1"), ["duration=0.5", "plant.kind=kinematic"]), tmp_path / "r"
    )
    r, w = os.pipe()
    os.close(r)  # the reader has gone before anything is written, as `| head` after one line
    p = subprocess.run(
        [sys.executable, "-m", "mmteleop", "report", str(tmp_path / "r")],
        stdout=w,
        stderr=subprocess.PIPE,
        timeout=120,
    )
    os.close(w)
    assert p.returncode == 141 and p.stderr == b""
