"""Real-time scheduling of the live loops (runtime/rt_sched.py, ``--realtime``).

Policies are read back from the kernel (``os.sched_getscheduler`` of a thread's native
id, ``/proc/<pid>/task``), not from what the code says it set; the refusal is provoked
in a child that lacks the right (CAP_SYS_NICE dropped from its bounding set, so that
not even root regains it on exec, and ``RLIMIT_RTPRIO`` 0).
"""

from __future__ import annotations

import ctypes
import gc
import json
import os
import resource
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from helpers import wait_file

from mmteleop.cli import main
from mmteleop.runtime import rt_sched
from mmteleop.runtime.rt_sched import (
    MSG_REFUSED,
    WHY_BUDGET,
    WHY_CPU,
    WHY_PERMISSION,
    RealtimeError,
    RealtimeOptions,
    check,
    loop_thread,
)

ENV = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
PR_CAPBSET_DROP = 24


def _can_rt() -> bool:
    try:
        check(RealtimeOptions(lock_memory=False))
    except RealtimeError:
        return False
    return True


needs_rt = pytest.mark.skipif(not _can_rt(), reason="this process may not use SCHED_FIFO")


def _policy(tid: int) -> tuple[int, int]:
    return os.sched_getscheduler(tid) & ~os.SCHED_RESET_ON_FORK, os.sched_getparam(tid).sched_priority


@needs_rt
def test_loop_thread_is_fifo_the_others_below_it_all_restored_after() -> None:
    opts = RealtimeOptions(priority=60, link_priority=40, cpu=min(os.sched_getaffinity(0)), lock_memory=False)
    main_tid = threading.get_native_id()
    seen: dict[str, object] = {}

    def loop() -> None:
        tid = threading.get_native_id()
        with loop_thread(opts) as report:
            seen["loop"] = _policy(tid)
            seen["cpus"] = os.sched_getaffinity(tid)
            seen["other"] = _policy(main_tid)  # a thread of the process that is not the loop
            seen["gc"] = gc.isenabled()
        seen["after"] = _policy(tid)
        seen["report"] = report

    t = threading.Thread(target=loop)
    t.start()
    t.join()
    assert seen["loop"] == (os.SCHED_FIFO, 60)
    assert seen["cpus"] == {opts.cpu}
    assert seen["other"] == (os.SCHED_FIFO, 40)
    assert seen["gc"] is False and gc.isenabled()
    assert seen["after"] == (os.SCHED_OTHER, 0)
    assert _policy(main_tid) == (os.SCHED_OTHER, 0)
    r = seen["report"]
    assert isinstance(r, rt_sched.ThreadReport)
    assert (r.policy, r.priority, r.cpus, r.gc_frozen, r.gc_collections) == (
        "SCHED_FIFO",
        60,
        [opts.cpu],
        True,
        0,
    )
    assert r.link_threads >= 1


def test_without_options_the_thread_is_left_alone_and_still_reported() -> None:
    with loop_thread(None) as r:
        inside = _policy(threading.get_native_id())
    assert inside == (os.SCHED_OTHER, 0)
    assert (r.policy, r.link_threads, r.memory_locked, r.gc_frozen) == ("SCHED_OTHER", 0, False, False)
    assert r.tid == threading.get_native_id()


def _without_cap_sys_nice(rtprio: int) -> None:
    """In the child before exec: no CAP_SYS_NICE after exec, ``RLIMIT_RTPRIO`` = ``rtprio``."""
    resource.setrlimit(resource.RLIMIT_RTPRIO, (rtprio, rtprio))
    if ctypes.CDLL(None, use_errno=True).prctl(PR_CAPBSET_DROP, rt_sched.CAP_SYS_NICE, 0, 0, 0) != 0:
        raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP)")


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root to drop a capability")
def test_without_the_right_the_command_refuses_in_one_line_naming_the_flag() -> None:
    p = subprocess.run(
        [sys.executable, "-m", "mmteleop", "slave", "--realtime", "--duration", "1"],
        env=ENV, capture_output=True, text=True, timeout=120, preexec_fn=lambda: _without_cap_sys_nice(0),
    )  # fmt: skip
    why = WHY_PERMISSION.format(rtprio=0, priority=80)
    assert p.returncode == 2, p.stderr
    assert p.stderr.strip().splitlines()[-1] == "mmteleop: error: " + MSG_REFUSED.format(priority=80, why=why)
    assert "listening" not in p.stderr  # refused before the robot started


def _may_raise_rlimits() -> bool:
    hard = resource.getrlimit(resource.RLIMIT_RTPRIO)[1]
    if hard == resource.RLIM_INFINITY or hard >= 20:
        return True
    with open("/proc/self/status") as f:  # CAP_SYS_RESOURCE (24) raises a hard limit
        eff = next(int(line.split()[1], 16) for line in f if line.startswith("CapEff:"))
    return bool(eff >> 24 & 1)


@pytest.mark.skipif(
    os.geteuid() != 0 or not _may_raise_rlimits(), reason="needs root with CAP_SYS_RESOURCE (RLIMIT_RTPRIO)"
)
def test_without_cap_sys_nice_rlimit_rtprio_is_enough() -> None:
    code = (
        "from mmteleop.runtime.rt_sched import RealtimeOptions, check\n"
        "check(RealtimeOptions(priority=20, link_priority=10, lock_memory=False))\n"
        "print('ok')\n"
    )
    ok = subprocess.run(
        [sys.executable, "-c", code], env=ENV, capture_output=True, text=True, timeout=60,
        preexec_fn=lambda: _without_cap_sys_nice(20),
    )  # fmt: skip
    assert ok.returncode == 0 and ok.stdout.strip() == "ok", ok.stderr
    low = subprocess.run(
        [sys.executable, "-c", code], env=ENV, capture_output=True, text=True, timeout=60,
        preexec_fn=lambda: _without_cap_sys_nice(19),
    )  # fmt: skip
    assert WHY_PERMISSION.format(rtprio=19, priority=20) in low.stderr


