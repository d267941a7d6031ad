"""Real-time scheduling of a live loop's thread: SCHED_FIFO, a CPU of its own, no GC pauses.

A 1 kHz haptic loop under the kernel's normal scheduler (SCHED_OTHER) shares the CPU
fairly with everything else on the machine: a browser rendering its page in software
takes slices of several milliseconds from it, and the loop misses deadlines. With
:class:`RealtimeOptions` the live processes (``mmteleop slave/master --realtime``) run
their loop thread, and below it the threads the loop waits for, as follows (everything
else, the page process and the browser included, stays at normal priority):

- ``SCHED_FIFO`` at ``priority`` (1-99): the loop runs whenever it is ready, ahead of
  every normal thread; it sleeps most of each period, so the rest of the machine still
  runs (and the kernel keeps 5 % for normal threads anyway: ``sched_rt_runtime_us``).
  ``SCHED_RESET_ON_FORK``: nothing the loop starts inherits the policy.
- the link's threads (Zenoh's runtime, the ping thread; :func:`_threads`) at
  SCHED_FIFO ``link_priority``, below the loop: the loop waits for them. A send blocks
  while Zenoh's transmit queue is full (congestion control ``"block"``), and only Zenoh's
  threads empty it; Python callbacks on them hold the GIL the loop needs. Left at
  normal priority, a browser rendering beside them starved them, and the loop waited
  in its send: 599 of the 601 slave ticks over 4 ms of a 2-minute page run, 10 s in all
  (docs/live.md, "Real-time scheduling"). They wait on events, so they never spin.
- ``cpu``: pinned to one CPU (``os.sched_setaffinity``), if given.
- memory locked (``mlockall(MCL_CURRENT | MCL_FUTURE)``), if asked (``--mlock``): no
  page of the process is paged out, and later allocations are faulted in when made
  rather than on first touch. Off by default: on a machine that does not swap it did
  not measurably help (20 s scripted pair: 14 and 13 page faults of the loop threads
  without it, 2 and 0 with it, the same longest ticks), and it costs every thread's
  whole stack in RAM.
- the cyclic garbage collector frozen and off while the loop runs (``gc.freeze()``,
  ``gc.disable()``): a collection, triggered by whichever thread allocates, holds the
  GIL for as long as it takes; the loop's objects are freed by reference counting, and
  what cycles there are get collected once the loop ends.

Without the right to do so the loop does not start: :func:`check` refuses in one line
that names the flag and what is missing (the capability, the ``RLIMIT_RTPRIO`` limit, a
real-time budget, the CPU). A user who asks for real-time scheduling and silently gets
the normal one would be measuring, or driving, something else.

:func:`loop_thread` applies the options to the calling thread for the length of a
``with`` block and restores it after; it also reads what the kernel and the GC did to
the thread meanwhile (page faults, involuntary switches, collections), options or not,
for the process' statistics.
"""

from __future__ import annotations

import ctypes
import errno
import gc
import os
import resource
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

from mmteleop.errors import MMTeleopError

#: The loop thread's SCHED_FIFO priority by default: above the kernel's threaded
#: interrupt handlers (50) that a loop does not wait for, below the watchdogs and
#: migration threads (99).
DEFAULT_PRIORITY = 80
#: How far below the loop the process' other threads run by default.
LINK_BELOW = 10
#: Linux' CAP_SYS_NICE, the capability that allows real-time policies.
CAP_SYS_NICE = 23
_MCL_CURRENT, _MCL_FUTURE = 1, 2
RT_RUNTIME = "/proc/sys/kernel/sched_rt_runtime_us"

MSG_REFUSED = "--realtime: cannot run the loop thread at SCHED_FIFO priority {priority}: {why}"
WHY_PERMISSION = (
    "this process has no CAP_SYS_NICE and its RLIMIT_RTPRIO is {rtprio} (needs >= {priority}); "
    "run as root, give the interpreter CAP_SYS_NICE, or raise the limit (ulimit -r {priority}, "
    "limits.conf rtprio)"
)
WHY_BUDGET = (
    "the kernel gives real-time threads no CPU time here ({path} = {runtime}, or the "
    "cgroup's cpu.rt_runtime_us is 0)"
)
WHY_CPU = "--cpu {cpu} is not one this process may run on ({allowed})"
WHY_MEMLOCK = (
    "cannot lock memory ({error}); needs CAP_IPC_LOCK or RLIMIT_MEMLOCK unlimited (ulimit -l "
    "unlimited), or leave out --mlock"
)
WHY_PRIORITY = "the priority must be 1-99 and the link threads' 0 or below it, got {priority} and {link}"


class RealtimeError(MMTeleopError, RuntimeError):
    """Real-time scheduling was asked for and cannot be had (one line: what is missing)."""


@dataclass(frozen=True)
class RealtimeOptions:
    """How a live loop's thread is scheduled (see the module docstring).

    Attributes:
        priority: SCHED_FIFO priority, 1 (lowest) to 99.
        link_priority: SCHED_FIFO priority of the process' other threads; ``None``:
            :data:`LINK_BELOW` under ``priority`` (at least 1); 0: leave them at normal
            priority.
        cpu: Pin the loop thread to this CPU; ``None``: any the process may use.
        lock_memory: ``mlockall`` the process' memory, now and future.
        freeze_gc: ``gc.freeze()`` and ``gc.disable()`` while the loop runs.
    """

    priority: int = DEFAULT_PRIORITY
    link_priority: int | None = None
    cpu: int | None = None
    lock_memory: bool = False
    freeze_gc: bool = True

    @property
    def links(self) -> int:
        """The priority the process' other threads get (0: none)."""
        if self.link_priority is not None:
            return self.link_priority
        return max(self.priority - LINK_BELOW, 1) if self.priority > 1 else 0


def refusal(
    options: RealtimeOptions, error: int, *, cpu_allowed: set[int] | None = None, detail: str = ""
) -> str:
    """The one-line refusal for an ``errno`` the scheduling calls returned.

    Args:
        options: What was asked for.
        error: ``errno.EPERM`` (the policy: no right, or no budget), ``errno.EINVAL`` (the
            priority or the CPU), ``errno.ENOMEM`` (locking memory).
        cpu_allowed: The CPUs this process may use (for an ``EINVAL`` on the CPU).
        detail: The OS's own words (for ``ENOMEM``).
    """
    p = options.priority
    if error == errno.EPERM:
        runtime = _rt_runtime()
        if _has_cap_sys_nice() or _rtprio() >= p:
            why = WHY_BUDGET.format(path=RT_RUNTIME, runtime=runtime)
        else:
            why = WHY_PERMISSION.format(rtprio=_rtprio(), priority=p)
    elif error == errno.ENOMEM:
        why = WHY_MEMLOCK.format(error=detail or os.strerror(error))
    elif cpu_allowed is not None:
        why = WHY_CPU.format(cpu=options.cpu, allowed=sorted(cpu_allowed))
    else:
        why = WHY_PRIORITY.format(priority=p, link=options.links)
    return MSG_REFUSED.format(priority=p, why=why)


def _rtprio() -> int:
    soft = resource.getrlimit(resource.RLIMIT_RTPRIO)[0]
    return 99 if soft == resource.RLIM_INFINITY else int(soft)


def _rt_runtime() -> str:
    try:
        with open(RT_RUNTIME) as f:
            return f.read().strip()
    except OSError:
        return "unknown"


def _has_cap_sys_nice() -> bool:
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("CapEff:"):
                    return bool(int(line.split()[1], 16) >> CAP_SYS_NICE & 1)
    except OSError:
        pass
    return os.geteuid() == 0