def test_the_link_threads_follow_a_lower_priority() -> None:
    assert [RealtimeOptions(priority=p).links for p in (80, 20, 5, 1)] == [70, 10, 1, 0]
    assert RealtimeOptions(priority=20, link_priority=0).links == 0


def test_a_cpu_the_process_may_not_use_is_refused() -> None:
    opts = RealtimeOptions(cpu=4096, lock_memory=False)
    allowed = sorted(os.sched_getaffinity(0))
    with pytest.raises(RealtimeError) as e:
        check(opts)
    if "CAP_SYS_NICE" in str(e.value):  # no right at all: that comes first
        return
    assert str(e.value) == MSG_REFUSED.format(priority=80, why=WHY_CPU.format(cpu=4096, allowed=allowed))


def test_no_real_time_budget_is_refused_not_started(monkeypatch: pytest.MonkeyPatch) -> None:
    # sched_rt_runtime_us = 0 cannot be set on a shared machine: the budget's reading is
    # replaced; with it, a FIFO thread would never run, so the policy is not even tried.
    monkeypatch.setattr(rt_sched, "_rt_runtime", lambda: "0")
    monkeypatch.setattr(rt_sched, "_has_cap_sys_nice", lambda: True)
    with pytest.raises(RealtimeError) as e:
        check(RealtimeOptions(lock_memory=False))
    why = WHY_BUDGET.format(path=rt_sched.RT_RUNTIME, runtime="0")
    assert str(e.value) == MSG_REFUSED.format(priority=80, why=why)


@pytest.mark.parametrize("flag", [["--cpu", "0"], ["--rt-priority", "50"], ["--mlock"]])
def test_real_time_flags_without_realtime_are_refused(
    flag: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["slave", "--duration", "1", *flag]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"mmteleop: error: configuration '{flag[0]}': only with --realtime")


@needs_rt
def test_a_live_run_with_realtime_runs_its_loop_thread_fifo_and_loses_nothing(tmp_path: Path) -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        ep = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    cpu = max(os.sched_getaffinity(0))
    base = [sys.executable, "-m", "mmteleop"]
    common = ["--endpoint", ep, "--robot", f"rt{os.getpid()}", "--realtime"]
    slave = subprocess.Popen(
        [*base, "slave", *common, "--cpu", str(cpu), "--mlock", "--stats", str(tmp_path / "s.json"),
         "--ready-file", str(tmp_path / "s.rdy")],
        env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        wait_file(tmp_path / "s.rdy", slave)
        # the loop thread (the main thread: tid = pid) at FIFO 80 on its CPU
        assert _policy(slave.pid) == (os.SCHED_FIFO, 80)
        assert os.sched_getaffinity(slave.pid) == {cpu}
        sched = Path(f"/proc/{slave.pid}/task/{slave.pid}/sched").read_text()
        assert any(line.split() == ["policy", ":", str(os.SCHED_FIFO)] for line in sched.splitlines())
        master = subprocess.Popen(
            [*base, "master", *common, "--device", "scripted", "--duration", "2",
             "--stats", str(tmp_path / "m.json"), "--ready-file", str(tmp_path / "m.rdy")],
            env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        wait_file(tmp_path / "m.rdy", master)
        # with a master: Zenoh's threads (named by Zenoh; the transport's, started after
        # the loop, inherited it) at 70; nameless native ones (OpenBLAS') left alone
        tasks = {int(t) for t in os.listdir(f"/proc/{slave.pid}/task")}
        comm = {t: Path(f"/proc/{slave.pid}/task/{t}/comm").read_text().strip() for t in tasks}
        zenoh = {t for t in tasks if comm[t] != comm[slave.pid]}
        assert any(comm[t].startswith(("rx-", "tx-")) for t in zenoh), comm
        assert {_policy(t) for t in zenoh} == {(os.SCHED_FIFO, 70)}, comm
        _, m_err = master.communicate(timeout=120)
        assert master.returncode == 0, m_err
    finally:
        if slave.poll() is None:
            slave.send_signal(signal.SIGINT)
        _, err = slave.communicate(timeout=30)
    assert slave.returncode == 0, err
    m = json.loads((tmp_path / "m.json").read_text())
    s = json.loads((tmp_path / "s.json").read_text())
    for r in (m["loop_thread"], s["loop_thread"]):
        assert (r["policy"], r["priority"], r["gc_frozen"]) == ("SCHED_FIFO", 80, True)
        assert r["gc_collections"] == 0
    assert s["loop_thread"]["cpus"] == [cpu]
    assert s["loop_thread"]["memory_locked"] and not m["loop_thread"]["memory_locked"]  # --mlock
    assert s["commands"]["accepted"] == s["commands"]["received"] == m["commands"]["sent"]
    assert s["commands"]["missing"] == 0 and m["feedback"]["missing"] == 0
    assert m["loop"]["ticks"] + m["loop"]["skipped"] == pytest.approx(2000, abs=3)
    assert s["stop"]["reason"] == "SIGINT" and s["stop"]["at_rest"]