def _set_fifo(options: RealtimeOptions) -> None:
    """Put the calling thread on SCHED_FIFO (pid 0 is the calling thread on Linux)."""
    if not 1 <= options.priority <= 99 or not 0 <= options.links < options.priority:
        raise RealtimeError(refusal(options, errno.EINVAL))
    if _rt_runtime() == "0":  # the call would succeed, and the thread then never run
        raise RealtimeError(refusal(options, errno.EPERM))
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(options.priority))
    except OSError as e:
        raise RealtimeError(refusal(options, e.errno or errno.EPERM)) from None


def _raise_others(tid: int, priority: int) -> int:
    """Put the process' threads other than ``tid`` on SCHED_FIFO ``priority`` (0: none).

    Without ``SCHED_RESET_ON_FORK``: a thread they start later (Zenoh's runtime grows
    its pool on demand) inherits it. Returns how many threads were raised.
    """
    if priority <= 0:
        return 0
    n = 0
    for other in _threads(tid):
        try:
            os.sched_setscheduler(other, os.SCHED_FIFO, os.sched_param(priority))
            n += 1
        except OSError:  # ended meanwhile
            pass
    return n


def _lower_others(tid: int) -> None:
    for other in _threads(tid):
        try:
            if os.sched_getscheduler(other) & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO:
                os.sched_setscheduler(other, os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            pass


def _threads(tid: int) -> list[int]:
    """The native ids of the link's threads (the process' threads other than ``tid``).

    Those that run Python (the ping thread) or carry a name of their own (Zenoh's
    runtime: ``rx-0``, ``tx-0``, ``net-0`` ...); not the nameless native ones, such as
    OpenBLAS' workers, which may busy-wait after a call (at FIFO, against every normal
    thread) and which the loop never waits for.
    """
    python = {t.native_id for t in threading.enumerate()}
    mine = _comm(os.getpid())
    out = []
    for name in os.listdir("/proc/self/task"):
        t = int(name)
        if t != tid and (t in python or _comm(t) not in (mine, "")):
            out.append(t)
    return out


def _comm(tid: int) -> str:
    try:
        with open(f"/proc/self/task/{tid}/comm") as f:
            return f.read().strip()
    except OSError:
        return ""


def _pin(options: RealtimeOptions) -> None:
    if options.cpu is None:
        return
    allowed = os.sched_getaffinity(0)
    if options.cpu not in allowed:
        raise RealtimeError(refusal(options, errno.EINVAL, cpu_allowed=allowed))
    os.sched_setaffinity(0, {options.cpu})


def _mlockall() -> None:
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) != 0:
        e = ctypes.get_errno()
        raise RealtimeError(refusal(RealtimeOptions(), errno.ENOMEM, detail=os.strerror(e)))


def check(options: RealtimeOptions) -> None:
    """Refuse now, before a device or the robot starts, if ``options`` cannot be had.

    Tries the policy and the CPU on a short-lived thread of its own (they die with it)
    and locks memory (process-wide, kept: the loop wants it anyway).

    Raises:
        RealtimeError: What is missing, in one line (:data:`MSG_REFUSED`).
    """
    failure: list[RealtimeError] = []

    def probe() -> None:
        try:
            _set_fifo(options)
            _pin(options)
        except RealtimeError as e:
            failure.append(e)

    t = threading.Thread(target=probe, name="mmteleop-rt-probe")
    t.start()
    t.join()
    if failure:
        raise failure[0]
    if options.lock_memory:
        _mlockall()


@dataclass
class ThreadReport:
    """What the scheduler and the GC did to a loop thread while it ran.

    Attributes:
        tid: The thread's native id (``/proc/<pid>/task/<tid>``).
        policy: ``"SCHED_FIFO"`` or ``"SCHED_OTHER"`` (read back from the kernel).
        priority: Its real-time priority (0 for SCHED_OTHER).
        cpus: The CPUs it could run on.
        link_threads: The process' other threads raised to the link priority.
        memory_locked: Whether the process' memory was locked.
        gc_frozen: Whether the GC was frozen and off while the loop ran.
        gc_collections: Cyclic collections that ran (any thread) while the loop ran.
        gc_collected_after: Objects the collection after the loop freed (frozen GC only).
        minor_faults: Page faults of the thread while the loop ran (no disk).
        major_faults: Page faults that read from disk.
        involuntary_switches: Times the kernel took the CPU from the thread.
    """

    tid: int
    policy: str = "SCHED_OTHER"
    priority: int = 0
    cpus: list[int] = field(default_factory=list)
    link_threads: int = 0
    memory_locked: bool = False
    gc_frozen: bool = False
    gc_collections: int = 0
    gc_collected_after: int = 0
    minor_faults: int = 0
    major_faults: int = 0
    involuntary_switches: int = 0

    def as_dict(self) -> dict[str, Any]:
        """The report as plain values (JSON-ready)."""
        return dict(self.__dict__)


def _thread_counters(tid: int) -> tuple[int, int, int]:
    """(minor faults, major faults, involuntary switches) of thread ``tid`` so far."""
    base = f"/proc/self/task/{tid}"
    try:
        with open(f"{base}/stat") as f:
            stat = f.read().rsplit(")", 1)[1].split()  # fields after the command name
        with open(f"{base}/status") as f:
            inv = next(int(x.split()[1]) for x in f if x.startswith("nonvoluntary_ctxt_switches"))
    except (OSError, StopIteration):
        return 0, 0, 0
    return int(stat[7]), int(stat[9]), inv  # minflt is field 10, majflt field 12


@contextmanager
def loop_thread(options: RealtimeOptions | None) -> Iterator[ThreadReport]:
    """Run the body of the ``with`` as a real-time loop thread (``None``: as it is).

    The calling thread gets ``options`` (policy, CPU) and the process its memory lock and
    frozen GC; on leaving, the thread's policy and CPUs are restored, the GC is back on
    and collects once. The yielded report is filled in on leaving.

    Raises:
        RealtimeError: ``options`` cannot be had (as :func:`check`).
    """
    tid = threading.get_native_id()
    report = ThreadReport(tid=tid)
    policy0, param0, cpus0 = os.sched_getscheduler(0), os.sched_getparam(0), os.sched_getaffinity(0)
    gc_was_enabled = gc.isenabled()
    if options is not None:
        if options.lock_memory:
            _mlockall()
            report.memory_locked = True
        _set_fifo(options)
        try:
            _pin(options)
        except RealtimeError:
            os.sched_setscheduler(0, policy0, param0)
            raise
        report.link_threads = _raise_others(tid, options.links)
        if options.freeze_gc:
            gc.collect()  # what start-up left, then everything alive is out of the GC's way
            gc.freeze()
            gc.disable()
            report.gc_frozen = True
    report.policy = (
        "SCHED_FIFO" if os.sched_getscheduler(0) & ~os.SCHED_RESET_ON_FORK == os.SCHED_FIFO else "SCHED_OTHER"
    )
    report.priority = os.sched_getparam(0).sched_priority
    report.cpus = sorted(os.sched_getaffinity(0))
    gc0 = sum(s["collections"] for s in gc.get_stats())
    c0 = _thread_counters(tid)
    try:
        yield report
    finally:
        c1 = _thread_counters(tid)
        report.minor_faults, report.major_faults, report.involuntary_switches = (
            b - a for a, b in zip(c0, c1, strict=True)
        )
        report.gc_collections = sum(s["collections"] for s in gc.get_stats()) - gc0
        if options is not None:
            _lower_others(tid)
            os.sched_setscheduler(0, policy0, param0)
            os.sched_setaffinity(0, cpus0)
            if report.gc_frozen:
                gc.unfreeze()
                if gc_was_enabled:
                    gc.enable()
                report.gc_collected_after = gc.collect()


__all__ = [
    "DEFAULT_PRIORITY",
    "LINK_BELOW",
    "MSG_REFUSED",
    "RealtimeError",
    "RealtimeOptions",
    "ThreadReport",
    "check",
    "loop_thread",
    "refusal",
]
